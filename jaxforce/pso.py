"""Particle swarm optimisation of a box-bounded black-box fitness, jitted and vmap-able.

The optimiser knows nothing about robots (like evosax/optax): it takes a fitness function of the
whole swarm, ``fitness_fn(positions (n, d), *args) -> (n,)``, called once per iteration, and a box
``[lower, upper]``; on several devices each evaluation is split over all of them (``evaluate``),
unless the swarm is too small for that to pay (``mesh.swarm_mesh``).
Two update rules are provided (paper section II.G, eq. 19-22):

* ``variant="paper"``: eq. 19-22 exactly as printed (see :func:`paper_config`);
* ``variant="standard"``: the usual linearly decreasing inertia with constriction-equivalent
  coefficients and a velocity clamp (see :func:`standard_config`).

Positions live in the *search space*: the parameter space itself, or ``log10`` of it when
``log_space=True`` (useful when the bounds span decades, e.g. [0.1, 1000]).
:func:`to_search_space` / :func:`to_parameter_space` map between the two.

Iteration convention. :func:`init` draws the swarm but does not evaluate it (``iteration = -1``).
The first :func:`step` only evaluates the initial swarm (``iteration`` becomes 0); every later step
moves the swarm (eq. 20, then eq. 19) with ``iter = iteration + 1`` in ``1..iter_max`` and then
evaluates it. :func:`minimize` therefore runs ``iters + 1`` steps, i.e. ``iters + 1`` fitness
evaluations of the swarm, as a single ``lax.scan`` whose body calls ``fitness_fn`` once.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxforce import fusion, mesh

VARIANTS = ("paper", "standard")
BOUNDARIES = ("clip", "reflect", "reinit")

FitnessFn = Callable[..., jax.Array]
Callback = Callable[[Any, Any, Any], None]


class PSOConfig(NamedTuple):
    """Coefficients of the velocity update (eq. 20-22); every field is a number (a pytree leaf).

    The inertia weight at iteration ``iter`` (``1..iter_max``) is
    ``w = w_start + (w_end - w_start) * iter / iter_max``; the random factors are
    ``r = r_scale * U(0, 1)``, drawn per particle and per dimension; velocities are clamped to
    ``±v_max_frac * (upper - lower)`` of the search space (``inf`` = no clamp).
    """

    c1: float  # cognitive acceleration constant (pull towards pbest)
    c2: float  # social acceleration constant (pull towards gbest)
    w_start: float  # inertia intercept: w extrapolated to iter = 0
    w_end: float  # inertia at iter = iter_max
    r_scale: float  # r = r_scale * U(0, 1)  (eq. 21: 0.5)
    v_max_frac: float  # velocity clamp as a fraction of the search range; inf = none


def paper_config(c1: float = 2.1, c2: float = 2.1, w_max: float = 3.0, w_min: float = 0.6) -> PSOConfig:
    """Return the coefficients of the paper's PSO exactly as printed (eq. 20-22, section III).

    c1 = c2 = 2.1, r = U(0, 1)/2 (eq. 21) and eq. 22 ``w = iter (w_max - w_min) / iter_max`` with
    ``w_max = 3``, ``w_min = 0.6``, ``iter`` counted ``1..iter_max``. Note that this inertia GROWS
    with the iteration, from ``2.4 / iter_max`` to ``w_max - w_min = 2.4 > 1`` (the usual schedule
    decreases from ``w_max`` to ``w_min``); with no velocity clamp the swarm therefore diverges
    towards the end and leans on the position clipping. Reproduced on purpose.
    """
    return PSOConfig(c1=c1, c2=c2, w_start=0.0, w_end=w_max - w_min, r_scale=0.5, v_max_frac=float("inf"))


def standard_config(
    c1: float = 1.49445, c2: float = 1.49445, w_max: float = 0.9, w_min: float = 0.4, v_max_frac: float = 0.2
) -> PSOConfig:
    """Return a conventional PSO: inertia decreasing linearly 0.9 -> 0.4, c1 = c2 = 1.49445.

    ``w = w_max - (w_max - w_min) iter / iter_max`` (Shi & Eberhart 1998), ``r ~ U(0, 1)``;
    c1 = c2 = 1.49445 are the constriction-equivalent values of Clerc & Kennedy (2002)
    (chi = 0.7298, phi = 4.1). Velocities are clamped to 0.2 of the search range per dimension.
    """
    return PSOConfig(c1=c1, c2=c2, w_start=w_max, w_end=w_min, r_scale=1.0, v_max_frac=v_max_frac)


_CONFIGS = {"paper": paper_config, "standard": standard_config}


class SwarmState(NamedTuple):
    """The swarm after an evaluation (or after :func:`init`, before any); search-space positions."""

    position: jax.Array  # (n, d) float; the positions whose fitness is `fitness`
    velocity: jax.Array  # (n, d) float; search-space units per iteration
    fitness: jax.Array  # (n,) float; fitness of `position`, non-finite mapped to +inf
    pbest: jax.Array  # (n, d) float; best position seen by each particle
    pbest_fitness: jax.Array  # (n,) float; its fitness (+inf: none finite yet)
    gbest: jax.Array  # (d,) float; best position seen by the swarm
    gbest_fitness: jax.Array  # () float; its fitness (+inf: none finite yet)
    iteration: jax.Array  # () int32; completed iterations: -1 after init, 0 after first evaluation
    last_improved: jax.Array  # () int32; iteration at which gbest last improved by more than ftol
    improved_fitness: jax.Array  # () float; gbest_fitness at `last_improved` (the ftol reference)
    key: jax.Array  # PRNG key for the next step's draws


class PSOResult(NamedTuple):
    """What :func:`minimize` returns; positions in PARAMETER space."""

    best_position: jax.Array  # (d,) float; gbest (meaningless if best_fitness is inf)
    best_fitness: jax.Array  # () float; +inf if no particle ever had a finite fitness
    last_improved: jax.Array  # () int32; iteration of the last improvement by more than ftol
    history_gbest: jax.Array  # (iters + 1,) float; gbest fitness after init eval and each iteration
    history_mean: jax.Array  # (iters + 1,) float; mean of the finite fitness values (nan if none)
    history_positions: jax.Array  # (iters + 1, n, d) float; the evaluated positions
    state: SwarmState  # final swarm (search space)


def to_search_space(x: jax.Array, log_space: bool) -> jax.Array:
    """Return ``log10(x)`` if ``log_space`` else ``x``: parameter space -> search space."""
    return jnp.log10(x) if log_space else jnp.asarray(x)


def to_parameter_space(u: jax.Array, log_space: bool) -> jax.Array:
    """Return ``10**u`` if ``log_space`` else ``u``: search space -> parameter space."""
    return jnp.power(10.0, u) if log_space else jnp.asarray(u)


def _params_in_box(u: jax.Array, lower: jax.Array, upper: jax.Array, log_space: bool) -> jax.Array:
    # 10**log10(upper) can round just past upper; the fitness must never see a point outside.
    return jnp.clip(to_parameter_space(u, log_space), lower, upper)


def _sanitize(fitness: jax.Array) -> jax.Array:
    # The one place where NaN / +-inf fitness becomes +inf, so it can never win a comparison.
    return jnp.where(jnp.isfinite(fitness), fitness, jnp.inf)


def _float_dtype(lower: Any, upper: Any) -> Any:
    return jnp.result_type(jnp.asarray(lower).dtype, jnp.asarray(upper).dtype, float)


def _search_box(
    lower: jax.Array, upper: jax.Array, log_space: bool, dtype: Any
) -> tuple[jax.Array, jax.Array]:
    lower = jnp.asarray(lower, dtype)
    upper = jnp.asarray(upper, dtype)
    return to_search_space(lower, log_space), to_search_space(upper, log_space)


def evaluate(fitness_fn: FitnessFn, params: jax.Array, args: Any = ()) -> jax.Array:
    """Returns the (n,) fitness ``fitness_fn(params, *args)`` of the (n, d) ``params``, split
    over every device when there are several and the swarm is not too small to split
    (``mesh.layout``): one evaluation of ``minimize``'s swarm, as each iteration runs it.

    The swarm is padded to a multiple of the device count with copies of particle 0, so any swarm
    size that is split spreads over all devices; the padding's fitness is dropped and the rest is
    gathered whole on every device, so everything after the evaluation runs as on one device.
    Raises ValueError when ``fitness_fn`` does not return one value per particle.
    """
    n = params.shape[0]
    devices, blocks, rows = mesh.layout(n)
    if devices is None:
        return _checked_fitness(fitness_fn(params, *args), n)
    pad = blocks * rows - n
    padded = jnp.concatenate([params, jnp.broadcast_to(params[:1], (pad, *params.shape[1:]))])
    f = _checked_fitness(fitness_fn(mesh.shard_rows(padded, devices), *args), n + pad)
    return mesh.replicate(f[:n], devices)


def _checked_fitness(f: jax.Array, n: int) -> jax.Array:
    if jnp.shape(f) != (n,):
        raise ValueError(
            f"fitness_fn must return one value per particle, shape ({n},) for the {n} positions "
            f"it was given, got {jnp.shape(f)}"
        )
    return jnp.asarray(f)


# --------------------------------------------------------------------------------------------
# validation (Python side, before tracing)


def _check_choice(name: str, value: Any, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")


def _check_int(name: str, value: Any, minimum: int, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    is_int = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
    if not is_int or value < minimum:
        extra = " or None" if allow_none else ""
        raise ValueError(f"{name} must be an integer >= {minimum}{extra}, got {value!r}")


def _concrete(x: Any) -> np.ndarray | None:
    """Return x as a NumPy array, or None if it is a tracer (inside jit/vmap with traced bounds)."""
    try:
        return np.asarray(x, dtype=float)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def _check_bounds(lower: Any, upper: Any, log_space: bool) -> None:
    """Raise ValueError for bad bounds; traced bounds are only checked for shape."""
    lo_shape, hi_shape = jnp.shape(lower), jnp.shape(upper)
    if len(lo_shape) != 1 or lo_shape[0] < 1 or lo_shape != hi_shape:
        raise ValueError(
            f"lower and upper must be 1-D arrays of the same length d >= 1, "
            f"got shapes {lo_shape} and {hi_shape}"
        )
    lo, hi = _concrete(lower), _concrete(upper)
    if lo is None or hi is None:
        return
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError(f"lower and upper must be finite, got lower={lo}, upper={hi}")
    if not np.all(lo < hi):
        raise ValueError(f"lower must be < upper in every dimension, got lower={lo}, upper={hi}")
    if log_space and not np.all(lo > 0):
        raise ValueError(f"lower must be > 0 in every dimension when log_space=True, got lower={lo}")


# XLA indexes arrays with int32: a swarm (n_particles × d) and the scan (iters + 1) stay below.
MAX_INDEX = 2**31 - 1


def _check_options(boundary: str, stall_iters: int | None, iters: int) -> None:
    _check_choice("boundary", boundary, BOUNDARIES)
    _check_int("iters", iters, 1)
    if iters + 1 > MAX_INDEX:
        raise ValueError(f"iters must be an integer in [1, {MAX_INDEX - 1}], got {iters!r}")
    _check_int("stall_iters", stall_iters, 1, allow_none=True)


def _check_size(n_particles: int, lower: Any) -> None:
    d = jnp.shape(lower)[0] if jnp.ndim(lower) == 1 else 1
    if n_particles * d > MAX_INDEX:
        raise ValueError(
            f"n_particles × d must be at most {MAX_INDEX} (XLA's int32 indexing), got n_particles = "
            f"{n_particles}, d = {d}"
        )


# --------------------------------------------------------------------------------------------
# init / step


def init(
    key: jax.Array, lower: jax.Array, upper: jax.Array, n_particles: int, *, log_space: bool = False
) -> SwarmState:
    """Return an unevaluated swarm: positions uniform in the search-space box, velocities zero.

    Step 1 of section II.G. Velocities start at zero (the first move is then driven by the
    attraction terms of eq. 20 alone, and no velocity scale has to be invented for the paper
    variant, whose eq. 20 has no clamp). Fitness, pbest and gbest fitness are +inf,
    ``iteration = -1`` (not evaluated yet); the first :func:`step` evaluates this swarm.
    """
    _check_int("n_particles", n_particles, 1)
    _check_bounds(lower, upper, log_space)
    dtype = _float_dtype(lower, upper)
    lo, hi = _search_box(lower, upper, log_space, dtype)
    key, k_pos = jax.random.split(key)
    position = jax.random.uniform(k_pos, (n_particles, lo.shape[0]), dtype, lo, hi)
    # gbest starts at a real point of the box (never used while gbest_fitness is +inf).
    inf_n = jnp.full((n_particles,), jnp.inf, dtype)
    return SwarmState(
        position=position,
        velocity=jnp.zeros_like(position),
        fitness=inf_n,
        pbest=position,
        pbest_fitness=inf_n,
        gbest=position[0],
        gbest_fitness=jnp.asarray(jnp.inf, dtype),
        iteration=jnp.asarray(-1, jnp.int32),
        last_improved=jnp.asarray(0, jnp.int32),
        improved_fitness=jnp.asarray(jnp.inf, dtype),
        key=key,
    )


def _apply_boundary(
    x: jax.Array, v: jax.Array, lo: jax.Array, hi: jax.Array, boundary: str, key: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Return (x, v) with x brought back into [lo, hi] per component (search space)."""
    outside = (x < lo) | (x > hi)
    if boundary == "clip":
        # As the paper: the position is clipped, the velocity is left alone.
        return jnp.clip(x, lo, hi), v
    if boundary == "reflect":
        # Mirror at the bound (folded, so any overshoot lands inside); the velocity component
        # of a reflected coordinate is negated so it keeps moving away from the wall.
        span = hi - lo
        folded = lo + span - jnp.abs(jnp.mod(x - lo, 2.0 * span) - span)
        return jnp.clip(folded, lo, hi), jnp.where(outside, -v, v)
    # "reinit": a coordinate that left the box is redrawn uniformly inside it, its velocity zeroed.
    fresh = jax.random.uniform(key, x.shape, x.dtype, lo, hi)
    return jnp.where(outside, fresh, x), jnp.where(outside, 0.0, v)


