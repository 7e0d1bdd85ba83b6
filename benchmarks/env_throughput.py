"""Masked env steps per second of the pure-JAX core, vmapped over N envs; prints JSON.

For each preset (paper, reference) and N in 1, 256, 4096, 16384: one jitted program runs T steps
(a ``lax.fori_loop`` with a traced trip count, so one compile serves every T) of a vmapped
``jaxcross.step_auto_with_draws`` with uniform random action ids (masked ones are the core's
no-op; the mask is computed every step) and bulk uniform draws, ``jax.random.uniform(k, (N, 4))``.
The compile is timed on its own (``jit(f).lower(...).compile()``); T is then calibrated so one
run takes about ``--seconds``, and after a warm-up run ``--runs`` timed runs give best and median
steps/s. ``"no_rng"`` repeats the measurement with actions and draws read from a pool made
beforehand (env step cost without the random-number generation).

The original simulator steps 5,000–5,600 times a second with its mask (one process); the goal is
≥ 5.5 M steps/s at 16,384 envs in the paper preset on a 2-core CPU.

    python benchmarks/env_throughput.py [--envs 1 256 4096 16384] [--seconds 1.5] [--runs 3]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxcross
from jaxcross.core.env import AUTO_RESET_DRAWS

ORIGINAL_STEPS_PER_S = 5_500  # the original simulator with its mask, one process
POOL = 64  # pre-drawn steps of actions and draws for the no-RNG measurement


def make_runner(params, num_envs: int, rng: bool):
    """run(key, states, pool, steps) -> (states, reward checksum) after ``steps`` env steps."""
    step = jax.vmap(jaxcross.step_auto_with_draws, in_axes=(0, 0, 0, None))

    def run(key, states, pool, steps):
        pool_actions, pool_draws = pool

        def body(t, carry):
            key, states, total = carry
            if rng:
                key, k_action, k_draw = jax.random.split(key, 3)
                actions = jax.random.randint(k_action, (num_envs,), 0, jaxcross.NUM_ACTIONS)
                draws = jax.random.uniform(k_draw, (num_envs, AUTO_RESET_DRAWS))
            else:
                actions, draws = pool_actions[t % POOL], pool_draws[t % POOL]
            _, states, reward, *_ = step(states, actions, draws, params)
            return key, states, total + jnp.sum(reward)

        _, states, total = jax.lax.fori_loop(0, steps, body, (key, states, jnp.zeros(())))
        return states, total

    return run


def measure(preset: str, num_envs: int, rng: bool, seconds: float, runs: int) -> dict:
    params = jaxcross.make_params(preset)
    key = jax.random.key(0)
    _, states = jax.jit(jax.vmap(jaxcross.reset, in_axes=(0, None)))(
        jax.random.split(key, num_envs), params)
    k_pool_a, k_pool_d = jax.random.split(jax.random.key(1))
    pool = (jax.random.randint(k_pool_a, (POOL, num_envs), 0, jaxcross.NUM_ACTIONS),
            jax.random.uniform(k_pool_d, (POOL, num_envs, AUTO_RESET_DRAWS)))
    run = make_runner(params, num_envs, rng)

    t0 = time.perf_counter()
    compiled = jax.jit(run).lower(key, states, pool, jnp.int32(1)).compile()
    compile_s = time.perf_counter() - t0

    def timed(steps: int) -> float:
        t = time.perf_counter()
        jax.block_until_ready(compiled(key, states, pool, jnp.int32(steps)))
        return time.perf_counter() - t

    timed(8)  # warm-up
    probe = 8
    while (elapsed := timed(probe)) < 0.2:  # calibrate T for ~`seconds` per run
        probe *= 4
    steps = max(8, int(probe * seconds / elapsed))
    timed(steps)  # warm-up at the measured size
    rates = [num_envs * steps / timed(steps) for _ in range(runs)]
    return {
        "compile_s": round(compile_s, 3),
        "T": steps,
        "runs": runs,
        "best_steps_per_s": round(max(rates)),
        "median_steps_per_s": round(statistics.median(rates)),
        "speedup_vs_original": round(statistics.median(rates) / ORIGINAL_STEPS_PER_S, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 256, 4096, 16384])
    parser.add_argument("--presets", nargs="+", default=["paper", "reference"])
    parser.add_argument("--seconds", type=float, default=1.5, help="target seconds per run")
    parser.add_argument("--runs", type=int, default=3, help="timed runs after the warm-up")
    parser.add_argument("--no-rng", action=argparse.BooleanOptionalAction, default=True,
                        help="also measure with pre-drawn actions and draws")
    args = parser.parse_args()

    results: dict = {
        "device": str(jax.devices()[0]),
        "platform": jax.default_backend(),
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
        "jax": jax.__version__,
        "dtype": str(jnp.result_type(float)),
        "original_steps_per_s": ORIGINAL_STEPS_PER_S,
        "presets": {},
    }
    for preset in args.presets:
        per_n = {}
        for n in args.envs:
            entry = {"rng": measure(preset, n, True, args.seconds, args.runs)}
            if args.no_rng:
                entry["no_rng"] = measure(preset, n, False, args.seconds, args.runs)
            per_n[str(n)] = entry
        results["presets"][preset] = per_n
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    np.set_printoptions(suppress=True)
    main()
