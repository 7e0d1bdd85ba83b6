"""Phase 2 of the zoo: every variant learns from every transition.

The dynamics do not depend on θ, so one transition serves all 125 rewards: when a transition
is stored, it is labelled with every variant's reward, computed from the reward's inputs (the
speed, proximity and heading terms, the collision / off-road / goal flags and the direction) by
the env's own ``jaxcross.core.reward.step_reward`` under that variant's params (so relabelled
rewards are the env's rewards, term by term). Labelling on insertion, not when a batch is
sampled, computes each reward once per stored transition instead of n-step × batch times per
gradient step: a quarter of phase 2's time (7.5 of 25.5 ms per iteration of a group on one
core), for 4 bytes per head per stored transition.

The learner is a multi-head masked DQN: a shared torso (the base model's 14→64→64 layers) and
one 64→25 head per variant. Every gradient step trains every head on the same batch, each on
its own reward and its own masked TD target (with advantage learning's correction where
``action_gap`` > 0); the torso learns from all of them. Envs act with
one head each, drawn anew per episode from per-head driving weights, so the data covers every
variant's driving; a head whose greedy driving differs from the others' (the fixed reward's)
drives a larger share, since Q-learning from the others' data alone leaves the states its own
policy reaches unvisited and their values unchecked. A variant's
network is the torso plus its head: exactly a 14→64→64→25 MLP, exported as such with no
distillation.

With ``finetune.successor`` the heads are not independent: each group's net learns successor
features of one anchor head's policy, and every head's output layer is its reward's combination
of them (``Successor``); the buffer then holds the transitions' features instead of their
rewards.

Heads are split into ``groups`` (each with its own torso, envs and buffer); the group axis is a
batch axis of every array, vmapped and sharded over devices like the per-model trainer's model
axis.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from jaxcross.core.draws import uniform
from jaxcross.core.env import AUTO_RESET_DRAWS, reset, step_auto_with_draws
from jaxcross.core.reward import HEADING_VALUES, RewardTerms, step_reward
from jaxcross.core.types import OBS_SIZE, EnvParams, EnvState, Observation
from jaxcross.learn import dqn
from jaxcross.learn.sharding import gather
from jaxcross.learn.starts import random_starts
from jaxcross.learn.trainer import (
    Learner,
    LearnerConfig,
    Learning,
    epsilon_at,
    learn,
    learning_reward,
    make_optimizer,
    moving_average,
    nstep_rows,
)


class LabelledBuffer(NamedTuple):
    """A ring buffer of one group's transitions, each labelled with every head's reward as the
    learner sees it (``learning_reward``), or with those rewards' features (``Successor``);
    leading axis: capacity."""

    obs: jax.Array  # float32[N, 14]
    action: jax.Array  # int32[N]
    rewards: jax.Array  # float32[N, H], or float32[N, F] of features
    next_obs: jax.Array  # float32[N, 14]
    terminated: jax.Array  # bool[N]
    done: jax.Array  # bool[N] terminated or truncated


@struct.dataclass
class HeadStats:
    """Per-head statistics of finished training episodes since the last report (by the head
    that drove them), and the group's loss."""

    episodes: jax.Array  # float[H]
    returns: jax.Array  # float[H]
    goals: jax.Array  # float[H]
    collisions: jax.Array  # float[H]
    loss: jax.Array  # float[]
    q: jax.Array  # float[]
    updates: jax.Array  # float[]


@struct.dataclass
class Successor:
    """A group's heads as successor features (Barreto et al., 2017): the heads' learning rewards
    span F features, r = φ·basisₕ for every head h, with φ = r·project; the net predicts ψ(s, a),
    the expected discounted sum of φ under the anchor head's greedy policy, and head h's
    Q-values are ψ·basisₕ, that policy's values under head h's reward. Each head drives
    greedily on them: one step of policy improvement over the anchor for its own reward. The
    heads share every weight, so the net's errors are the same for all of them, where
    independent heads each had their own; a head's output layer is Σ_f basisₕ_f ψ_f's, so its
    network is still exactly a 14→64→64→25 MLP."""

    basis: jax.Array  # float[H, F]
    project: jax.Array  # float[H, F]: pinv(basis.T), kept so no step recomputes it; the
    #                      features of a transition are its rewards @ project
    anchor: jax.Array  # int32[]: the head whose greedy policy ψ follows


