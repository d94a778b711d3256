"""Other arms, another wall: the UR5 and the Panda tuned against a tilted table; every vendored
URDF arm tuned against a table.

Tilted (``--study tilted``): each arm starts at its preset's nominal tool point and presses along
a normal tilted ``TILT_DEG`` from straight down (about the base y axis) on a table 0.1 m away,
k_env = 500 N/m, f_d = 30 N.
The gains (m, b, k) are tuned by the standard PSO (``tune``, the paper's 10 × 15 swarm, one
``fold_in`` stream of the master seed per arm) and the tuned run is checked against the
analytic steady force ``k_env f_d / (k_env + k)``. Writes ``arms.json`` and ``arms.png``
(resumable per arm: an interrupted run keeps each finished arm in ``--out/.jaxforce-units-arms``,
``store``).

URDF (``--study urdf``): every arm of ``URDF_ARMS`` (the files vendored in tests/data/urdf/)
loaded with ``from_urdf`` and run on ``Task(robot=arm)`` alone: the default rule's start point
(the tool point of ``q_nominal``: the middle of the limits, or the pose given here where that
is singular), a table 0.1 m below it (n = −z) and critically damped joint gains at 20 rad/s;
tuned and checked the same way. Writes ``urdf_arms.json`` and ``urdf_arms.png``.

Run from the repository root::

    python -m jaxforce.experiments.arms --out docs/results
    python -m jaxforce.experiments.arms --study urdf --out docs/results
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxforce as jf
from jaxforce.experiments import store
from jaxforce.experiments.config import TUNE_PINNED
from jaxforce.experiments.figures import DPI, _finish, figure, params_label

ARMS = ("ur5", "panda")
TILT_DEG = 20.0
JSON_NAME, FIGURE_NAME = "arms.json", "arms.png"
URDF_JSON_NAME, URDF_FIGURE_NAME = "urdf_arms.json", "urdf_arms.png"
STREAM = 101  # fold_in index of the master seed for this study
URDF_STREAM = 102  # and for the URDF study
URDF_DIR = Path(__file__).resolve().parents[2] / "tests" / "data" / "urdf"
_H = math.pi / 2
# name: (file in URDF_DIR, base link, tip link, q_nominal or None for the middle of the limits).
# The UR5's middle (all zeros) stretches the arm out (a singular wrist): UR's home pose, tool
# down; the Kinova's points the arm straight up (singular): a tool-down pose of a seeded search
# for the largest smallest singular value of the Jacobian (0.21).
URDF_ARMS: dict[str, tuple[str, str, str, tuple[float, ...] | None]] = {
    "ur5": ("ur5.urdf", "world", "tool0", (0.0, -_H, _H, -_H, -_H, 0.0)),
    "panda": ("panda.urdf", "panda_link0", "panda_hand_tcp", None),
    "kinova": ("kinova.urdf", "base", "j2s6s200_end_effector", (2.08, 2.66, 5.2, 1.53, 1.58, -2.61)),
    "xarm7": ("xarm7.urdf", "world", "link_eef", None),
    "z1": ("z1.urdf", "world", "gripperStator", None),
    "so100": ("so100.urdf", "base", "gripper", None),
}


def urdf_robot(name: str) -> jf.Robot:
    """Returns the ``Robot`` of a vendored arm of ``URDF_ARMS``."""
    file, base, tip, q_nominal = URDF_ARMS[name]
    return jf.from_urdf(URDF_DIR / file, base, tip, q_nominal=q_nominal)


def tilted_task(name: str, duration: float = 2.0) -> jf.Task:
    """Returns the task of one arm: its default start, a table normal tilted TILT_DEG from −z."""
    tilt = np.deg2rad(TILT_DEG)
    normal = (float(np.sin(tilt)), 0.0, float(-np.cos(tilt)))
    return jf.Task(robot=getattr(jf, name)(), wall_normal=normal, duration=duration)


def arm(name: str, key: jax.Array, duration: float, n_particles: int, iters: int) -> dict:
    """Returns one arm's entry of the record: tuned gains, ISE, metrics and the analytic check."""
    return tune_arm(tilted_task(name, duration), key, n_particles, iters)


