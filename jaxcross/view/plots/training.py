"""Learning curves of a run (the paper's Fig. 4) from its ``metrics.jsonl`` rows."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

from jaxcross.spec import BASE_NAME, FIXED_NAME
from jaxcross.view.plots.base import (
    new_figure,
    save_figure,
)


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
