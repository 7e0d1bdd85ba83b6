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

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from jaxcross.spec import BASE_NAME, FIXED_NAME, TERMS, THETAS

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


def quantile_band(curves: Sequence[tuple[np.ndarray, np.ndarray]],
                  quantiles: Sequence[float] = (0.1, 0.5, 0.9)) -> tuple[np.ndarray, np.ndarray]:
    """Quantiles across models of curves (x, y) logged at possibly different x: each is
    interpolated onto the union of their x, inside its own x range only. Returns (x, values
    [len(quantiles), len(x)])."""
    curves = [(x, y) for x, y in curves if len(x)]
    if not curves:
        return np.zeros(0), np.zeros((len(quantiles), 0))
    grid = np.unique(np.concatenate([x for x, _ in curves]))
    stack = np.array([np.where((grid >= x[0]) & (grid <= x[-1]), np.interp(grid, x, y), np.nan)
                      for x, y in curves])
    values = np.full((len(quantiles), len(grid)), np.nan)
    some = np.isfinite(stack).any(axis=0)
    values[:, some] = np.nanquantile(stack[:, some], quantiles, axis=0)
    return grid, values


def _is_variant(name: str) -> bool:
    """A fine-tuned shaped variant ("0.33_2.0_3.0", a seed as "#1"), not the fixed reward's head
    (``"fixed#head"``)."""
    return name.split("#")[0] != FIXED_NAME


