"""Issue 12, the experiment / zoo / evaluate parts: each test names the item it pins.

Where the promise is "one line on stderr, exit code 2, nothing written", the test runs the real
command in a subprocess and checks exactly that.
"""

from __future__ import annotations

import argparse
import hashlib
import html
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
import safetensors.numpy as stnp
from test_analysis import simulate_participant, write_session
from test_simulate import build_zoo  # all 126 names: a session gets as far as writing
from test_zoo import MODELS, edit_manifest, make_weights, save_small

from experiment.analysis import load_sessions
from jaxcross import zoo
from jaxcross.zoo import ZooError

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"


def run_cli(*args: str, timeout: float = 300, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    env = os.environ | {"SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy",
                        "MPLBACKEND": "Agg", "JAX_PLATFORMS": "cpu"}
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=cwd,
                          timeout=timeout, env=env)


def assert_one_line_error(done: subprocess.CompletedProcess, code: int = 2) -> str:
    err = done.stderr.strip()
    assert done.returncode == code, (done.returncode, done.stderr[-2000:])
    assert err.startswith("error:") and "\n" not in err, done.stderr[-2000:]
    assert "Traceback" not in done.stderr
    return err


# --------------------------------------------------------------- item 1: a torn last row


def _torn_session(root: Path, name: str, keep: int, cut: int) -> Path:
    """A session a crash left with ``keep`` complete rows and the next row cut ``cut`` bytes
    before its newline."""
    rows = simulate_participant(np.random.default_rng(3), name)
    folder = write_session(root, name, rows[: keep + 1], finished=False, trajectories=False)
    data = (folder / "trials.csv").read_bytes()
    (folder / "trials.csv").write_bytes(data[: len(data) - 1 - cut])
    return folder


@pytest.mark.parametrize("cut", [40, 1])  # mid-row, and inside the last cell (fields all there)
def test_item1_analysis_uses_the_complete_rows_of_a_torn_session(tmp_path, cut):
    _torn_session(tmp_path, "T1", keep=6, cut=cut)
    ds, problems = load_sessions(tmp_path)
    assert ds.participants == ("T1",) and len(ds) == 6
    assert list(ds["trial"]) == [1, 2, 3, 4, 5, 6]
    found = [(p.kind, p.message) for p in problems]
    assert not [m for k, m in found if k == "bad"], found
    assert any(k == "warning" and "ends in a torn row" in m for k, m in found), found
    assert any(k == "partial" and "6 of 50 trials" in m for k, m in found), found


@pytest.fixture(scope="module")
def analysed(tmp_path_factory) -> tuple[subprocess.CompletedProcess, Path]:
    """`python -m experiment analyse` over two complete sessions and one a crash tore."""
    root = tmp_path_factory.mktemp("analysed")
    sessions = root / "sessions"
    for i, name in enumerate(("P1", "P2")):
        write_session(sessions, name, simulate_participant(np.random.default_rng(i), name),
                      trajectories=False)
    _torn_session(sessions, "T1", keep=6, cut=40)
    done = run_cli("-m", "experiment", "analyse", str(sessions), "--out", str(root / "r"))
    return done, root / "r"


def test_item1_python_m_experiment_analyse_reports_the_torn_tail(analysed):
    done, report = analysed
    assert done.returncode == 0, done.stderr[-2000:]
    assert "analysed 3 sessions (1 partial)" in done.stdout
    summary = json.loads((report / "summary.json").read_text())
    torn = [p for p in summary["problems"] if p["participant"] == "T1" and "torn" in p["message"]]
    assert torn and torn[0]["kind"] == "warning"
    assert "torn row" in (report / "report.html").read_text()


# --------------------------------------------------------------- item 2: zoo integrity


@pytest.fixture
def run(tmp_path) -> Path:
    save_small(tmp_path / "run")
    return tmp_path / "run"


def _manifest(run: Path) -> dict:
    return json.loads((run / "manifest.json").read_text())


def test_item2_swapped_manifest_entries_are_refused(run):
    models = _manifest(run)["models"]
    models[1], models[2] = models[2], models[1]  # whole entries, their hashes with them
    edit_manifest(run, models=models)
    with pytest.raises(ZooError, match=r"models\[1\] \('0.33_0.5_3.0'\) is bound to the "
                                       r"weights at index 2, not 1 — manifest entries swapped"):
        zoo.load(run)


