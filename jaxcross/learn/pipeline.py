"""The zoo pipeline: phase 1 (base + fixed), phase 2 (125 variants × seeds), evaluation, export.

``train_zoo(cfg, run_dir)`` is what ``python train.py`` runs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np

from jaxcross import zoo
from jaxcross.core.presets import SUITE, make_params, mixture_weights
from jaxcross.core.types import stack_params
from jaxcross.io import write_json
from jaxcross.learn import dqn, relabel, runner, sharding, trainer
from jaxcross.learn.evaluate import (
    evaluate_layers,
    evaluate_suite,
    quality_gate,
    stacked_layers,
    suite_summary,
)
from jaxcross.spec import BASE_NAME, BASE_THETA, FIXED_NAME, TERMS, theta_to_exponent, variant_grid
from jaxcross.zoo.models import OBSERVATION_FLAGS


@dataclasses.dataclass(frozen=True)
class ModelSpec:
    """One model of a phase: its name, reward kind, θ and seed."""

    name: str
    reward: str
    theta: tuple[int, int, int]
    seed: int = 0


def phase_models(cfg) -> tuple[list[ModelSpec], list[ModelSpec]]:
    base = [ModelSpec(BASE_NAME, "shaped", BASE_THETA), ModelSpec(FIXED_NAME, "fixed", BASE_THETA)]
    variants = [
        ModelSpec(v.name if s == 0 else f"{v.name}#s{s}", "shaped", v.theta, s)
        for s in range(cfg.seeds_per_variant)
        for v in variant_grid()
    ]
    return base, variants


def _padded(specs: list[ModelSpec], multiple: int | None = None) -> list[ModelSpec]:
    n = sharding.pad_to_devices(len(specs), multiple or len(jax.devices()))
    return specs + [specs[-1]] * (n - len(specs))


def _params(specs: list[ModelSpec], cfg, pedestrian: str | None = None):
    """Stacked params of ``specs`` in the run's preset and observation, with the training
    pedestrian (or ``pedestrian``: "preset" for the preset's own)."""
    name = cfg.pedestrian if pedestrian is None else pedestrian
    ped = None if name == "preset" else name
    return stack_params([make_params(cfg.preset, s.theta, reward=s.reward, pedestrian=ped,
                                     **observation(cfg)) for s in specs])


def observation(cfg) -> dict[str, bool]:
    """The observation flags of ``make_params`` the run trains with (and its manifest's
    ``env`` records, for ``Zoo.observation``): the settings of the same names."""
    return {flag: getattr(cfg, flag) for flag in OBSERVATION_FLAGS}


def _mixture(params, cfg, share: float, weights: np.ndarray | None = None):
    """``_params``' params with ``share`` of the mixture's episodes walked the paper's way and,
    given ``weights``, the participant-like walkers drawn by them (any other pedestrian
    unchanged)."""
    if cfg.pedestrian != "mixture":
        return params
    out = params.replace(heading_share=np.full_like(params.heading_share, share))
    if weights is None:
        return out
    dtype = np.asarray(params.walker_weight).dtype
    return out.replace(walker_weight=np.broadcast_to(weights, np.shape(params.walker_weight))
                       .astype(dtype))


def _training_mixture(params, cfg):
    """The learners' pedestrians: ``cfg.paper_share`` paper walks, the other walkers weighted
    by ``cfg.walker_weights``."""
    return _mixture(params, cfg, cfg.paper_share, mixture_weights(cfg.walker_weights))


def _selection_mixture(params, cfg):
    """Best-weights selection's pedestrians: ``cfg.select_paper_share`` paper walks, the other
    walkers equally likely, as in the final evaluation's standard mixture."""
    return _mixture(params, cfg, cfg.select_paper_share)


def _keys(seed: int, phase: int, specs: list[ModelSpec]) -> jax.Array:
    """One key per model from (seed, phase, model's own seed, its θ/reward), so a model's
    randomness does not depend on how many others train beside it or on padding."""
    root = jax.random.fold_in(jax.random.key(seed), phase)

    def one(s: ModelSpec):
        k = jax.random.fold_in(root, s.seed)
        k = jax.random.fold_in(k, int(s.reward == "fixed"))
        return jax.random.fold_in(k, sum((t + 2) * 5**i for i, t in enumerate(s.theta)))

    return jax.numpy.stack([one(s) for s in specs])


def _selector(cfg, params):
    """Scores stacked online weights by greedy play on held-out episodes (a seed the final
    evaluation does not use), under each model's own reward (a ``runner.Selection``); None when
    switched off."""
    if cfg.select_episodes <= 0:
        return None
    gates = collision_gates(params, cfg.variant_select_collisions)

    def score(online) -> runner.Selection:
        layers = stacked_layers(to_zoo_layers(sharding.gather(online)))
        metrics = evaluate_layers(layers, jax.numpy.asarray(dqn.INPUT_SHIFT),
                                  jax.numpy.asarray(dqn.INPUT_SCALE), params,
                                  episodes=cfg.select_episodes, seed=cfg.seed + 2,
                                  models_per_batch=min(len(layers[0][0]), SELECTION_BATCH))
        logged = {k: np.array([m[k] for m in metrics], np.float64) for k in SELECTION_LOGGED}
        judged = [(snapshot_score(m, c), snapshot_safe(m, c))
                  for m, c in zip(metrics, gates, strict=True)]
        scores, safe = (np.array(column) for column in zip(*judged, strict=True))
        return runner.Selection(scores, safe, logged)

    return score


def collision_gates(params, variants: float) -> np.ndarray:
    """The selection's collision gate of each model of stacked ``params``: ``SAFE_COLLISIONS``
    (1%) for the fixed-reward model and the linear shaped one (θ = 0), whose own bars are 1%,
    and ``variants`` for every other shaped variant, whose quality bar is 2%. A gate below a
    variant's bar rejects the snapshots of the variants whose rewards ask for the brisker
    driving (with 1% for all, 20 of the 25 variants at a position exponent of 3 kept phase 1's
    base in ``runs/d18``: copies, not variants)."""
    shaped = np.asarray(params.shaped, bool)
    linear = np.all(np.asarray(params.exponents) == 1.0, axis=-1)
    return np.where(shaped & ~linear, variants, SAFE_COLLISIONS)


SELECTION_LOGGED = ("goal_rate", "collision_rate", "timeout_rate", "mean_return_no_collision")
"""The selection episodes' metrics that ``selections.jsonl`` records beside each score."""
SELECTION_BATCH = 32
"""Models a selection plays at once. A batch runs as long as its longest episode (a time-out,
581 steps, against a mean of about 200), so four batches of 32 of phase 2's 126 heads end
sooner than one of all: 7.3 s a selection against 8.6 s (``runs/d22``'s heads on its
selection episodes, every model's metrics the same both ways)."""
SAFE_COLLISIONS, SAFE_TIMEOUTS = 0.01, 0.02
UNSAFE_PENALTY = 1e6


def _excess(metrics: dict, collisions: float) -> float:
    """How far a snapshot's selection episodes are beyond the safety gates (0 within them)."""
    return (max(0.0, metrics["collision_rate"] - collisions)
            + max(0.0, metrics["timeout_rate"] - SAFE_TIMEOUTS))


def snapshot_safe(metrics: dict, collisions: float = SAFE_COLLISIONS) -> bool:
    """Within the selection's safety gates: collision rate ≤ ``collisions`` (1% unless the
    model's gate says otherwise, ``collision_gates``), time-outs ≤ 2%."""
    return _excess(metrics, collisions) == 0.0


def snapshot_score(metrics: dict, collisions: float = SAFE_COLLISIONS) -> float:
    """Safety as a gate, then style: a snapshot within the gates (collision rate ≤
    ``collisions``, time-outs ≤ 2% on the held-out episodes) scores its own reward's mean
    return on its collision-free episodes; beyond a gate it loses by 10⁶ per unit of excess,
    so the least unsafe snapshot wins when none is safe. Scoring the plain mean return instead
    lets the collision penalty (thousands per collision) swamp every difference of style: the
    snapshot that collides least would win, and the variants would stay copies of the base."""
    style = metrics["mean_return_no_collision"]
    style = -UNSAFE_PENALTY if not np.isfinite(style) else style
    return float(style - UNSAFE_PENALTY * _excess(metrics, collisions))


FIXED_HEAD = "fixed#head"  # the fixed reward's phase-2 head, in metrics.jsonl


def head_groups(cfg, ft_cfg, head_specs: list[ModelSpec], base_online):
    """Phase 2's stacked groups, all started from ``base_online``: the head specs padded to a
    multiple of the (device-padded) group count and split evenly in order. Returns the groups,
    their params [G, H] and the flat params [G·H] (what selection scores them in)."""
    groups = sharding.pad_to_devices(cfg.finetune.groups, len(jax.devices()))
    specs = _padded(head_specs, groups)
    heads = len(specs) // groups
    standard = _params(specs, cfg)
    params = jax.tree.map(lambda x: x.reshape(groups, heads, *x.shape[1:]),
                          _training_mixture(standard, cfg))
    base = jax.tree.map(jax.numpy.asarray, base_online)
    group_specs = [ModelSpec(f"group{g}", "shaped", (0, 0, 0), g) for g in range(groups)]
    drive = drive_logits(specs, len(head_specs), cfg.finetune.fixed_share, groups)
    rows = [_keys(cfg.seed, 2, group_specs), params]
    if cfg.finetune.successor:
        successor = successor_features(params, ft_cfg, specs, groups)
        start = jax.vmap(lambda s: relabel.features_from_net(base, s))(successor)
        rows += [start, drive, successor]
    else:
        start = relabel.heads_from_net(base, heads)
        rows += [jax.tree.map(lambda x: np.broadcast_to(x, (groups, *x.shape)), start), drive]
    init = lambda *rows: relabel.init_groups(*rows[:2], ft_cfg, *rows[2:])  # noqa: E731
    models = sharding.build_sharded(init, tuple(rows), sharding.model_mesh())
    return models, params, _selection_mixture(standard, cfg)


def successor_features(params, ft_cfg, specs: list[ModelSpec], groups: int):
    """Phase 2's successor features (``relabel.Successor``, stacked per group) for the heads
    ``specs`` split into ``groups`` with params [G, H]: each group's anchor is its linear head
    (``BASE_THETA``; the first head in a group without one)."""
    heads = len(specs) // groups
    linear = [i for i, s in enumerate(specs) if s.reward == "shaped" and s.theta == BASE_THETA
              and s.seed == 0]
    anchors = [next((i % heads for i in linear if i // heads == g), 0) for g in range(groups)]
    successor, error = relabel.successor_basis(params, ft_cfg, anchors)
    if error > relabel.FEATURE_TOLERANCE:
        raise ValueError(f"the heads' rewards are not a linear function of few features (error "
                         f"{error:.3g} in learning units); train without finetune.successor")
    return successor


def drive_logits(specs: list[ModelSpec], real: int, fixed_share: float,
                 groups: int) -> np.ndarray:
    """Log-weights [G, H] of the episodes each head drives in its group: a fixed-reward head
    drives ``fixed_share`` of its group's episodes, the shaped heads split the rest evenly,
    and padding heads (flat index ≥ ``real``) drive none."""
    weight = (np.arange(len(specs)) < real).astype(float).reshape(groups, -1)
    fixed = np.array([s.reward == "fixed" for s in specs]).reshape(groups, -1) & (weight > 0)
    for g in np.flatnonzero(fixed.any(axis=1)):
        shaped = weight[g, ~fixed[g]].sum()
        if shaped > 0 and fixed_share > 0:
            weight[g, fixed[g]] = fixed_share / (1.0 - fixed_share) * shaped / fixed[g].sum()
    with np.errstate(divide="ignore"):
        return np.log(weight)


PHASE_1, PHASE_1_SLOW, PHASE_2 = "phase 1", "phase 1, slow average", "phase 2"
"""The names of a strict model's candidates in ``evaluation.json``'s ``export_choice``: its
phase-1 model, the base's slower average (``1.0_1.0_1.0`` only, with
``linear_average_iterations``), its phase-2 head."""
SLOW_BASE = f"{BASE_NAME}#slow"  # phase 1's slower average of the base, in selections.jsonl


def _phase_1_nets(base_specs: list[ModelSpec], specs: list[ModelSpec], slow: bool):
    """What phase 1 scores and keeps: its learner, the specs of those nets and their names in
    ``selections.jsonl``. The nets are every model's average (``specs``, padded; padding not
    logged), and with ``slow`` one more, last, the base's slower average (the base is model
    0)."""
    names = [s.name for s in base_specs] + [None] * (len(specs) - len(base_specs))
    if not slow:
        return trainer.PER_MODEL, specs, names
    both = lambda m: jax.tree.map(  # noqa: E731
        lambda a, w: jax.numpy.concatenate([a, w[:1]]), m.average, m.slow)
    return trainer.PER_MODEL._replace(nets=both), [*specs, base_specs[0]], [*names, SLOW_BASE]


def _better_fixed(cfg, from_scratch, head):
    """The exported fixed-reward model when ``cfg.export_select_episodes`` is 0 (runs saved
    before that setting): phase 1's (trained from scratch) or phase 2's fixed head on the shared
    torso, a safe one before an unsafe one, then the higher score on the held-out selection
    episodes."""
    if cfg.select_episodes <= 0:
        return head
    spec = ModelSpec("fixed", "fixed", (0, 0, 0))
    both = jax.tree.map(lambda a, b: np.stack([a, b]), from_scratch, head)
    chosen = _selector(cfg, _selection_mixture(_params([spec, spec], cfg), cfg))(both)
    ranked = {name: (bool(chosen.safe[i]), float(chosen.score[i]))
              for i, name in enumerate((PHASE_1, PHASE_2))}
    return head if _preferred(ranked) == PHASE_2 else from_scratch


def _preferred(ranked: dict[str, tuple]) -> str:
    """The name whose rank tuple is highest (``_better_fixed``'s (safe, score), the export
    choice's ``_rank``); a later name wins a tie (phase 2's head over phase 1's model)."""
    return max(reversed(list(ranked)), key=ranked.__getitem__)


CONFIDENCE = 0.95


def rate_bound(rate: float, trials: int, confidence: float = CONFIDENCE) -> float:
    """The upper end of the one-sided Clopper–Pearson interval of an event rate measured as
    ``rate`` over ``trials``: the highest true rate that would show so few events with
    probability ``1 - confidence``."""
    from scipy.stats import beta

    events = round(rate * trials)
    return 1.0 if events >= trials else float(beta.ppf(confidence, events + 1, trials - events))


def bound_over_gate(metrics: dict, collisions: float, trials: int) -> float:
    """How far up to its gates a snapshot's rates may be: the larger of the collision and the
    time-out rates' 95% upper bounds (``rate_bound``, over ``trials`` episodes) each divided
    by its gate (``collisions``; 2% time-outs). At most 1: within the gates even at the
    bounds (confidently safe)."""
    return max(rate_bound(metrics["collision_rate"], trials) / collisions,
               rate_bound(metrics["timeout_rate"], trials) / SAFE_TIMEOUTS)


def _rank(candidate: dict) -> tuple:
    """An export candidate's rank (higher first): confidently safe ones by their own reward's
    score; the others by the plain gates, then by how far their bounds reach past them
    (``bound_over_gate``), since a model held to a safety bar that is not surely within it
    should be the likeliest to be, whatever its style."""
    if candidate["confidently_safe"]:
        return True, candidate["score"]
    return False, candidate["safe"], -candidate["bound_over_gate"]


def export_choice(cfg, spec: ModelSpec, candidates: dict[str, dict]) -> tuple[str, dict]:
    """Which of a strict model's candidate weights is exported, and why: the name of the chosen
    one of ``candidates`` (name → one model's flax params, later names winning ties) and the
    record of the choice for ``evaluation.json``.

    The fixed-reward model and ``1.0_1.0_1.0`` have the strictest bars (≤ 1% collisions with
    every walker of the suite), and each has two candidates: its phase-1 model (the fixed
    model from scratch; the base, trained on the same linear reward) and its phase-2 head;
    ``1.0_1.0_1.0`` also the base's slower weight average (``linear_average_iterations``);
    each of them with its runners-up (``cfg.export_candidates``, ``_with_runners_up``). A
    best-weights selection's 384 mixture episodes hold two or three collisions of a model
    that collides with 1.5% of paper walkers: they cannot tell it from one at 0.5%. So each
    candidate plays ``cfg.export_select_episodes`` held-out episodes per direction with every
    walker of ``presets.SUITE`` (seed + 3: neither training, selection nor the evaluation
    uses it). One within the gates with every walker even at the upper end of its rates' 95%
    bounds (``bound_over_gate`` at most 1: confidently safe) beats one that is not, and
    between two such the higher mean ``snapshot_score`` over the walkers wins (the model's
    own reward); among the others, one within the gates as measured (``snapshot_safe``)
    beats one beyond them, then the one whose bounds reach least far (``_rank``). The bound
    matters because the bars are met or missed on fresh episodes: at 500 episodes per
    direction, a head measured at 0.9% with paper walkers passed the plain gate and collided
    with 1.7% of them at evaluation (docs/measurements.md, stop 32)."""
    names = list(candidates)
    stacked = jax.tree.map(lambda *xs: np.stack(xs), *candidates.values())
    layers = stacked_layers(to_zoo_layers(stacked))
    params = _params([spec] * len(names), cfg, "preset")
    gate = collision_gates(params, cfg.variant_select_collisions)
    rows = evaluate_suite(layers, jax.numpy.asarray(dqn.INPUT_SHIFT),
                          jax.numpy.asarray(dqn.INPUT_SCALE), params, SUITE,
                          episodes=cfg.export_select_episodes, seed=cfg.seed + 3,
                          models_per_batch=len(names))
    trials = 2 * cfg.export_select_episodes
    record = {}
    for i, name in enumerate(names):
        walkers = {w: {k: ms[i][k] for k in SELECTION_LOGGED} for w, ms in rows.items()}
        bound = max(bound_over_gate(ms[i], gate[i], trials) for ms in rows.values())
        record[name] = {
            "confidently_safe": bound <= 1.0, "bound_over_gate": bound,
            "safe": all(snapshot_safe(ms[i], gate[i]) for ms in rows.values()),
            "score": float(np.mean([snapshot_score(ms[i], gate[i]) for ms in rows.values()])),
            "pedestrians": walkers}
    chosen = _preferred({n: _rank(record[n]) for n in names})
    return chosen, {"episodes_per_direction": cfg.export_select_episodes, "chosen": chosen,
                    "candidates": record}


def _strict_exports(cfg, base_specs, variant_specs, phase_1, phase_2,
                    runners_up: dict[str, dict[str, list]] | None = None):
    """The exported fixed-reward model and variants, with the record of each strict model's
    choice (``export_choice``; none when ``cfg.export_select_episodes`` is 0, where the fixed
    model is ``_better_fixed``'s and ``1.0_1.0_1.0`` its phase-2 head). ``phase_1`` is
    (base, fixed) and ``phase_2`` (stacked variant heads, fixed head): one model's params
    each, the variants' stacked in ``variant_specs``' order; ``phase_1`` also holds the base's
    slower average, or None. ``runners_up``: per strict model, per candidate name, the
    runners-up of its selections (``_runners_up``), candidates too."""
    (base, fixed, slow), (variants, fixed_head) = phase_1, phase_2
    if cfg.export_select_episodes <= 0:
        return _better_fixed(cfg, fixed, fixed_head), variants, {}
    runners_up = runners_up or {}
    choices = {}
    fixed_candidates = _with_runners_up({PHASE_1: fixed, PHASE_2: fixed_head},
                                        runners_up.get(FIXED_NAME, {}))
    chosen, choices[FIXED_NAME] = export_choice(cfg, base_specs[1], fixed_candidates)
    fixed = fixed_candidates[chosen]
    i = _linear_row(variant_specs)
    head = jax.tree.map(lambda x: x[i], variants)
    linear = _with_runners_up({PHASE_1: base, **({PHASE_1_SLOW: slow} if slow is not None else {}),
                               PHASE_2: head}, runners_up.get(BASE_NAME, {}))
    chosen, choices[BASE_NAME] = export_choice(cfg, variant_specs[i], linear)
    if chosen != PHASE_2:
        variants = jax.tree.map(lambda v, b: np.concatenate([v[:i], b[None], v[i + 1:]]),
                                variants, linear[chosen])
    return fixed, variants, choices


def _linear_row(variant_specs: list[ModelSpec]) -> int:
    """Where ``1.0_1.0_1.0`` is among the variants (and phase 2's heads)."""
    return next(i for i, s in enumerate(variant_specs) if s.name == BASE_NAME)


def _with_runners_up(candidates: dict, runners_up: dict[str, list]) -> dict:
    """``candidates`` (name → weights) with each one's runners-up ("NAME (runner-up K)")
    listed before it, so that a tie goes to the candidate itself (a later name wins)."""
    out = {}
    for name, weights in candidates.items():
        for rank in reversed(range(len(runners_up.get(name, [])))):
            out[f"{name} (runner-up {rank + 1})"] = runners_up[name][rank]
        out[name] = weights
    return out


def _runners_up(runners: runner.RunnersUp | None, net: int) -> list:
    """The trained runners-up of net ``net`` of a phase's selections, best first (none
    without a shortlist)."""
    if runners is None:
        return []
    return [jax.tree.map(lambda x, r=rank: np.asarray(x[r, net]), runners.online)
            for rank in range(len(runners.trained)) if runners.trained[rank, net]]


def _phase_1_exports(cfg, choices: dict) -> set[str]:
    """The exported models trained in phase 1 only (the manifest's training steps): those whose
    export choice took phase 1's model. The rule of before (``export_select_episodes`` 0)
    records no choice, and its runs counted the fixed model as phase 1's, as they still do."""
    if cfg.export_select_episodes <= 0:
        return {FIXED_NAME}
    return {name for name, c in choices.items() if not c["chosen"].startswith(PHASE_2)}


def to_zoo_layers(online) -> dict[str, np.ndarray]:
    """Stacked flax Dense params → zoo tensors in PyTorch layout (weight [M, out, in])."""
    dense = online["params"]
    out = {}
    for i in range(len(dense)):
        layer = dense[f"Dense_{i}"]
        out[f"layer{i}.weight"] = np.asarray(layer["kernel"]).transpose(0, 2, 1).astype(np.float32)
        out[f"layer{i}.bias"] = np.asarray(layer["bias"]).astype(np.float32)
    return out


def train_zoo(cfg, run_dir: Path, *, resume: bool = False, progress: bool = True,
              figures: Callable[[Path, list[dict], dict], None] | None = None) -> list[str]:
    """Run both phases, evaluate, export; returns summary lines. ``figures(run_dir, models,
    suite)``, given by the caller (``jaxcross.view.plots.plot_run`` from ``jaxcross.train``),
    draws the run's figures last: the learner imports no drawing code."""
    base_specs, variant_specs = phase_models(cfg)
    common = dict(run_dir=run_dir, checkpoint_every_s=cfg.checkpoint_every_s, resume=resume,
                  progress=progress)

    # Phase 1: base shaped + fixed, from scratch.
    base_cfg = cfg.base_learner
    specs = _padded(base_specs)
    params = _training_mixture(_params(specs, cfg), cfg)
    models = sharding.build_sharded(lambda k, p: trainer.init_models(k, p, base_cfg),
                                   (_keys(cfg.seed, 1, specs), params), sharding.model_mesh())
    slow = cfg.linear_average_iterations > 0
    learner, nets, names = _phase_1_nets(base_specs, specs, slow)
    choosing = cfg.export_select_episodes > 0
    shortlist = cfg.export_candidates if choosing else 1
    _, kept, base_runners = runner.run_phase(
        "base", models, params, base_cfg, model_names=[s.name for s in base_specs],
        net_names=names, learner=learner,
        select=_selector(cfg, _selection_mixture(_params(nets, cfg), cfg)),
        selections=cfg.base_selections or cfg.selections, shortlist=shortlist, **common)
    row = lambda i: jax.tree.map(lambda x: np.asarray(x[i]), kept)  # noqa: E731
    base_online, fixed_online = row(0), row(1)
    slow_net = len(specs)  # the base's slower average follows the padded models
    slow_online = row(slow_net) if slow else None
    del models

    # Phase 2: every variant a head of a multi-head net started from the base weights, every
    # transition relabelled with every head's reward (jaxcross.learn.relabel); one more head learns
    # the fixed reward on the shared torso.
    ft_cfg = cfg.finetune_learner
    head_specs = [*variant_specs, ModelSpec(FIXED_HEAD, "fixed", (0, 0, 0))]
    models, params, flat = head_groups(cfg, ft_cfg, head_specs, base_online)
    select = _selector(cfg, flat)
    # The base is a fallback for the shaped heads only: kept for the fixed head, it would make
    # the exported fixed-reward model a copy of the shaped base (seen in a short run).
    shaped = [s.reward == "shaped" for s in head_specs]
    _, kept, head_runners = runner.run_phase(
        "finetune", models, params, ft_cfg, model_names=[s.name for s in head_specs],
        select=select, selections=cfg.selections, start_is_fallback=shaped,
        learner=relabel.LEARNER, shortlist=shortlist, **common)
    variant_online = jax.tree.map(lambda x: np.asarray(x[: len(variant_specs)]), kept)
    fixed_head = jax.tree.map(lambda x: np.asarray(x[len(variant_specs)]), kept)
    del models
    linear_head = _linear_row(variant_specs)
    runners_up = {
        FIXED_NAME: {PHASE_1: _runners_up(base_runners, 1),
                     PHASE_2: _runners_up(head_runners, len(variant_specs))},
        BASE_NAME: {PHASE_1: _runners_up(base_runners, 0),
                    PHASE_1_SLOW: _runners_up(base_runners, slow_net) if slow else [],
                    PHASE_2: _runners_up(head_runners, linear_head)}}
    writer = runner.is_writer()  # every process evaluates (sharded); process 0 writes
    finish = runner.Stages(3 + choosing + (figures is not None), progress and writer)
    if choosing:
        finish.step(f"export choice of {FIXED_NAME} and {BASE_NAME} "
                    f"({cfg.export_select_episodes} episodes per direction per walker)")
    fixed_online, variant_online, choices = _strict_exports(
        cfg, base_specs, variant_specs, (base_online, fixed_online, slow_online),
        (variant_online, fixed_head), runners_up)

    # Export: fixed first, then the variants (the published zoo's order).
    all_online = jax.tree.map(lambda f, v: np.concatenate([f[None], v]), fixed_online,
                              variant_online)
    weights = to_zoo_layers(all_online)
    specs = [base_specs[1], *variant_specs]
    layers = [(weights[f"layer{i}.weight"], weights[f"layer{i}.bias"])
              for i in range(len(cfg.hidden) + 1)]
    jlayers = [(jax.numpy.asarray(w), jax.numpy.asarray(b)) for w, b in layers]
    shift, scale = jax.numpy.asarray(dqn.INPUT_SHIFT), jax.numpy.asarray(dqn.INPUT_SCALE)
    finish.step(f"evaluation ({cfg.eval_episodes} episodes per direction per model)")
    metrics = evaluate_layers(jlayers, shift, scale, _params(specs, cfg),
                              episodes=cfg.eval_episodes, seed=cfg.seed + 1)
    finish.step("pedestrian suite")
    suite = {}
    if cfg.suite_episodes > 0:
        rows = evaluate_suite(jlayers, shift, scale, _params(specs, cfg, "preset"),
                              [*SUITE, "darts"], episodes=cfg.suite_episodes, seed=cfg.seed + 1)
        suite = {ped: {s.name: m for s, m in zip(specs, ms, strict=True)}
                 for ped, ms in rows.items()}
    steps = {"base": base_cfg.iterations * base_cfg.envs_per_model,
             "finetune": ft_cfg.iterations * ft_cfg.envs_per_model}
    from_phase_1 = _phase_1_exports(cfg, choices)
    models_meta = [_model_entry(s, m, steps, s.name in from_phase_1)
                   for s, m in zip(specs, metrics, strict=True)]
    network = {"type": "mlp-relu", "activation": "relu",
               "layers": [14, *cfg.hidden, 25],
               "input_shift": dqn.INPUT_SHIFT.tolist(), "input_scale": dqn.INPUT_SCALE.tolist()}
    env = {"preset": cfg.preset, "pedestrian": cfg.pedestrian,
           **observation(cfg),
           "params": _env_summary(cfg.preset)}
    finish.step("export")
    if writer:
        zoo.save(run_dir, weights, models_meta, network=network, env=env,
                 extra={"config": dataclasses.asdict(cfg)})
        write_json(run_dir / "evaluation.json", {
            "pedestrian": cfg.pedestrian, "episodes_per_direction": cfg.eval_episodes,
            "models": {m["name"]: m["evaluation"] for m in models_meta},
            "suite_episodes_per_direction": cfg.suite_episodes, "pedestrians": suite,
            "export_choice": choices})
    if figures is not None and writer:
        finish.step("figures")
        figures(run_dir, models_meta, suite)
    finish.close()
    return _summary(models_meta, suite, specs) + _choice_summary(choices)


def _model_entry(spec: ModelSpec, metrics: dict, steps: dict, phase_1_only: bool) -> dict:
    shaped = spec.reward == "shaped"
    trained = steps["base"] + (0 if phase_1_only else steps["finetune"])
    return {
        "name": spec.name,
        "reward": spec.reward,
        "theta": dict(zip(TERMS, spec.theta, strict=True)) if shaped else None,
        "exponents": (dict(zip(TERMS, (float(theta_to_exponent(t)) for t in spec.theta),
                               strict=True)) if shaped else None),
        "training_steps": int(trained),
        "seed": spec.seed,
        "evaluation": metrics,
    }


def _choice_summary(choices: dict) -> list[str]:
    """One line per strict model's export choice: the candidate exported, and whether any
    candidate was within the gates with every walker."""
    lines = []
    for name, choice in choices.items():
        safe = [n for n, c in choice["candidates"].items() if c["safe"]]
        sure = [n for n, c in choice["candidates"].items() if c.get("confidently_safe")]
        verdict = (f"within the gates with every walker: {', '.join(safe)}" if safe
                   else "no candidate within the gates with every walker")
        if sure:
            verdict += f"; at the upper ends of the 95% bounds: {', '.join(sure)}"
        lines.append(f"{name}: exported its {choice['chosen']} model ({verdict}; "
                     f"{choice['episodes_per_direction']} episodes per direction per walker)")
    return lines


def _env_summary(preset: str) -> dict:
    p = make_params(preset)
    return {k: np.asarray(v).tolist() for k, v in dataclasses.asdict(p).items()
            if k != "exponents"}


def _summary(models_meta: list[dict], suite: dict, specs: list[ModelSpec]) -> list[str]:
    """What the run reached: the fixed and linear models and the variants' gate on the training
    pedestrian, then one line per pedestrian of the suite."""
    fixed = models_meta[0]["evaluation"]
    variants = [m["evaluation"] for m in models_meta[1:]]
    base = next(m["evaluation"] for m in models_meta if m["name"] == BASE_NAME)
    good = sum(quality_gate(v) for v in variants)
    lines = [
        f"fixed: goal {fixed['goal_rate']:.1%}, collisions {fixed['collision_rate']:.1%}, "
        f"time-outs {fixed['timeout_rate']:.1%}",
        f"{BASE_NAME}: goal {base['goal_rate']:.1%}, collisions {base['collision_rate']:.1%}, "
        f"time-outs {base['timeout_rate']:.1%}",
        f"variants with >= 90% goal and <= 2% avoidable collisions: {good} of {len(variants)}",
    ]
    lines += [suite_summary(ped, by_model, specs) for ped, by_model in suite.items()]
    return lines
