"""A plain ``import jaxforce`` against the command's fusion: ``tune``'s first call and swarm rate.

Every run is a fresh process that imports jaxforce as a notebook does (one
``jax.config.update("jax_num_cpu_devices", --devices)`` line, no persistent compilation cache)
and calls ``jaxforce.tune(task, key, n, 1)`` (the paper's task over ``--steps`` control steps of
1 ms, float32) ``1 + --repeats`` times: the first call (trace, compile, run) and the steady
calls, whose median gives the swarm's particle-steps per second (two evaluations of n particles
per call). The configurations (``CONFIGS``):

- ``command``: ``XLA_FLAGS`` set to ``jaxforce.fusion.MULTI_OUTPUT_FUSION``, what the ``jaxforce``
  command sets before JAX starts;
- ``library``: no ``XLA_FLAGS``; the library compiles the swarm's program in a helper process
  with the option (``jaxforce.fusion``), what a Python caller now gets;
- ``default``: no ``XLA_FLAGS`` and the helper off (``JAXFORCE_FUSION_HELPER=0``): XLA's default
  fusion in the caller's process, what a Python caller got before.

Each round runs every size and, per size, every configuration one after another (their order
rotated each round), so that each ratio compares runs minutes apart on a shared machine. A run
records its first call, steady times, CPU seconds of the process and of its children (the
helper), the load average, the tuned fitness and parameters bit for bit, and where the first
call went (``first_call_phases_s``: trace and lower, compile, the helper's other steps, load,
the rest). The CPU seconds of the first call (the caller's and the helper's) and the
particle-steps per CPU second of the steady calls leave out the time other processes took from
the cores, but not a slower core: the loop is memory-bound, and on a shared machine a
neighbour's memory traffic makes each CPU second do less (the steady calls' CPU time stays
about twice their wall time on two busy cores), so these columns drift with the machine as wall
time does.

``summary`` turns a record into rows per size and configuration: median first call and rate
over the rounds, and the ratio to the ``command`` run of the same round (median, lowest,
highest), whether every run gave the ``command`` run's bits, and each phase of the first call
as a multiple of the ``command`` run's first call.

Examples::

    python benchmarks/fusion_helper.py                      # the record of benchmarks/RESULTS.md
    python benchmarks/fusion_helper.py --sizes 1000 --rounds 1 --repeats 2
"""

from __future__ import annotations

import argparse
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
from jaxforce.fusion import MULTI_OUTPUT_FUSION, OFF_SWITCH  # noqa: E402

SCHEMA = 1
OUT = HERE / "results" / "fusion" / "fusion_helper.json"
CONFIGS = {
    "command": {"XLA_FLAGS": MULTI_OUTPUT_FUSION},
    "library": {},
    "default": {OFF_SWITCH: "0"},
}
REFERENCE = "command"
# The target: the library's rate at least 0.9x the command's, its first call no longer.
MIN_RATE_RATIO, MAX_FIRST_CALL_RATIO = 0.9, 1.0


def measure(spec: dict) -> dict:
    """Returns the first call, steady times, CPU seconds and result bits of ``jaxforce.tune``."""
    import resource
    import warnings

    import jax

    jax.config.update("jax_num_cpu_devices", spec["devices"])
    import numpy as np

    import jaxforce
    from jaxforce import fusion

    task = jaxforce.Task(duration=spec["steps"] * 1e-3)
    key = jax.random.key(0)
    events: dict = {}  # JAX's trace, lower and compile seconds, summed per event

    def listen(event: str, duration: float, **_) -> None:
        events[event] = events.get(event, 0.0) + duration

    jax.monitoring.register_event_duration_secs_listener(listen)
    n, iters = spec["n"], 1

    def tune():
        return jax.block_until_ready(jaxforce.tune(task, key, n, iters))

    def cpu() -> float:  # this process's and its finished children's (the helper's) CPU seconds
        children = resource.getrusage(resource.RUSAGE_CHILDREN)
        return time.process_time() + children.ru_utime + children.ru_stime

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        c0, t0 = cpu(), time.perf_counter()
        r = tune()
        first, first_cpu = time.perf_counter() - t0, cpu() - c0
    first_events = {k.rsplit("/", 1)[-1]: v for k, v in events.items()}  # the first call's
    helper = fusion.timings()
    times, steady_cpu = harness.timed_calls(tune, spec["repeats"], cpu)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    median = statistics.median(times)
    steps = n * (iters + 1) * spec["steps"]
    return {
        "first_call_s": first,
        "first_call_cpu_s": first_cpu,
        "times_s": times,
        "median_rate": steps / median,
        "rate_per_cpu_s": steps * len(times) / steady_cpu,
        "cpu_s": time.process_time(),
        "children_cpu_s": children.ru_utime + children.ru_stime,
        "fitness": float(r.fitness),
        "bits": np.asarray(r.fitness).tobytes().hex() + np.asarray(r.params).tobytes().hex(),
        "warnings": [str(w.message) for w in caught],
        "devices": len(jax.devices()),
        "first_call_phases_s": phases(first, first_events, helper),
    }


