"""The zoo's quality gates, as JSON: ``python benchmarks/zoo_quality.py RUN [--episodes 1000]
[--cross-episodes 200] [--seed 7] [--shield]``.

* ``suite``: per pedestrian of ``presets.SUITE`` and the darting one, goal / collision /
  time-out rates of ``fixed`` and ``1.0_1.0_1.0``, and how many variants reach ≥ 90% goal with
  ≤ 2% collisions (avoidable ones for the darting pedestrian: ``jaxcross.learn.evaluate``'s
  adversarial check); ``gate_on_mixture``: that count on the training mixture;
* ``cross``: the cross-evaluation (``jaxcross.learn.crosseval``) — own-best share and pairwise win
  rate, on all and on collision-free episodes, the rewards' agreement, the median own rank and
  the skill-and-lean split — on the run's training pedestrian;
* ``theta_axes``: for each θ axis the behaviours it governs (``plots.GOVERNED``) on the mixture,
  the means of the 25 variants at θ = +2 and of the 25 at θ = −2 and their relative difference
  (+2 − −2) / mean(|+2|, |−2|);
* ``timings_s``: wall time of the suite and of the cross-evaluation.

With ``--shield`` every model drives through the safety shield (``jaxcross.core.shield``), and
the suite's entries also give ``shielded_episode_rate``: the share of episodes in which the
shield changed the network's action.

The seed (default 7) sets the episode tables; a run trained with master seed s uses s (its
keys), s + 1 (its final evaluation) and s + 2 (best-weights selection), so 7 is unseen by a run
of seed 0 (a clash is flagged under ``seed_note``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from jaxcross.learn.config import use_all_cores

use_all_cores()  # before JAX starts

import numpy as np  # noqa: E402

from jaxcross.core import presets  # noqa: E402
from jaxcross.io import strict_json  # noqa: E402
from jaxcross.learn import crosseval  # noqa: E402
from jaxcross.learn import evaluate as ev  # noqa: E402
from jaxcross.view import plots  # noqa: E402
from jaxcross.zoo import ZooError, load  # noqa: E402

OUTCOMES = ("goal_rate", "collision_rate", "timeout_rate", "shielded_episode_rate")
REPORTED = ("fixed", "1.0_1.0_1.0")


def relative_difference(high: float, low: float) -> float:
    """(high − low) / mean(|high|, |low|); 0 when both are 0, NaN when either is."""
    scale = (abs(high) + abs(low)) / 2.0
    if not (np.isfinite(high) and np.isfinite(low)):
        return float("nan")
    return 0.0 if scale == 0 else float((high - low) / scale)


def theta_axes(models: list[dict]) -> dict:
    """Per θ axis, per governed behaviour: the θ = +2 and θ = −2 group means (25 variants
    each) and their relative difference."""
    out = {}
    for axis, (name, metrics) in enumerate(plots.GOVERNED.items()):
        out[name] = {}
        for metric in metrics:
            grid = np.moveaxis(plots.variant_grid_values(models, metric), axis, 0)
            low, high = (float(np.nanmean(grid[i])) if np.isfinite(grid[i]).any()
                         else float("nan") for i in (0, 4))
            out[name][metric] = {"theta_-2": low, "theta_+2": high,
                                 "relative_difference": relative_difference(high, low)}
    return out


def suite_entry(by_model: dict, shaped: list[str]) -> dict:
    entry = {m: {k: by_model[m][k] for k in OUTCOMES} for m in REPORTED if m in by_model}
    rows = [by_model[m] for m in shaped]
    entry["variants"] = len(rows)
    entry["variants_meeting_gate"] = sum(ev.quality_gate(r) for r in rows)
    for k in OUTCOMES:
        entry[f"variants_mean_{k}"] = float(np.mean([r[k] for r in rows])) if rows else None
    if rows and "unavoidable_collision_rate" in rows[0]:
        for k in ("unavoidable_collision_rate", "avoidable_collision_rate"):
            entry[f"variants_mean_{k}"] = float(np.mean([r[k] for r in rows]))
        for m in REPORTED:
            if m in by_model:
                entry[m].update({k: by_model[m][k] for k in ("unavoidable_collision_rate",
                                                             "avoidable_collision_rate")})
    return entry


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", help="a run folder or a zoo .safetensors file")
    parser.add_argument("--episodes", type=int, default=1000,
                        help="episodes per direction of the pedestrian suite")
    parser.add_argument("--cross-episodes", type=int, default=200,
                        help="episodes per direction of the cross-evaluation")
    parser.add_argument("--seed", type=int, default=7, help="seed of the episode tables")
    parser.add_argument("--preset", choices=presets.PRESETS, default=None,
                        help="default: the run's own (paper for the published zoo)")
    parser.add_argument("--cross-pedestrian", default=None, choices=presets.PEDESTRIANS,
                        help="default: the run's training pedestrian, else the preset's own")
    parser.add_argument("--shield", action="store_true",
                        help="drive every model through the safety shield")
    parser.add_argument("--json", type=Path, help="also write the JSON here")
    parser.add_argument("--plots", type=Path,
                        help="folder for suite.png, variant_behaviour.png and cross.png")
    args = parser.parse_args(argv)
    try:
        zoo = load(args.run)
    except ZooError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    env = zoo.manifest.get("env") or {}
    config = (zoo.manifest.get("extra") or {}).get("config") or {}
    preset = args.preset or (env.get("preset") if env.get("preset") in presets.PRESETS
                             else "paper")
    trained_on = config.get("pedestrian")
    cross_ped = args.cross_pedestrian or (trained_on if trained_on in presets.PEDESTRIANS
                                          else None)
    shaped = [m.name for m in zoo.models if m.reward == "shaped"]
    out = {"zoo": str(args.run), "preset": preset, "seed": args.seed,
           "episodes_per_direction": args.episodes,
           "cross_episodes_per_direction": args.cross_episodes, "shield": args.shield}
    run_seed = config.get("seed")
    if isinstance(run_seed, int) and args.seed in (run_seed, run_seed + 1, run_seed + 2):
        out["seed_note"] = (f"seed {args.seed} is one the run (seed {run_seed}) used: "
                            "choose another for held-out figures")

    pedestrians = [*presets.SUITE, "darts"]
    started = time.monotonic()
    suite = ev.evaluate_zoo_suite(zoo, preset, pedestrians, episodes=args.episodes,
                                  seed=args.seed, shield=args.shield)
    suite_s = time.monotonic() - started
    out["suite"] = {ped: suite_entry(by_model, shaped) for ped, by_model in suite.items()}
    mixture = out["suite"]["mixture"]
    out["gate_on_mixture"] = {"variants": mixture["variants"],
                              "meeting": mixture["variants_meeting_gate"]}

    started = time.monotonic()
    cross = crosseval.cross_evaluate_zoo(zoo, preset, episodes=args.cross_episodes,
                                         seed=args.seed, pedestrian=cross_ped,
                                         shield=args.shield)
    cross_s = time.monotonic() - started
    out["cross"] = {"pedestrian": cross["pedestrian"], "policies": len(cross["policies"]),
                    "own_best_share": cross["own_best_share"],
                    "pairwise_win_rate": cross["pairwise_win_rate"],
                    "collision_free": cross["collision_free"],
                    "best_policies": cross["best_policies"][:5],
                    **{k: cross[k] for k in ("reward_agreement", "median_own_rank", "skill_sd",
                                             "own_lean", "rest_sd")}}

    models = plots.variant_models(suite["mixture"])
    out["theta_axes"] = theta_axes(models)
    out["timings_s"] = {"suite": round(suite_s, 1), "cross": round(cross_s, 1),
                        "suite_model_episodes": len(zoo.models) * len(pedestrians) * 2
                        * args.episodes,
                        "cross_model_episodes": len(zoo.models) * 2 * args.cross_episodes}
    text = json.dumps(strict_json(out), indent=1)
    print(text)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text)
    if args.plots:
        plots.plot_pedestrian_suite(suite, args.plots / "suite.png")
        plots.plot_variant_behaviour(models, args.plots / "variant_behaviour.png",
                                     title="Behaviour against θ (mixture pedestrian)")
        plots.plot_cross_returns(cross, args.plots / "cross.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
