"""Sliding under force control: the paper's tuned gains against gains re-tuned for sliding, on a
plane with and without friction, round a pipe, across a ball and inside a bowl.

Every case is the paper's task (the PUMA 560 from its default start, f_d = 30 N, k_env = 500
N/m, the approach ramp at 0.8 m/s) with another part under the tool and a path on it: after the
approach and ``SETTLE`` s of settling (7.5 time constants of the force reference, so that the
sliding figures measure the sliding, not the reference's rise) the reference slides
``PATH_LENGTH`` m along the surface at ``SPEED`` m/s (trapezoidal profile, ``ACCEL`` m/s²) and
then holds at the end. All parts touch the paper's wall plane x = 0.6 m at the point in front
of the start (``CONTACT``), so the approach is the paper's in every case and only the geometry,
the friction and the motion differ:

- ``plane`` / ``plane_friction``: the paper's wall (``Plane``), a straight line in +y, µ = 0 and
  µ = 0.3;
- ``plane_up``: the same wall, a straight line upwards (+z), µ = 0.3: the pipe's direction of
  travel without its curvature (the PUMA moves its tool up with the shoulder and elbow, whose
  joint gains are a tenth of the base joint's that moves it in y);
- ``cylinder``: a horizontal pipe (axis along y, radius ``R_CYLINDER``), polished round its
  circumference (an arc about its axis, upwards), µ = 0.3;
- ``sphere``: across a ball (radius ``R_SPHERE``, convex: the contact normal turns away from the
  tool), a great-circle arc in +y, µ = 0.3;
- ``bowl``: inside a spherical bowl (``Sphere(inside=True)``, radius ``R_BOWL``, concave), a
  great-circle arc in +y, µ = 0.3.

Friction is regularised Coulomb with slip velocity ``V_SLIP`` (no viscous part); the tool's
orientation is held (the paper's). The controller knows none of it: it sees the normal force.

Two gain sets per case: ``paper``, the reproduction's fixed gains (docs/results/results.json,
the ISE-optimal gains of the press-and-hold task at 500 N/m), and ``retuned``, the standard PSO
on the case itself with objective ``"sliding"`` (``N_PARTICLES`` × ``ITERS``: tune's default
swarm, refinement off, one ``fold_in`` stream of the master seed per case). Each set is
simulated and scored over the sliding phase (phase 2): RMS and max |f_n − f_d|, time above the
force limit and out of contact, RMS tangential path error (``objectives.run_metrics``). The
swarm is tune's default (80 × 10: 880 closed loops of 3 s per case, each swarm one vmapped
call), so the study runs in minutes on two cores.

Writes ``sliding.json``, ``sliding_force.png`` (the normal force along the path) and
``sliding_path.png`` (the 3-D path on the surface); each case is a unit of work kept in
``--out/.jaxforce-units-sliding`` (``store``), so an interrupted run resumes. ``--quick`` is a
smoke-test size (4 particles × 1 iteration, 2 s horizon: the path is cut short). Run as a
script it sets XLA CPU's multi-output fusion (the command's) and classic emitters (the test
suite's; about a quarter of the compile time) unless ``XLA_FLAGS`` already chooses them.

Run from the repository root::

    python -m jaxforce.experiments.sliding --out docs/results
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import jaxforce as jf
from jaxforce import objectives
from jaxforce.experiments import provenance, store
from jaxforce.experiments.config import TUNE_PINNED
from jaxforce.experiments.figures import DPI, LEGEND_SIZE, TITLE_SIZE, WIDE, _finish, figure, params_text

JSON_NAME, FORCE_FIGURE, PATH_FIGURE = "sliding.json", "sliding_force.png", "sliding_path.png"
UNITS_NAME = f"{store.UNITS}-sliding"
STREAM = 103  # fold_in index of the master seed for this study
CASES = ("plane", "plane_friction", "plane_up", "cylinder", "sphere", "bowl")
CONTACT = (0.6, -0.1501, 0.0)  # m: the paper's wall point in front of the PUMA's default start
NORMAL = (1.0, 0.0, 0.0)  # the paper's wall normal (into the part)
PATH_LENGTH = 0.1  # m, along the surface
SPEED, ACCEL = 0.1, 1.0  # m/s, m/s²
# s after the approach ramp reached its goal: 7.5 time constants of the force reference Gr(s),
# so the sliding figures measure the sliding, not the reference filter's rise (0.06 % of f_d left)
SETTLE = 1.5
MU, V_SLIP = 0.3, 0.005  # Coulomb coefficient; slip velocity of the tanh regularisation, m/s
R_CYLINDER, R_SPHERE, R_BOWL = 0.25, 0.25, 0.3  # m
DURATION = 3.0  # s: 0.125 s approach + 1.5 s settle + 1.1 s path + 0.275 s hold
N_PARTICLES, ITERS = 80, 10  # tune's defaults (benchmarks/tune_study.py: reliable)
QUICK: dict[str, Any] = dict(duration=2.0, n_particles=4, iters=1)
OBJECTIVE = "sliding"
TRACE_EVERY = 10  # steps between the recorded points of the traces
SLIDE_METRICS = (
    "slide_rms_force_error",
    "slide_max_force_error",
    "slide_time_over_limit",
    "slide_time_out_of_contact",
    "slide_rms_path_error",
)
PAPER_RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results" / "results.json"
PAPER_K_ENV = 500.0  # N/m: the stiffness whose fixed gains are "the paper's"

DESCRIPTIONS = {
    "plane": "plane, µ = 0",
    "plane_friction": f"plane, µ = {MU:g}",
    "plane_up": f"plane, upwards, µ = {MU:g}",
    "cylinder": f"round a pipe (R = {R_CYLINDER:g} m), µ = {MU:g}",
    "sphere": f"across a ball (R = {R_SPHERE:g} m), µ = {MU:g}",
    "bowl": f"inside a bowl (R = {R_BOWL:g} m), µ = {MU:g}",
}


def paper_params(path: Path = PAPER_RESULTS) -> list[float]:
    """Returns the reproduction's fixed gains (m, b, k) at 500 N/m, read from its results.json."""
    record = json.loads(path.read_text(encoding="utf-8"))
    for row in record["rows"]:
        if float(row["k_env"]) == PAPER_K_ENV:
            return [float(v) for v in row["fixed"]["params"]]
    raise ValueError(f"{path} has no row at k_env = {PAPER_K_ENV:g} N/m")


