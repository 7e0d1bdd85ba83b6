"""Writing a zoo: ``save`` validates everything, then writes the weights and the manifest of
``jaxcross.zoo.format``, each atomically, byte-for-byte the same for the same inputs."""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import safetensors.numpy as stnp

from jaxcross.io import atomic_write, fsync_dir
from jaxcross.zoo.format import (
    FORMAT,
    FORMAT_VERSION,
    MANIFEST_FILE,
    WEIGHTS_FILE,
    canonical_safetensors,
    expected_shapes,
    manifest_sha256,
    model_sha256,
)
from jaxcross.zoo.schema import check_model_entry, check_network, jsonable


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
    net = check_network(network, ValueError, "network")
    entries = [check_model_entry(m, i, ValueError, "models") for i, m in enumerate(models)]
    names = [e["name"] for e in entries]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ValueError(f"model names must be unique; repeated: {', '.join(dupes)}")
    if not entries:
        raise ValueError("a zoo needs at least one model")
    expected = expected_shapes(net["layers"], len(entries))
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

    blob = canonical_safetensors(
        stnp.save(tensors, metadata={"format": FORMAT, "format_version": str(FORMAT_VERSION)})
    )
    n_layers = len(net["layers"]) - 1
    for i, e in enumerate(entries):
        e["sha256"] = model_sha256(tensors, n_layers, i)
    manifest = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "network": net,
        "env": jsonable(dict(env), "env"),
        "models": [jsonable(e, f"models[{i}]") for i, e in enumerate(entries)],
        "tensors": {k: list(v.shape) for k, v in tensors.items()},
        "sha256": hashlib.sha256(blob).hexdigest(),
    }
    if extra is not None:
        manifest["extra"] = jsonable(dict(extra), "extra")
    manifest["manifest_sha256"] = manifest_sha256(manifest)
    text = json.dumps(manifest, indent=2, allow_nan=False) + "\n"

    run_dir.mkdir(parents=True, exist_ok=True)
    manifest_path = run_dir / MANIFEST_FILE
    if manifest_path.is_symlink() or manifest_path.exists():
        manifest_path.unlink()
        fsync_dir(run_dir)
    atomic_write(run_dir / WEIGHTS_FILE, blob)
    atomic_write(run_dir / MANIFEST_FILE, text.encode())
    return manifest_path
