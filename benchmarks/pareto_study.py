"""The ISE vs peak-force Pareto front at 5000 N/m with the approach speed in the space, its
hypervolume against a dense reference front, and where the objective study's answers lie.

Space: m, b, k in [0.1, 1000] (log) and ``ramp_slope`` in [0.8, 2] m/s (linear), on
``jf.Task(k_env=5000, duration=1.0)`` (the objective study's task at half its horizon: contact at
~0.13 s, the impact and the settling inside it, for half the cost). Two records:

- the reference (``--reference``): one long ``jf.pareto_front`` run (many weights, large swarms,
  a large probe), its non-dominated points, written once to
  ``benchmarks/results/pareto/reference_front.json``;
- the study: ``jf.pareto_front`` with its defaults for ``--seeds`` seeds, each front's
  hypervolume over the reference's (the same reference point: the reference front's nadir plus
  10 % of its range), and the objective study's min-ISE and overshoot-penalised gains
  (``docs/results/objectives.json``, at the task's ramp_slope 0.8 m/s) evaluated on the same
  task; written to ``benchmarks/results/pareto/pareto.json`` with the figure ``pareto.png``.

Each front is a case of ``harness.cases``: an interrupted run resumes. The table of
``benchmarks/RESULTS.md`` (``<!-- pareto:table -->``) is rendered from the records by
``python benchmarks/render_docs.py``.

    nice -n 19 python benchmarks/pareto_study.py --reference    # once (tens of minutes on 2 cores)
    nice -n 19 python benchmarks/pareto_study.py                # the study (minutes)
    python benchmarks/pareto_study.py --tiny --out /tmp/pareto  # a smoke test (the test)
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=false")

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from benchmarks import harness  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "pareto"
REFERENCE_NAME, STUDY_NAME, FIGURE_NAME = "reference_front.json", "pareto.json", "pareto.png"
OBJECTIVES_JSON = ROOT / "docs" / "results" / "objectives.json"
OBJECTIVES = ("ise", "peak_force")
K_ENV = 5000.0
# m/s. The force error counts from contact, so a slower approach scores a shorter error window
# and a lower impact: both objectives favour the slowest approach allowed. The lower bound is the
# task's own approach speed (the objective study's): the front then asks what a faster approach
# (a shorter cycle) and other gains cost in ISE and peak force, from the objective study's speed up.
RAMP = (0.8, 2.0)
TINY_RAMP = (0.5, 2.0)  # T = 0.4 s: above 0.25 m/s
REFERENCE = {"n_weights": 48, "n_particles": 24, "iters": 20, "n_probe": 1024}
TINY_REFERENCE = {"n_weights": 4, "n_particles": 4, "iters": 3, "n_probe": 16}
TINY_FRONT = {"n_weights": 3, "n_particles": 4, "iters": 2, "n_probe": 8}


def space(duration: float):
    """Returns the study's space: m, b, k (log) and ramp_slope (linear; ``TINY_RAMP`` at a short horizon)."""
    import jaxforce as jf

    ramp = RAMP if duration >= 1.0 else TINY_RAMP
    return jf.Space(m=(0.1, 1000.0), b=(0.1, 1000.0), k=(0.1, 1000.0), ramp_slope=(*ramp, "linear"))


def task(duration: float):
    import jaxforce as jf

    return jf.Task(k_env=K_ENV, duration=duration)


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def front(seed: int, sizes: dict, duration: float) -> dict:
    """Returns one front (points, values, evaluations, wall and CPU seconds) as JSON."""
    import jax

    import jaxforce as jf

    t0, c0 = time.perf_counter(), cpu_s()
    f = jf.pareto_front(task(duration), jax.random.key(seed), OBJECTIVES, space=space(duration), **sizes)
    return {
        "seed": seed,
        "sizes": sizes,
        "points": f.points.tolist(),
        "values": {n: v.tolist() for n, v in f.values.items()},
        "ideal": f.ideal.tolist(),
        "scale": f.scale.tolist(),
        "evaluations": f.evaluations,
        "wall_s": round(time.perf_counter() - t0, 1),
        "cpu_s": round(cpu_s() - c0, 1),
    }


