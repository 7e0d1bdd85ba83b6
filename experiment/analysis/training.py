"""The report's training section: a trainer run folder's learning curves and variant heat maps.

Reads ``RUN_DIR/metrics.jsonl`` (one JSON object per line) and ``RUN_DIR/manifest.json``
(``{"models": [...]}``); unreadable lines or files are reported, never fatal.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from experiment.analysis.table import Table
from jaxcross.view.plots import plot_learning_curves, plot_variant_heatmaps

HEATMAP_METRICS = ("goal_rate", "collision_rate", "mean_speed", "mean_heading_change")
EVAL_METRICS = ("goal_rate", "collision_rate", "timeout_rate", "mean_return", "steps_to_goal",
                "mean_speed", "mean_heading_change")


@dataclass
class Training:
    run_dir: Path
    rows: list[dict] = field(default_factory=list)
    models: list[dict] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    figures: dict[str, Path] = field(default_factory=dict)
    tables: list[Table] = field(default_factory=list)


def load_run(run_dir) -> Training:
    run = Training(Path(run_dir))
    metrics = run.run_dir / "metrics.jsonl"
    if metrics.is_file():
        bad = 0
        for line in metrics.read_text(encoding="utf-8", errors="replace").splitlines():
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except (json.JSONDecodeError, RecursionError):
                bad += 1
                continue
            if isinstance(row, dict):
                run.rows.append(row)
            else:
                bad += 1
        if bad:
            run.notes.append(f"metrics.jsonl: {bad} unreadable line(s) skipped")
    else:
        run.notes.append("metrics.jsonl missing: no learning curves")
    manifest = run.run_dir / "manifest.json"
    if manifest.is_file():
        try:
            data = json.loads(manifest.read_text(encoding="utf-8"))
            models = data.get("models") if isinstance(data, dict) else None
            if isinstance(models, list):
                run.models = [m for m in models if isinstance(m, dict)]
            else:
                run.notes.append("manifest.json has no \"models\" list")
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            run.notes.append(f"manifest.json unreadable ({type(exc).__name__})")
    else:
        run.notes.append("manifest.json missing: no variant heat maps")
    return run


def _metric(model: dict, name: str) -> float:
    value = (model.get("evaluation") or {}).get(name) if isinstance(model.get("evaluation"),
                                                                     dict) else None
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def build_training(run_dir, fig_dir: Path) -> Training:
    """Load the run, draw Fig. 4 and the heat maps into ``fig_dir``, tabulate the evaluation."""
    run = load_run(run_dir)
    if run.rows:
        run.figures["learning_curves"] = plot_learning_curves(
            run.rows, fig_dir / "fig4_learning_curves.png")
    if run.models:
        run.figures["variant_heatmaps"] = plot_variant_heatmaps(
            run.models, fig_dir / "training_variant_heatmaps.png", metrics=HEATMAP_METRICS,
            title="Evaluation of the 125 variants")
        rows = []
        for m in run.models:
            theta = m.get("theta") if isinstance(m.get("theta"), dict) else {}
            rows.append([m.get("name", ""), m.get("reward", ""), theta.get("speed"),
                         theta.get("position"), theta.get("steering"),
                         m.get("training_steps"), *[_metric(m, k) for k in EVAL_METRICS]])
        cols = ["name", "reward", "theta_speed", "theta_position", "theta_steering",
                "training_steps", *EVAL_METRICS]
        run.tables.append(Table("training_models", "Every model of the run (manifest)", cols,
                                rows))
        shaped = [r for r in rows if r[1] == "shaped"]
        summary = []
        for r in rows:
            if r[1] == "fixed" or (r[2], r[3], r[4]) == (0, 0, 0):
                summary.append([r[0] + (" (fixed)" if r[1] == "fixed" else " (linear)"),
                                *r[6:]])
        for label, fn in (("variants: median", np.nanmedian), ("variants: min", np.nanmin),
                          ("variants: max", np.nanmax)):
            if shaped:
                with np.errstate(all="ignore"):
                    vals = np.array([r[6:] for r in shaped], dtype=float)
                    summary.append([label, *[float(fn(vals[:, i])) if np.isfinite(
                        vals[:, i]).any() else math.nan for i in range(vals.shape[1])]])
        run.tables.append(Table("training_summary", "Evaluation: fixed and linear models, and "
                                "the spread over shaped variants", ["model", *EVAL_METRICS],
                                summary))
    return run
