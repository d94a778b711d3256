"""The closed force-control loop of the paper's Fig. 1 as one jitted ``lax.scan``, and its metrics.

One step (k, t = k·dt), in this order (DESIGN.md §2; the order moves numbers at the 1e-3 level):

1. measure the tool position x and ẋ at the current q (plant kinematics);
2. contact force f from the wall (eq. 18);
3. latch the force switch: on |= (x > x_wall) or (x_r(t) ≥ x_goal);
4. force reference f_r ← f_r + β (f_d·on − f_r), β = 1 − e^(−dt/c) (eq. 17, exact);
5. accumulate ISE += (f_r − f)² dt (eq. 23, rectangle rule);
6. impedance filter [Δx, Δẋ] ← Φ [Δx, Δẋ] + Γ (f_r − f) (eq. 16, exact ZOH);
7. commanded pose: x_c = x_r(t) + Δx, y, z and the orientation held at the start;
8. IK (eq. 5–8), warm-started from the previous q_d → q_d; q̇_d = (q_d − q_d,prev)/dt,
   q̈_d = (q̇_d − q̇_d,prev)/dt;
9. computed torque τ = RNEA(q, q̇, q̈_r) + Jᵀ F_ext with q̈_r of eq. (13)–(15) (eq. 11);
10. plant: q̈ = forward_dynamics(plant, q, q̇, τ, F_ext) (eq. 10), semi-implicit Euler
    (q̇ += dt q̈; q += dt q̇) or RK4 (τ held, the wall force re-evaluated at each stage).

A run fails (ISE = +inf) when any state is non-finite, or the tool gets more than 0.3 m from the
wall plane (|x − x_wall|) or more than 0.3 m sideways from its start line (y, z).
The start pose q0 is damped least-squares IK from qn (50 iterations) to the start point with
fk(qn)'s orientation; the arm starts at rest.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxforce import _algebra as A
from jaxforce._checks import check_array
from jaxforce.adapt import nearest_index, rls_update
from jaxforce.control import (contact_force, impedance_zoh, joint_acceleration_ref, ramp,
                              reference_gain)
from jaxforce.dynamics import forward_dynamics_frames, rnea_frames
from jaxforce.kinematics import ik_rp, jacobian_from_frames, link_frames, tool_frame, tool_point
from jaxforce.task import Task

QN = np.array([0.0, np.pi / 4, np.pi, 0.0, np.pi / 4, 0.0])  # the toolbox's nominal pose qn
WORKSPACE_RADIUS = 0.3  # m, see the module docstring
_START_IK_ITERS = 50


class LoopState(NamedTuple):
    """Carry of the closed-loop scan (one particle). Vectors are tuples of scalars (see _algebra)."""

    q: tuple  # 6 × () joint angles, rad
    qd: tuple  # 6 × () joint speeds, rad/s
    q_des: tuple  # 6 × () previous IK solution q_d
    qd_des: tuple  # 6 × () previous desired joint speed q̇_d
    dx: tuple  # 2 × () impedance filter state Δx (m), Δẋ (m/s)
    f_ref: jax.Array  # () filtered force reference f_r, N
    on: jax.Array  # () bool, force reference switched on (latched)
    ise: jax.Array  # () accumulated ∫(f_r − f)² dt, N² s
    failed: jax.Array  # () bool, the run blew up or left the workspace
    f_past: tuple  # sensor_delay × () true forces of the last steps (oldest first), N
    k_hat: jax.Array  # () RLS stiffness estimate, N/m (adapter)
    rls_p: jax.Array  # () RLS covariance (adapter)
    k_gains: jax.Array  # () stiffness the current impedance gains were chosen for, N/m
    zoh: tuple  # (Φ00, Φ01, Φ10, Φ11, Γ0, Γ1) current impedance filter discretisation


class Trajectory(NamedTuple):
    """Per-step record of a simulation (leading axis: time, n_steps samples at t = k·dt)."""

    t: jax.Array  # (n,) time, s
    q: jax.Array  # (n, 6) joint angles, rad
    qd: jax.Array  # (n, 6) joint speeds, rad/s
    tool: jax.Array  # (n, 3) tool position in the base frame, m
    x_ref: jax.Array  # (n,) approach ramp x_r, m
    x_cmd: jax.Array  # (n,) commanded x_c = x_r + Δx, m
    f: jax.Array  # (n,) contact force, N
    f_ref: jax.Array  # (n,) filtered force reference f_r, N
    tau: jax.Array  # (n, 6) joint torques, N m
    f_measured: jax.Array  # (n,) force the controller saw (noise, delay), N
    k_hat: jax.Array  # (n,) adapter's stiffness estimate (nominal k_env without a schedule), N/m
    f_desired: jax.Array  # () f_d, N
    x_wall: jax.Array  # () wall position, m
    failed: jax.Array  # () bool, the run blew up or left the workspace


def start_pose(task: Task, dtype=None) -> tuple[list, A.Mat3]:
    """Returns (q0 as 6 scalars, R0): the IK start configuration and the held orientation fk(qn)."""
    qn = jnp.asarray(QN, dtype=dtype or jnp.result_type(float))
    R0, _ = tool_frame(task.robot, link_frames(task.robot, qn))
    p0 = tuple(task.start[i] for i in range(3))
    q0 = ik_rp(task.robot, R0, p0, qn, _START_IK_ITERS, task.ik_damping, 1.0)
    return q0, R0


def _axpy(a, x, y):
    """Returns a·x + y for tuples x, y."""
    return tuple(a * xi + yi for xi, yi in zip(x, y))


def _cast(tree, dtype):
    """Returns ``tree`` with every floating leaf as ``dtype`` (keys and integers untouched)."""
    def cast(x):
        return jnp.asarray(x, dtype) if jnp.issubdtype(jnp.result_type(x), jnp.floating) else x
    return jax.tree.map(cast, tree)


def _rollout(params: jax.Array, task: Task, record: bool):
    # The simulation runs in the floating dtype of params (float32 unless x64 is on and params
    # are float64), whatever the dtype of the robot's NumPy tables.
    params = jnp.asarray(params)
    dtype = params.dtype if jnp.issubdtype(params.dtype, jnp.floating) else jnp.result_type(float)
    params = params.astype(dtype)
    task = _cast(task, dtype)
    robot = task.robot
    plant = task.plant if task.plant is not None else robot
    dt = task.dt
    q0, R0 = start_pose(task, dtype)
    phi, gamma = impedance_zoh(params, dt)
    zoh0 = (phi[0, 0], phi[0, 1], phi[1, 0], phi[1, 1], gamma[0], gamma[1])
    schedule = task.schedule
    if schedule is not None:
        phis, gammas = jax.vmap(impedance_zoh, (0, None))(jnp.asarray(schedule.params, dtype), dt)
        zoh_table = (phis[:, 0, 0], phis[:, 0, 1], phis[:, 1, 0], phis[:, 1, 1], gammas[:, 0], gammas[:, 1])
    k_after = task.k_env if task.k_env_after is None else task.k_env_after
    x_wall_after = task.x_wall if task.x_wall_after is None else task.x_wall_after
    beta = reference_gain(dt, task.ref_time_constant)
    y0, z0 = task.start[1], task.start[2]

    def environment(t):
        """Returns (k_env, x_wall) in force at time t (the mid-task switch)."""
        if task.k_env_after is None and task.x_wall_after is None:
            return task.k_env, task.x_wall
        after = t >= task.switch_time
        return jnp.where(after, k_after, task.k_env), jnp.where(after, x_wall_after, task.x_wall)

    def wall(frames, qd, t):
        """Returns (f, tool position, base-frame wrench of the tool on the wall) at a plant state."""
        p = tool_point(plant, frames)
        xd = A.dot(jacobian_from_frames(plant, frames)[0], qd)
        k_env, x_wall = environment(t)
        f = contact_force(p[0], xd, k_env, task.b_env, x_wall)
        return f, p, (f, 0.0, 0.0, 0.0, 0.0, 0.0)

    def plant_qdd(q, qd, tau, t, frames=None):
        frames = link_frames(plant, q) if frames is None else frames
        return tuple(forward_dynamics_frames(plant, frames, qd, tau, wall(frames, qd, t)[2]))

    def step(s: LoopState, k):
        t = k * dt
        frames = link_frames(robot, s.q)
        plant_frames = frames if task.plant is None else link_frames(plant, s.q)
        f, p, _ = wall(plant_frames, s.qd, t)
        # what the controller measures: delayed and noisy force; the tool position from encoders
        f_meas = s.f_past[0] if task.sensor_delay else f
        f_past = (s.f_past[1:] + (f,)) if task.sensor_delay else ()
        if task.noise_key is not None:
            noise = jax.random.normal(jax.random.fold_in(task.noise_key, k.astype(jnp.int32)), (), dtype)
            f_meas = f_meas + task.force_noise_std * noise
        wrench = (f_meas, 0.0, 0.0, 0.0, 0.0, 0.0)
        x_ref = ramp(t, task.start[0], task.ramp_slope, task.x_goal)
        on = s.on | (p[0] > task.x_wall) | (x_ref >= task.x_goal)
        f_ref = s.f_ref + beta * (task.f_desired * on - s.f_ref)
        ise = s.ise + (f_ref - f) ** 2 * dt  # the true force error (eq. 23)
        err = f_ref - f_meas
        k_hat, rls_p, k_gains, zoh = s.k_hat, s.rls_p, s.k_gains, s.zoh
        if schedule is not None:
            depth = p[0] - task.x_wall
            k_hat, rls_p = rls_update(k_hat, rls_p, depth, f_meas, task.rls_forgetting,
                                      (f_meas > 0) & (depth > 1e-4))
            drift = jnp.abs(jnp.log(k_hat / k_gains)) > jnp.log(task.retune_ratio)
            idx = nearest_index(schedule, k_hat)
            zoh = tuple(jnp.where(drift, table[idx], cur) for table, cur in zip(zoh_table, zoh))
            k_gains = jnp.where(drift, k_hat, k_gains)
        dx = (zoh[0] * s.dx[0] + zoh[1] * s.dx[1] + zoh[4] * err,
              zoh[2] * s.dx[0] + zoh[3] * s.dx[1] + zoh[5] * err)
        x_cmd = x_ref + dx[0]
        q_des = tuple(ik_rp(robot, R0, (x_cmd, y0, z0), s.q_des, task.ik_iters, task.ik_damping,
                            task.ik_gain))
        qd_des = tuple((a - b) / dt for a, b in zip(q_des, s.q_des))
        qdd_des = tuple((a - b) / dt for a, b in zip(qd_des, s.qd_des))
        qdd_ref = joint_acceleration_ref(s.q, s.qd, q_des, qd_des, qdd_des, task.K1, task.K2,
                                         task.feedforward)
        tau = tuple(rnea_frames(robot, frames, s.qd, qdd_ref, True, wrench))
        if task.integrator == "euler":
            qdd = plant_qdd(s.q, s.qd, tau, t, plant_frames)
            qd = _axpy(dt, qdd, s.qd)
            q = _axpy(dt, qd, s.q)
        else:
            k1a = plant_qdd(s.q, s.qd, tau, t, plant_frames)
            k2v = _axpy(0.5 * dt, k1a, s.qd)
            k2a = plant_qdd(_axpy(0.5 * dt, s.qd, s.q), k2v, tau, t + 0.5 * dt)
            k3v = _axpy(0.5 * dt, k2a, s.qd)
            k3a = plant_qdd(_axpy(0.5 * dt, k2v, s.q), k3v, tau, t + 0.5 * dt)
            k4v = _axpy(dt, k3a, s.qd)
            k4a = plant_qdd(_axpy(dt, k3v, s.q), k4v, tau, t + dt)
            q = tuple(qi + dt / 6 * (a + 2 * b + 2 * c + d)
                      for qi, a, b, c, d in zip(s.q, s.qd, k2v, k3v, k4v))
            qd = tuple(vi + dt / 6 * (a + 2 * b + 2 * c + d)
                       for vi, a, b, c, d in zip(s.qd, k1a, k2a, k3a, k4a))
        away = (jnp.abs(p[0] - task.x_wall) > WORKSPACE_RADIUS) | \
            (jnp.hypot(p[1] - y0, p[2] - z0) > WORKSPACE_RADIUS)
        finite = jnp.isfinite(ise)
        for v in q + qd:
            finite = finite & jnp.isfinite(v)
        new = LoopState(q, qd, q_des, qd_des, dx, f_ref, on, ise, s.failed | away | ~finite,
                        f_past, k_hat, rls_p, k_gains, zoh)
        if not record:
            return new, None
        return new, (t, s.q, s.qd, p, x_ref, x_cmd, f, f_ref, tau, f_meas, k_hat)

    zero = jnp.zeros((), dtype)
    zeros6 = (zero,) * 6
    k_nominal = jnp.asarray(task.k_env, dtype)
    init = LoopState(tuple(q0), zeros6, tuple(q0), zeros6, (zero, zero), zero, jnp.array(False),
                     zero, jnp.array(False), (zero,) * task.sensor_delay, k_nominal,
                     jnp.asarray(1e6, dtype), k_nominal, zoh0)
    steps = jnp.arange(task.n_steps, dtype=dtype)
    return jax.lax.scan(step, init, steps)


def _fitness(final: LoopState) -> jax.Array:
    # The one place where a failed or non-finite run becomes +inf.
    return jnp.where(final.failed | ~jnp.isfinite(final.ise), jnp.inf, final.ise)


@jax.jit
def _ise(params: jax.Array, task: Task) -> jax.Array:
    final, _ = _rollout(params, task, record=False)
    return _fitness(final)


@jax.jit
def _simulate(params: jax.Array, task: Task) -> Trajectory:
    final, out = _rollout(params, task, record=True)
    t, q, qd, tool, x_ref, x_cmd, f, f_ref, tau, f_meas, k_hat = out
    q, qd, tool, tau = (jnp.stack(v, axis=-1) for v in (q, qd, tool, tau))
    return Trajectory(t, q, qd, tool, x_ref, x_cmd, f, f_ref, tau, f_meas, k_hat,
                      jnp.asarray(task.f_desired, f.dtype), jnp.asarray(task.x_wall, f.dtype), final.failed)


def ise(params: jax.Array, task: Task) -> jax.Array:
    """Returns the fitness of eq. (23), ∫(f_r − f)² dt (N² s), for impedance params (m, b, k).

    A run that fails (non-finite state, tool leaving the workspace) returns +inf, never NaN.
    Works under ``jit``, ``vmap`` (over params: one call for a swarm; over Task leaves such as
    k_env) and ``grad``. Only the final state is kept, so memory does not grow with the horizon.
    """
    return _ise(check_array(params, "params", (3,)) if not isinstance(params, jax.core.Tracer)
                else _shape3(params), task)


def simulate(params: jax.Array, task: Task) -> Trajectory:
    """Returns the ``Trajectory`` of the closed loop (Fig. 1) for impedance params (m, b, k)."""
    return _simulate(check_array(params, "params", (3,)) if not isinstance(params, jax.core.Tracer)
                     else _shape3(params), task)


def _shape3(params: jax.Array) -> jax.Array:
    if params.shape != (3,):
        raise ValueError(f"params must have shape (3,) = (m, b, k), got {params.shape}")
    return params


def metrics(traj: Trajectory) -> dict[str, jax.Array]:
    """Returns the step-response figures of a contact-force trajectory (SI units).

    - ``ise``: ∫(f_r − f)² dt (eq. 23, rectangle rule; +inf if the run failed);
    - ``peak_force``: max f; ``overshoot_pct``: max(0, max f − f_d)/f_d·100;
    - ``steady_force``: mean f over the last 10 % of the horizon; ``steady_state_error``: f_d − that;
    - ``settling_time``: time from the force switch-on until f stays within ±2 % of f_d around
      ``steady_force`` (+inf if it is outside that band at the end);
    - ``contact_time``: first time f > 0 (+inf if never); ``final_x``: tool x at the end.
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
    settle = jnp.where(outside[-1] | traj.failed, jnp.inf,
                       jnp.maximum(0.0, (last_out + 1) * dt - t_on))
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
        "final_x": traj.tool[-1, 0],
    }
