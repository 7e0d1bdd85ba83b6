"""The zoo run's typed configuration: ``TrainConfig`` (what a run depends on, checked field by
field), the per-phase ``LearnerConfig`` it derives, and a saved run's ``config.json``. No JAX
imported here, so ``jaxcross.train`` can set XLA flags before JAX starts; the command line built
from these fields is ``jaxcross.train``'s."""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path


def use_all_cores(max_devices: int = 8) -> None:
    """Give XLA one host device per core (call before JAX is imported). The trainer shards its
    model axis across devices, which uses a small CPU's cores far better than XLA's intra-op
    threads do for these small matrices. An explicit device count in XLA_FLAGS is kept."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "--xla_force_host_platform_device_count" not in flags:
        cores = max(1, min(max_devices, os.cpu_count() or 1))
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={cores}".strip()


@dataclass(frozen=True)
class LearnerConfig:
    """The DQN settings of one training phase, shared by every model in it: what
    ``jaxcross.learn.trainer`` and ``jaxcross.learn.relabel`` run on. A zoo run derives one per
    phase from its ``TrainConfig`` (``TrainConfig.base``, ``TrainConfig.finetune``); a field
    means what the ``TrainConfig`` field of the same name says (``base_``/``finetune_``
    prefixed where the phases differ: ``batch_size`` is ``base_batch``, ``max_hold``
    ``base_max_hold``, ...), so only the settings a run derives are described here."""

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
    reward_scale: float = 0.01
    reward_floor: float = -4_000.0
    """−∞ (the reference collision) is replaced by this, before scaling."""
    n_step: int = 1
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
class TrainConfig:
    """Everything a zoo run depends on. Defaults train the full, good zoo on a 2-core CPU."""

    preset: str = "paper"
    """Environment preset: "paper" (default) or "reference" (the original simulator)."""
    pedestrian: str = "mixture"
    """Pedestrian trained against: "mixture" (default: per episode, a participant-like walker of
    random style — start delay, slow, pauses, sidesteps, kerb waits, caution, staying on
    screen — or the paper's steady walk), "preset" (the preset's own), or any name of
    jaxcross.core.presets.PEDESTRIANS."""
    observe_motion: bool = True
    """The models see the pedestrian's last displacement in the observation's unused slot
    (EnvParams.observe_motion), so a pedestrian who stands and one who walks look different.
    Recorded in the manifest; everything that runs the zoo sets it from there."""
    seed: int = 0
    """Master seed: every key of the run derives from it."""
    seeds_per_variant: int = 1
    """Independent fine-tuning seeds per variant in phase 2 (names get a "#sK" suffix, K ≥ 1)."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the Q-network MLP (the original: 64, 64)."""
    base_iterations: int = 150_000
    """Phase 1 iterations (each: every env steps once, then the gradient updates)."""
    base_envs: int = 16
    """Parallel envs per model in phase 1."""
    base_batch: int = 256
    """Minibatch size in phase 1."""
    base_updates: int = 2
    """Gradient updates per iteration in phase 1 (replay ratio = updates / envs)."""
    finetune_iterations: int = 40_000
    """Phase 2 iterations."""
    finetune_groups: int = 2
    """Phase 2 trains the variants as heads of multi-head networks, one shared torso per group
    (variants split evenly, in grid order); every transition of a group trains all its heads,
    each on its own reward. Groups are the axis sharded over devices."""
    finetune_fixed_share: float = 0.25
    """Share of its group's phase-2 episodes that the fixed-reward head drives (the shaped
    heads split the rest): its greedy driving differs from theirs, and learning from their
    data alone leaves the states it reaches unvisited."""
    finetune_envs: int = 64
    """Parallel envs per group in phase 2 (each env drives with one head, drawn per episode)."""
    finetune_batch: int = 256
    """Minibatch size in phase 2."""
    finetune_updates: int = 1
    """Gradient updates per iteration in phase 2."""
    finetune_warmup: int = 1_000
    """Phase 2 iterations of data collection before the first update. A fresh buffer that
    holds only the first steps of episodes makes the network forget the crossing."""
    buffer_size: int = 131_072
    """Replay capacity per model (each phase starts with fresh, empty buffers)."""
    gamma: float = 0.995
    """Discount factor."""
    lr: float = 5e-4
    """Adam learning rate at the start of each phase (decays linearly to lr_end)."""
    lr_end: float = 5e-5
    """Learning rate at the end of each phase."""
    finetune_lr: float = 2e-4
    """Starting learning rate of phase 2 (lower than phase 1's: a fresh Adam moves every weight
    by about the learning rate per step whatever the gradient)."""
    finetune_lr_end: float = 2e-5
    """Learning rate at the end of phase 2."""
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
    base_max_hold: int = 100
    """Phase 1 exploration repeats each random action for a log-uniform 1..N steps (ε-z-greedy);
    1 = plain ε-greedy. Long straight drives find the fixed reward's sparse goal."""
    finetune_max_hold: int = 100
    """The same for phase 2: risky exploratory drives keep collisions in the fresh buffers, so
    fine-tuning does not forget why the base model avoids the pedestrian."""
    softmax_exploration: bool = False
    """The original's exploration: ε-uniform, else sample softmax(Q) over valid actions."""
    epsilon_end: float = 0.005
    """Final ε of phase 1 (ε decays from 1.0 over the first 20% of it)."""
    finetune_epsilon: float = 0.02
    """ε of phase 2, decaying to epsilon_end over its first 20% (the original kept 0.05)."""
    reward_scale: float = 0.01
    """Rewards are multiplied by this for learning (the optimal policy is unchanged)."""
    select_episodes: int = 192
    """Held-out greedy episodes per direction used to keep each model's best weights during
    training (0 keeps the final weights)."""
    selections: int = 6
    """Best-weights selections per phase, evenly spaced, the last at the end."""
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

    @property
    def base(self) -> LearnerConfig:
        """Phase 1's learner: the base shaped model and the fixed model, from scratch."""
        return LearnerConfig(
            **self._learning(self.base_iterations), envs_per_model=self.base_envs,
            batch_size=self.base_batch, updates_per_iteration=self.base_updates, lr=self.lr,
            lr_end=self.lr_end, epsilon_start=1.0, max_hold=self.base_max_hold,
            learning_starts=4 * self.base_batch)

    @property
    def finetune(self) -> LearnerConfig:
        """Phase 2's learner: every variant a head of a multi-head network per group."""
        return LearnerConfig(
            **self._learning(self.finetune_iterations), envs_per_model=self.finetune_envs,
            batch_size=self.finetune_batch, updates_per_iteration=self.finetune_updates,
            lr=self.finetune_lr, lr_end=self.finetune_lr_end,
            epsilon_start=self.finetune_epsilon, max_hold=self.finetune_max_hold,
            learning_starts=max(self.finetune_batch, self.finetune_warmup * self.finetune_envs))

    def _learning(self, iterations: int) -> dict:
        """The learner settings both phases share."""
        return dict(hidden=tuple(self.hidden), gamma=self.gamma, buffer_size=self.buffer_size,
                    max_grad_norm=self.max_grad_norm, double_dqn=self.double_dqn, tau=self.tau,
                    target_update_period=self.target_update_period,
                    softmax_exploration=self.softmax_exploration,
                    reward_scale=self.reward_scale, n_step=self.n_step,
                    epsilon_end=self.epsilon_end, iterations=iterations,
                    chunk_iterations=min(self.chunk_iterations, iterations))

    @classmethod
    def quick(cls, **overrides) -> TrainConfig:
        """A smoke-test budget: the whole pipeline in about a minute."""
        return cls(**{**QUICK, **overrides})


