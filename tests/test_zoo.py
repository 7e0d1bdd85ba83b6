"""The numpy-only zoo format: save/load round trip, refusals, masked acting, the published zoo."""

from __future__ import annotations

import ast
import hashlib
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import safetensors.numpy as stnp
from conftest import parse_source
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxcross import zoo
from jaxcross.zoo import QNetwork, ZooError

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"
ZOO_SOURCES = sorted((ROOT / "jaxcross" / "zoo").glob("*.py"))
LAYERS = [14, 8, 6, 25]


# ---------------------------------------------------------------------------------- helpers


def make_weights(n_models: int, layers=LAYERS, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    out = {}
    for k, (n_in, n_out) in enumerate(zip(layers[:-1], layers[1:], strict=True)):
        out[f"layer{k}.weight"] = rng.normal(0, 1, (n_models, n_out, n_in)).astype(np.float32)
        out[f"layer{k}.bias"] = rng.normal(0, 1, (n_models, n_out)).astype(np.float32)
    return out


def make_network(layers=LAYERS, shift=None, scale=None) -> dict:
    n = layers[0]
    return {
        "type": "mlp-relu",
        "layers": list(layers),
        "input_shift": [0.0] * n if shift is None else list(shift),
        "input_scale": [1.0] * n if scale is None else list(scale),
        "activation": "relu",
    }


MODELS = [
    {
        "name": "fixed",
        "reward": "fixed",
        "theta": None,
        "exponents": None,
        "training_steps": 1000,
        "evaluation": {"goal_rate": np.float32(0.5)},
    },
    {
        "name": "1.0_1.0_1.0",
        "reward": "shaped",
        "theta": {"speed": 0, "position": 0, "steering": 0},
        "exponents": {"speed": 1.0, "position": 1.0, "steering": 1.0},
        "training_steps": 2000,
        "evaluation": {"goal_rate": 0.97, "steps_to_goal": float("nan")},
    },
    {
        "name": "0.33_0.5_3.0",
        "reward": "shaped",
        "theta": (-2, -1, 2),
        "exponents": (1 / 3, 0.5, 3.0),
        "training_steps": 3000,
        "seed": 7,
    },
]
ENV = {"preset": "reference", "collision_reward": float("-inf"), "time_limit": 641}


def save_small(run_dir: Path, **kw) -> Path:
    args = {
        "weights": make_weights(len(MODELS)),
        "models": MODELS,
        "network": make_network(),
        "env": ENV,
    } | kw
    return zoo.save(run_dir, args.pop("weights"), args.pop("models"), **args)


def rewrite_weights(
    run_dir: Path,
    tensors: dict | None = None,
    raw: bytes | None = None,
    metadata: dict | None = None,
) -> None:
    """Replace zoo.safetensors and re-sign the manifest's weights hash, so only the intended
    defect remains."""
    blob = (
        raw
        if raw is not None
        else stnp.save(
            tensors, metadata=metadata or {"format": "jaxcross-zoo", "format_version": "2"}
        )
    )
    (run_dir / "zoo.safetensors").write_bytes(blob)
    edit_manifest(run_dir, sha256=hashlib.sha256(blob).hexdigest())


def edit_manifest(run_dir: Path, **changes) -> None:
    path = run_dir / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest.update(changes)
    path.write_text(json.dumps(manifest))


def forward64(x, layers, shift=0.0, scale=1.0):
    """A plain float64 MLP forward pass in PyTorch layout."""
    h = (np.asarray(x, np.float64) - shift) * scale
    for k, (w, b) in enumerate(layers):
        h = h @ np.asarray(w, np.float64).T + np.asarray(b, np.float64)
        if k < len(layers) - 1:
            h = np.maximum(h, 0.0)
    return h


def bias_net(q: np.ndarray) -> QNetwork:
    """A network whose Q-values are ``q`` whatever the input."""
    n = len(q)
    layers = [
        (np.zeros((4, 14), np.float32), np.zeros(4, np.float32)),
        (np.zeros((n, 4), np.float32), np.asarray(q, np.float32)),
    ]
    return QNetwork(layers, np.zeros(14), np.ones(14), name="bias")


def random_net(seed: int = 0) -> QNetwork:
    w = make_weights(1, seed=seed)
    layers = [(w[f"layer{k}.weight"][0], w[f"layer{k}.bias"][0]) for k in range(3)]
    return QNetwork(layers, np.zeros(14), np.ones(14), name="random")


@pytest.fixture(scope="module")
def published():
    if not (SHARED_DATA / "reference_zoo.safetensors").exists():
        pytest.skip(f"the study's published zoo is not at {SHARED_DATA}")
    return zoo.load(SHARED_DATA)


# ---------------------------------------------------------------------------------- writing


def test_round_trip(tmp_path):
    weights = make_weights(len(MODELS))
    run = tmp_path / "runs" / "a"
    manifest_path = save_small(run, weights=weights, extra={"seed": np.int64(3)})
    assert manifest_path == run / "manifest.json"
    assert sorted(p.name for p in run.iterdir()) == ["manifest.json", "zoo.safetensors"]

    loaded = zoo.load(run)
    assert loaded.path == run / "zoo.safetensors"
    assert loaded.verified
    assert loaded.sha256 == hashlib.sha256((run / "zoo.safetensors").read_bytes()).hexdigest()
    assert set(loaded.weights) == set(weights)
    for name, arr in weights.items():
        assert loaded.weights[name].dtype == np.float32
        np.testing.assert_array_equal(loaded.weights[name], arr)

    on_disk = json.loads(manifest_path.read_text())
    assert loaded.manifest == on_disk
    assert on_disk["format"] == "jaxcross-zoo" and on_disk["format_version"] == 2
    assert on_disk["sha256"] == loaded.sha256
    assert on_disk["network"] == make_network()
    assert on_disk["env"] == {"preset": "reference", "collision_reward": "-inf", "time_limit": 641}
    assert on_disk["extra"] == {"seed": 3}
    assert on_disk["tensors"] == {k: list(v.shape) for k, v in weights.items()}
    assert [m["name"] for m in on_disk["models"]] == [m["name"] for m in MODELS]
    assert on_disk["models"][2]["theta"] == {"speed": -2, "position": -1, "steering": 2}

    assert loaded.names == ["fixed", "1.0_1.0_1.0", "0.33_0.5_3.0"]
    assert len(loaded) == 3 and "fixed" in loaded and "nope" not in loaded
    fixed, base, var = loaded.models
    assert fixed == zoo.ModelInfo("fixed", 0, "fixed", None, None, 1000, {"goal_rate": 0.5})
    assert base.theta == (0, 0, 0) and base.exponents == (1.0, 1.0, 1.0)
    assert base.evaluation == {"goal_rate": 0.97, "steps_to_goal": "nan"}
    assert var.index == 2 and var.theta == (-2, -1, 2) and var.exponents == (1 / 3, 0.5, 3.0)
    assert var.training_steps == 3000 and var.extra == {"seed": 7}
    assert loaded.info("0.33_0.5_3.0") is var

    x = np.random.default_rng(1).uniform(0, 640, (5, 14))
    for m in loaded.models:
        layers = [
            (weights[f"layer{k}.weight"][m.index], weights[f"layer{k}.bias"][m.index])
            for k in range(3)
        ]
        np.testing.assert_allclose(
            loaded.model(m.name).q_values(x), forward64(x, layers), rtol=1e-4, atol=1e-3
        )
    assert loaded.for_theta((0, 0, 0)).name == "1.0_1.0_1.0"
    assert loaded.fixed().name == "fixed"


def test_observation_flags_come_from_the_manifest_and_default_to_the_published_layout(tmp_path):
    assert zoo.load(save_small(tmp_path / "old")).observation == {
        "observe_motion": False, "observe_car_motion": False}
    env = ENV | {"observe_motion": True, "observe_car_motion": True}
    loaded = zoo.load(save_small(tmp_path / "new", env=env))
    assert loaded.observation == {"observe_motion": True, "observe_car_motion": True}


def test_input_scaling_and_other_depths(tmp_path):
    layers = [14, 5, 25]  # one hidden layer
    shift = np.arange(14, dtype=np.float64)
    scale = np.linspace(0.01, 0.1, 14)
    weights = make_weights(2, layers)
    models = [
        {"name": "a", "reward": "shaped", "training_steps": 1},
        {"name": "b", "reward": "fixed", "training_steps": 2},
    ]
    zoo.save(tmp_path, weights, models, network=make_network(layers, shift, scale), env={})
    loaded = zoo.load(tmp_path / "zoo.safetensors")
    assert loaded.network["layers"] == layers
    x = np.random.default_rng(2).uniform(0, 640, 14)
    layers_b = [
        (weights["layer0.weight"][1], weights["layer0.bias"][1]),
        (weights["layer1.weight"][1], weights["layer1.bias"][1]),
    ]
    want = forward64(x, layers_b, shift, scale)
    np.testing.assert_allclose(loaded.model("b").q_values(x), want, rtol=1e-5, atol=1e-5)

    deep = [14, 7, 7, 7, 25]
    zoo.save(
        tmp_path / "deep", make_weights(1, deep), models[:1], network=make_network(deep), env={}
    )
    assert zoo.load(tmp_path / "deep").model("a").q_values(x).shape == (25,)


def test_resave_overwrites_and_leaves_no_temp_files(tmp_path):
    save_small(tmp_path)
    first = zoo.load(tmp_path).sha256
    save_small(tmp_path, weights=make_weights(len(MODELS), seed=5))
    assert zoo.load(tmp_path).sha256 != first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["manifest.json", "zoo.safetensors"]


def test_crash_between_files_never_leaves_a_stale_manifest(tmp_path, monkeypatch):
    save_small(tmp_path)
    real = zoo.export.atomic_write

    def crash_on_manifest(path, data):
        if path.name == "manifest.json":
            raise KeyboardInterrupt("power cut")
        real(path, data)

    monkeypatch.setattr(zoo.export, "atomic_write", crash_on_manifest)
    with pytest.raises(KeyboardInterrupt):
        save_small(tmp_path, weights=make_weights(len(MODELS), seed=9))
    with pytest.raises(ZooError, match="no manifest"):
        zoo.load(tmp_path)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"models": [MODELS[0], MODELS[0] | {"evaluation": {}}, MODELS[2]]}, "unique"),
        ({"models": MODELS[:2]}, "stacks 3 models but 2 are listed"),
        ({"weights": {k: v.astype(np.float64) for k, v in make_weights(3).items()}}, "float32"),
        (
            {"weights": make_weights(3) | {"layer1.bias": np.full((3, 6), np.nan, np.float32)}},
            "non-finite",
        ),
        (
            {"weights": {k: v for k, v in make_weights(3).items() if k != "layer2.bias"}},
            "'layer2.bias' is missing",
        ),
        (
            {"weights": make_weights(3) | {"layer9.bias": np.zeros((3, 2), np.float32)}},
            "not part of network",
        ),
        ({"network": make_network() | {"layers": [14, 8, 25]}}, "shape"),
        ({"network": make_network() | {"input_scale": [1.0] * 13}}, "input_scale"),
        ({"network": make_network() | {"type": "cnn"}}, "mlp-relu"),
        ({"models": [MODELS[0] | {"reward": "sparse"}, *MODELS[1:]]}, "reward must be"),
        ({"models": [MODELS[0] | {"theta": (0, 0, 0)}, *MODELS[1:]]}, "fixed-reward"),
        ({"models": [*MODELS[:2], MODELS[2] | {"theta": (0, 0.5, 0)}]}, "3 ints"),
        ({"models": [*MODELS[:2], MODELS[2] | {"training_steps": -1}]}, "training_steps"),
        ({"env": {"fn": print}}, "JSON"),
    ],
)
def test_save_refuses_bad_input_and_writes_nothing(tmp_path, change, message):
    with pytest.raises(ValueError, match=message):
        save_small(tmp_path / "run", **change)
    assert not (tmp_path / "run").exists()