def _inertia(config: PSOConfig, it: jax.Array, iters: int) -> jax.Array:
    # eq. 22 (paper) / linear decrease (standard); `it` counted 1..iter_max.
    return config.w_start + (config.w_end - config.w_start) * it / iters


def step(
    state: SwarmState,
    fitness_fn: FitnessFn,
    args: Any,
    config: PSOConfig,
    *,
    lower: jax.Array,
    upper: jax.Array,
    iters: int,
    log_space: bool = False,
    boundary: str = "clip",
    stall_iters: int | None = None,
    ftol: float | jax.Array = 0.0,
) -> SwarmState:
    """Return the swarm after one iteration: move (eq. 20, 19), evaluate, update pbest/gbest.

    The first call on a state from :func:`init` (``iteration == -1``) does not move; it only
    evaluates the initial swarm (steps 1-3 of section II.G). Otherwise, with ``iter =
    iteration + 1`` and the inertia ``w(iter)`` of eq. 22 / the config::

        v <- w v + c1 r1 (pbest - x) + c2 r2 (gbest - x)     (eq. 20, r per eq. 21 / config)
        v <- clip(v, -v_max, v_max)                           (standard variant only)
        x <- boundary(x + v)                                  (eq. 19)

    An attraction term is dropped while its target has no finite fitness yet, and a non-finite
    velocity (overflow of the growing paper inertia) is reset to zero. ``fitness_fn(params (n, d),
    *args) -> (n,)`` is called once on the whole swarm (positions mapped to parameter space and
    clipped to ``[lower, upper]``; on several devices padded and split over them, see
    :func:`minimize`); its NaN/inf values become +inf and never enter pbest/gbest.
    gbest takes any strict improvement; ``last_improved`` only moves when gbest has dropped more
    than ``ftol`` below its value at the previous ``last_improved`` (``improved_fitness``). With
    ``stall_iters`` set, once ``iteration - last_improved >= stall_iters`` the swarm is frozen:
    only ``iteration`` advances (and, unbatched, the fitness is not even evaluated).

    ``lower``, ``upper`` (parameter space), ``iters`` (= iter_max of eq. 22) and ``log_space``
    must be those used for :func:`init` / :func:`minimize`.
    """
    _check_options(boundary, stall_iters, iters)
    n, d = state.position.shape
    dtype = state.position.dtype
    lo, hi = _search_box(lower, upper, log_space, dtype)
    lower_p, upper_p = jnp.asarray(lower, dtype), jnp.asarray(upper, dtype)
    first = state.iteration < 0
    devices = mesh.swarm_mesh(n)

    def advance(s: SwarmState) -> SwarmState:
        key, k_r1, k_r2, k_bound = jax.random.split(s.key, 4)
        w = _inertia(config, (s.iteration + 1).astype(dtype), iters)
        r1 = config.r_scale * jax.random.uniform(k_r1, (n, d), dtype)
        r2 = config.r_scale * jax.random.uniform(k_r2, (n, d), dtype)
        cognitive = jnp.where(jnp.isfinite(s.pbest_fitness)[:, None], s.pbest - s.position, 0.0)
        social = jnp.where(jnp.isfinite(s.gbest_fitness), s.gbest - s.position, 0.0)
        v = w * s.velocity + config.c1 * r1 * cognitive + config.c2 * r2 * social
        v_max = config.v_max_frac * (hi - lo)
        v = jnp.clip(v, -v_max, v_max)
        v = jnp.where(jnp.isfinite(v), v, 0.0)
        x, v = _apply_boundary(s.position + v, v, lo, hi, boundary, k_bound)
        x = jnp.where(first, s.position, x)
        v = jnp.where(first, s.velocity, v)

        f = evaluate(fitness_fn, _params_in_box(x, lower_p, upper_p, log_space), args)
        f = _sanitize(f).astype(dtype)

        improved = f < s.pbest_fitness
        pbest = jnp.where(improved[:, None], x, s.pbest)
        pbest_fitness = jnp.where(improved, f, s.pbest_fitness)
        i_best = jnp.argmin(pbest_fitness)
        candidate_fitness = pbest_fitness[i_best]
        better = candidate_fitness < s.gbest_fitness
        iteration = s.iteration + 1
        # Against the value at the last significant improvement, so that a slow creep of small
        # improvements still counts once it adds up to more than ftol.
        significant = candidate_fitness < s.improved_fitness - ftol
        new = SwarmState(
            position=x,
            velocity=v,
            fitness=f,
            pbest=pbest,
            pbest_fitness=pbest_fitness,
            gbest=jnp.where(better, pbest[i_best], s.gbest),
            gbest_fitness=jnp.where(better, candidate_fitness, s.gbest_fitness),
            iteration=iteration,
            last_improved=jnp.where(significant, iteration, s.last_improved).astype(jnp.int32),
            improved_fitness=jnp.where(significant, candidate_fitness, s.improved_fitness),
            key=key,
        )
        # Only the evaluation is split over the devices; the swarm's own arithmetic, reductions
        # included, runs whole on each, exactly as on one device.
        return new if devices is None else mesh.replicate(new, devices)

    if stall_iters is None:
        return advance(state)

    def hold(s: SwarmState) -> SwarmState:
        return s._replace(iteration=s.iteration + 1)

    frozen = (~first) & (state.iteration - state.last_improved >= stall_iters)
    return jax.lax.cond(frozen, hold, advance, state)


