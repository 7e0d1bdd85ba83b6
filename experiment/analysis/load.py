"""Reading and validating session folders.

``load_sessions(dir)`` reads every ``dir/<participant>/`` (``trials.csv`` + ``session.json``),
checks it against the data contract and returns the usable trials as one column-wise
``Dataset`` plus a list of ``Problem`` s naming every session that was not used as-is:

* ``bad`` — skipped entirely: ``trials.csv`` or ``session.json`` missing or unreadable, missing
  columns, a value out of range, duplicate or non-contiguous trial numbers, a participant name
  that does not match the folder, more trials than the design, or marked finished with trials
  missing.
* ``partial`` — fewer trials than the design and not finished; kept, and each analysis uses
  such a session only where it has the trials that analysis needs (every table says how many
  partial sessions it holds).
* ``excluded`` — valid, but its design (blocks × trials per block) differs from the majority's,
  so its trial numbers do not mean the same thing; skipped.
* ``warning`` — used, with something worth knowing (missing trajectory files, unexpected extra
  columns, a complete session whose finished flag is unset, a torn last row).

A torn last row — the bytes after the file's last newline, what a crash mid-write leaves and
what the storage drops on resume (that trial runs again) — is never read as a trial, even where
its cut cells would parse: the complete rows are used and the tail is reported as a warning.
"""

from __future__ import annotations

import csv
import io
import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from experiment.analysis import schema
from experiment.analysis.contract import (
    FLOAT_COLUMNS,
    INT_COLUMNS,
    Design,
    check_row,
    design_from_config,
)

MAX_ERRORS_SHOWN = 3


class AnalysisError(Exception):
    """Input the analysis cannot work with (missing folder, no usable sessions)."""


@dataclass(frozen=True)
class Problem:
    """A session the analysis did not use as-is; ``kind`` is bad, partial, excluded or warning."""

    participant: str
    kind: str
    message: str
    path: str = ""

    def __str__(self) -> str:
        return f"{self.participant} [{self.kind}]: {self.message}"


@dataclass
class SessionInfo:
    participant: str
    path: Path
    n_trials: int
    design: Design
    finished: bool
    partial: bool
    seed: object = None
    software_version: str | None = None
    zoo_sha256: str | None = None
    config: dict = field(default_factory=dict)


@dataclass
class Dataset:
    """All usable trials, column-wise: ``ds["rating_speed"]`` is one value per trial row.

    Every ``trials.csv`` column is present (ints as int arrays, θ/ratings/times/distances as float
    arrays with NaN for empty cells, the rest as str arrays), plus ``rating_mean`` (mean of the
    three aspect ratings) and ``pidx`` (row → index into ``participants``). Rows are sorted by
    participant, then trial."""

    columns: dict[str, np.ndarray]
    sessions: list[SessionInfo]
    design: Design

    @property
    def participants(self) -> tuple[str, ...]:
        return tuple(s.participant for s in self.sessions)

    @property
    def partial(self) -> frozenset[str]:
        return frozenset(s.participant for s in self.sessions if s.partial)

    @property
    def partial_mask(self) -> np.ndarray:
        """One bool per participant: True for partial sessions."""
        return np.array([s.partial for s in self.sessions], dtype=bool)

    def __len__(self) -> int:
        return len(self.columns["trial"])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def matrix(self, column: str) -> np.ndarray:
        """(participants × trials) float array of ``column``, NaN where a trial is missing."""
        out = np.full((len(self.sessions), self.design.n_trials), np.nan)
        out[self.columns["pidx"], self.columns["trial"] - 1] = self.columns[column]
        return out

    def without(self, participants) -> Dataset:
        """A copy with these participants' sessions and trials removed."""
        drop = set(participants)
        keep = [i for i, s in enumerate(self.sessions) if s.participant not in drop]
        remap = np.full(len(self.sessions), -1)
        remap[keep] = np.arange(len(keep))
        rows = np.isin(self.columns["pidx"], keep)
        columns = {k: v[rows] for k, v in self.columns.items()}
        columns["pidx"] = remap[columns["pidx"]]
        return Dataset(columns, [self.sessions[i] for i in keep], self.design)

    def type_matrix(self) -> np.ndarray:
        """(participants × trials) array of trial types, '' where a trial is missing."""
        out = np.full((len(self.sessions), self.design.n_trials), "", dtype=object)
        out[self.columns["pidx"], self.columns["trial"] - 1] = self.columns["trial_type"]
        return out


