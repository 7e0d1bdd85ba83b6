"""The masked DQN pieces: masked argmax/exploration, the masked TD target, the loss."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxcross.core.dynamics import action_mask
from jaxcross.core.presets import reference_params
from jaxcross.core.types import CAR_H, CAR_W, NOOP, NUM_ACTIONS, OBS_SIZE
from jaxcross.learn import dqn
from jaxcross.learn.trainer import LearnerConfig, learning_reward

_argmax = jax.jit(dqn.masked_argmax)


@st.composite
def q_and_mask(draw):
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(8, NUM_ACTIONS)).astype(np.float32) * draw(st.sampled_from([1e-3, 1, 1e4]))
    mask = rng.random((8, NUM_ACTIONS)) < draw(st.floats(0.02, 0.98))
    forced = rng.integers(0, NUM_ACTIONS, 8)
    mask[np.arange(8), forced] = True  # at least one valid action per row
    return q, mask


@settings(max_examples=200, deadline=None)
@given(q_and_mask())
def test_masked_argmax_never_picks_an_invalid_action(qm):
    q, mask = qm
    a = np.asarray(_argmax(jnp.asarray(q), jnp.asarray(mask)))
    assert mask[np.arange(8), a].all()
    expected = np.argmax(np.where(mask, q, -np.inf), axis=-1)
    np.testing.assert_array_equal(a, expected)  # the action id, not a rank among valid ones


def test_masked_argmax_prefers_a_valid_lower_q_over_an_invalid_higher_one():
    q = jnp.arange(NUM_ACTIONS, dtype=jnp.float32)  # the best is 24
    mask = jnp.zeros(NUM_ACTIONS, bool).at[3].set(True).at[7].set(True)
    assert int(dqn.masked_argmax(q, mask)) == 7
    assert float(dqn.masked_max(q, mask)) == 7.0


def test_masked_argmax_breaks_ties_to_the_lowest_valid_id_as_argmax_does():
    q = jnp.zeros((3, NUM_ACTIONS)).at[:, [4, 9, 17]].set(2.0)  # a three-way tie per row
    mask = jnp.ones((3, NUM_ACTIONS), bool).at[1, 4].set(False).at[2, [4, 9]].set(False)
    np.testing.assert_array_equal(np.asarray(_argmax(q, mask)), [4, 9, 17])
    np.testing.assert_array_equal(np.asarray(_argmax(jnp.zeros((2, NUM_ACTIONS)), jnp.ones(
        (2, NUM_ACTIONS), bool))), np.argmax(np.zeros((2, NUM_ACTIONS)), axis=-1))


def test_masked_argmax_treats_a_nan_q_value_as_an_invalid_action():
    q = jnp.zeros((2, NUM_ACTIONS)).at[0, 0].set(jnp.nan).at[1, 5].set(jnp.nan).at[1, 6].set(1.0)
    mask = jnp.ones((2, NUM_ACTIONS), bool)
    np.testing.assert_array_equal(np.asarray(_argmax(q, mask)), [1, 6])


def _samples(epsilon, softmax, q, mask, n=20_000):
    keys = jax.random.split(jax.random.key(0), n)
    fn = jax.jit(jax.vmap(lambda k: dqn.explore(k, q, mask, epsilon, softmax)))
    return np.asarray(fn(keys))


def test_explore_with_epsilon_one_is_uniform_over_valid_actions_only():
    valid = np.array([0, 5, 11, 17, NOOP])
    mask = jnp.zeros(NUM_ACTIONS, bool).at[valid].set(True)
    q = jnp.zeros(NUM_ACTIONS).at[5].set(100.0)  # greedy would always pick 5
    a = _samples(1.0, False, q, mask)
    assert set(np.unique(a)) == set(valid.tolist())
    counts = np.bincount(a, minlength=NUM_ACTIONS)[valid]
    freq = counts / a.size
    np.testing.assert_allclose(freq, 0.2, atol=0.015)  # ±~5 sigma at n = 20,000


def test_explore_with_epsilon_zero_is_the_masked_greedy_action():
    mask = jnp.ones(NUM_ACTIONS, bool).at[9].set(False)
    q = jnp.zeros(NUM_ACTIONS).at[9].set(100.0).at[4].set(1.0)
    assert set(np.unique(_samples(0.0, False, q, mask, n=500))) == {4}


def test_softmax_exploration_respects_the_mask_and_follows_softmax():
    valid = np.array([1, 2, 20])
    mask = jnp.zeros(NUM_ACTIONS, bool).at[valid].set(True)
    q = jnp.zeros(NUM_ACTIONS).at[0].set(50.0).at[2].set(1.0)  # 0 is invalid and would win
    a = _samples(0.0, True, q, mask)
    assert set(np.unique(a)) <= set(valid.tolist())
    expected = np.exp([0.0, 1.0, 0.0]) / np.exp([0.0, 1.0, 0.0]).sum()
    np.testing.assert_allclose(np.bincount(a, minlength=NUM_ACTIONS)[valid] / a.size, expected,
                               atol=0.015)
    # ε-uniform plus softmax still stays within the mask.
    assert set(np.unique(_samples(0.5, True, q, mask))) <= set(valid.tolist())


# ---------------------------------------------------------------- the masked TD target

def _corner_obs():
    """Next observations whose car centre sits on the screen's top-left corner, so every move
    up or left is invalid (the mask is a function of the car's top-left, features[:2])."""
    obs = np.zeros((2, OBS_SIZE), np.float32)
    obs[:, :2] = [-(CAR_W // 2), -(CAR_H // 2)]
    return obs


def test_next_action_mask_matches_the_env_mask():
    obs = _corner_obs()
    obs[1, :2] = [300, 200]
    got = np.asarray(dqn.next_action_mask(jnp.asarray(obs)))
    for i in range(2):
        want = np.asarray(action_mask(jnp.asarray(obs[i, :2], jnp.int32)))
        np.testing.assert_array_equal(got[i], want)
    assert not got[0].all() and got[1].all()


def _td_case():
    obs = _corner_obs()
    mask = np.asarray(dqn.next_action_mask(jnp.asarray(obs)))
    invalid = int(np.flatnonzero(~mask[0])[0])
    rng = np.random.default_rng(3)
    q_target = rng.normal(size=(2, NUM_ACTIONS)).astype(np.float32)
    q_online = rng.normal(size=(2, NUM_ACTIONS)).astype(np.float32)
    q_target[:, invalid] = 1e3  # the highest Q of both nets is an invalid action
    q_online[:, invalid] = 1e3
    batch = dqn.Batch(obs=jnp.zeros((2, OBS_SIZE)), action=jnp.zeros(2, jnp.int32),
                      reward=jnp.array([1.0, -2.0]), next_obs=jnp.asarray(obs),
                      terminated=jnp.array([False, True]))
    return batch, mask, q_target, q_online, invalid


def test_td_target_is_the_hand_computed_masked_one():
    batch, mask, q_target, q_online, invalid = _td_case()
    gamma = 0.9
    # Non-Double: max of the target net over valid next actions.
    best = max(q_target[0, a] for a in range(NUM_ACTIONS) if mask[0, a])
    got = np.asarray(dqn.td_target(batch, jnp.asarray(q_target), jnp.asarray(q_target), gamma,
                                   double=False))
    np.testing.assert_allclose(got, [1.0 + gamma * best, -2.0], rtol=1e-6)
    assert got[0] < 1.0 + gamma * 1e3 - 1  # the invalid action's 1e3 is not bootstrapped
    # Double: the online net picks among valid actions, the target net values the pick.
    pick = max((a for a in range(NUM_ACTIONS) if mask[0, a]), key=lambda a: q_online[0, a])
    assert pick != invalid
    got = np.asarray(dqn.td_target(batch, jnp.asarray(q_target), jnp.asarray(q_online), gamma,
                                   double=True))
    np.testing.assert_allclose(got, [1.0 + gamma * q_target[0, pick], -2.0], rtol=1e-6)


def test_truncation_bootstraps_and_termination_does_not():
    batch, _, q_target, _, _ = _td_case()
    q = jnp.asarray(q_target)
    truncated = batch._replace(terminated=jnp.array([False, False]))
    terminated = batch._replace(terminated=jnp.array([True, True]))
    a = np.asarray(dqn.td_target(truncated, q, q, 0.99, double=False))
    b = np.asarray(dqn.td_target(terminated, q, q, 0.99, double=False))
    np.testing.assert_array_equal(b, [1.0, -2.0])  # reward only
    assert np.all(np.abs(a - b) > 1e-3)  # γ·Q(s', a*) added


def _loss_setup(reward):
    net = dqn.QNetwork((8,))
    online = net.init(jax.random.key(0), jnp.zeros(OBS_SIZE))
    rng = np.random.default_rng(0)
    obs = rng.uniform(0, 400, (16, OBS_SIZE)).astype(np.float32)
    batch = dqn.Batch(obs=jnp.asarray(obs), action=jnp.asarray(rng.integers(0, 25, 16), jnp.int32),
                      reward=jnp.asarray(reward, jnp.float32), next_obs=jnp.asarray(obs[::-1]),
                      terminated=jnp.asarray(rng.random(16) < 0.5))
    return net, online, batch


def test_loss_is_huber_of_q_taken_against_the_target():
    net, online, batch = _loss_setup(np.linspace(-3, 3, 16))
    loss, q_mean = dqn.dqn_loss(online, online, net.apply, batch, 0.99, True)
    q = net.apply(online, batch.obs)
    q_taken = q[jnp.arange(16), batch.action]
    qn = net.apply(online, batch.next_obs)
    target = dqn.td_target(batch, qn, qn, 0.99, True)
    err = np.abs(np.asarray(q_taken - target))
    huber = np.where(err <= 1, 0.5 * err**2, err - 0.5)
    np.testing.assert_allclose(float(loss), huber.mean(), rtol=1e-5)
    np.testing.assert_allclose(float(q_mean), float(q_taken.mean()), rtol=1e-5)


def test_minus_infinity_collision_reward_gives_finite_loss_and_gradients():
    raw = np.full(16, -np.inf, np.float32)
    cfg = LearnerConfig()
    reward = learning_reward(jnp.asarray(raw), reference_params(), cfg)
    assert np.all(np.isfinite(np.asarray(reward)))
    net, online, batch = _loss_setup(np.asarray(reward))
    (loss, _), grads = jax.value_and_grad(dqn.dqn_loss, has_aux=True)(
        online, online, net.apply, batch, 0.99, True)
    assert np.isfinite(float(loss))
    assert all(np.isfinite(np.asarray(g)).all() for g in jax.tree.leaves(grads))


def test_network_scales_raw_inputs():
    net = dqn.QNetwork((4,))
    params = net.init(jax.random.key(1), jnp.zeros(OBS_SIZE))
    shifted = jnp.asarray(dqn.INPUT_SHIFT)
    # The constant slots (car size) have scale 0: changing them does not change Q; the
    # pedestrian's motion (slots 4, 5) and the car's last move (slots 6, 7) do.
    other = shifted.at[2:4].set(123.0)
    np.testing.assert_array_equal(np.asarray(net.apply(params, shifted)),
                                  np.asarray(net.apply(params, other)))
    for slots in (slice(4, 6), slice(6, 8)):
        moving = shifted.at[slots].set(2.0)
        assert not np.array_equal(np.asarray(net.apply(params, shifted)),
                                  np.asarray(net.apply(params, moving)))
