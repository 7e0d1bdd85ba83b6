"""The live loop: keyboard pedestrian from posted events, exact replay of a recorded drive."""

from __future__ import annotations

import os

os.environ["SDL_VIDEODRIVER"] = "dummy"
os.environ["SDL_AUDIODRIVER"] = "dummy"

import numpy as np  # noqa: E402
import pygame  # noqa: E402
import pytest  # noqa: E402

from experiment import drives, live, record_drive  # noqa: E402
from jaxcross.core.env import KEYBOARD_SPAWN  # noqa: E402
from jaxcross.core.presets import make_params  # noqa: E402

PARAMS = make_params("paper")


@pytest.fixture(scope="module", autouse=True)
def display():
    pygame.display.init()
    pygame.display.set_mode((64, 48))
    live.warm_up(PARAMS)
    yield
    pygame.display.quit()


def post(kind, key):
    pygame.event.post(pygame.event.Event(kind, key=key, mod=0, unicode="", scancode=0))


def still_car(n=400):
    return live.RecordedDriver([24] * n)


def test_posted_keys_move_the_pedestrian_2px_per_key_and_add_up():
    pygame.event.clear()
    keys = live.KeyState()
    ep = live.LiveEpisode(PARAMS, still_car(), "keyboard", "red", 0, seed=1)
    start = np.array(KEYBOARD_SPAWN)
    assert ep.trajectory.ped[0] == tuple(start)

    def frame():
        keys.handle(pygame.event.get())
        ep.tick(keys.held)
        return np.array(ep.trajectory.ped[-1]) - np.array(ep.trajectory.ped[-2])

    post(pygame.KEYDOWN, pygame.K_RIGHT)
    assert frame().tolist() == [2, 0]
    assert frame().tolist() == [2, 0]  # held: moves every frame
    post(pygame.KEYDOWN, pygame.K_d)  # a second key on the same axis adds up
    assert frame().tolist() == [4, 0]
    post(pygame.KEYDOWN, pygame.K_w)  # and another axis gives the diagonal
    assert frame().tolist() == [4, -2]
    post(pygame.KEYUP, pygame.K_RIGHT)
    post(pygame.KEYUP, pygame.K_d)
    assert frame().tolist() == [0, -2]
    post(pygame.KEYDOWN, pygame.K_s)  # opposite keys cancel
    assert frame().tolist() == [0, 0]
    post(pygame.KEYUP, pygame.K_w)
    post(pygame.KEYUP, pygame.K_s)
    assert frame().tolist() == [0, 0]
    assert ep.trajectory.ped_moves[:3] == [(2.0, 0.0), (2.0, 0.0), (4.0, 0.0)]
    assert not keys.quit
    post(pygame.KEYDOWN, pygame.K_ESCAPE)
    keys.handle(pygame.event.get())
    assert keys.quit


def test_keyboard_pedestrian_is_clamped_to_the_screen():
    ep = live.LiveEpisode(PARAMS, still_car(), "keyboard", "blue", 0, seed=0)
    for _ in range(250):
        ep.tick({pygame.K_DOWN, pygame.K_s, pygame.K_RIGHT})
    assert ep.trajectory.ped[-1] == (640 - 16, 480 - 25)
    assert not ep.done  # the pedestrian never leaves, so it is never removed


def test_random_pedestrian_is_seeded_and_compiles_once():
    """Same seed, same pedestrian; other presets, θ and directions reuse the compilation (the
    cache is counted after a first episode, as other tests in this process may have filled it
    with other shapes already)."""
    runs = []
    compiled = None
    for _ in range(2):
        ep = live.LiveEpisode(PARAMS, still_car(30), "random", "blue", 1, seed=5)
        while not ep.tick()[1]:
            pass
        runs.append(ep.trajectory)
        if compiled is None:
            compiled = [fn._cache_size() for fn in (live.STEP_RANDOM, live.STEP_MOVED, live.RESET)]
    assert runs[0].ped == runs[1].ped and runs[0].outcome == "end_of_drive"
    other = live.LiveEpisode(make_params("reference", (1, 0, -1)), still_car(3), "random",
                             "blue", 0, seed=6)
    while not other.tick()[1]:
        pass
    assert runs[0].ped[1:] != other.trajectory.ped[1:]
    after = [fn._cache_size() for fn in (live.STEP_RANDOM, live.STEP_MOVED, live.RESET)]
    assert after == compiled  # presets, θ and directions share one compilation