def _plus(a: Sequence[float], b: Sequence[float], s: float = 1.0) -> tuple[float, ...]:
    return tuple(float(x + s * y) for x, y in zip(a, b))


def geometry(name: str) -> dict[str, Any]:
    """Returns the case's part and path as plain numbers: {"surface": kind, "inside", "radius",
    "center", "axis" (cylinder), "path": "line" | "arc", "end" (line) or "arc_center",
    "arc_axis", "angle" (arc)}. Arcs turn the contact point about ``arc_axis`` (right hand)."""
    if name in ("plane", "plane_friction"):
        return dict(surface="plane", path="line", end=_plus(CONTACT, (0.0, PATH_LENGTH, 0.0)))
    if name == "plane_up":  # the pipe's direction of travel on the plane: the control for curvature
        return dict(surface="plane", path="line", end=_plus(CONTACT, (0.0, 0.0, PATH_LENGTH)))
    if name == "cylinder":  # axis along y through the point R beyond the contact; the arc goes up
        c = _plus(CONTACT, NORMAL, R_CYLINDER)
        return dict(
            surface="cylinder",
            inside=False,
            radius=R_CYLINDER,
            center=c,
            axis=(0.0, 1.0, 0.0),
            path="arc",
            arc_center=c,
            arc_axis=(0.0, 1.0, 0.0),
            angle=PATH_LENGTH / R_CYLINDER,
        )
    if name == "sphere":  # centre R beyond the contact; about −z the contact moves to +y
        c = _plus(CONTACT, NORMAL, R_SPHERE)
        return dict(
            surface="sphere",
            inside=False,
            radius=R_SPHERE,
            center=c,
            path="arc",
            arc_center=c,
            arc_axis=(0.0, 0.0, -1.0),
            angle=PATH_LENGTH / R_SPHERE,
        )
    if name == "bowl":  # centre R before the contact (the tool is inside); about +z it moves to +y
        c = _plus(CONTACT, NORMAL, -R_BOWL)
        return dict(
            surface="sphere",
            inside=True,
            radius=R_BOWL,
            center=c,
            path="arc",
            arc_center=c,
            arc_axis=(0.0, 0.0, 1.0),
            angle=PATH_LENGTH / R_BOWL,
        )
    raise ValueError(f"case must be one of {CASES}, got {name!r}")


