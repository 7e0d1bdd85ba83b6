"""Issue 12, the trainer's command line: resume with other flags (3), no duplicated metrics
after a kill before a phase's first checkpoint (4), every config field validated up front (6),
one-line refusals for a file as --out and an edited or cut config.json or checkpoint (8),
checkpoints pruned on success (9), a progress bar for the steps after training (10), defaults
in --help (12), packaging (15).

A refusal is checked as the README promises it: one line on stderr, exit status 2, and the
run folder exactly as it was (or not created)."""

from __future__ import annotations

import dataclasses
import gc
import importlib
import json
import math
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

from jaxcross import train as train_cli
from jaxcross.learn import runner, trainer
from jaxcross.learn.config import (
    ADDED,
    QUICK,
    RANGES,
    SETTINGS,
    TrainConfig,
    flag,
    load_config,
    use_all_cores,
)
from jaxcross.train import build_parser, config_from_args, resume_conflicts

ROOT = Path(__file__).resolve().parents[1]


def _train(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "train.py", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


@pytest.fixture
def cli(monkeypatch, capsys):
    """train.py's main in this process (the refusals that need no subprocess of their own):
    returns what a subprocess would, exit status and both streams."""
    monkeypatch.setattr(train_cli, "use_all_cores", lambda: None)  # this process's JAX runs

    def run(*args):
        code = train_cli.main([str(a) for a in args])
        out = capsys.readouterr()
        return subprocess.CompletedProcess(args, code, out.out, out.err)

    return run


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def _refused(result, *needles: str) -> str:
    """The one stderr line of a refusal (exit 2, no traceback), checked to name ``needles``."""
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, result.stderr[-2000:]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr[-2000:]
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def _saved_run(folder: Path, cfg: TrainConfig | None = None) -> Path:
    """A run folder as train.py leaves it before the first checkpoint."""
    folder.mkdir(parents=True, exist_ok=True)
    cfg = cfg or TrainConfig.quick()
    (folder / "config.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=1))
    return folder


# Item 3: --resume with changed flags.

def test_resume_with_other_flags_names_each_flag_and_both_values(tmp_path):
    run = _saved_run(tmp_path / "run")
    before = _snapshot(run)
    r = _train("--resume", "--out", run, "--lr", "0.1", "--hidden", "32", "--preset",
               "reference", "--no-progress")
    line = _refused(r, "--lr 0.1 (run: 0.0005)", "--hidden 32 (run: 64 64)",
                    "--preset reference (run: paper)")
    assert line.rstrip().endswith("another --out")  # the whole message, not cut short
    assert _snapshot(run) == before


def test_resume_conflicts_accept_the_same_flags_and_quick_on_a_quick_run():
    parser = build_parser()
    saved = TrainConfig.quick({"base.lr": 1e-3})
    assert resume_conflicts(parser.parse_args(["--quick", "--lr", "0.001"]), saved) == []
    assert resume_conflicts(parser.parse_args([]), saved) == []
    full = resume_conflicts(parser.parse_args(["--quick"]), TrainConfig())
    assert f"--quick's --base-iterations {QUICK['base.iterations']} (run: 150000)" in full


# Item 4: a kill before a phase's first checkpoint, then --resume.

CFG = trainer.LearnerConfig(envs_per_model=4, buffer_size=256, iterations=160,
                            chunk_iterations=20)
NAMES = ["a", "b"]


def _counting_learner() -> trainer.Learner:
    """A stand-in for the DQN that run_phase drives: each chunk adds 1 to every weight (so a
    resumed phase's result shows where it restarted), with a fixed report; nothing compiles."""
    report = {"episodes": np.ones(2, int), "goal_rate": np.ones(2), "mean_return": np.zeros(2),
              "collision_rate": np.zeros(2)}
    return trainer.Learner(make_chunk=lambda cfg, mesh: lambda m, p: jax.tree.map(
                               lambda x: x + 1, m),
                           take_stats=lambda m: (m, report), nets=lambda m: m["online"])


def _select(online) -> runner.Selection:
    w = np.asarray(online["w"]).sum(axis=1)
    return runner.Selection(w, np.ones(w.shape, bool), {})


def _phase(run_dir: Path, *, resume: bool, stop_after: int | None = None):
    """Every chunk a selection, the starting weights a fallback candidate too."""
    models = {"online": {"w": jnp.zeros((2, 3))}}

    def on_chunk(c):
        if c == stop_after:
            raise KeyboardInterrupt  # killed after this chunk's metrics rows

    chunks = CFG.iterations // CFG.chunk_iterations
    return runner.run_phase("base", models, jnp.zeros((2, 1)), CFG, model_names=NAMES,
                            run_dir=run_dir, checkpoint_every_s=1e9, resume=resume,
                            progress=False, on_chunk=on_chunk, learner=_counting_learner(),
                            select=_select, selections=chunks, start_is_fallback=True)


def _metric_keys(run_dir: Path, log: str = "metrics.jsonl") -> list[tuple]:
    rows = [json.loads(line) for line in (run_dir / log).read_text().splitlines()]
    return [(r["phase"], r["model"], r["chunk"]) for r in rows]


def test_resume_after_a_kill_before_the_first_checkpoint_logs_every_row_once(tmp_path):
    chunks = CFG.iterations // CFG.chunk_iterations
    with pytest.raises(KeyboardInterrupt):
        _phase(tmp_path, resume=False, stop_after=3)
    assert runner.PhaseCheckpoints(tmp_path / "checkpoints" / "base").latest() is None
    assert len(_metric_keys(tmp_path)) == 3 * len(NAMES)
    assert len(_metric_keys(tmp_path, runner.SELECTIONS)) == 4 * len(NAMES)  # chunks 0..3
    trained, kept, _ = _phase(tmp_path, resume=True)
    np.testing.assert_array_equal(np.asarray(trained["online"]["w"]), chunks)  # from scratch
    np.testing.assert_array_equal(np.asarray(kept["w"]), chunks)  # the best: the last
    keys = _metric_keys(tmp_path)
    assert len(keys) == len(set(keys)) == chunks * len(NAMES)
    selected = _metric_keys(tmp_path, runner.SELECTIONS)  # the start's selection once too
    assert len(selected) == len(set(selected)) == (chunks + 1) * len(NAMES)
    assert not (tmp_path / "metrics.jsonl.tmp").exists()


# Item 6: every field validated before anything is written.

def test_a_bad_value_is_refused_in_one_line_and_nothing_is_written(tmp_path):
    out = tmp_path / "run"
    _refused(_train("--quick", "--out", out, "--hidden", "0"), "hidden", "got 0")
    assert not out.exists()


@pytest.mark.parametrize("flags, field, value", [
    (["--lr", "-1"], "base.lr (--lr)", "-1.0"),
    (["--hidden", "64", "-3"], "hidden", "64 -3"),
    (["--base-iterations", "-5"], "base.iterations (--base-iterations)", "-5"),
    (["--finetune-iterations", "0"], "finetune.iterations", "0"),
    (["--gamma", "1.5"], "gamma", "1.5"),
    (["--gamma", "0"], "gamma", "0.0"),
    (["--tau", "nan"], "tau", "nan"),
    (["--epsilon-end", "-0.1"], "epsilon_end", "-0.1"),
    (["--buffer-size", "1000"], "buffer_size", "1000"),
    (["--seed", "-1"], "seed", "-1"),
    (["--walker-weights", "sidesteps:many"], "walker_weights", "'many'"),
    (["--finetune-successor", "true", "--finetune-action-gap", "0.5"],
     "finetune.successor and finetune.action_gap", "set one of them"),
])
def test_each_bad_value_is_named_with_its_field(tmp_path, cli, flags, field, value):
    out = tmp_path / "run"
    _refused(cli("--quick", "--out", out, *flags), field, value)
    assert not out.exists()


def test_every_numeric_field_has_a_range_that_refuses_something():
    numeric = [path for path, setting in SETTINGS.items()
               if setting.type in ("int", "float", "tuple[int, ...]")]
    assert sorted(numeric) == sorted(RANGES)  # a new field must say what values it takes
    candidates = [-1, 0, 1.5, 2**31, math.nan]
    for name in numeric:
        refused = 0
        for value in candidates:
            if name == "hidden":
                value = (value,) if isinstance(value, int) else (1, -1)
            try:
                TrainConfig().replaced({name: value})
            except ValueError as err:
                assert name in str(err), err
                refused += 1
        assert refused, name


def test_wrong_types_are_refused_with_the_field_name():
    for name, value in (("base.lr", "fast"), ("double_dqn", 1), ("base.envs", 2.5),
                        ("hidden", [64, "x"])):
        with pytest.raises(ValueError, match=f"^{re.escape(name)} (.* )?must be"):
            TrainConfig().replaced({name: value})


FLAT_FLAGS = (  # the command line before the phases were nested, which must keep working
    "preset pedestrian observe-motion seed seeds-per-variant hidden base-iterations base-envs "
    "base-batch base-updates finetune-iterations finetune-groups finetune-fixed-share "
    "finetune-envs finetune-batch finetune-updates finetune-warmup buffer-size gamma lr lr-end "
    "finetune-lr finetune-lr-end max-grad-norm double-dqn tau target-update-period n-step "
    "base-max-hold finetune-max-hold softmax-exploration epsilon-end finetune-epsilon "
    "reward-scale select-episodes selections eval-episodes suite-episodes chunk-iterations "
    "checkpoint-every-s").split()


def test_every_setting_has_one_flag_and_the_flat_flags_all_remain():
    flags = [flag(path) for path in SETTINGS]
    assert len(set(flags)) == len(flags)
    assert sorted(flags) == sorted([*(f"--{name}" for name in FLAT_FLAGS),
                                    *(flag(path) for path in ADDED)])
    args = build_parser().parse_args(["--finetune-groups", "3", "--lr", "0.01", "--hidden", "8"])
    cfg = config_from_args(args)
    assert (cfg.finetune.groups, cfg.base.lr, cfg.hidden) == (3, 0.01, (8,))
    assert cfg.finetune.lr == TrainConfig().finetune.lr  # --lr is phase 1's alone


def test_a_config_json_written_before_the_phases_were_nested_still_resumes(tmp_path):
    cfg = TrainConfig.quick({"finetune.groups": 3, "base.lr": 1e-3, "seed": 5})
    flat = {flag(path)[2:].replace("-", "_"): cfg.value(path) for path in SETTINGS}
    (tmp_path / "config.json").write_text(json.dumps(flat))
    assert load_config(tmp_path / "config.json") == cfg
    (tmp_path / "config.json").write_text(json.dumps(dataclasses.asdict(cfg)))
    assert load_config(tmp_path / "config.json") == cfg  # and today's nested form


def test_a_config_json_saved_before_a_setting_was_added_loads_with_its_old_behaviour(tmp_path):
    """A run saved before the ADDED settings (advantage learning, exploring starts, weight
    averaging) trained without them; it still loads (and resumes) as that, in the nested and
    in the flat form, while a value out of range is refused."""
    cfg = TrainConfig.quick({"seed": 4})
    data = dataclasses.asdict(cfg)
    for path in ADDED:
        phase, _, name = path.rpartition(".")
        del (data[phase] if phase else data)[name]
    (tmp_path / "config.json").write_text(json.dumps(data))
    assert load_config(tmp_path / "config.json") == cfg.replaced(ADDED)
    flat = {flag(path)[2:].replace("-", "_"): cfg.value(path) for path in SETTINGS
            if path not in ADDED}
    (tmp_path / "config.json").write_text(json.dumps(flat))
    assert load_config(tmp_path / "config.json") == cfg.replaced(ADDED)
    with pytest.raises(ValueError, match=r"^finetune\.action_gap \(--finetune-action-gap\) "
                                         r"must be in \[0, 1\), got 1"):
        TrainConfig().replaced({"finetune.action_gap": 1.0})
    args = build_parser().parse_args(["--finetune-action-gap", "0.5"])
    assert config_from_args(args).finetune_learner.action_gap == 0.5


def test_a_config_json_with_an_unknown_or_missing_setting_is_named(tmp_path):
    data = dataclasses.asdict(TrainConfig())
    data["finetune"]["heads"] = 4
    del data["base"]["batch"]
    (tmp_path / "config.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"unknown: finetune\.heads; missing: base\.batch"):
        load_config(tmp_path / "config.json")


# Item 8: one-line refusals for --out and for edited or cut files on --resume.

def test_out_pointing_at_a_file_is_refused_in_one_line(tmp_path):
    target = tmp_path / "notes.txt"
    target.write_text("mine")
    _refused(_train("--quick", "--out", target), str(target), "is a file")
    assert target.read_text() == "mine"


def test_out_inside_a_file_is_refused_in_one_line(tmp_path, cli):
    target = tmp_path / "notes.txt"
    target.write_text("mine")
    _refused(cli("--quick", "--out", target / "run"), str(target / "run"), "cannot write")
    assert target.read_text() == "mine"


def test_out_that_is_a_non_empty_folder_without_a_run_is_refused(tmp_path, cli):
    (tmp_path / "data.csv").write_text("1,2\n")
    _refused(cli("--quick", "--out", tmp_path), "not empty")
    assert _snapshot(tmp_path) == {"data.csv": b"1,2\n"}


@pytest.mark.parametrize("edit, needle", [
    (lambda text: text[: len(text) // 2], "unreadable"),
    (lambda text: text.replace('"lr": 0.0005', '"lr": "fast"'), "base.lr (--lr) must be"),
    (lambda text: text.replace('"gamma": 0.995', '"gamma": 7'), "gamma must be in (0, 1]"),
    (lambda text: text.replace('"seed": 0', '"sead": 0'), "unknown: sead; missing: seed"),
    (lambda text: "[1, 2]", "holds no configuration"),
])
def test_an_edited_or_cut_config_json_is_refused_on_resume(tmp_path, cli, edit, needle):
    run = _saved_run(tmp_path / "run")
    config = run / "config.json"
    config.write_text(edit(config.read_text()))
    before = _snapshot(run)
    _refused(cli("--resume", "--out", run), "config.json", needle)
    assert _snapshot(run) == before


def _saved_checkpoint(folder: Path):
    tree = {"w": jnp.arange(12.0).reshape(3, 4), "key": jax.random.split(jax.random.key(0), 3),
            "best": np.full(3, -np.inf, np.float32)}
    ckpt = runner.PhaseCheckpoints(folder)
    ckpt.save(1, tree)
    return ckpt, tree


def test_a_checkpoint_restores_what_was_saved(tmp_path):
    ckpt, tree = _saved_checkpoint(tmp_path / "base")
    assert runner.PhaseCheckpoints(tmp_path / "base").latest() == 1
    loaded = ckpt.restore(1, tree)
    np.testing.assert_array_equal(loaded["w"], tree["w"])
    np.testing.assert_array_equal(jax.random.key_data(loaded["key"]),
                                  jax.random.key_data(tree["key"]))
    assert isinstance(loaded["best"], np.ndarray) and np.all(loaded["best"] == -np.inf)


def test_a_cut_or_foreign_checkpoint_is_refused_in_one_line(tmp_path):
    ckpt, tree = _saved_checkpoint(tmp_path / "base")
    other = {**tree, "w": jnp.zeros((3, 5))}
    with pytest.raises(runner.CheckpointError, match=r"float32\[3, 4\] for \['w'\], expected "
                                                     r"float32\[3, 5\]"):
        ckpt.restore(1, other)
    with pytest.raises(runner.CheckpointError, match="nothing for"):
        ckpt.restore(1, {**tree, "extra": jnp.zeros(2)})
    for data in (tmp_path / "base" / "1").rglob("*"):  # every array file cut short
        if data.is_file() and data.parent.name == "d":
            data.write_bytes(data.read_bytes()[:5])
    with pytest.raises(runner.CheckpointError, match="unreadable"):
        ckpt.restore(1, tree)
    gc.collect()  # orbax's failed reads leave asyncio tasks to log here, not in a later test
    (tmp_path / "base" / "1" / "default" / "_METADATA").write_text("not a checkpoint")
    with pytest.raises(runner.CheckpointError, match="unreadable"):
        runner.PhaseCheckpoints(tmp_path / "base").restore(1, tree)


def test_a_checkpoint_error_during_the_run_is_one_line_from_train_py(tmp_path, cli,
                                                                    monkeypatch):
    from jaxcross.learn import pipeline

    folder = tmp_path / "ckpt" / "base"
    ckpt, tree = _saved_checkpoint(folder)
    (folder / "1" / "default" / "_METADATA").write_text("{")

    def resume_from_a_cut_checkpoint(cfg, run_dir, **kwargs):
        ckpt.restore(1, tree)

    monkeypatch.setattr(pipeline, "train_zoo", resume_from_a_cut_checkpoint)
    _refused(cli("--quick", "--out", tmp_path / "run", "--no-progress"), str(folder),
             "unreadable")


# Item 9: checkpoints pruned when the run succeeds.

def _fake_train_zoo(cfg, run_dir, *, resume=False, progress=True, figures=None):
    """What train_zoo leaves behind, without training: two phase checkpoints and the zoo."""
    for phase in ("base", "finetune"):
        step = run_dir / "checkpoints" / phase / "1"
        step.mkdir(parents=True)
        (step / "shard").write_bytes(b"x" * 2**20)
    (run_dir / "manifest.json").write_text("{}")
    return ["summary line"]


def test_success_prunes_checkpoints_unless_asked_to_keep_them(tmp_path, monkeypatch, cli):
    from jaxcross.learn import pipeline

    monkeypatch.setattr(pipeline, "train_zoo", _fake_train_zoo)
    pruned, kept = tmp_path / "pruned", tmp_path / "kept"
    r = cli("--quick", "--out", pruned, "--no-progress")
    assert r.returncode == 0 and "checkpoints removed (2 MiB" in r.stdout
    assert not (pruned / "checkpoints").exists()
    assert (pruned / "manifest.json").exists() and (pruned / "config.json").exists()
    assert cli("--quick", "--out", kept, "--keep-checkpoints", "--no-progress").returncode == 0
    assert len(list((kept / "checkpoints").iterdir())) == 2
    # A finished, pruned run has nothing to resume (it would silently retrain from scratch).
    _refused(cli("--resume", "--out", pruned), "finished run")


def test_readme_says_how_much_disk_a_run_needs():
    text = " ".join((ROOT / "README.md").read_text().split())
    assert "--keep-checkpoints" in text
    assert "MiB of checkpoints" in text


# Item 10: progress for the steps after training.

def test_stages_bar_names_each_step_and_counts_them(capsys):
    stages = runner.Stages(3)
    for name in ("evaluation", "export", "figures"):
        stages.step(name)
    stages.close()
    err = capsys.readouterr().err
    for name in ("finish: evaluation", "finish: export", "finish: figures"):
        assert name in err
    assert "3/3" in err and "2/3" in err
    quiet = runner.Stages(2, progress=False)
    quiet.step("evaluation")
    quiet.close()
    assert capsys.readouterr().err == ""


# Item 12: --help shows defaults.

def test_help_shows_each_default_and_the_quick_budget():
    r = _train("--help")
    assert r.returncode == 0, r.stderr
    text = " ".join(r.stdout.split())
    assert "(default: 150000; --quick: 3000)" in text
    assert "(default: 0.0005)" in text
    assert "(default: 64 64)" in text
    assert "(default: true)" in text
    assert text.count("(default: ") >= len(dataclasses.fields(TrainConfig))


# Item 15: packaging.

def test_the_trainer_runs_as_a_module_of_the_package():
    r = subprocess.run([sys.executable, "-m", "jaxcross.train", "--help"], cwd=ROOT.parent,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "--keep-checkpoints" in r.stdout


def test_console_scripts_point_at_callables():
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert set(scripts) == {"jaxcross-train", "jaxcross-evaluate", "jaxcross-experiment"}
    for target in scripts.values():
        module, _, name = target.partition(":")
        assert callable(getattr(importlib.import_module(module), name)), target


def test_license_and_citation():
    license_text = (ROOT / "LICENSE").read_text()
    assert license_text.startswith("MIT License")
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"] == "MIT" and project["license-files"] == ["LICENSE"]
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0" and cff["license"] == "MIT"
    study = cff["preferred-citation"]
    assert study["type"] == "article" and study["year"] == 2024
    assert study["title"].startswith("Assimilating human feedback")
    assert [a["family-names"] for a in study["authors"]] == ["Fox", "Ludvig"]
    assert study["doi"] == "10.1007/s10458-024-09659-4"


def test_use_all_cores_gives_a_device_per_core_on_one_thread_each_and_keeps_explicit_flags(
        monkeypatch):
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.setattr("os.cpu_count", lambda: 4)
    use_all_cores()
    assert sorted(os.environ["XLA_FLAGS"].split()) == [
        "--xla_cpu_multi_thread_eigen=false", "--xla_force_host_platform_device_count=4"]
    explicit = "--xla_force_host_platform_device_count=1 --xla_cpu_multi_thread_eigen=true"
    monkeypatch.setenv("XLA_FLAGS", explicit)
    use_all_cores()
    assert os.environ["XLA_FLAGS"] == explicit