def _split_torn_tail(data: bytes) -> tuple[bytes, bytes]:
    """(complete lines, torn tail): rows are written whole with their newline, so anything
    after the last newline was cut mid-write. A file without any newline is returned whole (a
    header torn at creation is then reported as missing columns)."""
    end = data.rfind(b"\n") + 1
    if end == 0:
        return data, b""
    return data[:end], data[end:]


def _read_session(folder: Path) -> tuple[SessionInfo | None, list[dict], list[Problem]]:
    """Validate one session folder; (info, rows, problems). info is None for a bad session."""
    name = folder.name
    problems: list[Problem] = []

    def bad(message: str):
        return None, [], [Problem(name, "bad", message, str(folder))]

    meta_path = folder / "session.json"
    if not meta_path.is_file():
        return bad("session.json missing")
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        return bad(f"session.json unreadable ({type(exc).__name__}: {exc})")
    if not isinstance(meta, dict):
        return bad("session.json is not a JSON object")
    if meta.get("participant") not in (None, name):
        return bad(f"session.json names participant {meta.get('participant')!r}, "
                   f"folder is {name!r}")
    config = meta.get("config") if isinstance(meta.get("config"), dict) else {}
    design = design_from_config(config)

    csv_path = folder / "trials.csv"
    if not csv_path.is_file():
        return bad("trials.csv missing")
    try:
        data = csv_path.read_bytes()
        complete, torn = _split_torn_tail(data)
        text = complete.decode("utf-8")
        records = [r for r in csv.reader(io.StringIO(text, newline=""), strict=True) if r]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        return bad(f"trials.csv unreadable ({type(exc).__name__}: {exc})")
    if torn:
        problems.append(Problem(name, "warning", f"trials.csv ends in a torn row ({len(torn)} "
                                f"bytes after the last complete row, left by a crash mid-write; "
                                f"that trial reruns on resume): not used", str(folder)))
    if not records:
        return bad("trials.csv is empty (no header)")
    header = [h.strip() for h in records[0]]
    missing = [c for c in schema.COLUMNS if c not in header]
    if missing:
        return bad(f"trials.csv lacks columns: {', '.join(missing)}")
    if len(set(header)) != len(header):
        return bad("trials.csv repeats a column name")
    extra = [h for h in header if h not in schema.COLUMNS]
    if extra:
        problems.append(Problem(name, "warning", f"extra columns ignored: {', '.join(extra)}",
                                str(folder)))

    rows, errors = [], []
    for line_no, record in enumerate(records[1:], start=2):
        if len(record) != len(header):
            errors.append(f"line {line_no} has {len(record)} fields, header has {len(header)}")
            continue
        row, row_errors = check_row(dict(zip(header, record, strict=True)), design)
        errors.extend(f"line {line_no}: {e}" for e in row_errors)
        rows.append(row)
    if errors:
        extra = len(errors) - MAX_ERRORS_SHOWN
        more = f" (+{extra} more)" if extra > 0 else ""
        return bad("trials.csv " + "; ".join(errors[:MAX_ERRORS_SHOWN]) + more)
    foreign = sorted({r["participant"] for r in rows} - {name})
    if foreign:
        return bad(f"trials.csv has rows for participant {', '.join(map(repr, foreign))}, "
                   f"folder is {name!r}")
    counts = Counter(r["trial"] for r in rows)
    dupes = sorted(t for t, c in counts.items() if c > 1)
    if dupes:
        return bad(f"duplicate trial numbers: {', '.join(map(str, dupes))}")
    rows.sort(key=lambda r: r["trial"])
    n = len(rows)
    if [r["trial"] for r in rows] != list(range(1, n + 1)):
        gaps = sorted(set(range(1, max(counts) + 1)) - set(counts))
        return bad(f"trials missing in the middle: {', '.join(map(str, gaps))}")

    finished = bool(meta.get("finished", False))
    partial = n < design.n_trials
    if partial and finished:
        return bad(f"marked finished but has {n} of {design.n_trials} trials")
    if partial:
        problems.append(Problem(name, "partial", f"{n} of {design.n_trials} trials "
                                f"(session not finished)", str(folder)))
    elif not finished:
        problems.append(Problem(name, "warning", "all trials present but session.json says "
                                "finished: false; used as complete", str(folder)))
    missing_traj = [r["trial"] for r in rows
                    if not (folder / "trajectories" / f"trial_{r['trial']:02d}.json").is_file()]
    if missing_traj:
        shown = ", ".join(map(str, missing_traj[:8])) + (" …" if len(missing_traj) > 8 else "")
        problems.append(Problem(name, "warning", f"trajectory files missing for "
                                f"{len(missing_traj)} trial(s): {shown}", str(folder)))
    info = SessionInfo(
        participant=name, path=folder, n_trials=n, design=design, finished=finished,
        partial=partial, seed=meta.get("seed"), software_version=meta.get("software_version"),
        zoo_sha256=meta.get("zoo_sha256"), config=config,
    )
    return info, rows, problems