def hv_reference(points: np.ndarray) -> list[float]:
    """Returns the hypervolume reference point: the front's nadir plus 10 % of its range (of the
    nadir itself where the front is one point)."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    span = np.where(hi > lo, hi - lo, np.abs(hi))
    return (hi + 0.1 * span).tolist()


def reference_run(out: Path, argv: list[str], tiny: bool, duration: float) -> dict:
    sizes = TINY_REFERENCE if tiny else REFERENCE
    record = harness.new_record(
        "pareto_study.py", argv, k_env=K_ENV, duration=duration, objectives=list(OBJECTIVES), tiny=tiny
    )
    path = out / REFERENCE_NAME
    with harness.cases(path, "pareto_study.py", argv) as case:
        run = case("reference", lambda: front(1000, sizes, duration))
    record.update(front=run, hv_reference=hv_reference(np.asarray(run["points"])))
    harness.write_record(record, path, f"reference front: {len(run['points'])} points")
    return record


def single_objective_answers(duration: float) -> list[dict]:
    """Returns the objective study's gains at 5000 N/m evaluated on this study's task."""
    from jaxforce import pareto

    study = json.loads(OBJECTIVES_JSON.read_text(encoding="utf-8"))
    row = next(r for r in study["rows"] if r["k_env"] == K_ENV)
    sp = space(duration)
    out = []
    t = task(duration)
    for name, label in (("ise", "min ISE"), ("penalised", f"min {study['objective']}")):
        m, b, k = row[name]["params"]
        x = [m, b, k, float(t.ramp_slope)]
        f = pareto.evaluate(t, np.asarray(x), OBJECTIVES, sp)
        out.append({"name": name, "label": label, "values": dict(zip(sp.names, x)), "point": f.tolist()})
    return out


def study_run(out: Path, argv: list[str], seeds: int, tiny: bool, duration: float) -> dict:
    import jaxforce as jf

    ref = json.loads((out / REFERENCE_NAME).read_text(encoding="utf-8"))
    if ref.get("duration") != duration:
        raise SystemExit(f"the reference front in {out} has T = {ref.get('duration')} s, not {duration} s")
    sizes = TINY_FRONT if tiny else {}
    record = harness.new_record(
        "pareto_study.py", argv, k_env=K_ENV, duration=duration, objectives=list(OBJECTIVES), tiny=tiny
    )
    path = out / STUDY_NAME
    with harness.cases(path, "pareto_study.py", argv) as case:
        fronts = [case(f"front-{s}", lambda s=s: front(s, sizes, duration)) for s in range(seeds)]
    r_point = ref["hv_reference"]
    hv_ref = jf.hypervolume(ref["front"]["points"], r_point)
    for f in fronts:
        f["hypervolume"] = jf.hypervolume(f["points"], r_point)
        f["hv_ratio"] = f["hypervolume"] / hv_ref
    answers = single_objective_answers(duration)
    ref_pts = np.asarray(ref["front"]["points"])
    for a in answers:
        p = np.asarray(a["point"])
        # the reference front's lowest ISE at a peak force no higher than this answer's
        ok = ref_pts[ref_pts[:, 1] <= p[1]]
        a["front_ise_at_its_peak"] = float(ok[:, 0].min()) if len(ok) else None
        a["dominated"] = bool(np.any(np.all(ref_pts <= p, axis=1) & np.any(ref_pts < p, axis=1)))
    record.update(
        reference=str((out / REFERENCE_NAME).relative_to(ROOT)) if out.is_relative_to(ROOT) else str(out),
        reference_command=ref["command"],
        hv_reference_point=r_point,
        hv_reference_front=hv_ref,
        fronts=fronts,
        answers=answers,
    )
    harness.write_record(record, path, markdown(record, ref))
    figure(record, ref, out / FIGURE_NAME)
    return record


def markdown(record: dict, ref: dict) -> str:
    """Returns RESULTS.md's table: each seed's front size, evaluations and hypervolume ratio, and
    the objective study's answers against the reference front."""
    ratios = [f["hv_ratio"] for f in record["fronts"]]
    lines = [
        harness.heading(record, "ISE vs peak force at 5000 N/m, space (m, b, k, ramp_slope)"),
        "",
        "| front | points | closed loops | hypervolume / reference's |",
        "|---|---:|---:|---:|",
    ]
    for f in record["fronts"]:
        n = len(f["points"])
        lines.append(f"| `pareto_front` seed {f['seed']} | {n} | {f['evaluations']} | {f['hv_ratio']:.4f} |")
    rf = ref["front"]
    lines.append(f"| reference (`{ref['command']}`) | {len(rf['points'])} | {rf['evaluations']} | 1 |")
    lines.append("")
    lines.append(
        f"Median hypervolume ratio {np.median(ratios):.4f} (min {min(ratios):.4f}) over "
        f"{len(ratios)} seeds; reference point (ISE, peak) = "
        f"({record['hv_reference_point'][0]:.4g} N² s, {record['hv_reference_point'][1]:.4g} N)."
    )
    lines.append("")
    lines.append(
        "| single-objective answer (objective study) | m, b, k, ramp_slope | ISE (N² s) | peak (N) "
        "| front's best ISE at ≤ that peak | dominated |"
    )
    lines.append("|---|---|---:|---:|---:|---|")
    for a in record["answers"]:
        v = ", ".join(f"{x:.3g}" for x in a["values"].values())
        best = "-" if a["front_ise_at_its_peak"] is None else f"{a['front_ise_at_its_peak']:.4g}"
        lines.append(
            f"| {a['label']} | {v} | {a['point'][0]:.4g} | {a['point'][1]:.4g} | {best} "
            f"| {'yes' if a['dominated'] else 'no'} |"
        )
    return "\n".join(lines) + "\n"


