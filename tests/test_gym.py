"""The Gymnasium face: registration, check_env, seeding, masks, errors, rendering, vector env."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import jaxcross
import jaxcross.gym as jgym

ENV_ID = "jaxcross/Crossing-v0"
START = {0: (60, 265), 1: (580, 185)}
UP3, RIGHT1, NOOP = 20, 6, 24
UNIT = [(0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1), (1, 0), (1, 1)]
MOVES = [(UNIT[a % 8][0] * (a // 8 + 1), UNIT[a % 8][1] * (a // 8 + 1)) for a in range(24)]
MOVES.append((0, 0))

def hand_mask(car_left, car_top):
    """The spec's mask: a move is valid iff the car centre after it stays on screen."""
    cx, cy = car_left + 30, car_top + 15
    return np.array([a == NOOP or (0 <= cx + dx < 640 and 0 <= cy + dy < 480)
                     for a, (dx, dy) in enumerate(MOVES)])


def test_registered_with_both_entry_points():
    spec = gym.spec(ENV_ID)
    assert spec.entry_point == "jaxcross.gym:CrossingEnv"
    assert spec.vector_entry_point == "jaxcross.gym:CrossingVectorEnv"
    jgym.register_envs()  # idempotent
    env = gym.make(ENV_ID, preset="reference", theta=(1, -2, 0), reward="fixed")
    base = env.unwrapped
    assert isinstance(base, jgym.CrossingEnv)
    assert env.observation_space == gym.spaces.Box(*jgym.observation_bounds(), (14,), np.float32)
    assert env.action_space == gym.spaces.Discrete(25)
    expected = jaxcross.reference_params((2.0, 1 / 3, 1.0), reward="fixed")
    for name in ("exponents", "shaped", "collision_reward", "time_limit"):
        np.testing.assert_allclose(np.asarray(getattr(base.params, name)),
                                   np.asarray(getattr(expected, name)))
    assert base.metadata["render_fps"] == 60
    assert set(base.metadata["render_modes"]) == {"human", "rgb_array"}


