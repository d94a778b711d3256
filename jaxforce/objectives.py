"""Tuning objectives: a scalar cost of one closed-loop run, from figures accumulated in the scan.

``run_metrics(params, task)`` scans ``loop.step`` like ``simulate.ise`` and carries, beside the
loop state (whose ISE is the ISE of eq. 23), a few running figures of the contact
force — no trajectory is stored, so a swarm costs what the ISE costs plus a handful of scalar
operations per step. An objective is any function ``objective(m: RunMetrics) -> ()`` built from
``jax.numpy`` (jit/vmap/jvp-able); ``value`` / ``fitness`` apply it and turn a failed or
non-finite run into +inf in ``simulate``'s one place for it. Built in (``OBJECTIVES``):

- ``"ise"``: ∫(f_r − f)² dt (eq. 23, N² s), the paper's fitness;
- ``"itae"``: ∫ t |f_r − f| dt (N s²), which weighs late errors (ringing, offset) more;
- ``"ise+overshoot"``: ``OvershootPenalty()``, ISE + w · (max f − (1 + θ) f_d)₊² with θ = 1 %
  and w = 10 s: zero below the threshold, and a 1 N excess costs 10 N² s — more than the whole
  ISE of the paper's case — so the tuned force stays within θ of f_d where the gains allow it;
- ``"sliding"``: ISE + ∫_sliding (f − f_d)² dt (N² s): the whole run's ISE (the approach's impact
  and the settle included) with the sliding phase (phase 2, ``loop.phase``) counted once more,
  against f_d itself — the force the process needs — so on a path the force error while
  sliding weighs double. Smooth in the gains like the ISE (refinement works on it); equal to
  the ISE for a task without a path.

The sliding figures (``slide_*``) are taken over phase 2 only, and are 0 for a task without a
path: RMS and max |f − f_d|, the time with f above ``Task.force_limit`` (default 1.5 f_d), the
time out of contact (f = 0), and the RMS tangential distance between the tool point and the
reference surface point (the component of p − c_ref across the contact normal at the tool).

``Constrained(objective, constraints)`` scores an objective under limits on the run's figures
(overshoot ≤ 2 %, time to force ≤ T, ...), feasibility first.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxforce import loop
from jaxforce.simulate import _cast, _failed_to_inf
from jaxforce.task import Task


class RunMetrics(NamedTuple):
    """Figures of one closed-loop run (rectangle rule at t = k·dt, like the ISE of eq. 23)."""

    ise: jax.Array  # () ∫(f_r − f)² dt, N² s (the loop's own accumulator)
    iae: jax.Array  # () ∫|f_r − f| dt, N s
    itae: jax.Array  # () ∫ t |f_r − f| dt, N s²
    peak_force: jax.Array  # () max f over the run, N
    overshoot_pct: jax.Array  # () max(0, peak_force − f_d) / f_d · 100, %
    steady_force: jax.Array  # () mean f over the last 10 % of the horizon, N
    final_force: jax.Array  # () f at the last step, N
    time_to_force: jax.Array  # () first t with f >= (1 − FORCE_BAND) f_d, s; the horizon T if never
    f_desired: jax.Array  # () f_d, N
    duration: jax.Array  # () horizon T = n_steps · dt, s
    failed: jax.Array  # () bool: the run blew up or left the workspace
    slide_ise: jax.Array  # () ∫_sliding (f − f_d)² dt, N² s
    slide_rms_force_error: jax.Array  # () RMS |f − f_d| while sliding, N
    slide_max_force_error: jax.Array  # () max |f − f_d| while sliding, N
    slide_time_over_limit: jax.Array  # () time with f > force_limit while sliding, s
    slide_time_out_of_contact: jax.Array  # () time with f = 0 while sliding, s
    slide_rms_path_error: jax.Array  # () RMS tangential distance tool ↔ reference point while sliding, m
    slide_duration: jax.Array  # () time spent sliding within the horizon, s


Objective = Callable[[RunMetrics], jax.Array]


FORCE_BAND = 0.02  # time_to_force: the force has come within 2 % of f_d (from below)


class _Acc(NamedTuple):
    iae: jax.Array
    itae: jax.Array
    peak: jax.Array
    tail_sum: jax.Array
    last_f: jax.Array
    reached: jax.Array  # first t with f >= (1 − FORCE_BAND) f_d, +inf until then
    slide: _Slide | None  # with a path only


class _Slide(NamedTuple):
    ise: jax.Array
    max_err: jax.Array
    over: jax.Array
    out: jax.Array
    path_sq: jax.Array
    time: jax.Array


def _slide_update(acc: _Slide, task: Task, rec: loop.Record, sliding: jax.Array, limit: jax.Array) -> _Slide:
    err = rec.f - task.f_desired
    dt = jnp.where(sliding, task.dt, 0.0)
    e = tuple(a - b for a, b in zip(rec.tool, rec.ref))
    along = sum(a * b for a, b in zip(e, rec.normal))
    e_t = tuple(a - along * b for a, b in zip(e, rec.normal))
    return _Slide(
        acc.ise + err * err * dt,
        jnp.maximum(acc.max_err, jnp.where(sliding, jnp.abs(err), 0.0)),
        acc.over + jnp.where(rec.f > limit, dt, 0.0),
        acc.out + jnp.where(rec.f > 0, 0.0, dt),
        acc.path_sq + sum(c * c for c in e_t) * dt,
        acc.time + dt,
    )


def run_metrics(params: jax.Array, task: Task) -> RunMetrics:
    """Returns the ``RunMetrics`` of the closed loop for impedance params (m, b, k), in one scan.

    The same rollout as ``simulate.ise`` (dtype of ``params``, records dropped by the scan); the
    extra figures ride in the carry. Works under jit, vmap and forward-mode differentiation. The
    step is traced with the derivative programs' fusion cuts (``loop.step(cut_fusions=True)``),
    which keep JAX's own derivatives of it quick to compile; ISE alone takes the faster forward
    program and its own derivative rule. The two programs round differently: ``.ise`` equals
    ``simulate.ise`` to rounding, not bit for bit (float32: relative differences up to 9e-6
    measured, ``tests/test_objectives.py``).
    """
    params = jnp.asarray(params)
    dtype = params.dtype if jnp.issubdtype(params.dtype, jnp.floating) else jnp.result_type(float)
    params = params.astype(dtype)
    task = _cast(task, dtype)
    consts = loop.prepare(params, task)
    n = task.n_steps
    tail = max(1, n // 10)

    def body(carry, k):
        state, acc = carry
        # the derivative program's cuts: refinement differentiates this scan by JAX's own AD
        new, rec = loop.step(task, consts, state, k, True)
        err = jnp.abs(rec.f_ref - rec.f) * task.dt
        slide = acc.slide
        if slide is not None:
            sliding = loop.phase(task, consts.surface, rec.t) == 2
            slide = _slide_update(slide, task, rec, sliding, limit)
        first = jnp.isinf(acc.reached) & (rec.f >= (1.0 - FORCE_BAND) * task.f_desired)
        acc = _Acc(
            acc.iae + err,
            acc.itae + rec.t * err,
            jnp.maximum(acc.peak, rec.f),
            acc.tail_sum + jnp.where(k >= n - tail, rec.f, 0.0),
            rec.f,
            jnp.where(first, rec.t, acc.reached),
            slide,
        )
        return (new, acc), None

    zero = jnp.zeros((), dtype)
    f_d = jnp.asarray(task.f_desired, dtype)
    limit = 1.5 * f_d if task.force_limit is None else jnp.asarray(task.force_limit, dtype)
    slide0 = _Slide(zero, zero, zero, zero, zero, zero) if task.path is not None else None
    acc0 = _Acc(zero, zero, jnp.asarray(-jnp.inf, dtype), zero, zero, jnp.asarray(jnp.inf, dtype), slide0)
    (final, acc), _ = loop.scan_steps(body, (loop.init(params, task, consts), acc0), task, params)
    sl = acc.slide if acc.slide is not None else _Slide(zero, zero, zero, zero, zero, zero)
    moved = sl.time > 0
    per_s = jnp.where(moved, sl.time, 1.0)

    def rms(total: jax.Array) -> jax.Array:  # sqrt(total / time), 0 (and its derivative) when never sliding
        x = total / per_s
        safe = jnp.where(moved & (x > 0), x, 1.0)
        return jnp.where(moved & (x > 0), jnp.sqrt(safe), 0.0)

    return RunMetrics(
        ise=final.ise,
        iae=acc.iae,
        itae=acc.itae,
        peak_force=acc.peak,
        overshoot_pct=jnp.maximum(0.0, acc.peak - f_d) / f_d * 100.0,
        steady_force=acc.tail_sum / tail,
        final_force=acc.last_f,
        time_to_force=jnp.where(jnp.isinf(acc.reached), jnp.asarray(n * task.dt, dtype), acc.reached),
        f_desired=f_d,
        duration=jnp.asarray(n * task.dt, dtype),
        failed=final.failed,
        slide_ise=sl.ise,
        slide_rms_force_error=rms(sl.ise),
        slide_max_force_error=sl.max_err,
        slide_time_over_limit=sl.over,
        slide_time_out_of_contact=sl.out,
        slide_rms_path_error=rms(sl.path_sq),
        slide_duration=sl.time,
    )


def ise(m: RunMetrics) -> jax.Array:
    """Returns the ISE of eq. (23), N² s."""
    return m.ise


def itae(m: RunMetrics) -> jax.Array:
    """Returns the ITAE ∫ t |f_r − f| dt, N s²."""
    return m.itae


@dataclasses.dataclass(frozen=True)
class OvershootPenalty:
    """ISE plus a squared-hinge penalty on overshoot: ``ise + weight · (peak − (1 + θ) f_d)₊²``.

    θ = ``threshold_pct`` / 100; ``weight`` in s, so the penalty is in N² s like the ISE. Smooth
    (C¹) in the gains, so gradient refinement works on it. Frozen, so equal penalties are equal
    static arguments (no retrace).
    """

    threshold_pct: float = 1.0  # overshoot allowed without penalty, % of f_d
    weight: float = 10.0  # s: cost of a 1 N excess in N² s

    def __post_init__(self) -> None:
        for name in ("threshold_pct", "weight"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value >= 0 and value < float("inf")):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")

    def __call__(self, m: RunMetrics) -> jax.Array:
        excess = jnp.maximum(0.0, m.peak_force - (1.0 + self.threshold_pct / 100.0) * m.f_desired)
        return m.ise + self.weight * excess**2


def sliding(m: RunMetrics) -> jax.Array:
    """Returns ISE + ∫_sliding (f − f_d)² dt, N² s: the sliding phase's force error weighs double."""
    return m.ise + m.slide_ise


