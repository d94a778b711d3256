"""Running the experiments: progress display, timing and a cache of compiled calls.

Compilation is timed apart from execution with JAX's ahead-of-time API
(``jax.jit(f).lower(...).compile()``). A ``CompileCache`` keeps the executables per name and
argument signature, so a second run in the same process (a notebook, the test suite, the
extended studies after the reproduction) does not compile again; ``CACHE`` is the process's
default one. With a ``store`` (the ``jaxforce`` command sets one) it also keeps the traced
programs on disk for the next process (``programs``).
"""

from __future__ import annotations

import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxforce.experiments import programs
from jaxforce.experiments.results import Environment, Timing


class Progress:
    """Silent progress sink; ``StderrProgress`` prints. Methods are called from the host.

    ``active`` sinks get per-iteration PSO updates through ``jax.debug.callback``; silent ones
    compile without the callback, which also lets JAX's persistent compilation cache (when a
    user enables it) store the executable — executables with host callbacks are never cached.
    With a program store (``CompileCache.store``) active sinks hear per call, not per iteration.
    """

    active = False

    def stage(self, message: str) -> None:
        """A step begins or ends (e.g. "compiling …")."""

    def start(self, label: str, total: int) -> None:
        """A long call begins: ``total`` swarm evaluations are expected."""

    def update(self, iteration: int) -> None:
        """One swarm evaluation finished (PSO ``iteration``, 0 = initial swarm)."""

    def finish(self) -> None:
        """The long call ended."""


class StderrProgress(Progress):
    """Progress on stderr: a self-overwriting bar on a terminal, a line per quarter otherwise."""

    active = True

    def __init__(self, stream: Any = None, width: int = 28) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._label, self._total, self._done, self._iter = "", 0, 0, 0
        self._t0, self._shown = 0.0, -1

    def stage(self, message: str) -> None:
        print(message, file=self.stream, flush=True)

    def start(self, label: str, total: int) -> None:
        self._label, self._total, self._done, self._iter = label, total, 0, 0
        self._t0, self._shown = time.perf_counter(), -1
        if total > 0:
            self._draw()
        else:
            print(f"  running {label} ...", file=self.stream, flush=True)

    def update(self, iteration: int) -> None:
        self._done += 1
        self._iter = max(self._iter, int(iteration))
        if self._total > 0:
            self._draw()

    def finish(self) -> None:
        if self.tty and self._total > 0:
            self.stream.write("\n")
        elapsed = time.perf_counter() - self._t0
        if self._total > 0 or elapsed > 1:
            print(f"  done in {elapsed:.1f} s", file=self.stream, flush=True)

    def _draw(self) -> None:
        frac = min(1.0, self._done / self._total)
        text = (
            f"  {self._label}: PSO iteration {self._iter}, {self._done}/{self._total} swarm "
            f"evaluations, {time.perf_counter() - self._t0:.0f} s"
        )
        if self.tty:
            n = int(round(frac * self.width))
            self.stream.write(f"\r  [{'#' * n}{'.' * (self.width - n)}]{text[1:]}")
            self.stream.flush()
        elif int(frac * 4) > self._shown:
            self._shown = int(frac * 4)
            print(text, file=self.stream, flush=True)


def _signature(args: Any) -> tuple:
    leaves, treedef = jax.tree_util.tree_flatten(args)
    shapes = tuple((np.shape(x), str(getattr(x, "dtype", type(x).__name__))) for x in leaves)
    return treedef, shapes, bool(jax.config.read("jax_enable_x64"))


def _to_host(x: Any) -> Any:
    if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
        return x  # PRNG keys (the swarm's next key) stay JAX arrays
    return np.asarray(x)


