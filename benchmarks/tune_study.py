"""How reliably ``jaxforce.tune`` finds the optimum, per swarm shape and refinement, at what cost.

For every configuration (swarm size × iterations, refinement steps) the study tunes the paper's
task (T = 2 s, float32) at every stiffness of ``--k-envs`` for the seeds ``0 .. --seeds − 1``
(``jax.random.key(seed)``, what a user passes), all in one jitted call (``jax.vmap`` over seeds
of ``tune_sweep``), and compares each tuned ISE with the best known ISE of that stiffness
(``tests/data/best_ise.json``, made by ``tests/data/make_best_ise.py`` with a far larger
budget). It also times one warm ``tune`` call (k_env = 5000 N/m, seed 0; compiled first, then
the median of ``--repeats`` calls), interleaved with the 10 × 15 configuration of the paper so
that both see the same load on a shared machine.

Results merge into ``--out`` (default ``benchmarks/results/tuners/tune_study.json``), keyed by
configuration, so configurations can be run one at a time. ``markdown(record)`` renders the
table of ``benchmarks/RESULTS.md`` (``python benchmarks/render_docs.py``).

    nice -n 19 python benchmarks/tune_study.py --configs paper-size p40x15 --k-envs 5000 10000
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=false")

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import numpy as np  # noqa: E402

import jaxforce as jf  # noqa: E402
from benchmarks import harness  # noqa: E402
from jaxforce.experiments import provenance  # noqa: E402
from jaxforce.experiments.store import write_atomic  # noqa: E402

BEST_JSON = ROOT / "tests" / "data" / "best_ise.json"
OUT = ROOT / "benchmarks" / "results" / "tuners" / "tune_study.json"
TOLERANCE = 0.01  # "found the optimum": ISE within 1 % of the best known
CONFIGS: dict[str, dict] = {
    "paper-size": dict(n_particles=10, iters=15, refine_steps=0),
    "p20x15": dict(n_particles=20, iters=15, refine_steps=0),
    "p40x15": dict(n_particles=40, iters=15, refine_steps=0),
    "p80x10": dict(n_particles=80, iters=10, refine_steps=0),
    "p160x6": dict(n_particles=160, iters=6, refine_steps=0),
    "p10x15+r20": dict(n_particles=10, iters=15, refine_steps=20),
    "4x10x15": dict(n_particles=10, iters=15, refine_steps=0, restarts=4),
    "4x10x10+r10": dict(n_particles=10, iters=10, refine_steps=10, restarts=4),
    "p20x10+r20": dict(n_particles=20, iters=10, refine_steps=20),
    "p40x10+r10": dict(n_particles=40, iters=10, refine_steps=10),
}
BASELINE = "paper-size"
K_ENVS = (250.0, 500.0, 1000.0, 2000.0, 5000.0, 10000.0)


def best_known(path: Path = BEST_JSON) -> dict[float, float]:
    """Returns {k_env: best known ISE} from the reference file."""
    rec = json.loads(path.read_text(encoding="utf-8"))
    return dict(zip(map(float, rec["k_env"]), map(float, rec["best_ise"])))


def _options(config: dict) -> tuple[int, int, dict]:
    c = dict(config)
    return c.pop("n_particles"), c.pop("iters"), c


def accuracy(config: dict, k_envs: list[float], seeds: int) -> dict:
    """Returns the tuned ISE per (k_env, seed) of ``config``, and the wall time of the batch."""
    n, iters, options = _options(config)
    task = jf.Task()
    keys = jax.vmap(jax.random.key)(np.arange(seeds))
    grid = jax.jit(lambda ks: jax.vmap(lambda key: jf.tune_sweep(task, k_envs, key, n, iters, **options))(ks))
    t0 = time.perf_counter()
    out = grid(keys)
    ise = np.asarray(out.fitness)  # (seeds, k)
    return {
        "ise": {f"{k:g}": ise[:, i].tolist() for i, k in enumerate(k_envs)},
        "batch_s": time.perf_counter() - t0,
    }


def warm_times(names: list[str], repeats: int, k_env: float = 5000.0) -> dict[str, list[float]]:
    """Returns {name: wall times of warm ``tune`` calls}, each configuration compiled first and the
    calls interleaved round-robin so that all see the same machine load."""
    task = jf.Task(k_env=k_env)
    key = jax.random.key(0)
    calls = {}
    for name in names:
        n, iters, options = _options(CONFIGS[name])

        def call(n=n, iters=iters, options=options):
            return jax.block_until_ready(jf.tune(task, key, n, iters, **options).fitness)

        call()  # compile + first run
        calls[name] = call
    times: dict[str, list[float]] = {name: [] for name in names}
    for _ in range(repeats):
        for name, call in calls.items():
            t0 = time.perf_counter()
            call()
            times[name].append(time.perf_counter() - t0)
    return times


def summary(record: dict, best: dict[float, float]) -> list[dict]:
    """Returns one row per configuration: seeds within ``TOLERANCE`` of the best per k_env, the
    worst and median ratio to the best, and the warm time relative to the baseline."""
    rows = []
    base = record["configs"].get(BASELINE, {}).get("warm_s")
    for name, c in record["configs"].items():
        if "ise" not in c:
            continue
        within, medians, worst = {}, {}, {}
        for k, values in c["ise"].items():
            ratio = np.asarray(values) / best[float(k)]
            within[k] = (int(np.sum(ratio <= 1 + TOLERANCE)), len(values))
            medians[k] = float(np.median(ratio))
            worst[k] = float(np.max(ratio))
        warm = c.get("warm_s")
        rows.append(
            {
                "name": name,
                "config": c["config"],
                "within": within,
                "median_ratio": medians,
                "worst_ratio": worst,
                "warm_s": warm,
                "warm_vs_baseline": warm / base if warm is not None and base else None,
            }
        )
    return rows


def _label(config: dict) -> str:
    text = f"{config['n_particles']} × {config['iters']}"
    if config.get("restarts", 1) > 1:
        text = f"{config['restarts']} restarts of " + text
    return text + (f" + {config['refine_steps']} refine" if config.get("refine_steps") else "")


def timing(record: dict) -> dict:
    """Returns the provenance of the record's warm times (the last timing run; {} if none)."""
    return record.get("timing") or {}


