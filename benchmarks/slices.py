"""Throughput of the swarm evaluation by slice size (``tune.swarm_ise``'s ``chunk``).

The program is the benchmark's (``particles_per_second.worker_vmap``): one PSO swarm evaluation
(``pso.evaluate`` of ``swarm_ise``, split over ``--devices`` host devices, XLA CPU's
multi-output fusion as the ``jaxforce`` command runs it), ISE only, each device's particles run
at most ``chunk`` at a time. ``--chunks`` lists the slice sizes; ``0`` is no slicing (one slice
as large as a device's part). Every size runs in a fresh process, all sizes one after another
in each of ``--rounds`` rounds, per dtype, so each ratio is against the unsliced run of its own
round (the machine's speed drifts within minutes on a shared box). An interrupted run (Ctrl-C:
exit 130; a killed job) resumes from the runs it finished when started again with the same
command (``harness.cases``).

``summary`` turns a record into rows: per dtype and slice, the median over rounds of the rate,
the ratio to the unsliced run of the same round (median, and the lowest and highest over the
rounds), and whether every round gave the unsliced run's ISE bits.

Examples::

    python benchmarks/slices.py                       # the record of benchmarks/RESULTS.md
    python benchmarks/slices.py --dtypes float64 --chunks 0 1000 1024 --rounds 2
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:  # run as a script: make the repository's packages importable
    sys.path.insert(0, str(ROOT))

from benchmarks import harness  # noqa: E402

SCHEMA = 1
OUT = HERE / "results" / "slices" / "slices.json"
WHOLE = 0  # no slicing
# 1000 is tune.CHUNK; 1024 and 2048 are slices whose float32 and float64 buffers are a power of
# two bytes long; 2500 is half of the 10,000-particle swarm's part on each of two devices.
CHUNKS = (WHOLE, 500, 1000, 1024, 2048, 2500)
NO_SLICES = 10**9  # a chunk larger than any part: one slice


def measure(spec: dict) -> dict:
    """Returns the rate and ISE hash of one swarm evaluation (``worker_vmap``) with ``spec``'s
    dtype, size, steps, repeats, devices and chunk."""
    from benchmarks.particles_per_second import worker_vmap

    chunk = spec["chunk"] or NO_SLICES
    rec = worker_vmap(
        {
            "dtype": spec["dtype"],
            "size": spec["n"],
            "steps": spec["steps"],
            "repeats": spec["repeats"],
            "k_env": 500.0,
            "cpu_devices": spec["devices"],
            "cost": False,
            "chunk": chunk,
        }
    )
    return {
        "compile_s": rec["compile_s"],
        "median_rate": rec["particle_steps_per_s"],
        "ise_sha1": rec["ise_sha1"],
        "devices": rec["devices"],
    }


def _run(spec: dict, args) -> dict:
    from jaxforce.fusion import MULTI_OUTPUT_FUSION

    env = harness.clean_env(MULTI_OUTPUT_FUSION)  # the command's fusion, no cache
    return harness.run_worker(Path(__file__).resolve(), spec, env, args.timeout, spec)


def summary(record: dict) -> list[dict]:
    """Returns one row per (dtype, chunk) of the record's sliced runs: the median rate over the
    rounds, the ratio to the unsliced run of the same round (median, lowest, highest) and
    whether every round gave the unsliced run's ISE bits."""
    runs = [r for r in record["runs"] if r["ok"]]
    rows = []
    for dtype in dict.fromkeys(r["dtype"] for r in runs):
        whole = {r["round"]: r for r in runs if r["dtype"] == dtype and r["chunk"] == WHOLE}
        for chunk in dict.fromkeys(r["chunk"] for r in runs if r["dtype"] == dtype):
            mine = [r for r in runs if r["dtype"] == dtype and r["chunk"] == chunk and r["round"] in whole]
            if not mine:
                continue
            ratios = [r["median_rate"] / whole[r["round"]]["median_rate"] for r in mine]
            rows.append(
                {
                    "dtype": dtype,
                    "chunk": chunk,
                    "rounds": len(mine),
                    "median_rate": statistics.median(r["median_rate"] for r in mine),
                    "ratio": statistics.median(ratios),
                    "ratio_lo": min(ratios),
                    "ratio_hi": max(ratios),
                    "same_bits": all(r["ise_sha1"] == whole[r["round"]]["ise_sha1"] for r in mine),
                }
            )
    return rows


