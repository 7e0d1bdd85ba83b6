"""The data contract of one session's rows: a session's ``Design`` (blocks × trials per block,
from whichever names its config uses) and ``check_row``, which types one ``trials.csv`` row and
lists everything wrong with it against that design and ``experiment.analysis.schema``."""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime

from experiment.analysis import schema

INT_COLUMNS = ("block", "trial", "trial_in_block", "steps", "rating_av")
FLOAT_COLUMNS = ("theta_speed", "theta_position", "theta_steering", "rating_speed",
                 "rating_position", "rating_steering", "rt_safety_s", "rt_av_s",
                 "min_distance_px")


@dataclass(frozen=True)
class Design:
    """The block structure of a session: trials are numbered 1 … n_blocks × trials_per_block."""

    n_blocks: int = schema.DEFAULT_BLOCKS
    trials_per_block: int = schema.DEFAULT_TRIALS_PER_BLOCK

    @property
    def n_trials(self) -> int:
        return self.n_blocks * self.trials_per_block

    def __str__(self) -> str:
        return f"{self.n_blocks} blocks × {self.trials_per_block} trials"


def _first_int(config: dict, keys) -> int | None:
    for key in keys:
        value = config.get(key)
        if isinstance(value, int) and not isinstance(value, bool) and value > 0:
            return value
    return None


def design_from_config(config: dict) -> Design:
    """The session's blocks × trials per block, from whichever names its config uses."""
    blocks = _first_int(config, schema.BLOCK_KEYS)
    per_block = _first_int(config, schema.TRIALS_PER_BLOCK_KEYS)
    total = _first_int(config, schema.TOTAL_TRIALS_KEYS)
    if blocks and not per_block and total and total % blocks == 0:
        per_block = total // blocks
    if per_block and not blocks and total and total % per_block == 0:
        blocks = total // per_block
    return Design(blocks or schema.DEFAULT_BLOCKS, per_block or schema.DEFAULT_TRIALS_PER_BLOCK)


def _parse_int(text: str) -> int:
    value = float(text)
    if not math.isfinite(value) or not value.is_integer():
        raise ValueError
    return int(value)


def _parse_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError
    return value


def check_row(raw: dict[str, str], design: Design) -> tuple[dict, list[str]]:
    """Parse one CSV row; return the typed row and a list of what is wrong with it."""
    errors: list[str] = []
    row: dict = {}
    for name in schema.COLUMNS:
        text = (raw.get(name) or "").strip()
        if name in INT_COLUMNS:
            try:
                row[name] = _parse_int(text)
            except ValueError:
                errors.append(f"{name} {text!r} is not an integer")
                row[name] = 0
        elif name in FLOAT_COLUMNS:
            if text == "":
                row[name] = math.nan
                continue
            try:
                row[name] = _parse_float(text)
            except ValueError:
                errors.append(f"{name} {text!r} is not a finite number")
                row[name] = math.nan
        else:
            row[name] = text
    if errors:
        return row, errors

    def need(ok: bool, message: str) -> None:
        if not ok:
            errors.append(message)

    need(1 <= row["block"] <= design.n_blocks, f"block {row['block']} outside 1–{design.n_blocks}")
    need(1 <= row["trial_in_block"] <= design.trials_per_block,
         f"trial_in_block {row['trial_in_block']} outside 1–{design.trials_per_block}")
    need(1 <= row["trial"] <= design.n_trials, f"trial {row['trial']} outside 1–{design.n_trials}")
    expected = (row["block"] - 1) * design.trials_per_block + row["trial_in_block"]
    need(row["trial"] == expected,
         f"trial {row['trial']} does not match block {row['block']}, "
         f"trial_in_block {row['trial_in_block']}")
    need(row["trial_type"] in schema.TRIAL_TYPES, f"trial_type {row['trial_type']!r} unknown")
    need(row["model"] != "", "model is empty")
    if row["trial_type"] == "adaptive":
        for col in schema.THETA_COLUMNS:
            need(row[col] in schema.THETAS, f"{col} {row[col]} is not an integer in −2…2")
    need(row["direction"] in schema.DIRECTIONS, f"direction {row['direction']!r} unknown")
    need(row["colour"] in schema.COLOURS, f"colour {row['colour']!r} unknown")
    for col in schema.RATING_COLUMNS:
        need(schema.RATING_MIN <= row[col] <= schema.RATING_MAX if math.isfinite(row[col])
             else False, f"{col} {row[col]} outside [−3, 3]")
    need(schema.AV_MIN <= row["rating_av"] <= schema.AV_MAX,
         f"rating_av {row['rating_av']} outside 1–5")
    for col in ("rt_safety_s", "rt_av_s"):
        need(math.isfinite(row[col]) and row[col] >= 0, f"{col} {row[col]} is not a time ≥ 0")
    need(row["outcome"] in schema.OUTCOMES, f"outcome {row['outcome']!r} unknown")
    need(row["steps"] >= 0, f"steps {row['steps']} < 0")
    for col in ("started_at", "ended_at"):
        try:
            datetime.fromisoformat(row[col])
        except ValueError:
            errors.append(f"{col} {row[col]!r} is not an ISO-8601 time")
    need(not (row["min_distance_px"] < 0), f"min_distance_px {row['min_distance_px']} < 0")
    return row, errors
