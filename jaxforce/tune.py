"""Where the optimiser meets the robot: PSO (and optional optax refinement) of the impedance
parameters (m, b, k) on a closed-loop objective (the ISE of eq. 23 by default; ``objectives``).

``pso`` knows nothing about robots and ``simulate`` nothing about PSO; this module joins them.
Each PSO iteration evaluates the whole swarm with one ``jax.vmap`` of the closed-loop scan
(``swarm_ise``: one jitted call, each device's particles a slice at a time). ``tune`` (one swarm)
and ``tune_sweep`` have their program compiled by a helper process with XLA CPU's multi-output
fusion when this process does not have it (``fusion.call``).
Defaults: the standard PSO in log10 space over the paper's bounds [0.1, 1000]³ with 80 particles
× 10 iterations — chosen by ``benchmarks/tune_study.py`` for finding the best known ISE at every
stiffness of the sweep, where the paper's 10 × 15 swarm often ends in a worse basin on stiff
walls. It runs 880 closed loops (80 particles × 11 evaluations) against 160 for 10 × 15.
``variant="paper"`` runs eq. 19–22 as printed.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import warnings
from collections.abc import Callable
from typing import Any, NamedTuple, overload

import jax
import jax.numpy as jnp
import numpy as np

from jaxforce import fusion, mesh, objectives, pso, refine
from jaxforce import space as space_module
from jaxforce._checks import check_samples, is_concrete
from jaxforce.simulate import _ise
from jaxforce.task import Task, check_dtype, failure_hint

N_PARTICLES, ITERS = 80, 10  # tune's default swarm (benchmarks/tune_study.py); the paper's: 10 × 15
LOWER = (0.1, 0.1, 0.1)  # paper section III: lower limit of m, b, k
UPPER = (1000.0, 1000.0, 1000.0)  # upper limit


class TuneResult(NamedTuple):
    """Outcome of ``tune`` (leading batch axes when vmapped)."""

    params: jax.Array  # (3,) tuned (m, b, k): kg, N s/m, N/m
    fitness: jax.Array  # () objective of ``params`` (the ISE by default, N² s)
    pso_fitness: jax.Array  # () objective after PSO, before refinement
    swarm: pso.PSOResult  # per-iteration PSO history
    refine_history: jax.Array | None  # (refine_steps + 1,) objective during refinement, or None

    @property
    def all_failed(self) -> jax.Array:
        """() bool (batched like ``fitness``): no particle ever had a finite ISE, so ``params``
        mean nothing; ``task.failure_hint(task)`` says what commonly causes it."""
        return jnp.isposinf(jnp.asarray(self.pso_fitness))


class SpaceResult(NamedTuple):
    """Outcome of ``tune`` with a ``space`` (leading batch axes when vmapped): ``TuneResult``'s
    fields, with ``params`` the tuned values of the space's entries in its order, and ``values``."""

    params: jax.Array  # (d,) tuned values of the space's entries, in their units
    fitness: jax.Array  # () objective of ``params``
    pso_fitness: jax.Array  # () objective after PSO, before refinement
    swarm: pso.PSOResult  # per-iteration PSO history, positions as values of the entries
    refine_history: jax.Array | None  # (refine_steps + 1,) objective during refinement, or None
    values: dict[str, jax.Array]  # {entry name: tuned value} in the space's order (``tune``,
    # ``tune_sweep``); a dict that JAX flattens (jit, tree.map) comes back with its keys sorted

    @property
    def all_failed(self) -> jax.Array:
        """() bool (batched like ``fitness``): no particle ever had a finite objective."""
        return jnp.isposinf(jnp.asarray(self.pso_fitness))


LANES = 8  # float32 lanes of XLA CPU's vector loops (AVX2); a remainder runs one particle at a time
# Particles per device that one vmapped run of the loop takes at a time (``swarm_ise``).
CHUNK = 1000


