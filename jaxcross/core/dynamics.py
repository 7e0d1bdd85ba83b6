"""Car and pedestrian moves, the action mask, collisions and the goal test.

Every random quantity enters as an explicit uniform draw in [0, 1), so a test can feed the draws
recorded from the original simulator and compare step for step. All functions work on one env;
``jax.vmap`` them for many.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxcross.core.types import (
    ACTION_MOVES,
    CAR_H,
    CAR_START,
    CAR_W,
    FOOTPATH_RECT,
    GOAL_POINT,
    HEADING_PED,
    KERB_BAND,
    KERB_Y,
    KEY_STEP,
    NOOP,
    PED_H,
    PED_SPAWN,
    PED_W,
    ROAD_RECT,
    SCREEN_H,
    SCREEN_W,
    WALKER_PED,
    EnvParams,
    EnvState,
)

# Module constants stay numpy: a jnp array made at import time becomes a tracer when this module
# is first imported inside a ``jax.jit`` trace (the lazy ``jaxcross.step``), and leaks.
_HALF = np.array([CAR_W // 2, CAR_H // 2], np.int32)


def car_move(action: jax.Array) -> jax.Array:
    """Displacement int32[2] of an action id (0..24)."""
    return jnp.asarray(ACTION_MOVES)[action]


def action_mask(car: jax.Array) -> jax.Array:
    """bool[25]: a move is valid iff the car centre after it stays on screen; no-op always."""
    centre = car + _HALF + ACTION_MOVES
    inside = (centre[:, 0] >= 0) & (centre[:, 0] < SCREEN_W)
    inside &= (centre[:, 1] >= 0) & (centre[:, 1] < SCREEN_H)
    return inside.at[NOOP].set(True)


def overlaps(a_left, a_top, a_w, a_h, b_rect) -> jax.Array:
    """Strict overlap of rect a with the constant rect ``b_rect``: touching edges do not count."""
    bl, bt, bw, bh = b_rect
    return (a_left < bl + bw) & (bl < a_left + a_w) & (a_top < bt + bh) & (bt < a_top + a_h)


def on_road(car: jax.Array) -> jax.Array:
    """The car strictly overlaps the road or the footpath."""
    return overlaps(car[0], car[1], CAR_W, CAR_H, ROAD_RECT) | overlaps(
        car[0], car[1], CAR_W, CAR_H, FOOTPATH_RECT
    )


def collides(car: jax.Array, ped: jax.Array, ped_present: jax.Array) -> jax.Array:
    """The car rect strictly overlaps a present pedestrian's rect."""
    hit = (car[0] < ped[0] + PED_W) & (ped[0] < car[0] + CAR_W)
    hit &= (car[1] < ped[1] + PED_H) & (ped[1] < car[1] + CAR_H)
    return hit & ped_present


def reached_goal(car: jax.Array, direction: jax.Array) -> jax.Array:
    """The goal point lies inside the car rect (left ≤ gx < left + 60, top ≤ gy < top + 30)."""
    goal = goal_point(direction)
    return (car[0] <= goal[0]) & (goal[0] < car[0] + CAR_W) & (car[1] <= goal[1]) & (
        goal[1] < car[1] + CAR_H
    )


def goal_point(direction: jax.Array) -> jax.Array:
    return jnp.asarray(GOAL_POINT)[direction]


def car_start(direction: jax.Array) -> jax.Array:
    return jnp.asarray(CAR_START)[direction]


def ped_fully_on_screen(ped: jax.Array) -> jax.Array:
    return (ped[0] >= 0) & (ped[1] >= 0) & (ped[0] + PED_W <= SCREEN_W) & (
        ped[1] + PED_H <= SCREEN_H
    )


def spawn_pedestrian(draws: jax.Array, dtype=jnp.float32) -> jax.Array:
    """Top-left (320 + 4u₁ − 2, 420 + 4u₂ − 2) truncated to integers, from two uniform draws."""
    spawn = jnp.asarray(PED_SPAWN, dtype) + 4.0 * draws.astype(dtype) - 2.0
    return jnp.trunc(spawn)


def reference_ped_step(ped: jax.Array, draw: jax.Array) -> jax.Array:
    """The original random pedestrian, bit for bit (in float64).

    Move up 2 px to (X, Y), then rotate (X, Y) about the screen origin by ε = (2u − 1)/50 using
    φ = atan(|Y| / |X|) — the signs are lost, as in the original — and round half to even.
    If X = Y = 0 it moves by (+1, +1) instead.
    """
    eps = (2.0 * draw - 1.0) / 50.0
    x, y = ped[0], ped[1] - 2.0
    r = jnp.sqrt(x * x + y * y)
    safe_x = jnp.where(x == 0, 1.0, jnp.abs(x))
    phi = jnp.where(x == 0, jnp.pi / 2, jnp.arctan(jnp.abs(y) / safe_x))
    rotated = jnp.stack([jnp.round(r * jnp.cos(phi + eps)), jnp.round(r * jnp.sin(phi + eps))])
    at_origin = (x == 0) & (y == 0)
    return jnp.where(at_origin, ped + 1.0, rotated)


def heading_ped_step(
    ped: jax.Array, heading: jax.Array, draw: jax.Array, params: EnvParams
) -> tuple[jax.Array, jax.Array]:
    """The paper's pedestrian: exactly ``ped_speed`` px per step along a heading that random-walks
    around "up", bounded by ``ped_max_heading``, so a car at speed 3 can always escape."""
    turn = (2.0 * draw - 1.0) * params.ped_turn
    new_heading = jnp.clip(heading + turn, -params.ped_max_heading, params.ped_max_heading)
    step = params.ped_speed * jnp.stack([jnp.sin(new_heading), -jnp.cos(new_heading)])
    return ped + step.astype(ped.dtype), new_heading.astype(heading.dtype)


