"""The Gymnasium env's observation spaces (raw or scaled) and its argument checks."""

from __future__ import annotations

from collections.abc import Mapping

import gymnasium
import numpy as np
from gymnasium import spaces

from jaxcross.core.presets import make_params
from jaxcross.core.reward import MAX_SPEED
from jaxcross.core.types import (
    CAR_H,
    CAR_HIGH,
    CAR_LOW,
    CAR_W,
    GOAL_POINT,
    NUM_ACTIONS,
    OBS_SIZE,
    PED_H,
    PED_W,
    SCREEN_H,
    SCREEN_W,
)
from jaxcross.learn.dqn import INPUT_SCALE, INPUT_SHIFT
from jaxcross.zoo.models import OBSERVATION_FLAGS

PED_MARGIN = 32  # px a present pedestrian can be off screen (one random step is < 20 px)


class InvalidActionError(gymnasium.error.InvalidAction, ValueError):
    """An action that is not an integer id in 0..24 (catch as either parent)."""


def observation_bounds() -> tuple[np.ndarray, np.ndarray]:
    """(low, high) float32[14] of every observation the env can return.

    Car: its centre stays on screen (the mask). The unused second-vehicle slot (zeros, or the
    pedestrian's last displacement and the car's last move, ±3 px at most) gets a car's
    bounds, its last two from −3, and sizes range from 0, so no entry has low == high
    (Gymnasium warns about those on every ``make``). Pedestrian: at most one step (< 32 px) off
    screen, zeros once gone."""
    car_low = [*CAR_LOW, 0, 0]
    car_high = [*CAR_HIGH, CAR_W, CAR_H]
    low = np.array(
        [*car_low, *CAR_LOW, -MAX_SPEED, -MAX_SPEED, -PED_MARGIN - PED_W, -PED_MARGIN - PED_H, 0, 0,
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


def handed_out(features, scaled: bool) -> np.ndarray:
    """The observation(s) an env returns: raw, or scaled (``scaled=True``)."""
    return scale_observation(features) if scaled else np.array(features)


def box_space(scaled: bool) -> spaces.Box:
    low, high = scaled_observation_bounds() if scaled else observation_bounds()
    return spaces.Box(low, high, (OBS_SIZE,), np.float32)


def check_flag(value, name: str) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def env_params(preset: str, theta, reward: str, observation: Mapping | None):
    """The env's ``make_params``, with the observation flags ``observation`` (a zoo's
    ``Zoo.observation``, so its networks see what they were trained on; None: the published
    layout); an unknown flag or a non-bool value is a ValueError naming it."""
    if observation is not None and not isinstance(observation, Mapping):
        raise ValueError(f"observation must be a mapping of flags (a zoo's Zoo.observation), "
                         f"got {observation!r}")
    flags = dict(observation or {})
    unknown = sorted(set(flags) - set(OBSERVATION_FLAGS))
    if unknown:
        raise ValueError(f"observation: unknown flag(s) {', '.join(map(repr, unknown))}; "
                         f"choose from {', '.join(OBSERVATION_FLAGS)}")
    return make_params(preset, theta, reward,
                       **{k: check_flag(v, f"observation[{k!r}]") for k, v in flags.items()})


def check_direction(direction, where: str) -> int:
    if direction is None:
        return -1
    if isinstance(direction, bool) or not isinstance(direction, int | np.integer) or int(
        direction
    ) not in (0, 1):
        raise ValueError(f"{where}: direction must be 0 (left→right), 1 (right→left) or None, "
                         f"got {direction!r}")
    return int(direction)


def reset_direction(options, default: int) -> int:
    if options and "direction" in options:
        return check_direction(options["direction"], "reset options")
    return default


def check_action(action) -> np.int32:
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


def check_actions(actions, num_envs: int) -> np.ndarray:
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