def test_import_is_cheap_and_qualified_id_registers():
    code = (
        "import sys, jaxcross\n"
        "assert 'jax' not in sys.modules and 'gymnasium' not in sys.modules\n"
        "import gymnasium as gym\n"
        "env = gym.make('jaxcross.gym:jaxcross/Crossing-v0', preset='paper', theta=(2, 0, -1))\n"
        "obs, info = env.reset(seed=0)\n"
        "assert obs.shape == (14,) and info['action_mask'].dtype.name == 'int8'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


@pytest.mark.parametrize(("preset", "reward"), [("paper", "shaped"), ("reference", "fixed")])
def test_check_env(preset, reward):
    env = gym.make(ENV_ID, preset=preset, reward=reward)
    check_env(env.unwrapped)  # with the spec: also makes and renders every render mode
    env.close()


def rollout(env, seed, steps=60):
    """Masked random actions from a numpy rng seeded like the env."""
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    frames = [obs]
    rewards = []
    for _ in range(steps):
        valid = np.flatnonzero(info["action_mask"])
        obs, reward, terminated, truncated, info = env.step(int(rng.choice(valid)))
        frames.append(obs)
        rewards.append(reward)
        if terminated or truncated:
            obs, info = env.reset()
    return np.stack(frames), np.array(rewards)


@pytest.mark.parametrize("preset", ["paper", "reference"])
def test_reset_seed_is_reproducible(preset):
    env_a, env_b = (gym.make(ENV_ID, preset=preset) for _ in range(2))
    frames_a, rewards_a = rollout(env_a, 11)
    frames_b, rewards_b = rollout(env_b, 11)
    assert all(frame in env_a.observation_space for frame in frames_a)
    np.testing.assert_array_equal(frames_a, frames_b)
    np.testing.assert_array_equal(rewards_a, rewards_b)
    frames_c, _ = rollout(env_a, 11)  # the same env, seeded again
    np.testing.assert_array_equal(frames_a, frames_c)
    # Another seed: another pedestrian (the car may be the same).
    peds = {rollout(env_a, seed, 30)[0][:, 8:10].tobytes() for seed in (12, 13, 2**32 + 11)}
    assert len(peds | {frames_a[:31, 8:10].tobytes()}) == 4


def test_seed_to_key_keeps_large_seeds_apart():
    import jax

    data = {s: tuple(np.asarray(jax.random.key_data(jgym.seed_to_key(s))).tolist())
            for s in (0, 1, 2**32, 2**32 + 1, 2**64)}
    assert len(set(data.values())) == 5
    assert data[1] == tuple(np.asarray(jax.random.key_data(jax.random.key(1))).tolist())
    with pytest.raises(ValueError, match="seed"):
        jgym.seed_to_key(-1)


def test_direction_option_and_constructor():
    env = gym.make(ENV_ID)
    for direction, goal in ((0, (640, 280)), (1, (0, 200))):
        obs, info = env.reset(seed=0, options={"direction": direction})
        assert tuple(obs[:2]) == START[direction] and tuple(obs[12:]) == goal
        assert info["direction"] == direction
    fixed = gym.make(ENV_ID, direction=1)
    assert all(fixed.reset(seed=s)[0][0] == 580 for s in range(5))
    drawn = {int(env.reset(seed=s)[0][0]) for s in range(20)}
    assert drawn == {60, 580}
    with pytest.raises(ValueError, match="direction"):
        env.reset(options={"direction": 2})
    with pytest.raises(ValueError, match="direction"):
        gym.make(ENV_ID, direction="up")


def test_masks_int8_info_bool_method_and_sampling():
    env = gym.make(ENV_ID, direction=1)
    obs, info = env.reset(seed=3)
    rng_space = gym.spaces.Discrete(25, seed=0)
    saw_invalid = False
    for _ in range(80):  # drive up to the top edge: the up moves become invalid
        mask = info["action_mask"]
        assert mask.dtype == np.int8 and mask.shape == (25,)
        np.testing.assert_array_equal(mask.astype(bool), env.unwrapped.action_masks())
        assert env.unwrapped.action_masks().dtype == bool
        np.testing.assert_array_equal(mask.astype(bool), hand_mask(obs[0], obs[1]))
        for _ in range(5):
            assert mask[rng_space.sample(mask=mask)] == 1
        saw_invalid |= not mask.all()
        obs, _, terminated, truncated, info = env.step(UP3)
        assert not (terminated or truncated)
    assert saw_invalid and obs[1] == -13  # the centre is at y = 2: 3 px more would leave


def test_masked_out_action_is_a_noop():
    env = gym.make(ENV_ID, direction=1)
    obs, _ = env.reset(seed=0)
    for _ in range(66):
        obs, *_ = env.step(UP3)
    assert obs[1] == -13 and not env.unwrapped.action_masks()[UP3]
    after, _, _, _, info = env.step(UP3)
    assert after[1] == -13 and after[0] == obs[0]
    assert info["valid_action"] is False and info["action"] == NOOP
    _, _, _, _, info = env.step(np.int64(RIGHT1 + 16))  # a valid numpy integer id
    assert info["valid_action"] is True and info["action"] == 22


@pytest.mark.parametrize("action", [25, -1, 3.5, "a", None, True, np.array([1, 2]),
                                    np.float32(2.0)])
def test_invalid_action_raises_a_clear_error(action):
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    with pytest.raises(jgym.InvalidActionError, match="action must be an integer id") as err:
        env.unwrapped.step(action)
    assert isinstance(err.value, gym.error.InvalidAction) and isinstance(err.value, ValueError)
    assert repr(action) in str(err.value)
    with pytest.raises(ValueError):  # through the wrappers gym.make adds, too
        env.step(action)


def test_step_before_reset():
    with pytest.raises(gym.error.ResetNeeded):
        jgym.CrossingEnv().step(0)


@pytest.mark.parametrize(("preset", "limit", "terminal"), [("paper", 522, False),
                                                            ("reference", 641, True)])
def test_timeouts(preset, limit, terminal):
    env = gym.make(ENV_ID, preset=preset, direction=0)
    env.reset(seed=5)
    for t in range(1, limit + 1):
        _, reward, terminated, truncated, info = env.step(NOOP)
        assert np.isfinite(reward)
        if t < limit:
            assert not (terminated or truncated), t
    assert info["timeout"] and not info["collision"]
    assert (terminated, truncated) == (terminal, not terminal)


@pytest.mark.filterwarnings("ignore:.*render_mode='ascii':UserWarning")
@pytest.mark.parametrize(("kwargs", "match"), [
    (dict(theta=(3, 0, 0)), "theta"),
    (dict(theta=(0, 0, -5), preset="reference"), "theta"),
    (dict(theta=(0, 0)), "theta"),
    (dict(preset="papr"), "unknown preset 'papr'"),
    (dict(reward="sparse"), "unknown reward 'sparse'"),
    (dict(render_mode="ascii"), "render_mode"),
    (dict(observation={"observe_car_move": True}), "unknown flag.*'observe_car_move'"),
    (dict(observation={"observe_car_motion": 1}), r"observation\['observe_car_motion'\] must be"),
    (dict(observation=["observe_car_motion"]), "observation must be a mapping"),
])
def test_bad_input_through_make(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(ENV_ID, **kwargs)
    if "render_mode" not in kwargs:
        with pytest.raises(ValueError, match=match):
            gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", **kwargs)


def test_a_zoos_observation_fills_the_unused_slot_in_both_envs():
    observation = {"observe_motion": True, "observe_car_motion": True}
    env = gym.make(ENV_ID, observation=observation)
    envs = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point",
                        observation=observation)
    obs, _ = env.reset(seed=0)
    vec_obs, _ = envs.reset(seed=0)
    for action in (22, 13, 13):  # 3 px in direction 6, then 2 px in direction 5
        obs, *_ = env.step(action)
        vec_obs, *_ = envs.step(np.array([action, 24]))
        move = jaxcross.ACTION_MOVES[action].tolist()
        assert obs[6:8].tolist() == move and vec_obs[0, 6:8].tolist() == move
        assert vec_obs[1, 6:8].tolist() == [0, 0]  # the no-op
        assert env.observation_space.contains(obs) and envs.observation_space.contains(vec_obs)
    assert gym.make(ENV_ID).unwrapped.params.observe_car_motion.item() is False
    env.close()
    envs.close()


# ----------------------------------------------------------------------------- rendering


def test_rgb_array_render_headless():
    env = gym.make(ENV_ID, render_mode="rgb_array", direction=0)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8
    assert frame.std() > 10 and len(np.unique(frame.reshape(-1, 3), axis=0)) > 100
    for _ in range(30):
        env.step(22)  # right at 3: the car moves 90 px
    moved = env.render()
    changed = np.any(moved != frame, axis=-1)
    ys, xs = np.nonzero(changed)
    assert changed[265:295, 60:90].any() and changed[265:295, 150:210].any()
    assert xs.min() >= 0 and ys.min() >= 0
    env.close()


def test_human_render_opens_and_closes_a_window():
    import pygame

    env = gym.make(ENV_ID, render_mode="human")
    env.reset(seed=0)  # renders a frame (dummy SDL video driver in the tests)
    assert pygame.display.get_init() and pygame.display.get_surface().get_size() == (640, 480)
    assert env.render() is None
    env.step(NOOP)
    env.close()
    assert not pygame.display.get_init()


# ----------------------------------------------------------------------------- vector env


N = 4  # one batch size for every vector test: the vector step compiles once per size


def test_make_vec_steps_all_envs_with_per_env_masks():
    n = N
    envs = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point",
                        preset="paper", theta=(1, 1, -1))
    assert isinstance(envs, jgym.CrossingVectorEnv)
    assert envs.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    assert envs.observation_space.shape == (n, 14)
    assert envs.action_space == gym.spaces.MultiDiscrete([25] * n)
    obs, info = envs.reset(seed=0, options={"direction": 1})
    assert obs.shape == (n, 14) and obs.dtype == np.float32
    rng = np.random.default_rng(0)
    for _ in range(100):
        mask = info["action_mask"]
        assert mask.shape == (n, 25) and mask.dtype == np.int8
        assert envs.action_masks().dtype == bool
        np.testing.assert_array_equal(mask.astype(bool), envs.action_masks())
        for i in range(n):
            np.testing.assert_array_equal(mask[i].astype(bool), hand_mask(*obs[i, :2]))
        actions = np.array([rng.choice(np.flatnonzero(m)) for m in mask])
        obs, reward, terminated, truncated, info = envs.step(actions)
        assert reward.shape == (n,) and terminated.dtype == bool
        assert obs in envs.observation_space
    # Per-env pedestrians differ.
    assert len({tuple(o[8:10]) for o in obs}) > 1


