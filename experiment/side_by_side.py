"""Two models side by side (``replay --compare``): ``PairEpisode`` steps two live episodes of
the same seed, direction and colour together, ``PairRenderer`` draws each panel with the
single-model renderer under a label strip with its status."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STRIP_H = 24  # the label strip above the two panels
STRIP_RGB = (22, 24, 28)  # strip background, also the 1 px frame around each panel
LABEL_RGB = (240, 240, 240)
DIVIDER_RGB = (60, 62, 68)
STATUS_RGB = {"goal": (110, 220, 120), "collision": (255, 96, 88), "timeout": (240, 190, 60),
              "end_of_drive": (170, 170, 176), "aborted": (170, 170, 176), None: (170, 170, 176)}
OUTCOME_TEXT = {"goal": "goal", "collision": "collision", "timeout": "time-out",
                "end_of_drive": "end of drive", "aborted": "aborted"}


def panel_label(info) -> str:
    return info.name if info.theta is None else f"{info.name}  \u03b8={info.theta}"


def status_text(trajectory, t: int) -> str:
    """A panel's status: its step while it runs, ``"<outcome> at step n"`` once it ended."""
    if trajectory.outcome is None:
        return f"step {t}"
    return f"{OUTCOME_TEXT.get(trajectory.outcome, trajectory.outcome)} at step {trajectory.steps}"


@dataclass(frozen=True)
class PairScene:
    """What a side-by-side frame shows: two scenes, their labels and statuses."""

    scenes: tuple  # two jaxcross.view.render.Scene
    labels: tuple[str, str]
    statuses: tuple[str, str]
    outcomes: tuple[str | None, str | None]


class PairEpisode:
    """Two LiveEpisodes of the same seed, direction and colour stepped together; quacks like a
    LiveEpisode (``scene``, ``tick``, ``t``, ``done``, ``trajectory``), so the single-model GIF
    writer and ``live.run_window`` play it unchanged. A finished side stops stepping (its scene
    stays its last) while the other plays on; ``t`` counts the pair's steps, the longer side's."""

    def __init__(self, left, right, labels=("A", "B")):
        self.sides = (left, right)
        self.labels = tuple(labels)

    @property
    def t(self) -> int:
        return max(e.t for e in self.sides)

    @property
    def done(self) -> bool:
        return all(e.done for e in self.sides)

    @property
    def trajectory(self) -> tuple:
        return tuple(e.trajectory for e in self.sides)

    def scene(self) -> PairScene:
        return PairScene(tuple(e.scene() for e in self.sides), self.labels,
                         tuple(status_text(e.trajectory, e.t) for e in self.sides),
                         tuple(e.trajectory.outcome for e in self.sides))

    def tick(self, keys_held=()) -> tuple[PairScene, bool]:
        keys_held = frozenset(keys_held)
        for e in self.sides:
            if not e.done:
                e.tick(keys_held)  # the same keys: a keyboard pedestrian walks both panels
        return self.scene(), self.done

    def _finish(self, outcome: str):
        for e in self.sides:
            if not e.done:
                e._finish(outcome)
        return self.scene(), True


class PairRenderer:
    """Draws a :class:`PairScene`: each panel with the single-model :class:`Renderer` (so the
    panels are exactly what one replay shows), framed by 1 px, side by side under a label strip.

    Offers what ``live.run_window`` and :func:`save_gif` use of a Renderer: ``draw(window,
    scene)`` (re-opens the window at :attr:`size` if it is not that size yet), ``to_array``,
    ``size``; and for the GIF writer the colours its palette must hold exactly and the pixel
    (in the strip) to nudge when two frames are equal."""

    def __init__(self, renderer=None, scaled: bool = False):
        import pygame

        from jaxcross.view.render import WORLD_SIZE, Renderer

        self.renderer = renderer or Renderer()
        self.world = WORLD_SIZE
        self.size = (2 * WORLD_SIZE[0], WORLD_SIZE[1] + STRIP_H)
        self.scaled = scaled
        self.nudge_pixel = (0, -1)  # top right: in the strip, never in a panel
        text = [LABEL_RGB, *dict.fromkeys(STATUS_RGB.values())]
        half = [tuple((a + b) // 2 for a, b in zip(c, STRIP_RGB, strict=True)) for c in text]
        self.palette_extra = [STRIP_RGB, DIVIDER_RGB, *text, *half]
        self._frame = pygame.Surface(self.size)
        self._panel = pygame.Surface(WORLD_SIZE)
        self._font = None

    def _window(self, surface):
        import pygame

        if surface.get_size() == self.size or surface is not pygame.display.get_surface():
            return surface
        try:  # live.run_window opened a one-panel window: make it two panels wide
            return pygame.display.set_mode(self.size, pygame.SCALED if self.scaled else 0)
        except pygame.error:  # SCALED cannot always re-create its renderer
            return pygame.display.set_mode(self.size)

    def draw(self, surface, scene: PairScene) -> None:
        import pygame

        surface = self._window(surface)
        if surface.get_size() != self.size:
            raise ValueError(f"draw needs a {self.size} surface, got {surface.get_size()}")
        if self._font is None:
            if not pygame.font.get_init():
                pygame.font.init()
            self._font = pygame.font.Font(None, 22)
        w, h = self.world
        surface.fill(STRIP_RGB, (0, 0, self.size[0], STRIP_H))
        for i, (panel, label, status, outcome) in enumerate(
                zip(scene.scenes, scene.labels, scene.statuses, scene.outcomes, strict=True)):
            x = i * w
            self.renderer.draw(self._panel, panel)
            surface.blit(self._panel, (x, STRIP_H))
            pygame.draw.rect(surface, STRIP_RGB, (x, STRIP_H, w, h), 1)
            top = (STRIP_H - self._font.get_height()) // 2 + 1
            surface.blit(self._font.render(label, True, LABEL_RGB, STRIP_RGB), (x + 8, top))
            text = self._font.render(status, True, STATUS_RGB.get(outcome, LABEL_RGB),
                                     STRIP_RGB)
            surface.blit(text, (x + w - 8 - text.get_width(), top))
        surface.fill(DIVIDER_RGB, (w - 1, 0, 2, STRIP_H))  # divider between the labels

    def to_array(self, scene: PairScene) -> np.ndarray:
        import pygame

        self.draw(self._frame, scene)
        data = bytearray(pygame.image.tobytes(self._frame, "RGB"))
        return np.frombuffer(data, np.uint8).reshape(self.size[1], self.size[0], 3)