def markdown(record: dict, best: dict[float, float], current: bool = True) -> str:
    """Returns the Markdown table of the study: seeds within 1 % of the best known ISE per k_env,
    and each configuration's warm time; while the timing run is not ``current``
    (``harness.current``) only as a multiple of the paper-size swarm's (one run)."""
    rows = summary(record, best)
    ks = sorted({k for r in rows for k in r["within"]}, key=float)
    head = "| PSO particles × iterations | " + " | ".join(f"{k} N/m" for k in ks)
    head += " | worst ISE / best |" + (" warm s (k = 5000) |" if current else "") + " warm × paper size |"
    t = timing(record)
    what = (
        f"warm `tune` calls timed by `{t.get('command', 'python benchmarks/tune_study.py --no-accuracy')}`."
    )
    lines = [harness.heading({"host": record.get("host", "?"), **t}, what), ""] if t else []
    if not current:
        lines += [
            harness.stale_note(
                {**t, "command": t.get("command") or "python benchmarks/tune_study.py --no-accuracy"}
            ),
            "",
        ]
    lines += [head, "|---|" + "---:|" * (len(ks) + (3 if current else 2))]
    for r in rows:
        cells = [f"{r['within'][k][0]}/{r['within'][k][1]}" if k in r["within"] else "-" for k in ks]
        warm = ("-" if r["warm_s"] is None else f"{r['warm_s']:.1f}") + " | " if current else ""
        rel = "-" if r["warm_vs_baseline"] is None else f"{r['warm_vs_baseline']:.2f}"
        worst = max(r["worst_ratio"].values())
        lines.append(f"| {_label(r['config'])} | " + " | ".join(cells) + f" | {worst:.3f} | {warm}{rel} |")
    return "\n".join(lines) + "\n"


def default_config() -> dict:
    """Returns tune's default swarm, iterations, refinement and restarts (read from its signature)."""
    import inspect

    sig = inspect.signature(jf.tune).parameters
    return {name: sig[name].default for name in ("n_particles", "iters", "refine_steps", "restarts")}


