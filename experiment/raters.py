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

The pedestrian's walking style (:class:`Walker`) is the env's own participant-like walker
(``jaxcross.core.dynamics.walker_step``), described in its terms
(``jaxcross.core.types.WALKER_FIELDS``):
a start delay, a duty cycle on "up" (2 px per frame), pauses, short sideways runs and steps back,
a wait on arriving at the kerb and — for a cautious walker — standing at the kerb while the car
is near. The simulation steps the env with that style, so what the zoo is trained against is what
it is evaluated against; a trial's randomness is the walker's per-step uniforms, drawn before
the trial.

Randomness: every draw is ``numpy.random.default_rng((seed, participant, trial, purpose))``, so a
resumed simulated session does exactly what an uninterrupted one would.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from jaxcross.spec import TERMS as ASPECTS  # noqa: F401  (raters.ASPECTS is read elsewhere)

CAR_W, CAR_H, PED_W, PED_H = 60, 30, 16, 25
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
    """A participant's way of walking the pedestrian with the keys: one style of the env's walker
    (``jaxcross.core.types.WALKER_FIELDS``; see ``jaxcross.core.dynamics.walker_step``)."""

    delay: float = 0.0  # steps standing at the spawn before the first step
    duty: float = 1.0  # share of walking steps with "up" held (speed 2 px × duty per step)
    pause_rate: float = 0.0  # chance per step of starting a pause
    pause_steps: float = 0.0  # mean pause length, steps
    side_rate: float = 0.0  # chance per step of starting a sideways run (3–11 steps)
    back_rate: float = 0.0  # chance per step of a step back
    caution: float = 0.0  # waits at the kerb while the car's centre is this close (0: never)
    dart: float = 0.0  # stands at the kerb until the car is this close, then dashes (0: never)
    kerb_wait: float = 0.0  # steps standing on arriving at the kerb

    def style(self) -> dict[str, float]:
        """The style as a dict of the env's walker fields."""
        return {k: float(v) for k, v in asdict(self).items()}

    def vector(self) -> np.ndarray:
        """The style as the env's walker vector, float[WALKER_SIZE] in ``WALKER_FIELDS`` order
        (``EnvState.walker``)."""
        from jaxcross.core.types import WALKER_FIELDS

        return np.array([getattr(self, f) for f in WALKER_FIELDS], np.float32)

    def params(self, base=None, clamp: bool = True):
        """``base`` (default: the paper preset) with this style as its pedestrian: the env params
        leaves of ``jaxcross.core.presets.walker_params``; clamped to the screen, as the keys
        are."""
        from jaxcross.core.presets import paper_params, walker_params

        return walker_params(paper_params() if base is None else base, self.style(), clamp)

    def draws(self, rng: np.random.Generator, horizon: int) -> np.ndarray:
        """The walker's randomness for one trial: float32[horizon, PED_DRAWS] uniforms in [0, 1),
        one row per step (``jaxcross.core.env.step_with_draws``). Drawn in float32, so that none
        rounds up to 1; the first k rows do not depend on ``horizon``."""
        from jaxcross.core.dynamics import PED_DRAWS

        return rng.random((horizon, PED_DRAWS), np.float32)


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

    def walk_draws(self, trial: int, horizon: int) -> np.ndarray:
        """The walker's per-step uniforms for trial ``trial`` (``Walker.draws``)."""
        return self.walker.draws(self.rng(trial, "walk"), horizon)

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
            delay=float(rng.integers(0, 60)),
            duty=float(rng.uniform(0.5, 1.0)),
            pause_rate=float(rng.uniform(0.0, 0.02)),
            pause_steps=float(rng.integers(10, 60)),
            side_rate=float(rng.uniform(0.0, 0.01)),
            back_rate=float(rng.choice([0.0, 0.0, 0.0, rng.uniform(0.0, 0.005)])),
            caution=float(rng.choice([0.0, rng.uniform(60.0, 200.0)])),
            kerb_wait=float(rng.choice([0.0, 0.0, 0.0, rng.integers(5, 60)])),
        )
        raters.append(SimulatedRater(f"{prefix}{i + 1:0{width}d}", i, seed, pref, walker))
    return raters
