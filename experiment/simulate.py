"""``python -m experiment simulate``: whole sessions with simulated participants, headless.

    python -m experiment simulate --zoo RUN --n 124 --out DIR [--seed S] [--preset paper]

Each simulated participant (``experiment.raters``) runs the real session logic
(``experiment.session``: Algorithm 1) and writes the real files (``experiment.storage``: the same
``session.json``, ``trials.csv`` and trajectories as a lab session, resumable the same way). The
trials of all participants that are due run together, in one batch (``experiment.batch``: the
evaluation's own greedy step, the car a zoo model or a human recording, the pedestrian the env's
walker in the participant's walking style, clamped to the screen as the keys are). Then
each participant rates their trial from its trajectory, and Algorithm 1 picks their next model.

At the end a summary says whether Algorithm 1 moved toward the raters' hidden preferences: each
rater's preferred θ* is the variant whose behaviour they would rate best (from a calibration run
of all 125 variants), and the summary compares first and last trials of the blocks. The hidden
preferences are saved in ``DIR/_simulated_raters.json`` (ignored by the analysis).

Files are written without fsync by default (``--fsync`` to enable): a killed process loses
nothing either way; fsync only guards against power loss, which a simulation can simply rerun.
"""

from __future__ import annotations

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from datetime import UTC, datetime, timedelta  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from experiment import raters as raters_mod  # noqa: E402
from experiment import storage, trials  # noqa: E402
from experiment.batch import BatchRunner  # noqa: E402
from experiment.design import (  # noqa: E402
    SessionConfig,
    add_design_arguments,
    check_zoo,
    design_from_args,
)
from experiment.session import DIRECTIONS, Session, TrialPlan  # noqa: E402
from jaxcross.spec import FIXED_NAME, variant_grid  # noqa: E402
from jaxcross.zoo import ZooError  # noqa: E402

FPS = 60


# ------------------------------------------------------------------------ calibration


def variant_behaviours(runner: BatchRunner, seed: int, n_walkers: int = 4,
                       fixed: bool = False) -> list[list[raters_mod.Behaviour]]:
    """How every variant (``variant_grid`` order; then the fixed model if ``fixed``) drives:
    one behaviour per direction and calibration walker, direction-major, all in one batch."""
    walkers = raters_mod.make_raters(n_walkers, seed=seed + 7_777)
    styles = [w.walker.vector() for w in walkers]
    draws = [w.walk_draws(0, runner.horizon) for w in walkers]
    models = [(v.name, v.theta) for v in variant_grid()]
    models += [(FIXED_NAME, None)] if fixed else []
    plans, rows = [], []
    for name, theta in models:
        for d in DIRECTIONS:
            for k in range(len(walkers)):
                plans.append(TrialPlan(1, 1, 1, "adaptive" if theta else "fixed", name, theta,
                                       d, "blue"))
                rows.append(k)
    trajectories = runner.run(plans, np.stack(styles)[rows], np.stack(draws)[rows])
    per = len(DIRECTIONS) * len(walkers)
    return [[raters_mod.behaviour(tr["car"], tr["pedestrian"], tr["outcome"])
             for tr in trajectories[j:j + per]] for j in range(0, len(trajectories), per)]


def variant_scores(rater, behaviours) -> np.ndarray:
    """float[len(behaviours), 3]: the rater's noise-free ratings of each variant, averaged over
    its behaviours (``variant_behaviours``)."""
    return np.array([np.mean([rater.preference.expected(b) for b in bs], axis=0)
                     for bs in behaviours])


def best_theta(scores: np.ndarray) -> tuple[int, int, int]:
    """The θ whose mean noise-free rating (``variant_scores``) is highest; ties go to the variant
    nearest linear."""
    total = scores[:125].sum(axis=1)
    near = [v for v, s in zip(variant_grid(), total, strict=True) if s >= total.max() - 1e-9]
    return min(near, key=lambda v: sum(map(abs, v.theta))).theta


def preferred_thetas(runner: BatchRunner, raters, seed: int) -> dict[str, tuple[int, int, int]]:
    """Each rater's θ*: the variant whose behaviour (both directions, a few walkers) they rate
    best without noise; ties go to the variant nearest linear."""
    behaviours = variant_behaviours(runner, seed)
    return {r.participant: best_theta(variant_scores(r, behaviours)) for r in raters}


# ------------------------------------------------------------------------ the simulation


