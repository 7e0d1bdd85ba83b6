"""jaxcross.learn.crosseval: the per-variant step rewards equal the env's, the cross-evaluation's
returns equal the env's own on each policy's own reward, identical policies tie, the paired
2-SE rule and the rewards' agreement on hand-made numbers, −∞ returns, the CLI and the heat
map."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcross.core.presets import make_params, variant_grid
from jaxcross.core.reward import RewardTerms, step_reward
from jaxcross.core.types import stack_params
from jaxcross.io import strict_json
from jaxcross.learn import crosseval as ce
from jaxcross.learn import evaluate as ev
from tests.test_evaluate import oracle_rollout, tiny_zoo

ROOT = Path(__file__).resolve().parents[1]
GRID = [v.theta for v in variant_grid()]


@pytest.mark.parametrize("preset", ["paper", "reference"])
@pytest.mark.parametrize("every", [1, 7])
def test_variant_step_rewards_equal_step_reward_of_every_variant(preset, every):
    """All 125 variants' rewards of one step (or every 7th variant: a table that is not the
    grid), against ``step_reward`` of each variant's params: on/off road, collisions (−∞ in
    reference, the −1 off-road quirk), goal steps (the swapped p, the bonus), negative p under
    fractional exponents (the NaN fallback), both directions."""
    table = ce.variant_table(preset, GRID[::every])
    assert (table.select is None) == (every == 1)
    rng = np.random.default_rng(1)
    fn = jax.jit(ce.variant_step_rewards)
    want_fn = jax.jit(jax.vmap(
        lambda p, t, c, o, g, d: step_reward(RewardTerms(*t), collision=c, offroad=o, goal=g,
                                             direction=d, params=p),
        in_axes=(0, None, None, None, None, None)))
    fallbacks = 0
    for trial in range(300):
        terms = (jnp.float32(rng.choice([0.0, 1 / 3, 2 / 3, 1.0])),
                 jnp.float32(rng.uniform(-0.4, 1.0) if trial % 2 else rng.uniform(0.0, 1.0)),
                 jnp.float32(rng.choice([0.0, 0.25, 0.5, 0.75, 1.0])))
        c, o, g = (jnp.bool_(rng.random() < 0.3) for _ in range(3))
        d = jnp.int32(rng.integers(2))
        got = np.asarray(fn(table, terms, collision=c, offroad=o, goal=g, direction=d))
        want = np.asarray(want_fn(table.params, terms, c, o, g, d))
        assert not np.isnan(got).any()
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-5)
        assert np.array_equal(np.isneginf(got), np.isneginf(want))
        fallbacks += preset == "reference" and float(terms[1]) < 0 and not bool(g)
    assert preset == "paper" or fallbacks > 20


def _own_reward_params(names, thetas, preset, pedestrian=None):
    return stack_params([make_params(preset, t or (0, 0, 0), "shaped" if t else "fixed",
                                     pedestrian=pedestrian) for t in thetas])


@pytest.mark.parametrize("preset", ["paper", "reference"])
def test_cross_returns_equal_the_envs_own_rewards(shared_data, preset):
    """On a tiny zoo of published models, each policy's return under its own variant's column
    equals the env's own reward summed in the same rollout, and the return of an independent
    step-by-step env rollout of it, episode by episode (where no near-tie of Q-values could send
    the two programs' float32 rounding down different paths)."""
    from jaxcross.zoo import load

    names = ["fixed", "1.0_1.0_1.0", "0.33_3.0_2.0", "3.0_0.5_0.33"]
    zoo = load(shared_data / "reference_zoo.safetensors")
    idx = np.asarray([zoo.info(n).index for n in names])
    layers, shift, scale = ev.zoo_layers(zoo)
    layers = [(w[idx], b[idx]) for w, b in layers]
    thetas = [zoo.info(n).theta for n in names]
    params = _own_reward_params(names, thetas, preset)
    table = ce.variant_table(preset, thetas[1:])
    seed, episodes = 11, 3
    cross = ce.cross_returns(layers, shift, scale, params, table, episodes=episodes, seed=seed,
                             models_per_batch=2)
    assert cross.returns.shape == (4, 3, 2 * episodes)
    spawn, steps = ev.episode_tables(seed, episodes)
    compared = 0
    for k in range(len(names)):
        if k > 0:  # a shaped model: its own variant is column k − 1
            np.testing.assert_allclose(cross.returns[k, k - 1], cross.own[k], rtol=1e-5)
            assert np.array_equal(np.isneginf(cross.returns[k, k - 1]), np.isneginf(cross.own[k]))
        one = [(w[k], b[k]) for w, b in layers]
        rec = oracle_rollout(one, shift, scale, jax.tree.map(lambda x, k=k: x[k], params),
                             spawn, steps)
        sure = ~rec["near_tie"].any(-1).reshape(-1)
        compared += sure.sum()
        env_return = np.where(rec["alive"], rec["reward"], 0.0).sum(-1).reshape(-1)
        np.testing.assert_allclose(cross.own[k][sure], env_return[sure], rtol=1e-5)
        collided = (rec["alive"] & rec["collision"]).any(-1).reshape(-1)
        assert np.array_equal(cross.collided[k][sure], collided[sure])
        if k > 0:
            np.testing.assert_allclose(cross.returns[k, k - 1][sure], env_return[sure],
                                       rtol=1e-5)
    assert compared >= 3 * len(names)  # most episodes have no near-tie
    neginf = np.isneginf(cross.returns)
    assert not (neginf & ~cross.collided[:, None, :]).any()  # −∞ only after a collision ...
    assert neginf.any() == (preset == "reference")  # ... and only in the reference preset
    assert not np.isnan(cross.returns).any()  # nothing is NaN


def test_paired_rule_on_hand_made_numbers():
    win = ce.paired_outcomes
    assert win([2.0, 3.0, 4.0], [1.0, 2.0, 3.0]) == 1  # a constant difference: SE 0
    assert win([1.0, 2.0, 3.0], [2.0, 3.0, 4.0]) == -1
    assert win([5.0, 5.0], [5.0, 5.0]) == 0  # identical: a tie
    # d = [0, 2]: mean 1, sd √2, SE 1: 1 > 2·1 fails, a tie
    assert win([0.0, 2.0], [0.0, 0.0]) == 0
    # d = [1, 1, 1, 3]: mean 1.5, sd 1, SE 0.5: 1.5 > 1, a win
    assert win([1.0, 1.0, 1.0, 3.0], [0.0, 0.0, 0.0, 0.0]) == 1
    # d = [1, 1, 1, 5]: mean 2, sd 2, SE 1: exactly 2 SE is not more than 2 SE
    assert win([1.0, 1.0, 1.0, 5.0], [0.0] * 4) == 0
    assert win([1.0, 1.0, 1.0, 5.0], [0.0] * 4, z=1.9) == 1
    # the mask drops episodes; fewer than two left is a tie
    assert win([0.0, 2.0, 9.0], [0.0, 0.0, 0.0], mask=[False, True, True]) == 0
    assert win([1.0, 1.0, 9.0], [0.0, 0.0, 0.0], mask=[True, True, False]) == 1
    assert win([1.0, 1.0], [0.0, 0.0], mask=[True, False]) == 0
    # vectorised over leading axes
    out = win(np.array([[2.0, 3.0], [0.0, 2.0]]), np.zeros((2, 2)))
    assert out.tolist() == [1, 0]


def test_cross_statistics_on_hand_made_returns():
    """Three policies, three rewards, four episodes. Under R0 π0 beats π1 and ties π2 (its
    lead is more than 1 but not 2 standard errors); under R1 π1 loses to π2; under R2 π2 beats
    both. A −∞ return (π0 under R2 in episode 0) loses to any finite one and leaves no NaN."""
    r = np.zeros((3, 3, 4))
    r[0, 0], r[1, 0], r[2, 0] = [5, 5, 5, 5], [1, 1, 1, 1], [4, 4, 4, 5.5]
    r[0, 1], r[1, 1], r[2, 1] = [0, 0, 0, 0], [2, 2, 2, 2], [3, 3, 3, 3]
    r[0, 2], r[1, 2], r[2, 2] = [-np.inf, 0, 0, 0], [0, 0, 0, 0], [1, 1, 1, 1]
    collided = np.zeros((3, 4), bool)
    collided[0, 0] = True
    s = ce.cross_statistics(r, collided)
    assert s["outcome"].tolist() == [[0, 1, 0], [1, 0, -1], [1, 1, 0]]
    assert s["own_best"].tolist() == [True, False, True]
    assert s["own_best_share"] == pytest.approx(2 / 3)
    assert s["pairwise_win_rate"] == pytest.approx((1 + 0.5 + 1 + 0 + 1 + 1) / 6)
    assert s["collision_rate"].tolist() == [0.25, 0, 0]
    value = s["collision_value"][2]
    assert value < 0 and math.isnan(s["collision_value"][0])
    assert np.isfinite(s["mean_return"]).all()
    assert s["mean_return"][0, 2] == pytest.approx(value / 4)
    # collision-free: π0's collided episode is dropped from every pair with π0
    assert s["outcome_collision_free"][2].tolist() == [1, 1, 0]
    # best by mean return: R0 π0, R1 and R2 π2
    assert ce.best_policies(s["mean_return"], ["a", "b", "c"]) == [
        {"policy": "c", "rewards": 2}, {"policy": "a", "rewards": 1}]
    tied = r.copy()
    tied[2, 0] = 5.0  # exact ties of the best mean all count
    assert ce.best_policies(ce.cross_statistics(tied, collided)["mean_return"],
                            ["a", "b", "c"])[0] == {"policy": "c", "rewards": 3}


def test_reward_agreement_on_hand_made_means():
    """Rewards that order the policies alike agree fully whatever their scale; two rewards that
    order them oppositely disagree fully; a third that ranks them as the first sits between;
    rank ties take their mean rank; a reward that tells no policy apart is left out."""
    quality = np.array([[0.0], [1.0], [2.0], [3.0]])
    assert ce.reward_agreement(np.hstack([quality, 10 * quality - 5])) == pytest.approx(1.0)
    assert ce.reward_agreement(np.hstack([quality, -quality])) == pytest.approx(-1.0)
    assert ce.reward_agreement(np.hstack([quality, -quality, quality])) == pytest.approx(-1 / 3)
    tied = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 1.0], [3.0, 1.0]])  # ranks 1.5 1.5 3.5 3.5
    assert ce.reward_agreement(tied) == pytest.approx(np.corrcoef([1, 2, 3, 4],
                                                                  [1.5, 1.5, 3.5, 3.5])[0, 1])
    flat = np.hstack([quality, -quality, np.ones((4, 1))])
    assert ce.reward_agreement(flat) == pytest.approx(-1.0)
    assert math.isnan(ce.reward_agreement(quality))


