"""The closed force-control loop of the paper's Fig. 1 as a pure ``step`` made of named stages.

Brax/MJX style: ``consts = prepare(params, task)`` (start pose, filter discretisations: computed
once per rollout), ``state = init(params, task, consts)``, then ``step(task, consts, state, k) ->
(state, record)`` scanned over k = 0 … n_steps − 1 (``simulate``). One particle, one step;
``vmap`` adds the swarm axis outside. A step at t = k·dt runs, in this order (``docs/model.md``;
the order moves numbers at the 1e-3 level):

``sense``  — tool position p at the current q (plant kinematics), its coordinate x = n·p along the
             wall normal and speed ẋ, the true contact force f (eq. 18, unilateral) and what the
             force sensor reports (delay, noise; ``Task.sensor``);
``outer``  — latch the force switch (x > x_wall or the ramp reached x_goal); force reference
             f_r ← f_r + β (f_d·on − f_r) (eq. 17, exact); ISE += (f_r − f)² dt (eq. 23, true
             force); the optional adapter (RLS k̂, gain schedule; ``Task.adapter``); impedance
             filter [Δx, Δẋ] ← Φ [Δx, Δẋ] + Γ (f_r − f_measured) (eq. 16, exact ZOH); commanded
             x_c = x_r(t) + Δx along n, the tangential position and orientation held;
``inner``  — damped least-squares IK (eq. 5–8) warm-started from the previous q_d;
             q̇_d, q̈_d by differences; computed torque τ = RNEA(q, q̇, q̈_r) + Jᵀ F_measured
             (eq. 11) with q̈_r of eq. (13)–(15);
``plant``  — q̈ = forward_dynamics(plant, q, q̇, τ, F_true) (eq. 10), integrated by
             ``integrators.INTEGRATORS[task.integrator]``.

With a surface, friction, a path or the "normal" orientation (``sliding(task)``; static) the
step is ``_surface_step``: the same stages with the geometry local — ``sense`` takes the depth,
its rate and the normal at the tool point from ``Task.geometry`` and adds the friction to the
plant's tool wrench (``surface_contact``); ``outer`` ramps the depth below the reference surface
point; the commanded pose is c_ref + (x_r + Δx) n_ref, the reference point and normal of the path
at t (``reference``; ``phase`` says which part of the task t is in). Without them the step below
is the wall's, unchanged (docs/model.md, "Surfaces, friction and paths").

A run fails (ISE = +inf, decided in ``simulate``) when any state is non-finite, or the tool gets
more than ``WORKSPACE_RADIUS`` from the wall plane or sideways from its start line. The start
pose q0 is damped least-squares IK from ``robot.q_nominal`` (50 iterations) to the start point
with fk(q_nominal)'s orientation; the arm starts at rest. Forward kinematics is computed once per
state and shared by sensing, control and plant when the plant is the controller's model.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple, cast

import jax
import jax.numpy as jnp

from jaxforce import _algebra as A
from jaxforce._barrier import cut, cuts, opaque_one, share
from jaxforce.adapt import nearest_index, rls_update
from jaxforce.control import (
    contact_force,
    force_pi,
    impedance_zoh,
    joint_acceleration_ref,
    low_pass,
    ramp,
    reference_gain,
)
from jaxforce.dynamics import forward_dynamics_frames, rnea_frames
from jaxforce.integrators import INTEGRATORS
from jaxforce.kinematics import Frame, ik_rp, jacobian_from_frames, link_frames, tool_frame
from jaxforce.paths import Arc, Line, Waypoints, profile, timing
from jaxforce.robot import Robot
from jaxforce.task import NORMAL_AXIS, SETTLE, WORKSPACE_RADIUS, Task

START_IK_ITERS = 50


class Consts(NamedTuple):
    """Per-rollout constants (``prepare``). Vectors are tuples of scalars (see ``_algebra``)."""

    q0: tuple  # n × () start configuration, rad
    R0: A.Mat3  # held tool orientation, fk(q_nominal)
    normal: A.Vec3  # wall unit normal n
    p_tangent: A.Vec3  # start − (n·start) n: the held tangential part of the tool position, m
    x_start: jax.Array  # () n·start, m
    beta: jax.Array  # () force-reference gain 1 − e^(−dt/c)
    zoh: tuple  # (Φ00, Φ01, Φ10, Φ11, Γ0, Γ1) impedance filter discretisation of params
    zoh_table: tuple | None  # the schedule's discretisations, 6 × (G,) (adapter only)
    surface: SurfaceConsts | None = None  # the surface code's constants (``sliding(task)`` only)
    adm: AdmittanceConsts | None = None  # the 6-D admittance's constants (``Task.admittance`` only)


class AdmittanceConsts(NamedTuple):
    """Per-rollout constants of the 6-D admittance (``Task.admittance``)."""

    zoh: tuple  # 6 × (Φ00, Φ01, Φ10, Φ11, Γ0, Γ1), axes x … rz; None: z (``Consts.zoh``), unselected
    axis: A.Vec3  # without a path: the base axis t1 is made from (the one least along n0)


class SurfaceConsts(NamedTuple):
    """Per-rollout constants of the surface code: the approach, the path and its timing."""

    c0: A.Vec3  # the surface point nearest the start, m
    n0: A.Vec3  # the contact normal there (the approach direction)
    d0: jax.Array  # () sd(start): the approach's distance, m
    depth_goal: jax.Array  # () where the ramp stops: depth x_goal − x_wall below c0 along n0, m
    t_goal: jax.Array  # () when the ramp reaches it, s
    t_slide: jax.Array  # () when the path starts: t_goal + settle, s
    path: tuple | None  # the path's geometry (``paths.Path._prepare``)
    length: jax.Array | None  # () the path's length, m
    t_path: jax.Array | None  # () the path's duration, s


class AdapterState(NamedTuple):
    """Online adapter sub-state (``Task.adapter``)."""

    k_hat: jax.Array  # () RLS stiffness estimate, N/m
    rls_p: jax.Array  # () RLS covariance
    k_gains: jax.Array  # () stiffness the current impedance gains were chosen for, N/m
    zoh: tuple  # current impedance filter discretisation (6 scalars)


class LoopState(NamedTuple):
    """Carry of the closed-loop scan (one particle)."""

    q: tuple  # n × () joint angles, rad
    qd: tuple  # n × () joint speeds, rad/s
    q_des: tuple  # n × () previous IK solution q_d
    qd_des: tuple  # n × () previous desired joint speed q̇_d
    dx: tuple  # 2 × () impedance filter state Δx (m), Δẋ (m/s)
    f_ref: jax.Array  # () filtered force reference f_r, N
    on: jax.Array  # () bool, force reference switched on (latched)
    ise: jax.Array  # () accumulated ∫(f_r − f)² dt, N² s
    failed: jax.Array  # () bool, the run blew up or left the workspace
    f_past: tuple | None  # sensor delay × () true forces of the last steps (oldest first), N
    adapter: AdapterState | None
    f_filt: Any = None  # the sensor low-pass's last output: () N; 6-D: ((), 3 × () tangential force)
    pi: Any = None  # () the force PI's integral contribution I, N (``Task.force_pi``)
    adm: Any = None  # 6-D admittance: (o, ȯ, θ, θ̇), 4 × 3 × () base-frame tangential and rotation offsets


class Contact(NamedTuple):
    """The surface's action on the tool at a plant state (``surface_contact``)."""

    p: A.Vec3  # tool point, m
    depth: jax.Array  # () −sd(p), m
    normal: A.Vec3  # contact normal n(p) (into the part)
    f: jax.Array  # () normal force, N
    f_t: Any  # () friction force magnitude, N
    wrench: tuple  # 6 × () the tool's wrench on the part [f n + friction reaction; 0], base frame