def test_item2_swapped_names_and_any_manifest_edit_are_refused(run):
    pristine = (run / "manifest.json").read_bytes()
    models = _manifest(run)["models"]
    models[1]["name"], models[2]["name"] = models[2]["name"], models[1]["name"]
    models[1]["theta"], models[2]["theta"] = models[2]["theta"], models[1]["theta"]
    edits = [
        {"models": models},  # names and θ swapped, each entry keeps its weights' hash
        {"network": _manifest(run)["network"] | {"input_scale": [2.0] * 14}},
        {"env": {"preset": "paper"}},
    ]
    for change in edits:
        (run / "manifest.json").write_bytes(pristine)
        edit_manifest(run, **change)
        with pytest.raises(ZooError, match="does not match its manifest_sha256 — edited"):
            zoo.load(run)
    (run / "manifest.json").write_bytes(pristine)
    reformatted = json.dumps(json.loads(pristine), indent=None, sort_keys=True)
    (run / "manifest.json").write_text(reformatted)  # whitespace and key order do not count
    assert zoo.load(run).verified


def test_item2_model_hashes_and_manifest_hash_are_required(run):
    models = _manifest(run)["models"]
    del models[0]["sha256"]
    edit_manifest(run, models=models)
    with pytest.raises(ZooError, match=r"models\[0\] \('fixed'\) has no sha256"):
        zoo.load(run)
    save_small(run)
    manifest = _manifest(run)
    del manifest["manifest_sha256"]
    (run / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ZooError, match="has no manifest_sha256"):
        zoo.load(run)


def model_sha(tensors: dict, i: int, n_layers: int = 3) -> str:
    """sha256 of model i's float32 bytes, layer0.weight, layer0.bias, layer1.weight, ..."""
    h = hashlib.sha256()
    for k in range(n_layers):
        h.update(np.ascontiguousarray(tensors[f"layer{k}.weight"][i]).tobytes())
        h.update(np.ascontiguousarray(tensors[f"layer{k}.bias"][i]).tobytes())
    return h.hexdigest()


def test_item2_every_saved_model_carries_its_weights_hash(run):
    weights = make_weights(len(MODELS))
    for i, entry in enumerate(_manifest(run)["models"]):
        assert entry["sha256"] == model_sha(weights, i)


@pytest.fixture
def published_copy(tmp_path) -> Path:
    if not (SHARED_DATA / "reference_zoo.safetensors").exists():
        pytest.skip(f"the study's published zoo is not at {SHARED_DATA}")
    for suffix in (".safetensors", ".json"):
        src = SHARED_DATA / f"reference_zoo{suffix}"
        (tmp_path / src.name).write_bytes(src.read_bytes())
    return tmp_path / "reference_zoo.safetensors"


def _flip_last_model_byte(path: Path) -> None:
    blob = bytearray(path.read_bytes())
    blob[-5] ^= 0x10
    path.write_bytes(bytes(blob))


def test_item2_published_format_without_shas_and_a_flipped_byte_is_refused(published_copy):
    legacy_path = published_copy.with_suffix(".json")
    legacy = json.loads(legacy_path.read_text())
    for m in legacy["order"]:
        del m["sha"]
    legacy_path.write_text(json.dumps(legacy))
    _flip_last_model_byte(published_copy)
    with pytest.raises(ZooError, match=r"order\[0\] \('maskedDQN'\) has no sha256"):
        zoo.load(published_copy)
    done = run_cli("-m", "jaxcross.zoo", str(published_copy), timeout=120)
    assert "has no sha256" in assert_one_line_error(done, code=1)
    assert "per-model hashes checked" not in done.stdout


def test_item2_published_manifest_is_pinned(published_copy):
    legacy_path = published_copy.with_suffix(".json")
    pristine = legacy_path.read_text()
    legacy = json.loads(pristine)
    order = legacy["order"]
    order[1]["name"], order[2]["name"] = order[2]["name"], order[1]["name"]
    order[1]["theta"], order[2]["theta"] = order[2]["theta"], order[1]["theta"]
    order[1]["exponents"], order[2]["exponents"] = order[2]["exponents"], order[1]["exponents"]
    legacy_path.write_text(json.dumps(legacy))  # the shas stay with the weights they describe
    with pytest.raises(ZooError, match="is not the published zoo's manifest"):
        zoo.load(published_copy)
    legacy_path.write_text(pristine)
    published = zoo.load(published_copy)
    assert published.verified and published.manifest["sha256"] == published.sha256


