"""Action-masked DQN: the Q-network, masked acting and the masked TD target.

The mask is used in three places: the greedy argmax, random exploration (uniform over valid
actions) and the max of the TD target over the next state's valid actions (the original took
that max over all 25). Time-out truncations bootstrap; terminations do not.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxcross.core.draws import uniform
from jaxcross.core.dynamics import action_mask
from jaxcross.core.types import NUM_ACTIONS, OBS_SIZE
from jaxcross.zoo.policy import mlp_q

# Input normalisation inside the network, so exported weights take the raw 14 numbers:
# x' = (x - INPUT_SHIFT) * INPUT_SCALE. Constant slots (car size) map to 0; the pedestrian's
# last displacement (±2 px per axis, observed with EnvParams.observe_motion, else 0) to ±1, the
# car's last move (±3 px, EnvParams.observe_car_motion, else 0) to ±1; the pedestrian's size to
# +1 while present and -1 once gone.
INPUT_SHIFT = np.array([320, 240, 60, 30, 0, 0, 0, 0, 320, 240, 8, 12.5, 320, 240], np.float32)
INPUT_SCALE = np.array(
    [1 / 320, 1 / 240, 0, 0, 0.5, 0.5, 1 / 3, 1 / 3, 1 / 320, 1 / 240, 1 / 8, 1 / 12.5, 1 / 320,
     1 / 240],
    np.float32,
)


class _Dense(nn.Module):
    """The parameters of one layer, named, shaped and drawn exactly as flax's ``nn.Dense``
    draws them (``kernel`` [in, out] LeCun-normal, then ``bias`` zeros), without a forward
    pass of its own."""

    features: int

    @nn.compact
    def __call__(self, n_in: int) -> tuple[jax.Array, jax.Array]:
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (n_in, self.features),
                            jnp.float32)
        return kernel, self.param("bias", nn.initializers.zeros_init(), (self.features,),
                                  jnp.float32)


class QNetwork(nn.Module):
    """MLP on the raw observation: scale → (Dense → ReLU)* → Dense(25). Its parameters are
    flax's (``Dense_0`` ... ``Dense_L``); the forward pass is the zoo's own
    (``jaxcross.zoo.policy.mlp_q``), so the trainer, evaluation and the exported numpy policy
    compute one function."""

    hidden: Sequence[int] = (64, 64)

    @nn.compact
    def __call__(self, features: jax.Array) -> jax.Array:
        sizes = (features.shape[-1], *self.hidden, NUM_ACTIONS)
        layers = [_Dense(n_out, name=f"Dense_{k}")(n_in)
                  for k, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True))]
        return mlp_q([(kernel.T, bias) for kernel, bias in layers], INPUT_SHIFT, INPUT_SCALE,
                     features, relu=jax.nn.relu)


def init_network(key: jax.Array, hidden: Sequence[int]):
    return QNetwork(tuple(hidden)).init(key, jnp.zeros(OBS_SIZE, jnp.float32))


def masked_argmax(q: jax.Array, mask: jax.Array) -> jax.Array:
    """The action id with the highest Q among valid actions (over the last axis), the lowest
    such id on a tie, as ``jnp.argmax``. Written as a running comparison over the actions,
    elementwise on the other axes: XLA's CPU backend reduces a short minor axis slowly, and
    over a phase-2 batch [256, 63, 25] this takes 0.43 ms on one core where a max followed
    by the lowest id reaching it took 1.5 ms and ``jnp.argmax``'s paired reduction more. A
    NaN Q-value, which training never produces, counts as an invalid action."""
    masked = jnp.where(mask & ~jnp.isnan(q), q, -jnp.inf)
    best_q, best = masked[..., 0], jnp.zeros(masked.shape[:-1], jnp.int32)
    for a in range(1, q.shape[-1]):
        better = masked[..., a] > best_q
        best_q, best = jnp.where(better, masked[..., a], best_q), jnp.where(better, a, best)
    return best


def masked_max(q: jax.Array, mask: jax.Array) -> jax.Array:
    """The highest Q among valid actions (over the last axis)."""
    return jnp.max(jnp.where(mask, q, -jnp.inf), axis=-1)


def random_valid_action(key: jax.Array, mask: jax.Array) -> jax.Array:
    """Uniform over the valid actions: the argmax of masked uniform noise."""
    noise = uniform(key, mask.shape)
    return jnp.argmax(jnp.where(mask, noise, -1.0), axis=-1)


def explore(key: jax.Array, q: jax.Array, mask: jax.Array, epsilon, softmax: bool) -> jax.Array:
    """ε-greedy over valid actions; with ``softmax`` the original's exploration: with
    probability ε a uniform valid action, otherwise a sample from softmax(Q) over valid ones.
    Batched over the leading axis of ``q`` and ``mask``."""
    none = jnp.zeros(q.shape[:-1], jnp.int32)
    return explore_with_holds(key, q, mask, none, none, epsilon, softmax=softmax, max_hold=1)[0]


def explore_with_holds(key, q, mask, hold_action, hold_left, epsilon, *, softmax: bool,
                       max_hold: int):
    """``explore``, temporally extended (ε-z-greedy, Dabney et al. 2021): an exploratory action
    is repeated for a log-uniform number of steps in [1, ``max_hold``] while it stays valid.
    Long straight drives find a sparse goal (the fixed reward) that single random steps never
    reach. Returns (action, hold_action, hold_left); ``max_hold = 1`` is plain ε-greedy."""
    k_coin, k_random, k_soft, k_len = jax.random.split(key, 4)
    if softmax:
        exploit = jax.random.categorical(k_soft, jnp.where(mask, q, -jnp.inf), axis=-1)
    else:
        exploit = masked_argmax(q, mask)
    holding = (hold_left > 0) & jnp.take_along_axis(mask, hold_action[..., None], axis=-1)[..., 0]
    start = ~holding & (uniform(k_coin, exploit.shape) < epsilon)
    random_action = random_valid_action(k_random, mask)
    length = jnp.floor(jnp.exp(uniform(k_len, exploit.shape) * jnp.log(max_hold)))
    action = jnp.where(holding, hold_action, jnp.where(start, random_action, exploit))
    hold_left = jnp.where(holding, hold_left - 1, jnp.where(start, length.astype(jnp.int32) - 1, 0))
    return action, jnp.where(start, random_action, hold_action), hold_left


def next_action_mask(next_features: jax.Array) -> jax.Array:
    """The mask of a stored next observation, recomputed from its car position (the mask is a
    function of the car's top-left only), so the replay buffer need not store it."""
    car = next_features[..., :2].astype(jnp.int32)
    flat = car.reshape(-1, 2)
    return jax.vmap(action_mask)(flat).reshape(*car.shape[:-1], NUM_ACTIONS)


class Batch(NamedTuple):
    """A batch of transitions (leading axis: batch)."""

    obs: jax.Array  # float32[B, 14]
    action: jax.Array  # int32[B]
    reward: jax.Array  # float32[B] (already transformed for learning)
    next_obs: jax.Array  # float32[B, 14] the final observation for finished episodes
    terminated: jax.Array  # bool[B] True only for real terminations, not time-outs
    discount: jax.Array | None = None  # float32[B] γ^k for an n-step return; None = γ


def td_target(
    batch: Batch, q_next_target: jax.Array, q_next_online: jax.Array, gamma: float, double: bool
) -> jax.Array:
    """r + γ·(1 − terminated)·Q_target(s', a*), a* = masked argmax over the next state's valid
    actions of the online (Double DQN) or the target network. For n-step batches r is the
    discounted n-step return and ``batch.discount`` replaces γ."""
    mask = next_action_mask(batch.next_obs)
    chooser = q_next_online if double else q_next_target
    best = masked_argmax(chooser, mask)
    value = jnp.take_along_axis(q_next_target, best[:, None], axis=-1)[:, 0]
    discount = gamma if batch.discount is None else batch.discount
    return batch.reward + discount * jnp.where(batch.terminated, 0.0, value)


def dqn_loss(online, target_params, apply_fn, batch: Batch, gamma: float, double: bool):
    """Mean Huber loss of Q(s, a) against the (stopped) masked TD target."""
    q = apply_fn(online, batch.obs)
    q_taken = jnp.take_along_axis(q, batch.action[:, None], axis=-1)[:, 0]
    q_next_target = apply_fn(target_params, batch.next_obs)
    q_next_online = apply_fn(online, batch.next_obs) if double else q_next_target
    target = jax.lax.stop_gradient(td_target(batch, q_next_target, q_next_online, gamma, double))
    loss = optax.huber_loss(q_taken, target, delta=1.0).mean()
    return loss, jnp.mean(q_taken)
