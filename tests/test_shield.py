"""The safety shield (``jaxcross.core.shield``): hand-checked moves, soundness against every
pedestrian step of at most 2 px per axis, the escapes against a step-by-step drive of every
straight escape, the top-edge corner the escapes keep a car out of, the fallbacks where the car
is cornered or hemmed in, the greedy choice through it, and the evaluation and its command line
with it."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np

from jaxcross.core import dynamics
from jaxcross.core.presets import make_params
from jaxcross.core.shield import ESCAPE_SPEED, PED_REACH, escapes, reachable, shield_mask
from jaxcross.core.types import (
    ACTION_MOVES,
    CAR_H,
    CAR_W,
    DIRECTIONS,
    NOOP,
    NUM_ACTIONS,
    PED_H,
    PED_W,
    SCREEN_H,
    SCREEN_W,
    stack_params,
)
from jaxcross.learn import evaluate as ev
from jaxcross.learn import rollout
from tests.test_evaluate import _run, constant_policy, stack, straight_policy, tiny_zoo

RIGHT = {1: 6, 2: 14, 3: 22}  # action ids of moving right at 1, 2 and 3 px
LEFT3, UP3, DOWN3 = 18, 20, 16


def features(car, ped=None):
    """An observation's 14 numbers: the car's top-left, the pedestrian's (absent: zeros)."""
    f = np.zeros(14, np.float32)
    f[0:4] = (*car, 60, 30)
    if ped is not None:
        f[8:12] = (*ped, PED_W, PED_H)
    return jnp.asarray(f)


def test_a_move_ending_within_the_pedestrians_reach_is_blocked_and_one_just_clear_is_not():
    # The car's right edge at 160, the pedestrian's left at 164: a 4 px gap, level with it.
    f = features((100, 200), (164, 205))
    hit = np.asarray(reachable(f))
    assert hit[RIGHT[3]]  # 1 px left: a 2 px step overlaps
    assert not hit[RIGHT[2]] and not hit[RIGHT[1]]  # 2 px left: a 2 px step only touches
    assert not hit[NOOP] and not hit[LEFT3]
    assert PED_REACH == 2.0


def test_an_absent_pedestrian_blocks_nothing():
    f = features((100, 200))
    mask = dynamics.action_mask(jnp.array([100, 200]))
    assert not np.asarray(reachable(f)).any()
    np.testing.assert_array_equal(shield_mask(f, mask), mask)


def test_reachable_is_exactly_the_moves_some_pedestrian_step_collides_with():
    """Soundness and tightness: on random integer states, a move is reachable iff some
    pedestrian displacement of at most 2 px per axis (a 0.5 px grid, which holds every
    boundary of integer positions) overlaps the car after its move."""
    rng = np.random.default_rng(0)
    grid = np.arange(-2.0, 2.01, 0.5)
    moves = jnp.asarray(ACTION_MOVES)
    for _ in range(200):
        car = rng.integers([0, 150], [560, 300])
        ped = car + rng.integers([-25, -35], [70, 40])
        hit = np.asarray(reachable(features(car, ped)))
        shifts = jnp.asarray(np.stack(np.meshgrid(grid, grid), -1).reshape(-1, 2))
        ped_after = jnp.asarray(ped, jnp.float32) + shifts
        after = jnp.asarray(car) + moves
        collides = jax.vmap(lambda c, peds=ped_after: jax.vmap(
            lambda p: dynamics.collides(c, p, jnp.array(True)))(peds).any())(after)
        np.testing.assert_array_equal(hit, np.asarray(collides), err_msg=f"{car} {ped}")


def test_where_every_move_is_within_reach_the_mask_is_left_as_it_was():
    # The car at the screen's top edge (its centre at y = 0: no move up is valid), the
    # pedestrian touching it from below: sideways and staying put are all within reach.
    car = jnp.array([200, -15])
    f = features((200, -15), (220, 15))
    mask = dynamics.action_mask(car)
    assert not np.asarray(mask)[UP3]
    assert np.asarray(reachable(f) | ~mask).all()
    np.testing.assert_array_equal(shield_mask(f, mask), mask)


