"""The vmapped zoo trainer: learning, per-model randomness, resume, export, sharding, NaN-free.

Every in-process run shares one LearnerConfig and one model count, so the jitted chunk is
compiled once (``make_chunk`` is memoised here for the module)."""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SMALL_ZOO_GROUP

from jaxcross import zoo
from jaxcross.core.presets import make_params, reference_params
from jaxcross.core.types import OBS_SIZE, stack_params
from jaxcross.learn import dqn, pipeline, runner, trainer
from jaxcross.learn.config import TrainConfig, load_config

ROOT = Path(__file__).resolve().parents[1]
CFG = trainer.LearnerConfig(hidden=(32,), envs_per_model=8, buffer_size=2048, batch_size=32,
                            learning_starts=256, lr=1e-3, lr_end=2e-4, iterations=4000,
                            chunk_iterations=250)
CHUNKS = CFG.iterations // CFG.chunk_iterations
# Row: (name, params, key seed). Rows 0 and 1 share a key and differ only in θ; rows 0 and 2
# share θ and differ only in the key; row 4 repeats row 0 exactly (the control).
ROWS = [
    ("base", make_params("paper", (0, 0, 0)), 0),
    ("theta", make_params("paper", (2, -2, 1)), 0),
    ("seed1", make_params("paper", (0, 0, 0)), 1),
    ("reference", reference_params(), 0),
    ("base_again", make_params("paper", (0, 0, 0)), 0),
]
NAMES = [r[0] for r in ROWS]


def _fresh():
    params = stack_params([r[1] for r in ROWS])
    keys = jnp.stack([jax.random.key(r[2]) for r in ROWS])
    return trainer.init_models(keys, params, CFG), params


# The per-model learner with its jitted chunk memoised, so every run here compiles it once.
LEARNER = trainer.PER_MODEL._replace(make_chunk=functools.cache(trainer.make_chunk))


def _run(run_dir: Path, *, resume=False, stop_after=None):
    models, params = _fresh()

    def on_chunk(c):
        if stop_after is not None and c == stop_after:
            raise KeyboardInterrupt  # "killed" after this chunk's metrics, before its checkpoint

    trained, kept, _ = runner.run_phase("base", models, params, CFG, model_names=NAMES,
                                     run_dir=run_dir, checkpoint_every_s=0, resume=resume,
                                     progress=False, on_chunk=on_chunk, learner=LEARNER)
    return trained


def _rows(run_dir: Path):
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("straight")
    models = _run(run_dir)
    return run_dir, _host(models)


def _host(tree):
    """Numpy copies of every leaf (PRNG keys as their key data)."""
    def one(x):
        if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            x = jax.random.key_data(x)
        return np.asarray(jax.device_get(x))

    return jax.tree.map(one, tree)


def _model(tree, i):
    return jax.tree.map(lambda x: x[i], tree)


def _flat(tree):
    return np.concatenate([np.ravel(x) for x in jax.tree.leaves(tree)])


def test_short_training_run_fits_every_models_td_targets(straight):
    """Every model's TD loss falls by far more than tenfold from its first chunk of updates to
    its last chunks (about 0.05–0.07 → 1e-4 on two CPUs). The greedy return is no test at
    this budget (4,000 iterations of 8 envs): the same run improved it on one CPU (about
    −1063 → −1008) and not on another (−994 → −1701), float rounding alone apart; the zoo's
    driving is graded by ``benchmarks/zoo_quality.py``."""
    run_dir, _ = straight
    for name in NAMES:
        losses = [r["loss"] for r in _rows(run_dir) if r["model"] == name]
        assert np.median(losses[-4:]) < losses[0] / 10, (name, losses)


def test_variants_really_differ_inside_the_vmapped_run(straight):
    _, models = straight
    online = [_flat(_model(models.online, i)) for i in range(len(ROWS))]
    # The control: the same key and params give the same weights (so equality is detectable).
    np.testing.assert_array_equal(online[0], online[4])
    # Same key, different θ: different weights and different rewards in the replay buffer.
    assert not np.array_equal(online[0], online[1])
    rewards = np.asarray(models.buffer.reward)
    assert not np.array_equal(rewards[0], rewards[1])
    np.testing.assert_array_equal(rewards[0], rewards[4])
    # Same θ, different key: different weights and different experience.
    assert not np.array_equal(online[0], online[2])
    assert not np.array_equal(np.asarray(models.buffer.obs[0]), np.asarray(models.buffer.obs[2]))


