"""jaxcross.spec against the study's published zoo: θ ↔ exponent ↔ name for all 125 variants."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import SHARED_DATA, eq4  # eq4: the paper's Eq. 4 written out, independent of jaxcross

from jaxcross import spec

PREFIX = "maskedDQN_"
PUBLISHED = [e for e in json.loads((SHARED_DATA / "reference_zoo.json").read_text())["order"]
             if e["reward"] == "shaped"]


def test_the_published_zoo_has_the_125_variants_in_grid_order():
    assert len(PUBLISHED) == 125
    assert [tuple(e["theta"][k] for k in spec.TERMS) for e in PUBLISHED] == \
        [v.theta for v in spec.variant_grid()]


@pytest.mark.parametrize("index", range(125))
def test_theta_exponent_and_name_agree_with_the_published_zoo(index):
    entry, variant = PUBLISHED[index], spec.variant_grid()[index]
    theta = tuple(entry["theta"][k] for k in spec.TERMS)
    exponents = tuple(entry["exponents"][k] for k in spec.TERMS)
    name = entry["name"].removeprefix(PREFIX)
    assert variant.theta == theta
    assert variant.name == name == spec.theta_name(theta) == spec.variant_name(exponents)
    assert spec.theta_of_name(name) == theta
    assert [round(e, 2) for e in variant.exponents] == list(exponents)
    assert list(spec.theta_to_exponent(np.array(theta))) == list(variant.exponents)
    assert [spec.exponent_label(e) for e in exponents] == name.split("_")


@pytest.mark.parametrize("name", ["fixed", "1.0_1.0", "1.0_1.0_1.00", "4.0_1.0_1.0", ""])
def test_theta_of_name_is_none_for_what_is_not_a_variant_name(name):
    assert spec.theta_of_name(name) is None


def test_exponents_are_exact_not_the_two_decimal_labels():
    assert spec.theta_to_exponent(-2) == 1 / 3 and spec.theta_to_exponent(2) == 3.0
    assert spec.BASE_NAME == spec.theta_name(spec.BASE_THETA) == "1.0_1.0_1.0"


@pytest.mark.parametrize("bad", [(0, 0), (0, 0, 3), (0.5, 0, 0), (True, 0, 0), "000"])
def test_theta_name_refuses_what_is_not_three_thetas(bad):
    with pytest.raises(ValueError, match="theta"):
        spec.theta_name(bad)


@pytest.mark.parametrize(("rating", "theta"), [
    (-3.0, -2), (-1.8, -2), (-1.79, -1), (-0.6, -1), (-0.59, 0), (0.0, 0), (0.59, 0),
    (0.6, 1), (1.79, 1), (1.8, 2), (3.0, 2),
])
def test_eq4_bins_ratings_as_the_paper(rating, theta):
    assert spec.likert_to_theta(rating) == theta == eq4(rating)
    assert list(spec.likert_to_theta(np.array([rating, -rating]))) == [theta, -theta]


@pytest.mark.parametrize("bad", [math.nan, math.inf, -3.01, 3.5])
def test_eq4_refuses_ratings_outside_the_scale(bad):
    with pytest.raises(ValueError, match="ratings"):
        spec.likert_to_theta(bad)


def test_spec_is_where_the_presets_and_zoo_take_theta_from():
    from jaxcross import zoo
    from jaxcross.core import presets

    assert presets.theta_to_exponent is spec.theta_to_exponent
    assert presets.variant_grid is spec.variant_grid
    assert zoo.theta_name is spec.theta_name and zoo.FIXED_NAME == spec.FIXED_NAME


def test_io_writes_strict_json_atomically(tmp_path, monkeypatch):
    from jaxcross import io

    path = tmp_path / "out.json"
    io.write_json(path, {"a": np.array([1.0, np.inf]), "b": np.float32(np.nan), "c": -math.inf})
    assert json.loads(path.read_text()) == {"a": [1.0, "inf"], "b": "nan", "c": "-inf"}

    def power_cut(*_):
        raise KeyboardInterrupt("power cut")

    monkeypatch.setattr(io.os, "replace", power_cut)
    with pytest.raises(KeyboardInterrupt):
        io.write_json(path, {"a": 2})
    assert json.loads(path.read_text())["c"] == "-inf"  # the old file, whole
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]  # no temp file left
