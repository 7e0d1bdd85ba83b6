"""The real-time loop: one env step per frame, a car policy, a pedestrian, the renderer.

:class:`LiveEpisode` is plain logic (no window, no clock): ``tick(keys_held)`` takes the set of
held pygame key codes, steps the jitted env once and returns ``(scene, done)``; its
:attr:`LiveEpisode.trajectory` is what an experiment saves. :func:`run_window` is the Pygame
side: a window, ``pygame.time.Clock().tick(fps)`` pacing (never sleeps), QUIT/ESC, drawing.

Car policies (``policy.action(features, mask, keys) -> action id, or None to end the episode``):

* :class:`ModelDriver` — a zoo ``QNetwork`` (numpy), ``"greedy"`` or the original's
  ``"softmax"`` sampling from its own seeded generator;
* :class:`RecordedDriver` — a recorded action list (a drive); the episode ends with outcome
  ``"end_of_drive"`` if the recording runs out first;
* :class:`KeyboardDriver` — the held keys (arrows/WASD), 3 px per key, combined into the
  diagonal actions via ``move_to_action``.

Pedestrian: ``"random"`` (the env's own pedestrian, its uniform draws from
``numpy.random.default_rng(seed)``, spawn from ``jax.random.key(seed)``), ``"keyboard"`` (spawned
at ``KEYBOARD_SPAWN``, 2 px per held key per axis, keys add up, clamped to the screen), a
scripted list of moves (a recorded keyboard pedestrian), or ``None`` (no pedestrian at all:
spawned and removed at once, so it is never drawn and never hit).

The env runs on the CPU (``JAX_PLATFORMS=cpu`` unless set): one tiny step per frame is faster
there than a round trip to an accelerator. Both step functions are jitted once at module level;
``EnvParams`` are traced, so every preset and θ shares the one compilation. :func:`warm_up`
compiles them before the first frame.
"""

from __future__ import annotations

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

from collections.abc import Callable, Iterable, Mapping, Sequence  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pygame  # noqa: E402

from jaxcross.core import env  # noqa: E402
from jaxcross.core.actions import NOOP, move_to_action  # noqa: E402
from jaxcross.core.dynamics import PED_DRAWS  # noqa: E402
from jaxcross.core.shield import ESCAPE_HORIZON, shield_mask  # noqa: E402
from jaxcross.core.types import DIRECTION_NAMES, PED_H, PED_W, SCREEN_H, SCREEN_W  # noqa: E402
from jaxcross.view.render import WORLD_SIZE, Renderer, Scene  # noqa: E402

CAR_SPEED = 3  # px per held key (the study's human drivers)
PED_SPEED = 2.0  # px per held key per axis (the study's keyboard pedestrian)
FPS = 60
OUTCOMES = ("goal", "collision", "timeout", "end_of_drive", "aborted")

_K = pygame
ARROWS = {_K.K_LEFT: (-1, 0), _K.K_RIGHT: (1, 0), _K.K_UP: (0, -1), _K.K_DOWN: (0, 1)}
WASD = {_K.K_a: (-1, 0), _K.K_d: (1, 0), _K.K_w: (0, -1), _K.K_s: (0, 1)}
IJKL = {_K.K_j: (-1, 0), _K.K_l: (1, 0), _K.K_i: (0, -1), _K.K_k: (0, 1)}
ARROWS_WASD = ARROWS | WASD

# Compiled once per process; EnvParams are traced, so presets and θ never recompile.
STEP_RANDOM = jax.jit(env.step_with_draws)
STEP_MOVED = jax.jit(env.step_with_pedestrian)
RESET = jax.jit(env.reset_to)
INITIAL = jax.jit(env.initial_state)
OBSERVE = jax.jit(env.observe)
SHIELD = jax.jit(shield_mask, static_argnames="horizon")


def warm_up(params) -> None:
    """Compile every jitted function the loop uses (call before opening the first frame)."""
    _, state = RESET(jax.random.key(0), params, np.int32(0))
    state = INITIAL(np.int32(0), np.asarray(env.KEYBOARD_SPAWN, np.float32), params)
    jax.block_until_ready(OBSERVE(state))
    draws = np.full(PED_DRAWS, 0.5, np.float32)
    jax.block_until_ready(STEP_RANDOM(state, np.int32(NOOP), draws, params))
    jax.block_until_ready(STEP_MOVED(state, np.int32(NOOP), np.zeros(2, np.float32), params))


