"""The paper's experiments (section III, Fig. 3–8) and a stiffness sweep: runs, figures, report.

``reproduce(out, Config())`` is what ``jaxforce reproduce`` calls. It

1. tunes (m, b, k) for every k_env of ``SWEEP_K_ENVS`` and every seed with the standard PSO, in
   one jitted call (``jax.vmap`` over seeds of ``tune_sweep``, itself a ``vmap`` over k_env);
2. does the same with the comparison variant (default: the paper's PSO, eq. 19–22 as printed);
3. simulates, in one vmapped call, the "adaptive" gains (standard PSO, the first seed, re-tuned
   at each k_env) and the "traditional" fixed gains (the adaptive gains at k_env = 500, kept for
   every k_env; DESIGN.md §4), and takes the metrics of ``simulate.metrics``;
4. writes fig3 … fig8, sweep.png, results.json and results.md into ``out``.

Compilation is timed apart from execution with JAX's ahead-of-time API
(``jax.jit(f).lower(...).compile()``); compiled executables are kept per shape and
configuration for the life of the process, so a second run in a notebook does not recompile.
Figures use ``matplotlib.figure.Figure`` directly (no pyplot, no backend switch), so nothing
global changes and it runs headless.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any, Callable, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxforce.pso import VARIANTS
from jaxforce.simulate import Trajectory, metrics, simulate
from jaxforce.task import Task
from jaxforce.tune import LOWER, UPPER, TuneResult, tune, tune_sweep

SWEEP_K_ENVS = (250.0, 500.0, 1000.0, 2000.0, 5000.0, 10000.0)  # N/m
FIXED_K_ENV = 500.0  # N/m: the paper's case, where the "traditional" fixed gains are tuned
RETUNED_K_ENV = 1000.0  # N/m: the paper's changed environment (Fig. 6, 8)
PAPER_SETTLE_ITERATION = 5  # Fig. 3: "the optimized value has been established at the iteration 5th"
SETTLE_RTOL = 0.01  # PSO "settled": gbest within 1 % of its final value
OPTIMUM_RTOL = 0.10  # a seed "found the optimum": ISE within 10 % of the best found at that k_env
QUICK = dict(duration=0.5, n_particles=4, iters=2, n_seeds=2)  # the reduced size of ``--quick``
DPI = 150

FIGURES = {
    "fig3": "fig3_fitness.png",
    "fig4": "fig4_force_k500.png",
    "fig5": "fig5_position_k500.png",
    "fig6": "fig6_force_k1000.png",
    "fig7": "fig7_fixed_k500.png",
    "fig8": "fig8_fixed_k1000.png",
    "sweep": "sweep.png",
}
OUTPUT_FILES = tuple(FIGURES.values()) + ("results.md", "results.json")

METRIC_UNITS = {
    "ise": "N² s", "peak_force": "N", "overshoot_pct": "%", "steady_force": "N",
    "steady_state_error": "N", "settling_time": "s", "contact_time": "s", "final_x": "m",
}


# ------------------------------------------------------------------------------------------
# configuration

@dataclasses.dataclass(frozen=True)
class Config:
    """Sizes of a reproduction run (the paper's by default: 10 particles × 15 iterations, T = 2 s).

    ``variant`` is the PSO compared with the standard one (and shown in Fig. 3); ``n_seeds`` PRNG
    keys ``key(seed), key(seed + 1), …`` are run for both variants; the "adaptive" column uses
    the standard variant with ``key(seed)``. ``k_envs`` must contain 500 and 1000 N/m (Fig. 4–8).
    """

    seed: int = 0
    n_particles: int = 10
    iters: int = 15
    variant: str = "paper"
    n_seeds: int = 8
    duration: float = 2.0  # s
    k_envs: tuple = SWEEP_K_ENVS  # N/m

    def __post_init__(self) -> None:
        for name, low in (("seed", 0), ("n_particles", 1), ("iters", 1), ("n_seeds", 1)):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < low:
                raise ValueError(f"Config.{name} must be an integer >= {low}, got {v!r}")
        if self.variant not in VARIANTS:
            raise ValueError(f"Config.variant must be one of {VARIANTS}, got {self.variant!r}")
        if not isinstance(self.duration, (int, float)) or not math.isfinite(self.duration) \
                or self.duration <= 0:
            raise ValueError(f"Config.duration must be a finite number > 0 (s), got {self.duration!r}")
        ks = tuple(float(k) for k in self.k_envs)
        if not all(math.isfinite(k) and k >= 0 for k in ks):
            raise ValueError(f"Config.k_envs must be finite numbers >= 0 (N/m), got {self.k_envs!r}")
        for k in (FIXED_K_ENV, RETUNED_K_ENV):
            if k not in ks:
                raise ValueError(f"Config.k_envs must contain {k:g} N/m (Fig. 4–8), got {self.k_envs!r}")
        object.__setattr__(self, "k_envs", ks)

    @classmethod
    def quick(cls, **changes: Any) -> "Config":
        """Returns the reduced configuration of ``--quick`` (tests, notebooks), with ``changes``."""
        return cls(**{**QUICK, **changes})

    def task(self) -> Task:
        """Returns the paper's task with this horizon."""
        return Task(duration=float(self.duration))


# ------------------------------------------------------------------------------------------
# progress

class Progress:
    """Silent progress sink; ``StderrProgress`` prints. Methods are called from the host.

    ``active`` sinks get per-iteration PSO updates through ``jax.debug.callback``; silent ones
    compile without the callback, which also lets JAX's persistent compilation cache (when a
    user enables it) store the executable — executables with host callbacks are never cached.
    """

    active = False

    def stage(self, message: str) -> None:
        """A step begins or ends (e.g. "compiling …")."""

    def start(self, label: str, total: int) -> None:
        """A long call begins: ``total`` swarm evaluations are expected."""

    def update(self, iteration: int) -> None:
        """One swarm evaluation finished (PSO ``iteration``, 0 = initial swarm)."""

    def finish(self) -> None:
        """The long call ended."""


class StderrProgress(Progress):
    """Progress on stderr: a self-overwriting bar on a terminal, a line per quarter otherwise."""

    active = True

    def __init__(self, stream: Any = None, width: int = 28) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._label, self._total, self._done, self._iter, self._t0, self._shown = "", 0, 0, 0, 0.0, -1

    def stage(self, message: str) -> None:
        print(message, file=self.stream, flush=True)

    def start(self, label: str, total: int) -> None:
        self._label, self._total, self._done, self._iter = label, total, 0, 0
        self._t0, self._shown = time.perf_counter(), -1
        if total > 0:
            self._draw()
        else:
            print(f"  running {label} ...", file=self.stream, flush=True)

    def update(self, iteration: int) -> None:
        self._done += 1
        self._iter = max(self._iter, int(iteration))
        if self._total > 0:
            self._draw()

    def finish(self) -> None:
        if self.tty and self._total > 0:
            self.stream.write("\n")
        elapsed = time.perf_counter() - self._t0
        if self._total > 0 or elapsed > 1:
            print(f"  done in {elapsed:.1f} s", file=self.stream, flush=True)

    def _draw(self) -> None:
        frac = min(1.0, self._done / self._total)
        text = (f"  {self._label}: PSO iteration {self._iter}, {self._done}/{self._total} swarm "
                f"evaluations, {time.perf_counter() - self._t0:.0f} s")
        if self.tty:
            n = int(round(frac * self.width))
            self.stream.write(f"\r  [{'#' * n}{'.' * (self.width - n)}]{text[1:]}")
            self.stream.flush()
        elif int(frac * 4) > self._shown:
            self._shown = int(frac * 4)
            print(text, file=self.stream, flush=True)


_ACTIVE: list = []  # the Progress of the call now running; read by the PSO callback


def _pso_callback(iteration: Any, gbest_fitness: Any, mean_fitness: Any) -> None:
    # One module-level function (a static, hashable argument of the jitted PSO): the compiled
    # code never changes with the progress sink, which is looked up at call time.
    if _ACTIVE:
        _ACTIVE[-1].update(int(np.asarray(iteration)))


# ------------------------------------------------------------------------------------------
# compiled calls

class Timing(NamedTuple):
    """Wall times of one compiled call (s) and its throughput."""

    compile_s: float  # lower + compile; 0 when the executable was reused
    run_s: float  # execution, to the last result on the host
    n_tunes: int  # PSO runs in the call (0 for simulation calls)
    particle_simulations: int  # closed-loop simulations (n_tunes × n_particles × (iters + 1))
    reused: bool  # the executable came from this process's cache

    @property
    def simulations_per_s(self) -> float:
        """Closed-loop simulations (particles) per second of execution."""
        return self.particle_simulations / self.run_s if self.run_s > 0 else float("nan")

    def as_dict(self) -> dict:
        """Returns the fields and ``particles_per_s`` as plain numbers."""
        return {**self._asdict(), "particles_per_s": self.simulations_per_s}


_COMPILED: dict = {}


def _signature(args: Any) -> tuple:
    leaves, treedef = jax.tree_util.tree_flatten(args)
    return (treedef, tuple((np.shape(x), str(getattr(x, "dtype", type(x).__name__))) for x in leaves),
            bool(jax.config.read("jax_enable_x64")))


def _run_compiled(name: tuple, fn: Callable, args: tuple, progress: Progress, label: str,
                  total_evaluations: int, n_tunes: int = 0,
                  simulations: int = 0) -> tuple[Any, Timing]:
    """Returns (fn(*args) on the host as NumPy, Timing), compiling once per name and signature."""
    key = (name, _signature(args))
    compiled, compile_s, reused = _COMPILED.get(key), 0.0, True
    if compiled is None:
        reused = False
        progress.stage(f"compiling {label} (once per shape; tens of seconds on a CPU) ...")
        t0 = time.perf_counter()
        compiled = jax.jit(fn).lower(*args).compile()
        compile_s = time.perf_counter() - t0
        _COMPILED[key] = compiled
        progress.stage(f"  compiled in {compile_s:.1f} s")
    _ACTIVE.append(progress)
    try:
        progress.start(label, total_evaluations)
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        jax.effects_barrier()  # the progress callbacks have run
        out = jax.tree_util.tree_map(_to_host, out)
        run_s = time.perf_counter() - t0
    finally:
        progress.finish()
        _ACTIVE.pop()
    return out, Timing(compile_s, run_s, n_tunes, simulations, reused)


def _to_host(x: Any) -> Any:
    if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
        return x  # PRNG keys (the swarm's next key) stay JAX arrays
    return np.asarray(x)


def keys_for(seed: int, n_seeds: int) -> jax.Array:
    """Returns the PRNG keys key(seed), …, key(seed + n_seeds − 1) as one (n_seeds,) key array."""
    return jax.vmap(jax.random.key)(jnp.arange(seed, seed + n_seeds))


def tune_grid(task: Task, k_envs: Sequence[float], keys: jax.Array, n_particles: int, iters: int,
              variant: str, progress: Optional[Progress] = None) -> tuple[TuneResult, Timing]:
    """Returns (TuneResult with leading axes (seed, k_env), Timing): every seed × stiffness tuned
    in one jitted call (``jax.vmap`` over keys of ``tune_sweep``, a ``vmap`` over k_env)."""
    progress = progress or Progress()
    k_envs = jnp.asarray(k_envs, dtype=jnp.result_type(float))
    n_tunes = int(keys.shape[0]) * int(k_envs.shape[0])
    callback = _pso_callback if progress.active else None

    def grid(task, k_envs, keys):
        return jax.vmap(lambda key: tune_sweep(task, k_envs, key, n_particles, iters, variant=variant,
                                               callback=callback))(keys)

    label = (f"{variant} PSO, {keys.shape[0]} seeds × {k_envs.shape[0]} stiffnesses × "
             f"{n_particles} particles × {iters} iterations")
    return _run_compiled(("grid", n_particles, iters, variant, progress.active), grid,
                         (task, k_envs, keys), progress, label, n_tunes * (iters + 1), n_tunes,
                         n_tunes * n_particles * (iters + 1))


def tune_timed(task: Task, key: jax.Array, n_particles: int = 10, iters: int = 15, *,
               variant: str = "standard", refine_steps: int = 0,
               progress: Optional[Progress] = None) -> tuple[TuneResult, Timing]:
    """Returns (``tune(task, key, …)`` as NumPy, Timing) with compilation timed separately.

    One tune takes seconds, so ``progress`` only hears of the compilation and the run, not of
    every iteration: no host callback, so the executable is the same whatever the progress sink
    (and JAX's persistent compilation cache can store it).
    """
    progress = progress or Progress()

    def one(task, key):
        return tune(task, key, n_particles, iters, variant=variant, refine_steps=refine_steps)

    label = f"{variant} PSO, {n_particles} particles × {iters} iterations"
    if refine_steps:
        label += f" + {refine_steps} refinement steps (the gradient compiles slowly: minutes on a CPU)"
    sims = n_particles * (iters + 1)
    return _run_compiled(("tune", n_particles, iters, variant, refine_steps), one, (task, key),
                         progress, label, 0, 1, sims)


def _evaluate(params, k_envs, task):
    traj = jax.vmap(lambda p, k: simulate(p, task.replace(k_env=k)))(params, k_envs)
    return traj, jax.vmap(metrics)(traj)


def evaluate(params: Any, k_envs: Sequence[float], task: Task,
             progress: Optional[Progress] = None) -> tuple[Trajectory, dict, Timing]:
    """Returns (trajectories, metrics, Timing) of row i = params[i] at k_envs[i], one vmapped call."""
    progress = progress or Progress()
    params = jnp.asarray(params, dtype=jnp.result_type(float))
    k_envs = jnp.asarray(k_envs, dtype=params.dtype)
    (traj, m), timing = _run_compiled(("evaluate",), _evaluate, (params, k_envs, task), progress,
                                      f"{params.shape[0]} closed-loop simulations", 0, 0,
                                      int(params.shape[0]))
    return traj, m, timing


# ------------------------------------------------------------------------------------------
# the reproduction

class Reproduction(NamedTuple):
    """Everything one run measured (NumPy arrays; S seeds, K stiffnesses)."""

    config: Config
    k_envs: np.ndarray  # (K,) N/m
    seeds: np.ndarray  # (S,) the integer seeds of the keys
    standard: TuneResult  # leading axes (S, K): the standard PSO
    comparison: TuneResult  # (S, K): ``config.variant`` (the same object when it is "standard")
    fixed_params: np.ndarray  # (3,) (m, b, k) tuned at FIXED_K_ENV, kept for every k_env
    adaptive_params: np.ndarray  # (K, 3) standard PSO, seed ``config.seed``, re-tuned per k_env
    fixed: tuple  # (Trajectory with leading K, metrics dict of (K,)) of the fixed gains
    adaptive: tuple  # the same for the adaptive gains
    timings: dict  # name -> Timing
    total_s: float  # wall time of ``run``
    load_average: tuple  # 1-minute load average of the machine at the start and the end (or None)


def _load_average() -> Optional[float]:
    try:
        return os.getloadavg()[0]
    except (AttributeError, OSError):  # not on every platform
        return None


def run(config: Config = Config(), progress: Optional[Progress] = None) -> Reproduction:
    """Returns the ``Reproduction`` of ``config``: both PSO grids and the fixed/adaptive responses."""
    progress = progress or Progress()
    t0 = time.perf_counter()
    load_start = _load_average()
    task = config.task()
    k_envs = np.asarray(config.k_envs, dtype=float)
    keys = keys_for(config.seed, config.n_seeds)
    timings = {}
    standard, timings["standard"] = tune_grid(task, k_envs, keys, config.n_particles, config.iters,
                                              "standard", progress)
    if config.variant == "standard":
        comparison = standard
    else:
        comparison, timings[config.variant] = tune_grid(task, k_envs, keys, config.n_particles,
                                                        config.iters, config.variant, progress)
    i_fixed = config.k_envs.index(FIXED_K_ENV)
    adaptive_params = np.asarray(standard.params[0])
    fixed_params = adaptive_params[i_fixed]
    K = len(k_envs)
    params = np.concatenate([np.broadcast_to(fixed_params, (K, 3)), adaptive_params])
    traj, m, timings["simulate"] = evaluate(params, np.concatenate([k_envs, k_envs]), task, progress)
    split = lambda tree, sl: jax.tree_util.tree_map(lambda x: x[sl], tree)  # noqa: E731
    fixed = (split(traj, slice(0, K)), split(m, slice(0, K)))
    adaptive = (split(traj, slice(K, 2 * K)), split(m, slice(K, 2 * K)))
    return Reproduction(config, k_envs, np.arange(config.seed, config.seed + config.n_seeds),
                        standard, comparison, fixed_params, adaptive_params, fixed, adaptive,
                        timings, time.perf_counter() - t0, (load_start, _load_average()))


def reproduce(out: os.PathLike | str = "results", config: Config = Config(),
              progress: Optional[Progress] = None) -> dict:
    """Runs the reproduction, writes ``OUTPUT_FILES`` into ``out`` and returns the results.json dict."""
    progress = progress or Progress()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rep = run(config, progress)
    progress.stage(f"writing figures and results into {out}/ ...")
    summary_ = summary(rep)
    write_figures(rep, out)
    (out / "results.json").write_text(json.dumps(_jsonable(summary_), indent=1, allow_nan=False) + "\n")
    (out / "results.md").write_text(markdown(summary_))
    return summary_


# ------------------------------------------------------------------------------------------
# analysis

def settle_iteration(history: Any, rtol: float = SETTLE_RTOL) -> Optional[int]:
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


def _num(x: Any) -> Optional[float]:
    x = float(x)
    return x if math.isfinite(x) else None


def _metrics_row(m: dict, i: int) -> dict:
    return {name: _num(v[i]) for name, v in m.items()}


def _variant_stats(result: TuneResult, j: int, best_ise: float, seeds: np.ndarray) -> dict:
    fit = np.asarray(result.fitness[:, j], dtype=float)
    finite = np.where(np.isfinite(fit), fit, np.inf)
    b = int(np.argmin(finite))
    settle = [settle_iteration(h) for h in result.swarm.history_gbest[:, j]]
    return {
        "ise_per_seed": [_num(f) for f in fit],
        "median_ise": _num(np.median(fit)),
        "best_ise": _num(fit[b]),
        "best_seed": int(seeds[b]),
        "best_params": [float(v) for v in result.params[b, j]],
        "seeds_within_10pct": int(np.sum(fit <= best_ise * (1 + OPTIMUM_RTOL))),
        "n_seeds": int(fit.size),
        "settle_iteration_per_seed": settle,
    }


def summary(rep: Reproduction) -> dict:
    """Returns the results.json content: configuration, sweep rows, Fig. 3 data, checks, timing.

    Non-finite numbers (a run that failed, a response that never settles) are None (JSON null).
    """
    c = rep.config
    K = len(rep.k_envs)
    fixed_m, adapt_m = rep.fixed[1], rep.adaptive[1]
    fixed_traj, adapt_traj = rep.fixed[0], rep.adaptive[0]
    variants = ["standard"] + ([c.variant] if c.variant != "standard" else [])
    results = {"standard": rep.standard, c.variant: rep.comparison}
    task = c.task()
    x_wall, f_d = float(task.x_wall), float(task.f_desired)
    rows = []
    for j, k in enumerate(rep.k_envs):
        best = min(float(np.min(np.where(np.isfinite(results[v].fitness[:, j]),
                                         results[v].fitness[:, j], np.inf))) for v in variants)
        rows.append({
            "k_env": float(k),
            "expected_rest_x": x_wall + f_d / float(k) if k > 0 else None,
            "fixed": {"params": [float(v) for v in rep.fixed_params], **_metrics_row(fixed_m, j)},
            "adaptive": {"params": [float(v) for v in rep.adaptive_params[j]],
                         **_metrics_row(adapt_m, j)},
            "variants": {v: _variant_stats(results[v], j, best, rep.seeds) for v in variants},
            "best_ise_any_variant": _num(best),
        })
    i500 = c.k_envs.index(FIXED_K_ENV)
    fig3 = {}
    for v in variants:
        h = results[v].swarm.history_gbest[0, i500]
        fig3[v] = {
            "seed": int(rep.seeds[0]),
            "history_gbest": [_num(x) for x in h],
            "history_mean": [_num(x) for x in results[v].swarm.history_mean[0, i500]],
            "settle_iteration": settle_iteration(h),
            "last_improvement": last_improvement(h),
            "params": [float(x) for x in results[v].params[0, i500]],
            "fitness": _num(results[v].fitness[0, i500]),
        }
    fixed_ise = np.asarray(fixed_m["ise"], dtype=float)
    adapt_ise = np.asarray(adapt_m["ise"], dtype=float)
    not_worse = [bool(a <= f * (1 + 1e-6)) for a, f in zip(adapt_ise, fixed_ise)]
    checks = {
        "adaptive_ise_le_fixed_every_k_env": all(not_worse),
        "k_envs_where_adaptive_ise_gt_fixed": [float(k) for k, ok in zip(rep.k_envs, not_worse) if not ok],
        "adaptive_overshoot_pct_k500": _num(adapt_m["overshoot_pct"][i500]),
        "adaptive_overshoot_pct_k1000": _num(adapt_m["overshoot_pct"][c.k_envs.index(RETUNED_K_ENV)]),
        "fixed_overshoot_pct_k1000": _num(fixed_m["overshoot_pct"][c.k_envs.index(RETUNED_K_ENV)]),
        "m_at_lower_bound": int(np.sum(np.isclose(rep.adaptive_params[:, 0], LOWER[0], rtol=1e-3))),
        "fixed_failed_k_envs": [float(k) for k, f in zip(rep.k_envs, fixed_traj.failed) if f],
        "adaptive_failed_k_envs": [float(k) for k, f in zip(rep.k_envs, adapt_traj.failed) if f],
    }
    return {
        "command": _command(c),
        "config": {**dataclasses.asdict(c), "k_envs": list(c.k_envs), "fixed_k_env": FIXED_K_ENV,
                   "bounds": [list(LOWER), list(UPPER)], "x_wall": float(task.x_wall),
                   "f_desired": float(task.f_desired), "dt": task.dt},
        "environment": {"jax": jax.__version__, "backend": jax.default_backend(),
                        "device": str(jax.devices()[0].device_kind), "cpu_count": os.cpu_count(),
                        "python": platform.python_version(), "platform": platform.platform(),
                        "load_average_start_end": list(rep.load_average)},
        "timing": {**{name: t.as_dict() for name, t in rep.timings.items()}, "total_s": rep.total_s},
        "rows": rows,
        "fig3": fig3,
        "paper_settle_iteration": PAPER_SETTLE_ITERATION,
        "checks": checks,
        "notes": NOTES,
    }


NOTES = {
    "null": "not finite: a failed run (ISE = inf) or a response that never settles",
    "iteration": "PSO iteration 0 is the initial swarm; iteration i >= 1 has moved i times",
    "settle_iteration": f"first iteration with gbest within {SETTLE_RTOL:.0%} of the final gbest",
    "seeds_within_10pct": "seeds whose ISE is within 10 % of the best ISE either variant found at "
                          "this k_env",
    "steady_state_error": "f_d minus the mean force over the last 10 % of the horizon (N)",
    "settling_time": "from the force switch-on until f stays within ±2 % of f_d around its final "
                     "value (s)",
}


def _command(c: Config) -> str:
    d = Config()
    parts = ["jaxforce reproduce"]
    for flag, name in (("--seed", "seed"), ("--particles", "n_particles"), ("--iters", "iters"),
                       ("--variant", "variant"), ("--seeds", "n_seeds"), ("--duration", "duration")):
        if getattr(c, name) != getattr(d, name):
            parts.append(f"{flag} {getattr(c, name)}")
    return " ".join(parts)


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


# ------------------------------------------------------------------------------------------
# results.md

def _f(x: Optional[float], fmt: str = ".3g", none: str = "∞") -> str:
    return none if x is None else format(x, fmt)


def _settling(t: Optional[float]) -> str:
    return "not reached within the horizon" if t is None else f"{t:.2f} s"


def _params_text(p: Sequence[float]) -> str:
    return f"({p[0]:.3g}, {p[1]:.3g}, {p[2]:.3g})"


def sweep_table(s: dict) -> str:
    """Returns the markdown sweep table: fixed vs adaptive per k_env, and the variants' ISE."""
    variants = list(s["rows"][0]["variants"])
    head = ["k_env (N/m)", "adaptive (m, b, k)", "ISE fixed", "ISE adaptive"]
    for v in variants:
        head += [f"ISE {v} PSO median / best", f"{v} seeds ≤ 1.1 × best"]
    head += ["overshoot % fixed / adaptive", "settling s fixed / adaptive",
             "ss error N fixed / adaptive"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in s["rows"]:
        fx, ad = r["fixed"], r["adaptive"]
        cells = [f"{r['k_env']:g}", _params_text(ad["params"]), _f(fx["ise"]), _f(ad["ise"])]
        for v in variants:
            st = r["variants"][v]
            cells += [f"{_f(st['median_ise'])} / {_f(st['best_ise'])}",
                      f"{st['seeds_within_10pct']}/{st['n_seeds']}"]
        cells += [f"{_f(fx['overshoot_pct'], '.1f')} / {_f(ad['overshoot_pct'], '.1f')}",
                  f"{_f(fx['settling_time'], '.2f')} / {_f(ad['settling_time'], '.2f')}",
                  f"{_f(fx['steady_state_error'], '.2f')} / {_f(ad['steady_state_error'], '.2f')}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _claim_text(s: dict) -> list[str]:
    rows = {r["k_env"]: r for r in s["rows"]}
    c = s["config"]
    r1000 = rows[RETUNED_K_ENV]
    fx, ad = r1000["fixed"], r1000["adaptive"]
    out = []
    if fx["ise"] is None:
        out.append(f"At k_env = 1000 N/m the gains tuned at 500 N/m fail (the run leaves the "
                   f"workspace or blows up); re-tuned gains reach ISE {_f(ad['ise'])} N² s.")
    else:
        out.append(
            f"At k_env = 1000 N/m the gains tuned at 500 N/m give ISE {_f(fx['ise'])} N² s with "
            f"{_f(fx['overshoot_pct'], '.1f')} % overshoot; re-tuning by PSO gives ISE "
            f"{_f(ad['ise'])} N² s with {_f(ad['overshoot_pct'], '.1f')} % overshoot "
            f"(ISE × {fx['ise'] / ad['ise']:.2g} for the fixed gains).")
    ratios = []
    for k, r in rows.items():
        if k == FIXED_K_ENV:
            continue
        f_, a_ = r["fixed"]["ise"], r["adaptive"]["ise"]
        ratios.append((k, math.inf if f_ is None else f_ / a_ if a_ else math.nan))
    txt = ", ".join(f"{k:g}: {'failed' if math.isinf(q) else f'× {q:.3g}'}" for k, q in ratios)
    out.append(f"Ratio of fixed to adaptive ISE over the sweep (k_env in N/m): {txt}.")
    over = [r["k_env"] for r in s["rows"]
            if r["fixed"]["overshoot_pct"] is None or r["fixed"]["overshoot_pct"] > 10.0]
    if over:
        out.append(f"The fixed gains first overshoot by more than 10 % at k_env = {over[0]:g} N/m "
                   f"({_f(rows[over[0]]['fixed']['overshoot_pct'], '.0f')} %); at 1000 N/m their "
                   f"settling time is {_settling(fx['settling_time'])} against "
                   f"{_settling(ad['settling_time'])} re-tuned.")
    else:
        out.append("The fixed gains never overshoot by more than 10 % over this sweep.")
    ch = s["checks"]
    if ch["adaptive_ise_le_fixed_every_k_env"]:
        out.append("Adaptive ISE ≤ fixed ISE at every k_env of the sweep (equal at 500 N/m by "
                   "construction).")
    else:
        out.append("Adaptive ISE is *higher* than fixed ISE at k_env = "
                   + ", ".join(f"{k:g}" for k in ch["k_envs_where_adaptive_ise_gt_fixed"])
                   + " N/m: the standard PSO with this seed and swarm size did not find gains as "
                     "good as the 500 N/m ones there (a search failure, not a modelling one; see "
                     "the per-seed columns).")
    variants = list(s["rows"][0]["variants"])
    for v in variants:
        hits = sum(r["variants"][v]["seeds_within_10pct"] for r in s["rows"])
        n = sum(r["variants"][v]["n_seeds"] for r in s["rows"])
        r500 = rows[FIXED_K_ENV]["variants"][v]
        out.append(f"The {v} PSO ({c['n_particles']} particles × {c['iters']} iterations) ended "
                   f"within 10 % of the best ISE found at that stiffness in {hits} of {n} "
                   f"(seed, k_env) runs; at 500 N/m in {r500['seeds_within_10pct']} of "
                   f"{r500['n_seeds']} seeds (median ISE {_f(r500['median_ise'])}, best "
                   f"{_f(r500['best_ise'])} N² s).")
    missed = [(r["k_env"], r["variants"]["standard"]) for r in s["rows"]
              if r["variants"]["standard"]["seeds_within_10pct"] < r["variants"]["standard"]["n_seeds"]]
    if missed:
        out.append("The standard PSO is not immune at this swarm size: "
                   + "; ".join(f"at {k:g} N/m {st['seeds_within_10pct']} of {st['n_seeds']} seeds "
                               f"came within 10 %" for k, st in missed)
                   + ". Where the adaptive column (one seed) is above the best seed, more "
                     "particles, more iterations or `refine_steps` would lower it further.")
    if c["variant"] != "standard":
        v = c["variant"]
        worse = [r["k_env"] for r in s["rows"]
                 if (r["variants"][v]["median_ise"] or math.inf) >
                 (r["variants"]["standard"]["median_ise"] or math.inf) * (1 + OPTIMUM_RTOL)]
        out.append(
            f"So the paper's qualitative claim — re-tuning (m, b, k) for the new environment beats "
            f"keeping the old gains — is reproduced by the closed loop itself, whichever optimiser "
            f"finds the gains; but with the PSO as printed (inertia growing to 2.4, r = U(0,1)/2, "
            f"no velocity clamp) the outcome of a single run depends strongly on the seed: its "
            f"median ISE is more than 10 % above the standard PSO's at {len(worse)} of "
            f"{len(s['rows'])} stiffnesses"
            + (f" ({', '.join(f'{k:g}' for k in worse)} N/m)" if worse else "")
            + ". A figure from one such run shows what that seed found, not what the method "
              "reliably delivers; the comparison in the paper holds with a standard PSO.")
    return out


def markdown(s: dict) -> str:
    """Returns results.md: the sweep table, timing, PSO convergence, physics checks and the claim."""
    c, t, ch = s["config"], s["timing"], s["checks"]
    rows = {r["k_env"]: r for r in s["rows"]}
    env = s["environment"]
    L = [f"# Reproduction of the paper's experiments\n",
         f"Generated by `{s['command']}` (jaxforce, JAX {env['jax']}, backend {env['backend']}"
         f"{'' if env['device'] == env['backend'] else ' (' + env['device'] + ')'}, "
         f"{env['cpu_count']} CPU cores). Task: the paper's (section III) — "
         f"PUMA 560, wall at x = {c['x_wall']} m, f_d = {c['f_desired']:g} N, T = {c['duration']:g} s, "
         f"dt = {c['dt']:g} s; PSO {c['n_particles']} particles × {c['iters']} iterations over "
         f"[0.1, 1000]³, {c['n_seeds']} seeds ({c['seed']} … {c['seed'] + c['n_seeds'] - 1}).\n",
         "**Adaptive** = (m, b, k) re-tuned by the standard PSO (log-space search, seed "
         f"{c['seed']}) at each k_env. **Fixed** (\"traditional impedance control\", DESIGN.md §4) = "
         f"the adaptive gains of k_env = {FIXED_K_ENV:g} N/m, "
         f"{_params_text(rows[FIXED_K_ENV]['fixed']['params'])}, kept for every k_env — so both "
         "columns coincide at 500 N/m. Columns per PSO variant are over all seeds (median / best "
         "ISE, and how many seeds ended within 10 % of the best ISE either variant found there).\n",
         "## Stiffness sweep\n", sweep_table(s),
         "ISE in N² s; ∞ = the run failed (left the workspace) or never settled; settling = from "
         "the force switch-on until f stays within ±2 % of f_d around its final value; ss error = "
         "f_d − mean force over the last 10 % of the horizon.\n",
         "## What it means for the paper's claim\n"]
    L += [f"- {line}" for line in _claim_text(s)]
    L.append("")
    L.append("## PSO convergence (Fig. 3) vs the paper's \"iteration 5\"\n")
    L.append(f"Iteration 0 is the initial swarm; \"settled\" = first iteration whose gbest is "
             f"within {SETTLE_RTOL:.0%} of the final gbest. The paper reports iteration "
             f"{s['paper_settle_iteration']}.\n")
    L.append("| run (k_env = 500 N/m) | settled at | last improvement | final ISE (N² s) | (m, b, k) |")
    L.append("|---|---|---|---|---|")
    for v, d in s["fig3"].items():
        L.append(f"| {v} PSO, seed {d['seed']} | {d['settle_iteration']} of {c['iters']} | "
                 f"{d['last_improvement']} | {_f(d['fitness'])} | {_params_text(d['params'])} |")
    for v, st in rows[FIXED_K_ENV]["variants"].items():
        its = [i for i in st["settle_iteration_per_seed"] if i is not None]
        if its:
            L.append(f"| {v} PSO, median over {st['n_seeds']} seeds | {np.median(its):g} of "
                     f"{c['iters']} | | {_f(st['median_ise'])} (median) | |")
    L.append("")
    paper_it = s["paper_settle_iteration"]
    words = []
    for v, d in s["fig3"].items():
        i = d["settle_iteration"]
        if i is None:
            words.append(f"the {v} PSO (seed {d['seed']}) found no finite ISE")
            continue
        rel = "later than" if i > paper_it else "earlier than" if i < paper_it else "at"
        words.append(f"the {v} PSO (seed {d['seed']}) settles at iteration {i}, {rel} the paper's "
                     f"{paper_it}, at ISE {_f(d['fitness'])} N² s")
    L.append("At 500 N/m " + "; ".join(words) + ". A gbest that stops improving early is not the "
             "same as a good optimum: compare the final ISE of each run with the best in the sweep "
             "table.\n")
    L.append("## Expected physics, checked\n")
    L.append(f"- Overshoot of the tuned force: {_f(ch['adaptive_overshoot_pct_k500'], '.2f')} % at "
             f"500 N/m and {_f(ch['adaptive_overshoot_pct_k1000'], '.2f')} % at 1000 N/m after "
             f"re-tuning (the paper: a smooth rise, Fig. 4 and 6); the fixed gains at 1000 N/m: "
             f"{_f(ch['fixed_overshoot_pct_k1000'], '.2f')} %.")
    big = [r for r in s["rows"] if (r["adaptive"]["overshoot_pct"] or 0.0) > 10.0]
    if big:
        L.append("- Even re-tuned, the force overshoots by more than 10 % at k_env = "
                 + ", ".join(f"{r['k_env']:g} N/m ({_f(r['adaptive']['overshoot_pct'], '.0f')} %)"
                             for r in big)
                 + ": on a stiff wall the lowest ISE this PSO found comes with overshoot (the ISE "
                   "of eq. 23 does not penalise overshoot by itself).")
    L.append(f"- m is on its lower bound (0.1 kg) at {ch['m_at_lower_bound']} of {len(s['rows'])} "
             "stiffnesses: a light virtual mass tracks best (DESIGN.md §2); the adaptation is in b and k.")
    rest = "; ".join(
        f"{r['k_env']:g}: {_f(r['adaptive']['final_x'], '.4f')} vs {_f(r['expected_rest_x'], '.4f')}"
        for r in s["rows"])
    L.append(f"- Rest position (Fig. 5): the tool should come to rest near x_wall + f_d/k_env. "
             f"Final tool x (adaptive) vs that, in m: {rest}. (With the impedance spring k the "
             f"exact rest force is k_env f_d/(k_env + k), slightly below f_d, and at short "
             f"horizons the response may not have settled.)")
    if ch["fixed_failed_k_envs"]:
        L.append("- The fixed gains fail (the tool bounces off and leaves the 0.3 m workspace "
                 "box, or the state goes non-finite) at k_env = "
                 + ", ".join(f"{k:g}" for k in ch["fixed_failed_k_envs"]) + " N/m.")
    if ch["adaptive_failed_k_envs"]:
        L.append("- The adaptive gains fail at k_env = "
                 + ", ".join(f"{k:g}" for k in ch["adaptive_failed_k_envs"]) + " N/m.")
    L.append("")
    L.append("## Timing\n")
    L.append("Compilation is timed apart from execution (`jax.jit(f).lower(...).compile()`); "
             "particles/s = closed-loop simulations of the whole horizon per second of execution.\n")
    L.append("| call | compile (s) | run (s) | PSO runs | simulations | particles/s |")
    L.append("|---|---|---|---|---|---|")
    for name, d in t.items():
        if name == "total_s":
            continue
        L.append(f"| {name}{' (reused)' if d['reused'] else ''} | {d['compile_s']:.1f} | "
                 f"{d['run_s']:.1f} | {d['n_tunes']} | {d['particle_simulations']} | "
                 f"{_f(d['particles_per_s'], '.0f', '—')} |")
    load = env.get("load_average_start_end") or [None, None]
    load_text = "" if None in load else (
        f" The machine's 1-minute load average was {load[0]:.1f} at the start and {load[1]:.1f} at "
        f"the end, on {env['cpu_count']} cores: other work on the machine slows every number here.")
    L.append(f"\nTotal wall time {t['total_s']:.0f} s.{load_text}\n")
    L.append("## Figures\n")
    L.append("fig3_fitness.png (Fig. 3), fig4_force_k500.png, fig5_position_k500.png, "
             "fig6_force_k1000.png (adaptive), fig7_fixed_k500.png, fig8_fixed_k1000.png (fixed), "
             "sweep.png.\n")
    return "\n".join(L)


# ------------------------------------------------------------------------------------------
# figures

def _figure(n_rows: int = 1, n_cols: int = 1, size: tuple = (7.0, 4.2)):
    from matplotlib.figure import Figure  # Figure directly: no pyplot, no global backend

    fig = Figure(figsize=size, dpi=DPI, layout="constrained")
    axes = fig.subplots(n_rows, n_cols, squeeze=False)
    return fig, axes


def params_label(p: Sequence[float]) -> str:
    """Returns '(m, b, k) = (… kg, … N s/m, … N/m)'."""
    return f"(m, b, k) = ({p[0]:.3g} kg, {p[1]:.3g} N s/m, {p[2]:.3g} N/m)"


def _row(tree: Any, i: int) -> Any:
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[i], tree)


def force_figure(traj: Trajectory, title: str, overlay: Optional[Trajectory] = None,
                 overlay_label: str = ""):
    """Returns a Figure of the contact force f(t) with f_r(t) and f_d (paper Fig. 4, 6–8)."""
    fig, ax = _figure()
    ax = ax[0, 0]
    t = np.asarray(traj.t)
    ax.plot(t, traj.f, color="C0", lw=1.6, label="contact force f")
    ax.plot(t, traj.f_ref, color="C1", ls="--", lw=1.2, label="reference f_r = Gr(s) f_d")
    ax.axhline(float(traj.f_desired), color="0.4", ls=":", lw=1.0,
               label=f"f_d = {float(traj.f_desired):g} N")
    if overlay is not None:
        ax.plot(overlay.t, overlay.f, color="C2", lw=1.0, alpha=0.8, label=overlay_label)
    ax.set_xlabel("time t (s)")
    ax.set_ylabel("force (N)")
    ax.set_xlim(t[0], t[-1])
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    return fig


def position_figure(traj: Trajectory, k_env: float, title: str):
    """Returns a Figure of the tool x(t) with x_wall, the ramp x_r, the command x_c and the
    expected rest x_wall + f_d/k_env (paper Fig. 5)."""
    fig, ax = _figure()
    ax = ax[0, 0]
    t = np.asarray(traj.t)
    x_wall, f_d = float(traj.x_wall), float(traj.f_desired)
    ax.plot(t, traj.tool[:, 0], color="C0", lw=1.6, label="tool x")
    ax.plot(t, traj.x_ref, color="C1", ls="--", lw=1.2, label="approach ramp x_r")
    ax.plot(t, traj.x_cmd, color="C3", lw=0.9, alpha=0.8, label="commanded x_c = x_r + Δx")
    ax.axhline(x_wall, color="0.3", lw=1.0, label=f"wall x_e = {x_wall:g} m")
    if k_env > 0:
        ax.axhline(x_wall + f_d / k_env, color="0.4", ls=":", lw=1.0,
                   label=f"x_e + f_d/k_env = {x_wall + f_d / k_env:.3f} m")
    ax.set_xlabel("time t (s)")
    ax.set_ylabel("x position (m)")
    ax.set_xlim(t[0], t[-1])
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    return fig


def response_figure(traj: Trajectory, k_env: float, params: Sequence[float]):
    """Returns a two-panel Figure (force, position) of one simulation (``jaxforce simulate --plot``)."""
    fig, axes = _figure(2, 1, (7.0, 6.0))
    t = np.asarray(traj.t)
    a, b = axes[0, 0], axes[1, 0]
    a.plot(t, traj.f, lw=1.6, label="contact force f")
    a.plot(t, traj.f_ref, ls="--", lw=1.2, label="reference f_r")
    a.axhline(float(traj.f_desired), color="0.4", ls=":", label=f"f_d = {float(traj.f_desired):g} N")
    a.set_ylabel("force (N)")
    a.set_title(f"k_env = {k_env:g} N/m\n{params_label(params)}", fontsize=9)
    b.plot(t, traj.tool[:, 0], lw=1.6, label="tool x")
    b.plot(t, traj.x_ref, ls="--", lw=1.2, label="ramp x_r")
    b.axhline(float(traj.x_wall), color="0.3", lw=1.0, label=f"wall x_e = {float(traj.x_wall):g} m")
    b.set_ylabel("x position (m)")
    b.set_xlabel("time t (s)")
    for ax in (a, b):
        ax.set_xlim(t[0], t[-1])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    return fig


def fitness_figure(s: dict, rep: Optional[Reproduction] = None):
    """Returns Fig. 3: gbest ISE per PSO iteration (k_env = 500) with the swarm's mean, for the
    comparison variant (seed ``config.seed``), the standard PSO, and thin lines for other seeds."""
    fig, ax = _figure()
    ax = ax[0, 0]
    variants = list(s["fig3"])
    main = variants[-1]  # the comparison variant (the paper's by default)
    colours = {main: "C3", "standard": "C0"}
    if rep is not None:
        i500 = rep.config.k_envs.index(FIXED_K_ENV)
        res = {"standard": rep.standard, main: rep.comparison}
        for v in variants:
            hist = np.asarray(res[v].swarm.history_gbest[1:, i500], dtype=float)
            for h in hist:
                ax.plot(np.arange(h.size), np.where(np.isfinite(h), h, np.nan), color=colours[v],
                        lw=0.6, alpha=0.3)
    for v in variants:
        d = s["fig3"][v]
        g = np.array([np.nan if x is None else x for x in d["history_gbest"]])
        m = np.array([np.nan if x is None else x for x in d["history_mean"]])
        it = np.arange(g.size)
        ax.plot(it, g, color=colours[v], lw=2.0, marker="o", ms=3,
                label=f"{v} PSO gbest (seed {d['seed']}): {_params_text(d['params'])}")
        ax.plot(it, m, color=colours[v], lw=1.0, ls=":",
                label=f"{v} PSO swarm mean (finite ISE; gap: every particle failed)")
        if d["settle_iteration"] is not None:
            ax.axvline(d["settle_iteration"], color=colours[v], lw=0.8, ls="--", alpha=0.6,
                       label=f"{v} PSO settled (within 1 %): iteration {d['settle_iteration']}")
    ax.axvline(s["paper_settle_iteration"], color="0.3", lw=1.0, ls="-.",
               label=f"paper: settled at iteration {s['paper_settle_iteration']}")
    if rep is not None and rep.config.n_seeds > 1:
        ax.plot([], [], color="0.5", lw=0.6, alpha=0.5, label="other seeds (gbest)")
    ax.set_yscale("log")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.set_xlabel("PSO iteration (0 = initial swarm)")
    ax.set_ylabel("fitness ISE = ∫(f_r − f)² dt (N² s)")
    d = s["fig3"][main]
    ax.set_title(f"Fig. 3 — PSO fitness, k_env = {FIXED_K_ENV:g} N/m; {main} PSO seed {d['seed']} →\n"
                 f"{params_label(d['params'])}", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="upper right")
    return fig


def sweep_figure(s: dict):
    """Returns the sweep figure: ISE, overshoot and the tuned gains against k_env (log axes)."""
    fig, axes = _figure(1, 3, (13.0, 4.2))
    ks = np.array([r["k_env"] for r in s["rows"]])
    get = lambda col, key: np.array([np.nan if r[col][key] is None else r[col][key]  # noqa: E731
                                     for r in s["rows"]])
    a, b, c = axes[0]
    a.plot(ks, get("fixed", "ise"), "s-", color="C3", label=f"fixed (tuned at {FIXED_K_ENV:g} N/m)")
    a.plot(ks, get("adaptive", "ise"), "o-", color="C0", label="adaptive (standard PSO, re-tuned)")
    for i, v in enumerate(s["rows"][0]["variants"]):
        med = np.array([np.nan if r["variants"][v]["median_ise"] is None else r["variants"][v]["median_ise"]
                        for r in s["rows"]])
        best = np.array([np.nan if r["variants"][v]["best_ise"] is None else r["variants"][v]["best_ise"]
                         for r in s["rows"]])
        colour = "C0" if v == "standard" else "C1"
        a.plot(ks, med, "^--", color=colour, lw=0.9, alpha=0.8, label=f"{v} PSO, median of seeds")
        a.plot(ks, best, "v:", color=colour, lw=0.9, alpha=0.8, label=f"{v} PSO, best of seeds")
    a.set_yscale("log")
    a.set_ylabel("ISE (N² s)")
    a.set_title("ISE vs wall stiffness (failed runs not drawn)", fontsize=9)
    b.plot(ks, get("fixed", "overshoot_pct"), "s-", color="C3", label="fixed")
    b.plot(ks, get("adaptive", "overshoot_pct"), "o-", color="C0", label="adaptive")
    b.set_ylabel("force overshoot (%)")
    b.set_title("Overshoot of the contact force", fontsize=9)
    P = np.array([r["adaptive"]["params"] for r in s["rows"]])
    for j, (name, unit) in enumerate((("m", "kg"), ("b", "N s/m"), ("k", "N/m"))):
        c.plot(ks, P[:, j], "o-", label=f"{name} ({unit})")
    c.set_yscale("log")
    c.set_ylabel("tuned parameter (SI units)")
    c.set_title("Adaptive (m, b, k) per stiffness", fontsize=9)
    for ax in (a, b, c):
        ax.set_xscale("log")
        ax.set_xlabel("wall stiffness k_env (N/m)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.suptitle(f"Stiffness sweep: fixed gains {params_label(s['rows'][0]['fixed']['params'])} vs "
                 f"PSO re-tuned", fontsize=10)
    return fig


def figures(rep: Reproduction, s: Optional[dict] = None) -> dict:
    """Returns {name: Figure} for FIGURES (fig3 … fig8, sweep)."""
    s = s if s is not None else summary(rep)
    c = rep.config
    i500, i1000 = c.k_envs.index(FIXED_K_ENV), c.k_envs.index(RETUNED_K_ENV)
    fixed, adaptive = rep.fixed[0], rep.adaptive[0]
    fp, ap = rep.fixed_params, rep.adaptive_params
    return {
        "fig3": fitness_figure(s, rep),
        "fig4": force_figure(_row(adaptive, i500), f"Fig. 4 — contact force after PSO tuning, "
                             f"k_env = 500 N/m\n{params_label(ap[i500])}"),
        "fig5": position_figure(_row(adaptive, i500), 500.0, f"Fig. 5 — tool position, PSO-tuned, "
                                f"k_env = 500 N/m\n{params_label(ap[i500])}"),
        "fig6": force_figure(_row(adaptive, i1000), f"Fig. 6 — contact force, re-tuned by PSO, "
                             f"k_env = 1000 N/m\n{params_label(ap[i1000])}"),
        "fig7": force_figure(_row(fixed, i500), f"Fig. 7 — fixed impedance (tuned here, so = Fig. 4), "
                             f"k_env = 500 N/m\n{params_label(fp)}"),
        "fig8": force_figure(_row(fixed, i1000), f"Fig. 8 — fixed impedance (tuned at 500 N/m), "
                             f"k_env = 1000 N/m\n{params_label(fp)}",
                             overlay=_row(adaptive, i1000),
                             overlay_label=f"re-tuned at 1000 N/m (Fig. 6): {_params_text(ap[i1000])}"),
        "sweep": sweep_figure(s),
    }


def write_figures(rep: Reproduction, out: os.PathLike | str, s: Optional[dict] = None) -> list[Path]:
    """Writes the FIGURES PNGs (150 dpi) into ``out``; returns their paths."""
    out = Path(out)
    paths = []
    for name, fig in figures(rep, s).items():
        path = out / FIGURES[name]
        fig.savefig(path, dpi=DPI)
        paths.append(path)
    return paths
