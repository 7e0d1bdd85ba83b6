"""A loaded zoo: its models' manifest entries (``ModelInfo``) and the stacked weights, with
one ``QNetwork`` per model by name, by θ, or the fixed-reward one."""

from __future__ import annotations

import difflib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from jaxcross.spec import TERMS
from jaxcross.zoo.format import ZooError
from jaxcross.zoo.policy import QNetwork, check_features, mlp_q
from jaxcross.zoo.schema import HASH_KEY, MODEL_KEYS, normalise_legacy_name, theta_tuple

OBSERVATION_FLAGS = ("observe_motion", "observe_car_motion")  # the manifest's env entries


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

    @classmethod
    def from_entry(cls, e: dict, index: int) -> ModelInfo:
        """The info of a checked manifest entry (``schema.check_model_entry``) at ``index``."""
        theta, exps = e["theta"], e["exponents"]
        return cls(
            name=e["name"],
            index=index,
            reward=e["reward"],
            theta=None if theta is None else tuple(theta[k] for k in TERMS),
            exponents=None if exps is None else tuple(exps[k] for k in TERMS),
            training_steps=e["training_steps"],
            evaluation=e["evaluation"],
            extra={k: v for k, v in e.items() if k not in (*MODEL_KEYS, HASH_KEY)},
        )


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
        self._layers64: list[tuple[np.ndarray, np.ndarray]] | None = None
        self._n_layers = len(net["layers"]) - 1

    @property
    def names(self) -> list[str]:
        return [m.name for m in self.models]

    @property
    def observation(self) -> dict[str, bool]:
        """What the models expect in the observation's unused slot, as the keyword arguments
        of ``jaxcross.make_params``: ``observe_motion`` (the pedestrian's last displacement)
        and ``observe_car_motion`` (the car's own last move), each the manifest's ``env``
        entry; False for the published zoo and for zoos trained before the flag existed."""
        env = self.manifest.get("env") or {}
        return {key: bool(env.get(key, False)) for key in OBSERVATION_FLAGS}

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
        t = theta_tuple(theta, where="theta")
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
        if self._layers64 is None:  # biases [M, 1, out]: one row per model (see below)
            w = {k: v.astype(np.float64) for k, v in self.weights.items()}
            self._layers64 = [(w[f"layer{k}.weight"], w[f"layer{k}.bias"][:, None, :])
                              for k in range(self._n_layers)]
        x = check_features(features, self._shift.shape[0])
        # features [..., 1, 1, in]: a (model, row) pair of axes, so each model's W [M, out, in]
        # meets every observation; the result [..., M, 1, out] drops the row axis.
        return mlp_q(self._layers64, self._shift, self._scale, x[..., None, None, :])[..., 0, :]

    def _resolve(self, name: str) -> ModelInfo | None:
        if name in self._by_name:
            return self._by_name[name]
        return self._by_name.get(normalise_legacy_name(name))

    def _network(self, m: ModelInfo) -> QNetwork:
        layers = [
            (self.weights[f"layer{k}.weight"][m.index], self.weights[f"layer{k}.bias"][m.index])
            for k in range(self._n_layers)
        ]
        return QNetwork(layers, self._shift, self._scale, name=m.name)
