"""Algorithm 1 (experiment.session): block resets, control trials, Eq. 4 selection, controls not
steering, balanced directions, seeded reproducibility, resume from stored rows."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from conftest import eq4  # the paper's Eq. 4 written out, independent of jaxcross

from experiment.design import SessionConfig
from experiment.session import COLOURS, HumanDrive, Session
from jaxcross.zoo import theta_name

DRIVES = [HumanDrive(f"H_l/traj_{i}", "right_to_left") for i in range(5)] + [
    HumanDrive(f"H_r/traj_{i}", "left_to_right") for i in range(5)]
EXP = {-2: "0.33", -1: "0.5", 0: "1.0", 1: "2.0", 2: "3.0"}




def run(config: SessionConfig, rating_rng: np.random.Generator, drives=DRIVES):
    """Run a whole session with random ratings; (plans, ratings as stored)."""
    session = Session(config, drives)
    plans, ratings = [], []
    for plan in session.plans():
        plans.append(plan)
        ratings.append(session.record(rating_rng.uniform(-3, 3, 3), plan))
    return plans, ratings


def test_every_block_starts_linear_and_controls_sit_at_7_17_27():
    plans, _ = run(SessionConfig(seed=1), np.random.default_rng(0))
    assert len(plans) == 50
    assert [p.trial for p in plans] == list(range(1, 51))
    for p in plans:
        assert p.block == (p.trial - 1) // 10 + 1 and p.trial_in_block == (p.trial - 1) % 10 + 1
        if p.trial_in_block == 1:
            assert p.trial_type == "adaptive" and p.theta == (0, 0, 0)
            assert p.model == "1.0_1.0_1.0"
    controls = [p.trial for p in plans if p.is_control]
    assert controls == [7, 17, 27, 37, 47]
    for p in plans:
        if p.trial_type == "fixed":
            assert p.model == "fixed" and p.theta is None and p.drive is None
        elif p.trial_type == "human":
            assert p.drive is not None and p.model == "human:" + p.drive and p.theta is None
            drive_dir = next(d.direction for d in DRIVES if d.name == p.drive)
            assert drive_dir == p.direction  # the recording drives the planned way


def test_adaptive_ratings_choose_the_next_model_by_eq4_and_controls_do_not():
    plans, ratings = run(SessionConfig(seed=5), np.random.default_rng(3))
    last_adaptive_theta = None
    for i, p in enumerate(plans):
        if p.trial_in_block == 1:
            last_adaptive_theta = (0, 0, 0)
        assert p.trial_type != "adaptive" or p.theta == last_adaptive_theta
        if p.trial_type == "adaptive":
            assert p.model == "_".join(EXP[t] for t in p.theta) == theta_name(p.theta)
            last_adaptive_theta = tuple(eq4(r) for r in ratings[i])
    # the trial after each control uses the θ the last adaptive trial chose
    for i, p in enumerate(plans):
        if p.is_control and p.trial_in_block < 10:
            expected = tuple(eq4(r) for r in ratings[i - 1])
            assert plans[i + 1].theta == expected
            # and the control's own ratings would have chosen something else in general
    # with ratings pinned: the control's extreme ratings must not leak
    config = SessionConfig(seed=5, control_kinds=("fixed",))
    session = Session(config, DRIVES)
    for plan in session.plans():
        if plan.trial_in_block == 6:
            session.record([1.0, -1.0, 0.0])  # → θ (1, -1, 0)
        elif plan.is_control:
            session.record([3.0, 3.0, -3.0])  # would be (2, 2, -2)
        elif plan.trial_in_block == 8:
            assert plan.theta == (1, -1, 0) and plan.model == "2.0_0.5_1.0"
            session.record([0, 0, 0])
        else:
            session.record([0, 0, 0])


def test_eq4_boundaries_select_the_paper_intervals():
    config = SessionConfig(seed=0, trials_per_block=3, blocks=1, control_trial=0)
    for rating, theta in [(-3, -2), (-1.8, -2), (-1.79, -1), (-0.6, -1), (-0.59, 0), (0.59, 0),
                          (0.6, 1), (1.79, 1), (1.8, 2), (3, 2)]:
        s = Session(config)
        s.record([rating, 0, -rating])
        assert s.next_plan().theta == (theta, 0, -theta)


def test_directions_are_balanced_in_every_block_and_shuffled():
    orders = set()
    for seed in range(20):
        plans, _ = run(SessionConfig(seed=seed), np.random.default_rng(seed))
        for b in range(1, 6):
            dirs = [p.direction for p in plans if p.block == b]
            assert Counter(dirs) == {"left_to_right": 5, "right_to_left": 5}
            orders.add(tuple(dirs))
        assert {p.colour for p in plans} <= set(COLOURS)
    assert len(orders) > 50  # shuffled, not a fixed pattern
    # odd block sizes: as balanced as possible
    plans, _ = run(SessionConfig(seed=1, blocks=3, trials_per_block=7, control_trial=4),
                   np.random.default_rng(0))
    for b in (1, 2, 3):
        c = Counter(p.direction for p in plans if p.block == b)
        assert sorted(c.values()) == [3, 4]


def test_colours_and_control_kinds_are_drawn_from_all_options():
    colours, kinds, drives = Counter(), Counter(), Counter()
    for seed in range(40):
        plans, _ = run(SessionConfig(seed=seed), np.random.default_rng(seed))
        colours.update(p.colour for p in plans)
        kinds.update(p.trial_type for p in plans if p.is_control)
        drives.update(p.drive for p in plans if p.trial_type == "human")
    assert set(colours) == set(COLOURS)
    assert set(kinds) == {"fixed", "human"} and min(kinds.values()) > 60
    assert set(drives) == {d.name for d in DRIVES}


def test_same_seed_and_ratings_give_the_same_plan_and_other_seeds_differ():
    a, _ = run(SessionConfig(seed=11), np.random.default_rng(7))
    b, _ = run(SessionConfig(seed=11), np.random.default_rng(7))
    c, _ = run(SessionConfig(seed=12), np.random.default_rng(7))
    assert a == b
    assert [(p.direction, p.colour) for p in a] != [(p.direction, p.colour) for p in c]
    # the rating-independent draws do not depend on the ratings
    d, _ = run(SessionConfig(seed=11), np.random.default_rng(8))
    assert [(p.direction, p.colour, p.trial_type, p.seed) for p in a] == \
        [(p.direction, p.colour, p.trial_type, p.seed) for p in d]


def test_snapped_sliders_store_whole_points_continuous_two_decimals():
    s = Session(SessionConfig(sliders="snapped", control_trial=0))
    assert s.record([0.4, -1.6, 2.5]) == (0.0, -2.0, 2.0)
    s = Session(SessionConfig(control_trial=0))
    assert s.record([0.596, -1.6049, 2.5]) == (0.6, -1.6, 2.5)
    assert s.next_plan().theta == (1, -1, 2)
    with pytest.raises(ValueError):
        s.record([3.5, 0, 0])


def _rows(plans, ratings):
    return [{"trial": p.trial, "block": p.block, "trial_in_block": p.trial_in_block,
             "trial_type": p.trial_type, "model": p.model, "direction": p.direction,
             "colour": p.colour, "rating_speed": r[0], "rating_position": r[1],
             "rating_steering": r[2]} for p, r in zip(plans, ratings, strict=True)]


@pytest.mark.parametrize("k", [0, 1, 6, 7, 10, 23, 49])
def test_replay_of_k_stored_rows_rebuilds_the_state(k):
    config = SessionConfig(seed=21)
    plans, ratings = run(config, np.random.default_rng(4))
    resumed = Session.replay(config, DRIVES, _rows(plans[:k], ratings[:k]))
    assert resumed.completed == k
    assert resumed.next_plan() == plans[k]


def test_replay_refuses_rows_that_do_not_match_the_plan():
    config = SessionConfig(seed=21)
    plans, ratings = run(config, np.random.default_rng(4))
    rows = _rows(plans[:5], ratings[:5])
    rows[3]["model"] = "fixed"
    with pytest.raises(ValueError, match="model"):
        Session.replay(config, DRIVES, rows)
    with pytest.raises(ValueError, match="colour|direction|model"):
        Session.replay(SessionConfig(seed=22), DRIVES, _rows(plans[:5], ratings[:5]))


def test_the_shield_options_reach_the_session_config():
    """By default a session drives through the shield with today's escapes; --shield-horizon
    sets the look-ahead; --no-shield turns it off, look-ahead and all."""
    import argparse

    from experiment.design import add_design_arguments, design_from_args
    from jaxcross.spec import ESCAPE_HORIZON

    parser = argparse.ArgumentParser()
    add_design_arguments(parser)
    design = design_from_args(parser.parse_args([]))
    assert design["shield"] is True and design["shield_horizon"] == ESCAPE_HORIZON
    assert design_from_args(parser.parse_args(["--shield-horizon", "1"]))["shield_horizon"] == 1
    off = design_from_args(parser.parse_args(["--no-shield"]))
    assert off["shield"] is False and off["shield_horizon"] == 1


def test_config_validation_and_round_trip():
    c = SessionConfig(blocks=2, trials_per_block=4, control_trial=3, sliders="snapped", seed=9,
                      control_kinds=["fixed"], max_steps=50)
    assert SessionConfig.from_dict(c.to_dict()) == c
    shielded = SessionConfig(shield=True)
    assert shielded.to_dict()["shield"] is True and "shield" not in SessionConfig().to_dict()
    assert SessionConfig.from_dict(shielded.to_dict()) == shielded
    escaping = SessionConfig(shield=True, shield_horizon=64)
    assert escaping.to_dict()["shield_horizon"] == 64 and "shield_horizon" not in shielded.to_dict()
    assert SessionConfig.from_dict(escaping.to_dict()) == escaping
    for bad in (dict(blocks=0), dict(shield="yes"), dict(shield=True, shield_horizon=0),
                dict(shield_horizon=64), dict(control_trial=11), dict(sliders="x"),
                dict(seed=-1), dict(control_kinds=("robot",)), dict(preset="nope"),
                dict(max_steps=0)):
        with pytest.raises(ValueError):
            SessionConfig(**bad)
    with pytest.raises(ValueError, match="human drive"):
        Session(SessionConfig(control_kinds=("human",)), drives=())
