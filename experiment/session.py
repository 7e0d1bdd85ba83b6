"""Algorithm 1 as plain logic: which model drives each trial, given the ratings so far.

No screens, files or clocks here. A :class:`Session` yields one :class:`TrialPlan` at a time and
takes the three safety ratings after each trial:

* every block starts on the linear model, θ = (0, 0, 0);
* after an **adaptive** trial the session's selector (``experiment.selectors``; ``SessionConfig
  .selector``) chooses the θ of the next adaptive trial's model, and that model really drives it:
  ``paper`` (the default, the study's Algorithm 1) maps the ratings through Eq. 4
  (``jaxcross.spec.likert_to_theta``), ``bayes`` asks its model of the participant;
* the control trial (``control_trial``, 1-based within each block; the 7th by default) is the
  fixed-reward model or a human-driven recording; its ratings are recorded but never reach the
  selector — the trial after a control uses the θ chosen after the last adaptive trial;
* directions are balanced within each block (exactly half each way for an even block, shuffled),
  colours are drawn from the eight, the control kind and the recording are drawn per block.

Everything random is drawn up front from one ``numpy.random.Generator`` seeded with
``SessionConfig.seed`` (a model-based selector's draws come from their own stream of that seed,
keyed by trial); the ratings only choose θ. So the whole plan is a deterministic function
of (config, human drives, ratings so far), and :meth:`Session.replay` rebuilds the state after k
completed trials from their stored rows (how a crashed session resumes).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from experiment.design import SessionConfig
from experiment.selectors import make_selector, same_state
from experiment.trials import COLOURS, DIRECTIONS, TRIAL_TYPES  # noqa: F401  (session.*)
from jaxcross.spec import BASE_THETA, FIXED_NAME, is_int, theta_name

LINEAR = BASE_THETA
HUMAN_PREFIX = "human:"


@dataclass(frozen=True)
class HumanDrive:
    """A recorded human drive the session may replay: its name and which way it drives
    (``experiment.drives.Drive`` objects are accepted wherever these are)."""

    name: str
    direction: str  # "left_to_right" | "right_to_left"


@dataclass(frozen=True)
class TrialPlan:
    """Everything that decides one trial before it runs."""

    block: int  # 1-based
    trial: int  # 1-based over the session
    trial_in_block: int  # 1-based
    trial_type: str  # "adaptive" | "fixed" | "human"
    model: str  # zoo model name ("1.0_1.0_1.0", "fixed") or "human:<drive name>"
    theta: tuple[int, int, int] | None  # the adaptive model's θ; None for controls
    direction: str  # "left_to_right" | "right_to_left"
    colour: str
    drive: str | None = None  # the human drive's name for a "human" trial
    seed: int = 0  # seeds anything random inside the trial (e.g. a random pedestrian)

    @property
    def direction_index(self) -> int:
        return DIRECTIONS.index(self.direction)

    @property
    def is_control(self) -> bool:
        return self.trial_type != "adaptive"


@dataclass(frozen=True)
class _Draws:
    """The rating-independent part of one trial, drawn up front."""

    trial_type: str
    direction: str
    colour: str
    drive: str | None
    seed: int


@dataclass
class Session:
    """Algorithm 1 for one participant. ``next_plan()`` → run the trial → ``record(ratings)``."""

    config: SessionConfig
    drives: tuple[HumanDrive, ...] = ()
    _draws: list[_Draws] = field(init=False, repr=False)
    _theta: tuple[int, int, int] = field(init=False, default=LINEAR)
    _ratings: list[tuple[float, float, float]] = field(init=False, default_factory=list)
    _selector: object = field(init=False, repr=False)
    selector_options: Mapping = field(default_factory=dict, repr=False)
    """Keyword options of ``experiment.selectors.make_selector`` (e.g. a population prior)."""

    def __post_init__(self):
        self.drives = tuple(HumanDrive(str(d.name), str(d.direction)) for d in self.drives)
        bad = [d.name for d in self.drives if d.direction not in DIRECTIONS]
        if bad:
            raise ValueError(f"human drives with an unknown direction: {', '.join(bad)}")
        if self.config.uses_human_drives:
            have = {d.direction for d in self.drives}
            if not have:
                raise ValueError("human control trials need at least one human drive")
        self._draws = _draw_schedule(self.config, self.drives)
        self._selector = make_selector(self.config.selector, self.config.seed,
                                       **self.selector_options)

    # -- state -------------------------------------------------------------------------------

    @property
    def completed(self) -> int:
        """Trials rated so far."""
        return len(self._ratings)

    @property
    def finished(self) -> bool:
        return self.completed >= self.config.n_trials

    @property
    def theta(self) -> tuple[int, int, int]:
        """The θ the next adaptive trial will use."""
        return self._theta

    @property
    def selector_state(self) -> dict:
        """The selector's state after the trials so far (``experiment.selectors``), as JSON."""
        return self._selector.state()

    def selector_snapshot(self) -> dict:
        """What ``experiment.storage`` saves after each trial: the selector state and how many
        trials it has seen (a resumed session checks its replayed beliefs against it)."""
        return {"after_trial": self.completed, "state": self.selector_state}

    def next_plan(self) -> TrialPlan | None:
        """The plan of the next trial (the same object-equal plan until it is recorded)."""
        if self.finished:
            return None
        return self._plan(self.completed, self._theta)

    def plans(self) -> Iterable[TrialPlan]:
        """Iterate plans; the caller must ``record`` each before asking for the next."""
        while (plan := self.next_plan()) is not None:
            yield plan
            if self.next_plan() == plan:
                raise RuntimeError(f"trial {plan.trial} was not recorded before the next plan")

    def record(self, ratings: Sequence[float], plan: TrialPlan | None = None
               ) -> tuple[float, float, float]:
        """Take the three safety ratings (speed, position, steering) of the current trial.

        Returns them as stored (quantised); after an adaptive trial they reach the selector,
        which chooses the θ of the next adaptive trial (unless the block ends: the next block
        starts on linear).
        ``plan``, if given, must be the current plan (guards against recording out of turn).
        """
        current = self.next_plan()
        if current is None:
            raise RuntimeError("the session is finished; no trial to record")
        if plan is not None and plan != current:
            raise ValueError(f"recording trial {plan.trial} but the current trial is "
                             f"{current.trial}")
        if len(ratings) != 3:
            raise ValueError(f"need 3 ratings (speed, position, steering), got {len(ratings)}")
        stored = tuple(self.config.quantise(r) for r in ratings)
        self._ratings.append(stored)  # type: ignore[arg-type]
        self._theta = self._next_theta(current, stored)
        return stored  # type: ignore[return-value]

    def _next_theta(self, plan: TrialPlan, ratings) -> tuple[int, int, int]:
        if plan.trial_type != "adaptive":
            return LINEAR if self._block_ends(plan) else self._theta  # controls never select
        self._selector.observe(plan.theta, ratings, plan.trial)
        if self._block_ends(plan):
            return LINEAR  # the next block starts on the linear model
        later = [i for i in range(plan.trial, plan.trial + self.config.trials_per_block
                                  - plan.trial_in_block)
                 if self._draws[i].trial_type == "adaptive"]
        target = later[0] + 1 if later else plan.trial + 1  # none left: unused until the block ends
        return self._selector.choose(target, last_in_block=len(later) <= 1)

    def _block_ends(self, plan: TrialPlan) -> bool:
        return plan.trial_in_block == self.config.trials_per_block

    def _plan(self, index: int, theta: tuple[int, int, int]) -> TrialPlan:
        per = self.config.trials_per_block
        d = self._draws[index]
        if d.trial_type == "adaptive":
            model, th = theta_name(theta), theta
        elif d.trial_type == "fixed":
            model, th = FIXED_NAME, None
        else:
            model, th = HUMAN_PREFIX + str(d.drive), None
        return TrialPlan(
            block=index // per + 1, trial=index + 1, trial_in_block=index % per + 1,
            trial_type=d.trial_type, model=model, theta=th, direction=d.direction,
            colour=d.colour, drive=d.drive, seed=d.seed,
        )

    # -- resume ------------------------------------------------------------------------------

    @classmethod
    def replay(cls, config: SessionConfig, drives: Sequence[HumanDrive],
               rows: Sequence[Mapping], snapshot: Mapping | None = None,
               selector_options: Mapping | None = None) -> Session:
        """The session after the stored ``rows`` (trials.csv rows, in order): their ratings are
        replayed, and every row must match what the plan says it was, or ValueError.

        ``snapshot`` (a ``selector_snapshot()`` saved with the session) must equal the replayed
        selector state after as many trials, or ValueError: the resumed session then holds the
        beliefs the stored ones say it had (``selector_options``: as the session was started
        with)."""
        session = cls(config, tuple(drives), selector_options=selector_options or {})
        if snapshot is not None:
            session._check_snapshot(snapshot, len(rows))
        for i, row in enumerate(rows):
            plan = session.next_plan()
            if plan is None:
                raise ValueError(f"{len(rows)} stored trials but the design has "
                                 f"{config.n_trials}")
            _check_row_matches(plan, row, i)
            ratings = [float(row[f"rating_{a}"]) for a in ("speed", "position", "steering")]
            stored = session.record(ratings)
            if any(abs(s - r) > 1e-9 for s, r in zip(stored, ratings, strict=True)):
                raise ValueError(f"trial {plan.trial}: stored ratings {ratings} are not "
                                 f"{config.sliders} slider values")
            if snapshot is not None:
                session._check_snapshot(snapshot, len(rows))
        return session

    def _check_snapshot(self, snapshot: Mapping, n_rows: int) -> None:
        after = snapshot.get("after_trial")
        if not is_int(after) or not 0 <= after <= n_rows:
            raise ValueError(f"the saved selector state is after trial {after!r}, but "
                             f"{n_rows} trials are stored")
        if after == self.completed and not same_state(snapshot.get("state"),
                                                      self.selector_state):
            raise ValueError(f"the saved {self.config.selector} selector beliefs after trial "
                             f"{after} differ from those its stored ratings give (another "
                             f"software version?)")


