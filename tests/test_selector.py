"""Selectors (experiment.selectors) in the session: the Bayesian selector finds a known optimum,
control trials never feed it, its beliefs are saved with the session and a resumed session holds
the same ones, the CLI options reach the config, and the analysis groups sessions by selector."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from experiment import storage
from experiment.analysis import analyse
from experiment.design import SessionConfig, add_design_arguments, design_from_args
from experiment.selectors import (
    BayesSelector,
    PaperSelector,
    Prior,
    make_selector,
    population_prior,
    same_state,
)
from experiment.session import Session
from experiment.storage import start_session
from experiment.trials import trial_row

SHA = "ab" * 32
CONFIG = SessionConfig(blocks=2, trials_per_block=5, control_trial=3, control_kinds=("fixed",),
                       seed=11, selector="bayes")


def theta_rater(star, rng):
    """Ratings that depend on θ only: 2.5 at θ*, falling quadratically (each aspect most with its
    own exponent), plus noise of sd 0.3."""
    def rate(theta):
        d = np.asarray(theta) - star
        return np.clip(2.5 - 0.6 * d ** 2 - 0.15 * (d ** 2).sum() + rng.normal(0, 0.3, 3), -3, 3)
    return rate


@pytest.mark.parametrize("seed", range(6))
def test_bayes_finds_the_argmax_of_a_theta_only_rater_within_18_adaptive_trials(seed):
    """N = 18 adaptive trials (the end of block 2 of the study's design): measured on seeds 0–7,
    the believed best is θ* by trial 16 at the latest and the car at the end of block 1 is θ* on
    5 of 8 — so 18 leaves a margin; a selector that ignores which car was rated cannot pass."""
    rng = np.random.default_rng(seed)
    star = rng.integers(-2, 3, 3)
    rate = theta_rater(star, rng)
    session = Session(SessionConfig(selector="bayes", seed=seed, control_kinds=("fixed",)))
    shown = []
    for plan in session.plans():
        session.record(rate(plan.theta if plan.theta is not None else (0, 0, 0)), plan)
        if plan.theta is not None:
            shown.append(plan.theta)
        if len(shown) == 18:
            break
    assert tuple(session.selector_state["believed_best"]) == tuple(star)
    assert shown[-1] == tuple(star)  # trial 20, the last adaptive trial of block 2


def test_paper_selector_is_eq4_of_the_last_ratings_and_the_default():
    from conftest import eq4

    s = PaperSelector()
    s.observe((0, 0, 0), (-1.8, 0.59, 1.8), 1)
    assert s.choose(2, last_in_block=False) == (eq4(-1.8), eq4(0.59), eq4(1.8)) == (-2, 0, 2)
    assert SessionConfig().selector == "paper"
    assert "selector" not in SessionConfig().to_dict()  # old sessions' identity unchanged
    assert SessionConfig.from_dict(CONFIG.to_dict()) == CONFIG
    with pytest.raises(ValueError, match="selector must be one of"):
        SessionConfig(selector="oracle")
    with pytest.raises(ValueError, match="selector must be one of"):
        make_selector("oracle")


def test_control_trials_never_change_the_selector_state_nor_later_choices():
    def run(control_rating):
        session = Session(CONFIG)
        states, plans = [], []
        rng = np.random.default_rng(4)
        for plan in session.plans():
            before = session.selector_state
            ratings = [control_rating] * 3 if plan.is_control else rng.uniform(-3, 3, 3)
            session.record(ratings, plan)
            if plan.is_control:
                assert session.selector_state == before
            states.append(session.selector_state)
            plans.append(plan)
        return states, plans

    a_states, a_plans = run(-3.0)
    b_states, b_plans = run(3.0)
    assert a_plans == b_plans and a_states == b_states
    assert len(a_states[-1]["observations"]) == 8  # the 8 adaptive trials, no control


def _trial(store, session, rng):
    plan = session.next_plan()
    ratings = session.record(rng.uniform(-3, 3, 3), plan)
    row = trial_row(store.participant, plan, ratings=ratings, rating_av=3, rt_safety_s=2.0,
                    rt_av_s=1.0, outcome="goal", steps=10, started_at=storage.now_iso(),
                    ended_at=storage.now_iso(), min_distance_px=5.0)
    store.append_trial(row, {"car": [[60, 265]], "pedestrian": [None], "actions": []})


def _session(root, participant, n, rng, config=CONFIG, options=None, zoo_sha256=SHA):
    store, session = start_session(root, participant, config, zoo_sha256=zoo_sha256,
                                   selector_options=options)
    with store:
        for _ in range(n):
            if session.finished:
                break
            _trial(store, session, rng)
        if session.finished:
            store.finish()
    return store, session


def test_a_resumed_session_has_the_uninterrupted_beliefs_and_plans(tmp_path):
    _, whole = _session(tmp_path / "a", "P1", 10, np.random.default_rng(2))
    rng = np.random.default_rng(2)
    _session(tmp_path / "b", "P1", 6, rng)
    saved = json.loads((tmp_path / "b" / "P1" / storage.SELECTOR_FILE).read_text())
    assert saved["after_trial"] == 6 and len(saved["state"]["observations"]) == 5
    store, resumed = start_session(tmp_path / "b", "P1", CONFIG, zoo_sha256=SHA)
    assert same_state(resumed.selector_state, saved["state"])
    with store:
        while not resumed.finished:
            _trial(store, resumed, rng)
        store.finish()
    assert resumed.selector_state == whole.selector_state
    a = (tmp_path / "a" / "P1" / "trials.csv").read_text().splitlines()
    b = (tmp_path / "b" / "P1" / "trials.csv").read_text().splitlines()
    strip = lambda lines: [line.split(",")[:19] for line in lines]  # noqa: E731 (no times)
    assert strip(a) == strip(b)


def test_a_snapshot_one_trial_behind_resumes_and_a_foreign_one_is_refused(tmp_path):
    rng = np.random.default_rng(5)
    _session(tmp_path, "P1", 4, rng)
    path = tmp_path / "P1" / storage.SELECTOR_FILE
    session = Session.replay(CONFIG, (), storage.SessionStore(tmp_path, "P1")._read_rows()[:3])
    path.write_text(json.dumps(session.selector_snapshot()))  # killed before the 4th snapshot
    store, resumed = start_session(tmp_path, "P1", CONFIG, zoo_sha256=SHA)
    store.close()
    assert resumed.completed == 4
    bad = session.selector_snapshot()
    bad["state"]["observations"][0]["ratings"][0] += 0.5
    path.write_text(json.dumps(bad))
    with pytest.raises(storage.StorageError, match="selector beliefs after trial 3 differ") as e:
        start_session(tmp_path, "P1", CONFIG, zoo_sha256=SHA)
    assert "\n" not in str(e.value)


def test_paper_sessions_write_no_selector_file(tmp_path):
    paper = SessionConfig(blocks=1, trials_per_block=3, control_trial=0, seed=1)
    _session(tmp_path, "P1", 3, np.random.default_rng(0), config=paper)
    assert not (tmp_path / "P1" / storage.SELECTOR_FILE).exists()
    meta = json.loads((tmp_path / "P1" / "session.json").read_text())
    assert "selector" not in meta["config"]


def test_selector_option_reaches_the_session_config():
    parser = argparse.ArgumentParser()
    add_design_arguments(parser)
    assert design_from_args(parser.parse_args([]))["selector"] == "paper"
    assert design_from_args(parser.parse_args(["--selector", "bayes"]))["selector"] == "bayes"
    with pytest.raises(SystemExit):
        parser.parse_args(["--selector", "oracle"])


def test_thompson_draws_are_seeded_and_the_last_trial_exploits():
    a, b = BayesSelector(seed=1), BayesSelector(seed=1)
    for s in (a, b):
        s.observe((2, 2, 2), (2.5, 2.5, 2.5), 1)
        s.observe((-2, -2, -2), (-2.5, -2.5, -2.5), 2)
    draws = [a.choose(t, last_in_block=False) for t in range(3, 13)]
    assert draws == [b.choose(t, last_in_block=False) for t in range(3, 13)]
    assert len(set(draws)) > 1  # it explores
    assert a.choose(3, last_in_block=True) == (2, 2, 2) == tuple(a.state()["believed_best"])


def test_analysis_groups_by_selector_and_compares_them(tmp_path):
    root = tmp_path / "sessions"
    for i in range(4):
        for name in ("paper", "bayes"):
            config = SessionConfig(blocks=2, trials_per_block=5, control_trial=3,
                                   control_kinds=("fixed",), seed=i, selector=name)
            _session(root, f"{name}{i}", 10, np.random.default_rng(i), config=config)
    report = analyse(root, tmp_path / "report")
    assert report.n_sessions == 8 and not report.bad
    tables = report.results.tables
    tests = tables["tests_selectors"].records()
    assert {t["comparison"].split(":")[0] for t in tests} == {"paper vs bayes"}
    assert all(t["test"].startswith("Mann–Whitney") and t["n"] == 8 for t in tests)
    assert "paper__tests_blocks" in tables and "bayes__tests_blocks" in tables
    assert {"paper__fig5", "bayes__fig5"} <= set(report.figures)
    eq4 = tables["paper__theta_eq4_consistency"].records()[1]
    assert eq4["n"] > 0 and eq4["share"] == 1.0
    assert tables["bayes__theta_eq4_consistency"].records()[1]["n"] == 0
    assert "By selector" in report.markdown.read_text()


def _first_block(session, rate):
    """Run ``session`` to the end of block 1; the θ of each adaptive trial shown."""
    shown = []
    for plan in session.plans():
        session.record(rate(plan.theta if plan.theta is not None else (0, 0, 0)), plan)
        if plan.theta is not None:
            shown.append(plan.theta)
        if plan.trial == session.config.trials_per_block:
            return shown
    return shown


def test_population_prior_of_nobody_is_no_opinion_and_of_many_finds_their_shared_best():
    empty = population_prior([])
    assert empty.participants == 0 and not empty.mean.any()
    star = np.array([1, 0, -1])
    rng = np.random.default_rng(0)
    earlier = []
    for _ in range(20):  # earlier participants, each rating 8 random variants
        rate = theta_rater(star, rng)
        thetas = [tuple(int(v) for v in rng.integers(-2, 3, 3)) for _ in range(8)]
        earlier.append([(t, rate(t)) for t in thetas])
    prior = population_prior(earlier)
    assert prior.participants == 20 and prior.trials == 160
    best = BayesSelector(prior=prior).state()["believed_best"]
    assert tuple(best) == tuple(star)
    assert BayesSelector(prior=prior).state()["prior"]["participants"] == 20


@pytest.mark.parametrize("seed", range(4))
def test_a_population_prior_ends_block_1_on_the_shared_best_and_an_outlier_moves_it(seed):
    """Block 1's last adaptive trial shows θ* for a participant who shares the population's
    preference. One whose θ* is far from it (the opposite corner) pulls the beliefs toward their
    own over a session (nearer than the population's best) — but not all the way: where 20
    earlier participants agree, the prior is confident (the README says so)."""
    rng = np.random.default_rng(seed)
    star = np.array([1, 0, -1])
    earlier = [[(t, theta_rater(star, rng)(t)) for t in
                (tuple(int(v) for v in rng.integers(-2, 3, 3)) for _ in range(8))]
               for _ in range(20)]
    options = {"prior": population_prior(earlier)}
    config = SessionConfig(selector="bayes", seed=seed, control_kinds=("fixed",))
    shown = _first_block(Session(config, selector_options=options), theta_rater(star, rng))
    assert shown[-1] == tuple(star)
    other = np.array([-2, 2, 1])
    session, rate = Session(config, selector_options=options), theta_rater(other, rng)
    for plan in session.plans():
        session.record(rate(plan.theta if plan.theta is not None else (0, 0, 0)), plan)
    believed = np.array(session.selector_state["believed_best"])
    assert np.abs(believed - other).sum() < np.abs(star - other).sum()


def test_a_behaviour_kernel_is_the_theta_kernel_when_behaviour_is_theta_and_moves_with_it():
    from experiment.selectors import _GRID, Kernel

    k = Kernel()
    assert np.allclose(k.matrix(1, features=_GRID), k.matrix(1))
    shuffled = _GRID[np.random.default_rng(0).permutation(125)]
    diff = k.matrix(1, features=shuffled) - k.matrix(1)
    assert np.abs(diff).max() > 0.1 and np.allclose(np.diag(diff), 0)  # same variances


def test_the_prior_is_part_of_the_saved_beliefs_a_resume_without_it_is_refused():
    rng = np.random.default_rng(2)
    prior = population_prior([[((0, 1, 1), (2.0, 2.0, 2.0))] * 5])
    with_prior = Session(CONFIG, selector_options={"prior": prior})
    rows = []
    for plan in with_prior.plans():
        ratings = with_prior.record(rng.uniform(-3, 3, 3), plan)
        rows.append({"trial": plan.trial, "block": plan.block,
                     "trial_in_block": plan.trial_in_block, "trial_type": plan.trial_type,
                     "model": plan.model, "direction": plan.direction, "colour": plan.colour,
                     **dict(zip(("rating_speed", "rating_position", "rating_steering"),
                                ratings, strict=True))})
        if plan.trial == 4:
            break
    snapshot = with_prior.selector_snapshot()
    assert snapshot["state"]["prior"]["participants"] == 1
    again = Session.replay(CONFIG, (), rows, snapshot, selector_options={"prior": prior})
    assert same_state(again.selector_state, snapshot["state"])
    with pytest.raises(ValueError, match="selector beliefs after trial 4 differ"):
        Session.replay(CONFIG, (), rows, snapshot)


# --------------------------------------------------------------- --prior SESSIONS_DIR


def _earlier(root, names, seed=0, zoo_sha256=SHA):
    """Finished bayes sessions (8 rated adaptive trials each) of ``names`` under ``root``."""
    rng = np.random.default_rng(seed)
    for name in names:
        _session(root, name, CONFIG.n_trials, rng, zoo_sha256=zoo_sha256)


def test_a_prior_folder_gives_same_zoo_sessions_rated_adaptive_trials_but_the_participants(
        tmp_path):
    from experiment.prior import read_prior_source

    _earlier(tmp_path, ["P1", "P2", "P3"])
    _earlier(tmp_path, ["Q1"], zoo_sha256="cd" * 32)
    source = read_prior_source(tmp_path, SHA)
    assert sorted(source.observations) == ["P1", "P2", "P3"]
    assert all(len(obs) == 8 for obs in source.observations.values())  # no control trial
    assert source.skipped == ("Q1: ran on another zoo",)
    prior = source.prior(exclude=["P1"])
    assert (prior.participants, prior.trials) == (2, 16)
    assert prior.source == {"folder": str(tmp_path), "sessions": ["P2", "P3"], "left_out": 1}
    obs = [source.observations[p] for p in ("P2", "P3")]
    assert np.array_equal(prior.mean, population_prior(obs).mean)
    assert sorted(read_prior_source(tmp_path).observations) == ["P1", "P2", "P3", "Q1"]


def test_a_resumed_session_keeps_the_prior_it_began_with_and_equals_an_uninterrupted_one(
        tmp_path):
    from experiment.prior import read_prior_source

    earlier = tmp_path / "earlier"
    _earlier(earlier, ["P1", "P2", "P3"])
    prior = read_prior_source(earlier, SHA).prior(["N1"])
    options = {"prior": prior}
    _, whole = _session(tmp_path / "a", "N1", 10, np.random.default_rng(2), options=options)
    _, without = _session(tmp_path / "c", "N1", 10, np.random.default_rng(2))
    assert whole.selector_state["mean"] != without.selector_state["mean"]  # the prior is used

    rng = np.random.default_rng(2)
    _session(tmp_path / "b", "N1", 6, rng, options=options)
    saved = json.loads((tmp_path / "b" / "N1" / storage.SELECTOR_FILE).read_text())
    assert saved["state"]["prior"] == prior.state()  # the prior and its source, exactly
    assert saved["state"]["prior"]["source"]["sessions"] == ["P1", "P2", "P3"]
    store, _ = start_session(tmp_path / "b", "N1", CONFIG, zoo_sha256=SHA)  # no prior offered
    store.close()
    _earlier(earlier, ["P4", "P5"], seed=9)  # the folder grew: its prior is another one now
    grown = read_prior_source(earlier, SHA).prior(["N1"])
    assert grown.participants == 5 and not np.array_equal(grown.mean, prior.mean)
    store, resumed = start_session(tmp_path / "b", "N1", CONFIG, zoo_sha256=SHA,
                                   selector_options={"prior": grown})
    assert resumed.selector_state["prior"] == prior.state()
    with store:
        while not resumed.finished:
            _trial(store, resumed, rng)
        store.finish()
    assert resumed.selector_state == whole.selector_state


def test_bad_prior_folders_are_one_line_errors(tmp_path):
    from experiment.prior import PriorError, prior_source, read_prior_source

    (tmp_path / "empty").mkdir()
    (tmp_path / "file").write_text("x")
    (tmp_path / "junk" / "notes").mkdir(parents=True)
    _earlier(tmp_path / "other", ["P1"], zoo_sha256="cd" * 32)
    store, _ = start_session(tmp_path / "unrated", "P1", CONFIG, zoo_sha256=SHA)
    store.close()  # begun, no trial rated yet
    cases = {"missing": "no such folder", "file": "not a folder",
             "empty": "holds no session folders", "junk": "holds no session folders",
             "other": "no session with rated adaptive trials on this zoo (1 left out, e.g. "
                      "P1: ran on another zoo)",
             "unrated": "no session with rated adaptive trials on this zoo"}
    for name, message in cases.items():
        with pytest.raises(PriorError) as e:
            read_prior_source(tmp_path / name, SHA)
        assert str(e.value) == f"--prior {tmp_path / name}: {message}"
    _earlier(tmp_path / "own", ["P1"])
    with pytest.raises(PriorError, match="no earlier participant's rated adaptive trials left "
                                         "once P1 .the session being run. is left out"):
        read_prior_source(tmp_path / "own", SHA).prior(["P1"])
    with pytest.raises(PriorError, match="needs --selector bayes .not paper."):
        prior_source(tmp_path / "own", "paper", SHA)
    assert prior_source(None, "paper", SHA) is None


@pytest.fixture(scope="module")
def tiny_zoo(tmp_path_factory):
    from test_simulate import build_zoo

    return build_zoo(tmp_path_factory.mktemp("zoo"))


def test_simulate_with_a_prior_folder_starts_every_participant_from_it(tiny_zoo, tmp_path):
    from experiment.simulate import simulate
    from jaxcross.zoo import load

    _earlier(tmp_path / "earlier", ["P1", "P2"], zoo_sha256=load(tiny_zoo).sha256)
    design = dict(blocks=1, trials_per_block=4, control_trial=0, max_steps=40, selector="bayes")
    summary = simulate(tiny_zoo, tmp_path / "out", 2, seed=3, config_kw=design,
                       calibrate=False, prior=tmp_path / "earlier", log=lambda s: None)
    assert summary["prior"]["sessions"] == ["P1", "P2"]
    for p in ("SIM001", "SIM002"):
        state = json.loads((tmp_path / "out" / p / storage.SELECTOR_FILE).read_text())["state"]
        assert state["prior"]["participants"] == 2 and len(state["observations"]) == 4
        assert state["prior"]["source"]["folder"] == str(tmp_path / "earlier")


@pytest.mark.parametrize("case", ["missing", "empty", "unrated", "paper", "run"])
def test_bad_prior_on_the_command_line_is_one_line_exit_2_and_writes_nothing(
        tiny_zoo, tmp_path, case):
    import os
    import subprocess
    import sys
    from pathlib import Path

    (tmp_path / "empty").mkdir()
    store, _ = start_session(tmp_path / "unrated", "P1", CONFIG, zoo_sha256=SHA)
    store.close()
    command = "run" if case == "run" else "simulate"
    folder = {"paper": "unrated", "run": "missing"}.get(case, case)
    extra = ["--participant", "P9"] if command == "run" else ["--n", "1"]
    selector = "paper" if case == "paper" else "bayes"
    env = os.environ | {"SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy",
                        "JAX_PLATFORMS": "cpu"}
    done = subprocess.run(
        [sys.executable, "-m", "experiment", command, "--zoo", str(tiny_zoo), "--out",
         str(tmp_path / "out"), "--selector", selector, "--prior", str(tmp_path / folder),
         *extra], capture_output=True, text=True, timeout=300, env=env,
        cwd=Path(__file__).resolve().parents[1])
    err = done.stderr.strip()
    assert done.returncode == 2 and "\n" not in err and "Traceback" not in err, done.stderr
    want = {"missing": "no such folder", "empty": "holds no session folders",
            "unrated": "no session with rated adaptive trials on this zoo",
            "paper": "needs --selector bayes (not paper)", "run": "no such folder"}[case]
    assert err.startswith(f"error: --prior {tmp_path / folder}") and want in err, err
    assert not (tmp_path / "out").exists()


def test_the_deviation_kernel_is_fitted_to_how_earlier_participants_differ():
    """Participants drawn from a known GP around a shared rating function: the fit recovers the
    rating noise and the level spread; with one participant there is nothing to fit."""
    from dataclasses import replace

    from experiment.selectors import _GRID, Kernel, fit_deviation

    true = replace(Kernel(), level_sd=0.5, own_sd=0.3, joint_sd=0.4, noise_sd=1.5)
    rng = np.random.default_rng(0)
    shared = 2.0 - 0.3 * (np.asarray(_GRID) - [1, 0, -1]) ** 2
    factors = [np.linalg.cholesky(true.matrix(a) + 1e-8 * np.eye(125)) for a in range(3)]
    sessions = []
    for _ in range(40):
        f = shared + np.stack([factors[a] @ rng.standard_normal(125) for a in range(3)], 1)
        idx = rng.integers(0, 125, 40)
        y = f[idx] + rng.normal(0, true.noise_sd, (40, 3))
        sessions.append([(tuple(_GRID[i]), tuple(r)) for i, r in zip(idx, y, strict=True)])
    fitted = fit_deviation(sessions)
    assert abs(fitted.noise_sd - 1.5) < 0.15 and abs(fitted.level_sd - 0.5) < 0.2, fitted
    assert (fitted.own_length, fitted.joint_length) == (true.own_length, true.joint_length)
    assert fit_deviation(sessions[:1]) is None
    prior = population_prior(sessions)
    assert prior.deviation == fitted and BayesSelector(prior=prior).kernel == fitted
    assert Prior.from_state(json.loads(json.dumps(prior.state()))).deviation == fitted
