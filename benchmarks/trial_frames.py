"""Frame times during experiment trials, headless: prints JSON with p50/p99 ms over 2000 frames.

One frame is what the app's trial page does every 1/60 s: event handling, one env step with the
trial's model choosing the action (``experiment.live.LiveEpisode`` with the keyboard pedestrian
walking up), drawing the scene and flipping the display. Episodes of several models follow one
another as in a session. The budget at 60 fps is 16.7 ms per frame (goal: p99 ≤ 16.7 ms).

    python benchmarks/trial_frames.py [--zoo ZOO] [--frames 2000]

Without ``--zoo`` it uses the study's published zoo from ../shared/data if present, else a
random zoo of the same shape (the frame cost does not depend on the weights).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import numpy as np  # noqa: E402
import pygame  # noqa: E402

PUBLISHED = Path(__file__).resolve().parents[2] / "shared" / "data" / "reference_zoo.safetensors"
BUDGET_MS = 1000 / 60


def random_zoo(folder: Path) -> Path:
    """A 14→64→64→25 zoo with random weights and the published zoo's 126 names."""
    from jaxcross import zoo as zoo_mod
    from jaxcross.core.presets import variant_grid

    rng = np.random.default_rng(0)
    models = [{"name": "fixed", "reward": "fixed", "theta": None, "exponents": None}]
    models += [{"name": zoo_mod.theta_name(v.theta), "reward": "shaped",
                "theta": dict(zip(("speed", "position", "steering"), v.theta, strict=True)),
                "exponents": None} for v in variant_grid()]
    layers, n = [14, 64, 64, 25], len(models)
    weights = {}
    for k, (a, b) in enumerate(zip(layers[:-1], layers[1:], strict=True)):
        weights[f"layer{k}.weight"] = rng.normal(0, 0.1, (n, b, a)).astype(np.float32)
        weights[f"layer{k}.bias"] = np.zeros((n, b), np.float32)
    network = {"type": "mlp-relu", "layers": layers, "input_shift": [0.0] * 14,
               "input_scale": [1 / 640] * 14}
    zoo_mod.save(folder, weights, models, network=network, env={"preset": "paper"})
    return folder


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--zoo", default=None)
    parser.add_argument("--frames", type=int, default=2000)
    args = parser.parse_args()

    from experiment import live
    from experiment.design import SessionConfig
    from experiment.session import TrialPlan, env_params
    from jaxcross.view.render import CAR_COLOURS, Renderer
    from jaxcross.zoo import load, theta_name

    with tempfile.TemporaryDirectory() as tmp:
        zoo_path = args.zoo or (PUBLISHED if PUBLISHED.exists() else random_zoo(Path(tmp)))
        zoo = load(zoo_path)
    config = SessionConfig(preset="paper")
    thetas = [(0, 0, 0), (2, -1, 0), (-2, 2, 1), (1, 1, -1)]
    pygame.display.init()
    window = pygame.display.set_mode((640, 480))
    renderer = Renderer()
    clock = pygame.time.Clock()

    def episode(i: int):
        theta = thetas[i % len(thetas)]
        plan = TrialPlan(1, i + 1, 1, "adaptive", theta_name(theta), theta,
                         ("left_to_right", "right_to_left")[i % 2], CAR_COLOURS[i % 8])
        return live.LiveEpisode(env_params(config, plan), live.ModelDriver(zoo.model(plan.model)),
                                ped_control="keyboard", colour=plan.colour,
                                direction=plan.direction, seed=i)

    live.warm_up(env_params(config, TrialPlan(1, 1, 1, "adaptive", "1.0_1.0_1.0", (0, 0, 0),
                                              "left_to_right", "blue")))
    held = {pygame.K_UP}
    times, parts = [], {"events": [], "step": [], "draw": []}
    k, ep = 0, episode(0)
    for _ in range(args.frames):
        t0 = time.perf_counter()
        pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_UP, mod=0, unicode=""))
        for e in pygame.event.get():
            if e.type == pygame.KEYDOWN:
                held.add(e.key)
        t1 = time.perf_counter()
        scene, done = ep.tick(held)
        t2 = time.perf_counter()
        renderer.draw(window, scene)
        pygame.display.flip()
        t3 = time.perf_counter()
        clock.tick()  # unpaced: measures the work, not the wait
        times.append((t3 - t0) * 1e3)
        parts["events"].append((t1 - t0) * 1e3)
        parts["step"].append((t2 - t1) * 1e3)
        parts["draw"].append((t3 - t2) * 1e3)
        if done:
            k += 1
            ep = episode(k)
    pygame.display.quit()

    def pct(xs):
        return {"p50_ms": round(float(np.percentile(xs, 50)), 3),
                "p99_ms": round(float(np.percentile(xs, 99)), 3),
                "max_ms": round(float(np.max(xs)), 3)}

    frame = pct(times)
    print(json.dumps({
        "frames": args.frames, "episodes": k + 1, "zoo": str(zoo.path.name),
        "frame": frame, "parts": {name: pct(v) for name, v in parts.items()},
        "budget_ms": round(BUDGET_MS, 2), "p99_within_budget": frame["p99_ms"] <= BUDGET_MS,
    }))


if __name__ == "__main__":
    main()
