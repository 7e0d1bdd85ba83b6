"""Mapping recorded car moves (e.g. a human's key presses) to action ids.

Pure numpy, so the front end can convert recordings without JAX.
"""

from __future__ import annotations

import numpy as np

_DIRECTIONS = [(0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1), (1, 0), (1, 1)]
NOOP = 24


def move_to_action(dx: int, dy: int, speed: int = 3) -> int:
    """The action that moves the car by unit key vector (dx, dy) ∈ {−1, 0, 1}² at ``speed``.

    (0, 0) is the no-op. Speed 1, 2 or 3 px per step (3 for human drives, as in the study).
    """
    if (dx, dy) == (0, 0):
        return NOOP
    if (dx, dy) not in _DIRECTIONS:
        raise ValueError(f"a move must be a unit key vector in {{-1, 0, 1}}², got {(dx, dy)}")
    if speed not in (1, 2, 3):
        raise ValueError(f"speed must be 1, 2 or 3 px per step, got {speed}")
    return _DIRECTIONS.index((dx, dy)) + 8 * (speed - 1)


def moves_to_actions(moves, speed: int = 3) -> np.ndarray:
    """int32 action ids for a sequence of unit key vectors."""
    return np.array([move_to_action(int(x), int(y), speed) for x, y in moves], dtype=np.int32)
