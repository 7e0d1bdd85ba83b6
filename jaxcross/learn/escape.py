"""The adversarial check of a collision: could any car have avoided a darting pedestrian?

A darting pedestrian (the walker's ``dart`` field) runs up the road at 2 px a step from some
moment on; ``dash_escapable`` searches every car position reachable from where the dash began,
and ``unavoidable_collisions`` applies it to each collision after a dash of an evaluation
(``jaxcross.learn.evaluate``), so a variant is judged only on the collisions it could avoid.
Numpy only, on the recorded start of each dash.
"""

from __future__ import annotations

import numpy as np

from jaxcross.core.types import (
    ACTION_MOVES,
    CAR_H,
    CAR_W,
    GOAL_POINT,
    PED_H,
    PED_W,
    ROAD_RECT,
    SCREEN_H,
    SCREEN_W,
    WALKER_FIELDS,
    WALKER_PED,
    EnvParams,
)

DART = WALKER_FIELDS.index("dart")
OFF_ROAD_TOP = ROAD_RECT[1] - PED_H  # a pedestrian whose top is above this has left the road

_MOVES = [(int(dx), int(dy)) for dx, dy in ACTION_MOVES]


def _dilate(cells: np.ndarray) -> np.ndarray:
    """Every cell one of the 25 moves can reach (moves off the grid are masked out)."""
    h, w = cells.shape
    out = np.zeros_like(cells)
    for dx, dy in _MOVES:
        out[max(dy, 0):h + min(dy, 0), max(dx, 0):w + min(dx, 0)] |= (
            cells[max(-dy, 0):h - max(dy, 0), max(-dx, 0):w - max(dx, 0)])
    return out


def dash_escapable(car, ped, *, direction: int, time: int = 0, time_limit: int | None = None,
                   leave_top: float = OFF_ROAD_TOP) -> bool:
    """Could any car avoid a darting pedestrian from here? ``car``: the car's top-left and
    ``ped``: the pedestrian's at the start of the step its dash began (at ``time``).

    The dash is deterministic (2 px up per step, clamped at y = 0, see
    ``jaxcross.core.dynamics.walker_step``), so this is a reachable-set search over a boolean grid
    of the car's on-screen positions (640 × 480 centres): each step the set is dilated by the 25
    moves (the mask: the centre stays on screen) and the positions strictly overlapping the
    pedestrian after its move are removed. The car escapes when a position survives until the
    pedestrian has left the road (top < 192 − 25), or the episode ends without a collision
    first: the goal, the time limit, or a position from which standing still is safe forever
    (beside the pedestrian's column, or wholly below it). Unavoidable when the set empties.
    ``leave_top``: the pedestrian's top below which it counts as gone (the road's by default)."""
    px, py = float(ped[0]), float(ped[1])
    lefts = np.arange(SCREEN_W) - CAR_W // 2  # grid column c: car left c − 30 (centre c)
    tops = np.arange(SCREEN_H) - CAR_H // 2
    beside = ~((lefts < px + PED_W) & (px < lefts + CAR_W))
    goal_x, goal_y = GOAL_POINT[direction]
    goal_cols = (lefts <= goal_x) & (goal_x < lefts + CAR_W)
    goal_rows = (tops <= goal_y) & (goal_y < tops + CAR_H)
    column = ~beside
    cells = np.zeros((SCREEN_H, SCREEN_W), bool)
    x0, y0 = int(car[0]) + CAR_W // 2, int(car[1]) + CAR_H // 2
    if not (0 <= x0 < SCREEN_W and 0 <= y0 < SCREEN_H):
        raise ValueError(f"the car's centre {x0, y0} is off the screen")
    left, top = int(car[0]), int(car[1])
    if left + CAR_W <= px or left >= px + PED_W or top >= py + PED_H:
        return True  # beside the pedestrian's column or below it: standing still is safe
    cells[y0, x0] = True
    box = [x0, x0 + 1, y0, y0 + 1]  # columns [box0, box1), rows [box2, box3) that may be set
    last = int(np.ceil(py / 2.0)) + 1  # from then on the pedestrian stands at y = 0
    for k in range(1, last + 2):
        ped_top = max(py - 2.0 * k, 0.0)
        if ped_top < leave_top:
            return True
        box = [max(box[0] - 3, 0), min(box[1] + 3, SCREEN_W),
               max(box[2] - 3, 0), min(box[3] + 3, SCREEN_H)]
        window = np.s_[box[2]:box[3], box[0]:box[1]]
        reach = _dilate(cells[window])
        hit_rows = (tops < ped_top + PED_H) & (ped_top < tops + CAR_H)
        reach &= ~(hit_rows[box[2]:box[3], None] & column[None, box[0]:box[1]])
        if not reach.any():
            return False
        cells[window] = reach
        if time_limit is not None and time + k >= time_limit:
            return True
        safe_rows = tops >= ped_top + PED_H
        safe = (beside[None, box[0]:box[1]] | safe_rows[box[2]:box[3], None]
                | (goal_rows[box[2]:box[3], None] & goal_cols[None, box[0]:box[1]]))
        if (reach & safe).any():
            return True
    return True  # the pedestrian stands still and a position survived


def unavoidable_collisions(acc: dict, time_limit) -> np.ndarray:
    """bool [2, episodes] for one model's accumulators: the collision came after a dash that no
    car could have escaped (``dash_escapable`` from where the dash began)."""
    collided = np.asarray(acc["collision"]) & np.asarray(acc["dash"])
    out = np.zeros(collided.shape, bool)
    for d, e in zip(*np.nonzero(collided), strict=True):
        out[d, e] = not dash_escapable(acc["dash_car"][d, e], acc["dash_ped"][d, e],
                                       direction=int(d), time=int(acc["dash_time"][d, e]),
                                       time_limit=int(time_limit[d]))
    return out


def can_dart(params: EnvParams) -> np.ndarray:
    """bool per model of stacked ``params``: its pedestrian may dart (the adversarial check
    applies)."""
    walker = np.asarray(params.ped_model) == WALKER_PED
    high = np.asarray(params.walker_high)[..., DART]
    weight = getattr(params, "walker_weight", None)
    if weight is not None and high.ndim > walker.ndim:  # styles mixed per episode
        high = np.where(np.asarray(weight) > 0, high, 0.0).max(axis=-1)
    return walker & (high > 0).any(axis=-1)
