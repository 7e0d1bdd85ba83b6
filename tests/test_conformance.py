"""The reference preset reproduces the original simulator step for step.

The recorded uniform draws are fed in; every step's observation, mask, reward and done flag must
equal the recording. Run in float64 (as the original): the pedestrian's rotation rounds to whole
pixels, and float32 would flip a rounding now and then.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcross
from jaxcross.core import dynamics

SCENARIO_DIRECTION = {0: 0, 1: 1, 8: 0, 9: 1}  # 0/1 shaped, 8/9 fixed reward


def _params(episode):
    reward = "fixed" if episode["scenario"] >= 8 else "shaped"
    exponents = [episode[f"{t}_coeff"] for t in ("speed", "position", "steering")]
    return jaxcross.reference_params(exponents, reward=reward)


def _recorded_reward(value):
    return -np.inf if value == "-inf" else float(value)


@pytest.fixture(scope="module")
def x64():
    with jax.enable_x64(True):
        yield


def _replay(episode):
    params = _params(episode)
    direction = SCENARIO_DIRECTION[episode["scenario"]]
    ped = dynamics.spawn_pedestrian(jnp.asarray(episode["reset_rand_draws"]), jnp.float64)
    state = jaxcross.initial_state(direction, ped, params)
    step = jax.jit(jaxcross.step_with_draws)
    yield jaxcross.observe(state), None, None, None
    for rec in episode["steps"]:
        draw = rec["step_rand_draws"][0] if rec["step_rand_draws"] else 0.0
        obs, state, reward, terminated, truncated, _ = step(state, rec["action"], draw, params)
        yield obs, float(reward), bool(terminated), bool(truncated)


def test_all_eighteen_episodes_recorded(reference_traces):
    assert len(reference_traces) == 18


@pytest.mark.parametrize("index", range(18))
def test_episode_replays_exactly(index, reference_traces, x64):
    episode = reference_traces[index]
    frames = _replay(episode)
    obs0, *_ = next(frames)
    np.testing.assert_array_equal(np.asarray(obs0.features), episode["obs0"])
    mask_before = np.asarray(obs0.action_mask)
    total = 0.0
    for t, (rec, (obs, reward, terminated, truncated)) in enumerate(
        zip(episode["steps"], frames, strict=False)
    ):
        np.testing.assert_array_equal(mask_before, np.asarray(rec["mask"], bool), f"mask, step {t}")
        np.testing.assert_array_equal(np.asarray(obs.features), rec["obs"], f"obs, step {t}")
        expected = _recorded_reward(rec["reward"])
        if np.isinf(expected):
            assert reward == expected, f"reward, step {t}"
        else:
            assert reward == pytest.approx(expected, rel=1e-12, abs=1e-12), f"reward, step {t}"
        assert (terminated or truncated) == rec["done"], f"done, step {t}"
        assert not truncated, "the reference preset reports time-outs as terminal"
        mask_before = np.asarray(obs.action_mask)
        total += reward
    assert len(episode["steps"]) == episode["length"]
    assert total == pytest.approx(_recorded_reward(episode["return"]), rel=1e-12)
