"""The zoo trainer: many masked DQNs in one jitted, vmapped loop.

The model axis (one model = one EnvParams × one seed) is a batch axis of every array — network
weights, optimiser state, replay buffer, env states, RNG keys — and is sharded across
``jax.devices()``. ``make_chunk`` returns a jitted function that advances every model by
``chunk_iterations`` iterations of: act in ``envs_per_model`` envs → store → ``updates`` gradient
steps; Python only loops over chunks (progress bar, metrics, checkpoints).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxcross.core.draws import uniform
from jaxcross.core.env import AUTO_RESET_DRAWS, reset, step_auto_with_draws
from jaxcross.core.types import OBS_SIZE, EnvParams, EnvState, Observation
from jaxcross.learn import dqn
from jaxcross.learn.config import LearnerConfig
from jaxcross.learn.sharding import gather
from jaxcross.learn.starts import random_starts


class Buffer(NamedTuple):
    """A ring buffer of transitions for one model (leading axis: capacity)."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    done: jax.Array  # terminated or truncated: an n-step return stops there


@struct.dataclass
class EpisodeStats:
    """Running per-model statistics of finished training episodes since the last report."""

    episodes: jax.Array
    returns: jax.Array
    goals: jax.Array
    collisions: jax.Array
    loss: jax.Array
    q: jax.Array
    updates: jax.Array


@struct.dataclass
class ModelState:
    """Everything one model carries through training."""

    online: dict
    target: dict
    average: dict  # what is scored, kept and exported (``moving_average``)
    slow: dict | None  # a second, slower average (``cfg.slow_average_iterations``; 0: None)
    opt_state: optax.OptState
    buffer: Buffer
    env_state: EnvState
    obs: Observation
    episode_return: jax.Array  # float[E] return so far of each env's current episode
    hold_action: jax.Array  # int32[E] the exploratory action being repeated (ε-z-greedy)
    hold_left: jax.Array  # int32[E] steps it is still repeated for
    key: jax.Array
    iteration: jax.Array
    stats: EpisodeStats


def make_optimizer(cfg: LearnerConfig) -> optax.GradientTransformation:
    total_updates = max(1, cfg.iterations * cfg.updates_per_iteration)
    schedule = optax.linear_schedule(cfg.lr, cfg.lr_end, total_updates)
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(schedule))


def _zero_stats() -> EpisodeStats:
    return EpisodeStats(*(jnp.zeros((), jnp.float32) for _ in range(7)))


def init_model(key: jax.Array, params: EnvParams, cfg: LearnerConfig, online=None) -> ModelState:
    """A fresh model (or one starting from ``online`` weights) with an empty replay buffer."""
    k_net, k_env, k_run = jax.random.split(key, 3)
    if online is None:
        online = dqn.init_network(k_net, cfg.hidden)
    n = cfg.buffer_size
    buffer = Buffer(
        obs=jnp.zeros((n, OBS_SIZE), jnp.float32),
        action=jnp.zeros(n, jnp.int32),
        reward=jnp.zeros(n, jnp.float32),
        next_obs=jnp.zeros((n, OBS_SIZE), jnp.float32),
        terminated=jnp.zeros(n, bool),
        done=jnp.zeros(n, bool),
    )
    obs, env_state = jax.vmap(reset, in_axes=(0, None))(
        jax.random.split(k_env, cfg.envs_per_model), params
    )
    return ModelState(
        online=online,
        target=online,
        average=online,
        # None without a second average, so a run's checkpoints hold it only when it has one
        slow=online if cfg.slow_average_iterations > 0 else None,
        opt_state=make_optimizer(cfg).init(online),
        buffer=buffer,
        env_state=env_state,
        obs=obs,
        episode_return=jnp.zeros(cfg.envs_per_model, jnp.float32),
        hold_action=jnp.zeros(cfg.envs_per_model, jnp.int32),
        hold_left=jnp.zeros(cfg.envs_per_model, jnp.int32),
        key=k_run,
        iteration=jnp.zeros((), jnp.int32),
        stats=_zero_stats(),
    )


