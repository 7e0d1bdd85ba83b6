"""The zoo run's typed configuration: ``TrainConfig`` (what a run depends on, checked field by
field) with its two phases nested (``PhaseConfig``, ``FinetuneConfig``), the ``LearnerConfig``
each phase derives, and a saved run's ``config.json``.

Every setting has a dotted path (``"gamma"``, ``"base.iterations"``, ``"finetune.groups"``) and
one command-line flag (``flag``: ``--gamma``, ``--base-iterations``, ``--finetune-groups``);
``SETTINGS`` lists them all, which is what the command line, ``--resume``'s comparison and the
range checks go through (the generic machinery over nested dataclasses is
``jaxcross.learn.settings``). No JAX imported here, so ``jaxcross.train`` can set XLA flags before
JAX starts; the command line built from these settings is ``jaxcross.train``'s."""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from jaxcross.learn.settings import MISSING, Setting, leaves, lookup, paths, shown, type_wanted


def use_all_cores(max_devices: int = 8) -> None:
    """Give XLA one host device per core, each running its ops on one thread (call before JAX
    is imported). The trainer shards its model axis across devices, which uses a small CPU's
    cores far better than XLA's intra-op threads do for these small matrices; Eigen's intra-op
    threads on top of a device per core only contend for the cores (phase 2's chunk took 5.46 s
    with them against 3.98 s without on this project's 2-core machine: docs/measurements.md,
    stop 35). An explicit device count or ``--xla_cpu_multi_thread_eigen`` in XLA_FLAGS is
    kept."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "--xla_force_host_platform_device_count" not in flags:
        cores = max(1, min(max_devices, os.cpu_count() or 1))
        flags = f"{flags} --xla_force_host_platform_device_count={cores}"
    if "--xla_cpu_multi_thread_eigen" not in flags:
        flags = f"{flags} --xla_cpu_multi_thread_eigen=false"
    os.environ["XLA_FLAGS"] = flags.strip()


@dataclass(frozen=True)
class LearnerConfig:
    """The DQN settings of one training phase, shared by every model in it: what
    ``jaxcross.learn.trainer`` and ``jaxcross.learn.relabel`` run on. A zoo run derives one per
    phase from its ``TrainConfig`` (``TrainConfig.base_learner``, ``.finetune_learner``); a
    field means what the ``TrainConfig`` or ``PhaseConfig`` setting of the same name says
    (``batch_size`` is the phase's ``batch``, ``envs_per_model`` its ``envs``, ...), so only the
    settings a run derives are described here."""

    hidden: tuple[int, ...] = (64, 64)
    envs_per_model: int = 16
    """Parallel envs per model (per group of heads in phase 2)."""
    buffer_size: int = 32_768
    batch_size: int = 128
    updates_per_iteration: int = 1
    """Gradient steps after every env step."""
    gamma: float = 0.99
    lr: float = 5e-4
    lr_end: float = 5e-5
    max_grad_norm: float = 10.0
    double_dqn: bool = True
    tau: float = 0.01
    target_update_period: int = 1
    learning_starts: int = 2_048
    """Env steps (all envs of a model together) before the first gradient step."""
    epsilon_start: float = 1.0
    """ε at the start; it decays linearly to ``epsilon_end`` over ``epsilon_fraction``."""
    epsilon_end: float = 0.02
    epsilon_fraction: float = 0.2
    """Share of ``iterations`` over which ε decays."""
    softmax_exploration: bool = False
    max_hold: int = 1
    random_starts: float = 0.0
    average_iterations: int = 0
    fixed_average_iterations: int | None = None
    """The fixed-reward model's own averaging time constant (phase 1's per-model learner only;
    None = ``average_iterations``)."""
    slow_average_iterations: int = 0
    """The time constant of every model's second weight average (``ModelState.slow``; phase 1's
    per-model learner only; 0 = none)."""
    reward_scale: float = 0.01
    reward_floor: float = -4_000.0
    """−∞ (the reference collision) is replaced by this, before scaling."""
    n_step: int = 1
    action_gap: float = 0.0
    """Advantage learning's α (phase 2's multi-head learner only; 0 = plain DQN)."""
    torso_warmup: int = 0
    """Iterations after ``learning_starts`` in which only the output layers learn (phase 2's
    successor features only)."""
    iterations: int = 10_000
    """Iterations of the phase."""
    chunk_iterations: int = 500

    def __post_init__(self):
        if self.buffer_size % self.envs_per_model:
            raise ValueError(f"buffer_size ({self.buffer_size}) must be a multiple of "
                             f"envs_per_model ({self.envs_per_model})")
        if not 1 <= self.n_step <= self.buffer_size // self.envs_per_model:
            raise ValueError(f"n_step must be between 1 and the buffer's rows, got {self.n_step}")


@dataclass(frozen=True)
class PhaseConfig:
    """The settings each training phase has its own value of (``TrainConfig.base``,
    ``TrainConfig.finetune``)."""

    iterations: int
    """Iterations of the phase (each: every env steps once, then the gradient updates)."""
    envs: int
    """Parallel envs per model (phase 2: per group of heads, each env driving with one head,
    drawn per episode)."""
    batch: int
    """Minibatch size."""
    updates: int
    """Gradient updates per iteration (replay ratio = updates / envs)."""
    lr: float
    """Adam learning rate at the start of the phase (it decays linearly to lr_end). Phase 2's
    is lower: a fresh Adam moves every weight by about the learning rate per step whatever the
    gradient."""
    lr_end: float
    """Learning rate at the end of the phase."""
    max_hold: int
    """Exploration repeats each random action for a log-uniform 1..N steps (ε-z-greedy); 1 =
    plain ε-greedy. Long straight drives find the fixed reward's sparse goal in phase 1, and in
    phase 2 risky exploratory drives keep collisions in the fresh buffers, so fine-tuning does
    not forget why the base model avoids the pedestrian."""
    random_starts: float = 0.0
    """Share of the phase's training episodes that start with the car at a random place on the
    road, off its usual path (exploring starts, ``jaxcross.learn.starts``): the states a car
    reaches after swerving are then in the replay buffer with their true returns, instead of
    being guessed (the base model once dithered 1–3 px outside the goal for 300 steps).
    Evaluation always starts where the preset says."""
    average_iterations: int = 0
    """The weights each model is scored, kept and exported by are an exponential moving
    average of its online weights with this time constant, in iterations (0 = the online
    weights): a DQN's greedy driving wanders from update to update, and the average smooths
    it out."""


@dataclass(frozen=True)
class FinetuneConfig(PhaseConfig):
    """Phase 2's settings: those of every phase, and how the variants share networks."""

    groups: int = 2
    """Phase 2 trains the variants as heads of multi-head networks, one shared torso per group
    (variants split evenly, in grid order); every transition of a group trains all its heads,
    each on its own reward. Groups are the axis sharded over devices."""
    fixed_share: float = 0.25
    """Share of its group's episodes that the fixed-reward head drives (the shaped heads split
    the rest): its greedy driving differs from theirs, and learning from their data alone
    leaves the states it reaches unvisited."""
    warmup: int = 1_000
    """Iterations of data collection before the first update. A fresh buffer that holds only
    the first steps of episodes makes the network forget the crossing."""
    epsilon: float = 0.02
    """ε at the start of phase 2, decaying to epsilon_end over its first 20% (the original kept
    0.05)."""
    successor: bool = False
    """Phase 2 learns successor features (``relabel.Successor``) instead of independent heads:
    each group's net predicts the discounted sums of the 12 features every head's reward is a
    linear function of, under its anchor head's greedy policy (the linear head's, in the group
    that has it), and each variant drives greedily on its own reward's combination of them (one
    step of policy improvement over that policy). A group's variants share every weight, so
    what the net gets wrong it gets wrong for all of them alike, where independent heads each
    had errors of their own. Phase 2's iterations run 3.3 times as fast, but the variants
    specialised less on the default run (cross-evaluation through the shield: own-best 10.4%
    against 15.2%, pairwise 55.7% against 61.0%, and 54.8% between variants of one net;
    docs/measurements.md, stop 38), so it is not the default."""
    torso_warmup: int = 0
    """Iterations after the warm-up in which phase 2's successor features learn with the torso
    held as phase 1 left it (``successor`` only): the feature layers first fit the base's
    hidden features, a linear regression, before their errors reach the torso."""
    action_gap: float = 0.0
    """Advantage learning's α (Bellemare et al., 2016, "Increasing the Action Gap"): each
    head's TD target subtracts α·(V(s) − Q(s, a)) of its target network, so actions other
    than the greedy one are valued lower and a small difference of reward between two actions
    is not lost in the Q-network's error; the greedy policy it converges to is unchanged. 0 =
    plain (Double) DQN."""