PHASES = ("trace_lower", "compile", "helper", "load", "rest")


def phases(first: float, events: dict, helper: list[dict]) -> dict:
    """Returns the first call's seconds by phase (``PHASES``): ``trace_lower`` and ``compile`` from
    JAX's events (``jaxpr_trace_duration`` + ``jaxpr_to_mlir_module_duration``,
    ``backend_compile_duration``), or, when the helper compiled (``helper``: its program's
    ``jaxforce.fusion.timings()``), the export and the helper's compile; ``helper`` the helper's
    other steps on the call's path (the part of its start-up that outlasted the export, lowering
    again, serialising, the round trip: the wait less the compile); ``load`` the executable's load;
    ``rest`` whatever else the call took (its run, ``tune``'s Python)."""
    if helper:
        h = helper[-1]
        out = {
            "trace_lower": h["export"],
            "compile": h["helper_compile"],
            "helper": h["wait"] - h["helper_compile"],
            "load": h["load"],
        }
    else:
        trace = events.get("jaxpr_trace_duration", 0.0) + events.get("jaxpr_to_mlir_module_duration", 0.0)
        compile_ = events.get("backend_compile_duration", 0.0)
        out = {"trace_lower": trace, "compile": compile_, "helper": 0.0, "load": 0.0}
    return dict(out, rest=first - sum(out.values()))


def _run(config: str, spec: dict, args) -> dict:
    env = harness.clean_env(None)  # XLA_FLAGS and the compilation cache removed
    env.pop(OFF_SWITCH, None)
    env.update(CONFIGS[config])
    load = list(os.getloadavg())
    script = Path(__file__).resolve()
    row = harness.run_worker(script, spec, env, args.timeout, {"config": config, **spec})
    return dict(row, loadavg_start=load, loadavg_end=list(os.getloadavg()))


def order(round_: int) -> list[str]:
    """Returns the configurations in the order of round ``round_`` (rotated by one each round)."""
    names = list(CONFIGS)
    k = round_ % len(names)
    return names[k:] + names[:k]


def summary(record: dict) -> list[dict]:
    """Returns per (size, configuration) the medians over the rounds and the ratios to the
    ``REFERENCE`` run of the same round and size (first call and rate), with their range."""
    runs = [r for r in record["runs"] if r["ok"]]
    rows = []
    for n in record["sizes"]:
        ref = {r["round"]: r for r in runs if r["n"] == n and r["config"] == REFERENCE}
        for config in CONFIGS:
            mine = [r for r in runs if r["n"] == n and r["config"] == config and r["round"] in ref]
            if not mine:
                continue
            rate = [r["median_rate"] / ref[r["round"]]["median_rate"] for r in mine]
            first = [r["first_call_s"] / ref[r["round"]]["first_call_s"] for r in mine]
            rows.append(
                {
                    "n": n,
                    "config": config,
                    "runs": len(mine),
                    "first_call_s": statistics.median(r["first_call_s"] for r in mine),
                    "median_rate": statistics.median(r["median_rate"] for r in mine),
                    "rate_ratio": (statistics.median(rate), min(rate), max(rate)),
                    "first_call_ratio": (statistics.median(first), min(first), max(first)),
                    "cpu_s": statistics.median(r["cpu_s"] + r["children_cpu_s"] for r in mine),
                    "first_call_cpu_s": _median(mine, "first_call_cpu_s"),
                    "rate_per_cpu_s": _median(mine, "rate_per_cpu_s"),
                    "rate_per_cpu_ratio": _median(
                        [{"x": _ratio(r, ref[r["round"]], "rate_per_cpu_s")} for r in mine], "x"
                    ),
                    "first_call_cpu_ratio": _median(
                        [{"x": _ratio(r, ref[r["round"]], "first_call_cpu_s")} for r in mine], "x"
                    ),
                    "same_bits": all(r["bits"] == ref[r["round"]]["bits"] for r in mine),
                    "phases_ratio": _phases_ratio(mine, ref),
                    "warnings": sorted({w for r in mine for w in r["warnings"]}),
                }
            )
    return rows


