"""Throughput of the swarm evaluation under XLA CPU options, each in a fresh process.

The program is the benchmark's (``particles_per_second``): one PSO swarm evaluation
(``pso.evaluate`` of ``swarm_ise``, split over ``--devices`` host devices), float32, ISE only.
Every option runs in its own process with ``XLA_FLAGS`` set to it alone (XLA reads its options
when the backend starts); the default (``XLA_FLAGS`` unset) runs before the first option and
after every option, so each option is compared with the default's runs on either side of it (the
machine's speed drifts within minutes on a shared box; an interrupted run resumes from the runs
it finished when started again with the same command, ``harness.cases``). Each run records its
compile time, the median and best of ``--repeats`` steady calls, and a hash of the ISE bits with
the number of failed particles (an option that changes the arithmetic changes the hash).

``summary`` turns a record into rows: the option's median rate over the mean of the two default
runs beside it, and a verdict that counts a ratio as a change only when it lies outside the
spread of the default's own runs over the record (the noise of that session) and differs from 1
by more than ``MIN_CHANGE``.

Examples::

    python benchmarks/xla_options.py                        # the record of benchmarks/RESULTS.md
    python benchmarks/xla_options.py --options xla_cpu_prefer_vector_width=128 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:  # run as a script: make the repository's packages importable
    sys.path.insert(0, str(ROOT))

from benchmarks import harness  # noqa: E402

SCHEMA = 1
OUT = HERE / "results" / "xla" / "xla_options.json"
# (option, what it changes). The first is XLA CPU's multi-output fusion (what the jaxforce command
# sets: jaxforce.fusion.MULTI_OUTPUT_FUSION), the second its emitter choice (the classic emitters
# compile the derivative programs faster); the others are the code-generation and runtime options
# of XLA CPU that bear on an elementwise program.
OPTIONS = (
    (
        "--xla_backend_extra_options=xla_cpu_use_multi_output_fusion",
        "fusion that never copies a value into each user, and multi-output loops",
    ),
    ("--xla_cpu_use_fusion_emitters=false", "classic (LLVM IR) fusion emitters instead of the MLIR ones"),
    ("--xla_cpu_enable_fast_math=true", "fast math: reassociation, approximate division and functions"),
    ("--xla_cpu_enable_fast_min_max=true", "min/max without NaN propagation"),
    ("--xla_cpu_prefer_vector_width=128", "128-bit vectors instead of 256-bit (AVX2)"),
    ("--xla_backend_optimization_level=2", "LLVM -O2 instead of -O3"),
    ("--xla_cpu_enable_concurrency_optimized_scheduler=true", "HLO scheduler that favours concurrency"),
    ("--xla_cpu_use_thunk_runtime=false", "the older (non-thunk) runtime, where this XLA still has it"),
)
DEFAULT = ""
MIN_CHANGE = 0.05  # a ratio within 5 % of 1 is "no change" even outside the default's spread


# ----------------------------------------------------------------------------------------------
# worker (runs in the fresh subprocess)


def measure(n: int, steps: int, repeats: int, devices: int) -> dict:
    """Returns compile s, median and best particle-steps/s, and the ISE hash of one swarm
    evaluation of ``n`` particles over ``steps`` steps (float32) on ``devices`` host devices:
    the throughput benchmark's own measurement (``particles_per_second.worker_vmap``)."""
    from benchmarks.particles_per_second import worker_vmap

    spec = {"dtype": "float32", "size": n, "steps": steps, "repeats": repeats, "k_env": 500.0}
    rec = worker_vmap({**spec, "cpu_devices": devices, "cost": False})
    return {
        "compile_s": rec["compile_s"],
        "times_s": rec["times_s"],
        "median_rate": rec["particle_steps_per_s"],
        "best_rate": n * steps / min(rec["times_s"]),
        "ise_sha1": rec["ise_sha1"],
        "n_failed": rec["n_failed"],
        "devices": rec["devices"],
    }


# ----------------------------------------------------------------------------------------------
# driver


def _run(option: str, args) -> dict:
    env = harness.clean_env(option or None)  # the option alone; no compilation cache
    spec = {"n": args.particles, "steps": args.steps, "repeats": args.repeats, "devices": args.devices}
    return harness.run_worker(Path(__file__).resolve(), spec, env, args.timeout, {"option": option})


def sequence(options: list[str]) -> list[str]:
    """Returns the runs in order: the default, then each option followed by the default."""
    out = [DEFAULT]
    for o in options:
        out += [o, DEFAULT]
    return out


def _verdict(ratio: float, lo: float, hi: float) -> str:
    if ratio > max(hi, 1 + MIN_CHANGE):
        return "faster"
    if ratio < min(lo, 1 - MIN_CHANGE):
        return "slower"
    return "no change"


