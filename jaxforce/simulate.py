"""Closed-loop rollouts: ``simulate`` (the trajectory) and ``ise`` (the fitness) as one jitted
``lax.scan`` of ``loop.step``, and the step-response ``metrics`` of a trajectory.

The simulation runs in the floating dtype of ``params`` (float32 unless x64 is on and params are
float64), whatever the dtype of the robot's NumPy tables. A failed run (non-finite state, tool out
of the workspace box; ``loop``) scores ISE = +inf, decided in exactly one place (``_fitness``).
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero
from jax.typing import ArrayLike

from jaxforce import loop
from jaxforce._checks import check_params, is_concrete
from jaxforce.task import Task, check_dtype


class Trajectory(NamedTuple):
    """Per-step record of a simulation (leading axis: time, n_steps samples at t = k·dt)."""

    t: jax.Array  # (n,) time, s
    q: jax.Array  # (n, dof) joint angles, rad
    qd: jax.Array  # (n, dof) joint speeds, rad/s
    tool: jax.Array  # (n, 3) tool position in the base frame, m
    x: jax.Array  # (n,) tool coordinate along the wall normal, n·p, m
    x_ref: jax.Array  # (n,) approach ramp x_r (along the normal), m
    x_cmd: jax.Array  # (n,) commanded x_c = x_r + Δx (along the normal), m
    f: jax.Array  # (n,) contact force, N
    f_ref: jax.Array  # (n,) filtered force reference f_r, N
    tau: jax.Array  # (n, dof) joint torques, N m
    f_measured: jax.Array  # (n,) force the controller saw (noise, delay), N
    k_hat: jax.Array  # (n,) adapter's stiffness estimate (nominal k_env without an adapter), N/m
    f_desired: jax.Array  # () f_d, N
    x_wall: jax.Array  # () wall offset along its normal, m
    wall_normal: jax.Array  # (3,) wall unit normal (curved surface: its normal below the start)
    failed: jax.Array  # () bool, the run blew up or left the workspace
    phase: Any = None  # (n,) int32: 0 approach, 1 settle, 2 sliding, 3 path finished (loop.phase)
    f_t: Any = None  # (n,) friction force magnitude on the tool, N (0 without friction)
    ref: Any = None  # (n, 3) reference surface point (the held point without a path), m
    normal: Any = None  # (n, 3) contact normal at the tool point (into the part)
    frame: Any = None  # (n, 3, 3) rows t1, t2, n: the task frame (6-D admittance only)
    offset: Any = None  # (n, 6) admittance offsets along / about x, y, z, rx, ry, rz, m and rad (6-D only)
    wrench: Any = None  # (n, 6) measured wrench in the task frame, N and N m (6-D only)


def _cast(tree, dtype):
    """Returns ``tree`` with every floating leaf as ``dtype`` (keys and integers untouched)."""

    def cast(x):
        return jnp.asarray(x, dtype) if jnp.issubdtype(jnp.result_type(x), jnp.floating) else x

    return jax.tree.map(cast, tree)


def in_run_dtype(params: jax.Array, task: Task) -> tuple[jax.Array, Task]:
    """Returns (params, task) in the dtype the closed loop runs in: the params' floating dtype
    (JAX's default float for integer params), every floating leaf of ``task`` cast to it."""
    params = jnp.asarray(params)
    dtype = params.dtype if jnp.issubdtype(params.dtype, jnp.floating) else jnp.result_type(float)
    return params.astype(dtype), _cast(task, dtype)


def rollout(params: jax.Array, task: Task, records: bool = True) -> tuple[loop.LoopState, loop.Record]:
    """Returns (final state, per-step records) of the closed loop: ``lax.scan`` of ``loop.step``.

    ``records=False`` drops the records (None), so memory does not grow with the horizon.
    """
    params, task = in_run_dtype(params, task)
    consts = loop.prepare(params, task)

    def body(state, k):
        new, record = loop.step(task, consts, state, k)
        return new, record if records else None

    return loop.scan_steps(body, loop.init(params, task, consts), task, params)


def _fitness(final: loop.LoopState) -> jax.Array:
    return _failed_to_inf(final.failed, final.ise)


def _failed_to_inf(failed: jax.Array, value: jax.Array) -> jax.Array:
    # The one place where a failed or non-finite run becomes +inf (ISE and every objective).
    return jnp.where(failed | ~jnp.isfinite(value), jnp.inf, value)


def _plain_ise(params: jax.Array, task: Task) -> jax.Array:
    return _fitness(rollout(params, task, records=False)[0])


@jax.custom_jvp
def _ise_value(params: jax.Array, task: Task) -> jax.Array:
    return _plain_ise(params, task)


def _zeros_for(t: Any) -> Any:
    if not isinstance(t, SymbolicZero):
        return t
    aval: Any = t.aval
    return np.zeros(aval.shape, aval.dtype)


def _split(tree: Any) -> tuple[list, list, tuple]:
    # (traced floating leaves, the other leaves, how to put them back). Python numbers stay
    # "other": the physics folds them as compile-time constants.
    leaves, treedef = jax.tree.flatten(tree)
    mask = tuple(isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jnp.floating) for x in leaves)
    floats = [x for x, m in zip(leaves, mask) if m]
    others = [x for x, m in zip(leaves, mask) if not m]
    return floats, others, (treedef, mask)


