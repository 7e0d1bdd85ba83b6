"""Uniform draws of any shape, compiled as one flat draw.

With JAX's partitionable threefry (``jax_threefry_partitionable``, on by default in the JAX
0.10 this was measured with), ``jax.random.uniform`` of a multi-dimensional shape lowers to a
counter over every axis, and XLA's CPU compiler takes seconds over it: 6.3 s for
[2, 1000, 300, 5] on one core, against 0.6 s for the same count drawn flat. The flat draw,
reshaped, holds the same numbers (the counter runs in row-major order; the older, unpartitioned
threefry draws flat anyway), so ``uniform`` changes compile time only, never a value.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp


def uniform(key: jax.Array, shape: tuple[int, ...], dtype=jnp.float32) -> jax.Array:
    """``jax.random.uniform(key, shape, dtype)`` in [0, 1), drawn flat and reshaped."""
    return jax.random.uniform(key, (math.prod(shape),), dtype).reshape(shape)
