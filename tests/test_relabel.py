"""Phase 2's multi-head learner on relabelled transitions: the relabelled rewards are the env's
rewards, the heads are plain MLPs, every head learns its own reward, and a small zoo run gives
variants that differ in weights and in how they drive."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from conftest import SMALL_ZOO_GROUP

import jaxcross
from jaxcross.core.presets import WALKERS, make_params, variant_grid
from jaxcross.core.types import stack_params
from jaxcross.learn import dqn, relabel, sharding, trainer

_RESET = jax.jit(jax.vmap(jaxcross.reset_to, in_axes=(0, None, 0)))
_STEP = jax.jit(jax.vmap(jaxcross.step, in_axes=(0, 0, 0, None)))


def _random_transitions(params, n: int, seed: int):
    """``n`` random steps of random states (random car positions and last moves, pedestrians
    close to the car so collisions happen) under one params; the env's own rewards and info."""
    rng = np.random.default_rng(seed)
    direction = rng.integers(0, 2, n)
    _, states = _RESET(jax.random.split(jax.random.key(seed), n), params,
                       jnp.asarray(direction, jnp.int32))
    car = np.stack([rng.integers(0, 600, n), rng.integers(150, 330, n)], -1)
    at_goal = rng.random(n) < 0.2  # next to the goal, so the goal step and its bonus occur
    car[at_goal] = np.where(direction[at_goal, None] == 0, [585, 265], [-55, 185])
    ped = car + rng.integers(-40, 60, (n, 2))
    states = states.replace(car=jnp.asarray(car, jnp.int32),
                            last_move=jnp.asarray(rng.integers(-3, 4, (n, 2)), jnp.int32),
                            ped=jnp.asarray(ped, states.ped.dtype))
    actions = jnp.asarray(rng.integers(0, 25, n), jnp.int32)
    keys = jax.random.split(jax.random.key(seed + 1), n)
    _, _, reward, _, _, info = _STEP(keys, states, actions, params)
    return states, reward, info


@pytest.mark.parametrize("preset", ["paper", "reference"])
def test_relabelled_rewards_equal_the_envs_rewards_term_by_term(preset):
    variants = [make_params(preset, v.theta) for v in variant_grid()[::7]]
    variants.append(make_params(preset, (0, 0, 0), reward="fixed"))
    stacked = stack_params(variants)
    collisions = goals = 0
    for i, params in enumerate(variants):
        states, reward, info = _random_transitions(params, 300, seed=i)
        terms = jnp.stack([info["speed_term"], info["position_term"], info["steering_term"]], -1)
        flags = jnp.stack([info["collision"], info["offroad"], info["goal"]], -1)
        # one variant at a time, and all of them at once (the learner's broadcasting path)
        one = relabel.relabel(terms, flags, states.direction, params)
        every = relabel.relabel(terms, flags, states.direction, relabel.expand(stacked, 1))
        np.testing.assert_array_equal(np.asarray(one), np.asarray(reward))
        np.testing.assert_array_equal(np.asarray(every[i]), np.asarray(reward))
        collisions += int(info["collision"].sum())
        goals += int(info["goal"].sum())
    assert collisions > 20 and goals > 20  # the special rewards were really exercised


def test_head_nets_are_the_multi_head_q_values_as_plain_mlps():
    online = dqn.init_network(jax.random.key(0), (64, 64))
    heads = relabel.heads_from_net(online, 3)
    heads["heads"]["kernel"] = heads["heads"]["kernel"] + jax.random.normal(
        jax.random.key(1), heads["heads"]["kernel"].shape) * 0.1
    features = jax.random.uniform(jax.random.key(2), (5, 14)) * 400
    q_all = relabel.all_heads(heads, features)
    nets = relabel.head_nets(heads)
    apply = dqn.QNetwork((64, 64)).apply
    for h in range(3):
        q = apply(jax.tree.map(lambda x, h=h: x[h], nets), features)
        np.testing.assert_allclose(np.asarray(q), np.asarray(q_all[:, h]), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(relabel.own_heads(heads, features, jnp.array(
        [0, 1, 2, 1, 0]))), np.asarray(q_all[jnp.arange(5), jnp.array([0, 1, 2, 1, 0])]),
        rtol=1e-5, atol=1e-5)