def case_task(name: str, duration: float = DURATION) -> jf.Task:
    """Returns the ``Task`` of one case (the paper's task with the case's part, friction and path)."""
    g = geometry(name)
    surface: Any
    path: Any
    if g["surface"] == "plane":
        surface = jf.Plane(NORMAL, CONTACT[0])
    elif g["surface"] == "cylinder":
        surface = jf.Cylinder(g["center"], g["axis"], g["radius"], inside=g["inside"])
    else:
        surface = jf.Sphere(g["center"], g["radius"], inside=g["inside"])
    if g["path"] == "line":
        path = jf.Line(g["end"], speed=SPEED, accel=ACCEL)
    else:
        path = jf.Arc(g["arc_center"], g["arc_axis"], g["angle"], speed=SPEED, accel=ACCEL)
    mu = 0.0 if name == "plane" else MU  # µ = 0 as a Friction of 0: the same program as µ = 0.3
    return jf.Task(
        surface=surface, friction=jf.Friction(mu, V_SLIP), path=path, settle=SETTLE, duration=duration
    )


_run_metrics = jax.jit(objectives.run_metrics)  # one compiled program per case's structure


def _round(values: Any, digits: int = 6) -> list:
    """Returns the values (any shape) as nested lists of floats with ``digits`` significant digits."""
    a = np.asarray(values, dtype=float)
    return np.vectorize(lambda v: float(f"{v:.{digits}g}"), otypes=[float])(a).tolist()


def evaluate(params: Sequence[float], task: Any) -> dict[str, Any]:
    """Returns one gain set's entry: its params, the sliding metrics and objective, the ISE, the
    mean normal force over the sliding phase and its traces (every ``TRACE_EVERY`` steps)."""
    p = jnp.asarray(params, jnp.result_type(float))
    rm = _run_metrics(p, task)
    traj = jf.simulate(p, task)
    phase = np.asarray(traj.phase)
    f = np.asarray(traj.f, dtype=float)
    sliding = phase == 2
    metrics = {name: float(getattr(rm, name)) for name in SLIDE_METRICS}
    metrics["objective"] = float(objectives.value(rm, objectives.resolve(OBJECTIVE)))
    metrics["ise"] = float(rm.ise)
    metrics["failed"] = bool(rm.failed)
    metrics["slide_mean_force"] = float(f[sliding].mean()) if sliding.any() else math.nan
    every = slice(None, None, TRACE_EVERY)
    return {
        "params": [float(v) for v in np.asarray(params, dtype=float)],
        "metrics": metrics,
        "f_series_spring": float(task.k_env) * float(task.f_desired) / (float(task.k_env) + float(params[2])),
        "f": _round(f[every]),
        "f_t": _round(np.asarray(traj.f_t)[every]),
        "phase": phase[every].astype(int).tolist(),
        "tool": _round(np.asarray(traj.tool)[every]),
        "ref": _round(np.asarray(traj.ref)[every]),
        "t": _round(np.asarray(traj.t)[every]),
    }


def case(name: str, key: Any, duration: float, n_particles: int, iters: int, paper: Sequence[float]) -> dict:
    """Returns one case's record: the task's numbers, the PSO run and both gain sets' entries."""
    task = case_task(name, duration)
    result = jf.tune(task, key, n_particles, iters, **{**TUNE_PINNED, "objective": OBJECTIVE})
    tuned = [float(v) for v in np.asarray(result.params)]
    sets = {"paper": evaluate(paper, task), "retuned": evaluate(tuned, task)}
    t = sets["paper"].pop("t")
    sets["retuned"].pop("t")
    return {
        "description": DESCRIPTIONS[name],
        "geometry": geometry(name),
        "mu": 0.0 if name == "plane" else MU,
        "v_slip": V_SLIP,
        "k_env": float(task.k_env),
        "f_desired": float(task.f_desired),
        "tune": {
            "fitness": float(result.fitness),
            "history_gbest": [float(v) for v in np.asarray(result.swarm.history_gbest)],
        },
        "t": t,
        "sets": sets,
    }