def _drive_with_keys(ped, seed, n=120):
    """A keyboard-driven car (and pedestrian), keys changing over time, via posted events."""
    pygame.event.clear()
    keys = live.KeyState()
    ep = live.LiveEpisode(PARAMS, live.KeyboardDriver(), ped, "green", 0, seed,
                          ped_keys=live.IJKL)
    script = {5: [(pygame.KEYDOWN, pygame.K_RIGHT)], 30: [(pygame.KEYDOWN, pygame.K_UP)],
              45: [(pygame.KEYUP, pygame.K_UP), (pygame.KEYDOWN, pygame.K_i)],
              60: [(pygame.KEYDOWN, pygame.K_s), (pygame.KEYDOWN, pygame.K_l)],
              80: [(pygame.KEYUP, pygame.K_s), (pygame.KEYUP, pygame.K_RIGHT)],
              90: [(pygame.KEYDOWN, pygame.K_d)]}
    for t in range(n):
        for kind, key in script.get(t, ()):
            post(kind, key)
        keys.handle(pygame.event.get())
        if ep.tick(keys.held)[1]:
            break
    if not ep.done:
        ep._finish("timeout")  # cut here for the test; recorded as a finished drive
    return ep


@pytest.mark.parametrize("ped", ["random", "keyboard"])
def test_a_recorded_drive_replays_exactly(tmp_path, ped):
    ep = _drive_with_keys(ped, seed=11)
    tr = ep.trajectory
    assert 24 in tr.actions and 22 in tr.actions and 21 in tr.actions  # still, right, up-right
    assert tr.car[31][0] - tr.car[30][0] == 3  # 3 px per held key
    out = tmp_path / "drives.json"
    drives.append(out, drives.Drive("keep_me", "left_to_right", "blue", (24, 24)))
    drive = record_drive.drive_from_episode(ep, name="d", preset="paper")
    drives.append(out, drive)
    loaded = drives.load(out)
    assert [d.name for d in loaded] == ["keep_me", "d"]  # appended, the other drive kept
    again = loaded[1]
    assert again.actions == tuple(tr.actions) and again.direction == "left_to_right"
    replay_ped = list(again.pedestrian_moves) if ped == "keyboard" else "random"
    rep = live.LiveEpisode(PARAMS, live.RecordedDriver(again.actions), replay_ped,
                           again.colour, again.direction_id, again.seed)
    while not rep.tick()[1]:
        pass
    assert rep.trajectory.car == tr.car
    assert rep.trajectory.ped == tr.ped
    assert rep.trajectory.actions == tr.actions


def test_run_window_plays_headless_and_stops_on_escape():
    eps = [live.LiveEpisode(PARAMS, still_car(5), None, "white", 1, seed=0) for _ in range(3)]
    got = live.run_window(eps, fps=1000, hold_frames=2)
    assert [t.outcome for t in got] == ["end_of_drive"] * 3
    assert got[0].ped == [None] * 6
    pygame.display.init()
    post(pygame.KEYDOWN, pygame.K_ESCAPE)
    got = live.run_window([live.LiveEpisode(PARAMS, still_car(), "random", "white", 1)],
                          fps=1000)
    assert [t.outcome for t in got] == ["aborted"]
    pygame.display.init()


def test_record_drive_command_appends_a_drive(tmp_path):
    import argparse

    out = tmp_path / "mine.json"
    drives.append(out, drives.Drive("other", "right_to_left", "red", (18,)))
    parser = argparse.ArgumentParser()
    record_drive.configure(parser)
    args = parser.parse_args(["--out", str(out), "--direction", "right", "--drives", "1",
                              "--seed", "3", "--fps", "2000"])
    pygame.display.init()
    pygame.event.clear()
    post(pygame.KEYDOWN, pygame.K_RIGHT)  # held for the whole drive: straight to the goal
    assert record_drive.main(args) == 0
    pygame.display.init()
    saved = drives.load(out)
    assert [d.name for d in saved] == ["other", "drive_3"]
    assert saved[1].outcome in ("goal", "collision") and set(saved[1].actions) <= {22, 24}
    bad = tmp_path / "notes.json"
    bad.write_text("my notes")
    args = parser.parse_args(["--out", str(bad)])
    assert record_drive.main(args) == 2
    assert bad.read_text() == "my notes"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine.json", "notes.json"]
