"""`python -m experiment replay`: GIF export, bad zoos refused in one line, the human drives."""

from __future__ import annotations

import json
import os

os.environ["SDL_VIDEODRIVER"] = "dummy"
os.environ["SDL_AUDIODRIVER"] = "dummy"

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from PIL import Image  # noqa: E402

from experiment import drives, live  # noqa: E402
from experiment.__main__ import main as cli  # noqa: E402
from experiment.replay import frame_indices  # noqa: E402
from jaxcross import zoo  # noqa: E402
from jaxcross.core.env import KEYBOARD_SPAWN  # noqa: E402
from jaxcross.core.presets import make_params  # noqa: E402

LAYERS = [14, 8, 25]


@pytest.fixture(scope="module")
def tiny_zoo(tmp_path_factory):
    """A one-model zoo with random weights (hidden (8,)), saved the official way."""
    run = tmp_path_factory.mktemp("zoo")
    rng = np.random.default_rng(0)
    weights = {}
    for k, (n_in, n_out) in enumerate(zip(LAYERS[:-1], LAYERS[1:], strict=True)):
        weights[f"layer{k}.weight"] = rng.normal(0, 0.5, (1, n_out, n_in)).astype(np.float32)
        weights[f"layer{k}.bias"] = rng.normal(0, 0.5, (1, n_out)).astype(np.float32)
    network = {"type": "mlp-relu", "activation": "relu", "layers": LAYERS,
               "input_shift": [0.0] * 14, "input_scale": [1 / 640] * 14}
    theta = {"speed": 0, "position": 0, "steering": 0}
    models = [{"name": "1.0_1.0_1.0", "reward": "shaped", "theta": theta,
               "exponents": {k: 1.0 for k in theta}, "training_steps": 0}]
    zoo.save(run, weights, models, network=network, env={"preset": "paper"})
    return run


def test_frame_indices():
    assert frame_indices(5) == [0, 1, 2, 3, 4, 5]
    assert frame_indices(5, 2) == [0, 2, 4, 5]
    assert frame_indices(6, 3) == [0, 3, 6]


def test_save_gif_has_one_frame_per_step(tiny_zoo, tmp_path, capsys):
    gif, traj = tmp_path / "x.gif", tmp_path / "t.json"
    base = ["replay", "--zoo", str(tiny_zoo), "--model", "1.0_1.0_1.0", "--episodes", "2",
            "--seed", "3", "--save", str(gif)]
    assert cli([*base, "--trajectories", str(traj), "--overlay"]) == 0
    episodes = json.loads(traj.read_text())
    want = sum(e["steps"] + 1 for e in episodes)
    assert f"{want} frames" in capsys.readouterr().out
    with Image.open(gif) as im:
        assert im.n_frames == want and im.size == (640, 480)
        im.seek(want - 1)
        last = np.asarray(im.convert("RGB"))
    assert last.reshape(-1, 3).std(0).min() > 10  # a real picture, not a blank frame
    assert all(e["outcome"] in live.OUTCOMES for e in episodes)
    # the same seed gives the same episodes, a subsampled GIF the predicted count
    assert cli([*base, "--every", "4"]) == 0
    with Image.open(gif) as im:
        assert im.n_frames == sum(len(frame_indices(e["steps"], 4)) for e in episodes)