def swarm_ise(positions: jax.Array, task: Task, chunk: int | None = None) -> jax.Array:
    """Returns the (n,) ISE of every particle: one vmapped closed loop, run over each device's
    part of the swarm at most ``chunk`` particles at a time (None: ``CHUNK`` on CPU devices; a
    GPU takes each part whole, its threads wanting the widest batch).

    The rows are taken as ``pso`` splits a swarm over the devices (``mesh.swarm_mesh``: equal
    blocks, or one block when it is not split); each block is cut into k equal slices of at most
    ``chunk`` particles, a multiple of ``LANES`` (padded with copies of the block's first particle,
    dropped), and ``lax.map`` runs the vmapped loop over the k slices, the slices of every block
    side by side. Each particle's loop runs alone, so neither padding nor slicing changes a value,
    bit for bit. Why slices: a step of the loop keeps hundreds of per-particle buffers live, and
    at several thousand particles per device they no longer fit the core's caches; the loop then
    runs at the speed of memory (``benchmarks/RESULTS.md``, float64 the most). Why ``LANES``: on
    a CPU 16 particles cost less per step than 10 (the paper's 10 × 15 tune: ~10 % less time).
    """
    run = lambda xs: jax.vmap(_ise, in_axes=(0, None))(xs, task)  # noqa: E731
    return sliced(run, positions, chunk)


