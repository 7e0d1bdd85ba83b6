"""``python -m experiment run``: a behavioural session with one participant.

    python -m experiment run --zoo RUN --participant ID --out DIR [--preset paper] [--seed S]
        [--blocks 5 --trials-per-block 10] [--continuous|--snapped] [--window WxH]

Pages: (participant ID, if not given) → information and consent (Y to agree, Esc to quit) →
instructions with the keys → per trial: lead-in ("Trial k of N — press SPACE"), the simulation
(the participant walks the pedestrian with the arrows or WASD, the car is driven by the trial's
model or a human recording, 60 fps), the three safety sliders, the AV question → thanks.

Everything that can be wrong with the inputs (participant ID, zoo missing or lacking a variant,
drive file, window size, a finished or mismatched session) is reported in one line *before* the
first page, exit status 2. Esc at any page quits; the session resumes at the unfinished trial
when started again with the same ID. A session quit before its first trial leaves no folder.
"""

from __future__ import annotations

import os

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import argparse  # noqa: E402
import contextlib  # noqa: E402
import dataclasses  # noqa: E402
import secrets  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import pygame  # noqa: E402

from experiment import participants, screens, storage, trials  # noqa: E402
from experiment.design import (  # noqa: E402
    SessionConfig,
    add_design_arguments,
    check_zoo,
    design_from_args,
)
from experiment.session import LINEAR, Session, TrialPlan, env_params  # noqa: E402
from jaxcross.spec import BASE_NAME  # noqa: E402

FPS = 60
CONSENT = (
    "You will take the role of a pedestrian crossing a road while a car drives past. After "
    "each crossing you judge how safe the car's speed, positioning and steering felt, and how "
    "likely it was driven by an autonomous algorithm.\n"
    "The session has {n} short trials and takes up to 30 minutes. No personal information is "
    "recorded: only your answers, response times and the movements in each trial, under the "
    "participant ID you were given. You may stop at any time by pressing Esc.\n"
    "Press Y if you agree to take part and for your anonymised data to be shared."
)
INSTRUCTIONS = (
    "Walk the pedestrian across the road using the arrow keys (or W A S D). Each key moves "
    "the pedestrian a little every frame; keys can be combined.\n"
    "A car will drive along the road. Interact with it as you would in real life.\n"
    "After each trial, rate the car's speed, positioning and steering from -3 (very unsafe) "
    "to +3 (very safe) with the mouse (click or drag) or the keyboard (Tab or Up/Down to pick "
    "a scale, Left/Right to move it). Then say how likely the car was controlled by an "
    "autonomous algorithm (1-5)."
)


class Quit(Exception):
    """The participant pressed Esc or closed the window."""