def moving_average(average: dict, online: dict, cfg: LearnerConfig, fixed=False) -> dict:
    """The weights a model is judged by: an exponential moving average of its online weights
    with a time constant of ``cfg.average_iterations`` iterations, ``cfg.fixed_average_iterations``
    for a fixed-reward model (``fixed``, a traced bool in the vmapped trainer); the online
    weights themselves at 0 or 1. DQN's greedy policy wanders from update to update (a
    snapshot's collision and time-out rates jump between 0% and 10% a few thousand iterations
    apart), and averaging the weights over a window smooths that out (Nikishin et al., 2018,
    "Improving Stability in Deep Reinforcement Learning with Weight Averaging")."""
    shaped_n = cfg.average_iterations
    fixed_n = shaped_n if cfg.fixed_average_iterations is None else cfg.fixed_average_iterations
    if shaped_n <= 1 and fixed_n <= 1:
        return online
    # Both constants are static: one shared rate needs no per-model select (phase 2, and
    # phase 1 when both models average alike), and a select for the online weights only
    # where one of the two constants asks for them.
    step = (1.0 / shaped_n if fixed_n == shaped_n
            else jnp.where(fixed, 1.0 / max(fixed_n, 1), 1.0 / max(shaped_n, 1)))
    averaged = _ema_step(average, online, step)
    if shaped_n > 1 and fixed_n > 1:
        return averaged
    plain = jnp.asarray(fixed) if fixed_n <= 1 else ~jnp.asarray(fixed)
    return jax.tree.map(lambda a, o: jnp.where(plain, o, a), averaged, online)


def exponential_average(average: dict, online: dict, iterations: int) -> dict:
    """One step of an exponential moving average with a time constant of ``iterations``
    (static); the online weights themselves at 0 or 1."""
    return online if iterations <= 1 else _ema_step(average, online, 1.0 / iterations)


def _ema_step(average: dict, online: dict, step) -> dict:
    return jax.tree.map(lambda a, o: a + step * (o - a), average, online)


def epsilon_at(cfg: LearnerConfig, iteration) -> jax.Array:
    frac = jnp.clip(iteration / max(1.0, cfg.epsilon_fraction * cfg.iterations), 0.0, 1.0)
    return cfg.epsilon_start + frac * (cfg.epsilon_end - cfg.epsilon_start)


def reward_normaliser(params: EnvParams) -> jax.Array:
    """A per-model positive scale for learning. The reference preset's swapped goal constant
    makes the goal step worth 640^aₚ (2.6 × 10⁸ for aₚ = 3), far beyond what a Huber-loss
    network can fit, so such rewards are divided by 640^aₚ / 640. The fixed reward is divided
    by its step cost (3), so its per-step scale matches the shaped rewards' and its finite
    collision penalty (−3 × (5 × limit + 1) in the paper preset) stays above the learner's
    floor instead of being clipped to it: clipped, a collision cost the fixed model only 1,333
    steps of driving, against 2,000 or more for a shaped one, and it took the risks that
    buys. Shaped paper rewards: 1."""
    swapped = params.shaped & ~jnp.isnan(params.goal_p_value)
    goal = jnp.where(swapped, jnp.nan_to_num(params.goal_p_value) ** params.exponents[..., 1], 0.0)
    step = jnp.where(params.shaped, 1.0, jnp.abs(params.fixed_step_reward))
    return jnp.maximum(step, goal / 640.0)


def learning_reward(reward: jax.Array, params: EnvParams, cfg: LearnerConfig) -> jax.Array:
    """The reward the learner sees: −∞ (the reference collision) replaced by a finite floor,
    then scaled. Dividing by a positive constant leaves the optimal policy unchanged; the floor
    scales with it, so a collision stays worse than anything else. Finite rewards are not
    clipped to the floor: the paper preset's shaped collision (−6,975) was, to −4,000, which
    made a collision cost the learner 1.7 times the worst collision-free return instead of the
    preset's 3."""
    norm = reward_normaliser(params)
    floor = cfg.reward_floor * norm
    return cfg.reward_scale * jnp.nan_to_num(reward, neginf=floor) / norm


class Learning(NamedTuple):
    """The carry of one iteration's gradient steps."""

    online: dict
    target: dict
    opt_state: optax.OptState
    updates: jax.Array  # int32: gradient steps taken so far
    loss_sum: jax.Array  # float32: their summed loss
    q_sum: jax.Array  # float32: their summed mean Q of the taken actions


def learn(key: jax.Array, start: Learning, sample: Callable, loss: Callable, *,
          iteration: jax.Array, learning: jax.Array, cfg: LearnerConfig) -> Learning:
    """``cfg.updates_per_iteration`` gradient steps from ``start`` (every step kept only while
    ``learning``): ``sample(key)`` draws a batch as a tuple of arguments, ``loss(online, target,
    *batch)`` returns (loss, mean Q); the target network follows by Polyak averaging every
    ``target_update_period`` steps. One loop for the single-head and the multi-head learner."""
    tx = make_optimizer(cfg)

    def update(c: Learning, xs) -> tuple[Learning, None]:
        k, j = xs
        (value, q_mean), grads = jax.value_and_grad(loss, has_aux=True)(
            c.online, c.target, *sample(k))
        delta, new_opt = tx.update(grads, c.opt_state, c.online)
        new_online = optax.apply_updates(c.online, delta)
        count = iteration * cfg.updates_per_iteration + j + 1
        rate = jnp.where(count % cfg.target_update_period == 0, cfg.tau, 0.0)
        new_target = optax.incremental_update(new_online, c.target, rate)
        pick = lambda a, b: jax.tree.map(lambda x, y: jnp.where(learning, x, y), a, b)  # noqa: E731
        return Learning(pick(new_online, c.online), pick(new_target, c.target),
                        pick(new_opt, c.opt_state), c.updates + learning,
                        c.loss_sum + value * learning, c.q_sum + q_mean * learning), None

    steps = (jax.random.split(key, cfg.updates_per_iteration),
             jnp.arange(cfg.updates_per_iteration))
    return jax.lax.scan(update, start, steps)[0]


