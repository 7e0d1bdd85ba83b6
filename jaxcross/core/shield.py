"""A one-step safety shield on the action mask: no move that the pedestrian could turn into a
collision on the same step.

A pedestrian moves at most ``reach`` px per axis in a step: the keyboard's 2 px per held key
(``KEY_STEP``), which also bounds the paper's 2 px walk along a heading and every walker of
``presets``. The collision test of a step compares the car after its move with the pedestrian
after its own (``dynamics.collides``: strict overlap). So a move after which the car rect stays
clear of the pedestrian's rect grown by ``reach`` on every side cannot collide, whatever the
pedestrian does; ``shield_mask`` keeps only such moves of the valid ones. The car stops on the
spot and turns at will (no inertia), so some move is clear wherever the car is not hemmed in
against the screen's edge; where none is, the mask is left as it was and the driver's own
choice stands.

This is preemptive shielding (Alshiekh et al., "Safe reinforcement learning via shielding",
AAAI 2018) with the simplest sound model of the pedestrian: a driver — a zoo network's greedy
or softmax choice — picks among the shielded actions, so it drives as before wherever its
choice is clear, and otherwise takes its best clear one. It reads only the observation's
features (the car's and the pedestrian's top-left, and whether the pedestrian is present), so
any driver of the 14 numbers can use it. The original simulator's ``reference`` pedestrian
can jump further than 2 px in a step (its rotation about the screen origin), so there the
shield bounds only steps up to ``reach``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxcross.core.types import ACTION_MOVES, CAR_H, CAR_W, KEY_STEP, PED_H, PED_W

PED_REACH = KEY_STEP
"""px per axis a pedestrian can move in one step: what the shield keeps clear."""


def reachable(features: jax.Array, reach: float = PED_REACH) -> jax.Array:
    """bool[25]: the moves after which a present pedestrian, moving at most ``reach`` px per
    axis, could overlap the car (observation ``features``, raw px)."""
    car, ped, present = features[0:2], features[8:10], features[10] > 0
    after = car + jnp.asarray(ACTION_MOVES, features.dtype)
    hit = (after[:, 0] < ped[0] + PED_W + reach) & (ped[0] - reach < after[:, 0] + CAR_W)
    hit &= (after[:, 1] < ped[1] + PED_H + reach) & (ped[1] - reach < after[:, 1] + CAR_H)
    return hit & present


def shield_mask(features: jax.Array, mask: jax.Array, reach: float = PED_REACH) -> jax.Array:
    """bool[25]: the valid actions of ``mask`` the pedestrian cannot reach this step
    (``reachable``), or ``mask`` itself where every valid action is within reach."""
    clear = mask & ~reachable(features, reach)
    return jnp.where(jnp.any(clear), clear, mask)
