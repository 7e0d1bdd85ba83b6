"""Cross-evaluation: is each variant's policy the best one under its own reward?

Every policy of a zoo plays greedily on the same episodes (``jaxcross.learn.evaluate``'s draw
tables, both directions), and inside that one rollout each step's reward is added up under every
variant's reward as well as the policy's own: ``returns[policy, reward, episode]``. The reward
is a sum of per-step terms, so this is exact; ``variant_step_rewards`` computes all variants'
step rewards from the 15 powered terms (3 terms × 5 exponents) instead of 125 × 3 powers, with
the rest of ``jaxcross.core.reward.step_reward`` (both presets' quirks, the NaN fallback, −∞
collisions) applied per variant.

Statistics (``cross_statistics``), for the shaped policies πᵢ and their rewards Rᵢ:

* πᵢ is compared with every other πⱼ under Rᵢ, paired by episode: the difference counts only
  when |mean paired difference| > 2 standard errors of the paired difference
  (``paired_outcomes``), otherwise it is a tie;
* own-best share: the share of variants whose πᵢ no πⱼ beats under Rᵢ;
* pairwise win rate: win 1, tie 0.5, loss 0, averaged over all ordered pairs i ≠ j;
* both again on collision-free episodes only (those where neither policy of the pair collided);
* skill and lean (``skill_and_lean``): the mean-return matrix [policy, reward] split into what
  every reward values alike in a policy (its main effect, the policy's skill), what each reward
  adds to every policy (the reward's main effect) and the rest; a policy's lean is that rest
  under its own reward, how much better it does there than its skill and the reward predict.
  Specialised variants lean far more than their skills spread; variants that differ in skill
  only have a lean near 0 and a spread that decides the own-best test;
* against a replicate (``replicate_comparison``: the same variants trained again, at another
  seed, played on the same episodes): under its own reward, how often a variant differs
  beyond two standard errors from its own replicate, and its pairwise win rate against the
  replicate's other variants beside that against its own. Training noise alone makes a
  variant differ from its replicate; a variant that learned its reward beats the other
  rewards' policies more often than it beats its own retrained;
* a −∞ return (a reference-preset collision) loses to any finite one: for the statistics it
  counts as ``collision_value`` of its reward, the lowest finite return under that reward minus
  the spread of the finite returns, minus 1; collisions are counted separately per policy.

The fixed-reward model is no part of the comparison; it is reported as a row for information.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.stats import rankdata

from jaxcross.core.presets import make_params
from jaxcross.core.reward import with_penalties
from jaxcross.core.types import EnvParams, stack_params
from jaxcross.learn.evaluate import HORIZON, params_for_models, rollout_layers, zoo_layers
from jaxcross.spec import THETAS, theta_to_exponent, variant_name

Z_SIGNIFICANT = 2.0  # a paired difference counts beyond this many standard errors
TOP_POLICIES = 10


class VariantTable(NamedTuple):
    """The rewards of V variants of one preset, for ``variant_step_rewards``."""

    params: EnvParams  # stacked [V]
    exponents: jax.Array  # float [3, 5]: the exponent of θ = −2..2 per term
    select: jax.Array | None  # float [V, 125] one-hot: variant v's cell of the θ grid (speed
    #                            slowest); None when the variants are the whole grid in order
    goal_p: jax.Array  # float []: the preset's goal-step p (NaN: no swap), the same for all


def variant_table(preset: str, thetas: Sequence[Sequence[int]]) -> VariantTable:
    """The shaped rewards of the θ triples ``thetas`` in ``preset``."""
    params = stack_params([make_params(preset, tuple(t), reward="shaped") for t in thetas])
    index = np.asarray(thetas, np.int32).reshape(-1, 3) + 2
    dtype = params.exponents.dtype
    exponents = jnp.asarray(np.tile(theta_to_exponent(np.asarray(THETAS)), (3, 1)), dtype)
    gathered = np.asarray(exponents)[np.arange(3)[None, :], index]
    if not np.array_equal(gathered, np.asarray(params.exponents)):
        raise AssertionError("variant exponents do not match the θ table")
    goal_p = np.asarray(params.goal_p_value)
    if not (np.all(np.isnan(goal_p)) or np.all(goal_p == goal_p[0])):
        raise ValueError("variants of one table must share the goal-step p")
    for name in EnvParams.__dataclass_fields__:
        leaf = np.asarray(getattr(params, name))
        if name not in ("exponents", "goal_bonus") and not (
                (leaf == leaf[:1]) | (np.isnan(leaf) & np.isnan(leaf[:1]))).all():
            raise ValueError(f"variants of one table must share EnvParams.{name}")
    cell = (index[:, 0] * 5 + index[:, 1]) * 5 + index[:, 2]
    grid = np.array_equal(cell, np.arange(125))
    select = None if grid else jnp.asarray(np.eye(125)[cell], dtype)
    return VariantTable(params, exponents, select, jnp.asarray(goal_p[0], dtype))


def variant_step_rewards(table: VariantTable, terms, *, collision, offroad, goal,
                         direction) -> jax.Array:
    """float [V]: one step's reward under every variant of ``table``, equal to
    ``jaxcross.core.reward.step_reward`` of each variant's params. ``terms``: (speed, position,
    steering) of the step (the env's ``info`` terms).

    The utility of all 125 cells of the θ grid is a broadcast sum of the 15 powered terms
    (with the linear NaN fallback), picked per variant by a one-hot product unless the variants
    are the grid itself; the penalties and the goal step (shared by the variants of a preset)
    and the bonus follow — no gathers, which are slow in a vmapped loop on a CPU."""
    speed, position, steering = (jnp.asarray(t, table.exponents.dtype) for t in terms)
    swap = goal & ~jnp.isnan(table.goal_p)
    position = jnp.where(swap, table.goal_p, position)
    powered = jnp.power(jnp.stack([speed, position, steering])[:, None], table.exponents) - 1.0
    utility = (powered[0][:, None, None] + powered[1][None, :, None]) + powered[2][None, None, :]
    linear = speed + position + steering - 3.0
    shaped = jnp.where(jnp.isnan(utility), linear, utility).reshape(125)
    if table.select is not None:  # finite values: a one-hot product picks them exactly
        shaped = table.select @ shaped
    return with_penalties(shaped, collision=collision, offroad=offroad, goal=goal,
                          direction=direction, params=table.params)


class CrossReturns(NamedTuple):
    """Per-episode results of a cross-evaluation rollout (episodes: both directions, flat)."""

    returns: np.ndarray  # [models, V, episodes] return under each variant's reward
    own: np.ndarray  # [models, episodes] return under the model's own rollout params
    collided: np.ndarray  # [models, episodes]
    goal: np.ndarray  # [models, episodes]


def cross_returns(layers, shift, scale, params: EnvParams, table: VariantTable, *,
                  episodes: int = 200, seed: int = 0, horizon: int = HORIZON,
                  models_per_batch: int = 16, shield: bool = False) -> CrossReturns:
    """Stacked models played greedily (through the safety shield with ``shield``) in their
    stacked ``params`` (which set the pedestrian and the episode length; the variants must
    share them), returns under every variant."""
    acc = rollout_layers(layers, shift, scale, params, episodes=episodes, seed=seed,
                         horizon=horizon, models_per_batch=models_per_batch,
                         variant_reward=variant_step_rewards, variants=table, shield=shield)
    flat = lambda x: x.reshape(x.shape[0], -1, *x.shape[3:])  # noqa: E731
    returns = np.moveaxis(flat(acc["variant_returns"]), 2, 1)
    return CrossReturns(returns, flat(acc["return"]), flat(acc["collision"]), flat(acc["goal"]))


def paired_outcomes(a, b, mask=None, z: float = Z_SIGNIFICANT) -> np.ndarray:
    """Paired comparison along the last axis: +1 where ``a`` beats ``b`` (mean of a − b more
    than ``z`` standard errors of the paired difference above 0), −1 where it loses, 0 a tie.
    ``mask`` keeps only some episodes (fewer than 2 kept: a tie). Inputs must be finite."""
    d = np.asarray(a, float) - np.asarray(b, float)
    keep = np.ones(d.shape, bool) if mask is None else np.broadcast_to(mask, d.shape)
    n = keep.sum(axis=-1)
    safe_n = np.maximum(n, 1)
    mean = np.where(keep, d, 0.0).sum(axis=-1) / safe_n
    var = np.where(keep, (d - mean[..., None]) ** 2, 0.0).sum(axis=-1) / np.maximum(n - 1, 1)
    se = np.sqrt(var / safe_n)
    significant = (n >= 2) & (np.abs(mean) > z * se)
    return np.where(significant, np.sign(mean), 0).astype(int)


def collision_values(returns: np.ndarray) -> np.ndarray:
    """Per reward (axis 1 of [policies, rewards, episodes]): the finite stand-in of a −∞ return,
    below every finite return under that reward (NaN where no return is −∞)."""
    finite = np.isfinite(returns)
    low = np.where(finite, returns, np.inf).min(axis=(0, 2))
    high = np.where(finite, returns, -np.inf).max(axis=(0, 2))
    low, high = np.where(np.isfinite(low), low, 0.0), np.where(np.isfinite(high), high, 0.0)
    value = low - (high - low) - 1.0
    return np.where(np.isneginf(returns).any(axis=(0, 2)), value, np.nan)


def _finite(returns: np.ndarray, values: np.ndarray) -> np.ndarray:
    if np.isnan(returns).any() or np.isposinf(returns).any():
        raise ValueError("returns must be finite or -inf")
    return np.where(np.isneginf(returns), np.nan_to_num(values)[None, :, None], returns)


def cross_statistics(returns, collided, z: float = Z_SIGNIFICANT) -> dict:
    """The comparison of P policies under their own P rewards. ``returns[j, i, e]``: policy j
    under reward i (the reward of policy i) on episode e; ``collided[j, e]``. Returns arrays:
    ``outcome[i, j]`` (+1: πᵢ beats πⱼ under Rᵢ), its collision-free twin, the mean-return
    matrix [policy, reward], own-best flags, the shares and win rates."""
    returns = np.asarray(returns, float)
    collided = np.asarray(collided, bool)
    p = returns.shape[0]
    if returns.shape[1] != p or collided.shape != (p, returns.shape[2]):
        raise ValueError(f"need returns [P, P, n] and collided [P, n]; got {returns.shape} and "
                         f"{collided.shape}")
    values = collision_values(returns)
    finite = _finite(returns, values)
    outcome = np.zeros((p, p), int)
    outcome_free = np.zeros((p, p), int)
    for i in range(p):
        own = finite[i, i][None, :]
        outcome[i] = paired_outcomes(own, finite[:, i], z=z)
        free = ~collided[i][None, :] & ~collided
        outcome_free[i] = paired_outcomes(own, finite[:, i], mask=free, z=z)
    off = ~np.eye(p, dtype=bool)

    def shares(o):
        own_best = ~((o < 0) & off).any(axis=1)
        score = (o + 1) / 2.0
        pairwise = float(score[off].mean()) if p > 1 else float("nan")
        return own_best, float(own_best.mean()), pairwise

    own_best, own_share, pairwise = shares(outcome)
    own_best_free, own_share_free, pairwise_free = shares(outcome_free)
    mean = finite.mean(axis=2)
    return {"outcome": outcome, "outcome_collision_free": outcome_free, "mean_return": mean,
            "own_best": own_best, "own_best_share": own_share, "pairwise_win_rate": pairwise,
            "own_best_collision_free": own_best_free, "own_best_share_collision_free":
            own_share_free, "pairwise_win_rate_collision_free": pairwise_free,
            "collision_value": values, "collision_rate": collided.mean(axis=1)}


def replicate_comparison(returns, replicate, z: float = Z_SIGNIFICANT) -> dict:
    """Each variant's policy against a replicate's, under its own reward, paired by episode.
    ``returns[j, i, e]``: policy j of the zoo under reward i; ``replicate[j, i, e]``: the
    replicate's policy j (the same variant trained again) on the same episodes. −∞ returns
    count as the finite stand-in of both zoos together (``collision_values``)."""
    returns, replicate = np.asarray(returns, float), np.asarray(replicate, float)
    p = returns.shape[0]
    if returns.shape != replicate.shape or returns.shape[1] != p:
        raise ValueError(f"need two [P, P, n] return arrays of one shape; got {returns.shape} "
                         f"and {replicate.shape}")
    both = np.concatenate([returns, replicate])
    both = _finite(both, collision_values(both))
    own, other = both[:p], both[p:]
    versus = np.stack([paired_outcomes(own[i, i][None, :], other[:, i], z=z) for i in range(p)])
    same, off = np.diag(versus), ~np.eye(p, dtype=bool)  # πᵢ against its own replicate
    score = lambda o: float(((o + 1) / 2.0).mean()) if o.size else float("nan")  # noqa: E731
    return {"outcome": same, "differs": float(np.mean(same != 0)), "win": float(np.mean(same > 0)),
            "loss": float(np.mean(same < 0)), "pairwise_same_variant": score(same),
            "pairwise_other_variants": score(versus[off])}


def best_policies(mean: np.ndarray, names: Sequence[str], top: int = TOP_POLICIES) -> list[dict]:
    """The policies with the highest mean return under the most rewards (columns of ``mean``
    [policy, reward]; exact ties all count): [{"policy", "rewards"}], most first."""
    best = mean == mean.max(axis=0, keepdims=True)
    counts = best.sum(axis=1)
    order = sorted(range(len(names)), key=lambda j: (-counts[j], j))
    return [{"policy": names[j], "rewards": int(counts[j])} for j in order[:top] if counts[j]]


def _own_rank(mean: np.ndarray) -> np.ndarray:
    """1 + how many policies have a strictly higher mean return under each policy's reward."""
    diag = np.diag(mean)
    return 1 + (mean > diag[None, :]).sum(axis=0)


def reward_agreement(mean: np.ndarray) -> float:
    """How alike the rewards rank the policies: the mean Spearman correlation between every two
    rewards' orderings of the policies (columns of ``mean`` [policy, reward], ties at their mean
    rank). Near 1, the policies differ in something every reward values alike (safety, wasted
    steps), not in what the rewards trade differently: a policy best under its own reward is then
    best under all of them. NaN with fewer than two rewards that tell policies apart."""
    ranks = rankdata(np.asarray(mean, float), axis=0)
    spread = ranks.std(axis=0) > 0
    if spread.sum() < 2:
        return float("nan")
    corr = np.corrcoef(ranks[:, spread].T)
    return float(corr[~np.eye(len(corr), dtype=bool)].mean())


def skill_and_lean(mean: np.ndarray) -> dict:
    """The two-way additive split of ``mean`` [policy, reward] (square: policy i's own reward is
    column i): mean[j, i] = grand + skill[j] + reward[i] + rest[j, i]. Returns the spread of
    the skills (their standard deviation), the mean lean (rest[i, i]), the rest's standard
    deviation and per policy the lean, all in return points."""
    mean = np.asarray(mean, float)
    if mean.ndim != 2 or mean.shape[0] != mean.shape[1]:
        raise ValueError(f"need a square [policy, reward] matrix, got shape {mean.shape}")
    grand = mean.mean()
    skill = mean.mean(axis=1) - grand
    rest = mean - grand - skill[:, None] - (mean.mean(axis=0) - grand)[None, :]
    lean = np.diag(rest)
    return {"skill_sd": float(skill.std()), "own_lean": float(lean.mean()),
            "rest_sd": float(rest.std()), "lean": lean, "skill": skill}


def cross_evaluate_layers(layers, shift, scale, params: EnvParams, names: Sequence[str],
                          thetas: Sequence, preset: str, *, episodes: int = 200, seed: int = 0,
                          horizon: int = HORIZON, models_per_batch: int = 16,
                          z: float = Z_SIGNIFICANT, shield: bool = False,
                          replicate: np.ndarray | None = None) -> dict:
    """The cross-evaluation of stacked models: ``thetas[k]`` is model k's θ, None for the
    fixed-reward model (a row for information only); ``shield``: driven through the safety
    shield; ``replicate``: a replicate's shaped returns under the same rewards on the same
    episodes ([P, P, n], ``shaped_returns``), compared under "replicate". Returns the
    JSON-ready result."""
    shaped = [k for k, t in enumerate(thetas) if t is not None]
    if not shaped:
        raise ValueError("the cross-evaluation needs at least one shaped model")
    table = variant_table(preset, [thetas[k] for k in shaped])
    cross = cross_returns(layers, shift, scale, params, table, episodes=episodes, seed=seed,
                          horizon=horizon, models_per_batch=models_per_batch, shield=shield)
    index = np.asarray(shaped)
    stats = cross_statistics(cross.returns[index], cross.collided[index], z=z)
    policy_names = [names[k] for k in shaped]
    mean = stats["mean_return"]
    rank = _own_rank(mean)
    split = skill_and_lean(mean)
    result = {
        "episodes": int(cross.returns.shape[2]),
        "z": z,
        "policies": policy_names,
        "rewards": [variant_name(theta_to_exponent(np.asarray(thetas[k]))) for k in shaped],
        "own_best_share": stats["own_best_share"],
        "pairwise_win_rate": stats["pairwise_win_rate"],
        "collision_free": {"own_best_share": stats["own_best_share_collision_free"],
                           "pairwise_win_rate": stats["pairwise_win_rate_collision_free"]},
        "best_policies": best_policies(mean, policy_names),
        "reward_agreement": reward_agreement(mean),
        "median_own_rank": float(np.median(rank)),
        "skill_sd": split["skill_sd"],
        "own_lean": split["own_lean"],
        "rest_sd": split["rest_sd"],
        "own": {n: {"own_best": bool(stats["own_best"][k]),
                    "own_best_collision_free": bool(stats["own_best_collision_free"][k]),
                    "beaten_by": int((stats["outcome"][k] < 0).sum()),
                    "own_rank": int(rank[k]),
                    "skill": float(split["skill"][k]),
                    "lean": float(split["lean"][k]),
                    "collision_rate": float(stats["collision_rate"][k]),
                    "goal_rate": float(cross.goal[shaped[k]].mean())}
                for k, n in enumerate(policy_names)},
        "collision_value": [None if np.isnan(v) else float(v) for v in stats["collision_value"]],
        "mean_return": mean.tolist(),
        "others": {},
    }
    if replicate is not None:
        rep = replicate_comparison(cross.returns[index], replicate, z=z)
        result["replicate"] = {k: v for k, v in rep.items() if k != "outcome"}
    values = np.nan_to_num(stats["collision_value"])
    for k, t in enumerate(thetas):
        if t is None:
            row = np.where(np.isneginf(cross.returns[k]), values[:, None], cross.returns[k])
            result["others"][names[k]] = {"mean_return": row.mean(axis=1).tolist(),
                                          "collision_rate": float(cross.collided[k].mean()),
                                          "goal_rate": float(cross.goal[k].mean())}
    return result


def cross_evaluate_zoo(zoo, preset: str, *, episodes: int = 200, seed: int = 0,
                       pedestrian: str | None = None, z: float = Z_SIGNIFICANT,
                       shield: bool = False, replicate=None) -> dict:
    """``cross_evaluate_layers`` for a loaded ``jaxcross.zoo.Zoo`` (the preset's own pedestrian,
    or a named one); with ``replicate`` (a loaded zoo of the same shaped variants, trained
    again), ``replicate_comparison`` on the same episodes as well."""
    layers, shift, scale = zoo_layers(zoo)
    params = params_for_models(zoo.models, preset, pedestrian, **zoo.observation)
    thetas = [m.theta if m.reward == "shaped" else None for m in zoo.models]
    rep = None
    if replicate is not None:
        rep = shaped_returns(replicate, [t for t in thetas if t is not None], preset,
                             pedestrian, episodes=episodes, seed=seed, shield=shield)
    result = cross_evaluate_layers(layers, shift, scale, params, zoo.names, thetas, preset,
                                   episodes=episodes, seed=seed, z=z, shield=shield,
                                   replicate=rep)
    return {"pedestrian": pedestrian or "preset", **result}


def shaped_returns(zoo, thetas: Sequence, preset: str, pedestrian: str | None = None,
                   **rollout) -> np.ndarray:
    """[P, P, n]: a zoo's shaped policies under the rewards of ``thetas`` (``cross_returns``'s
    ``returns``); ValueError unless the zoo's shaped variants are those θ, in that order."""
    shaped = [k for k, m in enumerate(zoo.models) if m.reward == "shaped"]
    if [tuple(zoo.models[k].theta) for k in shaped] != [tuple(t) for t in thetas]:
        raise ValueError("the replicate must hold the same shaped variants as the zoo (the same "
                         "θ, in the same order)")
    layers, shift, scale = zoo_layers(zoo)
    layers = [(w[np.asarray(shaped)], b[np.asarray(shaped)]) for w, b in layers]
    params = params_for_models([zoo.models[k] for k in shaped], preset, pedestrian,
                               **zoo.observation)
    return cross_returns(layers, shift, scale, params, variant_table(preset, thetas),
                         **rollout).returns


def summary_lines(result: dict) -> list[str]:
    """Human-readable lines of a cross-evaluation result."""
    free = result["collision_free"]
    top = ", ".join(f"{b['policy']} ({b['rewards']})" for b in result["best_policies"][:5])
    n = len(result["policies"])
    return [
        f"{n} policies × {n} rewards, {result['episodes']} episodes, paired "
        f"{result['z']:g}-SE rule",
        f"own-best share {result['own_best_share']:.1%}, pairwise win rate "
        f"{result['pairwise_win_rate']:.1%}",
        f"collision-free episodes: own-best share {free['own_best_share']:.1%}, pairwise win "
        f"rate {free['pairwise_win_rate']:.1%}",
        f"best under the most rewards: {top}",
        f"rewards' agreement on the policies' order (mean Spearman ρ): "
        f"{result['reward_agreement']:.2f}; each policy's median rank under its own reward: "
        f"{result['median_own_rank']:g} of {n} (chance: {(n + 1) / 2:g})",
        f"skill and lean (return points): the policies' skills spread by sd "
        f"{result['skill_sd']:.2f}; a policy's lean towards its own reward is "
        f"{result['own_lean']:+.2f} on average (the rest's sd {result['rest_sd']:.2f})",
    ] + _replicate_lines(result.get("replicate"))


def _replicate_lines(rep: dict | None) -> list[str]:
    if rep is None:
        return []
    return [f"against the replicate (the same variants trained again): under its own reward a "
            f"variant differs from its replicate in {rep['differs']:.1%} (wins {rep['win']:.1%}, "
            f"loses {rep['loss']:.1%}); pairwise win rate {rep['pairwise_other_variants']:.1%} "
            f"against the replicate's other variants, {rep['pairwise_same_variant']:.1%} "
            f"against its own"]