def markdown(record: dict, current: bool = True) -> str:
    """Returns the Markdown table of a record (``summary``), with one line saying how it was run.
    A record that is not ``current`` (``harness.current``) gives no rates, only the ratios and
    ISE bits (ratios within one record)."""
    what = (
        f"{record['particles']:,} particles x {record['steps']} steps on {record['devices']} devices, "
        f"{record['repeats']} steady calls per run, {record['rounds']} rounds; ratios against the "
        "unsliced run of the same round."
    )
    lines = [harness.heading(record, what), ""]
    if not current:
        lines += [harness.stale_note(record), ""]
    rate = "| particle-steps/s (median) " if current else ""
    lines += [
        f"| dtype | particles per slice {rate}| vs unsliced (median) | lowest | highest | same ISE bits |",
        "|---|---:|" + ("---:|" if current else "") + "---:|---:|---:|---|",
    ]
    for r in summary(record):
        label = "unsliced" if r["chunk"] == WHOLE else f"{r['chunk']:,}"
        cell = f"{r['median_rate']:,.0f} | " if current else ""
        lines.append(
            f"| {r['dtype']} | {label} | {cell}{r['ratio']:.2f}x | "
            f"{r['ratio_lo']:.2f}x | {r['ratio_hi']:.2f}x | {'yes' if r['same_bits'] else 'no'} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--chunks", type=int, nargs="+", default=list(CHUNKS), help="0: unsliced (always run)")
    ap.add_argument("--dtypes", nargs="+", default=["float64", "float32"], choices=["float32", "float64"])
    ap.add_argument("--particles", type=int, default=10_000)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--timeout", type=float, default=600.0, help="per run, s")
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    argv = sys.argv[1:] if argv is None else argv
    args = ap.parse_args(argv)
    if args.worker:
        harness.reply(measure(json.loads(args.worker)))
        return 0
    if harness.below_one(args, ("particles", "steps", "repeats", "rounds", "devices"), "slices"):
        return 2
    if any(c < 0 for c in args.chunks):
        print(f"slices: --chunks must be >= 0, got {args.chunks}", file=sys.stderr)
        return 2
    chunks = [WHOLE, *(c for c in dict.fromkeys(args.chunks) if c != WHOLE)]
    record = harness.new_record(
        "slices.py",
        argv,
        SCHEMA,
        particles=args.particles,
        steps=args.steps,
        repeats=args.repeats,
        rounds=args.rounds,
        devices=args.devices,
        runs=[],
    )
    # Each run is a unit of work that an interrupted benchmark resumes from (harness.cases).
    with harness.cases(args.out, "slices.py", argv) as case:
        for round_ in range(args.rounds):
            for dtype in args.dtypes:
                for chunk in chunks:
                    spec = {
                        "dtype": dtype,
                        "chunk": chunk,
                        "round": round_,
                        "n": args.particles,
                        "steps": args.steps,
                        "repeats": args.repeats,
                        "devices": args.devices,
                    }
                    row = case(f"{round_}-{dtype}-{chunk}", lambda spec=spec: _run(spec, args))
                    record["runs"].append(row)
                    rate = f"{row['median_rate']:,.0f}/s" if row["ok"] else f"failed: {row['error']}"
                    print(f"round {round_} {dtype} chunk {chunk or 'unsliced'}: {rate}", flush=True)
        harness.write_record(record, args.out, markdown(record))
    return 0


if __name__ == "__main__":
    sys.exit(main())
