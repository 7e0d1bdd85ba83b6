"""Simulated participants end to end: the batched episodes equal the live loop's and the env's
own walker's, the files are the analysis's contract, resume is exact, the CLI refuses bad zoos in
one line."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from experiment.__main__ import main as experiment_main
from experiment.analysis import load_sessions
from experiment.batch import BatchRunner
from experiment.design import SessionConfig
from experiment.drives import default_human_drives
from experiment.raters import Behaviour, Walker, make_raters, min_distance_px
from experiment.session import TrialPlan, env_params
from experiment.simulate import simulate
from jaxcross import zoo as zoo_mod
from jaxcross.core.presets import variant_grid
from jaxcross.core.types import WALKER_FIELDS

SMALL = dict(blocks=2, trials_per_block=5, control_trial=3, max_steps=120)


def build_zoo(run_dir: Path, seed: int = 0, drop: str | None = None) -> Path:
    """A tiny random zoo (14→8→25) with all 126 names: fixed + the 125 θ variants."""
    rng = np.random.default_rng(seed)
    models = [{"name": "fixed", "reward": "fixed", "theta": None, "exponents": None}]
    for v in variant_grid():
        models.append({"name": zoo_mod.theta_name(v.theta), "reward": "shaped",
                       "theta": dict(zip(("speed", "position", "steering"), v.theta,
                                         strict=True)),
                       "exponents": dict(zip(("speed", "position", "steering"), v.exponents,
                                             strict=True))})
    models = [m for m in models if m["name"] != drop]
    n = len(models)
    layers = [14, 8, 25]
    weights = {}
    for k, (a, b) in enumerate(zip(layers[:-1], layers[1:], strict=True)):
        weights[f"layer{k}.weight"] = rng.normal(0, 0.3, (n, b, a)).astype(np.float32)
        weights[f"layer{k}.bias"] = rng.normal(0, 0.3, (n, b)).astype(np.float32)
    network = {"type": "mlp-relu", "layers": layers, "activation": "relu",
               "input_shift": [300.0] * 14, "input_scale": [1 / 300] * 14}
    zoo_mod.save(run_dir, weights, models, network=network, env={"preset": "paper"})
    return run_dir


@pytest.fixture(scope="module")
def tiny_zoo(tmp_path_factory) -> Path:
    return build_zoo(tmp_path_factory.mktemp("zoo"))


# A busy walker: every behaviour of the env's walker at once, so a short trial exercises them.
BUSY = Walker(delay=7, duty=0.7, pause_rate=0.03, pause_steps=6, side_rate=0.04,
              back_rate=0.03, caution=150, kerb_wait=9)
PLANS = [
    TrialPlan(1, 1, 1, "adaptive", "1.0_1.0_1.0", (0, 0, 0), "left_to_right", "red"),
    TrialPlan(1, 2, 2, "adaptive", "3.0_0.5_1.0", (2, -1, 0), "right_to_left", "blue"),
    TrialPlan(1, 3, 3, "fixed", "fixed", None, "right_to_left", "red"),
    TrialPlan(1, 4, 4, "human", "human:H_l/traj_0", None, "right_to_left", "red",
              drive="H_l/traj_0"),
    TrialPlan(1, 5, 5, "human", "human:H_r/traj_2", None, "left_to_right", "red",
              drive="H_r/traj_2"),
    TrialPlan(1, 6, 6, "adaptive", "0.33_2.0_0.5", (-2, 1, -1), "left_to_right", "blue"),
]


def simulated_raters(n: int):
    """Raters of ``make_raters`` and, last, one walking the busy walker."""
    raters = make_raters(n - 1, seed=3)
    return raters + [dataclasses.replace(raters[0], participant="BUSY", index=n - 1,
                                         walker=BUSY)]


@pytest.fixture(scope="module")
def batched(tiny_zoo):
    """One batch of ``PLANS``: (zoo, runner, raters, per-row draws, trajectories)."""
    zoo = zoo_mod.load(tiny_zoo)
    runner = BatchRunner(zoo, "paper", None, default_human_drives())
    raters = simulated_raters(len(PLANS))
    draws = np.stack([r.walk_draws(1, runner.horizon) for r in raters])
    styles = np.stack([r.walker.vector() for r in raters])
    return zoo, runner, raters, draws, runner.run(PLANS, styles, draws)


def test_walker_is_the_envs_walker_style():
    w = make_raters(1, seed=0)[0].walker
    assert tuple(w.style()) == WALKER_FIELDS
    assert w.vector().tolist() == [np.float32(w.style()[f]) for f in WALKER_FIELDS]
    params = w.params()
    assert int(params.ped_model) == 2 and bool(params.ped_clamp)
    for row in (*np.asarray(params.walker_low), *np.asarray(params.walker_high)):
        assert row.tolist() == w.vector().tolist()  # every mixture component is this walker
    r = make_raters(2, seed=0)[1]
    a = r.walk_draws(4, 50)
    assert a.shape == (50, 4) and a.dtype == np.float32 and (0 <= a).all() and (a < 1).all()
    assert np.array_equal(a, r.walk_draws(4, 50))  # seeded: a resumed session draws the same
    assert np.array_equal(a[:20], r.walk_draws(4, 20))  # … whatever the horizon
    assert not np.array_equal(a, r.walk_draws(5, 50))


def test_simulated_walker_is_the_envs_walker(batched):
    """The simulated participants' walker and the env's model produce the same pedestrian path
    for the same parameters and draws (and the car the same path for the same actions)."""
    import jax

    from jaxcross.core import env
    from jaxcross.core.types import WALKER_PED

    _, _, raters, draws, got = batched
    step = jax.jit(env.step_with_draws)
    config = SessionConfig()
    moved = False
    for plan, r, dr, out in zip(PLANS, raters, draws, got, strict=True):
        params = r.walker.params(env_params(config, plan))  # jaxcross.core.presets.walker_params
        state = env.initial_state(plan.direction_index, env.KEYBOARD_SPAWN, params,
                                  kind=WALKER_PED, walker=r.walker.vector())
        ped, car = [list(env.KEYBOARD_SPAWN)], [np.asarray(state.car).tolist()]
        for t, action in enumerate(out["actions"]):
            obs, state, _, term, trunc, info = step(state, np.int32(action), dr[t], params)
            f = np.asarray(obs.features)
            ped.append(f[8:10].tolist() if f[10] > 0 else None)
            car.append(f[:2].tolist())
            assert int(info["action"]) == action
        assert out["pedestrian"] == ped and out["car"] == car
        if out["end"] != "end_of_drive":
            assert bool(term | trunc)
        xs = [p[0] for p in ped if p is not None]
        moved |= len(set(xs)) > 1  # a sidestep happened somewhere
    assert moved


def test_batched_episodes_equal_the_live_loop(batched):
    """The batch's cars equal the live loop's, the pedestrian scripted as the batch walked it."""
    from experiment import live

    zoo, _, _, _, got = batched
    drives = default_human_drives()
    config = SessionConfig()
    for plan, out in zip(PLANS, got, strict=True):
        if plan.trial_type == "human":
            policy = live.RecordedDriver(next(d for d in drives if d.name == plan.drive).actions)
        else:
            policy = live.ModelDriver(zoo.model(plan.model))
        path = np.asarray(out["pedestrian"], float)  # the walker clamps: never None
        ep = live.LiveEpisode(env_params(config, plan), policy,
                              ped_control=[tuple(m) for m in np.diff(path, axis=0)],
                              direction=plan.direction)
        while not ep.done:
            ep.tick()
        tr = ep.trajectory
        assert out["steps"] == tr.steps and out["actions"] == tr.actions
        assert out["car"] == [list(c) for c in tr.car]
        assert out["pedestrian"] == [None if p is None else list(p) for p in tr.ped]
        assert out["end"] == tr.outcome


def test_simulated_sessions_are_valid_analysis_input_and_follow_algorithm_1(tiny_zoo, tmp_path):
    out = tmp_path / "sessions"
    summary = simulate(tiny_zoo, out, 3, seed=5, config_kw=SMALL, log=lambda s: None)
    assert summary["ran"] == 3 and summary["blocks_compared"] == 6
    ds, problems = load_sessions(out)
    assert problems == [] and len(ds) == 3 * 10
    assert ds.participants == ("SIM001", "SIM002", "SIM003")
    for pid in ds.participants:
        folder = out / pid
        meta = json.loads((folder / "session.json").read_text())
        assert meta["finished"] and meta["simulated"] and meta["config"]["max_steps"] == 120
        rows = [i for i in range(len(ds)) if ds["participant"][i] == pid]
        theta = (0, 0, 0)
        for i in rows:
            if ds["trial_in_block"][i] == 1:
                theta = (0, 0, 0)
            if ds["trial_type"][i] == "adaptive":
                assert tuple(int(ds[f"theta_{a}"][i]) for a in ("speed", "position",
                                                               "steering")) == theta
                theta = tuple(int(np.sign(r) * (2 if abs(r) >= 1.8 else 1 if abs(r) >= 0.6
                                                else 0))
                              for r in (ds[f"rating_{a}"][i] for a in ("speed", "position",
                                                                        "steering")))
            else:
                assert ds["trial_in_block"][i] == 3
        tr = json.loads((folder / "trajectories" / "trial_01.json").read_text())
        assert set(tr) >= {"car", "pedestrian", "actions"}
        assert len(tr["car"]) == len(tr["actions"]) + 1 == int(ds["steps"][rows[0]]) + 1
        assert abs(min_distance_px(tr["car"], tr["pedestrian"]) - ds["min_distance_px"][rows[0]]
                   ) < 0.01
    hidden = json.loads((out / "_simulated_raters.json").read_text())
    assert len(hidden["raters"]) == 3 and len(hidden["raters"][0]["preferred_theta"]) == 3


def test_rerun_resumes_partial_sessions_exactly_and_skips_finished(tiny_zoo, tmp_path):
    quiet = dict(config_kw=SMALL, log=lambda s: None, calibrate=False)
    simulate(tiny_zoo, tmp_path / "a", 2, seed=9, **quiet)
    simulate(tiny_zoo, tmp_path / "b", 2, seed=9, **quiet)
    # cut SIM002 of b back to 4 trials, unfinished, with a torn fifth line
    folder = tmp_path / "b" / "SIM002"
    lines = (folder / "trials.csv").read_bytes().split(b"\n")
    (folder / "trials.csv").write_bytes(b"\n".join(lines[:5]) + b"\n" + lines[5][:17])
    meta = json.loads((folder / "session.json").read_text())
    (folder / "session.json").write_text(json.dumps({**meta, "finished": False}))
    summary = simulate(tiny_zoo, tmp_path / "b", 2, seed=9, **quiet)
    assert summary["already_finished"] == 1 and summary["ran"] == 1

    def strip(path):
        return [line.split(",")[:19] for line in path.read_text().splitlines()]  # no times

    for pid in ("SIM001", "SIM002"):
        assert strip(tmp_path / "a" / pid / "trials.csv") == \
            strip(tmp_path / "b" / pid / "trials.csv")


def test_rater_prefers_its_own_behaviour():
    r = make_raters(1, seed=0)[0]
    p = r.preference
    good = Behaviour(p.speed, 0.0, p.clearance + 50, False, 0.0)
    bad = Behaviour(0.3, 1.2, 0.0, True, 0.6)
    assert p.expected(good).min() > p.expected(bad).max()
    a = r.rate(4, good, snapped=True)
    assert all(float(x).is_integer() and -3 <= x <= 3 for x in a["ratings"])
    assert 1 <= a["rating_av"] <= 5 and a["rt_safety_s"] > 0 and a["rt_av_s"] > 0
    assert r.rate(4, good, snapped=False) == r.rate(4, good, snapped=False)  # seeded


def test_cli_refuses_a_zoo_lacking_a_variant_and_a_missing_zoo(tmp_path, capsys):
    build_zoo(tmp_path / "holey", drop="2.0_0.5_1.0")
    code = experiment_main(["simulate", "--zoo", str(tmp_path / "holey"), "--n", "1",
                            "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "2.0_0.5_1.0" in err and len(err.splitlines()) == 1
    code = experiment_main(["simulate", "--zoo", str(tmp_path / "nope"), "--n", "1",
                            "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("error:") and len(err.splitlines()) == 1


def test_sigkill_at_random_moments_then_restart_keeps_every_trial_once(tiny_zoo, tmp_path):
    """A single-participant session process killed with SIGKILL (at random moments, and once
    for certain in the middle of writing a CSV row), restarted until finished: every completed
    trial is intact, none is duplicated, and the result equals an uninterrupted run's."""
    import os
    import random
    import signal
    import subprocess
    import sys
    import time

    kw = ["--blocks", "2", "--trials-per-block", "5", "--control-trial", "3",
          "--max-steps", "60", "--no-calibrate", "--fsync", "--seed", "13"]
    cmd = [sys.executable, "-m", "experiment", "simulate", "--zoo", str(tiny_zoo), "--n", "1",
           "--out", str(tmp_path / "killed"), *kw]
    env = {**os.environ, "JAXCROSS_TORN_WRITE_PAUSE_S": "0.15", "JAX_PLATFORMS": "cpu"}
    csv_path = tmp_path / "killed" / "SIM001" / "trials.csv"
    meta_path = tmp_path / "killed" / "SIM001" / "session.json"
    rng = random.Random(1)
    torn_seen, kills = 0, 0

    def rows() -> int:
        return max(0, csv_path.read_bytes().count(b"\n") - 1) if csv_path.exists() else 0

    schedule = ("random", "mid-row", "random", "startup")
    for attempt in range(len(schedule) + 3):
        proc = subprocess.Popen(cmd, env=env, cwd=Path(__file__).resolve().parents[1],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        mode = schedule[attempt] if attempt < len(schedule) else "finish"
        if mode == "startup":
            time.sleep(rng.uniform(0.0, 1.5))
        elif mode != "finish":
            target = rows() + (rng.randint(1, 3) if mode == "random" else 0)
            deadline = time.monotonic() + 60
            while proc.poll() is None and time.monotonic() < deadline:
                data = csv_path.read_bytes() if csv_path.exists() else b""
                done = max(0, data.count(b"\n") - 1)
                if mode == "mid-row" and done >= target and not data.endswith(b"\n"):
                    break  # a row is half written right now
                if mode == "random" and done >= target:
                    time.sleep(rng.uniform(0.0, 0.3))
                    break
                time.sleep(0.003)
        if mode != "finish" and proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            kills += 1
            proc.wait()
            torn_seen += csv_path.exists() and not csv_path.read_bytes().endswith(b"\n")
            continue
        proc.wait(timeout=120)
        assert proc.returncode == 0, proc.stderr.read().decode()[-2000:]
        if json.loads(meta_path.read_text()).get("finished"):
            break
    assert kills >= 3 and torn_seen >= 1, (kills, torn_seen)
    assert json.loads(meta_path.read_text())["finished"]

    simulate(tiny_zoo, tmp_path / "clean", 1, seed=13, log=lambda s: None, calibrate=False,
             config_kw=dict(blocks=2, trials_per_block=5, control_trial=3, max_steps=60))
    ds, problems = load_sessions(tmp_path / "killed")
    assert problems == [] and list(ds["trial"]) == list(range(1, 11))

    def strip(path):
        return [line.split(",")[:19] for line in path.read_text().splitlines()]

    assert strip(csv_path) == strip(tmp_path / "clean" / "SIM001" / "trials.csv")
    for t in range(1, 11):
        a = json.loads((csv_path.parent / "trajectories" / f"trial_{t:02d}.json").read_text())
        b = json.loads((tmp_path / "clean" / "SIM001" / "trajectories" /
                        f"trial_{t:02d}.json").read_text())
        assert a == b
    runs = json.loads(meta_path.read_text())["runs"]  # kills before the session existed log none
    assert 3 <= len(runs) <= kills + 1 and max(r["first_trial"] for r in runs) > 2


def straight_zoo(run_dir: Path) -> Path:
    """``build_zoo``'s zoo with every model driving straight for its goal at 3 px a step: on
    the keyboard spawn's column such cars meet the walkers where the shield has work."""
    zoo = build_zoo(run_dir / "random")
    weights = {k: np.zeros_like(v) for k, v in zoo_mod.load(zoo).weights.items()}
    weights["layer0.weight"][:, 0, 12] = 1.0  # hidden 0 = relu((goal x − 300) / 300)
    weights["layer1.weight"][:, 22, 0], weights["layer1.weight"][:, 18, 0] = 1.0, -1.0
    weights["layer1.bias"][:] = -10.0
    weights["layer1.bias"][:, 22], weights["layer1.bias"][:, 18] = 0.0, 0.5
    manifest = json.loads((zoo / zoo_mod.MANIFEST_FILE).read_text())
    zoo_mod.save(run_dir / "straight", weights, manifest["models"],
                 network=manifest["network"], env={"preset": "paper"})
    return run_dir / "straight"


@pytest.fixture(scope="module")
def shielded(tmp_path_factory):
    """``PLANS`` batched with straight-driving cars, unshielded and through the safety shield,
    every pedestrian walking straight up from the start: (zoo, unshielded trajectories,
    shielded ones)."""
    zoo = zoo_mod.load(straight_zoo(tmp_path_factory.mktemp("straight")))
    raters = simulated_raters(len(PLANS))
    styles = np.stack([Walker(delay=0, duty=1.0).vector() for _ in raters])
    got = []
    for shield in (False, True):
        runner = BatchRunner(zoo, "paper", None, default_human_drives(), shield=shield)
        draws = np.stack([r.walk_draws(1, runner.horizon) for r in raters])
        got.append(runner.run(PLANS, styles, draws))
    return zoo, *got


def test_shielded_batched_episodes_equal_the_shielded_live_loop(shielded):
    """Through the shield, the batch's cars still equal the live loop's, step for step, and
    both count the same steps on which the shield changed the model's action; human drives
    are never shielded, and an unshielded batch counts none."""
    from experiment import live

    zoo, unshielded, got = shielded
    config = SessionConfig(shield=True)
    for plan, out, raw in zip(PLANS, got, unshielded, strict=True):
        assert raw["shielded_steps"] == 0
        if plan.trial_type == "human":
            assert out == raw
            continue
        policy = live.ModelDriver(zoo.model(plan.model), shield=True)
        path = np.asarray(out["pedestrian"], float)
        ep = live.LiveEpisode(env_params(config, plan), policy,
                              ped_control=[tuple(m) for m in np.diff(path, axis=0)],
                              direction=plan.direction)
        while not ep.done:
            ep.tick()
        assert out["actions"] == ep.trajectory.actions and out["end"] == ep.trajectory.outcome
        assert out["shielded_steps"] == policy.shielded_steps
        if raw["end"] == "collision":  # a straight car hits this walker unless shielded
            assert out["end"] != "collision" and out["shielded_steps"] > 0