def _refused(capsys, zoo_path, model="1.0_1.0_1.0"):
    code = cli(["replay", "--zoo", str(zoo_path), "--model", model, "--save", "/dev/null/x.gif"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err
    return err


def test_bad_zoos_are_refused_in_one_line(tiny_zoo, tmp_path, capsys):
    assert "does not exist" in _refused(capsys, tmp_path / "missing.safetensors")
    noise = tmp_path / "noise.safetensors"
    noise.write_bytes(np.random.default_rng(1).bytes(4096))
    _refused(capsys, noise)  # random bytes, no manifest beside them
    foreign = tmp_path / "foreign.json"
    foreign.write_text(json.dumps({"hello": "world"}))
    _refused(capsys, foreign)
    _refused(capsys, drives.DEFAULT_PATH)  # a JSON file of ours, but not a zoo

    tampered = tmp_path / "tampered"
    tampered.mkdir()
    for name in ("zoo.safetensors", "manifest.json"):
        (tampered / name).write_bytes((tiny_zoo / name).read_bytes())
    blob = bytearray((tampered / "zoo.safetensors").read_bytes())
    blob[-5] ^= 0x40  # one weight changed, manifest not re-signed
    (tampered / "zoo.safetensors").write_bytes(bytes(blob))
    assert "tampered" in _refused(capsys, tampered)
    (tampered / "zoo.safetensors").write_bytes(np.random.default_rng(2).bytes(len(blob)))
    _refused(capsys, tampered)  # random bytes under a real manifest

    assert "no model named" in _refused(capsys, tiny_zoo, model="9.9_9.9_9.9")


def test_the_published_zoo_loads(shared_data):
    from experiment.replay import _load_models

    [(net, info, observation)] = _load_models(str(shared_data / "reference_zoo.safetensors"),
                                              ["1.0_1.0_1.0"])
    assert info.theta == (0, 0, 0) and net.n_inputs == 14
    # the published models never saw the unused slot's motion numbers
    assert observation == {"observe_motion": False, "observe_car_motion": False}


def test_shipped_human_drives_load_and_head_for_their_goal():
    human = drives.default_human_drives()
    assert len(human) == 10
    assert {d.direction for d in human if d.name.startswith("H_l/")} == {"right_to_left"}
    assert {d.direction for d in human if d.name.startswith("H_r/")} == {"left_to_right"}
    params = make_params("paper")
    goals = 0
    for d in human:
        ep = live.LiveEpisode(params, live.RecordedDriver(d.actions), None, d.colour,
                              d.direction_id, d.seed)
        while not ep.tick()[1]:
            pass
        dx = ep.trajectory.car[-1][0] - ep.trajectory.car[0][0]
        toward = dx if d.direction == "left_to_right" else -dx
        assert toward >= 3 * 100, (d.name, dx)  # made clear progress toward its goal
        goals += ep.trajectory.outcome == "goal"
    assert goals >= 8  # 2 of the study's recordings stop short of the goal


def test_shipped_file_is_the_conversion_of_the_study_data(shared_data):
    converted = drives.convert_study_recordings(shared_data / "human_trajectories.json")
    assert converted == drives.default_human_drives()


def test_replay_of_a_drive_saves_a_gif(tmp_path, capsys):
    gif = tmp_path / "d.gif"
    assert cli(["replay", "--drive", "H_r/traj_1", "--save", str(gif), "--every", "8"]) == 0
    out = capsys.readouterr().out
    with Image.open(gif) as im:
        assert f"{im.n_frames} frames" in out
    assert cli(["replay", "--drive", "no/such_drive", "--save", str(gif)]) == 2
    assert capsys.readouterr().err.startswith("error: no drive named")


def test_drive_files_are_validated(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "jaxcross-drive", "version": 1,
                               "drives": [{"name": "x", "direction": "up", "colour": "red",
                                           "actions": [1]}]}))
    with pytest.raises(drives.DriveError, match="direction"):
        drives.load(bad)
    with pytest.raises(drives.DriveError, match="actions"):
        drives.save(bad, [drives.Drive("x", "left_to_right", "red", (99,))])
    assert "up" in bad.read_text()  # a refused save leaves the file alone


def test_identical_frames_still_count(tmp_path):
    from experiment.video import save_gif

    params = make_params("paper")
    make = lambda: live.LiveEpisode(params, live.RecordedDriver([24] * 9), None, "blue", 0, 0)
    n, trajectories = save_gif(tmp_path / "still.gif", [make])  # ten identical pictures
    with Image.open(tmp_path / "still.gif") as im:
        assert n == im.n_frames == trajectories[0].steps + 1 == 10


# ----------------------------------------------------------------------------- --compare

A, B = "fixed", "3.0_3.0_0.33"


def _published(shared_data) -> str:
    return str(shared_data / "reference_zoo.safetensors")


def _args(*argv):
    import argparse

    from experiment import replay

    parser = argparse.ArgumentParser()
    replay.configure(parser)
    return parser.parse_args(argv)


def _play(episode):
    while not episode.tick()[1]:
        pass
    return episode.trajectory


def _frames(gif) -> list[np.ndarray]:
    out = []
    with Image.open(gif) as im:
        for k in range(im.n_frames):
            im.seek(k)
            out.append(np.asarray(im.convert("RGB")))
    return out


def test_compare_gif_frame_count_width_and_status(shared_data, tmp_path, capsys):
    from experiment.side_by_side import STATUS_RGB, STRIP_H

    gif, traj = tmp_path / "cmp.gif", tmp_path / "cmp.json"
    # seed 1: "fixed" hits the pedestrian at step 73, 3.0_3.0_0.33 reaches its goal at 239
    assert cli(["replay", "--zoo", _published(shared_data), "--compare", A, B, "--seed", "1",
                "--save", str(gif), "--trajectories", str(traj)]) == 0
    a, b = json.loads(traj.read_text())
    assert (a["model"], b["model"]) == (A, B) and a["steps"] != b["steps"]
    assert a["direction"] == b["direction"] and a["colour"] == b["colour"]
    want = max(a["steps"], b["steps"]) + 1  # the single-model GIF holds no extra frames
    assert f"{want} frames" in capsys.readouterr().out
    single = tmp_path / "one.gif"
    assert cli(["replay", "--zoo", _published(shared_data), "--model", A, "--seed", "1",
                "--save", str(single), "--trajectories", str(tmp_path / "one.json")]) == 0
    # the left panel plays exactly the episode a single replay of A plays
    assert {**json.loads((tmp_path / "one.json").read_text())[0], "model": A} == a
    frames = _frames(gif)
    with Image.open(single) as one:
        assert len(frames) == want and frames[0].shape == (one.size[1] + STRIP_H,
                                                           2 * one.size[0], 3)
    w = frames[0].shape[1] // 2
    short = 0 if a["steps"] < b["steps"] else 1
    # the finished panel freezes on its last frame while the other plays on
    panel = lambda f, i: f[STRIP_H:, i * w:(i + 1) * w]  # noqa: E731
    frozen = [panel(f, short) for f in frames[min(a["steps"], b["steps"]):]]
    assert all(np.array_equal(frozen[0], f) for f in frozen[1:])
    assert not np.array_equal(panel(frames[-1], 1 - short), panel(frames[-2], 1 - short))

    def shows(frame, i, outcome):  # the status colour in panel i's part of the label strip
        strip = frame[:STRIP_H, i * w:(i + 1) * w].reshape(-1, 3).astype(int)
        return (np.abs(strip - STATUS_RGB[outcome]).sum(1) < 12).sum() > 20

    last = frames[-1]
    assert shows(last, 0, a["outcome"]) and shows(last, 1, b["outcome"])
    assert not shows(frames[0], 0, a["outcome"])  # no status before the end


