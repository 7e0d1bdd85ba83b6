"""Participant-facing drawing of the crossing world: plain data in, one 640x480 frame out.

This module knows Pygame and numpy only (never jax or jaxcross), so any state source can feed it a
:class:`Scene`. Everything is drawn from our own shapes at start-up and cached: a textured
background (grass, asphalt road with kerbs and a dashed centre line, paved footpath with a zebra
crossing where it crosses the road), one car sprite per (colour, direction) and the pedestrian's
walking frames for 16 headings. :meth:`Renderer.draw` then only blits, well under 1 ms a frame.

Alignment with the environment is exact by construction: a sprite is a Surface of exactly its
rect's size (car 60x30, pedestrian 16x25) blitted at the rect's top-left, so nothing it draws can
land outside the rect. Float rect positions are rounded to whole pixels *half away from zero*
(:func:`pixel_rect`); the sprite covers the rounded rect, at most half a pixel off the float one.

Colours: the eight car body colours are kept away from every colour of the scenery and the
pedestrian (no white, silver, yellow or vivid green in the scenery), so a test can find the car by
colour alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pygame

WORLD_SIZE = (640, 480)
ROAD_RECT = (0, 192, 640, 96)
FOOTPATH_RECT = (288, 0, 64, 480)
CAR_SIZE = (60, 30)
PED_SIZE = (16, 25)

CAR_COLOURS = ("blue", "silver", "white", "red", "yellow", "green", "brown", "orange")
CAR_RGB: dict[str, tuple[int, int, int]] = {
    "blue": (28, 78, 196),
    "silver": (178, 192, 212),
    "white": (250, 250, 250),
    "red": (196, 28, 36),
    "yellow": (240, 196, 24),
    "green": (28, 168, 88),
    "brown": (118, 70, 38),
    "orange": (238, 118, 20),
}
HEADLIGHT_RGB = (255, 244, 190)
OVERLAY_ORIGIN = (6, 6)

_SS = 4  # supersampling factor for sprites: drawn 4x large, smooth-scaled down (antialiasing)
_HEADINGS = 16  # pedestrian facing is quantised to 16 directions
_WALK_FRAMES = 8  # frames of one walking cycle (two steps)
_FRAMES_PER_POSE = 3  # scene frames each walking pose is shown
_SEED = 20240611  # fixed: the background texture is identical on every run


@dataclass(frozen=True)
class Scene:
    """Everything one frame shows, in screen pixels (x right, y down, rects (left, top, w, h))."""

    car_rect: tuple[float, float, float, float]
    direction: int  # 0: drives left->right (faces right); 1: right->left (faces left)
    colour: str  # one of CAR_COLOURS
    ped_rect: tuple[float, float, float, float] | None  # None (or zero size) once gone
    ped_velocity: tuple[float, float] = (0.0, -2.0)  # last pedestrian move: facing + animation
    frame: int = 0  # frame counter, drives the walking animation
    overlay: tuple[str, ...] = ()  # researcher overlay lines; empty draws no overlay

    def __post_init__(self):
        if self.colour not in CAR_RGB:
            raise ValueError(f"unknown car colour {self.colour!r}; expected one of {CAR_COLOURS}")
        if self.direction not in (0, 1):
            raise ValueError(f"direction must be 0 or 1, got {self.direction!r}")


def _round_half_away(x: float) -> int:
    return int(math.copysign(math.floor(abs(x) + 0.5), x))


def pixel_rect(rect) -> tuple[int, int, int, int]:
    """The whole-pixel rect a sprite covers: every number rounded half away from zero."""
    return tuple(_round_half_away(float(v)) for v in rect)


# ----------------------------------------------------------------------------- background


def _smooth_noise(rng, shape, cell):
    """Value noise: a coarse random grid (one value per `cell` px) bilinearly upsampled."""
    h, w = shape
    gh, gw = h // cell + 2, w // cell + 2
    grid = rng.standard_normal((gh, gw)).astype(np.float32)
    ys, xs = np.arange(h) / cell, np.arange(w) / cell
    y0, x0 = ys.astype(int), xs.astype(int)
    fy, fx = (ys - y0)[:, None], (xs - x0)[None, :]
    fy, fx = fy * fy * (3 - 2 * fy), fx * fx * (3 - 2 * fx)  # smoothstep: no visible grid
    a, b = grid[y0][:, x0], grid[y0][:, x0 + 1]
    c, d = grid[y0 + 1][:, x0], grid[y0 + 1][:, x0 + 1]
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


def _background_array(rng) -> np.ndarray:
    """The static world as an (H, W, 3) uint8 image."""
    w, h = WORLD_SIZE
    _, ry, _, rh = ROAD_RECT
    fx0, _, fw, _ = FOOTPATH_RECT
    fx1 = fx0 + fw
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.empty((h, w, 3), np.float32)

    # Grass: two scales of soft blotches, a touch of hue shift, per-pixel blades.
    big, mid = _smooth_noise(rng, (h, w), 48), _smooth_noise(rng, (h, w), 9)
    fine = rng.standard_normal((h, w)).astype(np.float32)
    shade = 7 * big + 4 * mid + 5 * fine
    img[..., 0] = 78 + 0.6 * shade + 5 * big
    img[..., 1] = 126 + shade
    img[..., 2] = 52 + 0.4 * shade

    # Asphalt: grey with coarse patches, fine grain, sparse lighter aggregate, darker wheel tracks.
    road = (yy >= ry) & (yy < ry + rh)
    grain = 4 * _smooth_noise(rng, (h, w), 24) + 6 * rng.standard_normal((h, w))
    grain += 18 * (rng.random((h, w)) < 0.015)
    lane_y = ((yy - ry) % (rh // 2)).astype(np.float32)  # position within a lane, 0..47
    tracks = -5 * (np.exp(-((lane_y - 14) / 4) ** 2) + np.exp(-((lane_y - 34) / 4) ** 2))
    asphalt = 74 + grain + tracks
    for ch, tint in enumerate((0, 2, 6)):
        img[..., ch] = np.where(road, asphalt + tint, img[..., ch])

    # Paving slabs (16x16, each its own tint) on the footpath away from the road.
    path = (xx >= fx0) & (xx < fx1) & ~road
    slab_tint = rng.normal(0, 4, (h // 16 + 1, w // 16 + 1))[yy // 16, xx // 16]
    joint = ((xx - fx0) % 16 == 0) | (yy % 16 == 0)
    paving = 166 + slab_tint + 3 * rng.standard_normal((h, w)) - 30 * joint
    for ch, tint in enumerate((6, 0, -10)):
        img[..., ch] = np.where(path, paving + tint, img[..., ch])
    edging = path & ((xx - fx0 < 2) | (fx1 - 1 - xx < 2))  # concrete edging against the grass
    img[edging] = (142, 140, 134)

    # Buff tactile paving (blister dots) on the footpath just before each kerb.
    for t0 in (ry - 20, ry + rh):
        tactile = (xx >= fx0 + 4) & (xx < fx1 - 4) & (yy >= t0) & (yy < t0 + 20)
        dots = ((xx - fx0) % 5 < 2) & ((yy - t0) % 5 < 2)
        img[tactile] = (196, 176, 132)
        img[tactile & dots] = (176, 156, 114)

    # Kerbs: a 4 px concrete strip at each road edge, joints every 24 px, a gutter shadow roadside.
    for k0, gutter in ((ry, ry + 4), (ry + rh - 4, ry + rh - 5)):
        kerb = (yy >= k0) & (yy < k0 + 4)
        img[kerb] = 164
        img[kerb & (xx % 24 == 0)] = 128
        img[yy == gutter] *= 0.7
    img[(yy == ry) | (yy == ry + rh - 1)] -= 14

    # Paint: zebra bars across the crossing, dashed centre line elsewhere; worn in places.
    paint = np.zeros((h, w), bool)
    zebra_y = (yy >= ry + 4) & (yy < ry + rh - 4) & ((yy - ry - 4) % 16 < 8)
    paint |= zebra_y & (xx >= fx0 + 4) & (xx < fx1 - 4)
    centre = ry + rh // 2
    off_crossing = (xx < fx0 - 12) | (xx >= fx1 + 12)
    paint |= (np.abs(yy - centre + 0.5) < 1.6) & (xx % 40 < 22) & off_crossing  # centre line
    give_way_x = ((xx >= fx0 - 9) & (xx < fx0 - 6)) | ((xx >= fx1 + 6) & (xx < fx1 + 9))
    give_way_y = (yy >= ry + 6) & (yy < ry + rh - 6) & ((yy - ry) % 12 < 6)
    paint |= give_way_x & give_way_y & (np.abs(yy - centre + 0.5) > 3)  # broken give-way lines
    worn = (rng.random((h, w)) < 0.01) | (_smooth_noise(rng, (h, w), 5) > 1.4)
    img[paint] = 216 + 2 * rng.standard_normal((h, w))[paint, None]
    img[paint & worn] = (img[paint & worn] + asphalt[paint & worn, None]) / 2

    # Drain grates at the kerbs and a manhole cover in the road.
    for gx, gy in ((120, ry + 5), (520, ry + 5), (96, ry + rh - 10), (500, ry + rh - 10)):
        img[gy:gy + 5, gx:gx + 14] = 48
        img[gy + 1:gy + 4, gx + 1:gx + 13:2] = 24
    cover = (xx - 470) ** 2 + (yy - 232) ** 2
    img[cover < 81] = 82
    img[(cover < 64) & ((xx + yy) % 4 < 1)] = 64
    img[(cover >= 64) & (cover < 81)] = 60
    return np.clip(img, 0, 255).astype(np.uint8)


def _surface_from_array(rgb: np.ndarray) -> pygame.Surface:
    surface = pygame.Surface((rgb.shape[1], rgb.shape[0]))
    pygame.surfarray.blit_array(surface, np.ascontiguousarray(rgb.transpose(1, 0, 2)))
    return surface


# ----------------------------------------------------------------------------- sprites


def _scaled(points):
    return [(x * _SS, y * _SS) for x, y in points]


def _rect(x, y, w, h):
    return pygame.Rect(round(x * _SS), round(y * _SS), round(w * _SS), round(h * _SS))


def _shade(rgb, f):
    """Darker (f < 1) or lighter (f > 1, towards white) version of a colour."""
    if f <= 1:
        return tuple(int(c * f) for c in rgb)
    return tuple(int(c + (255 - c) * (f - 1)) for c in rgb)


def _car_sprite(body) -> pygame.Surface:
    """A top-down car facing right (front at x = 60), exactly 60x30 with transparent corners."""
    big = pygame.Surface((CAR_SIZE[0] * _SS, CAR_SIZE[1] * _SS), pygame.SRCALPHA)
    big.fill((20, 20, 24, 0))
    glass, glass_hi, tyre = (38, 50, 64), (92, 112, 132), (22, 22, 26)
    pygame.draw.rect(big, (0, 0, 0, 70), _rect(2, 2.5, 58, 27.5), border_radius=8 * _SS)
    for x in (8, 41):
        for y in (0, 25):
            pygame.draw.rect(big, tyre, _rect(x, y, 11, 5), border_radius=2 * _SS)
    pygame.draw.rect(big, _shade(body, 0.5), _rect(0.5, 2, 58.5, 26), border_radius=8 * _SS)
    pygame.draw.rect(big, body, _rect(1.5, 3, 56.5, 24), border_radius=7 * _SS)
    for y in (0.5, 26.5):  # wing mirrors
        pygame.draw.ellipse(big, _shade(body, 0.6), _rect(36.5, y, 4, 3))
    pygame.draw.polygon(big, glass, _scaled([(36, 7), (43, 4.8), (43, 25.2), (36, 23)]))
    pygame.draw.polygon(big, glass_hi, _scaled([(38.5, 9), (42, 7.5), (42, 11), (38.5, 12)]))
    pygame.draw.polygon(big, glass, _scaled([(19, 7), (19, 23), (13.5, 24.5), (13.5, 5.5)]))
    for y in (5.2, 23.4):  # side windows along the cabin
        pygame.draw.rect(big, glass, _rect(20, y, 15.5, 1.4))
    pygame.draw.rect(big, _shade(body, 1.08), _rect(19.5, 7.5, 16, 15), border_radius=3 * _SS)
    pygame.draw.line(big, _shade(body, 0.8), (46 * _SS, 10 * _SS), (55 * _SS, 10.5 * _SS), 2)
    pygame.draw.line(big, _shade(body, 0.8), (46 * _SS, 20 * _SS), (55 * _SS, 19.5 * _SS), 2)
    for y in (4.5, 21.5):
        pygame.draw.ellipse(big, HEADLIGHT_RGB, _rect(54.5, y, 3.5, 4))
        pygame.draw.rect(big, (150, 18, 22), _rect(1, y + 0.5, 2, 3.5))
    return pygame.transform.smoothscale(big, CAR_SIZE)


_SKIN, _HAIR, _SHIRT = (224, 172, 135), (58, 40, 30), (150, 48, 128)
_TROUSERS, _SHOES = (46, 56, 86), (28, 28, 32)


def _person(phase: float | None) -> pygame.Surface:
    """The walker facing up (-y) on a 25x25 canvas (4x), mid-stride at `phase`, None = standing."""
    side = PED_SIZE[1] * _SS
    big = pygame.Surface((side, side), pygame.SRCALPHA)
    big.fill((30, 30, 34, 0))

    def at(x, y):
        return (side / 2 + x * _SS, side / 2 + y * _SS)

    def oval(colour, x, y, w, h):  # centred at (x, y)
        pygame.draw.ellipse(big, colour, pygame.Rect(*at(x - w / 2, y - h / 2), w * _SS, h * _SS))

    swing = 0.0 if phase is None else math.sin(phase)
    for sign in (-1, 1):  # legs: one foot forward while the other is back
        foot = -5.5 * swing * sign if phase is not None else -3.0
        pygame.draw.line(big, _TROUSERS, at(2.4 * sign, 0), at(2.4 * sign, foot), int(3.6 * _SS))
        oval(_SHOES, 2.4 * sign, foot - 0.8 * (foot <= 0) + 0.8 * (foot > 0), 3.6, 4.6)
    for sign in (-1, 1):  # arms swing against the leg on the same side
        hand = 4.2 * swing * sign if phase is not None else 0.8
        shoulder, end = at(5.9 * sign, 0.3), at(6.6 * sign, 0.3 + hand)
        pygame.draw.line(big, _shade(_SHIRT, 0.8), shoulder, end, int(3.0 * _SS))
        pygame.draw.circle(big, _SKIN, end, 1.5 * _SS)
    oval(_shade(_SHIRT, 0.6), 0, 0.5, 14.6, 7.6)
    oval(_SHIRT, 0, 0.5, 13.6, 6.6)
    oval(_shade(_SHIRT, 1.25), -0.8, -0.6, 8, 2.4)  # light on the shoulders
    pygame.draw.circle(big, _HAIR, at(0, 0.2), 3.6 * _SS)
    oval(_SKIN, 0, -2.7, 3.8, 2.4)  # forehead and nose: shows which way the walker faces
    return big


def _ped_sprite(person: pygame.Surface, heading: int) -> pygame.Surface:
    """Rotate the walker to `heading` (0 = up, clockwise in 1/16 turns), crop to exactly 16x25."""
    turned = pygame.transform.rotate(person, -360.0 * heading / _HEADINGS)
    big = pygame.Surface((PED_SIZE[0] * _SS, PED_SIZE[1] * _SS), pygame.SRCALPHA)
    big.fill((30, 30, 34, 0))
    pygame.draw.ellipse(big, (0, 0, 0, 60), _rect(1.5, 6.5, 14, 13.5))  # ground shadow, unrotated
    big.blit(turned, turned.get_rect(center=(big.get_width() / 2, big.get_height() / 2)))
    return pygame.transform.smoothscale(big, PED_SIZE)


def _heading(vx: float, vy: float) -> int:
    """Index of the nearest of 16 facings, clockwise from up (screen y points down)."""
    return round(math.atan2(vx, -vy) / (2 * math.pi) * _HEADINGS) % _HEADINGS


# ----------------------------------------------------------------------------- renderer


class Renderer:
    """Draws :class:`Scene` frames; all sprites and the background are built once, here.

    `size` is the window size the caller should open (``renderer.size``); the world itself is
    always 640x480 and :meth:`present` scales the finished frame to whatever window it gets.
    """

    def __init__(self, size=WORLD_SIZE):
        self.size = (int(size[0]), int(size[1]))
        rng = np.random.default_rng(_SEED)
        self._background = _surface_from_array(_background_array(rng))
        self._frame = pygame.Surface(WORLD_SIZE)
        self._scaled: pygame.Surface | None = None
        right = {c: _car_sprite(CAR_RGB[c]) for c in CAR_COLOURS}
        self._cars = {(c, 0): s for c, s in right.items()}
        self._cars |= {(c, 1): pygame.transform.flip(s, True, False) for c, s in right.items()}
        standing = _person(None)
        poses = [_person(2 * math.pi * k / _WALK_FRAMES) for k in range(_WALK_FRAMES)]
        self._standing = [_ped_sprite(standing, h) for h in range(_HEADINGS)]
        self._walking = [[_ped_sprite(p, h) for p in poses] for h in range(_HEADINGS)]
        self._font: pygame.font.Font | None = None

    def draw(self, surface: pygame.Surface, scene: Scene) -> None:
        """Draw the world onto a 640x480 `surface` (the window itself, or any off-screen one)."""
        if surface.get_size() != WORLD_SIZE:
            raise ValueError(f"draw needs a {WORLD_SIZE} surface, got {surface.get_size()}")
        surface.blit(self._background, (0, 0))
        if scene.ped_rect is not None and scene.ped_rect[2] > 0 and scene.ped_rect[3] > 0:
            surface.blit(self._ped_sprite(scene), pixel_rect(scene.ped_rect)[:2])
        surface.blit(self._cars[scene.colour, scene.direction], pixel_rect(scene.car_rect)[:2])
        if scene.overlay:
            self._draw_overlay(surface, scene.overlay)

    def to_array(self, scene: Scene) -> np.ndarray:
        """The frame as a fresh (480, 640, 3) uint8 RGB array; needs no display."""
        self.draw(self._frame, scene)
        data = bytearray(pygame.image.tobytes(self._frame, "RGB"))
        return np.frombuffer(data, np.uint8).reshape(WORLD_SIZE[1], WORLD_SIZE[0], 3)

    def present(self, window: pygame.Surface, scene: Scene) -> None:
        """Draw, then smooth-scale into `window`, keeping the 4:3 aspect (black bars if needed).

        Does not flip the display; the caller does (``pygame.display.flip()``).
        """
        if window.get_size() == WORLD_SIZE:
            self.draw(window, scene)
            return
        self.draw(self._frame, scene)
        view = self.viewport(window.get_size())
        if self._scaled is None or self._scaled.get_size() != view.size:
            self._scaled = pygame.Surface(view.size, 0, self._frame)
        pygame.transform.smoothscale(self._frame, view.size, self._scaled)
        window.blit(self._scaled, view.topleft)
        w, h = window.get_size()
        for bar in ((0, 0, view.x, h), (view.right, 0, w - view.right, h),
                    (0, 0, w, view.y), (0, view.bottom, w, h - view.bottom)):
            if bar[2] > 0 and bar[3] > 0:  # black bars where the window is not 4:3
                window.fill((0, 0, 0), bar)

    @staticmethod
    def viewport(window_size) -> pygame.Rect:
        """Where :meth:`present` puts the world in a window of `window_size`: centred, 4:3."""
        scale = min(window_size[0] / WORLD_SIZE[0], window_size[1] / WORLD_SIZE[1])
        w, h = round(WORLD_SIZE[0] * scale), round(WORLD_SIZE[1] * scale)
        return pygame.Rect((window_size[0] - w) // 2, (window_size[1] - h) // 2, w, h)

    def overlay_rect(self, lines: tuple[str, ...]) -> pygame.Rect:
        """The box the researcher overlay for `lines` covers (empty rect for no lines)."""
        if not lines:
            return pygame.Rect(OVERLAY_ORIGIN, (0, 0))
        font = self._get_font()
        width = max(font.size(line)[0] for line in lines)
        return pygame.Rect(OVERLAY_ORIGIN, (width + 10, font.get_linesize() * len(lines) + 8))

    def _ped_sprite(self, scene: Scene) -> pygame.Surface:
        vx, vy = scene.ped_velocity
        if vx == 0 and vy == 0:
            return self._standing[0]
        pose = (scene.frame // _FRAMES_PER_POSE) % _WALK_FRAMES
        return self._walking[_heading(vx, vy)][pose]

    def _get_font(self) -> pygame.font.Font:
        if self._font is None:  # lazily: font.init is only needed once someone wants text
            if not pygame.font.get_init():
                pygame.font.init()
            self._font = pygame.font.Font(None, 18)
        return self._font

    def _draw_overlay(self, surface: pygame.Surface, lines: tuple[str, ...]) -> None:
        box = self.overlay_rect(lines)
        shade = pygame.Surface(box.size, pygame.SRCALPHA)
        shade.fill((0, 0, 0, 150))
        surface.blit(shade, box.topleft)
        font = self._get_font()
        for i, line in enumerate(lines):
            text = font.render(line, True, (255, 240, 170))
            surface.blit(text, (box.x + 5, box.y + 4 + i * font.get_linesize()))
