"""The expected training time of a big zoo on several hosts, from measured per-chunk times;
prints a Markdown table.

Phase 2's time per iteration is taken as linear in the heads each group (one per device) carries:
``t = a + b · heads_per_group``, with ``a`` and ``b`` fitted to two runs of
``benchmarks/train_throughput.py`` that differ only in ``--seeds-per-variant``. Phase 1 trains
the base and the fixed model whatever the zoo's size, so it stays at its measured time. The
communication is what ``benchmarks/cluster_comm.py`` measured: an all-gather of the statistics
per chunk and of the weights at each best-weights selection, scaled linearly in the models
between the sizes it timed.

    python benchmarks/train_throughput.py --seeds-per-variant 1 > tp1.json
    python benchmarks/train_throughput.py --seeds-per-variant 3 > tp3.json
    python benchmarks/cluster_comm.py > comm.json
    python benchmarks/scaling_table.py tp1.json tp3.json comm.json --models 1250 --hosts 1 4 16

Assumes every host is like the one measured (its devices per host, its speed per device) and
that the devices of different hosts run their groups in parallel without waiting on each
other. It leaves out the evaluation after training and the compilation of each program.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from jaxcross.learn.config import TrainConfig


def _phase2_line(runs: list[dict]) -> tuple[float, float]:
    """(a, b) of t = a + b · heads per group through the two runs' phase-2 points."""
    (h1, t1), (h2, t2) = sorted((r["finetune"]["heads_per_group"],
                                 r["finetune"]["seconds_per_iteration"]) for r in runs)
    if h1 == h2:
        raise SystemExit("the two throughput runs must differ in --seeds-per-variant")
    slope = (t2 - t1) / (h2 - h1)
    return t1 - slope * h1, slope


def _gather_ms(comm: dict, models: int) -> float:
    """The weights all-gather's time for ``models`` models, linear through the timed sizes."""
    rows = sorted((r["models"], r["weights_ms"]) for r in comm["rows"])
    (m1, t1), (m2, t2) = rows[-2], rows[-1]
    return t1 + (t2 - t1) * (models - m1) / (m2 - m1)


def table(runs: list[dict], comm: dict, models: int, hosts: list[int]) -> str:
    cfg = TrainConfig()
    a, b = _phase2_line(runs)
    devices = runs[0]["devices"]
    base_runs = [r["base"]["seconds_per_iteration"] * cfg.base.iterations for r in runs]
    base_s = sum(base_runs) / len(base_runs)
    heads = models + 1  # the variants and the fixed head
    chunks = (cfg.base.iterations + cfg.finetune.iterations) // cfg.chunk_iterations
    gathers = 2 * (cfg.selections + 1)  # each phase: its selections and its end
    lines = ["| hosts | devices | heads per group | phase 1 (s) | phase 2 (s) | "
             "communication (s) | training (s) |", "|---|---|---|---|---|---|---|"]
    for n in hosts:
        per_group = math.ceil(heads / (n * devices))
        phase2_s = (a + b * per_group) * cfg.finetune.iterations
        comm_s = (chunks * max(r["stats_ms"] for r in comm["rows"])
                  + gathers * _gather_ms(comm, heads)) / 1000
        lines.append(f"| {n} | {n * devices} | {per_group} | {base_s:,.0f} | {phase2_s:,.0f} | "
                     f"{comm_s:.1f} | {base_s + phase2_s + comm_s:,.0f} |")
    lines.append(f"\nphase 2 per iteration: {a * 1000:.2f} ms + {b * 1000:.3f} ms per head per "
                 f"group (from {', '.join(str(r['finetune']['heads_per_group']) for r in runs)}"
                 f" heads per group); phase 1: the mean of "
                 f"{', '.join(f'{t:,.0f}' for t in base_runs)} s")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("throughput", nargs=2, type=Path,
                        help="two train_throughput.py outputs (different --seeds-per-variant)")
    parser.add_argument("comm", type=Path, help="a cluster_comm.py output")
    parser.add_argument("--models", type=int, default=1250, help="variant heads to train")
    parser.add_argument("--hosts", type=int, nargs="+", default=[1, 4, 16])
    args = parser.parse_args()
    runs = [json.loads(p.read_text()) for p in args.throughput]
    print(table(runs, json.loads(args.comm.read_text()), args.models, args.hosts))


if __name__ == "__main__":
    main()