def _phases_ratio(runs: list[dict], ref: dict) -> dict | None:
    """Returns per phase (``PHASES``) the median over ``runs`` of its seconds as a multiple of the
    first call of the ``REFERENCE`` run of the same round (``ref``: round -> run); None when a run
    lacks them (an older record)."""
    if any(r.get("first_call_phases_s") is None for r in runs):
        return None
    return {
        k: statistics.median(r["first_call_phases_s"][k] / ref[r["round"]]["first_call_s"] for r in runs)
        for k in PHASES
    }


def _ratio(run: dict, ref: dict, field: str) -> float | None:
    """Returns ``run[field] / ref[field]``, None when either lacks it (an older record)."""
    if run.get(field) is None or ref.get(field) is None:
        return None
    return run[field] / ref[field]


def _median(runs: list[dict], field: str) -> float | None:
    """Returns the median of ``field`` over ``runs``, None when a run lacks it (an older record)."""
    values = [r.get(field) for r in runs]
    return None if None in values else statistics.median(values)


def _fmt(x: float | None, spec: str, unit: str = "") -> str:
    return "–" if x is None else format(x, spec) + unit


def meets_target(record: dict) -> dict[int, bool]:
    """Returns per size whether the ``library`` rows meet the target (median ratios)."""
    out = {}
    for row in summary(record):
        if row["config"] == "library":
            out[row["n"]] = (
                row["rate_ratio"][0] >= MIN_RATE_RATIO and row["first_call_ratio"][0] <= MAX_FIRST_CALL_RATIO
            )
    return out


def markdown(record: dict, current: bool = True) -> str:
    """Returns the Markdown table of a record (``summary``), with one line saying how it ran. A
    record that is not ``current`` (``harness.current``) gives no seconds or rates, only the
    ratios to the ``command`` run of the same round and the bits."""
    loads = [r["loadavg_start"][0] for r in record["runs"]]
    what = (
        f"`jaxforce.tune(task, key, n, 1)` on the paper's "
        f"task over {record['steps']} steps, float32, {record['devices']} devices, "
        f"{record['repeats']} steady calls per run, {len({r['round'] for r in record['runs']})} rounds; "
        "1-minute load average "
        f"{min(loads):.1f} to {max(loads):.1f} at the runs' starts. Ratios against the `command` run "
        "of the same round."
    )
    lines = [harness.heading(record, what), ""]
    if not current:
        lines += [harness.stale_note(record), ""]
    first, rate, cpu = (
        ("| first call s (median) ", "| particle-steps/s (median) ", " CPU s |") if current else ("", "", "")
    )
    lines += [
        f"| particles | configuration {first}| first call vs command: median | lowest | highest "
        f"{rate}| rate vs command: median | lowest | highest |{cpu} first call CPU s vs command "
        "| particle-steps per CPU s vs command | same bits |",
        "|---:|---|"
        + ("---:|" if current else "")
        + "---:|---:|---:|"
        + ("---:|" if current else "")
        + "---:|---:|---:|"
        + ("---:|" if current else "")
        + "---:|---:|---|",
    ]
    rows = summary(record)
    for r in rows:
        f, q = r["first_call_ratio"], r["rate_ratio"]
        a = f"{r['first_call_s']:.1f} | " if current else ""
        b = f"{r['median_rate']:,.0f} | " if current else ""
        c = f" {r['cpu_s']:.1f} |" if current else ""
        lines.append(
            f"| {r['n']:,} | {r['config']} | {a}{f[0]:.2f}x | {f[1]:.2f}x | "
            f"{f[2]:.2f}x | {b}{q[0]:.2f}x | {q[1]:.2f}x | {q[2]:.2f}x |{c} "
            f"{_fmt(r['first_call_cpu_ratio'], '.2f', 'x')} | {_fmt(r['rate_per_cpu_ratio'], '.2f', 'x')} | "
            f"{'yes' if r['same_bits'] else 'no'} |"
        )
    phased = [r for r in rows if r["phases_ratio"] is not None]
    if phased:
        lines += [
            "",
            "Where the first call goes, each phase as a multiple of the `command` run's first call of the "
            "same round (medians over the rounds, so a row's phases need not add up to its first call "
            "exactly): trace and lower (with the helper: the export, while the helper starts), compile, "
            "the helper's other steps on the call's path (the part of its start that outlasts the export, "
            "lowering again, serialising, the round trip), the executable's load, and the rest (the run, "
            "`tune`'s Python).",
            "",
            "| particles | configuration | trace and lower | compile | helper's other steps | load | rest "
            "| sum |",
            "|---:|---|---:|---:|---:|---:|---:|---:|",
        ]
        for r in phased:
            ph = r["phases_ratio"]
            cells = " | ".join(f"{ph[k]:.2f}x" for k in PHASES)
            lines.append(f"| {r['n']:,} | {r['config']} | {cells} | {sum(ph.values()):.2f}x |")
    return "\n".join(lines) + "\n"