def _merge(floats: list, others: list, spec: tuple) -> Any:
    treedef, mask = spec
    f, o = iter(floats), iter(others)
    return treedef.unflatten([next(f) if m else next(o) for m in mask])


def _ise_and_gradient(params: jax.Array, task: Task) -> tuple[jax.Array, jax.Array]:
    """Returns (ISE fitness, its gradient in params) by forward sensitivities: one ``lax.scan`` of
    ``loop.step`` whose carry is the state and its derivative along each parameter direction
    (the step's JVP, vmapped over the directions; the primal is computed once)."""
    params, task = in_run_dtype(params, task)
    basis = jnp.eye(params.shape[0], dtype=params.dtype)
    consts = loop.prepare(params, task)
    _, c_others, c_spec = _split(consts)
    _, s_others, s_spec = _split(loop.init(params, task, consts))

    def start(p: jax.Array) -> tuple[list, list]:
        c = loop.prepare(p, task)
        return _split(c)[0], _split(loop.init(p, task, c))[0]

    # The start's floats come from its JVP, so the program computes them once (the direct
    # call above only supplies the structure and the non-floating leaves).
    start_jvp = lambda e: jax.jvp(start, (params,), (e,))  # noqa: E731
    (c_floats, s_floats), (dc, ds) = jax.vmap(start_jvp, out_axes=(None, 0))(basis)

    def body(carry: tuple, k: jax.Array) -> tuple[tuple, None]:
        floats, others, d_floats = carry

        def step(cf: list, sf: list) -> tuple[list, list]:
            new, _ = loop.step(task, _merge(cf, c_others, c_spec), _merge(sf, others, s_spec), k, True)
            nf, no, _ = _split(new)
            return nf, no

        new_f, d_new, new_o = jax.vmap(
            lambda tc, ts: jax.jvp(step, (c_floats, floats), (tc, ts), has_aux=True),
            out_axes=(None, 0, None),
        )(dc, d_floats)
        return (new_f, new_o, d_new), None

    (floats, others, d_floats), _ = loop.scan_steps(body, (s_floats, s_others, ds), task, params)
    fitness = lambda sf: _fitness(_merge(sf, others, s_spec))  # noqa: E731
    value, row = jax.vmap(lambda t: jax.jvp(fitness, (floats,), (t,)), out_axes=(None, 0))(d_floats)
    return value, row


@functools.partial(_ise_value.defjvp, symbolic_zeros=True)
def _ise_value_jvp(primals: tuple, tangents: tuple) -> tuple[jax.Array, jax.Array]:
    # Forward sensitivities (``_ise_and_gradient``): the ISE and its derivative along all three
    # parameter directions from one scan, and the output tangent is that gradient row times the
    # input tangent. That product is the only linear part, so reverse mode (jax.grad) transposes
    # a dot product instead of the whole closed loop: grad, jvp and jacfwd all compile and run
    # as this one forward scan. Derivatives along Task leaves (k_env, f_desired, ...) take JAX's
    # own jvp of the scan.
    params, task = primals
    d_params, d_task = tangents
    is_zero = lambda t: isinstance(t, SymbolicZero)  # noqa: E731
    task_leaves = jax.tree.leaves(d_task, is_leaf=is_zero)
    if not all(is_zero(t) for t in task_leaves):
        d_task = jax.tree.map(_zeros_for, d_task, is_leaf=is_zero)
        return jax.jvp(_plain_ise, (params, task), (_zeros_for(d_params), d_task))
    value, row = _ise_and_gradient(params, task)
    if is_zero(d_params):
        return value, jnp.zeros_like(value)
    return value, row @ jnp.asarray(d_params, row.dtype)


@jax.jit
def _ise(params: jax.Array, task: Task) -> jax.Array:
    return _ise_value(params, task)


