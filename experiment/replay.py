"""``python -m experiment replay``: play a zoo model (or a recorded drive) live, or save a GIF
or an MP4.

    python -m experiment replay --zoo ../shared/data/reference_zoo.safetensors --model 1.0_1.0_1.0
    python -m experiment replay --zoo runs/zoo1 --model fixed --pedestrian keyboard --overlay
    python -m experiment replay --drive H_l/traj_0            # a shipped human drive
    python -m experiment replay --zoo Z --model 2.0_1.0_1.0 --episodes 3 --save out.gif
    python -m experiment replay --zoo Z --compare fixed 3.0_3.0_0.33 --seed 4 --save cmp.mp4
    python -m experiment replay --zoo Z --model fixed --walker darts    # a named pedestrian

Live play runs at 60 fps paced by ``pygame.time.Clock``; ESC or closing the window stops.
``--save`` renders headless (SDL dummy driver, no window) one GIF frame per env step of every
episode, the reset frame included, so an episode of n steps gives n + 1 frames (``--every K``
keeps steps 0, K, 2K, ... and always the last one: see :func:`frame_indices`). GIF frame times
are multiples of 10 ms, so a 60 fps replay is written at 20 ms a frame. ``--save OUT.mp4``
writes the same frames as H.264 video (yuv420p, what players and sites accept) through imageio
and the ffmpeg binary of the imageio-ffmpeg wheel, at exactly 60 / K frames a second. The file's
extension chooses the format; the output paths are checked before anything is rendered.

Episode i uses seed ``--seed + i`` (pedestrian draws, spawn, softmax sampling); a random
direction or colour is drawn from ``numpy.random.default_rng(--seed)``. ``--direction`` names
the way the car drives, ``left_to_right`` or ``right_to_left`` (the study's ``right`` and
``left`` are kept as aliases).
``--walker NAME`` gives the random pedestrian one of ``jaxcross.core.presets.PEDESTRIANS`` (default:
the preset's own pedestrian).

``--compare A B`` plays two zoo models on the same episodes, side by side in one frame
(1280x504: two 640x480 panels under a 24 px label strip naming each model, with its step count
while it runs and its outcome and step count once it ended; a finished panel freezes on its
last frame while the other plays on). Both panels share the episode's seed, direction and
colour, hence the pedestrian's spawn and its draws (common random numbers: the draws never depend
on the car, so a pedestrian that ignores the car walks the same path in both panels, one that
reacts to its own car gets the same draws). A saved pair of episodes of n_a and n_b steps gives
``len(frame_indices(max(n_a, n_b), every))`` frames (no hold frames, as for one model); live,
the window holds the final frame half a second as for one model.

A zoo that is missing, foreign, corrupted or lacks the model is refused with one line
``error: ...`` on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from experiment import drives as drive_files
from experiment.side_by_side import PairEpisode, PairRenderer, panel_label
from experiment.video import VIDEO_FORMATS, save_video
from jaxcross.spec import BASE_NAME
from jaxcross.view.render import CAR_COLOURS


def configure(parser: argparse.ArgumentParser) -> None:
    src = parser.add_argument_group("what drives the car (one of)")
    src.add_argument("--zoo", help="a run folder, or a weights file with its JSON beside it")
    src.add_argument("--model", default=None,
                     help="model name in the zoo: 'fixed' or e.g. 1.0_1.0_1.0 (default)")
    src.add_argument("--compare", nargs=2, metavar=("MODEL_A", "MODEL_B"),
                     help="with --zoo: play two models side by side on the same episodes")
    src.add_argument("--drive", metavar="FILE_OR_NAME",
                     help="a drive file (plays its drives in turn) or the name of a shipped "
                          "human drive, e.g. H_l/traj_0")
    parser.add_argument("--preset", choices=("paper", "reference"), default=None,
                        help="env preset (default: paper; a drive's own preset for --drive)")
    drive_files.add_direction_argument(parser)
    parser.add_argument("--pedestrian", choices=("random", "keyboard"), default=None,
                        help="random (default) or keyboard: arrows/WASD, 2 px per key")
    parser.add_argument("--walker", metavar="NAME", default=None,
                        help="the random pedestrian's model: a name of "
                             "jaxcross.core.presets.PEDESTRIANS, e.g. paper, sidesteps, darts, "
                             "mixture (default: the preset's own)")
    parser.add_argument("--policy", choices=("greedy", "softmax"), default="greedy",
                        help="greedy argmax, or the original study's softmax sampling")
    parser.add_argument("--shield", action="store_true",
                        help="drive through the safety shield, as the experiment's sessions do "
                             "unless --no-shield: only moves after which the car can still "
                             "escape the pedestrian")
    parser.add_argument("--episodes", type=int, default=1,
                        help="episodes to play or save, one after another (1)")
    parser.add_argument("--seed", type=int, default=0,
                        help="episode i uses seed SEED + i: pedestrian draws, spawn, softmax "
                             "sampling; random directions and colours come from SEED (0)")
    parser.add_argument("--colour", choices=CAR_COLOURS, default=None,
                        help="car colour (default: drawn per episode; a drive's own)")
    parser.add_argument("--overlay", action="store_true", help="researcher overlay")
    parser.add_argument("--scaled", action="store_true", help="scale the window to the desktop")
    parser.add_argument("--save", metavar="OUT.gif|OUT.mp4",
                        help="write an animated GIF or an MP4 video (by the extension), no "
                             "window")
    parser.add_argument("--every", type=int, default=1, metavar="K",
                        help="--save: keep every K-th step (and each episode's last)")
    parser.add_argument("--trajectories", metavar="OUT.json",
                        help="also write each episode's trajectory as JSON")


class ReplayError(Exception):
    """A one-line user error (bad zoo, unknown model, bad drive)."""


DEFAULT_MODEL = BASE_NAME


def _load_models(zoo_path: str, names) -> list[tuple]:
    """``(network, info, observation)`` of each named model of one zoo (loaded once;
    ``observation``: ``Zoo.observation``)."""
    from jaxcross import zoo as zoo_mod  # numpy-only loader

    try:
        zoo = zoo_mod.load(zoo_path)
        return [(zoo.model(name), zoo.info(name), zoo.observation) for name in names]
    except zoo_mod.ZooError as e:
        raise ReplayError(str(e)) from None


def _load_drives(spec: str):
    path = Path(spec)
    if path.suffix == ".json" or path.exists():
        return drive_files.load(path)
    return [drive_files.find(drive_files.default_human_drives(), spec)]


def frame_indices(n_steps: int, every: int = 1) -> list[int]:
    """The env steps an episode of ``n_steps`` contributes frames at: 0, K, 2K, ... and n."""
    if every < 1:
        raise ValueError("every must be >= 1")
    keep = list(range(0, n_steps + 1, every))
    return keep if keep[-1] == n_steps else [*keep, n_steps]


def _check(args) -> None:
    from jaxcross.core.presets import PEDESTRIANS

    if args.episodes < 1:
        raise ReplayError("--episodes must be at least 1")
    if args.every < 1:
        raise ReplayError("--every must be at least 1")
    if (args.zoo is None) == (args.drive is None):
        raise ReplayError("give either --zoo (with --model or --compare) or --drive")
    if args.compare is not None and (args.zoo is None or args.model is not None):
        raise ReplayError("--compare plays two models of a --zoo, in place of --model")
    if args.walker is not None:
        if args.walker not in PEDESTRIANS:
            raise ReplayError(f"unknown pedestrian {args.walker!r} for --walker; choose one of "
                              f"{', '.join(PEDESTRIANS)}")
        if args.pedestrian == "keyboard":
            raise ReplayError("--walker names the random pedestrian; it has no keyboard one")


def _model_params(info, args, observation: dict[str, bool]):
    """The env params a zoo model plays in: its reward, the preset, the chosen pedestrian and
    the observation its zoo expects."""
    from jaxcross.core.presets import make_params

    preset = args.preset or "paper"
    fixed = info.reward == "fixed" or info.theta is None
    return make_params(preset, (0, 0, 0) if fixed else info.theta, "fixed" if fixed else "shaped",
                       pedestrian=args.walker, **observation)


def _episode_setups(args) -> list[tuple[int, int, str]]:
    """``(seed, direction, colour)`` of each episode, the same for one model or a comparison."""
    choose = np.random.default_rng(args.seed)
    setups = []
    for i in range(args.episodes):
        direction = int(choose.integers(2)) if args.direction is None else args.direction
        colour = args.colour or CAR_COLOURS[int(choose.integers(len(CAR_COLOURS)))]
        setups.append((args.seed + i, direction, colour))
    return setups


def _model_episode(args, network, info, params, seed, direction, colour):
    """One model's LiveEpisode (the same for a single replay and each panel of a comparison)."""
    from experiment import live

    label = {"model": info.name, "theta": info.theta, "policy": args.policy,
             "shield": args.shield}
    return live.LiveEpisode(
        params, live.ModelDriver(network, args.policy, seed, info.name, shield=args.shield),
        args.pedestrian or "random", colour, direction, seed,
        overlay=label if args.overlay else None)