@dataclass(frozen=True)
class TrainConfig:
    """Everything a zoo run depends on. Defaults train the full, good zoo on a 2-core CPU."""

    preset: str = "paper"
    """Environment preset: "paper" (default) or "reference" (the original simulator)."""
    pedestrian: str = "mixture"
    """Pedestrian trained against: "mixture" (default: per episode, a participant-like walker of
    random style — start delay, slow, pauses, sidesteps, kerb waits, caution, staying on
    screen — or the paper's steady walk), "preset" (the preset's own), or any name of
    jaxcross.core.presets.PEDESTRIANS."""
    paper_share: float = 0.2
    """Share of the training episodes walked by the paper's steady walk when the pedestrian is
    "mixture" (the other episodes: the participant-like walkers, equally likely). Training
    only: the final evaluation's "mixture" keeps its own share (presets.MIXTURE_HEADING_SHARE,
    0.2), so figures stay comparable across runs, and selection has its own
    (``select_paper_share``)."""
    walker_weights: str = ""
    """Relative weights of the participant-like walkers in the training mixture, as
    "NAME:WEIGHT,..." over presets.WALKERS (walkers not named weigh 1; "" = all equal), when
    the pedestrian is "mixture". Training only, like ``paper_share``: selection and the final
    evaluation keep the standard mixture, so their figures stay comparable. Not weighted by
    default: "pauses:2,sidesteps:3" took the sidestepping walkers' collisions of the linear
    model's phase-1 candidates from 3.5-3.7% to 0-0.5% at seed 0 and made the whole default
    run better there (125 variants at the gate with sidestepping walkers instead of 86), but
    at seed 1 the default run was worse with it (64 instead of 121; ``1.0_1.0_1.0`` 1.95%
    instead of 0.15%): one draw each way (docs/measurements.md, stop 32)."""
    select_paper_share: float = 0.5
    """Share of the best-weights selection's held-out episodes walked by the paper's steady walk
    when the pedestrian is "mixture" (the rest: the participant-like walkers). Above the
    standard mixture's 0.2, so that the selection's safety gate sees enough of the walk the
    zoo collides with most (at 0.2, a 5% collision rate with it is 1% of the selection's
    episodes, inside the gate); the final evaluation keeps the standard mixture."""
    observe_motion: bool = True
    """The models see the pedestrian's last displacement in the observation's unused slot
    (EnvParams.observe_motion), so a pedestrian who stands and one who walks look different.
    Recorded in the manifest; everything that runs the zoo sets it from there."""
    observe_car_motion: bool = True
    """The models see the car's own last move in the slot's other two numbers
    (EnvParams.observe_car_motion). The heading term rewards a move by its angle to the last
    one, so without it the reward depends on what the network cannot see, and a turn it was
    paid for looks the same as one it was charged for. On the default run it cut the variants'
    direction changes from 24 to 16 an episode and moved the cross-evaluation's pairwise win
    rate on collision-free episodes from 53% to 61% (docs/measurements.md, stop 37). Recorded in
    the manifest, like observe_motion."""
    seed: int = 0
    """Master seed: every key of the run derives from it."""
    seeds_per_variant: int = 1
    """Independent fine-tuning seeds per variant in phase 2 (names get a "#sK" suffix, K ≥ 1)."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the Q-network MLP (the original: 64, 64)."""
    base: PhaseConfig = PhaseConfig(iterations=150_000, envs=16, batch=256, updates=2, lr=5e-4,
                                    lr_end=5e-5, max_hold=100, random_starts=0.3,
                                    average_iterations=5_000)
    """Phase 1: the base shaped model and the fixed model, from scratch (ε decays from 1.0
    over its first 20%)."""
    fixed_average_iterations: int = 15_000
    """Phase 1: the fixed-reward model's own weight-averaging time constant, in iterations (0 =
    the base's, ``base.average_iterations``). Longer than the base's: over six phase-1 seeds,
    the fixed model's worst collision rate across the paper, sidesteps, pauses and mixture
    walkers fell from a mean of 1.82% to 1.13%, where a whole run with the base at 15,000 too
    left fewer variants safe with sidestepping walkers (docs/measurements.md, stop 27)."""
    linear_average_iterations: int = 15_000
    """Phase 1: the base model also keeps a second, slower average of its weights with this time
    constant, in iterations (0 = none), selected like every model; its best snapshot is a third
    candidate of ``1.0_1.0_1.0``'s export choice (``export_select_episodes``), beside the base
    and its phase-2 head. Phase 2 still starts from the base's own average: a whole run with the
    base averaged over 15,000 iterations left fewer variants safe with sidestepping walkers,
    while the linear reward's model was safer with it (docs/measurements.md, stops 27 and 29)."""
    finetune: FinetuneConfig = FinetuneConfig(iterations=40_000, envs=64, batch=256, updates=1,
                                              lr=2e-4, lr_end=2e-5, max_hold=100,
                                              random_starts=0.3, average_iterations=5_000)
    """Phase 2: every variant fine-tuned from the base model, as a head of a multi-head network
    per group."""
    buffer_size: int = 131_072
    """Replay capacity per model (each phase starts with fresh, empty buffers)."""
    gamma: float = 0.995
    """Discount factor."""
    max_grad_norm: float = 10.0
    """Global gradient-norm clip."""
    double_dqn: bool = True
    """Double DQN: the online network picks the next action, the target network values it."""
    tau: float = 0.01
    """Polyak rate of the target network (1.0 = hard copy)."""
    target_update_period: int = 1
    """Gradient updates between target-network updates."""
    n_step: int = 5
    """n-step returns for the TD target (1 = plain one-step DQN)."""
    softmax_exploration: bool = False
    """The original's exploration: ε-uniform, else sample softmax(Q) over valid actions."""
    epsilon_end: float = 0.005
    """Final ε of both phases."""
    reward_scale: float = 0.01
    """Rewards are multiplied by this for learning (the optimal policy is unchanged)."""
    select_episodes: int = 192
    """Held-out greedy episodes per direction used to keep each model's best weights during
    training (0 keeps the final weights)."""
    export_select_episodes: int = 500
    """Held-out greedy episodes per direction, with every walker of the suite, on which the
    fixed-reward model and ``1.0_1.0_1.0`` each choose their exported weights between their
    phase-1 model and their phase-2 head, and these nets' runners-up (``export_candidates``;
    ``pipeline.export_choice``): within the 1% / 2% gates with every walker at the upper ends
    of the rates' 95% bounds first, then their own reward's return. 0: the fixed model as
    before (the better on the selection episodes), ``1.0_1.0_1.0`` its phase-2 head."""
    export_candidates: int = 2
    """Snapshots of each of the strict models' nets (phase 1's fixed model, base and its slow
    average; phase 2's fixed and linear heads) that reach the export choice: the best of its
    best-weights selections and the runners-up ranked after it by the same rule (1 = the best
    only). A selection's 384 episodes rank snapshots roughly; the export choice's 1,000 per
    walker then choose among more of them. Measured at two seeds, a runner-up was seldom
    safer than the net it followed (phase 2's fixed head at seed 0, in both trainings tried:
    1.0% against 2.2% and 0.6% against 0.9% with its worst walker; docs/measurements.md,
    stop 32)."""
    variant_select_collisions: float = 0.02
    """Best-weights selection's collision gate for the shaped variants other than
    ``1.0_1.0_1.0``: their quality bar (2%), where the linear and the fixed-reward models keep
    1%, their own bar. At 1% for every model (before stop 26), 33 of the 125 variants never had
    a safe snapshot and kept phase 1's base, 20 of them among the 25 at a position exponent of
    3: copies of the base that no rating could tell apart (at 2%, on the same training: 20).
    Safety on the mixture is unchanged (all 125 within the 2% bar); against the paper's walker
    alone, 81 variants meet it instead of 108 (docs/measurements.md, stop 26)."""
    selections: int = 20
    """Best-weights selections per phase (phase 1: unless ``base_selections``), evenly spaced,
    the last at the end. Each of phase 2's variants keeps the snapshot that drives best under
    its own reward, so more snapshots narrow the spread in quality that every reward values
    alike. At two phase-2 seeds, 20 instead of 6 cut that spread's sd in the
    cross-evaluation through the shield from 3.07 to 2.12 and from 3.72 to 2.76 return
    points. The variants' median rank under their own rewards went from 49 to 43 and 50 to
    41, and the pairwise win rate from 61.0% to 63.6% and 57.6% to 59.2%, for about 60 s
    more (docs/measurements.md, stop 38)."""
    base_selections: int = 30
    """Best-weights selections of phase 1 (0 = ``selections``). Phase 1 has two models
    (three nets, with the base's slower average), so a selection costs a few seconds there
    against 12–18 s for phase 2's 126; and its base's greedy
    driving still wanders between snapshots (seed 1: within the gate at 2 of 30 selections,
    at none of the 6 it had before), while every variant starts from it."""
    eval_episodes: int = 1000
    """Greedy evaluation episodes per direction per model, against the training pedestrian."""
    suite_episodes: int = 100
    """Greedy episodes per direction per model for each pedestrian of the evaluation suite
    (presets.SUITE and the adversarial "darts") in evaluation.json; 0 skips it.
    benchmarks/zoo_quality.py runs the suite at full size."""
    chunk_iterations: int = 500
    """Iterations per jitted call; progress, metrics and checkpoints happen between calls."""
    checkpoint_every_s: float = 60.0
    """Seconds between checkpoints (always one at the end of a phase)."""

    def __post_init__(self):
        _check_types(self)
        if self.preset not in ("paper", "reference"):
            raise ValueError(f"unknown preset {self.preset!r}; choose 'paper' or 'reference'")
        from jaxcross.core.presets import PEDESTRIANS

        if self.pedestrian not in ("preset", *PEDESTRIANS):
            raise ValueError(f"unknown pedestrian {self.pedestrian!r}; choose 'preset' or one "
                             f"of {PEDESTRIANS}")
        _check_ranges(self)
        from jaxcross.core.presets import mixture_weights

        try:
            mixture_weights(self.walker_weights)
        except ValueError as err:
            raise ValueError(f"walker_weights: {err}") from None

    @property
    def base_learner(self) -> LearnerConfig:
        """Phase 1's learner: the base shaped model and the fixed model, from scratch."""
        return self._learner(self.base, epsilon_start=1.0, learning_starts=4 * self.base.batch,
                             fixed_average_iterations=(self.fixed_average_iterations
                                                       or self.base.average_iterations),
                             slow_average_iterations=self.linear_average_iterations)

    @property
    def finetune_learner(self) -> LearnerConfig:
        """Phase 2's learner: every variant a head of a multi-head network per group."""
        ft = self.finetune
        return self._learner(ft, epsilon_start=ft.epsilon, action_gap=ft.action_gap,
                             torso_warmup=ft.torso_warmup,
                             learning_starts=max(ft.batch, ft.warmup * ft.envs))

    def _learner(self, phase: PhaseConfig, **own) -> LearnerConfig:
        return LearnerConfig(
            hidden=tuple(self.hidden), gamma=self.gamma, buffer_size=self.buffer_size,
            max_grad_norm=self.max_grad_norm, double_dqn=self.double_dqn, tau=self.tau,
            target_update_period=self.target_update_period,
            softmax_exploration=self.softmax_exploration, reward_scale=self.reward_scale,
            n_step=self.n_step, epsilon_end=self.epsilon_end, iterations=phase.iterations,
            chunk_iterations=min(self.chunk_iterations, phase.iterations),
            envs_per_model=phase.envs, batch_size=phase.batch,
            updates_per_iteration=phase.updates, lr=phase.lr, lr_end=phase.lr_end,
            max_hold=phase.max_hold, random_starts=phase.random_starts,
            average_iterations=phase.average_iterations, **own)

    def value(self, path: str):
        """The setting at a dotted path, e.g. ``cfg.value("base.iterations")``."""
        obj = self
        for part in path.split("."):
            obj = getattr(obj, part)
        return obj

    def replaced(self, values: Mapping[str, Any]) -> TrainConfig:
        """A copy with the settings at the dotted paths of ``values`` changed (and checked)."""
        unknown = sorted(set(values) - set(SETTINGS))
        if unknown:
            raise ValueError(f"unknown setting(s): {', '.join(unknown)}")
        nested: dict[str, dict] = {}
        top = {}
        for path, v in values.items():
            phase, _, name = path.rpartition(".")
            (nested.setdefault(phase, {}) if phase else top)[name] = v
        for phase, changes in nested.items():
            top[phase] = dataclasses.replace(getattr(self, phase), **changes)
        return dataclasses.replace(self, **top)

    @classmethod
    def quick(cls, values: Mapping[str, Any] | None = None) -> TrainConfig:
        """A smoke-test budget (``QUICK``) with ``values`` on top: the pipeline in minutes."""
        return cls().replaced({**QUICK, **(values or {})})

    @classmethod
    def from_dict(cls, data: Mapping) -> TrainConfig:
        """The configuration ``dataclasses.asdict`` wrote (a run's ``config.json``); ValueError
        naming what is unknown, missing or refused."""
        data = _with_added(data)
        missing = [p for p in SETTINGS if lookup(data, p) is MISSING]
        unknown = sorted(set(paths(data, _PHASES)) - set(SETTINGS))
        if unknown or missing:
            raise ValueError(f"not a configuration of this jaxcross version (unknown: "
                             f"{', '.join(unknown) or 'none'}; missing: "
                             f"{', '.join(missing) or 'none'})")
        values = {p: lookup(data, p) for p in SETTINGS}
        if isinstance(values["hidden"], list):
            values["hidden"] = tuple(values["hidden"])
        return cls().replaced(values)


