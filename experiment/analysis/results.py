"""The paper's analyses on a ``Dataset``: descriptive tables and tests, as ``Table`` s.

Units of analysis, stated once: trial-number analyses (Fig. 5, first vs 10th, first vs last of
each block) pair a participant's trials and use only *adaptive* trials at those positions;
type comparisons (human vs AI-driven, adaptive vs fixed) pair each participant's mean rating per
type (a participant is the unit, as the paper's Z(123) implies) and add a trial-level
Mann–Whitney for reference; colour, outcome and distance analyses pool trials (as the paper) and
repeat the test on ratings centred on each participant's own mean, which removes who-rates-high
from the comparison. Partial sessions are used wherever they have the trials a test needs, and
every table counts them (``n_partial``).
"""

from __future__ import annotations

import math

import numpy as np

from experiment.analysis import schema, stats
from experiment.analysis.balance import design_tables
from experiment.analysis.load import Dataset
from experiment.analysis.table import TEST_SHOW, Results, Table

MEASURES = {
    "speed": "rating_speed",
    "position": "rating_position",
    "steering": "rating_steering",
    "mean of 3 aspects": "rating_mean",
    "AV likelihood": "rating_av",
}
SAFETY_MEASURES = ("speed", "position", "steering", "mean of 3 aspects")
AI_TYPES = ("adaptive", "fixed")


