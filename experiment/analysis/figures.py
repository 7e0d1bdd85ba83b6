"""The report's figures (Figs. 5, 6a, 6b, 7 and the θ-path and pedestrian figures).

Each function takes the ``Dataset`` and a PNG path, draws on a pyplot-free Agg figure
(``jaxcross.view.plots.new_figure``), writes the file and returns its path. Empty or degenerate data
gives a figure that says so instead of an exception.
"""

from __future__ import annotations

import numpy as np
from matplotlib import colormaps
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from scipy import ndimage

from experiment.analysis import schema
from experiment.analysis.load import Dataset
from experiment.analysis.results import MEASURES, key_trials
from experiment.analysis.stats import spearman
from jaxcross.view.plots import new_figure, plot_variant_heatmaps, save_figure

ASPECT_TITLES = {"speed": "Speed", "position": "Positioning", "steering": "Steering"}
_RNG_SEED = 0  # jitter of strip plots: fixed, so reports are reproducible


def _empty(ax, text: str = "no data") -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="0.4")


def _boxes(ax, groups: list[np.ndarray], positions, colours=None, width=0.6,
           strip: bool = True, rng=None) -> None:
    """Box plots (median bold red, whiskers 1.5 IQR) with jittered raw points behind."""
    data = [g[np.isfinite(g)] for g in groups]
    keep = [i for i, g in enumerate(data) if g.size]
    if not keep:
        return
    if strip:
        rng = rng or np.random.default_rng(_RNG_SEED)
        for i in keep:
            x = positions[i] + rng.uniform(-width * 0.35, width * 0.35, data[i].size)
            y = data[i] + rng.uniform(-0.06, 0.06, data[i].size)
            ax.scatter(x, y, s=4, color="0.35", alpha=0.25, linewidths=0, rasterized=True,
                       zorder=1)
    bp = ax.boxplot([data[i] for i in keep], positions=[positions[i] for i in keep],
                    widths=width, patch_artist=True, showfliers=False, zorder=2,
                    medianprops={"color": "red", "linewidth": 2.5},
                    whiskerprops={"color": "0.25"}, capprops={"color": "0.25"},
                    boxprops={"edgecolor": "0.2"})
    for patch, i in zip(bp["boxes"], keep, strict=True):
        patch.set_facecolor(colours[i] if colours else "#9ecae1")
        patch.set_alpha(0.75)


def _rating_axis(ax, label: str = "safety rating") -> None:
    ax.set_ylim(-3.3, 3.3)
    ax.set_yticks(range(-3, 4))
    ax.axhline(0, color="0.6", linewidth=0.8, zorder=0)
    ax.set_ylabel(label)
    ax.grid(axis="y", alpha=0.3)


def fig5_key_trials(ds: Dataset, path):
    """Fig. 5: each aspect's ratings at trials 1, 2, the 10th and the last."""
    trials = key_trials(ds)
    fig = new_figure(12.5, 4.2)
    axes = fig.subplots(1, 3, sharey=True)
    rng = np.random.default_rng(_RNG_SEED)
    for ax, aspect in zip(axes, schema.ASPECTS, strict=True):
        m = ds.matrix(f"rating_{aspect}")
        groups = [m[:, t - 1] for t in trials]
        _boxes(ax, groups, list(range(len(trials))), rng=rng)
        ax.set_xticks(range(len(trials)),
                      [f"trial {t}\nN={int(np.isfinite(g).sum())}"
                       for t, g in zip(trials, groups, strict=True)])
        ax.set_title(ASPECT_TITLES[aspect])
        _rating_axis(ax, "safety rating" if aspect == "speed" else "")
        if not any(np.isfinite(g).any() for g in groups):
            _empty(ax)
    fig.suptitle("Fig. 5 — ratings at the first two, the 10th and the last trial "
                 "(red: median; box: quartiles)")
    return save_figure(fig, path)


def fig6a_blocks(ds: Dataset, path):
    """Fig. 6a: mean of the three ratings at the first and last trial of each block, with the
    fixed-reward control trials of each block beside them."""
    d = ds.design
    mean = ds.matrix("rating_mean")
    types = ds.type_matrix()
    fig = new_figure(max(7.0, 1.9 * d.n_blocks + 1.5), 4.4)
    ax = fig.subplots()
    rng = np.random.default_rng(_RNG_SEED)
    firsts, lasts, fixed = [], [], []
    for b in range(d.n_blocks):
        t0, t1 = b * d.trials_per_block, (b + 1) * d.trials_per_block - 1
        firsts.append(mean[:, t0])
        lasts.append(mean[:, t1])
        block = slice(t0, t1 + 1)
        fixed_vals = np.where(types[:, block] == "fixed", mean[:, block], np.nan)
        fixed.append(fixed_vals[np.isfinite(fixed_vals)])
    centres = np.arange(d.n_blocks) * 3.0
    _boxes(ax, firsts, list(centres - 0.8), colours=["#c6dbef"] * d.n_blocks, width=0.7,
           rng=rng)
    _boxes(ax, lasts, list(centres), colours=["#3182bd"] * d.n_blocks, width=0.7, rng=rng)
    _boxes(ax, fixed, list(centres + 0.8), colours=["#fdae6b"] * d.n_blocks, width=0.7, rng=rng)
    med = lambda g: np.median(g[np.isfinite(g)]) if np.isfinite(g).any() else np.nan
    for c, f, last in zip(centres, firsts, lasts, strict=True):
        ax.plot([c - 0.8, c], [med(f), med(last)], "-", color="navy", linewidth=1.2, zorder=3)
    ax.set_xticks(centres, [f"block {b + 1}" for b in range(d.n_blocks)])
    _rating_axis(ax, "mean of the 3 safety ratings")
    ax.legend(handles=[Patch(facecolor="#c6dbef", label="first trial"),
                       Patch(facecolor="#3182bd", label="last trial"),
                       Patch(facecolor="#fdae6b", label="fixed-reward control")],
              loc="lower right", fontsize=8, ncol=3)
    ax.set_title("Fig. 6a — first vs last trial of each block (lines join the medians)")
    if not np.isfinite(mean).any():
        _empty(ax)
    return save_figure(fig, path)


