"""Train the whole model zoo: ``python train.py [--preset paper] [--out DIR] [--quick] [--resume]``.

Phase 1 trains the base shaped model (θ = 0, 0, 0) and the fixed-reward model from scratch,
together in one vmapped loop; phase 2 fine-tunes all 125 variants from the base weights (fresh
replay buffers, as the original did) in one jitted, vmapped loop. Then every model is evaluated
greedily, and the run folder gets ``zoo.safetensors`` + ``manifest.json`` (loadable with numpy
only: ``jaxcross.zoo.load``), ``metrics.jsonl``, ``evaluation.json`` and figures.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

from jaxcross.config import TrainConfig, build_parser, config_from_args, use_all_cores

use_all_cores()  # before anything imports JAX


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        cfg = config_from_args(args)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.resume and args.out is None:
        print("error: --resume needs --out RUN_DIR (the run to continue)", file=sys.stderr)
        return 2
    run_dir = args.out or Path("runs") / datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    saved = run_dir / "config.json"
    if args.resume:
        if not saved.exists():
            print(f"error: {run_dir} holds no run to resume (no config.json)", file=sys.stderr)
            return 2
        cfg = TrainConfig(**{k: tuple(v) if k == "hidden" else v
                             for k, v in json.loads(saved.read_text()).items()})
    elif (run_dir / "manifest.json").exists() or saved.exists():
        print(f"error: {run_dir} already holds a run; use --resume or another --out",
              file=sys.stderr)
        return 2
    run_dir.mkdir(parents=True, exist_ok=True)
    saved.write_text(json.dumps(dataclasses.asdict(cfg), indent=1))

    from jaxcross.pipeline import train_zoo

    started = time.monotonic()
    summary = train_zoo(cfg, run_dir, resume=args.resume, progress=not args.no_progress)
    print(f"zoo written to {run_dir} in {time.monotonic() - started:.0f} s")
    for line in summary:
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
