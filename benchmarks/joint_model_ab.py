"""The presets' speed before and after a change to the robot's physics: an interleaved A/B.

Two programs of the paper's case, each in a fresh process per run, the baseline (``--baseline``,
A) and the candidate (``--candidate``, B, default ``HEAD``), commits unpacked with ``git
archive``, taking turns (A, B, A, B ...) in each of ``--rounds`` rounds:

- ``swarm``: one PSO swarm evaluation (``particles_per_second.worker_vmap``: ``pso.evaluate``
  of ``swarm_ise`` over the host devices, XLA CPU's multi-output fusion as the command runs it),
  float32, ``--particles`` (default 10,000) x ``--steps`` (default 500), its rate per wall and
  per CPU second, every particle's ISE hash, and XLA's flops per particle of the step and its
  stages (``benchmarks/stages.py``, machine-independent);
- ``tune``: the paper-sized ``jaxforce.tune`` (10 particles x 15 iterations, paper PSO, the
  paper's 2000 steps, float32), its warm median.

``summary`` gives per program the median over rounds of each side, the ratio candidate /
baseline of each round (median, lowest, highest), the flops of each side and whether the bits
matched. Example (the record of benchmarks/RESULTS.md)::

    python benchmarks/joint_model_ab.py --baseline d0f77db
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:  # run as a script: make the repository's packages importable
    sys.path.insert(0, str(ROOT))

SCHEMA = 1
OUT = HERE / "results" / "joint_model" / "joint_model_ab.json"
PROGRAMS = ("swarm", "tune")


def measure(spec: dict) -> dict:
    """Returns one program's timing from the tree ``spec["tree"]`` (imported first on the path)."""
    sys.path.insert(0, spec["tree"])
    result = _measure(spec)
    import jaxforce

    if not Path(jaxforce.__file__).resolve().is_relative_to(Path(spec["tree"]).resolve()):
        raise RuntimeError(f"imported {jaxforce.__file__}, not the tree {spec['tree']}")
    return result


def _measure(spec: dict) -> dict:
    from benchmarks import particles_per_second as pps

    if spec["program"] == "swarm":
        rec = pps.worker_vmap(
            {
                "dtype": "float32",
                "size": spec["particles"],
                "steps": spec["steps"],
                "repeats": spec["repeats"],
                "k_env": 500.0,
                "cpu_devices": spec["devices"],
                "cost": True,
            }
        )
        return {
            "rate": rec["particle_steps_per_s"],
            "median_s": rec["median_s"],
            "compile_s": rec["compile_s"],
            "particle_steps_per_cpu_s": rec["particle_steps_per_cpu_s"],
            "stage_flops": _stage_flops(pps, 1000),
            "sha1": rec["ise_sha1"],
        }
    jax, _, _ = pps._setup_jax({"dtype": "float32", "cpu_devices": spec["devices"]})
    import numpy as np

    import jaxforce

    task = jaxforce.Task()
    key = jax.random.key(0)
    r, rec = pps._tune_record(
        lambda: jax.block_until_ready(jaxforce.tune(task, key, 10, 15)), spec["repeats"]
    )
    return {
        "rate": 1.0 / rec["median_s"],
        "median_s": rec["median_s"],
        "compile_s": rec["first_call_s"] - rec["median_s"],
        "sha1": str(np.asarray(r.params).tobytes().hex()) + str(float(r.fitness)),
    }


def _stage_flops(pps, n: int) -> dict:
    """Returns XLA's flops per particle of each straight-line stage program of the step
    (``benchmarks/stages.py``: FK, Jacobian, IK, RNEA, forward dynamics, the whole step) for a
    swarm of ``n``: machine-independent (a scan's or a map's body is counted once, so the swarm
    program's own cost analysis does not count the steps)."""
    import jax

    from benchmarks import stages

    out = {}
    for name, fn, args in stages.programs(
        pps._task({"steps": 1, "k_env": 500.0}), pps.particles(n), "float32"
    ):
        cost = pps._cost(jax.jit(fn).lower(*args).compile())
        out[name] = cost.get("flops", float("nan")) / n
    return out


def summary(record: dict) -> list[dict]:
    """Returns one row per program: medians over the rounds of each side ("A" baseline, "B" tree),
    the ratio B/A of each round's pair (median, lowest, highest), flops and whether bits matched."""
    runs = [r for r in record["runs"] if r["ok"]]
    rows = []
    for program in dict.fromkeys(r["program"] for r in runs):
        mine = [r for r in runs if r["program"] == program]
        side = {s: {r["round"]: r for r in mine if r["side"] == s} for s in "AB"}
        rounds = sorted(set(side["A"]) & set(side["B"]))
        if not rounds:
            continue
        ratios = [side["B"][k]["rate"] / side["A"][k]["rate"] for k in rounds]
        row = {
            "program": program,
            "rounds": len(rounds),
            "A_median_s": statistics.median(side["A"][k]["median_s"] for k in rounds),
            "B_median_s": statistics.median(side["B"][k]["median_s"] for k in rounds),
            "ratio": statistics.median(ratios),
            "ratio_lo": min(ratios),
            "ratio_hi": max(ratios),
            "same_bits": all(side["A"][k]["sha1"] == side["B"][k]["sha1"] for k in rounds),
        }
        for s in "AB":
            stage = side[s][rounds[0]].get("stage_flops") or {}
            row[f"{s}_flops"] = stage.get("step")
            cpu = [side[s][k].get("particle_steps_per_cpu_s") for k in rounds]
            row[f"{s}_per_cpu_s"] = statistics.median(cpu) if all(c is not None for c in cpu) else None
        rows.append(row)
    return rows