# ---------------------------------------------------------------------------------- refusals


@pytest.fixture
def run(tmp_path) -> Path:
    save_small(tmp_path)
    return tmp_path


def test_tampered_weights_are_refused(run):
    blob = bytearray((run / "zoo.safetensors").read_bytes())
    blob[-7] ^= 0x01  # one bit of one weight
    (run / "zoo.safetensors").write_bytes(bytes(blob))
    with pytest.raises(
        ZooError, match="does not match the sha256 in its manifest — corrupted or tampered"
    ):
        zoo.load(run)


def test_refusals(run, tmp_path):
    weights = make_weights(3)
    cases = []

    def expect(message, setup):
        cases.append((message, setup))

    expect(
        "format_version 3; this jaxcross reads version 2",
        lambda: edit_manifest(run, format_version=3),
    )
    expect("format_version 1, written before", lambda: edit_manifest(run, format_version=1))
    expect("format_version '2'", lambda: edit_manifest(run, format_version="2"))
    expect("not a jaxcross-zoo manifest", lambda: edit_manifest(run, format="other"))
    expect(
        "tensors missing: layer1.weight",
        lambda: rewrite_weights(run, {k: v for k, v in weights.items() if k != "layer1.weight"}),
    )
    expect(
        "unexpected tensors: extra",
        lambda: rewrite_weights(run, weights | {"extra": np.zeros(2, np.float32)}),
    )
    narrow = np.ascontiguousarray(weights["layer0.weight"][..., :13])
    expect(
        r"'layer0.weight' has shape \[3, 8, 13\], expected \[3, 8, 14\]",
        lambda: rewrite_weights(run, weights | {"layer0.weight": narrow}),
    )
    expect(
        "stacks 3 models but its manifest lists 2",
        lambda: edit_manifest(
            run, models=json.loads((run / "manifest.json").read_text())["models"][:2]
        ),
    )
    infinite = np.full((3, 25), np.inf, np.float32)
    expect(
        "has non-finite values", lambda: rewrite_weights(run, weights | {"layer2.bias": infinite})
    )
    expect(
        "is float64, not float32",
        lambda: rewrite_weights(run, weights | {"layer2.bias": np.zeros((3, 25))}),
    )
    expect("is not a safetensors file", lambda: rewrite_weights(run, raw=b"\x80\x04K\x01." * 20))
    expect("is not a safetensors file", lambda: rewrite_weights(run, raw=b""))
    expect("safetensors metadata", lambda: rewrite_weights(run, weights, metadata={"x": "y"}))
    expect("has no sha256", lambda: edit_manifest(run, sha256=None))
    expect(
        "repeated model names",
        lambda: edit_manifest(run, models=[{"name": "a", "reward": "fixed"}] * 3),
    )
    expect("is not valid JSON", lambda: (run / "manifest.json").write_text("{oops"))
    expect("is not a JSON object", lambda: (run / "manifest.json").write_text("[1, 2]"))
    expect("has no manifest", lambda: (run / "manifest.json").unlink())

    pristine = {p.name: p.read_bytes() for p in run.iterdir()}
    for message, setup in cases:
        for p in list(run.iterdir()):
            p.unlink()
        for name, data in pristine.items():
            (run / name).write_bytes(data)
        setup()
        with pytest.raises(ZooError, match=message) as info:
            zoo.load(run)
        text = str(info.value)
        assert "\n" not in text and str(run) in text, text