CONSTRAINT_OPS = ("<=", ">=")
INFEASIBLE = 1e4  # Constrained's score floor for a run that breaks a constraint


@dataclasses.dataclass(frozen=True)
class Constrained:
    """An objective under constraints on the run's figures, feasibility first.

    ``constraints``: ``(field, op, limit)`` triples on ``RunMetrics`` fields, op ``"<="`` or
    ``">="`` (``("overshoot_pct", "<=", 2.0)``, ``("time_to_force", "<=", 0.5)``). A run that
    meets them all scores ``objective(m)``; one that breaks any scores ``infeasible + v``, v
    the sum of each broken constraint's violation relative to its limit (|g − limit| / |limit|,
    or the violation itself for a limit of 0). So every feasible run beats every infeasible one
    while the objective stays below ``infeasible`` (ISE and ITAE of the tasks here: tens of N² s
    against 1e4), and among infeasible runs the smaller violation wins, which leads a swarm that
    starts with none feasible towards the feasible set. The swarm's comparisons then follow
    Deb's feasibility rules. Not smooth at the constraint boundary: refinement steps only
    inside the feasible set help. Frozen, so equal objects share one compiled program.
    """

    objective: str | Callable[[RunMetrics], jax.Array] = "ise"
    constraints: tuple[tuple[str, str, float], ...] = ()
    infeasible: float = INFEASIBLE

    def __post_init__(self) -> None:
        resolve(self.objective)
        fields = [f for f in RunMetrics._fields if f not in ("failed",)]
        if not isinstance(self.constraints, tuple) or not self.constraints:
            raise ValueError(
                f"constraints must be a non-empty tuple of (field, op, limit), got {self.constraints!r}"
            )
        for c in self.constraints:
            if not (isinstance(c, tuple) and len(c) == 3):
                raise ValueError(f"each constraint must be (field, op, limit), got {c!r}")
            name, op, limit = c
            if name not in fields:
                raise ValueError(f"constraint field must be one of {tuple(fields)}, got {name!r}")
            if op not in CONSTRAINT_OPS:
                raise ValueError(f"constraint op must be one of {CONSTRAINT_OPS}, got {op!r}")
            if isinstance(limit, bool) or not isinstance(limit, (int, float)) or not math.isfinite(limit):
                raise ValueError(f"constraint limit of {name!r} must be a finite number, got {limit!r}")
        if not (isinstance(self.infeasible, (int, float)) and 0 < self.infeasible < float("inf")):
            raise ValueError(f"infeasible must be a finite number > 0, got {self.infeasible!r}")

    def violation(self, m: RunMetrics) -> jax.Array:
        """Returns the summed relative violation of the constraints (0 when all are met)."""
        total = jnp.zeros_like(jnp.asarray(m.ise))
        for name, op, limit in self.constraints:
            g = jnp.asarray(getattr(m, name))
            excess = g - limit if op == "<=" else limit - g
            total = total + jnp.maximum(0.0, excess) / (abs(limit) if limit != 0 else 1.0)
        return total

    def __call__(self, m: RunMetrics) -> jax.Array:
        v = self.violation(m)
        return jnp.where(v > 0, self.infeasible + v, resolve(self.objective)(m))


