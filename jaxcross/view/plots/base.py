"""What every figure of the package shares: a pyplot-free ``Figure`` on the Agg canvas,
saving it, the metrics' labels and the colour range of a heat map."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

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
