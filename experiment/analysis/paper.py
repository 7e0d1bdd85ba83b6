"""The values the paper reports in §3.2, beside the same quantities computed from the data.

Where the paper leaves the measure or unit open, the "computed as" column says which reading is
used here (e.g. the paper's Mdn = −1.33 for "these ratings" is a multiple of 1/3, so the mean of
the three aspect ratings).
"""

from __future__ import annotations

import math

from experiment.analysis.table import Results, Table


def fmt_num(x, digits: int = 3) -> str:
    """3 significant digits; integers as integers; NaN as —."""
    if x is None:
        return "—"
    if isinstance(x, bool | str):
        return str(x)
    try:
        v = float(x)
    except (TypeError, ValueError):
        return str(x)
    if math.isnan(v):
        return "—"
    if math.isinf(v):
        return "∞" if v > 0 else "−∞"
    if isinstance(x, int) or (v.is_integer() and abs(v) < 1e6):
        return str(int(v)).replace("-", "−")
    if v != 0 and (abs(v) < 1e-2 or abs(v) >= 1e6):
        return fmt_sci(v, digits)
    if abs(v) >= 10 ** digits:
        return f"{v:.1f}".replace("-", "−")
    return f"{v:.{digits}g}".replace("-", "−")


_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def fmt_sci(v: float, digits: int = 3) -> str:
    """4.65×10⁻³ style."""
    mantissa, exponent = f"{v:.{digits - 1}e}".split("e")
    return f"{mantissa.replace('-', '−')}×10{str(int(exponent)).translate(_SUPERSCRIPT)}"