def test_missing_paths(tmp_path):
    with pytest.raises(ZooError, match="does not exist"):
        zoo.load(tmp_path / "nowhere.safetensors")
    with pytest.raises(ZooError, match="does not exist"):
        zoo.load(tmp_path / "nowhere.json")
    with pytest.raises(ZooError, match="no zoo.safetensors"):
        zoo.load(tmp_path)
    with pytest.raises(ZooError, match="has no manifest"):
        stnp.save_file(make_weights(1), tmp_path / "lonely.safetensors")
        zoo.load(tmp_path / "lonely.safetensors")


def test_zoo_error_is_a_value_error():
    assert issubclass(ZooError, ValueError)


def test_unknown_model_lists_close_names(run):
    loaded = zoo.load(run)
    with pytest.raises(ZooError, match=r"no model named '1.0_1.0_1.1' \(close: 1.0_1.0_1.0"):
        loaded.model("1.0_1.0_1.1")
    with pytest.raises(ZooError, match=r"no shaped model for theta \(2, 2, 2\)"):
        loaded.for_theta((2, 2, 2))
    with pytest.raises(ValueError, match="3 ints"):
        loaded.for_theta((0, 0))


# ---------------------------------------------------------------------------------- acting


def test_q_values_shapes_and_dtypes():
    net = random_net()
    x = np.random.default_rng(0).uniform(0, 640, (6, 14))
    assert net.q_values(x).shape == (6, 25) and net.q_values(x).dtype == np.float64
    np.testing.assert_allclose(net.q_values(x[2]), net.q_values(x)[2], rtol=1e-12)
    x32 = x.astype(np.float32)
    np.testing.assert_allclose(net.q_values(x32), net.q_values(x32.astype(np.float64)), rtol=0)
    assert net.q_values(x.astype(np.int64)).shape == (6, 25)
    for bad in (np.zeros(13), np.zeros((2, 3, 14)), np.zeros((2, 15)), ["a"] * 14):
        with pytest.raises(ValueError, match="features"):
            net.q_values(bad)


