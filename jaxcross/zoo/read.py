"""Loading a zoo: ``load`` finds the weights and the manifest, then checks every hash and
shape of ``jaxcross.zoo.format`` (or reads the published zoo) before anything is used."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from jaxcross.spec import is_int
from jaxcross.zoo.format import (
    FORMAT,
    FORMAT_VERSION,
    MANIFEST_FILE,
    WEIGHTS_FILE,
    ZooError,
    check_model_hashes,
    check_tensors,
    manifest_sha256,
    read_safetensors,
)
from jaxcross.zoo.models import ModelInfo, Zoo
from jaxcross.zoo.published import load_published
from jaxcross.zoo.schema import HASH_KEY, check_model_entry, check_network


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
        return _load_ours(weights_path, manifest_path, manifest, digest)
    if "format" not in manifest and isinstance(manifest.get("order"), list):
        return load_published(weights_path, manifest_path, manifest, digest)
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


def _load_ours(
    weights_path: Path, manifest_path: Path, manifest: dict, digest: str
) -> Zoo:
    where = f"manifest {manifest_path}"
    version = manifest.get("format_version")
    if version == 1:
        raise ZooError(
            f"{where} has format_version 1, written before zoos carried per-model and manifest "
            f"hashes, so which weights each name drives cannot be checked; export it again"
        )
    if not is_int(version) or version != FORMAT_VERSION:
        raise ZooError(
            f"{where} has format_version {version!r}; this jaxcross reads version "
            f"{FORMAT_VERSION} only"
        )
    net = check_network(manifest.get("network"), ZooError, where)
    raw_models = manifest.get("models")
    if not isinstance(raw_models, list) or not raw_models:
        raise ZooError(f"{where}: 'models' must be a non-empty list")
    entries = [
        check_model_entry(m, i, ZooError, f"{where}: models") for i, m in enumerate(raw_models)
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
    tensors, metadata = read_safetensors(weights_path)
    if metadata.get("format") != FORMAT or metadata.get("format_version") != str(FORMAT_VERSION):
        raise ZooError(
            f"weights file {weights_path}: safetensors metadata {metadata!r} is not "
            f"{FORMAT} version {FORMAT_VERSION}"
        )
    check_tensors(weights_path, tensors, net["layers"], len(entries))
    listed = manifest.get("tensors")
    if listed is not None and listed != {k: list(v.shape) for k, v in tensors.items()}:
        raise ZooError(f"{where}: its 'tensors' shapes do not match the weights file")
    wants = [e.get(HASH_KEY) for e in entries]
    check_model_hashes(f"{where}: models", names, wants, tensors, len(net["layers"]) - 1, 64)
    recorded = manifest.get("manifest_sha256")
    if not isinstance(recorded, str):
        raise ZooError(f"{where} has no manifest_sha256, so its content cannot be checked")
    if recorded.lower() != manifest_sha256(manifest):
        raise ZooError(
            f"{where} does not match its manifest_sha256 — edited or tampered after export"
        )
    models = [ModelInfo.from_entry(e, i) for i, e in enumerate(entries)]
    return Zoo(weights_path, tensors, manifest, models, digest, verified=True)