def fmt_share(x) -> str:
    """A share as a percentage, the way the paper writes one: 0.5 → "50 %"."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    return f"{fmt_num(100 * float(x))} %"


def fmt_p(p) -> str:
    return fmt_num(p)


def _records(results: Results, name: str) -> list[dict]:
    table = results.tables.get(name)
    return table.records() if table else []


def _desc(results: Results, table: str, **match) -> dict:
    for r in _records(results, table):
        if all(r.get(k) == v for k, v in match.items()):
            return r
    return {}


def _mdn_sd(r: dict) -> str:
    if not r:
        return "—"
    n = r.get("n", r.get("n_trials"))
    return f"Mdn = {fmt_num(r.get('median'))}, SD = {fmt_num(r.get('sd'))} (n = {n})"


def _test(results: Results, group: str, comparison_start: str, measure: str):
    for t in results.tests.get(group, []):
        if t.comparison.startswith(comparison_start) and t.measure == measure:
            return t
    return None


def _z(t, one_sided: bool = False) -> str:
    if t is None:
        return "—"
    z = t.z_directed if one_sided else t.z
    p = t.p_one_sided if one_sided else t.p_two_sided
    return (f"Z({max(t.n_units - 1, 0)}) = {fmt_num(z)}, p = {fmt_p(p)} "
            f"[{t.n} non-zero of {t.n_units} pairs]")


def comparison_table(results: Results, design) -> Table:
    """Paper vs data, one row per quantity the paper reports."""
    tpb = design.trials_per_block
    rows = []

    def add(quantity, paper, ours, how):
        rows.append([quantity, paper, ours, how])

    for aspect, paper in (("speed", "Mdn = 0, SD = 1.14"), ("position", "Mdn = −1, SD = 1.3"),
                          ("steering", "Mdn = −1, SD = 1.27")):
        r = _desc(results, "descriptives_by_trial", trial=1, measure=aspect)
        add(f"{aspect} rating at the start", paper, _mdn_sd(r), "trial 1, all participants")
    r1 = _desc(results, "descriptives_by_trial", trial=1, measure="mean of 3 aspects")
    r10 = _desc(results, "descriptives_by_trial", trial=tpb, measure="mean of 3 aspects")
    add(f"rating over the first {tpb} trials", "Mdn = −1.33, SD = 0.77 → Mdn = −0.66, SD = 0.92",
        f"{_mdn_sd(r1)} → {_mdn_sd(r10)}", f"mean of the 3 aspects, trial 1 → trial {tpb}")
    add(f"trial 1 vs trial {tpb}, two-sided", "Z(123) = −2.85, p = 4.65×10⁻³",
        _z(_test(results, "within", "trial 1 vs trial", "mean of 3 aspects")),
        "Wilcoxon signed-rank, mean of 3 aspects, paired by participant; Z(participants − 1) "
        "as the paper writes it")
    blocks = [t for t in results.tests.get("blocks", []) if t.measure == "mean of 3 aspects"]
    add("first vs last trial of each block", "significant improvement in blocks 1–2, "
        "not in blocks 3–5",
        "; ".join(f"block {i + 1}: Z = {fmt_num(t.z_directed)}, p(one-sided) = "
                  f"{fmt_p(t.p_one_sided)}" for i, t in enumerate(blocks)) or "—",
        "Wilcoxon signed-rank, mean of 3 aspects, last > first")
    add("fixed-model ratings", "Mdn = −0.333, SD = 0.9",
        _mdn_sd(_desc(results, "descriptives_by_type", trial_type="fixed",
                      measure="mean of 3 aspects")), "mean of 3 aspects, fixed-reward trials")
    add("adaptive vs fixed, two-sided", "Z(123) = −4.27, p = 1.94×10⁻⁵",
        _z(_test(results, "types", "adaptive vs fixed", "mean of 3 aspects")),
        "Wilcoxon signed-rank on participant means, mean of 3 aspects")
    for aspect, paper in (("speed", "Mdn = 1, SD = 1.32"), ("position", "Mdn = 2, SD = 0.789"),
                          ("steering", "Mdn = 2, SD = 1.37")):
        add(f"human-driven, {aspect}", paper,
            _mdn_sd(_desc(results, "descriptives_by_type", trial_type="human", measure=aspect)),
            "human-driven trials, pooled")
    h = _desc(results, "descriptives_by_type", trial_type="human", measure="mean of 3 aspects")
    ai = _desc(results, "descriptives_by_type", trial_type="AI-driven (adaptive + fixed)",
               measure="mean of 3 aspects")
    add("median rating, human vs AI-driven", "Mdn_H = 1.67, Mdn_~H = −0.67",
        f"Mdn_H = {fmt_num(h.get('median'))}, Mdn_~H = {fmt_num(ai.get('median'))}",
        "mean of 3 aspects, pooled trials")
    paired = _test(results, "types", "human vs AI-driven", "mean of 3 aspects")
    pooled = _test(results, "types_trials", "human vs AI-driven", "mean of 3 aspects")
    add("human vs AI-driven, two-sided", "Z(123) = −4.27, p = 1.94×10⁻⁵",
        f"{_z(paired)} (participants); trials: Z = {fmt_num(pooled.z if pooled else None)}, "
        f"p = {fmt_p(pooled.p_two_sided if pooled else None)}, N = "
        f"{pooled.n if pooled else '—'}",
        "Wilcoxon signed-rank on participant means; Mann–Whitney U on trials")
    add("human > AI-driven, one-sided", "Z(123) = 20, p = 1.41×10⁻⁸⁶",
        f"{_z(paired, one_sided=True)} (participants); trials: Z = "
        f"{fmt_num(pooled.z_directed if pooled else None)}, p = "
        f"{fmt_p(pooled.p_one_sided if pooled else None)}",
        "as above, one-sided; the paper's Z = 20 fits a trial-level test better")
    colour = [t for t in results.tests.get("colour", []) if t.comparison == "colours (trials)"
              and t.measure in ("speed", "position", "steering")]
    add("colour effects", "p = 1 for every aspect (no effect)",
        "; ".join(f"{t.measure}: H = {fmt_num(t.statistic)}, p = {fmt_p(t.p_two_sided)}"
                  for t in colour) or "—", "Kruskal–Wallis across the 8 colours, pooled trials")
    d = _desc(results, "design_directions", block="all")
    add("share of trials driven left to right", "75 % (the original's unbalanced draw)",
        fmt_share(d.get("share_left_to_right")), "all trials")
    s = _test(results, "distance", "closest distance vs rating (all trials)",
              "mean of 3 aspects")
    add("ratings vs the pedestrian's behaviour", "no trends found",
        f"ρ = {fmt_num(s.statistic)}, p = {fmt_p(s.p_two_sided)}, N = {s.n}" if s else "—",
        "Spearman, closest car–pedestrian distance vs mean of 3 aspects")
    return Table("paper_comparison", "The paper's numbers beside this data's",
                 ["quantity", "paper (§3.2)", "this data", "computed as"], rows)
