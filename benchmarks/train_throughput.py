"""Trainer throughput on this machine; prints JSON.

For each phase of the default ``python train.py`` — phase 1: base + fixed, per-model DQNs;
phase 2: the 125 variants and the fixed head as heads of multi-head groups on relabelled
transitions — compile time, env steps/s and gradient updates/s (phase 2: head-updates, one per
head per gradient step, each on its own reward) of the real jitted chunk function, timed after
learning has started. For phase 1 also the update step alone (vmapped over the models) in
GFLOP/s — FLOPs counted by XLA's cost analysis of the compiled update — against a batched
matmul of the network's shapes (``[models, batch, width] @ [models, width, width]``) measured
in the same run; peak RSS; the phases' estimated training time (without selections and
evaluation).

    python benchmarks/train_throughput.py [--chunks 4] [--seeds-per-variant 1] [--successor]

``--seeds-per-variant N`` trains 125·N variant heads in phase 2 (more heads per group on the
same devices): the slope of phase 2's chunk time in heads per group, which the multi-host
scaling table in the README extrapolates from. ``--successor`` times phase 2 as
``--finetune-successor true`` trains it (a successor-feature net per group).
"""

from __future__ import annotations

import argparse
import json
import resource
import time

from jaxcross.learn.config import TrainConfig, use_all_cores

use_all_cores()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from jaxcross.learn import dqn, pipeline, relabel, sharding, trainer  # noqa: E402


def _time(fn, *args, repeats: int = 3) -> float:
    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
    return best


def _timed_chunks(chunk, state, params, lc: trainer.LearnerConfig, chunks: int):
    """Compile ``chunk``, run it until learning has started (the buffers hold
    ``learning_starts`` transitions), then time ``chunks`` more calls. Returns the state, the
    compile seconds and the timed seconds."""
    t = time.perf_counter()
    compiled = chunk.lower(state, params).compile()
    compile_s = time.perf_counter() - t
    per_chunk = lc.chunk_iterations * lc.envs_per_model
    for _ in range(-(-lc.learning_starts // per_chunk) + 1):
        state = compiled(state, params)
    jax.block_until_ready(state)
    t = time.perf_counter()
    for _ in range(chunks):
        state = compiled(state, params)
    jax.block_until_ready(state)
    return state, compile_s, time.perf_counter() - t


def base_throughput(cfg: TrainConfig, chunks: int) -> dict:
    """Phase 1's chunk (base + fixed, per-model DQNs) and its update step's GFLOP/s."""
    base, _ = pipeline.phase_models(cfg)
    specs = pipeline._padded(base)
    lc = cfg.base_learner
    mesh = sharding.model_mesh()
    params = sharding.shard_models(pipeline._params(specs, cfg), mesh)
    models = sharding.shard_models(
        trainer.init_models(pipeline._keys(cfg.seed, 1, specs), params, lc), mesh)
    models, compile_s, seconds = _timed_chunks(trainer.make_chunk(lc, mesh), models, params,
                                               lc, chunks)
    iterations = chunks * lc.chunk_iterations
    n = len(specs)
    return {
        "models": n,
        "compile_s": round(compile_s, 2),
        "env_steps_per_s": round(n * lc.envs_per_model * iterations / seconds),
        "updates_per_s": round(n * lc.updates_per_iteration * iterations / seconds),
        "seconds_per_iteration": seconds / iterations,
        **update_flops(lc, models, n),
    }


def finetune_throughput(cfg: TrainConfig, chunks: int) -> dict:
    """Phase 2's chunk: head-updates and env steps per second once learning has started."""
    _, variants = pipeline.phase_models(cfg)
    specs = [*variants, pipeline.ModelSpec(pipeline.FIXED_HEAD, "fixed", (0, 0, 0))]
    lc = cfg.finetune_learner
    base = dqn.init_network(jax.random.key(0), cfg.hidden)
    groups, params, _ = pipeline.head_groups(cfg, lc, specs, base)
    mesh = sharding.model_mesh()
    groups, params = sharding.shard_models(groups, mesh), sharding.shard_models(params, mesh)
    _, compile_s, seconds = _timed_chunks(relabel.make_chunk(lc, mesh), groups, params, lc,
                                          chunks)
    iterations = chunks * lc.chunk_iterations
    n_groups, heads = params.time_limit.shape[:2]
    return {
        "groups": int(n_groups), "heads_per_group": int(heads),
        "compile_s": round(compile_s, 2),
        "env_steps_per_s": round(n_groups * lc.envs_per_model * iterations / seconds),
        "head_updates_per_s": round(
            n_groups * heads * lc.updates_per_iteration * iterations / seconds),
        "seconds_per_iteration": seconds / iterations,
    }


def update_flops(lc: trainer.LearnerConfig, models, n: int) -> dict:
    """GFLOP/s of the update step alone, against a batched matmul of the same shapes."""
    apply = dqn.QNetwork(tuple(lc.hidden)).apply
    tx = trainer.make_optimizer(lc)
    key = jax.random.key(0)
    obs = jax.random.uniform(key, (n, lc.batch_size, 14)) * 400.0
    batch = dqn.Batch(obs, jnp.zeros((n, lc.batch_size), jnp.int32),
                      jnp.zeros((n, lc.batch_size)), obs, jnp.zeros((n, lc.batch_size), bool))

    def update(online, target, opt_state, b):
        grads, _ = jax.grad(dqn.dqn_loss, has_aux=True)(online, target, apply, b, lc.gamma,
                                                        lc.double_dqn)
        delta, opt_state = tx.update(grads, opt_state, online)
        return jax.tree.map(lambda p, d: p + d, online, delta), opt_state

    vupdate = jax.jit(jax.vmap(update))
    args = (models.online, models.target, models.opt_state, batch)
    compiled = vupdate.lower(*args).compile()
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    flops = float(cost.get("flops", 0.0))
    update_s = _time(compiled, *args)

    width = max(lc.hidden)
    a = jax.random.normal(key, (n, lc.batch_size, width))
    w = jax.random.normal(key, (n, width, width))
    matmul = jax.jit(lambda a, w: jnp.einsum("mbi,mio->mbo", a, w))
    matmul_s = _time(matmul, a, w)
    matmul_gflops = 2 * n * lc.batch_size * width * width / matmul_s / 1e9
    update_gflops = flops / update_s / 1e9
    return {
        "update_flops": flops,
        "update_gflops_per_s": round(update_gflops, 2),
        "matmul_gflops_per_s": round(matmul_gflops, 2),
        "update_vs_matmul": round(update_gflops / matmul_gflops, 3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--chunks", type=int, default=4, help="timed chunks per phase")
    parser.add_argument("--seeds-per-variant", type=int, default=1,
                        help="phase 2's variant heads are 125 times this")
    parser.add_argument("--successor", action="store_true",
                        help="phase 2 as --finetune-successor true trains it")
    args = parser.parse_args()
    cfg = TrainConfig(seeds_per_variant=args.seeds_per_variant)
    if args.successor:
        cfg = cfg.replaced({"finetune.successor": True})
    out = {"devices": len(jax.devices()), "platform": jax.devices()[0].platform}
    out["base"] = base_throughput(cfg, args.chunks)
    out["finetune"] = finetune_throughput(cfg, args.chunks)
    out["peak_rss_gib"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 2)
    lc_base, lc_ft = cfg.base_learner, cfg.finetune_learner
    out["estimated_training_s"] = round(
        out["base"]["seconds_per_iteration"] * lc_base.iterations
        + out["finetune"]["seconds_per_iteration"] * lc_ft.iterations, 1)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
