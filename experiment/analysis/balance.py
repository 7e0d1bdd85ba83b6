"""The design's own checks on a ``Dataset``: were directions balanced per block, colours
uniform, trial types where the design puts them, and how did each type of trial end."""

from __future__ import annotations

import math

import numpy as np
from scipy import stats as sps

from experiment.analysis import schema, stats
from experiment.analysis.load import Dataset
from experiment.analysis.table import Table


def design_tables(ds: Dataset) -> dict[str, Table]:
    """Directions per block (binomial test against 1/2), colour counts (χ² against uniform),
    trial types per position in the block, outcomes per type."""
    rows = []
    for b in [*range(1, ds.design.n_blocks + 1), None]:
        sel = np.ones(len(ds), dtype=bool) if b is None else ds["block"] == b
        n = int(sel.sum())
        k = int(np.sum(ds["direction"][sel] == "left_to_right"))
        p = float(sps.binomtest(k, n, 0.5).pvalue) if n else math.nan
        rows.append(["all" if b is None else b, n, k, n - k, k / n if n else math.nan, p])
    directions = Table("design_directions", "Driving directions per block",
                       ["block", "n", "left_to_right", "right_to_left", "share_left_to_right",
                        "p_binomial_half"], rows,
                       note="The original study saw 75 % left to right; a balanced design shows "
                            "0.5 and a large p.")
    counts = [int(np.sum(ds["colour"] == c)) for c in schema.COLOURS]
    chi = sps.chisquare(counts) if sum(counts) else None
    colours = Table("design_colours", "Car colours shown",
                    ["colour", "n", "share"],
                    [[c, k, k / sum(counts) if sum(counts) else math.nan]
                     for c, k in zip(schema.COLOURS, counts, strict=True)],
                    note=(f"χ² against uniform: χ²({len(counts) - 1}) = {chi.statistic:.3g}, "
                          f"p = {chi.pvalue:.3g}") if chi is not None else "")
    trows = []
    for k in range(1, ds.design.trials_per_block + 1):
        sel = ds["trial_in_block"] == k
        trows.append([k, *[int(np.sum(ds["trial_type"][sel] == t)) for t in schema.TRIAL_TYPES]])
    types = Table("design_trial_types", "Trial types at each position in a block",
                  ["trial_in_block", *schema.TRIAL_TYPES], trows)
    orows = []
    for t in schema.TRIAL_TYPES:
        sel = ds["trial_type"] == t
        orows.append([t, int(sel.sum()),
                      *[int(np.sum(ds["outcome"][sel] == o)) for o in schema.OUTCOMES],
                      stats.describe(ds["steps"][sel])["median"],
                      stats.describe(ds["rt_safety_s"][sel])["median"],
                      stats.describe(ds["rt_av_s"][sel])["median"]])
    outcomes = Table("design_outcomes", "Outcomes, trial length and response times by type",
                     ["trial_type", "n", *schema.OUTCOMES, "median_steps",
                      "median_rt_safety_s", "median_rt_av_s"], orows)
    return {t.name: t for t in (directions, colours, types, outcomes)}