def plan(args) -> list[Callable]:
    """Zero-argument factories building each episode's LiveEpisode — a :class:`PairEpisode`
    of two with ``--compare`` (imports JAX lazily)."""
    from experiment import live
    from jaxcross.core.presets import make_params

    _check(args)
    factories = []
    if args.zoo is not None:
        names = args.compare or [args.model or DEFAULT_MODEL]
        models = [(net, info, _model_params(info, args, observation))
                  for net, info, observation in _load_models(args.zoo, names)]
        for setup in _episode_setups(args):

            def make(setup=setup):
                sides = [_model_episode(args, *model, *setup) for model in models]
                return sides[0] if len(sides) == 1 else PairEpisode(
                    *sides, labels=[panel_label(info) for _, info, _ in models])

            factories.append(make)
        live.warm_up(models[0][2])
        return factories
    try:
        chosen = _load_drives(args.drive)
    except drive_files.DriveError as e:
        raise ReplayError(str(e)) from None
    if not chosen:
        raise ReplayError(f"{args.drive} holds no drives")
    for i in range(args.episodes):
        d = chosen[i % len(chosen)]
        params = make_params(args.preset or d.preset, pedestrian=args.walker)
        if args.pedestrian == "keyboard":
            ped = "keyboard"
        elif d.pedestrian == "keyboard" and args.pedestrian is None:
            ped = list(d.pedestrian_moves or ())  # the recorded keyboard pedestrian
        else:
            ped = "random"

        def make(d=d, params=params, ped=ped):
            return live.LiveEpisode(
                params, live.RecordedDriver(d.actions, d.name), ped, args.colour or d.colour,
                d.direction_id, d.seed, overlay={"drive": d.name} if args.overlay else None)

        factories.append(make)
    live.warm_up(make_params("paper"))
    return factories