def test_pipeline_gives_every_model_its_own_key():
    base, variants = pipeline.phase_models(TrainConfig(seeds_per_variant=2))
    for phase, specs in ((1, base), (2, variants)):
        data = np.asarray(jax.random.key_data(pipeline._keys(0, phase, specs)))
        assert len({row.tobytes() for row in data}) == len(specs)
    k1 = np.asarray(jax.random.key_data(pipeline._keys(0, 1, base)))
    k2 = np.asarray(jax.random.key_data(pipeline._keys(0, 2, base)))
    assert not np.array_equal(k1, k2)  # phases do not reuse keys
    # A model's key does not depend on the models beside it.
    k_alone = np.asarray(jax.random.key_data(pipeline._keys(0, 2, variants[5:6])))
    np.testing.assert_array_equal(k_alone[0], np.asarray(
        jax.random.key_data(pipeline._keys(0, 2, variants)))[5])


def test_resume_equals_uninterrupted(straight, tmp_path):
    run_dir, want = straight
    with pytest.raises(KeyboardInterrupt):
        _run(tmp_path, stop_after=CHUNKS // 2)
    meta_rows = _rows(tmp_path)
    assert max(r["chunk"] for r in meta_rows) == CHUNKS // 2  # the killed chunk was logged
    got = _host(_run(tmp_path, resume=True))
    for a, b in zip(jax.tree.leaves(want), jax.tree.leaves(got), strict=True):
        np.testing.assert_array_equal(a, b)
    rows = _rows(tmp_path)
    keys = [(r["phase"], r["model"], r["chunk"]) for r in rows]
    assert len(keys) == len(set(keys)) == CHUNKS * len(ROWS)
    assert rows == _rows(run_dir)


def test_reference_preset_training_is_nan_free(straight):
    run_dir, models = straight
    ref = _model(models, NAMES.index("reference"))
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(ref.online))
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(ref.target))
    assert np.isfinite(np.asarray(ref.buffer.reward)).all()
    losses = [r["loss"] for r in _rows(run_dir) if r["model"] == "reference"]
    assert losses and all(x is not None and np.isfinite(x) for x in losses)


def test_export_load_round_trip_gives_the_jax_networks_actions(straight, tmp_path):
    _, models = straight
    weights = pipeline.to_zoo_layers(models.online)
    entries = [{"name": n, "reward": "shaped", "theta": None, "exponents": None,
                "training_steps": 1, "seed": 0, "evaluation": {}} for n in NAMES]
    network = {"type": "mlp-relu", "activation": "relu", "layers": [OBS_SIZE, *CFG.hidden, 25],
               "input_shift": dqn.INPUT_SHIFT.tolist(), "input_scale": dqn.INPUT_SCALE.tolist()}
    zoo.save(tmp_path, weights, entries, network=network, env={"preset": "paper"})
    loaded = zoo.load(tmp_path)
    rng = np.random.default_rng(0)
    obs = rng.uniform(0, 640, (256, OBS_SIZE)).astype(np.float32)
    obs[:, 4:6] = rng.uniform(-2, 2, (256, 2))  # the pedestrian's motion, px per step
    obs[:, 6:8] = rng.integers(-3, 4, (256, 2))  # the car's last move, px
    mask = rng.random((256, 25)) < 0.6
    mask[:, 24] = True
    net = dqn.QNetwork(CFG.hidden)
    for i, name in enumerate(NAMES):
        q_jax = np.asarray(net.apply(_model(models.online, i), jnp.asarray(obs)))
        q_np = loaded.model(name).q_values(obs)
        np.testing.assert_allclose(q_np, q_jax, rtol=1e-5, atol=1e-5)
        a_jax = np.asarray(dqn.masked_argmax(jnp.asarray(q_jax), jnp.asarray(mask)))
        a_np = loaded.model(name).act(obs, mask)
        top2 = np.sort(np.where(mask, q_np, -np.inf), axis=-1)[:, -2:]
        clear = (top2[:, 1] - top2[:, 0]) > 1e-4
        assert clear.mean() > 0.9
        np.testing.assert_array_equal(a_np[clear], a_jax[clear])