def flag(path: str) -> str:
    """The command-line flag of a setting: ``--base-iterations`` for ``base.iterations``;
    phase 1's learning rates keep the flags they had before the phases were nested."""
    return _FLAGS.get(path) or "--" + path.replace(".", "-").replace("_", "-")


def named(path: str) -> str:
    """A setting as an error names it: its path, and its flag where the path does not spell
    it (``gamma``, but ``base.lr (--lr)``)."""
    return path if flag(path) == "--" + path.replace("_", "-") else f"{path} ({flag(path)})"


_FLAGS = {"base.lr": "--lr", "base.lr_end": "--lr-end"}
QUICK = {"base.iterations": 3_000, "finetune.iterations": 1_000, "finetune.envs": 16,
         "finetune.warmup": 100, "base.average_iterations": 300, "fixed_average_iterations": 300,
         "linear_average_iterations": 600,
         "finetune.average_iterations": 100, "buffer_size": 8_192, "eval_episodes": 50,
         "suite_episodes": 10, "chunk_iterations": 250, "select_episodes": 8, "selections": 2,
         "base_selections": 0, "export_select_episodes": 8}
"""What ``--quick`` (``TrainConfig.quick``) changes."""

_AT_LEAST_1 = (lambda v: v >= 1, "at least 1")
_AT_LEAST_0 = (lambda v: v >= 0, "at least 0")
_POSITIVE = (lambda v: v > 0, "> 0")
_PROBABILITY = (lambda v: 0 <= v <= 1, "in [0, 1]")
_RATE = (lambda v: 0 < v <= 1, "in (0, 1]")
_PHASE = {"iterations": _AT_LEAST_1, "envs": _AT_LEAST_1, "batch": _AT_LEAST_1,
          "updates": _AT_LEAST_1, "lr": _POSITIVE, "lr_end": _AT_LEAST_0,
          "max_hold": _AT_LEAST_1, "random_starts": _PROBABILITY,
          "average_iterations": _AT_LEAST_0}
