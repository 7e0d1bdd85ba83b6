"""Recorded car drives: a documented JSON format, validation, atomic saving, the shipped defaults.

A drive file is one JSON object::

    {
      "format": "jaxcross-drive",
      "version": 1,
      "drives": [
        {
          "name": "H_l/traj_0",                 unique within the file
          "direction": "right_to_left",         or "left_to_right"
          "colour": "white",                    one of the renderer's eight car colours
          "actions": [24, 18, 24, ...],         action ids 0..24, one per env step
          "source": "...",                      free text: who/what recorded it
          "preset": "paper",                    preset it was recorded in ("paper"|"reference")
          "pedestrian": "random",               "random" (env draws, seeded) | "keyboard"
          "seed": 0,                            int: seeds the random pedestrian's draws
          "recorded_at": "2025-01-01T12:00:00+00:00"   ISO-8601 string, or null if unknown
          -- optional --
          "outcome": "goal",                    goal | collision | timeout | end_of_drive
          "pedestrian_moves": [[2, 0], ...]     keyboard pedestrian: px per step, so a replay
                                                 reproduces the pedestrian too
        }
      ]
    }

Actions are the env's ids (``a < 24``: direction ``a % 8`` at ``a // 8 + 1`` px; 24 no-op), so
replaying ``actions`` through ``jaxcross.step_*`` reproduces the car's trajectory exactly: the
car's dynamics do not depend on the pedestrian or the reward preset. Unknown extra keys are kept.

The 10 drives of the original study (``human_trajectories.json``: unit key vectors, 3 px each)
are converted by :func:`convert_study_recordings` and shipped as ``experiment/data/
human_drives.json`` (:func:`default_human_drives`). Their ``"left"`` recordings drive leftwards
(right_to_left), ``"right"`` ones rightwards (left_to_right): replayed so, each makes progress
towards its goal (checked in tests/test_replay.py). The recordings run on past the goal; the
episode simply ends there. Regenerate with ``python -m experiment.drives SRC [OUT]``.
"""

from __future__ import annotations

import json
import os
import sys
from argparse import ArgumentTypeError
from dataclasses import asdict, dataclass, field
from pathlib import Path

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

from jaxcross.core.actions import moves_to_actions  # noqa: E402
from jaxcross.io import atomic_write  # noqa: E402
from jaxcross.spec import PRESETS  # noqa: E402
from jaxcross.view.render import CAR_COLOURS  # noqa: E402

FORMAT = "jaxcross-drive"
VERSION = 1
DIRECTIONS = ("left_to_right", "right_to_left")  # index = the env's direction id
PEDESTRIANS = ("random", "keyboard")
OUTCOMES = ("goal", "collision", "timeout", "end_of_drive")
DEFAULT_PATH = Path(__file__).resolve().parent / "data" / "human_drives.json"
_STUDY_DIRECTION = {"left": "right_to_left", "right": "left_to_right"}  # which way it drives


class DriveError(ValueError):
    """A drive file that cannot be used; the message is one line naming the problem."""


def add_direction_argument(parser) -> None:
    """``--direction left_to_right|right_to_left|random`` (the way the car drives), with the
    study's short names ``right`` and ``left`` kept as aliases; ``args.direction`` is the env's
    direction id, or None for random."""
    parser.add_argument("--direction", type=_direction_id, default=None,
                        metavar="{left_to_right,right_to_left,random}",
                        help="which way the car drives (default: random per episode); "
                             "aliases: right = left_to_right, left = right_to_left")


def _direction_id(text: str) -> int | None:
    name = _STUDY_DIRECTION.get(text, text)
    if name == "random":
        return None
    if name not in DIRECTIONS:
        raise ArgumentTypeError(f"choose left_to_right, right_to_left or random (or the "
                                f"aliases right, left), not {text!r}")
    return DIRECTIONS.index(name)


@dataclass(frozen=True)
class Drive:
    """One recorded drive (see the module docstring for the JSON fields)."""

    name: str
    direction: str
    colour: str
    actions: tuple[int, ...]
    source: str = ""
    preset: str = "paper"
    pedestrian: str = "random"
    seed: int = 0
    recorded_at: str | None = None
    outcome: str | None = None
    pedestrian_moves: tuple[tuple[float, float], ...] | None = None
    extra: dict = field(default_factory=dict, hash=False, compare=False)

    @property
    def direction_id(self) -> int:
        return DIRECTIONS.index(self.direction)

    def to_json(self) -> dict:
        d = asdict(self)
        extra = d.pop("extra")
        d["actions"] = list(self.actions)
        if self.pedestrian_moves is None:
            d.pop("pedestrian_moves")
        else:
            d["pedestrian_moves"] = [list(m) for m in self.pedestrian_moves]
        if self.outcome is None:
            d.pop("outcome")
        return {**extra, **d}


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def drive_from_json(d, where: str = "drive") -> Drive:
    """Validate one drive object; DriveError naming the first bad field."""
    if not isinstance(d, dict):
        raise DriveError(f"{where} is not a JSON object")
    for key in ("name", "direction", "colour", "actions"):
        if key not in d:
            raise DriveError(f"{where} has no {key!r}")
    name = d["name"]
    if not isinstance(name, str) or not name:
        raise DriveError(f"{where}: name must be a non-empty string")
    where = f"{where} {name!r}"
    checks = (
        ("direction", DIRECTIONS), ("colour", CAR_COLOURS), ("preset", PRESETS),
        ("pedestrian", PEDESTRIANS),
    )
    for key, allowed in checks:
        if key in d and d[key] not in allowed:
            raise DriveError(f"{where}: {key} {d[key]!r} is not one of {', '.join(allowed)}")
    actions = d["actions"]
    if not isinstance(actions, list) or not all(_is_int(a) and 0 <= a <= 24 for a in actions):
        raise DriveError(f"{where}: actions must be a list of action ids 0..24")
    seed = d.get("seed", 0)
    if not _is_int(seed):
        raise DriveError(f"{where}: seed must be an int")
    for key in ("source", "recorded_at"):
        if d.get(key) is not None and not isinstance(d[key], str):
            raise DriveError(f"{where}: {key} must be a string")
    outcome = d.get("outcome")
    if outcome is not None and outcome not in OUTCOMES:
        raise DriveError(f"{where}: outcome {outcome!r} is not one of {', '.join(OUTCOMES)}")
    moves = d.get("pedestrian_moves")
    if moves is not None:
        ok = isinstance(moves, list) and all(
            isinstance(m, list) and len(m) == 2
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in m)
            for m in moves
        )
        if not ok:
            raise DriveError(f"{where}: pedestrian_moves must be a list of [dx, dy] numbers")
        moves = tuple((float(m[0]), float(m[1])) for m in moves)
    known = set(Drive.__dataclass_fields__) - {"extra"}
    return Drive(
        name=name, direction=d["direction"], colour=d["colour"], actions=tuple(actions),
        source=d.get("source") or "", preset=d.get("preset", "paper"),
        pedestrian=d.get("pedestrian", "random"), seed=seed, recorded_at=d.get("recorded_at"),
        outcome=outcome, pedestrian_moves=moves,
        extra={k: v for k, v in d.items() if k not in known},
    )