def _centre_on_screen(pos):
    """Per axis: does a car with top-left ``pos`` [..., 2] have its centre on screen?"""
    centre = pos + [CAR_W // 2, CAR_H // 2]
    return (centre >= 0) & (centre < [SCREEN_W, SCREEN_H])


def _escapes_by_driving(car, ped, horizon):
    """bool[25], step by step: after each move, does one of the 8 straight escapes — every step
    3 px along its heading on the axes whose next step keeps the car's centre on screen — stay
    clear of the pedestrian's rect grown by 2 px a step? Also every (position, escape step) it
    drove, to check against the env's own action masks."""
    pos = np.asarray(car, float) + ACTION_MOVES[:, None, :] + np.zeros((1, 8, 2))  # [25, 8, 2]
    ok, driven = np.ones((NUM_ACTIONS, 8), bool), []
    for k in range(1, horizon + 1):
        grow = PED_REACH * k
        hit = ((pos[..., 0] < ped[0] + PED_W + grow) & (ped[0] - grow < pos[..., 0] + CAR_W)
               & (pos[..., 1] < ped[1] + PED_H + grow) & (ped[1] - grow < pos[..., 1] + CAR_H))
        ok &= ~hit
        step = np.broadcast_to(DIRECTIONS * ESCAPE_SPEED, pos.shape)
        step = np.where(_centre_on_screen(pos + step), step, 0)  # that axis stops
        driven.append((pos.reshape(-1, 2).copy(), step.reshape(-1, 2).copy()))
        pos = pos + step
    return ok.any(1), driven


def test_escapes_are_the_moves_a_step_by_step_straight_escape_keeps_clear_after():
    """``escapes`` against an independent drive of every escape, on random states near the
    pedestrian and near the screen's edges; every step of the drives is a valid action by the
    env's own action mask (or standing still, where both axes have stopped)."""
    rng = np.random.default_rng(1)
    move_of = {tuple(m): a for a, m in enumerate(ACTION_MOVES)}
    positions, actions, blocked = [], [], 0
    anywhere = [(rng.integers([-30, -15], [610, 465]), (-90, -90), (90, 90)) for _ in range(40)]
    top_edge = [(rng.integers([-30, -15], [610, -5]), (-40, 20), (70, 100)) for _ in range(40)]
    for car, low, high in anywhere + top_edge:  # on the top edge, with the walker beneath
        ped = car + rng.integers(low, high)
        want, driven = _escapes_by_driving(car, ped, horizon=48)
        got = np.asarray(escapes(features(car, ped), horizon=48))
        np.testing.assert_array_equal(got, want, err_msg=f"{car} {ped}")
        blocked += int((~want).sum())
        for pos, step in driven:
            inside = _centre_on_screen(pos).all(1)
            positions.append(pos[inside].astype(np.int32))  # the valid first moves' drives
            actions.append([move_of[tuple(m)] for m in step[inside].astype(int)])
    positions, actions = np.concatenate(positions), np.concatenate(actions)
    valid = np.asarray(jax.jit(jax.vmap(dynamics.action_mask))(jnp.asarray(positions)))
    assert valid[np.arange(len(actions)), actions].all()
    assert blocked > 100  # the states hold moves without an escape, not only free ones
    assert np.asarray(escapes(features((100, 200)))).all()  # no pedestrian: all escape


def test_horizon_one_is_the_one_step_shield():
    rng = np.random.default_rng(2)
    for _ in range(50):
        car = rng.integers([0, 0], [560, 440])
        f = features(car, car + rng.integers([-70, -40], [70, 40]))
        np.testing.assert_array_equal(np.asarray(escapes(f, 1)), ~np.asarray(reachable(f)))


def _drive_left_along_the_top(horizon, car=(300, -15), walker=(200, 100)):
    """A driver that wants left (fastest first), else to stay, else right, at the screen's top
    edge, through the shield; the walker walks straight up at 2 px a step beneath it. The step
    of the first collision, or None."""
    preference = (18, 10, 2, NOOP, 22, 14, 6)  # left 3, 2, 1 px; stay; right 3, 2, 1 px
    car, ped = np.asarray(car), np.asarray(walker, np.float32)
    for t in range(120):
        mask = np.asarray(shield_mask(features(car, ped), dynamics.action_mask(jnp.asarray(car)),
                                      horizon))
        action = next(a for a in preference if mask[a])
        car, ped = car + ACTION_MOVES[action], ped + (0.0, -2.0)
        if bool(dynamics.collides(jnp.asarray(car), jnp.asarray(ped), jnp.array(True))):
            return t
    return None


def test_the_escapes_keep_a_car_on_the_top_edge_from_being_cornered_by_a_walker_below():
    """The one case the one-step shield let through on stop 32's zoo: the car's centre on the
    top edge (no move up), a walker coming up beneath it. Step by step every move left is clear,
    until the walker is within a step of the car's whole underside and no move is."""
    assert _drive_left_along_the_top(horizon=1) == 42
    assert _drive_left_along_the_top(horizon=64) is None


def test_a_cornered_car_keeps_the_moves_clear_this_step():
    """No move has an escape (the walker 45 px below, overlapping the car's middle: sideways
    the car gains 1 px a step on a 40 px overlap while the gap closes by 2), so the shield keeps
    the moves clear this step, not the whole mask."""
    car = jnp.array([200, -15])
    f = features((200, -15), (220, 60))
    mask = dynamics.action_mask(car)
    assert not np.asarray(escapes(f)).any()
    clear = np.asarray(mask & ~reachable(f))
    assert clear.any() and not clear.all()
    np.testing.assert_array_equal(shield_mask(f, mask), clear)


def test_the_shielded_choice_is_the_networks_where_clear_and_its_best_clear_one_where_not():
    from jaxcross.core.types import Observation

    # Q: right at 3 px best, then right at 2 px, everything else lower.
    bias = np.full(NUM_ACTIONS, -1.0, np.float32)
    bias[RIGHT[3]], bias[RIGHT[2]] = 2.0, 1.0
    layers = [(jnp.zeros((1, 14)), jnp.zeros(1)), (jnp.zeros((NUM_ACTIONS, 1)), jnp.asarray(bias))]
    shift, scale = jnp.zeros(14), jnp.ones(14)
    mask = dynamics.action_mask(jnp.array([100, 200]))
    near = Observation(features((100, 200), (164, 205)), mask)
    far = Observation(features((100, 200), (300, 205)), mask)
    own, changed = rollout.greedy_choice(layers, shift, scale, near)
    assert int(own) == RIGHT[3] and not bool(changed)
    action, changed = rollout.greedy_choice(layers, shift, scale, near, shield=True)
    assert int(action) == RIGHT[2] and bool(changed)
    action, changed = rollout.greedy_choice(layers, shift, scale, far, shield=True)
    assert int(action) == RIGHT[3] and not bool(changed)


def _evaluate(policy, shield, episodes=60):
    params = stack_params([make_params("paper", (0, 0, 0))])
    return ev.evaluate_layers(stack(policy), jnp.zeros(14), jnp.ones(14), params,
                              episodes=episodes, seed=3, shield=shield)[0]


def test_the_shield_takes_a_straight_driver_past_the_walkers_it_hits_unshielded():
    raw, shielded = _evaluate(straight_policy(), False), _evaluate(straight_policy(), True)
    assert raw["collision_rate"] > 0.05
    assert raw["shielded_episode_rate"] == 0 and raw["shielded_step_share"] == 0
    assert shielded["collision_rate"] < raw["collision_rate"] / 4
    assert shielded["shielded_episode_rate"] >= raw["collision_rate"]
    assert 0 < shielded["shielded_step_share"] < shielded["shielded_episode_rate"]


def test_a_driver_the_shield_never_overrides_drives_exactly_as_unshielded():
    """Standing still at the start, far from the spawn: no pedestrian comes within reach, so
    the shielded evaluation is the unshielded one, metric for metric."""
    raw, shielded = _evaluate(constant_policy(NOOP), False), _evaluate(constant_policy(NOOP),
                                                                       True)
    assert shielded["shielded_episode_rate"] == 0
    assert json.dumps(raw, sort_keys=True) == json.dumps(shielded, sort_keys=True)


def test_cli_shield_flag_reaches_the_json(tmp_path, shared_data):
    run = tiny_zoo(shared_data, tmp_path / "zoo", ["fixed", "1.0_1.0_1.0"])
    out = tmp_path / "shielded.json"
    r = _run("-m", "jaxcross.evaluate", str(run), "--pedestrians", "paper", "--episodes", "3",
             "--shield", "--json", str(out))
    assert r.returncode == 0, r.stderr
    assert "shielded" in r.stdout.splitlines()[0]
    data = json.loads(out.read_text())
    assert data["shield"] is True
    assert "shielded_episode_rate" in data["pedestrians"]["paper"]["fixed"]
