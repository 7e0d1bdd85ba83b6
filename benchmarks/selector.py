"""In-silico comparison of the selectors (``experiment.selectors``) on the same simulated raters.

    python benchmarks/selector.py --zoo RUN [--n 124] [--seed 0] [--walkers 8] [--out DIR]

The simulated raters (``experiment.raters``) rate a car's *behaviour*, not its θ, so the cars must
drive: every zoo variant (and the fixed model, for the control trials) is driven once per
direction and calibration walker, in one batched rollout (``experiment.simulate
.variant_behaviours``). A benchmark trial of variant v in direction d shows one of v's recorded
behaviours in d (drawn per rater and trial), and the rater rates it with the real noisy rating
function (``SimulatedRater.rate``). A variant's noise-free rating is the rater's
``Preference.expected`` averaged over all of its recorded behaviours — the same quantity
``simulate`` uses to define the rater's preferred θ*, so θ*, regret and the ratings a session
sees all come from one world.

Every selector runs the real session logic (``experiment.session.Session``: blocks starting on
linear, control trials) for the same raters, with the same session seeds and the same draws.
Selectors: ``SELECTORS`` below — the experiment's two and three variants of ``bayes`` (a
behaviour kernel, a population prior fitted on the raters before each one, both). Printed JSON,
per selector, at trials 1, 2, 10, 50 and the last adaptive trial of each block:
mean noise-free rating of the chosen car (over raters and aspects), regret (the rater's best
variant's noise-free rating minus the chosen one's) and L1 |θ − θ*|; and the time a selection
takes between trials (``Session.record``: p50, p99, max). ``--out`` also writes the curves as
``selectors.png`` and the table as ``selectors.csv`` and ``selectors.json``.
"""

from __future__ import annotations

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MPLBACKEND", "Agg")

import argparse  # noqa: E402
import csv  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from experiment import raters as raters_mod  # noqa: E402
from experiment.batch import BatchRunner  # noqa: E402
from experiment.design import SessionConfig  # noqa: E402
from experiment.selectors import fit_deviation, population_prior  # noqa: E402
from experiment.session import DIRECTIONS, Session  # noqa: E402
from experiment.simulate import (  # noqa: E402
    best_theta,
    variant_behaviours,
    variant_scores,
    zoo_preset,
)

GRID = np.array([(s, p, st) for s in range(-2, 3) for p in range(-2, 3) for st in range(-2, 3)])
INDEX = {tuple(int(v) for v in t): i for i, t in enumerate(GRID)}
FIXED = len(GRID)  # the fixed model's row in the behaviour bank
SELECTORS = ("paper", "bayes", "bayes-behaviour", "bayes-prior", "bayes-prior-behaviour")
"""``paper`` and ``bayes`` as in the experiment; ``-behaviour``: the joint kernel over each
variant's measured behaviour (``behaviour_features``); ``-prior``: a population prior fitted on
the raters before this one (``population_prior``, earlier-only: rater i sees raters 0…i−1), its
deviation kernel refitted every ``REFIT`` raters (``fit_deviation`` takes seconds; still on
earlier raters only)."""
REFIT = 10


def behaviour_features(bank) -> np.ndarray:
    """float[125, 5]: each variant's recorded behaviours averaged — mean speed, heading change,
    closest gap (capped at 200 px: past every rater's clearance), collision rate, share of
    stops; what the raters' rating function reads — each in sd units over the variants."""
    f = np.array([[np.mean([b.mean_speed for b in bs]), np.mean([b.heading_change for b in bs]),
                   np.mean([min(b.min_distance, 200.0) for b in bs]),
                   np.mean([b.collision for b in bs]), np.mean([b.stops for b in bs])]
                  for bs in bank[:len(GRID)]])
    return (f - f.mean(axis=0)) / np.where(f.std(axis=0) > 0, f.std(axis=0), 1.0)


def key_trials(config: SessionConfig) -> dict[str, int]:
    """Label → 1-based trial: 1, 2, 10, 50 and the last adaptive trial of each block."""
    per = config.trials_per_block
    out = {f"trial {t}": t for t in (1, 2, 10, 50) if t <= config.n_trials}
    for b in range(config.blocks):
        last = max(k for k in range(1, per + 1) if k != config.control_trial)
        out[f"block {b + 1} last adaptive (trial {b * per + last})"] = b * per + last
    return out