def readme_block(record: dict, best: dict[float, float], current: bool = True) -> str:
    """Returns the README's sentence on tune's reliability: its defaults against the paper's swarm,
    and their warm times (while the timing run is not ``current``, only their ratio)."""
    rows = {r["name"]: r for r in summary(record, best)}
    default = rows[record["default"]]
    base = rows[BASELINE]

    def counts(r):
        return ", ".join(
            f"{r['within'][k][0]}/{r['within'][k][1]} at {k}" for k in sorted(r["within"], key=float)
        )

    seeds = next(iter(default["within"].values()))[1]
    t = timing(record)
    if t:
        where = (
            f"k_env = 5000 N/m, {t['devices']} CPU device(s), XLA_FLAGS {t.get('xla_flags') or 'unset'}, "
            f"load average {t['loadavg_start'][0]} on {t['cpu_count']} cores; record {provenance.describe(t)}"
        )
    else:
        where = "k_env = 5000 N/m; the timing run's record names no commit"
    if current:
        ratio = default["warm_vs_baseline"]
        times = f"{default['warm_s']:.2f} s against {base['warm_s']:.2f} s (×{ratio:.2f}; {where})"
    else:
        times = (
            f"×{default['warm_vs_baseline']:.2f} the time of the paper-size one ({where}; its absolute "
            "times are left out: `jaxforce/` has changed since)"
        )
    return (
        f"With its defaults ({_label(default['config'])}), `tune` lands within "
        f"{record['tolerance'] * 100:g} % of the best known ISE for {counts(default)} N/m "
        f"(seeds 0–{seeds - 1}; worst {max(default['worst_ratio'].values()):.3f} × the best), "
        f"against {counts(base)} N/m for the "
        f"paper's 10 × 15 swarm (worst {max(base['worst_ratio'].values()):.2f} ×). One warm call takes "
        f"{times}.\n"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    ap.add_argument(
        "--k-envs", nargs="+", type=float, default=[250.0, 500.0, 1000.0, 2000.0, 5000.0, 10000.0]
    )
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=2, help="warm tune calls timed per configuration")
    ap.add_argument("--no-accuracy", action="store_true")
    ap.add_argument("--no-timing", action="store_true")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    record = json.loads(args.out.read_text()) if args.out.exists() else {"configs": {}}
    record.setdefault("configs", {})
    record["best_known"] = str(BEST_JSON.relative_to(ROOT))
    record["jax"] = jax.__version__
    record["tolerance"] = TOLERANCE
    defaults = default_config()
    record["default"] = next((n for n, c in CONFIGS.items() if {"restarts": 1, **c} == defaults), None)
    # each configuration's accuracy is a unit of work that an interrupted run resumes from
    with harness.cases(args.out, "tune_study.py", sys.argv[1:] if argv is None else list(argv)) as unit:
        for name in args.configs:
            entry = record["configs"].setdefault(name, {})
            entry["config"] = CONFIGS[name]
            if not args.no_accuracy:
                t0 = time.perf_counter()

                def measure(name: str = name) -> dict:
                    return {**accuracy(CONFIGS[name], args.k_envs, args.seeds), "load": list(os.getloadavg())}

                acc = unit(f"accuracy-{name}", measure)
                entry.setdefault("ise", {}).update(acc["ise"])
                entry["accuracy_load"] = acc["load"]
                print(f"{name}: {time.perf_counter() - t0:.0f} s {acc['ise']}", file=sys.stderr, flush=True)
                write_atomic(args.out, json.dumps(record, indent=1) + "\n")
        if not args.no_timing:
            names = list(dict.fromkeys([BASELINE, *args.configs]))
            load0 = list(os.getloadavg())
            stamp = harness.new_record("tune_study.py", list(argv if argv is not None else sys.argv[1:]))
            times = warm_times(names, args.repeats)
            stamp.update(devices=jax.device_count(), xla_flags=os.environ.get("XLA_FLAGS"))
            stamp["loadavg_end"] = harness.loadavg()
            stamp["cpu_count"] = stamp["machine"]["cpu_count"]
            record["timing"] = stamp
            record["host"] = stamp["host"]
            for e in record["configs"].values():  # warm times of one run only: ratios within it
                for k in ("warm_s", "warm_times_s", "timing_load"):
                    e.pop(k, None)
            for name, ts in times.items():
                e = record["configs"].setdefault(name, {"config": CONFIGS[name]})
                e["warm_s"] = statistics.median(ts)
                e["warm_times_s"] = ts
                e["timing_load"] = [load0, list(os.getloadavg())]
            print({n: statistics.median(t) for n, t in times.items()}, file=sys.stderr, flush=True)
        write_atomic(args.out, json.dumps(record, indent=1) + "\n")
    if BEST_JSON.exists():
        print(markdown(record, best_known()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
