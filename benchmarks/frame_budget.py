"""Frame budget of the live loop, headless: env step + policy + drawing, 2,000 frames.

    python benchmarks/frame_budget.py [--zoo PATH] [--model NAME] [--frames N] [--policy P]

Uses the published zoo (../shared/data/reference_zoo.safetensors) by default, or a random tiny
zoo if it is missing. Episodes restart as they end (a reset is part of the frame that needs it).
Prints one JSON object: p50/p99/max frame times in ms and the 60 fps budget (16.7 ms).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ["SDL_VIDEODRIVER"] = "dummy"
os.environ["SDL_AUDIODRIVER"] = "dummy"
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import pygame  # noqa: E402

from experiment import live  # noqa: E402
from jaxcross import zoo  # noqa: E402
from jaxcross.core.presets import make_params  # noqa: E402
from jaxcross.view.render import WORLD_SIZE, Renderer  # noqa: E402

PUBLISHED = Path(__file__).resolve().parents[2] / "shared" / "data" / "reference_zoo.safetensors"


def _tiny_zoo(folder: Path) -> Path:
    rng = np.random.default_rng(0)
    layers = [14, 64, 64, 25]
    weights = {}
    for k, (n_in, n_out) in enumerate(zip(layers[:-1], layers[1:], strict=True)):
        weights[f"layer{k}.weight"] = rng.normal(0, 0.1, (1, n_out, n_in)).astype(np.float32)
        weights[f"layer{k}.bias"] = np.zeros((1, n_out), np.float32)
    network = {"type": "mlp-relu", "activation": "relu", "layers": layers,
               "input_shift": [0.0] * 14, "input_scale": [1 / 640] * 14}
    theta = {"speed": 0, "position": 0, "steering": 0}
    models = [{"name": "1.0_1.0_1.0", "reward": "shaped", "theta": theta,
               "exponents": {k: 1.0 for k in theta}, "training_steps": 0}]
    zoo.save(folder, weights, models, network=network, env={})
    return folder


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--zoo", default=None)
    parser.add_argument("--model", default="1.0_1.0_1.0")
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--policy", choices=("greedy", "softmax"), default="greedy")
    parser.add_argument("--pedestrian", choices=("random", "keyboard"), default="random")
    args = parser.parse_args()
    tmp = None
    source = args.zoo or (str(PUBLISHED) if PUBLISHED.exists() else None)
    if source is None:
        tmp = tempfile.TemporaryDirectory()
        source = str(_tiny_zoo(Path(tmp.name)))
    network = zoo.load(source).model(args.model)
    params = make_params("paper")
    live.warm_up(params)
    pygame.display.init()
    window = pygame.display.set_mode(WORLD_SIZE)
    renderer = Renderer()
    seed = [0]

    def new_episode():
        seed[0] += 1
        return live.LiveEpisode(params, live.ModelDriver(network, args.policy, seed[0]),
                                args.pedestrian, "blue", seed[0] % 2, seed[0],
                                overlay={"model": args.model})

    episode, times, episodes, keys = new_episode(), [], 1, live.KeyState()
    for _ in range(args.frames):
        t0 = time.perf_counter()
        keys.handle(pygame.event.get())
        scene, done = episode.tick(keys.held)
        renderer.draw(window, scene)
        pygame.display.flip()
        if done:
            episode, episodes = new_episode(), episodes + 1
        times.append(time.perf_counter() - t0)
    pygame.display.quit()
    ms = np.array(times) * 1000
    print(json.dumps({
        "frames": args.frames, "episodes": episodes, "zoo": source, "model": args.model,
        "policy": args.policy, "pedestrian": args.pedestrian,
        "p50_ms": round(float(np.percentile(ms, 50)), 3),
        "p99_ms": round(float(np.percentile(ms, 99)), 3),
        "max_ms": round(float(ms.max()), 3), "mean_ms": round(float(ms.mean()), 3),
        "budget_ms": 16.7, "p99_within_budget": bool(np.percentile(ms, 99) <= 16.7),
    }))
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
