"""The Pygame session app under SDL's dummy driver, driven by posted key and mouse events:
it completes a short session and writes the files the analysis reads; bad inputs are one-line
errors before the first page."""

from __future__ import annotations

import argparse
import csv
import json

import pygame
import pytest

from experiment import app as app_mod
from experiment.analysis import load_sessions
from tests.test_simulate import build_zoo


@pytest.fixture(scope="module")
def tiny_zoo(tmp_path_factory):
    return build_zoo(tmp_path_factory.mktemp("zoo"))


def _args(zoo, out, *extra):
    parser = argparse.ArgumentParser()
    app_mod.configure(parser)
    return parser.parse_args(["--zoo", str(zoo), "--out", str(out), *extra])


def key(k, **kw):
    pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=k, mod=0, unicode="", **kw))


def click(pos, app):
    w = app.to_window(pos)
    pygame.event.post(pygame.event.Event(pygame.MOUSEBUTTONDOWN, pos=w, button=1))
    pygame.event.post(pygame.event.Event(pygame.MOUSEBUTTONUP, pos=w, button=1))


class Participant:
    """Answers every page through the event queue, as a person would."""

    def __init__(self, quit_on_trial: int | None = None):
        self.seen: list[str] = []
        self.quit_on_trial = quit_on_trial
        self._last = None

    def __call__(self, app) -> None:
        screen = app.screen
        if screen is self._last and screen.name not in ("trial",):
            return  # already answered this page; wait for it to go
        self._last = screen
        self.seen.append(screen.name)
        if screen.name == "consent":
            key(pygame.K_SPACE)  # not the agree key: must not advance
            key(pygame.K_y)
        elif screen.name in ("instructions", "leadin", "thanks"):
            key(pygame.K_SPACE)
        elif screen.name == "trial":
            if self.seen.count("trial") == 1:
                key(pygame.K_UP)  # hold "up": the pedestrian walks
            if self.quit_on_trial and app.session.completed + 1 == self.quit_on_trial:
                key(pygame.K_ESCAPE)
        elif screen.name == "safety":
            click(screen.slider_point(0, 1.5), app)  # mouse: speed +1.5
            key(pygame.K_RETURN)  # not all touched yet: must not advance
            click(screen.slider_point(1, -1.5), app)  # position -1.5
            key(pygame.K_TAB)  # focus steering (from position)
            key(pygame.K_RIGHT)
            key(pygame.K_RIGHT)  # steering +0.2
            key(pygame.K_RETURN)
        elif screen.name == "av":
            key(pygame.K_4)


def test_a_short_session_runs_to_the_end_and_writes_correct_files(tiny_zoo, tmp_path):
    out = tmp_path / "s"
    args = _args(tiny_zoo, out, "--participant", "P01", "--blocks", "1", "--trials-per-block",
                 "2", "--control-trial", "2", "--max-steps", "40", "--seed", "3")
    driver = Participant()
    code = app_mod.main(args, fps=0, on_frame=driver)
    assert code == 0
    assert driver.seen[:3] == ["consent", "instructions", "leadin"]
    assert driver.seen.count("safety") == 2 and driver.seen[-1] == "thanks"
    folder = out / "P01"
    meta = json.loads((folder / "session.json").read_text())
    assert meta["finished"] and meta["seed"] == 3 and meta["zoo_sha256"]
    with (folder / "trials.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["trial"] for r in rows] == ["1", "2"]
    r = rows[0]
    assert (r["rating_speed"], r["rating_position"], r["rating_steering"]) == \
        ("1.5", "-1.5", "0.2")
    assert r["rating_av"] == "4" and r["model"] == "1.0_1.0_1.0" and r["steps"] == "40"
    assert rows[1]["trial_type"] in ("fixed", "human")
    tr = json.loads((folder / "trajectories" / "trial_01.json").read_text())
    assert len(tr["car"]) == 41 and len(tr["actions"]) == 40
    assert tr["pedestrian"][-1][1] < tr["pedestrian"][0][1]  # walked up with the key held
    ds, problems = load_sessions(out)
    assert problems == [] and len(ds) == 2
    # a finished session is never reopened
    assert app_mod.main(args, fps=0, on_frame=driver) == 2


def test_esc_mid_session_keeps_completed_trials_and_resume_finishes(tiny_zoo, tmp_path):
    out = tmp_path / "s"
    extra = ("--participant", "P02", "--blocks", "1", "--trials-per-block", "3",
             "--control-trial", "0", "--max-steps", "20", "--snapped")
    assert app_mod.main(_args(tiny_zoo, out, *extra), fps=0,
                        on_frame=Participant(quit_on_trial=2)) == 1
    with (out / "P02" / "trials.csv").open() as fh:
        assert [r["trial"] for r in csv.DictReader(fh)] == ["1"]
    assert app_mod.main(_args(tiny_zoo, out, *extra), fps=0, on_frame=Participant()) == 0
    with (out / "P02" / "trials.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["trial"] for r in rows] == ["1", "2", "3"]
    assert (rows[0]["rating_speed"], rows[0]["rating_position"], rows[0]["rating_steering"]) \
        == ("2.0", "-2.0", "2.0")  # snapped: 1.5 → 2, -1.5 → -2, two Right presses → 2
    assert rows[1]["model"] == "3.0_0.33_3.0"  # Eq. 4 of trial 1's (+2, -2, +2)


@pytest.mark.parametrize("extra, message", [
    (("--participant", "../x"), "separator"),
    (("--participant", "a/b"), "separator"),
    (("--participant", ""), "empty"),
    (("--participant", "P1", "--window", "big"), "WxH"),
])
def test_bad_inputs_are_one_line_errors_before_any_page(tiny_zoo, tmp_path, capsys, extra,
                                                        message):
    code = app_mod.main(_args(tiny_zoo, tmp_path / "s", *extra),
                        on_frame=lambda app: pytest.fail("a page was shown"))
    err = capsys.readouterr().err.strip()
    assert code == 2 and message in err and len(err.splitlines()) == 1


def test_missing_zoo_or_a_zoo_lacking_a_variant_is_refused(tmp_path, capsys):
    build_zoo(tmp_path / "holey", drop="fixed")
    for zoo, message in ((tmp_path / "none", "does not exist"), (tmp_path / "holey", "fixed")):
        code = app_mod.main(_args(zoo, tmp_path / "s", "--participant", "P1"),
                            on_frame=lambda app: pytest.fail("a page was shown"))
        err = capsys.readouterr().err.strip()
        assert code == 2 and message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "s" / "P1").exists()


def test_id_dialog_asks_until_the_id_is_valid(tiny_zoo, tmp_path):
    typed = iter(["a/b", "P9"])
    state = {"pending": False, "errors": [], "consent": False}

    def driver(app):
        screen = app.screen
        if screen.name == "id":
            if screen.value == "" and not state["pending"]:
                for ch in next(typed):
                    pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_a,
                                                         mod=0, unicode=ch))
                key(pygame.K_RETURN)
                state["pending"] = True
            elif screen.value and screen.error:
                state["errors"].append(screen.error)
                for _ in range(len(screen.value)):
                    key(pygame.K_BACKSPACE)
                state["pending"] = False
        elif screen.name == "consent":
            state["consent"] = True
            key(pygame.K_ESCAPE)

    code = app_mod.main(_args(tiny_zoo, tmp_path / "s"), fps=0, on_frame=driver)
    assert code == 1 and state["consent"]
    assert state["errors"] and "separator" in state["errors"][0]
    assert not (tmp_path / "s" / "P9").exists()  # quit before any trial: nothing left behind
