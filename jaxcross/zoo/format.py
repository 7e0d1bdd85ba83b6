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

import hashlib
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from safetensors import SafetensorError, safe_open

FORMAT = "jaxcross-zoo"
FORMAT_VERSION = 2
WEIGHTS_FILE = "zoo.safetensors"
MANIFEST_FILE = "manifest.json"
REWARD_KINDS = ("shaped", "fixed")


class ZooError(ValueError):
    """A zoo file that cannot be used: missing, malformed, tampered or inconsistent."""


def canonical_safetensors(blob: bytes) -> bytes:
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


def read_safetensors(weights_path: Path) -> tuple[dict[str, np.ndarray], dict]:
    """Tensors and metadata through the safetensors library (no pickle); ZooError if the file
    is not safetensors, or holds anything but finite float32."""
    try:
        with safe_open(weights_path, framework="numpy") as f:
            metadata = f.metadata() or {}
            tensors = {name: f.get_tensor(name) for name in f.keys()}
    except (SafetensorError, OSError, ValueError) as e:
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


def expected_shapes(layers: Sequence[int], n: int) -> dict[str, tuple[int, ...]]:
    shapes = {}
    for k, (n_in, n_out) in enumerate(zip(layers[:-1], layers[1:], strict=True)):
        shapes[f"layer{k}.weight"] = (n, n_out, n_in)
        shapes[f"layer{k}.bias"] = (n, n_out)
    return shapes


def check_tensors(weights_path: Path, tensors: dict, layers: list[int], n: int) -> None:
    expected = expected_shapes(layers, n)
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


def manifest_sha256(manifest: Mapping[str, Any]) -> str:
    """sha256 of the manifest without its ``manifest_sha256``, as canonical JSON."""
    return canonical_sha256({k: v for k, v in manifest.items() if k != "manifest_sha256"})


def canonical_sha256(value: Any) -> str:
    """sha256 of ``value`` as JSON with sorted keys and no spaces: whitespace and key order do
    not count, every value does."""
    text = json.dumps(value, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def model_sha256(tensors: Mapping[str, np.ndarray], n_layers: int, i: int) -> str:
    """sha256 of model ``i``'s float32 bytes: layer0.weight, layer0.bias, layer1.weight, ..."""
    h = hashlib.sha256()
    for k in range(n_layers):
        h.update(np.ascontiguousarray(tensors[f"layer{k}.weight"][i]).tobytes())
        h.update(np.ascontiguousarray(tensors[f"layer{k}.bias"][i]).tobytes())
    return h.hexdigest()


def check_model_hashes(
    where: str, names: list[str], wants: list, tensors: dict, n_layers: int, digits: int
) -> None:
    """Entry i's hash (at least ``digits`` hex digits of its sha256) is that of the weights at
    index i: every name drives its own weights, and swapped entries are told apart from damage."""
    got = [model_sha256(tensors, n_layers, i) for i in range(len(names))]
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