def readme_block(record: dict) -> str:
    """Returns the README's sentence of a record: per size, the ``library`` and ``default`` runs'
    rate and first call as multiples of the ``command``'s (medians of the rounds; the library's
    rate with its lowest and highest round)."""
    rows = {(r["n"], r["config"]): r for r in summary(record)}
    parts = []
    for n in record["sizes"]:
        lib, dflt = rows.get((n, "library")), rows.get((n, "default"))
        if lib is None or dflt is None:
            continue
        cpu = ""
        if lib["rate_per_cpu_ratio"] is not None and lib["first_call_cpu_ratio"] is not None:
            cpu = (
                f", {lib['rate_per_cpu_ratio']:.2f}x and {lib['first_call_cpu_ratio']:.2f}x counted in "
                "CPU seconds"
            )
        steps = ""
        if lib["phases_ratio"] is not None:
            ph = lib["phases_ratio"]
            steps = f" (the helper's own steps and the load: {ph['helper'] + ph['load']:.2f}x)"
        parts.append(
            f"at {n:,} particles a plain import ran the swarm at {lib['rate_ratio'][0]:.2f}x the "
            f"command's rate ({lib['rate_ratio'][1]:.2f}x to {lib['rate_ratio'][2]:.2f}x over the rounds) "
            f"with a first call of {lib['first_call_ratio'][0]:.2f}x the command's{steps}{cpu} "
            f"(XLA's default fusion: {dflt['rate_ratio'][0]:.2f}x and {dflt['first_call_ratio'][0]:.2f}x)"
        )
    return (
        "In the record of `benchmarks/fusion_helper.py` (medians of its rounds), " + "; ".join(parts) + ".\n"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10_000])
    ap.add_argument("--steps", type=int, default=500)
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
    if harness.below_one(args, ("steps", "repeats", "rounds", "devices"), "fusion_helper"):
        return 2
    if min(args.sizes) < 1:
        print(f"fusion_helper: --sizes must be >= 1, got {args.sizes}", file=sys.stderr)
        return 2
    record = harness.new_record(
        "fusion_helper.py",
        argv,
        SCHEMA,
        sizes=args.sizes,
        steps=args.steps,
        repeats=args.repeats,
        rounds=args.rounds,
        devices=args.devices,
        runs=[],
    )
    for round_ in range(args.rounds):
        for n in args.sizes:
            for config in order(round_):
                spec = {"n": n, "steps": args.steps, "repeats": args.repeats, "devices": args.devices}
                row = _run(config, spec, args)
                row["round"] = round_
                record["runs"].append(row)
                done = (
                    f"first {row['first_call_s']:.1f} s, {row['median_rate']:,.0f} particle-steps/s"
                    if row["ok"]
                    else f"failed: {row['error']}"
                )
                print(f"round {round_} n={n} {config:8s} {done}", flush=True)
                # the record so far, so that a session cut short keeps the rounds it finished
                Path(args.out).parent.mkdir(parents=True, exist_ok=True)
                Path(args.out).write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
    harness.write_record(record, args.out, markdown(record))
    return 0


if __name__ == "__main__":
    sys.exit(main())