def run_selector(name: str, raters, bank, config_kw: dict, seed: int) -> dict:
    """Sessions of every rater (in order) with selector ``name`` (``SELECTORS``): per rater and
    trial the chosen variant index (-1 for controls), and the seconds each ``record`` (the
    selection) took."""
    per_direction = len(bank[0]) // len(DIRECTIONS)
    features = behaviour_features(bank) if name.endswith("-behaviour") else None
    chosen, seconds, earlier, deviation = [], [], [], None
    for i, r in enumerate(raters):
        session_seed = int(np.random.SeedSequence((seed, r.index)).generate_state(1)[0]
                           % (2**31 - 1))
        options = {} if name == "paper" else {"features": features}
        if "-prior" in name:
            if i % REFIT == 0 or deviation is None:
                deviation = fit_deviation(earlier)
            options["prior"] = population_prior(earlier, deviation=deviation)
        session = Session(SessionConfig(**config_kw, selector=name.split("-")[0],
                                        seed=session_seed), selector_options=options)
        picks, seen = [], []
        for plan in session.plans():
            row = FIXED if plan.theta is None else INDEX[plan.theta]
            k = int(np.random.default_rng((seed, r.index, plan.trial, 2)).integers(per_direction))
            b = bank[row][plan.direction_index * per_direction + k]
            ratings = r.rate(plan.trial, b, snapped=False)["ratings"]
            t0 = time.perf_counter()
            stored = session.record(ratings, plan)
            seconds.append(time.perf_counter() - t0)
            picks.append(-1 if plan.theta is None else row)
            if plan.theta is not None:
                seen.append((plan.theta, stored))
        chosen.append(picks)
        earlier.append(seen)
    return {"chosen": np.array(chosen), "seconds": np.array(seconds)}


def metrics(chosen: np.ndarray, scores: np.ndarray, stars: np.ndarray) -> dict[str, np.ndarray]:
    """Per trial (NaN at controls): mean noise-free rating, regret and L1 |θ − θ*| over raters."""
    overall = scores[:, :len(GRID)].mean(axis=2)  # raters × variants
    ok = chosen >= 0
    idx = np.where(ok, chosen, 0)
    rating = np.take_along_axis(overall, idx, axis=1)
    regret = overall.max(axis=1, keepdims=True) - rating
    l1 = np.abs(GRID[idx] - stars[:, None, :]).sum(axis=2)
    n = ok.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return {k: np.where(n > 0, np.where(ok, v, 0.0).sum(axis=0) / n, np.nan)
                for k, v in (("rating", rating), ("regret", regret), ("l1", l1))}


def block1_split(chosen: np.ndarray, scores: np.ndarray, stars: np.ndarray) -> dict:
    """At one trial (``chosen``: variant per rater): the share of raters shown exactly θ*, and
    mean regret and L1 for the raters whose θ* is the commonest one and for the others."""
    overall = scores[:, :len(GRID)].mean(axis=2)
    regret = overall.max(axis=1) - overall[np.arange(len(chosen)), chosen]
    l1 = np.abs(GRID[chosen] - stars).sum(axis=1)
    values, counts = np.unique(stars, axis=0, return_counts=True)
    common = (stars == values[counts.argmax()]).all(axis=1)
    part = {"commonest": common, "others": ~common}
    return {"shown_theta_star": round(float((l1 == 0).mean()), 3),
            "commonest_theta_star": [int(v) for v in values[counts.argmax()]],
            **{f"{k}_n": int(v.sum()) for k, v in part.items()},
            **{f"{k}_regret": round(float(regret[v].mean()), 3) if v.any() else None
               for k, v in part.items()},
            **{f"{k}_l1": round(float(l1[v].mean()), 3) if v.any() else None
               for k, v in part.items()}}


def identifiability(scores: np.ndarray, stars: np.ndarray) -> dict:
    """How far θ can be told from noise-free ratings at all, over the raters: per ε, the mean
    number of variants rated within ε of the rater's best and the mean L1 |θ − θ*| among them
    (the L1 a selector that gets regret ≤ ε may still show); and the L1 and regret of the
    population's best variant, the mean noise-free rating of the *other* raters (what a selector
    that learns nothing of the rater but knows the population exactly would show)."""
    overall = scores[:, :len(GRID)].mean(axis=2)
    gap = overall.max(axis=1, keepdims=True) - overall
    l1 = np.abs(GRID[None] - stars[:, None]).sum(axis=2)
    out = {}
    for eps in (0.02, 0.05, 0.1):
        near = gap <= eps
        out[f"within_{eps}"] = {"variants": round(float(near.sum(1).mean()), 2),
                                "mean_l1": round(float(((l1 * near).sum(1) / near.sum(1))
                                                       .mean()), 3)}
    others = (overall.sum(0, keepdims=True) - overall) / max(len(overall) - 1, 1)
    pick = others.argmax(axis=1)
    rows = np.arange(len(overall))
    out["population_best"] = {"l1": round(float(l1[rows, pick].mean()), 3),
                              "regret": round(float(gap[rows, pick].mean()), 3)}
    return out


