"""The device mesh a swarm is evaluated on: every device JAX sees, in this process and, under
``jax.distributed``, in every other one.

One axis, ``"swarm"``: the fitness of a swarm is evaluated with its particles split over the
devices (padded to a multiple of the device count, see ``pso``), while the optimiser's state and
every result stay replicated, so each process can read them and the arithmetic is the same as on
one device. Nothing here changes JAX's configuration: how many devices there are is the caller's
choice (``jax.config.update("jax_num_cpu_devices", n)``, ``jax.distributed.initialize``).
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "swarm"
# A swarm with fewer particles per device than this runs whole on one device (in one process):
# a step of the closed loop then costs about the same for 8 particles as for 16 (XLA CPU's
# fixed cost per kernel), so splitting it only adds threads that contend for the cores.
MIN_PARTICLES_PER_DEVICE = 16


def swarm_mesh(n_particles: int | None = None) -> Mesh | None:
    """Returns the 1-D mesh ``("swarm",)`` of all global devices, or None on a single device.

    Also None, in a single process, for a swarm of ``n_particles`` smaller than
    ``MIN_PARTICLES_PER_DEVICE`` per device: it runs whole on the default device. Under
    ``jax.distributed`` every swarm is split, so that each process gets the whole result.
    """
    devices = jax.devices()
    if len(devices) <= 1:
        return None
    small = n_particles is not None and n_particles < MIN_PARTICLES_PER_DEVICE * len(devices)
    if small and jax.process_count() == 1:
        return None
    return Mesh(np.asarray(devices), (AXIS,))


def layout(n_particles: int) -> tuple[Mesh | None, int, int]:
    """Returns (mesh, blocks, rows): how a swarm of ``n_particles`` is split over the devices --
    ``swarm_mesh(n_particles)``, the number of equal blocks (one per device; 1 when the swarm is
    not split) and the rows of each block, the swarm padded up to ``blocks * rows`` rows."""
    swarm = swarm_mesh(n_particles)
    blocks = 1 if swarm is None else swarm.size
    return swarm, blocks, -(-n_particles // blocks)


def shard_rows(x: jax.Array, mesh: Mesh) -> jax.Array:
    """Returns ``x`` constrained to have its leading axis split over ``mesh`` (inside jit).

    The leading size must be a multiple of ``mesh.size``. Under ``jax.vmap`` the batching rule
    of ``with_sharding_constraint`` leaves the batch axis unconstrained.
    """
    spec = PartitionSpec(AXIS, *([None] * (x.ndim - 1)))
    return jax.lax.with_sharding_constraint(x, NamedSharding(mesh, spec))


def replicate(tree: Any, mesh: Mesh) -> Any:
    """Returns ``tree`` with every leaf constrained to be whole on every device of ``mesh``."""
    return jax.lax.with_sharding_constraint(tree, NamedSharding(mesh, PartitionSpec()))


def _to_global(x: Any, sharding: NamedSharding) -> Any:
    if isinstance(x, jax.core.Tracer):
        return x  # inside an outer transformation: its caller's inputs are the ones to convert
    if isinstance(x, jax.Array) and x.sharding.device_set == sharding.device_set:
        return x  # already a global array over the mesh
    if isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
        data = jax.make_array_from_process_local_data(sharding, np.asarray(jax.random.key_data(x)))
        return jax.random.wrap_key_data(data, impl=jax.random.key_impl(x))
    if isinstance(x, (jax.Array, np.ndarray, np.generic)):
        return jax.make_array_from_process_local_data(sharding, np.asarray(x))
    return x  # Python scalars and static fields: the same in every process by construction


def global_inputs(tree: Any) -> Any:
    """Returns ``tree`` with its array leaves as global arrays replicated over ``swarm_mesh()``
    when several ``jax.distributed`` processes run; unchanged in a single process.

    Multi-controller JAX wants a jitted computation over devices of several processes to be given
    global arrays; every process must pass the same values (the same program, the same key).
    """
    mesh = swarm_mesh()
    if mesh is None or jax.process_count() == 1:
        return tree
    sharding = NamedSharding(mesh, PartitionSpec())
    return jax.tree.map(lambda x: _to_global(x, sharding), tree)