def key_vector(keys_held: Iterable[int], key_map: Mapping[int, tuple[int, int]]) -> tuple[int, int]:
    """Sum of the unit vectors of the held keys of ``key_map`` (keys add up; opposites cancel)."""
    dx = dy = 0
    for k in keys_held:
        if k in key_map:
            dx, dy = dx + key_map[k][0], dy + key_map[k][1]
    return dx, dy


class KeyState:
    """Which keys are held, from the event stream (works with posted events and headless SDL)."""

    def __init__(self):
        self.held: set[int] = set()
        self.quit = False

    def handle(self, events: Iterable[pygame.event.Event]) -> list[pygame.event.Event]:
        """Update from events; returns the KEYDOWN events (for one-shot keys like SPACE)."""
        pressed = []
        for e in events:
            if e.type == pygame.QUIT:
                self.quit = True
            elif e.type == pygame.KEYDOWN:
                if e.key == pygame.K_ESCAPE:
                    self.quit = True
                self.held.add(e.key)
                pressed.append(e)
            elif e.type == pygame.KEYUP:
                self.held.discard(e.key)
        return pressed


# ----------------------------------------------------------------------------- car policies


class ModelDriver:
    """A zoo Q-network drives: greedy, or the original's softmax sampling (seeded); with
    ``shield``, among the actions the safety shield (``jaxcross.core.shield``) keeps, its
    escapes looking ``horizon`` steps ahead.
    ``shielded_steps`` counts the steps on which the shield changed the greedy choice (softmax:
    on which it narrowed the choice, since a sample has no unshielded twin)."""

    def __init__(self, network, mode: str = "greedy", seed: int = 0, label: str | None = None,
                 shield: bool = False, horizon: int = ESCAPE_HORIZON):
        if mode not in ("greedy", "softmax"):
            raise ValueError(f"mode must be 'greedy' or 'softmax', not {mode!r}")
        self.network, self.mode, self.shield = network, mode, bool(shield)
        self.horizon = int(horizon)
        self.rng = np.random.default_rng(seed)
        self.label = label or getattr(network, "name", "model")
        self.shielded_steps = 0

    def action(self, features, mask, keys) -> int:
        if not self.shield:
            return int(self.network.act(features, mask, mode=self.mode, rng=self.rng))
        clear = np.asarray(SHIELD(jnp.asarray(features, jnp.float32), jnp.asarray(mask, bool),
                                  horizon=self.horizon))
        action = int(self.network.act(features, clear, mode=self.mode, rng=self.rng))
        if self.mode == "softmax":
            self.shielded_steps += int(not np.array_equal(clear, np.asarray(mask, bool)))
        else:
            self.shielded_steps += int(action != int(self.network.act(features, mask)))
        return action


class RecordedDriver:
    """Plays back a recorded action list; None (episode over) once it runs out. A recording is
    never shielded."""

    shielded_steps = 0

    def __init__(self, actions: Sequence[int], label: str = "recorded drive"):
        self.actions = [int(a) for a in actions]
        self.label = label
        self._t = 0

    def action(self, features, mask, keys) -> int | None:
        if self._t >= len(self.actions):
            return None
        self._t += 1
        return self.actions[self._t - 1]


class KeyboardDriver:
    """The held keys drive: 3 px per held key, keys combine into the diagonal actions."""

    def __init__(self, key_map: Mapping[int, tuple[int, int]] = ARROWS_WASD, label="keyboard"):
        self.key_map, self.label = key_map, label

    def action(self, features, mask, keys) -> int:
        dx, dy = key_vector(keys, self.key_map)
        return move_to_action(int(np.sign(dx)), int(np.sign(dy)), CAR_SPEED)


# ----------------------------------------------------------------------------- the episode


@dataclass
class Trajectory:
    """What one live episode did: enough to save, analyse and replay it."""

    direction: str
    colour: str
    pedestrian: str
    seed: int
    car: list[tuple[int, int]] = field(default_factory=list)  # top-lefts, steps + 1 entries
    ped: list[tuple[float, float] | None] = field(default_factory=list)  # None once gone
    actions: list[int] = field(default_factory=list)  # the actions the env executed
    ped_moves: list[tuple[float, float]] = field(default_factory=list)  # keyboard pedestrian
    rewards: list[float] = field(default_factory=list)
    outcome: str | None = None  # one of OUTCOMES once done
    steps: int = 0

    def to_json(self) -> dict:
        return {
            "direction": self.direction, "colour": self.colour, "pedestrian": self.pedestrian,
            "seed": self.seed, "outcome": self.outcome, "steps": self.steps,
            "actions": self.actions, "car": [list(c) for c in self.car],
            "ped": [None if p is None else list(p) for p in self.ped],
            "rewards": self.rewards,
        }