def test_item2_other_published_format_files_bind_each_name_to_its_weights(published_copy):
    """Not the study's file (a byte changed, its sha updated): per-model hashes must match,
    swapped entries are refused, and a name must agree with its θ."""
    _flip_last_model_byte(published_copy)
    legacy_path = published_copy.with_suffix(".json")
    legacy = json.loads(legacy_path.read_text())
    tensors = stnp.load(published_copy.read_bytes())
    legacy["order"][-1]["sha"] = model_sha(tensors, 125)[:12]
    legacy_path.write_text(json.dumps(legacy))
    loaded = zoo.load(published_copy)
    assert not loaded.verified and len(loaded) == 126

    order = legacy["order"]
    order[1], order[2] = order[2], order[1]
    legacy_path.write_text(json.dumps(legacy))
    with pytest.raises(ZooError, match=r"order\[1\] .* bound to the weights at index 2"):
        zoo.load(published_copy)
    order[1], order[2] = order[2], order[1]
    order[1]["name"] = order[2]["name"]
    order[2]["name"] = "maskedDQN_0.33_0.33_0.33"
    legacy_path.write_text(json.dumps(legacy))
    with pytest.raises(ZooError, match="name does not agree with its reward, θ"):
        zoo.load(published_copy)


# --------------------------------------------------------------- item 5: deterministic export


def test_item5_identical_exports_have_identical_bytes(tmp_path):
    """The safetensors header's __metadata__ comes from a hash map whose order changes from
    process to process; six processes must still write the same bytes."""
    code = (
        "import sys, hashlib\n"
        "sys.path.insert(0, 'tests')\n"
        "from pathlib import Path\n"
        "from test_zoo import save_small\n"
        "out = Path(sys.argv[1])\n"
        "save_small(out)\n"
        "print(hashlib.sha256((out / 'zoo.safetensors').read_bytes()).hexdigest(),"
        " hashlib.sha256((out / 'manifest.json').read_bytes()).hexdigest())\n"
    )
    digests = set()
    for i in range(6):
        done = run_cli("-c", code, str(tmp_path / f"run{i}"), timeout=120)
        assert done.returncode == 0, done.stderr[-2000:]
        digests.add(done.stdout.strip())
    assert len(digests) == 1, digests
    assert zoo.load(tmp_path / "run0").verified


# --------------------------------------------------------------- item 8: deep manifests


@pytest.fixture
def deep_zoo(tmp_path) -> Path:
    """A zoo folder whose manifest nests 100,000 lists deep (json raises RecursionError)."""
    folder = tmp_path / "deep"
    save_small(folder)
    (folder / "manifest.json").write_text(
        '{"format": "jaxcross-zoo", "env": ' + "[" * 100_000 + "]" * 100_000 + "}")
    return folder


def test_item8_deeply_nested_manifest_is_a_one_line_error_in_jaxcross_zoo(deep_zoo):
    with pytest.raises(ZooError, match="nested too deeply"):
        zoo.load(deep_zoo)
    done = run_cli("-m", "jaxcross.zoo", str(deep_zoo), timeout=120)
    assert "nested too deeply" in assert_one_line_error(done, code=1)


# --------------------------------------------------------------- item 8: --out and outputs


def unprivileged(args: list[str]) -> list[str]:
    """``args`` run as nobody when the tests run as root (root writes to a read-only folder
    anyway); skips where that is not possible."""
    if os.geteuid() != 0:
        return args
    if shutil.which("setpriv") is None:
        pytest.skip("running as root without setpriv: a read-only folder cannot be made")
    drop = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups"]
    probe = subprocess.run([*drop, sys.executable, "-c", "import experiment, jaxcross"],
                           capture_output=True, cwd=ROOT, timeout=120)
    if probe.returncode != 0:  # e.g. a checkout inside a folder only root may enter
        pytest.skip("running as root, and nobody cannot run this checkout's Python here")
    return [*drop, *args]


@pytest.fixture
def read_only_out():
    """(zoo, read-only folder) in a folder anyone can read (tmp_path's parents are root's)."""
    base = Path(tempfile.mkdtemp(prefix="jaxcross-ro-"))
    try:
        base.chmod(0o755)
        build_zoo(base / "zoo")
        for p in [base / "zoo", *(base / "zoo").iterdir()]:
            p.chmod(0o755 if p.is_dir() else 0o644)
        (base / "ro").mkdir(mode=0o555)
        (base / "ro").chmod(0o555)
        yield base / "zoo", base / "ro"
    finally:
        (base / "ro").chmod(0o755)
        shutil.rmtree(base)


