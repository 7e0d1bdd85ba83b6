"""Gymnasium face of the crossing world: ``jaxcross/Crossing-v0``, single and vectorised.

Registration happens when this module is imported (``register_envs`` is idempotent)::

    import gymnasium as gym
    import jaxcross.gym  # noqa: F401  (registers jaxcross/Crossing-v0)
    env = gym.make("jaxcross/Crossing-v0", preset="paper", theta=(0, 0, 0), reward="shaped")
    envs = gym.make_vec("jaxcross/Crossing-v0", num_envs=1024)  # one jitted call per step

or, with nothing imported but gymnasium, through the module-qualified id
``gym.make("jaxcross.gym:jaxcross/Crossing-v0", ...)``. (Gymnasium 1.x no longer loads
``gymnasium.envs`` entry-point plugins, so a plain ``import gymnasium`` cannot register it.)
``import jaxcross`` itself stays cheap: it imports neither gymnasium nor this module.

Spaces (one env):
  * observation: ``Box(14,)`` float32 — ``[car left, top, 60, 30, 0, 0, 0, 0, ped left, top, 16,
    25, goal x, goal y]`` in raw pixels (see ``jaxcross.core.types``); bounds in
    ``observation_bounds``. With ``scaled=True`` (``gym.make(..., scaled=True)``, also for
    ``make_vec``) the same 14 numbers through the zoo's DQN input normalisation
    (``scale_observation``: ``(x - jaxcross.learn.dqn.INPUT_SHIFT) * INPUT_SCALE``, positions
    in about [-1, 1], constant slots 0), bounds ``scaled_observation_bounds``: what a learner
    without its own normalisation (MaskablePPO's MLP) wants. ``final_obs`` is scaled alike.
  * action: ``Discrete(25)`` — ``a < 24`` moves in direction ``a % 8`` at ``a // 8 + 1`` px,
    24 is the no-op.

Action masks: ``info["action_mask"]`` int8[25] (feed it to ``env.action_space.sample(mask=...)``)
and ``env.action_masks()`` bool[25] (what sb3-contrib's ``MaskablePPO`` calls). A masked-out
action is the core's documented no-op: the car stays put, as if 24 had been taken, and
``info["valid_action"]`` is False. An action that is not an integer in 0..24 raises
:class:`InvalidActionError` (a ``gymnasium.error.InvalidAction`` and a ``ValueError``) naming it.

Episode end comes from the core: ``terminated`` on a collision or the goal (and on a time-out in
the ``reference`` preset, as the original); ``truncated`` on a time-out in ``paper`` (522 steps
left→right, 581 right→left). Bad ``theta``/``preset``/``reward`` raise the presets'
``ValueError``.

Randomness: ``reset(seed=s)`` derives a JAX key from ``s`` (``seed_to_key``; for s < 2³² it is
``jax.random.key(s)``) and threads it through every later reset and step, so the same seed and
actions give the same episode. (The single env draws its pedestrian's uniforms from that key
``DRAW_BLOCK`` steps at a time and feeds them to ``jaxcross.step_with_draws``: a key split per
step would cost more than the step itself on a CPU.) ``options={"direction": 0 | 1}`` fixes the
scenario of that reset (0 left→right, 1 right→left); the constructor's ``direction`` fixes it
for every reset; otherwise it is drawn.

The vector env (``CrossingVectorEnv``, ``vector_entry_point`` of the registration) steps all N
envs in one jitted, vmapped ``jaxcross.step_auto_with_draws`` call and resets finished envs in
the same step (``AutoresetMode.SAME_STEP``): the returned observation of a finished env is the
first of its next episode; ``info["final_obs"]`` holds the finished episode's last observation
as a dense float32 (N, 14) array (not ``SyncVectorEnv``'s object array: index it with the mask)
and ``info["final_info"]`` its step info (its ``action_mask`` is the final observation's), both
valid where ``info["_final_obs"]`` is True. Every other info key ``k`` comes with ``_k``.

The jitted core functions live at module level: traced ``EnvParams`` make one compilation serve
every preset, θ and reward kind (one per batch size for the vector env).

Rendering (``render_mode="rgb_array"`` → (480, 640, 3) uint8, ``"human"`` → a Pygame window at
``metadata["render_fps"]``) goes through ``jaxcross.view.render``, imported only when rendering. The
vector env renders ``rgb_array`` only, as Gymnasium's vector API expects: ``render()`` returns a
tuple of one frame per env (like ``SyncVectorEnv``), what the vector ``RecordVideo`` and
``HumanRendering`` wrappers take; a frame costs a few milliseconds, so render a small N.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from jaxcross.core import env as core
from jaxcross.core.dynamics import PED_DRAWS
from jaxcross.core.presets import make_params
from jaxcross.core.types import (
    CAR_H,
    CAR_W,
    GOAL_POINT,
    NUM_ACTIONS,
    OBS_SIZE,
    PED_H,
    PED_W,
    RIGHT_TO_LEFT,
    SCREEN_H,
    SCREEN_W,
)
from jaxcross.learn.dqn import INPUT_SCALE, INPUT_SHIFT

ENV_ID = "jaxcross/Crossing-v0"
RENDER_FPS = 60
CAR_COLOUR = "blue"
PED_MARGIN = 32  # px a present pedestrian can be off screen (one random step is < 20 px)


class InvalidActionError(gymnasium.error.InvalidAction, ValueError):
    """An action that is not an integer id in 0..24 (catch as either parent)."""


def register_envs() -> None:
    """Register ``jaxcross/Crossing-v0`` (single and vector entry points); safe to call twice."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=ENV_ID,
            entry_point="jaxcross.gym:CrossingEnv",
            vector_entry_point="jaxcross.gym:CrossingVectorEnv",
        )


