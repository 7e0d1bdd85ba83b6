"""The manifest's model entries and network spec: the checks shared by ``save`` and ``load``
(``err`` is ValueError when saving, ZooError when loading), JSON-safe values, and the published
zoo's model-name spelling."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from jaxcross.spec import FIXED_NAME, TERMS, is_int
from jaxcross.zoo.format import REWARD_KINDS

NET_KEYS = ("type", "layers", "input_shift", "input_scale", "activation")
MODEL_KEYS = ("name", "reward", "theta", "exponents", "training_steps", "evaluation")
HASH_KEY = "sha256"  # a model entry's hash of its weights: kept in the manifest, not in extra
LEGACY_PREFIX = "maskedDQN"


def jsonable(value: Any, where: str) -> Any:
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
            out[k] = jsonable(v, f"{where}.{k}")
        return out
    if isinstance(value, list | tuple):
        return [jsonable(v, f"{where}[{i}]") for i, v in enumerate(value)]
    raise ValueError(f"{where}: {type(value).__name__} is not JSON-serialisable")


def check_network(network: Any, err: type[Exception], where: str) -> dict:
    if not isinstance(network, Mapping):
        raise err(f"{where}: the network spec must be a JSON object")
    kind, act = network.get("type"), network.get("activation", "relu")
    if kind != "mlp-relu" or act != "relu":
        raise err(f"{where}: network type {kind!r} / activation {act!r}; only mlp-relu/relu known")
    layers = network.get("layers")
    if (
        not isinstance(layers, list | tuple)
        or len(layers) < 2
        or not all(is_int(n) and n >= 1 for n in layers)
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
    extra = {k: jsonable(v, f"network.{k}") for k, v in network.items() if k not in NET_KEYS}
    return {"type": "mlp-relu", "layers": layers, **vecs, "activation": "relu", **extra}


def check_model_entry(m: Any, i: int, err: type[Exception], where: str) -> dict:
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
            theta = dict(zip(TERMS, theta_tuple(theta, where="theta"), strict=True))
        except ValueError as e:
            raise err(f"{label}: {e}") from None
    exponents = m.get("exponents")
    if exponents is not None:
        vals = triple(exponents)
        if vals is None or not all(is_real(v) and math.isfinite(v) and v > 0 for v in vals):
            raise err(f"{label}: exponents must be 3 positive numbers {TERMS} or null")
        exponents = dict(zip(TERMS, (float(v) for v in vals), strict=True))
    if reward == "fixed" and (theta is not None or exponents is not None):
        raise err(f"{label}: a fixed-reward model has no theta or exponents")
    steps = m.get("training_steps", 0)
    if not is_int(steps) or steps < 0:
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
    out.update({k: v for k, v in m.items() if k not in MODEL_KEYS})
    return out


def triple(v: Any) -> tuple | None:
    if isinstance(v, Mapping):
        if set(v) != set(TERMS):
            return None
        return tuple(v[k] for k in TERMS)
    if isinstance(v, list | tuple) and len(v) == 3:
        return tuple(v)
    return None


def theta_tuple(theta: Any, *, where: str) -> tuple[int, int, int]:
    if isinstance(theta, np.ndarray):
        theta = theta.tolist()
    vals = triple(theta)
    if vals is None or not all(is_int(t) for t in vals):
        raise ValueError(f"{where} must be 3 ints (speed, position, steering), not {theta!r}")
    return tuple(int(t) for t in vals)  # type: ignore[return-value]


def is_real(v: Any) -> bool:
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)


def normalise_legacy_name(name: str) -> str:
    if name == LEGACY_PREFIX:
        return FIXED_NAME
    if name.startswith(LEGACY_PREFIX + "_"):
        return name[len(LEGACY_PREFIX) + 1 :]
    return name
