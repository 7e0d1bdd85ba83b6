"""Crash-safe session files: one folder per participant, one CSV row per trial, resume.

Layout of ``DIR/<participant>/``::

    session.json              configuration, seed, software version, zoo sha256, finished flag
    trials.csv                header + one row per completed trial (columns: ``COLUMNS``)
    trajectories/trial_NN.json   {"car": [[l, t], ...], "pedestrian": [[l, t] | null, ...],
                                  "actions": [...], ...} of trial NN (01, 02, ...)
    selector.json             a model-based selector's state after the last trial (not with
                              the default ``paper`` selector, whose state is the last row)

Write protocol after each trial: the trajectory file atomically (temp file, fsync, ``os.replace``,
fsync of the folder), *then* the CSV row as one ``write`` of one line to the append-only file,
then fsync, then (model-based selectors) ``selector.json`` atomically. A process killed at any
moment therefore leaves every completed trial intact, plus at most a torn last line (a row cut
mid-write, without its newline) and a selector snapshot one trial behind (the rows are the
truth: a resumed session replays them and checks its beliefs against the snapshot). On start:

* ``session.json`` says finished → refused (:class:`SessionFinishedError`), never overwritten;
* unfinished → resumed: a torn last line is dropped and the file truncated to the last complete
  row (that trial runs again), the identity (config, seed, zoo sha256, human drives) must match
  the new run's or it is refused (:class:`SessionMismatchError`);
* a second process on the same folder is refused while the first holds its lock.

Participant IDs are pseudonyms: ``[A-Za-z0-9][A-Za-z0-9_-]{0,63}``, no path separators, no
``..``, and the resolved folder must lie inside DIR. No personal data is stored anywhere.

``durable=False`` skips the fsyncs (still the same files in the same order): a killed process
loses nothing either way — the kernel keeps what was written — only a power cut could. The
simulator uses it for speed; real sessions keep the default.

Fault injection for the crash test: if the environment variable ``JAXCROSS_TORN_WRITE_PAUSE_S``
is set, each CSV row is written in two halves with that pause between, so a kill can land
mid-row on purpose.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import time
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path

from experiment.participants import session_folder, validate_participant
from experiment.trials import COLUMNS, csv_line
from jaxcross.io import atomic_write
from jaxcross.paths import cannot_write

try:  # POSIX advisory lock: one process per session folder
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None

FORMAT = "jaxcross-session"
FORMAT_VERSION = 1
SESSION_FILE = "session.json"
TRIALS_FILE = "trials.csv"
TRAJECTORY_DIR = "trajectories"
SELECTOR_FILE = "selector.json"
LOCK_FILE = ".lock"
IDENTITY_KEYS = ("config", "seed", "zoo_sha256", "human_drives")
_PAUSE_ENV = "JAXCROSS_TORN_WRITE_PAUSE_S"


class StorageError(ValueError):
    """A session folder that cannot be used as asked; the message is one line."""


class SessionFinishedError(StorageError):
    """The session folder holds a finished session (never overwritten)."""


class SessionMismatchError(StorageError):
    """An unfinished session exists but was started with another config, seed or zoo."""


def now_iso() -> str:
    """The current time, ISO-8601 in UTC with milliseconds."""
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def trajectory_name(trial: int) -> str:
    return f"trial_{trial:02d}.json"


def check_root(root) -> Path:
    """``root`` if a sessions folder can be made or written there; StorageError (one line)
    naming the reason otherwise. Checked before any work, and creates nothing (a session quit
    before its first trial leaves no folder)."""
    reason = cannot_write(root, folder=True)
    if reason:
        raise StorageError(f"sessions folder {root} {reason}")
    return Path(root)


# ---------------------------------------------------------------------------------- files


def _json_bytes(obj, indent: int | None = 2) -> bytes:
    seps = None if indent else (",", ":")
    return (json.dumps(obj, indent=indent, separators=seps, allow_nan=False) + "\n").encode()


class SessionStore:
    """The files of one participant's session; ``open`` it, ``append_trial`` per trial,
    ``finish`` at the end. Use as a context manager to release the folder lock."""

    def __init__(self, root, participant: str, *, durable: bool = True):
        self.participant = validate_participant(participant)
        self.root = Path(root)
        self.folder = session_folder(root, participant)
        self.durable = durable
        self.meta: dict = {}
        self.rows: list[dict[str, str]] = []
        self.repaired: str | None = None
        """What ``open`` repaired (a torn last line), or None."""
        self.selector_snapshot = None
        """A callable returning the selector state to save after each trial
        (``Session.selector_snapshot``), or None; set by ``start_session``."""
        self._lock_fd: int | None = None

    # -- paths ---------------------------------------------------------------------------

    @property
    def session_path(self) -> Path:
        return self.folder / SESSION_FILE

    @property
    def trials_path(self) -> Path:
        return self.folder / TRIALS_FILE

    @property
    def trajectory_dir(self) -> Path:
        return self.folder / TRAJECTORY_DIR

    @property
    def selector_path(self) -> Path:
        return self.folder / SELECTOR_FILE

    def read_selector(self) -> dict | None:
        """The saved selector snapshot, if any (StorageError if unreadable)."""
        snapshot = self._read_json(self.selector_path)
        if snapshot is None:
            return None
        if not isinstance(snapshot, dict):
            raise StorageError(f"session {self.participant!r}: {self.selector_path} is not a "
                               f"selector snapshot")
        return snapshot

    def _read_json(self, path: Path):
        """The JSON value in ``path``, None if there is no such file (StorageError if
        unreadable)."""
        if not path.is_file():
            return None
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise StorageError(f"session {self.participant!r}: {path} is unreadable "
                               f"({e})") from None

    def __enter__(self) -> SessionStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- opening -------------------------------------------------------------------------

    def exists(self) -> bool:
        return self.session_path.is_file()

    def read_meta(self) -> dict | None:
        """``session.json`` if there is one (StorageError if unreadable)."""
        meta = self._read_json(self.session_path)
        if meta is None:
            return None
        if not isinstance(meta, dict) or meta.get("participant") != self.participant:
            raise StorageError(f"session {self.participant!r}: {self.session_path} is not this "
                               f"participant's session file")
        return meta

    def open(self, identity: Mapping, info: Mapping | None = None) -> list[dict[str, str]]:
        """Create the session, or resume an unfinished one; returns the rows already stored.

        ``identity`` (config, seed, zoo_sha256, human_drives) must equal a resumed session's;
        ``info`` (software_version, zoo name, ...) is stored, and each run is logged."""
        missing = [k for k in IDENTITY_KEYS if k not in identity]
        if missing:
            raise ValueError(f"identity lacks {', '.join(missing)}")
        identity = json.loads(json.dumps(dict(identity)))  # plain JSON types, for comparing
        try:
            self.folder.parent.mkdir(parents=True, exist_ok=True)
            self.folder.mkdir(exist_ok=True)
            self._lock()
            meta = self.read_meta()
            if meta is not None and meta.get("finished"):
                raise SessionFinishedError(
                    f"session {self.participant!r} in {self.folder} is finished; never "
                    f"overwritten (choose another participant ID)")
            if meta is None:
                self._create(identity, info or {})
            else:
                self._resume(meta, identity, info or {})
        except OSError as e:  # read-only folder, a file in the way, disk full, ...
            self.close()
            raise StorageError(f"session {self.participant!r}: cannot write {self.folder} "
                               f"({e.strerror or e})") from None
        except BaseException:
            self.close()
            raise
        return list(self.rows)

    def _lock(self) -> None:
        if fcntl is None:
            return
        fd = os.open(self.folder / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise StorageError(f"session {self.participant!r} is open in another process "
                               f"({self.folder})") from None
        self._lock_fd = fd

    def close(self) -> None:
        if self._lock_fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._lock_fd)
            self._lock_fd = None

    def _create(self, identity: dict, info: Mapping) -> None:
        if self.trials_path.exists():
            rows = self._read_rows()
            if rows:
                raise StorageError(f"session {self.participant!r}: {self.trials_path} has "
                                   f"{len(rows)} trials but no {SESSION_FILE}; refusing to "
                                   f"overwrite it")
        self.trajectory_dir.mkdir(exist_ok=True)
        started = now_iso()
        self.meta = {
            "format": FORMAT, "format_version": FORMAT_VERSION,
            "participant": self.participant, **identity, **dict(info),
            "created_at": started,
            "runs": [{"started_at": started, "first_trial": 1, **dict(info)}],
            "finished": False, "finished_at": None,
        }
        atomic_write(self.session_path, _json_bytes(self.meta), self.durable)
        atomic_write(self.trials_path, csv_line(COLUMNS), self.durable)
        self.rows = []

    def _resume(self, meta: dict, identity: dict, info: Mapping) -> None:
        for key in IDENTITY_KEYS:
            if meta.get(key) != identity[key]:
                raise SessionMismatchError(
                    f"session {self.participant!r} in {self.folder} was started with another "
                    f"{key} ({_difference(meta.get(key), identity[key])}); resume "
                    f"it with the same settings or use another participant ID")
        self.trajectory_dir.mkdir(exist_ok=True)
        for stale in self.trajectory_dir.glob(".*.tmp"):
            with contextlib.suppress(OSError):
                stale.unlink()
        if not self.trials_path.exists():
            atomic_write(self.trials_path, csv_line(COLUMNS), self.durable)
        self.rows = self._read_rows(repair=True)
        runs = list(meta.get("runs") or [])
        runs.append({"started_at": now_iso(), "first_trial": len(self.rows) + 1, **dict(info)})
        self.meta = {**meta, **dict(info), "runs": runs}
        atomic_write(self.session_path, _json_bytes(self.meta), self.durable)

    def _read_rows(self, repair: bool = False) -> list[dict[str, str]]:
        """The complete rows of trials.csv; a torn last line is cut off (when ``repair``)."""
        path = self.trials_path
        data = path.read_bytes()
        header = csv_line(COLUMNS)
        if not data.startswith(header):
            if header.startswith(data) and repair:  # header itself torn (crash at creation)
                atomic_write(path, header, self.durable)
                self.repaired = "rewrote a torn header"
                return []
            first = data.split(b"\n", 1)[0][:120].decode("utf-8", "replace")
            raise StorageError(f"session {self.participant!r}: {path} does not start with the "
                               f"expected header (found {first!r})")
        end = data.rfind(b"\n") + 1
        if end < len(data):
            if not repair:
                raise StorageError(f"session {self.participant!r}: {path} ends in a torn line")
            with open(path, "r+b") as f:
                f.truncate(end)
                f.flush()
                if self.durable:
                    os.fsync(f.fileno())
            self.repaired = (f"dropped a torn last line ({len(data) - end} bytes) of "
                             f"{path.name}")
            data = data[:end]
        try:
            text = data[len(header):].decode("utf-8")
            records = list(csv.reader(io.StringIO(text), strict=True))
        except (UnicodeDecodeError, csv.Error) as e:
            raise StorageError(f"session {self.participant!r}: {path} is corrupt ({e})") from None
        rows = []
        for i, rec in enumerate(records, start=1):
            if len(rec) != len(COLUMNS):
                raise StorageError(f"session {self.participant!r}: {path} row {i} has "
                                   f"{len(rec)} fields, expected {len(COLUMNS)}")
            row = dict(zip(COLUMNS, rec, strict=True))
            if row["trial"] != str(i) or row["participant"] != self.participant:
                raise StorageError(f"session {self.participant!r}: {path} row {i} is trial "
                                   f"{row['trial']!r} of {row['participant']!r}; expected "
                                   f"trial {i} (duplicate or missing rows)")
            rows.append(row)
        return rows

    # -- writing -------------------------------------------------------------------------

    def append_trial(self, row: Mapping[str, str], trajectory: Mapping) -> None:
        """Save one completed trial: its trajectory file, then its CSV row (flushed, fsynced)."""
        if self._lock_fd is None and fcntl is not None:
            raise StorageError("the session store is not open")
        trial = len(self.rows) + 1
        if str(row.get("trial")) != str(trial):
            raise ValueError(f"next row must be trial {trial}, got {row.get('trial')!r}")
        if list(row) != list(COLUMNS):
            raise ValueError("a trial row must have exactly the COLUMNS, in order")
        atomic_write(self.trajectory_dir / trajectory_name(trial),
                     _json_bytes(dict(trajectory), indent=None), self.durable)
        line = csv_line([row[c] for c in COLUMNS])
        fd = os.open(self.trials_path, os.O_WRONLY | os.O_APPEND)
        try:
            pause = float(os.environ.get(_PAUSE_ENV) or 0)
            if pause > 0:  # fault injection: make a kill mid-row likely (see module docstring)
                half = len(line) // 2
                _write_all(fd, line[:half])
                time.sleep(pause)
                _write_all(fd, line[half:])
            else:
                _write_all(fd, line)
            if self.durable:
                os.fsync(fd)
        finally:
            os.close(fd)
        self.rows.append(dict(row))
        if self.selector_snapshot is not None:  # after the row: it may lag by one, never lead
            atomic_write(self.selector_path, _json_bytes(self.selector_snapshot(), indent=None),
                         self.durable)

    def finish(self) -> None:
        """Mark the session finished (atomically); it can never be reopened or overwritten."""
        self.meta = {**self.meta, "finished": True, "finished_at": now_iso(),
                     "n_trials": len(self.rows)}
        atomic_write(self.session_path, _json_bytes(self.meta), self.durable)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def _difference(stored, now) -> str:
    """What differs between a stored and a new identity value: the keys of two mappings that
    differ (a key absent from one shows as "unset"), else both values, shortened."""
    if isinstance(stored, Mapping) and isinstance(now, Mapping):
        def shown(d, k):
            return _short(d[k]) if k in d else "unset"

        keys = sorted(k for k in {*stored, *now} if stored.get(k) != now.get(k))
        return "; ".join(f"{k}: {shown(stored, k)} vs now {shown(now, k)}" for k in keys)
    return f"{_short(stored)} vs now {_short(now)}"


def _short(value) -> str:
    text = json.dumps(value, sort_keys=True)
    return text if len(text) <= 60 else text[:57] + "..."


def start_session(root, participant: str, config, *, zoo_sha256: str, drives=(),
                  info: Mapping | None = None, durable: bool = True,
                  selector_options: Mapping | None = None):
    """Open (create or resume) ``root/<participant>`` and the Algorithm 1 state that matches it.

    Returns ``(store, session)``: the session has replayed every stored row's ratings, so its
    ``next_plan()`` is the trial to run next. ``selector_options`` (``Session``'s) start a new
    session; a resumed one keeps the population prior its saved selector state holds (or none),
    whatever prior is given now. Raises StorageError/ValueError with one line."""
    import jaxcross
    from experiment.selectors import resumed_options
    from experiment.session import HumanDrive, Session

    drives = tuple(HumanDrive(str(d.name), str(d.direction)) for d in drives)
    identity = {"config": config.to_dict(), "seed": config.seed, "zoo_sha256": zoo_sha256,
                "human_drives": [[d.name, d.direction] for d in drives]}
    store = SessionStore(root, participant, durable=durable)
    rows = store.open(identity, {"software_version": jaxcross.__version__, **dict(info or {})})
    try:
        snapshot = store.read_selector()
        session = Session.replay(config, drives, rows, snapshot,
                                 resumed_options(selector_options or {}, snapshot))
    except StorageError:
        store.close()
        raise
    except ValueError as e:
        store.close()
        raise StorageError(f"session {participant!r}: stored trials do not match its plan: "
                           f"{e}") from None
    if config.selector != "paper":
        store.selector_snapshot = session.selector_snapshot
    return store, session