_SHARD_SCRIPT = textwrap.dedent("""
    import sys
    import jax, numpy as np
    from jaxcross.learn import sharding, trainer
    from jaxcross.core.presets import make_params
    from jaxcross.core.types import stack_params
    cfg = trainer.LearnerConfig(hidden=(16,), envs_per_model=4, buffer_size=256, batch_size=16,
                                learning_starts=64, iterations=300, chunk_iterations=100)
    params = stack_params([make_params("paper", (0, 0, 0)), make_params("paper", (1, -1, 2))])
    keys = jax.random.split(jax.random.key(7), 2)
    mesh = sharding.model_mesh()
    assert len(mesh.devices.ravel()) == int(sys.argv[2]), mesh
    # each device's rows built on their own equal the rows built together, then placed
    models = sharding.build_sharded(lambda k, p: trainer.init_models(k, p, cfg), (keys, params),
                                   mesh)
    placed = sharding.shard_models(trainer.init_models(keys, params, cfg), mesh)
    data = lambda x: jax.random.key_data(x) if jax.dtypes.issubdtype(
        x.dtype, jax.dtypes.prng_key) else x
    for a, b in zip(jax.tree.leaves(models), jax.tree.leaves(placed), strict=True):
        assert a.sharding == b.sharding and np.array_equal(data(a), data(b))
    params = sharding.shard_models(params, mesh)
    chunk = trainer.make_chunk(cfg, mesh)
    for _ in range(cfg.iterations // cfg.chunk_iterations):
        models = chunk(models, params)
    leaves = jax.tree_util.tree_flatten_with_path(models.online)[0]
    out = {jax.tree_util.keystr(p): np.asarray(x) for p, x in leaves}
    out["buffer_reward"] = np.asarray(models.buffer.reward)
    np.savez(sys.argv[1], **out)
""")


