"""The studies beyond the paper: robust tuning over stiffnesses, a mid-task stiffness switch
with the online adapter, and model mismatch / sensor noise.

They share the reproduction's configuration and its tuned gains (``PaperResults``): the "fixed"
set is the reproduction's fixed gains and the per-stiffness set (the adapter's gain schedule) its
adaptive gains, with their ISE taken from the sweep, so the two reports agree by construction.
Batches of closed loops run as one jitted double vmap (gain sets × environments) of ``simulate``.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxforce import robust
from jaxforce.adapt import GainSchedule
from jaxforce.experiments import store
from jaxforce.experiments.config import FIXED_K_ENV, TUNE_PINNED, Config
from jaxforce.experiments.paper import params_of
from jaxforce.experiments.results import (
    ExtendedResults,
    GainCurve,
    MismatchResult,
    MismatchSet,
    PaperResults,
    RobustResult,
    SwitchResult,
    SwitchRun,
    loads,
    to_plain,
)
from jaxforce.experiments.runtime import Progress
from jaxforce.robot import puma560, with_payload
from jaxforce.simulate import Trajectory, metrics, simulate
from jaxforce.task import Task
from jaxforce.tune import tune

SWITCH_RUNS = ("fixed", "adaptive", "oracle")


@jax.jit
def _simulate_grid(params: jax.Array, task: Task, envs: dict) -> tuple[Trajectory, dict]:
    """Returns (trajectories, metrics) of every gain set (P, 3) in every environment (leading P, E)."""

    def one(p: jax.Array, env: dict) -> tuple[Trajectory, dict]:
        traj = simulate(p, robust.in_environment(task, env))
        return traj, metrics(traj)

    return jax.vmap(lambda p: jax.vmap(lambda env: one(p, env))(envs))(params)


def _floats(x: Any) -> tuple[float, ...]:
    return tuple(float(v) for v in np.asarray(x, dtype=float).ravel())


def schedule_of(paper: PaperResults) -> GainSchedule:
    """Returns the gain schedule of the reproduction: its adaptive gains per stiffness."""
    dtype = jnp.result_type(float)
    return GainSchedule(
        jnp.asarray([r.k_env for r in paper.rows], dtype),
        jnp.asarray([r.adaptive.params for r in paper.rows], dtype),
    )


# ----------------------------------------------------------------------------------------------
# 1. robust tuning over stiffnesses


def robust_study(config: Config, paper: PaperResults) -> RobustResult:
    """Returns the ISE per k_env of the fixed gains, the robust gains (worst-case and mean
    objectives over ``config.k_envs``, key stream "robust") and the per-stiffness gains."""
    task = config.task()
    k_envs = jnp.asarray(config.k_envs, jnp.result_type(float))
    key = config.key("robust")
    worst = robust.tune_robust(task, k_envs, key, "worst", n_particles=config.n_particles, iters=config.iters)
    mean = robust.tune_robust(task, k_envs, key, "mean", n_particles=config.n_particles, iters=config.iters)
    _, m = _simulate_grid(jnp.stack([worst.params, mean.params]), task, robust.environments(task, k_envs))
    K = len(config.k_envs)
    fixed = paper.row(FIXED_K_ENV).fixed.params
    curves = (
        GainCurve("fixed", (fixed,) * K, tuple(r.fixed.metrics.ise for r in paper.rows)),
        GainCurve("robust_worst", (params_of(worst.params),) * K, _floats(m["ise"][0])),
        GainCurve("robust_mean", (params_of(mean.params),) * K, _floats(m["ise"][1])),
        GainCurve(
            "per_stiffness",
            tuple(r.adaptive.params for r in paper.rows),
            tuple(r.adaptive.metrics.ise for r in paper.rows),
        ),
    )
    return RobustResult(config.k_envs, curves)


# ----------------------------------------------------------------------------------------------
# 2. stiffness switch with the online adapter


def post_switch_ise(traj: Trajectory, switch_time: float) -> np.ndarray:
    """Returns Σ_{t ≥ switch_time} (f_r − f)² dt (N² s) of a trajectory (leading batch axes allowed)."""
    t, f, f_ref = (np.asarray(v) for v in (traj.t, traj.f, traj.f_ref))
    dt = t[..., 1] - t[..., 0]
    after = t >= switch_time
    return np.sum(np.where(after, (f_ref - f) ** 2, 0.0), axis=-1) * dt


def _held(schedule: GainSchedule, params: jax.Array) -> GainSchedule:
    return GainSchedule(schedule.k_grid, jnp.broadcast_to(params, schedule.params.shape))


def switch_study(
    task: Task,
    schedule: GainSchedule,
    k_before: float = 500.0,
    k_after: float = 2000.0,
    switch_time: float = 1.0,
) -> tuple[SwitchResult, Trajectory]:
    """Returns (result, trajectories) of the fixed (gains for ``k_before``), scheduled-adaptive and
    oracle (gains for ``k_after`` throughout) controllers when the wall stiffens from k_before to
    k_after at switch_time.

    The three share one compiled loop: the fixed and oracle controllers are the adaptive loop with a
    schedule whose rows are all their own gains, so a re-tune cannot change them. The trajectories
    are NumPy arrays with a leading axis (fixed, adaptive, oracle).
    """
    grid = np.asarray(schedule.k_grid)
    for k in (k_before, k_after):
        if k not in grid:
            raise ValueError(f"k = {k} must be on the schedule's grid {grid}")
    p_before = schedule.params[int(np.flatnonzero(grid == k_before)[0])]
    p_after = schedule.params[int(np.flatnonzero(grid == k_after)[0])]
    sw = task.replace(k_env=k_before, switch_time=switch_time, k_env_after=k_after, schedule=schedule)
    runs = [
        simulate(p_before, sw.replace(schedule=_held(schedule, p_before))),
        simulate(p_before, sw),
        simulate(p_after, sw.replace(schedule=_held(schedule, p_after))),
    ]
    traj = jax.tree.map(lambda *x: np.stack([np.asarray(v) for v in x]), *runs)
    post, total = post_switch_ise(traj, switch_time), post_switch_ise(traj, 0.0)
    kh, t = np.asarray(traj.k_hat[1]), np.asarray(traj.t[1])
    off = np.flatnonzero((np.abs(kh - k_after) > 0.02 * k_after) & (t >= switch_time))
    if not off.size:
        t_conv = 0.0
    elif off[-1] + 1 < t.size:
        t_conv = float(t[off[-1] + 1] - switch_time)
    else:
        t_conv = math.inf
    starts = (p_before, p_before, p_after)
    result = SwitchResult(
        k_before=float(k_before),
        k_after=float(k_after),
        switch_time=float(switch_time),
        duration=float(task.duration),
        runs=tuple(
            SwitchRun(n, params_of(p), float(a), float(b))
            for n, p, a, b in zip(SWITCH_RUNS, starts, post, total)
        ),
        k_hat_within_2pct_after_s=t_conv,
        rls_forgetting=float(sw.rls_forgetting),
        retune_ratio=float(sw.retune_ratio),
    )
    return result, traj


# ----------------------------------------------------------------------------------------------
# 3. model mismatch and sensor noise


def conditions(noise_std: float) -> list[tuple[str, Any, float, int]]:
    """Returns [(name, plant, noise σ (N), delay (steps))] of the mismatch study."""
    nominal, friction = puma560(), puma560(friction=True)
    return [
        ("nominal", nominal, 0.0, 0),
        ("payload 1 kg", with_payload(nominal, 1.0), 0.0, 0),
        ("payload 2 kg", with_payload(nominal, 2.0), 0.0, 0),
        ("plant friction", friction, 0.0, 0),
        (f"force noise σ = {noise_std:g} N", nominal, noise_std, 0),
        ("sensor delay 1 ms", nominal, 0.0, 1),
        ("sensor delay 2 ms", nominal, 0.0, 2),
        ("all (2 kg, friction, noise, 2 ms)", with_payload(friction, 2.0), noise_std, 2),
    ]


def mismatch_study(config: Config, nominal_params: Any) -> MismatchResult:
    """Returns ISE and overshoot of the nominal gains under plant payload, friction, force noise and
    sensor delay (the controller keeps the nominal ``puma560()``), and of gains re-tuned under
    mismatch: robust (worst case over the payload 0/1/2 kg plants with friction) and tuned on the
    all-mismatch task. Noise from key stream "mismatch_noise", PSO from "mismatch_tune"."""
    task = config.task()
    tune_key = config.key("mismatch_tune")
    conds = conditions(config.noise_std)
    base = task.replace(plant=puma560(), noise_key=config.key("mismatch_noise"), force_noise_std=0.0)
    friction = puma560(friction=True)
    rob = robust.tune_robust(
        base,
        [task.k_env] * 3,
        tune_key,
        "worst",
        plants=[with_payload(friction, m) for m in (0.0, 1.0, 2.0)],
        n_particles=config.n_particles,
        iters=config.iters,
    )
    _, plant_all, sigma_all, delay_all = conds[-1]
    on_all = tune(
        base.replace(plant=plant_all, force_noise_std=sigma_all, sensor_delay=delay_all),
        tune_key,
        n_particles=config.n_particles,
        iters=config.iters,
        **TUNE_PINNED,
    )
    names = ("nominal gains", "robust over payload + friction", "tuned on 'all'")
    params = jnp.stack([jnp.asarray(nominal_params, jnp.result_type(float)), rob.params, on_all.params])
    ise = np.zeros((len(names), len(conds)))
    overshoot = np.zeros_like(ise)
    dtype = jnp.result_type(float)
    for delay in sorted({c[3] for c in conds}):
        idx = [i for i, c in enumerate(conds) if c[3] == delay]
        envs = {
            "plant": jax.tree.map(
                lambda *x: jnp.stack([jnp.asarray(v, dtype) for v in x]), *[conds[i][1] for i in idx]
            ),
            "force_noise_std": jnp.asarray([conds[i][2] for i in idx], dtype),
        }
        _, m = _simulate_grid(params, base.replace(sensor_delay=delay), envs)
        ise[:, idx] = np.asarray(m["ise"])
        overshoot[:, idx] = np.asarray(m["overshoot_pct"])
    sets = tuple(
        MismatchSet(n, params_of(params[j]), _floats(ise[j]), _floats(overshoot[j]))
        for j, n in enumerate(names)
    )
    return MismatchResult(float(task.k_env), float(config.noise_std), tuple(c[0] for c in conds), sets)


# ----------------------------------------------------------------------------------------------
# all three


class ExtendedRun(NamedTuple):
    """The studies' results and the switch trajectories (for the figure)."""

    results: ExtendedResults
    switch_traj: Trajectory  # leading axis (fixed, adaptive, oracle)


