"""The model axis across devices and processes: the 1-D ``model`` mesh, placing stacked models
on it (each process places, or builds, only its own devices' shards) and gathering them back to
the host. The trainer, the evaluation and the checkpoints all place and gather through here."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def model_mesh(devices: int | None = None) -> Mesh:
    """A 1-D mesh over the first ``devices`` devices (default all) along the model axis."""
    return Mesh(np.array(jax.devices()[:devices]), ("model",))


def is_key(x) -> bool:
    """Whether ``x`` holds typed PRNG keys (stored and placed as their uint32 key data)."""
    return jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def shard_models(tree, mesh: Mesh):
    """Place every leaf's leading (model) axis across the mesh's devices. Each process
    places only the shards of its own devices (``jax.make_array_from_callback``), so with
    several processes (``jaxcross.learn.cluster``) the mesh may span all of them."""
    sharding = NamedSharding(mesh, PartitionSpec("model"))

    def place(x):
        if isinstance(x, jax.Array) and x.sharding == sharding:
            return x  # placed already (build_sharded)
        if is_key(x):
            return jax.random.wrap_key_data(place(jax.random.key_data(x)))
        host = np.asarray(x)  # slicing a device array would compile a program per shard
        return jax.make_array_from_callback(x.shape, sharding, lambda index: host[index])

    return jax.tree.map(place, tree)


def build_sharded(build: Callable, inputs: tuple, mesh: Mesh):
    """``build(*inputs)`` — stacked models from stacked rows of ``inputs`` (keys, params,
    starting weights), row by row — placed on the mesh's model axis as ``shard_models``
    places it, but each process builds only the rows of its own devices' shards: no process
    holds, even briefly, the replay buffers of the models other hosts train."""
    sharding = NamedSharding(mesh, PartitionSpec("model"))
    as_data = lambda tree: jax.tree.map(  # noqa: E731
        lambda x: jax.random.key_data(x) if is_key(x) else x, tree)
    shapes, treedef = jax.tree.flatten(jax.eval_shape(build, *inputs))
    data_shapes = jax.tree.leaves(jax.eval_shape(lambda *a: as_data(build(*a)), *inputs))
    built: dict[tuple, list] = {}

    def shard(index, leaf: int):
        rows = index[0]
        if (rows.start, rows.stop) not in built:
            part = jax.tree.map(lambda x: x[rows], inputs)
            built[rows.start, rows.stop] = jax.tree.leaves(jax.device_get(as_data(build(*part))))
        return built[rows.start, rows.stop][leaf][(slice(None), *index[1:])]

    leaves = []
    for i, (shape, data) in enumerate(zip(shapes, data_shapes, strict=True)):
        x = jax.make_array_from_callback(data.shape, sharding, lambda index, i=i: shard(index, i))
        leaves.append(jax.random.wrap_key_data(x) if is_key(shape) else x)
    return jax.tree.unflatten(treedef, leaves)


def gather(tree):
    """Host (numpy) copies of every leaf, the whole model axis on every process: sharded
    arrays spanning several processes are all-gathered (a collective: every process calls
    this at the same point), the rest copied as ``jax.device_get`` does."""
    if jax.process_count() == 1:
        return jax.device_get(tree)
    leaves, treedef = jax.tree.flatten(tree)
    spread = [isinstance(x, jax.Array) and not x.is_fully_addressable for x in leaves]
    gathered = iter(_replicated([x for x, s in zip(leaves, spread, strict=True) if s]))
    return jax.tree.unflatten(treedef, [np.asarray(next(gathered)) if s else jax.device_get(x)
                                        for x, s in zip(leaves, spread, strict=True)])


def _identity(*xs):
    return xs


def _replicated(arrays: list[jax.Array]) -> tuple:
    """``arrays`` replicated on every device, all in one program: one collective launch for a
    whole tree where ``multihost_utils.process_allgather`` launches one per leaf (a chunk's
    statistics are 7 leaves, a selection's accumulators about 30 per batch of models; over
    gloo each launch cost milliseconds)."""
    if not arrays:
        return ()
    if not all(isinstance(x.sharding, NamedSharding) for x in arrays):
        from jax.experimental import multihost_utils  # a layout not of this module's making

        return tuple(multihost_utils.process_allgather(list(arrays), tiled=True))
    whole = tuple(x.sharding.update(spec=PartitionSpec()) for x in arrays)
    return jax.jit(_identity, out_shardings=whole)(*arrays)


def pad_to_devices(n: int, devices: int) -> int:
    """The model count rounded up to a multiple of the device count (padding rows repeat
    the last model and are dropped at export)."""
    return -(-n // devices) * devices