RANGES = {
    "seed": (lambda v: 0 <= v < 2**31, "in [0, 2**31)"),
    "seeds_per_variant": _AT_LEAST_1, "paper_share": _PROBABILITY,
    "select_paper_share": _PROBABILITY,
    "hidden": (lambda v: len(v) >= 1 and min(v) >= 1, "one or more widths, each at least 1"),
    **{f"base.{k}": v for k, v in _PHASE.items()},
    **{f"finetune.{k}": v for k, v in _PHASE.items()},
    "finetune.groups": _AT_LEAST_1, "finetune.fixed_share": (lambda v: 0 <= v < 1, "in [0, 1)"),
    "finetune.warmup": _AT_LEAST_0, "finetune.epsilon": _PROBABILITY,
    "finetune.action_gap": (lambda v: 0 <= v < 1, "in [0, 1)"),
    "finetune.torso_warmup": _AT_LEAST_0,
    "buffer_size": _AT_LEAST_1, "gamma": _RATE, "max_grad_norm": _POSITIVE, "tau": _RATE,
    "target_update_period": _AT_LEAST_1, "n_step": _AT_LEAST_1,
    "epsilon_end": _PROBABILITY, "reward_scale": _POSITIVE,
    "select_episodes": _AT_LEAST_0, "export_select_episodes": _AT_LEAST_0,
    "export_candidates": _AT_LEAST_1,
    "selections": _AT_LEAST_1,
    "variant_select_collisions": _PROBABILITY,
    "base_selections": _AT_LEAST_0, "fixed_average_iterations": _AT_LEAST_0,
    "linear_average_iterations": _AT_LEAST_0,
    "eval_episodes": _AT_LEAST_1,
    "suite_episodes": _AT_LEAST_0, "chunk_iterations": _AT_LEAST_1,
    "checkpoint_every_s": _AT_LEAST_0,
}
"""The allowed values of every numeric setting: (test, what it reads as)."""