def simulate(zoo_path, out, n: int, *, seed: int = 0, config_kw: dict | None = None,
             drives=None, durable: bool = False, calibrate: bool = True, prefix: str = "SIM",
             prior=None, log=print) -> dict:
    """Run (or resume) ``n`` simulated sessions into ``out``; returns the summary dict.
    ``prior``: a sessions folder for the bayes selector's population prior (``--prior``; the
    simulated participants themselves are left out of it)."""
    from experiment.drives import default_human_drives
    from experiment.prior import prior_source
    from jaxcross.core.dynamics import PED_DRAWS
    from jaxcross.zoo import load

    t0 = time.perf_counter()
    zoo = load(zoo_path)
    raters = raters_mod.make_raters(n, seed=seed, prefix=prefix)
    base = dict(config_kw or {})
    if base.get("preset") is None:
        base["preset"] = zoo_preset(zoo)
    probe = SessionConfig(**base, seed=0)
    check_zoo(zoo, probe)
    source = prior_source(prior, probe.selector, zoo.sha256)
    options = None if source is None else {"prior": source.prior([r.participant for r in raters])}
    drives = list(default_human_drives() if drives is None else drives)
    if not probe.uses_human_drives:
        drives = []
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)

    sessions, stores, skipped = {}, {}, []
    for r in raters:
        config = SessionConfig(**base, seed=int(np.random.SeedSequence((seed, r.index))
                                                .generate_state(1)[0] % (2**31 - 1)))
        try:
            store, session = storage.start_session(
                out, r.participant, config, zoo_sha256=zoo.sha256, drives=drives,
                info={"zoo": zoo.path.name, "simulated": True, "simulation_seed": seed},
                durable=durable, selector_options=options)
        except storage.SessionFinishedError:
            skipped.append(r.participant)
            continue
        sessions[r.participant], stores[r.participant] = session, store
    runner = BatchRunner(zoo, probe.preset, probe.max_steps, drives, shield=probe.shield,
                         horizon=probe.shield_horizon)
    t_setup = time.perf_counter() - t0
    by_name = {r.participant: r for r in raters}
    styles = np.stack([r.walker.vector() for r in raters])
    clock = {p: datetime.now(UTC) for p in sessions}
    try:
        while True:
            due = [p for p, s in sessions.items() if not s.finished]
            if not due:
                break
            plans: list[TrialPlan | None] = [None] * len(raters)
            draws = np.zeros((len(raters), runner.horizon, PED_DRAWS), np.float32)
            for p in due:
                r = by_name[p]
                plan = sessions[p].next_plan()
                plans[r.index] = plan
                draws[r.index] = r.walk_draws(plan.trial, runner.horizon)
            for p, tr in zip([r.participant for r in raters],
                             runner.run(plans, styles, draws), strict=True):
                if tr is None:
                    continue
                _finish_trial(by_name[p], sessions[p], stores[p], plans[by_name[p].index], tr,
                              clock)
        for p, store in stores.items():
            if sessions[p].finished and not store.meta.get("finished"):
                store.finish()
    finally:
        for store in stores.values():
            store.close()
    t_trials = time.perf_counter() - t0 - t_setup

    summary = {"participants": n, "selector": probe.selector,
               "prior": None if options is None else options["prior"].source,
               "ran": len(sessions),
               "already_finished": len(skipped),
               "setup_s": round(t_setup, 2), "trials_s": round(t_trials, 2)}
    if calibrate:
        t1 = time.perf_counter()
        best = preferred_thetas(runner, raters, seed)
        summary["calibration_s"] = round(time.perf_counter() - t1, 2)
        summary.update(_summary(out, raters, best, probe))
        storage.atomic_write(out / "_simulated_raters.json", (json.dumps({
            "seed": seed, "zoo_sha256": zoo.sha256,
            "raters": [{**r.describe(), "preferred_theta": list(best[r.participant])}
                       for r in raters]}, indent=1) + "\n").encode(), durable)
    summary["total_s"] = round(time.perf_counter() - t0, 2)
    log(_format_summary(summary))
    return summary


def zoo_preset(zoo) -> str:
    """The preset a zoo was trained in (its manifest's env.preset), else "paper"."""
    preset = (zoo.manifest.get("env") or {}).get("preset")
    return preset if preset in ("paper", "reference") else "paper"


def _finish_trial(rater, session: Session, store: storage.SessionStore, plan: TrialPlan,
                  tr: dict, clock: dict) -> None:
    dist = raters_mod.min_distance_px(tr["car"], tr["pedestrian"])
    b = raters_mod.behaviour(tr["car"], tr["pedestrian"], tr["outcome"], dist)
    answer = rater.rate(plan.trial, b, session.config.sliders == "snapped")
    ratings = session.record(answer["ratings"], plan)
    started = clock[rater.participant]
    ended = started + timedelta(seconds=tr["steps"] / FPS + answer["rt_safety_s"]
                                + answer["rt_av_s"])
    clock[rater.participant] = ended + timedelta(seconds=2)
    row = trials.trial_row(
        rater.participant, plan, ratings=ratings, rating_av=answer["rating_av"],
        rt_safety_s=answer["rt_safety_s"], rt_av_s=answer["rt_av_s"], outcome=tr["outcome"],
        steps=tr["steps"], started_at=started.isoformat(timespec="milliseconds"),
        ended_at=ended.isoformat(timespec="milliseconds"), min_distance_px=dist)
    trajectory = {**tr, "trial": plan.trial, "model": plan.model, "direction": plan.direction,
                  "colour": plan.colour, "pedestrian_control": "simulated"}
    store.append_trial(row, trajectory)


