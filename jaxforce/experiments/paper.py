"""The paper's experiments (section III, Fig. 3–8) and a stiffness sweep.

``run(config)`` (what ``jaxforce reproduce`` calls, through ``reproduce``)

1. tunes (m, b, k) for every k_env of ``config.k_envs`` and every PSO restart with the standard
   PSO, in one jitted call (``jax.vmap`` over restart keys of ``tune_sweep``, itself a ``vmap``
   over k_env);
2. does the same with the comparison variant (default: the paper's PSO, eq. 19–22 as printed);
3. simulates, in one vmapped call, the "adaptive" gains (standard PSO, restart 0, re-tuned at each
   k_env) and the "traditional" fixed gains (the adaptive gains at k_env = 500, kept for every
   k_env; docs/model.md, "Fixed and adaptive gains").

``summarize`` turns that into the typed ``PaperResults`` of results.json.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxforce.experiments import store
from jaxforce.experiments.config import (
    FIXED_K_ENV,
    OPTIMUM_RTOL,
    SETTLE_RTOL,
    TUNE_PINNED,
    Config,
)
from jaxforce.experiments.results import (
    Checks,
    Convergence,
    Metrics,
    PaperResults,
    Params,
    Response,
    SweepRow,
    Timing,
    Timings,
    VariantStats,
)
from jaxforce.experiments.runtime import CACHE, CompileCache, Progress, environment, load_average
from jaxforce.simulate import Trajectory, metrics, simulate
from jaxforce.space import Space
from jaxforce.task import Task
from jaxforce.tune import LOWER, UPPER, TuneResult, tune, tune_sweep


def _grid_name(n_particles: int, iters: int, variant: str, with_progress: bool) -> tuple:
    return ("grid", n_particles, iters, variant, with_progress)


def _grid_args(task: Task, k_envs: Any, keys: jax.Array) -> tuple:
    return task, jnp.asarray(k_envs, dtype=jnp.result_type(float)), keys


_EVALUATE = ("evaluate",)


def _evaluate_args(params: Any, k_envs: Any, task: Task) -> tuple:
    p = jnp.asarray(params, dtype=jnp.result_type(float))
    return p, jnp.asarray(k_envs, dtype=p.dtype), task


def tune_grid(
    task: Task,
    k_envs: Any,
    keys: jax.Array,
    n_particles: int,
    iters: int,
    variant: str,
    progress: Progress | None = None,
    cache: CompileCache = CACHE,
) -> tuple[TuneResult, Timing]:
    """Returns (TuneResult with leading axes (restart, k_env), Timing): every restart × stiffness
    tuned in one jitted call (``jax.vmap`` over keys of ``tune_sweep``, a ``vmap`` over k_env).

    An active ``progress`` hears of every PSO iteration through a host callback, unless the
    cache keeps its programs in a ``store`` (the command's default): a program with a host
    callback can be neither stored nor loaded from XLA's persistent cache, so a second run would
    trace and compile it again; progress then comes per call ("running …", "done in …").
    """
    progress = progress or Progress()
    args = _grid_args(task, k_envs, keys)
    n_tunes = int(keys.shape[0]) * int(args[1].shape[0])
    callback = cache.pso_callback if progress.active and cache.store is None else None

    def grid(task: Task, k_envs: jax.Array, keys: jax.Array) -> TuneResult:
        return jax.vmap(
            lambda key: tune_sweep(
                task, k_envs, key, n_particles, iters, variant=variant, callback=callback, **TUNE_PINNED
            )
        )(keys)

    label = (
        f"{variant} PSO, {keys.shape[0]} restarts × {args[1].shape[0]} stiffnesses × "
        f"{n_particles} particles × {iters} iterations"
    )
    return cache.run(
        _grid_name(n_particles, iters, variant, callback is not None),
        grid,
        args,
        progress,
        label,
        n_tunes * (iters + 1) if callback is not None else 0,
        n_tunes,
        n_tunes * n_particles * (iters + 1),
        exportable=callback is None,
    )


def tune_timed(
    task: Task,
    key: jax.Array,
    n_particles: int = 10,
    iters: int = 15,
    *,
    variant: str = "standard",
    refine_steps: int = 0,
    progress: Progress | None = None,
    cache: CompileCache = CACHE,
    space: Space | None = None,
) -> tuple[Any, Timing]:
    """Returns (``tune(task, key, …)`` as NumPy, Timing) with compilation timed separately
    (with a ``space``, ``tune``'s ``SpaceResult``).

    One tune takes seconds, so ``progress`` only hears of the compilation and the run, not of
    every iteration: no host callback, so the executable is the same whatever the progress sink.
    """
    progress = progress or Progress()

    def one(task: Task, key: jax.Array) -> Any:
        options = {**TUNE_PINNED, "refine_steps": refine_steps}
        if space is not None:
            return tune(task, key, n_particles, iters, variant=variant, space=space, **options)
        return tune(task, key, n_particles, iters, variant=variant, **options)

    label = f"{variant} PSO, {n_particles} particles × {iters} iterations"
    if refine_steps:
        label += f" + {refine_steps} refinement steps (the gradient compiles slowly: minutes on a CPU)"
    sims = n_particles * (iters + 1)
    return cache.run(
        ("tune", n_particles, iters, variant, refine_steps) + (() if space is None else (space,)),
        one,
        (task, key),
        progress,
        label,
        0,
        1,
        sims,
    )


def _evaluate(params: jax.Array, k_envs: jax.Array, task: Task) -> tuple[Trajectory, dict]:
    traj = jax.vmap(lambda p, k: simulate(p, task.replace(k_env=k)))(params, k_envs)
    return traj, jax.vmap(metrics)(traj)


def evaluate(
    params: Any,
    k_envs: Any,
    task: Task,
    progress: Progress | None = None,
    cache: CompileCache = CACHE,
) -> tuple[Trajectory, dict, Timing]:
    """Returns (trajectories, metrics, Timing) of row i = params[i] at k_envs[i], one vmapped call."""
    progress = progress or Progress()
    args = _evaluate_args(params, k_envs, task)
    n = int(args[0].shape[0])
    (traj, m), timing = cache.run(
        _EVALUATE, _evaluate, args, progress, f"{n} closed-loop simulations", 0, 0, n
    )
    return traj, m, timing


class PaperRun(NamedTuple):
    """Everything one reproduction computed (NumPy arrays; S restarts, K stiffnesses)."""

    config: Config
    standard: TuneResult  # leading axes (S, K): the standard PSO
    comparison: TuneResult  # (S, K): ``config.variant`` (the same object when it is "standard")
    fixed_params: np.ndarray  # (3,) (m, b, k) tuned at FIXED_K_ENV, kept for every k_env
    adaptive_params: np.ndarray  # (K, 3) standard PSO, restart 0, re-tuned per k_env
    fixed: Trajectory  # leading axis K
    adaptive: Trajectory  # leading axis K
    fixed_metrics: dict  # name -> (K,)
    adaptive_metrics: dict  # name -> (K,)
    timings: Timings
    load_average_start: float | None


class _Evaluation(NamedTuple):
    traj: Trajectory
    metrics: dict


def unit(
    units: Path | None, name: str, tp: Any, compute: Callable[[], tuple[Any, Timing]], progress: Progress
) -> tuple[Any, Timing]:
    """Returns (value of type ``tp``, Timing) of the unit of work ``name``: loaded from the folder
    ``units`` when it was finished there (with the Timing of the run that computed it), else
    ``compute()``, kept there (``store``). ``units`` None: computed, not kept."""
    found = store.load_unit(units, name) if units is not None else None
    if found is not None:
        arrays, meta = found
        progress.stage(f"  {name}: loaded (finished by an earlier run)")
        return store.decode(tp, arrays), Timing(*meta["timing"])
    value, timing = compute()
    if units is not None:
        store.save_unit(units, name, store.encode(value), {"timing": list(timing)})
    return value, timing


def run(
    config: Config = Config(),
    progress: Progress | None = None,
    cache: CompileCache = CACHE,
    units: Path | None = None,
) -> PaperRun:
    """Returns the ``PaperRun`` of ``config``: both PSO grids and the fixed/adaptive responses.

    With a ``units`` folder (``store.open_units``) each of its three units of work — the standard
    grid, the comparison grid, the evaluation — is kept there when it finishes and loaded from
    there when an earlier run finished it. A grid is one unit: its restarts and stiffnesses are one
    vmapped call, whose bits are kept by not splitting it."""
    progress = progress or Progress()
    t0 = time.perf_counter()
    load_start = load_average()
    task = config.task()
    k_envs = np.asarray(config.k_envs, dtype=float)
    keys = config.restart_keys()
    variants = list(dict.fromkeys(("standard", config.variant)))
    done = set(store.kept(units)) if units is not None else set()
    if cache.store is not None:  # a second run: load the stored programs side by side
        calls = [
            (_grid_name(config.n_particles, config.iters, v, False), _grid_args(task, k_envs, keys))
            for v in variants
            if f"grid-{v}" not in done
        ]
        if "evaluation" not in done:
            rows = np.zeros((2 * len(k_envs), 3)), np.zeros(2 * len(k_envs))  # the evaluation's shapes
            calls.append((_EVALUATE, _evaluate_args(*rows, task)))
        cache.preload(calls)

    def grid(variant: str) -> tuple[TuneResult, Timing]:
        return unit(
            units,
            f"grid-{variant}",
            TuneResult,
            lambda: tune_grid(task, k_envs, keys, config.n_particles, config.iters, variant, progress, cache),
            progress,
        )

    standard, t_standard = grid("standard")
    t_comparison: Timing | None = None
    comparison = standard
    if config.variant != "standard":
        comparison, t_comparison = grid(config.variant)
    adaptive_params = np.asarray(standard.params[0])
    fixed_params = adaptive_params[config.k_envs.index(FIXED_K_ENV)]
    K = len(k_envs)
    params = np.concatenate([np.broadcast_to(fixed_params, (K, 3)), adaptive_params])

    def evaluation() -> tuple[_Evaluation, Timing]:
        traj, m, timing = evaluate(params, np.concatenate([k_envs, k_envs]), task, progress, cache)
        return _Evaluation(traj, m), timing

    (traj, m), t_sim = unit(units, "evaluation", _Evaluation, evaluation, progress)

    def part(tree: Any, sl: slice) -> Any:
        return jax.tree_util.tree_map(lambda x: x[sl], tree)

    first, second = slice(0, K), slice(K, 2 * K)
    timings = Timings(t_standard, t_comparison, t_sim, time.perf_counter() - t0)
    return PaperRun(
        config,
        standard,
        comparison,
        fixed_params,
        adaptive_params,
        part(traj, first),
        part(traj, second),
        part(m, first),
        part(m, second),
        timings,
        load_start,
    )


# ------------------------------------------------------------------------------------------
# analysis


def settle_iteration(history: Any, rtol: float = SETTLE_RTOL) -> int | None:
    """Returns the first PSO iteration whose gbest is within ``rtol`` of the final gbest
    (0 = the initial swarm), or None if the final gbest is not finite."""
    h = np.asarray(history, dtype=float)
    if not np.isfinite(h[-1]):
        return None
    return int(np.argmax(h <= h[-1] + rtol * abs(h[-1])))


def last_improvement(history: Any) -> int:
    """Returns the last PSO iteration at which gbest decreased (0 if it never did)."""
    h = np.asarray(history, dtype=float)
    better = np.nonzero(h[1:] < h[:-1])[0]
    return int(better[-1] + 1) if better.size else 0


def params_of(x: Any) -> Params:
    """Returns (m, b, k) as a tuple of Python floats."""
    m, b, k = (float(v) for v in np.asarray(x, dtype=float))
    return (m, b, k)


def _floats(x: Any) -> tuple[float, ...]:
    return tuple(float(v) for v in np.asarray(x, dtype=float).ravel())


def _response(params: Any, m: dict, traj: Trajectory, i: int) -> Response:
    values = {name: float(m[name][i]) for name in Metrics._fields}
    return Response(params_of(params), Metrics(**values), bool(np.asarray(traj.failed)[i]))


def _variant_stats(name: str, result: TuneResult, j: int, best_ise: float) -> VariantStats:
    fit = np.asarray(result.fitness[:, j], dtype=float)
    b = int(np.argmin(np.where(np.isfinite(fit), fit, np.inf)))
    return VariantStats(
        variant=name,
        ise_per_restart=_floats(fit),
        median_ise=float(np.median(fit)),
        best_ise=float(fit[b]),
        best_restart=b,
        best_params=params_of(result.params[b, j]),
        restarts_within_10pct=int(np.sum(fit <= best_ise * (1 + OPTIMUM_RTOL))),
        settle_iteration_per_restart=tuple(settle_iteration(h) for h in result.swarm.history_gbest[:, j]),
    )


def _convergence(name: str, result: TuneResult, j: int) -> Convergence:
    h = result.swarm.history_gbest[0, j]
    return Convergence(
        name,
        _floats(h),
        _floats(result.swarm.history_mean[0, j]),
        settle_iteration(h),
        last_improvement(h),
        params_of(result.params[0, j]),
        float(result.fitness[0, j]),
    )


def summarize(rep: PaperRun, extended: bool = False) -> PaperResults:
    """Returns the typed results of a reproduction (what results.json holds)."""
    c = rep.config
    task = c.task()
    x_wall, f_d = float(task.x_wall), float(task.f_desired)
    results = [("standard", rep.standard)]
    if c.variant != "standard":
        results.append((c.variant, rep.comparison))
    rows = []
    for j, k in enumerate(c.k_envs):
        best = min(
            float(np.min(np.where(np.isfinite(r.fitness[:, j]), r.fitness[:, j], np.inf))) for _, r in results
        )
        stats = [_variant_stats(name, r, j, best) for name, r in results]
        rows.append(
            SweepRow(
                k_env=k,
                expected_rest_x=x_wall + f_d / k,
                fixed=_response(rep.fixed_params, rep.fixed_metrics, rep.fixed, j),
                adaptive=_response(rep.adaptive_params[j], rep.adaptive_metrics, rep.adaptive, j),
                standard=stats[0],
                comparison=stats[-1],
                best_ise_any_variant=best,
            )
        )
    j500 = c.k_envs.index(FIXED_K_ENV)
    convergence = tuple(_convergence(name, r, j500) for name, r in results)
    not_worse = [r.adaptive.metrics.ise <= r.fixed.metrics.ise * (1 + 1e-6) for r in rows]
    rest = [abs(r.adaptive.metrics.final_x - r.expected_rest_x) for r in rows]
    checks = Checks(
        adaptive_ise_le_fixed_every_k_env=all(not_worse),
        k_envs_where_adaptive_ise_gt_fixed=tuple(r.k_env for r, ok in zip(rows, not_worse) if not ok),
        m_at_lower_bound=int(np.sum(np.isclose(rep.adaptive_params[:, 0], LOWER[0], rtol=1e-3))),
        fixed_failed_k_envs=tuple(r.k_env for r in rows if r.fixed.failed),
        adaptive_failed_k_envs=tuple(r.k_env for r in rows if r.adaptive.failed),
        max_rest_error=max(rest),
    )
    return PaperResults(
        command=c.command(extended),
        config=c,
        x_wall=x_wall,
        f_desired=f_d,
        dt=float(task.dt),
        bounds=(params_of(LOWER), params_of(UPPER)),
        environment=environment(rep.load_average_start),
        timings=rep.timings,
        rows=tuple(rows),
        convergence=convergence,
        checks=checks,
    )