def _check_row_matches(plan: TrialPlan, row: Mapping, i: int) -> None:
    expect = {"trial": plan.trial, "block": plan.block, "trial_in_block": plan.trial_in_block,
              "trial_type": plan.trial_type, "model": plan.model, "direction": plan.direction,
              "colour": plan.colour}
    for key, want in expect.items():
        got = row.get(key)
        if str(got).strip() != str(want):
            raise ValueError(f"stored row {i + 1} has {key} {got!r} but the session plan says "
                             f"{want!r} (different seed, design or data?)")


def _draw_schedule(config: SessionConfig, drives: Sequence[HumanDrive]) -> list[_Draws]:
    """Every rating-independent draw of the session, block by block, from one Generator."""
    rng = np.random.default_rng(config.seed)
    per = config.trials_per_block
    by_direction = {d: sorted(x.name for x in drives if x.direction == d) for d in DIRECTIONS}
    out: list[_Draws] = []
    for _ in range(config.blocks):
        half = [DIRECTIONS[0], DIRECTIONS[1]] * (per // 2)
        if per % 2:
            half.append(DIRECTIONS[int(rng.integers(2))])
        directions = [half[i] for i in rng.permutation(per)]
        colours = rng.integers(len(COLOURS), size=per)
        seeds = rng.integers(2**31 - 1, size=per)
        kind = str(config.control_kinds[int(rng.integers(len(config.control_kinds)))]) \
            if config.control_trial else None
        control_drive = None
        if kind == "human":
            control_dir = directions[config.control_trial - 1]
            options = by_direction[control_dir]
            if not options:  # no recording that way: the drive's own direction, still balanced
                everyone = sorted(drives, key=lambda x: x.name)
                pick = everyone[int(rng.integers(len(everyone)))]
                control_drive, c = pick.name, config.control_trial - 1
                swap = [i for i, d in enumerate(directions) if d == pick.direction and i != c]
                if swap:
                    directions[swap[0]] = directions[c]
                directions[c] = pick.direction
            else:
                control_drive = options[int(rng.integers(len(options)))]
        for k in range(per):
            is_control = config.control_trial and k == config.control_trial - 1
            out.append(_Draws(
                trial_type=kind if is_control else "adaptive",  # type: ignore[arg-type]
                direction=directions[k], colour=COLOURS[int(colours[k])],
                drive=control_drive if is_control and kind == "human" else None,
                seed=int(seeds[k]),
            ))
    return out


def env_params(config: SessionConfig, plan: TrialPlan, observation: dict | None = None):
    """The ``EnvParams`` a trial runs in: the preset, the model's θ/reward (rewards are only
    shown to researchers; the dynamics are the same for all), the observation the zoo expects
    (``Zoo.observation``, the flags of ``make_params``), capped at ``max_steps``."""
    from jaxcross.core.presets import make_params

    reward = "fixed" if plan.trial_type == "fixed" else "shaped"
    params = make_params(config.preset, plan.theta or LINEAR, reward,
                         **(observation or {}))
    return cap_steps(params, config.max_steps)


def cap_steps(params, max_steps: int | None):
    """``params`` with the time limit lowered to ``max_steps`` (a truncation, as any time-out)."""
    if max_steps is None:
        return params
    import jax.numpy as jnp

    limit = jnp.minimum(params.time_limit, jnp.asarray(max_steps, params.time_limit.dtype))
    return params.replace(time_limit=limit)
