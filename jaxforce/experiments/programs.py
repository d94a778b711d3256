"""An on-disk store of traced programs (``jax.export``), so that a second run in a new process
neither traces nor lowers them: it reads the StableHLO back, and XLA's persistent compilation
cache supplies the executable.

Tracing the vmapped closed loop takes seconds on a CPU (JAX's batching of every equation of the
step), more than loading its executable, so a cache of executables alone still leaves a second
``jaxforce tune`` seconds of tracing. The ``jaxforce`` command turns this store on next to JAX's
persistent cache; ``import jaxforce`` never does.

A program is stored under a SHA-256 of everything that decides it: the caller's name for it (the
function and its options), the arguments' pytree structure with every static field (a ``Task``'s
robot tables in full), the arguments' shapes, dtypes and weak types, the jaxforce source files,
the JAX, jaxlib, NumPy, optax, chex and Python versions, the devices and process count,
``XLA_FLAGS`` and the JAX options that change a trace (x64, PRNG implementation, matmul
precision, dtype promotion). An entry that cannot be read is rebuilt. Programs with host
callbacks (progress updates) cannot be exported and are compiled as usual. Entries are pickles:
the store must be as private as the compilation cache it sits in.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.metadata
import os
import pickle
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import jaxlib
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

FORMAT = 1
SUFFIX = ".jaxforce-program"
_CONFIG = (
    "jax_enable_x64",
    "jax_default_prng_impl",
    "jax_threefry_partitionable",
    "jax_default_matmul_precision",
    "jax_numpy_dtype_promotion",
    "jax_numpy_rank_promotion",
)


@functools.cache
def _source_digest() -> str:
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


@functools.cache
def _traced_dependencies() -> tuple:
    """Versions of the other packages whose code is traced into the programs (optax's Adam in
    the refinement, NumPy's constants)."""
    return tuple((name, importlib.metadata.version(name)) for name in ("numpy", "optax", "chex"))


def _is_key(x: Any) -> bool:
    return bool(jnp.issubdtype(jax.typeof(x).dtype, jax.dtypes.prng_key))


def program_key(name: tuple, args: tuple) -> str:
    """Returns the store's key (hex SHA-256) of the program ``name`` called on ``args``."""
    leaves, tree = jax.tree.flatten(args)
    avals = [jax.typeof(x) for x in leaves]
    committed = [str(x.sharding) if isinstance(x, jax.Array) and x.committed else None for x in leaves]
    parts = (
        FORMAT,
        name,
        tree,
        [(a.shape, str(a.dtype), a.weak_type) for a in avals],
        committed,
        _source_digest(),
        (jax.__version__, jaxlib.__version__, sys.version_info[:3], _traced_dependencies()),
        [(d.platform, d.device_kind, d.id) for d in jax.devices()],
        jax.process_count(),
        os.environ.get("XLA_FLAGS", ""),
        [str(getattr(jax.config, option)) for option in _CONFIG],
    )
    return hashlib.sha256(pickle.dumps(parts, protocol=4)).hexdigest()


class StoredProgram:
    """A compiled exported program, called like ``jax.jit(fn)`` compiled on the same arguments."""

    def __init__(self, compiled: Any, in_keys: list, out_tree: Any, out_keys: list) -> None:
        self._compiled, self._in_keys, self._out_tree, self._out_keys = compiled, in_keys, out_tree, out_keys

    def __call__(self, *args: Any) -> Any:
        raw = _key_data(jax.tree.leaves(args), self._in_keys)
        out = self._compiled(*raw)
        return jax.tree.unflatten(self._out_tree, _wrap_keys(out, self._out_keys))

    def memory_analysis(self) -> Any:
        """XLA's memory estimate of the executable."""
        return self._compiled.memory_analysis()


def _key_data(leaves: list, impls: list) -> list:
    return [x if impl is None else jax.random.key_data(x) for x, impl in zip(leaves, impls)]


def _wrap_keys(leaves: list, impls: list) -> list:
    return [x if impl is None else jax.random.wrap_key_data(x, impl=impl) for x, impl in zip(leaves, impls)]


def _export(fn: Callable, in_tree: Any, in_keys: list, raw: list) -> tuple | None:
    """Returns (Exported, out_tree, out key impls) of ``fn`` on flat key-free leaves, or None when
    the program cannot be exported (a host callback, for one)."""
    out_info: dict = {}

    def flat(*leaves: Any) -> list:
        args = jax.tree.unflatten(in_tree, _wrap_keys(list(leaves), in_keys))
        out, out_info["tree"] = jax.tree.flatten(fn(*args))
        out_info["keys"] = [str(jax.random.key_impl(o)) if _is_key(o) else None for o in out]
        return _key_data(out, out_info["keys"])

    specs = [jax.ShapeDtypeStruct(a.shape, a.dtype, weak_type=a.weak_type) for a in map(jax.typeof, raw)]
    try:
        exported = jax.export.export(jax.jit(flat))(*specs)
    except NotImplementedError:  # "serialization of host_callbacks is not yet implemented"
        return None
    # The reverse-mode rule is a closure (not picklable) and never needed: the store only runs.
    return dataclasses.replace(exported, _get_vjp=None), out_info["tree"], out_info["keys"]


def _read(path: Path) -> tuple | None:
    try:
        record = pickle.loads(path.read_bytes())
    except Exception:  # missing, or a damaged or foreign entry (rebuilt and overwritten)
        return None
    return record if isinstance(record, tuple) and len(record) == 3 else None


def _write(path: Path, record: tuple) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".tmp", delete=False) as f:
            f.write(pickle.dumps(record, protocol=4))
        os.replace(f.name, path)
    except (OSError, pickle.PicklingError, TypeError, AttributeError):
        pass  # an unwritable store (or record) is no reason to fail the run: it compiles as before


def compile_stored(store: Path, name: tuple, fn: Callable | None, args: tuple) -> StoredProgram | None:
    """Returns ``fn`` compiled for ``args`` from the program in ``store`` (exporting it there first
    if it is missing), or None when ``fn`` cannot be exported. ``fn`` None only loads: None when
    the program is not stored (``args`` then need only the shapes and dtypes of the real ones)."""
    leaves, in_tree = jax.tree.flatten(args)
    in_keys = [str(jax.random.key_impl(x)) if _is_key(x) else None for x in leaves]
    raw = _key_data(leaves, in_keys)
    path = Path(store) / (program_key(name, args) + SUFFIX)
    record = _read(path)
    if record is None:
        if fn is None:
            return None
        record = _export(fn, in_tree, in_keys, raw)
        if record is None:
            return None
        _write(path, record)
    exported, out_tree, out_keys = record
    if exported.nr_devices > 1:  # a swarm split over devices: inputs and results whole on each
        devices = Mesh(np.asarray(jax.devices()[: exported.nr_devices]), ("devices",))
        whole = NamedSharding(devices, PartitionSpec())
        call = jax.jit(exported.call, in_shardings=whole, out_shardings=whole)
    else:
        call = jax.jit(exported.call)
    compiled = call.lower(*raw).compile()
    return StoredProgram(compiled, in_keys, out_tree, out_keys)
