"""What each θ's reward asks of the car, free of learning: ``python benchmarks/reward_optimum.py
[--pedestrian paper] [--episodes 10] [--seed 11] [--futures K [--replan R]] [--zoo RUN]
[--json OUT]``.

For each θ axis, the two rewards at its ends (θ = −2 and θ = +2, the other two θ at 0) plan
every episode of the draw tables with ``jaxcross.learn.planner`` (the cross-entropy method,
knowing the pedestrian's future). The plans are then driven through the evaluation's own
rollout (``jaxcross.learn.evaluate.rollout_plans``), which gives:

* the best drive known for each reward and episode: the best, under that reward, of the plans
  that all six searches found for the episode (``search_gain``: how much this pooling adds to
  a reward's own search, on average: the search's noise). With ``--futures K`` each search
  plans for K unseen walks (``PlannerConfig.futures``) and its own plan is the drive; with
  ``--replan R`` as well the car re-plans every R steps from what it has seen of the walk
  (``planner.plan_closed_loop``, up to ``--until``): the drive of a car that reacts, knowing
  the pedestrian's law and not the walk;
* ``behaviour``: the metrics the axis governs (``plots.GOVERNED``) for both ends' best drives,
  and their relative difference (+2 − −2) / mean(|+2|, |−2|), as
  ``benchmarks/zoo_quality.py`` reports them for a zoo;
* ``cross``: the share of episodes where both ends' best drive is the same action sequence, and
  each end's best drives under both ends' rewards, paired by episode with the
  cross-evaluation's two-standard-error rule (``crosseval.paired_outcomes``): whether the
  other end's drive loses under this end's reward, and by how much;
* ``outcomes``: goal and collision rates and the mean return of the plans;
* with ``--zoo``, ``zoo``: the same for the zoo's models of those θ, driven greedily on the same
  episodes (the tables are ``python -m jaxcross.evaluate --seed S --episodes E``'s), so each
  learned car's return is paired with the best drive found under its reward.

The planner needs no safety margin, so this bounds what the rewards can make the cars show when
nothing is uncertain; a learned zoo is compared with it in docs/measurements.md.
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
from jaxcross.learn.planner import PlannerConfig, plan_closed_loop, plan_episode
from jaxcross.spec import theta_name
from jaxcross.view import plots
from jaxcross.zoo import ZooError, load


def corner_thetas() -> list[tuple[int, int, int]]:
    """θ = −2 then +2 on each axis in ``plots.GOVERNED`` order, the other two at 0."""
    out = []
    for axis in range(len(plots.GOVERNED)):
        for end in (-2, 2):
            theta = [0, 0, 0]
            theta[axis] = end
            out.append(tuple(theta))
    return out


def plan_all(params, spawn, steps, cfg: PlannerConfig, replan: int = 0,
             until: int = 0) -> np.ndarray:
    """int32[2, episodes, horizon]: the best plan of every episode of the tables (with
    ``replan``, the closed-loop drive)."""
    def one(e):
        if replan:
            return plan_closed_loop(params, spawn[:, e], steps[:, e], jax.random.key(e), cfg,
                                    replan=replan, until=until)
        return np.asarray(plan_episode(params, spawn[:, e], steps[:, e], jax.random.key(e),
                                       cfg)[0])

    return np.stack([one(e) for e in range(spawn.shape[1])], axis=1)


def zoo_rows(zoo, thetas) -> np.ndarray:
    """The indices of ``thetas``'s models in ``zoo``; ZooError naming any it lacks."""
    index = {m.name: i for i, m in enumerate(zoo.models)}
    missing = [theta_name(t) for t in thetas if theta_name(t) not in index]
    if missing:
        raise ZooError(f"the zoo has no model {', '.join(missing)}")
    return np.array([index[theta_name(t)] for t in thetas])


