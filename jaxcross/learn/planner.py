"""What a reward asks of the car, free of learning: the best drive of one episode found by
search, knowing the pedestrian's future.

An episode is fixed by its draw tables (``jaxcross.learn.evaluate.episode_tables``): the
pedestrian's spawn and every step's draws, so its walk is known in advance. A plan is an open
action sequence: ``segments`` pieces of (action, duration ≤ ``max_duration`` steps), then
straight ahead at full speed to the end (the paper preset's zero-cost drive, which every
reward prefers away from the pedestrian). The cross-entropy method (Rubinstein, 1999) searches
it: ``samples`` plans per iteration are played with the evaluation's own rollout engine, the
``elites`` best (goal reached first, then the episode's return) refit each piece's categorical
distributions, smoothed by ``smoothing``; the best plan seen is kept.

A planner that knows the future needs no safety margin, so its drives are an optimistic bound:
how each θ's reward would have the car trade speed, distance and steering when nothing is
uncertain. With ``futures`` it plans for walks it has not seen instead (the spawn known, the
pedestrian's draws fresh), so the plan must keep clear of every likely walk, and the rewards'
trade-offs between margins of speed, distance and steering show. ``plan_closed_loop`` plans
again as the walk unfolds (model-predictive control): each re-plan keeps the drive and the walk so
far and draws only the future afresh, so the car reacts to what it sees, as a learned car can.
``benchmarks/reward_optimum.py`` compares them across θ.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxcross.core.draws import uniform
from jaxcross.core.types import EnvParams
from jaxcross.learn.evaluate import rollout_plans

FULL_AHEAD = (22, 18)  # the full-speed straight action of each direction (right, left)
MISSED_GOAL = 1e4  # taken off the score of a plan that never reaches the goal


@dataclass(frozen=True)
class PlannerConfig:
    """The search's settings (see the module docstring)."""

    segments: int = 5
    """Pieces of (action, duration) before the straight drive to the goal."""
    max_duration: int = 48
    """Steps a piece lasts at most (0 skips it)."""
    samples: int = 2048
    """Plans drawn per iteration and direction."""
    elites: int = 64
    """The best plans of an iteration, which refit the distributions."""
    iterations: int = 40
    smoothing: float = 0.3
    """Weight of the old distribution in each refit (the elites' frequencies take the rest)."""
    futures: int = 0
    """0: every plan is scored on the episode's own pedestrian draws (the future known). K > 0:
    by its mean score over K walks drawn afresh from the same spawn (the future unknown, only
    the pedestrian's law known): a drive the car could commit to at the start, so it keeps
    the margins an uncertain walk needs."""

    def __post_init__(self):
        for name in ("segments", "max_duration", "samples", "elites", "iterations"):
            if getattr(self, name) < 1:
                raise ValueError(f"PlannerConfig.{name} must be at least 1, got "
                                 f"{getattr(self, name)}")
        if self.elites > self.samples:
            raise ValueError(f"PlannerConfig.elites ({self.elites}) must be at most samples "
                             f"({self.samples})")
        if not 0 <= self.smoothing < 1 or self.futures < 0:
            raise ValueError(f"PlannerConfig.smoothing must be in [0, 1) and futures at least "
                             f"0, got {self.smoothing} and {self.futures}")


def segment_plan(direction, actions, durations, horizon: int, start=0) -> jax.Array:
    """int32[horizon]: from step ``start`` on, piece k's action for its ``durations[k]`` steps,
    in order, then straight ahead at full speed (the steps before ``start`` play piece 0; a
    re-plan puts the drive so far there)."""
    ends = start + jnp.cumsum(durations)
    piece = jnp.sum(jnp.arange(horizon)[:, None] >= ends[None, :], axis=1)
    ahead = jnp.where(direction == 0, FULL_AHEAD[0], FULL_AHEAD[1])
    return jnp.where(piece < actions.shape[0],
                     actions[jnp.minimum(piece, actions.shape[0] - 1)], ahead).astype(jnp.int32)


def plan_episode(params: EnvParams, spawn, steps, key, cfg: PlannerConfig = PlannerConfig(),
                 *, start: int = 0, prefix=None):
    """The best plans found for one episode in both directions: (plans int32[2, horizon],
    scores [2]: the return, less ``MISSED_GOAL`` where the goal is never reached, averaged
    over the walks ``cfg.futures`` draws when it draws them). ``spawn``
    [2, RESET_DRAWS] and ``steps`` [2, horizon, PED_DRAWS] are the episode's rows of the draw
    tables; the horizon must cover the params' time limit. With ``start`` > 0 the drive's first
    ``start`` steps are ``prefix``'s (int32[2, horizon]) and the walks drawn for ``futures``
    keep the episode's own draws before ``start``: a re-plan at step ``start``, knowing the past
    and not the future (``plan_closed_loop``)."""
    horizon = np.shape(steps)[1]
    prefix = np.zeros((2, horizon), np.int32) if prefix is None else prefix
    return _plan(params, jnp.asarray(spawn), jnp.asarray(steps), key, cfg,
                 jnp.asarray(start, jnp.int32), jnp.asarray(prefix, jnp.int32))


