"""The figures of a run: learning curves (the paper's Fig. 4, ``training``), heat maps and
behaviour over the 125-variant grid (``variants``), the pedestrian suite and the
cross-evaluation (``evaluation``); ``base`` holds what they share.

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
from collections.abc import Mapping, Sequence
from pathlib import Path

from jaxcross.view.plots.base import METRIC_LABELS, colour_range, new_figure, save_figure
from jaxcross.view.plots.evaluation import (
    column_normalised,
    plot_cross_returns,
    plot_pedestrian_suite,
)
from jaxcross.view.plots.training import (
    cumulative_steps,
    plot_learning_curves,
    quantile_band,
    running_mean,
)
from jaxcross.view.plots.variants import (
    BEHAVIOUR_LABELS,
    GOVERNED,
    plot_variant_behaviour,
    plot_variant_heatmaps,
    variant_grid_values,
    variant_models,
)

__all__ = [
    "BEHAVIOUR_LABELS", "GOVERNED", "METRIC_LABELS", "colour_range", "column_normalised",
    "cumulative_steps", "new_figure", "plot_cross_returns", "plot_learning_curves",
    "plot_pedestrian_suite", "plot_run", "plot_variant_behaviour", "plot_variant_heatmaps",
    "quantile_band", "running_mean", "save_figure", "variant_grid_values", "variant_models",
]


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