def test_action_gap_is_the_best_valid_value_minus_the_taken_ones():
    q = jax.random.normal(jax.random.key(0), (4, 3, 25))
    features = jnp.zeros((4, 14)).at[:, :2].set(jnp.array([[300, 240], [0, 240], [620, 240],
                                                           [300, 152]]))
    mask = dqn.next_action_mask(features)
    assert not np.all(mask)  # the edge positions mask some actions out
    greedy = dqn.masked_argmax(q[:, 0], mask)
    gap = relabel.action_gap(q, greedy, features)
    np.testing.assert_allclose(np.asarray(gap[:, 0]), 0.0, atol=1e-6)
    want = np.max(np.where(np.asarray(mask)[:, None], np.asarray(q), -np.inf), -1) - np.asarray(
        q)[np.arange(4), :, np.asarray(greedy)]
    np.testing.assert_allclose(np.asarray(gap), want, rtol=1e-6)
    assert np.all(np.asarray(gap) >= -1e-6)


def test_advantage_learning_takes_alpha_times_the_action_gap_off_each_heads_target():
    """The loss with α equals the plain loss on rewards lowered by α·(V(s) − Q(s, a)) of the
    target network: the TD target changes by exactly that, head by head."""
    online = relabel.heads_from_net(dqn.init_network(jax.random.key(0), (16, 16)), 3)
    target = jax.tree.map(lambda x: x + 0.05 * jax.random.normal(jax.random.key(1), x.shape),
                          online)
    b = 6
    obs = jax.random.uniform(jax.random.key(2), (b, 14)) * 400
    batch = (obs, jnp.arange(b, dtype=jnp.int32) * 4 % 25,
             jax.random.uniform(jax.random.key(3), (b, 14)) * 400,
             jnp.array([False, True, False, False, True, False]), jnp.full(b, 0.99))
    rewards = jax.random.normal(jax.random.key(4), (b, 3))
    plain, with_gap = (trainer.LearnerConfig(action_gap=a) for a in (0.0, 0.6))
    gap = relabel.action_gap(relabel.all_heads(target, obs), batch[1], obs)
    assert float(jnp.abs(gap).max()) > 0
    got = relabel._loss(online, target, batch, rewards, with_gap)[0]
    want = relabel._loss(online, target, batch, rewards - 0.6 * gap, plain)[0]
    np.testing.assert_allclose(float(got), float(want), rtol=1e-6)
    assert float(got) != float(relabel._loss(online, target, batch, rewards, plain)[0])