def _check_types(cfg: TrainConfig) -> None:
    """Every setting has its declared type (a hand-edited config.json can hold anything); ints
    are accepted for floats, and every float is finite."""
    for phase in _PHASES:
        kind = type(getattr(TrainConfig, phase))
        if type(getattr(cfg, phase)) is not kind:
            raise ValueError(f"{phase} must be a {kind.__name__}, got "
                             f"{getattr(cfg, phase)!r}")
    for path, setting in SETTINGS.items():
        wanted = type_wanted(setting.type, cfg.value(path))
        if wanted:
            raise ValueError(f"{named(path)} must be {wanted}, got {cfg.value(path)!r}")


def _check_ranges(cfg: TrainConfig) -> None:
    """Every numeric setting in its range (RANGES), then the constraints between settings that
    the trainer would otherwise only hit after the run folder is written."""
    for path, (ok, allowed) in RANGES.items():
        if not ok(cfg.value(path)):
            raise ValueError(f"{named(path)} must be {allowed}, got {shown(cfg.value(path))}")
    for phase in _PHASES:
        envs = getattr(cfg, phase).envs
        if cfg.buffer_size % envs:
            raise ValueError(f"buffer_size ({cfg.buffer_size}) must be a multiple of "
                             f"{phase}.envs ({envs})")
    if cfg.finetune.successor and cfg.finetune.action_gap:
        raise ValueError("finetune.successor and finetune.action_gap do not go together: "
                         "successor features evaluate one policy, advantage learning corrects "
                         "each head's own; set one of them")
    rows = cfg.buffer_size // max(cfg.base.envs, cfg.finetune.envs)
    if cfg.n_step > rows:
        raise ValueError(f"n_step must be at most buffer_size / envs = {rows}, got {cfg.n_step}")
    from jaxcross.core.presets import THETAS

    heads = len(THETAS) ** 3 * cfg.seeds_per_variant + 1
    if cfg.finetune.groups > heads:
        raise ValueError(f"finetune.groups must be at most the {heads} phase-2 heads, got "
                         f"{cfg.finetune.groups}")