QUICK = dict(base_iterations=3_000, finetune_iterations=1_000, finetune_envs=16,
             finetune_warmup=100,
             buffer_size=8_192, eval_episodes=50, suite_episodes=10,
             chunk_iterations=250,
             select_episodes=8, selections=2)
"""What ``--quick`` (``TrainConfig.quick``) changes."""

_AT_LEAST_1 = (lambda v: v >= 1, "at least 1")
_AT_LEAST_0 = (lambda v: v >= 0, "at least 0")
_POSITIVE = (lambda v: v > 0, "> 0")
_PROBABILITY = (lambda v: 0 <= v <= 1, "in [0, 1]")
_RATE = (lambda v: 0 < v <= 1, "in (0, 1]")
RANGES = {
    "seed": (lambda v: 0 <= v < 2**31, "in [0, 2**31)"),
    "seeds_per_variant": _AT_LEAST_1,
    "hidden": (lambda v: len(v) >= 1 and min(v) >= 1, "one or more widths, each at least 1"),
    "base_iterations": _AT_LEAST_1, "base_envs": _AT_LEAST_1, "base_batch": _AT_LEAST_1,
    "base_updates": _AT_LEAST_1,
    "finetune_iterations": _AT_LEAST_1, "finetune_groups": _AT_LEAST_1,
    "finetune_fixed_share": (lambda v: 0 <= v < 1, "in [0, 1)"),
    "finetune_envs": _AT_LEAST_1, "finetune_batch": _AT_LEAST_1, "finetune_updates": _AT_LEAST_1,
    "finetune_warmup": _AT_LEAST_0, "buffer_size": _AT_LEAST_1,
    "gamma": _RATE, "lr": _POSITIVE, "lr_end": _AT_LEAST_0, "finetune_lr": _POSITIVE,
    "finetune_lr_end": _AT_LEAST_0, "max_grad_norm": _POSITIVE, "tau": _RATE,
    "target_update_period": _AT_LEAST_1, "n_step": _AT_LEAST_1,
    "base_max_hold": _AT_LEAST_1, "finetune_max_hold": _AT_LEAST_1,
    "epsilon_end": _PROBABILITY, "finetune_epsilon": _PROBABILITY, "reward_scale": _POSITIVE,
    "select_episodes": _AT_LEAST_0, "selections": _AT_LEAST_1, "eval_episodes": _AT_LEAST_1,
    "suite_episodes": _AT_LEAST_0, "chunk_iterations": _AT_LEAST_1,
    "checkpoint_every_s": _AT_LEAST_0,
}
"""The allowed values of every numeric field of TrainConfig: (test, what it reads as)."""