def _direction_id(direction) -> int:
    if isinstance(direction, str):
        return DIRECTION_NAMES.index(direction)
    if direction not in (0, 1):
        raise ValueError(f"direction must be 0, 1 or a name in {DIRECTION_NAMES}")
    return int(direction)


class LiveEpisode:
    """One episode, stepped one frame at a time: ``scene, done = episode.tick(keys_held)``.

    ``ped_control``: "random", "keyboard", a sequence of (dx, dy) moves (a scripted pedestrian:
    clamped like the keyboard one; it stands still once the script runs out) or None (none).
    ``overlay``: a mapping of labels (model, theta) to show the researcher overlay, or None.
    """

    def __init__(self, params, car_policy, ped_control="random", colour: str = "blue",
                 direction=0, seed: int = 0, *, ped_keys=ARROWS_WASD, overlay=None):
        self.params, self.policy, self.colour = params, car_policy, colour
        self.direction = _direction_id(direction)
        self.seed = int(seed)
        self.ped_keys = ped_keys
        self.overlay = overlay
        if isinstance(ped_control, str) and ped_control not in ("random", "keyboard"):
            raise ValueError(f"pedestrian must be 'random', 'keyboard', moves or None, "
                             f"not {ped_control!r}")
        self._script = None
        if ped_control is None or isinstance(ped_control, str):
            self.ped_control = ped_control
        else:
            self.ped_control, self._script = "scripted", [tuple(m) for m in ped_control]
        self._draws = np.random.default_rng(self.seed)
        direction_arr = np.int32(self.direction)
        if self.ped_control == "random":
            _, self._state = RESET(jax.random.key(self.seed), params, direction_arr)
        else:
            spawn = np.asarray(env.KEYBOARD_SPAWN, np.float32)
            self._state = INITIAL(direction_arr, spawn, params)
            if self.ped_control is None:
                self._state = self._state.replace(ped_present=jnp.array(False))
        features, mask = jax.device_get(tuple(OBSERVE(self._state)))
        self._features, self._mask = np.asarray(features), np.asarray(mask)
        self._time_limit = int(np.asarray(params.time_limit)[self.direction])
        self.done = False
        self.t = 0
        self._ped_velocity = (0.0, -PED_SPEED) if self.ped_control == "random" else (0.0, 0.0)
        self._terms = (0.0, 0.0, 0.0, 0.0)
        self.trajectory = Trajectory(
            DIRECTION_NAMES[self.direction], colour, str(self.ped_control), self.seed
        )
        self._record_position()

    # -- state as the screen shows it
    def _car(self) -> tuple[int, int]:
        return int(self._features[0]), int(self._features[1])

    def _ped(self) -> tuple[float, float] | None:
        if self._features[10] <= 0:  # the observation's pedestrian block is zeros once gone
            return None
        return float(self._features[8]), float(self._features[9])

    def _record_position(self) -> None:
        self.trajectory.car.append(self._car())
        self.trajectory.ped.append(self._ped())

    def scene(self) -> Scene:
        """What the screen shows now."""
        cx, cy = self._car()
        ped = self._ped()
        return Scene(
            car_rect=(cx, cy, 60, 30), direction=self.direction, colour=self.colour,
            ped_rect=None if ped is None else (ped[0], ped[1], PED_W, PED_H),
            ped_velocity=self._ped_velocity, frame=self.t, overlay=self._overlay_lines(),
        )

    def _overlay_lines(self) -> tuple[str, ...]:
        if self.overlay is None:
            return ()
        reward, speed, position, steering = self._terms
        lines = [f"step {self.t}/{self._time_limit}  {DIRECTION_NAMES[self.direction]}"]
        lines += [f"{k} {v}" for k, v in self.overlay.items()]
        lines.append(f"reward {reward:+.3f}  speed {speed:+.3f}  position {position:+.3f}  "
                     f"steering {steering:+.3f}")
        if self.trajectory.outcome:
            lines.append(f"outcome: {self.trajectory.outcome}")
        return tuple(lines)

    # -- one frame
    def _ped_move(self, keys_held) -> np.ndarray:
        if self.ped_control == "keyboard":
            dx, dy = key_vector(keys_held, self.ped_keys)
            want = (PED_SPEED * dx, PED_SPEED * dy)
        elif self.ped_control == "scripted" and self.t < len(self._script):
            want = self._script[self.t]
        else:
            want = (0.0, 0.0)
        x, y = (float(v) for v in np.asarray(self._state.ped))
        nx = min(max(x + want[0], 0.0), float(SCREEN_W - PED_W))  # clamp: stays on screen
        ny = min(max(y + want[1], 0.0), float(SCREEN_H - PED_H))
        return np.array([nx - x, ny - y], np.float32)

    def tick(self, keys_held: Iterable[int] = ()) -> tuple[Scene, bool]:
        """Advance one env step (unless done); returns the scene to draw and whether it ended."""
        if self.done:
            return self.scene(), True
        keys_held = frozenset(keys_held)
        action = self.policy.action(self._features, self._mask, keys_held)
        if action is None:
            return self._finish("end_of_drive")
        action = np.int32(action)
        if self.ped_control == "random":
            draw = self._draws.random(PED_DRAWS, np.float32)
            out = STEP_RANDOM(self._state, action, draw, self.params)
            moved = None
        else:
            moved = self._ped_move(keys_held)
            out = STEP_MOVED(self._state, action, moved, self.params)
        obs, self._state, reward, terminated, truncated, info = out
        before = self._ped()
        host = jax.device_get((obs.features, obs.action_mask, reward, terminated, truncated,
                               info["goal"], info["collision"], info["action"],
                               info["speed_term"], info["position_term"],
                               info["steering_term"]))
        features, mask, reward, term, trunc, goal, collision, taken, *terms = host
        self._features, self._mask = np.asarray(features), np.asarray(mask)
        self.t += 1
        self._terms = (float(reward), *(float(v) for v in terms))
        after = self._ped()
        if before is not None and after is not None:
            v = (after[0] - before[0], after[1] - before[1])
            if v != (0.0, 0.0) or self.ped_control != "random":  # keyboard: still = standing
                self._ped_velocity = v
        tr = self.trajectory
        tr.actions.append(int(taken))
        tr.rewards.append(float(reward))
        if moved is not None:
            tr.ped_moves.append((float(moved[0]), float(moved[1])))
        tr.steps = self.t
        self._record_position()
        if term or trunc:
            outcome = "collision" if collision else "goal" if goal else "timeout"
            return self._finish(outcome)
        return self.scene(), False

    def _finish(self, outcome: str) -> tuple[Scene, bool]:
        self.done = True
        self.trajectory.outcome = outcome
        return self.scene(), True