def tune_arm(task: jf.Task, key: jax.Array, n_particles: int, iters: int) -> dict:
    """Returns one arm's record: tuned gains, ISE, metrics, final force against the analytic
    series-spring force, tangential drift and the force trace (every 10th step)."""
    result = jf.tune(task, key, n_particles, iters, **TUNE_PINNED)
    params = [float(v) for v in np.asarray(result.params)]
    traj = jf.simulate(jnp.asarray(params), task)
    m = {k: float(v) for k, v in jf.metrics(traj).items()}
    k_env, f_d = float(task.k_env), float(task.f_desired)
    n, start = np.asarray(task.wall_normal), np.asarray(task.start)
    offset = np.asarray(traj.tool) - start
    drift = np.linalg.norm(offset - (offset @ n)[:, None] * n, axis=1)
    return {
        "dof": task.robot.n,
        "normal": n.tolist(),
        "x_wall": float(task.x_wall),
        "params": params,
        "ise": float(result.fitness),
        "metrics": m,
        "f_analytic": k_env * f_d / (k_env + params[2]),
        "f_final": float(traj.f[-1]),
        "drift_max_mm": float(drift.max() * 1e3),
        "drift_rest_mm": float(drift[-200:].max() * 1e3),
        "t": np.asarray(traj.t)[::10].tolist(),
        "f": np.asarray(traj.f)[::10].tolist(),
        "f_ref": np.asarray(traj.f_ref)[::10].tolist(),
    }


def run(
    seed: int = 0, duration: float = 2.0, n_particles: int = 10, iters: int = 15, units: Path | None = None
) -> dict:
    """Returns the study's record: per arm the tuned gains, ISE, metrics and the analytic check.
    Each arm is a unit of work (its own key, ``fold_in`` of the study's stream): with a ``units``
    folder (``store.open_units``) it is kept there and loaded when an earlier run finished it."""
    key = jax.random.fold_in(jax.random.key(seed), STREAM)
    out: dict = {
        "seed": seed,
        "tilt_deg": TILT_DEG,
        "duration": duration,
        "n_particles": n_particles,
        "iters": iters,
        "command": f"python -m jaxforce.experiments.arms --seed {seed}",
        "arms": {},
    }
    for i, name in enumerate(ARMS):
        found = store.load_unit(units, f"arm-{name}") if units is not None else None
        if found is not None:
            out["arms"][name] = found[1]
            continue
        out["arms"][name] = arm(name, jax.random.fold_in(key, i), duration, n_particles, iters)
        if units is not None:
            store.save_unit(units, f"arm-{name}", {}, out["arms"][name])
    return out


def run_urdf(seed: int = 0, duration: float = 2.0, n_particles: int = 10, iters: int = 15) -> dict:
    """Returns the URDF study's record: per vendored arm what ``tune_arm`` records, and its files."""
    key = jax.random.fold_in(jax.random.key(seed), URDF_STREAM)
    out: dict = {
        "seed": seed,
        "tilt_deg": 0.0,
        "duration": duration,
        "n_particles": n_particles,
        "iters": iters,
        "command": f"python -m jaxforce.experiments.arms --study urdf --seed {seed}",
        "arms": {},
    }
    for i, name in enumerate(URDF_ARMS):
        task = jf.Task(robot=urdf_robot(name), duration=duration)
        rec = tune_arm(task, jax.random.fold_in(key, i), n_particles, iters)
        file, base, tip, _ = URDF_ARMS[name]
        rec.update(file=file, base_link=base, tip_link=tip, start=[float(v) for v in np.asarray(task.start)])
        rec.update(K1=float(np.asarray(task.K1)[0]), K2=float(np.asarray(task.K2)[0]))
        out["arms"][name] = rec
    return out


def figure_of(record: dict):
    """Returns the figure: contact force and reference of each tuned arm."""
    fig, axes = figure(1, len(record["arms"]))
    for ax, (name, r) in zip(axes[0], record["arms"].items()):
        ax.plot(r["t"], r["f_ref"], "k--", lw=1.0, label="f_r")
        ax.plot(r["t"], r["f"], lw=1.6, label=f"f, {params_label(r['params'])}")
        ax.set(xlabel="t (s)", ylabel="contact force (N)")
        _finish(ax, f"{name} ({r['dof']} DOF), table tilted {record['tilt_deg']:g}°, ISE {r['ise']:.3g} N² s")
    return fig


