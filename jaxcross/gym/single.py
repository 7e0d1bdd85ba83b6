"""``CrossingEnv``: one crossing episode at a time behind the Gymnasium API."""

from __future__ import annotations

from typing import Any

import gymnasium
import jax
import numpy as np
from gymnasium import spaces

from jaxcross.core.types import NUM_ACTIONS, OBS_SIZE
from jaxcross.gym import frames
from jaxcross.gym.kernels import (
    BOOL_INFO,
    DRAW_BLOCK,
    DRAW_NEXT,
    FLOAT_INFO,
    RESET,
    STEP,
    handed_masks,
    seed_to_key,
)
from jaxcross.gym.spaces import (
    box_space,
    check_action,
    check_direction,
    check_flag,
    env_params,
    handed_out,
    reset_direction,
)


class CrossingEnv(gymnasium.Env):
    """One crossing episode at a time behind the Gymnasium API (see the module docstring)."""

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": frames.RENDER_FPS}

    def __init__(self, preset: str = "paper", theta=(0, 0, 0), reward: str = "shaped",
                 render_mode: str | None = None, direction: int | None = None,
                 scaled: bool = False, shield: bool = False,
                 observation: dict | None = None):
        self.params = env_params(preset, theta, reward, observation)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or "
                             f"None, got {render_mode!r}")
        self.preset, self.theta, self.reward_kind = preset, tuple(theta), reward
        self.render_mode = render_mode
        self.direction = check_direction(direction, "CrossingEnv")
        self.scaled = check_flag(scaled, "scaled")
        self.shield = check_flag(shield, "shield")
        self.observation_space = box_space(self.scaled)
        self.action_space = spaces.Discrete(NUM_ACTIONS)
        self._key: jax.Array | None = None
        self._state = None
        self._draws, self._next_draw = np.zeros(0), 0
        self._obs: np.ndarray | None = None
        self._mask: np.ndarray | None = None
        self._episode_direction = 0
        self._ped_velocity = np.array(frames.START_VELOCITY)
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
        direction = reset_direction(options, self.direction)
        self._key, obs, self._state = RESET(self._key, self.params, np.int32(direction))
        self._key, draws = DRAW_NEXT(self._key)
        features, mask, episode_direction, self._draws = jax.device_get(
            (obs.features, obs.action_mask, self._state.direction, draws))
        self._next_draw = 0
        self._episode_direction = int(episode_direction)
        mask = handed_masks(features, mask, self.shield)
        self._set_obs(features, mask)
        self._ped_velocity, self._frame = np.array(frames.START_VELOCITY), 0
        info = {"action_mask": mask.astype(np.int8), "direction": self._episode_direction}
        if self.render_mode == "human":
            self._render_frame()
        return handed_out(features, self.scaled), info

    def step(self, action):
        if self._state is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        action = check_action(action)
        if self._next_draw == DRAW_BLOCK:
            self._key, draws = DRAW_NEXT(self._key)
            self._draws, self._next_draw = jax.device_get(draws), 0
        draw = self._draws[self._next_draw]
        self._next_draw += 1
        self._state, floats, ints = STEP(self._state, action, draw, self.params)
        floats, ints = jax.device_get((floats, ints))
        features, reward = floats[:OBS_SIZE].astype(np.float32), floats[OBS_SIZE]
        mask, flags = handed_masks(features, ints[:NUM_ACTIONS], self.shield), ints[NUM_ACTIONS:]
        self._ped_velocity = frames.ped_velocity(self._obs, features, self._ped_velocity)
        self._set_obs(features, mask)
        self._frame += 1
        info = {key: bool(v) for key, v in zip(BOOL_INFO, flags[2:], strict=False)}
        info["action"] = int(flags[-1])
        info.update(zip(FLOAT_INFO, floats[OBS_SIZE + 1:].tolist(), strict=True))
        info["action_mask"] = mask.astype(np.int8)
        info["direction"] = self._episode_direction
        if self.render_mode == "human":
            self._render_frame()
        return (handed_out(features, self.scaled), float(reward), bool(flags[0]),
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
        return frames.scene(self._obs, self._episode_direction, self._ped_velocity, self._frame)

    def _get_renderer(self):
        if self._renderer is None:
            self._renderer = frames.new_renderer()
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
