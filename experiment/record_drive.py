"""``python -m experiment record-drive``: a researcher drives the car; each drive is saved.

    python -m experiment record-drive --out drives.json --direction left_to_right
    python -m experiment record-drive --out drives.json --pedestrian keyboard --drives 5

Keys: arrows/WASD drive the car, 3 px per held key; two keys make the diagonal moves (the
actions of ``move_to_action``). With ``--pedestrian keyboard`` the pedestrian walks with IJKL,
2 px per held key. Every finished drive (goal, collision or time-out) is appended to ``--out``
in the drive format of :mod:`experiment.drives` (other drives in the file are kept; a taken name
gets a suffix); a drive cut short by ESC or closing the window is not saved. Only ``--out`` is
ever written (atomically, through a temp file beside it), and an existing ``--out`` that is not
a drive file is refused before anything starts. Replay a saved drive with
``python -m experiment replay --drive FILE``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
from pathlib import Path

import numpy as np

from experiment import drives as drive_files
from jaxcross.view.render import CAR_COLOURS


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="drives.json", help="drive file to append to")
    drive_files.add_direction_argument(parser)
    parser.add_argument("--pedestrian", choices=("random", "keyboard"), default="random",
                        help="random, or keyboard (IJKL, 2 px per key)")
    parser.add_argument("--preset", choices=("paper", "reference"), default="paper",
                        help="env preset the drive is recorded in (paper)")
    parser.add_argument("--colour", choices=CAR_COLOURS, default=None,
                        help="car colour (default: drawn per drive)")
    parser.add_argument("--seed", type=int, default=None,
                        help="first drive's seed (default: from the clock); +1 per drive")
    parser.add_argument("--name", default="drive", help="name prefix of the saved drives")
    parser.add_argument("--source", default="record-drive", help="stored in each drive")
    parser.add_argument("--drives", type=int, default=None, help="stop after N saved drives")
    parser.add_argument("--scaled", action="store_true", help="scale the window to the desktop")
    parser.add_argument("--fps", type=int, default=60, help=argparse.SUPPRESS)


def drive_from_episode(episode, *, name: str, preset: str, source: str = "record-drive",
                       recorded_at: str | None = None) -> drive_files.Drive:
    """The drive a finished LiveEpisode recorded (keyboard pedestrian: its moves too)."""
    tr = episode.trajectory
    keyboard = episode.ped_control in ("keyboard", "scripted")
    return drive_files.Drive(
        name=name, direction=tr.direction, colour=tr.colour, actions=tuple(tr.actions),
        source=source, preset=preset, pedestrian="keyboard" if keyboard else "random",
        seed=tr.seed,
        recorded_at=recorded_at or dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        outcome=tr.outcome,
        pedestrian_moves=tuple(tr.ped_moves) if keyboard else None,
    )


def _check_out(out: Path) -> None:
    if out.is_dir():
        raise drive_files.DriveError(f"--out {out} is a directory; name a .json file")
    if not out.parent.is_dir():
        raise drive_files.DriveError(f"--out {out}: folder {out.parent} does not exist")
    if out.exists():
        drive_files.load(out)  # refuse a file that is not ours before anyone drives


def main(args) -> int:
    out = Path(args.out)
    try:
        _check_out(out)
    except drive_files.DriveError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    from experiment import live
    from jaxcross.core.presets import make_params

    params = make_params(args.preset)
    live.warm_up(params)
    seed0 = args.seed if args.seed is not None else int(dt.datetime.now().timestamp()) % 2**31
    choose = np.random.default_rng(seed0)
    saved: list[drive_files.Drive] = []

    def episodes():
        k = 0
        while args.drives is None or len(saved) < args.drives:
            seed = seed0 + k
            direction = int(choose.integers(2)) if args.direction is None else args.direction
            colour = args.colour or CAR_COLOURS[int(choose.integers(len(CAR_COLOURS)))]
            yield live.LiveEpisode(params, live.KeyboardDriver(live.ARROWS_WASD),
                                   args.pedestrian, colour, direction, seed,
                                   ped_keys=live.IJKL)
            k += 1

    def on_done(episode) -> None:
        if episode.trajectory.outcome == "aborted":
            print("drive aborted; not saved")
            return
        drive = drive_from_episode(episode, name=f"{args.name}_{episode.seed}",
                                   preset=args.preset, source=args.source)
        stored = drive_files.append(out, drive)
        saved.append(stored)
        print(f"saved {stored.name}: {stored.direction}, {stored.outcome} after "
              f"{len(stored.actions)} steps -> {out}")

    try:
        live.run_window(episodes(), fps=args.fps, scaled=args.scaled, on_done=on_done)
    except drive_files.DriveError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0
