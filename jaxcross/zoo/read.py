"""The portable model-zoo format: stacked MLP Q-networks in safetensors plus a JSON manifest.

This module needs only numpy and safetensors (no JAX, flax, torch or pickle), so the Pygame
experiment can load a zoo on a machine without JAX.

A zoo is a family of ``n_models`` Q-networks with one shared architecture,

    x' = (x - input_shift) * input_scale                 x: the raw 14-number observation
    h0 = relu(W0 x' + b0), ..., q = W_L h_{L-1} + b_L    q: 25 Q-values, one per action id

stored in PyTorch layout, stacked on a leading model axis: ``layerK.weight`` float32
``[n_models, out, in]`` and ``layerK.bias`` float32 ``[n_models, out]``, K = 0..L.

A run folder holds two files:

- ``zoo.safetensors``: the tensors; safetensors metadata
  ``{"format": "jaxcross-zoo", "format_version": "2"}``. The header is written in a canonical
  order, so the same weights always give the same bytes (and sha256).
- ``manifest.json``: ``format`` ("jaxcross-zoo"), ``format_version`` (2), ``network``
  (``{"type": "mlp-relu", "activation": "relu", "layers": [14, 64, 64, 25],
  "input_shift": [14 floats], "input_scale": [14 floats]}``), ``env`` (preset and reward
  parameters, free-form), ``models`` (one entry per stack index, in stack order: ``name``,
  ``reward`` "shaped"|"fixed", ``theta`` {"speed","position","steering"} ints or null,
  ``exponents`` same keys, floats, or null, ``training_steps``, ``evaluation``, ``sha256`` of
  that model's float32 bytes (see below); any further keys are kept), ``tensors`` (name ->
  shape), ``sha256`` (of the weights file's bytes), if given ``extra``, and ``manifest_sha256``:
  the sha256 of the manifest's other keys as canonical JSON (sorted keys, no spaces).
  Non-finite floats in the JSON parts are written as the strings "inf", "-inf", "nan"
  (the convention of ``reference_traces.json``), so the manifest is strict JSON; ``float(v)``
  reads them back.

Integrity, checked on every load: the weights file against ``sha256``, each model's weights
against its entry's ``sha256`` (so a name always drives its own weights: swapped or reordered
entries are refused), and the manifest against ``manifest_sha256`` (an edited θ, input scaling
or env is refused). Version 1 zoos carry neither per-model nor manifest hashes and are refused.

Model names: ``"fixed"`` for the fixed-reward model, ``"{speed}_{position}_{steering}"`` with the
exponents written 0.33, 0.5, 1.0, 2.0, 3.0 for a shaped variant (``jaxcross.spec.theta_name``
from θ, ``jaxcross.spec.variant_name`` from the exponents).

``load`` also reads the study's published zoo (``reference_zoo.safetensors`` +
``reference_zoo.json`` with an ``"order"`` list), normalising its names (``maskedDQN`` ->
``fixed``, ``maskedDQN_1.0_1.0_1.0`` -> ``1.0_1.0_1.0``). That format has no whole-file or
manifest hash; each model's ``"sha"`` is the first 12 hex digits of the sha256 of that model's
float32 bytes (``layer0.weight, layer0.bias, layer1.weight, ...`` in that order). What is
checked there: the study's own file is pinned here (its weights' sha256 and its manifest's
canonical sha256), so it loads ``verified`` and any edit of its manifest is refused. Any other
file of that format must give every model a ``sha`` that matches (the name ↔ weights binding of
each entry) and names that agree with their θ and reward; its manifest as a whole cannot be
checked, and it loads with ``verified`` False.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import safetensors.numpy as stnp

from jaxcross.io import atomic_write, fsync_dir
from jaxcross.spec import FIXED_NAME, TERMS, theta_name, theta_to_exponent

FORMAT = "jaxcross-zoo"
FORMAT_VERSION = 2
WEIGHTS_FILE = "zoo.safetensors"
MANIFEST_FILE = "manifest.json"

REWARD_KINDS = ("shaped", "fixed")
_LEGACY_PREFIX = "maskedDQN"
_LEGACY_LAYOUT = "reference-order"
# The study's published zoo (reference_zoo.safetensors + reference_zoo.json), pinned: the
# weights file's sha256 and the sha256 of its manifest as canonical JSON.
_PUBLISHED_WEIGHTS_SHA256 = "3fd608f718efd9438f1cd8acba692caf1449fd55e78fc0102e63723ccdc78915"
_PUBLISHED_MANIFEST_SHA256 = "538b5590947df2aab5f40a8e6d62870e783f2c71690793ce870cbcdd7318d1a5"
_LEGACY_SHA_DIGITS = 12


class ZooError(ValueError):
    """A zoo file that cannot be used: missing, malformed, tampered or inconsistent."""


@dataclass(frozen=True)
class ModelInfo:
    """What the manifest says about one model of the stack."""

    name: str
    index: int
    reward: str
    theta: tuple[int, int, int] | None
    exponents: tuple[float, float, float] | None
    training_steps: int
    evaluation: dict = field(default_factory=dict, hash=False)
    extra: dict = field(default_factory=dict, hash=False)
    """Further manifest keys of this model (for the published zoo: episodes, sha, ...)."""


class QNetwork:
    """One numpy Q-network: raw observation features -> Q-values, masked action choice."""

    def __init__(
        self,
        layers: Sequence[tuple[np.ndarray, np.ndarray]],
        input_shift: np.ndarray,
        input_scale: np.ndarray,
        name: str = "",
    ):
        # float64 arithmetic: the stored float32 weights are exact in it, and the result no
        # longer depends on how BLAS blocks a single row versus a batch.
        self.layers = [(np.asarray(w, np.float64), np.asarray(b, np.float64)) for w, b in layers]
        self.input_shift = np.asarray(input_shift, np.float64)
        self.input_scale = np.asarray(input_scale, np.float64)
        self.name = name
        self.n_inputs = self.layers[0][0].shape[1]
        self.n_actions = self.layers[-1][0].shape[0]

    def __repr__(self) -> str:
        sizes = [self.n_inputs] + [w.shape[0] for w, _ in self.layers]
        return f"QNetwork({self.name!r}, layers={sizes})"

    def q_values(self, features: Any) -> np.ndarray:
        """Q-values, float64: (n_inputs,) -> (n_actions,), (B, n_inputs) -> (B, n_actions)."""
        x = _features(features, self.n_inputs)
        h = (x - self.input_shift) * self.input_scale
        last = len(self.layers) - 1
        for k, (w, b) in enumerate(self.layers):
            h = h @ w.T + b
            if k < last:
                h = np.maximum(h, 0.0)
        return h

    def act(
        self,
        features: Any,
        mask: Any,
        *,
        mode: str = "greedy",
        rng: np.random.Generator | int | None = None,
        epsilon: float = 0.0,
        temperature: float = 1.0,
    ) -> int | np.ndarray:
        """Action id(s) among the valid ones: an int for one observation, (B,) ints for a batch.

        ``mask`` is bool or 0/1 integers, shape (n_actions,) or (B, n_actions), True = valid.
        ``mode="greedy"``: argmax of Q over valid actions (ties -> lowest id).
        ``mode="softmax"``: the original study's sampling: with probability ``epsilon`` a uniform
        valid action, otherwise a sample from softmax(Q / temperature) over valid actions.
        """
        q = self.q_values(features)
        valid = _mask(mask, q.shape)
        if mode == "greedy":
            a = np.argmax(np.where(valid, q, -np.inf), axis=-1)
        elif mode == "softmax":
            a = _sample_softmax(q, valid, _rng(rng), epsilon, temperature)
        else:
            raise ValueError(f"mode must be 'greedy' or 'softmax', not {mode!r}")
        return int(a) if a.ndim == 0 else a.astype(np.int64)


class Zoo:
    """A loaded zoo: the stacked weights, the manifest, and one ``QNetwork`` per model."""

    def __init__(
        self,
        path: Path,
        weights: dict[str, np.ndarray],
        manifest: dict,
        models: list[ModelInfo],
        sha256: str,
        verified: bool,
    ):
        self.path = path
        """The weights file that was read."""
        self.weights = weights
        """name -> read-only float32 array, stacked on the model axis."""
        self.manifest = manifest
        """Our manifest layout (for the published zoo: normalised, original under "legacy")."""
        self.models = models
        self.sha256 = sha256
        """sha256 of the weights file as read (whatever its manifest says)."""
        self.verified = verified
        """True when the weights file and the manifest matched whole-file hashes: their own
        (our format) or the pinned ones of the study's published zoo."""
        self._by_name = {m.name: m for m in models}
        net = manifest["network"]
        self._shift = np.asarray(net["input_shift"], np.float64)
        self._scale = np.asarray(net["input_scale"], np.float64)
        self._weights64: dict[str, np.ndarray] | None = None
        self._n_layers = len(net["layers"]) - 1

    @property
    def names(self) -> list[str]:
        return [m.name for m in self.models]

    @property
    def observes_motion(self) -> bool:
        """Whether the models expect the pedestrian's last displacement in the observation's
        unused slot (``EnvParams.observe_motion``): the manifest's ``env.observe_motion``;
        False for the published zoo and zoos trained before it existed."""
        return bool((self.manifest.get("env") or {}).get("observe_motion", False))

    @property
    def network(self) -> dict:
        return self.manifest["network"]

    def __len__(self) -> int:
        return len(self.models)

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and self._resolve(name) is not None

    def __iter__(self):
        return iter(self.models)

    def __repr__(self) -> str:
        return f"Zoo({str(self.path)!r}, {len(self)} models)"

    def info(self, name: str) -> ModelInfo:
        """The manifest entry of model ``name`` (published names like ``maskedDQN`` work too)."""
        info = self._resolve(name)
        if info is None:
            close = difflib.get_close_matches(str(name), self.names, n=5, cutoff=0.5)
            hint = f"close: {', '.join(close)}" if close else f"e.g. {', '.join(self.names[:5])}"
            raise ZooError(f"{self.path}: no model named {name!r} ({hint})")
        return info

    def model(self, name: str) -> QNetwork:
        """The Q-network of model ``name``."""
        return self._network(self.info(name))

    def for_theta(self, theta: Sequence[int]) -> QNetwork:
        """The shaped variant trained for θ = (speed, position, steering) (first if several)."""
        t = _theta_tuple(theta, where="theta")
        for m in self.models:
            if m.reward == "shaped" and m.theta == t:
                return self._network(m)
        raise ZooError(f"{self.path}: no shaped model for theta {t}")

    def fixed(self) -> QNetwork:
        """The fixed-reward model (the first, if several)."""
        for m in self.models:
            if m.reward == "fixed":
                return self._network(m)
        raise ZooError(f"{self.path}: no fixed-reward model")

    def stacked_q_values(self, features: Any) -> np.ndarray:
        """Q-values of every model, float64: (n_inputs,) -> (M, A), (B, n_inputs) -> (B, M, A)."""
        if self._weights64 is None:
            self._weights64 = {k: v.astype(np.float64) for k, v in self.weights.items()}
        x = _features(features, self._shift.shape[0])
        h = (x - self._shift) * self._scale
        for k in range(self._n_layers):
            w, b = self._weights64[f"layer{k}.weight"], self._weights64[f"layer{k}.bias"]
            spec = "...i,moi->...mo" if k == 0 else "...mi,moi->...mo"
            h = np.einsum(spec, h, w) + b
            if k < self._n_layers - 1:
                h = np.maximum(h, 0.0)
        return h

    def _resolve(self, name: str) -> ModelInfo | None:
        if name in self._by_name:
            return self._by_name[name]
        return self._by_name.get(_normalise_legacy_name(name))

    def _network(self, m: ModelInfo) -> QNetwork:
        layers = [
            (self.weights[f"layer{k}.weight"][m.index], self.weights[f"layer{k}.bias"][m.index])
            for k in range(self._n_layers)
        ]
        return QNetwork(layers, self._shift, self._scale, name=m.name)


