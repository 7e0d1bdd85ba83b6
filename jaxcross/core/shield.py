"""A safety shield on the action mask: no move that the pedestrian could turn into a collision
on the same step, and none after which it could corner the car later.

A pedestrian moves at most ``reach`` px per axis in a step: the keyboard's 2 px per held key
(``KEY_STEP``), which also bounds the paper's 2 px walk along a heading and every walker of
``presets``. The collision test of a step compares the car after its move with the pedestrian
after its own (``dynamics.collides``: strict overlap). So a move after which the car rect stays
clear of the pedestrian's rect grown by ``reach`` on every side cannot collide, whatever the
pedestrian does (``reachable``).

That alone is not enough at the screen's edges. In open space a car clear of the pedestrian
stays clear by driving away (3 px a step against 2), but a car whose centre is on the top edge,
with a pedestrian coming up beneath it, cannot move up: it must get out sideways, and against
a pedestrian that follows it gains 1 px a step on a horizontal overlap of up to 76 px while the
gap below closes by 2. By the time every move is within one step's reach, none is clear, and
the one-step shield has nothing left to offer; that was every collision it let the strict
models of stop 32's zoo have with the paper's walk. So ``escapes`` looks further: after a move,
is there an escape — straight at 3 px a step in one of the 8 directions, each axis stopping at
the last whole step before the screen's bound, so every step is a valid action — that keeps
the car clear of the pedestrian's rect grown by ``reach`` px a step, for ``horizon`` steps,
this one included? The pedestrian is the worst case (anywhere within its reach), so where an
escape exists no pedestrian of at most ``reach`` px a step can force a collision within the
horizon.

``shield_mask`` keeps, of the valid moves, those with an escape; where none has one (a car
already cornered), those clear this step; where none is (hemmed in against the edge), the mask
as it was, and the driver's own choice stands. A driver — a zoo network's greedy or softmax
choice — picks among the actions kept, so it drives as before wherever its choice is safe, and
otherwise takes its best safe one.

This is preemptive shielding (Alshiekh et al., "Safe reinforcement learning via shielding",
AAAI 2018) with the simplest sound model of the pedestrian. It reads only the observation's
features (the car's and the pedestrian's top-left, and whether the pedestrian is present), so
any driver of the 14 numbers can use it. The original simulator's ``reference`` pedestrian
can jump further than 2 px in a step (its rotation about the screen origin), so there the
shield bounds only steps up to ``reach``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxcross.core.types import (
    ACTION_MOVES,
    CAR_H,
    CAR_HIGH,
    CAR_LOW,
    CAR_W,
    DIRECTIONS,
    KEY_STEP,
    PED_H,
    PED_W,
)
from jaxcross.spec import ESCAPE_HORIZON

PED_REACH = KEY_STEP
"""px per axis a pedestrian can move in one step: what the shield keeps clear."""

ESCAPE_SPEED = int(np.abs(ACTION_MOVES).max())  # px per axis per step: the car's fastest move
# Every action's move, and every escape's direction, per axis as an index: move + 3, sign + 1.
_MOVE_INDEX = np.asarray(ACTION_MOVES) + ESCAPE_SPEED
_ESCAPE = np.ones((3, 3), bool)
_ESCAPE[1, 1] = False  # standing still is no escape
_PICK = np.zeros((2 * ESCAPE_SPEED + 1, 2 * ESCAPE_SPEED + 1, len(ACTION_MOVES)), np.float32)
_PICK[_MOVE_INDEX[:, 0], _MOVE_INDEX[:, 1], np.arange(len(ACTION_MOVES))] = 1
assert {tuple(d) for d in DIRECTIONS} == {(x, y) for x in (-1, 0, 1) for y in (-1, 0, 1)} - {(0, 0)}


def reachable(features: jax.Array, reach: float = PED_REACH) -> jax.Array:
    """bool[25]: the moves after which a present pedestrian, moving at most ``reach`` px per
    axis, could overlap the car (observation ``features``, raw px)."""
    car, ped, present = features[0:2], features[8:10], features[10] > 0
    after = car + jnp.asarray(ACTION_MOVES, features.dtype)
    hit = (after[:, 0] < ped[0] + PED_W + reach) & (ped[0] - reach < after[:, 0] + CAR_W)
    hit &= (after[:, 1] < ped[1] + PED_H + reach) & (ped[1] - reach < after[:, 1] + CAR_H)
    return hit & present


def _axis_overlaps(car, ped, low, high, car_size, ped_size, horizon, reach):
    """uint32[7, 3, words]: bit k of row (move + 3, sign + 1) says whether, on step k + 1, the car's
    interval on this axis — after a first move of ``move`` px, then ``ESCAPE_SPEED`` px a step
    towards ``sign`` while a whole step fits before its bound — overlaps the pedestrian's grown
    by ``reach`` px a step. The bits are packed 32 to a word, so two axes combine with an AND."""
    dtype = jnp.asarray(car).dtype
    first = car + jnp.arange(-ESCAPE_SPEED, ESCAPE_SPEED + 1, dtype=dtype)[:, None]
    sign = jnp.arange(-1, 2, dtype=dtype)[None, :]
    room = jnp.where(sign > 0, high - first, first - low)
    steps = jnp.maximum(jnp.floor(room / ESCAPE_SPEED), 0)  # none past the bound already
    words = -(-horizon // 32)
    k = jnp.arange(1, 32 * words + 1, dtype=dtype)
    at = first[..., None] + ESCAPE_SPEED * sign[..., None] * jnp.minimum(k - 1, steps[..., None])
    over = (at < ped + ped_size + reach * k) & (ped - reach * k < at + car_size) & (k <= horizon)
    bits = over.reshape(*over.shape[:2], words, 32).astype(jnp.uint32)
    return jnp.sum(bits << jnp.arange(32, dtype=jnp.uint32), -1, dtype=jnp.uint32)


def escapes(features: jax.Array, horizon: int = ESCAPE_HORIZON,
            reach: float = PED_REACH) -> jax.Array:
    """bool[25]: the moves after which the car has an escape from a present pedestrian moving
    at most ``reach`` px per axis: a straight drive at 3 px a step (each axis stopping at the
    last whole step before the screen's bound) that keeps it clear for ``horizon`` steps, the
    move's own included. ``horizon`` = 1 is ``~reachable``."""
    car, ped, present = features[0:2], features[8:10], features[10] > 0
    x = _axis_overlaps(car[0], ped[0], CAR_LOW[0], CAR_HIGH[0], CAR_W, PED_W, horizon, reach)
    y = _axis_overlaps(car[1], ped[1], CAR_LOW[1], CAR_HIGH[1], CAR_H, PED_H, horizon, reach)
    # [move x, move y, sign x, sign y]: some step of the escape overlaps on both axes.
    hit = jnp.any((x[:, None, :, None] & y[None, :, None, :]) != 0, -1)
    clear = jnp.any(~hit & _ESCAPE, (-2, -1)).astype(jnp.float32)
    return (jnp.einsum("xy,xya->a", clear, _PICK) > 0) | ~present


def shield_mask(features: jax.Array, mask: jax.Array, horizon: int = ESCAPE_HORIZON,
                reach: float = PED_REACH) -> jax.Array:
    """bool[25]: the valid actions of ``mask`` with an escape (``escapes``); where none has
    one, those the pedestrian cannot reach this step (``reachable``); where every valid action
    is within reach, ``mask`` itself. ``horizon`` = 1 is the one-step shield alone."""
    clear = mask & ~reachable(features, reach)
    safe = clear & escapes(features, horizon, reach) if horizon > 1 else clear
    return jnp.where(jnp.any(safe), safe, jnp.where(jnp.any(clear), clear, mask))