# --------------------------------------------------------------------------------------------
# minimize


def _finite_mean(f: jax.Array) -> jax.Array:
    finite = jnp.isfinite(f)
    return jnp.sum(jnp.where(finite, f, 0.0)) / jnp.sum(finite)


@functools.partial(
    jax.jit,
    static_argnames=(
        "fitness_fn",
        "n_particles",
        "iters",
        "log_space",
        "boundary",
        "stall_iters",
        "callback",
    ),
)
def _minimize(
    key: jax.Array,
    lower: jax.Array,
    upper: jax.Array,
    args: Any,
    config: PSOConfig,
    ftol: jax.Array,
    *,
    fitness_fn: FitnessFn,
    n_particles: int,
    iters: int,
    log_space: bool,
    boundary: str,
    stall_iters: int | None,
    callback: Callback | None,
) -> PSOResult:
    dtype = _float_dtype(lower, upper)
    lower_p, upper_p = jnp.asarray(lower, dtype), jnp.asarray(upper, dtype)
    state0 = init(key, lower_p, upper_p, n_particles, log_space=log_space)

    def body(state: SwarmState, _: None) -> tuple[SwarmState, tuple[jax.Array, ...]]:
        state = step(
            state,
            fitness_fn,
            args,
            config,
            lower=lower_p,
            upper=upper_p,
            iters=iters,
            log_space=log_space,
            boundary=boundary,
            stall_iters=stall_iters,
            ftol=ftol,
        )
        mean = _finite_mean(state.fitness)
        if callback is not None:
            jax.debug.callback(callback, state.iteration, state.gbest_fitness, mean)
        positions = _params_in_box(state.position, lower_p, upper_p, log_space)
        return state, (state.gbest_fitness, mean, positions)

    state, (hist_gbest, hist_mean, hist_pos) = jax.lax.scan(body, state0, None, length=iters + 1)
    result = PSOResult(
        best_position=_params_in_box(state.gbest, lower_p, upper_p, log_space),
        best_fitness=state.gbest_fitness,
        last_improved=state.last_improved,
        history_gbest=hist_gbest,
        history_mean=hist_mean,
        history_positions=hist_pos,
        state=state,
    )
    devices = mesh.swarm_mesh(n_particles)
    # Whole on every device: under jax.distributed each process can read every field.
    return result if devices is None else mesh.replicate(result, devices)


