"""The command lines: train.py argument errors and help, jaxcross.evaluate on a bad file."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(*args, cwd=ROOT):
    return subprocess.run([sys.executable, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=120)


def test_unknown_preset_exits_2_with_a_clear_message():
    r = _run("train.py", "--quick", "--preset", "nonsense")
    assert r.returncode == 2
    assert "unknown preset 'nonsense'" in r.stderr
    assert "Traceback" not in r.stderr


def test_resume_without_out_exits_2():
    r = _run("train.py", "--resume")
    assert r.returncode == 2
    assert "--resume needs --out" in r.stderr


def test_config_docstrings_appear_in_help():
    r = _run("train.py", "--help")
    assert r.returncode == 0
    text = " ".join(r.stdout.split())
    assert "Master seed: every key of the run derives from it." in text
    assert "--finetune-iterations" in text


def test_evaluate_refuses_a_corrupted_file_in_one_line(tmp_path, shared_data):
    bad = tmp_path / "reference_zoo.safetensors"
    data = bytearray((shared_data / "reference_zoo.safetensors").read_bytes())
    data[len(data) // 2] ^= 0xFF
    bad.write_bytes(bytes(data))
    (tmp_path / "reference_zoo.json").write_bytes((shared_data / "reference_zoo.json").read_bytes())
    r = _run("-m", "jaxcross.evaluate", str(bad), "--episodes", "1")
    assert r.returncode == 2, r.stderr[-2000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), r.stderr


def test_evaluate_the_published_zoo_on_shared_episodes(tmp_path, shared_data):
    """Every published model gets a row; outcomes partition the episodes; a straight drive
    takes at least 174 steps to the goal; the same seed gives the same figures."""
    import json

    from jaxcross.evaluate import evaluate_zoo
    from jaxcross.zoo import load

    out = tmp_path / "theirs.json"
    r = _run("-m", "jaxcross.evaluate", str(shared_data / "reference_zoo.safetensors"),
             "--preset", "paper", "--episodes", "2", "--json", str(out))
    assert r.returncode == 0, r.stderr
    models = json.loads(out.read_text())["models"]
    assert len(models) == 126 and "fixed" in models and "1.0_1.0_1.0" in models
    for m in models.values():
        total = m["goal_rate"] + m["collision_rate"] + m["timeout_rate"]
        assert abs(total - 1.0) < 1e-9
        if m["goal_rate"] > 0:
            assert m["steps_to_goal"] >= 174
    zoo = load(shared_data / "reference_zoo.safetensors")
    again = evaluate_zoo(zoo, "paper", episodes=2, seed=0)
    for key in ("goal_rate", "collision_rate", "timeout_rate", "mean_return", "mean_speed"):
        assert again["fixed"][key] == models["fixed"][key]


def test_selection_score_ranks_reference_collisions_at_the_learners_floor():
    from jaxcross.evaluate import selection_score

    finite = {"mean_return": -120.0, "collision_rate": 0.01, "mean_return_no_collision": -100.0}
    assert selection_score(finite, -4000.0) == -120.0  # paper: the return says it all
    drives = {"mean_return": float("-inf"), "collision_rate": 0.02,
              "mean_return_no_collision": 600.0}
    waits = {"mean_return": -700.0, "collision_rate": 0.0, "mean_return_no_collision": -700.0}
    assert selection_score(drives, -4000.0) == 0.98 * 600.0 + 0.02 * -4000.0
    assert selection_score(drives, -4000.0) > selection_score(waits, -4000.0)
    crashes = {"mean_return": float("-inf"), "collision_rate": 1.0,
               "mean_return_no_collision": float("nan")}
    assert selection_score(crashes, -4000.0) == -4000.0
