"""Sessions grouped by the selector that chose their adaptive models (``experiment.selectors``).

A session's selector is its config's ``selector`` (absent: ``paper``, Algorithm 1, what every
session before selectors used). When a dataset holds more than one, the report repeats every
figure and test per selector and adds the between-selector comparison: each participant used one
selector, so the groups are independent and the test is Mann–Whitney U on the ratings of the last
adaptive trial of block 1, of the last block, and on each participant's mean over the last
adaptive trials of all blocks (the paper's within-participant Wilcoxon tests run inside each
group).
"""

from __future__ import annotations

from itertools import combinations

import numpy as np

from experiment.analysis import stats
from experiment.analysis.load import Dataset, SessionInfo
from experiment.analysis.results import MEASURES, SAFETY_MEASURES
from experiment.analysis.table import Table

DEFAULT = "paper"


def selector_of(info: SessionInfo) -> str:
    return str(info.config.get("selector") or DEFAULT)


def selectors(ds: Dataset) -> list[str]:
    """The selectors the sessions used, ``paper`` first, then by name."""
    return sorted({selector_of(s) for s in ds.sessions}, key=lambda s: (s != DEFAULT, s))


def by_selector(ds: Dataset) -> dict[str, Dataset]:
    """One dataset per selector."""
    return {name: ds.without([s.participant for s in ds.sessions if selector_of(s) != name])
            for name in selectors(ds)}


def last_adaptive_trials(ds: Dataset) -> list[int]:
    """1-based trial numbers of the last trial of each block that is adaptive for everyone."""
    types = ds.type_matrix()
    per = ds.design.trials_per_block
    out = []
    for b in range(ds.design.n_blocks):
        adaptive = [t for t in range(b * per, (b + 1) * per)
                    if np.any(types[:, t] == "adaptive")
                    and not np.any(np.isin(types[:, t], ("fixed", "human")))]
        if adaptive:
            out.append(adaptive[-1] + 1)
    return out


def _values(ds: Dataset, column: str, trials: list[int]) -> np.ndarray:
    """Each participant's mean of ``column`` over ``trials`` (adaptive trials only)."""
    m = ds.matrix(column)
    ok = ds.type_matrix() == "adaptive"
    cols = [t - 1 for t in trials]
    with np.errstate(invalid="ignore"):
        picked = np.where(ok[:, cols], m[:, cols], np.nan)
        n = np.isfinite(picked).sum(axis=1)
        return np.where(n > 0, np.nansum(picked, axis=1) / np.maximum(n, 1), np.nan)


def comparison(ds: Dataset) -> tuple[list[stats.TestResult], Table]:
    """Between-selector Mann–Whitney tests and the per-selector medians behind them."""
    groups = by_selector(ds)
    lasts = last_adaptive_trials(ds)
    points = []
    if lasts:
        points.append((f"last adaptive trial of block 1 (trial {lasts[0]})", lasts[:1]))
    if len(lasts) > 1:
        points.append((f"last adaptive trial of the last block (trial {lasts[-1]})",
                       lasts[-1:]))
        points.append(("mean over the last adaptive trials of every block", lasts))
    tests, rows = [], []
    for label, trials in points:
        values = {name: {m: _values(g, MEASURES[m], trials) for m in SAFETY_MEASURES}
                  for name, g in groups.items()}
        for name, g in groups.items():
            for m in SAFETY_MEASURES:
                d = stats.describe(values[name][m])
                rows.append([label, name, m, d["n"], int(g.partial_mask.sum()), d["median"],
                             d["sd"], d["q1"], d["q3"], d["mean"]])
        for a, b in combinations(groups, 2):
            for m in SAFETY_MEASURES:
                va, vb = values[a][m], values[b][m]
                tests.append(stats.mann_whitney(
                    va, vb, f"{a} vs {b}: {label}", m, f"{a} > {b}",
                    n_partial=int(groups[a].partial_mask.sum() + groups[b].partial_mask.sum()),
                    n_units=int(np.isfinite(va).sum() + np.isfinite(vb).sum()),
                    note="participants are independent between selectors"))
    table = Table("selector_descriptives", "Ratings at the blocks' last adaptive trials by "
                  "selector (one value per participant)",
                  ["at", "selector", "measure", "n", "n_partial", "median", "sd", "q1", "q3",
                   "mean"], rows)
    return tests, table