class Sensed(NamedTuple):
    """Output of ``sense``."""

    p: A.Vec3  # tool position, m
    x: jax.Array  # () n·p, m (with a surface: x_wall + depth)
    f: jax.Array  # () true contact force, N
    f_meas: jax.Array  # () force the controller sees, N
    f_past: tuple | None  # updated delay line
    contact: Contact | None = None  # the surface code's contact
    w_t: Any = None  # 3 × () tangential force the 6-axis sensor reports, base frame, N (6-D only)
    f_filt: Any = None  # the low-pass's new state (``LoopState.f_filt``)


class Outer(NamedTuple):
    """Output of ``outer``."""

    x_ref: jax.Array  # () approach ramp x_r, m along n
    x_cmd: jax.Array  # () commanded x_c = x_r + Δx, m along n
    dx: tuple
    f_ref: jax.Array
    on: jax.Array
    ise: jax.Array
    adapter: AdapterState | None
    pi: Any = None  # the force PI's new integral contribution


class Record(NamedTuple):
    """What ``step`` reports per step (stacked by the scan into a ``simulate.Trajectory``)."""

    t: jax.Array
    q: tuple
    qd: tuple
    tool: A.Vec3
    x: jax.Array
    x_ref: jax.Array
    x_cmd: jax.Array
    f: jax.Array
    f_ref: jax.Array
    tau: tuple
    f_measured: jax.Array
    k_hat: jax.Array
    f_t: Any = None  # () friction force magnitude, N (surface code only)
    ref: Any = None  # 3 × () reference surface point, m (surface code only)
    normal: Any = None  # 3 × () contact normal at the tool point (surface code only)
    frame: Any = None  # (t1, t2, n): the task frame's axes, 3 × 3 × () (6-D admittance only)
    offset: Any = None  # 6 × () the admittance offsets along / about x, y, z, rx, ry, rz, m and rad
    wrench: Any = None  # 6 × () the measured wrench the 6-D filter reads, task frame, N and N m


def sliding(task: Task) -> bool:
    """Returns whether ``task`` runs the surface code (a surface, friction, a path, the "normal"
    orientation or the 6-D admittance); otherwise the step is the wall's, exactly as without
    these options."""
    return (
        task.surface is not None
        or task.friction is not None
        or task.path is not None
        or task.orientation != "held"
        or task.admittance is not None
    )


def start_pose(task: Task, dtype: jnp.dtype) -> tuple[list, A.Mat3]:
    """Returns (q0 as n scalars, R0): the IK start configuration and the held orientation fk(q_nominal)."""
    return start_configuration(task.robot, task.start, task.ik_damping, task.posture_gain, dtype)