@pytest.mark.parametrize("command", ["run", "simulate"])
def test_item8_read_only_out_is_a_one_line_error(read_only_out, command):
    zoo_dir, ro = read_only_out
    extra = ["--participant", "P1"] if command == "run" else ["--n", "2"]
    args = unprivileged([sys.executable, "-m", "experiment", command, "--zoo", str(zoo_dir),
                         "--out", str(ro / "sessions"), *extra])
    env = os.environ | {"SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy",
                        "JAX_PLATFORMS": "cpu", "HOME": str(ro)}
    done = subprocess.run(args, capture_output=True, text=True, cwd=ROOT, timeout=300, env=env)
    err = assert_one_line_error(done)
    assert f"sessions folder {ro / 'sessions'} cannot be made: {ro} is not writable" in err
    assert not list(ro.iterdir())


@pytest.mark.parametrize("command", ["run", "simulate"])
def test_item8_out_that_is_a_file_is_a_one_line_error(tmp_path, command):
    build_zoo(tmp_path / "zoo")
    (tmp_path / "taken").write_text("not a folder")
    extra = ["--participant", "P1"] if command == "run" else ["--n", "2"]
    done = run_cli("-m", "experiment", command, "--zoo", str(tmp_path / "zoo"),
                   "--out", str(tmp_path / "taken"), *extra)
    assert "is a file, not a folder" in assert_one_line_error(done)
    assert (tmp_path / "taken").read_text() == "not a folder"


def test_item8_session_store_turns_os_errors_into_one_line_storage_errors(tmp_path):
    from experiment import storage
    from experiment.design import SessionConfig

    (tmp_path / "taken").write_text("x")
    with pytest.raises(storage.StorageError, match="cannot write .*taken/P1"):
        storage.start_session(tmp_path / "taken", "P1", SessionConfig(seed=1), zoo_sha256="0")


@pytest.mark.parametrize("command", [
    ["-m", "jaxcross.evaluate", "{zoo}", "--episodes", "1"],
    ["-m", "experiment", "replay", "--zoo", "{zoo}", "--save", "{out}/x.gif"],
])
def test_item8_deeply_nested_manifest_is_a_one_line_error(deep_zoo, tmp_path, command):
    args = [a.format(zoo=deep_zoo, out=tmp_path) for a in command]
    assert "nested too deeply" in assert_one_line_error(run_cli(*args))
    assert not (tmp_path / "x.gif").exists()


@pytest.mark.parametrize("target", ["folder", "under_a_file"])
def test_item8_evaluate_checks_its_outputs_before_evaluating(run, tmp_path, target):
    (tmp_path / "file").write_text("x")
    path = tmp_path if target == "folder" else tmp_path / "file" / "out.json"
    done = run_cli("-m", "jaxcross.evaluate", str(run), "--episodes", "1", "--json", str(path))
    err = assert_one_line_error(done)
    assert err.startswith(f"error: --json {path} ")
    assert done.stdout == ""  # nothing evaluated (not even the header of the evaluation)


# --------------------------------------------------------------- item 11: evaluate's output


