"""The study's numbers in one place, without JAX: θ and its terms, θ ↔ exponent ↔ variant name,
the 125-variant grid and Eq. 4 (a Likert rating ↦ the next θ).

The env, the trainer, the zoo format, the plots, the experiment and the analysis all take these
from here, so the numpy-only experiment path never loads JAX to spell a model's name.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

PRESETS = ("paper", "reference")  # the env presets (``jaxcross.core.presets``)
ESCAPE_HORIZON = 64
"""Steps the safety shield's escapes keep clear for (``jaxcross.core.shield.escapes``). With
64, no shielded strict model of stop 32's zoo met a paper walker in 2,000 episodes, where the
one-step shield let 0.15% and 0.6% through (docs/measurements.md, stop 35)."""
THETAS = (-2, -1, 0, 1, 2)
TERMS = ("speed", "position", "steering")
LIKERT_MIN, LIKERT_MAX = -3.0, 3.0
LIKERT_THRESHOLDS = (0.6, 1.8)  # Eq. 4: |rating| ≥ 0.6 moves θ one step, ≥ 1.8 two steps

FIXED_NAME = "fixed"  # the fixed-reward model's name in a zoo
BASE_THETA = (0, 0, 0)  # the linear utility: every exponent 1


class Variant(NamedTuple):
    """One of the 125 shaped-reward variants."""

    theta: tuple[int, int, int]  # (speed, position, steering), each in {-2..2}
    exponents: tuple[float, float, float]
    name: str  # as in the original: "{speed}_{position}_{steering}", e.g. "0.33_2.0_3.0"


def theta_to_exponent(theta):
    """θ ∈ {−2..2} ↦ utility exponent (1 + |θ|)^sign(θ): 1/3, 1/2, 1, 2, 3. Scalars give a float,
    arrays an array."""
    t = np.asarray(theta)
    if t.dtype == bool or not np.all(np.isin(t, THETAS)):
        raise ValueError(f"theta must be integers in {{-2, -1, 0, 1, 2}}, got {theta!r}")
    exponent = (1.0 + np.abs(t)) ** np.sign(t).astype(float)
    return float(exponent) if exponent.ndim == 0 else exponent


def exponent_label(exponent: float) -> str:
    """The original's two-decimal spelling of an exponent: 0.33, 0.5, 1.0, 2.0, 3.0."""
    return str(round(float(exponent), 2))


def variant_name(exponents: Sequence[float]) -> str:
    """A shaped variant's name from its 3 exponents (speed, position, steering)."""
    return "_".join(exponent_label(e) for e in exponents)


def theta_name(theta: Sequence[int]) -> str:
    """A shaped variant's name from θ = (speed, position, steering), each in −2..2."""
    t = tuple(theta) if isinstance(theta, Sequence | np.ndarray) and not isinstance(theta, str) \
        else ()
    if len(t) != 3 or not all(is_int(v) for v in t):
        raise ValueError(f"theta must be 3 ints (speed, position, steering), not {theta!r}")
    return variant_name(theta_to_exponent(np.array(t)))


def theta_of_name(name: str) -> tuple[int, int, int] | None:
    """A shaped variant's θ from its name ("0.33_2.0_1.0" → (−2, 1, 0)); None for any other
    name (e.g. ``"fixed"``). The inverse of ``theta_name``."""
    return _THETA_OF_NAME.get(name)


def is_int(v) -> bool:
    """An integer, Python or numpy (what a zoo's JSON, a session's config and θ may hold), but
    not a bool, which Python counts as an int."""
    return isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_)


def variant_grid() -> list[Variant]:
    """The 125 variants in canonical order: speed θ slowest, steering θ fastest, each −2 → 2
    (the order of the published zoo)."""
    grid = []
    for ts in THETAS:
        for tp in THETAS:
            for th in THETAS:
                exponents = tuple(theta_to_exponent(t) for t in (ts, tp, th))
                grid.append(Variant((ts, tp, th), exponents, variant_name(exponents)))
    return grid


def likert_to_theta(rating):
    """Eq. 4: a continuous rating in [−3, 3] ↦ θ ∈ {−2..2}.

    Intervals as in the paper: [−3, −1.8] → −2, (−1.8, −0.6] → −1, (−0.6, 0.6) → 0,
    [0.6, 1.8) → 1, [1.8, 3] → 2. Works on scalars (returns int) and arrays.
    """
    r = np.asarray(rating, dtype=float)
    if not np.all(np.isfinite(r)) or np.any((r < LIKERT_MIN) | (r > LIKERT_MAX)):
        raise ValueError(f"ratings must be finite numbers in [-3, 3], got {rating!r}")
    low, high = LIKERT_THRESHOLDS
    magnitude = np.where(np.abs(r) >= high, 2, np.where(np.abs(r) >= low, 1, 0))
    theta = (np.sign(r) * magnitude).astype(int)
    return int(theta) if theta.ndim == 0 else theta


BASE_NAME = theta_name(BASE_THETA)  # "1.0_1.0_1.0", the linear model
_THETA_OF_NAME = {v.name: v.theta for v in variant_grid()}