def test_greedy_returns_the_action_id_not_a_position():
    q = np.arange(25, dtype=np.float32)  # best overall: 24
    net = bias_net(q)
    mask = np.zeros(25, bool)
    mask[[3, 17, 20]] = True
    assert net.act(np.zeros(14), mask) == 20
    only = np.zeros(25, np.int8)
    only[22] = 1
    assert net.act(np.zeros(14), only) == 22
    assert isinstance(net.act(np.zeros(14), only), int)


def test_mask_errors():
    net = random_net()
    x = np.zeros(14)
    with pytest.raises(ValueError, match="no valid action"):
        net.act(x, np.zeros(25, bool))
    with pytest.raises(ValueError, match="no valid action"):
        net.act(np.zeros((2, 14)), np.stack([np.ones(25, bool), np.zeros(25, bool)]))
    with pytest.raises(ValueError, match="shape"):
        net.act(x, np.ones(24, bool))
    with pytest.raises(ValueError, match="shape"):
        net.act(np.zeros((2, 14)), np.ones(25, bool))
    with pytest.raises(ValueError, match="0 and 1"):
        net.act(x, np.full(25, 2))
    with pytest.raises(ValueError, match="bool"):
        net.act(x, np.ones(25))
    with pytest.raises(ValueError, match="mode"):
        net.act(x, np.ones(25, bool), mode="boltzmann")
    with pytest.raises(ValueError, match="epsilon"):
        net.act(x, np.ones(25, bool), mode="softmax", epsilon=1.5)