def test_skill_and_lean_recover_a_hand_made_split():
    """Means built as grand + skill + reward + lean on the diagonal (a rest that sums to 0 over
    every row and column) give back exactly those parts; policies that differ in skill only
    lean 0; a non-square matrix is refused by name."""
    skill = np.array([-2.0, 0.5, 1.5])
    reward = np.array([3.0, -1.0, -2.0])
    lean = 0.6 * (np.eye(3) - 1 / 3)  # each policy 0.4 better under its own reward than elsewhere
    mean = 10.0 + skill[:, None] + reward[None, :] + lean
    split = ce.skill_and_lean(mean)
    assert split["skill"] == pytest.approx(skill)
    assert split["lean"] == pytest.approx(np.full(3, 0.4))
    assert split["own_lean"] == pytest.approx(0.4)
    assert split["skill_sd"] == pytest.approx(skill.std())
    assert split["rest_sd"] == pytest.approx(lean.std())
    skill_only = ce.skill_and_lean(mean - lean)
    assert skill_only["own_lean"] == pytest.approx(0.0, abs=1e-12)
    assert skill_only["rest_sd"] == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="square"):
        ce.skill_and_lean(mean[:, :2])


def test_replicate_comparison_on_hand_made_returns():
    """Policy 0 equals its replicate, policy 1 is one point better than its replicate under its
    own reward on every episode (with noise), policy 2 one point worse: one tie, one win, one
    loss. Against the replicate's other policies each wins where its own reward says so; a
    replicate of another shape is refused."""
    rng = np.random.default_rng(0)
    n = 50
    base = rng.normal(0.0, 1.0, (3, 3, n))
    replicate = base.copy()
    replicate[1, 1] -= 1.0 + rng.normal(0.0, 0.1, n)
    replicate[2, 2] += 1.0 + rng.normal(0.0, 0.1, n)
    out = ce.replicate_comparison(base, replicate)
    assert out["outcome"].tolist() == [0, 1, -1]
    assert out["differs"] == pytest.approx(2 / 3)
    assert out["win"] == pytest.approx(1 / 3) and out["loss"] == pytest.approx(1 / 3)
    assert out["pairwise_same_variant"] == pytest.approx(0.5)
    expected = np.mean([(ce.paired_outcomes(base[i, i], replicate[j, i]) + 1) / 2
                        for i in range(3) for j in range(3) if i != j])
    assert out["pairwise_other_variants"] == pytest.approx(expected)
    same = ce.replicate_comparison(base, base)
    assert same["differs"] == 0.0 and same["pairwise_same_variant"] == 0.5
    with pytest.raises(ValueError, match="one shape"):
        ce.replicate_comparison(base, base[:, :, :10])


