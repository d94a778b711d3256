"""Pareto fronts of two or three closed-loop objectives (ISE, peak force, time to force, ...) and
their hypervolume.

Method: augmented Chebyshev scalarisation, one PSO swarm per weight vector, all swarms in one
``jax.vmap`` inside one ``jax.jit`` (a swarm of swarms: every iteration evaluates weights ×
particles closed loops in one vmapped call). Swarm w minimises

    g_w(x) = max_i w_i (F_i(x) − z_i) / s_i  +  ρ Σ_i w_i (F_i(x) − z_i) / s_i

with z the ideal point and s the scale of each objective, both taken from a uniform *probe* of
the box evaluated first in the same program: z = the probe's per-objective minimum, s = the
spread of the probe's non-dominated set (its nadir minus z; the median minus z where that set
is one point). Every minimiser of g_w with ρ > 0 is Pareto optimal, and unlike a weighted sum
the Chebyshev term reaches the non-convex parts of a front. The front returned is the
non-dominated subset of the probe and the swarms' bests, re-evaluated with the objectives.

``minimize_front`` knows nothing about robots (``objective_fn(x (n, d), *args) -> (n, m)``);
``pareto_front`` is where it meets the closed loop, over a ``jf.Space``. ``hypervolume`` is
exact in two dimensions (a sweep) and in three (slices along the third objective, each a 2-D
sweep): O(p² log p), fine for fronts of hundreds of points.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import operator
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxforce import objectives as objectives_module
from jaxforce import pso
from jaxforce import space as space_module
from jaxforce.task import Task, check_dtype

RHO = 1e-3  # augmentation of the Chebyshev term: keeps weakly dominated points out
WEIGHT_FLOOR = 1e-3  # a zero weight would leave that objective free: every weight is at least this
N_WEIGHTS, N_PARTICLES, ITERS, N_PROBE = 16, 16, 8, 64  # pareto_front's defaults


class FrontSearch(NamedTuple):
    """What ``minimize_front`` returns (arrays; the front is ``x[front]``, ``f[front]``)."""

    x: jax.Array  # (n_probe + w, d) candidates: the probe, then each swarm's best (search box)
    f: jax.Array  # (n_probe + w, m) their objectives, non-finite -> +inf
    front: jax.Array  # (n_probe + w,) bool: finite and not dominated by any other candidate
    ideal: jax.Array  # (m,) z of the scalarisation
    scale: jax.Array  # (m,) s of the scalarisation
    weights: jax.Array  # (w, m) the weight vectors (rows sum to 1)


class ParetoFront(NamedTuple):
    """What ``pareto_front`` returns: the non-dominated points, sorted by the first objective."""

    objectives: tuple[str, ...]  # the objective names, the columns of ``points``
    points: np.ndarray  # (p, m) objective values of the front
    params: np.ndarray  # (p, d) the space's values of each point, in the space's order
    values: dict[str, np.ndarray]  # {entry name: (p,) values}
    ideal: np.ndarray  # (m,) the scalarisation's ideal point z
    scale: np.ndarray  # (m,) its scales s
    evaluations: int  # closed loops run: probe + (iters + 1) × particles × weights + weights


def simplex_weights(n_objectives: int, n_weights: int) -> np.ndarray:
    """Returns weight vectors on the simplex: ``n_weights`` evenly spaced for two objectives; for
    three the Das–Dennis lattice with the most divisions h whose (h+1)(h+2)/2 points fit
    ``n_weights``. Each row sums to 1; entries are at least ``WEIGHT_FLOOR`` (renormalised)."""
    if n_objectives not in (2, 3):
        raise ValueError(f"objectives: give 2 or 3, got {n_objectives}")
    if isinstance(n_weights, bool) or not isinstance(n_weights, int) or n_weights < 2:
        raise ValueError(f"n_weights must be an integer >= 2, got {n_weights!r}")
    if n_objectives == 2:
        t = np.linspace(0.0, 1.0, n_weights)
        w = np.stack([t, 1.0 - t], axis=1)
    else:
        h = 1
        while (h + 2) * (h + 3) // 2 <= n_weights:
            h += 1
        w = np.array([(i, j, h - i - j) for i in range(h + 1) for j in range(h + 1 - i)], float) / h
    w = np.maximum(w, WEIGHT_FLOOR)
    return w / w.sum(axis=1, keepdims=True)


def non_dominated(f: jax.Array) -> jax.Array:
    """Returns the (n,) mask of rows of ``f`` (n, m) that are finite and that no other row
    dominates (<= in every objective, < in one; minimisation). Equal rows keep each other."""
    f = jnp.asarray(f)
    finite = jnp.all(jnp.isfinite(f), axis=1)
    le = jnp.all(f[:, None, :] <= f[None, :, :], axis=2)  # le[j, i]: row j <= row i everywhere
    lt = jnp.any(f[:, None, :] < f[None, :, :], axis=2)
    dominated = jnp.any(le & lt & finite[:, None], axis=0)
    return finite & ~dominated


@dataclasses.dataclass(frozen=True)
class _Scalarised:
    """The swarm fitness of one weight vector: augmented Chebyshev of ``objective_fn``."""

    objective_fn: Callable
    rho: float

    def __call__(self, x: jax.Array, w: jax.Array, z: jax.Array, s: jax.Array, args: Any) -> jax.Array:
        d = w * (self.objective_fn(x, *args) - z) / s
        return jnp.max(d, axis=1) + self.rho * jnp.sum(d, axis=1)


def _sanitised(f: jax.Array) -> jax.Array:
    return jnp.where(jnp.isnan(f), jnp.inf, f)


def _probe_ideal_and_scale(f: jax.Array) -> tuple[jax.Array, jax.Array]:
    finite = jnp.all(jnp.isfinite(f), axis=1, keepdims=True)
    big = jnp.finfo(f.dtype).max
    z = jnp.min(jnp.where(finite, f, big), axis=0)
    nd = non_dominated(f)[:, None]
    nadir = jnp.max(jnp.where(nd, f, -big), axis=0)
    median = jnp.nanmedian(jnp.where(finite, f, jnp.nan), axis=0)
    s = jnp.where(nadir - z > 0, nadir - z, median - z)
    return z, jnp.where(jnp.isfinite(s) & (s > 0), s, 1.0)


@functools.partial(jax.jit, static_argnames=("objective_fn", "n_particles", "iters", "n_probe", "rho"))
def _minimize_front(
    objective_fn: Callable,
    key: jax.Array,
    lower: jax.Array,
    upper: jax.Array,
    weights: jax.Array,
    args: Any,
    *,
    n_particles: int,
    iters: int,
    n_probe: int,
    rho: float,
) -> FrontSearch:
    k_probe, k_swarms = jax.random.split(key)
    probe = jax.random.uniform(k_probe, (n_probe, lower.shape[0]), lower.dtype, lower, upper)
    f_probe = _sanitised(objective_fn(probe, *args))
    z, s = _probe_ideal_and_scale(f_probe)
    fitness = _Scalarised(objective_fn, rho)

    def swarm(w: jax.Array, k: jax.Array) -> jax.Array:
        r = pso.minimize(fitness, k, lower, upper, n_particles, iters, args=(w, z, s, args))
        return r.best_position

    best = jax.vmap(swarm)(weights, jax.random.split(k_swarms, weights.shape[0]))
    f_best = _sanitised(objective_fn(best, *args))
    x, f = jnp.concatenate([probe, best]), jnp.concatenate([f_probe, f_best])
    return FrontSearch(x, f, non_dominated(f), z, s, weights)


def minimize_front(
    objective_fn: Callable,
    key: jax.Array,
    lower: Any,
    upper: Any,
    weights: Any,
    *,
    args: Any = (),
    n_particles: int = N_PARTICLES,
    iters: int = ITERS,
    n_probe: int = N_PROBE,
    rho: float = RHO,
) -> FrontSearch:
    """Returns the Chebyshev front search of ``objective_fn`` over the box [lower, upper]: a probe
    of ``n_probe`` uniform points, then one standard PSO of ``n_particles`` × ``iters`` per row of
    ``weights`` (w, m), all in one jitted, vmapped call.

    ``objective_fn(x (n, d), *args) -> (n, m)``, lower is better in every column, hashable
    (static); NaN counts as +inf. ``rho`` > 0 is the augmentation ρ. Minimisation throughout.
    """
    lower, upper = jnp.asarray(lower), jnp.asarray(upper)
    weights = jnp.asarray(weights, lower.dtype)
    if weights.ndim != 2 or weights.shape[1] < 2:
        raise ValueError(f"weights must be (w, m) with m >= 2 objectives, got shape {weights.shape}")
    for name, v, lo in (("n_particles", n_particles, 1), ("iters", iters, 1), ("n_probe", n_probe, 2)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    if not (isinstance(rho, (int, float)) and 0 < rho < 1):
        raise ValueError(f"rho must be a number in (0, 1), got {rho!r}")
    return _minimize_front(
        objective_fn,
        key,
        lower,
        upper,
        weights,
        args,
        n_particles=n_particles,
        iters=iters,
        n_probe=n_probe,
        rho=float(rho),
    )


# ---------------------------------------------------------------------------------------------
# the closed loop's objectives

FIELDS = tuple(
    f for f in objectives_module.RunMetrics._fields if f not in ("failed", "f_desired", "duration")
)


def objective_names() -> tuple[str, ...]:
    """Returns the names ``pareto_front`` takes: RunMetrics figures and ``objectives.OBJECTIVES``."""
    return tuple(dict.fromkeys(FIELDS + tuple(objectives_module.OBJECTIVES)))


@dataclasses.dataclass(frozen=True)
class _LoopObjectives:
    """``(positions (n, d) in the search box, task, base, lower, upper) -> (n, m)`` objectives of
    the closed loop over a space of ``structure``; each a RunMetrics field or a named objective."""

    names: tuple[str, ...]
    structure: tuple

    def one(self, values: jax.Array, task: Task, base: jax.Array) -> jax.Array:
        params, t = space_module.apply(self.structure, values, task, base)
        m = objectives_module.run_metrics(params, t)
        cols = []
        for name in self.names:
            fn = objectives_module.OBJECTIVES.get(name) or operator.attrgetter(name)
            cols.append(objectives_module.value(m, fn))
        return jnp.stack(cols)

    def __call__(
        self, x: jax.Array, task: Task, base: jax.Array, lower: jax.Array, upper: jax.Array
    ) -> jax.Array:
        values = space_module.to_values(x, self.structure, lower, upper)
        return jax.vmap(self.one, in_axes=(0, None, None))(values, task, base)


def evaluate(
    task: Task, values: Any, objectives: Sequence[str] = ("ise", "peak_force"), space: Any = None
) -> np.ndarray:
    """Returns the (n, m) objectives of ``values`` (n, d) (or one (d,) point: (m,)) of ``space``
    on ``task``, as ``pareto_front`` evaluates them (+inf for a failed run)."""
    space = space_module.Space.default() if space is None else space
    names = _check_names(objectives)
    x = jnp.asarray(values, jnp.result_type(float))
    single = x.ndim == 1
    fn = _LoopObjectives(names, space.structure)
    base = space.base_params(x.dtype)
    f = jax.jit(jax.vmap(fn.one, in_axes=(0, None, None)))(jnp.atleast_2d(x), task, base)
    return np.asarray(f)[0] if single else np.asarray(f)


def _check_names(objectives: Sequence[str]) -> tuple[str, ...]:
    names = tuple(objectives) if not isinstance(objectives, str) else (objectives,)
    allowed = objective_names()
    for n in names:
        if n not in allowed:
            raise ValueError(f"objectives: each must be one of {allowed}, got {n!r}")
    if len(names) not in (2, 3) or len(set(names)) != len(names):
        raise ValueError(f"objectives: give 2 or 3 distinct names, got {names}")
    return names


def pareto_front(
    task: Task,
    key: jax.Array,
    objectives: Sequence[str] = ("ise", "peak_force"),
    *,
    space: space_module.Space | None = None,
    n_weights: int = N_WEIGHTS,
    n_particles: int = N_PARTICLES,
    iters: int = ITERS,
    n_probe: int = N_PROBE,
    weights: Any = None,
) -> ParetoFront:
    """Returns the Pareto front of two or three ``objectives`` of the closed loop on ``task``
    over ``space`` (default ``Space.default()``, the (m, b, k) box), in one jitted call.

    ``objectives``: names of ``RunMetrics`` figures (``"ise"``, ``"peak_force"``,
    ``"time_to_force"``, ``"overshoot_pct"``, ``"itae"``, ...) or of ``objectives.OBJECTIVES``;
    all minimised. ``n_weights`` Chebyshev weight vectors (``simplex_weights``; or ``weights``
    (w, m) given), one PSO of ``n_particles`` × ``iters`` each, after a probe of ``n_probe``
    uniform points of the search box (module docstring). The returned points are non-dominated
    among every candidate evaluated, with duplicates removed, sorted by the first objective.
    """
    space = space_module.Space.default() if space is None else space
    if not isinstance(space, space_module.Space):
        raise ValueError(f"space must be None or a jaxforce.Space, got {type(space).__name__}")
    names = _check_names(objectives)
    dtype = jnp.result_type(float)
    check_dtype(task, dtype)
    space.check(task)
    w = simplex_weights(len(names), n_weights) if weights is None else np.asarray(weights, float)
    if w.ndim != 2 or w.shape[1] != len(names) or np.any(w < 0) or not np.all(w.sum(axis=1) > 0):
        raise ValueError(f"weights must be (w, {len(names)}) non-negative rows, not all 0, got {w.shape}")
    w = w / w.sum(axis=1, keepdims=True)
    lower, upper = jnp.asarray(space.lower, dtype), jnp.asarray(space.upper, dtype)
    box = space.search_box(dtype)
    fn = _LoopObjectives(names, space.structure)
    r = minimize_front(
        fn,
        key,
        box[0],
        box[1],
        w,
        args=(task, space.base_params(dtype), lower, upper),
        n_particles=n_particles,
        iters=iters,
        n_probe=n_probe,
    )
    mask = np.asarray(r.front)
    f = np.asarray(r.f)[mask]
    x = np.asarray(space_module.to_values(r.x, space.structure, lower, upper))[mask]
    f, first = np.unique(f, axis=0, return_index=True)  # sorted by the first objective, then the next
    x = x[first]
    return ParetoFront(
        objectives=names,
        points=f,
        params=x,
        values={n: x[:, i] for i, n in enumerate(space.names)},
        ideal=np.asarray(r.ideal),
        scale=np.asarray(r.scale),
        evaluations=n_probe + w.shape[0] * (n_particles * (iters + 1) + 1),
    )


# ---------------------------------------------------------------------------------------------
# hypervolume


def _hv2(points: np.ndarray, reference: np.ndarray) -> float:
    """Exact 2-D hypervolume of ``points`` (p, 2) below ``reference`` (2,): a sweep in the first
    objective, each point that lowers the best second objective adding the strip from it to the
    reference."""
    p = points[np.all(points < reference, axis=1)]
    total, best_y = 0.0, float(reference[1])
    for x, y in p[np.lexsort((p[:, 1], p[:, 0]))]:
        if y < best_y:
            total += (float(reference[0]) - float(x)) * (best_y - float(y))
            best_y = float(y)
    return total


def hypervolume(points: Any, reference: Any) -> float:
    """Returns the hypervolume dominated by ``points`` (p, m), m = 2 or 3, and bounded by
    ``reference`` (m,) (minimisation: the measure of {y : some point <= y < reference}).

    Exact: m = 2 by a sweep over the points sorted by the first objective; m = 3 by slicing
    along the third objective (between consecutive distinct values, the slice's 2-D
    hypervolume of the points at or below it times its thickness). Points not strictly below
    the reference in every objective add nothing."""
    p = np.asarray(points, float)
    ref = np.asarray(reference, float)
    if p.ndim != 2 or p.shape[1] not in (2, 3) or ref.shape != (p.shape[1],):
        raise ValueError(f"points must be (p, 2) or (p, 3) and reference (m,), got {p.shape}, {ref.shape}")
    if not np.all(np.isfinite(ref)):
        raise ValueError(f"reference must be finite, got {ref}")
    p = p[np.all(np.isfinite(p), axis=1)]
    if p.shape[1] == 2:
        return _hv2(p, ref)
    p = p[np.all(p < ref, axis=1)]
    levels = np.unique(np.append(p[:, 2], ref[2]))
    total = 0.0
    for lo, hi in itertools.pairwise(levels):
        total += _hv2(p[p[:, 2] <= lo][:, :2], ref[:2]) * (hi - lo)
    return total
