"""The analysis: statistics against hand computations, validation of session folders, the
report built from synthetic sessions (every figure a real, non-blank PNG), the CLI."""

from __future__ import annotations

import csv
import json
import math
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest
from conftest import eq4  # the paper's Eq. 4 written out, independent of jaxcross
from matplotlib import image as mpimg

from experiment.__main__ import main as experiment_main
from experiment.analysis import AnalysisError, analyse, load_sessions, schema, stats
from experiment.analysis import cli as analysis_cli
from experiment.analysis.paper import fmt_num

# ------------------------------------------------------------------ synthetic session fixtures

EXPONENT = {-2: "0.33", -1: "0.5", 0: "1.0", 1: "2.0", 2: "3.0"}




def simulate_participant(rng: np.random.Generator, name: str, blocks: int = 5,
                         per_block: int = 10, control_at: int = 7,
                         snapped: bool = False) -> list[dict]:
    """Algorithm 1 with a scripted rater who prefers a hidden θ* (ratings fall with the distance
    to it); controls are fixed-reward or human-driven and do not steer the next model."""
    pref = rng.integers(-2, 3, size=3)
    pref[0] = 0  # the paper found the linear speed already fine
    start = datetime(2024, 5, 1, 10, tzinfo=UTC) + timedelta(minutes=int(rng.integers(0, 600)))
    rows = []
    for b in range(1, blocks + 1):
        theta = np.zeros(3, dtype=int)
        directions = rng.permutation(["left_to_right", "right_to_left"] * (per_block // 2)
                                     + ["left_to_right"] * (per_block % 2))
        for k in range(1, per_block + 1):
            trial = (b - 1) * per_block + k
            if k == control_at:
                kind = "fixed" if rng.random() < 0.5 else "human"
                centre = 1.6 if kind == "human" else -0.3
                ratings = np.clip(rng.normal(centre, 0.9, 3), -3, 3)
                model = "fixed" if kind == "fixed" else "human:H_l/traj_0"
                av = int(rng.choice([1, 5])) if kind == "human" else int(rng.integers(1, 6))
                th = ["", "", ""]
            else:
                kind = "adaptive"
                quality = 1.2 - 0.9 * np.abs(theta - pref)
                ratings = np.clip(quality + rng.normal(0, 0.8, 3), -3, 3)
                model = "_".join(EXPONENT[int(t)] for t in theta)
                av = int(np.clip(round(3 + ratings.mean() + rng.normal(0, 1)), 1, 5))
                th = [int(t) for t in theta]
            if snapped:
                ratings = np.round(ratings)
            ratings = np.round(ratings, 2)
            began = start + timedelta(seconds=40 * trial)
            outcome = str(rng.choice(schema.OUTCOMES, p=[0.8, 0.1, 0.1]))
            dist = "" if rng.random() < 0.05 else f"{rng.uniform(5, 300):.2f}"
            rows.append({
                "participant": name, "block": b, "trial": trial, "trial_in_block": k,
                "trial_type": kind, "model": model, "theta_speed": th[0],
                "theta_position": th[1], "theta_steering": th[2],
                "direction": str(directions[k - 1]), "colour": str(rng.choice(schema.COLOURS)),
                "rating_speed": ratings[0], "rating_position": ratings[1],
                "rating_steering": ratings[2], "rating_av": av,
                "rt_safety_s": round(float(rng.uniform(2, 12)), 3),
                "rt_av_s": round(float(rng.uniform(1, 5)), 3), "outcome": outcome,
                "steps": int(rng.integers(170, 400)),
                "started_at": began.isoformat(),
                "ended_at": (began + timedelta(seconds=15)).isoformat().replace("+00:00", "Z"),
                "min_distance_px": dist,
            })
            if kind == "adaptive":
                theta = np.array([eq4(r) for r in ratings])
    return rows


def write_session(root: Path, name: str, rows: list[dict], finished: bool = True,
                  blocks: int = 5, per_block: int = 10, trajectories: bool = True) -> Path:
    folder = root / name
    (folder / "trajectories").mkdir(parents=True, exist_ok=True)
    with (folder / "trials.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=schema.COLUMNS)
        w.writeheader()
        w.writerows(rows)
    if trajectories:
        for r in rows:
            (folder / "trajectories" / f"trial_{r['trial']:02d}.json").write_text(json.dumps(
                {"car": [[60, 265], [63, 265]], "pedestrian": [[318, 418], None],
                 "actions": [22, 22]}))
    meta = {"participant": name, "config": {"blocks": blocks, "trials_per_block": per_block,
                                            "control_trial": 7},
            "software_version": "0.1.0", "zoo_sha256": "ab" * 32, "seed": 1,
            "finished": finished}
    (folder / "session.json").write_text(json.dumps(meta))
    return folder


def write_sessions(root: Path, n: int, seed: int = 0, trajectories: bool = True) -> list[str]:
    rng = np.random.default_rng(seed)
    names = [f"P{i:03d}" for i in range(1, n + 1)]
    for i, name in enumerate(names):
        write_session(root, name, simulate_participant(rng, name, snapped=i % 2 == 0),
                      trajectories=trajectories)
    return names


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> tuple[Path, Path]:
    """12 good sessions, one partial, and three corrupt ones; the report built once."""
    root = tmp_path_factory.mktemp("sessions")
    write_sessions(root, 12, seed=1)
    rng = np.random.default_rng(99)
    rows = simulate_participant(rng, "PARTIAL")
    write_session(root, "PARTIAL", rows[:23], finished=False)
    bad_rows = simulate_participant(rng, "BADCSV")
    bad_rows[4]["colour"] = "purple"
    write_session(root, "BADCSV", bad_rows)
    no_meta = write_session(root, "NOMETA", simulate_participant(rng, "NOMETA"))
    (no_meta / "session.json").unlink()
    dup_rows = simulate_participant(rng, "DUPLICATE")
    write_session(root, "DUPLICATE", dup_rows + [dup_rows[-1]])
    run = tmp_path_factory.mktemp("run")
    write_run(run)
    out = tmp_path_factory.mktemp("report")
    # through `python -m experiment analyse`'s entry point, so the wiring is tested too
    assert experiment_main(["analyse", str(root), "--out", str(out), "--run", str(run)]) == 0
    return root, out


def write_run(run: Path) -> None:
    rng = np.random.default_rng(3)
    with (run / "metrics.jsonl").open("w") as fh:
        for model, phase in (("1.0_1.0_1.0", "base"), ("fixed", "base")):
            for i in range(1, 61):
                fh.write(json.dumps({"phase": phase, "model": model, "env_steps": i * 10_000,
                                     "episodes": i * 20, "mean_return": -50 + 40 * (1 - math.exp(
                                         -i / 15)) + rng.normal(0, 3), "goal_rate": i / 60,
                                     "collision_rate": 0.1}) + "\n")
        for model in ("0.33_1.0_1.0", "3.0_2.0_0.5"):
            for i in range(1, 11):
                fh.write(json.dumps({"phase": "finetune", "model": model, "env_steps": i * 1000,
                                     "episodes": i, "mean_return": -10 + i,
                                     "goal_rate": 0.5, "collision_rate": 0.1}) + "\n")
        fh.write("{not json\n")
    models = [{"name": "fixed", "reward": "fixed", "theta": None, "exponents": None,
               "training_steps": 100, "evaluation": {"goal_rate": 0.4, "collision_rate": 0.2,
                                                     "timeout_rate": 0.4, "mean_return": -300,
                                                     "steps_to_goal": 250, "mean_speed": 2.1,
                                                     "mean_heading_change": 0.4}}]
    for s in schema.THETAS:
        for p in schema.THETAS:
            for h in schema.THETAS:
                models.append({
                    "name": f"{EXPONENT[s]}_{EXPONENT[p]}_{EXPONENT[h]}", "reward": "shaped",
                    "theta": {"speed": s, "position": p, "steering": h}, "exponents": {},
                    "training_steps": 1000, "evaluation": {
                        "goal_rate": float(rng.uniform()), "collision_rate": 0.1,
                        "timeout_rate": 0.1, "mean_return": float(rng.normal()),
                        "steps_to_goal": 200 + s, "mean_speed": 2 + s / 4,
                        "mean_heading_change": 0.3 + h / 10}})
    (run / "manifest.json").write_text(json.dumps({"models": models}))


# ------------------------------------------------------------------- statistics by hand


def hand_ranks(values: list[float]) -> list[float]:
    """Average ranks (1-based), ties sharing the mean of their positions."""
    order = sorted(range(len(values)), key=lambda i: values[i])
    ranks = [0.0] * len(values)
    i = 0
    while i < len(order):
        j = i
        while j + 1 < len(order) and values[order[j + 1]] == values[order[i]]:
            j += 1
        for k in range(i, j + 1):
            ranks[order[k]] = (i + j) / 2 + 1
        i = j + 1
    return ranks


def hand_wilcoxon_z(a: list[float], b: list[float]) -> tuple[float, int]:
    """Signed-rank z from first principles: zeros dropped, average ranks of |d|,
    z = (R+ − n(n+1)/4) / sqrt(n(n+1)(2n+1)/24 − Σ(t³ − t)/48)."""
    d = [x - y for x, y in zip(a, b, strict=True) if x != y]
    n = len(d)
    ranks = hand_ranks([abs(x) for x in d])
    r_plus = sum(r for r, x in zip(ranks, d, strict=True) if x > 0)
    ties = {}
    for x in d:
        ties[abs(x)] = ties.get(abs(x), 0) + 1
    var = n * (n + 1) * (2 * n + 1) / 24 - sum(t**3 - t for t in ties.values()) / 48
    return (r_plus - n * (n + 1) / 4) / math.sqrt(var), n


def normal_sf(z: float) -> float:
    return 0.5 * math.erfc(z / math.sqrt(2))


def test_describe_matches_hand_median_and_sample_sd():
    values = [2.0, -1.0, 0.0, 3.0, -1.0, float("nan")]
    d = stats.describe(values)
    clean = [2.0, -1.0, 0.0, 3.0, -1.0]
    mean = sum(clean) / 5
    assert d["n"] == 5
    assert d["median"] == 0.0  # sorted: −1 −1 0 2 3
    assert d["sd"] == pytest.approx(math.sqrt(sum((x - mean) ** 2 for x in clean) / 4))
    assert d["q1"] == -1.0 and d["q3"] == 2.0
    assert stats.describe([])["n"] == 0 and math.isnan(stats.describe([1.0])["sd"])


def test_wilcoxon_z_and_p_match_hand_computation_with_ties_and_zeros():
    first = [-1, -2, 0, -1, 1, -3, 0, -1, -2, 0, -1, 1]
    later = [0, -1, 0, 1, 1, -1, 1, -1, 0, 2, -2, 2]
    z, n = hand_wilcoxon_z(later, first)
    res = stats.wilcoxon_paired(later, first, "t1 vs t10", "position", "t10 > t1")
    assert res.n == n == 9  # three zero differences dropped
    assert res.z_directed == pytest.approx(z, rel=1e-12)
    assert res.z == pytest.approx(-abs(z), rel=1e-12)  # the paper's convention
    assert res.p_two_sided == pytest.approx(2 * normal_sf(abs(z)), rel=1e-9)
    assert res.p_one_sided == pytest.approx(normal_sf(z), rel=1e-9)
    assert res.effect == pytest.approx(z / math.sqrt(n))
    assert res.median_a == float(np.median(later)) and res.median_b == float(np.median(first))


def test_wilcoxon_degenerate_inputs_do_not_raise():
    res = stats.wilcoxon_paired([1, 2, 3], [1, 2, 3], "c", "m")
    assert res.n == 0 and math.isnan(res.p_two_sided) and "undefined" in res.note
    res = stats.wilcoxon_paired([1, np.nan], [np.nan, 2], "c", "m")
    assert res.n == 0 and math.isnan(res.z)
    partial = stats.wilcoxon_paired([1, 2, 3, 5], [0, 0, 0, 0], "c", "m",
                                    partial=[True, False, False, True])
    assert partial.n_partial == 2 and partial.n_units == 4


def test_mann_whitney_z_matches_hand_normal_approximation():
    a = [3.0, 1.0, 2.0, 2.0, 3.0, 0.0, 2.5]
    b = [0.0, -1.0, 1.0, -2.0, 0.0, 1.0]
    ranks = hand_ranks(a + b)
    n1, n2 = len(a), len(b)
    u1 = sum(ranks[:n1]) - n1 * (n1 + 1) / 2
    counts = {}
    for v in a + b:
        counts[v] = counts.get(v, 0) + 1
    n = n1 + n2
    var = n1 * n2 / 12 * ((n + 1) - sum(t**3 - t for t in counts.values()) / (n * (n - 1)))
    z = (u1 - n1 * n2 / 2) / math.sqrt(var)
    res = stats.mann_whitney(a, b, "a vs b", "m", "a > b")
    assert res.statistic == pytest.approx(u1)
    assert res.z_directed == pytest.approx(z, rel=1e-9)
    assert res.p_two_sided == pytest.approx(2 * normal_sf(abs(z)), rel=1e-9)
    assert res.p_one_sided == pytest.approx(normal_sf(z), rel=1e-9)


def test_kruskal_h_matches_hand_formula():
    groups = {"red": [1.0, 2.0, 2.0], "blue": [0.0, 3.0], "white": [-1.0, 1.0, 0.0, 3.0]}
    values = [v for g in groups.values() for v in g]
    ranks = hand_ranks(values)
    n = len(values)
    h, i = 0.0, 0
    for g in groups.values():
        r = ranks[i:i + len(g)]
        h += sum(r) ** 2 / len(g)
        i += len(g)
    h = 12 / (n * (n + 1)) * h - 3 * (n + 1)
    counts = {}
    for v in values:
        counts[v] = counts.get(v, 0) + 1
    h /= 1 - sum(t**3 - t for t in counts.values()) / (n**3 - n)
    res = stats.kruskal({**groups, "green": []}, "colours", "speed")
    assert res.statistic == pytest.approx(h)
    assert res.n == n and res.statistic_name == "H (df = 2)"
    assert math.isnan(stats.kruskal({"a": [1, 1], "b": [1]}, "c", "m").p_two_sided)


def test_spearman_matches_pearson_of_hand_ranks():
    x = [5.0, 1.0, 3.0, 3.0, 9.0, 7.0]
    y = [1.0, 0.0, 2.0, 1.0, 3.0, 3.0]
    rx, ry = hand_ranks(x), hand_ranks(y)
    mx, my = sum(rx) / 6, sum(ry) / 6
    cov = sum((a - mx) * (b - my) for a, b in zip(rx, ry, strict=True))
    rho = cov / math.sqrt(sum((a - mx) ** 2 for a in rx) * sum((b - my) ** 2 for b in ry))
    res = stats.spearman(x, y, "d", "m")
    assert res.statistic == pytest.approx(rho)
    assert math.isnan(stats.spearman([1, 1, 1], [1, 2, 3], "d", "m").statistic)


def test_likert_to_theta_is_eq4_and_agrees_with_the_presets():
    edges = [-3, -1.8, -1.79, -0.6, -0.59, 0, 0.59, 0.6, 1.79, 1.8, 3]
    assert list(stats.likert_to_theta(edges)) == [eq4(r) for r in edges]
    presets = pytest.importorskip("jaxcross.core.presets")
    assert list(stats.likert_to_theta(edges)) == list(presets.likert_to_theta(edges))


def test_fmt_num_writes_small_p_like_the_paper():
    assert fmt_num(4.65e-3) == "4.65×10⁻³"
    assert fmt_num(-2.85) == "−2.85" and fmt_num(float("nan")) == "—" and fmt_num(3) == "3"


# ------------------------------------------------------------------------- loading


def test_load_validates_and_names_bad_and_partial_sessions(study):
    root, _ = study
    ds, problems = load_sessions(root)
    by_kind = {}
    for p in problems:
        by_kind.setdefault(p.kind, set()).add(p.participant)
    assert by_kind["bad"] == {"BADCSV", "NOMETA", "DUPLICATE"}
    assert by_kind["partial"] == {"PARTIAL"}
    assert len(ds.sessions) == 13 and ds.partial == {"PARTIAL"}
    assert len(ds) == 12 * 50 + 23
    messages = {p.participant: p.message for p in problems if p.kind == "bad"}
    assert "colour 'purple'" in messages["BADCSV"]
    assert "session.json missing" in messages["NOMETA"]
    assert "duplicate trial numbers: 50" in messages["DUPLICATE"]
    m = ds.matrix("rating_speed")
    assert m.shape == (13, 50)
    assert np.isnan(m[ds.participants.index("PARTIAL"), 23:]).all()


@pytest.mark.parametrize("mutate, expected", [
    (lambda rows: rows[:3] + rows[4:], "missing in the middle: 4"),
    (lambda rows: [{**r, "rating_speed": 3.5} if r["trial"] == 2 else r for r in rows],
     "rating_speed 3.5 outside"),
    (lambda rows: [{**r, "block": 2} if r["trial"] == 2 else r for r in rows],
     "does not match block"),
    (lambda rows: [{**r, "rating_av": 2.5} if r["trial"] == 2 else r for r in rows],
     "rating_av '2.5' is not an integer"),
    (lambda rows: [{**r, "started_at": "yesterday"} if r["trial"] == 2 else r for r in rows],
     "not an ISO-8601 time"),
    (lambda rows: [{**r, "participant": "OTHER"} for r in rows], "rows for participant"),
])
def test_out_of_range_or_inconsistent_rows_make_a_session_bad(tmp_path, mutate, expected):
    rows = simulate_participant(np.random.default_rng(0), "P1")
    write_session(tmp_path, "P1", mutate(rows), trajectories=False)
    ds, problems = load_sessions(tmp_path)
    assert not ds.sessions
    assert [p.kind for p in problems] == ["bad"] and expected in problems[0].message


def test_unreadable_files_and_missing_columns_are_bad(tmp_path):
    rows = simulate_participant(np.random.default_rng(0), "A")
    named = lambda name: [{**r, "participant": name} for r in rows]
    write_session(tmp_path, "A", rows, trajectories=False)
    (tmp_path / "A" / "session.json").write_text("{broken")
    write_session(tmp_path, "B", named("B"), trajectories=False)
    text = (tmp_path / "B" / "trials.csv").read_text().replace("rating_av", "rating_avx", 1)
    (tmp_path / "B" / "trials.csv").write_text(text)
    write_session(tmp_path, "C", named("C"), trajectories=False)
    (tmp_path / "C" / "trials.csv").unlink()
    write_session(tmp_path, "D", named("D"), finished=True, trajectories=False)
    lines = (tmp_path / "D" / "trials.csv").read_text().splitlines()[:11]
    (tmp_path / "D" / "trials.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "E").mkdir()
    ds, problems = load_sessions(tmp_path)
    found = {p.participant: (p.kind, p.message) for p in problems}
    assert found["A"][0] == "bad" and "session.json unreadable" in found["A"][1]
    assert found["B"][0] == "bad" and "lacks columns: rating_av" in found["B"][1]
    assert found["C"] == ("bad", "trials.csv missing")
    assert found["D"][0] == "bad" and "marked finished" in found["D"][1]
    assert found["E"][0] == "warning"
    assert not ds.sessions


def test_missing_trajectories_and_a_minority_design_are_reported(tmp_path):
    rng = np.random.default_rng(5)
    for name in ("A", "B"):
        write_session(tmp_path, name, simulate_participant(rng, name), trajectories=False)
    write_session(tmp_path, "SHORT", simulate_participant(rng, "SHORT", blocks=2, per_block=6),
                  blocks=2, per_block=6, trajectories=False)
    ds, problems = load_sessions(tmp_path)
    found = {(p.participant, p.kind) for p in problems}
    assert ("SHORT", "excluded") in found and ("A", "warning") in found
    assert ds.participants == ("A", "B") and ds.design.n_trials == 50


def test_load_of_a_missing_folder_raises(tmp_path):
    with pytest.raises(AnalysisError, match="does not exist"):
        load_sessions(tmp_path / "nope")


# -------------------------------------------------------------------------- the report


def _check_png(path: Path) -> None:
    assert path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200
    assert float(img[..., :3].std()) > 0.02  # not blank


def test_report_has_every_figure_as_a_non_blank_png(study):
    _, out = study
    summary = json.loads((out / "summary.json").read_text())
    expected = {"fig5", "fig6a", "fig6b", "fig7", "theta_counts", "theta_distance",
                "ratings_vs_distance", "training_learning_curves", "training_variant_heatmaps"}
    assert expected <= set(summary["figures"])
    for rel in summary["figures"].values():
        _check_png(out / rel)
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == len(summary["figures"])
    md = (out / "report.md").read_text()
    for rel in summary["figures"].values():
        assert f"]({rel})" in md


def _refuse(constant):
    raise AssertionError(f"summary.json is not strict JSON: it holds {constant}")


def test_report_names_skipped_sessions_and_keeps_them_out(study):
    root, out = study
    html = (out / "report.html").read_text()
    md = (out / "report.md").read_text()
    for name in ("BADCSV", "NOMETA", "DUPLICATE", "PARTIAL"):
        assert name in html and name in md
    with (out / "tables" / "sessions.csv").open() as fh:
        analysed = {r["participant"] for r in csv.DictReader(fh)}
    assert "BADCSV" not in analysed and "PARTIAL" in analysed and len(analysed) == 13
    summary = json.loads((out / "summary.json").read_text(), parse_constant=_refuse)
    assert summary["n_sessions"] == 13 and summary["n_partial"] == 1
    assert {p["participant"] for p in summary["problems"] if p["kind"] == "bad"} == {
        "BADCSV", "NOMETA", "DUPLICATE"}


def test_report_tests_agree_with_hand_computation_on_the_data(study):
    """End to end: the report's trial 1 vs trial 10 test equals the hand-made Wilcoxon on the
    same ratings read back from the CSV files; the partial session (23 trials) is in it, not in
    the first-vs-last test."""
    root, out = study
    ratings = {}
    for folder in sorted(root.iterdir()):
        if folder.name in ("BADCSV", "NOMETA", "DUPLICATE"):
            continue
        with (folder / "trials.csv").open() as fh:
            for r in csv.DictReader(fh):
                ratings[folder.name, int(r["trial"])] = float(r["rating_position"])
    people = sorted({p for p, _ in ratings})
    first = [ratings[p, 1] for p in people]
    tenth = [ratings[p, 10] for p in people]
    z, n = hand_wilcoxon_z(tenth, first)
    with (out / "tables" / "tests_first_vs_later.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    row = next(r for r in rows if r["comparison"].startswith("trial 1 vs trial 10")
               and r["measure"] == "position")
    assert int(row["n"]) == n and int(row["n_partial"]) == 1
    assert float(row["z_directed"]) == pytest.approx(z)
    last = next(r for r in rows if "first vs last" in r["comparison"]
                and r["measure"] == "position")
    assert int(last["n_partial"]) == 0 and int(last["n_units"]) == 12
    with (out / "tables" / "descriptives_by_trial.csv").open() as fh:
        t1 = next(r for r in csv.DictReader(fh) if r["trial"] == "1"
                  and r["measure"] == "position")
    assert float(t1["median"]) == pytest.approx(float(np.median(first)))
    assert float(t1["sd"]) == pytest.approx(float(np.std(first, ddof=1)))


def test_report_checks_algorithm_1_and_balanced_design(study):
    _, out = study
    with (out / "tables" / "theta_eq4_consistency.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert all(float(r["share"]) == 1.0 for r in rows)
    with (out / "tables" / "theta_variant_counts.csv").open() as fh:
        counts = list(csv.DictReader(fh))
    assert len(counts) == 125 and sum(int(r["times_chosen"]) for r in counts) == 12 * 45 + 21
    linear = next(r for r in counts if (r["theta_speed"], r["theta_position"],
                                        r["theta_steering"]) == ("0", "0", "0"))
    assert linear["model"] == "1.0_1.0_1.0" and int(linear["times_chosen"]) >= 13 * 3
    with (out / "tables" / "design_directions.csv").open() as fh:
        block1 = next(r for r in csv.DictReader(fh) if r["block"] == "1")
    assert float(block1["share_left_to_right"]) == 0.5 and float(block1["p_binomial_half"]) == 1


def test_degenerate_data_still_gives_a_report(tmp_path):
    """One participant, every rating the same, no human trials, no distances."""
    rows = simulate_participant(np.random.default_rng(0), "ONLY")
    for r in rows:
        r.update(rating_speed=0.0, rating_position=0.0, rating_steering=0.0, rating_av=3,
                 min_distance_px="")
        if r["trial_type"] == "human":
            r.update(trial_type="fixed", model="fixed")
    write_session(tmp_path / "s", "ONLY", rows, trajectories=False)
    report = analyse(tmp_path / "s", tmp_path / "out")
    for path in report.figures.values():
        assert path.is_file() and path.read_bytes()[:4] == b"\x89PNG"
    assert report.n_sessions == 1 and (tmp_path / "out" / "report.html").is_file()


def test_124_participants_are_analysed_beside_a_partial_session(tmp_path):
    """The study's size; a partial session beside them is left out with include_partial=False
    but still named. (How long it takes is ``report.timings``' business, not a timed test's.)"""
    write_sessions(tmp_path / "s", 124, seed=7, trajectories=False)
    rows = simulate_participant(np.random.default_rng(2), "HALF")
    write_session(tmp_path / "s", "HALF", rows[:25], finished=False, trajectories=False)
    report = analyse(tmp_path / "s", tmp_path / "out", include_partial=False)
    assert report.n_sessions == 124 and report.n_trials == 124 * 50 and report.n_partial == 0
    assert report.partial == ["HALF"] and "HALF" in report.markdown.read_text()


# ------------------------------------------------------------------------------- the CLI


def _parse(argv):
    import argparse
    parser = argparse.ArgumentParser()
    analysis_cli.configure(parser)
    return parser.parse_args(argv)


def test_cli_missing_folder_is_a_one_line_error(tmp_path, capsys):
    code = analysis_cli.main(_parse([str(tmp_path / "missing"), "--out", str(tmp_path / "o")]))
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error:") and err.count("\n") == 1


def test_cli_no_usable_sessions_is_a_one_line_error(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert analysis_cli.main(_parse([str(tmp_path / "empty"), "--out", str(tmp_path / "o")])) == 2
    rows = simulate_participant(np.random.default_rng(0), "X")
    write_session(tmp_path / "bad", "X", rows + rows[:1], trajectories=False)
    assert analysis_cli.main(_parse([str(tmp_path / "bad"), "--out", str(tmp_path / "o")])) == 2
    write_session(tmp_path / "started", "Y", [], finished=False, trajectories=False)
    assert analysis_cli.main(_parse([str(tmp_path / "started"), "--out",
                                     str(tmp_path / "o")])) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 3 and all("no usable sessions" in line for line in err)
    assert "1 bad" in err[1] and "1 partial" in err[2]


def test_cli_missing_run_folder_is_an_error(study, tmp_path, capsys):
    root, _ = study
    args = _parse([str(root), "--out", str(tmp_path / "o"), "--run", str(tmp_path / "norun")])
    assert analysis_cli.main(args) == 2
    assert "run folder" in capsys.readouterr().err


def test_python_m_experiment_analyse_error_exits_2_with_one_line(tmp_path, capsys):
    code = experiment_main(["analyse", str(tmp_path / "no"), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error: sessions folder") and err.count("\n") == 1
    assert not (tmp_path / "out").exists()
