"""Greedy evaluation of a whole zoo on the same episodes, vmapped.

Every model meets the same pedestrians: episode e of direction d uses spawn draws and per-step
draws from tables fixed by the seed, whatever the car does and whichever pedestrian walks, so
ours and the published zoo — and one pedestrian and the next — are compared episode for episode
(common random numbers).

One rollout engine (``_rollout``, on ``jaxcross.learn.rollout``'s step, which the simulated
sessions share) serves everything: the outcome rates, the behaviour metrics, the dash records
of the adversarial check and, for the cross-evaluation (``jaxcross.learn.crosseval``), the
return under every reward variant. It takes its driver: a Q-network's greedy action
(``greedy``), or fixed action sequences (``planned``, through ``rollout_plans``: the plans of
``jaxcross.learn.planner``), so a plan is measured exactly as a model is.

Per model (``summarise``): ``goal_rate``, ``collision_rate``, ``timeout_rate``, ``mean_return``
(−inf after a reference collision), ``mean_return_no_collision``, ``steps_to_goal`` (mean over
goal episodes), ``mean_speed`` (px/step, mean over episodes), ``mean_heading_change`` (rad,
between consecutive moving steps), ``stopped_share`` (share of all steps the car stood still),
``stopped_share_encounter`` (the same over the steps the pedestrian was present and within
``ENCOUNTER_PX`` of the car, rect gap, at the start of the step), ``mean_speed_encounter``
(px/step over those steps), ``min_gap_px`` (mean over
episodes of the closest rect gap between car and present pedestrian after each step, 0 when
touching), ``direction_changes`` (mean per episode of moves whose direction differs from the
previous move's), ``goal_rate_by_direction``; with the adversarial check
(``jaxcross.learn.escape``) also
``dash_rate``, ``unavoidable_collision_rate`` and ``avoidable_collision_rate``. Driven through
the safety shield (``jaxcross.core.shield``, ``shield=True``), ``shielded_episode_rate`` is the
share of episodes in which the shield changed the network's action at least once and
``shielded_step_share`` the share of all steps it changed (both 0 without the shield).

The command line is ``python -m jaxcross.evaluate`` (``jaxcross/evaluate.py``).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec

from jaxcross.core.draws import uniform
from jaxcross.core.dynamics import PED_DRAWS
from jaxcross.core.env import RESET_DRAWS, initial_state_with_draws
from jaxcross.core.presets import (
    PEDESTRIANS,
    SUITE,
    make_params,
    with_pedestrian,
)
from jaxcross.core.types import (
    ACTION_MOVES,
    CAR_H,
    CAR_W,
    NOOP,
    PED_H,
    PED_W,
    EnvParams,
    stack_params,
)
from jaxcross.learn import rollout
from jaxcross.learn.escape import can_dart, unavoidable_collisions
from jaxcross.learn.sharding import gather, model_mesh, shard_models
from jaxcross.spec import BASE_NAME, BASE_THETA, FIXED_NAME

ENCOUNTER_PX = 100.0  # the pedestrian is "met" within this rect gap of the car
HORIZON = 641  # steps of the draw tables: the longest episode of either preset
GOOD_GOAL, GOOD_COLLISIONS = 0.9, 0.02  # the project's quality gate per variant


def episode_tables(seed: int, episodes: int, horizon: int = HORIZON):
    """The common random numbers: spawn draws [2, episodes, RESET_DRAWS] and per-step draws
    [2, episodes, horizon, PED_DRAWS], fixed by the seed."""
    k_spawn, k_steps = jax.random.split(jax.random.key(seed))
    spawn = uniform(k_spawn, (2, episodes, RESET_DRAWS))
    steps = uniform(k_steps, (2, episodes, horizon, PED_DRAWS))
    return spawn, steps


def rect_gap(car, ped):
    """Euclidean gap in px between the car rect (top-left ``car``, 60×30) and the pedestrian
    rect (top-left ``ped``, 16×25): 0 when they touch or overlap."""
    car = car.astype(ped.dtype)
    dx = jnp.maximum(jnp.maximum(ped[0] - (car[0] + CAR_W), car[0] - (ped[0] + PED_W)), 0.0)
    dy = jnp.maximum(jnp.maximum(ped[1] - (car[1] + CAR_H), car[1] - (ped[1] + PED_H)), 0.0)
    return jnp.sqrt(dx * dx + dy * dy)


def _initial_acc(dtype, variants: int | None):
    zero, izero = jnp.zeros((), dtype), jnp.zeros((), jnp.int32)
    acc = {"return": zero, "steps": izero, "goal": False, "collision": False, "timeout": False,
           "speed": izero, "turn": zero, "turns": izero, "stopped": izero,
           "encounter": izero, "encounter_stopped": izero, "encounter_speed": izero,
           "min_gap": jnp.asarray(jnp.inf, dtype),
           "direction_changes": izero, "last_direction": jnp.asarray(-1, jnp.int32),
           "dash": False, "dash_car": jnp.zeros(2, jnp.int32), "dash_ped": jnp.zeros(2, dtype),
           "dash_time": izero, "shielded": izero}
    if variants is not None:
        acc["variant_returns"] = jnp.zeros(variants, dtype)
    return jax.tree.map(jnp.asarray, acc)


class Episode(NamedTuple):
    """The carry of one evaluated episode."""

    play: rollout.Play
    acc: dict  # the per-episode accumulators (``_initial_acc``)


REFILL_EVERY = 8
"""Steps between the pool's refills (``_rollout``): a lane whose episode ended idles until the
next refill, and each refill draws every lane's fresh episode, so refilling every step would
double the work of a step."""


def _record(acc: dict, step: rollout.Step, shielded, variant_reward: Callable | None,
            variants) -> dict:
    """The per-episode accumulators (``_initial_acc``) after one ``rollout.play_step``: each
    counts only a live step (a held, ended episode adds nothing). ``shielded``: the safety
    shield changed the driver's action on this step."""
    state, walked, state2, info, live = (step.before, step.walked, step.after.state,
                                         step.info, step.live)
    taken = info["action"]
    move = jnp.asarray(ACTION_MOVES)[taken]
    moving = taken != NOOP
    turned = (1.0 - info["steering_term"]) * jnp.pi
    both_moving = moving & jnp.any(state.last_move != 0)
    heading = taken % 8
    changed = moving & (acc["last_direction"] >= 0) & (heading != acc["last_direction"])
    met = state.ped_present & (rect_gap(state.car, state.ped) <= ENCOUNTER_PX)
    gap = jnp.where(state.ped_present, rect_gap(state2.car, walked.ped), jnp.inf)
    dash = live & walked.go & ~state.ped_go
    count = lambda x: live & x  # noqa: E731
    new = {
        "return": acc["return"] + jnp.where(live, step.reward, 0.0),
        "steps": acc["steps"] + live,
        "goal": acc["goal"] | count(info["goal"]),
        "collision": acc["collision"] | count(info["collision"]),
        # a time-out ends the episode (truncated, or terminated in reference)
        "timeout": acc["timeout"] | count(info["timeout"] & ~info["goal"]
                                          & ~info["collision"]),
        "speed": acc["speed"] + jnp.where(live, jnp.max(jnp.abs(move)), 0),
        "turn": acc["turn"] + jnp.where(live & both_moving, turned, 0.0),
        "turns": acc["turns"] + count(both_moving),
        "stopped": acc["stopped"] + count(~moving),
        "encounter": acc["encounter"] + count(met),
        "encounter_stopped": acc["encounter_stopped"] + count(met & ~moving),
        "encounter_speed": acc["encounter_speed"] + jnp.where(
            live & met, jnp.max(jnp.abs(move)), 0),
        "min_gap": jnp.where(live, jnp.minimum(acc["min_gap"], gap), acc["min_gap"]),
        "direction_changes": acc["direction_changes"] + count(changed),
        "last_direction": jnp.where(live & moving, heading, acc["last_direction"]),
        "dash": acc["dash"] | dash,
        "dash_car": jnp.where(dash, state.car, acc["dash_car"]),
        "dash_ped": jnp.where(dash, state.ped, acc["dash_ped"]),
        "dash_time": jnp.where(dash, state.time, acc["dash_time"]),
        "shielded": acc["shielded"] + count(shielded),
    }
    if variant_reward is not None:
        terms = (info["speed_term"], info["position_term"], info["steering_term"])
        per_variant = variant_reward(variants, terms, collision=info["collision"],
                                     offroad=info["offroad"], goal=info["goal"],
                                     direction=state.direction)
        new["variant_returns"] = acc["variant_returns"] + jnp.where(
            live, per_variant, 0.0)
    return new