def start_configuration(
    robot: Robot, start: Any, damping: Any, posture_gain: Any, dtype: Any
) -> tuple[list, A.Mat3]:
    """Returns (q0, R0) of ``start_pose``: ``START_IK_ITERS`` damped least-squares steps from
    ``robot.q_nominal`` to the point ``start`` with fk(q_nominal)'s orientation R0."""
    qn = jnp.asarray(robot.q_nominal, dtype)
    R0, _ = tool_frame(robot, link_frames(robot, qn))
    p0 = tuple(start[i] for i in range(3))
    q0 = ik_rp(robot, R0, p0, qn, START_IK_ITERS, damping, 1.0, qn, posture_gain)
    return q0, R0


def _zoh_tuple(phi: jax.Array, gamma: jax.Array) -> tuple:
    return (phi[..., 0, 0], phi[..., 0, 1], phi[..., 1, 0], phi[..., 1, 1], gamma[..., 0], gamma[..., 1])


def prepare(params: jax.Array, task: Task) -> Consts:
    """Returns the per-rollout constants for impedance params (m, b, k) in the dtype of ``params``."""
    q0, R0 = start_pose(task, params.dtype)
    normal = tuple(task.wall.normal[i] for i in range(3))
    start = tuple(task.start[i] for i in range(3))
    x_start = A.dot(normal, start)
    p_tangent = A.vsub(start, A.vscale(x_start, normal))
    zoh_table = None
    if task.adapter is not None:
        table = jnp.asarray(task.adapter.schedule.params, params.dtype)
        zoh_table = _zoh_tuple(*jax.vmap(impedance_zoh, (0, None))(table, task.dt))
    return Consts(
        tuple(q0),
        R0,
        normal,
        p_tangent,
        x_start,
        reference_gain(task.dt, task.ref_time_constant),
        _zoh_tuple(*impedance_zoh(params, task.dt)),
        zoh_table,
        surface_consts(task) if sliding(task) else None,
        admittance_consts(task, params.dtype) if task.admittance is not None else None,
    )


def admittance_consts(task: Task, dtype: Any) -> AdmittanceConsts:
    """Returns the 6-D admittance's ``AdmittanceConsts``: each selected axis's exact ZOH (eq. 16's
    discretisation with its (M, D, K)), and the base axis least along n0 (ties: the first)."""
    a = task.admittance
    assert a is not None
    rows = [i for i in range(6) if a.selected_axes[i] and i != NORMAL_AXIS]
    zoh: list = [None] * 6
    if rows:
        table = jnp.stack(
            [
                jnp.stack([jnp.asarray(getattr(a, f), dtype)[i] for f in ("mass", "damping", "stiffness")])
                for i in rows
            ]
        )
        phi, gamma = jax.vmap(impedance_zoh, (0, None))(table, task.dt)
        for j, i in enumerate(rows):
            zoh[i] = _zoh_tuple(phi[j], gamma[j])
    n0 = jnp.asarray(task.wall.normal, dtype)
    pick = jnp.argmin(jnp.abs(n0))
    axis = cast(A.Vec3, tuple(jnp.where(pick == c, 1.0, 0.0).astype(dtype) for c in range(3)))
    return AdmittanceConsts(tuple(zoh), axis)


def surface_consts(task: Task) -> SurfaceConsts:
    """Returns the surface code's ``SurfaceConsts`` (no start IK: cheap to recompute)."""
    start = tuple(task.start[i] for i in range(3))
    surface = task.geometry
    c0, n0 = surface._project(start)
    d0 = surface._contact(start)[0]
    depth_goal = task.x_goal - task.x_wall
    t_goal = (depth_goal + d0) / task.ramp_slope
    t_slide = t_goal + (SETTLE if task.settle is None else task.settle)
    if task.path is None:
        return SurfaceConsts(c0, n0, d0, depth_goal, t_goal, t_slide, None, None, None)
    geo = task.path._prepare(c0)
    length = task.path._length(geo)
    t_path = timing(length, task.path.speed, task.path.accel)[2]
    return SurfaceConsts(c0, n0, d0, depth_goal, t_goal, t_slide, geo, length, t_path)


def phase(task: Task, sc: SurfaceConsts | None, t: jax.Array) -> jax.Array:
    """Returns the phase at time t (int32): 0 approach (the ramp moving), 1 settle (pressing in
    place; without a path, to the end), 2 sliding along the path, 3 the path finished.
    ``sc``: ``Consts.surface`` (None for the wall's code)."""
    if sc is None:
        x_start = A.dot(tuple(task.wall.normal[i] for i in range(3)), tuple(task.start[i] for i in range(3)))
        reached = x_start + task.ramp_slope * t >= task.x_goal
        return jnp.asarray(reached).astype(jnp.int32)
    out = (t >= sc.t_goal).astype(jnp.int32)
    if sc.t_path is not None:
        out = out + (t >= sc.t_slide).astype(jnp.int32) + (t >= sc.t_slide + sc.t_path).astype(jnp.int32)
    return out


def reference(task: Task, consts: Consts, t: jax.Array) -> tuple[A.Vec3, A.Vec3]:
    """Returns (c_ref, n_ref): the reference surface point at time t and the normal there (c0 and
    n0 before the path starts, the projected path point along its speed profile after)."""
    sc = consts.surface
    assert sc is not None
    if task.path is None:
        return sc.c0, sc.n0
    s = profile(t - sc.t_slide, sc.length, task.path.speed, task.path.accel)
    return task.geometry._project(task.path._point(sc.path, s))