masks = st.lists(st.booleans(), min_size=25, max_size=25).filter(any)
features = st.lists(st.floats(-50, 700, allow_nan=False), min_size=14, max_size=14)


@settings(max_examples=200, deadline=None)
@given(x=features, mask=masks, seed=st.integers(0, 3))
def test_greedy_never_picks_an_invalid_action(x, mask, seed):
    net = random_net(seed)
    mask = np.array(mask)
    a = net.act(x, mask)
    assert mask[a]
    q = net.q_values(x)
    valid_ids = [i for i in range(25) if mask[i]]
    assert a == max(valid_ids, key=lambda i: (q[i], -i))  # best valid id, ties to the lowest
    a_int8 = net.act(x, mask.astype(np.int8))
    assert a_int8 == a


@settings(max_examples=50, deadline=None)
@given(xs=st.lists(features, min_size=1, max_size=8), data=st.data())
def test_batched_act_matches_single(xs, data):
    net = random_net()
    mask = np.array([data.draw(masks) for _ in xs])
    actions = net.act(np.array(xs), mask)
    assert actions.shape == (len(xs),) and actions.dtype == np.int64
    assert list(actions) == [net.act(x, m) for x, m in zip(xs, mask, strict=True)]
    sampled = net.act(np.array(xs), mask, mode="softmax", rng=0, epsilon=0.2)
    assert mask[np.arange(len(xs)), sampled].all()


