"""The study's published zoo (``reference_zoo.safetensors`` + ``reference_zoo.json`` with an
``"order"`` list), read into our manifest layout; its own file is pinned by sha256."""

from __future__ import annotations

from pathlib import Path

from jaxcross.spec import FIXED_NAME, TERMS, theta_name, theta_to_exponent
from jaxcross.zoo.format import (
    FORMAT,
    FORMAT_VERSION,
    ZooError,
    canonical_sha256,
    check_model_hashes,
    check_tensors,
    read_safetensors,
)
from jaxcross.zoo.models import ModelInfo, Zoo
from jaxcross.zoo.schema import MODEL_KEYS, check_model_entry, normalise_legacy_name

_LEGACY_LAYOUT = "reference-order"
# The study's published zoo (reference_zoo.safetensors + reference_zoo.json), pinned: the
# weights file's sha256 and the sha256 of its manifest as canonical JSON.
_PUBLISHED_WEIGHTS_SHA256 = "3fd608f718efd9438f1cd8acba692caf1449fd55e78fc0102e63723ccdc78915"
_PUBLISHED_MANIFEST_SHA256 = "538b5590947df2aab5f40a8e6d62870e783f2c71690793ce870cbcdd7318d1a5"
_LEGACY_SHA_DIGITS = 12


def load_published(
    weights_path: Path, manifest_path: Path, legacy: dict, digest: str
) -> Zoo:
    where = f"manifest {manifest_path}"
    tensors, metadata = read_safetensors(weights_path)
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
    check_tensors(weights_path, tensors, layers, len(order))

    entries = []
    for i, m in enumerate(order):
        if not isinstance(m, dict) or not isinstance(m.get("name"), str):
            raise ZooError(f"{where}: order[{i}] has no name")
        entry = {
            "name": normalise_legacy_name(m["name"]),
            "reward": m.get("reward"),
            "theta": m.get("theta"),
            "exponents": m.get("exponents"),
            "training_steps": m.get("num_timesteps", 0),
            "evaluation": {},
            "legacy_name": m["name"],
        }
        entry.update({k: v for k, v in m.items() if k not in (*MODEL_KEYS, "num_timesteps")})
        entries.append(check_model_entry(entry, i, ZooError, f"{where}: order"))
        _check_legacy_name(entries[-1], f"{where}: order[{i}] ({m['name']!r})")
    names = [e["name"] for e in entries]
    if len(set(names)) != len(names):
        raise ZooError(f"{where}: model names repeat after normalisation")
    pinned = digest == _PUBLISHED_WEIGHTS_SHA256
    if pinned and canonical_sha256(legacy) != _PUBLISHED_MANIFEST_SHA256:
        raise ZooError(
            f"{where} is not the published zoo's manifest, though the weights are the "
            f"published ones — edited or tampered"
        )
    check_model_hashes(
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
    models = [ModelInfo.from_entry(e, i) for i, e in enumerate(entries)]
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