def urdf_figure_of(record: dict):
    """Returns the figure: every vendored arm's contact force and reference, one panel each."""
    names = list(record["arms"])
    cols = 3
    fig, axes = figure((len(names) + cols - 1) // cols, cols, sharex=True)
    for ax, name in zip(axes.ravel(), names):
        r = record["arms"][name]
        ax.plot(r["t"], r["f_ref"], "k--", lw=1.0, label="f_r")
        ax.plot(r["t"], r["f"], lw=1.6, label=f"f, {params_label(r['params'])}")
        ax.set(xlabel="t (s)", ylabel="contact force (N)")
        _finish(ax, f"{name} ({r['dof']} DOF), ISE {r['ise']:.3g} N² s")
    for ax in axes.ravel()[len(names) :]:
        ax.set_axis_off()
    return fig


def urdf_readme_block(record: dict) -> str:
    """Returns the README's table of the URDF study."""
    rows = [
        "| arm (file, tip link) | DOF | joint gains K1, K2 | tuned (m, b, k) | ISE (N² s) | "
        "final force / analytic (N) | tangential drift max / at rest (mm) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in record["arms"].items():
        m, b, k = r["params"]
        rows.append(
            f"| {name} (`{r['file']}`, `{r['tip_link']}`) | {r['dof']} | {r['K1']:g}, {r['K2']:g} | "
            f"({m:.3g}, {b:.3g}, {k:.3g}) | {r['ise']:.3g} | {r['f_final']:.2f} / {r['f_analytic']:.2f} | "
            f"{r['drift_max_mm']:.2f} / {r['drift_rest_mm']:.4f} |"
        )
    return "\n".join(rows) + "\n"


def readme_block(record: dict) -> str:
    """Returns the README's table of the study."""
    rows = [
        "| arm | tuned (m, b, k) | ISE (N² s) | overshoot % | final force / analytic (N) | "
        "tangential drift max / at rest (mm) |",
        "|---|---|---|---|---|---|",
    ]
    for name, r in record["arms"].items():
        m, b, k = r["params"]
        rows.append(
            f"| {name} ({r['dof']} DOF) | ({m:.3g}, {b:.3g}, {k:.3g}) | {r['ise']:.3g} | "
            f"{r['metrics']['overshoot_pct']:.1f} | {r['f_final']:.2f} / {r['f_analytic']:.2f} | "
            f"{r['drift_max_mm']:.2f} / {r['drift_rest_mm']:.4f} |"
        )
    return "\n".join(rows) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the study and writes arms.json and arms.png into --out."""
    ap = argparse.ArgumentParser(prog="python -m jaxforce.experiments.arms", description=__doc__)
    ap.add_argument("--out", default="results")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--study", choices=("tilted", "urdf"), default="tilted")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.study == "urdf":  # six arms, one tune each: not resumable
        urdf = run_urdf(args.seed, args.duration)
        store.write_atomic(out / URDF_JSON_NAME, json.dumps(urdf) + "\n")
        fig = urdf_figure_of(urdf)
        store.write_atomic(out / URDF_FIGURE_NAME, lambda f: fig.savefig(f, format="png", dpi=DPI))
        print(urdf_readme_block(urdf))
        return 0
    config = {"study": "arms", "seed": args.seed, "duration": args.duration, "n_particles": 10, "iters": 15}
    with store.interruptible(), store.lock(out):  # resumable per arm, like ``jaxforce reproduce`` (``store``)
        store.remove_temporaries(out)
        units, why = store.open_units(out, store.fingerprint(config), name=f"{store.UNITS}-arms")
        if why:
            print(f"discarded the finished arms in {units}/ ({'; '.join(why)})", file=sys.stderr)
        try:
            record = run(args.seed, args.duration, units=units)
        except KeyboardInterrupt:
            kept = ", ".join(store.kept(units)) or "nothing"
            print(
                f"interrupted; kept {kept} in {units}/: run the same command again to resume", file=sys.stderr
            )
            return 130
        store.write_atomic(out / JSON_NAME, json.dumps(record) + "\n")
        fig = figure_of(record)
        store.write_atomic(out / FIGURE_NAME, lambda f: fig.savefig(f, format="png", dpi=DPI))
    print(readme_block(record))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
