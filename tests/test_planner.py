"""The planned driver of the evaluation's rollout, and the reward-optimum planner."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from test_evaluate import UNIT_SCALE, ZERO_SHIFT, oracle_rollout, stack, zigzag_policy

from jaxcross.core.draws import uniform
from jaxcross.core.presets import make_params, straight_steps
from jaxcross.learn import evaluate as ev
from jaxcross.learn.planner import (
    FULL_AHEAD,
    MISSED_GOAL,
    PlannerConfig,
    plan_closed_loop,
    plan_episode,
    segment_plan,
)

PARAMS = make_params("paper", (0, 0, 0), pedestrian="paper", observe_motion=True)
HORIZON = int(np.max(np.asarray(PARAMS.time_limit))) + 1


def straight_plans(episodes: int) -> np.ndarray:
    return np.broadcast_to(np.array(FULL_AHEAD, np.int32)[:, None, None],
                           (2, episodes, HORIZON)).copy()


def test_a_plan_of_a_greedy_models_own_actions_replays_its_evaluation_exactly():
    layers = stack(zigzag_policy())
    params = make_params("paper", (0, 0, 0))
    spawn, steps = jax.device_get(ev.episode_tables(3, 6, HORIZON))
    greedy = ev.rollout_layers(layers, ZERO_SHIFT, UNIT_SCALE, jax.tree.map(
        lambda x: x[None], params), episodes=6, seed=3, horizon=HORIZON)
    taken = oracle_rollout([(w[0], b[0]) for w, b in layers], ZERO_SHIFT, UNIT_SCALE, params,
                           spawn, steps)["action"]
    replayed = jax.device_get(ev.rollout_plans(taken, params, spawn, steps))
    assert greedy["direction_changes"][0].sum() > 20  # a driver that turns a lot
    for key, value in replayed.items():
        np.testing.assert_array_equal(value, greedy[key][0], err_msg=key)


def test_straight_ahead_is_worth_exactly_nothing_where_the_pedestrian_is_clear():
    spawn, steps = jax.device_get(ev.episode_tables(0, 8, HORIZON))
    acc = jax.device_get(ev.rollout_plans(straight_plans(8), PARAMS, spawn, steps))
    clear = acc["goal"] & ~acc["collision"]
    assert clear.any()
    np.testing.assert_allclose(acc["return"][clear], 0.0, atol=1e-3)
    for d in np.flatnonzero(clear.any(axis=1)):
        assert set(acc["steps"][d][clear[d]]) == {straight_steps(int(d), 3)}


def test_segments_play_in_order_then_straight_ahead():
    plan = segment_plan(1, np.array([4, 24]), np.array([2, 3]), 8)
    np.testing.assert_array_equal(plan, [4, 4, 24, 24, 24, FULL_AHEAD[1], FULL_AHEAD[1],
                                         FULL_AHEAD[1]])


def test_segments_can_start_later():
    plan = segment_plan(0, np.array([4, 24]), np.array([2, 1]), 7, start=3)
    np.testing.assert_array_equal(plan[3:], [4, 4, 24, FULL_AHEAD[0]])


def test_a_replan_keeps_the_drive_so_far_and_the_walk_so_far():
    """Re-planned at step 300 after a straight drive whose episode ended long before (at the
    goal one way, in a collision the other): the plan keeps the drive's first 300 steps, and
    every walk the planner drew keeps the episode's own draws before step 300, so every plan
    scores what the straight drive really got."""
    spawn, steps = jax.device_get(ev.episode_tables(0, 8, HORIZON))
    acc = jax.device_get(ev.rollout_plans(straight_plans(8), PARAMS, spawn, steps))
    e = int(np.flatnonzero(acc["goal"].any(axis=0) & acc["collision"].any(axis=0))[0])
    assert acc["steps"][:, e].max() < 300
    cfg = PlannerConfig(samples=16, elites=4, iterations=2, futures=3)
    prefix = straight_plans(1)[:, 0]
    plans, score = jax.device_get(plan_episode(PARAMS, spawn[:, e], steps[:, e],
                                               jax.random.key(1), cfg, start=300,
                                               prefix=prefix))
    np.testing.assert_array_equal(plans[:, :300], prefix[:, :300])
    real = np.where(acc["goal"][:, e], acc["return"][:, e], acc["return"][:, e] - MISSED_GOAL)
    np.testing.assert_allclose(score, real, rtol=1e-6)


def test_a_closed_loop_drive_escapes_what_straight_ahead_hits_and_needs_futures():
    spawn, steps = jax.device_get(ev.episode_tables(1, 64, HORIZON))
    acc = jax.device_get(ev.rollout_plans(straight_plans(64), PARAMS, spawn, steps))
    d, e = map(int, np.argwhere(acc["collision"])[0])
    cfg = PlannerConfig(samples=128, elites=16, iterations=6, futures=4)
    drive = plan_closed_loop(PARAMS, spawn[:, e], steps[:, e], jax.random.key(0), cfg,
                             replan=60, until=240)
    replay = jax.device_get(ev.rollout_plans(drive[:, None], PARAMS, spawn[:, e:e + 1],
                                             steps[:, e:e + 1]))
    assert replay["goal"][d, 0] and not replay["collision"][d, 0]
    with pytest.raises(ValueError, match="futures >= 1"):
        plan_closed_loop(PARAMS, spawn[:, e], steps[:, e], jax.random.key(0),
                         PlannerConfig(samples=16, elites=4), replan=10, until=20)


def test_the_planner_escapes_a_pedestrian_that_straight_ahead_hits():
    spawn, steps = jax.device_get(ev.episode_tables(1, 64, HORIZON))
    acc = jax.device_get(ev.rollout_plans(straight_plans(64), PARAMS, spawn, steps))
    d, e = map(int, np.argwhere(acc["collision"])[0])
    cfg = PlannerConfig(samples=256, elites=16, iterations=15)
    plans, score = jax.device_get(plan_episode(PARAMS, spawn[:, e], steps[:, e],
                                               jax.random.key(0), cfg))
    replay = jax.device_get(ev.rollout_plans(plans[:, None], PARAMS, spawn[:, e:e + 1],
                                             steps[:, e:e + 1]))
    assert replay["goal"][d, 0] and not replay["collision"][d, 0]
    np.testing.assert_allclose(score, replay["return"][:, 0], rtol=1e-6)
    assert -200 < score[d] < 0  # a swerve costs a little; a collision would cost thousands


def test_a_plan_for_unseen_walks_is_scored_by_its_mean_over_them():
    spawn, steps = jax.device_get(ev.episode_tables(2, 1, HORIZON))
    cfg = PlannerConfig(samples=64, elites=8, iterations=3, futures=4)
    key = jax.random.key(5)
    plans, score = jax.device_get(plan_episode(PARAMS, spawn[:, 0], steps[:, 0], key, cfg))
    walks = uniform(jax.random.split(key)[1], (2, 4, HORIZON, steps.shape[-1]))  # the search's
    acc = jax.device_get(ev.rollout_plans(np.repeat(plans[:, None], 4, axis=1), PARAMS,
                                          np.repeat(spawn, 4, axis=1), walks))
    expected = np.where(acc["goal"], acc["return"], acc["return"] - MISSED_GOAL).mean(axis=1)
    np.testing.assert_allclose(score, expected, rtol=1e-5)


def test_a_planner_setting_out_of_range_is_refused_by_name():
    with pytest.raises(ValueError, match=r"elites \(65\) must be at most samples \(64\)"):
        PlannerConfig(samples=64, elites=65)
    with pytest.raises(ValueError, match="PlannerConfig.iterations must be at least 1"):
        PlannerConfig(iterations=0)