# ----------------------------------------------------------------------------- the window


def open_window(scaled: bool = False, caption: str = "jaxcross") -> pygame.Surface:
    """A 640x480 window; ``scaled`` lets SDL scale it up to fit the desktop (pygame.SCALED)."""
    pygame.display.init()
    pygame.display.set_caption(caption)
    return pygame.display.set_mode(WORLD_SIZE, pygame.SCALED if scaled else 0)


def run_window(episodes: Iterable[LiveEpisode | Callable[[], LiveEpisode]], *, fps: int = FPS,
               scaled: bool = False, hold_frames: int = 30, renderer: Renderer | None = None,
               on_done: Callable[[LiveEpisode], None] | None = None,
               max_frames: int | None = None) -> list[Trajectory]:
    """Play episodes one after another in a window at ``fps``; QUIT or ESC stops early.

    Items may be episodes or zero-argument factories (built just before they play, so a
    factory can use what the researcher did in the previous one). Each finished episode's
    last frame is held ``hold_frames`` frames. An episode cut short by QUIT/ESC is recorded with
    outcome "aborted". ``on_done(episode)`` runs after each episode (e.g. to save it).
    ``max_frames`` bounds the whole run (for tests). Returns the trajectories.
    """
    window = open_window(scaled)
    renderer = renderer or Renderer()
    clock, keys = pygame.time.Clock(), KeyState()
    done_list: list[Trajectory] = []
    frames = 0
    try:
        for item in episodes:
            episode = item() if callable(item) else item
            scene, done, held_for = episode.scene(), False, 0
            while not keys.quit and held_for <= hold_frames:
                keys.handle(pygame.event.get())
                if keys.quit:
                    break
                if not done:
                    scene, done = episode.tick(keys.held)
                else:
                    held_for += 1
                renderer.draw(window, scene)
                pygame.display.flip()
                clock.tick(fps)
                frames += 1
                if max_frames is not None and frames >= max_frames:
                    keys.quit = True
            if not episode.done:
                episode._finish("aborted")
            done_list.append(episode.trajectory)
            if on_done is not None:
                on_done(episode)
            if keys.quit:
                break
    finally:
        pygame.display.quit()
    return done_list
