"""The forward programs compiled with XLA CPU's multi-output fusion, in a process of their own.

XLA CPU's default fusion copies every cheap producer into each fusion that uses it; the closed
loop's Newton–Euler recursions then run once per torque, and the swarm's program compiles and
runs slower than under ``MULTI_OUTPUT_FUSION`` (``benchmarks/RESULTS.md``). XLA reads that option
only from ``XLA_FLAGS`` when its backend starts, for the whole process, and rejects it as a
per-compile option (it is a map field of XLA's ``DebugOptions``, which JAX's ``compiler_options``
cannot set). So ``call`` compiles a program in a helper process that has it:

1. the caller's process starts the helper (``sys.executable``, this process's ``sys.path`` and
   environment, ``XLA_FLAGS`` plus the option), which imports JAX while the caller traces;
2. the caller exports the jitted function on its arguments' shapes (``jax.export``: StableHLO)
   and sends it; the helper compiles it for the same number of CPU devices and returns the
   serialised executable (``jax.experimental.serialize_executable``) with the SHA-256 of the
   StableHLO it compiled and its JAX and jaxlib versions, device kind and XLA_FLAGS;
3. the caller checks those against its own program and runtime, loads the executable and runs
   it; later calls with the same key run it again.

The executable is kept in this process only (never on disk), under the key of the program: the
function, its static arguments, the arguments' pytree structure (a ``Task``'s static fields
included), shapes, dtypes, weak types and shardings, and the JAX options that change a trace;
the StableHLO digest is checked on every load. It is the same machine code that a process
started with the option compiles (``tests/test_fusion.py``: the same ISE, bit for bit).

It applies when every argument is concrete (not under an outer ``jit``/``vmap``), every device
is this process's CPU, ``XLA_FLAGS`` has no ``--xla_backend_extra_options`` of its own (the
``jaxforce`` command's process already has the option; a caller's own choice is kept), the
program has no host callback, and ``JAXFORCE_FUSION_HELPER`` is not ``0`` (the off switch). On
any failure (no helper, a timeout, a mismatched digest or version, an executable that fails its
first run) the program is compiled in this process as ``jax.jit`` would, with a
``RuntimeWarning`` saying why. The helper compiles without a persistent compilation cache (an
executable read back from one and serialised again lacks its kernels). ``timings()`` says
where each kept executable's compile went (export, the helper's start, lower, compile and
serialize, the load). Nothing here changes this process's configuration.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import pickle
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from typing import Any

import jax
import jaxlib

# XLA CPU option that compiles every value once: its fusion then never copies a producer into
# each of its users, and it merges loops over the same inputs into multi-output ones.
MULTI_OUTPUT_FUSION = "--xla_backend_extra_options=xla_cpu_use_multi_output_fusion"
OFF_SWITCH = "JAXFORCE_FUSION_HELPER"  # "0": compile in this process
TIMEOUT_S = 600.0  # the helper's compile; past it, the program is compiled here
MAX_PROGRAMS = 16  # executables kept per process (the oldest goes first)
_CONFIG = (
    "jax_enable_x64",
    "jax_default_prng_impl",
    "jax_default_matmul_precision",
    "jax_numpy_dtype_promotion",
)

# The helper: imports JAX with the caller's device count, then compiles one exported program.
HELPER = r"""
import time
started = time.perf_counter()
import hashlib, pickle, sys
read = lambda: pickle.loads(sys.stdin.buffer.read(int(sys.stdin.buffer.readline())))
setup = read()
sys.path[:0] = setup["path"]
import jax, jaxlib, numpy as np
jax.config.update("jax_platforms", "cpu")
jax.config.update("jax_num_cpu_devices", setup["devices"])
jax.config.update("jax_enable_x64", setup["x64"])
# an executable read back from a persistent cache and serialised again lacks its kernels
jax.config.update("jax_enable_compilation_cache", False)
from jax.experimental import serialize_executable
from jax.sharding import Mesh, NamedSharding, PartitionSpec
devices = jax.devices()
imported = time.perf_counter()
exported = read()
received = time.perf_counter()
if exported.nr_devices > 1:
    whole = NamedSharding(Mesh(np.asarray(devices[: exported.nr_devices]), ("devices",)), PartitionSpec())
    call = jax.jit(exported.call, in_shardings=whole, out_shardings=whole)