def markdown(record: dict) -> str:
    """Returns the Markdown table of a record (``summary``) with a line saying how it was run."""
    lines = [
        f"Record {record['host']} {record['date'][:16]}: baseline {record['baseline']} (A) against "
        f"{record['candidate']} (B), {record['rounds']} rounds of fresh processes A, B; swarm "
        f"{record['particles']:,} particles x {record['steps']} steps float32 on {record['devices']} "
        f"devices; load average {record['loadavg_start'][0]:.1f} at the start, "
        f"{record['loadavg_end'][0]:.1f} at the end.",
        "",
        "| program | B/A speed (median of rounds) | lowest | highest | B/A per CPU-second (median) "
        "| step flops per particle A / B | same bits |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for r in summary(record):
        flops = f"{r['A_flops']:,.0f} / {r['B_flops']:,.0f}" if r["A_flops"] is not None else "–"
        cpu = f"{r['B_per_cpu_s'] / r['A_per_cpu_s']:.3f}x" if r["A_per_cpu_s"] is not None else "–"
        lines.append(
            f"| {r['program']} | {r['ratio']:.3f}x | {r['ratio_lo']:.3f}x | {r['ratio_hi']:.3f}x | {cpu} | "
            f"{flops} | {'yes' if r['same_bits'] else 'no'} |"
        )
    return "\n".join(lines) + "\n"


def flops_markdown(record: dict) -> str:
    """Returns the Markdown table of each side's XLA flops per particle by stage of the step
    (the first successful swarm run of each side) and the change B − A."""
    runs = {r["side"]: r for r in reversed(record["runs"]) if r["ok"] and r.get("stage_flops")}
    lines = [
        f"Record {record['host']} {record['date'][:16]}: baseline {record['baseline']} (A), "
        f"{record['candidate']} (B); XLA CPU cost analysis of the straight-line stage programs "
        "(`benchmarks/stages.py`), flops per particle.",
        "",
        "| stage | A | B | B − A |",
        "|---|---:|---:|---:|",
    ]
    for stage in runs["A"]["stage_flops"]:
        a, b = runs["A"]["stage_flops"][stage], runs["B"]["stage_flops"][stage]
        lines.append(f"| {stage} | {a:,.0f} | {b:,.0f} | {b - a:+,.0f} |")
    return "\n".join(lines) + "\n"


def _run(spec: dict, timeout: float) -> dict:
    from benchmarks import harness
    from jaxforce.fusion import MULTI_OUTPUT_FUSION

    env = harness.clean_env(MULTI_OUTPUT_FUSION)  # the command's fusion, no cache
    env["PYTHONPATH"] = spec["tree"]
    return harness.run_worker(Path(__file__).resolve(), spec, env, timeout, spec)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline", help="the commit to compare against (A)")
    ap.add_argument("--candidate", default="HEAD", help="the commit measured against it (B; default HEAD)")
    ap.add_argument("--programs", nargs="+", default=list(PROGRAMS), choices=PROGRAMS)
    ap.add_argument("--particles", type=int, default=10_000)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--timeout", type=float, default=900.0, help="per run, s")
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    argv = sys.argv[1:] if argv is None else argv
    args = ap.parse_args(argv)
    if args.worker:
        print("\n" + json.dumps(measure(json.loads(args.worker))), flush=True)
        return 0
    if not args.baseline:
        print("joint_model_ab: --baseline COMMIT is required", file=sys.stderr)
        return 2
    for name in ("particles", "steps", "repeats", "rounds", "devices"):
        if getattr(args, name) < 1:
            print(f"joint_model_ab: --{name} must be >= 1, got {getattr(args, name)}", file=sys.stderr)
            return 2
    with tempfile.TemporaryDirectory() as tmp:
        trees, commits = {}, {}
        for side, commit in (("A", args.baseline), ("B", args.candidate)):
            archive = subprocess.run(["git", "archive", commit], cwd=ROOT, capture_output=True, check=False)
            if archive.returncode != 0:
                print(f"joint_model_ab: git archive {commit} failed", file=sys.stderr)
                return 2
            trees[side] = str(Path(tmp) / side)
            Path(trees[side]).mkdir()
            subprocess.run(["tar", "-x", "-C", trees[side]], input=archive.stdout, check=True)
            commits[side] = subprocess.run(
                ["git", "rev-parse", "--short", commit], cwd=ROOT, capture_output=True, text=True
            ).stdout.strip()
        record = {
            "schema": SCHEMA,
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "host": platform.node(),
            "command": "python benchmarks/joint_model_ab.py " + " ".join(argv),
            "baseline": commits["A"],
            "candidate": commits["B"],
            "particles": args.particles,
            "steps": args.steps,
            "repeats": args.repeats,
            "rounds": args.rounds,
            "devices": args.devices,
            "loadavg_start": list(os.getloadavg()),
            "runs": [],
        }
        for round_ in range(args.rounds):
            for program in args.programs:
                for side, tree in trees.items():
                    spec = {
                        "program": program,
                        "side": side,
                        "round": round_,
                        "tree": tree,
                        "particles": args.particles,
                        "steps": args.steps,
                        "repeats": args.repeats,
                        "devices": args.devices,
                    }
                    t0 = time.perf_counter()
                    row = _run(spec, args.timeout)
                    row.pop("tree")
                    row["loadavg"] = list(os.getloadavg())
                    record["runs"].append(row)
                    took = time.perf_counter() - t0
                    got = f"{row['median_s']:.4f} s" if row["ok"] else f"failed: {row['error']}"
                    print(f"round {round_} {program} {side}: {got} ({took:.0f} s)", flush=True)
        record["loadavg_end"] = list(os.getloadavg())
    from benchmarks import harness

    harness.write_record(record, args.out, markdown(record))
    return 0


if __name__ == "__main__":
    sys.exit(main())