@struct.dataclass
class GroupState:
    """Everything one group of heads carries through training."""

    online: dict  # {"torso": flax Dense params, "heads": {"kernel" [64, H, 25], "bias" [H, 25]}}
    target: dict
    average: dict  # what is scored, kept and exported (``trainer.moving_average``)
    opt_state: optax.OptState
    buffer: LabelledBuffer
    env_state: EnvState
    obs: Observation
    head: jax.Array  # int32[E] the head driving each env's episode
    drive_logits: jax.Array  # float[H] log-weights of the heads' shares of the episodes
    episode_return: jax.Array  # float[E] under the driving head's reward
    hold_action: jax.Array
    hold_left: jax.Array
    key: jax.Array
    iteration: jax.Array
    stats: HeadStats
    successor: Successor | None = None  # None: independent heads, each Q-learning its reward


def head_count(online: dict) -> int:
    """How many heads a multi-head net has."""
    return online["heads"]["bias"].shape[0]


def heads_view(online: dict, successor: Successor | None) -> dict:
    """The multi-head net {"torso", "heads"} of a group's weights: the weights themselves for
    independent heads; with ``successor``, every head's output layer combined from the feature
    layers ({"torso", "features": {"kernel" [64, F, 25], "bias" [F, 25]}})."""
    if successor is None:
        return online
    features = online["features"]
    return {"torso": online["torso"],
            "heads": {"kernel": jnp.einsum("kfa,hf->kha", features["kernel"], successor.basis),
                      "bias": successor.basis @ features["bias"]}}


def features_from_net(net: dict, successor: Successor) -> dict:
    """Successor-feature weights whose torso is ``net``'s hidden layers and whose every head
    starts as ``net``: each feature layer is ``net``'s output layer times c_f, with c the
    least-squares solution of basis·c = 1 (exact for the zoo's rewards, which share a
    combination of features)."""
    start = heads_from_net(net, 1)
    scale = jnp.linalg.pinv(successor.basis) @ jnp.ones(successor.basis.shape[0])
    kernel, bias = start["heads"]["kernel"], start["heads"]["bias"]
    return {"torso": start["torso"],
            "features": {"kernel": kernel * scale[None, :, None], "bias": bias * scale[:, None]}}


FEATURE_TOLERANCE = 1e-5
"""The largest error, in learning units (a reward × ``reward_scale``), that rebuilding the
heads' rewards from the successor features may leave: a hundredth of the smallest per-step
difference between two exponents of a term that a move can make (0.15 × 0.01)."""