class App:
    """The session's pages in one frame loop. ``events`` (default ``pygame.event.get``) and
    ``on_frame(app)`` (called every frame, e.g. to post events) let a test drive it."""

    def __init__(self, *, zoo, config: SessionConfig, out, participant: str | None,
                 drives=(), window=(640, 480), fps: int = FPS, durable: bool = True,
                 events: Callable[[], list] | None = None,
                 on_frame: Callable[[App], None] | None = None, seed_given: bool = True,
                 prior=None):
        self.zoo, self.config, self.out = zoo, config, Path(out)
        self.prior = prior  # an experiment.prior.PriorSource (--prior), or None
        self.participant, self.drives = participant, list(drives)
        self.window_size, self.fps, self.durable = tuple(window), fps, durable
        self.events = events or pygame.event.get
        self.on_frame = on_frame
        self.screen: screens.Screen | None = None
        self.store: storage.SessionStore | None = None
        self.session: Session | None = None
        self.held: set[int] = set()
        self.frames = 0
        self.seed_given = seed_given
        self._created = False

    # -- opening the session (before any page when the ID is known) ------------------------

    def open_session(self, participant: str) -> None:
        """Open or resume ``out/<participant>``; StorageError/ValueError with one line."""
        existed = (self.out / participant / storage.SESSION_FILE).exists()
        if existed and not self.seed_given:  # resuming without --seed: the stored seed
            meta = storage.SessionStore(self.out, participant).read_meta() or {}
            if isinstance(meta.get("seed"), int) and not meta.get("finished"):
                self.config = dataclasses.replace(self.config, seed=meta["seed"])
        options = None if self.prior is None else {"prior": self.prior.prior([participant])}
        self.store, self.session = storage.start_session(
            self.out, participant, self.config, zoo_sha256=self.zoo.sha256, drives=self.drives,
            info={"zoo": self.zoo.path.name}, durable=self.durable, selector_options=options)
        self.participant, self._created = participant, not existed

    def _check_id(self, value: str) -> str | None:
        try:
            self.open_session(value)
        except (ValueError, storage.StorageError) as e:
            return str(e)
        return None

    # -- the frame loop ----------------------------------------------------------------------

    def show(self, screen: screens.Screen):
        """Run ``screen`` until it is done; returns its result. Raises Quit on Esc/close."""
        self.screen = screen
        while not screen.done:
            if self.on_frame is not None:
                self.on_frame(self)
            for event in self.events():
                if event.type == pygame.QUIT:
                    raise Quit
                if event.type == pygame.KEYDOWN:
                    if event.key == pygame.K_ESCAPE:
                        raise Quit
                    self.held.add(event.key)
                elif event.type == pygame.KEYUP:
                    self.held.discard(event.key)
                if hasattr(event, "pos"):
                    event = pygame.event.Event(event.type, {**event.dict,
                                                            "pos": self.to_canvas(event.pos)})
                screen.handle(event)
            screen.update(self.held)
            screen.draw(self.canvas)
            self.present()
            self.clock.tick(self.fps)
            self.frames += 1
        return screen.result

    def to_canvas(self, pos) -> tuple[int, int]:
        """Window pixel → canvas (640×480) pixel."""
        v = self.viewport
        return (round((pos[0] - v.x) * screens.CANVAS[0] / v.w),
                round((pos[1] - v.y) * screens.CANVAS[1] / v.h))

    def to_window(self, pos) -> tuple[int, int]:
        v = self.viewport
        return (round(v.x + pos[0] * v.w / screens.CANVAS[0]),
                round(v.y + pos[1] * v.h / screens.CANVAS[1]))

    def present(self) -> None:
        if self.window.get_size() == screens.CANVAS:
            self.window.blit(self.canvas, (0, 0))
        else:
            self.window.fill((0, 0, 0))
            self.window.blit(pygame.transform.smoothscale(self.canvas, self.viewport.size),
                             self.viewport.topleft)
        pygame.display.flip()

    # -- the session -------------------------------------------------------------------------

    def run(self) -> int:
        """Show every page; 0 when finished, 1 when quit early (data kept for resuming)."""
        from experiment import live
        from jaxcross.view.render import Renderer

        pygame.display.init()
        pygame.font.init()
        pygame.display.set_caption("jaxcross — pedestrian crossing study")
        self.window = pygame.display.set_mode(self.window_size)
        self.canvas = pygame.Surface(screens.CANVAS)
        self.viewport = Renderer.viewport(self.window_size)
        self.clock = pygame.time.Clock()
        renderer = Renderer()
        live.warm_up(env_params(self.config, _linear_plan(), self.zoo.observation))
        try:
            if self.session is None:
                self.show(screens.IdDialog(self._check_id))
            n = self.config.n_trials
            self.show(screens.TextPage("consent", "Information and consent",
                                       CONSENT.format(n=n), "Y: I agree    Esc: quit",
                                       keys=(pygame.K_y,)))
            self.show(screens.TextPage("instructions", "Instructions", INSTRUCTIONS,
                                       "press SPACE to begin"))
            for plan in self.session.plans():
                self._trial(plan, renderer, live)
            self.store.finish()
            self.show(screens.TextPage("thanks", "Thank you!", "The session is complete. "
                                       "Thank you for taking part.", "press SPACE to close"))
            return 0
        except Quit:
            return 1
        finally:
            self._close()
            pygame.display.quit()

    def _trial(self, plan: TrialPlan, renderer, live) -> None:
        n = self.config.n_trials
        self.show(screens.TextPage("leadin", f"Trial {plan.trial} of {n}",
                                   "Walk the pedestrian across when you are ready.",
                                   "press SPACE to start"))
        params = env_params(self.config, plan, self.zoo.observation)
        driver = self._driver(plan, live)
        episode = live.LiveEpisode(params, driver,
                                   ped_control="keyboard", colour=plan.colour,
                                   direction=plan.direction, seed=plan.seed)
        trajectory, started, ended = self.show(
            screens.TrialScreen(episode, renderer, now=storage.now_iso))
        ratings, rt_safety = self.show(screens.SliderPage(self.config.sliders == "snapped",
                                                          plan.trial, n))
        av, rt_av = self.show(screens.AvPage())
        stored = self.session.record(ratings, plan)
        save_trial(self.store, plan, trajectory, stored, av, rt_safety, rt_av, started, ended,
                   shielded_steps=driver.shielded_steps)

    def _driver(self, plan: TrialPlan, live):
        if plan.trial_type == "human":
            from experiment.drives import find

            return live.RecordedDriver(find(self.drives, plan.drive).actions, label=plan.model)
        network = self.zoo.fixed() if plan.trial_type == "fixed" else self.zoo.for_theta(plan.theta)
        return live.ModelDriver(network, seed=plan.seed, shield=self.config.shield,
                                horizon=self.config.shield_horizon)

    def _close(self) -> None:
        if self.store is None:
            return
        empty = not self.store.rows and not self.store.meta.get("finished")
        self.store.close()
        if empty and self._created:  # quit before the first trial: leave nothing behind
            with contextlib.suppress(OSError):
                shutil.rmtree(self.store.folder)


