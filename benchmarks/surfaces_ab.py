"""The paper case's swarm speed before and after the surface options, and a sliding task's speed.

An interleaved A/B in fresh processes, in each of ``--rounds`` rounds: ``paper`` on the
baseline tree (``--baseline``, A), then on the candidate (``--candidate``, B, default ``HEAD``),
then ``sliding`` on B, the odd rounds in the reverse order; commits unpacked with ``git
archive``. Each program is one PSO swarm evaluation (``pso.evaluate`` of ``tune.swarm_ise`` over
the host devices, XLA CPU's multi-output fusion as the ``jaxforce`` command sets it), float32,
``--particles`` x ``--steps``. A worker reports its median wall time over ``--repeats`` calls,
the CPU seconds of those calls (``time.process_time``: every thread), every particle's ISE hash
and the hash of XLA's compiled program without its source locations (``_program_sha1``: equal
hashes, the same instructions):

- ``paper``: the paper's case (``Task()`` at the horizon; k_env = 500 N/m): the surface options
  are off, so A and B must give the same bits at the same speed;
- ``sliding``: a sliding task on a sphere with friction — ``Sphere((0.8, −0.1501, 0), 0.2)``
  below the paper's start, ``Friction(0.3, 1e-3)``, an ``Arc`` of 0.15 rad about the sphere's z
  axis at 0.1 m/s, ``settle=0.1``, the paper's joint gains (the particles are impedance gains).

``summary`` gives per round the ratios B/A (paper) and sliding/paper-B (both on B), their
medians, lowest and highest, by wall time and by CPU seconds, and the load averages. Example::

    python benchmarks/surfaces_ab.py --baseline e459075 --particles 2000 --rounds 9
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import os
import platform
import re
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
OUT = HERE / "results" / "surfaces" / "surfaces_ab.json"
DT = 1e-3


def measure(spec: dict) -> dict:
    """Returns one program's timing from the tree ``spec["tree"]`` (imported first on the path)."""
    sys.path.insert(0, spec["tree"])
    import jax

    jax.config.update("jax_num_cpu_devices", int(spec["devices"]))
    jax.config.update("jax_enable_compilation_cache", False)
    import functools

    import jax.numpy as jnp
    import numpy as np

    import jaxforce
    from jaxforce import mesh, pso
    from jaxforce.tune import swarm_ise

    if not Path(jaxforce.__file__).resolve().is_relative_to(Path(spec["tree"]).resolve()):
        raise RuntimeError(f"imported {jaxforce.__file__}, not the tree {spec['tree']}")
    n, steps = spec["particles"], spec["steps"]
    task = _task(jaxforce, spec["program"], steps)
    rng = np.random.default_rng(0)
    positions = jnp.asarray(np.exp(rng.uniform(np.log(0.1), np.log(1000.0), (n, 3))), jnp.float32)
    swarm = mesh.swarm_mesh(n)

    def evaluate(positions, task):
        return pso.evaluate(functools.partial(swarm_ise), positions, (task,))

    t0 = time.perf_counter()
    compiled = jax.jit(evaluate).lower(positions, task).compile()
    compile_s = time.perf_counter() - t0
    program = _program_sha1(compiled.as_text())
    out = np.asarray(compiled(positions, task).block_until_ready())
    times = []
    cpu0 = time.process_time()
    for _ in range(spec["repeats"]):
        t0 = time.perf_counter()
        compiled(positions, task).block_until_ready()
        times.append(time.perf_counter() - t0)
    cpu_s = time.process_time() - cpu0
    median_s = statistics.median(times)
    return {
        "median_s": median_s,
        "times_s": times,
        "cpu_s_per_call": cpu_s / len(times),
        "compile_s": compile_s,
        "rate": n * steps / median_s,
        "rate_per_cpu_s": n * steps * len(times) / cpu_s,
        "devices": 1 if swarm is None else swarm.size,
        "n_failed": int(np.sum(~np.isfinite(out))),
        "sha1": hashlib.sha1(out.tobytes()).hexdigest(),
        "program_sha1": program,
    }


def _program_sha1(text: str) -> str:
    """Returns the SHA-1 of XLA's compiled program text without its source locations (the
    metadata, the file and function tables and stack-frame ids: they name the tree's files and
    lines): two trees that compile to the same instructions give the same hash."""
    lines = [ln for ln in text.splitlines() if not re.match(r"^[0-9]+ [{\"]", ln)]
    body = "\n".join(lines)
    body = re.sub(r", metadata=\{[^}]*\}", "", body)
    body = re.sub(r"stack_frame_id=[0-9]+", "", body)
    return hashlib.sha1(body.encode()).hexdigest()


def _task(jaxforce, program: str, steps: int):
    if program == "paper":
        return jaxforce.Task(dt=DT, duration=steps * DT, k_env=500.0)
    center = (0.8, -0.1501, 0.0)
    return jaxforce.Task(
        dt=DT,
        duration=steps * DT,
        k_env=500.0,
        surface=jaxforce.Sphere(center, 0.2),
        friction=jaxforce.Friction(0.3, 1e-3),
        path=jaxforce.Arc(center, (0.0, 0.0, 1.0), -0.15, speed=0.1, accel=1.0),
        settle=0.1,
    )


