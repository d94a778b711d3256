"""Other arms, another wall: the UR5 and the Panda tuned against a tilted table.

Each arm starts at its preset's nominal tool point and presses along a normal tilted ``TILT_DEG``
from straight down (about the base y axis) on a table 0.1 m away, k_env = 500 N/m, f_d = 30 N.
The gains (m, b, k) are tuned by the standard PSO (``tune``, the paper's 10 × 15 swarm, one
``fold_in`` stream of the master seed per arm) and the tuned run is checked against the
analytic steady force ``k_env f_d / (k_env + k)``. Writes ``arms.json`` and ``arms.png``
(resumable per arm: an interrupted run keeps each finished arm in ``--out/.jaxforce-units-arms``,
``store``); run from the repository root::

    python -m jaxforce.experiments.arms --out docs/results
"""

from __future__ import annotations

import argparse
import json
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
STREAM = 101  # fold_in index of the master seed for this study


def tilted_task(name: str, duration: float = 2.0) -> jf.Task:
    """Returns the task of one arm: its default start, a table normal tilted TILT_DEG from −z."""
    tilt = np.deg2rad(TILT_DEG)
    normal = (float(np.sin(tilt)), 0.0, float(-np.cos(tilt)))
    return jf.Task(robot=getattr(jf, name)(), wall_normal=normal, duration=duration)


def arm(name: str, key: jax.Array, duration: float, n_particles: int, iters: int) -> dict:
    """Returns one arm's entry of the record: tuned gains, ISE, metrics and the analytic check."""
    task = tilted_task(name, duration)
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


def figure_of(record: dict):
    """Returns the figure: contact force and reference of each tuned arm."""
    fig, axes = figure(1, len(record["arms"]))
    for ax, (name, r) in zip(axes[0], record["arms"].items()):
        ax.plot(r["t"], r["f_ref"], "k--", lw=1.0, label="f_r")
        ax.plot(r["t"], r["f"], lw=1.6, label=f"f, {params_label(r['params'])}")
        ax.set(xlabel="t (s)", ylabel="contact force (N)")
        _finish(ax, f"{name} ({r['dof']} DOF), table tilted {record['tilt_deg']:g}°, ISE {r['ise']:.3g} N² s")
    return fig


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
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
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
