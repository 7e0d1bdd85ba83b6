"""Training figures: learning curves (the paper's Fig. 4) and heat maps over the 125-variant grid.

Used by the trainer and by the experiment's analysis report. Figures are drawn on
``matplotlib.figure.Figure`` objects with the Agg canvas, never through ``pyplot``, so nothing
here touches global backend or figure state and it is safe in threads and headless jobs.
matplotlib is imported here only: the JAX core does not depend on this module.

Inputs are plain data, as the trainer writes them:

* ``rows`` — the lines of ``metrics.jsonl``, dicts with at least ``phase`` (``"base"`` or
  ``"finetune"``), ``model`` (``"1.0_1.0_1.0"``, ``"fixed"``, ...), ``env_steps`` and
  ``mean_return``.
* ``models`` — the ``"models"`` list of ``manifest.json``: dicts with ``name``, ``theta``
  (``{"speed", "position", "steering"}`` or ``None`` for the fixed-reward model) and the metrics
  either at top level or under ``"evaluation"``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

THETAS = (-2, -1, 0, 1, 2)
BASE_MODEL = "1.0_1.0_1.0"
FIXED_MODEL = "fixed"
METRIC_LABELS = {
    "goal_rate": "goal rate",
    "collision_rate": "collision rate",
    "timeout_rate": "time-out rate",
    "mean_return": "mean return",
    "steps_to_goal": "steps to goal",
    "mean_speed": "mean speed (px/step)",
    "mean_heading_change": "mean heading change (rad)",
    "times_chosen": "times chosen",
    "n_participants": "participants",
}
_RATE_METRICS = {"goal_rate", "collision_rate", "timeout_rate"}


def new_figure(width: float, height: float, layout: str | None = "constrained") -> Figure:
    """A Figure bound to an Agg canvas, independent of pyplot (``layout=None`` for figures with
    many panels, where constrained layout is slow)."""
    fig = Figure(figsize=(width, height), layout=layout)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path, dpi: int = 100) -> Path:
    """Write ``fig`` as PNG to ``path`` (parent folders created) and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", dpi=dpi, facecolor="white")
    return path


def running_mean(values: Sequence[float], window: int) -> np.ndarray:
    """Trailing mean over the last ``window`` values (fewer at the start); NaNs are skipped."""
    v = np.asarray(values, dtype=float)
    ok = np.isfinite(v)
    csum = np.concatenate([[0.0], np.cumsum(np.where(ok, v, 0.0))])
    ccount = np.concatenate([[0], np.cumsum(ok)])
    idx = np.arange(1, len(v) + 1)
    lo = np.maximum(idx - max(int(window), 1), 0)
    count = ccount[idx] - ccount[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, (csum[idx] - csum[lo]) / np.maximum(count, 1), np.nan)


def cumulative_steps(env_steps: Sequence[float]) -> np.ndarray:
    """x-axis of a learning curve. ``env_steps`` is taken as the cumulative count the trainer
    logs; if a model's values are not strictly increasing they are per-row counts and summed."""
    s = np.asarray(env_steps, dtype=float)
    if len(s) > 1 and not np.all(np.diff(s) > 0):
        return np.cumsum(s)
    return s


def _curve(rows: Iterable[Mapping], phase: str | None, model: str) -> tuple[np.ndarray, np.ndarray]:
    picked = [
        r for r in rows
        if r.get("model") == model and (phase is None or r.get("phase") == phase)
        and r.get("env_steps") is not None and r.get("mean_return") is not None
    ]
    x = cumulative_steps([float(r["env_steps"]) for r in picked])
    y = np.array([float(r["mean_return"]) for r in picked], dtype=float)
    order = np.argsort(x, kind="stable")
    return x[order], y[order]


