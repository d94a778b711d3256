"""Throughput of a sliding task (a ball, friction, a path) against the paper's press-and-hold task.

Cases, each one PSO swarm evaluation (``pso.evaluate``, split over ``--devices`` host devices with
XLA CPU's multi-output fusion, as the ``jaxforce`` command and ``tune`` run it) of the same
particles (``particles_per_second.particles``: log-uniform in the PSO box, seed 0):

- ``paper``: the paper's task, ISE (``tune.swarm_ise``, what ``tune`` evaluates by default);
- ``sliding``: the study's ``sphere`` case (``jaxforce.experiments.sliding``: a ball of radius
  0.25 m, µ = 0.3 regularised Coulomb friction, a great-circle arc at 0.1 m/s after 1.5 s of
  settling), ISE through the same ``swarm_ise``: what the surface, the friction and the path
  cost the loop;
- ``sliding_objective``: the same task scored by the ``"sliding"`` objective
  (``tune.fitness_fns``: ``objectives.run_metrics`` and its sliding-phase accumulators), what
  ``tune(..., objective="sliding")`` evaluates.

Every case runs in a fresh process, all cases one after another in each of ``--rounds`` rounds
(A B C A B C ...), so each ratio is against the paper case of its own round (the machine's speed
drifts within minutes on a shared box). Both wall time (median of ``--repeats`` steady calls) and
the process's CPU seconds are recorded, with the load average. The target: a sliding
task at >= 0.7x the paper case's particle-steps/s.

Examples::

    python benchmarks/sliding.py                       # the record of benchmarks/RESULTS.md
    python benchmarks/sliding.py --particles 64 --steps 50 --rounds 1 --repeats 1 --out /tmp/s.json
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:  # run as a script: make the repository's packages importable
    sys.path.insert(0, str(ROOT))

from benchmarks import harness  # noqa: E402

SCHEMA = 1
OUT = HERE / "results" / "sliding" / "sliding.json"
CASES = ("paper", "sliding", "sliding_objective")
BASELINE = "paper"
TARGET = 0.7  # the sliding task's rate / the paper case's
STEPS = 2000  # the paper's 2 s: the approach, 1.5 s of settling and 0.375 s of sliding
DT = 1e-3


def _task(case: str, steps: int):
    import jaxforce as jf
    from jaxforce.experiments import sliding

    if case == BASELINE:
        return jf.Task(duration=steps * DT)
    return sliding.case_task("sphere", duration=steps * DT)


def measure(spec: dict) -> dict:
    """Returns compile time, the median rate, CPU seconds and failures of one swarm evaluation of
    ``spec``'s case (``dtype``, ``n`` particles, ``steps``, ``repeats``, ``devices``)."""
    import jax

    jax.config.update("jax_enable_x64", spec["dtype"] == "float64")
    jax.config.update("jax_num_cpu_devices", int(spec["devices"]))
    jax.config.update("jax_enable_compilation_cache", False)  # compile times are part of the record
    import jax.numpy as jnp
    import numpy as np

    from benchmarks.particles_per_second import particles
    from jaxforce import objectives, pso
    from jaxforce.tune import fitness_fns, swarm_ise

    n, steps = spec["n"], spec["steps"]
    task = _task(spec["case"], steps)
    positions = jnp.asarray(particles(n), jnp.dtype(spec["dtype"]))
    swarm = (
        swarm_ise if spec["case"] != "sliding_objective" else fitness_fns(objectives.resolve("sliding"))[0]
    )
    evaluate = jax.jit(lambda x, task: pso.evaluate(swarm, x, (task,)))
    t0 = time.perf_counter()
    compiled = evaluate.lower(positions, task).compile()
    compile_s = time.perf_counter() - t0
    out = np.asarray(compiled(positions, task).block_until_ready())
    times, cpu_s = harness.timed_calls(lambda: compiled(positions, task).block_until_ready(), spec["repeats"])
    median_s = statistics.median(times)
    return {
        "compile_s": compile_s,
        "times_s": times,
        "median_rate": n * steps / median_s,
        "cpu_s": cpu_s,
        "rate_per_cpu_s": n * steps * len(times) / cpu_s if cpu_s > 0 else None,
        "n_failed": int(np.sum(~np.isfinite(out))),
        "devices": jax.device_count(),
        "loadavg": harness.loadavg(),
    }


def _run(spec: dict, args) -> dict:
    from jaxforce.fusion import MULTI_OUTPUT_FUSION

    env = harness.clean_env(MULTI_OUTPUT_FUSION)  # the command's fusion, no cache
    return harness.run_worker(Path(__file__).resolve(), spec, env, args.timeout, spec)


def summary(record: dict) -> list[dict]:
    """Returns one row per case: the median rate over the rounds, the ratio to the paper case of
    the same round (median, lowest, highest) and the same by CPU seconds (median)."""
    runs = [r for r in record["runs"] if r["ok"]]
    base = {r["round"]: r for r in runs if r["case"] == BASELINE}
    rows = []
    for case in dict.fromkeys(r["case"] for r in runs):
        mine = [r for r in runs if r["case"] == case and r["round"] in base]
        if not mine:
            continue
        ratios = [r["median_rate"] / base[r["round"]]["median_rate"] for r in mine]
        cpu = [
            r["rate_per_cpu_s"] / base[r["round"]]["rate_per_cpu_s"]
            for r in mine
            if r.get("rate_per_cpu_s") and base[r["round"]].get("rate_per_cpu_s")
        ]
        rows.append(
            {
                "case": case,
                "rounds": len(mine),
                "median_rate": statistics.median(r["median_rate"] for r in mine),
                "ratio": statistics.median(ratios),
                "ratio_lo": min(ratios),
                "ratio_hi": max(ratios),
                "cpu_ratio": statistics.median(cpu) if cpu else None,
                "compile_s": statistics.median(r["compile_s"] for r in mine),
            }
        )
    return rows


