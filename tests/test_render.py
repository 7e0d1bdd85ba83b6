"""The renderer draws what the environment's rects say, where they say it, headless."""

from __future__ import annotations

import math
import os

os.environ["SDL_VIDEODRIVER"] = "dummy"
os.environ["SDL_AUDIODRIVER"] = "dummy"

import numpy as np  # noqa: E402
import pygame  # noqa: E402
import pytest  # noqa: E402

from jaxcross.view.render import (  # noqa: E402
    CAR_COLOURS,
    CAR_RGB,
    HEADLIGHT_RGB,
    Renderer,
    Scene,
    pixel_rect,
)

NEAR = 12.0  # a pixel is "car-coloured" within this RGB distance of the body colour
OFF_SCREEN = (-1000.0, -1000.0, 60.0, 30.0)


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    return Renderer()


def scene(**kw) -> Scene:
    base = dict(car_rect=(100.0, 265.0, 60.0, 30.0), direction=0, colour="blue",
                ped_rect=(318.0, 300.0, 16.0, 25.0), ped_velocity=(0.0, -2.0), frame=0)
    return Scene(**(base | kw))


def near(img: np.ndarray, rgb) -> np.ndarray:
    return np.sqrt(((img.astype(np.int32) - np.array(rgb)) ** 2).sum(-1)) <= NEAR


def mask_of(rect) -> np.ndarray:
    left, top, w, h = pixel_rect(rect)
    m = np.zeros((480, 640), bool)
    m[max(top, 0):max(top + h, 0), max(left, 0):max(left + w, 0)] = True
    return m


def changed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a != b).any(-1)


def test_to_array_shape_dtype_and_not_blank(renderer):
    img = renderer.to_array(scene())
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8
    assert img.reshape(-1, 3).std(0).min() > 10  # a uniform or blank frame fails
    assert img.flags.writeable and img.flags.c_contiguous


def test_rounding_is_half_away_from_zero():
    assert pixel_rect((10.5, 10.49, 16, 25)) == (11, 10, 16, 25)
    assert pixel_rect((-0.5, -1.4, 60.0, 30.0)) == (-1, -1, 60, 30)


# Car rects on the road, in the grass, on the zebra and half off the screen, float and whole.
CAR_SPOTS = [(60.0, 265.0), (580.0, 185.0), (300.2, 230.7), (150.0, 50.0), (-25.0, 400.0),
             (610.0, 460.0)]


@pytest.mark.parametrize("colour", CAR_COLOURS)
@pytest.mark.parametrize("direction", [0, 1])
def test_car_colour_only_inside_car_rect(renderer, colour, direction):
    for left, top in CAR_SPOTS:
        rect = (left, top, 60.0, 30.0)
        # the pedestrian walks across the zebra in the same frame: its edges must not fake a car
        img = renderer.to_array(scene(car_rect=rect, direction=direction, colour=colour,
                                      ped_rect=(322.0, 240.0, 16.0, 25.0), frame=3))
        body, inside = near(img, CAR_RGB[colour]), mask_of(rect)
        assert not (body & ~inside).any(), f"{colour} outside its rect at {rect}"
        if 0 <= left and left + 60 <= 640 and 0 <= top and top + 30 <= 480:
            assert body.sum() >= 0.3 * 60 * 30  # the body fills its rect substantially ...
            ys, xs = np.nonzero(body)
            assert np.ptp(xs) + 1 >= 54 and np.ptp(ys) + 1 >= 22  # ... from end to end


def test_scenery_has_no_car_colour(renderer):
    img = renderer.to_array(scene(car_rect=OFF_SCREEN, ped_rect=None))
    for colour in CAR_COLOURS:
        assert not near(img, CAR_RGB[colour]).any(), colour


@pytest.mark.parametrize("direction", [0, 1])
def test_headlights_at_the_front(renderer, direction):
    img = renderer.to_array(scene(direction=direction, colour="red", ped_rect=None))
    ys, xs = np.nonzero(near(img, HEADLIGHT_RGB))
    assert len(xs) >= 4
    local = xs - 100  # car left edge
    assert (local >= 45).all() if direction == 0 else (local < 15).all()


PED_CASES = [
    ((318.0, 418.0, 16.0, 25.0), (0.0, -2.0), 0),  # spawn, walking up
    ((322.0, 230.0, 16.0, 25.0), (0.0, -2.0), 7),  # on the zebra
    ((150.4, 240.5, 16.0, 25.0), (2.0, 0.0), 5),  # on the road, float rect, walking right
    ((400.6, 100.2, 16.0, 25.0), (-1.4, 1.4), 11),  # in the grass, diagonal
    ((318.0, 300.0, 16.0, 25.0), (0.0, 0.0), 4),  # standing still
    ((630.0, -10.0, 16.0, 25.0), (0.0, -2.0), 2),  # half off the screen
]