def _linear_plan() -> TrialPlan:
    return TrialPlan(1, 1, 1, "adaptive", BASE_NAME, LINEAR, "left_to_right", "blue")


def save_trial(store, plan: TrialPlan, trajectory, ratings, av: int, rt_safety: float,
               rt_av: float, started: str, ended: str, shielded_steps: int = 0) -> None:
    """One trial's trajectory file and CSV row (the recording's end counts as a time-out);
    ``shielded_steps``: the steps on which the safety shield changed the car's action."""
    from experiment.raters import min_distance_px

    outcome = trajectory.outcome if trajectory.outcome in ("goal", "collision") else "timeout"
    car = [list(c) for c in trajectory.car]
    ped = [None if p is None else list(p) for p in trajectory.ped]
    row = trials.trial_row(
        store.participant, plan, ratings=ratings, rating_av=av, rt_safety_s=rt_safety,
        rt_av_s=rt_av, outcome=outcome, steps=trajectory.steps, started_at=started,
        ended_at=ended, min_distance_px=min_distance_px(car, ped))
    store.append_trial(row, {
        "car": car, "pedestrian": ped, "actions": list(trajectory.actions),
        "ped_moves": [list(m) for m in trajectory.ped_moves], "outcome": outcome,
        "end": trajectory.outcome, "steps": trajectory.steps, "trial": plan.trial,
        "model": plan.model, "direction": plan.direction, "colour": plan.colour,
        "pedestrian_control": "keyboard", "shielded_steps": int(shielded_steps),
    })


# ------------------------------------------------------------------------------ CLI


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--zoo", required=True, help="run folder, .safetensors or manifest")
    parser.add_argument("--participant", default=None,
                        help="participant ID (asked for in a dialog when not given)")
    parser.add_argument("--out", required=True, help="sessions folder (one folder each)")
    parser.add_argument("--seed", type=int, default=None,
                        help="session seed (default: random, or the stored one on resume)")
    add_design_arguments(parser)
    parser.add_argument("--window", default="640x480", help="window size WxH (640x480)")


def parse_window(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--window must be WxH, e.g. 1280x960, not {text!r}") from None
    if not (320 <= w <= 7680 and 240 <= h <= 4320):
        raise ValueError(f"--window {text} is outside 320x240 … 7680x4320")
    return w, h


def build(args: argparse.Namespace, **app_kw) -> App:
    """Check every input and open the session; ValueError (one line) for anything wrong."""
    from experiment.drives import DriveError, default_human_drives, load
    from experiment.prior import prior_source
    from experiment.simulate import zoo_preset
    from jaxcross.zoo import ZooError
    from jaxcross.zoo import load as load_zoo

    if args.participant is not None:
        participants.validate_participant(args.participant)
    window = parse_window(args.window)
    storage.check_root(args.out)
    try:
        zoo = load_zoo(args.zoo)
        drives = load(args.drives) if args.drives else default_human_drives()
    except (ZooError, DriveError) as e:
        raise ValueError(str(e)) from None
    seed = args.seed
    config = SessionConfig(**{
        **design_from_args(args), "preset": args.preset or zoo_preset(zoo),
        "seed": secrets.randbelow(2**31 - 1) if seed is None else seed})
    check_zoo(zoo, config)
    prior = prior_source(args.prior, config.selector, zoo.sha256)
    if not config.uses_human_drives:
        drives = []
    app = App(zoo=zoo, config=config, out=args.out, participant=args.participant,
              drives=drives, window=window, seed_given=args.seed is not None, prior=prior,
              **app_kw)
    if args.participant is not None:
        app.open_session(args.participant)
    return app


def main(args: argparse.Namespace, **app_kw) -> int:
    try:
        app = build(args, **app_kw)
    except (ValueError, storage.StorageError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return app.run()
