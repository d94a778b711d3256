"""Cold compile and first-call times of jaxforce's entry points, each in a fresh process.

Cases (one fresh subprocess each, so nothing is shared: no in-process jit cache, the persistent
compilation cache switched off, x64 set before anything is traced):

- ``simulate``: ``jaxforce.simulate(p, task)`` (the recorded trajectory);
- ``ise``: ``jaxforce.ise(p, task)``;
- ``ise_vmap``: ``jax.vmap(jaxforce.ise, (0, None))`` over ``--batch`` parameter sets;
- ``jvp``: ``jax.jvp`` of ``ise`` in one direction;
- ``jacfwd``: ``jax.jacfwd`` of ``ise`` (three directions);
- ``grad``: ``jax.grad`` of ``ise`` (reverse mode through the scan);
- ``grad_vmap``: ``jax.vmap(jax.grad(ise))`` over ``--batch`` parameter sets;
- ``jvp_vmap``: ``jax.jvp`` of ``ise`` under ``jax.vmap`` over the same sets (``jacfwd`` under
  ``vmap`` compiles the same forward-sensitivity scan);
- ``tune``: ``jaxforce.tune(task, key)`` with its defaults (``tune.N_PARTICLES`` x ``tune.ITERS``);
- ``tune_refine``: the same with ``refine_steps=10`` (gradient refinement after the PSO);
- ``cli_tune`` / ``cli_tune_cached``: ``jaxforce tune --json`` run twice, each in a new process,
  sharing a fresh persistent compilation cache (the command's default): the first fills it, the
  second loads its programs from it. ``compile_s`` is what the command reports as compiling
  (trace, lower and the XLA compile; the second run reads its stored program back and loads the
  executable), ``first_call_s`` the process wall time.
  float32 only (the command's dtype).
- ``cli_reproduce`` / ``cli_reproduce_cached``: the same for ``jaxforce reproduce`` at the quick
  sizes (4 particles × 2 iterations, 2 restarts; what it compiles does not depend on them):
  ``compile_s`` is the sum over its programs (``timings`` in its results.json), ``value`` the
  standard PSO's best ISE at the first stiffness.

For the jitted cases the times are split into ``lower_s`` (trace + lower to StableHLO; of it
``trace_s``, the trace to a jaxpr of ``equations`` equations, sub-jaxprs included),
``compile_s`` (XLA) and ``run_s`` (the first execution); ``first_call_s`` is their sum, what a
user waits for on the first call; ``hlo_instructions`` and ``hlo_fusions`` give the size of the
optimised program. ``tune`` cases are timed as one first call, and
``second_call_s`` (same arguments, cached) gives the run time alone. ``cpu_s`` is the CPU time
of the worker for the first call (all threads): on a shared machine it moves less than wall time.

XLA_FLAGS is removed from the workers' environment (XLA CPU's default fusion emitters), or set to
the classic emitters with ``--emitters classic`` (``--xla_cpu_use_fusion_emitters=false``), and
with ``--fusion multi-output`` to XLA CPU's multi-output fusion as well
(``jaxforce.fusion.MULTI_OUTPUT_FUSION``). The ``cli_*`` cases run the command as users get it: it
sets the multi-output fusion itself (``--xla-fusion``), whatever ``--fusion`` says.

Examples::

    python benchmarks/compile_times.py                  # all cases, float64 and float32
    python benchmarks/compile_times.py --emitters classic --cases ise grad
    python benchmarks/compile_times.py --tiny --out /tmp/ct.json   # what the test runs (< 60 s)

Writes JSON (default ``benchmarks/results/compile/compile_times.json``) and prints a Markdown table.
Exit status: 0 when every case finished, 1 otherwise (the failed ones are in the JSON).
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:  # run as a script: make the repository's packages importable
    sys.path.insert(0, str(ROOT))

from benchmarks import harness  # noqa: E402

CASES = (
    "simulate",
    "ise",
    "ise_vmap",
    "jvp",
    "jacfwd",
    "grad",
    "grad_vmap",
    "jvp_vmap",
    "tune",
    "tune_refine",
    "cli_tune",
    "cli_tune_cached",
    "cli_reproduce",
    "cli_reproduce_cached",
)
TINY_CASES = ("ise",)
DTYPES = ("float64", "float32")
CLASSIC = "--xla_cpu_use_fusion_emitters=false"
PARAMS = (0.1, 13.0, 0.8)  # a run that touches the wall (non-zero gradient) at duration >= 0.3
SCHEMA = 1
RESULT_KEYS = (
    "case",
    "dtype",
    "emitters",
    "fusion",
    "duration",
    "ok",
    "trace_s",
    "lower_s",
    "compile_s",
    "run_s",
    "first_call_s",
    "second_call_s",
    "cpu_s",
    "equations",
    "hlo_instructions",
    "hlo_fusions",
    "value",
    "error",
)


# ----------------------------------------------------------------------------------------------
# worker (runs in the fresh subprocess)


def _worker(spec: dict) -> dict:
    import jax

    jax.config.update("jax_enable_compilation_cache", False)
    jax.config.update("jax_enable_x64", spec["dtype"] == "float64")
    import jax.numpy as jnp
    import numpy as np

    import jaxforce as jf

    dtype = jnp.float64 if spec["dtype"] == "float64" else jnp.float32
    task = jf.Task(duration=spec["duration"])
    p = jnp.asarray(PARAMS, dtype)
    batch = jnp.asarray(10.0 ** np.random.default_rng(0).uniform(-1, 3, (spec["batch"], 3)), dtype)
    batch = batch.at[0].set(p)
    case = spec["case"]
    out = {"lower_s": None, "compile_s": None, "run_s": None, "second_call_s": None}

    def ise(q):
        return jf.ise(q, task)

    jitted = {
        "simulate": (lambda q: jf.simulate(q, task), p),
        "ise": (ise, p),
        "ise_vmap": (jax.vmap(ise), batch),
        "jvp": (lambda q: jax.jvp(ise, (q,), (jnp.ones_like(q),)), p),
        "jacfwd": (jax.jacfwd(ise), p),
        "grad": (jax.grad(ise), p),
        "grad_vmap": (jax.vmap(jax.grad(ise)), batch),
        "jvp_vmap": (jax.vmap(lambda q: jax.jvp(ise, (q,), (jnp.ones_like(q),))), batch),
    }
    c0, t0 = time.process_time(), time.perf_counter()
    if case in jitted:
        fn, arg = jitted[case]
        traced = jax.jit(fn).trace(arg)
        tt = time.perf_counter()
        lowered = traced.lower()
        t1 = time.perf_counter()
        compiled = lowered.compile()
        t2 = time.perf_counter()
        value = jax.block_until_ready(compiled(arg))
        t3 = time.perf_counter()
        out.update(lower_s=t1 - t0, compile_s=t2 - t1, run_s=t3 - t2, first_call_s=t3 - t0)
        t4 = time.perf_counter()
        jax.block_until_ready(compiled(arg))
        out["second_call_s"] = time.perf_counter() - t4
        out.update(trace_s=tt - t0, equations=_equations(traced.jaxpr.jaxpr), **_hlo_sizes(compiled))
    elif case in ("tune", "tune_refine"):
        key = jax.random.PRNGKey(0)
        kwargs = {"refine_steps": 10} if case == "tune_refine" else {}
        res = jf.tune(task, key, **kwargs)
        jax.block_until_ready(res)
        t3 = time.perf_counter()
        out["first_call_s"] = t3 - t0
        res2 = jf.tune(task, key, **kwargs)
        jax.block_until_ready(res2)
        out["second_call_s"] = time.perf_counter() - t3
        value = res.fitness
    else:
        raise ValueError(f"unknown case {case!r}")
    out["cpu_s"] = time.process_time() - c0
    leaves = jax.tree.leaves(value)
    first = np.asarray(leaves[0]).ravel()
    out["value"] = float(first[0]) if first.size else None
    return out


def _equations(jaxpr) -> int:
    """Returns the number of equations of ``jaxpr``, those of its sub-jaxprs (scan bodies, inner
    jits, custom rules' primal functions) included."""
    from jax.extend import core

    n = len(jaxpr.eqns)
    for eqn in jaxpr.eqns:
        for sub in core.jaxprs_in_params(eqn.params):
            n += _equations(sub)
    return n


def _hlo_sizes(compiled) -> dict:
    """Returns the instructions and the fusion calls of the optimised HLO (the size XLA's
    backend compiles: its fixed cost per fusion dominates with the default emitters)."""
    text = compiled.as_text()
    return {
        "hlo_instructions": len(re.findall(r"^\s+\S+ = ", text, re.M)),
        "hlo_fusions": len(re.findall(r" fusion\(", text)),
    }


# ----------------------------------------------------------------------------------------------
# driver


def _flags(emitters: str, fusion: str = "default") -> str | None:
    """Returns the workers' XLA_FLAGS for the ``--emitters`` and ``--fusion`` choices (None: unset)."""
    from jaxforce.fusion import MULTI_OUTPUT_FUSION  # the driver only: workers set no flags

    flags = [CLASSIC] if emitters == "classic" else []
    if fusion == "multi-output":
        flags.append(MULTI_OUTPUT_FUSION)
    return " ".join(flags) or None


def _cli_command(case: str, duration: float, out_dir: str) -> list[str]:
    if case.startswith("cli_reproduce"):  # the quick sizes (compiling does not depend on them)
        sizes = ["--particles", "4", "--iters", "2", "--seeds", "2"]
        out = ["--duration", str(duration), "--out", out_dir]
        return [sys.executable, "-m", "jaxforce", "reproduce", *sizes, *out]
    return [sys.executable, "-m", "jaxforce", "tune", "--quiet", "--json", "--duration", str(duration)]


def _reproduce_compile_s(out_dir: str) -> tuple[float, float, float]:
    """Returns (compile s summed over the programs, run s summed, fitness of the standard
    PSO's best restart at the first stiffness) from a reproduction's results.json."""
    data = json.loads((Path(out_dir) / "results.json").read_text())
    parts = [v for v in data["timings"].values() if isinstance(v, dict)]
    best = data["rows"][0]["standard"]["best_ise"]
    return sum(p["compile_s"] for p in parts), sum(p["run_s"] for p in parts), best


def run_case(
    case: str,
    dtype: str,
    emitters: str,
    duration: float,
    batch: int,
    timeout: float,
    cache: str = "",
    fusion: str = "default",
) -> dict:
    spec = {"case": case, "dtype": dtype, "duration": duration, "batch": batch}
    rec = {k: None for k in RESULT_KEYS}
    rec.update(case=case, dtype=dtype, emitters=emitters, fusion=fusion, duration=duration, ok=False)
    env = harness.clean_env(_flags(emitters, fusion))
    t0 = time.perf_counter()
    if not case.startswith("cli_"):
        row = harness.run_worker(Path(__file__).resolve(), spec, env, timeout, rec)
        return dict(row, process_s=time.perf_counter() - t0) if row["ok"] else row
    out_dir = tempfile.mkdtemp(prefix="jaxforce-cli-out-")
    rec["fusion"] = "multi-output"  # the command sets it itself (``jaxforce --xla-fusion``)
    env["JAXFORCE_CACHE_DIR"] = cache
    try:
        proc = subprocess.run(
            _cli_command(case, duration, out_dir),
            capture_output=True,
            text=True,
            timeout=timeout,
            env=env,
            cwd=str(ROOT),
        )
    except subprocess.TimeoutExpired:
        rec["error"] = f"timeout after {timeout:.0f} s"
        return rec
    if proc.returncode != 0:
        rec["error"] = (proc.stderr.strip().splitlines() or ["no output"])[-1][:500]
        return rec
    wall = time.perf_counter() - t0
    if case.startswith("cli_reproduce"):
        compile_s, run_s, value = _reproduce_compile_s(out_dir)
    else:
        data = json.loads(proc.stdout)
        compile_s, run_s, value = data["compile_s"], data["run_s"], data["fitness"]
    shutil.rmtree(out_dir, ignore_errors=True)
    rec.update(ok=True, compile_s=compile_s, run_s=run_s, first_call_s=wall, value=value, process_s=wall)
    return rec


def _fmt(x) -> str:
    return "–" if x is None else f"{x:.1f}"


def _base(row: dict, rows: list[dict]) -> dict | None:
    """Returns the row a stale table's ratios of ``row`` are taken against: ``cli_tune`` for the
    command's cases, else ``ise`` of the same dtype and XLA settings (None if not run)."""
    case = "cli_tune" if row["case"].startswith("cli_") else "ise"
    same = ("dtype", "emitters", "fusion")
    return next(
        (r for r in rows if r["case"] == case and r["ok"] and all(r.get(k) == row.get(k) for k in same)), None
    )


def _count(v) -> str:
    return "–" if v is None else f"{v:,}"


def _ratio(row: dict, base: dict | None, key: str) -> str:
    if base is None or row.get(key) is None or not base.get(key):
        return "–"
    return f"{row[key] / base[key]:.2f}"


def markdown(record: dict, cases: tuple[str, ...] | None = None, current: bool = True) -> str:
    """Returns the Markdown table of a record (only ``cases`` when given). A record that is not
    ``current`` (it measured older code, ``harness.current``) gives no seconds: the size of each
    program (jaxpr equations, optimised HLO instructions and fusions) and its first call and CPU
    time as multiples of ``ise``'s in the same record (``cli_tune``'s for the command's cases)."""
    rows = [r for r in record["results"] if cases is None or r["case"] in cases]
    out = []
    for rec in record.get("records", [record]):
        what = f"`{rec['command']}`" if rec.get("command") else "first-call times (command not recorded)"
        out.append(harness.heading(rec, what) + "\n")
    if not current:
        out.append(
            harness.stale_note(record.get("records", [record])[0], "python benchmarks/compile_times.py")
            + "\n"
        )
    if current:
        out += [
            "| case | dtype | emitters | lower s | compile s | first run s | first call s | "
            "second call s | CPU s |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
    else:
        out += [
            "| case | dtype | emitters | jaxpr equations | HLO instructions | HLO fusions | "
            "first call (× ise) | CPU (× ise) |",
            "|---|---|---|---:|---:|---:|---:|---:|",
        ]
    for r in rows:
        xla = r["emitters"] + (", multi-output fusion" if r.get("fusion") == "multi-output" else "")
        if not r["ok"]:
            out.append(
                f"| {r['case']} | {r['dtype']} | {xla} | failed: {r['error']} |"
                + " |" * (5 if current else 4)
            )
        elif current:
            out.append(
                f"| {r['case']} | {r['dtype']} | {xla} | {_fmt(r['lower_s'])} | "
                f"{_fmt(r['compile_s'])} | {_fmt(r['run_s'])} | {_fmt(r['first_call_s'])} | "
                f"{_fmt(r['second_call_s'])} | {_fmt(r['cpu_s'])} |"
            )
        else:
            base = _base(r, record["results"])
            out.append(
                f"| {r['case']} | {r['dtype']} | {xla} | {_count(r.get('equations'))} | "
                f"{_count(r.get('hlo_instructions'))} | {_count(r.get('hlo_fusions'))} | "
                f"{_ratio(r, base, 'first_call_s')} | {_ratio(r, base, 'cpu_s')} |"
            )
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--cases", nargs="+", choices=CASES, default=None)
    ap.add_argument("--dtypes", nargs="+", choices=DTYPES, default=None)
    ap.add_argument("--emitters", choices=("default", "classic"), default="default")
    ap.add_argument(
        "--fusion",
        choices=("default", "multi-output"),
        default="default",
        help="XLA CPU fusion of the jitted cases: 'multi-output' adds jaxforce.fusion.MULTI_OUTPUT_FUSION "
        "to their XLA_FLAGS (default: XLA's own); the cli_* cases run the command as it is, which "
        "sets it itself",
    )
    ap.add_argument(
        "--duration",
        type=float,
        default=None,
        help="horizon in s (compile time does not depend on it; default 0.3, tiny 0.02)",
    )
    ap.add_argument("--batch", type=int, default=8, help="parameter sets of the vmapped cases")
    ap.add_argument("--timeout", type=float, default=1200.0, help="per case, s")
    ap.add_argument("--tiny", action="store_true", help=f"only {TINY_CASES}, float32, short horizon")
    ap.add_argument("--out", default=str(HERE / "results" / "compile" / "compile_times.json"))
    args = ap.parse_args(argv)

    if args.worker:
        harness.reply(_worker(json.loads(args.worker)))
        return 0

    cases = args.cases or (TINY_CASES if args.tiny else CASES)
    dtypes = args.dtypes or (("float32",) if args.tiny else DTYPES)
    duration = args.duration if args.duration is not None else (0.02 if args.tiny else 0.3)
    record = harness.new_record(
        "compile_times.py",
        sys.argv[1:] if argv is None else list(argv),
        SCHEMA,
        emitters=args.emitters,
        fusion=args.fusion,
        xla_flags=_flags(args.emitters, args.fusion),
        duration=duration,
        batch=args.batch,
        tiny=args.tiny,
        params=list(PARAMS),
        results=[],
    )
    try:
        import jax
        import jaxlib

        record["jax"], record["jaxlib"] = jax.__version__, jaxlib.__version__
    except ImportError:
        pass
    cache = tempfile.mkdtemp(prefix="jaxforce-cli-cache-")  # fresh: the first CLI run fills it
    # Each jitted case is a unit of work that an interrupted run resumes from (harness.cases); the
    # cli_* cases are measured again, as the second of them needs the cache the first one fills.
    with harness.cases(args.out, "compile_times.py", sys.argv[1:] if argv is None else list(argv)) as unit:
        for dtype in dtypes:
            for case in cases:
                if case.startswith("cli_") and dtype != "float32":
                    continue

                def measure(case: str = case, dtype: str = dtype) -> dict:
                    return run_case(
                        case, dtype, args.emitters, duration, args.batch, args.timeout, cache, args.fusion
                    )

                rec = measure() if case.startswith("cli_") else unit(f"{dtype}-{case}", measure)
                record["results"].append(rec)
                print(
                    f"{case:12s} {dtype:8s} first call {_fmt(rec['first_call_s'])} s "
                    f"(compile {_fmt(rec['compile_s'])} s)"
                    + ("" if rec["ok"] else "  FAILED: " + str(rec["error"])),
                    file=sys.stderr,
                    flush=True,
                )
        shutil.rmtree(cache, ignore_errors=True)
        harness.write_record(record, args.out, markdown(record))
    return 0 if all(r["ok"] for r in record["results"]) else 1


if __name__ == "__main__":
    sys.exit(main())