def chi_square(counts: np.ndarray, expected_p: np.ndarray) -> tuple[float, int]:
    n = counts.sum()
    keep = expected_p > 0
    assert counts[~keep].sum() == 0
    e = n * expected_p[keep]
    return float(((counts[keep] - e) ** 2 / e).sum()), int(keep.sum() - 1)


@pytest.mark.parametrize("epsilon", [0.0, 0.3, 1.0])
def test_softmax_sampling_matches_softmax_of_valid_q(epsilon):
    q = np.array([0.0, 1.0, 2.0, 3.0, -1.0, 0.5, 2.5, 9.0] + [1.5] * 17, np.float32)
    q[10] = 2.2
    mask = np.ones(25, bool)
    mask[[3, 7, 12, 24]] = False  # including the two best actions
    net = bias_net(q)
    n = 20_000
    draws = net.act(
        np.zeros((n, 14)),
        np.broadcast_to(mask, (n, 25)),
        mode="softmax",
        rng=np.random.default_rng(1234),
        epsilon=epsilon,
    )
    assert mask[draws].all()
    z = np.where(mask, np.exp(q - q[mask].max()), 0.0)
    p = (1 - epsilon) * z / z.sum() + epsilon * mask / mask.sum()
    stat, dof = chi_square(np.bincount(draws, minlength=25), p)
    assert stat < dof + 6 * math.sqrt(2 * dof), (stat, dof)

    # one call per observation (the live loop) draws from the same distribution
    rng = np.random.default_rng(99)
    singles = [
        net.act(np.zeros(14), mask, mode="softmax", rng=rng, epsilon=epsilon) for _ in range(4000)
    ]
    stat, dof = chi_square(np.bincount(singles, minlength=25), p)
    assert stat < dof + 6 * math.sqrt(2 * dof), (stat, dof)


def test_softmax_is_seeded_and_numerically_stable():
    q = np.array([1e30, -1e30] + [0.0] * 22 + [1e4], np.float32)
    net = bias_net(q)
    mask = np.ones(25, bool)
    mask[0] = False
    x = np.zeros((500, 14))
    m = np.broadcast_to(mask, (500, 25))
    a = net.act(x, m, mode="softmax", rng=7)
    assert (a == 24).all()  # exp overflow would give NaN; the max is subtracted first
    np.testing.assert_array_equal(a, net.act(x, m, mode="softmax", rng=7))
    b = net.act(x, m, mode="softmax", rng=np.random.default_rng(3), epsilon=1.0)
    assert mask[b].all() and len(set(b.tolist())) > 10


# ---------------------------------------------------------------------------------- published


def test_published_zoo_loads_normalised(published):
    assert len(published) == 126 and published.verified  # pinned: the study's own file
    assert published.names[0] == "fixed"
    assert published.names[1:4] == ["0.33_0.33_0.33", "0.33_0.33_0.5", "0.33_0.33_1.0"]
    assert published.network["layers"] == [14, 64, 64, 25]
    assert published.network["input_shift"] == [0.0] * 14
    assert published.network["input_scale"] == [1.0] * 14
    assert published.fixed().name == "fixed"
    assert published.for_theta((0, 0, 0)).name == "1.0_1.0_1.0"
    assert published.for_theta((-2, 1, 2)).name == "0.33_2.0_3.0"
    for m in published.models[1:]:
        assert m.reward == "shaped" and m.name == zoo.theta_name(m.theta)
        assert m.extra["legacy_name"] == "maskedDQN_" + m.name
    info = published.info("fixed")
    assert info.reward == "fixed" and info.theta is None and info.training_steps == 115_000_000
    assert info.extra["sha"] == "3222a5b9ecb4"
    assert "maskedDQN_1.0_1.0_1.0" in published  # the published spelling still resolves
    assert published.model("maskedDQN").name == "fixed"
    assert published.manifest["legacy"]["order"][0]["name"] == "maskedDQN"
    for p in (SHARED_DATA / "reference_zoo.safetensors", SHARED_DATA / "reference_zoo.json"):
        assert zoo.load(p).names == published.names


