"""Evaluation figures: outcome rates against the pedestrian suite and the cross-evaluation's
returns of every policy under every reward."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from jaxcross.spec import BASE_NAME, FIXED_NAME
from jaxcross.view.plots.base import (
    new_figure,
    save_figure,
)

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


def _block_ticks(names: Sequence[str]) -> tuple[list[int], list[str]]:
    """Tick every fifth name (the steering θ cycles fastest in variant order)."""
    ticks = list(range(0, len(names), 5))
    return ticks, [names[t] for t in ticks]