def reward_samples(key: jax.Array, count: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``count`` random reward inputs (terms float[N, 3], flags bool[N, 3], direction int[N])
    over every value a step can give them: the speed term's four values, the heading table's,
    a proximity in (0, 1], each flag and direction at random."""
    k_s, k_p, k_h, k_f, k_d = jax.random.split(key, 5)
    speed = jax.random.randint(k_s, (count,), 0, 4) / 3.0
    position = 1.0 - jax.random.uniform(k_p, (count,))
    headings = jnp.asarray(HEADING_VALUES, jnp.float32)
    steering = headings[jax.random.randint(k_h, (count,), 0, headings.shape[0])]
    flags = jax.random.bernoulli(k_f, 0.3, (count, 3))
    direction = jax.random.randint(k_d, (count,), 0, 2)
    return jnp.stack([speed, position, steering], -1), flags, direction


def successor_basis(params: EnvParams, cfg: LearnerConfig, anchors, *, samples: int = 8_192,
                    seed: int = 0) -> tuple[Successor, float]:
    """Stacked ``Successor`` [G] for groups of heads with params [G, H] (anchor head
    ``anchors[g]``), and the largest error, in learning units, of rebuilding every head's reward
    from the features on ``samples`` random reward inputs (``reward_samples``). The features
    are the principal components of all heads' learning rewards on those inputs, as many as
    the fewest that rebuild every reward within ``FEATURE_TOLERANCE``: each reward is a sum of
    powered terms and constants, so the 126 rewards span 12 features in the paper preset and
    11 in the reference one."""
    groups, heads = params.exponents.shape[:2]
    flat = jax.tree.map(lambda x: x.reshape(groups * heads, *x.shape[2:]), params)
    terms, flags, direction = reward_samples(jax.random.key(seed), samples)
    wide = expand(flat, 1)
    rewards = np.asarray(learning_reward(relabel(terms, flags, direction, wide), wide, cfg),
                         np.float64).T  # [N, G·H]
    vt = np.linalg.svd(rewards, full_matrices=False)[2]
    for rank in range(1, len(vt) + 1):
        error = float(np.max(np.abs(rewards - rewards @ vt[:rank].T @ vt[:rank])))
        if error <= FEATURE_TOLERANCE:
            break
    basis = vt[:rank].T * np.sqrt(heads)  # [G·H, F]: features at the scale of one reward
    basis = basis.reshape(groups, heads, rank)
    project = np.stack([np.linalg.pinv(b.T) for b in basis])
    return Successor(jnp.asarray(basis, jnp.float32), jnp.asarray(project, jnp.float32),
                     jnp.asarray(anchors, jnp.int32)), error


def psi(online: dict, features: jax.Array) -> jax.Array:
    """Successor features of every action: float[B, F, 25]."""
    return _stacked_outputs(online, features, "features")


def relabel(terms, flags, direction, params: EnvParams) -> jax.Array:
    """The env's reward (``step_reward``, elementwise) of stored transitions of any leading
    shape S under ``params``: one variant gives float[S]; params stacked over H variants with
    ``expand`` gives float[H, S]."""
    return step_reward(RewardTerms(terms[..., 0], terms[..., 1], terms[..., 2]),
                       collision=flags[..., 0], offroad=flags[..., 1], goal=flags[..., 2],
                       direction=direction, params=params)


def expand(params: EnvParams, ndim: int) -> EnvParams:
    """Stacked params [H] with ``ndim`` axes inserted after the variant axis, so they broadcast
    against transitions of ``ndim`` dimensions in ``relabel``."""
    return jax.tree.map(lambda x: x.reshape(x.shape[:1] + (1,) * ndim + x.shape[1:]), params)


def heads_from_net(net: dict, heads: int) -> dict:
    """A multi-head net whose torso is ``net``'s hidden layers and every head its output layer."""
    dense = net["params"]
    last = f"Dense_{len(dense) - 1}"
    torso = {k: v for k, v in dense.items() if k != last}
    kernel, bias = dense[last]["kernel"], dense[last]["bias"]
    return {"torso": torso,
            "heads": {"kernel": jnp.broadcast_to(kernel[:, None], (kernel.shape[0], heads,
                                                                   kernel.shape[1])),
                      "bias": jnp.broadcast_to(bias, (heads, *bias.shape))}}


def head_nets(online: dict) -> dict:
    """One flax-layout MLP per head: {"params": {"Dense_0": ..., "Dense_L": ...}} with a leading
    head axis on every leaf (the torso repeated)."""
    heads = head_count(online)
    tile = lambda x: jnp.broadcast_to(x, (heads, *x.shape))  # noqa: E731
    dense = {k: jax.tree.map(tile, v) for k, v in online["torso"].items()}
    dense[f"Dense_{len(dense)}"] = {"kernel": jnp.moveaxis(online["heads"]["kernel"], 1, 0),
                                    "bias": online["heads"]["bias"]}
    return {"params": dense}


def torso(online: dict, features: jax.Array) -> jax.Array:
    """The shared hidden features of a batch of raw observations."""
    x = (features - dqn.INPUT_SHIFT) * dqn.INPUT_SCALE
    for i in range(len(online["torso"])):
        layer = online["torso"][f"Dense_{i}"]
        x = jax.nn.relu(x @ layer["kernel"] + layer["bias"])
    return x


def all_heads(online: dict, features: jax.Array) -> jax.Array:
    """Q-values of every head: float[B, H, 25]."""
    return _stacked_outputs(online, features, "heads")


def _stacked_outputs(online: dict, features: jax.Array, layer: str) -> jax.Array:
    """The torso's hidden features through a stack of output layers (``online[layer]``: kernel
    [64, K, 25], bias [K, 25]) in one matmul: float[B, K, 25]."""
    z = torso(online, features)
    kernel = online[layer]["kernel"]
    width, count, actions = kernel.shape
    out = z @ kernel.reshape(width, count * actions)
    return out.reshape(*z.shape[:-1], count, actions) + online[layer]["bias"]


def own_heads(online: dict, features: jax.Array, head: jax.Array) -> jax.Array:
    """Q-values of each row's own head: float[B, 25]."""
    z = torso(online, features)
    kernel, bias = online["heads"]["kernel"][:, head], online["heads"]["bias"][head]
    return jnp.einsum("bk,kba->ba", z, kernel) + bias


def driving_q(online: dict, successor: Successor | None, features: jax.Array,
              head: jax.Array) -> jax.Array:
    """Q-values of each row's own head, what the envs act on: float[B, 25]. With
    ``successor``, each row's ψ combined by its head's basis row, without building every
    head's output layer (``heads_view``) on every step."""
    if successor is None:
        return own_heads(online, features, head)
    return jnp.einsum("bfa,bf->ba", psi(online, features), successor.basis[head])


def init_group(key, params: EnvParams, cfg: LearnerConfig, online: dict,
               drive_logits: jax.Array, successor: Successor | None = None) -> GroupState:
    """A group (stacked per-head ``params``, leading axis H) starting from ``online`` weights
    (a multi-head net, or with ``successor`` successor-feature weights) with an empty buffer;
    head h drives a share ∝ exp(``drive_logits[h]``) of the episodes."""
    k_env, k_head, k_run = jax.random.split(key, 3)
    n, e = cfg.buffer_size, cfg.envs_per_model
    heads = params.exponents.shape[0]
    labels = heads if successor is None else successor.basis.shape[1]
    buffer = LabelledBuffer(
        obs=jnp.zeros((n, OBS_SIZE), jnp.float32), action=jnp.zeros(n, jnp.int32),
        rewards=jnp.zeros((n, labels), jnp.float32),
        next_obs=jnp.zeros((n, OBS_SIZE), jnp.float32),
        terminated=jnp.zeros(n, bool), done=jnp.zeros(n, bool))
    env_params = jax.tree.map(lambda x: x[0], params)
    obs, env_state = jax.vmap(reset, in_axes=(0, None))(jax.random.split(k_env, e), env_params)
    zero = jnp.zeros((), jnp.float32)
    return GroupState(
        online=online, target=online, average=online,
        opt_state=make_optimizer(cfg).init(online),
        buffer=buffer, env_state=env_state, obs=obs,
        head=jax.random.categorical(k_head, drive_logits, shape=(e,)), drive_logits=drive_logits,
        episode_return=jnp.zeros(e, jnp.float32), hold_action=jnp.zeros(e, jnp.int32),
        hold_left=jnp.zeros(e, jnp.int32), key=k_run, iteration=jnp.zeros((), jnp.int32),
        stats=HeadStats(*(jnp.zeros(heads, jnp.float32) for _ in range(4)), zero, zero, zero),
        successor=successor)


def _loss(online, target, batch, rewards, cfg: LearnerConfig):
    """Mean Huber loss over batch × heads of every head's Q against its own masked n-step
    Double-DQN target. ``rewards`` float[B, H] are the heads' n-step returns."""
    obs, action, next_obs, terminated, discount = batch
    q = all_heads(online, obs)
    q_taken = jnp.take_along_axis(q, action[:, None, None], axis=-1)[..., 0]
    q_next_target = all_heads(target, next_obs)
    q_next_online = all_heads(online, next_obs) if cfg.double_dqn else q_next_target
    mask = dqn.next_action_mask(next_obs)[:, None, :]
    best = dqn.masked_argmax(q_next_online, mask)
    value = jnp.take_along_axis(q_next_target, best[..., None], axis=-1)[..., 0]
    bootstrap = discount[:, None] * jnp.where(terminated[:, None], 0.0, value)
    td = rewards + bootstrap
    if cfg.action_gap:
        td = td - cfg.action_gap * action_gap(all_heads(target, obs), action, obs)
    td = jax.lax.stop_gradient(td)
    return optax.huber_loss(q_taken, td, delta=1.0).mean(), jnp.mean(q_taken)


def _successor_loss(online, target, batch, features, successor: Successor,
                    cfg: LearnerConfig, torso_learns=True):
    """Mean Huber loss over batch × features of ψ(s, a) against its n-step target: the
    features' discounted n-step sums (``features`` float[B, F]) plus ψ of the target net at the
    anchor head's masked greedy next action (chosen by the online net with Double DQN). The
    torso gets no gradient while ``torso_learns`` (a traced bool) is false."""
    obs, action, next_obs, terminated, discount = batch
    held = jax.lax.stop_gradient(online["torso"])
    gate = jnp.asarray(torso_learns, jnp.float32)
    learning = {**online, "torso": jax.tree.map(lambda w, h: h + gate * (w - h),
                                                online["torso"], held)}
    taken = jnp.take_along_axis(psi(learning, obs), action[:, None, None], axis=-1)[..., 0]
    anchor = successor.basis[successor.anchor]
    next_target = psi(target, next_obs)
    chooser = psi(online, next_obs) if cfg.double_dqn else next_target
    best = dqn.masked_argmax(jnp.einsum("bfa,f->ba", chooser, anchor),
                             dqn.next_action_mask(next_obs))
    value = jnp.take_along_axis(next_target, best[:, None, None], axis=-1)[..., 0]
    td = features + discount[:, None] * jnp.where(terminated[:, None], 0.0, value)
    td = jax.lax.stop_gradient(td)
    return optax.huber_loss(taken, td, delta=1.0).mean(), jnp.mean(taken @ anchor)


def action_gap(q: jax.Array, action: jax.Array, features: jax.Array) -> jax.Array:
    """V(s) − Q(s, a) of every head: the best valid action's value minus the taken one's
    (float[B, H] from Q-values float[B, H, 25], actions int[B] and raw observations [B, 14]),
    what advantage learning takes off the TD target, α times."""
    best = dqn.masked_max(q, dqn.next_action_mask(features)[:, None, :])
    return best - jnp.take_along_axis(q, action[:, None, None], axis=-1)[..., 0]


def _sample(key, buffer: LabelledBuffer, iteration, cfg: LearnerConfig):
    """A uniform batch of n-step transitions with every head's discounted n-step return."""
    rows = nstep_rows(key, buffer.done, iteration, cfg)
    weight = rows.alive * rows.discounts  # [n, B]
    # One gathered row of rewards [B, H] per step, summed as it goes: a sum over the stacked
    # [n, B, H] gather took XLA's CPU backend 2.2 of a group's 10.5 ms per iteration.
    rewards = sum(buffer.rewards[rows.index[k]] * weight[k][:, None] for k in range(cfg.n_step))
    batch = (buffer.obs[rows.first], buffer.action[rows.first], buffer.next_obs[rows.last],
             buffer.terminated[rows.last], rows.discount)
    return batch, rewards


def _iteration(g: GroupState, params: EnvParams, cfg: LearnerConfig) -> GroupState:
    e, n = cfg.envs_per_model, cfg.buffer_size
    heads = params.exponents.shape[0]
    key, k_act, k_env, k_sample, k_head = jax.random.split(g.key, 5)
    env_params = jax.tree.map(lambda x: x[0], params)  # the dynamics do not depend on θ

    q = driving_q(g.online, g.successor, g.obs.features, g.head)
    action, hold_action, hold_left = dqn.explore_with_holds(
        k_act, q, g.obs.action_mask, g.hold_action, g.hold_left, epsilon_at(cfg, g.iteration),
        softmax=cfg.softmax_exploration, max_hold=cfg.max_hold)
    draws = uniform(k_env, (e, AUTO_RESET_DRAWS))
    obs, env_state, _, terminated, truncated, info = jax.vmap(
        step_auto_with_draws, in_axes=(0, 0, 0, None))(g.env_state, action, draws, env_params)
    env_state, obs = random_starts(jax.random.fold_in(k_env, 1), env_state, obs,
                                   terminated | truncated, cfg.random_starts)
    terms = jnp.stack([info["speed_term"], info["position_term"], info["steering_term"]], -1)
    flags = jnp.stack([info["collision"], info["offroad"], info["goal"]], -1)
    direction = g.env_state.direction
    slot = (g.iteration * e) % n
    write = lambda buf, x: jax.lax.dynamic_update_slice_in_dim(buf, x, slot, 0)  # noqa: E731
    done = terminated | truncated
    wide = expand(params, 1)
    every = relabel(terms.astype(jnp.float32), flags, direction, wide)  # [H, E]
    labels = learning_reward(every, wide, cfg).T.astype(jnp.float32)  # [E, H]
    if g.successor is not None:
        labels = labels @ g.successor.project  # [E, F]
    buffer = LabelledBuffer(
        obs=write(g.buffer.obs, g.obs.features), action=write(g.buffer.action, action),
        rewards=write(g.buffer.rewards, labels),
        next_obs=write(g.buffer.next_obs, info["final_obs"].features),
        terminated=write(g.buffer.terminated, terminated), done=write(g.buffer.done, done))

    reward = every[g.head, jnp.arange(e)]  # each env under its own head
    ep_return = g.episode_return + jnp.nan_to_num(reward, neginf=cfg.reward_floor)
    per_head = lambda x: jnp.zeros(heads, jnp.float32).at[g.head].add(  # noqa: E731
        jnp.where(done, x, 0.0))
    s = g.stats
    stats = s.replace(episodes=s.episodes + per_head(1.0), returns=s.returns + per_head(ep_return),
                      goals=s.goals + per_head(info["goal"].astype(jnp.float32)),
                      collisions=s.collisions + per_head(info["collision"].astype(jnp.float32)))

    start = Learning(g.online, g.target, g.opt_state, s.updates, s.loss, s.q)
    done_learning = learn(
        k_sample, start, lambda k: _sample(k, buffer, g.iteration, cfg),
        loss=(partial(_loss, cfg=cfg) if g.successor is None
              else partial(_successor_loss, successor=g.successor, cfg=cfg,
                           torso_learns=(g.iteration + 1) * e >= cfg.learning_starts
                           + cfg.torso_warmup * e)),
        iteration=g.iteration, learning=(g.iteration + 1) * e >= cfg.learning_starts, cfg=cfg)
    new_head = jnp.where(done, jax.random.categorical(k_head, g.drive_logits, shape=(e,)), g.head)
    return g.replace(
        online=done_learning.online, target=done_learning.target,
        average=moving_average(g.average, done_learning.online, cfg),
        opt_state=done_learning.opt_state, buffer=buffer, env_state=env_state,
        obs=obs, head=new_head, episode_return=jnp.where(done, 0.0, ep_return),
        hold_action=hold_action, hold_left=jnp.where(done, 0, hold_left), key=key,
        iteration=g.iteration + 1,
        stats=stats.replace(loss=done_learning.loss_sum, q=done_learning.q_sum,
                            updates=done_learning.updates))


def make_chunk(cfg: LearnerConfig, mesh):
    """A jitted function advancing every group (stacked on axis 0, params [G, H]) by
    ``chunk_iterations`` iterations."""
    from jax.sharding import NamedSharding, PartitionSpec

    sharding = NamedSharding(mesh, PartitionSpec("model"))

    def one_group(g: GroupState, params: EnvParams) -> GroupState:
        return jax.lax.scan(lambda s, _: (_iteration(s, params, cfg), None), g, None,
                            length=cfg.chunk_iterations)[0]

    return jax.jit(jax.vmap(one_group), in_shardings=(sharding, sharding),
                   out_shardings=sharding, donate_argnums=0)


def init_groups(keys, params: EnvParams, cfg: LearnerConfig, online: dict,
                drive_logits: jax.Array, successor: Successor | None = None) -> GroupState:
    """Stacked groups: ``keys`` [G], ``params`` [G, H], ``online`` stacked [G],
    ``drive_logits`` [G, H], ``successor`` (if any) stacked [G]."""
    groups = jax.vmap(lambda k, p, w, d, s: init_group(k, p, cfg, w, d, s))(
        keys, params, online, drive_logits, successor)
    return jax.tree.map(lambda x: jnp.array(x, copy=True), groups)


def take_stats(groups: GroupState) -> tuple[GroupState, dict[str, np.ndarray]]:
    """Per-head statistics since the last call (flattened group-major: head g·H + h), and the
    groups with the counters reset. Loss and mean Q are the group's."""
    s = gather(groups.stats)
    heads = np.asarray(s.episodes).shape[1]
    episodes = np.asarray(s.episodes).reshape(-1)
    safe = np.maximum(episodes, 1)
    per_group = lambda x: np.repeat(np.asarray(x) / np.maximum(np.asarray(s.updates), 1), heads)  # noqa: E731
    rate = lambda x: np.where(episodes > 0, np.asarray(x).reshape(-1) / safe, np.nan)  # noqa: E731
    report = {"episodes": episodes.astype(int), "mean_return": rate(s.returns),
              "goal_rate": rate(s.goals), "collision_rate": rate(s.collisions),
              "loss": per_group(s.loss), "mean_q": per_group(s.q)}
    zero = jax.tree.map(jnp.zeros_like, groups.stats)
    return groups.replace(stats=zero), report


def group_nets(groups: GroupState) -> dict:
    """Every head's MLP in flax layout, flattened group-major to one leading axis."""
    nets = jax.vmap(lambda w, s: head_nets(heads_view(w, s)))(groups.average, groups.successor)
    return jax.tree.map(lambda x: x.reshape(-1, *x.shape[2:]), nets)


LEARNER = Learner(make_chunk, take_stats, group_nets)

__all__ = ["LEARNER", "GroupState", "LabelledBuffer", "head_count", "relabel", "heads_from_net",
           "head_nets", "all_heads", "own_heads", "action_gap", "init_groups", "make_chunk",
           "take_stats", "group_nets", "Successor", "FEATURE_TOLERANCE", "reward_samples",
           "successor_basis", "features_from_net", "heads_view", "psi", "driving_q"]
