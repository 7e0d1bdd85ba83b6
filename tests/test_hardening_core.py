"""Issue 12, the core's part: nothing silently wrong in the pure-JAX world (item 7), figures that
show what their titles say (item 13), Gymnasium manners (item 16)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcross
from jaxcross.core.types import NOOP

STEP = jax.jit(jaxcross.step)
START_CAR = (60, 265)  # paper preset, left→right


def _start():
    params = jaxcross.paper_params()
    _, state = jaxcross.reset_to(jax.random.key(0), params, 0)
    return params, state


# ------------------------------------------------------------------ item 7: actions and params


@pytest.mark.parametrize("action", [math.nan, -0.5, -1.0, 3.7, 24.5, 25.0, math.inf, -math.inf])
def test_jitted_step_treats_a_malformed_float_action_as_invalid(action):
    params, state = _start()
    _, nxt, _, _, _, info = STEP(jax.random.key(1), state, jnp.float32(action), params)
    assert not bool(info["valid_action"])
    assert int(info["action"]) == NOOP
    assert tuple(np.asarray(nxt.car)) == START_CAR  # the car stays put


def test_whole_float_actions_still_act_and_vmap_flags_each_env():
    params, state = _start()
    _, nxt, _, _, _, info = STEP(jax.random.key(1), state, jnp.float32(22.0), params)
    assert bool(info["valid_action"]) and int(info["action"]) == 22
    assert tuple(np.asarray(nxt.car)) == (START_CAR[0] + 3, START_CAR[1])  # right at speed 3
    states = jax.tree.map(lambda x: jnp.stack([x] * 3), state)
    actions = jnp.array([22.0, jnp.nan, -0.5], jnp.float32)
    keys = jax.random.split(jax.random.key(2), 3)
    step = jax.jit(jax.vmap(jaxcross.step, in_axes=(0, 0, 0, None)))
    *_, info = step(keys, states, actions, params)
    assert np.asarray(info["valid_action"]).tolist() == [True, False, False]
    assert np.asarray(info["action"]).tolist() == [22, NOOP, NOOP]


def test_an_int64_action_beyond_int32_does_not_wrap_into_range():
    with jax.enable_x64(True):
        params, state = _start()
        *_, info = jaxcross.step(jax.random.key(1), state, jnp.int64(2**32 + 3), params)
        assert not bool(info["valid_action"]) and int(info["action"]) == NOOP


@pytest.mark.parametrize(("leaf", "value", "message"), [
    ("ped_speed", jnp.nan, r"EnvParams\.ped_speed must be finite"),
    ("ped_speed", jnp.inf, r"EnvParams\.ped_speed must be finite"),
    ("ped_turn", -0.1, r"EnvParams\.ped_turn must be finite and ≥ 0"),
    ("exponents", jnp.array([1.0, jnp.nan, 1.0]), r"EnvParams\.exponents\[1\] must be finite"),
    ("exponents", jnp.array([1e-40, 1.0, 1.0]), r"smallest normal float32"),
    ("collision_reward", jnp.nan, r"EnvParams\.collision_reward"),
    ("goal_bonus", jnp.array([0.0, jnp.inf]), r"EnvParams\.goal_bonus\[1\]"),
    ("time_limit", jnp.array([0, 5], jnp.int32), r"EnvParams\.time_limit\[0\] must be at least 1"),
    ("ped_model", jnp.asarray(7, jnp.int32), r"EnvParams\.ped_model must be an index"),
    ("heading_share", 1.5, r"EnvParams\.heading_share must be a share in \[0, 1\]"),
])
def test_check_params_rejects_values_that_break_the_world(leaf, value, message):
    good = jaxcross.paper_params()
    bad = good.replace(**{leaf: jnp.asarray(value, getattr(good, leaf).dtype)})
    with pytest.raises(ValueError, match=message):
        jaxcross.check_params(bad)
    with pytest.raises(ValueError, match=message):  # an eager reset checks its params too
        jaxcross.reset(jax.random.key(0), bad)


def test_check_params_names_the_bad_variant_of_a_stack_and_the_walker_ranges():
    stacked = jaxcross.stack_params([jaxcross.paper_params(v.theta)
                                     for v in jaxcross.variant_grid()[:4]])
    with pytest.raises(ValueError, match=r"EnvParams\.ped_speed\[2\] .* got nan"):
        jaxcross.check_params(stacked.replace(ped_speed=stacked.ped_speed.at[2].set(jnp.nan)),
                              batch_ndim=1)
    walker = jaxcross.make_params(pedestrian="slow")
    with pytest.raises(ValueError, match=r"EnvParams\.walker_high\[0, 1\] must be ≥ walker_low"):
        jaxcross.check_params(walker.replace(walker_low=walker.walker_low.at[0, 1].set(0.9),
                                             walker_high=walker.walker_high.at[0, 1].set(0.5)))
    with pytest.raises(ValueError, match=r"EnvParams\.walker_weight's sum must be > 0"):
        jaxcross.check_params(walker.replace(walker_weight=jnp.zeros_like(walker.walker_weight)))
    from jaxcross.core.presets import walker_params
    with pytest.raises(ValueError, match=r"EnvParams\.walker_low"):
        walker_params(jaxcross.paper_params(), {"duty": math.nan})


def test_a_nan_exponent_cannot_reach_the_reward_through_a_step():
    """The reward's NaN fallback (the original's linear recomputation) would hide it."""
    params, state = _start()
    bad = params.replace(exponents=jnp.array([1.0, jnp.nan, 1.0], jnp.float32))
    with pytest.raises(ValueError, match="exponents"):
        jaxcross.step(jax.random.key(1), state, 22, bad)
    with pytest.raises(ValueError, match="exponents"):
        jaxcross.stack_params([params, bad])
    with pytest.raises(ValueError, match="exponents"):
        jaxcross.paper_exponent_params((1.0, math.nan, 1.0), reward="fixed")


def test_exponents_that_underflow_the_float_dtype_are_refused():
    with pytest.raises(ValueError, match=r"exponents must lie in \[1.18e-38.*float32.*1e-300"):
        jaxcross.reference_params((1e-300, 1, 1))
    with pytest.raises(ValueError, match="float32"):
        jaxcross.paper_exponent_params((1.0, 1e39, 1.0))
    with jax.enable_x64(True):  # float64 holds 1e-300 as a normal number: kept, not 0.0
        params = jaxcross.reference_params((1e-300, 1, 1))
        assert float(params.exponents[0]) == 1e-300


# ------------------------------------------------------------------ item 13: figures


@pytest.fixture
def drawn(monkeypatch):
    """The Figure each plot function would save, kept for inspection."""
    from jaxcross.view import plots

    figures = []
    save = plots.save_figure
    for drawing in (plots.training, plots.variants, plots.evaluation):  # where each figure is saved
        monkeypatch.setattr(drawing, "save_figure",
                            lambda fig, path, **kw: figures.append(fig) or save(fig, path, **kw))
    return figures


def _training_rows():
    rng = np.random.default_rng(1)
    rows = [{"phase": "base", "model": model, "env_steps": 1000 * i,
             "mean_return": -i + float(rng.normal())}
            for model, n in (("1.0_1.0_1.0", 190), ("fixed", 200)) for i in range(1, n + 1)]
    names = [v.name for v in jaxcross.variant_grid()] + ["fixed#head"]
    rows += [{"phase": "finetune", "model": name, "env_steps": 1000 * i,
              "mean_return": float(k % 7) + 0.01 * i}
             for k, name in enumerate(names) for i in range(1, 31)]
    return rows


def test_learning_curves_show_the_variants_median_and_band_with_one_window(tmp_path, drawn):
    from jaxcross.view import plots

    plots.plot_learning_curves(_training_rows(), tmp_path / "learning_curves.png")
    left, right = drawn[-1].axes
    legend = [t.get_text() for t in left.get_legend().get_texts()]
    assert not any("running mean" in t for t in legend)  # one window, said once
    assert left.get_legend().get_title().get_text() == "bold: running mean of 10 chunks"
    assert len(right.get_lines()) == 1  # the median, not 125 raw lines
    assert len(right.collections) == 1  # the 10–90% band
    assert "125 variants" in right.get_title()  # the fixed reward's head is not a variant
    median = right.get_lines()[0].get_ydata()
    # variant k's curve is (k mod 7) + 0.01 i: the median is the one of k mod 7 over 125 k
    expected = np.median([k % 7 for k in range(125)])
    assert median[-1] == pytest.approx(expected + 0.01 * np.mean(np.arange(28, 31)))
    assert right.get_legend().get_title().get_text() == "running mean of 3 chunks"


def test_quantile_band_aligns_curves_logged_at_different_steps():
    from jaxcross.view import plots

    x, (low, mid, high) = plots.quantile_band(
        [(np.array([0.0, 10.0]), np.array([0.0, 10.0])),
         (np.array([5.0, 10.0]), np.array([20.0, 20.0]))], quantiles=(0.0, 0.5, 1.0))
    assert x.tolist() == [0.0, 5.0, 10.0]
    assert mid.tolist() == [0.0, 12.5, 15.0]  # at x = 0 only the first curve has a value
    assert low.tolist() == [0.0, 5.0, 10.0] and high.tolist() == [0.0, 20.0, 20.0]


def test_variant_heatmap_colour_scale_fits_the_values(tmp_path, drawn):
    from jaxcross.view import plots

    models = [{"theta": {"speed": v.theta[0], "position": v.theta[1], "steering": v.theta[2]},
               "goal_rate": 0.96 + 0.04 * k / 124, "mean_speed": 2.0}
              for k, v in enumerate(jaxcross.variant_grid())]
    plots.plot_variant_heatmaps(models, tmp_path / "heat.png", metrics=("goal_rate", "mean_speed"))
    images = [ax.images[0] for ax in drawn[-1].axes if ax.images]
    assert images[0].get_clim() == pytest.approx((0.96, 1.0))  # not 0–1
    assert images[5].get_clim() == pytest.approx((1.5, 2.5))  # a constant: a band around it
    assert plots.colour_range(np.array([1.0, 1.0]), rate=True) == pytest.approx((0.95, 1.0))
    assert plots.colour_range(np.array([np.nan])) == (0.0, 1.0)


# ------------------------------------------------------------------ item 16: Gymnasium

GYM_ID = "jaxcross/Crossing-v0"


def _masked_rollout(env, seed, steps=80):
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(
            int(rng.choice(np.flatnonzero(info["action_mask"]))))
        out.append(obs)
        if terminated or truncated:
            obs, info = env.reset()
            out.append(obs)
    return np.stack(out)


def test_scaled_observation_is_the_dqn_input_normalisation():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    import jaxcross.gym  # noqa: F401
    from jaxcross.learn.dqn import INPUT_SCALE, INPUT_SHIFT

    raw_env = gym.make(GYM_ID, preset="paper", theta=(1, 0, -1))
    env = gym.make(GYM_ID, preset="paper", theta=(1, 0, -1), scaled=True)
    raw, scaled = _masked_rollout(raw_env, 3), _masked_rollout(env, 3)
    np.testing.assert_array_equal(scaled, ((raw - INPUT_SHIFT) * INPUT_SCALE).astype(np.float32))
    assert np.abs(scaled[:, [0, 1, 8, 9, 12, 13]]).max() <= 1.25  # positions about ±1
    assert all(o in env.observation_space for o in scaled)
    assert np.all(env.observation_space.low < env.observation_space.high)
    check_env(env.unwrapped)
    # what MaskablePPO calls through gym.make's wrappers
    assert env.get_wrapper_attr("action_masks")().dtype == bool
    with pytest.raises(ValueError, match="scaled must be True or False"):
        gym.make(GYM_ID, scaled="yes")


def test_scaled_vector_env_scales_obs_and_final_obs():
    import gymnasium as gym

    from jaxcross.gym import scale_observation, scaled_observation_bounds

    raw_envs = gym.make_vec(GYM_ID, num_envs=3, direction=0)
    envs = gym.make_vec(GYM_ID, num_envs=3, direction=0, scaled=True)
    assert envs.single_observation_space == gym.spaces.Box(*scaled_observation_bounds(), (14,),
                                                           np.float32)
    raw, _ = raw_envs.reset(seed=0)
    obs, _ = envs.reset(seed=0)
    np.testing.assert_array_equal(obs, scale_observation(raw))
    actions = np.array([22, 24, 24])  # right at 3 px/step: the goal (or a collision) by 174
    for _ in range(174):
        raw, *_, raw_info = raw_envs.step(actions)
        obs, *_, info = envs.step(actions)
        np.testing.assert_array_equal(obs, scale_observation(raw))
        if info["_final_obs"][0]:
            break
    assert info["_final_obs"].tolist() == [True, False, False]
    np.testing.assert_array_equal(info["final_obs"], scale_observation(raw_info["final_obs"]))
    assert obs in envs.observation_space


def test_make_vec_renders_one_rgb_frame_per_env():
    import gymnasium as gym

    import jaxcross.gym  # noqa: F401

    envs = gym.make_vec(GYM_ID, num_envs=3, render_mode="rgb_array", direction=0)
    assert envs.render_mode == "rgb_array" and envs.metadata["render_fps"] == 60
    with pytest.raises(gym.error.ResetNeeded):
        envs.render()
    envs.reset(seed=0)
    frames = envs.render()
    assert isinstance(frames, tuple) and len(frames) == 3
    assert all(f.shape == (480, 640, 3) and f.dtype == np.uint8 and f.std() > 10 for f in frames)
    for _ in range(30):
        envs.step(np.array([22, 24, 22]))  # envs 0 and 2 drive right 90 px, env 1 stays
    moved = envs.render()
    changed = [np.any(a != b, axis=-1) for a, b in zip(frames, moved, strict=True)]
    for i in (0, 2):  # the car left its start and is 90 px further right
        assert changed[i][265:295, 60:90].any() and changed[i][265:295, 150:210].any()
    assert not changed[1][265:295, 130:210].any()  # env 1's car did not move there
    single = gym.make(GYM_ID, render_mode="rgb_array", direction=0)
    single.reset(seed=0)
    np.testing.assert_array_equal(single.render()[265:295, 40:120], frames[0][265:295, 40:120])
    with pytest.raises(ValueError, match="rgb_array"):
        gym.make_vec(GYM_ID, num_envs=3, render_mode="human")
    silent = gym.make_vec(GYM_ID, num_envs=3)
    silent.reset(seed=0)
    with pytest.warns(UserWarning, match="without a render_mode"):
        assert silent.render() is None