OBJECTIVES: dict[str, Objective] = {
    "ise": ise,
    "itae": itae,
    "ise+overshoot": OvershootPenalty(),
    "sliding": sliding,
}


def resolve(objective: str | Objective) -> Objective:
    """Returns the objective function named by ``objective`` (a key of ``OBJECTIVES``) or itself."""
    if isinstance(objective, str):
        if objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {tuple(OBJECTIVES)} or a callable, got {objective!r}")
        return OBJECTIVES[objective]
    if not callable(objective):
        raise ValueError(f"objective must be one of {tuple(OBJECTIVES)} or a callable, got {objective!r}")
    return objective


def value(m: RunMetrics, objective: Objective) -> jax.Array:
    """Returns ``objective(m)``, +inf where the run failed or the value is NaN/inf (any batch shape)."""
    v = jnp.asarray(objective(m), jnp.result_type(m.ise))
    if v.shape != jnp.shape(m.ise):
        raise ValueError(f"objective must return a scalar per run, got shape {v.shape}")
    return _failed_to_inf(m.failed, v)


def fitness(params: jax.Array, task: Task, objective: Objective) -> jax.Array:
    """Returns ``objective(run_metrics(params, task))``, +inf for a failed run or a NaN/inf value."""
    return value(run_metrics(params, task), objective)