def test_compare_with_itself_gives_identical_panels(shared_data, tmp_path, capsys):
    from experiment.side_by_side import STRIP_H

    gif, traj = tmp_path / "self.gif", tmp_path / "self.json"
    assert cli(["replay", "--zoo", _published(shared_data), "--compare", B, B, "--seed", "1",
                "--policy", "softmax", "--every", "3", "--save", str(gif),
                "--trajectories", str(traj)]) == 0
    a, b = json.loads(traj.read_text())
    assert {**a, "model": "-"} == {**b, "model": "-"}  # softmax too: each side its own rng
    frames = _frames(gif)
    w = frames[0].shape[1] // 2
    assert len(frames) == len(frame_indices(a["steps"], 3)) > 20
    for f in frames:
        assert np.array_equal(f[STRIP_H:, :w], f[STRIP_H:, w:])


def test_compare_pedestrian_shares_its_draws(shared_data):
    """Common random numbers: the same spawn and draws in both panels, so a pedestrian that
    ignores the car walks the same path (the paper's, and a random walker that sidesteps)."""
    from experiment.replay import plan
    from experiment.side_by_side import PairEpisode

    for walker in ([], ["--walker", "sidesteps"]):
        args = _args("--zoo", _published(shared_data), "--compare", A, B, "--seed", "1",
                     "--episodes", "3", *walker)
        for make in plan(args):
            pair = make()
            assert isinstance(pair, PairEpisode)
            ta, tb = _play(pair)
            n = min(ta.steps, tb.steps) + 1
            assert ta.ped[:n] == tb.ped[:n] and ta.car != tb.car
    # a pedestrian that reacts to its car still gets the same draws in both panels
    args = _args("--zoo", _published(shared_data), "--compare", A, B, "--walker", "cautious")
    left, right = plan(args)[0]().sides
    assert left.trajectory.ped[0] == right.trajectory.ped[0] == KEYBOARD_SPAWN
    assert np.array_equal(left._draws.random(8), right._draws.random(8))


def test_walker_names_the_random_pedestrian(shared_data, tmp_path, capsys):
    from experiment.replay import plan

    ep = plan(_args("--zoo", _published(shared_data), "--model", A,
                    "--walker", "stays-on-screen"))[0]()
    t = _play(ep)
    assert t.ped[0] == KEYBOARD_SPAWN and None not in t.ped  # a walker, clamped on screen
    paper = _play(plan(_args("--zoo", _published(shared_data), "--model", A))[0]())
    assert paper.ped[0] != t.ped[0]
    zoo_path = _published(shared_data)
    for argv, words in (
        (["--model", A, "--walker", "nobody"], "choose one of paper"),
        (["--model", A, "--walker", "darts", "--pedestrian", "keyboard"], "random pedestrian"),
        (["--compare", A, B, "--model", A], "--compare"),
        (["--compare", A, "9.9_9.9_9.9"], "no model named"),
    ):
        assert cli(["replay", "--zoo", zoo_path, *argv, "--save", str(tmp_path / "x.gif")]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1 and words in err, err
    assert cli(["replay", "--drive", "H_r/traj_1", "--compare", A, B]) == 2
    assert "--compare" in capsys.readouterr().err


def test_compare_plays_in_the_window_loop(shared_data):
    """Live: live.run_window plays the pair as it is, in a window made two panels wide."""
    import pygame

    from experiment.replay import plan
    from experiment.side_by_side import STRIP_H, PairRenderer

    factories = plan(_args("--zoo", _published(shared_data), "--compare", A, B,
                           "--episodes", "2"))
    renderer = PairRenderer()
    seen = []
    size = lambda episode: seen.append(pygame.display.get_surface().get_size())  # noqa: E731
    trajectories = live.run_window(factories, renderer=renderer, max_frames=6, on_done=size)
    assert len(trajectories) == 1 and len(trajectories[0]) == 2
    assert [t.outcome for t in trajectories[0]] == ["aborted", "aborted"]
    assert [t.steps for t in trajectories[0]] == [6, 6]
    assert seen == [renderer.size] == [(1280, 480 + STRIP_H)]
