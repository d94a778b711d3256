"""What penalising overshoot costs in ISE on stiff walls: ISE-optimal vs ``"ise+overshoot"`` gains.

For every k_env of ``--k-envs`` the ISE-optimal gains are the best known ones
(``tests/data/best_ise.json``); the penalised gains are the best of ``--seeds`` runs of
``tune(..., objective="ise+overshoot")`` with tune's defaults (one vmapped call over seeds and
stiffnesses). Both are then simulated: ISE, overshoot, ITAE and settling time of each. Writes
``docs/results/objectives.json`` and the figure ``docs/results/objectives.png`` (contact force of
both gain sets at each stiffness); the README's ``<!-- objectives:table -->`` block is rendered
from the JSON by ``python benchmarks/render_docs.py``.

    nice -n 19 python benchmarks/objective_study.py          # minutes on 2 cores
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=false")

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxforce as jf  # noqa: E402
from jaxforce import objectives  # noqa: E402

BEST_JSON = ROOT / "tests" / "data" / "best_ise.json"
JSON_NAME, FIGURE_NAME = "objectives.json", "objectives.png"
OBJECTIVE = "ise+overshoot"


def study(k_envs: list[float], seeds: int) -> dict:
    """Returns the record: per k_env the ISE-optimal and the overshoot-penalised gains and their figures."""
    best = json.loads(BEST_JSON.read_text(encoding="utf-8"))
    task = jf.Task()
    keys = jax.vmap(jax.random.key)(np.arange(seeds))
    grid = jax.jit(jax.vmap(lambda key: jf.tune_sweep(task, jnp.asarray(k_envs), key, objective=OBJECTIVE)))
    tuned = grid(keys)
    fitness = np.asarray(tuned.fitness)  # (seeds, k)
    penalty = objectives.OBJECTIVES[OBJECTIVE]
    rows = []
    for i, k in enumerate(k_envs):
        j = int(np.argmin(fitness[:, i]))
        ise_params = best["best_params"][[float(v) for v in best["k_env"]].index(k)]
        no_os_params = [float(v) for v in np.asarray(tuned.params)[j, i]]
        sets = {}
        for name, params in (("ise", ise_params), ("penalised", no_os_params)):
            t = task.replace(k_env=k)
            traj = jf.simulate(jnp.asarray(params), t)
            m = {key: float(v) for key, v in jf.metrics(traj).items()}
            rm = objectives.run_metrics(jnp.asarray(params), t)
            m["itae"] = float(rm.itae)
            m["penalised"] = float(penalty(rm))
            sets[name] = {"params": [float(v) for v in params], "metrics": m}
        rows.append(
            {
                "k_env": k,
                "seed_objective": fitness[:, i].tolist(),
                "best_seed": j,
                **sets,
                "ise_cost": sets["penalised"]["metrics"]["ise"] / sets["ise"]["metrics"]["ise"],
            }
        )
    return {
        "command": "python benchmarks/objective_study.py",
        "objective": OBJECTIVE,
        "penalty": {"threshold_pct": penalty.threshold_pct, "weight": penalty.weight},  # type: ignore[attr-defined]
        "seeds": seeds,
        "jax": jax.__version__,
        "rows": rows,
    }


def throughput(n: int = 160, repeats: int = 3) -> dict:
    """Returns particle-steps/s of a vmapped float32 swarm (k_env = 5000 N/m, log-uniform gains) on
    the ISE path ``tune`` takes for ``"ise"`` and on the metrics path of the other objectives;
    the timed calls are interleaved, the median kept."""
    from jaxforce.tune import fitness_fns

    task = jf.Task(k_env=5000.0)
    x = 10 ** jax.random.uniform(jax.random.key(0), (n, 3), minval=-1.0, maxval=3.0)
    paths = {
        "ise": jax.jit(fitness_fns(objectives.ise)[0]),
        OBJECTIVE: jax.jit(fitness_fns(objectives.resolve(OBJECTIVE))[0]),
    }
    for f in paths.values():
        f(x, task).block_until_ready()
    times: dict[str, list[float]] = {name: [] for name in paths}
    for _ in range(repeats):
        for name, f in paths.items():
            t0 = time.perf_counter()
            f(x, task).block_until_ready()
            times[name].append(time.perf_counter() - t0)
    steps = n * task.n_steps
    return {
        "particles": n,
        "particle_steps_per_s": {name: steps / float(np.median(ts)) for name, ts in times.items()},
        "times_s": times,
        "loadavg": list(os.getloadavg()),
    }


def figure(record: dict, path: Path) -> None:
    """Writes the contact force of the ISE-optimal and the overshoot-penalised gains at each k_env."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = record["rows"]
    fig, axes = plt.subplots(1, len(rows), figsize=(5.5 * len(rows), 4.0), squeeze=False)
    for ax, row in zip(axes[0], rows):
        task = jf.Task(k_env=row["k_env"])
        for name, style in (("ise", "-"), ("penalised", "-")):
            p = row[name]["params"]
            traj = jf.simulate(jnp.asarray(p), task)
            label = "min ISE" if name == "ise" else "min ISE + overshoot penalty"
            m = row[name]["metrics"]
            ax.plot(
                traj.t,
                traj.f,
                style,
                label=f"{label}: ({p[0]:.3g}, {p[1]:.3g}, {p[2]:.3g}), ISE {m['ise']:.3g}, "
                f"overshoot {m['overshoot_pct']:.1f} %",
            )
        ax.plot(traj.t, traj.f_ref, "k--", lw=0.8, label="f_r")
        ax.set(xlabel="t (s)", ylabel="contact force f (N)", title=f"k_env = {row['k_env']:g} N/m")
        ax.set_xlim(0.1, 1.2)
        ax.legend(fontsize=7, loc="lower right")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _pair(m: dict) -> str:
    return f"{m['ise']:.3g} / {m['overshoot_pct']:.1f}"


def readme_block(record: dict) -> str:
    """Returns the README table: ISE-optimal vs overshoot-penalised gains per k_env."""
    pen = record["penalty"]
    lines = [
        "| k_env (N/m) | min-ISE (m, b, k) | ISE / overshoot % | penalised (m, b, k) | ISE / overshoot % "
        "| ISE cost of the penalty |",
        "|---|---|---|---|---|---|",
    ]
    for r in record["rows"]:
        a, b = r["ise"], r["penalised"]

        def g(p):
            return "(" + ", ".join(f"{v:.3g}" for v in p) + ")"

        lines.append(
            f"| {r['k_env']:g} | {g(a['params'])} | {_pair(a['metrics'])} "
            f"| {g(b['params'])} | {_pair(b['metrics'])} | ×{r['ise_cost']:.2f} |"
        )
    lines.append("")
    lines.append(
        f"Penalised gains: best of {record['seeds']} seeds of "
        f'`tune(task, key, objective="{record["objective"]}")` (penalty weight {pen["weight"]:g} s, '
        f"threshold {pen['threshold_pct']:g} %); min-ISE gains: the best known (`tests/data/best_ise.json`)."
    )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--k-envs", nargs="+", type=float, default=[5000.0, 10000.0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    record = study(args.k_envs, args.seeds)
    record["throughput"] = throughput()
    record["wall_s"] = round(time.perf_counter() - t0, 1)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / JSON_NAME).write_text(json.dumps(record, indent=1) + "\n")
    figure(record, args.out / FIGURE_NAME)
    print(readme_block(record))
    return 0


if __name__ == "__main__":
    sys.exit(main())