def figure(record: dict, ref: dict, path: Path) -> Path:
    """Writes the front figure: the reference front, seed 0's front and the single-objective answers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.8))
    rp = np.asarray(ref["front"]["points"])
    slope = np.asarray(ref["front"]["values"]["ramp_slope"])
    sc = ax.scatter(
        rp[:, 1], rp[:, 0], c=slope, s=14, cmap="viridis", label=f"reference front ({len(rp)} points)"
    )
    fig.colorbar(sc, ax=ax, label="ramp_slope (m/s)")
    f0 = np.asarray(record["fronts"][0]["points"])
    label = f"pareto_front defaults, seed 0 ({record['fronts'][0]['evaluations']} runs)"
    ax.plot(f0[:, 1], f0[:, 0], "x-", color="C3", ms=6, lw=0.8, label=label)
    for a, marker in zip(record["answers"], ("s", "^")):
        p = a["point"]
        ax.plot(p[1], p[0], marker, ms=9, mfc="none", mew=1.5, label=f"{a['label']} (ramp 0.8 m/s)")
    ax.set(
        xlabel="peak contact force (N)",
        ylabel="ISE (N² s)",
        yscale="log",
        title=f"k_env = {record['k_env']:g} N/m, T = {record['duration']:g} s: space m, b, k, ramp_slope",
    )
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reference", action="store_true", help="compute the reference front (once)")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--duration", type=float, default=1.0, help="horizon T, s")
    ap.add_argument("--tiny", action="store_true", help="tiny swarms, T = 0.4 s, 2 seeds: a smoke test")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    if args.seeds < 1:
        print("pareto_study: --seeds must be >= 1", file=sys.stderr)
        return 2
    if args.tiny:
        args.duration, args.seeds = 0.4, 2
    if args.reference:
        reference_run(args.out, argv, args.tiny, args.duration)
    else:
        if not (args.out / REFERENCE_NAME).exists():
            print(
                f"pareto_study: no reference front in {args.out}: run with --reference first", file=sys.stderr
            )
            return 2
        study_run(args.out, argv, args.seeds, args.tiny, args.duration)
    return 0


if __name__ == "__main__":
    sys.exit(main())