def _iteration(model: ModelState, params: EnvParams, cfg: LearnerConfig) -> ModelState:
    apply = dqn.QNetwork(tuple(cfg.hidden)).apply
    e, n = cfg.envs_per_model, cfg.buffer_size
    key, k_act, k_env, k_sample = jax.random.split(model.key, 4)

    # Act in every env, step them, store the transitions.
    q = apply(model.online, model.obs.features)
    epsilon = epsilon_at(cfg, model.iteration)
    action, hold_action, hold_left = dqn.explore_with_holds(
        k_act, q, model.obs.action_mask, model.hold_action, model.hold_left, epsilon,
        softmax=cfg.softmax_exploration, max_hold=cfg.max_hold,
    )
    draws = uniform(k_env, (e, AUTO_RESET_DRAWS))
    obs, env_state, reward, terminated, truncated, info = jax.vmap(
        step_auto_with_draws, in_axes=(0, 0, 0, None)
    )(model.env_state, action, draws, params)
    env_state, obs = random_starts(jax.random.fold_in(k_env, 1), env_state, obs,
                                   terminated | truncated, cfg.random_starts)
    slot = (model.iteration * e) % n
    write = lambda buf, x: jax.lax.dynamic_update_slice_in_dim(buf, x, slot, 0)  # noqa: E731
    buffer = Buffer(
        obs=write(model.buffer.obs, model.obs.features),
        action=write(model.buffer.action, action.astype(jnp.int32)),
        reward=write(model.buffer.reward, learning_reward(reward, params, cfg).astype(jnp.float32)),
        next_obs=write(model.buffer.next_obs, info["final_obs"].features),
        terminated=write(model.buffer.terminated, terminated),
        done=write(model.buffer.done, terminated | truncated),
    )

    done = terminated | truncated
    ep_return = model.episode_return + jnp.nan_to_num(reward, neginf=cfg.reward_floor)
    stats = model.stats.replace(
        episodes=model.stats.episodes + done.sum(),
        returns=model.stats.returns + jnp.where(done, ep_return, 0.0).sum(),
        goals=model.stats.goals + (done & info["goal"]).sum(),
        collisions=model.stats.collisions + (done & info["collision"]).sum(),
    )

    # Learn.
    start = Learning(model.online, model.target, model.opt_state, model.stats.updates,
                     model.stats.loss, model.stats.q)
    done_learning = learn(
        k_sample, start, lambda k: (sample_batch(k, buffer, model.iteration, cfg),),
        lambda online, target, batch: dqn.dqn_loss(online, target, apply, batch, cfg.gamma,
                                                   cfg.double_dqn),
        iteration=model.iteration, learning=(model.iteration + 1) * e >= cfg.learning_starts,
        cfg=cfg)
    return ModelState(
        online=done_learning.online, target=done_learning.target,
        average=moving_average(model.average, done_learning.online, cfg, fixed=~params.shaped),
        slow=(None if model.slow is None else
              exponential_average(model.slow, done_learning.online, cfg.slow_average_iterations)),
        opt_state=done_learning.opt_state, buffer=buffer, env_state=env_state,
        obs=obs, episode_return=jnp.where(done, 0.0, ep_return),
        hold_action=hold_action, hold_left=jnp.where(done, 0, hold_left), key=key,
        iteration=model.iteration + 1,
        stats=stats.replace(loss=done_learning.loss_sum, q=done_learning.q_sum,
                            updates=done_learning.updates),
    )


class NStepRows(NamedTuple):
    """Where a batch of n-step transitions lies in a ring buffer."""

    first: jax.Array  # int32[B] the transition whose (obs, action) is learned
    index: jax.Array  # int32[n, B] its k-th step (repeating the last live one after an end)
    alive: jax.Array  # bool[n, B] whether step k is still inside the episode
    discounts: jax.Array  # float32[n, B] γ^k for each step
    last: jax.Array  # int32[B] the last live step: its next_obs is bootstrapped from
    discount: jax.Array  # float32[B] γ^(live steps): the bootstrap's discount