@jax.jit
def _simulate(params: jax.Array, task: Task) -> Trajectory:
    final, rec = rollout(params, task)
    q, qd, tool, tau = (jnp.stack(v, axis=-1) for v in (rec.q, rec.qd, rec.tool, rec.tau))
    f = rec.f
    cast = _cast(task, f.dtype)
    phase = loop.phase(cast, loop.surface_consts(cast) if loop.sliding(task) else None, rec.t)
    if rec.ref is None:  # the wall's code: the held point on the plane, its normal, no friction
        n, start = jnp.asarray(cast.wall.normal), jnp.asarray(cast.start)
        held = start + (cast.x_wall - jnp.dot(n, start)) * n
        f_t = jnp.zeros_like(f)
        ref, normal = (jnp.broadcast_to(v, f.shape + (3,)) for v in (held, n))
    else:
        f_t = rec.f_t
        ref, normal = (
            jnp.stack([jnp.broadcast_to(c, f.shape) for c in v], axis=-1) for v in (rec.ref, rec.normal)
        )
    frame = offset = wrench = None
    if rec.offset is not None:
        offset, wrench = (
            jnp.stack([jnp.broadcast_to(c, f.shape) for c in v], axis=-1) for v in (rec.offset, rec.wrench)
        )
        frame = jnp.stack(
            [jnp.stack([jnp.broadcast_to(c, f.shape) for c in a], axis=-1) for a in rec.frame], axis=-2
        )
    return Trajectory(
        rec.t,
        q,
        qd,
        tool,
        rec.x,
        rec.x_ref,
        rec.x_cmd,
        f,
        rec.f_ref,
        tau,
        rec.f_measured,
        rec.k_hat,
        jnp.asarray(task.f_desired, f.dtype),
        jnp.asarray(task.x_wall, f.dtype),
        jnp.asarray(task.wall.normal, f.dtype),
        final.failed,
        phase,
        f_t,
        ref,
        normal,
        frame,
        offset,
        wrench,
    )


def ise(params: ArrayLike, task: Task) -> jax.Array:
    """Returns the fitness of eq. (23), ∫(f_r − f)² dt (N² s), for impedance params (m, b, k).

    A run that fails (non-finite state, tool leaving the workspace) returns +inf, never NaN.
    Works under ``jit``, ``vmap`` (over params: one call for a swarm; over Task leaves such as
    k_env) and ``grad``. Only the final state is kept, so memory does not grow with the horizon.
    Raises ValueError for params that are not float32/float64 of shape (3,), or, when concrete,
    not finite with m > 0, b >= 0, k >= 0 (traced ones outside that range fail: +inf), and for
    task numbers that overflow the params' dtype (``task.check_dtype``).
    """
    params = _checked(params, task)
    value = _ise(params, task)
    if is_concrete(params):  # checked above
        return value
    # traced: the range check cannot raise, so a run outside it scores what a failed run scores
    ok = jnp.all(jnp.isfinite(params)) & (params[0] > 0) & (params[1] >= 0) & (params[2] >= 0)
    return jnp.where(ok, value, jnp.inf)


def simulate(params: ArrayLike, task: Task) -> Trajectory:
    """Returns the ``Trajectory`` of the closed loop (Fig. 1) for impedance params (m, b, k).

    Checks its arguments like ``ise``."""
    return _simulate(_checked(params, task), task)


def _checked(params: ArrayLike, task: Task) -> jax.Array:
    params = check_params(params)
    check_dtype(task, params.dtype)
    return params


def metrics(traj: Trajectory) -> dict[str, jax.Array]:
    """Returns the step-response figures of a contact-force trajectory (SI units).

    - ``ise``: ∫(f_r − f)² dt (eq. 23, rectangle rule; +inf if the run failed);
    - ``peak_force``: max f; ``overshoot_pct``: max(0, max f − f_d)/f_d·100;
    - ``steady_force``: mean f over the last 10 % of the horizon; ``steady_state_error``: f_d − that;
    - ``settling_time``: time from the force switch-on until f stays within ±2 % of f_d around
      ``steady_force`` (+inf if it is outside that band at the end);
    - ``contact_time``: first time f > 0 (+inf if never); ``final_x``: the tool's n·p at the end.
    Works under ``jax.vmap`` over trajectories.
    """
    t, f, f_ref = traj.t, traj.f, traj.f_ref
    dt = t[1] - t[0] if t.shape[0] > 1 else jnp.asarray(1.0, t.dtype)
    f_d = traj.f_desired
    ise_value = jnp.where(traj.failed, jnp.inf, jnp.sum((f_ref - f) ** 2) * dt)
    tail = max(1, t.shape[0] // 10)
    steady = jnp.mean(f[-tail:])
    outside = jnp.abs(f - steady) > 0.02 * f_d
    idx = jnp.arange(t.shape[0])
    last_out = jnp.max(jnp.where(outside, idx, -1))
    switched = f_ref > 0
    t_on = jnp.where(jnp.any(switched), t[jnp.argmax(switched)], jnp.inf)
    settle = jnp.where(outside[-1] | traj.failed, jnp.inf, jnp.maximum(0.0, (last_out + 1) * dt - t_on))
    touching = f > 0
    peak = jnp.max(f)
    return {
        "ise": ise_value,
        "peak_force": peak,
        "overshoot_pct": jnp.maximum(0.0, peak - f_d) / f_d * 100.0,
        "steady_force": steady,
        "steady_state_error": f_d - steady,
        "settling_time": settle,
        "contact_time": jnp.where(jnp.any(touching), t[jnp.argmax(touching)], jnp.inf),
        "final_x": traj.x[-1],
    }