def benchmark(zoo_path, n: int = 124, seed: int = 0, walkers: int = 8,
              selectors=SELECTORS, config_kw: dict | None = None) -> dict:
    from jaxcross.zoo import load

    t0 = time.perf_counter()
    zoo = load(zoo_path)
    config_kw = {"control_kinds": ("fixed",), "preset": zoo_preset(zoo), **(config_kw or {})}
    probe = SessionConfig(**config_kw)
    runner = BatchRunner(zoo, probe.preset, probe.max_steps)
    bank = variant_behaviours(runner, seed, walkers, fixed=True)
    raters = raters_mod.make_raters(n, seed=seed)
    scores = np.stack([variant_scores(r, bank) for r in raters])  # raters × 126 × 3
    stars = np.array([best_theta(s) for s in scores])
    t_bank = time.perf_counter() - t0
    keys = key_trials(probe)
    last1 = keys[next(k for k in keys if k.startswith("block 1"))] - 1
    out = {"zoo": str(zoo_path), "preset": probe.preset, "raters": n, "seed": seed,
           "walkers_per_direction": walkers, "design": probe.to_dict(),
           "bank_s": round(t_bank, 1),
           "load_average_at_start": [round(x, 2) for x in os.getloadavg()],
           "best_variant_rating": round(float(scores[:, :len(GRID)].mean(axis=2).max(axis=1)
                                              .mean()), 3),
           "identifiability": identifiability(scores, stars),
           "selectors": {}}
    curves = {}
    for name in selectors:
        t1 = time.perf_counter()
        res = run_selector(name, raters, bank, config_kw, seed)
        m = metrics(res["chosen"], scores, stars)
        curves[name] = m
        split = block1_split(res["chosen"][:, last1], scores, stars)
        ms = res["seconds"] * 1e3
        out["selectors"][name] = {
            "at": {label: {k: round(float(m[k][t - 1]), 3) for k in m}
                   for label, t in keys.items()},
            "selection_ms": {"p50": round(float(np.percentile(ms, 50)), 2),
                             "p99": round(float(np.percentile(ms, 99)), 2),
                             "max": round(float(ms.max()), 2), "n": int(ms.size)},
            "run_s": round(time.perf_counter() - t1, 1),
            "block1_last_by_rater": split,
        }
    out["curves"] = {name: {k: [None if np.isnan(x) else round(float(x), 4) for x in v]
                            for k, v in m.items()} for name, m in curves.items()}
    out["targets"] = {}  # issue 13's, per model-based selector, against Algorithm 1
    for name in (n for n in curves if n != "paper" and "paper" in curves):
        paper, model = curves["paper"], curves[name]
        out["targets"][name] = {
            "regret_ratio_block1_last": round(float(model["regret"][last1]
                                                    / paper["regret"][last1]), 3),
            "regret_ratio_ok": bool(model["regret"][last1] <= paper["regret"][last1] / 3),
            "l1_block1_last": round(float(model["l1"][last1]), 3),
            "l1_ok": bool(model["l1"][last1] <= 1.5),
            "selection_p99_ok": out["selectors"][name]["selection_ms"]["p99"] <= 50.0,
        }
    out["load_average_1_5_15"] = [round(x, 2) for x in os.getloadavg()]
    return out


def write_outputs(result: dict, folder: Path) -> None:
    """``selectors.json``, ``selectors.csv`` (the table) and ``selectors.png`` (the curves)."""
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    (folder / "selectors.json").write_text(json.dumps(result, indent=1) + "\n")
    with (folder / "selectors.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["selector", "at", "rating", "regret", "l1"])
        for name, s in result["selectors"].items():
            for label, v in s["at"].items():
                w.writerow([name, label, v["rating"], v["regret"], v["l1"]])
    fig, axes = plt.subplots(1, 3, figsize=(14, 4), constrained_layout=True)
    titles = {"rating": "noise-free rating of the chosen car", "regret": "regret",
              "l1": "L1 |θ − θ*|"}
    for ax, (key, title) in zip(axes, titles.items(), strict=True):
        for name, c in result["curves"].items():
            y = np.array([np.nan if v is None else v for v in c[key]])
            x = np.arange(1, len(y) + 1)
            ok = np.isfinite(y)
            ax.plot(x[ok], y[ok], marker=".", label=name)
        per = result["design"]["trials_per_block"]
        for b in range(per, len(y), per):
            ax.axvline(b + 0.5, color="0.85", lw=0.8)
        ax.set_title(title)
        ax.set_xlabel("trial")
        ax.legend()
    fig.suptitle(f"{result['raters']} simulated raters, seed {result['seed']} (mean over raters; "
                 "controls left out)")
    fig.savefig(folder / "selectors.png", dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--zoo", required=True, help="run folder, .safetensors or manifest")
    parser.add_argument("--n", type=int, default=124, help="simulated raters (124)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--walkers", type=int, default=8,
                        help="recorded behaviours per variant and direction (8)")
    parser.add_argument("--selectors", default=",".join(SELECTORS))
    parser.add_argument("--out", default=None, help="folder for the figure and the table")
    args = parser.parse_args(argv)
    from jaxcross.zoo import ZooError

    names = [s for s in args.selectors.split(",") if s]
    bad = [s for s in names if s not in SELECTORS]
    if bad or args.n < 1 or args.walkers < 1:
        print(f"error: selectors must be among {SELECTORS}, --n and --walkers ≥ 1",
              file=sys.stderr)
        return 2
    try:
        result = benchmark(args.zoo, args.n, args.seed, args.walkers, names)
    except (ZooError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.out:
        write_outputs(result, Path(args.out))
    shown = {k: v for k, v in result.items() if k != "curves"}
    print(json.dumps(shown, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
