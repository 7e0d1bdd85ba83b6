"""The design of a session: ``SessionConfig`` (stored in ``session.json`` and checked again on
resume), the command-line options ``run`` and ``simulate`` share to set it, and the zoo models
a design needs. The plan it yields trial by trial is ``experiment.session``."""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass

from experiment.selectors import SELECTORS
from jaxcross.spec import ESCAPE_HORIZON, FIXED_NAME, PRESETS, is_int, theta_name, variant_grid

CONTROL_KINDS = ("fixed", "human")
SLIDER_MODES = ("continuous", "snapped")
RATING_DECIMALS = 2  # continuous slider ratings are stored (and mapped by Eq. 4) at this precision


@dataclass(frozen=True)
class SessionConfig:
    """The design of one session; stored in ``session.json`` and checked again on resume."""

    blocks: int = 5
    """Number of blocks; each starts on the linear model."""
    trials_per_block: int = 10
    """Trials per block."""
    control_trial: int = 7
    """1-based position of the control trial within each block (0: no control trials)."""
    control_kinds: tuple[str, ...] = CONTROL_KINDS
    """What a control trial may be: "fixed" (the fixed-reward model) and/or "human" (a recording);
    one is drawn per block."""
    sliders: str = "continuous"
    """"continuous" (ratings kept to 2 decimals, as the study) or "snapped" (whole points −3…3)."""
    seed: int = 0
    """Seeds every random draw of the session (directions, colours, controls, recordings)."""
    preset: str = "paper"
    """Environment preset the trials run in ("paper" or "reference")."""
    max_steps: int | None = None
    """Cap on a trial's steps (None: the preset's own time limit)."""
    selector: str = "paper"
    """How adaptive trials choose the next model (``experiment.selectors.SELECTORS``): "paper"
    (Algorithm 1, Eq. 4) or "bayes" (a model of the participant's ratings)."""
    shield: bool = False
    """The zoo's cars drive through the safety shield (``jaxcross.core.shield``): each takes its
    own choice among the moves after which it can still escape the pedestrian, or at least
    that it cannot turn into a collision on the same step. ``run`` and ``simulate`` turn it on
    unless ``--no-shield``; a session stored before it existed ran without it, and resumes so.
    Recorded human drives are never shielded."""
    shield_horizon: int = 1
    """Steps the shield's escapes keep clear for (``jaxcross.core.shield.escapes``); 1 is the
    one-step shield alone, which sessions stored before the escapes existed (stop 35) drove
    with and resume with. ``run`` and ``simulate`` use ``ESCAPE_HORIZON`` unless
    ``--shield-horizon``. Always 1 without the shield."""

    def __post_init__(self):
        object.__setattr__(self, "control_kinds", tuple(self.control_kinds))
        for name in ("blocks", "trials_per_block"):
            value = getattr(self, name)
            if not is_int(value) or value < 1:
                raise ValueError(f"{name} must be a positive integer, not {value!r}")
        if not is_int(self.control_trial) or not 0 <= self.control_trial <= self.trials_per_block:
            raise ValueError(f"control_trial must be 0 (none) or 1…{self.trials_per_block}, "
                             f"not {self.control_trial!r}")
        bad = [k for k in self.control_kinds if k not in CONTROL_KINDS]
        if bad or (self.control_trial and not self.control_kinds):
            raise ValueError(f"control_kinds must be a non-empty subset of {CONTROL_KINDS}, "
                             f"not {self.control_kinds!r}")
        if self.sliders not in SLIDER_MODES:
            raise ValueError(f"sliders must be one of {SLIDER_MODES}, not {self.sliders!r}")
        if not is_int(self.seed) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, not {self.seed!r}")
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {PRESETS}, not {self.preset!r}")
        if self.max_steps is not None and (not is_int(self.max_steps) or self.max_steps < 1):
            raise ValueError(f"max_steps must be a positive integer or None, not "
                             f"{self.max_steps!r}")
        if self.selector not in SELECTORS:
            raise ValueError(f"selector must be one of {SELECTORS}, not {self.selector!r}")
        if not isinstance(self.shield, bool):
            raise ValueError(f"shield must be true or false, not {self.shield!r}")
        if not is_int(self.shield_horizon) or self.shield_horizon < 1:
            raise ValueError(f"shield_horizon must be a positive integer, not "
                             f"{self.shield_horizon!r}")
        if not self.shield and self.shield_horizon != 1:
            raise ValueError(f"shield_horizon must be 1 without the shield, not "
                             f"{self.shield_horizon!r}")

    @property
    def n_trials(self) -> int:
        return self.blocks * self.trials_per_block

    @property
    def uses_human_drives(self) -> bool:
        return bool(self.control_trial) and "human" in self.control_kinds

    def quantise(self, rating: float) -> float:
        """A slider value as stored: whole points when snapped, else 2 decimals; in [−3, 3]."""
        r = float(rating)
        if not math.isfinite(r) or not -3.0 <= r <= 3.0:
            raise ValueError(f"a rating must be a number in [-3, 3], not {rating!r}")
        r = float(round(r)) if self.sliders == "snapped" else round(r, RATING_DECIMALS)
        return r + 0.0  # no negative zero

    def to_dict(self) -> dict:
        d = asdict(self)
        d["control_kinds"] = list(self.control_kinds)
        # sessions stored before selectors, the shield and its escapes existed stay resumable
        if d["selector"] == "paper":
            del d["selector"]
        if not d["shield"]:
            del d["shield"]
        if d["shield_horizon"] == 1:
            del d["shield_horizon"]
        return d

    @classmethod
    def from_dict(cls, d: Mapping) -> SessionConfig:
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown session config keys: {', '.join(unknown)}")
        return cls(**dict(d))


