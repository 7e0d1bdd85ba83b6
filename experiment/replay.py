"""``python -m experiment replay``: play a zoo model (or a recorded drive) live, or save a GIF.

    python -m experiment replay --zoo ../shared/data/reference_zoo.safetensors --model 1.0_1.0_1.0
    python -m experiment replay --zoo runs/zoo1 --model fixed --pedestrian keyboard --overlay
    python -m experiment replay --drive H_l/traj_0            # a shipped human drive
    python -m experiment replay --zoo Z --model 2.0_1.0_1.0 --episodes 3 --save out.gif

Live play runs at 60 fps paced by ``pygame.time.Clock``; ESC or closing the window stops.
``--save`` renders headless (SDL dummy driver, no window) one GIF frame per env step of every
episode, the reset frame included, so an episode of n steps gives n + 1 frames (``--every K``
keeps steps 0, K, 2K, ... and always the last one: see :func:`frame_indices`). GIF frame times
are multiples of 10 ms, so a 60 fps replay is written at 20 ms a frame.

Episode i uses seed ``--seed + i`` (pedestrian draws, spawn, softmax sampling); a random
direction or colour is drawn from ``numpy.random.default_rng(--seed)``. ``--direction right`` is
a car driving rightwards (left_to_right), ``left`` one driving leftwards (right_to_left).

A zoo that is missing, foreign, corrupted or lacks the model is refused with one line
``error: ...`` on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from experiment import drives as drive_files
from experiment.storage import atomic_write
from jaxcross.render import CAR_COLOURS

DIRECTION_ALIASES = {"right": 0, "left_to_right": 0, "left": 1, "right_to_left": 1}


def configure(parser: argparse.ArgumentParser) -> None:
    src = parser.add_argument_group("what drives the car (one of)")
    src.add_argument("--zoo", help="a run folder, or a weights file with its JSON beside it")
    src.add_argument("--model", default="1.0_1.0_1.0",
                     help="model name in the zoo: 'fixed' or e.g. 1.0_1.0_1.0 (default)")
    src.add_argument("--drive", metavar="FILE_OR_NAME",
                     help="a drive file (plays its drives in turn) or the name of a shipped "
                          "human drive, e.g. H_l/traj_0")
    parser.add_argument("--preset", choices=("paper", "reference"), default=None,
                        help="env preset (default: paper; a drive's own preset for --drive)")
    parser.add_argument("--direction", choices=("random", *DIRECTION_ALIASES), default="random",
                        help="right = drives left->right, left = drives right->left")
    parser.add_argument("--pedestrian", choices=("random", "keyboard"), default=None,
                        help="random (default) or keyboard: arrows/WASD, 2 px per key")
    parser.add_argument("--policy", choices=("greedy", "softmax"), default="greedy",
                        help="greedy argmax, or the original study's softmax sampling")
    parser.add_argument("--episodes", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--colour", choices=CAR_COLOURS, default=None,
                        help="car colour (default: drawn per episode; a drive's own)")
    parser.add_argument("--overlay", action="store_true", help="researcher overlay")
    parser.add_argument("--scaled", action="store_true", help="scale the window to the desktop")
    parser.add_argument("--save", metavar="OUT.gif", help="write an animated GIF, no window")
    parser.add_argument("--every", type=int, default=1, metavar="K",
                        help="--save: keep every K-th step (and each episode's last)")
    parser.add_argument("--trajectories", metavar="OUT.json",
                        help="also write each episode's trajectory as JSON")


class ReplayError(Exception):
    """A one-line user error (bad zoo, unknown model, bad drive)."""


def _load_model(zoo_path: str, name: str):
    from jaxcross import zoo as zoo_mod  # numpy-only loader

    try:
        zoo = zoo_mod.load(zoo_path)
        network = zoo.model(name)
        info = zoo.info(name)
    except zoo_mod.ZooError as e:
        raise ReplayError(str(e)) from None
    return network, info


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


def plan(args) -> list[Callable]:
    """Zero-argument factories building each episode's LiveEpisode (imports JAX lazily)."""
    from experiment import live
    from jaxcross.presets import make_params

    if args.episodes < 1:
        raise ReplayError("--episodes must be at least 1")
    if (args.zoo is None) == (args.drive is None):
        raise ReplayError("give either --zoo (with --model) or --drive")
    choose = np.random.default_rng(args.seed)
    factories = []
    if args.zoo is not None:
        network, info = _load_model(args.zoo, args.model)
        preset = args.preset or "paper"
        if info.reward == "fixed" or info.theta is None:
            params = make_params(preset, (0, 0, 0), "fixed")
        else:
            params = make_params(preset, info.theta, "shaped")
        label = {"model": info.name, "theta": info.theta, "policy": args.policy}
        for i in range(args.episodes):
            seed = args.seed + i
            direction = (int(choose.integers(2)) if args.direction == "random"
                         else DIRECTION_ALIASES[args.direction])
            colour = args.colour or CAR_COLOURS[int(choose.integers(len(CAR_COLOURS)))]

            def make(seed=seed, direction=direction, colour=colour):
                return live.LiveEpisode(
                    params, live.ModelDriver(network, args.policy, seed, info.name),
                    args.pedestrian or "random", colour, direction, seed,
                    overlay=label if args.overlay else None)

            factories.append(make)
        live.warm_up(params)
        return factories
    try:
        chosen = _load_drives(args.drive)
    except drive_files.DriveError as e:
        raise ReplayError(str(e)) from None
    if not chosen:
        raise ReplayError(f"{args.drive} holds no drives")
    for i in range(args.episodes):
        d = chosen[i % len(chosen)]
        params = make_params(args.preset or d.preset)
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