def _check_outputs(args) -> None:
    """``--save`` and ``--trajectories`` can be written (before any frame is rendered)."""
    from jaxcross.paths import cannot_write

    if args.save and Path(args.save).suffix.lower() not in VIDEO_FORMATS:
        raise ReplayError(f"--save {args.save}: the file name must end in .gif or .mp4")
    for flag, path in (("--save", args.save), ("--trajectories", args.trajectories)):
        reason = path and cannot_write(path, folder=False)
        if reason:
            raise ReplayError(f"{flag} {path} {reason}")


def _write_trajectories(path, trajectories, models=None) -> None:
    """One JSON list of episodes; a comparison's pairs flattened (A, B, A, B, ...) with a
    ``"model"`` key each."""
    if models is None:
        rows = [t.to_json() for t in trajectories]
    else:
        rows = [{"model": m, **t.to_json()} for pair in trajectories
                for m, t in zip(models, pair, strict=True)]
    Path(path).write_text(json.dumps(rows) + "\n")


def _describe(t) -> str:
    return f"{t.outcome} at step {t.steps}"


def main(args) -> int:
    if args.save:
        os.environ["SDL_VIDEODRIVER"] = "dummy"
    compare = args.compare
    try:
        factories = plan(args)
        _check_outputs(args)
        renderer = PairRenderer(scaled=args.scaled) if compare else None
        if args.save:
            n, trajectories = save_video(args.save, factories, args.every, renderer=renderer)
        else:
            from experiment import live

            trajectories = live.run_window(factories, scaled=args.scaled, renderer=renderer)
        if compare:
            outcomes = [f"{pair[0].direction}: " + ", ".join(
                f"{m} {_describe(t)}" for m, t in zip(compare, pair, strict=True))
                for pair in trajectories]
        else:
            outcomes = [f"{t.direction}: {_describe(t)}" for t in trajectories]
        if args.save:
            print(f"wrote {args.save}: {n} frames, {len(trajectories)} episodes "
                  f"({'; '.join(outcomes) if compare else ', '.join(outcomes)})")
        elif compare:
            print("\n".join(outcomes))
        else:
            for t in trajectories:
                print(f"{t.direction}: {t.outcome} after {t.steps} steps")
        if args.trajectories:
            _write_trajectories(args.trajectories, trajectories, compare)
    except ReplayError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (drive_files.DriveError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0
