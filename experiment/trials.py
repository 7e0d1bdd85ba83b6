"""The ``trials.csv`` contract: the columns in the order the experiment writes them, and the
values a row's outcome and acceptance rating may take. The storage writes it and the analysis
reads it, both from here; ``trial_row`` and ``csv_line`` format the row the storage appends."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence

COLUMNS = (
    "participant", "block", "trial", "trial_in_block", "trial_type", "model",
    "theta_speed", "theta_position", "theta_steering", "direction", "colour",
    "rating_speed", "rating_position", "rating_steering", "rating_av",
    "rt_safety_s", "rt_av_s", "outcome", "steps", "started_at", "ended_at", "min_distance_px",
)
TRIAL_TYPES = ("adaptive", "fixed", "human")
DIRECTIONS = ("left_to_right", "right_to_left")
COLOURS = ("blue", "silver", "white", "red", "yellow", "green", "brown", "orange")
OUTCOMES = ("goal", "collision", "timeout")
AV_MIN, AV_MAX = 1, 5  # the acceptance rating, a whole number


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        raise TypeError("booleans are not trial values")
    if isinstance(value, float):
        if not math.isfinite(value):
            return ""
        return repr(value + 0.0)
    return str(value)


def trial_row(participant: str, plan, *, ratings: Sequence[float], rating_av: int,
              rt_safety_s: float, rt_av_s: float, outcome: str, steps: int,
              started_at: str, ended_at: str, min_distance_px: float | None) -> dict[str, str]:
    """One ``trials.csv`` row (strings, in ``COLUMNS`` order) from a ``TrialPlan`` and results."""
    if outcome not in OUTCOMES:
        raise ValueError(f"outcome must be one of {', '.join(OUTCOMES)}, not {outcome!r}")
    if not (isinstance(rating_av, int) and AV_MIN <= rating_av <= AV_MAX):
        raise ValueError(f"rating_av must be an integer {AV_MIN}…{AV_MAX}, not {rating_av!r}")
    theta = plan.theta if plan.theta is not None else (None, None, None)
    values = {
        "participant": participant, "block": plan.block, "trial": plan.trial,
        "trial_in_block": plan.trial_in_block, "trial_type": plan.trial_type,
        "model": plan.model, "theta_speed": theta[0], "theta_position": theta[1],
        "theta_steering": theta[2], "direction": plan.direction, "colour": plan.colour,
        "rating_speed": float(ratings[0]), "rating_position": float(ratings[1]),
        "rating_steering": float(ratings[2]), "rating_av": int(rating_av),
        "rt_safety_s": round(float(rt_safety_s), 3), "rt_av_s": round(float(rt_av_s), 3),
        "outcome": outcome, "steps": int(steps), "started_at": started_at,
        "ended_at": ended_at,
        "min_distance_px": None if min_distance_px is None else round(float(min_distance_px), 2),
    }
    return {k: _cell(values[k]) for k in COLUMNS}


def csv_line(cells: Sequence[str]) -> bytes:
    """One CSV line of ``cells``, newline-terminated, as bytes (one ``write`` appends it)."""
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(cells)
    return buf.getvalue().encode("utf-8")
