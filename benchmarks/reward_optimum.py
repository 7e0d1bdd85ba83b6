"""What each θ's reward asks of the car, free of learning: ``python benchmarks/reward_optimum.py
[--pedestrian paper] [--episodes 10] [--seed 11] [--json OUT]``.

For each θ axis, the two rewards at its ends (θ = −2 and θ = +2, the other two θ at 0) plan
every episode of the draw tables with ``jaxcross.learn.planner`` (the cross-entropy method,
knowing the pedestrian's future). The plans are then driven through the evaluation's own
rollout (``jaxcross.learn.evaluate.rollout_plans``), which gives:

* ``behaviour``: the metrics the axis governs (``plots.GOVERNED``) for both ends, and their
  relative difference (+2 − −2) / mean(|+2|, |−2|), as ``benchmarks/zoo_quality.py`` reports
  them for a zoo;
* ``cross``: each end's plans under both ends' rewards, paired by episode with the
  cross-evaluation's two-standard-error rule (``crosseval.paired_outcomes``): whether each
  end's plan beats the other's under its own reward, and by how much;
* ``outcomes``: goal and collision rates and the mean return of the plans.

The planner needs no safety margin, so this bounds what the rewards can make the cars show when
nothing is uncertain; a learned zoo is compared with it in the README.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np
from zoo_quality import relative_difference

from jaxcross.core import presets
from jaxcross.io import strict_json
from jaxcross.learn import crosseval
from jaxcross.learn import evaluate as ev
from jaxcross.learn.planner import PlannerConfig, plan_episode
from jaxcross.view import plots


def corner_thetas() -> list[tuple[int, int, int]]:
    """θ = −2 then +2 on each axis in ``plots.GOVERNED`` order, the other two at 0."""
    out = []
    for axis in range(len(plots.GOVERNED)):
        for end in (-2, 2):
            theta = [0, 0, 0]
            theta[axis] = end
            out.append(tuple(theta))
    return out


def plan_all(params, spawn, steps, cfg: PlannerConfig) -> np.ndarray:
    """int32[2, episodes, horizon]: the best plan of every episode of the tables."""
    plans = [np.asarray(plan_episode(params, spawn[:, e], steps[:, e], jax.random.key(e),
                                     cfg)[0]) for e in range(spawn.shape[1])]
    return np.stack(plans, axis=1)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pedestrian", default="paper", choices=presets.PEDESTRIANS)
    parser.add_argument("--episodes", type=int, default=10, help="episodes per direction")
    parser.add_argument("--seed", type=int, default=11, help="seed of the episode tables")
    parser.add_argument("--samples", type=int, default=PlannerConfig.samples,
                        help="plans tried per search iteration")
    parser.add_argument("--json", type=Path, help="also write the JSON here")
    args = parser.parse_args(argv)
    if args.episodes < 2 or args.samples < PlannerConfig.elites:
        parser.error(f"--episodes must be at least 2 and --samples at least "
                     f"{PlannerConfig.elites}")
    cfg = PlannerConfig(samples=args.samples)
    thetas = corner_thetas()
    params = [presets.make_params("paper", t, pedestrian=args.pedestrian, observe_motion=True)
              for t in thetas]
    horizon = int(max(np.max(np.asarray(p.time_limit)) for p in params)) + 1
    spawn, steps = jax.device_get(ev.episode_tables(args.seed, args.episodes, horizon))
    table = crosseval.variant_table("paper", thetas)
    started = time.monotonic()
    metrics, returns = [], []
    for p in params:
        plans = plan_all(p, spawn, steps, cfg)
        acc = jax.device_get(ev.rollout_plans(plans, p, spawn, steps,
                                              crosseval.variant_step_rewards, table))
        metrics.append(ev.summarise(acc))
        returns.append(acc["variant_returns"].reshape(-1, len(thetas)).T)  # [rewards, eps]
    out = {"pedestrian": args.pedestrian, "episodes_per_direction": args.episodes,
           "seed": args.seed, "planner": vars(cfg), "behaviour": {}, "cross": {},
           "outcomes": {}, "wall_s": None}
    for axis, (name, governed) in enumerate(plots.GOVERNED.items()):
        low, high = 2 * axis, 2 * axis + 1
        out["behaviour"][name] = {
            m: {"theta_-2": metrics[low][m], "theta_+2": metrics[high][m],
                "relative_difference": relative_difference(metrics[high][m], metrics[low][m])}
            for m in governed}
        out["cross"][name] = {}
        for own, other in ((low, high), (high, low)):
            mine, theirs = returns[own][own], returns[other][own]
            out["cross"][name][f"theta_{thetas[own][axis]:+d}_own_reward"] = {
                "own_plan_return": float(mine.mean()), "other_plan_return": float(theirs.mean()),
                "outcome": int(crosseval.paired_outcomes(mine, theirs))}
    for t, m in zip(thetas, metrics, strict=True):
        out["outcomes"]["_".join(f"{x:+d}" for x in t)] = {
            k: m[k] for k in ("goal_rate", "collision_rate", "mean_return")}
    out["wall_s"] = time.monotonic() - started
    text = json.dumps(strict_json(out), indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