def test_published_q_values_match_a_hand_written_forward(published):
    x = np.random.default_rng(0).uniform(0, 640, (32, 14))
    x[0] = [60, 265, 60, 30, 0, 0, 0, 0, 318, 418, 16, 25, 640, 280]
    w = published.weights
    for i in range(4):
        layers = [(w[f"layer{k}.weight"][i], w[f"layer{k}.bias"][i]) for k in range(3)]
        want = forward64(x, layers)
        got = published.model(published.names[i]).q_values(x)
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-3 * np.abs(want).max())
    stacked = published.stacked_q_values(x)
    assert stacked.shape == (32, 126, 25) and published.stacked_q_values(x[0]).shape == (126, 25)
    scale = np.abs(stacked).max()
    for i in (0, 1, 62, 125):
        got = published.model(published.names[i]).q_values(x)
        np.testing.assert_allclose(stacked[:, i], got, atol=1e-5 * scale)


def test_published_models_reproduce_the_recorded_greedy_actions(published):
    """The traces record published models driving the original simulator (greedy, masked)."""
    episodes = json.loads((SHARED_DATA / "reference_traces.json").read_text())["episodes"]
    driven = [e for e in episodes if e["policy"].startswith("model:")]
    assert driven
    for e in driven:
        net = published.model(e["policy"].removeprefix("model:"))
        obs = e["obs0"]
        for t, step in enumerate(e["steps"]):
            assert net.act(obs, np.array(step["mask"], np.int8)) == step["action"], (e["policy"], t)
            obs = step["obs"]


def test_published_zoo_per_model_hashes_are_checked(published, tmp_path):
    blob = bytearray((SHARED_DATA / "reference_zoo.safetensors").read_bytes())
    blob[-5] ^= 0x10  # in layer2.weight of the last model
    (tmp_path / "reference_zoo.safetensors").write_bytes(bytes(blob))
    (tmp_path / "reference_zoo.json").write_bytes((SHARED_DATA / "reference_zoo.json").read_bytes())
    with pytest.raises(ZooError, match=r"'maskedDQN_3.0_3.0_3.0'\) does not match its weights"):
        zoo.load(tmp_path / "reference_zoo.safetensors")


def test_cli_summary(published, run, capsys):
    assert zoo.main([str(SHARED_DATA)]) == 0
    assert "126 models" in capsys.readouterr().out
    assert zoo.main([str(run)]) == 0
    (run / "zoo.safetensors").write_bytes(b"junk")
    assert zoo.main([str(run)]) == 1
    assert "sha256" in capsys.readouterr().err


# ---------------------------------------------------------------------------------- no JAX


def test_zoo_module_needs_no_jax():
    heavy = ["jax", "jaxlib", "flax", "optax", "torch", "tensorflow"]
    code = "import jaxcross.zoo, jaxcross.zoo.cli, sys\n"
    code += f"bad = [n for n in {heavy!r} if n in sys.modules]\nassert not bad, bad\n"
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120
    )
    assert done.returncode == 0, done.stderr


def _imported(source: Path) -> set[str]:
    """The modules ``source`` imports (absolute imports, dotted names)."""
    names = set()
    for node in ast.walk(parse_source(source)):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            names.add(node.module)
    return names


def test_zoo_module_imports_only_numpy_safetensors_spec_io_and_the_stdlib():
    names = set().union(*map(_imported, ZOO_SOURCES))
    roots = {n.split(".")[0] for n in names}
    ours = {n for n in names if n.startswith("jaxcross") and not n.startswith("jaxcross.zoo.")}
    assert ours == {"jaxcross.spec", "jaxcross.io"}, ours
    third_party = roots - set(sys.stdlib_module_names) - {"jaxcross"}
    assert third_party == {"numpy", "safetensors"}, third_party
    for helper in ("spec.py", "io.py"):
        roots_of = {n.split(".")[0] for n in _imported(ROOT / "jaxcross" / helper)}
        assert roots_of - set(sys.stdlib_module_names) == {"numpy"}, (helper, roots_of)
    assert not roots & {"pickle", "dill", "cloudpickle", "marshal", "shelve"}
    assert not any("allow_pickle" in source.read_text() for source in ZOO_SOURCES)