def test_two_device_sharding_equals_one_device(tmp_path):
    script = tmp_path / "shard.py"
    script.write_text(_SHARD_SCRIPT)
    procs = {}
    for n in (1, 2):
        env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={n}",
               "JAX_PLATFORMS": "cpu"}
        procs[n] = subprocess.Popen([sys.executable, str(script), str(tmp_path / f"w{n}.npz"),
                                     str(n)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True)
    for n, p in procs.items():
        out, _ = p.communicate(timeout=240)
        assert p.returncode == 0, f"{n} device(s):\n{out[-3000:]}"
    one, two = np.load(tmp_path / "w1.npz"), np.load(tmp_path / "w2.npz")
    assert sorted(one.files) == sorted(two.files)
    # Not bit-exact: the 1-device result equals training each model alone (so it does not depend
    # on the model batch), but the 2-device program differs by float32 rounding (~2e-8 absolute
    # after 300 iterations); models never communicate, so this is reassociation inside XLA's
    # per-device code, not a sharding bug.
    for k in one.files:
        np.testing.assert_allclose(one[k], two[k], rtol=1e-4, atol=1e-6, err_msg=k)


def _all_safe(score) -> runner.Selection:
    score = np.asarray(score, np.float32)
    return runner.Selection(score, np.ones(score.shape, bool), {})


def test_selection_keeps_each_models_best_scoring_weights(tmp_path):
    """A selector that prefers model 0's first snapshot and every other model's latest: the
    kept weights are model 0's first snapshot (not its starting weights) and the others'
    final ones."""
    models, params = _fresh()
    initial = jax.device_get(models.online)
    calls = []

    def select(online):
        calls.append(1)
        n = len(NAMES)
        return _all_safe([-len(calls)] + [len(calls)] * (n - 1))

    trained, kept, _ = runner.run_phase("base", models, params, CFG, model_names=NAMES,
                                     run_dir=tmp_path, checkpoint_every_s=1e9, resume=False,
                                     progress=False, select=select, selections=2,
                                     learner=LEARNER)
    final = jax.device_get(trained.online)
    chunks = CFG.iterations // CFG.chunk_iterations
    every = max(1, chunks // 2)
    assert len(calls) == chunks // every + (chunks % every != 0)
    for got, start, last in zip(jax.tree.leaves(kept), jax.tree.leaves(initial),
                                jax.tree.leaves(final), strict=True):
        got, start, last = np.asarray(got), np.asarray(start), np.asarray(last)
        np.testing.assert_array_equal(got[1:], last[1:])
        assert not np.array_equal(got[0], start[0])  # a trained snapshot, not the start
        assert not np.array_equal(got[0], last[0])  # the first snapshot, not the last


@pytest.mark.parametrize("fallback, first_kept", [(True, 0), ([False, True, True, True, True], 1)])
def test_safe_snapshots_come_first_and_the_start_is_only_a_fallback(tmp_path, fallback,
                                                                     first_kept):
    """With the starting weights as a fallback, per model (selections at chunks 0, 8, 16):
    0 is safe only at the start → the start; 1 is safe at the start (score 100) and at chunk 8
    (score −100), unsafe at 16 (score 1,000) → chunk 8's, since a safe trained snapshot beats
    the safe start and every unsafe one whatever the scores; 2 is never safe → its best
    trained snapshot (chunk 16's score 3), not the start's higher 5, since an unsafe start is
    no fallback; 3 and 4 are always safe with rising scores → the final weights. Every
    selection is logged in selections.jsonl. With the start a fallback for models 1–4 only,
    model 0 keeps its first trained snapshot instead (chunk 8's: unsafe, and no worse than
    chunk 16's)."""
    models, params = _fresh()
    seen = []
    score = np.array([[0, 100, 5, 0, 0], [0, -100, 1, 1, 1], [0, 1000, 3, 2, 2]], np.float32)
    safe = np.array([[1, 1, 0, 1, 1], [0, 1, 0, 1, 1], [0, 0, 0, 1, 1]], bool)

    def select(online):
        k = len(seen)
        seen.append(jax.device_get(online))
        rate = score[k].astype(np.float64) / 1e4
        return runner.Selection(score[k], safe[k], {"collision_rate": rate})

    trained, kept, _ = runner.run_phase("base", models, params, CFG, model_names=NAMES,
                                     run_dir=tmp_path, checkpoint_every_s=1e9, resume=False,
                                     progress=False, select=select, selections=2,
                                     start_is_fallback=fallback, learner=LEARNER)
    assert len(seen) == 3
    want = [first_kept, 1, 2, 2, 2]  # which selection's weights each model keeps
    for leaf, *snapshots in zip(jax.tree.leaves(kept), *map(jax.tree.leaves, seen),
                                strict=True):
        for model, k in enumerate(want):
            np.testing.assert_array_equal(np.asarray(leaf)[model],
                                          np.asarray(snapshots[k])[model])
    assert not np.array_equal(jax.tree.leaves(seen[0])[0][1], jax.tree.leaves(seen[1])[0][1])
    rows = [json.loads(line) for line in (tmp_path / runner.SELECTIONS).read_text().splitlines()]
    assert [(r["chunk"], r["model"]) for r in rows] == [
        (c, m) for c in (0, 8, 16) for m in NAMES]
    by = {(r["chunk"], r["model"]): r for r in rows}
    assert by[(8, "theta")] == {"phase": "base", "model": "theta", "chunk": 8, "score": -100.0,
                                "safe": True, "kept": True, "collision_rate": -0.01}
    assert by[(16, "theta")]["kept"] is False and by[(8, "seed1")]["kept"] is True


def test_a_shortlist_keeps_the_runners_up_in_rank_order_through_a_resume(tmp_path):
    """With ``shortlist`` 3 and selections at chunks 4, 8, 12, 16, each model keeps its best
    snapshot and the next two by the same rule (safe first, then score; an earlier snapshot
    wins a tie), and a run resumed from chunk 8's checkpoint ends with the same ones. Model 0:
    scores 1, 4, 2, 3, all safe → 8, then 16, 12. Model 1: the best (20) is unsafe, so the safe
    12 and 8 outrank it. Model 2: a tie (5, 5) keeps the earlier first."""
    score = np.array([[1, 0, 5, 0, 0], [4, 10, 5, 0, 0], [2, 20, 1, 0, 0], [3, 30, 0, 0, 0]],
                     np.float32)
    safe = np.array([[1, 0, 1, 1, 1], [1, 1, 1, 1, 1], [1, 1, 1, 1, 1], [1, 0, 1, 1, 1]],
                    bool)
    want = {0: [1, 3, 2], 1: [2, 1, 3], 2: [0, 1, 2]}  # selection index of each rank kept

    def run(folder, resume, stop_after=None):
        seen = []

        def select(online):
            k = len(seen) + (2 if resume else 0)  # a resume from chunk 8 repeats no selection
            seen.append(jax.device_get(online))
            return runner.Selection(score[k], safe[k], {})

        def stop(chunk):
            if chunk == stop_after:
                raise KeyboardInterrupt

        models, params = _fresh()
        try:
            _, kept, runners = runner.run_phase(
                "base", models, params, CFG, model_names=NAMES, run_dir=folder,
                checkpoint_every_s=0, resume=resume, progress=False, select=select,
                selections=4, learner=LEARNER, shortlist=3, on_chunk=stop)
        except KeyboardInterrupt:
            return seen, None
        return seen, (kept, runners)

    seen, (kept, runners) = run(tmp_path / "whole", resume=False)
    assert runners.trained.shape == (2, len(NAMES)) and runners.trained.all()
    for model, ranks in want.items():
        for rank, k in enumerate(ranks):
            got = kept if rank == 0 else jax.tree.map(lambda x, r=rank: x[r - 1],
                                                      runners.online)
            for leaf, snap in zip(jax.tree.leaves(got), jax.tree.leaves(seen[k]), strict=True):
                np.testing.assert_array_equal(np.asarray(leaf)[model], np.asarray(snap)[model])
    first, _ = run(tmp_path / "cut", resume=False, stop_after=9)  # chunk 8 is checkpointed
    assert len(first) == 2
    _, (kept_again, runners_again) = run(tmp_path / "cut", resume=True)
    for a, b in zip(jax.tree.leaves((kept, runners.online)),
                    jax.tree.leaves((kept_again, runners_again.online)), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_the_finite_collision_penalties_are_learned_unclipped():
    """The learner's floor is for the reference preset's −∞; the paper preset's finite
    collision penalty must reach both rewards' models as it is, relative to a step's cost."""
    cfg = trainer.LearnerConfig()
    for reward in ("fixed", "shaped"):
        params = make_params("paper", reward=reward)
        step = params.fixed_step_reward if reward == "fixed" else -1.0
        env = jnp.array([float(params.collision_reward), float(step)])
        learned = trainer.learning_reward(env, params, cfg)
        np.testing.assert_allclose(learned[0] / learned[1], env[0] / env[1], rtol=1e-6)
        assert learned[0] / learned[1] >= 2_900  # a collision outweighs 2,900 steps' cost
    inf = trainer.learning_reward(jnp.array(-jnp.inf), reference_params(reward="fixed"), cfg)
    assert np.isfinite(inf) and inf < 0


def test_each_model_averages_its_weights_over_its_own_time_constant():
    """The shaped model's average moves 1/average_iterations of the way to the online weights
    per iteration, the fixed-reward model's 1/fixed_average_iterations; a time constant of 0
    is the online weights themselves, and None gives the fixed model the shaped one's."""
    average, online = {"w": jnp.zeros((2, 3))}, {"w": jnp.ones((2, 3))}
    fixed = jnp.array([False, True])

    def step(cfg):
        out = jax.vmap(lambda a, o, f: trainer.moving_average(a, o, cfg, fixed=f))(
            average, online, fixed)
        return np.asarray(out["w"][:, 0])

    np.testing.assert_allclose(step(trainer.LearnerConfig(average_iterations=4,
                                                          fixed_average_iterations=10)),
                               [0.25, 0.1], rtol=1e-6)
    np.testing.assert_allclose(step(trainer.LearnerConfig(average_iterations=4)), [0.25, 0.25],
                               rtol=1e-6)
    np.testing.assert_array_equal(step(trainer.LearnerConfig(average_iterations=0,
                                                             fixed_average_iterations=10)),
                                  np.array([1.0, 0.1], np.float32))
    # The second, slower average has one time constant for every model; 0 or 1 = online.
    slow = trainer.exponential_average(average, online, 8)
    np.testing.assert_allclose(np.asarray(slow["w"]), 0.125, rtol=1e-6)
    assert trainer.exponential_average(average, online, 0) is online
    assert trainer.exponential_average(average, online, 1) is online


def test_phase_1_gives_the_fixed_model_its_own_averaging_and_old_runs_keep_the_bases(tmp_path):
    cfg = TrainConfig()
    assert cfg.base_learner.fixed_average_iterations == cfg.fixed_average_iterations == 15_000
    assert cfg.base_learner.average_iterations == cfg.base.average_iterations == 5_000
    same = TrainConfig().replaced({"fixed_average_iterations": 0})
    assert same.base_learner.fixed_average_iterations == 5_000
    # Phase 2's heads share one average per group: no fixed-model constant there.
    assert cfg.finetune_learner.fixed_average_iterations is None
    # A run saved before the setting existed averaged both models alike, and still does.
    saved = dataclasses.asdict(cfg)
    del saved["fixed_average_iterations"]
    (tmp_path / "config.json").write_text(json.dumps(saved))
    old = load_config(tmp_path / "config.json")
    assert old.fixed_average_iterations == 0
    assert old.base_learner.fixed_average_iterations == old.base.average_iterations


def test_phase_1_keeps_a_slower_average_of_the_base_and_old_runs_do_not(tmp_path):
    cfg = TrainConfig()
    assert cfg.base_learner.slow_average_iterations == cfg.linear_average_iterations == 15_000
    assert cfg.finetune_learner.slow_average_iterations == 0  # phase 2 keeps one average
    saved = dataclasses.asdict(cfg)
    del saved["linear_average_iterations"]
    (tmp_path / "config.json").write_text(json.dumps(saved))
    old = load_config(tmp_path / "config.json")
    assert old.linear_average_iterations == old.base_learner.slow_average_iterations == 0
    # Without it, a model carries no second average, so its checkpoints hold none: a run
    # saved before the setting still finds every leaf it wrote when it resumes.
    tiny = dict(buffer_size=64, envs_per_model=4)
    key, params = jax.random.key(0), make_params("paper")
    none = trainer.init_model(key, params, trainer.LearnerConfig(**tiny))
    assert none.slow is None
    assert not any("slow" in jax.tree_util.keystr(p)
                   for p, _ in jax.tree_util.tree_flatten_with_path(none)[0])
    both = trainer.init_model(key, params, trainer.LearnerConfig(**tiny,
                                                                 slow_average_iterations=10))
    assert all(jax.tree.leaves(jax.tree.map(np.array_equal, both.slow, both.online)))


@pytest.mark.xdist_group(SMALL_ZOO_GROUP)
def test_a_run_records_each_strict_models_export_choice(small_zoo):
    """A real run's evaluation.json says, for the fixed-reward model and ``1.0_1.0_1.0``,
    which candidate was exported and what each did with every walker of the suite; the
    candidates are the phase nets and their runners-up (phase 1's, with two trained
    selections, always there); the manifest's training steps follow the choice (phase 1's
    model trained phase 1 only)."""
    from jaxcross.core.presets import SUITE

    choices = json.loads((small_zoo / "evaluation.json").read_text())["export_choice"]
    config = load_config(small_zoo / "config.json")
    assert set(choices) == {"fixed", "1.0_1.0_1.0"}
    steps = {m["name"]: m["training_steps"]
             for m in json.loads((small_zoo / "manifest.json").read_text())["models"]}
    phase_1 = config.base.iterations * config.base.envs
    both = phase_1 + config.finetune.iterations * config.finetune.envs
    assert config.linear_average_iterations > 0
    slow = {"fixed": set(), "1.0_1.0_1.0": {pipeline.PHASE_1_SLOW}}
    for name, choice in choices.items():
        assert choice["episodes_per_direction"] == config.export_select_episodes > 0
        nets = {pipeline.PHASE_1, pipeline.PHASE_2} | slow[name]
        runners_up = {f"{n} (runner-up 1)" for n in nets}
        assert config.export_candidates == 2 and config.base_selections == 0
        assert nets | (runners_up - {f"{pipeline.PHASE_2} (runner-up 1)"}) <= set(
            choice["candidates"]) <= nets | runners_up
        for candidate in choice["candidates"].values():
            assert set(candidate["pedestrians"]) == set(SUITE)
            assert candidate["confidently_safe"] == (candidate["bound_over_gate"] <= 1.0)
        in_phase_2 = choice["chosen"].startswith(pipeline.PHASE_2)
        assert steps[name] == (both if in_phase_2 else phase_1)
    # The base's slower average has its own best-weights selection, logged beside the base's.
    rows = [json.loads(line) for line in (small_zoo / "selections.jsonl").read_text().splitlines()]
    phase_1_rows = [r for r in rows if r["phase"] == "base"]
    names = [r["model"] for r in phase_1_rows]
    assert names.count(pipeline.SLOW_BASE) == names.count("1.0_1.0_1.0") >= 1
    assert set(names) == {"1.0_1.0_1.0", "fixed", pipeline.SLOW_BASE}