def study(units: Path | None, name: str, tp: Any, compute: Any, progress: Progress, message: str) -> Any:
    """Returns the ``tp`` result of the study ``name`` (or (result, Trajectory) for ``tp`` a pair):
    loaded from the folder ``units`` when an earlier run finished it there, else ``compute()``,
    kept there (``store``; None: not kept)."""
    pair = isinstance(tp, tuple)
    found = store.load_unit(units, name) if units is not None else None
    if found is not None:
        arrays, meta = found
        progress.stage(f"{message}: loaded (finished by an earlier run)")
        result = loads(tp[0] if pair else tp, json.dumps(meta))
        return (result, store.decode(tp[1], arrays)) if pair else result
    progress.stage(f"{message} ...")
    value = compute()
    if units is not None:
        result, arrays = (value[0], store.encode(value[1])) if pair else (value, {})
        store.save_unit(units, name, arrays, to_plain(result))
    return value


def run(
    config: Config, paper: PaperResults, progress: Progress | None = None, units: Path | None = None
) -> ExtendedRun:
    """Returns the three studies for ``config``, building on the reproduction ``paper`` of it.

    With a ``units`` folder (``store.open_units``) each study is a unit of work, kept there when it
    finishes and loaded from there when an earlier run finished it (each draws from its own key
    streams, so it gives the same bits either way)."""
    if paper.config != config:
        raise ValueError("the reproduction was run with another configuration")
    progress = progress or Progress()
    t0 = time.perf_counter()
    robust_result = study(
        units,
        "study-robust",
        RobustResult,
        lambda: robust_study(config, paper),
        progress,
        "beyond the paper 1/3: robust tuning over stiffnesses",
    )
    switch_result, traj = study(
        units,
        "study-switch",
        (SwitchResult, Trajectory),
        lambda: switch_study(
            config.task(), schedule_of(paper), FIXED_K_ENV, config.switch_k_after, config.switch_time
        ),
        progress,
        "beyond the paper 2/3: stiffness switch with the online adapter",
    )
    mismatch_result = study(
        units,
        "study-mismatch",
        MismatchResult,
        lambda: mismatch_study(config, paper.row(FIXED_K_ENV).fixed.params),
        progress,
        "beyond the paper 3/3: model mismatch and sensor noise",
    )
    results = ExtendedResults(
        config.command(extended=True),
        config,
        robust_result,
        switch_result,
        mismatch_result,
        time.perf_counter() - t0,
    )
    return ExtendedRun(results, traj)