def _summary(out: Path, raters, best, config: SessionConfig) -> dict:
    """Mean |θ − θ*| (L1 over the three aspects) and ratings at the first vs the last adaptive
    trial of each block, over all simulated participants."""
    import csv

    first_d, last_d, first_r, last_r = [], [], [], []
    for r in raters:
        path = out / r.participant / storage.TRIALS_FILE
        if not path.is_file():
            continue
        with path.open(newline="") as fh:
            rows = [x for x in csv.DictReader(fh) if x["trial_type"] == "adaptive"]
        star = np.asarray(best[r.participant])
        for b in range(1, config.blocks + 1):
            block = [x for x in rows if int(x["block"]) == b]
            if len(block) < 2:
                continue
            for x, dists, rats in ((block[0], first_d, first_r), (block[-1], last_d, last_r)):
                th = np.array([int(x[f"theta_{a}"]) for a in raters_mod.ASPECTS])
                dists.append(np.abs(th - star).sum())
                rats.append(np.mean([float(x[f"rating_{a}"]) for a in raters_mod.ASPECTS]))
    stars = np.array(list(best.values()))
    return {
        "mean_theta_distance_first": round(float(np.mean(first_d)), 3) if first_d else None,
        "mean_theta_distance_last": round(float(np.mean(last_d)), 3) if last_d else None,
        "mean_rating_first": round(float(np.mean(first_r)), 3) if first_r else None,
        "mean_rating_last": round(float(np.mean(last_r)), 3) if last_r else None,
        "blocks_compared": len(first_d),
        "mean_preferred_theta": [round(float(v), 2) for v in stars.mean(axis=0)],
    }


_SELECTOR_LABEL = {"paper": "Algorithm 1", "bayes": "the bayes selector"}


def _format_summary(s: dict) -> str:
    lines = [f"simulated {s['ran']} session(s) ({s['already_finished']} already finished) in "
             f"{s.get('total_s', 0):.1f} s (setup {s['setup_s']:.1f} s, trials "
             f"{s['trials_s']:.1f} s, calibration {s.get('calibration_s', 0):.1f} s)"]
    if s.get("prior"):
        lines.append(f"population prior: {len(s['prior']['sessions'])} earlier session(s) "
                     f"from {s['prior']['folder']}")
    if s.get("blocks_compared"):
        lines.append(
            f"{_SELECTOR_LABEL.get(s['selector'], s['selector'])} vs the raters' hidden "
            f"preferred θ* (mean L1 |θ − θ*|, first → last "
            f"adaptive trial of {s['blocks_compared']} blocks): "
            f"{s['mean_theta_distance_first']:.2f} → {s['mean_theta_distance_last']:.2f}; "
            f"mean rating {s['mean_rating_first']:+.2f} → {s['mean_rating_last']:+.2f}; "
            f"mean θ* (speed, position, steering) = {tuple(s['mean_preferred_theta'])}")
        moved = s["mean_theta_distance_last"] < s["mean_theta_distance_first"]
        lines.append("→ moves toward the preferences" if moved else
                     "→ does NOT move toward the preferences (on average)")
    return "\n".join(lines)


# ------------------------------------------------------------------------ CLI


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--zoo", required=True, help="run folder, .safetensors or manifest")
    parser.add_argument("--n", type=int, default=124, help="simulated participants (124)")
    parser.add_argument("--out", required=True, help="sessions folder (one folder each)")
    parser.add_argument("--seed", type=int, default=0, help="simulation seed (0)")
    add_design_arguments(parser)
    parser.add_argument("--fsync", action="store_true", help="fsync every write (slower)")
    parser.add_argument("--no-calibrate", action="store_true",
                        help="skip the θ* calibration and the summary's preference check")
    parser.add_argument("--prefix", default="SIM", help="participant ID prefix (SIM)")


def main(args: argparse.Namespace) -> int:
    from experiment.drives import DriveError, load

    if args.n < 1:
        print("error: --n must be at least 1", file=sys.stderr)
        return 2
    try:
        storage.check_root(args.out)
        config_kw = design_from_args(args)
        SessionConfig(**{**config_kw, "preset": args.preset or "paper"})
        drives = load(args.drives) if args.drives else None
        simulate(args.zoo, args.out, args.n, seed=args.seed, config_kw=config_kw,
                 drives=drives, durable=args.fsync, calibrate=not args.no_calibrate,
                 prefix=args.prefix, prior=args.prior)
    except (ZooError, DriveError, storage.StorageError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


__all__ = ["BatchRunner", "simulate", "preferred_thetas", "FIXED_NAME"]