def config_of(
    seed: int = 0, duration: float = DURATION, n_particles: int = N_PARTICLES, iters: int = ITERS
) -> dict[str, Any]:
    """Returns the study's configuration (what its units depend on, with the code: ``store``)."""
    return {
        "study": "sliding",
        "seed": seed,
        "duration": duration,
        "n_particles": n_particles,
        "iters": iters,
        "paper_params": paper_params(),
        "cases": list(CASES),
    }


def run(
    config: dict[str, Any], units: Path | None = None, compute: Callable[..., dict] | None = None
) -> dict:
    """Returns the study's record for ``config`` (``config_of``): every case of ``CASES``, each a unit
    of work (its own key, ``fold_in`` of the study's stream) kept in ``units`` when it finishes
    and loaded from there when an earlier run finished it. ``compute`` (default ``case``)
    computes one case."""
    compute = compute or case
    key = jax.random.fold_in(jax.random.key(config["seed"]), STREAM)
    quick = {k: config[k] for k in QUICK} == QUICK
    command = "python -m jaxforce.experiments.sliding" + (" --quick" if quick else "")
    if config["seed"]:
        command += f" --seed {config['seed']}"
    out: dict = {
        **{k: v for k, v in config.items() if k != "cases"},
        "command": command,
        "objective": OBJECTIVE,
        "speed": SPEED,
        "accel": ACCEL,
        "settle": SETTLE,
        "path_length": PATH_LENGTH,
        "cases": {},
    }
    for i, name in enumerate(config["cases"]):
        found = store.load_unit(units, f"case-{name}") if units is not None else None
        if found is not None:
            out["cases"][name] = found[1]
            continue
        sub = jax.random.fold_in(key, i)
        out["cases"][name] = compute(
            name, sub, config["duration"], config["n_particles"], config["iters"], config["paper_params"]
        )
        if units is not None:
            store.save_unit(units, f"case-{name}", {}, out["cases"][name])
    return out


# ----------------------------------------------------------------------------------------------
# figures and the table


def _arc_length(ref: np.ndarray) -> np.ndarray:
    step = np.linalg.norm(np.diff(ref, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(step)])