def test_make_vec_default_mode_and_sync_mode():
    envs = gym.make_vec(ENV_ID, num_envs=N)  # a vector entry point is the default
    assert isinstance(envs, jgym.CrossingVectorEnv)
    sync = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="sync", preset="reference")
    obs, info = sync.reset(seed=0)
    assert obs.shape == (2, 14) and info["action_mask"].shape == (2, 25)
    sync.step(np.array([NOOP, NOOP]))
    sync.close()


def test_vector_autoreset_same_step():
    # Even envs drive right at 1 px/step: the goal after 521 steps (left 60 → 581); odd ones
    # idle and are truncated at the paper limit of 522. The pedestrian has long left the car's lane
    # before the car reaches the footpath.
    envs = gym.make_vec(ENV_ID, num_envs=N, direction=0)
    obs, _ = envs.reset(seed=4)
    drives = np.arange(N) % 2 == 0
    actions = np.where(drives, RIGHT1, NOOP)
    for t in range(1, 523):
        obs, reward, terminated, truncated, info = envs.step(actions)
        done = terminated | truncated
        np.testing.assert_array_equal(info["_final_obs"], done)
        if t < 521:
            assert not done.any()
        if t == 521:
            np.testing.assert_array_equal(terminated, drives)
            assert not truncated.any()
            np.testing.assert_array_equal(info["final_info"]["goal"], drives)
            np.testing.assert_array_equal(info["final_info"]["_goal"], drives)
            np.testing.assert_array_equal(info["final_obs"][drives, 0], 581)
            np.testing.assert_array_equal(obs[drives, 0], START[0][0])  # the next episode
            assert envs.action_masks()[drives].all()
        if t == 522:
            np.testing.assert_array_equal(truncated, ~drives)
            assert not terminated.any()
            np.testing.assert_array_equal(info["final_obs"][~drives, 0], START[0][0])
            np.testing.assert_array_equal(obs[drives, 0], 61)  # the drivers drive on
    obs, reward, terminated, truncated, info = envs.step(actions)
    assert not (terminated | truncated).any() and not info["_final_obs"].any()