def _group_means(values: np.ndarray, pidx: np.ndarray, n: int, mask=None) -> np.ndarray:
    """Mean of ``values`` per participant (over rows where mask), NaN where none."""
    ok = np.isfinite(values) if mask is None else (mask & np.isfinite(values))
    sums = np.bincount(pidx[ok], weights=values[ok], minlength=n)
    counts = np.bincount(pidx[ok], minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def _centred(ds: Dataset, column: str) -> np.ndarray:
    values = ds[column].astype(float)
    means = _group_means(values, ds["pidx"], len(ds.sessions))
    return values - means[ds["pidx"]]


def _units(ds: Dataset, mask) -> tuple[int, int]:
    """(participants, partial participants) behind the rows in mask."""
    who = np.unique(ds["pidx"][mask])
    return int(who.size), int(ds.partial_mask[who].sum()) if who.size else 0


def key_trials(ds: Dataset) -> list[int]:
    """Fig. 5's trials: 1, 2, the last of block 1 (the 10th) and the last."""
    d = ds.design
    return sorted({t for t in (1, 2, d.trials_per_block, d.n_trials) if 1 <= t <= d.n_trials})


def descriptives_by_trial(ds: Dataset) -> Table:
    types = ds.type_matrix()
    rows = []
    for measure, col in MEASURES.items():
        m = ds.matrix(col)
        for t in range(1, ds.design.n_trials + 1):
            present = types[:, t - 1] != ""
            d = stats.describe(m[:, t - 1])
            kinds = {k: int(np.sum(types[:, t - 1] == k)) for k in schema.TRIAL_TYPES}
            rows.append([t, (t - 1) // ds.design.trials_per_block + 1,
                         (t - 1) % ds.design.trials_per_block + 1, measure, d["n"],
                         int(ds.partial_mask[present].sum()), d["median"], d["sd"], d["q1"],
                         d["q3"], d["mean"], kinds["adaptive"], kinds["fixed"], kinds["human"]])
    return Table(
        "descriptives_by_trial", "Ratings per trial (all participants who reached it)",
        ["trial", "block", "trial_in_block", "measure", "n", "n_partial", "median", "sd", "q1",
         "q3", "mean", "n_adaptive", "n_fixed", "n_human"], rows,
        note="sd is the sample SD (n − 1). Trials of every type are pooled here; the type counts "
             "say what was shown.")


def descriptives_key_trials(full: Table, trials: list[int]) -> Table:
    keep = [r for r in full.rows if r[0] in trials and r[3] in SAFETY_MEASURES]
    keep.sort(key=lambda r: (SAFETY_MEASURES.index(r[3]), r[0]))
    return Table("descriptives_key_trials", "Fig. 5 trials: median and sample SD per aspect",
                 full.columns, keep, full.note,
                 show=["measure", "trial", "n", "n_partial", "median", "sd", "q1", "q3",
                       "n_adaptive", "n_fixed", "n_human"])


def descriptives_by_type(ds: Dataset) -> Table:
    groups = {t: ds["trial_type"] == t for t in schema.TRIAL_TYPES}
    groups["AI-driven (adaptive + fixed)"] = np.isin(ds["trial_type"], AI_TYPES)
    groups["all trials"] = np.ones(len(ds), dtype=bool)
    rows = []
    for label, mask in groups.items():
        n_units, n_partial = _units(ds, mask)
        for measure, col in MEASURES.items():
            d = stats.describe(ds[col][mask])
            rows.append([label, measure, d["n"], n_units, n_partial, d["median"], d["sd"],
                         d["q1"], d["q3"], d["mean"]])
    return Table("descriptives_by_type", "Ratings by model type (pooled trials)",
                 ["trial_type", "measure", "n_trials", "n_participants", "n_partial", "median",
                  "sd", "q1", "q3", "mean"], rows)


def within_tests(ds: Dataset) -> tuple[list[stats.TestResult], list[stats.TestResult]]:
    """(first vs 10th and first vs last trial), (first vs last trial of each block)."""
    d = ds.design
    types = ds.type_matrix()
    mats = {m: ds.matrix(MEASURES[m]) for m in SAFETY_MEASURES}

    def run(t0: int, t1: int, label: str) -> list[stats.TestResult]:
        both = (types[:, t0 - 1] != "") & (types[:, t1 - 1] != "")
        ok = both & (types[:, t0 - 1] == "adaptive") & (types[:, t1 - 1] == "adaptive")
        dropped = int(both.sum() - ok.sum())
        out = []
        for measure in SAFETY_MEASURES:
            m = mats[measure]
            res = stats.wilcoxon_paired(
                np.where(ok, m[:, t1 - 1], np.nan), np.where(ok, m[:, t0 - 1], np.nan),
                label, measure, f"trial {t1} > trial {t0}", partial=ds.partial_mask)
            if dropped:
                res.note += f"; {dropped} participants left out (a non-adaptive trial)"
            out.append(res)
        return out

    overall = []
    if d.trials_per_block > 1:
        overall += run(1, d.trials_per_block, f"trial 1 vs trial {d.trials_per_block} (block 1)")
    if d.n_trials > d.trials_per_block:
        overall += run(1, d.n_trials, f"trial 1 vs trial {d.n_trials} (first vs last)")
    blocks = []
    if d.trials_per_block > 1:
        for b in range(1, d.n_blocks + 1):
            t0 = (b - 1) * d.trials_per_block + 1
            t1 = b * d.trials_per_block
            blocks += run(t0, t1, f"block {b}: first vs last (trial {t0} vs {t1})")
    return overall, blocks


def type_tests(ds: Dataset) -> tuple[list[stats.TestResult], list[stats.TestResult]]:
    """(paired participant-mean tests), (trial-level Mann–Whitney tests) for human vs
    AI-driven and adaptive vs fixed."""
    n = len(ds.sessions)
    pidx = ds["pidx"]
    kind = ds["trial_type"]
    masks = {"human": kind == "human", "AI-driven": np.isin(kind, AI_TYPES),
             "adaptive": kind == "adaptive", "fixed": kind == "fixed"}
    contrasts = [("human", "AI-driven"), ("adaptive", "fixed")]
    paired, pooled = [], []
    for first, second in contrasts:
        for measure, col in MEASURES.items():
            values = ds[col].astype(float)
            a = _group_means(values, pidx, n, masks[first])
            b = _group_means(values, pidx, n, masks[second])
            paired.append(stats.wilcoxon_paired(
                a, b, f"{first} vs {second} (participant means)", measure,
                f"{first} > {second}", partial=ds.partial_mask))
            both = masks[first] | masks[second]
            n_units, n_partial = _units(ds, both)
            pooled.append(stats.mann_whitney(
                values[masks[first]], values[masks[second]], f"{first} vs {second} (trials)",
                measure, f"{first} > {second}", n_partial=n_partial, n_units=n_units,
                note="trial level: treats a participant's trials as independent"))
    return paired, pooled


def colour_tests(ds: Dataset) -> tuple[list[stats.TestResult], Table]:
    n_units, n_partial = _units(ds, np.ones(len(ds), dtype=bool))
    tests, rows = [], []
    for measure, col in MEASURES.items():
        raw = ds[col].astype(float)
        centred = _centred(ds, col)
        for label, values in (("trials", raw), ("trials, centred per participant", centred)):
            groups = {c: values[ds["colour"] == c] for c in schema.COLOURS}
            tests.append(stats.kruskal(groups, f"colours ({label})", measure,
                                       n_partial=n_partial, n_units=n_units))
        for c in schema.COLOURS:
            d = stats.describe(raw[ds["colour"] == c])
            rows.append([c, measure, d["n"], d["median"], d["sd"], d["q1"], d["q3"], d["mean"]])
    table = Table("ratings_by_colour", "Ratings by car colour (pooled trials)",
                  ["colour", "measure", "n", "median", "sd", "q1", "q3", "mean"], rows)
    return tests, table


def pedestrian_tests(ds: Dataset) -> tuple[list[stats.TestResult], Table, list[stats.TestResult]]:
    """Spearman of each rating against the closest car–pedestrian distance; ratings by outcome."""
    dist = ds["min_distance_px"]
    has = np.isfinite(dist)
    adaptive = ds["trial_type"] == "adaptive"
    dist_c = np.full(len(ds), np.nan)
    if len(ds):
        means = _group_means(dist, ds["pidx"], len(ds.sessions))
        dist_c = dist - means[ds["pidx"]]
    spear = []
    for measure, col in MEASURES.items():
        y = ds[col].astype(float)
        y_c = _centred_on(ds, y, has)
        for label, x, yy, mask in (
            ("all trials", dist, y, has),
            ("adaptive trials", dist, y, has & adaptive),
            ("all trials, centred per participant", dist_c, y_c, has),
        ):
            n_units, n_partial = _units(ds, mask)
            spear.append(stats.spearman(
                x[mask], yy[mask], f"closest distance vs rating ({label})", measure,
                n_partial=n_partial, n_units=n_units))
    rows, outcome_tests = [], []
    n_units, n_partial = _units(ds, np.ones(len(ds), dtype=bool))
    for measure, col in MEASURES.items():
        values = ds[col].astype(float)
        for o in schema.OUTCOMES:
            d = stats.describe(values[ds["outcome"] == o])
            rows.append([o, measure, d["n"], d["median"], d["sd"], d["q1"], d["q3"], d["mean"]])
        outcome_tests.append(stats.kruskal(
            {o: values[ds["outcome"] == o] for o in schema.OUTCOMES}, "outcomes (trials)",
            measure, n_partial=n_partial, n_units=n_units))
    table = Table("ratings_by_outcome", "Ratings by trial outcome (pooled trials)",
                  ["outcome", "measure", "n", "median", "sd", "q1", "q3", "mean"], rows)
    return spear, table, outcome_tests


def _centred_on(ds: Dataset, values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """values minus the participant's mean over the rows in mask (NaN outside mask)."""
    means = _group_means(values, ds["pidx"], len(ds.sessions), mask)
    out = values - means[ds["pidx"]] if len(ds) else values
    return np.where(mask, out, np.nan)


def theta_tables(ds: Dataset) -> dict[str, Table]:
    """Variant counts, distance from linear over trial_in_block, Eq. 4 consistency."""
    adaptive = ds["trial_type"] == "adaptive"
    theta = np.stack([ds[c] for c in schema.THETA_COLUMNS], axis=1) if len(ds) else \
        np.zeros((0, 3))
    th = theta[adaptive].astype(int)
    models = ds["model"][adaptive]
    pid = ds["pidx"][adaptive]
    counts = {}
    for (s, p, st), model, who in zip(map(tuple, th), models, pid, strict=True):
        entry = counts.setdefault((s, p, st), {"n": 0, "models": {}, "who": set()})
        entry["n"] += 1
        entry["models"][model] = entry["models"].get(model, 0) + 1
        entry["who"].add(int(who))
    total = int(adaptive.sum())
    rows = []
    for s in schema.THETAS:
        for p in schema.THETAS:
            for st in schema.THETAS:
                e = counts.get((s, p, st))
                name = max(e["models"], key=e["models"].get) if e else ""
                n = e["n"] if e else 0
                rows.append([s, p, st, name, n, n / total if total else math.nan,
                             len(e["who"]) if e else 0])
    variant = Table("theta_variant_counts", "How often each of the 125 variants drove an "
                    "adaptive trial", ["theta_speed", "theta_position", "theta_steering",
                                       "model", "times_chosen", "share", "n_participants"],
                    rows)

    tib = ds["trial_in_block"][adaptive]
    l1 = np.abs(th).sum(axis=1) if th.size else np.zeros(0)
    drows = []
    for k in range(1, ds.design.trials_per_block + 1):
        sel = tib == k
        if not sel.any():
            continue
        d = stats.describe(l1[sel])
        drows.append([k, d["n"], d["mean"], d["sd"], d["median"], float(np.mean(l1[sel] == 0)),
                      *[float(np.mean(th[sel, i])) for i in range(3)]])
    distance = Table(
        "theta_distance_by_trial_in_block", "Distance from the linear model, |θ|₁ = |θs| + |θp| "
        "+ |θst|, over the trials of a block (adaptive trials)",
        ["trial_in_block", "n", "mean_l1", "sd_l1", "median_l1", "share_linear",
         "mean_theta_speed", "mean_theta_position", "mean_theta_steering"], drows)

    # Eq. 4 check: each adaptive trial's θ should be Eq. 4 of the ratings of the previous
    # adaptive trial in its block; the first adaptive trial of a block should be θ = 0.
    order = np.lexsort((ds["trial"], ds["pidx"])) if len(ds) else np.zeros(0, dtype=int)
    n_checked = n_match = n_first = n_first_ok = 0
    mismatches = []
    prev = None  # (pidx, block, ratings) of the last adaptive trial seen
    ratings = np.stack([ds[c] for c in schema.RATING_COLUMNS], axis=1) if len(ds) else \
        np.zeros((0, 3))
    for i in order:
        if ds["trial_type"][i] != "adaptive" or \
                ds.sessions[ds["pidx"][i]].config.get("selector", "paper") != "paper":
            continue  # Eq. 4 is Algorithm 1's rule; other selectors choose otherwise
        key = (ds["pidx"][i], ds["block"][i])
        actual = theta[i]
        first = prev is None or prev[0] != key
        expected = np.zeros(3) if first else stats.likert_to_theta(prev[1])
        ok = bool(np.array_equal(actual, expected))
        if first:
            n_first += 1
            n_first_ok += ok
        else:
            n_checked += 1
            n_match += ok
        if not ok and len(mismatches) < 20:
            mismatches.append(f"{ds.participants[ds['pidx'][i]]} trial {ds['trial'][i]}: "
                              f"θ {tuple(int(v) for v in actual)}, Eq. 4 gives "
                              f"{tuple(int(v) for v in expected)}")
        prev = (key, ratings[i])
    eq4 = Table(
        "theta_eq4_consistency", "Algorithm 1 check: did the ratings choose the next model?",
        ["check", "n", "matching", "share"],
        [["first adaptive trial of a block is θ = (0, 0, 0)", n_first, n_first_ok,
          n_first_ok / n_first if n_first else math.nan],
         ["θ = Eq. 4 of the previous adaptive trial's ratings", n_checked, n_match,
          n_match / n_checked if n_checked else math.nan]],
        note=("first mismatches: " + "; ".join(mismatches)) if mismatches else
        "every adaptive trial's θ follows Algorithm 1 (sessions with the paper selector)")
    return {t.name: t for t in (variant, distance, eq4)}


def analyse_dataset(ds: Dataset) -> Results:
    """Every table and test of the report."""
    res = Results()
    by_trial = res.add(descriptives_by_trial(ds))
    res.add(descriptives_key_trials(by_trial, key_trials(ds)))
    res.add(descriptives_by_type(ds))
    overall, blocks = within_tests(ds)
    res.tests["within"], res.tests["blocks"] = overall, blocks
    res.add(Table.from_tests("tests_first_vs_later", "Paired Wilcoxon signed-rank: first trial "
                             "vs 10th and vs last", overall, show=TEST_SHOW))
    res.add(Table.from_tests("tests_blocks", "Paired Wilcoxon signed-rank: first vs last trial "
                             "of each block", blocks, show=TEST_SHOW))
    paired, pooled = type_tests(ds)
    res.tests["types"], res.tests["types_trials"] = paired, pooled
    res.add(Table.from_tests("tests_model_types", "Human vs AI-driven, adaptive vs fixed: "
                             "Wilcoxon signed-rank on participant means", paired, show=TEST_SHOW))
    res.add(Table.from_tests("tests_model_types_trials", "The same contrasts at trial level: "
                             "Mann–Whitney U", pooled, show=TEST_SHOW))
    colour, colour_table = colour_tests(ds)
    res.tests["colour"] = colour
    res.add(colour_table)
    res.add(Table.from_tests("tests_colour", "Colour effects: Kruskal–Wallis", colour,
                             show=["comparison", "measure", "n", "n_partial", "statistic_name",
                                   "statistic", "p_two_sided", "effect", "note"]))
    spear, outcome_table, outcome_tests = pedestrian_tests(ds)
    res.tests["distance"], res.tests["outcome"] = spear, outcome_tests
    res.add(Table.from_tests("tests_distance", "Ratings vs the pedestrian's closest distance to "
                             "the car: Spearman", spear,
                             show=["comparison", "measure", "n", "n_units", "n_partial",
                                   "statistic", "p_two_sided", "p_one_sided", "note"]))
    res.add(outcome_table)
    res.add(Table.from_tests("tests_outcome", "Ratings by outcome: Kruskal–Wallis",
                             outcome_tests, show=["comparison", "measure", "n", "statistic_name",
                                                  "statistic", "p_two_sided", "effect", "note"]))
    for table in theta_tables(ds).values():
        res.add(table)
    for table in design_tables(ds).values():
        res.add(table)
    return res