# ----------------------------------------------------------------------------------------------
# writing


def save(
    run_dir: str | os.PathLike,
    weights: Mapping[str, np.ndarray],
    models: Sequence[Mapping[str, Any]],
    *,
    network: Mapping[str, Any],
    env: Mapping[str, Any],
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``run_dir/zoo.safetensors`` then ``run_dir/manifest.json``, each atomically.

    Everything is validated first (ValueError naming the problem): network spec, unique model
    names, stack size = len(models), tensor names and shapes from the spec, float32, finite.
    Each model entry gets the ``sha256`` of its weights and the manifest its ``manifest_sha256``
    (any ``sha256`` given in ``models`` is replaced).
    An existing manifest is removed before the new weights go in, so a crash at any point leaves
    either the old pair, no manifest, or the new pair. Returns the manifest's path.
    """
    run_dir = Path(run_dir)
    net = _check_network(network, ValueError, "network")
    entries = [_check_model_entry(m, i, ValueError, "models") for i, m in enumerate(models)]
    names = [e["name"] for e in entries]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ValueError(f"model names must be unique; repeated: {', '.join(dupes)}")
    if not entries:
        raise ValueError("a zoo needs at least one model")
    expected = _expected_shapes(net["layers"], len(entries))
    tensors = {}
    for name in sorted(set(weights) | set(expected)):
        if name not in weights:
            raise ValueError(f"tensor {name!r} is missing (network layers {net['layers']})")
        if name not in expected:
            raise ValueError(f"tensor {name!r} is not part of network layers {net['layers']}")
        arr = np.asarray(weights[name])
        if arr.dtype != np.float32:
            raise ValueError(f"tensor {name!r} is {arr.dtype}, must be float32")
        if arr.ndim >= 1 and arr.shape[0] != len(entries):
            raise ValueError(
                f"tensor {name!r} stacks {arr.shape[0]} models but {len(entries)} are listed"
            )
        if arr.shape != expected[name]:
            raise ValueError(
                f"tensor {name!r} has shape {list(arr.shape)}, expected {list(expected[name])} "
                f"({len(entries)} models, layers {net['layers']})"
            )
        if not np.isfinite(arr).all():
            raise ValueError(f"tensor {name!r} has non-finite values")
        tensors[name] = np.ascontiguousarray(arr)

    blob = _canonical_safetensors(
        stnp.save(tensors, metadata={"format": FORMAT, "format_version": str(FORMAT_VERSION)})
    )
    n_layers = len(net["layers"]) - 1
    for i, e in enumerate(entries):
        e["sha256"] = _model_sha256(tensors, n_layers, i)
    manifest = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "network": net,
        "env": _jsonable(dict(env), "env"),
        "models": [_jsonable(e, f"models[{i}]") for i, e in enumerate(entries)],
        "tensors": {k: list(v.shape) for k, v in tensors.items()},
        "sha256": hashlib.sha256(blob).hexdigest(),
    }
    if extra is not None:
        manifest["extra"] = _jsonable(dict(extra), "extra")
    manifest["manifest_sha256"] = _manifest_sha256(manifest)
    text = json.dumps(manifest, indent=2, allow_nan=False) + "\n"

    run_dir.mkdir(parents=True, exist_ok=True)
    manifest_path = run_dir / MANIFEST_FILE
    if manifest_path.is_symlink() or manifest_path.exists():
        manifest_path.unlink()
        fsync_dir(run_dir)
    atomic_write(run_dir / WEIGHTS_FILE, blob)
    atomic_write(run_dir / MANIFEST_FILE, text.encode())
    return manifest_path


def _canonical_safetensors(blob: bytes) -> bytes:
    """The same safetensors file with its header in one fixed order: ``__metadata__`` first
    with sorted keys, then the tensors by offset. (The library writes ``__metadata__`` from a
    hash map whose order changes from process to process, and with it the file's sha256.)"""
    n = int.from_bytes(blob[:8], "little")
    header = json.loads(blob[8 : 8 + n])
    metadata = header.pop("__metadata__", None) or {}
    ordered = {"__metadata__": dict(sorted(metadata.items()))}
    ordered |= sorted(header.items(), key=lambda kv: (kv[1]["data_offsets"], kv[0]))
    text = json.dumps(ordered, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)  # the format pads the header so the data stay aligned
    return len(text).to_bytes(8, "little") + text + blob[8 + n :]


def _manifest_sha256(manifest: Mapping[str, Any]) -> str:
    """sha256 of the manifest without its ``manifest_sha256``, as canonical JSON."""
    return _canonical_sha256({k: v for k, v in manifest.items() if k != "manifest_sha256"})


def _canonical_sha256(value: Any) -> str:
    """sha256 of ``value`` as JSON with sorted keys and no spaces: whitespace and key order do
    not count, every value does."""
    text = json.dumps(value, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _model_sha256(tensors: Mapping[str, np.ndarray], n_layers: int, i: int) -> str:
    """sha256 of model ``i``'s float32 bytes: layer0.weight, layer0.bias, layer1.weight, ..."""
    h = hashlib.sha256()
    for k in range(n_layers):
        h.update(np.ascontiguousarray(tensors[f"layer{k}.weight"][i]).tobytes())
        h.update(np.ascontiguousarray(tensors[f"layer{k}.bias"][i]).tobytes())
    return h.hexdigest()


def _jsonable(value: Any, where: str) -> Any:
    """Plain JSON types; numpy scalars/arrays converted; non-finite floats as "inf"/"-inf"/"nan"."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        if math.isfinite(value):
            return value
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ValueError(f"{where}: key {k!r} is not a string")
            out[k] = _jsonable(v, f"{where}.{k}")
        return out
    if isinstance(value, list | tuple):
        return [_jsonable(v, f"{where}[{i}]") for i, v in enumerate(value)]
    raise ValueError(f"{where}: {type(value).__name__} is not JSON-serialisable")


# ----------------------------------------------------------------------------------------------
# validation shared by save and load (err is ValueError when saving, ZooError when loading)


def _check_network(network: Any, err: type[Exception], where: str) -> dict:
    if not isinstance(network, Mapping):
        raise err(f"{where}: the network spec must be a JSON object")
    kind, act = network.get("type"), network.get("activation", "relu")
    if kind != "mlp-relu" or act != "relu":
        raise err(f"{where}: network type {kind!r} / activation {act!r}; only mlp-relu/relu known")
    layers = network.get("layers")
    if (
        not isinstance(layers, list | tuple)
        or len(layers) < 2
        or not all(_is_int(n) and n >= 1 for n in layers)
    ):
        raise err(f"{where}: network layers must be a list of >= 2 positive ints, not {layers!r}")
    layers = [int(n) for n in layers]
    vecs = {}
    for key in ("input_shift", "input_scale"):
        v = network.get(key)
        try:
            arr = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            arr = None
        if arr is None or arr.shape != (layers[0],) or not np.isfinite(arr).all():
            raise err(f"{where}: network {key} must be {layers[0]} finite numbers, not {v!r}")
        vecs[key] = [float(x) for x in arr]
    extra = {k: _jsonable(v, f"network.{k}") for k, v in network.items() if k not in _NET_KEYS}
    return {"type": "mlp-relu", "layers": layers, **vecs, "activation": "relu", **extra}


_NET_KEYS = ("type", "layers", "input_shift", "input_scale", "activation")
_MODEL_KEYS = ("name", "reward", "theta", "exponents", "training_steps", "evaluation")
_HASH_KEY = "sha256"  # a model entry's hash of its weights: kept in the manifest, not in extra


def _check_model_entry(m: Any, i: int, err: type[Exception], where: str) -> dict:
    if not isinstance(m, Mapping):
        raise err(f"{where}[{i}] must be an object")
    name = m.get("name")
    if not isinstance(name, str) or not name:
        raise err(f"{where}[{i}]: name must be a non-empty string, not {name!r}")
    label = f"{where}[{i}] ({name!r})"
    reward = m.get("reward")
    if reward not in REWARD_KINDS:
        raise err(f"{label}: reward must be 'shaped' or 'fixed', not {reward!r}")
    theta = m.get("theta")
    if theta is not None:
        try:
            theta = dict(zip(TERMS, _theta_tuple(theta, where="theta"), strict=True))
        except ValueError as e:
            raise err(f"{label}: {e}") from None
    exponents = m.get("exponents")
    if exponents is not None:
        vals = _triple(exponents)
        if vals is None or not all(_is_real(v) and math.isfinite(v) and v > 0 for v in vals):
            raise err(f"{label}: exponents must be 3 positive numbers {TERMS} or null")
        exponents = dict(zip(TERMS, (float(v) for v in vals), strict=True))
    if reward == "fixed" and (theta is not None or exponents is not None):
        raise err(f"{label}: a fixed-reward model has no theta or exponents")
    steps = m.get("training_steps", 0)
    if not _is_int(steps) or steps < 0:
        raise err(f"{label}: training_steps must be a non-negative int, not {steps!r}")
    evaluation = m.get("evaluation") or {}
    if not isinstance(evaluation, Mapping):
        raise err(f"{label}: evaluation must be an object")
    out = {
        "name": name,
        "reward": reward,
        "theta": theta,
        "exponents": exponents,
        "training_steps": int(steps),
        "evaluation": dict(evaluation),
    }
    out.update({k: v for k, v in m.items() if k not in _MODEL_KEYS})
    return out


def _expected_shapes(layers: Sequence[int], n: int) -> dict[str, tuple[int, ...]]:
    shapes = {}
    for k, (n_in, n_out) in enumerate(zip(layers[:-1], layers[1:], strict=True)):
        shapes[f"layer{k}.weight"] = (n, n_out, n_in)
        shapes[f"layer{k}.bias"] = (n, n_out)
    return shapes


def _triple(v: Any) -> tuple | None:
    if isinstance(v, Mapping):
        if set(v) != set(TERMS):
            return None
        return tuple(v[k] for k in TERMS)
    if isinstance(v, list | tuple) and len(v) == 3:
        return tuple(v)
    return None


def _theta_tuple(theta: Any, *, where: str) -> tuple[int, int, int]:
    if isinstance(theta, np.ndarray):
        theta = theta.tolist()
    vals = _triple(theta)
    if vals is None or not all(_is_int(t) for t in vals):
        raise ValueError(f"{where} must be 3 ints (speed, position, steering), not {theta!r}")
    return tuple(int(t) for t in vals)  # type: ignore[return-value]


def _is_int(v: Any) -> bool:
    return isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_)


def _is_real(v: Any) -> bool:
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)


# ----------------------------------------------------------------------------------------------
# loading


def load(path: str | os.PathLike) -> Zoo:
    """Load a zoo: a run folder, a ``.safetensors`` file (manifest ``X.json`` or
    ``manifest.json`` beside it) or a manifest ``.json``; our format or the published one.

    Raises ``ZooError`` (a ValueError) with a one-line message for anything it will not use.
    """
    weights_path, manifest_path = _locate(Path(path))
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ZooError(f"manifest {manifest_path} is not valid JSON ({e})") from None
    except RecursionError:
        raise ZooError(f"manifest {manifest_path} is nested too deeply to be a manifest") from None
    except OSError as e:
        raise ZooError(f"cannot read manifest {manifest_path}: {e.strerror or e}") from None
    if not isinstance(manifest, dict):
        raise ZooError(f"manifest {manifest_path} is not a JSON object")
    try:
        blob = weights_path.read_bytes()
    except OSError as e:
        raise ZooError(f"cannot read weights file {weights_path}: {e.strerror or e}") from None
    digest = hashlib.sha256(blob).hexdigest()

    if manifest.get("format") == FORMAT:
        return _load_ours(weights_path, manifest_path, manifest, blob, digest)
    if "format" not in manifest and isinstance(manifest.get("order"), list):
        return _load_legacy(weights_path, manifest_path, manifest, blob, digest)
    raise ZooError(
        f"manifest {manifest_path} is not a {FORMAT} manifest "
        f"(format {manifest.get('format')!r}, and no published-zoo 'order' list)"
    )


def _locate(path: Path) -> tuple[Path, Path]:
    if path.is_dir():
        weights = path / WEIGHTS_FILE
        if not weights.exists():
            found = sorted(path.glob("*.safetensors"))
            if len(found) != 1:
                what = "no" if not found else f"{len(found)}"
                raise ZooError(f"{path}: no {WEIGHTS_FILE} and {what} other .safetensors files")
            weights = found[0]
    elif path.suffix == ".json":
        if not path.exists():
            raise ZooError(f"manifest {path} does not exist")
        same_stem = path.with_suffix(".safetensors")
        weights = same_stem if same_stem.exists() else path.with_name(WEIGHTS_FILE)
        if not weights.exists():
            raise ZooError(f"manifest {path}: no weights file {same_stem.name} or {WEIGHTS_FILE}")
        return weights, path
    else:
        weights = path
    if not weights.is_file():
        raise ZooError(f"weights file {weights} does not exist")
    for manifest in (weights.with_suffix(".json"), weights.with_name(MANIFEST_FILE)):
        if manifest.is_file():
            return weights, manifest
    raise ZooError(
        f"weights file {weights} has no manifest ({weights.with_suffix('.json').name} or "
        f"{MANIFEST_FILE} beside it)"
    )


def _parse_safetensors(weights_path: Path, blob: bytes) -> tuple[dict[str, np.ndarray], dict]:
    """Tensors and metadata, without pickle; ZooError if the bytes are not safetensors."""
    try:
        header_len = int.from_bytes(blob[:8], "little")
        if len(blob) < 8 or not 2 <= header_len <= len(blob) - 8:
            raise ValueError("bad header length")
        header = json.loads(blob[8 : 8 + header_len])
        if not isinstance(header, dict):
            raise ValueError("header is not an object")
        metadata = header.get("__metadata__") or {}
        tensors = stnp.load(blob)
    except Exception as e:  # safetensors raises its own error types
        raise ZooError(f"weights file {weights_path} is not a safetensors file ({e})") from None
    for name, arr in tensors.items():
        arr.setflags(write=False)
        if arr.dtype != np.float32:
            raise ZooError(
                f"weights file {weights_path}: tensor {name!r} is {arr.dtype}, not float32"
            )
        if not np.isfinite(arr).all():
            raise ZooError(f"weights file {weights_path}: tensor {name!r} has non-finite values")
    return tensors, metadata


def _check_tensors(weights_path: Path, tensors: dict, layers: list[int], n: int) -> None:
    expected = _expected_shapes(layers, n)
    missing = sorted(set(expected) - set(tensors))
    extra = sorted(set(tensors) - set(expected))
    if missing:
        raise ZooError(f"weights file {weights_path}: tensors missing: {', '.join(missing)}")
    if extra:
        raise ZooError(f"weights file {weights_path}: unexpected tensors: {', '.join(extra)}")
    for name, shape in expected.items():
        if tensors[name].ndim >= 1 and tensors[name].shape[0] != n:
            raise ZooError(
                f"weights file {weights_path}: tensor {name!r} stacks {tensors[name].shape[0]} "
                f"models but its manifest lists {n}"
            )
        if tensors[name].shape != shape:
            raise ZooError(
                f"weights file {weights_path}: tensor {name!r} has shape "
                f"{list(tensors[name].shape)}, expected {list(shape)} "
                f"({n} models, layers {layers})"
            )


def _load_ours(
    weights_path: Path, manifest_path: Path, manifest: dict, blob: bytes, digest: str
) -> Zoo:
    where = f"manifest {manifest_path}"
    version = manifest.get("format_version")
    if version == 1:
        raise ZooError(
            f"{where} has format_version 1, written before zoos carried per-model and manifest "
            f"hashes, so which weights each name drives cannot be checked; export it again"
        )
    if not _is_int(version) or version != FORMAT_VERSION:
        raise ZooError(
            f"{where} has format_version {version!r}; this jaxcross reads version "
            f"{FORMAT_VERSION} only"
        )
    net = _check_network(manifest.get("network"), ZooError, where)
    raw_models = manifest.get("models")
    if not isinstance(raw_models, list) or not raw_models:
        raise ZooError(f"{where}: 'models' must be a non-empty list")
    entries = [
        _check_model_entry(m, i, ZooError, f"{where}: models") for i, m in enumerate(raw_models)
    ]
    names = [e["name"] for e in entries]
    if len(set(names)) != len(names):
        dupes = sorted({x for x in names if names.count(x) > 1})
        raise ZooError(f"{where}: repeated model names: {', '.join(dupes)}")
    expected_sha = manifest.get("sha256")
    if not isinstance(expected_sha, str):
        raise ZooError(f"{where} has no sha256 of its weights file")
    if expected_sha.lower() != digest:
        raise ZooError(
            f"weights file {weights_path} does not match the sha256 in its manifest "
            f"— corrupted or tampered (expected {expected_sha[:12]}…, got {digest[:12]}…)"
        )
    tensors, metadata = _parse_safetensors(weights_path, blob)
    if metadata.get("format") != FORMAT or metadata.get("format_version") != str(FORMAT_VERSION):
        raise ZooError(
            f"weights file {weights_path}: safetensors metadata {metadata!r} is not "
            f"{FORMAT} version {FORMAT_VERSION}"
        )
    _check_tensors(weights_path, tensors, net["layers"], len(entries))
    listed = manifest.get("tensors")
    if listed is not None and listed != {k: list(v.shape) for k, v in tensors.items()}:
        raise ZooError(f"{where}: its 'tensors' shapes do not match the weights file")
    wants = [e.get(_HASH_KEY) for e in entries]
    _check_model_hashes(f"{where}: models", names, wants, tensors, len(net["layers"]) - 1, 64)
    recorded = manifest.get("manifest_sha256")
    if not isinstance(recorded, str):
        raise ZooError(f"{where} has no manifest_sha256, so its content cannot be checked")
    if recorded.lower() != _manifest_sha256(manifest):
        raise ZooError(
            f"{where} does not match its manifest_sha256 — edited or tampered after export"
        )
    models = [_model_info(e, i) for i, e in enumerate(entries)]
    return Zoo(weights_path, tensors, manifest, models, digest, verified=True)


def _check_model_hashes(
    where: str, names: list[str], wants: list, tensors: dict, n_layers: int, digits: int
) -> None:
    """Entry i's hash (at least ``digits`` hex digits of its sha256) is that of the weights at
    index i: every name drives its own weights, and swapped entries are told apart from damage."""
    got = [_model_sha256(tensors, n_layers, i) for i in range(len(names))]
    for i, (name, want) in enumerate(zip(names, wants, strict=True)):
        label = f"{where}[{i}] ({name!r})"
        if not (isinstance(want, str) and len(want) >= digits and _is_hex(want)):
            raise ZooError(f"{label} has no sha256 of its weights ({digits}+ hex digits)")
        want = want.lower()
        if got[i].startswith(want):
            continue
        elsewhere = [j for j, g in enumerate(got) if g.startswith(want)]
        if elsewhere:
            raise ZooError(
                f"{label} is bound to the weights at index {elsewhere[0]}, not {i} — "
                f"manifest entries swapped or reordered"
            )
        raise ZooError(f"{label} does not match its weights' sha256 — corrupted or tampered")


def _is_hex(text: str) -> bool:
    return all(c in "0123456789abcdefABCDEF" for c in text)


def _model_info(e: dict, index: int) -> ModelInfo:
    theta, exps = e["theta"], e["exponents"]
    return ModelInfo(
        name=e["name"],
        index=index,
        reward=e["reward"],
        theta=None if theta is None else tuple(theta[k] for k in TERMS),
        exponents=None if exps is None else tuple(exps[k] for k in TERMS),
        training_steps=e["training_steps"],
        evaluation=e["evaluation"],
        extra={k: v for k, v in e.items() if k not in (*_MODEL_KEYS, _HASH_KEY)},
    )


def _normalise_legacy_name(name: str) -> str:
    if name == _LEGACY_PREFIX:
        return FIXED_NAME
    if name.startswith(_LEGACY_PREFIX + "_"):
        return name[len(_LEGACY_PREFIX) + 1 :]
    return name


def _load_legacy(
    weights_path: Path, manifest_path: Path, legacy: dict, blob: bytes, digest: str
) -> Zoo:
    where = f"manifest {manifest_path}"
    tensors, metadata = _parse_safetensors(weights_path, blob)
    if metadata.get("format", "mlp-relu") != "mlp-relu":
        raise ZooError(f"weights file {weights_path}: format {metadata.get('format')!r} unknown")
    # Infer the layer sizes from the weight chain layer0, layer1, ...
    layers: list[int] = []
    k = 0
    while f"layer{k}.weight" in tensors:
        w = tensors[f"layer{k}.weight"]
        if w.ndim != 3:
            raise ZooError(f"weights file {weights_path}: layer{k}.weight is not [models, out, in]")
        if not layers:
            layers.append(w.shape[2])
        layers.append(w.shape[1])
        k += 1
    if len(layers) < 2:
        raise ZooError(f"weights file {weights_path}: no layer0.weight tensor")
    order = legacy["order"]
    count = metadata.get("count")
    if count is not None and count != str(len(order)):
        raise ZooError(f"{where} lists {len(order)} models, weights metadata says {count}")
    _check_tensors(weights_path, tensors, layers, len(order))

    entries = []
    for i, m in enumerate(order):
        if not isinstance(m, dict) or not isinstance(m.get("name"), str):
            raise ZooError(f"{where}: order[{i}] has no name")
        entry = {
            "name": _normalise_legacy_name(m["name"]),
            "reward": m.get("reward"),
            "theta": m.get("theta"),
            "exponents": m.get("exponents"),
            "training_steps": m.get("num_timesteps", 0),
            "evaluation": {},
            "legacy_name": m["name"],
        }
        entry.update({k: v for k, v in m.items() if k not in (*_MODEL_KEYS, "num_timesteps")})
        entries.append(_check_model_entry(entry, i, ZooError, f"{where}: order"))
        _check_legacy_name(entries[-1], f"{where}: order[{i}] ({m['name']!r})")
    names = [e["name"] for e in entries]
    if len(set(names)) != len(names):
        raise ZooError(f"{where}: model names repeat after normalisation")
    pinned = digest == _PUBLISHED_WEIGHTS_SHA256
    if pinned and _canonical_sha256(legacy) != _PUBLISHED_MANIFEST_SHA256:
        raise ZooError(
            f"{where} is not the published zoo's manifest, though the weights are the "
            f"published ones — edited or tampered"
        )
    _check_model_hashes(
        f"{where}: order", [e["legacy_name"] for e in entries], [m.get("sha") for m in order],
        tensors, len(layers) - 1, _LEGACY_SHA_DIGITS,
    )
    n_in = layers[0]
    manifest = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "network": {
            "type": "mlp-relu",
            "layers": layers,
            "input_shift": [0.0] * n_in,
            "input_scale": [1.0] * n_in,
            "activation": "relu",
        },
        "env": {"preset": "reference"},
        "models": entries,
        "tensors": {k: list(v.shape) for k, v in tensors.items()},
        "sha256": digest if pinned else None,
        "source": {"layout": _LEGACY_LAYOUT, "metadata": metadata},
        "legacy": legacy,
    }
    models = [_model_info(e, i) for i, e in enumerate(entries)]
    return Zoo(weights_path, tensors, manifest, models, digest, verified=pinned)


def _check_legacy_name(e: dict, label: str) -> None:
    """A published-format name spells its model's reward and θ (and θ its exponents), so an
    entry whose name was edited apart from its θ is refused."""
    if e["reward"] == "fixed":
        ok = e["name"] == FIXED_NAME
    else:
        theta, exps = e["theta"], e["exponents"]
        ok = theta is not None and e["name"] == theta_name(tuple(theta[k] for k in TERMS))
        if ok and exps is not None:
            ok = all(
                abs(theta_to_exponent(theta[k]) - exps[k]) < 0.01 for k in TERMS
            )
    if not ok:
        raise ZooError(f"{label}: its name does not agree with its reward, θ and exponents")


# ----------------------------------------------------------------------------------------------
# acting helpers


def _features(features: Any, n_inputs: int) -> np.ndarray:
    x = np.asarray(features)
    if x.dtype.kind not in "biuf":
        raise ValueError(f"features must be numbers, not {x.dtype}")
    if x.ndim not in (1, 2) or x.shape[-1] != n_inputs:
        raise ValueError(
            f"features must have shape ({n_inputs},) or (B, {n_inputs}), not {x.shape}"
        )
    return x.astype(np.float64, copy=False)


def _mask(mask: Any, q_shape: tuple[int, ...]) -> np.ndarray:
    m = np.asarray(mask)
    if m.shape != q_shape:
        raise ValueError(f"mask must have shape {q_shape}, not {m.shape}")
    if m.dtype == np.bool_:
        valid = m
    elif m.dtype.kind in "iu":
        if not np.isin(m, (0, 1)).all():
            raise ValueError("an integer mask must hold only 0 and 1")
        valid = m != 0
    else:
        raise ValueError(f"mask must be bool or 0/1 integers, not {m.dtype}")
    if not valid.any(axis=-1).all():
        raise ValueError("mask has no valid action")
    return valid


def _rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(rng)


def _sample_softmax(
    q: np.ndarray, valid: np.ndarray, rng: np.random.Generator, epsilon: float, temperature: float
) -> np.ndarray:
    """One draw per row from (1-ε)·softmax(Q/T | valid) + ε·uniform(valid), by inverse CDF."""
    if not 0.0 <= epsilon <= 1.0:
        raise ValueError(f"epsilon must be in [0, 1], not {epsilon}")
    if not temperature > 0.0:
        raise ValueError(f"temperature must be > 0, not {temperature}")
    logits = np.where(valid, q / temperature, -np.inf)
    z = np.exp(logits - logits.max(axis=-1, keepdims=True))
    soft = z / z.sum(axis=-1, keepdims=True)
    uniform = valid / valid.sum(axis=-1, keepdims=True)
    p = (1.0 - epsilon) * soft + epsilon * uniform
    cdf = np.cumsum(p, axis=-1)
    u = rng.random(q.shape[:-1] + (1,)) * cdf[..., -1:]
    a = (cdf <= u).sum(axis=-1)  # first index whose cdf exceeds u: never a zero-probability one
    last_valid = q.shape[-1] - 1 - np.argmax(valid[..., ::-1], axis=-1)
    return np.where(a >= q.shape[-1], last_valid, a)


# ----------------------------------------------------------------------------------------------


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m jaxcross.zoo PATH``: check a zoo and print a one-line summary per model."""
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1 or args[0] in ("-h", "--help"):
        print("usage: python -m jaxcross.zoo ZOO  (run folder, .safetensors or manifest .json)")
        return 2
    try:
        zoo = load(args[0])
    except ZooError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if "legacy" not in zoo.manifest:
        check = "sha256 of the weights, every model and the manifest verified"
    elif zoo.verified:
        check = "the study's published zoo: weights and manifest match their pinned sha256"
    else:
        check = "published format: per-model hashes checked; its manifest has no hash to check"
    print(f"{zoo.path}: {len(zoo)} models, layers {zoo.network['layers']}, {check}")
    print(f"sha256 {zoo.sha256}")
    for m in zoo.models:
        theta = "" if m.theta is None else f" theta={m.theta}"
        print(f"  {m.index:4d} {m.name:24s} {m.reward}{theta} steps={m.training_steps}")
    return 0


if __name__ == "__main__":
    sys.exit(main())


__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "ModelInfo",
    "QNetwork",
    "Zoo",
    "ZooError",
    "load",
    "save",
    "theta_name",
]