def plot_learning_curves(rows: Iterable[Mapping], path, window: int | None = None) -> Path:
    """Fig. 4: mean episode return against cumulative environment steps for the base shaped
    model (``1.0_1.0_1.0``, phase ``base``) and the fixed-reward model; raw points faint, running
    mean bold, one window for both (``window``, default a twentieth of the longer curve). When
    ``rows`` has fine-tuning rows, a second panel shows the variants' median running mean with
    its 10–90% band, window a tenth of the longest curve by default (the fixed reward's head,
    ``fixed#head``, is left out: its returns are on another scale). Returns the PNG path."""
    rows = list(rows)
    curves = {
        f"shaped base ({BASE_NAME})": (_curve(rows, "base", BASE_NAME), "tab:blue"),
        "fixed reward": (_curve(rows, None, FIXED_NAME), "tab:orange"),
    }
    finetune_models = sorted({str(r.get("model")) for r in rows if r.get("phase") == "finetune"})
    fig = new_figure(11.0 if finetune_models else 7.0, 4.2)
    axes = fig.subplots(1, 2 if finetune_models else 1, squeeze=False)[0]
    ax = axes[0]
    w = window or max(1, max(len(y) for (_, y), _ in curves.values()) // 20)
    drawn = 0
    for label, ((x, y), colour) in curves.items():
        if len(x) == 0:
            continue
        drawn += 1
        ax.plot(x, y, ".", color=colour, alpha=0.18, markersize=3, rasterized=True)
        ax.plot(x, running_mean(y, w), "-", color=colour, linewidth=2, label=label)
    if not drawn:
        ax.text(0.5, 0.5, "no base or fixed-model rows", ha="center", va="center",
                transform=ax.transAxes)
    else:
        ax.legend(loc="lower right", fontsize=8, title=f"bold: running mean of {w} chunks",
                  title_fontsize=8)
    ax.set_xlabel("environment steps (cumulative)")
    ax.set_ylabel("mean episode return")
    ax.set_title("Learning curves (Fig. 4)")
    ax.grid(alpha=0.3)
    if finetune_models:
        _plot_finetuning(axes[1], rows, finetune_models, window)
    for a in axes:
        a.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
    return save_figure(fig, path)


def _plot_finetuning(ax, rows: list[Mapping], models: list[str], window: int | None) -> None:
    """The fine-tuning panel: the variants' median running mean and 10–90% band, not one line
    per variant (125 overlapping lines hide the median)."""
    curves = [c for c in (_curve(rows, "finetune", m) for m in models if _is_variant(m))
              if len(c[0])]
    w = window or max(1, max((len(y) for _, y in curves), default=1) // 10)
    variants = [(x, running_mean(y, w)) for x, y in curves]
    finals = [y[-1] for _, y in curves]
    x, (low, median, high) = quantile_band(variants)
    if len(x):
        ax.fill_between(x, low, high, color="tab:green", alpha=0.25, linewidth=0,
                        label="10–90% of variants")
        ax.plot(x, median, "-", color="tab:green", linewidth=2,
                label=f"median of {len(variants)} variants")
        ax.legend(loc="lower right", fontsize=8, title=f"running mean of {w} chunks",
                  title_fontsize=8)
    else:
        ax.text(0.5, 0.5, "no variant rows", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("fine-tuning environment steps")
    ax.set_ylabel("mean episode return")
    extra = f", median final return {np.median(finals):.3g}" if finals else ""
    ax.set_title(f"Fine-tuning, {len(variants)} variants{extra}")
    ax.grid(alpha=0.3)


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


def colour_range(values: np.ndarray, rate: bool = False) -> tuple[float, float]:
    """(vmin, vmax) of a colour scale fitted to the finite ``values``; a constant metric gets a
    band around its value (inside [0, 1] for a ``rate``), no values a 0–1 scale."""
    finite = np.asarray(values, float)[np.isfinite(values)]
    if not finite.size:
        return 0.0, 1.0
    vmin, vmax = float(finite.min()), float(finite.max())
    if vmin == vmax:
        pad = 0.05 if rate else 0.5
        vmin, vmax = vmin - pad, vmax + pad
        if rate:
            vmin, vmax = max(vmin, 0.0), min(vmax, 1.0)
    return vmin, vmax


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


# ------------------------------------------------------------------ behaviour and evaluation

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
_SPELLED_THETA = {"0.33": -2, "0.5": -1, "1.0": 0, "2.0": 1, "3.0": 2}


def variant_models(models) -> list[Mapping]:
    """Per-variant metrics with θ as ``variant_grid_values`` reads them, from either a list of
    manifest-style models (``theta`` a dict) or a mapping {variant name: metrics} (θ read from
    names such as ``"0.33_2.0_1.0"``; other names, e.g. ``"fixed"``, are left out)."""
    if not isinstance(models, Mapping):
        return list(models)
    out = []
    for name, metrics in models.items():
        parts = str(name).split("#")[0].split("_")
        if len(parts) == 3 and all(p in _SPELLED_THETA for p in parts):
            theta = dict(zip(("speed", "position", "steering"),
                             (_SPELLED_THETA[p] for p in parts), strict=True))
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


_OUTCOMES = (("goal_rate", "goal"), ("collision_rate", "collision"), ("timeout_rate", "time-out"))


def plot_pedestrian_suite(suite: Mapping[str, Mapping[str, Mapping]], path,
                          fixed: str = FIXED_NAME, base: str = BASE_NAME,
                          title: str | None = None) -> Path:
    """Goal, collision and time-out rate per pedestrian (``suite``: {pedestrian: {model:
    metrics}}): the fixed-reward model, the base model and the variants' median with their
    min–max range; where the adversarial check ran, the variants' median unavoidable collision
    rate too."""
    names = list(suite)
    fig = new_figure(max(9.0, 1.1 * len(names) + 3.0), 8.5)
    axes = fig.subplots(3, 1, sharex=True, squeeze=False)[:, 0]
    fig.suptitle(title or "Outcomes per pedestrian (variants: median and min–max)")
    x = np.arange(len(names))
    for ax, (metric, label) in zip(axes, _OUTCOMES, strict=True):
        med, low, high = (np.full(len(names), np.nan) for _ in range(3))
        for k, ped in enumerate(names):
            values = [float(m[metric]) for n, m in suite[ped].items() if n != fixed]
            if values:
                med[k], low[k], high[k] = np.median(values), min(values), max(values)
        ax.errorbar(x - 0.12, med, yerr=[med - low, high - med], fmt="D", color="tab:green",
                    ecolor="tab:green", elinewidth=6, alpha=0.45, capsize=0, markersize=7,
                    label="variants: median, min–max")
        for model, marker, colour, dx in ((base, "o", "tab:blue", 0.0),
                                          (fixed, "s", "tab:orange", 0.12)):
            ys = [float(suite[ped][model][metric]) if model in suite[ped] else np.nan
                  for ped in names]
            ax.plot(x + dx, ys, marker, color=colour, markersize=8, label=model, linestyle="none")
        if metric == "collision_rate":
            un = [np.median([float(m["unavoidable_collision_rate"])
                             for n, m in suite[ped].items() if n != fixed
                             and "unavoidable_collision_rate" in m] or [np.nan])
                  for ped in names]
            if np.isfinite(un).any():
                ax.plot(x - 0.12, un, "v", color="tab:red", markersize=8, linestyle="none",
                        label="variants: median unavoidable")
        ax.set_ylim(-0.04, 1.04)
        ax.set_xlim(-0.5, len(names) - 0.5)
        ax.set_ylabel(f"{label} rate")
        ax.grid(alpha=0.3)
    handles = {}
    for ax in axes:
        for handle, text in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(text, handle)
    fig.legend(list(handles.values()), list(handles), loc="outside lower center", ncols=4,
               fontsize=9)
    axes[-1].set_xticks(x, names, rotation=20, ha="right")
    axes[-1].set_xlabel("pedestrian")
    return save_figure(fig, path)


def column_normalised(mean: np.ndarray, low_quantile: float = 0.1) -> np.ndarray:
    """Each column of [policy, reward] mapped to [0, 1]: 1 the column's best policy, 0 its
    ``low_quantile`` quantile or below (so a few colliding policies do not flatten the rest)."""
    m = np.asarray(mean, float)
    low = np.quantile(m, low_quantile, axis=0, keepdims=True)
    high = m.max(axis=0, keepdims=True)
    span = np.where(high > low, high - low, 1.0)
    return np.clip((m - low) / span, 0.0, 1.0)


def plot_cross_returns(result: Mapping, path, title: str | None = None) -> Path:
    """The cross-evaluation heat map: rows the policies, columns the rewards (both in variant
    order), each column normalised (``column_normalised``), the diagonal (each policy under its
    own reward) marked; other models (the fixed-reward one) as rows above, on their columns'
    scale."""
    mean = np.asarray(result["mean_return"], float)
    policies, rewards = list(result["policies"]), list(result["rewards"])
    others = result.get("others") or {}
    n = len(policies)
    fig = new_figure(11.0, 11.0, layout=None)
    extra = len(others)
    grid = fig.add_gridspec(2, 2, height_ratios=[max(extra, 0.01), n], width_ratios=[1, 0.03],
                            hspace=0.02, wspace=0.03, left=0.12, right=0.93, bottom=0.1,
                            top=0.92)
    ax = fig.add_subplot(grid[1, 0])
    low = np.quantile(mean, 0.1, axis=0, keepdims=True)
    high = mean.max(axis=0, keepdims=True)
    span = np.where(high > low, high - low, 1.0)
    image = ax.imshow(column_normalised(mean), cmap="viridis", vmin=0, vmax=1,
                      aspect="auto", interpolation="nearest")
    ax.scatter(np.arange(n), np.arange(n), s=9, facecolors="none", edgecolors="red",
               linewidths=0.8, label="own reward")
    best = np.argmax(mean, axis=0)
    ax.scatter(np.arange(n), best, s=6, marker="x", color="white", linewidths=0.6,
               label="best policy of the column")
    ticks, labels = _block_ticks(rewards)
    ax.set_xticks(ticks, labels, rotation=90, fontsize=6)
    ax.set_yticks(ticks, [policies[t] for t in ticks] if len(ticks) else [], fontsize=6)
    ax.set_xlabel("reward of variant (speed_position_steering exponents)")
    ax.set_ylabel("policy")
    ax.legend(loc="lower left", fontsize=7, framealpha=0.8)
    if extra:
        top = fig.add_subplot(grid[0, 0], sharex=ax)
        rows = np.array([o["mean_return"] for o in others.values()], float)
        top.imshow(np.clip((rows - low) / span, 0, 1), cmap="viridis", vmin=0, vmax=1,
                   aspect="auto", interpolation="nearest")
        top.set_yticks(range(extra), list(others), fontsize=7)
        top.tick_params(labelbottom=False)
    fig.colorbar(image, cax=fig.add_subplot(grid[1, 1]),
                 label="mean return, per column: 0 = 10th percentile or below, 1 = best")
    share = result.get("own_best_share")
    head = title or "Cross-evaluation: every policy under every variant's reward"
    if share is not None:
        head += (f"\nown-best share {share:.1%}, pairwise win rate "
                 f"{result.get('pairwise_win_rate', float('nan')):.1%}")
    fig.suptitle(head, fontsize=11)
    return save_figure(fig, path, dpi=110)


def plot_run(run_dir: Path, models: Sequence[Mapping], suite: Mapping) -> None:
    """A finished zoo run's figures in its folder: learning curves (its ``metrics.jsonl``),
    variant heat maps and behaviour by θ (``models``: the manifest's entries), and the
    pedestrian suite when it ran (``suite``: pedestrian → model → metrics)."""
    run_dir = Path(run_dir)
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()
            if line.strip()]
    plot_learning_curves(rows, run_dir / "learning_curves.png")
    plot_variant_heatmaps(models, run_dir / "variant_heatmaps.png")
    episodes = models[0]["evaluation"]["episodes"]
    plot_variant_behaviour(models, run_dir / "variant_behaviour.png",
                           title=f"Behaviour by θ ({episodes} greedy episodes per model)")
    if suite:
        plot_pedestrian_suite(suite, run_dir / "pedestrian_suite.png")


def _block_ticks(names: Sequence[str]) -> tuple[list[int], list[str]]:
    """Tick every fifth name (the steering θ cycles fastest in variant order)."""
    ticks = list(range(0, len(names), 5))
    return ticks, [names[t] for t in ticks]
