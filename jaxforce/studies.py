"""The beyond-the-paper studies (issue 7): robust tuning over stiffnesses, a mid-task stiffness
switch with the online adapter, and model mismatch / sensor noise. Each returns a table (a dict
of plain Python numbers) and a ``matplotlib.figure.Figure``; ``run_all`` writes them to a folder.

Figures use ``Figure`` directly (Agg canvas, no pyplot state). Batches of closed loops run as one
jitted double vmap (gain sets × environments) of ``simulate``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

from jaxforce import robust
from jaxforce.adapt import GainSchedule
from jaxforce.robot import puma560, with_payload
from jaxforce.simulate import _simulate, metrics, simulate
from jaxforce.task import Task
from jaxforce.tune import tune, tune_sweep

OUTPUT_FILES = ("extended.md", "extended.json", "robust.png", "switch.png", "mismatch.png")
K_ENVS = (250.0, 500.0, 1000.0, 2000.0, 5000.0, 10000.0)  # N/m, the sweep of the robust study


@jax.jit
def _simulate_grid(params: jax.Array, task: Task, envs: dict):
    """Returns (trajectories, metrics) of every gain set (P, 3) in every environment (leading P, E)."""
    def one(p, env):
        traj = _simulate(p, task.replace(**env))
        return traj, metrics(traj)
    return jax.vmap(lambda p: jax.vmap(lambda env: one(p, env))(envs))(params)


def _floats(x: Any) -> Any:
    return np.asarray(x, dtype=float).tolist()


def _tune_options(n_particles: int, iters: int) -> dict:
    return {"n_particles": n_particles, "iters": iters}


# ----------------------------------------------------------------------------------------------
# 1. robust tuning over stiffnesses

def robust_study(task: Task, key: jax.Array, k_envs: Sequence[float] = K_ENVS,
                 k_nominal: float = 500.0, n_particles: int = 10, iters: int = 15):
    """Returns (table, schedule, figure): ISE per k_env of the gains tuned at ``k_nominal``, the
    robust gains (worst-case and mean objectives over ``k_envs``) and per-stiffness gains.

    The per-stiffness gains (one ``tune_sweep``, same key) are also the adapter's ``GainSchedule``.
    """
    k_envs = jnp.asarray(sorted(k_envs), jnp.result_type(float))
    if k_nominal not in np.asarray(k_envs):
        raise ValueError(f"k_nominal = {k_nominal} must be one of k_envs {np.asarray(k_envs)}")
    opts = _tune_options(n_particles, iters)
    sweep = tune_sweep(task, k_envs, key, **opts)
    schedule = GainSchedule(k_envs, sweep.params)
    i_nom = int(np.flatnonzero(np.asarray(k_envs) == k_nominal)[0])
    worst = robust.tune_robust(task, k_envs, key, "worst", **opts)
    mean = robust.tune_robust(task, k_envs, key, "mean", **opts)
    sets = {f"fixed_{k_nominal:g}": sweep.params[i_nom], "robust_worst": worst.params,
            "robust_mean": mean.params}
    envs = robust.environments(task, k_envs)
    _, m = _simulate_grid(jnp.stack(list(sets.values())), task, envs)
    ise = {name: _floats(m["ise"][i]) for i, name in enumerate(sets)}
    ise["per_stiffness"] = _floats(sweep.fitness)
    table = {
        "k_env": _floats(k_envs),
        "ise": ise,
        "worst_ise": {name: max(v) for name, v in ise.items()},
        "mean_ise": {name: float(np.mean(v)) for name, v in ise.items()},
        "params": {**{n: _floats(p) for n, p in sets.items()}, "per_stiffness": _floats(sweep.params)},
    }
    fig = Figure(figsize=(6, 4))
    ax = fig.add_subplot()
    for name, v in ise.items():
        ax.plot(table["k_env"], v, marker="o", label=name)
    ax.set(xscale="log", yscale="log", xlabel="k_env (N/m)", ylabel="ISE (N² s)",
           title="Robust vs fixed vs per-stiffness gains")
    ax.legend()
    fig.tight_layout()
    return table, schedule, fig


# ----------------------------------------------------------------------------------------------
# 2. stiffness switch with the online adapter

def post_switch_ise(traj, switch_time: float) -> np.ndarray:
    """Returns Σ_{t ≥ switch_time} (f_r − f)² dt (N² s) of a trajectory (leading batch axes allowed)."""
    t, f, f_ref = (np.asarray(v) for v in (traj.t, traj.f, traj.f_ref))
    dt = t[..., 1] - t[..., 0]
    after = t >= switch_time
    return np.sum(np.where(after, (f_ref - f) ** 2, 0.0), axis=-1) * dt


def switch_study(task: Task, schedule: GainSchedule, k_before: float = 500.0,
                 k_after: float = 2000.0, switch_time: float = 1.0):
    """Returns (table, figure, trajectories): fixed (gains for ``k_before``), scheduled-adaptive and oracle
    (gains for ``k_after`` throughout) when the wall stiffens from k_before to k_after at switch_time.

    The three share one compiled loop: the fixed and oracle controllers are the adaptive loop with a
    schedule whose rows are all their own gains, so a re-tune cannot change them.
    Returns the trajectories too, as a third item: a ``Trajectory`` of NumPy arrays with a leading
    axis (fixed, adaptive, oracle).
    """
    grid = np.asarray(schedule.k_grid)
    for k in (k_before, k_after):
        if k not in grid:
            raise ValueError(f"k = {k} must be on the schedule's grid {grid}")
    p_before = schedule.params[int(np.flatnonzero(grid == k_before)[0])]
    p_after = schedule.params[int(np.flatnonzero(grid == k_after)[0])]
    sw = task.replace(k_env=k_before, switch_time=switch_time, k_env_after=k_after, schedule=schedule)
    names = ("fixed", "adaptive", "oracle")
    runs = [simulate(p_before, sw.replace(schedule=GainSchedule(schedule.k_grid, jnp.broadcast_to(p_before, schedule.params.shape)))),
            simulate(p_before, sw),
            simulate(p_after, sw.replace(schedule=GainSchedule(schedule.k_grid, jnp.broadcast_to(p_after, schedule.params.shape))))]
    traj = jax.tree.map(lambda *x: np.stack([np.asarray(v) for v in x]), *runs)
    post = post_switch_ise(traj, switch_time)
    kh = np.asarray(traj.k_hat[1])
    t = np.asarray(traj.t[1])
    near = np.abs(kh - k_after) <= 0.02 * k_after
    settled = np.flatnonzero(~near & (t >= switch_time))
    t_conv = float(t[settled[-1] + 1] - switch_time) if settled.size and settled[-1] + 1 < t.size else \
        (0.0 if not settled.size else math.inf)
    table = {
        "k_before": k_before, "k_after": k_after, "switch_time": switch_time, "duration": task.duration,
        "post_switch_ise": {n: float(v) for n, v in zip(names, post)},
        "total_ise": {n: float(v) for n, v in zip(names, post_switch_ise(traj, 0.0))},
        "k_hat_within_2pct_after_s": t_conv,
        "rls_forgetting": float(sw.rls_forgetting), "retune_ratio": float(sw.retune_ratio),
    }
    fig = Figure(figsize=(7, 6))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.plot(t, np.asarray(traj.f_ref[0]), "k--", lw=1, label="f_r")
    for i, n in enumerate(names):
        ax1.plot(t, np.asarray(traj.f[i]), label=f"{n} (post-switch ISE {post[i]:.0f})")
    ax1.axvline(switch_time, color="grey", lw=0.8)
    ax1.set(ylabel="contact force (N)", title=f"Wall {k_before:g} → {k_after:g} N/m at t = {switch_time:g} s")
    ax1.legend(fontsize=8)
    ax2.plot(t, kh, label="k̂ (RLS)")
    ax2.plot(t, np.where(t >= switch_time, k_after, k_before), "k--", lw=1, label="true k_env")
    ax2.set(xlabel="t (s)", ylabel="k_env (N/m)")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    return table, fig, traj


# ----------------------------------------------------------------------------------------------
# 3. model mismatch and sensor noise

def _conditions(noise_std: float):
    """Returns [(name, plant, noise σ, delay steps)] of the mismatch study."""
    nominal, friction = puma560(), puma560(friction=True)
    return [
        ("nominal", nominal, 0.0, 0),
        ("payload 1 kg", with_payload(nominal, 1.0), 0.0, 0),
        ("payload 2 kg", with_payload(nominal, 2.0), 0.0, 0),
        ("friction", friction, 0.0, 0),
        (f"noise {noise_std:g} N", nominal, noise_std, 0),
        ("delay 1 ms", nominal, 0.0, 1),
        ("delay 2 ms", nominal, 0.0, 2),
        ("all (2 kg, friction, noise, 2 ms)", with_payload(friction, 2.0), noise_std, 2),
    ]


def mismatch_study(task: Task, nominal_params: jax.Array, key: jax.Array, noise_std: float = 0.5,
                   n_particles: int = 10, iters: int = 15):
    """Returns (table, figure): ISE and overshoot of the nominal tuned gains under plant payload,
    friction, force noise and sensor delay (the controller keeps ``task.robot``), and of gains
    re-tuned under mismatch: robust (worst case over the payload 0/1/2 kg plants with friction) and
    tuned on the all-mismatch task.

    Assumes ``task.robot`` is the nominal ``puma560()``.
    """
    noise_key, tune_key = jax.random.split(key)
    conds = _conditions(noise_std)
    base = task.replace(plant=puma560(), noise_key=noise_key, force_noise_std=0.0)
    opts = _tune_options(n_particles, iters)
    friction = puma560(friction=True)
    rob = robust.tune_robust(base, [task.k_env] * 3, tune_key, "worst",
                             plants=[with_payload(friction, m) for m in (0.0, 1.0, 2.0)], **opts)
    name_all, plant_all, sigma_all, delay_all = conds[-1]
    on_all = tune(base.replace(plant=plant_all, force_noise_std=sigma_all, sensor_delay=delay_all),
                  tune_key, **opts)
    sets = {"nominal gains": nominal_params, "robust (payload+friction)": rob.params,
            "tuned on 'all'": on_all.params}
    params = jnp.stack(list(sets.values()))
    ise = {n: [None] * len(conds) for n in sets}
    overshoot = {n: [None] * len(conds) for n in sets}
    for delay in sorted({c[3] for c in conds}):
        idx = [i for i, c in enumerate(conds) if c[3] == delay]
        envs = {"plant": jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v, jnp.result_type(float)) for v in x]),
                                      *[conds[i][1] for i in idx]),
                "force_noise_std": jnp.asarray([conds[i][2] for i in idx], jnp.result_type(float))}
        _, m = _simulate_grid(params, base.replace(sensor_delay=delay), envs)
        for j, n in enumerate(sets):
            for col, i in enumerate(idx):
                ise[n][i] = float(m["ise"][j, col])
                overshoot[n][i] = float(m["overshoot_pct"][j, col])
    table = {"conditions": [c[0] for c in conds], "ise": ise, "overshoot_pct": overshoot,
             "params": {n: _floats(p) for n, p in sets.items()}, "noise_std": noise_std,
             "k_env": float(task.k_env)}
    fig = Figure(figsize=(8, 4))
    ax = fig.add_subplot()
    width = 0.8 / len(sets)
    x = np.arange(len(conds))
    for j, n in enumerate(sets):
        ax.bar(x + (j - (len(sets) - 1) / 2) * width, ise[n], width, label=n)
    ax.set_xticks(x, table["conditions"], rotation=30, ha="right", fontsize=8)
    ax.set(ylabel="ISE (N² s)", yscale="log", title=f"Mismatch and noise (k_env = {float(task.k_env):g} N/m)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return table, fig


# ----------------------------------------------------------------------------------------------
# all three, written to a folder

def _fmt(v: float) -> str:
    return "inf" if not math.isfinite(v) else f"{v:.4g}"


def _markdown(results: dict) -> str:
    r, s, m = results["robust"], results["switch"], results["mismatch"]
    lines = ["# Beyond the paper", "", "## Robust tuning over stiffnesses (ISE, N² s)", ""]
    names = list(r["ise"])
    lines += ["| k_env (N/m) | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for i, k in enumerate(r["k_env"]):
        lines.append(f"| {k:g} | " + " | ".join(_fmt(r["ise"][n][i]) for n in names) + " |")
    lines.append("| **worst** | " + " | ".join(f"**{_fmt(r['worst_ise'][n])}**" for n in names) + " |")
    lines.append("| mean | " + " | ".join(_fmt(r["mean_ise"][n]) for n in names) + " |")
    lines += ["", "Gains (m, b, k): " + "; ".join(
        f"{n} = ({', '.join(f'{x:.3g}' for x in p)})" for n, p in r["params"].items() if n != "per_stiffness"),
        "", "![robust](robust.png)", "",
        f"## Stiffness switch {s['k_before']:g} → {s['k_after']:g} N/m at t = {s['switch_time']:g} s "
        f"(duration {s['duration']:g} s)", "",
        "| controller | ISE after the switch (N² s) | total ISE (N² s) |", "|---|---|---|"]
    for n in s["post_switch_ise"]:
        lines.append(f"| {n} | {_fmt(s['post_switch_ise'][n])} | {_fmt(s['total_ise'][n])} |")
    lines += ["", f"k̂ within 2 % of {s['k_after']:g} N/m {_fmt(s['k_hat_within_2pct_after_s'])} s after the "
              f"switch (RLS forgetting {s['rls_forgetting']:g}, retune ratio {s['retune_ratio']:g}). "
              "Oracle: the gains tuned for the post-switch stiffness, used throughout.", "",
              "![switch](switch.png)", "",
              f"## Model mismatch and noise (k_env = {m['k_env']:g} N/m; ISE N² s / overshoot %)", ""]
    names = list(m["ise"])
    lines += ["| condition | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for i, c in enumerate(m["conditions"]):
        lines.append(f"| {c} | " + " | ".join(
            f"{_fmt(m['ise'][n][i])} / {_fmt(m['overshoot_pct'][n][i])}" for n in names) + " |")
    lines += ["", "![mismatch](mismatch.png)", ""]
    return "\n".join(lines)


def run_all(out_dir: Any, quick: bool = False, key: Any = None) -> dict:
    """Returns the three studies' tables, after writing extended.json, extended.md and the PNG
    figures (robust.png, switch.png, mismatch.png) into ``out_dir``.

    ``quick`` runs a tiny version (short horizons, 4 particles × 2 iterations) for smoke tests.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    key = jax.random.key(0) if key is None else key
    k_robust, k_mismatch = jax.random.split(key)
    if quick:
        duration, switch_time, pso = 1.0, 0.5, _tune_options(4, 2)
    else:
        duration, switch_time, pso = 2.0, 1.0, _tune_options(10, 15)
    task = Task(duration=duration)
    robust_table, schedule, fig_r = robust_study(task, k_robust, **pso)
    switch_table, fig_s, _ = switch_study(task, schedule, switch_time=switch_time)
    nominal = schedule.params[int(np.flatnonzero(np.asarray(schedule.k_grid) == float(task.k_env))[0])]
    mismatch_table, fig_m = mismatch_study(task, nominal, k_mismatch, **pso)
    results = {"quick": quick, "robust": robust_table, "switch": switch_table, "mismatch": mismatch_table}
    for name, fig in (("robust", fig_r), ("switch", fig_s), ("mismatch", fig_m)):
        fig.savefig(out / f"{name}.png", dpi=120)
    (out / "extended.json").write_text(json.dumps(results, indent=2, allow_nan=True))
    (out / "extended.md").write_text(_markdown(results))
    return results