def seed_to_key(seed: int) -> jax.Array:
    """A JAX key from a non-negative integer seed of any size: ``jax.random.key`` of its low 32
    bits, folded with each further 32-bit chunk (so seeds ≥ 2³² do not collide)."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    seed = int(seed)
    key = jax.random.key(seed & 0xFFFFFFFF)
    seed >>= 32
    while seed:
        key = jax.random.fold_in(key, seed & 0xFFFFFFFF)
        seed >>= 32
    return key


def observation_bounds() -> tuple[np.ndarray, np.ndarray]:
    """(low, high) float32[14] of every observation the env can return.

    Car: its centre stays on screen (the mask). The unused second-vehicle slot (always zeros)
    gets a car's bounds, and sizes range from 0, so no entry has low == high (Gymnasium warns
    about those on every ``make``). Pedestrian: at most one step (< 32 px) off screen, zeros once
    gone."""
    half_w, half_h = CAR_W // 2, CAR_H // 2
    car_low = [-half_w, -half_h, 0, 0]
    car_high = [SCREEN_W - 1 - half_w, SCREEN_H - 1 - half_h, CAR_W, CAR_H]
    low = np.array(
        [*car_low, *car_low, -PED_MARGIN - PED_W, -PED_MARGIN - PED_H, 0, 0,
         GOAL_POINT[:, 0].min(), GOAL_POINT[:, 1].min()], np.float32)
    high = np.array(
        [*car_high, *car_high, SCREEN_W + PED_MARGIN, SCREEN_H + PED_MARGIN, PED_W, PED_H,
         GOAL_POINT[:, 0].max(), GOAL_POINT[:, 1].max()], np.float32)
    return low, high


def scale_observation(features) -> np.ndarray:
    """The DQN's input normalisation, ``(x - INPUT_SHIFT) * INPUT_SCALE`` (``jaxcross.learn.dqn``),
    on raw observations (any leading axes): positions to about [-1, 1], the pedestrian's size to +1
    while present and -1 once gone, constant slots to 0. What ``scaled=True`` returns."""
    return ((np.asarray(features, np.float32) - INPUT_SHIFT) * INPUT_SCALE).astype(np.float32)


def scaled_observation_bounds() -> tuple[np.ndarray, np.ndarray]:
    """(low, high) float32[14] of every scaled observation: ``observation_bounds`` scaled; the
    slots the scaling maps to a constant 0 get [-1, 1] (Gymnasium warns about low == high)."""
    low, high = (scale_observation(b) for b in observation_bounds())
    constant = INPUT_SCALE == 0
    return np.where(constant, -1.0, low).astype(np.float32), np.where(
        constant, 1.0, high).astype(np.float32)


def _handed_out(features, scaled: bool) -> np.ndarray:
    """The observation(s) an env returns: raw, or scaled (``scaled=True``)."""
    return scale_observation(features) if scaled else np.array(features)


def _observation_space(scaled: bool) -> spaces.Box:
    low, high = scaled_observation_bounds() if scaled else observation_bounds()
    return spaces.Box(low, high, (OBS_SIZE,), np.float32)


def _check_flag(value, name: str) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def _check_direction(direction, where: str) -> int:
    if direction is None:
        return -1
    if isinstance(direction, bool) or not isinstance(direction, int | np.integer) or int(
        direction
    ) not in (0, 1):
        raise ValueError(f"{where}: direction must be 0 (left→right), 1 (right→left) or None, "
                         f"got {direction!r}")
    return int(direction)


def _reset_direction(options, default: int) -> int:
    if options and "direction" in options:
        return _check_direction(options["direction"], "reset options")
    return default


def _check_action(action) -> np.int32:
    """An action id as int32, or InvalidActionError naming what was given."""
    value = np.asarray(action) if not isinstance(action, int | np.integer) else None
    if value is not None:
        if value.shape != () or not np.issubdtype(value.dtype, np.integer):
            raise InvalidActionError(
                f"action must be an integer id in 0..{NUM_ACTIONS - 1}, got {action!r}")
        action = value.item()
    if isinstance(action, bool) or not 0 <= int(action) < NUM_ACTIONS:
        raise InvalidActionError(
            f"action must be an integer id in 0..{NUM_ACTIONS - 1}, got {action!r}")
    return np.int32(action)


def _check_actions(actions, num_envs: int) -> np.ndarray:
    value = np.asarray(actions)
    if value.shape != (num_envs,) or not np.issubdtype(value.dtype, np.integer):
        raise InvalidActionError(
            f"actions must be {num_envs} integer ids in 0..{NUM_ACTIONS - 1} (shape "
            f"({num_envs},)), got shape {value.shape} dtype {value.dtype}: {actions!r}")
    bad = (value < 0) | (value >= NUM_ACTIONS)
    if bad.any():
        where = np.flatnonzero(bad)[:8]
        raise InvalidActionError(
            f"actions must be integer ids in 0..{NUM_ACTIONS - 1}; env(s) {where.tolist()} got "
            f"{value[where].tolist()}")
    return value.astype(np.int32)


# ----------------------------------------------------------------------------- jitted core

DRAW_BLOCK = 256  # a single env draws its pedestrian's randomness this many steps at a time
_FLOAT_INFO = ("speed_term", "position_term", "steering_term")
_BOOL_INFO = ("goal", "collision", "offroad", "timeout", "valid_action")
_INT_INFO = (*_BOOL_INFO, "action")
_INFO_KEYS = (*_INT_INFO, *_FLOAT_INFO)


def _reset_one(key, params, direction):
    """Split off a reset key; direction < 0 draws it as ``jaxcross.reset`` does."""
    key, sub = jax.random.split(key)
    k_direction, k_spawn = jax.random.split(sub)
    drawn = jax.random.randint(k_direction, (), 0, 2)
    obs, state = core.reset_to(k_spawn, params, jnp.where(direction < 0, drawn, direction))
    return key, obs, state


def _draw_block(key):
    """The next ``DRAW_BLOCK`` pedestrian draws of a single env, and the key after them."""
    key, sub = jax.random.split(key)
    return key, jax.random.uniform(sub, (DRAW_BLOCK, PED_DRAWS), jnp.result_type(float))


def _step_packed(state, action, draw, params):
    """``step_with_draws`` with its outputs packed into two arrays (one host transfer)."""
    obs, state, reward, terminated, truncated, info = core.step_with_draws(
        state, action, draw, params)
    dtype = jnp.result_type(float)  # float64 under jax_enable_x64: the reward keeps its bits
    floats = jnp.concatenate([
        obs.features.astype(dtype),
        jnp.stack([reward, *(info[k] for k in _FLOAT_INFO)]).astype(dtype),
    ])
    ints = jnp.concatenate([
        obs.action_mask.astype(jnp.int32),
        jnp.stack([terminated, truncated, *(info[k] for k in _INT_INFO)]).astype(jnp.int32),
    ])
    return state, floats, ints


def _vector_reset(keys, params, direction):
    _, obs, state = jax.vmap(_reset_one, in_axes=(0, None, None))(keys, params, direction)
    return obs, state


def _vector_step(key, states, actions, params, direction):
    key, sub = jax.random.split(key)
    draws = jax.random.uniform(sub, (actions.shape[0], core.AUTO_RESET_DRAWS))
    # This draw picks the next episode's direction (≥ 0.5 → right→left); pin it if fixed.
    d = core.DIRECTION_DRAW
    draws = draws.at[:, d].set(jnp.where(direction < 0, draws[:, d], direction))
    step = jax.vmap(core.step_auto_with_draws, in_axes=(0, 0, 0, None))
    return (key, *step(states, actions, draws, params))


_RESET = jax.jit(_reset_one)
_DRAW_BLOCK = jax.jit(_draw_block)
_STEP = jax.jit(_step_packed)
_VECTOR_RESET = jax.jit(_vector_reset)
_VECTOR_STEP = jax.jit(_vector_step)


# ----------------------------------------------------------------------------- rendering

START_VELOCITY = (0.0, -2.0)  # the pedestrian faces up before its first move


def _ped_velocity(previous, features, velocity) -> np.ndarray:
    """The pedestrian's last move (its facing and walking animation): the change of its
    position where it is present in both raw observations, else ``velocity``. Any leading axes."""
    both = (previous[..., 10] > 0) & (features[..., 10] > 0)
    return np.where(both[..., None], features[..., 8:10] - previous[..., 8:10], velocity)


def _scene(features, direction, ped_velocity, frame):
    """The ``jaxcross.view.render.Scene`` of one raw observation."""
    from jaxcross.view.render import Scene

    ped = tuple(float(v) for v in features[8:12]) if features[10] > 0 else None
    return Scene(car_rect=tuple(float(v) for v in features[0:4]), direction=int(direction),
                 colour=CAR_COLOUR, ped_rect=ped,
                 ped_velocity=tuple(float(v) for v in ped_velocity), frame=int(frame))


def _new_renderer():
    from jaxcross.view.render import Renderer

    return Renderer()


# ----------------------------------------------------------------------------- single env


class CrossingEnv(gymnasium.Env):
    """One crossing episode at a time behind the Gymnasium API (see the module docstring)."""

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": RENDER_FPS}

    def __init__(self, preset: str = "paper", theta=(0, 0, 0), reward: str = "shaped",
                 render_mode: str | None = None, direction: int | None = None,
                 scaled: bool = False):
        self.params = make_params(preset, theta, reward)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or "
                             f"None, got {render_mode!r}")
        self.preset, self.theta, self.reward_kind = preset, tuple(theta), reward
        self.render_mode = render_mode
        self.direction = _check_direction(direction, "CrossingEnv")
        self.scaled = _check_flag(scaled, "scaled")
        self.observation_space = _observation_space(self.scaled)
        self.action_space = spaces.Discrete(NUM_ACTIONS)
        self._key: jax.Array | None = None
        self._state = None
        self._draws, self._next_draw = np.zeros(0), 0
        self._obs: np.ndarray | None = None
        self._mask: np.ndarray | None = None
        self._episode_direction = 0
        self._ped_velocity = np.array(START_VELOCITY)
        self._frame = 0
        self._renderer = None
        self._window = None
        self._clock = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._key = seed_to_key(seed)
        elif self._key is None:
            self._key = seed_to_key(int(self.np_random.integers(2**32)))
        direction = _reset_direction(options, self.direction)
        self._key, obs, self._state = _RESET(self._key, self.params, np.int32(direction))
        self._key, draws = _DRAW_BLOCK(self._key)
        features, mask, episode_direction, self._draws = jax.device_get(
            (obs.features, obs.action_mask, self._state.direction, draws))
        self._next_draw = 0
        self._episode_direction = int(episode_direction)
        self._set_obs(features, mask)
        self._ped_velocity, self._frame = np.array(START_VELOCITY), 0
        info = {"action_mask": mask.astype(np.int8), "direction": self._episode_direction}
        if self.render_mode == "human":
            self._render_frame()
        return _handed_out(features, self.scaled), info

    def step(self, action):
        if self._state is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        action = _check_action(action)
        if self._next_draw == DRAW_BLOCK:
            self._key, draws = _DRAW_BLOCK(self._key)
            self._draws, self._next_draw = jax.device_get(draws), 0
        draw = self._draws[self._next_draw]
        self._next_draw += 1
        self._state, floats, ints = _STEP(self._state, action, draw, self.params)
        floats, ints = jax.device_get((floats, ints))
        features, reward = floats[:OBS_SIZE].astype(np.float32), floats[OBS_SIZE]
        mask, flags = ints[:NUM_ACTIONS], ints[NUM_ACTIONS:]
        self._ped_velocity = _ped_velocity(self._obs, features, self._ped_velocity)
        self._set_obs(features, mask)
        self._frame += 1
        info = {key: bool(v) for key, v in zip(_BOOL_INFO, flags[2:], strict=False)}
        info["action"] = int(flags[-1])
        info.update(zip(_FLOAT_INFO, floats[OBS_SIZE + 1:].tolist(), strict=True))
        info["action_mask"] = mask.astype(np.int8)
        info["direction"] = self._episode_direction
        if self.render_mode == "human":
            self._render_frame()
        return (_handed_out(features, self.scaled), float(reward), bool(flags[0]),
                bool(flags[1]), info)

    def action_masks(self) -> np.ndarray:
        """bool[25]: which actions are valid now (sb3-contrib's MaskablePPO calls this)."""
        if self._mask is None:
            raise gymnasium.error.ResetNeeded("call reset() before action_masks()")
        return self._mask.copy()

    def _set_obs(self, features, mask) -> None:
        self._obs, self._mask = np.array(features), np.array(mask, dtype=bool)

    # ------------------------------------------------------------------------- rendering

    def _scene(self):
        return _scene(self._obs, self._episode_direction, self._ped_velocity, self._frame)

    def _get_renderer(self):
        if self._renderer is None:
            self._renderer = _new_renderer()
        return self._renderer

    def render(self):
        """rgb_array: the current frame as (480, 640, 3) uint8; human: draw it in the window."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode= "
                                  "'rgb_array' or 'human' to the constructor")
            return None
        if self._obs is None:
            raise gymnasium.error.ResetNeeded("call reset() before render()")
        if self.render_mode == "rgb_array":
            return self._get_renderer().to_array(self._scene())
        self._render_frame()
        return None

    def _render_frame(self) -> None:
        import pygame

        renderer = self._get_renderer()
        if self._window is None:
            pygame.display.init()
            self._window = pygame.display.set_mode(renderer.size)
            pygame.display.set_caption("jaxcross — crossing")
            self._clock = pygame.time.Clock()
        pygame.event.pump()
        renderer.present(self._window, self._scene())
        pygame.display.flip()
        self._clock.tick(self.metadata["render_fps"])

    def close(self):
        if self._window is not None:
            import pygame

            pygame.display.quit()
            self._window = self._clock = None


# ----------------------------------------------------------------------------- vector env


class CrossingVectorEnv(VectorEnv):
    """N crossing envs stepped in one jitted, vmapped call, auto-reset in the same step."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": RENDER_FPS,
                "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int, preset: str = "paper", theta=(0, 0, 0),
                 reward: str = "shaped", direction: int | None = None,
                 render_mode: str | None = None, scaled: bool = False):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or (
                num_envs < 1):
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"CrossingVectorEnv: render_mode must be 'rgb_array' (one frame per "
                             f"env) or None, got {render_mode!r}; for a window wrap it in "
                             f"gymnasium.wrappers.vector.HumanRendering")
        self.params = make_params(preset, theta, reward)
        self.preset, self.theta, self.reward_kind = preset, tuple(theta), reward
        self.render_mode = render_mode
        self.num_envs = int(num_envs)
        self.direction = _check_direction(direction, "CrossingVectorEnv")
        self.scaled = _check_flag(scaled, "scaled")
        self.single_observation_space = _observation_space(self.scaled)
        self.single_action_space = spaces.Discrete(NUM_ACTIONS)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._key: jax.Array | None = None
        self._states = None
        self._mask: np.ndarray | None = None
        # What render() draws: raw observations, the pedestrians' last moves, frame counters.
        self._features: np.ndarray | None = None
        self._ped_velocity = np.tile(START_VELOCITY, (self.num_envs, 1))
        self._frames = np.zeros(self.num_envs, np.int64)
        self._renderer = None

    def reset(self, *, seed: int | list[int] | None = None,
              options: dict[str, Any] | None = None):
        """Reset every env. ``seed``: one int (per-env keys split from its key), a list of N
        ints (one key per env) or None; ``options={"direction": 0 | 1}`` fixes the scenario."""
        if isinstance(seed, list | tuple):
            if len(seed) != self.num_envs:
                raise ValueError(f"need {self.num_envs} seeds, got {len(seed)}")
            super().reset(seed=int(seed[0]))
            keys = jnp.stack([seed_to_key(s) for s in seed])
            self._key = jax.random.fold_in(keys[0], self.num_envs)
        else:
            super().reset(seed=seed)
            if seed is not None:
                self._key = seed_to_key(seed)
            elif self._key is None:
                self._key = seed_to_key(int(self.np_random.integers(2**32)))
            self._key, sub = jax.random.split(self._key)
            keys = jax.random.split(sub, self.num_envs)
        direction = _reset_direction(options, self.direction)
        obs, self._states = _VECTOR_RESET(keys, self.params, np.int32(direction))
        features, mask = jax.device_get((obs.features, obs.action_mask))
        self._mask = np.array(mask, dtype=bool)
        self._track(np.array(features), np.ones(self.num_envs, bool))
        info = self._with_masks({"action_mask": mask.astype(np.int8)})
        return _handed_out(features, self.scaled), info

    def step(self, actions):
        if self._states is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        actions = _check_actions(actions, self.num_envs)
        self._key, obs, self._states, reward, terminated, truncated, info = _VECTOR_STEP(
            self._key, self._states, actions, self.params, np.int32(self.direction))
        features, mask, reward, terminated, truncated, info = jax.device_get(
            (obs.features, obs.action_mask, reward, terminated, truncated, info))
        self._mask = np.array(mask, dtype=bool)
        done = terminated | truncated
        self._track(np.array(features), done)
        final = info["final_obs"]
        out = {key: info[key] for key in _INFO_KEYS}
        out["action_mask"] = mask.astype(np.int8)
        out = self._with_masks(out)
        final_info = {key: info[key] for key in _INFO_KEYS}
        final_info["action_mask"] = np.asarray(final.action_mask).astype(np.int8)
        out["final_obs"] = _handed_out(final.features, self.scaled)
        out["_final_obs"] = done.copy()
        out["final_info"] = self._with_masks(final_info, done)
        out["_final_info"] = done.copy()
        return (_handed_out(features, self.scaled), np.array(reward), np.array(terminated),
                np.array(truncated), out)

    def render(self) -> tuple[np.ndarray, ...] | None:
        """``rgb_array``: a tuple of one (480, 640, 3) uint8 frame per env — Gymnasium's vector
        convention (``SyncVectorEnv.render``; what ``gymnasium.wrappers.vector.RecordVideo``
        and ``HumanRendering`` tile), drawn as the single env draws its frame."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass "
                                  "render_mode='rgb_array' to make_vec")
            return None
        if self._features is None:
            raise gymnasium.error.ResetNeeded("call reset() before render()")
        if self._renderer is None:
            self._renderer = _new_renderer()
        directions = (self._features[:, 12] == GOAL_POINT[RIGHT_TO_LEFT, 0]).astype(int)
        return tuple(self._renderer.to_array(_scene(f, d, v, k)) for f, d, v, k in zip(
            self._features, directions, self._ped_velocity, self._frames, strict=True))

    def _track(self, features: np.ndarray, new_episode: np.ndarray) -> None:
        """Keep what ``render`` draws; a new episode's pedestrian faces up at frame 0."""
        if self._features is not None:
            moved = _ped_velocity(self._features, features, self._ped_velocity)
            self._ped_velocity = np.where(new_episode[:, None], START_VELOCITY, moved)
        self._frames = np.where(new_episode, 0, self._frames + 1)
        self._features = features

    def action_masks(self) -> np.ndarray:
        """bool[N, 25]: which actions are valid now in each env (for MaskablePPO)."""
        if self._mask is None:
            raise gymnasium.error.ResetNeeded("call reset() before action_masks()")
        return self._mask.copy()

    def _with_masks(self, info: dict, present=None) -> dict:
        """Gymnasium's vector-info convention: ``_key`` says which envs ``key`` is valid for."""
        present = np.ones(self.num_envs, bool) if present is None else present
        return {**info, **{f"_{key}": present.copy() for key in info}}


register_envs()