def _load(record: dict) -> str:
    """Returns the sentence on the machine's load while the record was made."""
    start, end = record.get("loadavg_start"), record.get("loadavg_end")
    cores = (record.get("machine") or {}).get("cpu_count")
    if not (start and end and cores):
        return "Load average not recorded."
    return (
        f"Load average {start[0]:g} at the start and {end[0]:g} at the end on {cores} cores: where "
        "it exceeds the cores, the workers wait for the CPU and the ratio by CPU seconds is the "
        "steadier figure."
    )


LABELS = {
    "paper": "paper task (plane, press and hold), ISE",
    "sliding": "ball + friction µ = 0.3 + arc path, ISE",
    "sliding_objective": 'ball + friction + arc path, objective "sliding"',
}


def markdown(record: dict, current: bool = True) -> str:
    """Returns the Markdown table of a record (``summary``) with a line saying how it was run; a
    record that is not ``current`` (``harness.current``) keeps its ratios and drops its rates."""
    what = (
        f"{record['particles']:,} particles x {record['steps']} steps ({record['dtype']}) on "
        f"{record['devices']} devices, {record['repeats']} steady calls per run, {record['rounds']} "
        f"rounds; ratios against the paper task of the same round (target >= {TARGET:g}x)."
    )
    lines = [harness.heading(record, what), "", _load(record), ""]
    if not current:
        lines += [harness.stale_note(record), ""]
    rate = "| particle-steps/s (median) " if current else ""
    lines += [
        f"| case {rate}| vs paper (median) | lowest | highest | vs paper by CPU s |",
        "|---|" + ("---:|" if current else "") + "---:|---:|---:|---:|",
    ]
    for r in summary(record):
        cell = f"{r['median_rate']:,.0f} | " if current else ""
        cpu = "-" if r["cpu_ratio"] is None else f"{r['cpu_ratio']:.2f}x"
        lines.append(
            f"| {LABELS.get(r['case'], r['case'])} | {cell}{r['ratio']:.2f}x | {r['ratio_lo']:.2f}x | "
            f"{r['ratio_hi']:.2f}x | {cpu} |"
        )
    return "\n".join(lines) + "\n"


def readme_block(record: dict, current: bool = True) -> str:
    """Returns the README's sentence: the sliding cases' rates as fractions of the paper case's."""
    rows = {r["case"]: r for r in summary(record)}
    parts = []
    for case in CASES[1:]:
        if case in rows:
            r = rows[case]
            parts.append(
                f"{LABELS[case]}: {r['ratio']:.2f}x the paper task's particle-steps/s "
                f"({r['ratio_lo']:.2f}-{r['ratio_hi']:.2f}x over {r['rounds']} rounds"
                + ("" if r["cpu_ratio"] is None else f", {r['cpu_ratio']:.2f}x by CPU seconds")
                + ")"
            )
    when = harness.heading(record, f"{record['particles']:,} particles x {record['steps']} steps")
    speed = ""
    if current and BASELINE in rows:
        speed = f" The paper task ran at {rows[BASELINE]['median_rate']:,.0f} particle-steps/s."
    tail = f" (target >= {TARGET:g}x; `{record['command']}`). {_load(record)}{speed}\n"
    return f"{when}. " + "; ".join(parts) + tail


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    ap.add_argument("--particles", type=int, default=512)
    ap.add_argument("--steps", type=int, default=STEPS)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--timeout", type=float, default=900.0, help="per run, s")
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    argv = sys.argv[1:] if argv is None else argv
    args = ap.parse_args(argv)
    if args.worker:
        harness.reply(measure(json.loads(args.worker)))
        return 0
    if harness.below_one(args, ("particles", "steps", "repeats", "rounds", "devices"), "sliding"):
        return 2
    record = harness.new_record(
        "sliding.py",
        argv,
        SCHEMA,
        dtype=args.dtype,
        particles=args.particles,
        steps=args.steps,
        repeats=args.repeats,
        rounds=args.rounds,
        devices=args.devices,
        runs=[],
    )
    with harness.cases(args.out, "sliding.py", argv) as case:
        for round_ in range(args.rounds):
            for name in CASES:
                spec = {
                    "case": name,
                    "round": round_,
                    "dtype": args.dtype,
                    "n": args.particles,
                    "steps": args.steps,
                    "repeats": args.repeats,
                    "devices": args.devices,
                }
                row = case(f"{round_}-{name}", functools.partial(_run, spec, args))
                record["runs"].append(row)
                rate = f"{row['median_rate']:,.0f}/s" if row["ok"] else f"failed: {row['error']}"
                print(f"round {round_} {name}: {rate}", flush=True)
    harness.write_record(record, args.out, markdown(record))
    return 0 if all(r["ok"] for r in record["runs"]) else 1


if __name__ == "__main__":
    sys.exit(main())