def _session_folders(root: Path) -> tuple[list[Path], list[Problem]]:
    if (root / "trials.csv").is_file() or (root / "session.json").is_file():
        return [root], []  # a single session folder given directly
    folders, problems = [], []
    for child in sorted(root.iterdir()):
        if not child.is_dir() or child.name.startswith((".", "_")):
            continue
        if (child / "trials.csv").exists() or (child / "session.json").exists():
            folders.append(child)
        else:
            problems.append(Problem(child.name, "warning", "not a session folder (no "
                                    "trials.csv, no session.json); ignored", str(child)))
    return folders, problems


def _empty_columns() -> dict[str, np.ndarray]:
    cols = {}
    for name in schema.COLUMNS:
        if name in INT_COLUMNS:
            cols[name] = np.zeros(0, dtype=int)
        elif name in FLOAT_COLUMNS:
            cols[name] = np.zeros(0, dtype=float)
        else:
            cols[name] = np.zeros(0, dtype=object)
    return cols


def load_sessions(sessions_dir) -> tuple[Dataset, list[Problem]]:
    """Read and validate every session under ``sessions_dir`` (or that one session folder).

    Returns the usable trials and the problems found, bad, partial, excluded and warnings, each
    naming its session. Raises ``AnalysisError`` if ``sessions_dir`` is not a folder."""
    root = Path(sessions_dir)
    if not root.is_dir():
        raise AnalysisError(f"sessions folder {str(root)!r} does not exist")
    folders, problems = _session_folders(root)
    read = []
    for folder in folders:
        info, rows, found = _read_session(folder)
        problems.extend(found)
        if info is not None:
            read.append((info, rows))

    designs = Counter(info.design for info, _ in read)
    design = designs.most_common(1)[0][0] if designs else Design()
    sessions, all_rows = [], []
    for info, rows in read:
        if info.design != design:
            problems.append(Problem(info.participant, "excluded", f"design {info.design} "
                                    f"differs from the majority's {design}", str(info.path)))
            continue
        sessions.append(info)
        all_rows.append(rows)

    columns = _empty_columns()
    if sessions:
        flat = [r for rows in all_rows for r in rows]
        for name in schema.COLUMNS:
            if name in INT_COLUMNS:
                columns[name] = np.array([r[name] for r in flat], dtype=int)
            elif name in FLOAT_COLUMNS:
                columns[name] = np.array([r[name] for r in flat], dtype=float)
            else:
                columns[name] = np.array([r[name] for r in flat], dtype=object)
        columns["pidx"] = np.repeat(np.arange(len(sessions)), [len(rows) for rows in all_rows])
    else:
        columns["pidx"] = np.zeros(0, dtype=int)
    columns["rating_mean"] = (
        np.mean([columns[c] for c in schema.RATING_COLUMNS], axis=0)
        if len(columns["trial"]) else np.zeros(0)
    )
    order = {"bad": 0, "excluded": 1, "partial": 2, "warning": 3}
    problems.sort(key=lambda p: (order.get(p.kind, 9), p.participant))
    return Dataset(columns, sessions, design), problems