class CompileCache:
    """Compiled executables by (name, argument signature), and the progress sink of the running call.

    ``pso_callback`` is what a jitted PSO reports its iterations to: one bound method per cache,
    so the compiled code never changes with the progress sink, which is looked up at call time.
    """

    def __init__(self, store: Path | None = None) -> None:
        self._compiled: dict[tuple, Any] = {}
        self._active: list[Progress] = []
        # Where traced programs are kept between processes (``programs``); None: not kept.
        self.store = store
        self._preloaded: dict[tuple, float] = {}  # key -> its share of the load's wall time

    def __len__(self) -> int:
        return len(self._compiled)

    def pso_callback(self, iteration: Any, gbest_fitness: Any, mean_fitness: Any) -> None:
        """Passes a PSO iteration to the progress sink of the call now running (if any)."""
        if self._active:
            self._active[-1].update(int(np.asarray(iteration)))

    def run(
        self,
        name: tuple,
        fn: Callable,
        args: tuple,
        progress: Progress,
        label: str,
        total_evaluations: int = 0,
        n_tunes: int = 0,
        simulations: int = 0,
        exportable: bool = True,
    ) -> tuple[Any, Timing]:
        """Returns (fn(*args) on the host as NumPy, Timing), compiling once per name and signature.

        With a ``store``, an ``exportable`` program (no host callback) is traced once per store,
        not once per process: ``name`` and the arguments must then decide it (``programs``)."""
        key = (name, _signature(args))
        compiled, compile_s, reused = self._compiled.get(key), 0.0, True
        if key in self._preloaded:
            compile_s, reused = self._preloaded.pop(key), False
            progress.stage(f"loaded {label} from the program store")
            check_memory(compiled, label)
        if compiled is None:
            reused = False
            progress.stage(f"compiling {label} (once per shape; tens of seconds on a CPU) ...")
            t0 = time.perf_counter()
            compiled = None
            if self.store is not None and exportable:
                compiled = programs.compile_stored(self.store, name, fn, args)
            if compiled is None:
                compiled = jax.jit(fn).lower(*args).compile()
            compile_s = time.perf_counter() - t0
            check_memory(compiled, label)
            self._compiled[key] = compiled
            progress.stage(f"  compiled in {compile_s:.1f} s")
        self._active.append(progress)
        try:
            progress.start(label, total_evaluations)
            t0 = time.perf_counter()
            out = jax.block_until_ready(compiled(*args))
            jax.effects_barrier()  # the progress callbacks have run
            out = jax.tree_util.tree_map(_to_host, out)
            run_s = time.perf_counter() - t0
        finally:
            progress.finish()
            self._active.pop()
        return out, Timing(compile_s, run_s, n_tunes, simulations, reused)

    def preload(self, calls: Sequence[tuple[tuple, tuple]]) -> None:
        """Loads the stored programs of ``calls`` ((name, args) of later ``run`` calls; args may be
        stand-ins of the same structure, shapes and dtypes) side by side in threads: XLA
        deserialises each executable in about a second, outside Python's lock. Programs missing
        from the store are left to ``run``; without a ``store`` nothing happens. Each loaded
        program's ``run`` reports an equal share of the load's wall time as its compile time."""
        todo = [(n, a) for n, a in calls if (n, _signature(a)) not in self._compiled]
        if self.store is None or len(todo) < 2:
            return
        store = self.store
        t0 = time.perf_counter()
        with ThreadPoolExecutor(len(todo)) as pool:
            loaded = list(pool.map(lambda call: programs.compile_stored(store, call[0], None, call[1]), todo))
        wall = time.perf_counter() - t0
        done = [(call, p) for call, p in zip(todo, loaded) if p is not None]
        for (name, args), program in done:
            key = (name, _signature(args))
            self._compiled[key] = program
            self._preloaded[key] = wall / len(done)


CACHE = CompileCache()


def available_memory() -> int | None:
    """Returns the bytes the default device can still allocate (the host's available RAM on a CPU),
    or None where that is unknown."""
    stats = jax.devices()[0].memory_stats() or {}
    if "bytes_limit" in stats:
        return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def check_memory(compiled: Any, label: str) -> None:
    """Raises MemoryError when XLA's memory estimate of a compiled executable exceeds what the device
    can allocate, so a too large swarm stops with a message instead of being killed mid-run."""
    try:
        m = compiled.memory_analysis()
        need = (
            m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes - m.alias_size_in_bytes
        )
        devices = compiled.runtime_executable().local_devices()
    except (AttributeError, NotImplementedError, jax.errors.JaxRuntimeError):
        return
    if devices and devices[0].platform == "cpu":
        need *= len(devices)  # the estimate is per device, and CPU devices share the host's RAM
    have = available_memory()
    if have is not None and need > have:
        raise MemoryError(
            f"{label} needs {need / 1e9:.3g} GB (XLA's estimate) and {have / 1e9:.3g} GB are available"
        )


def load_average() -> float | None:
    """Returns the machine's 1-minute load average, or None where the platform has none."""
    try:
        return os.getloadavg()[0]
    except (AttributeError, OSError):
        return None


def environment(load_start: float | None) -> Environment:
    """Returns where this process runs, with the load average at the start and now."""
    return Environment(
        jax=jax.__version__,
        backend=jax.default_backend(),
        device=str(jax.devices()[0].device_kind),
        cpu_count=os.cpu_count() or 0,
        python=platform.python_version(),
        platform=platform.platform(),
        load_average_start=load_start,
        load_average_end=load_average(),
    )