def init(params: jax.Array, task: Task, consts: Consts | None = None) -> LoopState:
    """Returns the state at t = 0: at rest in the start pose, filters empty, nothing failed."""
    consts = prepare(params, task) if consts is None else consts
    zero = jnp.zeros((), params.dtype)
    rest = (zero,) * task.robot.n
    adapter = None
    if task.adapter is not None:
        k_nominal = jnp.asarray(task.k_env, params.dtype)
        adapter = AdapterState(k_nominal, jnp.asarray(1e6, params.dtype), k_nominal, consts.zoh)
    six = consts.adm is not None
    reading = (zero, (zero,) * 3) if six else zero  # what the sensor reports: 6-D adds the tangential force
    f_past = (reading,) * task.sensor_delay if task.sensor is not None and task.sensor_delay else None
    f_filt = reading if task.filter_coefficient is not None else None
    adm = ((zero,) * 3,) * 4 if six else None
    return LoopState(
        consts.q0,
        rest,
        consts.q0,
        rest,
        (zero, zero),
        zero,
        jnp.array(False),
        zero,
        jnp.array(False),
        f_past,
        adapter,
        f_filt,
        zero if task.force_pi is not None else None,
        adm,
    )


def environment(task: Task, t: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Returns (k_env, x_wall) in force at time t (``Task.switch``: a mid-task change)."""
    sw = task.switch
    if sw is None:
        return task.k_env, task.x_wall
    after = t >= sw.time
    k_after = task.k_env if sw.k_env_after is None else sw.k_env_after
    x_after = task.x_wall if sw.x_wall_after is None else sw.x_wall_after
    return jnp.where(after, k_after, task.k_env), jnp.where(after, x_after, task.x_wall)


def wall_contact(task: Task, consts: Consts, robot, frames: list[Frame], qd: tuple, t):
    """Returns (f, tool position p, x = n·p): the wall's force on the tool at a plant state (eq. 18)."""
    _, p = tool_frame(robot, frames)
    J = jacobian_from_frames(robot, frames)
    x = A.dot(consts.normal, p)
    xd = A.dot(consts.normal, tuple(A.dot(J[r], qd) for r in range(3)))
    k_env, x_wall = environment(task, t)
    return contact_force(x, xd, k_env, task.b_env, x_wall), p, x


def surface_contact(task: Task, consts: Consts, robot, frames: list[Frame], qd: tuple, t) -> Contact:
    """Returns the surface's ``Contact`` at a plant state: eq. (18) along the local normal, and
    friction (``Task.friction``) against the tangential tool velocity."""
    _, p = tool_frame(robot, frames)
    J = jacobian_from_frames(robot, frames)
    v = tuple(A.dot(J[r], qd) for r in range(3))
    sd, n = task.geometry._contact(p)
    depth = -sd
    rate = A.dot(n, v)
    k_env, _ = environment(task, t)
    f = contact_force(depth, rate, k_env, task.b_env, jnp.zeros_like(depth))
    push, f_t = A.vscale(f, n), jnp.zeros_like(f)
    fr = task.friction
    if fr is not None:
        # the tool drags the part along v_t with g |v_t|, g = µ f tanh(|v_t|/v_s)/|v_t| + viscous
        # (the limit µ f / v_s + viscous at v_t = 0, where the arm starts at rest)
        v_t = A.vsub(v, A.vscale(rate, n))
        s2 = A.dot(v_t, v_t)
        moving = s2 > 0
        speed = jnp.sqrt(jnp.where(moving, s2, 1.0))
        coulomb = fr.mu * f * jnp.tanh(speed / fr.v_s)
        viscous = jnp.where(depth > 0, fr.viscous, 0.0)
        g = jnp.where(moving, coulomb / speed, fr.mu * f / fr.v_s) + viscous
        push = A.vadd(push, A.vscale(g, v_t))
        f_t = jnp.where(moving, coulomb + viscous * speed, 0.0)
    return Contact(p, depth, n, f, f_t, push + (0.0, 0.0, 0.0))


def wrench(consts: Consts, f: jax.Array) -> tuple:
    """Returns the wrench [f n; 0] the tool exerts on the wall (contact force ``f`` along the
    wall normal), base frame, moment about the tool point: the external wrench of ``rnea``."""
    return A.vscale(f, consts.normal) + (0.0, 0.0, 0.0)


def sense(
    task: Task, consts: Consts, s: LoopState, plant_frames: list[Frame], k: jax.Array, t: jax.Array
) -> Sensed:
    """Returns the true contact force and tool position, and the force the sensor reports."""
    plant = task.plant if task.plant is not None else task.robot
    contact = None
    if consts.surface is not None:
        contact = surface_contact(task, consts, plant, plant_frames, s.qd, t)
        f, p, x = contact.f, contact.p, task.x_wall + contact.depth
    else:
        f, p, x = wall_contact(task, consts, plant, plant_frames, s.qd, t)
    six = consts.adm is not None
    w_t: Any = None
    if six:  # a 6-axis sensor: the tangential force too (the moments about the tool point are 0)
        assert contact is not None
        w_t = A.vsub(contact.wrench[:3], A.vscale(f, contact.normal))
    reading: Any = (f, w_t) if six else f
    meas, f_past = reading, s.f_past
    if f_past is not None:
        meas, f_past = f_past[0], f_past[1:] + (reading,)
    f_meas: Any
    f_meas, w_t = meas if six else (meas, None)
    if task.sensor is not None and task.noise_key is not None:
        key = jax.random.fold_in(task.noise_key, k.astype(jnp.int32))
        noise = jax.random.normal(key, (), f.dtype)
        f_meas = f_meas + task.force_noise_std * noise
        if six:  # the same standard deviation on each tangential direction
            assert contact is not None
            nu = jax.random.normal(jax.random.fold_in(key, 1), (3,), f.dtype)
            nu3 = (nu[0], nu[1], nu[2])
            nu3 = A.vsub(nu3, A.vscale(A.dot(nu3, contact.normal), contact.normal))
            w_t = A.vadd(w_t, A.vscale(task.force_noise_std, nu3))
    f_filt = s.f_filt
    if f_filt is not None:  # the controller's low-pass on what the sensor reports
        alpha = task.filter_coefficient
        if six:
            f_meas = low_pass(alpha, f_meas, f_filt[0])
            w_t = tuple(low_pass(alpha, u, y) for u, y in zip(w_t, f_filt[1]))
            f_filt = (f_meas, w_t)
        else:
            f_meas = low_pass(alpha, f_meas, f_filt)
            f_filt = f_meas
    return Sensed(p, x, f, f_meas, f_past, contact, w_t, f_filt)


def outer(task: Task, consts: Consts, s: LoopState, sensed: Sensed, t: jax.Array) -> Outer:
    """Returns the outer loop's update: force reference, ISE, adapter, the force PI (``Task.force_pi``),
    impedance filter, x_c (the 6-D admittance's other axes: ``admittance``)."""
    sc, contact = consts.surface, sensed.contact
    if sc is None:
        x_ref = ramp(t, consts.x_start, task.ramp_slope, task.x_goal)
        on = s.on | (sensed.x > task.x_wall) | (x_ref >= task.x_goal)
    else:  # x_ref, x_cmd: depths below the reference surface point along its normal
        assert contact is not None
        x_ref = ramp(t, -sc.d0, task.ramp_slope, sc.depth_goal)
        on = s.on | (contact.depth > 0) | (x_ref >= sc.depth_goal)
    f_ref = s.f_ref + consts.beta * (task.f_desired * on - s.f_ref)
    ise = s.ise + (f_ref - sensed.f) ** 2 * task.dt  # the true force error (eq. 23)
    err = f_ref - sensed.f_meas
    zoh, adapter = consts.zoh, s.adapter
    if adapter is not None:
        depth = sensed.x - task.x_wall if contact is None else contact.depth
        k_hat, rls_p = rls_update(
            adapter.k_hat,
            adapter.rls_p,
            depth,
            sensed.f_meas,
            task.rls_forgetting,
            (sensed.f_meas > 0) & (depth > 1e-4),
        )
        drift = jnp.abs(jnp.log(k_hat / adapter.k_gains)) > jnp.log(task.retune_ratio)
        idx = nearest_index(task.schedule, k_hat)
        assert consts.zoh_table is not None  # prepared whenever the adapter is on
        zoh = tuple(jnp.where(drift, table[idx], cur) for table, cur in zip(consts.zoh_table, adapter.zoh))
        adapter = AdapterState(k_hat, rls_p, jnp.where(drift, k_hat, adapter.k_gains), zoh)
    pi = s.pi
    if task.force_pi is not None:
        limit = task.f_desired if task.pi_limit is None else task.pi_limit
        err, pi = force_pi(err, pi, task.k_p, task.k_i, limit, task.dt)
    dx = (
        zoh[0] * s.dx[0] + zoh[1] * s.dx[1] + zoh[4] * err,
        zoh[2] * s.dx[0] + zoh[3] * s.dx[1] + zoh[5] * err,
    )
    return Outer(x_ref, x_ref + dx[0], dx, f_ref, on, ise, adapter, pi)


def inner(
    task: Task, consts: Consts, s: LoopState, frames: list[Frame], x_cmd: jax.Array, f_meas: jax.Array
) -> tuple[tuple, tuple, tuple]:
    """Returns (q_d, q̇_d, τ): IK of the commanded pose and the computed torque (eq. 11–15)."""
    p_cmd = A.vadd(consts.p_tangent, A.vscale(x_cmd, consts.normal))
    return inner_pose(task, consts, s, frames, consts.R0, p_cmd, wrench(consts, f_meas))


def inner_pose(
    task: Task, consts: Consts, s: LoopState, frames: list[Frame], R_cmd: A.Mat3, p_cmd: A.Vec3, f_tip: tuple
) -> tuple[tuple, tuple, tuple]:
    """Returns ``inner``'s (q_d, q̇_d, τ) for a commanded pose (R_cmd, p_cmd) and the measured
    tool wrench ``f_tip`` of the computed torque's Jᵀ F term."""
    robot = task.robot
    q_des = tuple(
        ik_rp(
            robot,
            R_cmd,
            p_cmd,
            s.q_des,
            task.ik_iters,
            task.ik_damping,
            task.ik_gain,
            consts.q0,
            task.posture_gain,
        )
    )
    qd_des = tuple((a - b) / task.dt for a, b in zip(q_des, s.q_des))
    qdd_des = tuple((a - b) / task.dt for a, b in zip(qd_des, s.qd_des))
    qdd_ref = joint_acceleration_ref(s.q, s.qd, q_des, qd_des, qdd_des, task.K1, task.K2, task.feedforward)
    tau = share(cut(tuple(rnea_frames(robot, frames, s.qd, qdd_ref, True, f_tip))))
    return q_des, qd_des, tau


def plant(
    task: Task,
    consts: Consts,
    s: LoopState,
    tau: tuple,
    t: jax.Array,
    plant_frames: list[Frame],
    f: jax.Array,
    f_tip: tuple | None = None,
) -> tuple[tuple, tuple]:
    """Returns (q, q̇) of the simulated arm after one step under torque τ and the true wall force.

    ``plant_frames`` and ``f`` are the kinematics and the wall force at (q, q̇, t) that ``sense``
    already computed (the surface code: ``f_tip``, the whole true tool wrench); later integrator
    stages evaluate their own.
    """
    arm = task.plant if task.plant is not None else task.robot

    def qdd(frames, qd, w):
        return share(cut(tuple(forward_dynamics_frames(arm, frames, qd, tau, w))))

    def accel(q, qd, t):
        frames = link_frames(arm, q)
        if consts.surface is not None:
            return qdd(frames, qd, surface_contact(task, consts, arm, frames, qd, t).wrench)
        return qdd(frames, qd, wrench(consts, wall_contact(task, consts, arm, frames, qd, t)[0]))

    qdd0 = qdd(plant_frames, s.qd, wrench(consts, f) if f_tip is None else f_tip)
    return INTEGRATORS[task.integrator](accel, s.q, s.qd, t, task.dt, qdd0)


def step(
    task: Task, consts: Consts, s: LoopState, k: jax.Array, cut_fusions: bool = False
) -> tuple[LoopState, Record]:
    """Returns (next state, this step's record) of the closed loop at t = k·dt.

    ``cut_fusions=True`` cuts the stages' shared values into separate fusions (``_barrier.cut``):
    exact, and what keeps the compile time of the step's derivatives (``jax.grad``,
    ``jax.jvp``) short. The forward rollouts leave it off and cut only the values that are
    expensive to recompute (``_barrier.share``: the joints' cosines and sines, the torques and
    the accelerations, the linear solves' factors), so the step fuses into fewer, larger loops
    that do not recompute them.
    """
    with cuts(opaque_one(k, k.dtype), everywhere=cut_fusions):
        return _step(task, consts, s, k)


def scan_steps(body: Callable, carry: Any, task: Task, params: jax.Array) -> tuple[Any, Any]:
    """Returns ``lax.scan`` of ``body(carry, k) -> (carry, out)`` over k = 0 … n_steps − 1.

    The step index k (exact integers in the dtype of the rollout's ``params``) rides in the
    scan's carry rather than being read from an (n_steps,) array: then every buffer of a small
    swarm's step is small, and XLA CPU's thunk executor runs the step's kernels one after another
    on the calling thread (it does so only when every buffer is at most 512 bytes) instead of
    scheduling each on its thread pool, about twice as fast for 10 particles.

    The carry is tied to ``params`` (``batched_like``), so that under ``vmap`` the scan's body is
    batched once.
    """
    carry = batched_like(carry, params)

    def indexed(c: tuple, _: None) -> tuple[tuple, Any]:
        inner, k = c
        inner, out = body(inner, k)
        return (inner, k + 1), out

    (carry, _), outs = jax.lax.scan(indexed, (carry, jnp.zeros((), params.dtype)), None, length=task.n_steps)
    return carry, outs


def batched_like(tree: Any, like: jax.Array) -> Any:
    """Returns ``tree`` with each array leaf x replaced by ``select(p, x, x)``, p a comparison
    of ``like``'s first element: the same values (XLA folds the select away), but under
    ``vmap`` over ``like`` every leaf is batched.

    A start state at rest does not depend on the params, so without this JAX's scan batching
    rule finds the batched carries by fixpoint, batching the whole body once per round: two or
    three times for the step, ~2 s each for the forward-sensitivity body under ``vmap``.
    """
    first = jnp.ravel(like)[0]
    pred = first == first

    def tie(x: Any) -> Any:
        return jax.lax.select(pred, x, x) if isinstance(x, jax.Array) else x

    return jax.tree.map(tie, tree)


def _next_state(
    s: LoopState, q: tuple, qd: tuple, q_des: tuple, qd_des: tuple, out: Outer, sensed: Sensed, away, adm
) -> LoopState:
    """Returns the carry after a step: the stages' outputs, failed once the run left the workspace
    (``away``) or any state is non-finite."""
    finite = jnp.isfinite(out.ise)
    for v in q + qd:
        finite = finite & jnp.isfinite(v)
    return LoopState(
        q,
        qd,
        q_des,
        qd_des,
        out.dx,
        out.f_ref,
        out.on,
        out.ise,
        s.failed | away | ~finite,
        sensed.f_past,
        out.adapter,
        sensed.f_filt,
        out.pi,
        adm,
    )


def _step(task: Task, consts: Consts, s: LoopState, k: jax.Array) -> tuple[LoopState, Record]:
    if consts.surface is not None:
        return _surface_step(task, consts, s, k)
    t = k * task.dt
    frames = link_frames(task.robot, s.q)
    plant_frames = frames if task.plant is None else link_frames(task.plant, s.q)
    sensed = sense(task, consts, s, plant_frames, k, t)
    out = outer(task, consts, s, sensed, t)
    q_des, qd_des, tau = inner(task, consts, s, frames, out.x_cmd, sensed.f_meas)
    q, qd = plant(task, consts, s, tau, t, plant_frames, sensed.f)
    adm = None
    tangent = A.vsub(A.vsub(sensed.p, A.vscale(sensed.x, consts.normal)), consts.p_tangent)
    away = (jnp.abs(sensed.x - task.x_wall) > WORKSPACE_RADIUS) | (
        jnp.sqrt(A.dot(tangent, tangent)) > WORKSPACE_RADIUS
    )
    new = _next_state(s, q, qd, q_des, qd_des, out, sensed, away, adm)
    k_hat = out.adapter.k_hat if out.adapter is not None else jnp.asarray(task.k_env, t.dtype)
    return new, Record(
        t, s.q, s.qd, sensed.p, sensed.x, out.x_ref, out.x_cmd, sensed.f, out.f_ref, tau, sensed.f_meas, k_hat
    )


def _surface_step(task: Task, consts: Consts, s: LoopState, k: jax.Array) -> tuple[LoopState, Record]:
    # ``_step`` on a surface: the same stages, the geometry local (docs/model.md, "Surfaces")
    t = k * task.dt
    frames = link_frames(task.robot, s.q)
    plant_frames = frames if task.plant is None else link_frames(task.plant, s.q)
    sensed = sense(task, consts, s, plant_frames, k, t)
    contact = sensed.contact
    assert contact is not None
    out = outer(task, consts, s, sensed, t)
    c_ref, n_ref = reference(task, consts, t)
    p_cmd = A.vadd(c_ref, A.vscale(out.x_cmd, n_ref))
    R_cmd = consts.R0
    if task.orientation == "normal":
        R_cmd = A.matmul(_turn(consts.surface.n0, n_ref), consts.R0)  # type: ignore[union-attr]
    f_tip = A.vscale(sensed.f_meas, contact.normal) + (0.0, 0.0, 0.0)  # a one-axis sensor
    adm, six = None, None
    if consts.adm is not None:
        six = admittance(task, consts, s, sensed, t, n_ref, out.dx[0])
        adm = six.state
        p_cmd = A.vadd(p_cmd, six.shift)
        if six.turn is not None:
            R_cmd = A.matmul(six.turn, R_cmd)
        assert sensed.w_t is not None
        f_tip = A.vadd(A.vscale(sensed.f_meas, contact.normal), sensed.w_t) + (0.0, 0.0, 0.0)
    q_des, qd_des, tau = inner_pose(task, consts, s, frames, R_cmd, p_cmd, f_tip)
    q, qd = plant(task, consts, s, tau, t, plant_frames, sensed.f, contact.wrench)
    e = A.vsub(sensed.p, c_ref)
    e_t = A.vsub(e, A.vscale(A.dot(e, n_ref), n_ref))
    away = (jnp.abs(contact.depth) > WORKSPACE_RADIUS) | (jnp.sqrt(A.dot(e_t, e_t)) > WORKSPACE_RADIUS)
    new = _next_state(s, q, qd, q_des, qd_des, out, sensed, away, adm)
    k_hat = out.adapter.k_hat if out.adapter is not None else jnp.asarray(task.k_env, t.dtype)
    x_wall = task.x_wall
    return new, Record(
        t,
        s.q,
        s.qd,
        sensed.p,
        sensed.x,
        x_wall + out.x_ref,
        x_wall + out.x_cmd,
        sensed.f,
        out.f_ref,
        tau,
        sensed.f_meas,
        k_hat,
        contact.f_t,
        c_ref,
        contact.normal,
        None if six is None else six.frame,
        None if six is None else six.offset,
        None if six is None else six.wrench,
    )


def _turn(a: A.Vec3, b: A.Vec3) -> A.Mat3:
    """Returns the smallest rotation taking unit a to unit b: I + [v]× + [v]×²/(1 + a·b), v = a × b."""
    v, c = A.cross(a, b), A.dot(a, b)
    h = 1.0 / (1.0 + c)
    vx = ((0.0, -v[2], v[1]), (v[2], 0.0, -v[0]), (-v[1], v[0], 0.0))
    vx2 = A.matmul(vx, vx)
    rows = [
        tuple(A.add(1.0 if r == col else 0.0, A.add(vx[r][col], A.mul(h, vx2[r][col]))) for col in range(3))
        for r in range(3)
    ]
    return cast(A.Mat3, tuple(rows))


class SixAxis(NamedTuple):
    """Output of ``admittance``: the 6-D admittance's step."""

    state: tuple  # the new (o, ȯ, θ, θ̇) (``LoopState.adm``)
    shift: A.Vec3  # o: the commanded position's tangential offset, base frame, m
    turn: A.Mat3 | None  # exp([θ]×): the commanded orientation's offset (None: no rotation axis selected)
    frame: tuple  # (t1, t2, n)
    offset: tuple  # 6 × () offsets in the task frame (m, rad); z is the normal filter's Δx
    wrench: tuple  # 6 × () the measured wrench in the task frame (N, N m)


def travel(task: Task, consts: Consts, t: jax.Array) -> A.Vec3:
    """Returns the direction of travel of the reference at time t (not unit, before projection):
    the path's tangent at its arc length s(t), s clamped to [0, L] (so its first direction
    before the path starts, its last after it ends); without a path the base axis least along
    n0 (``AdmittanceConsts.axis``)."""
    sc, ac = consts.surface, consts.adm
    assert sc is not None and ac is not None
    path = task.path
    if path is None:
        return ac.axis
    s = profile(t - sc.t_slide, sc.length, path.speed, path.accel)
    geo = sc.path
    assert geo is not None
    if isinstance(path, Line):
        return geo[1]
    if isinstance(path, Arc):
        _, e1, e2, rho = geo
        c, sn = jnp.cos(s / rho), jnp.sin(s / rho)
        return A.vsub(A.vscale(c, e2), A.vscale(sn, e1))
    assert isinstance(path, Waypoints)
    _, steps, _, starts = geo
    d = steps[0]
    for step, start in zip(steps[1:], starts[1:]):
        d = tuple(jnp.where(s >= start, a, b) for a, b in zip(step, d))
    return d


def task_frame(task: Task, consts: Consts, t: jax.Array, n: A.Vec3) -> tuple[A.Vec3, A.Vec3, A.Vec3]:
    """Returns (t1, t2, n): the task frame at the reference point, n its normal, t1 the direction
    of travel (``travel``) projected onto the tangent plane and normalised, t2 = n × t1."""
    d = travel(task, consts, t)
    d = A.vsub(d, A.vscale(A.dot(d, n), n))
    t1 = A.vscale(1.0 / jnp.sqrt(A.dot(d, d)), d)
    return t1, A.cross(n, t1), n


def admittance(
    task: Task,
    consts: Consts,
    s: LoopState,
    sensed: Sensed,
    t: jax.Array,
    n_ref: A.Vec3,
    dx_normal: jax.Array,
) -> SixAxis:
    """Returns the 6-D admittance's step (``Task.admittance``, docs/model.md "6-D admittance").

    Each selected axis a_i of the task frame (x, y, rx, ry, rz; z is ``outer``'s filter) runs
    M ẍ + D ẋ + K x = w_d,i − w_i by its exact ZOH: the desired wrench w_d is f_d along n alone,
    so these axes read −w_i, the measured wrench (what the tool exerts on the part: the
    tangential friction reaction; the moments of a point contact about the tool point are 0).
    The state is kept as base-frame vectors (o, ȯ for the tangential offsets, θ, θ̇ for the
    rotation) and read in the current frame each step, so the offset is continuous where the
    frame turns (a polyline's corner) and stays in the tangent plane as it tilts; an unselected
    axis reads no force and holds its reference (no component of the state along it).
    """
    ac = consts.adm
    assert ac is not None and sensed.w_t is not None and sensed.contact is not None
    frame = task_frame(task, consts, t, n_ref)
    force = A.vadd(A.vscale(sensed.f_meas, sensed.contact.normal), sensed.w_t)
    moment = (0.0, 0.0, 0.0)  # a point contact at the tool point
    w = (A.dot(force, frame[0]), A.dot(force, frame[1]), sensed.f_meas) + tuple(
        A.dot(moment, a) for a in frame
    )
    o, od, th, thd = s.adm
    new = []
    offsets: list = []
    for lin, (x, v) in enumerate(((o, od), (th, thd))):
        x1: A.Vec3 = (0.0, 0.0, 0.0)
        v1: A.Vec3 = (0.0, 0.0, 0.0)
        for j, a in enumerate(frame):
            i = 3 * lin + j
            zoh = ac.zoh[i]
            if i == NORMAL_AXIS:
                offsets.append(dx_normal)
            elif zoh is None:
                offsets.append(jnp.zeros_like(dx_normal))
            else:
                xi, vi, e = A.dot(x, a), A.dot(v, a), -w[i]
                xn = zoh[0] * xi + zoh[1] * vi + zoh[4] * e
                vn = zoh[2] * xi + zoh[3] * vi + zoh[5] * e
                x1, v1 = A.vadd(x1, A.vscale(xn, a)), A.vadd(v1, A.vscale(vn, a))
                offsets.append(xn)
        new.append((x1, v1))
    (o, od), (th, thd) = new
    turn = None
    if any(task.admittance.selected_axes[3:]):  # type: ignore[union-attr]
        turn = _rotation(th)
    return SixAxis((o, od, th, thd), o, turn, frame, tuple(offsets), w)


def _rotation(v: A.Vec3) -> A.Mat3:
    """Returns exp([v]×) = I + a [v]× + b [v]×², a = sin|v|/|v|, b = (1 − cos|v|)/|v|² (Rodrigues;
    the series near 0, so that v = 0 gives I and finite derivatives)."""
    s2 = A.dot(v, v)
    small = s2 < 1e-8
    safe = jnp.where(small, 1.0, s2)
    r = jnp.sqrt(safe)
    a = jnp.where(small, 1.0 - s2 / 6.0, jnp.sin(r) / r)
    b = jnp.where(small, 0.5 - s2 / 24.0, (1.0 - jnp.cos(r)) / safe)
    vx = ((0.0, -v[2], v[1]), (v[2], 0.0, -v[0]), (-v[1], v[0], 0.0))
    vx2 = A.matmul(vx, vx)
    rows = [
        tuple(
            A.add(1.0 if r_ == c else 0.0, A.add(A.mul(a, vx[r_][c]), A.mul(b, vx2[r_][c]))) for c in range(3)
        )
        for r_ in range(3)
    ]
    return cast(A.Mat3, tuple(rows))
