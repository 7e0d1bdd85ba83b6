"""``python -m jaxcross.evaluate``: greedy evaluation of a zoo from the command line (the engine
is ``jaxcross.learn.evaluate``; ``jaxcross-evaluate`` is the same through ``jaxcross.cli``).

    python -m jaxcross.evaluate ZOO --preset paper --episodes 1000 --json OUT.json
    python -m jaxcross.evaluate ZOO --pedestrians suite,darts --json OUT.json --plot OUT.png
    python -m jaxcross.evaluate ZOO --cross --episodes 200 --json OUT.json --plot OUT.png
    python -m jaxcross.evaluate ZOO --cross --replicate ZOO_AT_ANOTHER_SEED
    python -m jaxcross.evaluate ZOO --pedestrians suite --shield

``--shield`` drives every model through the safety shield (``jaxcross.core.shield``): its
greedy choice among the moves the pedestrian cannot turn into a collision on the same step.

JSON (non-finite numbers as strings): every file has ``zoo``, ``preset``,
``episodes_per_direction``, ``seed`` and ``shield``; then ``{"pedestrian", "models": {model:
metrics}}``, ``{"pedestrians": {pedestrian: {model: metrics}}}``, or the cross-evaluation's result
(``jaxcross.learn.crosseval.cross_evaluate_layers``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

if __name__ == "__main__":  # one XLA host device per core, before JAX starts
    from jaxcross.learn.config import use_all_cores

    use_all_cores()

from jaxcross.core.presets import PEDESTRIANS, PRESETS, SUITE  # noqa: E402
from jaxcross.io import write_json  # noqa: E402
from jaxcross.learn.evaluate import (  # noqa: E402
    GOOD_COLLISIONS,
    GOOD_GOAL,
    evaluate_zoo,
    evaluate_zoo_suite,
    parse_pedestrians,
    suite_summary,
)


def _write_json(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, data)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m jaxcross.evaluate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("zoo", help="a run folder, or a .safetensors file with its JSON beside it")
    parser.add_argument("--preset", default="paper", choices=PRESETS,
                        help="the world the models drive in (paper)")
    parser.add_argument("--episodes", type=int, default=None,
                        help="episodes per direction (default 1000; 200 with --cross)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the episode tables: the same seed gives every model the "
                             "same spawns and pedestrian draws (0)")
    parser.add_argument("--json", type=Path, help="write the metrics here (a JSON file)")
    parser.add_argument("--pedestrian", default=None, choices=PEDESTRIANS,
                        help="the pedestrian of a plain or --cross evaluation (default: the "
                             "preset's own)")
    parser.add_argument("--pedestrians", default=None, metavar="SUITE_OR_LIST",
                        help="evaluate every model against these pedestrians: 'suite' "
                             f"({', '.join(SUITE)}), a name, or a comma list, e.g. suite,darts")
    parser.add_argument("--cross", action="store_true",
                        help="cross-evaluation: every policy under every variant's reward")
    parser.add_argument("--replicate", default=None, metavar="ZOO",
                        help="with --cross: a zoo of the same variants trained again (another "
                             "seed), compared with this one on the same episodes")
    parser.add_argument("--plot", type=Path, help="figure of --pedestrians or --cross (PNG)")
    parser.add_argument("--shield", action="store_true",
                        help="drive through the safety shield: no move the pedestrian could "
                             "turn into a collision on the same step")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from jaxcross.paths import cannot_write
    from jaxcross.zoo import ZooError, load

    if args.episodes is not None and args.episodes < 1:
        parser.error("--episodes must be at least 1")
    if args.cross and args.pedestrians:
        parser.error("--cross and --pedestrians are separate evaluations; choose one")
    if args.pedestrians and args.pedestrian:
        parser.error("--pedestrian is for a plain or --cross evaluation; use --pedestrians")
    if args.replicate and not args.cross:
        parser.error("--replicate needs --cross")
    if args.plot and not (args.cross or args.pedestrians):
        parser.error("--plot needs --pedestrians or --cross")
    pedestrians = None
    if args.pedestrians:
        try:
            pedestrians = parse_pedestrians(args.pedestrians)
        except ValueError as err:
            parser.error(str(err))
    episodes = args.episodes or (200 if args.cross else 1000)
    for flag, path in (("--json", args.json), ("--plot", args.plot)):
        reason = path and cannot_write(path, folder=False)
        if reason:  # before the evaluation, not after it
            print(f"error: {flag} {path} {reason}", file=sys.stderr)
            return 2
    try:
        zoo = load(args.zoo)
        replicate = load(args.replicate) if args.replicate else None
    except ZooError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    header = {"zoo": str(args.zoo), "preset": args.preset, "episodes_per_direction": episodes,
              "seed": args.seed, "shield": args.shield}
    walkers = (", ".join(pedestrians) if pedestrians
               else args.pedestrian or f"the {args.preset} preset's own")
    print(f"zoo {args.zoo} ({len(zoo)} models)  preset {args.preset}  pedestrian {walkers}  "
          f"episodes {episodes} per direction  seed {args.seed}"
          + ("  cross-evaluation" if args.cross else "") + ("  shielded" if args.shield else ""))

    if args.cross:
        from jaxcross.learn import crosseval

        try:
            result = crosseval.cross_evaluate_zoo(zoo, args.preset, episodes=episodes,
                                                  seed=args.seed, pedestrian=args.pedestrian,
                                                  shield=args.shield, replicate=replicate)
        except ValueError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        for line in crosseval.summary_lines(result):
            print(line)
        out = {**header, **result}
        if args.json:
            _write_json(args.json, out)
        if args.plot:
            from jaxcross.view import plots

            plots.plot_cross_returns(out, args.plot)
        return 0

    if pedestrians:
        suite = evaluate_zoo_suite(zoo, args.preset, pedestrians, episodes=episodes,
                                   seed=args.seed, shield=args.shield)
        for name, by_model in suite.items():
            print(suite_summary(name, by_model, zoo.models))
        if args.json:
            _write_json(args.json, {**header, "pedestrians": suite})
        if args.plot:
            from jaxcross.view import plots

            plots.plot_pedestrian_suite(suite, args.plot)
        return 0

    results = evaluate_zoo(zoo, args.preset, episodes=episodes, seed=args.seed,
                           pedestrian=args.pedestrian, shield=args.shield)
    for name, r in results.items():
        print(f"{name:>16}  goal {r['goal_rate']:6.1%}  collision {r['collision_rate']:6.1%}  "
              f"timeout {r['timeout_rate']:6.1%}  return {r['mean_return']:10.2f}  "
              f"speed {r['mean_speed']:.2f}")
    print("summary " + suite_summary(args.pedestrian or "", results, zoo.models).lstrip()
          + f"  (gate: goal ≥ {GOOD_GOAL:.0%}, collisions ≤ {GOOD_COLLISIONS:.0%})")
    if args.json:
        _write_json(args.json, {**header, "pedestrian": args.pedestrian or "preset",
                                "models": results})
    return 0



if __name__ == "__main__":
    sys.exit(main())