def sliced(
    run: Callable[[jax.Array], jax.Array], positions: jax.Array, chunk: int | None = None
) -> jax.Array:
    """Returns ``run(positions)`` (n,) computed as ``swarm_ise`` computes its swarm: each device's
    block of rows cut into slices of at most ``chunk`` rows, ``run`` (a vmapped one-row function
    of a (w, d) slice) mapped over them. Each row runs alone, so the slicing changes no value."""
    if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1):
        raise ValueError(f"chunk must be None or an integer >= 1 (particles per slice), got {chunk!r}")
    n = positions.shape[0]
    swarm, blocks, rows = mesh.layout(n)  # pso.evaluate's blocks
    if chunk is None:
        device = jax.devices()[0] if swarm is None else swarm.devices.flat[0]
        chunk = CHUNK if device.platform == "cpu" else rows
    k = max(1, -(-rows // chunk))  # slices per block
    width = -(-rows // (k * LANES)) * LANES  # particles per slice
    x = _pad(positions, blocks * rows).reshape(blocks, rows, -1)
    x = jax.vmap(_pad, (0, None))(x, k * width).reshape(blocks, k, width, -1)
    x = x.transpose(1, 0, 2, 3).reshape(k, blocks * width, -1)  # slice i of every block: x[i]
    f = run(x[0])[None] if k == 1 else jax.lax.map(run, x)  # (k, blocks·width)
    f = f.reshape(k, blocks, width).transpose(1, 0, 2).reshape(blocks, k * width)
    return f[:, :rows].reshape(blocks * rows)[:n]


def _pad(x: jax.Array, size: int) -> jax.Array:
    """Returns ``x`` with copies of its first row appended up to ``size`` rows."""
    return jnp.concatenate([x, jnp.broadcast_to(x[:1], (size - x.shape[0], *x.shape[1:]))])


@functools.lru_cache(maxsize=64)
def fitness_fns(objective: objectives.Objective) -> tuple[Callable, Callable]:
    """Returns (swarm fitness, one-particle fitness) of ``objective``, what ``tune`` minimises:
    ``swarm(positions (n, 3), task) -> (n,)`` and ``one(params (3,), task) -> ()``; for
    ``objectives.ise`` the ISE's own fast path (``swarm_ise``, ``simulate``'s jitted ISE). Cached,
    so the same objective gives the same static functions (and compiled programs)."""
    if objective is objectives.ise:
        return swarm_ise, _ise

    def one(params: jax.Array, task: Task) -> jax.Array:
        return objectives.fitness(params, task, objective)

    def swarm(positions: jax.Array, task: Task) -> jax.Array:
        return jax.vmap(one, in_axes=(0, None))(positions, task)

    return swarm, one


@functools.lru_cache(maxsize=64)
def space_fitness_fns(objective: objectives.Objective, structure: tuple) -> tuple[Callable, Callable]:
    """Returns (swarm fitness, one-particle fitness) of ``objective`` over a space of this
    ``structure`` (``Space.structure``): ``one(values (d,), task, base) -> ()`` runs the closed
    loop on ``Space.apply``'s (params, Task); ``swarm(positions (n, d), task, base, lower,
    upper) -> (n,)`` maps search-box positions to values (``space.to_values``) and evaluates them
    as ``swarm_ise`` slices its swarm. Cached: the same objective and structure, the same
    functions and compiled programs."""
    _, one_fitness = fitness_fns(objective)

    def one(values: jax.Array, task: Task, base: jax.Array) -> jax.Array:
        params, t = space_module.apply(structure, values, task, base)
        return one_fitness(params, t)

    def swarm(
        positions: jax.Array, task: Task, base: jax.Array, lower: jax.Array, upper: jax.Array
    ) -> jax.Array:
        values = space_module.to_values(positions, structure, lower, upper)
        run = lambda xs: jax.vmap(one, in_axes=(0, None, None))(xs, task, base)  # noqa: E731
        return sliced(run, values)

    return swarm, one


def _tune(
    task: Task,
    key: jax.Array,
    n_particles: int,
    iters: int,
    variant: str,
    log_space: bool,
    boundary: str,
    refine_steps: int,
    lower,
    upper,
    callback: Callable | None,
    learning_rate: float,
    objective: objectives.Objective,
    restarts: int,
    space: space_module.Space | None = None,
) -> TuneResult:
    dtype = jnp.result_type(float)
    lower = jnp.asarray(lower, dtype=dtype)
    upper = jnp.asarray(upper, dtype=dtype)
    if space is None:  # the (m, b, k) box: PSO over the values themselves (or their log10)
        swarm_fitness, one_fitness = fitness_fns(objective)
        box, scales = (lower, upper), None
        args: tuple = (task,)
        refine_args: tuple = (task,)
    else:  # PSO over the search box (log10 or linear per entry); the fitness maps it to values
        swarm_fitness, one_fitness = space_fitness_fns(objective, space.structure)
        base = space.base_params(dtype)
        box, args, refine_args = space.search_box(dtype), (task, base, lower, upper), (task, base)
        scales, log_space = space.scales, False

    def run(key: jax.Array) -> pso.PSOResult:
        return pso.minimize(
            swarm_fitness,
            key,
            box[0],
            box[1],
            n_particles,
            iters,
            args=args,
            variant=variant,
            log_space=log_space,
            boundary=boundary,
            callback=callback,
            fused=True,
        )

    if restarts == 1:
        swarm = run(key)
    else:
        # independent swarms in one vmap (restarts × particles closed loops per iteration); the best wins
        swarms = jax.vmap(run)(jax.random.split(key, restarts))
        best = jnp.argmin(swarms.best_fitness)
        swarm = jax.tree.map(lambda a: a[best], swarms)
    if space is not None:
        to_values = functools.partial(
            space_module.to_values, space_structure=space.structure, lower=lower, upper=upper
        )
        swarm = swarm._replace(
            best_position=to_values(swarm.best_position), history_positions=to_values(swarm.history_positions)
        )
    params, fitness, history = swarm.best_position, swarm.best_fitness, None
    if refine_steps > 0:
        r = refine.refine(
            one_fitness,
            params,
            lower,
            upper,
            args=refine_args,
            steps=refine_steps,
            learning_rate=learning_rate,
            scales=scales,
        )
        # The refinement re-evaluates the PSO's best with the one-particle program, whose rounding
        # differs from the swarm's: its "never worse than the start" holds against its own value
        # of the start. Keep the PSO's answer unless refinement beats the PSO's own value.
        better = r.loss_after < swarm.best_fitness
        params = jnp.where(better, r.x, params)
        fitness, history = jnp.where(better, r.loss_after, swarm.best_fitness), r.history
    return TuneResult(params, fitness, swarm.best_fitness, swarm, history)


@overload
def tune(
    task: Task,
    key: jax.Array,
    n_particles: int = N_PARTICLES,
    iters: int = ITERS,
    *,
    variant: str = "standard",
    log_space: bool | None = None,
    boundary: str = "clip",
    refine_steps: int = 0,
    lower: Any = LOWER,
    upper: Any = UPPER,
    callback: Callable | None = None,
    learning_rate: float = 0.05,
    objective: str | objectives.Objective = "ise",
    restarts: int = 1,
    progress: bool = False,
    space: None = None,
) -> TuneResult: ...


@overload
def tune(
    task: Task,
    key: jax.Array,
    n_particles: int = N_PARTICLES,
    iters: int = ITERS,
    *,
    variant: str = "standard",
    log_space: bool | None = None,
    boundary: str = "clip",
    refine_steps: int = 0,
    lower: Any = LOWER,
    upper: Any = UPPER,
    callback: Callable | None = None,
    learning_rate: float = 0.05,
    objective: str | objectives.Objective = "ise",
    restarts: int = 1,
    progress: bool = False,
    space: space_module.Space,
) -> SpaceResult: ...


def tune(
    task: Task,
    key: jax.Array,
    n_particles: int = N_PARTICLES,
    iters: int = ITERS,
    *,
    variant: str = "standard",
    log_space: bool | None = None,
    boundary: str = "clip",
    refine_steps: int = 0,
    lower: Any = LOWER,
    upper: Any = UPPER,
    callback: Callable | None = None,
    learning_rate: float = 0.05,
    objective: str | objectives.Objective = "ise",
    restarts: int = 1,
    progress: bool = False,
    space: space_module.Space | None = None,
) -> TuneResult | SpaceResult:
    """Returns impedance parameters (m, b, k) minimising ``objective`` on ``task`` (default: ISE, eq. 23).

    PSO (``pso.minimize``) over the box [lower, upper]; ``log_space`` defaults to True for the
    standard variant and False for the paper's (which searched the linear box). With
    ``refine_steps > 0`` the PSO best is polished by Adam in log-parameter space (``refine``),
    whose answer is kept only where its objective is below the PSO's own value (``fitness <=
    pso_fitness`` always; otherwise ``params`` and ``fitness`` are the PSO's, bit for bit).
    Jit- and vmap-friendly: ``jax.vmap`` over keys gives independent restarts, over ``k_env``
    (via ``task.replace``) a stiffness sweep in one call.

    ``restarts > 1`` runs that many independent swarms (keys ``jax.random.split(key, restarts)``)
    in one vmap and keeps the best; ``swarm`` is the winner's history. On several devices every
    swarm's evaluation is split over all of them (``pso.minimize``; in one process, not a
    swarm of fewer than ``mesh.MIN_PARTICLES_PER_DEVICE`` particles per device), with the same
    result.

    ``objective``: ``"ise"``, ``"itae"``, ``"ise+overshoot"``, ``"sliding"``
    (``objectives.OBJECTIVES``) or any hashable ``f(objectives.RunMetrics) -> ()`` written in
    ``jax.numpy``; a failed run or a NaN/inf value scores +inf. ``fitness`` and ``pso_fitness``
    are values of that objective.

    Any number of entries keeps the PSO and ``refine_steps=0``: in ten dimensions PSO alone was
    the best core tuner at an equal cost, ahead of PSO + refinement and multi-start Adam
    (``benchmarks/tuners_highdim.py``, docs/tuning.md); give a larger space more ``iters``.

    ``space``: a ``jf.Space`` naming what is searched (impedance entries, joint-gain scales, any
    numeric Task leaf), with bounds and a log or linear scale per entry, instead of ``lower``,
    ``upper`` and ``log_space``; the result is then a ``SpaceResult`` whose ``params`` are the
    entries' values in the space's order and ``values`` the same by name. ``Space.default()``
    (the (m, b, k) box, all log) gives ``tune()``'s own result, bit for bit; any space whose
    entries are m, b, k in that order on one scale runs the same program as ``lower``/``upper``.

    When every particle failed (ISE = +inf throughout), ``result.all_failed`` is True and, outside
    jit/vmap, a RuntimeWarning says so.

    Quiet by default. ``progress=True`` prints to stderr, when called, that the first call of a
    task structure compiles the closed loop, and then each PSO evaluation's best and mean fitness
    (through ``callback``'s ``jax.debug.callback``, after any ``callback`` given: a host callback
    in the program, which JAX's persistent compilation cache does not store).
    """
    objective_fn = objectives.resolve(objective)
    if progress:
        print(
            f"tune: {variant} PSO, {n_particles} particles × {iters} iterations (the first call of a "
            "task structure compiles the closed loop: ~10 s on a CPU) ...",
            file=sys.stderr,
            flush=True,
        )
        callback = PrintIterations(iters, callback)
    if not isinstance(refine_steps, int) or refine_steps < 0:
        raise ValueError(f"refine_steps must be an integer >= 0, got {refine_steps!r}")
    if isinstance(restarts, bool) or not isinstance(restarts, int) or restarts < 1:
        raise ValueError(f"restarts must be an integer >= 1, got {restarts!r}")
    check_dtype(task, jnp.result_type(float))
    if space is not None:
        if not isinstance(space, space_module.Space):
            raise ValueError(f"space must be None or a jaxforce.Space, got {type(space).__name__}")
        if lower is not LOWER or upper is not UPPER or log_space is not None:
            raise ValueError("give the bounds and scales in the space, not also lower, upper or log_space")
        space.check(task)
        lower, upper = tuple(space.lower.tolist()), tuple(space.upper.tolist())
        if space.is_impedance_box:
            log_space = space.scales[0] == "log"
    if log_space is None:
        log_space = variant != "paper"
    result = _tune(
        task,
        key,
        n_particles,
        iters,
        variant,
        log_space,
        boundary,
        refine_steps,
        lower,
        upper,
        callback,
        learning_rate,
        objective_fn,
        restarts,
        None if space is None or space.is_impedance_box else space,
    )
    if space is None:
        warn_if_all_failed(result, task)
        return result
    named = SpaceResult(*result, values=space.values(result.params))
    warn_if_all_failed(named, task)
    return named


@dataclasses.dataclass(frozen=True)
class PrintIterations:
    """A PSO ``callback`` that prints each evaluation's best and mean fitness to stderr, after
    calling ``then`` (another callback or None). Compares by value, so that repeated ``tune``
    calls with ``progress=True`` share one compiled program."""

    iters: int
    then: Callable | None = None

    def __call__(self, iteration: Any, best: Any, mean: Any) -> None:
        if self.then is not None:
            self.then(iteration, best, mean)
        it, b, m = int(np.max(iteration)), float(np.min(best)), float(np.min(mean))
        print(f"tune: evaluation {it}/{self.iters}: best {b:.6g}, mean {m:.6g}", file=sys.stderr, flush=True)


def warn_if_all_failed(result: TuneResult | SpaceResult, task: Task) -> None:
    """Warns (RuntimeWarning) when a concrete ``result`` has a row in which every particle failed."""
    failed = result.all_failed
    if is_concrete(failed) and bool(jnp.any(failed)):
        warnings.warn(
            f"every particle failed (ISE = +inf): the tuned params mean nothing. {failure_hint(task)}",
            RuntimeWarning,
            stacklevel=3,
        )


def tune_sweep(
    task: Task,
    k_envs: jax.Array,
    key: jax.Array,
    n_particles: int = N_PARTICLES,
    iters: int = ITERS,
    **options: Any,
) -> Any:
    """Returns ``tune`` results for every stiffness in ``k_envs`` (leading axis), in one vmapped call.

    The same key is used for every stiffness (common random numbers), so differences between
    rows come from the environment, not the draw. Compiled once per structure and options.
    With ``space=`` (``tune``'s) the rows are ``SpaceResult``; the space must not search k_env.
    ``k_envs`` must be finite and >= 0 (ValueError when concrete); ``result.all_failed`` flags
    the rows in which every particle failed.

    On several devices each PSO evaluation splits every row's swarm over all of them (see
    ``pso.minimize``), with the same result as on one device. Under ``jax.distributed`` the
    devices are those of every process: each process calls ``tune_sweep`` with the same
    arguments, its inputs become global arrays, and each gets the whole result
    (``docs/parallel.md``).
    """
    dtype = jnp.result_type(float)
    k_envs = check_samples(k_envs, "k_envs", 0.0, "N/m", dtype)
    if k_envs.ndim != 1:
        raise ValueError(f"k_envs must be a 1-D array of stiffnesses, got shape {k_envs.shape}")
    check_dtype(task, dtype)
    task, k_envs, key = mesh.global_inputs((task, k_envs, key))
    space = options.get("space")
    if isinstance(space, space_module.Space):
        space.check(task, taken=("k_env",))  # concretely, before the sweep's trace
    static = tuple(sorted((name, _static_option(name, v)) for name, v in options.items()))
    result = fusion.call(_sweep, task, k_envs, key, n_particles=n_particles, iters=iters, options=static)
    if isinstance(space, space_module.Space):  # a jitted dict comes back sorted: the space's order again
        result = result._replace(values=space.values(result.params))
    warn_if_all_failed(result, task)
    return result


def _static_option(name: str, value: Any) -> Any:
    """Returns an option of ``tune_sweep`` in a form jit can key on: an array (``lower=np.array(...)``)
    as nested tuples of Python numbers; a traced array raises ValueError naming the option."""
    if isinstance(value, jax.core.Tracer):
        raise ValueError(f"tune_sweep's {name} must be concrete (it is compiled in), got a traced array")
    if isinstance(value, (np.ndarray, jax.Array)):
        return np.asarray(value).tolist() if np.ndim(value) == 0 else _tuples(np.asarray(value).tolist())
    return value


def _tuples(x: Any) -> Any:
    return tuple(_tuples(v) for v in x) if isinstance(x, list) else x


@functools.partial(jax.jit, static_argnames=("n_particles", "iters", "options"))
def _sweep(
    task: Task, k_envs: jax.Array, key: jax.Array, n_particles: int, iters: int, options: tuple
) -> Any:
    result = jax.vmap(lambda k: tune(task.replace(k_env=k), key, n_particles, iters, **dict(options)))(k_envs)
    devices = mesh.swarm_mesh(n_particles)
    # Whole on every device: under jax.distributed each process can read every row.
    return result if devices is None else mesh.replicate(result, devices)