def required_models(config: SessionConfig) -> list[str]:
    """Zoo model names a session may need: all 125 variants, plus "fixed" if it can be drawn."""
    names = [theta_name(v.theta) for v in variant_grid()]
    if config.control_trial and "fixed" in config.control_kinds:
        names.append(FIXED_NAME)
    return names


def check_zoo(zoo, config: SessionConfig) -> None:
    """ValueError (one line) if ``zoo`` lacks a model the session may need."""
    missing = [n for n in required_models(config) if n not in zoo]
    if missing:
        shown = ", ".join(missing[:5]) + (f" and {len(missing) - 5} more" if len(missing) > 5
                                          else "")
        raise ValueError(f"zoo {zoo.path} lacks {len(missing)} model(s) the session needs "
                         f"(all 125 θ variants and 'fixed'): {shown}")


def add_design_arguments(parser: argparse.ArgumentParser) -> None:
    """The session-design options shared by ``run`` and ``simulate``."""
    parser.add_argument("--preset", default=None, choices=PRESETS,
                        help="env preset (default: the one the zoo was trained in, else paper)")
    parser.add_argument("--blocks", type=int, default=5,
                        help="blocks per session, each starting on θ = (0, 0, 0) (5)")
    parser.add_argument("--trials-per-block", type=int, default=10,
                        help="trials per block, the control trial included (10)")
    parser.add_argument("--control-trial", type=int, default=7,
                        help="1-based control position in each block; 0 for none (7)")
    parser.add_argument("--controls", default="fixed,human",
                        help="control kinds to draw from: fixed, human or fixed,human")
    sliders = parser.add_mutually_exclusive_group()
    sliders.add_argument("--snapped", action="store_true", help="whole-point ratings")
    sliders.add_argument("--continuous", action="store_true",
                         help="continuous ratings, 2 decimals (default)")
    parser.add_argument("--max-steps", type=int, default=None, help="cap on a trial's steps")
    parser.add_argument("--drives", default=None, help="human drive file (default: shipped)")
    parser.add_argument("--selector", default="paper", choices=SELECTORS,
                        help="how adaptive trials choose the next model: paper (Algorithm 1, "
                             "Eq. 4; default) or bayes (a model of the participant's ratings)")
    parser.add_argument("--prior", default=None, metavar="SESSIONS_DIR",
                        help="bayes only: start each new participant's beliefs from the rated "
                             "adaptive trials of the earlier sessions in this folder (same zoo; "
                             "it may be --out; a resumed session keeps the prior it began with)")
    parser.add_argument("--no-shield", action="store_true",
                        help="let the zoo's cars drive without the safety shield (by default "
                             "each takes its own choice among the moves after which it can "
                             "still escape the pedestrian)")
    parser.add_argument("--shield-horizon", type=int, default=ESCAPE_HORIZON,
                        help=f"steps the shield's escapes keep clear for ({ESCAPE_HORIZON}); 1 "
                             "is the one-step shield of sessions stored before stop 35")


def design_from_args(args: argparse.Namespace) -> dict:
    """``SessionConfig`` keyword arguments from ``add_design_arguments``' options (no seed)."""
    return dict(blocks=args.blocks, trials_per_block=args.trials_per_block,
                control_trial=args.control_trial,
                control_kinds=tuple(k for k in args.controls.split(",") if k),
                sliders="snapped" if args.snapped else "continuous",
                preset=args.preset, max_steps=args.max_steps, selector=args.selector,
                shield=not args.no_shield,
                shield_horizon=1 if args.no_shield else args.shield_horizon)
