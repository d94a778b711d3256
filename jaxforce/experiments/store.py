"""Finished units of work of a long run, kept on disk so that an interrupted run resumes.

A run into an output folder ``out`` (``jaxforce reproduce``, the studies, the benchmark scripts)

- writes every file atomically (``write_atomic``): a temporary file ``.jaxforce-tmp-*`` in the
  same folder, then ``os.replace``, so a file is the old one, the new one or absent, never half
  written (a temporary file that a killed process leaves behind is removed by the next run,
  ``remove_temporaries``);
- keeps each finished unit of work (a PSO grid, a study, a benchmark case) as
  ``out/.jaxforce-units/<name>.npz``: its arrays (``encode``) and a JSON text (``save_unit``);
- records in ``out/.jaxforce-units/fingerprint.json`` what the units depend on (``fingerprint``:
  the configuration, the versions of JAX and jaxlib, the dtype, the backend and its device count,
  ``XLA_FLAGS`` and a hash of jaxforce's source). A run whose fingerprint differs discards the
  units and starts afresh (``open_units``), so that results of two configurations are never mixed;
- holds ``lock(out)`` while it writes: a second process is refused with ``Locked`` (naming the
  pid of the holder). The lock is an OS lock (``flock``) on ``out/.jaxforce.lock``, which holds
  the pid: the OS releases it when its process dies, even by SIGKILL, so a lock left by a dead
  process is simply taken over by the next run.

Under ``interruptible()`` Ctrl-C raises ``KeyboardInterrupt`` as usual, except where Python would
only print and drop it (a garbage-collection callback, such as JAX's, or a ``__del__``): there it
is kept for the next ``save_unit``, which raises it once its unit is written.

A unit's result is the same whether computed now or loaded (its arrays are stored bit for bit and
its random keys are per unit, see ``config``), so resuming gives the results of an uninterrupted
run. Everything here is a function of its arguments and the files, except ``lock`` and
``interruptible``.
"""

from __future__ import annotations

import contextlib
import functools
import gc
import hashlib
import io
import json
import os
import signal
import tempfile
import threading
import types
import typing
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, BinaryIO, Union

import jax
import numpy as np

try:
    import fcntl
except ImportError:  # Windows: the lock file alone (see ``lock``)
    fcntl = None  # type: ignore[assignment]

UNITS = ".jaxforce-units"
LOCK = ".jaxforce.lock"
TMP_PREFIX = ".jaxforce-tmp-"
FINGERPRINT = "fingerprint.json"
_SOURCE = Path(__file__).resolve().parent.parent  # the jaxforce package


class Locked(RuntimeError):
    """Another process holds the output folder's lock."""

    def __init__(self, path: Path, pid: int | None) -> None:
        who = f"pid {pid}" if pid is not None else "another process"
        super().__init__(
            f"{path.parent} is in use by another run ({who}, lock file {path}); wait for it to "
            "finish or choose another output folder"
        )
        self.path, self.pid = path, pid


# ----------------------------------------------------------------------------------------------
# atomic files