def plan_closed_loop(params: EnvParams, spawn, steps, key, cfg: PlannerConfig, *,
                     replan: int, until: int) -> np.ndarray:
    """int32[2, horizon]: the drive of a car that plans for ``cfg.futures`` unseen walks, drives
    ``replan`` steps of its plan, sees where the pedestrian went and plans again from there
    (model-predictive control), up to step ``until``; the last plan drives the rest. Only the
    episode's own draws before each re-plan reach the planner, so the drive reacts to the walk
    as it unfolds and knows nothing of what is to come."""
    if cfg.futures < 1 or replan < 1:
        raise ValueError(f"a closed-loop plan needs futures >= 1 and replan >= 1, got "
                         f"{cfg.futures} and {replan}")
    drive = None
    for k, start in enumerate(range(0, max(until, 1), replan)):
        drive, _ = plan_episode(params, spawn, steps, jax.random.fold_in(key, k), cfg,
                                start=start, prefix=drive)
    return np.asarray(drive)


@functools.partial(jax.jit, static_argnames=("cfg",))
def _plan(params, spawn, steps, key, cfg: PlannerConfig, replan_at, prefix):
    n, horizon = cfg.samples, steps.shape[1]
    key, k_futures = jax.random.split(key)
    # A re-plan replays the drive and the walk so far from the episode's start: the rollout
    # engine starts episodes only from their draw tables, not from a mid-episode state.
    before = jnp.arange(horizon) < replan_at
    walks = (jnp.where(before[None, None, :, None], steps[:, None],
                       uniform(k_futures, (2, cfg.futures, *steps.shape[1:])))
             if cfg.futures else steps[:, None])  # [2, K, horizon, PED_DRAWS]
    per_plan = walks.shape[1]
    spawn_nk = jnp.broadcast_to(spawn[:, None], (2, n * per_plan, spawn.shape[-1]))
    steps_nk = jnp.broadcast_to(walks[:, None], (2, n, *walks.shape[1:])).reshape(
        2, n * per_plan, *walks.shape[2:])
    plans_of = jax.vmap(jax.vmap(
        lambda d, a, t: jnp.where(before, prefix[d], segment_plan(d, a, t, horizon, replan_at)),
        in_axes=(None, 0, 0)))
    directions = jnp.arange(2)

    def scored(actions, durations):
        plans = jnp.repeat(plans_of(directions, actions, durations), per_plan, axis=1)
        acc = rollout_plans(plans, params, spawn_nk, steps_nk)
        ret = jnp.nan_to_num(acc["return"], neginf=-jnp.finfo(jnp.float32).max / 4)
        score = jnp.where(acc["goal"], ret, ret - MISSED_GOAL)
        return score.reshape(2, n, per_plan).mean(axis=-1)

    def iteration(carry, step_key):
        la, ld, _, best_a, best_d = carry
        ka, kd = jax.random.split(step_key)
        actions = jax.random.categorical(ka, la[:, None], shape=(2, n, cfg.segments))
        durations = jax.random.categorical(kd, ld[:, None], shape=(2, n, cfg.segments))
        actions, durations = actions.at[:, 0].set(best_a), durations.at[:, 0].set(best_d)
        score = scored(actions, durations)  # [2, n]; sample 0 is the best plan so far
        elite = jnp.argsort(-score, axis=1)[:, :cfg.elites]
        pick = lambda x: jnp.take_along_axis(x, elite[..., None], axis=1)  # noqa: E731
        # the elites' frequencies keep a 5% floor, so no choice dies out for good
        refit = lambda logits, x, size: jnp.log(  # noqa: E731
            cfg.smoothing * jax.nn.softmax(logits)
            + (1 - cfg.smoothing) * (0.95 * jax.nn.one_hot(x, size).mean(1) + 0.05 / size))
        top = elite[:, 0]
        rows = jnp.arange(2)
        return (refit(la, pick(actions), la.shape[-1]), refit(ld, pick(durations), ld.shape[-1]),
                score[rows, top], actions[rows, top], durations[rows, top]), None

    la = jnp.zeros((2, cfg.segments, 25))
    # durations start leaning to 0 (the piece skipped): most drives need few pieces
    ld = jnp.zeros((2, cfg.segments, cfg.max_duration + 1)).at[..., 0].set(2.0)
    none = jnp.zeros((2, cfg.segments), jnp.int32)  # straight ahead: the first incumbent
    start = (la, ld, jnp.full(2, -jnp.inf), none, none)
    (_, _, score, actions, durations), _ = jax.lax.scan(
        iteration, start, jax.random.split(key, cfg.iterations))
    return plans_of(directions, actions[:, None], durations[:, None])[:, 0], score


__all__ = ["PlannerConfig", "segment_plan", "plan_episode", "plan_closed_loop", "FULL_AHEAD",
           "MISSED_GOAL"]
