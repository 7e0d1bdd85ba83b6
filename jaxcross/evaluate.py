"""Greedy evaluation of a whole zoo on the same episodes, vmapped.

Every model meets the same pedestrians: episode e of direction d uses spawn draws and per-step
draws from tables fixed by the seed, whatever the car does, so ours and the published zoo are
compared episode for episode.

    python -m jaxcross.evaluate ZOO --preset paper --episodes 1000 --json OUT.json
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxcross import dqn
from jaxcross.dynamics import PED_DRAWS, pedestrian_step
from jaxcross.env import RESET_DRAWS, advance, initial_state_with_draws, observe
from jaxcross.presets import PRESETS, make_params, theta_to_exponent
from jaxcross.types import ACTION_MOVES, EnvParams, stack_params


def mlp_q(layers, shift, scale, features):
    """Q-values of one model in zoo layout: layers [(W[out, in], b[out]), ...], ReLU between."""
    x = (features - shift) * scale
    for i, (w, b) in enumerate(layers):
        x = x @ w.T + b
        if i < len(layers) - 1:
            x = jax.nn.relu(x)
    return x


def _episode_tables(key, episodes: int, horizon: int):
    k_spawn, k_steps = jax.random.split(key)
    spawn = jax.random.uniform(k_spawn, (2, episodes, RESET_DRAWS))
    steps = jax.random.uniform(k_steps, (2, episodes, horizon, PED_DRAWS))
    return spawn, steps


def _rollout(layers, shift, scale, params: EnvParams, spawn, steps, horizon: int):
    """One model, one direction, one episode: greedy play; returns per-episode outcomes."""

    def run(direction, spawn_draws, step_draws):
        state = initial_state_with_draws(direction, spawn_draws, params)

        def body(carry):
            t, state, obs, done, acc = carry
            draw = step_draws[t]
            q = mlp_q(layers, shift, scale, obs.features)
            action = dqn.masked_argmax(q, obs.action_mask)
            walked = pedestrian_step(state, draw, params)
            obs2, state2, reward, term, trunc, info = advance(state, action, walked, params)
            live = ~done
            move = jnp.asarray(ACTION_MOVES)[info["action"]]
            turned = (1.0 - info["steering_term"]) * jnp.pi
            both_moving = jnp.any(move != 0) & jnp.any(state.last_move != 0)
            acc = {
                "return": acc["return"] + jnp.where(live, reward, 0.0),
                "steps": acc["steps"] + live,
                "goal": acc["goal"] | (live & info["goal"]),
                "collision": acc["collision"] | (live & info["collision"]),
                # a time-out ends the episode (truncated, or terminated in reference)
                "timeout": acc["timeout"] | (live & info["timeout"] & ~info["goal"]
                                             & ~info["collision"]),
                "speed": acc["speed"] + jnp.where(live, jnp.max(jnp.abs(move)), 0),
                "turn": acc["turn"] + jnp.where(live & both_moving, turned, 0.0),
                "turns": acc["turns"] + (live & both_moving),
            }
            keep = lambda new, old: jax.tree.map(lambda a, b: jnp.where(live, a, b), new, old)  # noqa: E731
            return t + 1, keep(state2, state), keep(obs2, obs), done | term | trunc, acc

        zero = jnp.zeros((), jnp.float32)
        acc = {"return": zero, "steps": jnp.zeros((), jnp.int32), "goal": False,
               "collision": False, "timeout": False, "speed": jnp.zeros((), jnp.int32),
               "turn": zero, "turns": jnp.zeros((), jnp.int32)}
        acc = jax.tree.map(jnp.asarray, acc)
        carry = (jnp.zeros((), jnp.int32), state, observe(state), jnp.array(False), acc)
        running = lambda c: (c[0] < horizon) & ~c[3]  # noqa: E731
        return jax.lax.while_loop(running, body, carry)[4]

    per_episode = jax.vmap(run, in_axes=(None, 0, 0))
    return jax.vmap(per_episode, in_axes=(0, 0, 0))(jnp.arange(2), spawn, steps)


def _summarise(acc) -> dict[str, float]:
    a = jax.tree.map(np.asarray, acc)
    goal = a["goal"]
    steps = np.maximum(a["steps"], 1)
    return {
        "episodes": int(goal.size),
        "goal_rate": float(goal.mean()),
        "collision_rate": float(a["collision"].mean()),
        "timeout_rate": float(a["timeout"].mean()),
        "mean_return": float(np.mean(a["return"])),  # −inf after a reference collision
        "mean_return_no_collision": (float(np.mean(a["return"][~a["collision"]]))
                                     if (~a["collision"]).any() else float("nan")),
        "steps_to_goal": float(a["steps"][goal].mean()) if goal.any() else float("nan"),
        "mean_speed": float((a["speed"] / steps).mean()),
        "mean_heading_change": float(a["turn"].sum() / max(1, a["turns"].sum())),
        "goal_rate_by_direction": [float(x) for x in goal.mean(axis=1)],
    }


def _pad_rows(x, *, start: int, stop: int, size: int):
    """Rows start:stop of x, padded to ``size`` rows by repeating the last (one compile for
    every batch of models)."""
    rows = x[start:stop]
    return jnp.concatenate([rows] + [x[stop - 1:stop]] * (size - (stop - start)))


@functools.partial(jax.jit, static_argnames="horizon")
def _evaluate_batch(layers, shift, scale, params, spawn, steps, horizon: int):
    """One compiled program per (batch shapes, horizon): reused by every call."""
    rollout = lambda ls, p: _rollout(ls, shift, scale, p, spawn, steps, horizon)  # noqa: E731
    return jax.vmap(rollout)(layers, params)


def evaluate_layers(layers, shift, scale, params: EnvParams, *, episodes: int = 1000,
                    seed: int = 0, horizon: int = 641, models_per_batch: int = 16):
    """Evaluate stacked models (every array with a leading model axis) greedily in stacked
    ``params``; returns one metrics dict per model. Models go through in batches (rounded to a
    multiple of the device count, the model axis sharded across devices) to bound memory."""
    from jaxcross.trainer import model_mesh, shard_models

    mesh = model_mesh()
    devices = mesh.devices.size
    size = -(-models_per_batch // devices) * devices
    spawn, steps = _episode_tables(jax.random.key(seed), episodes, horizon)
    n = layers[0][0].shape[0]
    results = []
    for start in range(0, n, size):
        stop = min(n, start + size)
        take = functools.partial(_pad_rows, start=start, stop=stop, size=size)
        batch_layers = shard_models([(take(w), take(b)) for w, b in layers], mesh)
        batch_params = shard_models(jax.tree.map(take, params), mesh)
        acc = jax.device_get(_evaluate_batch(batch_layers, shift, scale, batch_params, spawn,
                                             steps, horizon))
        for i in range(stop - start):
            results.append(_summarise(jax.tree.map(lambda x, i=i: x[i], acc)))
    return results


def selection_score(metrics: dict, collision_value: float) -> float:
    """A model's greedy quality under its own reward, for keeping the best weights: the mean
    return; where a reference collision made it −∞, collisions count as ``collision_value``
    (the learner's finite floor), so the score ranks snapshots the way the learner does."""
    if np.isfinite(metrics["mean_return"]):
        return metrics["mean_return"]
    rate = metrics["collision_rate"]
    safe = metrics["mean_return_no_collision"]
    safe = collision_value if not np.isfinite(safe) else safe
    return (1.0 - rate) * safe + rate * collision_value


def params_for_models(models: Sequence, preset: str) -> EnvParams:
    """Stacked env params for zoo models (``jaxcross.zoo.ModelInfo``), by reward kind and θ."""
    rows = []
    for m in models:
        if m.reward == "fixed":
            rows.append(make_params(preset, (0, 0, 0), reward="fixed"))
        else:
            theta = m.theta if m.theta is not None else (0, 0, 0)
            theta_to_exponent(np.asarray(theta))  # validates
            rows.append(make_params(preset, theta, reward="shaped"))
    return stack_params(rows)


def evaluate_zoo(zoo, preset: str, *, episodes: int = 1000, seed: int = 0) -> dict[str, dict]:
    """Metrics per model name for a loaded ``jaxcross.zoo.Zoo``."""
    count = sum(k.endswith(".weight") for k in zoo.weights)
    layers = [(jnp.asarray(zoo.weights[f"layer{i}.weight"]),
               jnp.asarray(zoo.weights[f"layer{i}.bias"])) for i in range(count)]
    shift = jnp.asarray(zoo.network.get("input_shift", np.zeros(14)), jnp.float32)
    scale = jnp.asarray(zoo.network.get("input_scale", np.ones(14)), jnp.float32)
    params = params_for_models(zoo.models, preset)
    results = evaluate_layers(layers, shift, scale, params, episodes=episodes, seed=seed)
    return {m.name: r for m, r in zip(zoo.models, results, strict=True)}


def strict_json(value):
    """Non-finite floats as the strings "inf", "-inf", "nan" (the zoo manifest's convention),
    so the file is strict JSON."""
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [strict_json(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return str(value)
    return value


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m jaxcross.evaluate", description=__doc__)
    parser.add_argument("zoo", help="a run folder, or a .safetensors file with its JSON beside it")
    parser.add_argument("--preset", default="paper", choices=PRESETS)
    parser.add_argument("--episodes", type=int, default=1000, help="episodes per direction")
    parser.add_argument("--seed", type=int, default=0, help="seed of the episode tables")
    parser.add_argument("--json", type=Path, help="write the metrics here")
    args = parser.parse_args(argv)
    from jaxcross.zoo import ZooError, load

    if args.episodes < 1:
        parser.error("--episodes must be at least 1")
    try:
        zoo = load(args.zoo)
    except ZooError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    results = evaluate_zoo(zoo, args.preset, episodes=args.episodes, seed=args.seed)
    for name, r in results.items():
        print(f"{name:>16}  goal {r['goal_rate']:6.1%}  collision {r['collision_rate']:6.1%}  "
              f"timeout {r['timeout_rate']:6.1%}  return {r['mean_return']:10.2f}  "
              f"speed {r['mean_speed']:.2f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        out = {"zoo": str(args.zoo), "preset": args.preset, "episodes_per_direction": args.episodes,
               "seed": args.seed, "models": results}
        args.json.write_text(json.dumps(strict_json(out), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