def test_vector_reset_seed_reproducible_and_bad_actions():
    envs = gym.make_vec(ENV_ID, num_envs=4)

    def run(seed):
        obs, _ = envs.reset(seed=seed)
        out = [obs]
        for _ in range(20):
            out.append(envs.step(np.full(4, NOOP))[0])
        return np.stack(out)

    np.testing.assert_array_equal(run(1), run(1))
    assert not np.array_equal(run(1), run(2))
    obs, _ = envs.reset(seed=[5, 6, 7, 8])
    again, _ = envs.reset(seed=[5, 6, 7, 8])
    np.testing.assert_array_equal(obs, again)
    with pytest.raises(gym.error.InvalidAction, match=r"env\(s\) \[2\] got \[25\]"):
        envs.step(np.array([0, 1, 25, 3]))
    with pytest.raises(ValueError, match="shape"):
        envs.step(np.array([0, 1, 2]))
    with pytest.raises(ValueError, match="integer"):
        envs.step(np.array([0.0, 1.0, 2.0, 3.0]))
    with pytest.raises(ValueError, match="num_envs"):
        jgym.CrossingVectorEnv(num_envs=0)


def test_one_compile_serves_every_preset_theta_and_reward():
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    env.step(0)
    sizes = (jgym.kernels.RESET._cache_size(), jgym.kernels.STEP._cache_size())
    for kwargs in (dict(preset="reference"), dict(theta=(2, -2, 1)), dict(reward="fixed"),
                   dict(preset="reference", reward="fixed", theta=(-1, 0, 2))):
        other = gym.make(ENV_ID, **kwargs)
        other.reset(seed=1)
        other.step(3)
    assert (jgym.kernels.RESET._cache_size(), jgym.kernels.STEP._cache_size()) == sizes


def _drive_straight_shielded(env_or_envs, steps: int, vector: bool):
    """Drive right at full speed where the mask allows it (else the lowest allowed action),
    checking every mask against the shield of the raw observation; the steps it narrowed."""
    from jaxcross.core.shield import shield_mask

    obs, info = env_or_envs.reset(seed=3, options={"direction": 0})
    narrowed = 0
    for _ in range(steps):
        mask = info["action_mask"].astype(bool)
        rows = np.atleast_2d(obs)
        plain = np.stack([hand_mask(*o[:2]) for o in rows])
        want = np.stack([np.asarray(shield_mask(jnp.asarray(o), jnp.asarray(m)))
                         for o, m in zip(rows, plain, strict=True)])
        np.testing.assert_array_equal(np.atleast_2d(mask), want)
        np.testing.assert_array_equal(np.atleast_2d(env_or_envs.action_masks()), want)
        narrowed += int((want != plain).any())
        pick = np.where(want[:, 22], 22, want.argmax(axis=1))
        obs, _, terminated, truncated, info = env_or_envs.step(pick if vector else int(pick[0]))
        if not vector and (terminated or truncated):
            obs, info = env_or_envs.reset(options={"direction": 0})
    return narrowed


def test_shield_narrows_the_masks_of_both_envs_as_the_core_shield_does():
    env = gym.make(ENV_ID, preset="paper", shield=True).unwrapped
    assert _drive_straight_shielded(env, 300, vector=False) > 0
    envs = gym.make_vec(ENV_ID, num_envs=4, preset="paper", shield=True)
    assert _drive_straight_shielded(envs, 150, vector=True) > 0
    with pytest.raises(ValueError, match="shield must be True or False"):
        gym.make(ENV_ID, shield="yes")