def test_item11_evaluate_prints_a_header_and_a_summary_line(run, monkeypatch, capsys):
    from jaxcross import evaluate

    def fake_evaluate_zoo(zoo, preset, *, episodes, seed, pedestrian, shield):
        rates = {"fixed": (0.5, 0.3), "1.0_1.0_1.0": (0.95, 0.01), "0.33_0.5_3.0": (0.8, 0.0)}
        return {m.name: {"goal_rate": rates[m.name][0], "collision_rate": rates[m.name][1],
                         "timeout_rate": 1 - sum(rates[m.name]), "mean_return": -1.0,
                         "mean_speed": 2.0} for m in zoo.models}

    monkeypatch.setattr(evaluate, "evaluate_zoo", fake_evaluate_zoo)
    assert evaluate.main([str(run), "--episodes", "7", "--seed", "5"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 1 + 3 + 1
    header, summary = lines[0], lines[-1]
    for words in ("preset paper", "pedestrian the paper preset's own", "episodes 7 per direction",
                  "seed 5", "(3 models)"):
        assert words in header, header
    assert summary.startswith("summary variants: goal  87.5%  collision   0.5%"), summary
    assert "gate 1/2" in summary and "fixed goal 50.0% coll 30.0%" in summary


# --------------------------------------------------------------- item 12: --help


def _parsers() -> dict[str, argparse.ArgumentParser]:
    from experiment import app, record_drive, replay, simulate
    from jaxcross import evaluate

    out = {"evaluate": evaluate.build_parser()}
    for name, module in (("replay", replay), ("record-drive", record_drive), ("run", app),
                         ("simulate", simulate)):
        out[name] = argparse.ArgumentParser(prog=name)
        module.configure(out[name])
    return out


def test_item12_every_option_has_help():
    for name, parser in _parsers().items():
        bare = [a.option_strings or a.dest for a in parser._actions if not a.help]
        assert not bare, (name, bare)
    text = _parsers()["simulate"].format_help()
    assert re.search(r"--blocks BLOCKS\s+blocks per session", text), text


def test_item12_direction_names_say_which_way_the_car_drives():
    for name in ("replay", "record-drive"):
        parser = _parsers()[name]
        parse = lambda *argv, p=parser: p.parse_args([*argv]).direction  # noqa: E731
        assert parse("--direction", "left_to_right") == parse("--direction", "right") == 0
        assert parse("--direction", "right_to_left") == parse("--direction", "left") == 1
        assert parse("--direction", "random") is None and parse() is None
        usage = parser.format_usage()
        assert "{left_to_right,right_to_left,random}" in usage
        assert not re.search(r"[{,](right|left)[,}]", usage), usage  # aliases, not choices
        with pytest.raises(SystemExit):
            parse("--direction", "up")


# --------------------------------------------------------------- item 14: report.html


def test_item14_report_cells_wrap_and_shares_read_alike(analysed):
    done, report = analysed
    assert done.returncode == 0, done.stderr[-2000:]
    page = (report / "report.html").read_text()
    css = page[page.index("<style>"): page.index("</style>")]
    rules = dict(re.findall(r"([^{}]+)\{([^}]*)\}", css))
    assert "white-space:normal" in rules["td.t"] and "overflow-wrap:anywhere" in rules["td.t"]
    assert "nowrap" not in rules.get("th,td", "")
    start = page.index(html.escape("The paper's numbers beside this data's"))
    table = page[start: page.index("</table>", start)]
    cells = re.findall(r"<td( class='t')?>([^<]*)</td>", table)
    long = [c for c in cells if len(c[1]) > 60]
    assert long and all(c[0] for c in long)  # every long cell is a wrapping text cell
    share = re.search(r"share of trials driven left to right</td><td class='t'>([^<]*)</td>"
                      r"<td class='t'>([^<]*)</td>", table)
    assert share, table[:2000]
    assert share.group(1).startswith("75 %") and re.fullmatch(r"\d+(\.\d+)? %", share.group(2))


# --------------------------------------------------------------- item 17: MP4


# reading the MP4 back starts ffmpeg from this process, where JAX warns of any fork
@pytest.mark.filterwarnings(r"ignore:os\.fork\(\) was called:RuntimeWarning")
def test_item17_replay_saves_an_h264_mp4_with_one_frame_per_kept_step(tmp_path, capsys):
    import imageio.v2 as imageio
    from PIL import Image

    from experiment.__main__ import main as cli
    from experiment.replay import frame_indices

    mp4, gif = tmp_path / "drive.mp4", tmp_path / "drive.gif"
    for path in (mp4, gif):
        assert cli(["replay", "--drive", "H_r/traj_1", "--save", str(path), "--every", "8"]) == 0
    out = capsys.readouterr().out
    steps = int(re.search(r"at step (\d+)", out).group(1))
    n = len(frame_indices(steps, 8))
    assert f"wrote {mp4}: {n} frames" in out
    with imageio.get_reader(mp4, format="FFMPEG") as reader:
        meta = reader.get_meta_data()
        frames = [np.asarray(f) for f in reader]
    assert meta["codec"] == "h264" and meta["pix_fmt"].startswith("yuv420p")
    assert meta["fps"] == pytest.approx(60 / 8)
    assert len(frames) == n and frames[0].shape == (480, 640, 3)
    with Image.open(gif) as im:  # the same pictures as the GIF, up to compression
        for i in (0, n - 1):
            im.seek(i)
            diff = np.abs(frames[i].astype(int) - np.asarray(im.convert("RGB"), int)).mean()
            assert diff < 6, (i, diff)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["drive.gif", "drive.mp4"]
    assert cli(["replay", "--drive", "H_r/traj_1", "--save", str(tmp_path / "x.avi")]) == 2
    assert "must end in .gif or .mp4" in capsys.readouterr().err
