"""Frame-drawing cost of jaxcross.view.render, headless: prints JSON with p50/p99 ms over 2000
frames.

Measures `draw` (the live loop's share; budget for the whole frame is 16.7 ms), `draw` with the
researcher overlay, `to_array` (used for saved animations) and `present` into a 1280x960 window.
"""

from __future__ import annotations

import json
import os
import time

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import numpy as np  # noqa: E402
import pygame  # noqa: E402

from jaxcross.view.render import CAR_COLOURS, Renderer, Scene  # noqa: E402

FRAMES = 2000


def scenes(overlay: bool):
    for i in range(FRAMES):
        lines = (f"step {i}", "model 1.0_1.0_1.0", "theta (0, 0, 0)", f"r = {-0.01 * i:.3f}")
        yield Scene(car_rect=(60 + 0.29 * i, 265, 60, 30), direction=0,
                    colour=CAR_COLOURS[i % 8], ped_rect=(318, 418 - 0.2 * i, 16, 25),
                    ped_velocity=(0.0, -2.0), frame=i, overlay=lines if overlay else ())


def percentiles(fn, overlay=False) -> dict[str, float]:
    times = []
    for scene in scenes(overlay):
        t0 = time.perf_counter()
        fn(scene)
        times.append((time.perf_counter() - t0) * 1e3)
    return {"p50_ms": round(float(np.percentile(times, 50)), 4),
            "p99_ms": round(float(np.percentile(times, 99)), 4)}


def main() -> None:
    t0 = time.perf_counter()
    renderer = Renderer()
    startup_ms = (time.perf_counter() - t0) * 1e3
    frame, window = pygame.Surface((640, 480)), pygame.Surface((1280, 960))
    result = {
        "frames": FRAMES,
        "startup_ms": round(startup_ms, 1),
        "draw": percentiles(lambda s: renderer.draw(frame, s)),
        "draw_with_overlay": percentiles(lambda s: renderer.draw(frame, s), overlay=True),
        "to_array": percentiles(renderer.to_array),
        "present_1280x960": percentiles(lambda s: renderer.present(window, s)),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
