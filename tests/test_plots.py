"""jaxcross.view.plots: learning curves and variant heat maps are real PNGs, the helpers compute
what they say, degenerate input does not crash, and no pyplot state leaks."""

from __future__ import annotations

import math

import matplotlib
import numpy as np
import pytest
from matplotlib import image as mpimg

from jaxcross.view import plots

THETAS = (-2, -1, 0, 1, 2)


def _check_png(path) -> np.ndarray:
    assert path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(path)
    assert img.ndim == 3 and min(img.shape[:2]) > 200
    assert float(img[..., :3].std()) > 0.02  # not blank
    return img


def _rows():
    rng = np.random.default_rng(0)
    rows = []
    for model in ("1.0_1.0_1.0", "fixed"):
        for i in range(1, 41):
            rows.append({"phase": "base", "model": model, "env_steps": 5000 * i, "episodes": i,
                         "mean_return": -40 + i + float(rng.normal(0, 2)), "goal_rate": 0.5,
                         "collision_rate": 0.1})
    rows.append({"phase": "finetune", "model": "1.0_1.0_1.0", "env_steps": 100,
                 "mean_return": 3.0})
    rows.append({"phase": "finetune", "model": "0.5_1.0_1.0", "env_steps": 100,
                 "mean_return": 1.0})
    return rows


def _models():
    models = [{"name": "fixed", "reward": "fixed", "theta": None,
               "evaluation": {"goal_rate": 0.2}}]
    for s in THETAS:
        for p in THETAS:
            for h in THETAS:
                models.append({"name": f"{s}{p}{h}", "reward": "shaped",
                               "theta": {"speed": s, "position": p, "steering": h},
                               "evaluation": {"goal_rate": (s + 2) / 4, "mean_speed": 1 + p,
                                              "mean_heading_change": 0.1 * (h + 2)}})
    return models


def test_learning_curves_png(tmp_path):
    out = plots.plot_learning_curves(_rows(), tmp_path / "sub" / "fig4.png")
    assert out == tmp_path / "sub" / "fig4.png"
    _check_png(out)


def test_learning_curves_without_matching_rows_still_draws(tmp_path):
    out = plots.plot_learning_curves([{"phase": "base", "model": "other", "env_steps": 1,
                                       "mean_return": 0.0}], tmp_path / "empty.png")
    assert out.is_file() and out.read_bytes()[:4] == b"\x89PNG"
    assert plots.plot_learning_curves([], tmp_path / "none.png").is_file()


def test_variant_heatmaps_png(tmp_path):
    out = plots.plot_variant_heatmaps(_models(), tmp_path / "heat.png", title="zoo")
    img = _check_png(out)
    assert img.shape[0] > img.shape[1] / 2  # three rows of panels


def test_variant_heatmaps_tolerate_missing_and_constant_values(tmp_path):
    models = [{"theta": {"speed": 0, "position": 0, "steering": 0}, "evaluation": {}},
              {"theta": {"speed": 1, "position": 0, "steering": 0}, "goal_rate": "bad"},
              {"theta": {"speed": 9, "position": 0, "steering": 0}, "goal_rate": 1.0},
              {"theta": None, "mean_speed": 2.0},
              {"theta": {"speed": 2, "position": 2, "steering": 2}, "mean_speed": 2.0}]
    out = plots.plot_variant_heatmaps(models, tmp_path / "sparse.png",
                                      metrics=("goal_rate", "mean_speed"))
    assert out.read_bytes()[:4] == b"\x89PNG"
    assert plots.plot_variant_heatmaps([], tmp_path / "none.png").is_file()


def test_variant_grid_values_places_each_theta():
    grid = plots.variant_grid_values(_models(), "mean_speed")
    assert grid.shape == (5, 5, 5)
    for s in THETAS:
        for p in THETAS:
            for h in THETAS:
                assert grid[s + 2, p + 2, h + 2] == 1 + p
    top_level = plots.variant_grid_values(
        [{"theta": {"speed": -2, "position": 1, "steering": 2}, "times_chosen": 7}],
        "times_chosen")
    assert top_level[0, 3, 4] == 7 and np.isnan(top_level).sum() == 124
    seeds = [{"theta": {"speed": 0, "position": 0, "steering": 0}, "seed": k,
              "evaluation": {"goal_rate": v}} for k, v in enumerate((0.2, 0.6))]
    fixed = {"reward": "fixed", "theta": {"speed": 0, "position": 0, "steering": 0},
             "evaluation": {"goal_rate": 0.0}}
    assert plots.variant_grid_values([*seeds, fixed], "goal_rate")[2, 2, 2] == pytest.approx(0.4)


def test_running_mean_and_cumulative_steps():
    assert plots.running_mean([1, 2, 3, 4], 2).tolist() == [1, 1.5, 2.5, 3.5]
    rm = plots.running_mean([1, math.nan, 3], 3)
    assert rm.tolist() == [1, 1, 2]
    assert plots.cumulative_steps([10, 20, 30]).tolist() == [10, 20, 30]  # already cumulative
    assert plots.cumulative_steps([10, 10, 10]).tolist() == [10, 20, 30]  # per-row counts


def test_no_pyplot_state_leaks(tmp_path):
    plt = pytest.importorskip("matplotlib.pyplot")
    backend, figures = matplotlib.get_backend(), plt.get_fignums()
    plots.plot_learning_curves(_rows(), tmp_path / "a.png")
    plots.plot_variant_heatmaps(_models(), tmp_path / "b.png", metrics=("goal_rate",))
    assert plt.get_fignums() == figures and matplotlib.get_backend() == backend
