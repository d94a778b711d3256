"""What the benchmark scripts share: fresh-process workers, the machine, records and tables.

Every measurement runs in a *worker*, ``python SCRIPT --worker SPEC`` in a fresh process
(``spawn``; ``run_worker`` for scripts that keep one row per run), so that one configuration's
compiled programs, x64 mode and memory do not leak into the next; a worker ends by printing its
result as one JSON line (``reply``). A record (``new_record``) is a JSON object that says when
(``date``), on what code (``commit``, ``commit_date``, ``source``, ``dirty``: see
``jaxforce.experiments.provenance``) and on what machine (``host``, ``machine``,
``loadavg_start``, and ``loadavg_end`` set by ``write_record``) it was made; each script adds
its own configuration and measurements. ``heading`` is the line a rendered table starts with,
``current`` whether its absolute times may be quoted. ``cases`` makes a long script resumable
case by case.

No JAX and no jaxforce at module level: the NumPy and Pinocchio workers import this module
(provenance is imported by the driver functions that need it).
"""

from __future__ import annotations

import contextlib
import datetime
import hashlib
import importlib.metadata
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


class WorkerError(RuntimeError):
    """A worker exited non-zero or timed out; ``returncode`` is None after a timeout."""

    def __init__(self, message: str, returncode: int | None):
        super().__init__(message)
        self.returncode = returncode


def loadavg() -> list[float] | None:
    """Returns the 1, 5 and 15-minute load averages (rounded to 0.01), or None where unknown."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None


def _proc_field(path: str, prefix: str) -> str | None:
    try:
        for line in Path(path).read_text().splitlines():
            if line.startswith(prefix):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def machine() -> dict[str, Any]:
    """Returns the machine a record was made on: CPUs, CPU model, memory, OS, Python and the
    versions of the packages that decide speed (None where one is not installed)."""
    mem = _proc_field("/proc/meminfo", "MemTotal:")
    return {
        "cpu_count": os.cpu_count(),
        "cpu_model": _proc_field("/proc/cpuinfo", "model name") or platform.processor() or None,
        "mem_total_mib": None if mem is None else int(mem.split()[0]) / 1024.0,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "packages": {name: _version(name) for name in PACKAGES},
    }


# ml_dtypes: 0.7.0 is slow to import (0.6.0 is not), in every process that imports JAX
PACKAGES = ("jax", "jaxlib", "numpy", "ml_dtypes")


def _version(name: str) -> str | None:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def clean_env(xla_flags: str | None = None) -> dict[str, str]:
    """Returns this process's environment for a worker: ``XLA_FLAGS`` set to ``xla_flags`` (removed
    when None), no persistent compilation cache (compile times are measured), the repository on
    ``PYTHONPATH``, and JAX on the CPU unless the caller chose a platform."""
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    if xla_flags:
        env["XLA_FLAGS"] = xla_flags
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault("JAX_PLATFORMS", "cpu")
    return env


def below_one(args: Any, names: tuple[str, ...], script: str) -> bool:
    """Returns whether one of the integer options ``names`` of ``args`` is below 1, having printed
    the one stderr line that names it (a script then exits with status 2)."""
    for name in names:
        if getattr(args, name) < 1:
            print(f"{script}: --{name} must be >= 1, got {getattr(args, name)}", file=sys.stderr)
            return True
    return False


def timed_calls(
    call: Callable[[], Any], repeats: int, cpu: Callable[[], float] = time.process_time
) -> tuple[list[float], float]:
    """Returns (wall seconds of each of ``repeats`` calls of ``call``, ``cpu`` seconds of them all)."""
    times = []
    c0 = cpu()
    for _ in range(repeats):
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
    return times, cpu() - c0


def reply(result: Any) -> None:
    """Prints a worker's result as the last line of its stdout (what ``spawn`` reads)."""
    print("\n" + json.dumps(result, default=json_default), flush=True)


def spawn(script: Path, spec: dict, env: dict[str, str], timeout: float, python: str | None = None) -> Any:
    """Runs ``python script --worker SPEC`` in a fresh process with ``env`` from the repository
    root; returns the JSON of its last line of stdout. Raises WorkerError (the worker's stderr
    tail) when it exits non-zero or runs past ``timeout`` seconds."""
    cmd = [python or sys.executable, str(script), "--worker", json.dumps(spec)]
    try:
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    except subprocess.TimeoutExpired:
        raise WorkerError(f"timed out after {timeout:g} s", None) from None
    if proc.returncode != 0:
        raise WorkerError(proc.stderr.strip()[-2000:] or f"exit {proc.returncode}", proc.returncode)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run_worker(script: Path, spec: dict, env: dict[str, str], timeout: float, row: dict) -> dict:
    """Returns ``row`` with ``ok`` and the worker's result (``spawn``), or ``ok`` False and
    ``error``, the last line of its stderr, when it failed."""
    row = {**row, "ok": False, "error": None}
    try:
        result = spawn(script, spec, env, timeout)
    except WorkerError as e:
        lines = [ln for ln in str(e).splitlines() if ln.strip()]
        row["error"] = lines[-1].split("] ", 1)[-1][:300] if lines else "failed"
        return row
    return {**row, **result, "ok": True}


