"""Simulated participants: a hidden preferred behaviour, rating noise and a walking policy.

A :class:`SimulatedRater` rates a trial from its trajectory only (what a participant saw):

* **speed** — how far the car's mean speed (px/step, 0…3) is from the rater's preferred speed;
* **position** — whether the car kept the rater's preferred clearance from the pedestrian (the
  closest gap between the two rects); a collision is "very unsafe";
* **steering** — how much more the car's heading changed per step (radians, between consecutive
  moves) than the rater tolerates.

Each aspect's rating is ``2.5 − weight × shortfall + noise`` clipped to [−3, 3] (a shared
per-trial mood term adds the between-aspect correlation real ratings have); the AV likelihood
(1–5) grows with how steady the drive looked; response times are log-normal. Nothing here
knows which model drove: the rater judges behaviour, as a participant would.

The pedestrian walking policy (:class:`Walker`) is what the participant's keys would do: wait a
little, then walk up the crossing pressing "up" (2 px per frame) with a duty cycle, pauses and
short sideways steps, and — for a cautious walker — stand at the kerb while the car is near.
Its key presses are drawn before the trial (the caution rule runs inside the episode).

Randomness: every draw is ``numpy.random.default_rng((seed, participant, trial, purpose))``, so a
resumed simulated session does exactly what an uninterrupted one would.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

CAR_W, CAR_H, PED_W, PED_H = 60, 30, 16, 25
PED_STEP = 2.0  # px per held key per frame, as the keyboard pedestrian
ROAD_BOTTOM = 288  # the pedestrian walks up from y ≈ 408 and reaches the road at y = 288
ASPECTS = ("speed", "position", "steering")
_PURPOSE = {"walk": 0, "rate": 1}


@dataclass(frozen=True)
class Behaviour:
    """What a participant can see of one trial's car, from its trajectory."""

    mean_speed: float  # px per step (0…3)
    heading_change: float  # mean |angle| between consecutive non-zero moves, radians
    min_distance: float  # closest gap between car and pedestrian rects, px (inf if none)
    collision: bool
    stops: float  # share of steps the car stood still


def rect_gaps(car, ped) -> np.ndarray:
    """Euclidean gaps between 60×30 car rects and 16×25 pedestrian rects at these top-lefts
    ((N, 2) arrays; 0 where they touch or overlap)."""
    car, ped = np.asarray(car, float).reshape(-1, 2), np.asarray(ped, float).reshape(-1, 2)
    dx = np.maximum(0.0, np.maximum(ped[:, 0] - (car[:, 0] + CAR_W),
                                    car[:, 0] - (ped[:, 0] + PED_W)))
    dy = np.maximum(0.0, np.maximum(ped[:, 1] - (car[:, 1] + CAR_H),
                                    car[:, 1] - (ped[:, 1] + PED_H)))
    return np.hypot(dx, dy)


def min_distance_px(car: Sequence, ped: Sequence) -> float | None:
    """Closest car–pedestrian gap over a trajectory (positions as saved; None entries = gone)."""
    present = [i for i, p in enumerate(ped) if p is not None]
    if not present:
        return None
    if len(present) == len(ped):
        return float(rect_gaps(car[:len(ped)], ped).min())
    return float(rect_gaps([car[i] for i in present], [ped[i] for i in present]).min())


def behaviour(car: Sequence, ped: Sequence, outcome: str, min_distance: float | None = None
              ) -> Behaviour:
    """Summarise a trajectory (car top-lefts, pedestrian top-lefts or None) as a participant
    would perceive it (``min_distance``: the gap, if already computed)."""
    c = np.asarray(car, dtype=float).reshape(-1, 2)
    moves = np.diff(c, axis=0)
    speed = np.abs(moves).max(axis=1) if len(moves) else np.zeros(0)
    moving = moves[speed > 0]
    if len(moving) >= 2:
        a = moving[:-1] / np.linalg.norm(moving[:-1], axis=1, keepdims=True)
        b = moving[1:] / np.linalg.norm(moving[1:], axis=1, keepdims=True)
        turn = float(np.mean(np.arccos(np.clip((a * b).sum(axis=1), -1.0, 1.0))))
    else:
        turn = 0.0
    gap = min_distance_px(car, ped) if min_distance is None else min_distance
    return Behaviour(
        mean_speed=float(speed.mean()) if len(speed) else 0.0,
        heading_change=turn,
        min_distance=math.inf if gap is None else gap,
        collision=outcome == "collision",
        stops=float(np.mean(speed == 0)) if len(speed) else 1.0,
    )