def _palette_image(first_frames: list[np.ndarray]):
    from PIL import Image

    from jaxcross.render import CAR_RGB

    # 240 colours fitted to the scenes, plus every car body colour exactly (median cut alone
    # turns a white car cream: it is a small part of the picture).
    stacked = Image.fromarray(np.concatenate(first_frames, axis=0))
    fitted = stacked.quantize(240, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    cars = [c for rgb in CAR_RGB.values() for c in (rgb, tuple(int(v * 0.8) for v in rgb))]
    palette = fitted.getpalette()[: 240 * 3] + [v for c in cars for v in c]
    target = Image.new("P", (1, 1))
    target.putpalette(palette)
    return target


def _nudge(p_frame: np.ndarray, palette: np.ndarray) -> None:
    """Change one corner pixel to the nearest different colour: Pillow drops repeated frames,
    and the frame count must stay one per kept step."""
    idx = int(p_frame[-1, -1])
    d = ((palette.astype(int) - palette[idx].astype(int)) ** 2).sum(1)
    d[(palette == palette[idx]).all(1)] = 1 << 30
    p_frame[-1, -1] = int(np.argmin(d))


def save_gif(path, factories, every: int = 1, fps: int = 60):
    """Render the episodes headless into an animated GIF at ``path`` (written atomically).

    Returns ``(n_frames, trajectories)``; n_frames = sum of len(frame_indices(steps, every)).
    """
    os.environ["SDL_VIDEODRIVER"] = "dummy"  # never a window for a file
    from PIL import Image

    from jaxcross.render import Renderer

    if every < 1:
        raise ReplayError("--every must be at least 1")
    renderer = Renderer()
    episodes = [make() for make in factories]
    pal_img = _palette_image([renderer.to_array(e.scene()) for e in episodes])
    palette = np.array(pal_img.getpalette()[: 256 * 3], np.uint8).reshape(-1, 3)
    count = [0]

    def frames() -> Iterator[Image.Image]:
        previous = None
        for episode in episodes:
            scene, done, shown = episode.scene(), False, -1
            while True:
                # one frame per kept env step; a drive that runs out ends without a new step
                if (episode.t % every == 0 or done) and episode.t != shown:
                    shown = episode.t
                    rgb = Image.fromarray(renderer.to_array(scene))
                    p = np.asarray(rgb.quantize(palette=pal_img, dither=Image.Dither.NONE)).copy()
                    if previous is not None and np.array_equal(p, previous):
                        _nudge(p, palette)
                    previous = p
                    img = Image.fromarray(p, "P")
                    img.putpalette(palette.tobytes())
                    count[0] += 1
                    yield img
                if done:
                    break
                scene, done = episode.tick(())

    duration = max(20, int(round(1000 * every / fps / 10)) * 10)
    path = Path(path)
    gen = frames()
    first = next(gen)
    buffer = io.BytesIO()
    first.save(buffer, format="GIF", save_all=True, append_images=gen, duration=duration,
               loop=0, optimize=False, disposal=1)
    atomic_write(path, buffer.getvalue())
    return count[0], [e.trajectory for e in episodes]


def _write_trajectories(path, trajectories) -> None:
    Path(path).write_text(json.dumps([t.to_json() for t in trajectories]) + "\n")


def main(args) -> int:
    if args.save:
        os.environ["SDL_VIDEODRIVER"] = "dummy"
    try:
        factories = plan(args)
        if args.save:
            n, trajectories = save_gif(args.save, factories, args.every)
            outcomes = ", ".join(f"{t.direction}: {t.outcome} at step {t.steps}"
                                 for t in trajectories)
            print(f"wrote {args.save}: {n} frames, {len(trajectories)} episodes ({outcomes})")
        else:
            from experiment import live

            trajectories = live.run_window(factories, scaled=args.scaled)
            for t in trajectories:
                print(f"{t.direction}: {t.outcome} after {t.steps} steps")
        if args.trajectories:
            _write_trajectories(args.trajectories, trajectories)
    except ReplayError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (drive_files.DriveError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0
