"""Figures over the 125-variant grid: heat maps of a metric and behaviour by θ."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

from jaxcross.spec import TERMS, THETAS, theta_of_name
from jaxcross.view.plots.base import (
    _RATE_METRICS,
    METRIC_LABELS,
    colour_range,
    new_figure,
    save_figure,
)

BEHAVIOUR_LABELS = {
    "mean_speed_encounter": "mean speed, pedestrian within 100 px (px/step)",
    "stopped_share_encounter": "stopped share, pedestrian within 100 px",
    "steps_to_goal": "steps to the goal",
    "min_gap_px": "closest gap to the pedestrian (px)",
    "mean_heading_change": "mean heading change (rad)",
    "direction_changes": "direction changes per episode",
}
# The behaviours each θ axis governs: speed θ → how fast in the encounter (away from the
# pedestrian every variant drives at full speed, the zero-cost straight line), position θ →
# how direct and how close to the pedestrian, steering θ → how smooth.
GOVERNED = {
    "speed": ("mean_speed_encounter", "stopped_share_encounter"),
    "position": ("steps_to_goal", "min_gap_px"),
    "steering": ("mean_heading_change", "direction_changes"),
}


def _theta_of(model: Mapping) -> tuple[int, int, int] | None:
    theta = model.get("theta")
    if not isinstance(theta, Mapping):
        return None
    try:
        t = tuple(int(theta[k]) for k in TERMS)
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
    scale per metric fitted to its values (``colour_range``: goal rates of 0.96–1.0 use the
    whole scale, not a sliver of a 0–1 one). Seeds of one variant are averaged; missing variants
    are grey. Returns the PNG path."""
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
        vmin, vmax = colour_range(grid_values, rate=metric in _RATE_METRICS)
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


def variant_models(models) -> list[Mapping]:
    """Per-variant metrics with θ as ``variant_grid_values`` reads them, from either a list of
    manifest-style models (``theta`` a dict) or a mapping {variant name: metrics} (θ read from
    names such as ``"0.33_2.0_1.0"``; other names, e.g. ``"fixed"``, are left out)."""
    if not isinstance(models, Mapping):
        return list(models)
    out = []
    for name, metrics in models.items():
        theta = theta_of_name(str(name).split("#")[0])
        if theta is not None:
            theta = dict(zip(TERMS, theta, strict=True))
            out.append({"name": name, "reward": "shaped", "theta": theta, **metrics})
    return out


def plot_variant_behaviour(models, path, title: str | None = None) -> Path:
    """variant_behaviour.png: for each θ axis (rows: speed, position, steering) the two
    behaviours it governs (``GOVERNED``) against that θ (−2 … 2): one thin line per combination
    of the other two θ, the mean over them bold. ``models``: see ``variant_models``."""
    models = variant_models(models)
    fig = new_figure(10.0, 10.5)
    axes = fig.subplots(3, 2, squeeze=False)
    if title:
        fig.suptitle(title)
    for row, (axis, metrics) in enumerate(GOVERNED.items()):
        for col, metric in enumerate(metrics):
            ax = axes[row, col]
            grid = np.moveaxis(variant_grid_values(models, metric), row, 0).reshape(5, 25)
            for k in range(25):
                ax.plot(THETAS, grid[:, k], "-", color="tab:blue", alpha=0.25, linewidth=0.7)
            with np.errstate(invalid="ignore"):
                counts = np.isfinite(grid).sum(axis=1)
                mean = np.where(counts > 0, np.nansum(grid, axis=1) / np.maximum(counts, 1),
                                np.nan)
            ax.plot(THETAS, mean, "o-", color="black", linewidth=2.5,
                    label="mean over the other two θ")
            if not np.isfinite(grid).any():
                ax.text(0.5, 0.5, "no values", ha="center", va="center", transform=ax.transAxes)
            ax.set_xticks(THETAS)
            ax.set_xlabel(f"{axis} θ")
            ax.set_ylabel(BEHAVIOUR_LABELS.get(metric, metric))
            ax.set_title(f"{axis} axis: {BEHAVIOUR_LABELS.get(metric, metric)}", fontsize=10)
            ax.grid(alpha=0.3)
            if row == 0 and col == 0:
                ax.legend(loc="best", fontsize=8)
    return save_figure(fig, path)
