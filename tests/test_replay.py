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
from jaxcross.presets import make_params  # noqa: E402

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
    from experiment.replay import _load_model

    net, info = _load_model(str(shared_data / "reference_zoo.safetensors"), "1.0_1.0_1.0")
    assert info.theta == (0, 0, 0) and net.n_inputs == 14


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
    from experiment.replay import save_gif

    params = make_params("paper")
    make = lambda: live.LiveEpisode(params, live.RecordedDriver([24] * 9), None, "blue", 0, 0)
    n, trajectories = save_gif(tmp_path / "still.gif", [make])  # ten identical pictures
    with Image.open(tmp_path / "still.gif") as im:
        assert n == im.n_frames == trajectories[0].steps + 1 == 10