class PedMove(NamedTuple):
    """Where one step takes the pedestrian, with the walker's own counters."""

    ped: jax.Array
    heading: jax.Array
    pause: jax.Array
    side: jax.Array
    kerb: jax.Array
    go: jax.Array


PED_DRAWS = 4  # uniforms per pedestrian step: heading/reference, event, event length, duty


def sample_walker(draws: jax.Array, params: EnvParams) -> jax.Array:
    """An episode's walker style from ``WALKER_SIZE + 2`` uniforms: a mixture component picked
    by ``walker_weight``, every field uniform between its ``walker_low`` and ``walker_high``,
    caution only with the component's probability ``caution_share``."""
    cdf = jnp.cumsum(params.walker_weight)
    component = jnp.minimum(jnp.sum(draws[0] * cdf[-1] >= cdf), cdf.shape[0] - 1)
    low, high = params.walker_low[component], params.walker_high[component]
    style = low + draws[1:-1].astype(low.dtype) * (high - low)
    cautious = draws[-1] < params.caution_share[component]
    return style.at[6].set(jnp.where(cautious, style[6], 0.0))


def walker_step(state: EnvState, draws: jax.Array, params: EnvParams) -> PedMove:
    """A participant-like walker (what a person's keys do): 2 px per held key per axis.

    It stands ``delay`` steps at the spawn, then walks up with "up" held on a ``duty`` share of
    steps, starts pauses (mean ``pause_steps``), sideways runs of 3–11 steps and single steps
    back at the given rates; on reaching the kerb it stands ``kerb_wait`` steps, and a cautious
    walker also stands there while the car's centre is within ``caution`` px horizontally. A
    darting walker stands at the kerb until the car is within ``dart`` px, then crosses at full
    speed without pausing. While it stands (a pause, a kerb wait, waiting for the car) it holds
    no key at all: no sidesteps or steps back either, and a sideways run it was on is cut short.
    The car it reacts to is where the car was at the start of the step.
    ``draws``: [side sign, event, event length, duty coin], uniform in [0, 1).
    """
    delay, duty, pause_rate, pause_steps, side_rate, back_rate, caution, dart, kerb_wait = (
        state.walker[i] for i in range(9))
    u_sign, u_event, u_len, u_duty = (draws[i] for i in range(PED_DRAWS))
    ped = state.ped
    started = state.time >= delay
    gap = jnp.abs((state.car[0] + CAR_W / 2) - (ped[0] + PED_W / 2))
    at_kerb = (ped[1] >= KERB_Y) & (ped[1] < KERB_Y + KERB_BAND)
    go = state.ped_go | ((dart > 0) & at_kerb & (gap <= dart))
    arrive = at_kerb & ~state.ped_kerb
    free = started & ~go  # a dash ignores pauses and sidesteps
    pause = jnp.where(arrive, jnp.round(kerb_wait).astype(jnp.int32),
                      jnp.maximum(state.ped_pause - 1, 0))
    start_pause = free & (pause == 0) & (u_event < pause_rate)
    tail = -jnp.log1p(-jnp.minimum(u_len, 1.0 - jnp.finfo(u_len.dtype).epsneg))
    length = 1 + jnp.floor(tail * pause_steps).astype(jnp.int32)
    pause = jnp.where(start_pause, length, pause)
    hold = at_kerb & (((caution > 0) & (gap < caution)) | ((dart > 0) & ~go))
    stand = (pause > 0) | hold  # a pause, a kerb wait or waiting for the car: no key held
    side_at = pause_rate + side_rate
    start_side = free & ~stand & (state.ped_side == 0) & (u_event >= pause_rate) & (
        u_event < side_at)
    sign = jnp.where(u_sign < 0.5, -1, 1)
    side = jnp.where(start_side, sign * (3 + jnp.floor(u_len * 9).astype(jnp.int32)),
                     state.ped_side - jnp.sign(state.ped_side))  # standing cuts a run short
    back = free & ~stand & (u_event >= side_at) & (u_event < side_at + back_rate)
    walking = started & ~stand & (go | (u_duty < duty))
    dy = jnp.where(back, KEY_STEP, jnp.where(walking, -KEY_STEP, 0.0))
    dx = jnp.where(started & ~go & ~stand & (side != 0), KEY_STEP * jnp.sign(side), 0.0)
    moved = ped + jnp.stack([dx, dy]).astype(ped.dtype)
    bound = jnp.array([SCREEN_W - PED_W, SCREEN_H - PED_H], ped.dtype)
    moved = jnp.where(params.ped_clamp, jnp.clip(moved, 0, bound), moved)
    return PedMove(moved, state.ped_heading, pause, side, state.ped_kerb | arrive, go)


def pedestrian_step(state: EnvState, draws: jax.Array, params: EnvParams) -> PedMove:
    """One random-pedestrian step under the episode's pedestrian model (``state.ped_kind``)."""
    draws = draws.astype(state.ped.dtype)
    unchanged = PedMove(state.ped, state.ped_heading, state.ped_pause, state.ped_side,
                        state.ped_kerb, state.ped_go)
    reference = unchanged._replace(ped=reference_ped_step(state.ped, draws[0]).astype(
        state.ped.dtype))
    ped, heading = heading_ped_step(state.ped, state.ped_heading, draws[0], params)
    walked = walker_step(state, draws, params)
    kind = state.ped_kind
    pick = lambda a, b, c: jnp.where(kind == WALKER_PED, c, jnp.where(kind == HEADING_PED, b, a))  # noqa: E731
    return jax.tree.map(pick, reference, unchanged._replace(ped=ped, heading=heading), walked)
