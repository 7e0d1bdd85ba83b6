"""Session files (experiment.storage): ID validation, the write protocol, torn last lines,
resume without duplicates, finished sessions never overwritten, identity checks."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from experiment import participants, storage
from experiment.analysis import load_sessions, schema
from experiment.design import SessionConfig
from experiment.session import HumanDrive
from experiment.storage import (
    SessionFinishedError,
    SessionMismatchError,
    StorageError,
    start_session,
)
from experiment.trials import trial_row

DRIVES = [HumanDrive("H_l/traj_0", "right_to_left"), HumanDrive("H_r/traj_0", "left_to_right")]
CONFIG = SessionConfig(blocks=2, trials_per_block=5, control_trial=3, seed=4)
SHA = "ab" * 32


def test_columns_are_the_analysis_contract():
    assert storage.COLUMNS is schema.COLUMNS  # one contract, experiment.trials


@pytest.mark.parametrize("bad, why", [
    ("", "empty"), ("../x", "separator"), ("a/b", "separator"), ("a\\b", "separator"),
    ("..", "'..'"), ("x..y", "'..'"), ("x" * 65, "at most 64"), ("a b", "letters"),
    (".hidden", "letters"), ("_x", "letters"), ("-x", "letters"), ("é", "letters"),
    ("CON", "reserved"), (None, "empty"),
])
def test_bad_ids_are_refused_with_a_clear_value_error(tmp_path, bad, why):
    with pytest.raises(ValueError, match=why):
        storage.SessionStore(tmp_path, bad)


def test_good_ids_and_a_symlink_escaping_dir_is_refused(tmp_path):
    for good in ("P001", "a", "x" * 64, "sub_1-B"):
        assert participants.validate_participant(good) == good
    outside = tmp_path / "outside"
    outside.mkdir()
    root = tmp_path / "root"
    root.mkdir()
    (root / "P1").symlink_to(outside)
    with pytest.raises(ValueError, match="outside"):
        storage.SessionStore(root, "P1")


def _do_trial(store, session, rng, *, trajectory=None):
    plan = session.next_plan()
    ratings = session.record(rng.uniform(-3, 3, 3), plan)
    row = trial_row(store.participant, plan, ratings=ratings, rating_av=int(rng.integers(1, 6)),
                    rt_safety_s=2.5, rt_av_s=1.25, outcome="goal", steps=10,
                    started_at=storage.now_iso(), ended_at=storage.now_iso(),
                    min_distance_px=12.345)
    store.append_trial(row, trajectory or {"car": [[60, 265]], "pedestrian": [None],
                                           "actions": []})
    return row


def _run(root, n, rng, participant="P1", finish=True, **kw):
    store, session = start_session(root, participant, CONFIG, zoo_sha256=SHA, drives=DRIVES,
                                   **kw)
    with store:
        for _ in range(n):
            if session.finished:
                break
            _do_trial(store, session, rng)
        if session.finished and finish:
            store.finish()
    return store, session


def test_a_whole_session_writes_files_the_analysis_loads_without_problems(tmp_path):
    store, session = _run(tmp_path, 10, np.random.default_rng(0))
    folder = tmp_path / "P1"
    meta = json.loads((folder / "session.json").read_text())
    assert meta["finished"] is True and meta["zoo_sha256"] == SHA and meta["seed"] == 4
    assert meta["config"]["blocks"] == 2 and meta["software_version"]
    with (folder / "trials.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["trial"]) for r in rows] == list(range(1, 11))
    assert sorted(p.name for p in (folder / "trajectories").iterdir()) == \
        [f"trial_{i:02d}.json" for i in range(1, 11)]
    ds, problems = load_sessions(tmp_path)
    assert problems == [] and len(ds) == 10
    # the control's θ cells are empty, adaptive ones integers
    assert rows[2]["trial_type"] in ("fixed", "human") and rows[2]["theta_speed"] == ""
    assert rows[0]["theta_speed"] == "0"


def test_finished_session_is_never_overwritten(tmp_path):
    _run(tmp_path, 10, np.random.default_rng(0))
    before = {p.name: p.read_bytes() for p in (tmp_path / "P1").rglob("*") if p.is_file()}
    with pytest.raises(SessionFinishedError, match="finished; never overwritten"):
        start_session(tmp_path, "P1", CONFIG, zoo_sha256=SHA, drives=DRIVES)
    after = {p.name: p.read_bytes() for p in (tmp_path / "P1").rglob("*") if p.is_file()}
    assert before == after


def test_resume_continues_at_the_next_trial_with_the_same_plan(tmp_path):
    ref_store, ref = _run(tmp_path / "ref", 10, np.random.default_rng(1))
    rng = np.random.default_rng(1)
    _run(tmp_path / "cut", 4, rng, finish=False)
    store, session = start_session(tmp_path / "cut", "P1", CONFIG, zoo_sha256=SHA, drives=DRIVES)
    assert session.completed == 4
    with store:
        while not session.finished:
            _do_trial(store, session, rng)
        store.finish()
    a = [{k: v for k, v in r.items() if k not in ("started_at", "ended_at")}
         for r in ref_store.rows]
    b = [{k: v for k, v in r.items() if k not in ("started_at", "ended_at")} for r in store.rows]
    assert a == b
    meta = json.loads((tmp_path / "cut" / "P1" / "session.json").read_text())
    assert [r["first_trial"] for r in meta["runs"]] == [1, 5]


@pytest.mark.parametrize("cut", [1, 20, -1])
def test_a_torn_last_line_is_dropped_and_the_trial_reruns(tmp_path, cut):
    rng = np.random.default_rng(2)
    store, _ = _run(tmp_path, 3, rng, finish=False)
    path = tmp_path / "P1" / "trials.csv"
    good = path.read_bytes()
    line = storage.csv_line(list(store.rows[-1].values()))
    # simulate a crash while trial 4's row was being written
    torn = line[:cut]
    path.write_bytes(good + torn)
    store2, session = start_session(tmp_path, "P1", CONFIG, zoo_sha256=SHA, drives=DRIVES)
    with store2:
        assert session.completed == 3 and "torn" in store2.repaired
        assert path.read_bytes() == good
        _do_trial(store2, session, rng)
    with path.open() as fh:
        trials = [int(r["trial"]) for r in csv.DictReader(fh)]
    assert trials == [1, 2, 3, 4]


def test_torn_header_is_rewritten_and_corrupt_rows_are_refused(tmp_path):
    _run(tmp_path, 0, np.random.default_rng(0), finish=False)
    path = tmp_path / "P1" / "trials.csv"
    path.write_bytes(path.read_bytes()[:30])
    store, session = start_session(tmp_path, "P1", CONFIG, zoo_sha256=SHA, drives=DRIVES)
    store.close()
    assert session.completed == 0 and path.read_bytes() == storage.csv_line(storage.COLUMNS)
    path.write_bytes(path.read_bytes() + b"P1,1,1\n")
    with pytest.raises(StorageError, match="fields"):
        start_session(tmp_path, "P1", CONFIG, zoo_sha256=SHA, drives=DRIVES)


def test_duplicate_rows_are_refused_not_mixed_in(tmp_path):
    store, _ = _run(tmp_path, 2, np.random.default_rng(0), finish=False)
    path = tmp_path / "P1" / "trials.csv"
    path.write_bytes(path.read_bytes() + storage.csv_line(list(store.rows[-1].values())))
    with pytest.raises(StorageError, match="duplicate"):
        start_session(tmp_path, "P1", CONFIG, zoo_sha256=SHA, drives=DRIVES)


def test_resume_with_another_zoo_or_config_is_refused(tmp_path):
    _run(tmp_path, 2, np.random.default_rng(0), finish=False)
    with pytest.raises(SessionMismatchError, match="zoo_sha256"):
        start_session(tmp_path, "P1", CONFIG, zoo_sha256="cd" * 32, drives=DRIVES)
    with pytest.raises(SessionMismatchError, match="config"):
        start_session(tmp_path, "P1", SessionConfig(blocks=3, trials_per_block=5,
                                                    control_trial=3, seed=4),
                      zoo_sha256=SHA, drives=DRIVES)


def test_a_session_stored_without_the_shield_refuses_it_on_resume_naming_it(tmp_path):
    """A session started without the safety shield (as every session before it existed) and
    resumed with it: the error names the setting, not a truncated dump of the design."""
    import dataclasses

    _run(tmp_path, 2, np.random.default_rng(0), finish=False)
    with pytest.raises(SessionMismatchError, match=r"config \(shield: unset vs now true\)"):
        start_session(tmp_path, "P1", dataclasses.replace(CONFIG, shield=True),
                      zoo_sha256=SHA, drives=DRIVES)
    store, _ = start_session(tmp_path, "P1", CONFIG, zoo_sha256=SHA, drives=DRIVES)
    store.close()


def test_a_session_stored_with_the_one_step_shield_resumes_with_it_only(tmp_path):
    """A session stored with the one-step shield (before its escapes existed) resumed with
    today's default look-ahead is refused, naming the setting; with --shield-horizon 1 it goes
    on."""
    import dataclasses

    one_step = dataclasses.replace(CONFIG, shield=True)
    store, _ = start_session(tmp_path, "P1", one_step, zoo_sha256=SHA, drives=DRIVES)
    store.close()
    with pytest.raises(SessionMismatchError,
                       match=r"config \(shield_horizon: unset vs now 64\)"):
        start_session(tmp_path, "P1", dataclasses.replace(one_step, shield_horizon=64),
                      zoo_sha256=SHA, drives=DRIVES)
    store, _ = start_session(tmp_path, "P1", one_step, zoo_sha256=SHA, drives=DRIVES)
    store.close()


def test_a_second_process_on_the_same_session_is_refused(tmp_path):
    store, _ = start_session(tmp_path, "P1", CONFIG, zoo_sha256=SHA, drives=DRIVES)
    with store, pytest.raises(StorageError, match="another process"):
        start_session(tmp_path, "P1", CONFIG, zoo_sha256=SHA, drives=DRIVES)


def test_trajectory_is_written_before_the_row_and_rows_need_the_right_trial(tmp_path):
    store, session = start_session(tmp_path, "P1", CONFIG, zoo_sha256=SHA, drives=DRIVES)
    with store:
        plan = session.next_plan()
        row = trial_row("P1", plan, ratings=(0, 0, 0), rating_av=3, rt_safety_s=1,
                        rt_av_s=1, outcome="goal", steps=1, started_at=storage.now_iso(),
                        ended_at=storage.now_iso(), min_distance_px=None)
        with pytest.raises(ValueError):
            store.append_trial({**row, "trial": "2"}, {})

        def boom(*a, **k):
            raise OSError("disk full")

        real = storage.csv_line
        storage.csv_line = boom
        try:
            with pytest.raises(OSError):
                store.append_trial(row, {"car": [], "pedestrian": [], "actions": []})
        finally:
            storage.csv_line = real
        assert (tmp_path / "P1" / "trajectories" / "trial_01.json").is_file()
        assert store.rows == []
    with pytest.raises(ValueError):
        trial_row("P1", plan, ratings=(0, 0, 0), rating_av=6, rt_safety_s=1, rt_av_s=1,
                  outcome="goal", steps=1, started_at="", ended_at="", min_distance_px=None)
