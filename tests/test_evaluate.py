"""The command lines (train.py argument errors and help, jaxcross.evaluate), the behaviour
metrics of the greedy rollout against an independent env rollout, the adversarial check of the
darting pedestrian and the pedestrian suite."""

from __future__ import annotations

import functools
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcross.core.presets import make_params, with_pedestrian
from jaxcross.core.types import ACTION_MOVES, stack_params
from jaxcross.io import strict_json
from jaxcross.learn import escape
from jaxcross.learn import evaluate as ev
from jaxcross.zoo.policy import mlp_q

ROOT = Path(__file__).resolve().parents[1]


def _run(*args, cwd=ROOT):
    return subprocess.run([sys.executable, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300)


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

    from jaxcross.learn.evaluate import evaluate_zoo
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


def test_snapshot_score_gates_safety_then_ranks_style():
    from jaxcross.learn.pipeline import snapshot_score

    safe = {"collision_rate": 0.005, "timeout_rate": 0.0, "mean_return_no_collision": -120.0}
    stylish = {**safe, "mean_return_no_collision": -80.0}
    risky = {**stylish, "collision_rate": 0.03, "mean_return_no_collision": 0.0}
    slow = {**stylish, "timeout_rate": 0.05}
    assert snapshot_score(stylish) > snapshot_score(safe)  # within the gates, style decides
    assert snapshot_score(safe) > snapshot_score(risky)  # past a gate, any style loses
    assert snapshot_score(safe) > snapshot_score(slow)
    assert snapshot_score({**risky, "collision_rate": 0.02}) > snapshot_score(risky)
    crashes = {"collision_rate": 1.0, "timeout_rate": 0.0,
               "mean_return_no_collision": float("nan")}
    assert np.isfinite(snapshot_score(crashes)) and snapshot_score(crashes) < snapshot_score(risky)


def test_the_variants_selection_gate_is_their_bar_and_the_linear_and_fixed_models_keep_1pc():
    from jaxcross.learn.config import TrainConfig
    from jaxcross.learn.pipeline import (
        ModelSpec,
        _params,
        collision_gates,
        snapshot_safe,
        snapshot_score,
    )

    specs = [ModelSpec("fixed", "fixed", (0, 0, 0)), ModelSpec("1.0_1.0_1.0", "shaped", (0, 0, 0)),
             ModelSpec("3.0_1.0_1.0", "shaped", (2, 0, 0)),
             ModelSpec("1.0_0.33_1.0", "shaped", (0, -2, 0))]
    gates = collision_gates(_params(specs, TrainConfig()), 0.02)
    np.testing.assert_array_equal(gates, [0.01, 0.01, 0.02, 0.02])
    brisk = {"collision_rate": 0.015, "timeout_rate": 0.0, "mean_return_no_collision": -50.0}
    careful = {**brisk, "collision_rate": 0.005, "mean_return_no_collision": -90.0}
    assert not snapshot_safe(brisk, gates[1]) and snapshot_safe(brisk, gates[2])
    # under the variant's gate both are safe and style decides; under 1%, safety does
    assert snapshot_score(brisk, gates[2]) > snapshot_score(careful, gates[2])
    assert snapshot_score(brisk, gates[1]) < snapshot_score(careful, gates[1])


# --------------------------------------------------------------------------- behaviour metrics


ZERO_SHIFT, UNIT_SCALE = jnp.zeros(14), jnp.ones(14)


def constant_policy(action: int, hidden: int = 1):
    """Zoo-layout layers whose greedy action is always ``action`` where valid (else the lowest
    valid id)."""
    bias = np.full(25, -1.0, np.float32)
    bias[action] = 1.0
    return [(np.zeros((hidden, 14), np.float32), np.zeros(hidden, np.float32)),
            (np.zeros((25, hidden), np.float32), bias)]


def straight_policy():
    """Straight to the goal at full speed in either direction (goal x = 640: right, 0: left)."""
    w0 = np.zeros((1, 14), np.float32)
    w0[0, 12] = 1.0 / 640.0  # hidden = relu(goal x / 640)
    w1 = np.zeros((25, 1), np.float32)
    w1[22], w1[18] = 1.0, -1.0
    b1 = np.full(25, -10.0, np.float32)
    b1[22], b1[18] = 0.0, 1.0
    return [(w0, np.zeros(1, np.float32)), (w1, b1)]


def zigzag_policy(line: float = 260.5):
    """Up-right above ``line`` (car top), down-right below it: a direction change almost every
    step. q5 = top − line, q7 = 0, the rest far lower."""
    w0 = np.zeros((1, 14), np.float32)
    w0[0, 1] = 1.0  # hidden = relu(car top)
    w1 = np.zeros((25, 1), np.float32)
    w1[5] = 1.0
    b1 = np.full(25, -1e4, np.float32)
    b1[5], b1[7] = -line, 0.0
    return [(w0, np.zeros(1, np.float32)), (w1, b1)]


def stack(*policies):
    return [(jnp.asarray(np.stack([p[k][0] for p in policies])),
             jnp.asarray(np.stack([p[k][1] for p in policies]))) for k in range(len(policies[0]))]


def _gap(car, ped):
    dx = np.maximum(np.maximum(ped[..., 0] - (car[..., 0] + 60), car[..., 0] - (ped[..., 0] + 16)),
                    0)
    dy = np.maximum(np.maximum(ped[..., 1] - (car[..., 1] + 30), car[..., 1] - (ped[..., 1] + 25)),
                    0)
    return np.hypot(dx, dy)


# Two greedy Q-values this close (relative) may order either way in another XLA program (a few
# float32 ulps): an episode with such a step may take another path there.
NEAR_TIE = 2e-6


def oracle_rollout(layers, shift, scale, params, spawn, steps):
    """An independent greedy rollout: ``jaxcross.core.env.step_with_draws`` in a fixed-length scan
    (no early exit), recording every step; per direction and episode. ``near_tie`` marks steps
    whose best two valid Q-values are within ``NEAR_TIE``."""
    return jax.tree.map(np.asarray, _oracle(layers, shift, scale, params, spawn, steps))


@jax.jit
def _oracle(layers, shift, scale, params, spawn, steps):
    """The oracle's program: the policy and params are arguments, not constants, so every model
    of a test (and every test) runs the one compilation."""
    from jaxcross.core.env import initial_state_with_draws, observe, step_with_draws
    from jaxcross.learn import dqn

    def episode(direction, spawn_draws, step_draws):
        state = initial_state_with_draws(direction, spawn_draws, params)

        def body(carry, draws):
            state, obs, done = carry
            q = mlp_q(layers, shift, scale, obs.features)
            action = dqn.masked_argmax(q, obs.action_mask)
            top2 = jnp.sort(jnp.where(obs.action_mask, q, -jnp.inf))[-2:]
            gap = top2[1] - top2[0]  # exact ties (hand-made drivers) go to the lowest id
            near_tie = (gap > 0) & (gap <= NEAR_TIE * jnp.maximum(1.0, jnp.abs(top2[1])))
            obs2, state2, reward, term, trunc, info = step_with_draws(state, action, draws, params)
            rec = {"alive": ~done, "action": info["action"], "car0": state.car, "ped0": state.ped,
                   "near_tie": ~done & near_tie,
                   "present0": state.ped_present, "car1": state2.car, "ped1": state2.ped,
                   "reward": reward, "goal": info["goal"], "collision": info["collision"],
                   "timeout": info["timeout"]}
            return (state2, obs2, done | term | trunc), rec

        return jax.lax.scan(body, (state, observe(state), jnp.array(False)), step_draws)[1]

    return jax.vmap(jax.vmap(episode, in_axes=(None, 0, 0)), in_axes=(0, 0, 0))(
        jnp.arange(2), spawn, steps)


def oracle_counts(rec) -> dict:
    """Per-episode counts [2, episodes] of an oracle rollout, as the engine accumulates them."""
    alive = rec["alive"]
    moving = rec["action"] != 24
    met = alive & rec["present0"] & (_gap(rec["car0"], rec["ped0"]) <= 100)
    out = {k: np.zeros(alive.shape[:-1]) for k in ("direction_changes", "turn", "turns")}
    for d in range(alive.shape[0]):
        for e in range(alive.shape[1]):
            acts = rec["action"][d, e][alive[d, e]]
            heads = acts[acts != 24] % 8
            out["direction_changes"][d, e] = (heads[1:] != heads[:-1]).sum()
            m = ACTION_MOVES[acts].astype(float)
            both = (np.abs(m[1:]).sum(1) > 0) & (np.abs(m[:-1]).sum(1) > 0)
            a, b = m[1:][both], m[:-1][both]
            cos = (a * b).sum(1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
            out["turn"][d, e] = np.arccos(np.clip(cos, -1, 1)).sum()
            out["turns"][d, e] = both.sum()
    return {
        **out,
        "steps": alive.sum(-1),
        "return": np.where(alive, rec["reward"], 0).sum(-1),
        "goal": (alive & rec["goal"]).any(-1),
        "collision": (alive & rec["collision"]).any(-1),
        "speed": np.where(alive, np.abs(ACTION_MOVES[rec["action"]]).max(-1), 0).sum(-1),
        "stopped": (alive & ~moving).sum(-1),
        "encounter": met.sum(-1),
        "encounter_stopped": (met & ~moving).sum(-1),
        "encounter_speed": np.where(met, np.abs(ACTION_MOVES[rec["action"]]).max(-1), 0).sum(-1),
        "min_gap": np.where(alive & rec["present0"], _gap(rec["car1"], rec["ped1"]),
                            np.inf).min(-1),
    }


def oracle_metrics(rec) -> dict:
    """The behaviour metrics of an oracle rollout, from the definitions."""
    c = oracle_counts(rec)
    return {
        "goal_rate": c["goal"].mean(),
        "collision_rate": c["collision"].mean(),
        "stopped_share": c["stopped"].sum() / c["steps"].sum(),
        "stopped_share_encounter": (c["encounter_stopped"].sum() / c["encounter"].sum()
                                    if c["encounter"].any() else float("nan")),
        "mean_speed_encounter": (c["encounter_speed"].sum() / c["encounter"].sum()
                                 if c["encounter"].any() else float("nan")),
        "min_gap_px": c["min_gap"].mean(),
        "direction_changes": c["direction_changes"].mean(),
        "mean_heading_change": c["turn"].sum() / max(1, c["turns"].sum()),
        "mean_speed": (c["speed"] / c["steps"]).mean(),
    }


BEHAVIOUR = ("goal_rate", "collision_rate", "stopped_share", "stopped_share_encounter",
             "mean_speed_encounter", "min_gap_px", "direction_changes", "mean_heading_change",
             "mean_speed")


def _published_policies(shared_data, names):
    from jaxcross.zoo import load

    zoo = load(shared_data / "reference_zoo.safetensors")
    idx = [zoo.info(n).index for n in names]
    layers, shift, scale = ev.zoo_layers(zoo)
    return [(w[np.asarray(idx)], b[np.asarray(idx)]) for w, b in layers], shift, scale


def test_behaviour_counts_match_an_independent_rollout(shared_data):
    """Per episode, every count the behaviour metrics are made of equals the one computed from
    a step-by-step env rollout of the same published policies on the same draws, with the
    participant-like mixture pedestrian (pauses, waits: the car meets it and stops); episodes
    where a near-tie of Q-values could send float32 rounding down another path are left out."""
    names = ["fixed", "1.0_1.0_1.0", "0.33_3.0_0.33"]
    layers, shift, scale = _published_policies(shared_data, names)
    params = stack_params([make_params("paper", (0, 0, 0), r, pedestrian="mixture")
                           for r in ("fixed", "shaped", "shaped")])
    seed, episodes = 3, 5
    # three lanes for ten episodes: most episodes start in a lane another one ended in
    acc = ev.rollout_layers(layers, shift, scale, params, episodes=episodes, seed=seed,
                            models_per_batch=2, lanes=3)
    spawn, steps = ev.episode_tables(seed, episodes)
    compared = 0
    for k in range(len(names)):
        one = [(w[k], b[k]) for w, b in layers]
        own = jax.tree.map(lambda x, k=k: x[k], params)
        rec = oracle_rollout(one, shift, scale, own, spawn, steps)
        sure = ~rec["near_tie"].any(-1)
        compared += sure.sum()
        for key, want in oracle_counts(rec).items():
            np.testing.assert_allclose(acc[key][k][sure], want[sure], rtol=1e-5, atol=1e-5,
                                       err_msg=f"{names[k]}: {key}")
    assert compared >= 8  # of 30 (long episodes of these models often meet a near-tie)


def test_a_pool_of_few_lanes_plays_every_episode_as_all_at_once(shared_data):
    """However many lanes the pool has (a few, fewer than the episodes, all of them), every
    episode's accumulators are bit for bit the same: a lane that takes a new episode starts it
    fresh, and an episode that ends is recorded once, in its own row. (A single lane is left
    out: one row takes XLA's matrix-vector product, whose float32 rounding differs from the
    matrix product's and can flip a near-tie of Q-values, as any batch size of one would.)"""
    names = ["fixed", "1.0_1.0_1.0"]
    layers, shift, scale = _published_policies(shared_data, names)
    params = stack_params([make_params("paper", (0, 0, 0), r, pedestrian="mixture")
                           for r in ("fixed", "shaped")])
    play = functools.partial(ev.rollout_layers, layers, shift, scale, params, episodes=12,
                             seed=5, models_per_batch=2)
    whole = play(lanes=24)
    assert whole["steps"].shape == (2, 2, 12) and (whole["steps"] > 0).all()
    for lanes in (2, 3, 5, 23):
        pooled = play(lanes=lanes)
        for key, want in whole.items():
            np.testing.assert_array_equal(pooled[key], want, err_msg=f"{lanes}: {key}")
    assert ev.pool_lanes(1000) == 250 and ev.pool_lanes(10) == 64


def test_behaviour_metrics_of_a_zigzag_driver():
    """The summarised metrics against their definitions, for a hand-made driver whose Q-values
    never nearly tie: up-right above a line, down-right below it."""
    zig = stack(zigzag_policy())
    p = stack_params([make_params("paper", pedestrian="mixture")])
    got = ev.evaluate_layers(zig, ZERO_SHIFT, UNIT_SCALE, p, episodes=3, seed=0)[0]
    rec = oracle_rollout([(w[0], b[0]) for w, b in zig], ZERO_SHIFT, UNIT_SCALE,
                         jax.tree.map(lambda x: x[0], p), *ev.episode_tables(0, 3))
    assert not rec["near_tie"].any()
    want = oracle_metrics(rec)
    for key in BEHAVIOUR:
        assert got[key] == pytest.approx(want[key], rel=1e-5, abs=1e-6, nan_ok=True), key
    assert got["direction_changes"] > 100  # it really zig-zags
    assert got["mean_heading_change"] > 1.0  # mostly right-angle turns


def test_stopping_and_driving_straight_have_the_expected_behaviour():
    params = stack_params([make_params("paper", pedestrian="mixture")] * 2)
    layers = stack(constant_policy(24), straight_policy())
    wait, drive = ev.evaluate_layers(layers, ZERO_SHIFT, UNIT_SCALE, params, episodes=3, seed=1)
    assert wait["stopped_share"] == 1.0 and wait["mean_speed"] == 0.0
    assert wait["direction_changes"] == 0.0 and wait["timeout_rate"] == 1.0
    assert drive["stopped_share"] == 0.0 and drive["mean_speed"] == 3.0
    assert drive["direction_changes"] == 0.0 and drive["mean_heading_change"] == 0.0
    # it drives past the crossing: it meets the pedestrian and never stops
    assert drive["stopped_share_encounter"] == 0.0
    if drive["goal_rate"] > 0:
        assert drive["steps_to_goal"] >= 174
    assert drive["min_gap_px"] < wait["min_gap_px"]


def test_rect_gap_is_euclidean_between_rects_and_zero_when_touching():
    gap = lambda car, ped: float(ev.rect_gap(jnp.asarray(car), jnp.asarray(ped, jnp.float32)))  # noqa: E731
    assert gap((0, 0), (60, 0)) == 0.0  # touching edges
    assert gap((0, 0), (10, 10)) == 0.0  # overlapping
    assert gap((0, 0), (63, 34)) == pytest.approx(5.0)  # 3 px right, 4 px below
    assert gap((100, 100), (80, 40)) == pytest.approx(np.hypot(4, 35))  # left of and above


# ------------------------------------------------------------------------ the adversarial check

def test_dash_escape_search_on_hand_made_cases():
    f = escape.dash_escapable
    # the car already overlaps the pedestrian's path: no move of at most 3 px clears it
    assert not f((290, 290), (312, 298), direction=0)
    # just above it in its column: flee upwards (3 px/step against its 2)
    assert f((290, 268), (312, 298), direction=0)
    # beside its column: standing still is safe
    assert f((250, 280), (312, 298), direction=0)
    # trapped at the top-left corner (cannot go up) with the pedestrian coming up beneath:
    # the car needs 16 steps right to clear the column, so it escapes iff the pedestrian's top
    # is still >= 15 (the car's bottom) after 15 steps: iff its top starts at >= 45
    for top in (40, 44):
        assert not f((-30, -15), (0, top), direction=0, leave_top=0)
    for top in (45, 50):
        assert f((-30, -15), (0, top), direction=0, leave_top=0)
    # the same trap escapes when the episode ends first (time limit) or the road rule applies
    assert f((-30, -15), (0, 40), direction=0, time=10, time_limit=12, leave_top=0)
    assert f((-30, -15), (0, 40), direction=0)


def test_darting_pedestrian_collisions_are_classified():
    """A car that always drives right at full speed meets darting pedestrians; from where each
    dash began it could have fled up, so every collision is avoidable."""
    params = ev.params_with_pedestrian(stack_params([make_params("paper")]), "darts")
    metrics = ev.evaluate_layers(stack(constant_policy(22)), ZERO_SHIFT, UNIT_SCALE, params,
                                 episodes=8, seed=0)[0]
    assert metrics["dash_rate"] > 0 and metrics["collision_rate"] > 0
    assert metrics["unavoidable_collision_rate"] == 0.0
    assert metrics["avoidable_collision_rate"] == metrics["collision_rate"]
    acc = ev.rollout_layers(stack(constant_policy(22)), ZERO_SHIFT, UNIT_SCALE, params,
                            episodes=8, seed=0)
    # the dash starts with the pedestrian at the kerb, the car's centre within dart px of its
    dashed = acc["dash"][0]
    ped, car = acc["dash_ped"][0][dashed], acc["dash_car"][0][dashed]
    assert np.all((ped[:, 1] >= 288) & (ped[:, 1] < 300))
    assert np.all(np.abs(car[:, 0] + 30 - (ped[:, 0] + 8)) <= 70)
    none = ev.evaluate_layers(stack(constant_policy(22)), ZERO_SHIFT, UNIT_SCALE,
                              stack_params([make_params("paper")]), episodes=2, seed=0)[0]
    assert "unavoidable_collision_rate" not in none  # only where the pedestrian can dart


# ------------------------------------------------------------------------- the pedestrian suite

def test_suite_uses_common_random_numbers_and_one_compile(shared_data):
    names = ["fixed", "1.0_1.0_1.0"]
    layers, shift, scale = _published_policies(shared_data, names)
    params = stack_params([make_params("paper", reward="fixed"), make_params("paper")])
    ev.evaluate_suite(layers, shift, scale, params, ["paper"], episodes=3, seed=5)
    before = ev._evaluate_batch._cache_size()
    suite = ev.evaluate_suite(layers, shift, scale, params, ["slow", "mixture", "paper"],
                              episodes=3, seed=5)
    assert ev._evaluate_batch._cache_size() == before  # every pedestrian reuses the program
    assert list(suite) == ["slow", "mixture", "paper"]
    by_hand = stack_params([with_pedestrian(make_params("paper", reward="fixed"), "slow"),
                            with_pedestrian(make_params("paper"), "slow")])
    same = lambda a, b: strict_json(a) == strict_json(b)  # noqa: E731  (NaN == NaN)
    again = ev.evaluate_layers(layers, shift, scale, by_hand, episodes=3, seed=5)
    assert same(again, suite["slow"])
    plain = ev.evaluate_layers(layers, shift, scale, params, episodes=3, seed=5)
    assert same(plain, suite["paper"])  # the paper preset's own pedestrian is "paper"
    assert not same(suite["slow"], suite["paper"])


def test_parse_pedestrians():
    from jaxcross.core.presets import SUITE

    assert ev.parse_pedestrians("suite") == list(SUITE)
    assert ev.parse_pedestrians("suite,darts") == [*SUITE, "darts"]
    assert ev.parse_pedestrians("darts, paper,darts") == ["darts", "paper"]
    with pytest.raises(ValueError, match="unknown pedestrian 'nobody'"):
        ev.parse_pedestrians("paper,nobody")


def tiny_zoo(shared_data, tmp_path, names, rename=None):
    """A zoo of a few published models (optionally renamed to other θ) in our format."""
    from jaxcross import zoo as zoo_mod

    src = zoo_mod.load(shared_data / "reference_zoo.safetensors")
    idx = np.asarray([src.info(n).index for n in names])
    weights = {k: np.ascontiguousarray(v[idx]) for k, v in src.weights.items()}
    models = []
    for n, new in zip(names, rename or names, strict=True):
        info = src.info(n)
        shaped = info.reward == "shaped"
        theta = None
        if shaped:
            theta = dict(zip(("speed", "position", "steering"),
                             ({"0.33": -2, "0.5": -1, "1.0": 0, "2.0": 1, "3.0": 2}[x]
                              for x in new.split("_")), strict=True))
        models.append({"name": new, "reward": info.reward, "theta": theta, "exponents": None,
                       "training_steps": 0})
    zoo_mod.save(tmp_path, weights, models, network=src.network, env={"preset": "paper"})
    return tmp_path


def test_cli_pedestrian_suite_json_summary_and_plot(tmp_path, shared_data):
    import json

    run = tiny_zoo(shared_data, tmp_path / "zoo", ["fixed", "1.0_1.0_1.0", "3.0_3.0_3.0"])
    out, fig = tmp_path / "suite.json", tmp_path / "suite.png"
    r = _run("-m", "jaxcross.evaluate", str(run), "--pedestrians", "paper,darts", "--episodes",
             "2", "--seed", "4", "--json", str(out), "--plot", str(fig))
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert lines[0].startswith(f"zoo {run}") and "preset paper" in lines[0]
    assert "episodes 2 per direction" in lines[0] and "seed 4" in lines[0]
    assert lines[1].split()[0] == "paper" and lines[2].split()[0] == "darts"
    assert "gate" in lines[1] and "/2" in lines[1] and "unavoidable" in lines[2]
    data = json.loads(out.read_text())
    assert data["seed"] == 4 and data["episodes_per_direction"] == 2
    assert list(data["pedestrians"]) == ["paper", "darts"]
    assert set(data["pedestrians"]["paper"]) == {"fixed", "1.0_1.0_1.0", "3.0_3.0_3.0"}
    darts = data["pedestrians"]["darts"]["1.0_1.0_1.0"]
    assert {"unavoidable_collision_rate", "avoidable_collision_rate"} <= set(darts)
    assert darts["avoidable_collision_rate"] + darts["unavoidable_collision_rate"] == (
        pytest.approx(darts["collision_rate"]))
    assert fig.read_bytes()[:4] == b"\x89PNG"
    bad = _run("-m", "jaxcross.evaluate", str(run), "--pedestrians", "suite,nobody")
    assert bad.returncode == 2 and "unknown pedestrian 'nobody'" in bad.stderr


def test_variant_behaviour_and_suite_figures(tmp_path):
    from matplotlib import image as mpimg

    from jaxcross.core.presets import variant_grid
    from jaxcross.view import plots

    metrics = {}
    for v in variant_grid():
        s, p, h = v.theta
        metrics[v.name] = {"mean_speed_encounter": 2 + 0.2 * s,
                           "stopped_share_encounter": 0.1 - 0.02 * s,
                           "steps_to_goal": 200 - 5 * p, "min_gap_px": 20 - 3 * p + h,
                           "mean_heading_change": 0.3 - 0.05 * h, "direction_changes": 9 - h,
                           "goal_rate": 0.9, "collision_rate": 0.01, "timeout_rate": 0.09}
    metrics["fixed"] = {"goal_rate": 0.5, "collision_rate": 0.2, "timeout_rate": 0.3}
    out = plots.plot_variant_behaviour(metrics, tmp_path / "variant_behaviour.png")
    img = mpimg.imread(out)
    assert img.shape[0] > 600 and float(img[..., :3].std()) > 0.02
    models = plots.variant_models(metrics)
    assert len(models) == 125 and all(m["theta"] is not None for m in models)
    grid = plots.variant_grid_values(models, "min_gap_px")
    assert grid[0, 4, 2] == pytest.approx(20 - 3 * 2 + 0)  # speed −2, position +2, steering 0
    suite = {"paper": metrics, "darts": {k: {**m, "unavoidable_collision_rate": 0.0}
                                         for k, m in metrics.items()}}
    assert mpimg.imread(plots.plot_pedestrian_suite(suite, tmp_path / "s.png")).std() > 0.02


def test_selection_holds_each_model_to_its_own_gate(monkeypatch):
    from jaxcross.learn import dqn, pipeline
    from jaxcross.learn.config import TrainConfig

    specs = [pipeline.ModelSpec("fixed", "fixed", (0, 0, 0)),
             pipeline.ModelSpec("1.0_1.0_1.0", "shaped", (0, 0, 0)),
             pipeline.ModelSpec("0.33_3.0_0.5", "shaped", (-2, 2, -1))]
    brisk = {"goal_rate": 0.985, "collision_rate": 0.015, "timeout_rate": 0.0,
             "mean_return_no_collision": -50.0}
    monkeypatch.setattr(pipeline, "evaluate_layers",
                        lambda layers, *a, **k: [dict(brisk) for _ in layers[0][0]])
    nets = [dqn.init_network(jax.random.key(k), (8,)) for k in range(3)]
    cfg = TrainConfig().replaced({"hidden": (8,)})
    select = pipeline._selector(cfg, pipeline._params(specs, cfg))
    chosen = select(jax.tree.map(lambda *x: np.stack(x), *nets))
    assert chosen.safe.tolist() == [False, False, True]
    strict = pipeline._selector(cfg.replaced({"variant_select_collisions": 0.01}),
                                pipeline._params(specs, cfg))
    assert not strict(jax.tree.map(lambda *x: np.stack(x), *nets)).safe.any()


def _walker_metrics(collisions: float, style: float, timeouts: float = 0.0) -> dict:
    return {"goal_rate": 1.0 - collisions - timeouts, "collision_rate": collisions,
            "timeout_rate": timeouts, "mean_return_no_collision": style}


def test_export_choice_puts_safety_with_every_walker_before_the_models_return(monkeypatch):
    """A strict model's two candidates play every walker of the suite on held-out episodes:
    one beyond the 1% gate with a single walker loses to one within it everywhere, however
    much better its style; between two safe ones the higher mean return wins, a tie goes to
    the later candidate (phase 2's head), and between two unsafe ones the smaller excess."""
    from jaxcross.core.presets import SUITE
    from jaxcross.learn import dqn, pipeline
    from jaxcross.learn.config import TrainConfig

    calls, table = [], {}

    def fake_suite(layers, shift, scale, params, pedestrians, *, episodes, seed, **_):
        calls.append((len(layers[0][0]), tuple(pedestrians), episodes, seed))
        return {w: [dict(table[name].get(w, table[name]["*"])) for name in ("a", "b")]
                for w in pedestrians}

    monkeypatch.setattr(pipeline, "evaluate_suite", fake_suite)
    cfg = TrainConfig().replaced({"hidden": (8,), "seed": 4, "export_select_episodes": 300})
    nets = {n: dqn.init_network(jax.random.key(k), (8,)) for k, n in enumerate("ab")}
    spec = pipeline.ModelSpec("1.0_1.0_1.0", "shaped", (0, 0, 0))

    def choose(a: dict, b: dict) -> tuple[str, dict]:
        table.update(a=a, b=b)
        return pipeline.export_choice(cfg, spec, nets)

    # b drives better but collides with 1.5% of one walker: beyond the 1% gate.
    chosen, record = choose({"*": _walker_metrics(0.004, -50.0)},
                            {"*": _walker_metrics(0.0, -20.0),
                             "sidesteps": _walker_metrics(0.015, -20.0)})
    assert chosen == "a" and calls[-1] == (2, SUITE, 300, 7)
    assert [record["candidates"][n]["safe"] for n in "ab"] == [True, False]
    assert record["chosen"] == "a" and record["episodes_per_direction"] == 300
    assert set(record["candidates"]["b"]["pedestrians"]) == set(SUITE)
    assert record["candidates"]["b"]["pedestrians"]["sidesteps"]["collision_rate"] == 0.015
    # Within every gate as measured (1% is within), but 6 collisions in 600 episodes may be a
    # true rate of up to 1.96%: one whose 95% bound is within the gate wins (0 in 600: 0.5%).
    chosen, record = choose({"*": _walker_metrics(0.0, -50.0)},
                            {"*": _walker_metrics(0.01, -20.0)})
    assert chosen == "a"
    assert [record["candidates"][n]["safe"] for n in "ab"] == [True, True]
    assert [record["candidates"][n]["confidently_safe"] for n in "ab"] == [True, False]
    # Both within the gates at their bounds (1 in 600: at most 0.79%): the model's own reward
    # decides. Both within the gates as measured but not at their bounds (5 and 6 in 600: up
    # to 1.75% and 1.96%): the one whose bound reaches less far, whatever its style.
    both_sure = choose({"*": _walker_metrics(0.0, -50.0)}, {"*": _walker_metrics(0.001, -20.0)})
    assert both_sure[0] == "b"
    chosen, record = choose({"*": _walker_metrics(0.009, -50.0)},
                            {"*": _walker_metrics(0.01, -20.0)})
    assert chosen == "a"
    bounds = [record["candidates"][n]["bound_over_gate"] for n in "ab"]
    assert bounds == pytest.approx([1.75, 1.96], abs=0.01)
    assert choose({"*": _walker_metrics(0.0, -10.0)}, {"*": _walker_metrics(0.0, -20.0)})[0] == "a"
    assert choose({"*": _walker_metrics(0.0, -20.0)}, {"*": _walker_metrics(0.0, -20.0)})[0] == "b"
    # Time-outs are bounded too (2% gate: 12 in 600 may be 3.2%).
    assert choose({"*": _walker_metrics(0.0, -50.0, timeouts=0.02)},
                  {"*": _walker_metrics(0.0, -90.0)})[0] == "b"
    # Neither safe: the one less far beyond the gates (time-outs count too).
    assert choose({"*": _walker_metrics(0.03, -10.0)},
                  {"*": _walker_metrics(0.0, -90.0, timeouts=0.03)})[0] == "b"
    # The fixed-reward model has the same 1% gate.
    fixed = pipeline.ModelSpec("fixed", "fixed", (0, 0, 0))
    table.update(a={"*": _walker_metrics(0.0, -50.0)}, b={"*": _walker_metrics(0.015, -20.0)})
    assert pipeline.export_choice(cfg, fixed, nets)[0] == "a"


def test_strict_exports_replace_only_the_linear_variant_and_old_runs_keep_the_old_rule(
        monkeypatch):
    """When a phase-1 candidate wins ``1.0_1.0_1.0``'s choice (the base, or its slower
    average), it takes that variant's row of the exported stack and no other; a run without
    the slower average offers two candidates; with ``export_select_episodes`` 0 (runs saved
    before it) the fixed model is the selection episodes' choice and the linear variant its
    phase-2 head."""
    from jaxcross.learn import pipeline
    from jaxcross.learn.config import ADDED, TrainConfig

    base_specs, variant_specs = pipeline.phase_models(TrainConfig())
    linear = [s.name for s in variant_specs].index("1.0_1.0_1.0")
    tree = lambda value, n=None: {"w": np.full((n, 3) if n else (3,), value, np.float32)}  # noqa: E731
    phase_1 = (tree(1.0), tree(2.0), tree(3.0))  # (base, fixed, the base's slower average)
    phase_2 = (tree(5.0, len(variant_specs)), tree(6.0))  # (variant heads, fixed head)
    winners = {"fixed": pipeline.PHASE_2, "1.0_1.0_1.0": pipeline.PHASE_1_SLOW}
    seen = {}

    def fake_choice(cfg, spec, candidates):
        seen[spec.name] = {n: float(c["w"][0]) for n, c in candidates.items()}
        return winners[spec.name], {"chosen": winners[spec.name]}

    monkeypatch.setattr(pipeline, "export_choice", fake_choice)
    fixed, variants, choices = pipeline._strict_exports(TrainConfig(), base_specs,
                                                        variant_specs, phase_1, phase_2)
    assert seen == {"fixed": {pipeline.PHASE_1: 2.0, pipeline.PHASE_2: 6.0},
                    "1.0_1.0_1.0": {pipeline.PHASE_1: 1.0, pipeline.PHASE_1_SLOW: 3.0,
                                    pipeline.PHASE_2: 5.0}}
    assert fixed["w"][0] == 6.0 and set(choices) == {"fixed", "1.0_1.0_1.0"}
    rows = variants["w"][:, 0]
    assert rows[linear] == 3.0 and np.all(np.delete(rows, linear) == 5.0)
    assert phase_2[0]["w"][linear, 0] == 5.0  # the phase-2 stack itself is left as it was
    assert pipeline._phase_1_exports(TrainConfig(), {
        n: {"chosen": c} for n, c in winners.items()}) == {"1.0_1.0_1.0"}

    winners["1.0_1.0_1.0"] = pipeline.PHASE_1
    fixed, variants, choices = pipeline._strict_exports(TrainConfig(), base_specs,
                                                        variant_specs, (*phase_1[:2], None),
                                                        phase_2)
    assert seen["1.0_1.0_1.0"] == {pipeline.PHASE_1: 1.0, pipeline.PHASE_2: 5.0}
    assert variants["w"][linear, 0] == 1.0

    # Runners-up are candidates too, each listed before its candidate (which wins a tie).
    runners_up = {"fixed": {pipeline.PHASE_1: [tree(7.0)], pipeline.PHASE_2: []},
                  "1.0_1.0_1.0": {pipeline.PHASE_1: [], pipeline.PHASE_1_SLOW: [],
                                  pipeline.PHASE_2: [tree(8.0), tree(9.0)]}}
    winners.update({"fixed": f"{pipeline.PHASE_1} (runner-up 1)",
                    "1.0_1.0_1.0": f"{pipeline.PHASE_2} (runner-up 2)"})
    fixed, variants, choices = pipeline._strict_exports(TrainConfig(), base_specs,
                                                        variant_specs, phase_1, phase_2,
                                                        runners_up)
    assert list(seen["fixed"].items()) == [("phase 1 (runner-up 1)", 7.0), ("phase 1", 2.0),
                                           ("phase 2", 6.0)]
    assert list(seen["1.0_1.0_1.0"].items()) == [
        ("phase 1", 1.0), ("phase 1, slow average", 3.0), ("phase 2 (runner-up 2)", 9.0),
        ("phase 2 (runner-up 1)", 8.0), ("phase 2", 5.0)]
    assert fixed["w"][0] == 7.0 and variants["w"][linear, 0] == 9.0
    assert pipeline._phase_1_exports(TrainConfig(), {
        n: {"chosen": c} for n, c in winners.items()}) == {"fixed"}

    monkeypatch.setattr(pipeline, "_better_fixed", lambda cfg, scratch, head: scratch)
    old = TrainConfig().replaced({"export_select_episodes": ADDED["export_select_episodes"]})
    fixed, variants, choices = pipeline._strict_exports(old, base_specs, variant_specs,
                                                        phase_1, phase_2)
    assert choices == {} and fixed["w"][0] == 2.0 and np.all(variants["w"] == 5.0)


def test_the_run_summary_says_what_each_export_choice_found():
    from jaxcross.learn import pipeline

    choices = {"fixed": {"chosen": "phase 1", "episodes_per_direction": 500, "candidates": {
                   "phase 1": {"safe": True}, "phase 2": {"safe": False}}},
               "1.0_1.0_1.0": {"chosen": "phase 2", "episodes_per_direction": 500,
                               "candidates": {"phase 1": {"safe": False},
                                              "phase 2": {"safe": False}}}}
    assert pipeline._choice_summary(choices) == [
        "fixed: exported its phase 1 model (within the gates with every walker: phase 1; 500 "
        "episodes per direction per walker)",
        "1.0_1.0_1.0: exported its phase 2 model (no candidate within the gates with every "
        "walker; 500 episodes per direction per walker)"]
    choices["fixed"]["candidates"]["phase 1"]["confidently_safe"] = True
    assert pipeline._choice_summary(choices)[0] == (
        "fixed: exported its phase 1 model (within the gates with every walker: phase 1; at "
        "the upper ends of the 95% bounds: phase 1; 500 episodes per direction per walker)")
    assert pipeline._choice_summary({}) == []
