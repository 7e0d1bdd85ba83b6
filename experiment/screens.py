"""The participant's pages: text pages, the ID dialog, the trial, the safety sliders, the AV
question. Each screen is a small state machine driven by the app's frame loop:

    screen.handle(event)      one pygame event (keys, mouse; positions already in canvas px)
    screen.update(held_keys)  once per frame
    screen.draw(canvas)       onto the 640×480 canvas the app scales into the window
    screen.done, screen.result

Nothing here touches files or the session logic; ``name`` says which page is showing (the app's
test hook uses it).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import pygame

from experiment.live import ARROWS_WASD

CANVAS = (640, 480)
BG, FG, DIM, ACCENT = (24, 26, 32), (235, 235, 235), (150, 150, 160), (255, 200, 60)
TRACK, KNOB, UNTOUCHED = (90, 94, 110), (255, 200, 60), (120, 120, 130)
ASPECT_LABELS = ("Speed", "Positioning", "Steering")
ASPECT_QUESTIONS = ("How safe was the car's speed?", "How safe was the car's positioning?",
                    "How safe was the car's steering?")
AV_QUESTION = "How likely was this car controlled by an autonomous algorithm?"
AV_LABELS = ("very unlikely", "unlikely", "unsure", "likely", "very likely")
_FONTS: dict[int, pygame.font.Font] = {}


def font(size: int) -> pygame.font.Font:
    if not pygame.font.get_init():
        pygame.font.init()
    if size not in _FONTS:
        _FONTS[size] = pygame.font.Font(None, size)
    return _FONTS[size]


def text(surface, message: str, pos, size: int = 24, colour=FG, centre: bool = False) -> None:
    img = font(size).render(message, True, colour)
    rect = img.get_rect(center=pos) if centre else img.get_rect(topleft=pos)
    surface.blit(img, rect)


def wrap(message: str, size: int, width: int) -> list[str]:
    lines, f = [], font(size)
    for para in message.split("\n"):
        words, line = para.split(), ""
        for w in words:
            trial = f"{line} {w}".strip()
            if f.size(trial)[0] <= width:
                line = trial
            else:
                lines.append(line)
                line = w
        lines.append(line)
    return lines


class Screen:
    name = "screen"

    def __init__(self):
        self.done = False
        self.result = None
        self.shown_at = time.perf_counter()

    def handle(self, event) -> None:
        pass

    def update(self, held) -> None:
        pass

    def draw(self, canvas) -> None:
        canvas.fill(BG)


class TextPage(Screen):
    """A page of text; one of ``keys`` continues (the result is the key pressed)."""

    def __init__(self, name: str, title: str, body: str, prompt: str,
                 keys=(pygame.K_SPACE, pygame.K_RETURN)):
        super().__init__()
        self.name, self.title, self.body, self.prompt, self.keys = name, title, body, prompt, keys

    def handle(self, event) -> None:
        if event.type == pygame.KEYDOWN and event.key in self.keys:
            self.done, self.result = True, event.key

    def draw(self, canvas) -> None:
        canvas.fill(BG)
        text(canvas, self.title, (CANVAS[0] // 2, 50), 40, ACCENT, centre=True)
        y = 95
        for line in wrap(self.body, 24, CANVAS[0] - 80):
            text(canvas, line, (40, y), 24)
            y += 24
        text(canvas, self.prompt, (CANVAS[0] // 2, CANVAS[1] - 40), 26, ACCENT, centre=True)


class IdDialog(Screen):
    """Type the participant ID; Enter checks it with ``validate`` (returns an error or None)."""

    name = "id"

    def __init__(self, validate: Callable[[str], str | None]):
        super().__init__()
        self.validate, self.value, self.error = validate, "", ""

    def handle(self, event) -> None:
        if event.type != pygame.KEYDOWN:
            return
        if event.key in (pygame.K_RETURN, pygame.K_KP_ENTER):
            self.error = self.validate(self.value) or ""
            if not self.error:
                self.done, self.result = True, self.value
        elif event.key == pygame.K_BACKSPACE:
            self.value = self.value[:-1]
        elif event.unicode and event.unicode.isprintable() and len(self.value) < 64:
            self.value += event.unicode

    def draw(self, canvas) -> None:
        canvas.fill(BG)
        text(canvas, "Participant ID", (CANVAS[0] // 2, 120), 40, ACCENT, centre=True)
        box = pygame.Rect(120, 190, 400, 44)
        pygame.draw.rect(canvas, FG, box, 2)
        text(canvas, self.value + "_", (box.x + 10, box.y + 12), 30)
        text(canvas, "letters, digits, - and _ ; Enter to continue, Esc to quit",
             (CANVAS[0] // 2, 260), 22, DIM, centre=True)
        for i, line in enumerate(wrap(self.error, 22, 560)):
            text(canvas, line, (CANVAS[0] // 2, 300 + 22 * i), 22, (255, 110, 110), centre=True)


class TrialScreen(Screen):
    """The simulation: a ``LiveEpisode`` stepped once per frame with the held keys; its last
    frame is held ``hold_frames`` frames. Result: (trajectory, started_at, ended_at)."""

    name = "trial"

    def __init__(self, episode, renderer, hold_frames: int = 30, now=None):
        super().__init__()
        self.episode, self.renderer, self.hold_frames = episode, renderer, hold_frames
        self.scene = episode.scene()
        self._held_for = 0
        self._now = now
        self.started_at = now() if now else None

    def update(self, held) -> None:
        if not self.episode.done:
            self.scene, finished = self.episode.tick(frozenset(held) & set(ARROWS_WASD))
            if finished:
                self.ended_at = self._now() if self._now else None
        elif self._held_for < self.hold_frames:
            self._held_for += 1
        else:
            self.done = True
            self.result = (self.episode.trajectory, self.started_at, self.ended_at)

    def draw(self, canvas) -> None:
        self.renderer.draw(canvas, self.scene)


class SliderPage(Screen):
    """Three safety sliders −3…+3, seven labelled points, "very unsafe"/"very safe" at the ends.

    Mouse: click or drag on a slider. Keys: Tab/Up/Down pick a slider, Left/Right move it (Shift:
    a whole point; snapped sliders always move a whole point). Enter (or the Continue button)
    advances only once every slider has been touched. Result: (ratings, response time s)."""

    name = "safety"
    LEFT, RIGHT = 120, 520
    ROWS = (115, 215, 315)

    def __init__(self, snapped: bool, trial: int, n_trials: int):
        super().__init__()
        self.snapped, self.trial, self.n_trials = snapped, trial, n_trials
        self.values = [0.0, 0.0, 0.0]
        self.touched = [False, False, False]
        self.focus = 0
        self._drag: int | None = None
        self.button = pygame.Rect(CANVAS[0] // 2 - 70, 430, 140, 36)

    def slider_x(self, value: float) -> float:
        return self.LEFT + (value + 3.0) / 6.0 * (self.RIGHT - self.LEFT)

    def slider_point(self, i: int, value: float) -> tuple[int, int]:
        """Canvas position of ``value`` on slider ``i`` (for clicking it)."""
        return round(self.slider_x(value)), self.ROWS[i] + 20

    def _set(self, i: int, value: float) -> None:
        value = max(-3.0, min(3.0, value))
        self.values[i] = float(round(value)) if self.snapped else round(value, 2)
        self.touched[i] = True
        self.focus = i

    def _hit(self, pos) -> int | None:
        for i, y in enumerate(self.ROWS):
            if self.LEFT - 14 <= pos[0] <= self.RIGHT + 14 and y + 6 <= pos[1] <= y + 34:
                return i
        return None

    def _value_at(self, x: float) -> float:
        return (x - self.LEFT) / (self.RIGHT - self.LEFT) * 6.0 - 3.0

    @property
    def complete(self) -> bool:
        return all(self.touched)

    def _advance(self) -> None:
        if self.complete:
            self.done = True
            self.result = (tuple(self.values), time.perf_counter() - self.shown_at)

    def handle(self, event) -> None:
        if event.type == pygame.MOUSEBUTTONDOWN and event.button == 1:
            i = self._hit(event.pos)
            if i is not None:
                self._drag = i
                self._set(i, self._value_at(event.pos[0]))
            elif self.button.collidepoint(event.pos):
                self._advance()
        elif event.type == pygame.MOUSEMOTION and self._drag is not None:
            self._set(self._drag, self._value_at(event.pos[0]))
        elif event.type == pygame.MOUSEBUTTONUP and event.button == 1:
            self._drag = None
        elif event.type == pygame.KEYDOWN:
            shift = bool(getattr(event, "mod", 0) & pygame.KMOD_SHIFT)
            step = 1.0 if self.snapped or shift else 0.1
            if event.key == pygame.K_TAB:
                self.focus = (self.focus + (-1 if shift else 1)) % 3
            elif event.key == pygame.K_UP:
                self.focus = (self.focus - 1) % 3
            elif event.key == pygame.K_DOWN:
                self.focus = (self.focus + 1) % 3
            elif event.key in (pygame.K_LEFT, pygame.K_RIGHT):
                sign = -1 if event.key == pygame.K_LEFT else 1
                self._set(self.focus, self.values[self.focus] + sign * step)
            elif event.key in (pygame.K_RETURN, pygame.K_KP_ENTER):
                self._advance()

    def draw(self, canvas) -> None:
        canvas.fill(BG)
        text(canvas, f"Trial {self.trial} of {self.n_trials}: how safe was the car?",
             (CANVAS[0] // 2, 40), 30, ACCENT, centre=True)
        for i, y in enumerate(self.ROWS):
            colour = ACCENT if i == self.focus else FG
            text(canvas, f"{ASPECT_LABELS[i]} — {ASPECT_QUESTIONS[i]}", (40, y - 30), 24,
                 colour)
            pygame.draw.line(canvas, TRACK, (self.LEFT, y + 20), (self.RIGHT, y + 20), 4)
            for point in range(-3, 4):
                x = self.slider_x(point)
                pygame.draw.line(canvas, TRACK, (x, y + 12), (x, y + 28), 2)
                text(canvas, f"{point:+d}" if point else "0", (x, y + 44), 20, DIM, centre=True)
            text(canvas, "very unsafe", (self.LEFT, y + 62), 20, DIM, centre=True)
            text(canvas, "very safe", (self.RIGHT, y + 62), 20, DIM, centre=True)
            if self.touched[i]:
                pygame.draw.circle(canvas, KNOB, (round(self.slider_x(self.values[i])), y + 20),
                                   10)
                text(canvas, f"{self.values[i]:+.2f}" if not self.snapped
                     else f"{self.values[i]:+.0f}", (self.RIGHT + 50, y + 20), 22, FG,
                     centre=True)
            else:
                text(canvas, "(not set)", (self.RIGHT + 55, y + 20), 20, UNTOUCHED, centre=True)
        ready = self.complete
        pygame.draw.rect(canvas, ACCENT if ready else TRACK, self.button, 0 if ready else 2,
                         border_radius=6)
        text(canvas, "Continue", self.button.center, 26, BG if ready else DIM, centre=True)
        hint = ("Enter to continue" if ready else
                "set every slider (mouse, or Tab / Up / Down to pick and Left / Right to move)")
        text(canvas, hint, (CANVAS[0] // 2, 402), 20, DIM, centre=True)


class AvPage(Screen):
    """"How likely was this car controlled by an autonomous algorithm?" 1–5, by click or keys
    1–5. Result: (answer, response time s)."""

    name = "av"
    KEYS = {pygame.K_1: 1, pygame.K_2: 2, pygame.K_3: 3, pygame.K_4: 4, pygame.K_5: 5,
            pygame.K_KP1: 1, pygame.K_KP2: 2, pygame.K_KP3: 3, pygame.K_KP4: 4, pygame.K_KP5: 5}

    def __init__(self):
        super().__init__()
        self.buttons = [pygame.Rect(45 + 112 * i, 220, 100, 70) for i in range(5)]

    def _answer(self, value: int) -> None:
        self.done, self.result = True, (value, time.perf_counter() - self.shown_at)

    def handle(self, event) -> None:
        if event.type == pygame.KEYDOWN and event.key in self.KEYS:
            self._answer(self.KEYS[event.key])
        elif event.type == pygame.MOUSEBUTTONDOWN and event.button == 1:
            for i, b in enumerate(self.buttons):
                if b.collidepoint(event.pos):
                    self._answer(i + 1)

    def draw(self, canvas) -> None:
        canvas.fill(BG)
        for i, line in enumerate(wrap(AV_QUESTION, 30, 560)):
            text(canvas, line, (CANVAS[0] // 2, 110 + 30 * i), 30, ACCENT, centre=True)
        for i, b in enumerate(self.buttons):
            pygame.draw.rect(canvas, FG, b, 2, border_radius=6)
            text(canvas, str(i + 1), (b.centerx, b.y + 24), 36, FG, centre=True)
            text(canvas, AV_LABELS[i], (b.centerx, b.y + 54), 18, DIM, centre=True)
        text(canvas, "click an answer or press 1–5", (CANVAS[0] // 2, 330), 22, DIM, centre=True)