def force_figure(record: dict):
    """Returns the figure: the normal force against the distance travelled along the reference
    path, over the sliding phase, for both gain sets of every case."""
    names = list(record["cases"])
    cols = 3
    fig, axes = figure((len(names) + cols - 1) // cols, cols)
    for ax, name in zip(axes.ravel(), names):
        c = record["cases"][name]
        for label, colour, lw in (("paper", "C3", 2.6), ("retuned", "C0", 1.2)):  # paper below
            s = c["sets"][label]
            phase = np.asarray(s["phase"])
            sliding = phase == 2
            ref = np.asarray(s["ref"], dtype=float)
            dist = _arc_length(ref)
            m = s["metrics"]
            ax.plot(
                dist[sliding] * 1e3,
                np.asarray(s["f"], dtype=float)[sliding],
                color=colour,
                lw=lw,
                label=f"{label} {params_text(s['params'])}: RMS {m['slide_rms_force_error']:.3g} N, "
                f"max {m['slide_max_force_error']:.3g} N",
            )
        ax.axhline(c["f_desired"], color="0.4", ls=":", lw=1.0, label=f"f_d = {c['f_desired']:g} N")
        ax.set(xlabel="distance along the path (mm)", ylabel="normal force f_n (N)")
        _finish(ax, c["description"], "lower right")
    for ax in axes.ravel()[len(names) :]:
        ax.set_axis_off()
    fig.suptitle(
        f"Normal force while sliding {record['path_length'] * 1e3:g} mm at {record['speed']:g} m/s "
        "(sliding phase): the paper's gains vs re-tuned",
        fontsize=TITLE_SIZE + 1,
    )
    return fig


def _surface_patch(g: dict, around: np.ndarray, size: float = 0.07, n: int = 8) -> tuple:
    """Returns (X, Y, Z) of a wireframe patch of the case's surface around the point ``around``."""
    u = np.linspace(-size, size, n)
    if g["surface"] == "plane":
        Y, Z = np.meshgrid(around[1] + u, around[2] + u)
        return np.full_like(Y, CONTACT[0]), Y, Z
    c, r = np.asarray(g["center"]), g["radius"]
    if g["surface"] == "cylinder":  # axis along y: angle about it and position along it
        d = around - c
        phi0 = math.atan2(d[2], d[0])
        phi, y = np.meshgrid(phi0 + u / r, around[1] + u)
        return c[0] + r * np.cos(phi), y, c[2] + r * np.sin(phi)
    d = (around - c) / np.linalg.norm(around - c)
    lon0, lat0 = math.atan2(d[1], d[0]), math.asin(np.clip(d[2], -1, 1))
    lon, lat = np.meshgrid(lon0 + u / r, lat0 + u / r)
    return (
        c[0] + r * np.cos(lat) * np.cos(lon),
        c[1] + r * np.cos(lat) * np.sin(lon),
        c[2] + r * np.sin(lat),
    )


def path_figure(record: dict):
    """Returns the figure: per case the surface around the path (wireframe), the reference path on
    it and the tool's path with both gain sets from the start of the sliding on (the tool sits
    inside the part by f_n / k_env), all axes at one scale."""
    from matplotlib.figure import Figure

    names = list(record["cases"])
    cols = 3
    rows = (len(names) + cols - 1) // cols
    fig = Figure(figsize=(WIDE, 4.2 * rows), dpi=DPI, layout="constrained")
    for i, name in enumerate(names):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        c = record["cases"][name]
        ref = np.asarray(c["sets"]["paper"]["ref"], dtype=float)
        ref = ref[np.asarray(c["sets"]["paper"]["phase"]) >= 2]
        mid = ref[len(ref) // 2 :].mean(axis=0) if len(ref) else np.asarray(CONTACT)
        X, Y, Z = _surface_patch(c["geometry"], np.asarray(CONTACT) + (mid - np.asarray(CONTACT)) * 0.5)
        ax.plot_wireframe(X, Y, Z, color="0.75", lw=0.5)
        ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], "k--", lw=1.2, label="reference on the surface")
        shown = [ref, np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)]
        for label, colour, lw in (("paper", "C3", 2.6), ("retuned", "C0", 1.2)):  # paper below
            s = c["sets"][label]
            tool = np.asarray(s["tool"], dtype=float)
            on = np.asarray(s["phase"]) >= 2
            shown.append(tool[on])
            ax.plot(
                tool[on, 0],
                tool[on, 1],
                tool[on, 2],
                color=colour,
                lw=lw,
                label=f"tool, {label}: path error RMS {s['metrics']['slide_rms_path_error'] * 1e3:.3g} mm",
            )
        pts = np.concatenate(shown)
        ax.set_box_aspect(tuple(np.maximum(np.ptp(pts, axis=0), 1e-3)))  # equal scales: true shapes
        ax.view_init(elev=20, azim=-150)  # from the tool's side of the part
        ax.set_xlabel("x (m)", fontsize=LEGEND_SIZE)
        ax.set_ylabel("y (m)", fontsize=LEGEND_SIZE)
        ax.set_zlabel("z (m)", fontsize=LEGEND_SIZE)
        ax.tick_params(labelsize=LEGEND_SIZE - 1)
        ax.set_title(c["description"], fontsize=TITLE_SIZE)
        ax.legend(fontsize=LEGEND_SIZE - 1, loc="upper left")
    fig.suptitle(
        "Paths on the surface while sliding and at the end, equal scales (the tool point sits inside the "
        "part by f_n / k_env = 6 cm along the normal)",
        fontsize=TITLE_SIZE + 1,
    )
    return fig


def _ratio(before: float, after: float) -> str:
    if not (math.isfinite(before) and math.isfinite(after)) or after == 0:
        return "-"
    return f"×{before / after:.3g}"