def nstep_rows(key: jax.Array, done: jax.Array, iteration, cfg: LearnerConfig) -> NStepRows:
    """Uniform n-step rows. The ring holds rows of ``envs_per_model`` transitions, one row per
    iteration, so env j's consecutive steps are consecutive rows; an n-step return stops at the
    first ``done`` step."""
    e, rows = cfg.envs_per_model, cfg.buffer_size // cfg.envs_per_model
    written = jnp.minimum(iteration + 1, rows)
    oldest = jnp.where(iteration + 1 > rows, (iteration + 1) % rows, 0)
    k_row, k_env = jax.random.split(key)
    starts = jax.random.randint(k_row, (cfg.batch_size,), 0,
                                jnp.maximum(written - cfg.n_step + 1, 1))
    env = jax.random.randint(k_env, (cfg.batch_size,), 0, e)
    first = ((oldest + starts) % rows) * e + env
    alive = jnp.ones(cfg.batch_size, bool)
    discount = jnp.ones(cfg.batch_size, jnp.float32)
    last = first
    index, alives, discounts = [], [], []
    for k in range(cfg.n_step):
        idx = ((oldest + starts + k) % rows) * e + env
        index.append(idx)
        alives.append(alive)
        discounts.append(discount)
        discount = jnp.where(alive, discount * cfg.gamma, discount)
        last = jnp.where(alive, idx, last)
        alive = alive & ~done[idx]
    return NStepRows(first, jnp.stack(index), jnp.stack(alives), jnp.stack(discounts), last,
                     discount)


def sample_batch(key: jax.Array, buffer: Buffer, iteration, cfg: LearnerConfig) -> dqn.Batch:
    """A uniform batch of n-step transitions (``nstep_rows``)."""
    rows = nstep_rows(key, buffer.done, iteration, cfg)
    reward = jnp.sum(jnp.where(rows.alive, rows.discounts * buffer.reward[rows.index], 0.0), 0)
    return dqn.Batch(buffer.obs[rows.first], buffer.action[rows.first], reward,
                     buffer.next_obs[rows.last], buffer.terminated[rows.last], rows.discount)


def make_chunk(cfg: LearnerConfig, mesh: Mesh):
    """A jitted function advancing all models (stacked on axis 0) by ``chunk_iterations``."""
    sharding = NamedSharding(mesh, PartitionSpec("model"))

    def one_model(model: ModelState, params: EnvParams) -> ModelState:
        def body(m, _):
            return _iteration(m, params, cfg), None

        return jax.lax.scan(body, model, None, length=cfg.chunk_iterations)[0]

    return jax.jit(jax.vmap(one_model), in_shardings=(sharding, sharding),
                   out_shardings=sharding, donate_argnums=0)


def init_models(keys: jax.Array, params: EnvParams, cfg: LearnerConfig, online=None):
    """Stacked fresh models: one per key/params row (``online`` stacked the same way, or None)."""
    if online is None:
        models = jax.vmap(lambda k, p: init_model(k, p, cfg))(keys, params)
    else:
        models = jax.vmap(lambda k, p, w: init_model(k, p, cfg, w))(keys, params, online)
    # Distinct buffers for every leaf (the target starts as the online weights), so the chunk
    # function may donate its input.
    return jax.tree.map(lambda x: jnp.array(x, copy=True), models)


def take_stats(models: ModelState) -> tuple[ModelState, dict[str, np.ndarray]]:
    """Per-model statistics since the last call, and the models with the counters reset."""
    s = gather(models.stats)
    episodes = np.asarray(s.episodes)
    updates = np.maximum(np.asarray(s.updates), 1)
    safe = np.maximum(episodes, 1)
    report = {
        "episodes": episodes.astype(int),
        "mean_return": np.where(episodes > 0, np.asarray(s.returns) / safe, np.nan),
        "goal_rate": np.where(episodes > 0, np.asarray(s.goals) / safe, np.nan),
        "collision_rate": np.where(episodes > 0, np.asarray(s.collisions) / safe, np.nan),
        "loss": np.asarray(s.loss) / updates,
        "mean_q": np.asarray(s.q) / updates,
    }
    zero = jax.tree.map(jnp.zeros_like, models.stats)
    return models.replace(stats=zero), report


class Learner(NamedTuple):
    """How the runner drives a phase's stacked training state."""

    make_chunk: Callable  # (LearnerConfig, Mesh) -> jitted (state, params) -> state
    take_stats: Callable  # state -> (state, per-model report of numpy arrays)
    nets: Callable  # state -> stacked per-model flax nets (what is scored, kept and exported)


PER_MODEL = Learner(make_chunk, take_stats, lambda models: models.average)