def new_record(script: str, argv: list[str], schema: int = 1, root: Path = ROOT, **fields: Any) -> dict:
    """Returns a record begun now by ``python benchmarks/SCRIPT ARGV``: schema, date (UTC), host,
    command, provenance (``jaxforce.experiments.provenance.stamp``), machine and start load;
    ``fields`` follow."""
    from jaxforce.experiments import provenance

    command = " ".join(["python", f"benchmarks/{script}", *argv])
    return {
        "schema": schema,
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "host": platform.node(),
        "command": command,
        **provenance.stamp(root),
        "machine": machine(),
        "loadavg_start": loadavg(),
        **fields,
    }


def write_record(record: dict, out: str | Path, table: str) -> Path:
    """Sets the record's ``loadavg_end`` (unless set), writes it as JSON to ``out`` (its folder
    made; a temporary file renamed, so no half-written record is left), then prints ``table``
    and where the record went."""
    record.setdefault("loadavg_end", loadavg())
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(record, indent=1, default=json_default) + "\n", encoding="utf-8")
    tmp.replace(path)
    print(table)
    print(f"wrote {path}")
    return path


def json_default(o: Any) -> Any:
    """JSON for NumPy scalars and arrays (``json.dumps(..., default=json_default)``)."""
    if hasattr(o, "tolist"):  # NumPy arrays and scalars
        return o.tolist()
    raise TypeError(type(o).__name__)


def current(record: dict, root: Path = ROOT) -> bool:
    """Returns whether ``record`` measured today's ``jaxforce/`` (``provenance.is_current``):
    only then may a rendered table quote its absolute times."""
    from jaxforce.experiments import provenance

    return provenance.is_current(record, root)


def stale_note(record: dict, command: str | None = None) -> str:
    """Returns the sentence a table of a stale record carries (``provenance.stale_note``): the
    record's own command, else ``command``."""
    from jaxforce.experiments import provenance

    return provenance.stale_note(record, record.get("command") or command or "its benchmark")


def heading(record: dict, what: str) -> str:
    """Returns "Record HOST, made DATE, commit ABCDEF1: WHAT" (the first line of a rendered table)."""
    from jaxforce.experiments import provenance

    return f"Record {record.get('host', '?')}, {provenance.describe(record)}: {what}"


@contextlib.contextmanager
def cases(out: str | Path, script: str, argv: list[str]) -> Iterator[Callable[..., Any]]:
    """Holds the record's lock (``.jaxforce.lock-RECORD``) and yields ``case(name, measure, keep)``, which
    returns ``measure()``'s JSON-ready result and keeps it as a unit of work (``jaxforce.experiments.store``)
    in ``.jaxforce-units-RECORD`` next to the record ``out`` (unless ``keep(result)`` is false: a
    failed worker, say, that a resumed run should try again). A run of ``benchmarks/SCRIPT ARGV``
    that was interrupted (Ctrl-C: exit 130 and one line; a killed job) and is started again with
    the same command, script, jaxforce source, JAX and XLA_FLAGS loads the cases it finished
    instead of measuring them again. When the block ends normally (the record written) the units
    are removed: a finished record is measured afresh the next time."""
    from jaxforce.experiments import store

    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    source = hashlib.sha256((ROOT / "benchmarks" / script).read_bytes()).hexdigest()[:16]
    expected = store.fingerprint({"script": script, "argv": argv, "script_sha256": source})
    with store.interruptible(), store.lock(path.parent, f"{store.LOCK}-{path.stem}"):
        units, why = store.open_units(path.parent, expected, name=f"{store.UNITS}-{path.stem}")
        if why:
            print(f"discarded the finished cases in {units}/ ({'; '.join(why)})", file=sys.stderr)
        elif store.kept(units):
            print(f"resuming: {len(store.kept(units))} finished case(s) in {units}/", file=sys.stderr)

        def case(name: str, measure: Callable[[], Any], keep: Callable[[Any], bool] = lambda _: True) -> Any:
            unit = re.sub(r"[^A-Za-z0-9._-]", "_", name)
            found = store.load_unit(units, unit)
            if found is not None:
                return found[1]
            result = json.loads(json.dumps(measure(), default=json_default))
            if keep(result):
                store.save_unit(units, unit, {}, result)
            return result

        try:
            yield case
        except KeyboardInterrupt:
            print(
                f"interrupted; kept {len(store.kept(units))} finished case(s) in {units}/: run the same "
                "command again to resume",
                file=sys.stderr,
            )
            raise SystemExit(130) from None
        shutil.rmtree(units, ignore_errors=True)