@dataclass(frozen=True)
class Walker:
    """A participant's way of walking the pedestrian with the keys."""

    start_delay: int  # frames standing before the first step
    duty: float  # share of walking frames with "up" held (speed = 2 px × duty per frame)
    pause_rate: float  # chance per walking frame of starting a pause
    pause_frames: int  # mean pause length, frames
    sidestep_rate: float  # chance per frame of a short sideways step
    caution_px: float  # waits at the kerb while the car is this close horizontally (0: never)

    def moves(self, rng: np.random.Generator, horizon: int) -> np.ndarray:
        """(horizon, 2) float32 px moves, one per frame (before any caution stop)."""
        out = np.zeros((horizon, 2), np.float32)
        walking = np.zeros(horizon, bool)
        walking[self.start_delay:] = True
        for t in np.flatnonzero(rng.random(horizon) < self.pause_rate):
            walking[t:t + 1 + int(rng.geometric(1.0 / max(1, self.pause_frames)))] = False
        out[:, 1] = np.where(walking & (rng.random(horizon) < self.duty), -PED_STEP, 0.0)
        for t in np.flatnonzero(rng.random(horizon) < self.sidestep_rate):
            if t >= self.start_delay:
                out[t:t + int(rng.integers(3, 12)), 0] = PED_STEP * int(rng.choice((-1, 1)))
        return out


@dataclass(frozen=True)
class Preference:
    """A participant's hidden idea of a safe car (the thing Algorithm 1 should discover)."""

    speed: float  # preferred mean speed, px/step
    heading_tolerance: float  # mean heading change per step they accept, radians
    clearance: float  # gap they want kept from the pedestrian, px
    weights: tuple[float, float, float]  # sensitivity: speed, distance (position), smoothness
    noise: float  # sd of each rating's own noise
    mood: float  # sd of a per-trial term shared by the three ratings
    av_bias: float  # leaning of the AV-likelihood answer

    def expected(self, b: Behaviour) -> np.ndarray:
        """Noise-free ratings (speed, position, steering) of a behaviour, in [−3, 3]."""
        w_speed, w_dist, w_smooth = self.weights
        speed = 2.5 - w_speed * 3.0 * abs(b.mean_speed - self.speed)
        short = max(0.0, self.clearance - b.min_distance) / max(self.clearance, 1.0)
        position = -3.0 if b.collision else 2.5 - w_dist * 5.0 * short
        excess = max(0.0, b.heading_change - self.heading_tolerance)
        steering = 2.5 - w_smooth * 6.0 * excess - w_smooth * 2.0 * b.stops
        return np.clip(np.array([speed, position, steering]), -3.0, 3.0)


@dataclass(frozen=True)
class SimulatedRater:
    """One simulated participant: an ID, a preference and a walker."""

    participant: str
    index: int
    seed: int
    preference: Preference
    walker: Walker

    def rng(self, trial: int, purpose: str) -> np.random.Generator:
        return np.random.default_rng((self.seed, self.index, trial, _PURPOSE[purpose]))

    def walk(self, trial: int, horizon: int) -> np.ndarray:
        return self.walker.moves(self.rng(trial, "walk"), horizon)

    def rate(self, trial: int, b: Behaviour, snapped: bool) -> dict:
        """Ratings, AV likelihood and response times for trial ``trial`` seen as ``b``."""
        rng = self.rng(trial, "rate")
        p = self.preference
        ratings = p.expected(b) + rng.normal(0.0, p.mood) + rng.normal(0.0, p.noise, 3)
        ratings = np.clip(ratings, -3.0, 3.0)
        ratings = np.round(ratings) if snapped else np.round(ratings, 2)
        steadiness = 1.5 - 3.0 * b.heading_change - 2.0 * b.stops
        av = int(np.clip(round(3.0 + steadiness + p.av_bias + rng.normal(0.0, 0.8)), 1, 5))
        return {
            "ratings": tuple(float(r) + 0.0 for r in ratings),
            "rating_av": av,
            "rt_safety_s": float(rng.lognormal(math.log(6.0), 0.35)),
            "rt_av_s": float(rng.lognormal(math.log(1.8), 0.4)),
        }

    def describe(self) -> dict:
        return {"participant": self.participant, "preference": asdict(self.preference),
                "walker": asdict(self.walker)}


def make_raters(n: int, seed: int = 0, prefix: str = "SIM") -> list[SimulatedRater]:
    """``n`` simulated participants with varied hidden preferences and walking styles."""
    rng = np.random.default_rng((seed, 10_001))
    width = max(3, len(str(n)))
    raters = []
    for i in range(n):
        pref = Preference(
            speed=float(rng.uniform(1.5, 3.0)),
            heading_tolerance=float(rng.uniform(0.05, 0.4)),
            clearance=float(rng.uniform(20.0, 120.0)),
            weights=tuple(float(w) for w in rng.uniform(0.3, 1.5, 3)),
            noise=float(rng.uniform(0.3, 0.9)),
            mood=float(rng.uniform(0.1, 0.5)),
            av_bias=float(rng.normal(0.0, 0.5)),
        )
        walker = Walker(
            start_delay=int(rng.integers(0, 60)),
            duty=float(rng.uniform(0.5, 1.0)),
            pause_rate=float(rng.uniform(0.0, 0.02)),
            pause_frames=int(rng.integers(10, 60)),
            sidestep_rate=float(rng.uniform(0.0, 0.01)),
            caution_px=float(rng.choice([0.0, rng.uniform(60.0, 200.0)])),
        )
        raters.append(SimulatedRater(f"{prefix}{i + 1:0{width}d}", i, seed, pref, walker))
    return raters