def _check_types(cfg: TrainConfig) -> None:
    """Every field has its declared type (a hand-edited config.json can hold anything); ints
    are accepted for floats, and every float is finite."""
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if f.type == "tuple[int, ...]":
            ok = isinstance(value, tuple) and all(_is_int(v) for v in value)
        elif f.type == "int":
            ok = _is_int(value)
        elif f.type == "float":
            ok = (_is_int(value) or isinstance(value, float)) and math.isfinite(value)
        else:
            ok = isinstance(value, {"bool": bool, "str": str}[f.type])
        if not ok:
            raise ValueError(f"{f.name} must be {_TYPE_NAMES[f.type]}, got {value!r}")


_TYPE_NAMES = {"int": "an integer", "float": "a finite number", "bool": "true or false",
               "str": "a string", "tuple[int, ...]": "a list of integers"}


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_ranges(cfg: TrainConfig) -> None:
    """Every numeric field in its range (RANGES), then the constraints between fields that the
    trainer would otherwise only hit after the run folder is written."""
    for name, (ok, allowed) in RANGES.items():
        if not ok(getattr(cfg, name)):
            raise ValueError(f"{name} must be {allowed}, got {shown(getattr(cfg, name))}")
    for envs in ("base_envs", "finetune_envs"):
        if cfg.buffer_size % getattr(cfg, envs):
            raise ValueError(f"buffer_size ({cfg.buffer_size}) must be a multiple of {envs} "
                             f"({getattr(cfg, envs)})")
    rows = cfg.buffer_size // max(cfg.base_envs, cfg.finetune_envs)
    if cfg.n_step > rows:
        raise ValueError(f"n_step must be at most buffer_size / envs = {rows}, got {cfg.n_step}")
    from jaxcross.core.presets import THETAS

    heads = len(THETAS) ** 3 * cfg.seeds_per_variant + 1
    if cfg.finetune_groups > heads:
        raise ValueError(f"finetune_groups must be at most the {heads} phase-2 heads, got "
                         f"{cfg.finetune_groups}")


def shown(value) -> str:
    """A value as it is typed on the command line (hidden widths space-separated)."""
    if isinstance(value, tuple):
        return " ".join(map(str, value)) or "(none)"
    if isinstance(value, bool):
        return str(value).lower()
    return str(value)


def load_config(path: Path) -> TrainConfig:
    """A run's saved config.json; ValueError with a one-line reason when it cannot be read, is
    not a complete configuration of this version, or holds a value TrainConfig refuses."""
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path} is unreadable ({err})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path} holds no configuration (a JSON object)")
    names = [f.name for f in dataclasses.fields(TrainConfig)]
    unknown = sorted(set(data) - set(names))
    missing = [n for n in names if n not in data]
    if unknown or missing:
        raise ValueError(f"{path} is not a configuration of this jaxcross version "
                         f"(unknown: {', '.join(unknown) or 'none'}; "
                         f"missing: {', '.join(missing) or 'none'})")
    if isinstance(data["hidden"], list):
        data["hidden"] = tuple(data["hidden"])
    try:
        return TrainConfig(**data)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None