def plot_learning_curves(rows: Iterable[Mapping], path, window: int | None = None) -> Path:
    """Fig. 4: mean episode return against cumulative environment steps for the base shaped
    model (``1.0_1.0_1.0``, phase ``base``) and the fixed-reward model; raw points faint, running
    mean bold. A second panel shows the fine-tuned variants when ``rows`` has any. Returns the
    PNG path."""
    rows = list(rows)
    curves = {
        "shaped base (1.0_1.0_1.0)": (_curve(rows, "base", BASE_MODEL), "tab:blue"),
        "fixed reward": (_curve(rows, None, FIXED_MODEL), "tab:orange"),
    }
    finetune_models = sorted({str(r.get("model")) for r in rows if r.get("phase") == "finetune"})
    fig = new_figure(11.0 if finetune_models else 7.0, 4.2)
    axes = fig.subplots(1, 2 if finetune_models else 1, squeeze=False)[0]
    ax = axes[0]
    drawn = 0
    for label, ((x, y), colour) in curves.items():
        if len(x) == 0:
            continue
        drawn += 1
        w = window or max(1, len(y) // 20)
        ax.plot(x, y, ".", color=colour, alpha=0.18, markersize=3, rasterized=True)
        ax.plot(x, running_mean(y, w), "-", color=colour, linewidth=2,
                label=f"{label}, running mean of {w}")
    if not drawn:
        ax.text(0.5, 0.5, "no base or fixed-model rows", ha="center", va="center",
                transform=ax.transAxes)
    else:
        ax.legend(loc="lower right", fontsize=8)
    ax.set_xlabel("environment steps (cumulative)")
    ax.set_ylabel("mean episode return")
    ax.set_title("Learning curves (Fig. 4)")
    ax.grid(alpha=0.3)
    if finetune_models:
        ax2 = axes[1]
        finals = []
        for model in finetune_models:
            x, y = _curve(rows, "finetune", model)
            if len(x):
                ax2.plot(x, running_mean(y, max(1, len(y) // 10)), "-", color="tab:green",
                         alpha=0.25, linewidth=0.8)
                finals.append(y[-1])
        ax2.set_xlabel("fine-tuning environment steps")
        ax2.set_ylabel("mean episode return")
        extra = f", final median {np.median(finals):.3g}" if finals else ""
        ax2.set_title(f"Fine-tuning, {len(finetune_models)} variants{extra}")
        ax2.grid(alpha=0.3)
    for a in axes:
        a.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
    return save_figure(fig, path)


def _theta_of(model: Mapping) -> tuple[int, int, int] | None:
    theta = model.get("theta")
    if not isinstance(theta, Mapping):
        return None
    try:
        t = tuple(int(theta[k]) for k in ("speed", "position", "steering"))
    except (KeyError, TypeError, ValueError):
        return None
    return t if all(v in THETAS for v in t) else None


def _metric_of(model: Mapping, metric: str) -> float:
    value = model.get(metric)
    if value is None and isinstance(model.get("evaluation"), Mapping):
        value = model["evaluation"].get(metric)
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def variant_grid_values(models: Iterable[Mapping], metric: str) -> np.ndarray:
    """A 5×5×5 array [speed θ, position θ, steering θ] (index θ + 2) of ``metric``; NaN where no
    model of that θ has it. Several models with one θ (training seeds) are averaged. Models
    without a θ (the fixed-reward model) are left out."""
    sums = np.zeros((5, 5, 5))
    counts = np.zeros((5, 5, 5))
    for model in models:
        t = _theta_of(model)
        value = _metric_of(model, metric)
        if t is not None and model.get("reward") != "fixed" and math.isfinite(value):
            sums[t[0] + 2, t[1] + 2, t[2] + 2] += value
            counts[t[0] + 2, t[1] + 2, t[2] + 2] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def _fmt_cell(value: float) -> str:
    if not math.isfinite(value):
        return ""
    if float(value).is_integer() and abs(value) < 1e4:
        return str(int(value))
    return f"{value:.2g}" if abs(value) < 10 else f"{value:.3g}"


def plot_variant_heatmaps(
    models: Iterable[Mapping],
    path,
    metrics: Sequence[str] = ("goal_rate", "mean_speed", "mean_heading_change"),
    title: str | None = None,
    cmap: str = "viridis",
) -> Path:
    """Heat maps over the 125-variant grid: one row per metric, one panel per speed θ (−2 … 2),
    each panel position θ (rows) × steering θ (columns), values printed in the cells, one colour
    scale per metric (rates on a fixed 0–1 scale). Seeds of one variant are averaged; missing
    variants are grey. Returns the PNG path."""
    models = list(models)
    metrics = list(metrics)
    height = 2.75 * len(metrics) + (0.45 if title else 0.15)
    fig = new_figure(14.0, height, layout=None)
    grid = fig.add_gridspec(len(metrics), 6, width_ratios=[1, 1, 1, 1, 1, 0.07], wspace=0.35,
                            hspace=0.5, left=0.06, right=0.96, bottom=0.55 / height,
                            top=1 - (0.75 if title else 0.35) / height)
    axes = np.array([[fig.add_subplot(grid[r, c]) for c in range(5)]
                     for r in range(len(metrics))])
    if title:
        fig.suptitle(title, y=1 - 0.12 / height, va="top")
    for row, metric in enumerate(metrics):
        grid_values = variant_grid_values(models, metric)
        finite = grid_values[np.isfinite(grid_values)]
        if metric in _RATE_METRICS:
            vmin, vmax = 0.0, 1.0
        elif finite.size:
            vmin, vmax = float(finite.min()), float(finite.max())
            if vmin == vmax:
                vmin, vmax = vmin - 0.5, vmax + 0.5
        else:
            vmin, vmax = 0.0, 1.0
        image = None
        for col in range(5):
            ax = axes[row, col]
            panel = np.ma.masked_invalid(grid_values[col])
            ax.set_facecolor("#d0d0d0")
            image = ax.imshow(panel, origin="lower", cmap=cmap, vmin=vmin, vmax=vmax,
                              aspect="equal")
            span = vmax - vmin
            for i in range(5):
                for j in range(5):
                    v = grid_values[col, i, j]
                    if math.isfinite(v):
                        light = (v - vmin) / span < 0.55 if span else True
                        ax.text(j, i, _fmt_cell(v), ha="center", va="center", fontsize=6.5,
                                color="white" if light else "black")
            ax.set_xticks(range(5), [str(t) for t in THETAS], fontsize=7)
            ax.set_yticks(range(5), [str(t) for t in THETAS], fontsize=7)
            ax.set_xlabel("steering θ", fontsize=8)
            if col == 0:
                ax.set_ylabel(f"{METRIC_LABELS.get(metric, metric)}\nposition θ", fontsize=8)
            ax.set_title(f"speed θ = {THETAS[col]}", fontsize=9)
        fig.colorbar(image, cax=fig.add_subplot(grid[row, 5]))
    return save_figure(fig, path)