def parse(doc, where: str = "drive file") -> list[Drive]:
    """Validate a whole drive document (already parsed JSON)."""
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise DriveError(f"{where} is not a {FORMAT} file")
    if doc.get("version") != VERSION:
        raise DriveError(f"{where} has version {doc.get('version')!r}; only {VERSION} is known")
    raw = doc.get("drives")
    if not isinstance(raw, list):
        raise DriveError(f"{where}: 'drives' must be a list")
    drives = [drive_from_json(d, f"{where}: drives[{i}]") for i, d in enumerate(raw)]
    names = [d.name for d in drives]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise DriveError(f"{where}: repeated drive names: {', '.join(dupes)}")
    return drives


def load(path) -> list[Drive]:
    """All drives of a drive file; DriveError (one line) for a missing or invalid file."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise DriveError(f"cannot read drive file {path}: {e.strerror or e}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DriveError(f"drive file {path} is not valid JSON ({e})") from None
    except RecursionError:
        raise DriveError(f"drive file {path} is nested too deeply to be a drive file") from None
    return parse(doc, f"drive file {path}")


def dumps(drives) -> str:
    """The file's text: a small header, then one drive per line (diff-friendly)."""
    rows = ",\n".join("  " + json.dumps(d.to_json()) for d in drives)
    body = f"[\n{rows}\n ]" if rows else "[]"
    return f'{{\n "format": "{FORMAT}",\n "version": {VERSION},\n "drives": {body}\n}}\n'


def save(path, drives) -> Path:
    """Write ``drives`` to exactly ``path``, atomically (temp file beside it, then rename)."""
    path = Path(path)
    drives = list(drives)
    parse(json.loads(dumps(drives)))  # never write a file load() would refuse
    atomic_write(path, dumps(drives).encode("utf-8"))
    return path


def append(path, drive: Drive) -> Drive:
    """Add one drive to the file at ``path`` (created if missing), keeping every drive in it.

    A taken name gets a ``-2``, ``-3``, ... suffix; the stored drive is returned. An existing
    file that is not a valid drive file is refused (DriveError), never overwritten.
    """
    path = Path(path)
    existing = load(path) if path.exists() else []
    names = {d.name for d in existing}
    name, k = drive.name, 2
    while name in names:
        name, k = f"{drive.name}-{k}", k + 1
    stored = Drive(**{**drive.__dict__, "name": name})
    save(path, [*existing, stored])
    return stored


def default_human_drives() -> list[Drive]:
    """The study's 10 human drives, shipped with the package (H_l/* right_to_left, H_r/* l→r)."""
    return load(DEFAULT_PATH)


def find(drives, name: str) -> Drive:
    for d in drives:
        if d.name == name:
            return d
    raise DriveError(f"no drive named {name!r} (have: {', '.join(d.name for d in drives)})")


def convert_study_recordings(src) -> list[Drive]:
    """The study's ``human_trajectories.json`` as drives: each unit key vector → a 3 px action."""
    src = Path(src)
    raw = json.loads(src.read_text(encoding="utf-8"))
    drives = []
    for i, (name, rec) in enumerate(raw.items()):
        drives.append(Drive(
            name=name,
            direction=_STUDY_DIRECTION[rec["direction"]],
            colour=rec["colour"],
            actions=tuple(int(a) for a in moves_to_actions(rec["moved"], speed=3)),
            source=f"original study, {src.name} {name!r} (unit key vectors at 3 px)",
            preset="paper",
            pedestrian="random",
            seed=i,
            recorded_at=None,
        ))
    return drives


def main(argv=None) -> int:
    """``python -m experiment.drives SRC [OUT]``: convert the study's recordings."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) not in (1, 2):
        print("usage: python -m experiment.drives human_trajectories.json [OUT]", file=sys.stderr)
        return 2
    out = save(args[1] if len(args) == 2 else DEFAULT_PATH, convert_study_recordings(args[0]))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
