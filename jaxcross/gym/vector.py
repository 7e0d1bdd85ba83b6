"""``CrossingVectorEnv``: N crossing episodes stepped together, one jitted call a step."""

from __future__ import annotations

from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from jaxcross.core.types import GOAL_POINT, NUM_ACTIONS, RIGHT_TO_LEFT
from jaxcross.gym import frames
from jaxcross.gym.kernels import (
    INFO_KEYS,
    VECTOR_RESET,
    VECTOR_STEP,
    handed_masks,
    seed_to_key,
)
from jaxcross.gym.spaces import (
    box_space,
    check_actions,
    check_direction,
    check_flag,
    env_params,
    handed_out,
    reset_direction,
)


class CrossingVectorEnv(VectorEnv):
    """N crossing envs stepped in one jitted, vmapped call, auto-reset in the same step."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": frames.RENDER_FPS,
                "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int, preset: str = "paper", theta=(0, 0, 0),
                 reward: str = "shaped", direction: int | None = None,
                 render_mode: str | None = None, scaled: bool = False, shield: bool = False,
                 observation: dict | None = None):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or (
                num_envs < 1):
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"CrossingVectorEnv: render_mode must be 'rgb_array' (one frame per "
                             f"env) or None, got {render_mode!r}; for a window wrap it in "
                             f"gymnasium.wrappers.vector.HumanRendering")
        self.params = env_params(preset, theta, reward, observation)
        self.preset, self.theta, self.reward_kind = preset, tuple(theta), reward
        self.render_mode = render_mode
        self.num_envs = int(num_envs)
        self.direction = check_direction(direction, "CrossingVectorEnv")
        self.scaled = check_flag(scaled, "scaled")
        self.shield = check_flag(shield, "shield")
        self.single_observation_space = box_space(self.scaled)
        self.single_action_space = spaces.Discrete(NUM_ACTIONS)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._key: jax.Array | None = None
        self._states = None
        self._mask: np.ndarray | None = None
        # What render() draws: raw observations, the pedestrians' last moves, frame counters.
        self._features: np.ndarray | None = None
        self._ped_velocity = np.tile(frames.START_VELOCITY, (self.num_envs, 1))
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
        direction = reset_direction(options, self.direction)
        obs, self._states = VECTOR_RESET(keys, self.params, np.int32(direction))
        features, mask = jax.device_get((obs.features, obs.action_mask))
        mask = handed_masks(features, mask, self.shield)
        self._mask = np.array(mask, dtype=bool)
        self._track(np.array(features), np.ones(self.num_envs, bool))
        info = self._with_masks({"action_mask": mask.astype(np.int8)})
        return handed_out(features, self.scaled), info

    def step(self, actions):
        if self._states is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        actions = check_actions(actions, self.num_envs)
        self._key, obs, self._states, reward, terminated, truncated, info = VECTOR_STEP(
            self._key, self._states, actions, self.params, np.int32(self.direction))
        features, mask, reward, terminated, truncated, info = jax.device_get(
            (obs.features, obs.action_mask, reward, terminated, truncated, info))
        mask = handed_masks(features, mask, self.shield)
        self._mask = np.array(mask, dtype=bool)
        done = terminated | truncated
        self._track(np.array(features), done)
        final = info["final_obs"]
        out = {key: info[key] for key in INFO_KEYS}
        out["action_mask"] = mask.astype(np.int8)
        out = self._with_masks(out)
        final_info = {key: info[key] for key in INFO_KEYS}
        final_info["action_mask"] = handed_masks(final.features, final.action_mask,
                                                 self.shield).astype(np.int8)
        out["final_obs"] = handed_out(final.features, self.scaled)
        out["_final_obs"] = done.copy()
        out["final_info"] = self._with_masks(final_info, done)
        out["_final_info"] = done.copy()
        return (handed_out(features, self.scaled), np.array(reward), np.array(terminated),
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
            self._renderer = frames.new_renderer()
        directions = (self._features[:, 12] == GOAL_POINT[RIGHT_TO_LEFT, 0]).astype(int)
        return tuple(self._renderer.to_array(frames.scene(f, d, v, k)) for f, d, v, k in zip(
            self._features, directions, self._ped_velocity, self._frames, strict=True))

    def _track(self, features: np.ndarray, new_episode: np.ndarray) -> None:
        """Keep what ``render`` draws; a new episode's pedestrian faces up at frame 0."""
        if self._features is not None:
            moved = frames.ped_velocity(self._features, features, self._ped_velocity)
            self._ped_velocity = np.where(new_episode[:, None], frames.START_VELOCITY, moved)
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
