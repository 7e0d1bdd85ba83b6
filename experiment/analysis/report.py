"""``analyse(sessions_dir, out_dir, run_dir=None)``: sessions → figures, tables and a report.

Writes into ``out_dir``:

* ``report.html`` — self-contained (figures embedded as PNG data), opens anywhere;
* ``report.md`` — the same text, figures linked relatively (``figures/*.png``);
* ``figures/*.png`` and ``tables/*.csv`` (full precision, empty cell for NaN);
* ``summary.json`` — design, sessions, problems, every test, timings, file list.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path

from experiment.analysis import figures as figs
from experiment.analysis import selectors as sel
from experiment.analysis.contract import Design
from experiment.analysis.document import Doc, write_csv
from experiment.analysis.load import AnalysisError, Dataset, Problem, load_sessions
from experiment.analysis.paper import comparison_table
from experiment.analysis.results import analyse_dataset
from experiment.analysis.table import TEST_SHOW, Results, Table
from experiment.analysis.training import Training, build_training
from jaxcross.io import write_json


@dataclass
class Report:
    """What ``analyse`` wrote and found."""

    out_dir: Path
    html: Path
    markdown: Path
    summary: Path
    figures: dict[str, Path]
    tables: dict[str, Path]
    problems: list[Problem]
    design: Design
    n_sessions: int  # sessions analysed (complete + partial)
    n_partial: int
    n_trials: int  # trial rows analysed
    timings: dict[str, float] = field(default_factory=dict)
    results: Results | None = None

    @property
    def bad(self) -> list[str]:
        return [p.participant for p in self.problems if p.kind == "bad"]

    @property
    def partial(self) -> list[str]:
        return [p.participant for p in self.problems if p.kind == "partial"]


FIGURES = (
    ("fig5", "fig5_key_trials.png", figs.fig5_key_trials),
    ("fig6a", "fig6a_blocks.png", figs.fig6a_blocks),
    ("fig6b", "fig6b_av_density.png", figs.fig6b_av_density),
    ("fig7", "fig7_colour.png", figs.fig7_colour),
    ("theta_distance", "theta_distance.png", figs.theta_distance),
    ("ratings_vs_distance", "ratings_vs_distance.png", figs.ratings_vs_distance),
)

METHODS = [
    "Medians and sample SDs (n − 1) as in the paper; quartiles by linear interpolation.",
    "Trial-position tests (trial 1 vs 10th, vs last, first vs last of each block) are paired "
    "Wilcoxon signed-rank tests (scipy.stats.wilcoxon, zero_method='wilcox': zero differences "
    "are dropped and N counts the non-zero ones; normal approximation with tie-corrected "
    "variance, no continuity correction). Only adaptive trials at those positions are paired.",
    "Z is the normal-approximation statistic. Column z is the two-sided convention the paper "
    "(and SPSS) reports, −|z|; z_directed is positive when the first-named sample (e.g. the "
    "later trial, the human-driven car) is rated higher. The paper writes Z(N−1); the tables "
    "give N itself. One-sided p tests the direction in column one_sided.",
    "Human vs AI-driven and adaptive vs fixed: each participant's mean rating of each type, "
    "compared by the paired Wilcoxon signed-rank test (the participant is the unit: ratings of "
    "one person are not independent). The trial-level Mann–Whitney U test is given beside it "
    "for comparison with the paper; its p is too small because it counts every trial as "
    "independent. Its Z is recovered from scipy's one-sided p.",
    "Colour and outcome effects: Kruskal–Wallis H on pooled trials (scipy.stats.kruskal), and "
    "again on ratings centred on each participant's own mean. ε² = H/(N − 1).",
    "Pedestrian behaviour: Spearman ρ between each rating and the closest car–pedestrian "
    "centre distance of the trial (trials without a distance are left out), pooled, adaptive "
    "trials only, and centred per participant.",
    "θ paths use adaptive trials. Distance from linear is |θ|₁ = |θ_speed| + |θ_position| + "
    "|θ_steering| (0 … 6). The Algorithm 1 check applies Eq. 4 (±0.6, ±1.8) to the ratings of "
    "the previous adaptive trial of the block and compares with the θ that was shown.",
    "Partial sessions (not finished) are used by every analysis that has the trials it needs; "
    "each table's n_partial column counts them. Bad sessions are never used.",
]


# ------------------------------------------------------------------------------------ analyse


def _sessions_table(ds: Dataset) -> Table:
    rows = [[s.participant, s.n_trials, s.partial, s.finished, s.seed, s.software_version,
             s.zoo_sha256] for s in ds.sessions]
    return Table("sessions", "Sessions analysed", ["participant", "trials", "partial",
                                                    "finished", "seed", "software_version",
                                                    "zoo_sha256"], rows)


def _problems_table(problems: list[Problem]) -> Table:
    return Table("problems", "Sessions not used as-is", ["participant", "kind", "message",
                                                         "path"],
                 [[p.participant, p.kind, p.message, p.path] for p in problems],
                 show=["participant", "kind", "message"])


def _mixed(ds: Dataset) -> list[str]:
    notes = []
    for attr, label in (("zoo_sha256", "zoo manifests (zoo_sha256)"),
                        ("software_version", "software versions")):
        values = Counter(str(getattr(s, attr)) for s in ds.sessions)
        if len(values) > 1:
            notes.append(f"Sessions come from {len(values)} different {label}: " + ", ".join(
                f"{k} ({n})" for k, n in values.most_common()) + ". They are analysed together.")
    return notes


def analyse(sessions_dir, out_dir, run_dir=None, include_partial: bool = True) -> Report:
    """Analyse every session under ``sessions_dir`` and write the report into ``out_dir``.

    ``run_dir`` (a trainer run folder) adds the training section. ``include_partial=False``
    leaves unfinished sessions out of every analysis (they are still named). Raises
    ``AnalysisError`` for a missing folder or when no session is usable."""
    timings: dict[str, float] = {}
    t = time.perf_counter()
    ds, problems = load_sessions(sessions_dir)
    if run_dir is not None and not Path(run_dir).is_dir():
        raise AnalysisError(f"run folder {str(run_dir)!r} does not exist")
    if not include_partial and ds.partial:
        dropped = ds.partial
        ds = ds.without(dropped)
        problems = [replace(p, message=p.message + "; left out (include_partial=False)")
                    if p.kind == "partial" and p.participant in dropped else p for p in problems]
    if not ds.sessions or len(ds) == 0:
        kinds = Counter(p.kind for p in problems if p.kind != "warning")
        detail = ", ".join(f"{n} {k}" for k, n in kinds.items())
        raise AnalysisError(f"no usable sessions with trials in {str(sessions_dir)!r}"
                            + (f" ({detail})" if detail else ""))
    timings["load_s"] = time.perf_counter() - t

    t = time.perf_counter()
    results = analyse_dataset(ds)
    results.add(comparison_table(results, ds.design))
    results.add(_sessions_table(ds))
    results.add(_problems_table(problems))
    groups = sel.by_selector(ds) if len(sel.selectors(ds)) > 1 else {}
    if groups:
        tests, table = sel.comparison(ds)
        results.tests["selectors"] = tests
        results.add(Table.from_tests("tests_selectors", "Between selectors: Mann–Whitney U on "
                                     "the last adaptive trials' ratings", tests, show=TEST_SHOW))
        results.add(table)
        for name, sub in groups.items():
            part = analyse_dataset(sub)
            for table in part.tables.values():
                results.add(replace(table, name=f"{name}__{table.name}",
                                    title=f"[{name}] {table.title}"))
            results.tests.update({f"{name}: {k}": v for k, v in part.tests.items()})
    timings["statistics_s"] = time.perf_counter() - t

    out = Path(out_dir)
    fig_dir, tab_dir = out / "figures", out / "tables"
    fig_dir.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    figures = {key: fn(ds, fig_dir / name) for key, name, fn in FIGURES}
    figures["theta_counts"] = figs.theta_counts(ds, fig_dir / "theta_counts.png",
                                                results.tables["theta_variant_counts"])
    for name, sub in groups.items():  # every figure again, per selector
        figures.update({f"{name}__{key}": fn(sub, fig_dir / f"{name}__{file}")
                        for key, file, fn in FIGURES})
        figures[f"{name}__theta_counts"] = figs.theta_counts(
            sub, fig_dir / f"{name}__theta_counts.png",
            results.tables[f"{name}__theta_variant_counts"])
    timings["figures_s"] = time.perf_counter() - t

    training = None
    if run_dir is not None:
        t = time.perf_counter()
        training = build_training(run_dir, fig_dir)
        figures.update({f"training_{k}": v for k, v in training.figures.items()})
        for table in training.tables:
            results.add(table)
        timings["training_s"] = time.perf_counter() - t

    t = time.perf_counter()
    tables = {name: write_csv(table, tab_dir / f"{name}.csv")
              for name, table in results.tables.items()}
    doc = _build_doc(out, ds, problems, results, figures, tables, training, sessions_dir,
                     list(groups))
    html_path, md_path = out / "report.html", out / "report.md"
    html_path.write_text(doc.html("jaxcross analysis report"), encoding="utf-8")
    md_path.write_text(doc.markdown(), encoding="utf-8")
    timings["write_s"] = time.perf_counter() - t
    timings["total_s"] = sum(timings.values())
    summary_path = out / "summary.json"
    report = Report(out, html_path, md_path, summary_path, figures, tables, problems, ds.design,
                    len(ds.sessions), len(ds.partial), len(ds), timings, results)
    summary = {
        "sessions_dir": str(sessions_dir), "run_dir": None if run_dir is None else str(run_dir),
        "generated_at": datetime.now(UTC).isoformat(timespec="seconds"),
        "design": {"blocks": ds.design.n_blocks, "trials_per_block": ds.design.trials_per_block},
        "n_sessions": report.n_sessions, "n_partial": report.n_partial,
        "n_trials": report.n_trials,
        "problems": [{"participant": p.participant, "kind": p.kind, "message": p.message}
                     for p in problems],
        "tests": {k: [x.as_row() for x in v] for k, v in results.tests.items()},
        "figures": {k: str(v.relative_to(out)) for k, v in figures.items()},
        "tables": {k: str(v.relative_to(out)) for k, v in tables.items()},
        "timings": timings,
    }
    write_json(summary_path, summary)
    return report


def _selector_section(doc: Doc, results: Results, figures: dict, tables: dict,
                      names: list[str]) -> None:
    """The between-selector comparison, then every figure and test of each selector's sessions
    (the sections above pool all selectors)."""
    T = results.tables
    doc.h(2, "By selector")
    doc.p(f"The sessions used {len(names)} selectors ({', '.join(names)}); the sections above "
          "pool them. Each participant used one selector, so the groups are compared with "
          "Mann–Whitney U; the paper's paired tests follow within each group.")
    doc.table(T["selector_descriptives"], tables.get("selector_descriptives"))
    doc.table(T["tests_selectors"], tables.get("tests_selectors"))
    for name in names:
        doc.h(3, f"Selector: {name}")
        for key, _, _ in FIGURES:
            doc.fig(figures.get(f"{name}__{key}"), f"[{name}] {key}")
        doc.fig(figures.get(f"{name}__theta_counts"), f"[{name}] theta_counts")
        for table in T:
            if table.startswith(f"{name}__tests_"):
                doc.table(T[table], tables.get(table))


def _build_doc(out: Path, ds: Dataset, problems: list[Problem], results: Results,
               figures: dict, tables: dict, training: Training | None, sessions_dir,
               selector_names: list[str]) -> Doc:
    doc = Doc(out)
    T = results.tables
    d = ds.design
    kinds = Counter(p.kind for p in problems)
    doc.h(1, "jaxcross: behavioural experiment report")
    doc.p(f"Sessions folder: {sessions_dir}. Generated "
          f"{datetime.now(UTC).isoformat(timespec='seconds')}. Design: {d} "
          f"({d.n_trials} trials).")
    doc.p(f"Analysed {len(ds.sessions)} sessions ({len(ds.partial)} partial) with {len(ds)} "
          f"trials. Skipped: {kinds.get('bad', 0)} bad, {kinds.get('excluded', 0)} with another "
          f"design. Warnings: {kinds.get('warning', 0)}.")
    named = [f"{p.participant} — {p.kind}: {p.message}" for p in problems if p.kind != "warning"]
    if named:
        doc.p("Sessions not analysed as complete data:")
        doc.ul(named)
    doc.ul(_mixed(ds))

    doc.h(2, "The paper's numbers beside this data's")
    doc.table(T["paper_comparison"], tables.get("paper_comparison"))

    doc.h(2, "Ratings over the first trials (Fig. 5)")
    doc.fig(figures.get("fig5"), "Fig. 5: ratings per aspect at trials "
            + ", ".join(map(str, sorted({1, 2, d.trials_per_block, d.n_trials})))
            + "; red line median, box quartiles, whiskers 1.5 IQR, dots the ratings.")
    doc.table(T["descriptives_key_trials"], tables.get("descriptives_key_trials"))
    doc.table(T["tests_first_vs_later"], tables.get("tests_first_vs_later"))
    doc.table(T["descriptives_by_trial"], tables.get("descriptives_by_trial"), collapsed=True)

    doc.h(2, "Within blocks (Fig. 6a)")
    doc.fig(figures.get("fig6a"), "Fig. 6a: mean of the 3 aspect ratings at the first and last "
            "trial of each block, with the fixed-reward control trials of the block.")
    doc.table(T["tests_blocks"], tables.get("tests_blocks"))

    doc.h(2, "Model types and AV-likelihood (Fig. 6b)")
    doc.fig(figures.get("fig6b"), "Fig. 6b: AV-likelihood against the mean rating; density "
            "contours (smoothed 2-D histogram) by model type.")
    doc.table(T["descriptives_by_type"], tables.get("descriptives_by_type"))
    doc.table(T["tests_model_types"], tables.get("tests_model_types"))
    doc.table(T["tests_model_types_trials"], tables.get("tests_model_types_trials"))

    doc.h(2, "Car colour (Fig. 7)")
    doc.fig(figures.get("fig7"), "Fig. 7: ratings by car colour and aspect.")
    doc.table(T["tests_colour"], tables.get("tests_colour"))
    doc.table(T["ratings_by_colour"], tables.get("ratings_by_colour"), collapsed=True)

    doc.h(2, "θ paths through the 125-variant grid")
    doc.fig(figures.get("theta_counts"), "How often each variant drove an adaptive trial, "
            "and how many participants met it.")
    doc.fig(figures.get("theta_distance"), "Distance of the chosen model from the linear "
            "model over the trials of a block.")
    doc.table(T["theta_eq4_consistency"], tables.get("theta_eq4_consistency"))
    doc.table(T["theta_distance_by_trial_in_block"],
              tables.get("theta_distance_by_trial_in_block"))
    doc.table(T["theta_variant_counts"], tables.get("theta_variant_counts"), collapsed=True)

    doc.h(2, "Ratings and the pedestrian's behaviour")
    doc.fig(figures.get("ratings_vs_distance"), "Ratings against the closest car–pedestrian "
            "distance of the trial.")
    doc.table(T["tests_distance"], tables.get("tests_distance"))
    doc.table(T["ratings_by_outcome"], tables.get("ratings_by_outcome"), collapsed=True)
    doc.table(T["tests_outcome"], tables.get("tests_outcome"))

    doc.h(2, "Design checks")
    for name in ("design_directions", "design_colours", "design_trial_types", "design_outcomes"):
        doc.table(T[name], tables.get(name))

    if selector_names:
        _selector_section(doc, results, figures, tables, selector_names)

    if training is not None:
        doc.h(2, "Training")
        doc.p(f"Run folder: {training.run_dir}. {len(training.rows)} metric rows, "
              f"{len(training.models)} models in the manifest.")
        doc.ul(training.notes)
        doc.fig(figures.get("training_learning_curves"), "Fig. 4: mean return against "
                "environment steps; faint points raw, lines running means.")
        doc.fig(figures.get("training_variant_heatmaps"), "The 125 variants (evaluation in "
                "the manifest): goal rate, collision rate, mean speed, mean heading change.")
        doc.table(T.get("training_summary"), tables.get("training_summary"))
        doc.table(T.get("training_models"), tables.get("training_models"), collapsed=True)

    doc.h(2, "Sessions")
    doc.table(T["problems"], tables.get("problems"))
    doc.table(T["sessions"], tables.get("sessions"), collapsed=True)

    doc.h(2, "Methods")
    doc.ul(METHODS)
    return doc