def summary(record: dict) -> dict:
    """Returns the ratios per round (B/A of the paper case, sliding/paper on B; wall and CPU) and
    their median, lowest and highest, and whether A and B gave the same bits."""
    runs = {(r["round"], r["program"], r["side"]): r for r in record["runs"] if r["ok"]}
    rows: dict[str, list] = {
        "paper_B_over_A": [],
        "paper_B_over_A_cpu": [],
        "sliding_over_paper": [],
        "sliding_over_paper_cpu": [],
    }
    same, program = [], []
    for k in range(record["rounds"]):
        a, b, s = runs.get((k, "paper", "A")), runs.get((k, "paper", "B")), runs.get((k, "sliding", "B"))
        if a and b:
            rows["paper_B_over_A"].append(b["rate"] / a["rate"])
            rows["paper_B_over_A_cpu"].append(b["rate_per_cpu_s"] / a["rate_per_cpu_s"])
            same.append(a["sha1"] == b["sha1"])
            program.append(a.get("program_sha1") == b.get("program_sha1"))
        if b and s:
            rows["sliding_over_paper"].append(s["rate"] / b["rate"])
            rows["sliding_over_paper_cpu"].append(s["rate_per_cpu_s"] / b["rate_per_cpu_s"])
    out: dict = {"same_bits": all(same) if same else None, "same_program": all(program) if program else None}
    for name, values in rows.items():
        if values:
            out[name] = {
                "median": statistics.median(values),
                "lo": min(values),
                "hi": max(values),
                "n": len(values),
            }
    for prog, side in (("paper", "A"), ("paper", "B"), ("sliding", "B")):
        mine = [r for (_, p, s_), r in runs.items() if p == prog and s_ == side]
        if mine:
            out[f"{prog}_{side}"] = {
                "median_s": statistics.median(r["median_s"] for r in mine),
                "cpu_s_per_call": statistics.median(r["cpu_s_per_call"] for r in mine),
                "rate": statistics.median(r["rate"] for r in mine),
                "rate_per_cpu_s": statistics.median(r["rate_per_cpu_s"] for r in mine),
                "compile_s": statistics.median(r["compile_s"] for r in mine),
                "n_failed": mine[0]["n_failed"],
            }
    return out


def markdown(record: dict) -> str:
    """Returns the Markdown table of a record with a line saying how it was run."""
    s = summary(record)
    lines = [
        f"Record {record['host']} {record['date'][:16]}: baseline {record['baseline']} (A) against "
        f"{record['candidate']} (B), {record['rounds']} rounds of fresh processes (paper A, paper B, "
        f"sliding B; odd rounds reversed); {record['particles']:,} particles x {record['steps']} steps "
        f"float32; load average {record['loadavg_start'][0]:.1f} at the start, "
        f"{record['loadavg_end'][0]:.1f} at the end.",
        "",
        "| ratio | median | lowest | highest | rounds |",
        "|---|---:|---:|---:|---:|",
    ]
    for name in ("paper_B_over_A", "paper_B_over_A_cpu", "sliding_over_paper", "sliding_over_paper_cpu"):
        if name in s:
            r = s[name]
            lines.append(f"| {name} | {r['median']:.3f}x | {r['lo']:.3f}x | {r['hi']:.3f}x | {r['n']} |")
    lines += [
        "",
        "| program | median wall s per call | CPU s per call | particle-steps/s | per CPU-s | compile s |",
    ]
    lines.append("|---|---:|---:|---:|---:|---:|")
    for key in ("paper_A", "paper_B", "sliding_B"):
        if key in s:
            r = s[key]
            lines.append(
                f"| {key} | {r['median_s']:.3f} | {r['cpu_s_per_call']:.3f} | {r['rate']:,.0f} | "
                f"{r['rate_per_cpu_s']:,.0f} | {r['compile_s']:.1f} |"
            )
    lines.append(
        f"\nSame bits A/B (paper): {s['same_bits']}; same compiled XLA program (instructions, "
        f"source locations aside): {s['same_program']}."
    )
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
    ap.add_argument("--particles", type=int, default=2000)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=7)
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
        print("surfaces_ab: --baseline COMMIT is required", file=sys.stderr)
        return 2
    for name in ("particles", "steps", "repeats", "rounds", "devices"):
        if getattr(args, name) < 1:
            print(f"surfaces_ab: --{name} must be >= 1, got {getattr(args, name)}", file=sys.stderr)
            return 2
    with tempfile.TemporaryDirectory() as tmp:
        trees, commits = {}, {}
        for side, commit in (("A", args.baseline), ("B", args.candidate)):
            archive = subprocess.run(["git", "archive", commit], cwd=ROOT, capture_output=True, check=False)
            if archive.returncode != 0:
                print(f"surfaces_ab: git archive {commit} failed", file=sys.stderr)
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
            "command": "python benchmarks/surfaces_ab.py " + " ".join(argv),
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
        order = (("paper", "A"), ("paper", "B"), ("sliding", "B"))
        for round_ in range(args.rounds):
            # odd rounds run the other way round, so that no side always follows the same one
            for program, side in order if round_ % 2 == 0 else order[::-1]:
                spec = {
                    "program": program,
                    "side": side,
                    "round": round_,
                    "tree": trees[side],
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
                got = (
                    f"{row['median_s']:.4f} s, cpu {row['cpu_s_per_call']:.3f} s"
                    if row["ok"]
                    else row["error"]
                )
                print(
                    f"round {round_} {program} {side}: {got} ({time.perf_counter() - t0:.0f} s)", flush=True
                )
        record["loadavg_end"] = list(os.getloadavg())
    from benchmarks import harness

    harness.write_record(record, args.out, markdown(record))
    return 0


if __name__ == "__main__":
    sys.exit(main())
