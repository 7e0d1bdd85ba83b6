"""The pure-JAX core: hand-computed rewards, masks, goal boundaries, the paper preset's stated
properties, property tests over random states, one compile for 125 stacked variants, keys.

Expected values are computed here from the spec's formulas (``shared/spec/crossing.md``), never
by calling the implementation. Every jitted function is built once at module scope.
"""

from __future__ import annotations

import json
import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import jaxcross
from jaxcross.core.draws import uniform

LEVELS = (1 / 3, 1 / 2, 1.0, 2.0, 3.0)  # the five utility exponents
NOOP = 24
RIGHT3, LEFT3 = 22, 18  # direction 6 / 2 at speed 3
# Unit vector of each direction index: down, down-left, left, up-left, up, up-right, right,
# down-right (y grows downwards), as the spec lists them.
UNIT = [(0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1), (1, 0), (1, 1)]
MOVES = [(UNIT[a % 8][0] * (a // 8 + 1), UNIT[a % 8][1] * (a // 8 + 1)) for a in range(24)]
MOVES.append((0, 0))
START = {0: (60, 265), 1: (580, 185)}
GOAL = {0: (640, 280), 1: (0, 200)}
LIMIT = {0: 522, 1: 581}  # paper: distance to the goal at speed 1 (521, 580) plus one

STEP_PED = jax.jit(jaxcross.step_with_pedestrian)
STEP_DRAW = jax.jit(jaxcross.step_with_draws)
OBSERVE = jax.jit(jaxcross.observe)
RESET = jax.jit(jaxcross.reset)
ZERO_MOVE = np.zeros(2, np.float32)

PAPER_VARIANTS = [jaxcross.paper_params(v.theta) for v in jaxcross.variant_grid()]
PAPER_FIXED = jaxcross.paper_params(reward="fixed")
ALL_PAPER = [*PAPER_VARIANTS, PAPER_FIXED]  # 125 shaped variants, then the fixed reward
STACKED_PAPER = jaxcross.stack_params(ALL_PAPER)
STACKED_VARIANTS = jaxcross.stack_params(PAPER_VARIANTS)


def state_at(car, *, last_move=(0, 0), ped=(0.0, 0.0), ped_present=False, direction=0,
             params=None, time=0, heading=0.0):
    """A state with everything placed by hand."""
    params = jaxcross.paper_params() if params is None else params
    state = jaxcross.initial_state(direction, jnp.asarray(ped, jnp.float32), params)
    return state.replace(
        car=jnp.asarray(car, jnp.int32), last_move=jnp.asarray(last_move, jnp.int32),
        ped_present=jnp.asarray(ped_present), time=jnp.asarray(time, jnp.int32),
        ped_heading=jnp.asarray(heading, jnp.float32),
    )


def step_from(car, action, params, **kw):
    """One step with the pedestrian held still (keyboard step with a zero move)."""
    state = state_at(car, params=params, **kw)
    return STEP_PED(state, np.int32(action), ZERO_MOVE, params)


def shaped(p, s, h, exponents):
    """The spec's R = (p^aₚ − 1) + (s^aₛ − 1) + (h^aₕ − 1); exponents (speed, position, steering)
    as the presets order them."""
    a_s, a_p, a_h = exponents
    return (p**a_p - 1) + (s**a_s - 1) + (h**a_h - 1)


def h_of(move, last):
    """Heading term (π − δ)/π, δ = arccos(a·b / (|a||b| + 1e-15)) as the original computes it
    (so "opposite" gives h ≈ 6e-9, not 0); a zero move gives 0.5."""
    norms = math.hypot(*move) * math.hypot(*last)
    if norms == 0:
        return 0.5
    cos = (move[0] * last[0] + move[1] * last[1]) / (norms + 1e-15)
    return (math.pi - math.acos(max(-1.0, min(1.0, cos)))) / math.pi


def p_of(car, direction):
    """Position term: (900 − Manhattan distance of the car centre to the goal)/900."""
    gx, gy = GOAL[direction]
    d = abs(car[0] + 30 - gx) + abs(car[1] + 15 - gy)
    return (900 - d) / 900 + 1e-15


# ----------------------------------------------------------------------------- rewards by hand


@pytest.mark.parametrize("level", LEVELS)
@pytest.mark.parametrize("speed", [0, 1, 2, 3])
def test_speed_term(level, speed):
    exponents = (level, 2.0, 0.5)
    params = jaxcross.reference_params(exponents)
    action = NOOP if speed == 0 else 6 + 8 * (speed - 1)  # right at `speed`
    _, state, reward, *_, info = step_from((100, 250), action, params, last_move=(3, 0))
    # After the move: car (100 + k, 250), centre (130 + k, 265), d = 510 − k + 15.
    p = (900 - (525 - speed)) / 900
    h = 1.0 if speed else 0.5  # same direction as the last move; a zero move gives 0.5
    assert float(info["speed_term"]) == pytest.approx(speed / 3)
    assert float(reward) == pytest.approx(shaped(p, speed / 3, h, exponents), rel=1e-5, abs=1e-5)


POSITIONS = [  # (car top-left after a no-op, direction, Manhattan distance d)
    ((520, 265), 0, 90),  # centre (550, 280)
    ((160, 265), 0, 450),  # centre (190, 280)
    ((300, 50), 0, 310 + 215),  # on the footpath, centre (330, 65)
    ((-30, 200), 0, 640 + 65),  # centre (0, 215)
    ((100, 185), 1, 130),  # centre (130, 200), goal (0, 200)
    ((400, 250), 1, 430 + 65),
]


@pytest.mark.parametrize("level", LEVELS)
@pytest.mark.parametrize(("car", "direction", "d"), POSITIONS)
def test_position_term(level, car, direction, d):
    exponents = (2.0, level, 1 / 3)
    params = jaxcross.reference_params(exponents)
    _, _, reward, *_, info = step_from(car, NOOP, params, direction=direction)
    p = (900 - d) / 900
    assert float(info["position_term"]) == pytest.approx(p, rel=1e-6)
    # A no-op: s = 0, h = 0.5; all these cars are on the road or the footpath.
    assert float(reward) == pytest.approx(shaped(p, 0.0, 0.5, exponents), rel=1e-5, abs=1e-5)


HEADINGS = [  # (last move, this action, h)
    ((3, 0), RIGHT3, 1.0),  # same direction: δ = 0
    ((1, 0), RIGHT3, 1.0),  # same direction, other speed
    ((0, 3), RIGHT3, 0.5),  # perpendicular: δ = π/2
    ((0, -1), RIGHT3, 0.5),
    ((-2, 0), RIGHT3, 0.0),  # opposite: δ = π
    ((2, 2), RIGHT3, 0.75),  # 45°
    ((-3, 3), RIGHT3, 0.25),  # 135°
    ((0, 0), RIGHT3, 0.5),  # zero last move (the first step)
    ((3, 0), NOOP, 0.5),  # zero move now
]


@pytest.mark.parametrize("level", LEVELS)
@pytest.mark.parametrize(("last", "action", "h"), HEADINGS)
def test_heading_term(level, last, action, h):
    exponents = (0.5, 3.0, level)
    params = jaxcross.reference_params(exponents)
    _, state, reward, *_, info = step_from((100, 250), action, params, last_move=last)
    car = (103, 250) if action == RIGHT3 else (100, 250)
    s = 1.0 if action == RIGHT3 else 0.0
    assert tuple(np.asarray(state.car)) == car
    assert float(info["steering_term"]) == pytest.approx(h, abs=1e-6)
    move = (3, 0) if action == RIGHT3 else (0, 0)
    assert h_of(move, last) == pytest.approx(h, abs=1e-6)
    expected = shaped(p_of(car, 0), s, h_of(move, last), exponents)
    assert float(reward) == pytest.approx(expected, rel=1e-5, abs=1e-5)


ROAD_CASES = [  # (car top-left, on road?) — strict overlap with road (0,192,640,96) or footpath
    ((100, 250), True),
    ((100, 100), False),
    ((100, 162), False),  # bottom edge touches the road's top edge: no overlap
    ((100, 163), True),
    ((100, 288), False),  # top edge touches the road's bottom edge
    ((100, 287), True),
    ((228, 100), False),  # right edge touches the footpath's left edge (x = 288)
    ((229, 100), True),
    ((352, 400), False),  # left edge touches the footpath's right edge (x = 352)
    ((351, 400), True),
]


@pytest.mark.parametrize("preset", ["paper", "reference"])
@pytest.mark.parametrize(("car", "on_road"), ROAD_CASES)
def test_fixed_reward_on_and_off_road(preset, car, on_road):
    params = jaxcross.make_params(preset, reward="fixed")
    _, _, reward, terminated, _, info = step_from(car, NOOP, params)
    assert bool(info["offroad"]) == (not on_road)
    assert float(reward) == (-3.0 if on_road else -5.0)
    assert not bool(terminated)


@pytest.mark.parametrize("preset", ["paper", "reference"])
def test_shaped_offroad_costs_one(preset):
    params = jaxcross.make_params(preset)  # exponents 1
    _, _, reward, *_ = step_from((100, 100), NOOP, params)
    # Centre (130, 115): d = 510 + 165 = 675, p = 0.25; s = 0, h = 0.5; off road −1.
    assert float(reward) == pytest.approx((0.25 - 1) + (0 - 1) + (0.5 - 1) - 1, abs=1e-6)


def test_far_corner_reference_linear_fallback_and_paper_clip():
    # Right→left, car centre (639, 479): d = 639 + 279 = 918 > 900, so p < 0; off road.
    p = (900 - 918) / 900 + 1e-15
    for level in (1 / 3, 0.5):  # a fractional exponent of a negative p: NaN → linear
        params = jaxcross.reference_params((1.0, level, 1.0))
        _, _, reward, *_ = step_from((609, 464), NOOP, params, direction=1)
        assert float(reward) == pytest.approx((0 + p + 0.5 - 3) - 1, abs=1e-5)
    params = jaxcross.reference_params((1.0, 2.0, 1.0))  # an integer exponent: no NaN
    _, _, reward, *_ = step_from((609, 464), NOOP, params, direction=1)
    assert float(reward) == pytest.approx(shaped(p, 0, 0.5, (1, 2, 1)) - 1, abs=1e-5)
    for level in LEVELS:  # paper: p clipped to (0, 1], p^a ≈ 0
        params = jaxcross.paper_exponent_params((1.0, level, 1.0))
        _, _, reward, *_, info = step_from((609, 464), NOOP, params, direction=1)
        assert 0 < float(info["position_term"]) < 1e-30
        assert float(reward) == pytest.approx((0 - 1) + (0 - 1) + (0.5**1 - 1) - 1, abs=1e-5)


MIN_STEP_SHAPED = -4.0  # three terms, each ≥ −1, and −1 off road
MIN_STEP_FIXED = -5.0  # off road
MAX_STEPS = max(LIMIT.values())  # 581: right→left, 580 px at 1 px/step, plus one


def test_paper_time_limits_by_hand():
    # left→right: goal reached once left ≥ 640 − 59 = 581, from 60: 521 steps; right→left: from
    # left 580 to left ≤ 0: 580 steps.
    assert (581 - 60 + 1, 580 + 1) == (LIMIT[0], LIMIT[1])
    np.testing.assert_array_equal(np.asarray(jaxcross.paper_params().time_limit), [522, 581])


@pytest.mark.parametrize("reward_kind", ["shaped", "fixed"])
def test_paper_collision_penalty(reward_kind):
    params = jaxcross.paper_params((1, -2, 2), reward=reward_kind)
    # Car (130, 265) → (133, 265) spans x 133..193; pedestrian at x 190..206, y 270..295.
    _, _, reward, terminated, truncated, info = step_from(
        (130, 265), RIGHT3, params, ped=(190.0, 270.0), ped_present=True)
    worst = (MIN_STEP_SHAPED if reward_kind == "shaped" else MIN_STEP_FIXED) * MAX_STEPS
    assert bool(info["collision"]) and bool(terminated) and not bool(truncated)
    assert np.isfinite(float(reward)) and float(reward) < worst


def test_offroad_collision_reference_quirk_vs_paper():
    # Car (60, 90) → (63, 90): x 63..123, y 90..120 overlaps the pedestrian at (100, 100), 16×25,
    # off road (above the road, left of the footpath).
    kw = dict(last_move=(0, 0), ped=(100.0, 100.0), ped_present=True)
    ref = jaxcross.reference_params()
    _, _, reward, terminated, _, info = step_from((60, 90), RIGHT3, ref, **kw)
    p = (900 - (547 + 175)) / 900  # centre (93, 105)
    assert bool(info["collision"]) and bool(info["offroad"]) and bool(terminated)
    assert float(reward) == pytest.approx(shaped(p, 1, 0.5, (1, 1, 1)) - 1, abs=1e-5)
    paper = jaxcross.paper_params()
    _, _, reward, terminated, _, info = step_from((60, 90), RIGHT3, paper, **kw)
    assert bool(info["collision"]) and bool(terminated)
    assert float(reward) < MIN_STEP_SHAPED * MAX_STEPS
    # An on-road collision in the reference preset costs −∞.
    _, _, reward, *_ = step_from((130, 265), RIGHT3, ref, ped=(190.0, 270.0), ped_present=True)
    assert float(reward) == -np.inf


@pytest.mark.parametrize("level", LEVELS)
def test_reference_goal_swaps_p_to_640(level):
    exponents = (1.0, level, 1.0)
    params = jaxcross.reference_params(exponents)
    # Car (578, 265) → (581, 265): left 581 ≤ 640 < 641 and 265 ≤ 280 < 295: the goal.
    _, _, reward, terminated, _, info = step_from((578, 265), RIGHT3, params, last_move=(3, 0))
    assert bool(info["goal"]) and bool(terminated)
    assert float(reward) == pytest.approx(640.0**level - 1, rel=1e-6)
    fixed = jaxcross.reference_params(reward="fixed")
    _, _, reward, *_ = step_from((578, 265), RIGHT3, fixed, last_move=(3, 0))
    assert float(reward) == pytest.approx(106.83, abs=5e-3)


def straight_costs_by_hand(direction, exponents):
    """Per-step shaped rewards of the straight full-speed drive, from the spec's formulas."""
    if direction == 0:  # centre x 90 + 3i, goal reached when left ≥ 581: 174 steps
        n = math.ceil((581 - 60) / 3)
        p = [(900 - (550 - 3 * i)) / 900 for i in range(1, n + 1)]
    else:  # centre x 610 − 3i, goal reached when left ≤ 0: 194 steps
        n = math.ceil(580 / 3)
        p = [(900 - (610 - 3 * i)) / 900 for i in range(1, n + 1)]
    h = [0.5] + [1.0] * (n - 1)
    return [shaped(pi, 1.0, hi, exponents) for pi, hi in zip(p, h, strict=True)]


@pytest.mark.parametrize("theta", [(0, 0, 0), (-2, 2, 1), (2, -1, -2)])
@pytest.mark.parametrize("direction", [0, 1])
def test_paper_goal_bonus_by_hand(theta, direction):
    exponents = tuple(jaxcross.theta_to_exponent(t) for t in theta)
    params = jaxcross.paper_params(theta)
    costs = straight_costs_by_hand(direction, exponents)
    bonus = -sum(costs)
    n = len(costs)
    assert n == (174 if direction == 0 else 194)
    sign = 1 if direction == 0 else -1
    before = (START[direction][0] + sign * 3 * (n - 1), START[direction][1])
    action = RIGHT3 if direction == 0 else LEFT3
    _, _, reward, terminated, _, info = step_from(
        before, action, params, direction=direction, last_move=(3 * sign, 0))
    assert bool(info["goal"]) and bool(terminated)
    assert float(reward) == pytest.approx(costs[-1] + bonus, rel=1e-5, abs=1e-4)
    # Fixed reward: −3 per step, the bonus pays back 3 per step of the straight drive.
    fixed = jaxcross.paper_params(reward="fixed")
    _, _, reward, *_ = step_from(before, action, fixed, direction=direction,
                                 last_move=(3 * sign, 0))
    assert float(reward) == pytest.approx(-3.0 + 3.0 * n, abs=1e-4)


# ----------------------------------------------------------------------------- mask and goal

DX_NEG = {1, 2, 3, 9, 10, 11, 17, 18, 19}  # directions 1, 2, 3 at speeds 1, 2, 3
DX_POS = {5, 6, 7, 13, 14, 15, 21, 22, 23}
DY_NEG = {3, 4, 5, 11, 12, 13, 19, 20, 21}
DY_POS = {0, 1, 7, 8, 9, 15, 16, 17, 23}
MASK_CASES = [  # (car top-left, invalid action ids); the centre is the car + (30, 15)
    ((300, 225), set()),  # centre (330, 240)
    ((-30, 225), DX_NEG),  # centre x = 0: any step left leaves the screen
    ((-29, 225), {9, 10, 11, 17, 18, 19}),  # centre x = 1: only 1 px left is allowed
    ((-28, 225), {17, 18, 19}),  # centre x = 2
    ((-27, 225), set()),  # centre x = 3
    ((609, 225), DX_POS),  # centre x = 639
    ((607, 225), {21, 22, 23}),  # centre x = 637
    ((300, -15), DY_NEG),  # centre y = 0
    ((300, 464), DY_POS),  # centre y = 479
    ((300, 462), {16, 17, 23}),  # centre y = 477
    ((-30, -15), DX_NEG | DY_NEG),  # top-left corner
    ((609, -15), DX_POS | DY_NEG),  # top-right corner
    ((-30, 464), DX_NEG | DY_POS),  # bottom-left corner
    ((609, 464), DX_POS | DY_POS),  # bottom-right corner
]


@pytest.mark.parametrize(("car", "invalid"), MASK_CASES)
def test_mask_at_edges_and_corners(car, invalid):
    params = jaxcross.paper_params()
    mask = np.asarray(OBSERVE(state_at(car, params=params)).action_mask)
    assert mask.dtype == bool and mask.shape == (25,)
    assert set(np.flatnonzero(~mask).tolist()) == invalid
    assert mask[NOOP]
    for action in sorted(invalid)[:3]:  # a masked-out action is a no-op
        _, state, *_, info = step_from(car, action, params)
        assert not bool(info["valid_action"]) and int(info["action"]) == NOOP
        assert tuple(np.asarray(state.car)) == car


@pytest.mark.parametrize("action", [-1, 25, 1000])
def test_out_of_range_action_is_a_noop_in_the_core(action):
    _, state, *_, info = step_from((300, 225), action, jaxcross.paper_params())
    assert not bool(info["valid_action"])
    assert tuple(np.asarray(state.car)) == (300, 225)


GOAL_CASES = [  # (direction, car top-left, goal reached?); goal point inside the rect
    (0, (580, 265), False),  # left = gx − 60: gx = left + 60 is outside
    (0, (581, 265), True),  # left = gx − 59
    (0, (609, 265), True),
    (0, (600, 250), False),  # top = gy − 30
    (0, (600, 251), True),  # top = gy − 29
    (0, (600, 280), True),  # top = gy
    (0, (600, 281), False),  # top = gy + 1
    (1, (-60, 185), False),
    (1, (-59, 185), True),
    (1, (0, 185), True),  # left = gx
    (1, (1, 185), False),  # left = gx + 1
    (1, (-30, 170), False),
    (1, (-30, 171), True),
    (1, (-30, 200), True),
    (1, (-30, 201), False),
]


@pytest.mark.parametrize(("direction", "car", "reached"), GOAL_CASES)
def test_goal_boundaries(direction, car, reached):
    for params in (jaxcross.paper_params(), jaxcross.reference_params()):
        _, _, _, terminated, truncated, info = step_from(car, NOOP, params, direction=direction)
        assert bool(info["goal"]) == reached
        assert bool(terminated) == reached and not bool(truncated)


# ----------------------------------------------------------------------------- paper properties


def _straight(params, direction, ped, ped_present):
    """Drive straight at full speed, the pedestrian standing still (or absent): the return,
    the steps taken, and whether the episode ended on the goal / on a collision."""
    state = jaxcross.initial_state(direction, ped, params).replace(ped_present=ped_present)
    action = jnp.where(direction == 0, RIGHT3, LEFT3)

    def body(carry, _):
        state, ret, done, steps, goal, hit = carry
        _, state, reward, terminated, truncated, info = jaxcross.step_with_pedestrian(
            state, action, jnp.zeros(2), params)
        ret = ret + jnp.where(done, 0.0, reward)
        goal = goal | (~done & info["goal"] & terminated)
        hit = hit | (~done & info["collision"] & terminated)
        steps = steps + (~done).astype(jnp.int32)
        return (state, ret, done | terminated | truncated, steps, goal, hit), None

    false = jnp.array(False)
    init = (state, jnp.zeros(()), false, jnp.zeros((), jnp.int32), false, false)
    (_, ret, _, steps, goal, hit), _ = jax.lax.scan(body, init, None, length=200)
    return ret, steps, goal, hit


# vmapped over params (126) and scenarios (direction, pedestrian, present)
STRAIGHT = jax.jit(jax.vmap(jax.vmap(_straight, (None, 0, 0, 0)), (0, None, None, None)))
# Both directions without a pedestrian, then both into a pedestrian standing on the road ahead.
SCENARIOS = (jnp.array([0, 1, 0, 1]),
             jnp.array([[0.0, 0.0], [0.0, 0.0], [300.0, 270.0], [300.0, 190.0]]),
             jnp.array([False, False, True, True]))


@pytest.fixture(scope="module")
def straight_drives():
    return tuple(np.asarray(x) for x in STRAIGHT(STACKED_PAPER, *SCENARIOS))


def test_paper_straight_full_speed_returns_zero_for_all_variants(straight_drives):
    ret, steps, goal, hit = (x[:, :2] for x in straight_drives)
    assert ret.shape == (126, 2)
    assert goal.all() and not hit.any()
    np.testing.assert_array_equal(steps, np.tile([174, 194], (126, 1)))
    np.testing.assert_allclose(ret, 0.0, atol=1e-3)


def test_paper_collision_return_below_any_collision_free_return(straight_drives):
    # Without a collision every step costs at least −4 (shaped) / −5 (fixed), the goal bonus is
    # ≥ 0, and an episode lasts at most 581 steps: no collision-free return is below −4·581 /
    # −5·581.
    ret, _, goal, hit = (x[:, 2:] for x in straight_drives)
    assert hit.all() and not goal.any()
    assert np.isfinite(ret).all()
    assert (ret[:125] < MIN_STEP_SHAPED * MAX_STEPS).all()
    assert (ret[125] < MIN_STEP_FIXED * MAX_STEPS).all()


def _noop_run(key, params, direction):
    """Reset (direction < 0: drawn) and no-op for 700 steps with the random pedestrian."""
    k_reset, k_direction, k_run = jax.random.split(key, 3)
    drawn = jax.random.randint(k_direction, (), 0, 2)
    _, state = jaxcross.reset_to(k_reset, params, jnp.where(direction < 0, drawn, direction))

    def body(state, k):
        obs, state, reward, terminated, truncated, info = jaxcross.step(k, state, NOOP, params)
        return state, (terminated, truncated, info["collision"], reward, obs.features[8:10])

    _, out = jax.lax.scan(body, state, jax.random.split(k_run, 700))
    return state.direction, out


NOOP_RUN = jax.jit(jax.vmap(_noop_run, (0, None, None)))


@pytest.mark.parametrize("direction", [0, 1])
def test_paper_timeouts_are_truncations_at_the_limit(direction):
    # The stationary car is out of the pedestrian's reach (it walks 2 px/step within ±30° of up).
    _, (terminated, truncated, collision, reward, _) = NOOP_RUN(  # 16 keys: compiled once
        jax.random.split(jax.random.key(direction), 16), jaxcross.paper_params(), direction)
    terminated, truncated = np.asarray(terminated), np.asarray(truncated)
    limit = LIMIT[direction]
    assert not terminated[:, :limit].any() and not np.asarray(collision)[:, :limit].any()
    assert not truncated[:, : limit - 1].any() and truncated[:, limit - 1].all()
    assert np.isfinite(np.asarray(reward)).all()


def test_reference_timeout_is_terminal_after_641_steps():
    params = jaxcross.reference_params()
    state = state_at((300, 225), params=params)
    for t in range(641):
        _, state, _, terminated, truncated, _ = STEP_PED(state, np.int32(NOOP), ZERO_MOVE, params)
        assert bool(terminated) == (t == 640) and not bool(truncated)


# ----------------------------------------------------------------------------- property tests

CARS = st.tuples(st.integers(-30, 609), st.integers(-15, 464))  # centre anywhere on screen
PEDS = st.tuples(st.floats(-40, 660, width=32), st.floats(-40, 520, width=32))


@settings(max_examples=120, deadline=None)
@given(car=CARS, last=st.integers(0, 24), action=st.integers(0, 24), direction=st.integers(0, 1))
def test_property_mask_semantics(car, last, action, direction):
    params = PAPER_VARIANTS[0]
    state = state_at(car, last_move=MOVES[last], direction=direction, params=params)
    mask = np.asarray(OBSERVE(state).action_mask)
    for a, (dx, dy) in enumerate(MOVES):
        cx, cy = car[0] + 30 + dx, car[1] + 15 + dy
        assert mask[a] == (a == NOOP or (0 <= cx < 640 and 0 <= cy < 480)), a
    _, nxt, *_, info = STEP_PED(state, np.int32(action), ZERO_MOVE, params)
    assert bool(info["valid_action"]) == mask[action]
    moved = MOVES[action] if mask[action] else (0, 0)
    assert tuple(np.asarray(nxt.car)) == (car[0] + moved[0], car[1] + moved[1])
    assert tuple(np.asarray(nxt.last_move)) == moved


@settings(max_examples=150, deadline=None)
@given(car=CARS, ped=PEDS, present=st.booleans(), last=st.integers(0, 24),
       action=st.integers(0, 24), direction=st.integers(0, 1), variant=st.integers(0, 125),
       draw=st.floats(0, 1, exclude_max=True, width=32),
       heading=st.floats(-0.5, 0.5, width=32), time=st.integers(0, 580))
def test_property_paper_reward_bounds_and_finite(car, ped, present, last, action, direction,
                                                 variant, draw, heading, time):
    params = ALL_PAPER[variant]
    state = state_at(car, last_move=MOVES[last], ped=ped, ped_present=present,
                     direction=direction, params=params, time=time, heading=heading)
    obs, nxt, reward, terminated, truncated, info = STEP_DRAW(
        state, np.int32(action), np.float32(draw), params)
    reward = float(reward)
    assert np.isfinite(reward)
    assert np.isfinite(np.asarray(obs.features)).all()
    for term in ("speed_term", "position_term", "steering_term"):
        assert 0.0 <= float(info[term]) <= 1.0
    # The paper pedestrian moves exactly 2 px per step.
    step = np.asarray(nxt.ped) - np.asarray(ped, np.float32)
    assert np.hypot(*step) == pytest.approx(2.0, abs=1e-3)
    if bool(info["collision"]):
        assert bool(terminated) and reward == float(params.collision_reward)
        assert reward < MIN_STEP_SHAPED * MAX_STEPS
        return
    base = reward - (float(params.goal_bonus[direction]) if bool(info["goal"]) else 0.0)
    if variant < 125:
        assert MIN_STEP_SHAPED - 1e-5 <= base <= 1e-6
    else:
        assert base in (-3.0, -5.0)
    assert bool(terminated) == bool(info["goal"])
    assert bool(truncated) == (not bool(info["goal"]) and time + 1 >= LIMIT[direction])


# ----------------------------------------------------------------------------- rollouts

ROLLOUT_STEPS = 600  # longer than the paper's time limits: every env auto-resets at least once


def _rollout(key, params):
    """Random valid actions with auto-reset from a fresh reset, ``ROLLOUT_STEPS`` steps."""
    k_reset, k_run = jax.random.split(key)
    obs, state = jaxcross.reset(k_reset, params)

    def body(carry, k):
        obs, state = carry
        k_action, k_step = jax.random.split(k)
        action = jax.random.categorical(k_action, jnp.where(obs.action_mask, 0.0, -jnp.inf))
        bonus = params.goal_bonus[state.direction]
        obs, state, reward, terminated, truncated, info = jaxcross.step_auto(
            k_step, state, action, params)
        out = dict(features=obs.features, final=info["final_obs"].features, reward=reward,
                   done=terminated | truncated, collision=info["collision"], goal=info["goal"],
                   bonus=bonus, action=action)
        return (obs, state), out

    _, out = jax.lax.scan(body, (obs, state), jax.random.split(k_run, ROLLOUT_STEPS))
    return out


@chex.assert_max_traces(n=1)
def _all_variants(keys, params):
    """keys (V, E), params stacked (V,): V variants × E envs in one program."""
    return jax.vmap(jax.vmap(_rollout, (0, None)), (0, 0))(keys, params)


ALL_VARIANTS = jax.jit(_all_variants)
ONE_ROLLOUT = jax.jit(_rollout)
ENVS = 8


@pytest.fixture(scope="module")
def variant_rollouts():
    keys = [jax.random.split(jax.random.key(s), (125, ENVS)) for s in (1, 2)]
    return keys, [jax.tree.map(np.asarray, ALL_VARIANTS(k, STACKED_VARIANTS)) for k in keys]


def test_one_compile_for_125_variants_and_vmap_equals_loop(variant_rollouts):
    (keys, _), (out_a, out_b) = variant_rollouts  # two calls, one trace (chex would raise)
    assert out_a["features"].shape == (125, ENVS, ROLLOUT_STEPS, 14)
    assert not np.array_equal(out_a["features"], out_b["features"])
    for v in (0, 62, 124):
        for e in (0, ENVS - 1):
            single = jax.tree.map(np.asarray, ONE_ROLLOUT(keys[v, e], PAPER_VARIANTS[v]))
            for name in ("action", "done", "collision", "goal"):
                np.testing.assert_array_equal(single[name], out_a[name][v, e], name)
            np.testing.assert_allclose(single["features"], out_a["features"][v, e], atol=1e-3)
            np.testing.assert_allclose(single["reward"], out_a["reward"][v, e], rtol=1e-5,
                                       atol=1e-5)


def test_paper_no_reward_is_nan_or_inf_over_long_random_rollouts(variant_rollouts):
    for out in variant_rollouts[1]:
        assert np.isfinite(out["reward"]).all()
        assert np.isfinite(out["features"]).all() and np.isfinite(out["final"]).all()
        assert (out["done"].sum(axis=-1) >= 1).all()  # every env finished an episode
        free = ~out["collision"]
        base = out["reward"] - np.where(out["goal"], out["bonus"], 0.0)
        assert (base[free] >= MIN_STEP_SHAPED - 1e-5).all() and (base[free] <= 1e-6).all()
        assert (out["reward"][~free] < MIN_STEP_SHAPED * MAX_STEPS).all()


def test_different_envs_and_variants_see_different_pedestrians(variant_rollouts):
    ped = variant_rollouts[1][0]["features"][:, :, 20, 8:10].reshape(125 * ENVS, 2)
    assert len({tuple(p) for p in ped}) > 0.9 * len(ped)


# ----------------------------------------------------------------------------- keys


@pytest.mark.parametrize("preset", ["paper", "reference"])
def test_different_keys_different_pedestrians_same_key_same_episode(preset):
    params = jaxcross.make_params(preset)
    keys = jax.random.split(jax.random.key(3), 16)
    directions, out = NOOP_RUN(keys, params, -1)
    assert set(np.asarray(directions).tolist()) == {0, 1}  # the scenario is drawn too
    paths = np.asarray(out[-1][:, :30]).reshape(16, -1)
    assert len({p.tobytes() for p in paths}) == 16
    _, again = NOOP_RUN(keys, params, -1)
    chex.assert_trees_all_equal(out, again)
    obs_a, state_a = RESET(keys[0], params)
    obs_b, state_b = RESET(keys[0], params)
    chex.assert_trees_all_equal((obs_a, state_a), (obs_b, state_b))


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("theta", [(3, 0, 0), (0, 0, -3), (0.5, 0, 0), (0, 0), (0, 0, 0, 0)])
def test_bad_theta(theta):
    with pytest.raises(ValueError, match="theta"):
        jaxcross.paper_params(theta)
    with pytest.raises(ValueError, match="theta"):
        jaxcross.make_params("reference", theta)


@pytest.mark.parametrize("exponents", [(0.0, 1, 1), (1, -1, 1), (1, np.nan, 1), (1, 1)])
def test_bad_exponents(exponents):
    with pytest.raises(ValueError, match="exponents"):
        jaxcross.reference_params(exponents)
    with pytest.raises(ValueError, match="exponents"):
        jaxcross.paper_exponent_params(exponents)


def test_unknown_preset_and_reward():
    with pytest.raises(ValueError, match="unknown preset 'papr'"):
        jaxcross.make_params("papr")
    with pytest.raises(ValueError, match="unknown reward 'sparse'"):
        jaxcross.paper_params(reward="sparse")
    with pytest.raises(ValueError, match="unknown reward 'sparse'"):
        jaxcross.reference_params(reward="sparse")


def test_check_params_and_stack_params_name_the_bad_leaf():
    stacked = jaxcross.stack_params(PAPER_VARIANTS[:5])
    assert jaxcross.check_params(stacked, batch_ndim=1) == (5,)
    with pytest.raises(ValueError, match="exponents"):
        jaxcross.check_params(stacked.replace(exponents=stacked.exponents[:, :2]), batch_ndim=1)
    with pytest.raises(ValueError, match="goal_bonus"):
        jaxcross.check_params(stacked.replace(goal_bonus=jnp.zeros((4, 2))), batch_ndim=1)
    with pytest.raises(ValueError, match="time_limit"):
        bad = PAPER_VARIANTS[0].replace(time_limit=jnp.zeros(3, jnp.int32))
        jaxcross.stack_params([PAPER_VARIANTS[1], bad])
    with pytest.raises(ValueError, match="at least one"):
        jaxcross.stack_params([])
    with pytest.raises(ValueError, match="exponents"):  # stacked params into an unbatched step
        RESET(jax.random.key(0), stacked)
    with pytest.raises(TypeError, match="EnvParams"):
        jaxcross.check_params({"exponents": 1})


# ----------------------------------------------------------------------------- external control


@pytest.mark.parametrize("move", [(2, 0), (0, -2), (-2, 2), (4, -2), (0, 0)])
def test_keyboard_pedestrian_moves_exactly(move):
    params = jaxcross.paper_params()
    state = state_at((60, 265), ped=(300.0, 400.0), ped_present=True, params=params)
    obs, nxt, *_ = STEP_PED(state, np.int32(NOOP), np.asarray(move, np.float32), params)
    np.testing.assert_array_equal(np.asarray(obs.features[8:12]),
                                  [300 + move[0], 400 + move[1], 16, 25])
    np.testing.assert_array_equal(np.asarray(nxt.ped), [300 + move[0], 400 + move[1]])
    assert float(nxt.ped_heading) == 0.0  # the random walk's heading is not touched


def drive(moves, direction, params):
    """Drive a recorded list of unit key vectors, checking every step against the spec by hand.
    Returns the final car top-left, whether the goal was reached, and the steps taken."""
    actions = jaxcross.moves_to_actions(moves)
    state = state_at(START[direction], params=params, direction=direction)
    car = list(START[direction])
    for t, ((dx, dy), action) in enumerate(zip(moves, actions, strict=True), 1):
        _, state, _, terminated, truncated, info = STEP_PED(state, action, ZERO_MOVE, params)
        cx, cy = car[0] + 30 + 3 * dx, car[1] + 15 + 3 * dy
        if 0 <= cx < 640 and 0 <= cy < 480:  # the mask: centre stays on screen
            car = [car[0] + 3 * dx, car[1] + 3 * dy]
        assert list(np.asarray(state.car)) == car
        if bool(terminated) or bool(truncated):
            return car, bool(info["goal"]), t
    return car, False, len(moves)


def test_recorded_moves_drive_the_car_3px_per_key_vector():
    moves = [(1, 0)] * 5 + [(1, -1)] * 3 + [(0, 0)] * 2 + [(-1, 1)] * 4 + [(0, 1)] * 2
    car, _, _ = drive(moves, 0, jaxcross.paper_params())
    assert car == [60 + 3 * (5 + 3 - 4), 265 + 3 * (-3 + 4 + 2)]
    car, _, _ = drive([(-1, 0)] * 40 + [(0, -1)] * 200, 1, jaxcross.reference_params())
    assert car == [580 - 120, 185 - 3 * 66]  # centre y 2: a further 3 px up would leave


def test_recorded_human_drives(shared_data):
    trajectories = json.loads((shared_data / "human_trajectories.json").read_text())
    params = jaxcross.reference_params()  # 641 steps: every recording fits
    goals = 0
    for name, rec in trajectories.items():
        direction = 1 if rec["direction"] == "left" else 0
        _, goal, steps = drive([tuple(m) for m in rec["moved"]], direction, params)
        assert steps <= len(rec["moved"]), name
        goals += goal
    assert goals == 8  # two recordings end short of the goal (H_r/traj_1 and traj_4)


@pytest.mark.parametrize("shape,dtype", [((7,), jnp.float32), ((3, 5), jnp.float32),
                                         ((2, 4, 6, 5), jnp.float32), ((4, 3), jnp.float16)])
def test_flat_uniform_draws_equal_jax_uniform(shape, dtype):
    """``draws.uniform`` only compiles faster: the same numbers as ``jax.random.uniform``."""
    key = jax.random.key(11)
    np.testing.assert_array_equal(np.asarray(uniform(key, shape, dtype)),
                                  np.asarray(jax.random.uniform(key, shape, dtype)))
    assert uniform(key, shape, dtype).shape == shape


def test_car_motion_observation_shows_the_cars_last_move_only_when_asked():
    actions = [22, 13, 24, 5, 5, 17]  # right at 3 px, a diagonal at 2, the no-op, 1 px moves
    for flag in (False, True):
        params = jaxcross.make_params("paper", observe_car_motion=flag)
        obs, state = jaxcross.reset_to(jax.random.key(0), params, 0)
        assert np.asarray(obs.features[6:8]).tolist() == [0.0, 0.0]
        for k, action in enumerate(actions):
            obs, state, *_ = jaxcross.step(jax.random.key(k), state, action, params)
            move = jaxcross.ACTION_MOVES[action].tolist() if flag else [0, 0]
            assert np.asarray(obs.features[6:8]).tolist() == move, (flag, action)
    assert not bool(jaxcross.paper_params().observe_car_motion)  # the published models' layout
    assert not bool(jaxcross.reference_params().observe_car_motion)


def test_with_car_motion_observed_the_heading_term_is_a_function_of_observation_and_action():
    """The reason for the flag: the heading term rewards a move by its angle to the last one,
    which the observation shows only with ``observe_car_motion``."""
    from jaxcross.core.reward import heading_term

    params = jaxcross.make_params("paper", pedestrian="mixture", observe_car_motion=True)
    rng = np.random.default_rng(3)
    obs, state = jaxcross.reset_to(jax.random.key(1), params, 1)
    for k in range(120):
        valid = np.flatnonzero(np.asarray(obs.action_mask))
        action = int(rng.choice(valid))
        seen = jnp.asarray(obs.features[6:8], jnp.int32)
        obs2, state, _, term, trunc, info = jaxcross.step(jax.random.key(k), state, action, params)
        move = jnp.asarray(jaxcross.ACTION_MOVES[action])
        assert float(info["steering_term"]) == float(heading_term(move, seen)), k
        if bool(term | trunc):
            obs, state = jaxcross.reset_to(jax.random.key(100 + k), params, k % 2)
        else:
            obs = obs2