def minimize(
    fitness_fn: FitnessFn,
    key: jax.Array,
    lower: jax.Array,
    upper: jax.Array,
    n_particles: int,
    iters: int,
    *,
    args: Any = (),
    variant: str = "standard",
    config: PSOConfig | None = None,
    log_space: bool = False,
    boundary: str = "clip",
    stall_iters: int | None = None,
    ftol: float = 0.0,
    callback: Callback | None = None,
    fused: bool = False,
) -> PSOResult:
    """Return the PSO minimum of ``fitness_fn`` over the box ``[lower, upper]`` (eq. 19-23).

    Runs :func:`init` then ``iters + 1`` :func:`step` calls (the initial evaluation and ``iters``
    iterations) as one ``lax.scan`` inside ``jax.jit``; ``fitness_fn``, ``n_particles``,
    ``iters``, ``log_space``, ``boundary``, ``stall_iters`` and ``callback`` are static (must be
    hashable; a change retraces), while ``key``, the bounds, ``args``, ``config`` and ``ftol``
    are traced, so new numbers in ``args`` do not retrace. Works under an outer ``jax.jit`` and
    ``jax.vmap`` (e.g. over keys for independent restarts, or over ``args``).

    Args:
      fitness_fn: ``fitness_fn(params (n_particles, d), *args) -> (n_particles,)``, lower is
        better, called on the whole swarm once per iteration (pass a ``jax.vmap``-ed function).
      key: PRNG key; the same key gives the same result.
      lower, upper: (d,) bounds in parameter space, ``lower < upper``, finite; ``> 0`` if
        ``log_space``. Checked (ValueError) when concrete.
      n_particles: swarm size >= 1. iters: iterations >= 1 (``iter_max`` of eq. 22).
      args: pytree passed to ``fitness_fn`` after the positions.
      variant: ``"standard"`` (:func:`standard_config`) or ``"paper"`` (:func:`paper_config`).
      config: coefficients overriding those of ``variant``.
      log_space: search ``log10`` of the parameters.
      boundary: what happens to a coordinate that leaves the box after eq. 19 (search space):
        ``"clip"`` clips it to the bound and keeps its velocity (as the paper); ``"reflect"``
        mirrors it at the bound (folded, so any overshoot lands inside) and negates that
        velocity component; ``"reinit"`` redraws it uniformly in the box and zeroes that
        velocity component.
      stall_iters: once gbest has not improved by more than ``ftol`` for ``stall_iters``
        iterations, the swarm freezes (positions, velocities, pbest, gbest stop changing; the
        history repeats). Inside the scan, so vmap-compatible; ``None`` = never.
      ftol: improvement threshold (>= 0) for ``last_improved`` / ``stall_iters``.
      callback: ``callback(iteration, gbest_fitness, mean_fitness)`` called via
        ``jax.debug.callback`` after each evaluation (iteration 0 = initial swarm), with NumPy
        values; under ``vmap`` it is called once per batch element.
      fused: compile the jitted program in a helper process with XLA CPU's multi-output fusion
        when it applies (``jaxforce.fusion.call``: concrete arguments, CPU devices, no callback);
        the same result to rounding. ``tune`` sets it for the closed loop's swarm.

    On several devices (``jax.devices()``: this process's, or under ``jax.distributed`` every
    process's) each evaluation splits the swarm over all of them (``mesh.swarm_mesh``), also
    under ``vmap``, unless, in one process, it has fewer than ``mesh.MIN_PARTICLES_PER_DEVICE``
    particles per device (it then runs whole on one device): ``fitness_fn`` then sees the swarm
    padded to a multiple of the device count with copies of particle 0, whose fitness is dropped.
    Everything else runs replicated, so the result is the same as on one device for the same key,
    and under ``jax.distributed`` every process gets all of it (inputs are made global arrays
    first; pass the same in each process).
    """
    _check_choice("variant", variant, VARIANTS)
    _check_int("n_particles", n_particles, 1)
    _check_size(n_particles, lower)
    _check_options(boundary, stall_iters, iters)
    _check_bounds(lower, upper, log_space)
    ftol_c = _concrete(ftol)
    if ftol_c is not None and not (np.ndim(ftol_c) == 0 and np.isfinite(ftol_c) and ftol_c >= 0):
        raise ValueError(f"ftol must be a finite scalar >= 0, got {ftol!r}")
    if config is None:
        config = _CONFIGS[variant]()
    key, lower, upper, args, config, ftol = mesh.global_inputs(
        (key, jnp.asarray(lower), jnp.asarray(upper), args, config, jnp.asarray(ftol))
    )
    run = functools.partial(fusion.call, _minimize) if fused else _minimize
    return run(
        key,
        lower,
        upper,
        args,
        config,
        ftol,
        fitness_fn=fitness_fn,
        n_particles=int(n_particles),
        iters=int(iters),
        log_space=bool(log_space),
        boundary=boundary,
        stall_iters=stall_iters,
        callback=callback,
    )