def readme_block(record: dict) -> str:
    """Returns the README's table: per case and gain set the sliding metrics, and what re-tuning
    divides the RMS force error by."""
    rows = [
        f'| case | gains | (m, b, k) | objective "{OBJECTIVE}" (N² s) | RMS / max \\|f_n − f_d\\| (N) | '
        "time out of contact (s) | time over the force limit (s) | RMS path error (mm) | "
        "RMS force error ÷ |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for c in record["cases"].values():
        before = c["sets"]["paper"]["metrics"]["slide_rms_force_error"]
        for label in ("paper", "retuned"):
            s = c["sets"][label]
            m = s["metrics"]
            gain = "—" if label == "paper" else _ratio(before, m["slide_rms_force_error"])
            rows.append(
                f"| {c['description'] if label == 'paper' else ''} | {label} | {params_text(s['params'])} | "
                f"{m['objective']:.4g} | "
                f"{m['slide_rms_force_error']:.3g} / {m['slide_max_force_error']:.3g} | "
                f"{m['slide_time_out_of_contact']:.3g} | {m['slide_time_over_limit']:.3g} | "
                f"{m['slide_rms_path_error'] * 1e3:.3g} | {gain} |"
            )
    rows.append("")
    rows.append(
        f"Re-tuned: the standard PSO, {record['n_particles']} particles × {record['iters']} iterations, "
        f'objective `"{record["objective"]}"`, per case; paper: the reproduction\'s fixed gains at '
        f"500 N/m. Sliding phase only; `{record['command']}`, {provenance.describe(record)}."
    )
    return "\n".join(rows) + "\n"


# ----------------------------------------------------------------------------------------------
# the command


def _png(fig: Any) -> Callable[[Any], None]:
    """Returns a writer of ``fig`` as a PNG at DPI into a binary file (``store.write_atomic``)."""
    return lambda f: fig.savefig(f, format="png", dpi=DPI)


def main(argv: Sequence[str] | None = None, compute: Callable[..., dict] | None = None) -> int:
    """Runs the study and writes sliding.json, sliding_force.png and sliding_path.png into --out;
    returns the exit status (130: interrupted, the finished cases kept)."""
    ap = argparse.ArgumentParser(prog="python -m jaxforce.experiments.sliding", description=__doc__)
    ap.add_argument("--out", default="results")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="smoke-test size: " + str(QUICK))
    ap.add_argument("--fresh", action="store_true", help="compute every case again")
    args = ap.parse_args(argv)
    sizes = dict(QUICK) if args.quick else {}
    config = config_of(args.seed, **sizes)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    made = {  # which code made the record: the tree of jaxforce/ as it runs now
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        **provenance.stamp(Path(__file__).resolve().parent),
    }
    with store.interruptible(), store.lock(out):  # resumable per case (``store``)
        store.remove_temporaries(out)
        units, why = store.open_units(out, store.fingerprint(config), fresh=args.fresh, name=UNITS_NAME)
        if why:
            print(f"discarded the finished cases in {units}/ ({'; '.join(why)})", file=sys.stderr)
        try:
            record = run(config, units, compute)
        except KeyboardInterrupt:
            kept = ", ".join(store.kept(units)) or "nothing"
            print(
                f"interrupted; kept {kept} in {units}/: run the same command again to resume", file=sys.stderr
            )
            return 130
        record.update(made)
        store.write_atomic(out / JSON_NAME, json.dumps(record) + "\n")
        for name, fig in ((FORCE_FIGURE, force_figure(record)), (PATH_FIGURE, path_figure(record))):
            store.write_atomic(out / name, _png(fig))
    print(readme_block(record))
    return 0


if __name__ == "__main__":
    import os

    from jaxforce.fusion import xla_flags_with_fusion

    # Before the backend starts: the command's multi-output fusion (tune needs no helper process)
    # and XLA CPU's classic emitters (as the test suite: a quarter of the compile time).
    flags = xla_flags_with_fusion(os.environ.get("XLA_FLAGS", ""), None)
    if "xla_cpu_use_fusion_emitters" not in flags:
        flags += " --xla_cpu_use_fusion_emitters=false"
    os.environ["XLA_FLAGS"] = flags.strip()
    raise SystemExit(main())
