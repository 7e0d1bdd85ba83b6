"""One numpy Q-network of a zoo: raw observation features -> Q-values, masked action choice
(greedy, or the study's ε-softmax sampling)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np


def _relu(h):
    return h.clip(min=0)  # numpy and JAX arrays alike


def mlp_q(layers, shift, scale, features, relu=_relu):
    """The zoo's network, the one forward pass of the project for numpy (float64, the
    experiment) and JAX (training, evaluation, simulated sessions) alike:
    ``x' = (x - shift) * scale``, ``h = relu(h Wᵀ + b)`` per hidden layer, ``q = h Wᵀ + b``.

    ``layers``: ``[(W [..., out, in], b [..., out]), ...]`` in PyTorch layout; leading model axes
    of W broadcast against the leading axes of ``features`` ``[..., in]`` (numpy matmul rules).
    The trainer passes ``relu=jax.nn.relu``: the same values, and its gradient at 0 is 0 where
    ``clip``'s is 1/2."""
    h = (features - shift) * scale
    last = len(layers) - 1
    for k, (w, b) in enumerate(layers):
        h = h @ w.swapaxes(-1, -2) + b
        if k < last:
            h = relu(h)
    return h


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
        x = check_features(features, self.n_inputs)
        return mlp_q(self.layers, self.input_shift, self.input_scale, x)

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
        valid = check_mask(mask, q.shape)
        if mode == "greedy":
            a = np.argmax(np.where(valid, q, -np.inf), axis=-1)
        elif mode == "softmax":
            a = _sample_softmax(q, valid, _rng(rng), epsilon, temperature)
        else:
            raise ValueError(f"mode must be 'greedy' or 'softmax', not {mode!r}")
        return int(a) if a.ndim == 0 else a.astype(np.int64)


def check_features(features: Any, n_inputs: int) -> np.ndarray:
    x = np.asarray(features)
    if x.dtype.kind not in "biuf":
        raise ValueError(f"features must be numbers, not {x.dtype}")
    if x.ndim not in (1, 2) or x.shape[-1] != n_inputs:
        raise ValueError(
            f"features must have shape ({n_inputs},) or (B, {n_inputs}), not {x.shape}"
        )
    return x.astype(np.float64, copy=False)


def check_mask(mask: Any, q_shape: tuple[int, ...]) -> np.ndarray:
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