class Pool(NamedTuple):
    """The carry of ``_rollout``'s pool of lanes."""

    lane: Episode  # [lanes] the episode each lane plays
    index: jax.Array  # int32[lanes] its flat index
    active: jax.Array  # bool[lanes] the lane still plays an episode not yet recorded
    next: jax.Array  # int32: the first episode no lane has started
    out: dict  # [total] every episode's accumulators, written when it ends


def _rollout(act: Callable, params: EnvParams, spawn, steps, horizon: int,
             variant_reward: Callable | None = None, variants=None, lanes: int | None = None):
    """One driver on every episode of both directions; per-episode accumulators with leading
    axes [2, episodes]. ``act(play, episode)`` gives the action of each step from the episode's
    carry and its flat index (direction · episodes + episode), and whether the safety shield
    changed it. ``variant_reward(variants,
    terms, collision=, offroad=, goal=, direction=)`` (a static function) adds each step's
    reward under every variant of ``variants`` to ``variant_returns`` [2, episodes, V].

    The episodes run in a pool of ``lanes`` (default ``pool_lanes``): every
    ``REFILL_EVERY`` steps, each lane whose episode ended records it and starts the next
    episode not yet played. A batch of episodes in lockstep runs as long as its longest one
    (a time-out, 581 steps, against a mean of about 200), so a pool smaller than the episodes
    plays the same episodes, each exactly as alone, in fewer lane-steps."""
    n_variants = None
    if variant_reward is not None:
        n_variants = jax.tree.leaves(variants)[0].shape[0]
    episodes = spawn.shape[1]
    total = 2 * episodes
    spawn_flat = spawn.reshape(total, *spawn.shape[2:])
    steps_flat = steps.reshape(total, *steps.shape[2:])
    lanes = max(1, min(pool_lanes(episodes) if lanes is None else lanes, total))

    def begin(index) -> Episode:
        state = initial_state_with_draws(index // episodes, spawn_flat[index], params)
        return Episode(rollout.start(state), _initial_acc(state.ped.dtype, n_variants))

    def body(episode: Episode, index) -> Episode:
        play = episode.play
        draws = steps_flat[index, jnp.minimum(play.t, steps_flat.shape[1] - 1)]
        action, shielded = act(play, index)
        step = rollout.play_step(play, action, draws, params, stop=play.t >= horizon)
        return Episode(step.after, _record(episode.acc, step, shielded, variant_reward,
                                           variants))

    def refill(pool: Pool) -> Pool:
        lane = jax.lax.fori_loop(0, REFILL_EVERY, lambda _, e: jax.vmap(body)(e, pool.index),
                                 pool.lane)
        ended = pool.active & (lane.play.done | (lane.play.t >= horizon))
        slot = jnp.where(ended, pool.index, total)  # out of range: dropped
        out = jax.tree.map(lambda o, a: o.at[slot].set(a, mode="drop"), pool.out, lane.acc)
        after = pool.next + jnp.cumsum(ended) - 1
        start = ended & (after < total)
        index = jnp.where(start, after, pool.index)
        fresh = jax.vmap(begin)(index)
        pick = lambda f, c: jnp.where(start.reshape(-1, *([1] * (f.ndim - 1))), f, c)  # noqa: E731
        return Pool(jax.tree.map(pick, fresh, lane), index, jnp.where(ended, start, pool.active),
                    pool.next + jnp.sum(ended, dtype=jnp.int32), out)

    first = jnp.arange(lanes, dtype=jnp.int32)
    lane = jax.vmap(begin)(first)
    out = jax.tree.map(lambda x: jnp.broadcast_to(x[:1], (total, *x.shape[1:])), lane.acc)
    pool = Pool(lane, first, jnp.ones(lanes, bool), jnp.asarray(lanes, jnp.int32), out)
    done = jax.lax.while_loop(lambda p: jnp.any(p.active), refill, pool).out
    return jax.tree.map(lambda x: x.reshape(2, episodes, *x.shape[1:]), done)


def greedy(layers, shift, scale, shield: bool = False) -> Callable:
    """``_rollout``'s driver for a Q-network: its greedy valid action, shielded or not
    (``rollout.greedy_choice``)."""
    return lambda play, _: rollout.greedy_choice(layers, shift, scale, play.obs, shield)


def planned(plans: jax.Array) -> Callable:
    """``_rollout``'s driver for fixed action sequences ``plans`` [2, episodes, horizon]."""
    flat = plans.reshape(-1, plans.shape[-1])
    return lambda play, index: (flat[index, jnp.minimum(play.t, flat.shape[1] - 1)],
                                jnp.array(False))


@functools.partial(jax.jit, static_argnames=("mesh", "horizon", "variant_reward", "lanes",
                                             "shield"))
def _evaluate_batch(mesh, layers, shift, scale, params, spawn, steps, horizon: int,
                    variant_reward=None, variants=None, lanes=None, shield=False):
    """One compiled program per (mesh, batch shapes, horizon, variant reward, lanes, shield):
    reused by every call, whichever pedestrian the params carry.

    Each device plays its own models' episodes to their end (``shard_map``), with no
    collective: partitioned by XLA instead, the loop's condition (is any lane of any model
    still playing) was reduced across the devices every ``REFILL_EVERY`` steps, which with
    several processes is a round trip between them every 8 steps. ``check_vma`` is off: the
    pool's carry starts from values the same on every device (the lanes' first episodes) and
    becomes per-device in the loop, which the check would have cast by hand on every leaf."""
    def local(layers, params, shift, scale, spawn, steps, variants):
        rollout = lambda ls, p: _rollout(greedy(ls, shift, scale, shield), p, spawn,  # noqa: E731
                                         steps, horizon, variant_reward, variants, lanes)
        return jax.vmap(rollout)(layers, params)

    models, whole = PartitionSpec(*mesh.axis_names), PartitionSpec()
    return jax.shard_map(local, mesh=mesh, out_specs=models, check_vma=False,
                         in_specs=(models, models, whole, whole, whole, whole, whole))(
        layers, params, shift, scale, spawn, steps, variants)


@functools.partial(jax.jit, static_argnames=("variant_reward",))
def rollout_plans(plans, params: EnvParams, spawn, steps, variant_reward=None, variants=None):
    """Per-episode accumulators [2, episodes] of fixed action sequences ``plans`` [2, episodes,
    horizon] driven in ``params`` (one model's) on the draw tables ``spawn``, ``steps``
    (``episode_tables``): what the evaluation records of a greedy model, for any driver."""
    return _rollout(planned(plans), params, spawn, steps, plans.shape[-1], variant_reward,
                    variants)


def _pad_rows(x: np.ndarray, *, start: int, stop: int, size: int) -> np.ndarray:
    """Rows start:stop of host array x, padded to ``size`` rows by repeating the last (one
    compile of the evaluation for every batch of models)."""
    return np.concatenate([x[start:stop]] + [x[stop - 1:stop]] * (size - (stop - start)))


def rollout_layers(layers, shift, scale, params: EnvParams, *, episodes: int = 1000,
                   seed: int = 0, horizon: int = HORIZON, models_per_batch: int = 16,
                   variant_reward: Callable | None = None, variants=None,
                   lanes: int | None = None, shield: bool = False) -> dict:
    """Per-episode accumulators of stacked models (every array with a leading model axis)
    played greedily in stacked ``params`` (through the safety shield with ``shield``): numpy
    arrays [models, 2, episodes, ...]. Models go
    through in batches (rounded to a multiple of the device count, the model axis sharded
    across devices) to bound memory; each model's episodes in a pool of ``lanes``
    (``_rollout``)."""
    mesh = model_mesh()
    devices = mesh.devices.size
    size = -(-models_per_batch // devices) * devices
    # The unsharded inputs go in as host arrays, which every process holds whole (a
    # process-local device array cannot join a computation spanning several processes).
    spawn, steps = jax.device_get(episode_tables(seed, episodes, horizon))
    shift, scale = np.asarray(shift), np.asarray(scale)
    # Batches are cut from host copies, made once: slicing a device array compiles a program
    # per shape and bound.
    layers, params = jax.device_get((layers, params))
    n = layers[0][0].shape[0]
    parts = []
    for start in range(0, n, size):
        stop = min(n, start + size)
        take = functools.partial(_pad_rows, start=start, stop=stop, size=size)
        batch_layers = shard_models([(take(w), take(b)) for w, b in layers], mesh)
        batch_params = shard_models(jax.tree.map(take, params), mesh)
        acc = gather(_evaluate_batch(mesh, batch_layers, shift, scale, batch_params, spawn,
                                     steps, horizon, variant_reward, variants, lanes, shield))
        parts.append(jax.tree.map(lambda x, k=stop - start: np.asarray(x[:k]), acc))
    return jax.tree.map(lambda *xs: np.concatenate(xs), *parts)


def pool_lanes(episodes: int) -> int:
    """The pool's lanes for ``episodes`` per direction: an eighth of both directions' episodes,
    at least 64. Fewer lanes idle less on episodes that ended but take more sequential steps;
    16 models × 1,000 episodes per direction took 3.2 s at an eighth against 3.5 s at a
    quarter, 3.4 s at a sixteenth and 7.7 s all at once (refills every 8 steps; 4.0 s at 16)."""
    return max(64, 2 * episodes // 8)


def _ratio(num, den) -> float:
    return float(num / den) if den > 0 else float("nan")


def summarise(acc, *, time_limit=None) -> dict[str, float]:
    """One model's metrics from its per-episode accumulators [2, episodes]; with ``time_limit``
    (its params' per-direction limit) also the adversarial check of every collision."""
    a = jax.tree.map(np.asarray, acc)
    goal, collision = a["goal"], a["collision"]
    steps = np.maximum(a["steps"], 1)
    met = np.isfinite(a["min_gap"])
    out = {
        "episodes": int(goal.size),
        "goal_rate": float(goal.mean()),
        "collision_rate": float(collision.mean()),
        "timeout_rate": float(a["timeout"].mean()),
        "mean_return": float(np.mean(a["return"])),  # −inf after a reference collision
        "mean_return_no_collision": (float(np.mean(a["return"][~collision]))
                                     if (~collision).any() else float("nan")),
        "steps_to_goal": float(a["steps"][goal].mean()) if goal.any() else float("nan"),
        "mean_speed": float((a["speed"] / steps).mean()),
        "mean_heading_change": float(a["turn"].sum() / max(1, a["turns"].sum())),
        "stopped_share": _ratio(a["stopped"].sum(), a["steps"].sum()),
        "stopped_share_encounter": _ratio(a["encounter_stopped"].sum(), a["encounter"].sum()),
        "mean_speed_encounter": _ratio(a["encounter_speed"].sum(), a["encounter"].sum()),
        "min_gap_px": float(a["min_gap"][met].mean()) if met.any() else float("nan"),
        "direction_changes": float(a["direction_changes"].mean()),
        "goal_rate_by_direction": [float(x) for x in goal.mean(axis=1)],
        "shielded_episode_rate": float((a["shielded"] > 0).mean()),
        "shielded_step_share": _ratio(a["shielded"].sum(), a["steps"].sum()),
    }
    if time_limit is not None:
        unavoidable = unavoidable_collisions(a, time_limit)
        out["dash_rate"] = float(a["dash"].mean())
        out["unavoidable_collision_rate"] = float(unavoidable.mean())
        out["avoidable_collision_rate"] = float((collision & ~unavoidable).mean())
    return out


def evaluate_layers(layers, shift, scale, params: EnvParams, *, episodes: int = 1000,
                    seed: int = 0, horizon: int = HORIZON, models_per_batch: int = 16,
                    dash_check: bool | None = None, shield: bool = False):
    """Evaluate stacked models (every array with a leading model axis) greedily in stacked
    ``params``, through the safety shield with ``shield``; returns one metrics dict per model
    (see the module docstring). ``dash_check``: run the adversarial check of every collision
    (default: where the pedestrian may dart)."""
    acc = rollout_layers(layers, shift, scale, params, episodes=episodes, seed=seed,
                         horizon=horizon, models_per_batch=models_per_batch, shield=shield)
    check = can_dart(params) if dash_check is None else np.full(len(acc["goal"]), dash_check)
    limits = np.asarray(params.time_limit)
    return [summarise(jax.tree.map(lambda x, i=i: x[i], acc),
                      time_limit=limits[i] if check[i] else None)
            for i in range(len(acc["goal"]))]


def params_with_pedestrian(params: EnvParams, pedestrian: str) -> EnvParams:
    """Stacked ``params`` (leading model axis) with the named pedestrian of
    ``presets.PEDESTRIANS`` applied to every model."""
    return jax.vmap(lambda p: with_pedestrian(p, pedestrian))(params)


def evaluate_suite(layers, shift, scale, params: EnvParams, pedestrians: Sequence[str], *,
                   episodes: int = 1000, seed: int = 0, horizon: int = HORIZON,
                   models_per_batch: int = 16, shield: bool = False) -> dict[str, list[dict]]:
    """Metrics per model for each named pedestrian (applied with ``with_pedestrian`` to every
    model's stacked ``params``), all on the same draw tables: {pedestrian: [metrics, ...]}.
    The darting pedestrian gets the adversarial check."""
    return {name: evaluate_layers(layers, shift, scale, params_with_pedestrian(params, name),
                                  episodes=episodes, seed=seed, horizon=horizon,
                                  models_per_batch=models_per_batch, shield=shield)
            for name in pedestrians}


def params_for_models(models: Sequence, preset: str, pedestrian: str | None = None,
                      **observation: bool) -> EnvParams:
    """Stacked env params for zoo models (``jaxcross.zoo.ModelInfo``), by reward kind and θ,
    with the preset's own pedestrian or a named one, and the observation flags of
    ``make_params`` (``Zoo.observation``)."""
    rows = []
    for m in models:
        if m.reward == "fixed":
            rows.append(make_params(preset, BASE_THETA, reward="fixed", pedestrian=pedestrian,
                                    **observation))
        else:
            theta = m.theta if m.theta is not None else BASE_THETA  # make_params checks θ
            rows.append(make_params(preset, theta, reward="shaped", pedestrian=pedestrian,
                                    **observation))
    return stack_params(rows)


def stacked_layers(weights) -> list[tuple[jax.Array, jax.Array]]:
    """Zoo tensors (``layer{i}.weight`` [M, out, in], ``layer{i}.bias`` [M, out]) as the
    [(weight, bias)] list of JAX arrays that ``evaluate_layers`` drives with."""
    count = sum(k.endswith(".weight") for k in weights)
    return [(jnp.asarray(weights[f"layer{i}.weight"]), jnp.asarray(weights[f"layer{i}.bias"]))
            for i in range(count)]


def zoo_layers(zoo):
    """A loaded zoo's stacked layers, input shift and scale as JAX arrays."""
    layers = stacked_layers(zoo.weights)
    shift = jnp.asarray(zoo.network.get("input_shift", np.zeros(14)), jnp.float32)
    scale = jnp.asarray(zoo.network.get("input_scale", np.ones(14)), jnp.float32)
    return layers, shift, scale


def evaluate_zoo(zoo, preset: str, *, episodes: int = 1000, seed: int = 0,
                 pedestrian: str | None = None, shield: bool = False) -> dict[str, dict]:
    """Metrics per model name for a loaded ``jaxcross.zoo.Zoo``."""
    layers, shift, scale = zoo_layers(zoo)
    params = params_for_models(zoo.models, preset, pedestrian, **zoo.observation)
    results = evaluate_layers(layers, shift, scale, params, episodes=episodes, seed=seed,
                              shield=shield)
    return {m.name: r for m, r in zip(zoo.models, results, strict=True)}


def evaluate_zoo_suite(zoo, preset: str, pedestrians: Sequence[str], *, episodes: int = 1000,
                       seed: int = 0, shield: bool = False) -> dict[str, dict[str, dict]]:
    """{pedestrian: {model name: metrics}} for a loaded zoo (``evaluate_suite``)."""
    layers, shift, scale = zoo_layers(zoo)
    params = params_for_models(zoo.models, preset, **zoo.observation)
    suite = evaluate_suite(layers, shift, scale, params, pedestrians, episodes=episodes,
                           seed=seed, shield=shield)
    return {ped: {m.name: r for m, r in zip(zoo.models, rows, strict=True)}
            for ped, rows in suite.items()}


def parse_pedestrians(text: str) -> list[str]:
    """"suite" (``presets.SUITE``), a name of ``presets.PEDESTRIANS``, or a comma list of
    either, e.g. "suite,darts"; duplicates dropped, order kept."""
    names: list[str] = []
    for part in (p.strip() for p in text.split(",")):
        expanded = SUITE if part == "suite" else (part,)
        for name in expanded:
            if name not in PEDESTRIANS:
                raise ValueError(f"unknown pedestrian {name!r}; choose 'suite' or one of "
                                 f"{', '.join(PEDESTRIANS)}")
            if name not in names:
                names.append(name)
    return names


def quality_gate(metrics: dict) -> bool:
    """≥ 90% goal and ≤ 2% collisions (avoidable ones where the adversarial check ran)."""
    collisions = metrics.get("avoidable_collision_rate", metrics["collision_rate"])
    return metrics["goal_rate"] >= GOOD_GOAL and collisions <= GOOD_COLLISIONS


def suite_summary(name: str, by_model: dict[str, dict], models: Sequence) -> str:
    """One line for a pedestrian: the variants' mean outcome rates, how many pass the quality
    gate, and the fixed and base models' rates."""
    shaped = [by_model[m.name] for m in models if m.reward == "shaped"]
    mean = lambda k: float(np.mean([r[k] for r in shaped])) if shaped else float("nan")  # noqa: E731
    text = (f"{name:>16}  variants: goal {mean('goal_rate'):6.1%}  collision "
            f"{mean('collision_rate'):6.1%}  timeout {mean('timeout_rate'):6.1%}")
    if shaped and "unavoidable_collision_rate" in shaped[0]:
        text += f" (unavoidable {mean('unavoidable_collision_rate'):.1%})"
    text += f"  gate {sum(quality_gate(r) for r in shaped)}/{len(shaped)}"
    for label in (FIXED_NAME, BASE_NAME):
        if label in by_model:
            r = by_model[label]
            text += f" | {label} goal {r['goal_rate']:.1%} coll {r['collision_rate']:.1%}"
    return text