@pytest.mark.parametrize(("rect", "velocity", "frame"), PED_CASES)
def test_pedestrian_drawn_inside_its_rect(renderer, rect, velocity, frame):
    car = dict(car_rect=(500.0, 400.0, 60.0, 30.0))
    with_ped = renderer.to_array(scene(ped_rect=rect, ped_velocity=velocity, frame=frame, **car))
    without = renderer.to_array(scene(ped_rect=None, **car))
    diff = changed(with_ped, without)
    assert not (diff & ~mask_of(rect)).any()
    visible = mask_of(rect).sum()
    assert diff.sum() >= 0.3 * visible  # it is really there


def test_gone_pedestrian_draws_nothing(renderer):
    gone = renderer.to_array(scene(ped_rect=None))
    zero = renderer.to_array(scene(ped_rect=(0.0, 0.0, 0.0, 0.0)))  # the env's "gone" rect
    assert np.array_equal(gone, zero)


def test_walking_animates_and_standing_does_not(renderer):
    def ped(velocity, frame):
        img = renderer.to_array(scene(ped_velocity=velocity, frame=frame))
        return img[300:325, 318:334]

    walking = {ped((0.0, -2.0), f).tobytes() for f in range(0, 48, 3)}
    assert len(walking) >= 4
    assert len({ped((0.0, 0.0), f).tobytes() for f in range(0, 48, 3)}) == 1
    facings = {ped(v, 0).tobytes() for v in [(0.0, -2.0), (2.0, 0.0), (0.0, 2.0), (-2.0, 0.0)]}
    assert len(facings) == 4


def test_moving_the_car_changes_only_its_two_rects(renderer):
    a_rect, b_rect = (200.0, 265.0, 60.0, 30.0), (210.0, 265.0, 60.0, 30.0)
    a = renderer.to_array(scene(car_rect=a_rect))
    b = renderer.to_array(scene(car_rect=b_rect))
    diff = changed(a, b)
    assert diff.any()
    assert not (diff & ~(mask_of(a_rect) | mask_of(b_rect))).any()


def test_overlay_changes_only_its_box(renderer):
    lines = ("step 12", "model 1.0_0.5_2.0", "theta (0, -1, 1)", "p -0.10 s 0.00 h -0.50")
    plain = renderer.to_array(scene())
    with_text = renderer.to_array(scene(overlay=lines))
    box = renderer.overlay_rect(lines)
    in_box = mask_of((box.x, box.y, box.w, box.h))
    diff = changed(plain, with_text)
    assert diff.sum() > 0.5 * in_box.sum()  # the shaded box itself
    assert not (diff & ~in_box).any()
    assert np.array_equal(plain, renderer.to_array(scene(overlay=())))


def test_present_scales_to_the_window(renderer):
    window = pygame.Surface((1280, 960))
    s = scene(colour="yellow")
    renderer.present(window, s)
    big = pygame.surfarray.array3d(window).transpose(1, 0, 2)
    small = big.reshape(480, 2, 640, 2, 3).mean((1, 3))
    assert np.abs(small - renderer.to_array(s)).mean() < 6
    assert near(big[530:590, 200:320], CAR_RGB["yellow"]).mean() > 0.3  # car at 2x its rect


def test_present_letterboxes_a_wide_window(renderer):
    window = pygame.Surface((1000, 480))
    window.fill((255, 0, 255))
    renderer.present(window, scene())
    img = pygame.surfarray.array3d(window).transpose(1, 0, 2)
    assert renderer.viewport((1000, 480)) == pygame.Rect(180, 0, 640, 480)
    assert (img[:, :180] == 0).all() and (img[:, 820:] == 0).all()


def test_draw_refuses_a_wrong_size_surface(renderer):
    with pytest.raises(ValueError, match="640, 480"):
        renderer.draw(pygame.Surface((320, 240)), scene())


def test_scene_validates_colour_and_direction():
    with pytest.raises(ValueError, match="colour"):
        scene(colour="purple")
    with pytest.raises(ValueError, match="direction"):
        scene(direction=2)


def test_every_heading_fits_the_rect(renderer):
    for k in range(32):
        a = 2 * math.pi * k / 32
        rect = (200.3, 100.7, 16.0, 25.0)
        for frame in range(0, 24, 3):
            v = (2 * math.sin(a), -2 * math.cos(a))
            img = renderer.to_array(scene(ped_rect=rect, ped_velocity=v, frame=frame))
            ref = renderer.to_array(scene(ped_rect=None))
            assert not (changed(img, ref) & ~mask_of(rect)).any()