def load_config(path: Path) -> TrainConfig:
    """A run's saved config.json; ValueError with a one-line reason when it cannot be read, is
    not a complete configuration of this version, or holds a value TrainConfig refuses."""
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path} is unreadable ({err})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path} holds no configuration (a JSON object)")
    try:
        return TrainConfig.from_dict(_nested(data))
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None


ADDED = {"finetune.action_gap": 0.0, "base.random_starts": 0.0, "finetune.random_starts": 0.0,
         "base.average_iterations": 0, "finetune.average_iterations": 0, "base_selections": 0,
         "paper_share": 0.2, "select_paper_share": 0.2, "variant_select_collisions": 0.01,
         "fixed_average_iterations": 0, "export_select_episodes": 0, "linear_average_iterations": 0,
         "walker_weights": "", "export_candidates": 1, "observe_car_motion": False,
         "finetune.successor": False, "finetune.torso_warmup": 0}
"""Settings added after runs were first saved, with the value that gives the behaviour runs
had before them: a config.json without one still loads (and ``--resume`` s) as it trained."""


def _with_added(data: Mapping) -> dict:
    """``data`` with every ADDED setting it lacks (a phase's, ``PHASE.NAME``, or a top-level
    one)."""
    out = {k: dict(v) if isinstance(v, Mapping) else v for k, v in data.items()}
    for path, value in ADDED.items():
        phase, _, name = path.rpartition(".")
        if not phase:
            out.setdefault(name, value)
        elif isinstance(out.get(phase), dict):
            out[phase].setdefault(name, value)
    return out


def _nested(data: dict) -> dict:
    """A config.json written before the phases were nested (every setting at the top, named
    as its flag: ``base_iterations``, ``lr``) in today's nested form; others as they are."""
    legacy = {flag(p)[2:].replace("-", "_"): p for p in SETTINGS}
    if "base" in data or not set(data) & {k for k, p in legacy.items() if "." in p}:
        return data
    out: dict = {}
    for key, v in data.items():
        phase, _, name = legacy.get(key, key).rpartition(".")
        (out.setdefault(phase, {}) if phase else out)[name] = v
    return out


SETTINGS: dict[str, Setting] = leaves(TrainConfig)
"""Every setting of a run by its dotted path, in declaration order."""
_PHASES = tuple(f.name for f in dataclasses.fields(TrainConfig)
                if dataclasses.is_dataclass(f.default))  # the nested phases, in order