else:
    call = jax.jit(exported.call)
lowered = call.lower(*exported.in_avals)
lowered_at = time.perf_counter()
compiled = lowered.compile()
compiled_at = time.perf_counter()
payload, in_tree, out_tree = serialize_executable.serialize(compiled)
import os
reply = {
    "payload": payload, "in_tree": in_tree, "out_tree": out_tree,
    "digest": hashlib.sha256(exported.mlir_module_serialized).hexdigest(),
    "runtime": (jax.__version__, jaxlib.__version__, devices[0].platform, devices[0].device_kind,
                len(devices)),
    "xla_flags": os.environ.get("XLA_FLAGS", ""),
    "seconds": {"import": imported - started, "lower": lowered_at - received,
                "compile": compiled_at - lowered_at, "serialize": time.perf_counter() - compiled_at},
}
sys.stdout.buffer.write(pickle.dumps(reply, protocol=4))
"""


class HelperError(RuntimeError):
    """The helper process could not compile the program, or its executable does not fit."""


class NotExportable(HelperError):
    """The program cannot be exported (it has a host callback): it is compiled here, silently."""


XLA_FUSIONS = ("multi-output", "default")  # the choices of xla_flags_with_fusion (``--xla-fusion``)


def xla_flags_with_fusion(flags: str, fusion: str | None) -> str:
    """Returns XLA_FLAGS ``flags`` with the ``fusion`` choice: ``"multi-output"`` adds
    ``MULTI_OUTPUT_FUSION`` (and replaces any other --xla_backend_extra_options), ``"default"``
    removes every --xla_backend_extra_options, None adds it unless ``flags`` already has one.
    For a process about to start JAX (the ``jaxforce`` command, a benchmark's worker): XLA reads
    ``XLA_FLAGS`` once, when its backend starts. Raises ValueError for any other ``fusion``."""
    if fusion is not None and fusion not in XLA_FUSIONS:
        raise ValueError(f"fusion must be one of {XLA_FUSIONS} or None, got {fusion!r}")
    if fusion is None:
        if "xla_backend_extra_options" in flags:
            return flags
        fusion = "multi-output"
    kept = [f for f in flags.split() if not f.startswith("--xla_backend_extra_options")]
    if fusion == "multi-output":
        kept.append(MULTI_OUTPUT_FUSION)
    return " ".join(kept)


def helper_flags(flags: str) -> str:
    """Returns the helper's ``XLA_FLAGS``: the caller's ``flags`` with ``MULTI_OUTPUT_FUSION``."""
    return f"{flags} {MULTI_OUTPUT_FUSION}".strip()


def applies(args: Any = ()) -> bool:
    """Returns whether ``call`` compiles in a helper for ``args`` (see the module's docstring)."""
    if os.environ.get(OFF_SWITCH, "1") == "0" or "xla_backend_extra_options" in os.environ.get(
        "XLA_FLAGS", ""
    ):
        return False
    if jax.process_count() != 1 or any(d.platform != "cpu" for d in jax.devices()):
        return False
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(args))


def _runtime() -> tuple:
    d = jax.devices()
    return (jax.__version__, jaxlib.__version__, d[0].platform, d[0].device_kind, len(d))


def program_key(fn: Callable, args: tuple, static: dict) -> tuple:
    """Returns the key of ``fn(*args, **static)``'s executable: what decides its program."""
    leaves, tree = jax.tree.flatten(args)
    avals = tuple((tuple(a.shape), str(a.dtype), a.weak_type) for a in map(jax.typeof, leaves))
    shardings = tuple(str(x.sharding) if isinstance(x, jax.Array) and x.committed else None for x in leaves)
    options = tuple(str(getattr(jax.config, o)) for o in _CONFIG)
    return (
        fn,
        tuple(sorted(static.items())),
        tree,
        avals,
        shardings,
        options,
        os.environ.get("XLA_FLAGS", ""),
    )


def _is_key(x: Any) -> bool:
    return bool(jax.dtypes.issubdtype(jax.typeof(x).dtype, jax.dtypes.prng_key))


def _impls(leaves: list) -> list:
    return [jax.random.key_impl(x) if _is_key(x) else None for x in leaves]


def _unwrap(leaves: list, impls: list) -> list:
    return [x if i is None else jax.random.key_data(x) for x, i in zip(leaves, impls)]


def _wrap(leaves: list, impls: list) -> list:
    return [x if i is None else jax.random.wrap_key_data(x, impl=i) for x, i in zip(leaves, impls)]


class Program:
    """An executable compiled by the helper, called like ``fn(*args, **static)``; ``seconds``
    says where its compile went (``compile_in_helper``)."""

    def __init__(
        self,
        compiled: Any,
        in_tree: Any,
        in_keys: list,
        out_tree: Any,
        out_keys: list,
        seconds: dict | None = None,
    ) -> None:
        self._compiled, self._in_tree, self._in_keys = compiled, in_tree, in_keys
        self._out_tree, self._out_keys = out_tree, out_keys
        self.seconds = dict(seconds or {})

    def __call__(self, *args: Any) -> Any:
        leaves, tree = jax.tree.flatten(args)
        if tree != self._in_tree:
            raise ValueError(f"arguments of structure {tree}, compiled for {self._in_tree}")
        out = self._compiled(*_unwrap(leaves, self._in_keys))
        return jax.tree.unflatten(self._out_tree, _wrap(list(out), self._out_keys))


def _export(fn: Callable, args: tuple, static: dict) -> tuple:
    """Returns (Exported of ``fn`` on the flat key-free leaves of ``args``, out tree, out key impls)."""
    leaves, in_tree = jax.tree.flatten(args)
    in_keys = _impls(leaves)
    out: dict = {}

    def flat(*raw: Any) -> list:
        result, out["tree"] = jax.tree.flatten(
            fn(*jax.tree.unflatten(in_tree, _wrap(list(raw), in_keys)), **static)
        )
        out["keys"] = _impls(result)
        return _unwrap(result, out["keys"])

    raw = _unwrap(leaves, in_keys)
    specs = [jax.ShapeDtypeStruct(a.shape, a.dtype, weak_type=a.weak_type) for a in map(jax.typeof, raw)]
    try:
        exported = jax.export.export(jax.jit(flat))(*specs)
    except NotImplementedError as e:  # "serialization of host_callbacks is not yet implemented"
        raise NotExportable(f"the program cannot be exported ({e})") from None
    # The reverse-mode rule is a closure (not picklable) and never needed: the helper only compiles.
    return dataclasses.replace(exported, _get_vjp=None), out["tree"], out["keys"]


def _frame(obj: Any) -> bytes:
    data = pickle.dumps(obj, protocol=4)
    return b"%d\n" % len(data) + data


def _start_helper() -> subprocess.Popen:
    env = dict(os.environ, XLA_FLAGS=helper_flags(os.environ.get("XLA_FLAGS", "")), JAX_PLATFORMS="cpu")
    proc = subprocess.Popen(
        [sys.executable, "-c", HELPER],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
    )
    assert proc.stdin is not None
    setup = {
        "path": [p for p in sys.path if p],
        "devices": len(jax.devices()),
        "x64": jax.numpy.result_type(float) == jax.numpy.float64,
    }
    proc.stdin.write(_frame(setup))
    proc.stdin.flush()
    return proc


def compile_in_helper(fn: Callable, args: tuple, static: dict, timeout: float = TIMEOUT_S) -> Program:
    """Returns ``fn(*args, **static)`` compiled by a helper process with ``MULTI_OUTPUT_FUSION``;
    raises ``HelperError`` when it cannot be (the caller then compiles it itself).

    The program's ``seconds`` (wall clock): in this process ``export`` (trace and lower to
    StableHLO, while the helper starts), ``wait`` (from pickling the program to the reply) and
    ``load`` (the executable loaded); in the helper ``import`` (Python's start not included),
    ``lower``, ``compile`` and ``serialize``. The helper's import runs beside the export; what
    outlasts it, its lower and serialize and the program's round trip lie within ``wait``."""
    started = time.perf_counter()
    try:
        proc = _start_helper()  # it imports JAX while this process traces
    except (OSError, ValueError) as e:  # no interpreter to start, or it closed its input at once
        raise HelperError(f"the helper did not start ({type(e).__name__}: {e})") from None
    try:
        exported, out_tree, out_keys = _export(fn, args, static)
        sent = time.perf_counter()
        try:
            message = _frame(exported)
        except Exception as e:  # an exported program that pickle cannot take
            raise HelperError(f"the program cannot be sent to the helper ({type(e).__name__})") from None
        try:
            stdout, stderr = proc.communicate(message, timeout=timeout)
        except subprocess.TimeoutExpired:
            raise HelperError(f"the helper did not compile the program within {timeout:g} s") from None
        except OSError as e:  # it closed its input before reading the program
            raise HelperError(f"the helper stopped ({type(e).__name__}: {e})") from None
        replied = time.perf_counter()
        if proc.returncode != 0:
            lines = stderr.decode(errors="replace").strip().splitlines()
            raise HelperError(f"the helper failed: {lines[-1] if lines else f'exit {proc.returncode}'}")
        try:
            reply = pickle.loads(stdout)
        except Exception as e:
            raise HelperError(f"the helper's reply cannot be read ({type(e).__name__})") from None
        check_reply(reply, exported.mlir_module_serialized)
        devices = jax.devices()[: exported.nr_devices]
        from jax.experimental import serialize_executable

        try:
            compiled = serialize_executable.deserialize_and_load(
                reply["payload"], reply["in_tree"], reply["out_tree"], execution_devices=devices
            )
        except Exception as e:
            raise HelperError(f"the helper's executable cannot be loaded ({type(e).__name__}: {e})") from None
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    seconds = {"export": sent - started, "wait": replied - sent, "load": time.perf_counter() - replied}
    seconds.update({f"helper_{k}": float(v) for k, v in dict(reply.get("seconds", {})).items()})
    leaves, in_tree = jax.tree.flatten(args)
    return Program(compiled, in_tree, _impls(leaves), out_tree, out_keys, seconds)


def check_reply(reply: Any, module: bytes) -> None:
    """Raises ``HelperError`` unless the helper's ``reply`` is an executable of the StableHLO
    ``module``, compiled by this JAX and jaxlib for these devices with this process's XLA_FLAGS
    and the option."""
    if not isinstance(reply, dict) or not {"payload", "in_tree", "out_tree", "digest", "runtime"} <= set(
        reply
    ):
        raise HelperError("the helper's reply is not an executable")
    if reply["digest"] != hashlib.sha256(module).hexdigest():
        raise HelperError("the helper compiled another program")
    if tuple(reply["runtime"]) != _runtime():
        raise HelperError(f"the helper ran {tuple(reply['runtime'])}, this process {_runtime()}")
    if reply.get("xla_flags") != helper_flags(os.environ.get("XLA_FLAGS", "")):
        raise HelperError("the helper ran with other XLA_FLAGS")


_PROGRAMS: dict = {}  # program_key -> Program: this process's executables from the helper


def call(fn: Callable, *args: Any, **static: Any) -> Any:
    """Returns ``fn(*args, **static)`` (``fn`` jitted, ``static`` its static keyword arguments),
    run by an executable that a helper process compiled with ``MULTI_OUTPUT_FUSION`` where that
    applies (``applies``), else by ``fn`` itself; the same values either way, to rounding."""
    if not applies(args):
        return fn(*args, **static)
    key = program_key(fn, args, static)
    program = _PROGRAMS.get(key)
    if program is not None:
        return program(*args, **static) if program is fn else program(*args)
    try:
        program = compile_in_helper(fn, args, static)
        out = program(*args)  # the first run belongs to the check: a broken executable falls back
    except NotExportable:
        program, out = fn, None
    except (HelperError, jax.errors.JaxRuntimeError) as e:
        message = f"compiled in this process with XLA's default fusion: {e}"
        warnings.warn(message, RuntimeWarning, stacklevel=2)
        program, out = fn, None
    if len(_PROGRAMS) >= MAX_PROGRAMS:
        _PROGRAMS.pop(next(iter(_PROGRAMS)))
    _PROGRAMS[key] = program
    return fn(*args, **static) if program is fn else out


def timings() -> list[dict]:
    """Returns the ``seconds`` of each executable from the helper that this process keeps, the
    oldest first (``Program``; a program compiled here has none)."""
    return [dict(p.seconds) for p in _PROGRAMS.values() if isinstance(p, Program)]


def clear() -> None:
    """Forgets this process's executables from the helper (the next call compiles again)."""
    _PROGRAMS.clear()
