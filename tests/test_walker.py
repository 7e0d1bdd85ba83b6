"""The env's participant-like walker (``jaxcross.core.dynamics.walker_step``), checked by hand on a
few steps with explicit draws: duty cycle, start delay, caution, kerb wait, the screen clamp,
sidesteps (and pauses stopping them) and darting. The draws of one step are
[side sign, event, event length, duty coin]."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcross
from jaxcross.core import env
from jaxcross.core.presets import walker_params
from jaxcross.core.types import KERB_BAND, KERB_Y, KEY_STEP, NOOP, WALKER_FIELDS, WALKER_PED

STEP = jax.jit(env.step_with_draws)
SPAWN_X, SPAWN_Y = env.KEYBOARD_SPAWN
PED_CX = SPAWN_X + 8  # the pedestrian's centre x (16 px wide)


def walker(style: dict, *, clamp: bool = True, ped=env.KEYBOARD_SPAWN, car=None):
    """(params, state) of a walker of ``style`` at ``ped``, the car (left→right) at ``car``."""
    params = walker_params(jaxcross.paper_params(), style, clamp)
    vector = [float(style.get(f, 0.0)) for f in WALKER_FIELDS]
    state = env.initial_state(0, ped, params, kind=WALKER_PED, walker=vector)
    if car is not None:
        state = state.replace(car=jnp.asarray(car, jnp.int32))
    return params, state


def draw(sign=0.5, event=0.999, length=0.5, duty=0.0):
    return np.array([sign, event, length, duty], np.float32)


def run(params, state, draws, action=NOOP):
    """Step through ``draws``; (pedestrian top-lefts after each step, observations, state)."""
    path, feats = [], []
    for d in draws:
        obs, state, *_ = STEP(state, np.int32(action), d, params)
        path.append(tuple(float(v) for v in np.asarray(state.ped)))
        feats.append(np.asarray(obs.features))
    return path, feats, state


def ys(path):
    return [p[1] for p in path]


def test_style_vector_order_is_walker_fields():
    params = walker_params(jaxcross.paper_params(), {"dart": 5.0, "delay": 3.0})
    assert np.asarray(params.walker_low)[0].tolist() == [3.0, 0, 0, 0, 0, 0, 0, 5.0, 0]
    with pytest.raises(ValueError, match="unknown walker fields"):
        walker_params(jaxcross.paper_params(), {"speed": 1.0})


def test_duty_cycle_moves_2px_on_steps_whose_duty_draw_is_below_duty():
    params, state = walker({"duty": 0.6})
    coins = [0.1, 0.59, 0.6, 0.61, 0.95, 0.0, 0.3, 0.7]
    path, _, _ = run(params, state, [draw(duty=u) for u in coins])
    steps = -np.diff([SPAWN_Y, *ys(path)])
    assert steps.tolist() == [2.0 if u < 0.6 else 0.0 for u in coins]
    assert all(p[0] == SPAWN_X for p in path)


@pytest.mark.parametrize("duty", [0.3, 0.75])
def test_duty_cycle_mean_speed_is_2_duty(duty):
    params, state = walker({"duty": duty}, clamp=False)
    n = 2000
    draws = jax.random.uniform(jax.random.key(7), (n, 4))

    def body(s, d):
        _, s, *_ = env.step_with_draws(s, NOOP, d, params)
        return s, s.ped

    _, path = jax.lax.scan(body, state, draws)
    speed = -np.diff(np.concatenate([[SPAWN_Y], np.asarray(path[:, 1])]))
    assert set(speed.tolist()) <= {0.0, 2.0}
    assert speed.tolist() == [2.0 if u < duty else 0.0 for u in np.asarray(draws[:, 3])]
    assert abs(speed.mean() - 2 * duty) < 0.1


def test_start_delay_stands_exactly_delay_steps():
    params, state = walker({"duty": 1.0, "delay": 12})
    path, _, state = run(params, state, [draw()] * 20)
    assert ys(path) == [SPAWN_Y] * 12 + [SPAWN_Y - 2 * k for k in range(1, 9)]
    assert int(state.time) == 20


def test_cautious_walker_stands_at_the_kerb_while_the_car_is_near():
    caution = 100.0
    kerb = (SPAWN_X, KERB_Y + 2)
    near = PED_CX - 30 - (caution - 10)  # car centre 90 px to the left of the walker's
    params, state = walker({"duty": 1.0, "caution": caution}, ped=kerb, car=(near, 200))
    path, _, state = run(params, state, [draw()] * 15)
    assert path == [kerb] * 15
    # just inside the caution distance: still stands; at it or beyond: walks
    for gap, moves in ((caution - 1, False), (caution, True), (caution + 60, True)):
        s = state.replace(car=jnp.asarray([PED_CX - 30 - gap, 200], jnp.int32))
        path, _, _ = run(params, s, [draw()])
        assert path == [(kerb[0], kerb[1] - 2.0 * moves)], gap
    # the car is as near on the right
    s = state.replace(car=jnp.asarray([PED_CX - 30 + 50, 200], jnp.int32))
    assert run(params, s, [draw()])[0] == [kerb]
    # below the kerb band it walks whatever the car does, then stands on reaching the band
    below = (SPAWN_X, KERB_Y + KERB_BAND + 2)
    params, state = walker({"duty": 1.0, "caution": caution}, ped=below, car=(near, 200))
    path, _, _ = run(params, state, [draw()] * 6)
    assert ys(path) == [KERB_Y + KERB_BAND, KERB_Y + KERB_BAND - 2] + [KERB_Y + KERB_BAND - 2] * 4
    # a walker that is not cautious walks on
    params, state = walker({"duty": 1.0}, ped=kerb, car=(near, 200))
    assert ys(run(params, state, [draw()] * 3)[0]) == [kerb[1] - 2, kerb[1] - 4, kerb[1] - 6]


def test_cautious_walker_reacts_to_the_car_driving_away():
    """Driving left at speed 3 from near: the walker stands until the car's centre is at least
    ``caution`` px away (the car as it was at the start of each step), then walks."""
    caution = 60.0
    kerb = (SPAWN_X, KERB_Y)
    car_x = int(PED_CX - 30 - 20)  # centre 20 px to the left
    params, state = walker({"duty": 1.0, "caution": caution}, ped=kerb, car=(car_x, 200))
    left3 = 2 + 16  # direction 2 (left), speed 3
    path, _, _ = run(params, state, [draw()] * 20, action=left3)
    first_far = next(k for k in range(20) if PED_CX - (car_x + 30 - 3 * k) >= caution)
    assert ys(path)[:first_far] == [KERB_Y] * first_far
    assert ys(path)[first_far] == KERB_Y - 2 and ys(path)[-1] < KERB_Y - 10


def test_kerb_wait_stands_kerb_wait_steps_on_arrival():
    wait = 7
    params, state = walker({"duty": 1.0, "kerb_wait": wait})
    to_kerb = int((SPAWN_Y - (KERB_Y + KERB_BAND - 2)) / KEY_STEP)  # 408 → 298 in 55 steps
    path, _, state = run(params, state, [draw()] * (to_kerb + wait + 5))
    arrived = KERB_Y + KERB_BAND - 2
    assert ys(path)[:to_kerb] == [SPAWN_Y - 2 * k for k in range(1, to_kerb + 1)]
    assert ys(path)[to_kerb:to_kerb + wait] == [arrived] * wait
    assert ys(path)[to_kerb + wait:] == [arrived - 2 * k for k in range(1, 6)]
    assert bool(state.ped_kerb)
    # the wait is whatever the car does: the car far away changes nothing
    params, state = walker({"duty": 1.0, "kerb_wait": wait}, ped=(SPAWN_X, arrived),
                           car=(0, 200))
    assert ys(run(params, state, [draw()] * (wait + 1))[0]) == [arrived] * wait + [arrived - 2]


def test_clamped_walker_stays_at_the_top_and_present():
    params, state = walker({"duty": 1.0}, ped=(SPAWN_X, 4.0))
    path, feats, state = run(params, state, [draw()] * 10)
    assert ys(path) == [2.0, 0.0] + [0.0] * 8
    for f in feats:
        assert f[8:12].tolist() == [SPAWN_X, f[9], 16, 25]
    assert feats[-1][9] == 0.0 and bool(state.ped_present)
    # sideways too: a run to the left stops at x = 0
    params, state = walker({"side_rate": 1.0}, ped=(2.0, 100.0))
    path, _, _ = run(params, state, [draw(sign=0.1, event=0.5, length=0.9)] * 4)
    assert [p[0] for p in path] == [0.0] * 4 and ys(path) == [100.0] * 4


def test_unclamped_walker_leaves_the_screen_and_is_gone():
    params, state = walker({"duty": 1.0}, clamp=False, ped=(SPAWN_X, 2.0))
    path, feats, state = run(params, state, [draw()] * 5)
    assert ys(path) == [0.0, -2.0, -4.0, -6.0, -8.0]
    assert feats[0][8:12].tolist() == [SPAWN_X, 0.0, 16, 25]
    assert feats[1][8:12].tolist() == [SPAWN_X, -2.0, 16, 25]  # the step it leaves, as shown
    for f in feats[2:]:
        assert f[8:12].tolist() == [0, 0, 0, 0]
    assert not bool(state.ped_present)


def test_sidestep_moves_2px_in_x_for_its_length():
    params, state = walker({"side_rate": 0.5, "duty": 1.0})
    length = 3 + int(0.5 * 9)  # 3–11 steps from the length draw: 7
    path, _, state = run(params, state, [draw(sign=0.9, event=0.2, length=0.5)]
                         + [draw(duty=0.0)] * 10)
    xs = [p[0] for p in path]
    assert xs == [SPAWN_X + 2 * min(k, length) for k in range(1, 12)]
    assert ys(path) == [SPAWN_Y - 2 * k for k in range(1, 12)]  # walking up meanwhile
    assert int(state.ped_side) == 0
    # the sign draw < 0.5: to the left; a longer run from a larger length draw
    params, state = walker({"side_rate": 0.5})
    path, _, _ = run(params, state, [draw(sign=0.1, event=0.2, length=0.99)] +
                     [draw()] * 12)
    assert [p[0] for p in path] == [SPAWN_X - 2 * min(k, 11) for k in range(1, 14)]
    assert ys(path) == [SPAWN_Y] * 13  # duty 0: it never walks up


def test_pause_stops_the_walker_sidesteps_included():
    params, state = walker({"duty": 1.0, "pause_rate": 0.3, "pause_steps": 3.0,
                            "side_rate": 0.3})
    pause = 1 + int(np.floor(-np.log1p(-0.5) * 3.0))  # the length draw 0.5: 3 steps
    assert pause == 3
    draws = ([draw(sign=0.9, event=0.4, length=0.5)]  # a 7-step run to the right
             + [draw(event=0.1, length=0.5)]  # a pause of 3 steps
             + [draw()] * 8)
    path, _, _ = run(params, state, draws)
    assert path[0] == (SPAWN_X + 2, SPAWN_Y - 2)
    assert path[1:1 + pause] == [path[0]] * pause  # stands: neither up nor sideways
    after = path[pause:]
    assert all(b[1] == a[1] - 2 for a, b in zip(after, after[1:], strict=False))
    # the run is cut short by the pause, not prolonged: 7 steps in all, 3 of them standing
    assert path[-1][0] == SPAWN_X + 2 * (7 - pause)


def test_step_back():
    params, state = walker({"duty": 1.0, "back_rate": 0.5})
    path, _, _ = run(params, state, [draw(), draw(event=0.2), draw()])
    assert ys(path) == [SPAWN_Y - 2, SPAWN_Y, SPAWN_Y - 2]


def test_darting_walker_stands_at_the_kerb_until_the_car_is_close_then_walks_every_step():
    dart = 40.0
    kerb = (SPAWN_X, KERB_Y + 2)
    car_x = int(PED_CX - 30 - 100)  # centre 100 px to the left, driving right at speed 3
    right3 = 6 + 16
    params, state = walker({"duty": 0.5, "dart": dart}, ped=kerb, car=(car_x, 200))
    # duty draws that would stand a plain walker: a dash ignores the duty cycle and pauses
    path, _, state = run(params, state, [draw(duty=0.9)] * 40, action=right3)
    gaps = [PED_CX - (car_x + 30 + 3 * k) for k in range(40)]  # at the start of each step
    go = next(k for k, g in enumerate(gaps) if abs(g) <= dart)
    assert ys(path)[:go] == [kerb[1]] * go
    assert ys(path)[go:] == [kerb[1] - 2 * k for k in range(1, 41 - go)]
    assert all(p[0] == SPAWN_X for p in path) and bool(state.ped_go)
    # not darting before it reaches the kerb: the duty cycle as usual
    params, state = walker({"duty": 0.5, "dart": dart}, car=(SPAWN_X, 200))
    assert ys(run(params, state, [draw(duty=0.9), draw(duty=0.1)])[0]) == [SPAWN_Y, SPAWN_Y - 2]


def test_motion_observation_shows_the_pedestrians_last_displacement_only_when_asked():

    style = {"duty": 1.0, "side_rate": 0.0}
    for motion in (False, True):
        base = jaxcross.make_params("paper", observe_motion=motion)
        params = walker_params(base, style)
        state = jaxcross.initial_state(0, jnp.asarray(jaxcross.KEYBOARD_SPAWN), params,
                                       kind=2, walker=walker_params(base, style).walker_low[0])
        obs, state, *_ = jaxcross.step_with_draws(state, 24, np.full(4, 0.5, np.float32), params)
        expected = [0.0, -2.0] if motion else [0.0, 0.0]  # walked 2 px up
        assert np.asarray(obs.features[4:8]).tolist() == [*expected, 0.0, 0.0]
        for _ in range(3):  # a standing pedestrian shows (0, 0)
            obs, state, *_ = jaxcross.step_with_pedestrian(state, 24, np.zeros(2), params)
        assert np.asarray(obs.features[4:6]).tolist() == [0.0, 0.0]
    assert not bool(jaxcross.paper_params().observe_motion)  # the published models' layout


def test_mixture_weights_are_relative_weights_in_walker_order_with_one_as_the_default():
    from jaxcross.core.presets import WALKERS, mixture_weights, with_pedestrian

    even = np.asarray(with_pedestrian(jaxcross.paper_params(), "mixture").walker_weight)
    np.testing.assert_array_equal(mixture_weights("").astype(even.dtype), even)
    weights = dict(zip(WALKERS, mixture_weights(" pauses:2, sidesteps : 3 "), strict=True))
    assert weights["pauses"] == pytest.approx(2 / 12) and weights["sidesteps"] == 0.25
    assert weights["slow"] == pytest.approx(1 / 12)
    for bad, says in [("sidestep:3", "not NAME:WEIGHT"), ("pauses", "not NAME:WEIGHT"),
                      ("pauses:x", "not a finite number"), ("pauses:-1", "not a finite number"),
                      ("pauses:1,pauses:2", "weighted twice"),
                      (",".join(f"{w}:0" for w in WALKERS), "all 0")]:
        with pytest.raises(ValueError, match=says):
            mixture_weights(bad)


def test_an_episodes_walker_is_drawn_from_the_components_in_proportion_to_their_weights():
    from jaxcross.core.dynamics import sample_walker
    from jaxcross.core.presets import mixture_weights, with_pedestrian

    params = with_pedestrian(jaxcross.paper_params(), "mixture")
    marked = np.zeros(np.shape(params.walker_low), np.float32)
    marked[:, 0] = np.arange(len(marked))  # component c has delay c
    weights = mixture_weights("start-delay:0,pauses:2,sidesteps:3")
    params = params.replace(walker_low=jnp.asarray(marked), walker_high=jnp.asarray(marked),
                            walker_weight=jnp.asarray(weights, jnp.float32))
    n = 1200
    draws = np.full((n, len(WALKER_FIELDS) + 2), 0.5, np.float32)
    draws[:, 0] = (np.arange(n) + 0.5) / n  # the component draw, evenly spread
    picked = np.asarray(jax.vmap(lambda d: sample_walker(d, params))(draws))[:, 0]
    np.testing.assert_allclose(np.bincount(picked.astype(int), minlength=len(weights)) / n,
                               weights, atol=1.5 / n)