def zoo_corners(zoo, rows, pedestrian: str, episodes: int, seed: int) -> dict:
    """The zoo's models ``rows``, greedy on the benchmark's episodes: per model, the outcomes
    and the governed behaviour the plans are reported with."""
    layers, shift, scale = ev.zoo_layers(zoo)
    layers = [(w[rows], b[rows]) for w, b in layers]
    models = [zoo.models[i] for i in rows]
    params = ev.params_for_models(models, "paper", pedestrian, **zoo.observation)
    metrics = ev.evaluate_layers(layers, shift, scale, params, episodes=episodes, seed=seed)
    kept = ("goal_rate", "collision_rate", "mean_return", *sum(plots.GOVERNED.values(), ()))
    return {m.name: {k: r[k] for k in kept} for m, r in zip(models, metrics, strict=True)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pedestrian", default="paper", choices=presets.PEDESTRIANS)
    parser.add_argument("--episodes", type=int, default=10, help="episodes per direction")
    parser.add_argument("--seed", type=int, default=11, help="seed of the episode tables")
    parser.add_argument("--samples", type=int, default=PlannerConfig.samples,
                        help="plans tried per search iteration")
    parser.add_argument("--futures", type=int, default=0,
                        help="plan for this many unseen walks instead of the episode's own "
                        "(0: the future known)")
    parser.add_argument("--iterations", type=int, default=PlannerConfig.iterations,
                        help="search iterations per plan")
    parser.add_argument("--replan", type=int, default=0,
                        help="with --futures: re-plan every this many steps from the walk seen "
                        "so far (0: one plan at the start)")
    parser.add_argument("--until", type=int, default=320,
                        help="with --replan: the last step a re-plan starts at")
    parser.add_argument("--zoo", help="a run folder or zoo file whose models of these θ to "
                        "drive on the same episodes")
    parser.add_argument("--json", type=Path, help="also write the JSON here")
    args = parser.parse_args(argv)
    if args.episodes < 2:
        parser.error("--episodes must be at least 2")
    if args.replan < 0 or (args.replan and not args.futures):
        parser.error("--replan must be at least 0, and needs --futures")
    try:
        cfg = PlannerConfig(samples=args.samples, futures=args.futures,
                            iterations=args.iterations,
                            elites=min(PlannerConfig.elites, args.samples))
    except ValueError as err:
        parser.error(str(err))
    thetas = corner_thetas()
    try:  # a bad zoo fails before the planning, not after
        zoo = load(args.zoo) if args.zoo else None
        rows = zoo_rows(zoo, thetas) if zoo else None
    except ZooError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    params = [presets.make_params("paper", t, pedestrian=args.pedestrian, observe_motion=True)
              for t in thetas]
    spawn, steps = jax.device_get(ev.episode_tables(args.seed, args.episodes, ev.HORIZON))
    table = crosseval.variant_table("paper", thetas)
    started = time.monotonic()
    plans, returns = [], []  # per search: plans [2, E, H]; returns [rewards, 2, E]
    for p in params:
        plans.append(plan_all(p, spawn, steps, cfg, args.replan, args.until))
        acc = jax.device_get(ev.rollout_plans(plans[-1], p, spawn, steps,
                                              crosseval.variant_step_rewards, table))
        returns.append(np.moveaxis(acc["variant_returns"], -1, 0))
    plans, returns = np.stack(plans), np.stack(returns)  # [searches, ...], [searches, rewards, ...]
    # Every plan drives the same episode, so the best drive known for a reward is the best
    # plan of any search under it: what one search missed, another may have found. A plan for
    # unseen walks is judged by its own search, not by the walk that came (that would know it).
    best = returns.argmax(axis=0)  # [rewards, 2, E]: the search whose plan is best
    if cfg.futures:
        best = np.broadcast_to(np.arange(len(thetas))[:, None, None], best.shape)
    d, e = np.indices(best.shape[1:])
    pooled = plans[best, d, e]  # [rewards, 2, E, H]
    pooled_returns = returns[best[:, None], np.arange(len(thetas))[None, :, None, None], d, e]
    metrics = [ev.summarise(jax.device_get(ev.rollout_plans(pooled[r], p, spawn, steps)))
               for r, p in enumerate(params)]
    own_search = returns[np.arange(len(thetas)), np.arange(len(thetas))]  # [rewards, 2, E]
    pooled_own = np.moveaxis(np.diagonal(pooled_returns, axis1=0, axis2=1), -1, 0)
    flat = lambda x: x.reshape(*x.shape[:-2], -1)  # noqa: E731
    out = {"pedestrian": args.pedestrian, "episodes_per_direction": args.episodes,
           "seed": args.seed, "planner": vars(cfg), "replan": args.replan,
           "until": args.until if args.replan else None, "behaviour": {}, "cross": {},
           "outcomes": {}, "search_gain": float(np.mean(pooled_own - own_search))}
    for axis, (name, governed) in enumerate(plots.GOVERNED.items()):
        low, high = 2 * axis, 2 * axis + 1
        out["behaviour"][name] = {
            m: {"theta_-2": metrics[low][m], "theta_+2": metrics[high][m],
                "relative_difference": relative_difference(metrics[high][m], metrics[low][m])}
            for m in governed}
        same = (pooled[low] == pooled[high]).all(axis=-1)
        out["cross"][name] = {"same_drive_share": float(same.mean())}
        for own, other in ((low, high), (high, low)):
            mine, theirs = flat(pooled_returns[own, own]), flat(pooled_returns[other, own])
            out["cross"][name][f"theta_{thetas[own][axis]:+d}_own_reward"] = {
                "own_drive_return": float(mine.mean()),
                "other_drive_return": float(theirs.mean()),
                "outcome": int(crosseval.paired_outcomes(mine, theirs))}
    for t, m in zip(thetas, metrics, strict=True):
        out["outcomes"]["_".join(f"{x:+d}" for x in t)] = {
            k: m[k] for k in ("goal_rate", "collision_rate", "mean_return")}
    out["wall_s"] = time.monotonic() - started
    if zoo is not None:
        out["zoo"] = zoo_corners(zoo, rows, args.pedestrian, args.episodes, args.seed)
    text = json.dumps(strict_json(out), indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