def test_every_head_learns_from_the_shared_stream_and_the_heads_diverge():
    cfg = trainer.LearnerConfig(hidden=(32, 32), envs_per_model=16, buffer_size=4096,
                                batch_size=64, learning_starts=512, lr=1e-3, lr_end=1e-3,
                                iterations=600, chunk_iterations=300, n_step=3, max_hold=10)
    thetas = [(-2, -2, -2), (2, 2, 2), (0, 0, 0)]
    params = stack_params([make_params("paper", t, pedestrian="mixture") for t in thetas])
    params = jax.tree.map(lambda x: x[None], params)  # one group of three heads
    start = relabel.heads_from_net(dqn.init_network(jax.random.key(0), (32, 32)), 3)
    start = jax.tree.map(lambda x: x[None], start)
    groups = relabel.init_groups(jnp.stack([jax.random.key(3)]), params, cfg, start,
                                 jnp.zeros((1, 3)))
    chunk = relabel.make_chunk(cfg, sharding.model_mesh(1))
    for _ in range(cfg.iterations // cfg.chunk_iterations):
        groups = chunk(groups, params)
    groups, report = relabel.take_stats(groups)
    kernel = np.asarray(groups.online["heads"]["kernel"][0])  # [64, heads, 25]
    assert not np.allclose(kernel[:, 0], kernel[:, 1])  # the heads started equal and diverged
    assert np.all(report["episodes"] > 0)  # every head drove episodes
    assert np.all(np.isfinite(report["loss"]))
    torso_moved = np.asarray(groups.online["torso"]["Dense_0"]["kernel"][0]) - np.asarray(
        start["torso"]["Dense_0"]["kernel"][0])
    assert np.abs(torso_moved).max() > 1e-4


@pytest.mark.xdist_group(SMALL_ZOO_GROUP)
def test_small_zoo_variants_differ_in_weights_and_trajectories(small_zoo):
    """Opposite corners of the θ grid, trained by a real (small) two-phase run."""
    from jaxcross.zoo import load

    zoo = load(small_zoo)
    a, b = zoo.model("0.33_0.33_0.33"), zoo.model("3.0_3.0_3.0")
    i, j = zoo.names.index("0.33_0.33_0.33"), zoo.names.index("3.0_3.0_3.0")
    last = f"layer{len(zoo.network['layers']) - 2}.weight"
    assert not np.array_equal(zoo.weights[last][i], zoo.weights[last][j])
    params = make_params("paper", (0, 0, 0), pedestrian="mixture")
    step = jax.jit(jaxcross.step)
    differ = 0
    for seed in range(8):
        paths = []
        for net in (a, b):
            obs, state = jaxcross.reset_to(jax.random.key(seed), params, seed % 2)
            path = []
            for t in range(150):
                action = net.act(np.asarray(obs.features), np.asarray(obs.action_mask))
                obs, state, _, term, trunc, _ = step(
                    jax.random.fold_in(jax.random.key(seed), t), state, action, params)
                path.append(np.asarray(state.car).tolist())
                if term or trunc:
                    break
            paths.append(path)
        differ += paths[0] != paths[1]
    assert differ >= 1


def test_drive_logits_give_the_fixed_head_its_share_and_padding_none():
    from jaxcross.learn.pipeline import ModelSpec, drive_logits

    shaped = [ModelSpec(f"v{i}", "shaped", (0, 0, 0)) for i in range(5)]
    fixed = ModelSpec("fixed#head", "fixed", (0, 0, 0))
    specs = [*shaped, fixed, fixed, fixed]  # 6 real heads, padded to 2 groups of 4
    share = np.exp(drive_logits(specs, 6, 0.25, 2))
    share /= share.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(share[0], [0.25] * 4)  # no fixed head: even
    np.testing.assert_allclose(share[1], [0.75, 0.25, 0.0, 0.0])  # fixed 25%, padding none
    even = np.exp(drive_logits(specs, 6, 0.0, 2))
    np.testing.assert_allclose(even[1] / even[1].sum(), [0.5, 0.5, 0.0, 0.0])


@pytest.mark.parametrize("pedestrian, trained", [("mixture", 0.5), ("slow", 0.0)])
def test_the_heads_train_on_the_runs_paper_share_and_are_selected_on_the_selection_share(
        pedestrian, trained):
    from jaxcross.learn.config import TrainConfig
    from jaxcross.learn.pipeline import ModelSpec, head_groups, phase_models

    cfg = TrainConfig.quick({"paper_share": 0.5, "select_paper_share": 0.35,
                             "walker_weights": "slow:5", "pedestrian": pedestrian,
                             "buffer_size": 256, "finetune.groups": 2})
    base = trainer.init_models(jax.random.key(0)[None], stack_params([make_params()]),
                               cfg.base_learner)
    net = jax.tree.map(lambda x: np.asarray(x[0]), trainer.PER_MODEL.nets(base))
    specs = [*phase_models(cfg)[1][:3], ModelSpec("fixed#head", "fixed", (0, 0, 0))]
    _, params, flat = head_groups(cfg, cfg.finetune_learner, specs, net)
    selected = 0.35 if pedestrian == "mixture" else 0.0
    np.testing.assert_allclose(np.asarray(params.heading_share), trained)
    np.testing.assert_allclose(np.asarray(flat.heading_share), selected)
    # The walkers: weighted for training (slow 5 of 13), equally likely for selection.
    standard = np.asarray(make_params(pedestrian=pedestrian).walker_weight)
    slow = list(WALKERS).index("slow")
    trained_weights = np.asarray(params.walker_weight).reshape(-1, len(standard))
    weighted = np.where(np.arange(len(standard)) == slow, 5 / 13, 1 / 13)
    np.testing.assert_allclose(trained_weights,
                               np.broadcast_to(weighted if pedestrian == "mixture" else standard,
                                               trained_weights.shape), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(flat.walker_weight),
                                  np.broadcast_to(standard, np.shape(flat.walker_weight)))


def _zoo_heads(preset: str):
    """The 125 variants and the fixed reward of ``preset``, as one group of heads [1, 126]."""
    variants = [make_params(preset, v.theta) for v in variant_grid()]
    variants.append(make_params(preset, (0, 0, 0), reward="fixed"))
    return variants, jax.tree.map(lambda x: x[None], stack_params(variants))


@pytest.mark.parametrize("preset", ["paper", "reference"])
def test_successor_features_rebuild_every_heads_reward_on_real_transitions(preset):
    """The features are fitted on random reward inputs; on the env's own transitions every
    head's learning reward is still φ·basisₕ, within the stated tolerance."""
    variants, params = _zoo_heads(preset)
    cfg = trainer.LearnerConfig()
    successor, error = relabel.successor_basis(params, cfg, [62])
    assert error <= relabel.FEATURE_TOLERANCE
    assert successor.basis.shape[1] == 126 and successor.basis.shape[2] <= 12
    states, _, info = _random_transitions(variants[0], 600, seed=3)
    terms = jnp.stack([info["speed_term"], info["position_term"], info["steering_term"]], -1)
    flags = jnp.stack([info["collision"], info["offroad"], info["goal"]], -1)
    wide = relabel.expand(jax.tree.map(lambda x: x[0], params), 1)
    rewards = trainer.learning_reward(relabel.relabel(terms, flags, states.direction, wide),
                                      wide, cfg).T  # [N, 126]
    assert int(info["collision"].sum()) > 20 and int(info["goal"].sum()) > 20
    features = rewards @ successor.project[0]
    rebuilt = features @ successor.basis[0].T
    np.testing.assert_allclose(np.asarray(rebuilt), np.asarray(rewards), rtol=0,
                               atol=10 * relabel.FEATURE_TOLERANCE)


@functools.cache
def _paper_successor() -> relabel.Successor:
    """The paper preset's 126 heads as one successor-feature group, anchored on the linear
    head (index 62)."""
    _, params = _zoo_heads("paper")
    successor, _ = relabel.successor_basis(params, trainer.LearnerConfig(), [62])
    return jax.tree.map(lambda x: x[0], successor)


def _jittered(tree: dict, seed: int) -> dict:
    """``tree`` with every weight moved by 0.05 × a standard normal draw."""
    return jax.tree.map(lambda x: x + 0.05 * jax.random.normal(jax.random.key(seed), x.shape),
                        tree)


def test_successor_heads_are_plain_mlps_and_every_head_starts_as_the_base():
    successor = _paper_successor()
    base = dqn.init_network(jax.random.key(0), (64, 64))
    online = relabel.features_from_net(base, successor)
    features = jax.random.uniform(jax.random.key(2), (5, 14)) * 400
    apply = dqn.QNetwork((64, 64)).apply
    view = relabel.heads_view(online, successor)
    q_all = relabel.all_heads(view, features)  # [5, 126, 25]
    np.testing.assert_allclose(np.asarray(q_all),
                               np.broadcast_to(np.asarray(apply(base, features))[:, None],
                                               q_all.shape), rtol=1e-3, atol=1e-3)
    psi = relabel.psi(online, features)  # [5, F, 25]
    np.testing.assert_allclose(np.asarray(q_all),
                               np.einsum("bfa,hf->bha", np.asarray(psi),
                                         np.asarray(successor.basis)), rtol=1e-4, atol=1e-4)
    nets = relabel.head_nets(view)
    for h in (0, 62, 125):
        q = apply(jax.tree.map(lambda x, h=h: x[h], nets), features)
        np.testing.assert_allclose(np.asarray(q), np.asarray(q_all[:, h]), rtol=1e-4, atol=1e-4)


def test_successor_targets_follow_the_anchors_greedy_next_action():
    """The loss is zero exactly when ψ(s, a) is the n-step features plus the target net's ψ at
    the next action the anchor head's Q-values pick among the valid ones."""
    successor = _paper_successor()
    online = relabel.features_from_net(dqn.init_network(jax.random.key(0), (16, 16)), successor)
    online = _jittered(online, 5)
    target = _jittered(online, 1)
    b = 6
    obs = jax.random.uniform(jax.random.key(2), (b, 14)) * 400
    next_obs = jax.random.uniform(jax.random.key(3), (b, 14)) * 400
    action = jnp.arange(b, dtype=jnp.int32) * 4 % 25
    terminated = jnp.array([False, True, False, False, True, False])
    discount = jnp.full(b, 0.99)
    batch = (obs, action, next_obs, terminated, discount)
    cfg = trainer.LearnerConfig()
    # ψ(s, a) of the online net, and the target written out
    taken = np.asarray(relabel.psi(online, obs))[np.arange(b), :, np.asarray(action)]
    q_anchor = np.einsum("bfa,f->ba", np.asarray(relabel.psi(online, next_obs)),
                         np.asarray(successor.basis[62]))
    mask = np.asarray(dqn.next_action_mask(next_obs))
    best = np.argmax(np.where(mask, q_anchor, -np.inf), -1)
    bootstrap = np.asarray(relabel.psi(target, next_obs))[np.arange(b), :, best]
    rng = np.random.default_rng(0)
    features = rng.normal(size=(b, taken.shape[1])).astype(np.float32)
    td = features + 0.99 * np.where(np.asarray(terminated)[:, None], 0.0, bootstrap)
    # features that make the target equal ψ(s, a): zero loss
    exact = taken - (td - features)
    loss = relabel._successor_loss(online, target, batch, jnp.asarray(exact), successor, cfg)[0]
    assert float(loss) < 1e-10
    off = relabel._successor_loss(online, target, batch, jnp.asarray(features), successor, cfg)
    want = np.mean(np.asarray(optax.huber_loss(jnp.asarray(taken), jnp.asarray(td), delta=1.0)))
    np.testing.assert_allclose(float(off[0]), want, rtol=1e-5)


def test_successor_group_trains_every_head_from_one_net():
    cfg = trainer.LearnerConfig(hidden=(32, 32), envs_per_model=16, buffer_size=4096,
                                batch_size=64, learning_starts=512, lr=1e-3, lr_end=1e-3,
                                iterations=600, chunk_iterations=300, n_step=3, max_hold=10)
    _, params = _zoo_heads("paper")
    successor, _ = relabel.successor_basis(params, cfg, [62])
    start = jax.vmap(lambda s: relabel.features_from_net(
        dqn.init_network(jax.random.key(0), (32, 32)), s))(successor)
    groups = relabel.init_groups(jnp.stack([jax.random.key(3)]), params, cfg, start,
                                 jnp.zeros((1, 126)), successor)
    assert groups.buffer.rewards.shape[-1] == successor.basis.shape[-1]  # features, not rewards
    chunk = relabel.make_chunk(cfg, sharding.model_mesh(1))
    for _ in range(cfg.iterations // cfg.chunk_iterations):
        groups = chunk(groups, params)
    groups, report = relabel.take_stats(groups)
    assert np.all(np.isfinite(report["loss"])) and report["episodes"].sum() > 0
    moved = np.asarray(groups.online["features"]["kernel"][0]) - np.asarray(
        start["features"]["kernel"][0])
    assert np.abs(moved).max() > 1e-4
    nets = relabel.group_nets(groups)  # every head exported as its own MLP
    assert nets["params"]["Dense_2"]["kernel"].shape == (126, 32, 25)
    assert not np.allclose(nets["params"]["Dense_2"]["kernel"][0],
                           nets["params"]["Dense_2"]["kernel"][124])


def test_a_successor_run_starts_every_head_of_every_group_as_the_base():
    """``finetune.successor`` through the pipeline: two groups, each anchored on a head of its
    own (the linear one where it has it), and every head's exported MLP is the base at the
    start."""
    from jaxcross.learn.config import TrainConfig
    from jaxcross.learn.pipeline import ModelSpec, head_groups, phase_models

    cfg = TrainConfig.quick({"buffer_size": 256, "finetune.groups": 2,
                             "finetune.successor": True})
    base = trainer.init_models(jax.random.key(0)[None], stack_params([make_params()]),
                               cfg.base_learner)
    net = jax.tree.map(lambda x: np.asarray(x[0]), trainer.PER_MODEL.nets(base))
    variants = phase_models(cfg)[1]
    specs = [*variants[60:65], ModelSpec("fixed#head", "fixed", (0, 0, 0))]  # 1.0_1.0_1.0: 2
    groups, _, _ = head_groups(cfg, cfg.finetune_learner, specs, net)
    np.testing.assert_array_equal(np.asarray(groups.successor.anchor), [2, 0])
    nets = relabel.group_nets(groups)
    for layer, weights in net["params"].items():
        for name, value in weights.items():
            np.testing.assert_allclose(np.asarray(nets["params"][layer][name]),
                                       np.broadcast_to(value, (6, *value.shape)),
                                       rtol=1e-4, atol=1e-5)


def test_successor_envs_act_on_their_own_heads_q_values():
    successor = _paper_successor()
    online = relabel.features_from_net(dqn.init_network(jax.random.key(0), (64, 64)), successor)
    online = _jittered(online, 1)
    features = jax.random.uniform(jax.random.key(2), (6, 14)) * 400
    head = jnp.array([0, 62, 125, 7, 62, 100])
    want = relabel.all_heads(relabel.heads_view(online, successor), features)[jnp.arange(6), head]
    np.testing.assert_allclose(np.asarray(relabel.driving_q(online, successor, features, head)),
                               np.asarray(want), rtol=1e-4, atol=1e-4)
