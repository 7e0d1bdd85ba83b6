"""``--prior SESSIONS_DIR``: the bayes selector's population prior from earlier sessions.

Earlier participants' *rated adaptive trials* (θ shown, three stored ratings) are read with the
analysis loader (``experiment.analysis.load.load_sessions``: the same validation as ``analyse``;
bad sessions, and sessions of another design than the folder's majority, are left out), kept
only where the session ran on the same zoo (same θ, different cars: a prior from another zoo
describes other cars), and fitted into a ``experiment.selectors.Prior`` (``population_prior``).

The participant being run is never part of their own prior (``PriorSource.prior(exclude=)``),
so ``--prior`` may name the folder the sessions are written to. The prior, with where it came
from, is part of the selector's saved state: a resumed session takes it from its
``selector.json`` and not from the folder, which may hold more sessions by then
(``experiment.storage.start_session``).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from experiment.selectors import Prior, population_prior


class PriorError(ValueError):
    """A ``--prior`` folder that cannot give a prior (one line)."""


@dataclass(frozen=True)
class PriorSource:
    """The usable observations of a sessions folder, per earlier participant."""

    folder: Path
    observations: Mapping[str, tuple]  # participant → ((θ, ratings), …) of rated adaptive trials
    skipped: tuple[str, ...]  # "participant: why", sessions of the folder that were left out

    def prior(self, exclude: Iterable[str] = ()) -> Prior:
        """The population prior of every participant but ``exclude``; PriorError if none is
        left (e.g. the folder holds only the participant's own earlier session)."""
        drop = set(exclude)
        used = {p: obs for p, obs in self.observations.items() if p not in drop}
        if not used:
            raise PriorError(f"--prior {self.folder}: no earlier participant's rated adaptive "
                             f"trials left once {', '.join(sorted(drop))} (the session being "
                             f"run) is left out")
        return replace(population_prior(list(used.values())), source={
            "folder": str(self.folder), "sessions": sorted(used), "left_out": len(self.skipped)})


def read_prior_source(folder, zoo_sha256: str | None = None) -> PriorSource:
    """The rated adaptive trials of the sessions under ``folder`` that ran on the zoo
    ``zoo_sha256`` (None: any zoo). PriorError (one line) for a missing or empty folder, or
    one with no usable rated adaptive trials."""
    from experiment.analysis.load import load_sessions
    from experiment.analysis.schema import RATING_COLUMNS, THETA_COLUMNS

    root = Path(folder).absolute()
    if not root.is_dir():
        raise PriorError(f"--prior {folder}: "
                         f"{'not a folder' if root.exists() else 'no such folder'}")
    try:
        ds, problems = load_sessions(root)
    except OSError as e:
        raise PriorError(f"--prior {folder}: cannot read it ({e.strerror or e})") from None
    skipped = [f"{p.participant}: {p.message}" for p in problems if p.kind in ("bad", "excluded")]
    if not ds.sessions and not skipped:
        raise PriorError(f"--prior {folder}: holds no session folders")
    theta = np.stack([ds[c] for c in THETA_COLUMNS], axis=1)
    ratings = np.stack([ds[c] for c in RATING_COLUMNS], axis=1)
    usable = ((ds["trial_type"] == "adaptive") & np.isfinite(theta).all(axis=1)
              & np.isfinite(ratings).all(axis=1))
    observations = {}
    for i, info in enumerate(ds.sessions):
        if zoo_sha256 is not None and info.zoo_sha256 != zoo_sha256:
            skipped.append(f"{info.participant}: ran on another zoo")
            continue
        rows = np.flatnonzero(usable & (ds["pidx"] == i))
        if len(rows):
            observations[info.participant] = tuple(
                (tuple(int(v) for v in theta[r]), tuple(float(v) for v in ratings[r]))
                for r in rows)
    if not observations:
        why = f" ({len(skipped)} left out, e.g. {skipped[0]})" if skipped else ""
        raise PriorError(f"--prior {folder}: no session with rated adaptive trials"
                         f"{' on this zoo' if zoo_sha256 else ''}{why}")
    return PriorSource(root, observations, tuple(skipped))


def prior_source(folder, selector: str, zoo_sha256: str | None) -> PriorSource | None:
    """The ``--prior`` option of ``run``/``simulate``: None without one, else the folder's
    source (``read_prior_source``); PriorError for a selector that takes no prior."""
    if folder is None:
        return None
    if selector != "bayes":
        raise PriorError(f"--prior {folder}: a population prior is the bayes selector's, it "
                         f"needs --selector bayes (not {selector})")
    return read_prior_source(folder, zoo_sha256)