def test_identical_copies_tie(shared_data, tmp_path):
    """A zoo of two identical copies of one model (under two θ names): every comparison is a
    tie, so the pairwise win rate is 50% and each copy is best under its own reward."""
    run = tiny_zoo(shared_data, tmp_path / "zoo", ["1.0_1.0_1.0", "1.0_1.0_1.0"],
                   rename=["1.0_1.0_1.0", "3.0_0.33_1.0"])
    out, fig = tmp_path / "cross.json", tmp_path / "cross.png"
    r = subprocess.run([sys.executable, "-m", "jaxcross.evaluate", str(run), "--cross",
                        "--episodes", "3", "--seed", "2", "--json", str(out), "--plot", str(fig),
                        "--replicate", str(run)],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[0].startswith(f"zoo {run}")
    assert "own-best share 100.0%, pairwise win rate 50.0%" in r.stdout
    data = json.loads(out.read_text())
    assert data["policies"] == ["1.0_1.0_1.0", "3.0_0.33_1.0"] == data["rewards"]
    assert data["own_best_share"] == 1.0 and data["pairwise_win_rate"] == 0.5
    assert data["collision_free"] == {"own_best_share": 1.0, "pairwise_win_rate": 0.5}
    assert data["median_own_rank"] == 1.0 and data["reward_agreement"] == "nan"  # no order at all
    assert data["skill_sd"] == data["own_lean"] == data["rest_sd"] == 0.0  # copies: no lean
    assert data["replicate"] == {"differs": 0.0, "win": 0.0, "loss": 0.0,  # itself, replicated
                                 "pairwise_same_variant": 0.5, "pairwise_other_variants": 0.5}
    assert data["episodes"] == 6 and data["seed"] == 2 and data["preset"] == "paper"
    m = np.asarray(data["mean_return"])
    assert m.shape == (2, 2) and m[0, 0] == m[1, 0] and m[0, 1] == m[1, 1]
    assert fig.read_bytes()[:4] == b"\x89PNG"


def test_cross_evaluation_of_different_policies_and_the_fixed_row(shared_data, tmp_path):
    from jaxcross.zoo import load

    names = ["fixed", "0.33_0.33_0.33", "3.0_3.0_3.0", "1.0_1.0_1.0"]
    zoo = load(tiny_zoo(shared_data, tmp_path / "zoo", names))
    result = ce.cross_evaluate_zoo(zoo, "reference", episodes=4, seed=1, pedestrian="slow")
    assert result["pedestrian"] == "slow" and result["policies"] == names[1:]
    assert list(result["others"]) == ["fixed"] and len(result["others"]["fixed"]["mean_return"])
    assert np.isfinite(np.asarray(result["mean_return"])).all()
    assert 0.0 <= result["own_best_share"] <= 1.0 and 0.0 <= result["pairwise_win_rate"] <= 1.0
    assert sum(b["rewards"] for b in result["best_policies"]) >= 3
    own = result["own"]["3.0_3.0_3.0"]
    assert {"own_best", "own_rank", "beaten_by", "collision_rate"} <= set(own)
    json.dumps(strict_json(result), allow_nan=False)  # strict JSON


def test_cross_heat_map(tmp_path):
    from matplotlib import image as mpimg

    from jaxcross.view import plots

    rng = np.random.default_rng(0)
    n = 125
    mean = rng.normal(size=(n, n)) + 3 * np.eye(n)
    mean[7] -= 100  # a colliding policy must not flatten the others
    names = [v.name for v in variant_grid()]
    result = {"mean_return": mean.tolist(), "policies": names, "rewards": names,
              "others": {"fixed": {"mean_return": rng.normal(size=n).tolist()}},
              "own_best_share": 0.5, "pairwise_win_rate": 0.6}
    img = mpimg.imread(plots.plot_cross_returns(result, tmp_path / "cross.png"))
    assert min(img.shape[:2]) > 800 and float(img[..., :3].std()) > 0.05
    norm = plots.column_normalised(mean)
    assert norm.max(axis=0).tolist() == [1.0] * n and (norm >= 0).all()
    assert np.median(norm[np.arange(n) != 7]) > 0.1


def test_a_replicate_of_other_variants_or_without_cross_is_refused(shared_data, tmp_path):
    run = tiny_zoo(shared_data, tmp_path / "zoo", ["1.0_1.0_1.0", "3.0_3.0_3.0"])
    other = tiny_zoo(shared_data, tmp_path / "other", ["1.0_1.0_1.0", "0.33_0.33_0.33"])

    def evaluate(*flags):
        return subprocess.run([sys.executable, "-m", "jaxcross.evaluate", str(run), *flags],
                              cwd=ROOT, capture_output=True, text=True, timeout=300)

    r = evaluate("--cross", "--episodes", "1", "--replicate", str(other))
    assert r.returncode == 2 and "the replicate must hold the same shaped variants" in r.stderr
    assert "Traceback" not in r.stderr
    r = evaluate("--replicate", str(run))
    assert r.returncode == 2 and "--replicate needs --cross" in r.stderr