def write_atomic(path: os.PathLike | str, data: bytes | str | Callable[[BinaryIO], None]) -> Path:
    """Writes ``data`` (bytes, text as UTF-8, or a function writing into a binary file) to ``path``
    through a temporary file in the same folder and ``os.replace``; returns the path."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=TMP_PREFIX, suffix=path.suffix)
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # as open() would make it (mkstemp's is 0o600)
        with os.fdopen(fd, "wb") as f:
            if callable(data):
                data(f)
            else:
                f.write(data.encode("utf-8") if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def remove_temporaries(folder: os.PathLike | str) -> None:
    """Removes the temporary files a killed process left in ``folder`` (call it holding the lock)."""
    for p in Path(folder).glob(TMP_PREFIX + "*"):
        with contextlib.suppress(OSError):
            p.unlink()


# ----------------------------------------------------------------------------------------------
# pytrees of arrays <-> named arrays


def encode(tree: Any, prefix: str = "") -> dict[str, np.ndarray]:
    """Returns the arrays of a pytree of NamedTuples, dicts, None and arrays by path ("a/b");
    a PRNG key array is stored as its key data under "path@impl"."""
    if isinstance(tree, tuple) and hasattr(tree, "_fields"):
        items: Any = zip(tree._fields, tree)
    elif isinstance(tree, dict):
        items = tree.items()
    elif tree is None:
        return {}
    elif jax.dtypes.issubdtype(getattr(tree, "dtype", None), jax.dtypes.prng_key):
        return {f"{prefix}@{jax.random.key_impl(tree)}": np.asarray(jax.random.key_data(tree))}
    else:
        return {prefix: np.asarray(tree)}
    out: dict[str, np.ndarray] = {}
    for name, value in items:
        out.update(encode(value, f"{prefix}/{name}" if prefix else str(name)))
    return out


def decode(tp: Any, arrays: dict[str, np.ndarray], prefix: str = "") -> Any:
    """Returns the value of type ``tp`` (a NamedTuple class, ``dict`` of arrays, an array type,
    ``X | None`` or ``Any``) that ``encode`` stored under ``prefix``. ``encode`` stores nothing for
    None, so a field typed ``X | None`` or ``Any`` with nothing under its prefix is None (the
    optional fields of ``simulate.Trajectory``, for instance, are ``Any = None``)."""
    origin = typing.get_origin(tp)
    inside = any(n == prefix or n.startswith((prefix + "/", prefix + "@")) for n in arrays)
    if origin in (Union, types.UnionType):
        options = [a for a in typing.get_args(tp) if a is not type(None)]
        return decode(options[0], arrays, prefix) if inside else None
    if tp is Any and not inside:
        return None
    if isinstance(tp, type) and issubclass(tp, tuple) and hasattr(tp, "_fields"):
        hints = typing.get_type_hints(tp)
        return tp(**{f: decode(hints[f], arrays, f"{prefix}/{f}" if prefix else f) for f in tp._fields})
    if tp is dict or origin is dict:
        start = f"{prefix}/" if prefix else ""
        return {n[len(start) :]: a for n, a in arrays.items() if n.startswith(start)}
    if prefix in arrays:
        return arrays[prefix]
    keys = [n for n in arrays if n.startswith(prefix + "@")]
    if not keys:
        raise KeyError(f"no array {prefix!r} in the unit")
    return jax.random.wrap_key_data(jax.numpy.asarray(arrays[keys[0]]), impl=keys[0].split("@", 1)[1])


# ----------------------------------------------------------------------------------------------
# units and their fingerprint


@functools.lru_cache(maxsize=1)
def source_hash() -> str:
    """Returns the first 16 hex digits of the SHA-256 of jaxforce's source (its ``*.py`` files), as
    they were at this process's first call (the code it runs, not later edits)."""
    h = hashlib.sha256()
    for p in sorted(_SOURCE.rglob("*.py")):
        h.update(p.relative_to(_SOURCE).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def fingerprint(config: Any) -> dict[str, Any]:
    """Returns what a run's units depend on: ``config`` (JSON-ready), the JAX and jaxlib versions,
    the float dtype, the backend, its device kind and count, ``XLA_FLAGS`` (fusion options change
    the bits) and the hash of jaxforce's source."""
    import jaxlib

    return {
        "config": config,
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "dtype": "float64" if jax.config.read("jax_enable_x64") else "float32",
        "backend": jax.default_backend(),
        "device": str(jax.devices()[0].device_kind),
        "devices": jax.device_count(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "code": source_hash(),
    }


def differences(old: Any, new: Any, path: str = "") -> list[str]:
    """Returns "path: old → new" for every leaf where two JSON values differ."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new), key=str):
            out += differences(old.get(k), new.get(k), f"{path}.{k}" if path else str(k))
        return out
    return [] if old == new else [f"{path}: {json.dumps(old)} → {json.dumps(new)}"]


def kept(folder: os.PathLike | str) -> tuple[str, ...]:
    """Returns the names of the finished units in ``folder``, sorted by the time they were written."""
    paths = [p for p in Path(folder).glob("*.npz") if not p.name.startswith(TMP_PREFIX)]
    return tuple(p.stem for p in sorted(paths, key=lambda p: (p.stat().st_mtime_ns, p.name)))


def open_units(
    out: os.PathLike | str, expected: dict[str, Any], fresh: bool = False, name: str = UNITS
) -> tuple[Path, list[str]]:
    """Returns (the units folder ``out/name``, why its units were discarded: [] when none were):
    the units stay when their fingerprint equals ``expected`` (a ``fingerprint``) and not
    ``fresh``; else they are removed and ``expected`` recorded. Call it holding the lock of the
    folder's writer (``lock``)."""
    folder = Path(out) / name
    folder.mkdir(parents=True, exist_ok=True)
    remove_temporaries(folder)
    record = folder / FINGERPRINT
    try:
        old = json.loads(record.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        old = None
    new = json.loads(json.dumps(expected))  # as it reads back
    why: list[str] = []
    if old != new or fresh:
        if kept(folder) and fresh:
            why = ["a fresh run was asked for"]
        elif kept(folder):
            why = differences(old, new) if isinstance(old, dict) else ["they have no fingerprint"]
        for p in folder.glob("*.npz"):
            p.unlink()
        write_atomic(record, json.dumps(new, indent=1, sort_keys=True) + "\n")
    return folder, why


def save_unit(folder: os.PathLike | str, name: str, arrays: dict[str, np.ndarray], meta: Any = None) -> Path:
    """Writes a finished unit (named arrays and JSON-ready ``meta``, non-finite floats allowed) as
    ``folder/name.npz``."""

    entries: dict[str, Any] = {**arrays, "#meta": np.asarray(json.dumps(meta))}  # NaN as NaN

    def write(f: BinaryIO) -> None:
        np.savez(f, **entries)

    path = write_atomic(Path(folder) / f"{name}.npz", write)
    if _PENDING:  # a Ctrl-C that landed where it could not be raised
        _PENDING.clear()
        raise KeyboardInterrupt
    return path


_PENDING: list[int] = []  # a SIGINT that ``interruptible`` could not raise where it landed


def _dropped_there(frame: Any) -> bool:
    """Returns whether an exception raised in ``frame`` would be printed and dropped by Python."""
    callbacks = {getattr(cb, "__code__", None) for cb in gc.callbacks}
    while frame is not None:
        if frame.f_code in callbacks or frame.f_code.co_name == "__del__":
            return True
        frame = frame.f_back
    return False


@contextlib.contextmanager
def interruptible() -> Iterator[None]:
    """Within the block (main thread), Ctrl-C raises ``KeyboardInterrupt`` where it lands or, where
    Python would drop it (``_dropped_there``), when the next unit of work has been saved."""

    if threading.current_thread() is not threading.main_thread():  # signals go to the main thread
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        if _dropped_there(frame):
            _PENDING.append(signum)
            return
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
        _PENDING.clear()


def load_unit(folder: os.PathLike | str, name: str) -> tuple[dict[str, np.ndarray], Any] | None:
    """Returns (arrays, meta) of the unit ``name`` in ``folder``, or None when it is not there."""
    path = Path(folder) / f"{name}.npz"
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        arrays = {n: z[n] for n in z.files}
    return arrays, json.loads(str(arrays.pop("#meta")))


# ----------------------------------------------------------------------------------------------
# the lock


def _holder(path: Path) -> int | None:
    try:
        return int(path.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


@contextlib.contextmanager
def lock(out: os.PathLike | str, name: str = LOCK) -> Iterator[Path]:
    """Holds ``out/name`` (with this process's pid) while the block runs; raises ``Locked`` at
    once when another live process holds it. Nested use in one process is allowed.
    Without ``fcntl`` (Windows) the file itself is the lock: one left by a killed run must be
    removed by hand (the message names it)."""
    path = Path(out) / name
    mine = f"{os.getpid()}\n".encode()
    if fcntl is None:
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            if _holder(path) == os.getpid():
                yield path
                return
            raise Locked(path, _holder(path)) from None
    else:
        while True:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                if _holder(path) == os.getpid():
                    yield path
                    return
                raise Locked(path, _holder(path)) from None
            try:
                if os.stat(path).st_ino == os.fstat(fd).st_ino:
                    break  # else its last holder removed the file after we opened it: again
            except FileNotFoundError:
                pass
            os.close(fd)
        os.ftruncate(fd, 0)
    try:
        os.write(fd, mine)
        yield path
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)
        os.close(fd)