def density_grid(x, y, xlim=(-3.25, 3.25), ylim=(0.5, 5.5), bins=(66, 51),
                 sigma=(2.5, 2.5)):
    """A smoothed 2-D histogram (counts → Gaussian filter), normalised to a maximum of 1.

    Robust where a KDE is not: any number of points, ties, a constant variable. Returns
    (x centres, y centres, density[y, x]); the density is all zeros without data."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y)
    h, xe, ye = np.histogram2d(x[ok], y[ok], bins=bins, range=(xlim, ylim))
    h = ndimage.gaussian_filter(h.T, sigma=(sigma[1], sigma[0]), mode="constant")
    top = h.max()
    if top > 0:
        h = h / top
    return (xe[:-1] + xe[1:]) / 2, (ye[:-1] + ye[1:]) / 2, h


def fig6b_av_density(ds: Dataset, path):
    """Fig. 6b: AV-likelihood against the mean rating, density contours by model type."""
    fig = new_figure(16.0, 4.4)
    axes = fig.subplots(1, 4, sharex=True, sharey=True)
    levels = [0.1, 0.25, 0.5, 0.75, 0.9]
    cmaps = {"human": "Blues", "fixed": "Oranges", "adaptive": "Greens"}
    handles = []
    for i, kind in enumerate(("human", "fixed", "adaptive")):
        sel = ds["trial_type"] == kind
        xs, ys, dens = density_grid(ds["rating_mean"][sel], ds["rating_av"][sel])
        ax = axes[i + 1]
        n = int(sel.sum())
        if dens.max() > 0:
            ax.contourf(xs, ys, dens, levels=[*levels, 1.0001], cmap=cmaps[kind], alpha=0.85)
            ax.contour(xs, ys, dens, levels=levels, colors=schema.TYPE_COLOURS[kind],
                       linewidths=0.6)
            axes[0].contour(xs, ys, dens, levels=levels, colors=schema.TYPE_COLOURS[kind],
                            linewidths=1.1)
        else:
            _empty(ax)
        ax.set_title(f"{schema.TYPE_LABELS[kind]}, n = {n}", fontsize=10)
        handles.append(Line2D([], [], color=schema.TYPE_COLOURS[kind],
                              label=f"{schema.TYPE_LABELS[kind]} (n = {n})"))
    fig.legend(handles=handles, fontsize=8, loc="outside lower center", ncol=3)
    axes[0].set_title("all types (contours at 10–90 % of each peak)", fontsize=10)
    for ax in axes:
        ax.set_xlim(-3.2, 3.2)
        ax.set_ylim(0.6, 5.4)
        ax.set_xlabel("mean of the 3 safety ratings")
        ax.set_yticks(range(1, 6))
        ax.grid(alpha=0.25)
    axes[0].set_ylabel("how likely an autonomous algorithm (1–5)")
    fig.suptitle("Fig. 6b — AV-likelihood against mean rating, by model type")
    return save_figure(fig, path)


def fig7_colour(ds: Dataset, path):
    """Fig. 7: ratings by car colour, one panel per aspect."""
    fig = new_figure(14.0, 4.3)
    axes = fig.subplots(1, 3, sharey=True)
    colours = [schema.COLOUR_HEX[c] for c in schema.COLOURS]
    rng = np.random.default_rng(_RNG_SEED)
    for ax, aspect in zip(axes, schema.ASPECTS, strict=True):
        values = ds[f"rating_{aspect}"]
        groups = [values[ds["colour"] == c] for c in schema.COLOURS]
        _boxes(ax, groups, list(range(len(groups))), colours=colours, rng=rng)
        ax.set_xticks(range(len(groups)),
                      [f"{c}\n{g.size}" for c, g in zip(schema.COLOURS, groups, strict=True)],
                      fontsize=8)
        ax.set_title(ASPECT_TITLES[aspect])
        _rating_axis(ax, "safety rating" if aspect == "speed" else "")
        if not len(values):
            _empty(ax)
    fig.suptitle("Fig. 7 — ratings by car colour (numbers: trials)")
    return save_figure(fig, path)


def theta_counts(ds: Dataset, path, table):
    """How often each variant drove an adaptive trial, as heat maps over the grid."""
    models = [{"theta": {"speed": r[0], "position": r[1], "steering": r[2]},
               "times_chosen": r[4], "n_participants": r[6]} for r in table.rows]
    return plot_variant_heatmaps(models, path, metrics=("times_chosen", "n_participants"),
                                 title="θ paths: adaptive trials per variant (top) and "
                                       "participants who met it (bottom)", cmap="magma")


def theta_distance(ds: Dataset, path):
    """|θ|₁ from the linear model over the trials of a block, per block and overall."""
    d = ds.design
    adaptive = ds["trial_type"] == "adaptive"
    l1 = np.sum(np.abs(np.stack([ds[c] for c in schema.THETA_COLUMNS])), axis=0) \
        if len(ds) else np.zeros(0)
    fig = new_figure(11.0, 4.0)
    ax, ax2 = fig.subplots(1, 2)
    ks = np.arange(1, d.trials_per_block + 1)
    cmap = colormaps["viridis"]
    for b in range(1, d.n_blocks + 1):
        sel = adaptive & (ds["block"] == b)
        means = [np.mean(l1[sel & (ds["trial_in_block"] == k)])
                 if np.any(sel & (ds["trial_in_block"] == k)) else np.nan for k in ks]
        ax.plot(ks, means, "-o", color=cmap(b / (d.n_blocks + 1)), markersize=3,
                linewidth=1, label=f"block {b}")
    overall, err, share = [], [], []
    for k in ks:
        v = l1[adaptive & (ds["trial_in_block"] == k)]
        overall.append(v.mean() if v.size else np.nan)
        err.append(1.96 * v.std(ddof=1) / np.sqrt(v.size) if v.size > 1 else np.nan)
        share.append(np.mean(v == 0) if v.size else np.nan)
    ax.errorbar(ks, overall, yerr=err, fmt="-s", color="black", linewidth=2, capsize=3,
                label="all blocks (95 % CI)")
    ax.set_xlabel("trial in block (adaptive trials)")
    ax.set_ylabel("mean |θ|₁ (0 = linear model, max 6)")
    ax.set_xticks(ks)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title("Distance of the chosen model from linear")
    ax2.bar(ks, share, color="#6baed6")
    ax2.set_ylim(0, 1.05)
    ax2.set_xticks(ks)
    ax2.set_xlabel("trial in block (adaptive trials)")
    ax2.set_ylabel("share of trials on the linear model")
    ax2.grid(axis="y", alpha=0.3)
    ax2.set_title("Still (or back) at θ = (0, 0, 0)")
    if not adaptive.any():
        _empty(ax)
    return save_figure(fig, path)


def ratings_vs_distance(ds: Dataset, path, n_bins: int = 8):
    """Each rating against the pedestrian's closest distance to the car: trials by model type,
    with the median (and quartiles) of all trials in distance octiles."""
    dist = ds["min_distance_px"]
    has = np.isfinite(dist)
    fig = new_figure(15.0, 4.3)
    axes = fig.subplots(1, 4, sharex=True)
    rng = np.random.default_rng(_RNG_SEED)
    edges = np.unique(np.quantile(dist[has], np.linspace(0, 1, n_bins + 1))) if has.any() \
        else np.zeros(0)
    for ax, (measure, col) in zip(axes, list(MEASURES.items())[:4], strict=True):
        for kind in ("adaptive", "fixed", "human"):
            sel = (ds["trial_type"] == kind) & has
            y = ds[col][sel] + rng.uniform(-0.05, 0.05, int(sel.sum()))
            ax.scatter(dist[sel], y, s=4, alpha=0.2, color=schema.TYPE_COLOURS[kind],
                       linewidths=0, label=schema.TYPE_LABELS[kind], rasterized=True)
        if edges.size > 1:
            which = np.clip(np.searchsorted(edges, dist[has], side="right") - 1, 0,
                            edges.size - 2)
            values = ds[col][has]
            centres, q = [], []
            for b in range(edges.size - 1):
                v = values[which == b]
                if v.size:
                    centres.append(float(np.median(dist[has][which == b])))
                    q.append(np.percentile(v, [25, 50, 75]))
            q = np.array(q)
            ax.fill_between(centres, q[:, 0], q[:, 2], color="black", alpha=0.12, linewidth=0)
            ax.plot(centres, q[:, 1], "-o", color="black", markersize=3, linewidth=1.5,
                    label="median of all trials (octiles)")
            rho = spearman(dist, ds[col], "", measure).statistic
            ax.set_title(f"{measure} (Spearman ρ = {rho:.2f})")
        else:
            ax.set_title(measure)
            _empty(ax, "no distances recorded")
        ax.set_xlabel("closest car–pedestrian distance (px)")
        _rating_axis(ax, "rating" if measure == "speed" else "")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, markerscale=3, loc="outside lower center", ncol=4)
    fig.suptitle("Ratings against the pedestrian's closest distance to the car")
    return save_figure(fig, path)