def summary(record: dict) -> dict:
    """Returns {"spread": the default's (min, max) median rate over its mean, "rows": [...]}: for
    every option its median rate, the ratio to the mean of the default's runs before and after it,
    and the verdict ("faster"/"slower" outside the default's own spread and ``MIN_CHANGE``, else
    "no change"), and whether it gave the default's ISE bits."""
    runs = record["runs"]
    base = [r["median_rate"] for r in runs if r["option"] == DEFAULT and r["ok"]]
    if not base:
        raise ValueError("record has no successful default run")
    mean = sum(base) / len(base)
    lo, hi = min(base) / mean, max(base) / mean
    bits = next(r["ise_sha1"] for r in runs if r["option"] == DEFAULT and r["ok"])
    rows = []
    for i, r in enumerate(runs):
        if r["option"] == DEFAULT:
            continue
        row = {"option": r["option"], "ok": r["ok"], "error": r.get("error")}
        beside = [runs[j] for j in (i - 1, i + 1) if 0 <= j < len(runs) and runs[j]["option"] == DEFAULT]
        beside = [b["median_rate"] for b in beside if b["ok"]]
        if r["ok"] and beside:
            ratio = r["median_rate"] / (sum(beside) / len(beside))
            row.update(
                compile_s=r["compile_s"],
                median_rate=r["median_rate"],
                ratio=ratio,
                verdict=_verdict(ratio, lo, hi),
                same_bits=r["ise_sha1"] == bits,
                n_failed=r["n_failed"],
            )
        rows.append(row)
    return {"spread": (lo, hi), "base_mean": mean, "rows": rows}


def markdown(record: dict, current: bool = True) -> str:
    """Returns the Markdown table of a record (``summary``), with one line saying how it was run.
    A record that is not ``current`` (``harness.current``) gives no compile times and rates, only
    the ratios, verdicts and ISE bits (ratios within one record)."""
    from benchmarks import harness

    s = summary(record)
    why = dict(OPTIONS)
    lo, hi = s["spread"]
    n_default = sum(r["option"] == DEFAULT for r in record["runs"])
    mean = f" at {s['base_mean']:,.0f} particle-steps/s on average" if current else ""
    what = (
        f"{record['particles']:,} particles x {record['steps']} steps, float32, {record['devices']} "
        f"devices, {record['repeats']} steady calls per run; the default (XLA_FLAGS unset) ran "
        f"{n_default} times{mean}, its runs from {lo:.2f}x to {hi:.2f}x of their mean (the noise a "
        "ratio must exceed to count)."
    )
    lines = [harness.heading(record, what), ""]
    if not current:
        lines += [harness.stale_note(record), ""]
    absolute = "| compile s | particle-steps/s " if current else ""
    lines += [
        f"| option | what it changes {absolute}| vs default beside it | verdict | same ISE bits |",
        "|---|---|" + ("---:|---:|" if current else "") + "---:|---|---|",
    ]
    for r in s["rows"]:
        if "ratio" not in r:
            cells = "– | – | " if current else ""
            lines.append(
                f"| `{r['option']}` | {why.get(r['option'], '')} | {cells}– | failed: {r['error']} | – |"
            )
            continue
        cells = f"{r['compile_s']:.1f} | {r['median_rate']:,.0f} | " if current else ""
        lines.append(
            f"| `{r['option']}` | {why.get(r['option'], '')} | {cells}{r['ratio']:.2f}x | {r['verdict']} | "
            f"{'yes' if r['same_bits'] else 'no'} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--options",
        nargs="+",
        default=None,
        help="XLA options to try, with or without the leading -- (default: OPTIONS)",
    )
    ap.add_argument("--particles", type=int, default=10_000)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--timeout", type=float, default=600.0, help="per run, s")
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    argv = sys.argv[1:] if argv is None else argv
    args = ap.parse_args(argv)
    if args.worker:
        spec = json.loads(args.worker)
        harness.reply(measure(spec["n"], spec["steps"], spec["repeats"], spec["devices"]))
        return 0
    if harness.below_one(args, ("particles", "steps", "repeats", "devices"), "xla_options"):
        return 2
    given = args.options if args.options is not None else [o for o, _ in OPTIONS]
    options = ["--" + o.lstrip("-") for o in given]
    record = harness.new_record(
        "xla_options.py",
        argv,
        SCHEMA,
        particles=args.particles,
        steps=args.steps,
        repeats=args.repeats,
        devices=args.devices,
        runs=[],
    )
    # Each run is a unit of work that an interrupted benchmark resumes from (harness.cases).
    with harness.cases(args.out, "xla_options.py", argv) as case:
        for i, option in enumerate(sequence(options)):
            row = case(f"{i:03d}-{option or 'default'}", lambda option=option: _run(option, args))
            record["runs"].append(row)
            rate = f"{row['median_rate']:,.0f} particle-steps/s" if row["ok"] else f"failed: {row['error']}"
            print(f"{option or '(default)':55s} {rate}", flush=True)
        harness.write_record(record, args.out, markdown(record))
    return 0


if __name__ == "__main__":
    sys.exit(main())
