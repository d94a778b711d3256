"""Plain-NumPy reference implementation of the jaxforce simulation.

This module is two things at once:

* the "what a user would write without JAX" baseline for the benchmark: a
  straightforward NumPy program with 4x4 homogeneous transforms, a Newton-Euler
  (RNEA) routine, ``np.linalg.solve`` and a Python loop over time steps; and
* an independent cross-check of jaxforce's physics.  It imports nothing from
  ``jaxforce`` and must reproduce its integral of squared force error (ISE) to
  1e-6 relative in float64.

It mirrors jaxforce's documented model (``DESIGN.md`` sections 1 and 2): PUMA 560
in standard DH with the base frame at the shoulder, no tool transform, Corke's
classic dynamic parameters with motor armature ``Jm * G**2``, no friction,
gravity ``[0, 0, -9.81]``; a unilateral spring wall normal to x; an impedance
(admittance) filter on x discretised by exact zero-order hold; one damped
least-squares IK iteration per control step warm-started from the previous
solution; computed-torque inner loop; semi-implicit Euler plant at 1 ms.

One step (k = 0 .. n_steps-1, t = k*dt), in this order:

 1. T = fk(q); x, y, z = tool position; xdot = (J(q) qd)[0]
 2. f = max(0, k_env (x - x_wall) + b_env xdot) if x > x_wall else 0
 3. x_ref = min(start_x + ramp_slope t, x_goal);
    on |= (x > x_wall) or (x_ref >= x_goal)            (latched switch)
 4. f_r += beta (f_desired on - f_r),   beta = 1 - exp(-dt / c)
 5. ise += (f_r - f)**2 dt
 6. [dx, dxd] = Phi [dx, dxd] + Gamma (f_r - f)         (exact ZOH)
 7. x_c = x_ref + dx; target = (R0, (x_c, start_y, start_z))
 8. q_d = ik(target, q_d_prev); qd_d = (q_d - q_d_prev)/dt;
    qdd_d = (qd_d - qd_d_prev)/dt
 9. qdd_r = K1 (q_d - q) + K2 (qd_d - qd) [+ qdd_d if "full"]
    ("none": K1 (q_d - q) - K2 qd)
10. F = [f, 0, 0, 0, 0, 0] (wrench of the robot on the wall, base frame);
    tau = rnea(q, qd, qdd_r, F)
11. qdd = forward_dynamics(q, qd, tau, F); qd += dt qdd; q += dt qd
12. failed |= any(!isfinite(qd)) or |x - x_wall| > 0.3
              or hypot(y - start_y, z - start_z) > 0.3
13. q_d_prev = q_d; qd_d_prev = qd_d

Fitness = ise, or +inf if the run failed or ise is not finite.

Public API
----------
Robot:   ``fk``, ``fk_all``, ``jacobian``, ``rnea``, ``mass_matrix``,
         ``forward_dynamics``, ``pose_error``, ``ik``, ``expm``
Task:    ``Task`` (dataclass; a dict of overrides is accepted wherever a task is)
Runs:    ``simulate(params, task)`` -> dict of per-step arrays,
         ``simulate_ise(params, task)`` -> float (one particle),
         ``simulate_ise_batched(params (n, 3), task)`` -> (n,) (vectorised over
         particles with broadcasting / einsum / batched ``np.linalg.solve``),
         ``simulate_ise_soa(params (n, 3), task)`` -> (n,) (vectorised for speed:
         structure of arrays with the particle axis last, composite-rigid-body
         mass matrix, unrolled 6x6 Cholesky; several times faster than
         ``simulate_ise_batched`` from ~100 particles on).

Command line::

    python benchmarks/numpy_reference.py --steps 2000 --particles 10

prints the ISE and the throughput in particle-steps per second.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time

import numpy as np

# ----------------------------------------------------------------------------
# PUMA 560 model (DESIGN.md section 1)
# ----------------------------------------------------------------------------

DH_A = np.array([0.0, 0.4318, 0.0203, 0.0, 0.0, 0.0])
DH_D = np.array([0.0, 0.0, 0.15005, 0.4318, 0.0, 0.0])
DH_ALPHA = np.array([np.pi / 2, 0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, 0.0])

MASS = np.array([0.0, 17.4, 4.8, 0.82, 0.34, 0.09])
COM = np.array([
    [0.0, 0.0, 0.0],
    [-0.3638, 0.006, 0.2275],
    [-0.0203, -0.0141, 0.070],
    [0.0, 0.019, 0.0],
    [0.0, 0.0, 0.0],
    [0.0, 0.0, 0.032],
])
INERTIA_DIAG = np.array([
    [0.0, 0.35, 0.0],
    [0.13, 0.524, 0.539],
    [0.066, 0.086, 0.0125],
    [1.8e-3, 1.3e-3, 1.8e-3],
    [0.3e-3, 0.4e-3, 0.3e-3],
    [0.15e-3, 0.15e-3, 0.04e-3],
])
JM = np.array([200e-6, 200e-6, 200e-6, 33e-6, 33e-6, 33e-6])
GEAR = np.array([-62.6111, 107.815, -53.7063, 76.0364, 71.923, 76.686])
ARMATURE = JM * GEAR ** 2
GRAVITY = np.array([0.0, 0.0, -9.81])
QN = np.array([0.0, np.pi / 4, np.pi, 0.0, np.pi / 4, 0.0])

_SA = np.sin(DH_ALPHA)
_CA = np.cos(DH_ALPHA)
_INERTIA = [np.diag(v) for v in INERTIA_DIAG]


def _cross(a, b):
    """Cross product of two 3-vectors (much cheaper than np.cross for 3-vectors)."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


# ----------------------------------------------------------------------------
# Kinematics (one configuration)
# ----------------------------------------------------------------------------

def dh_matrix(theta, d, a, ca, sa):
    """A = Rz(theta) Tz(d) Tx(a) Rx(alpha) as a 4x4 homogeneous matrix."""
    ct, st = math.cos(theta), math.sin(theta)
    return np.array([
        [ct, -st * ca, st * sa, a * ct],
        [st, ct * ca, -ct * sa, a * st],
        [0.0, sa, ca, d],
        [0.0, 0.0, 0.0, 1.0],
    ])


def fk_all(q):
    """The 7 frames 0..6 (4x4 each) in the base (shoulder) frame; frame 0 = identity."""
    frames = [np.eye(4)]
    T = frames[0]
    for i in range(6):
        T = T @ dh_matrix(q[i], DH_D[i], DH_A[i], _CA[i], _SA[i])
        frames.append(T)
    return frames


def fk(q):
    """Pose of frame 6 (= tool point, no tool transform) as a 4x4 matrix."""
    return fk_all(q)[6]


def _jacobian_from_frames(frames):
    p6 = frames[6][:3, 3]
    J = np.empty((6, 6))
    for i in range(6):
        z = frames[i][:3, 2]
        J[:3, i] = _cross(z, p6 - frames[i][:3, 3])
        J[3:, i] = z
    return J


def jacobian(q):
    """Geometric Jacobian [v; w] of the frame-6 origin, base frame (6x6)."""
    return _jacobian_from_frames(fk_all(q))


def pose_error(T, T_t):
    """e = [p_t - p; 1/2 (n x n_t + o x o_t + a x a_t)]  (Siciliano eq. 3.85)."""
    R, Rt = T[:3, :3], T_t[:3, :3]
    eo = 0.5 * (_cross(R[:, 0], Rt[:, 0]) + _cross(R[:, 1], Rt[:, 1])
                + _cross(R[:, 2], Rt[:, 2]))
    return np.concatenate([T_t[:3, 3] - T[:3, 3], eo])


def ik(T_t, q_init, iters=1, damping=1e-3, gain=1.0):
    """Damped least squares: theta += gain * J^T (J J^T + damping^2 I)^-1 e, iters times."""
    theta = np.array(q_init, dtype=float)
    lam2 = damping * damping * np.eye(6)
    for _ in range(iters):
        frames = fk_all(theta)
        e = pose_error(frames[6], T_t)
        J = _jacobian_from_frames(frames)
        theta = theta + gain * (J.T @ np.linalg.solve(J @ J.T + lam2, e))
    return theta


# ----------------------------------------------------------------------------
# Dynamics (one configuration): Newton-Euler in the base frame
# ----------------------------------------------------------------------------

def _link_geometry(frames):
    """Per joint j: (z_{j-1}, p_{j-1}, p_j, COM c_j, inertia about COM in base frame)."""
    geom = []
    for j in range(6):
        Tp, T = frames[j], frames[j + 1]
        R = T[:3, :3]
        p = T[:3, 3]
        geom.append((Tp[:3, 2], Tp[:3, 3], p, p + R @ COM[j], R @ _INERTIA[j] @ R.T))
    return geom


def _rnea_core(geom, qd, qdd, base_acc, f_tip):
    w = np.zeros(3)
    wd = np.zeros(3)
    acc = np.array(base_acc, dtype=float)   # acceleration of the current frame origin
    forces, moments = [], []
    for j in range(6):
        z, p_prev, p, c, I = geom[j]
        zqd = z * qd[j]
        wd = wd + z * qdd[j] + _cross(w, zqd)
        w = w + zqd
        r = p - p_prev
        acc = acc + _cross(wd, r) + _cross(w, _cross(w, r))
        rc = c - p
        acc_c = acc + _cross(wd, rc) + _cross(w, _cross(w, rc))
        forces.append(MASS[j] * acc_c)
        moments.append(I @ wd + _cross(w, I @ w))
    if f_tip is None:
        f = np.zeros(3)
        n = np.zeros(3)      # moment about the current frame origin
    else:
        f = np.array(f_tip[:3], dtype=float)
        n = np.array(f_tip[3:], dtype=float)
    tau = np.empty(6)
    for j in range(5, -1, -1):
        z, p_prev, p, c, _ = geom[j]
        # moment about p_{j-1} of: child wrench (at p_j) + link inertial wrench (at c_j)
        n = n + _cross(p - p_prev, f) + _cross(c - p_prev, forces[j]) + moments[j]
        f = f + forces[j]
        tau[j] = z @ n + ARMATURE[j] * qdd[j]
    return tau


def rnea(q, qd, qdd, f_tip=None, gravity=True, frames=None):
    """Inverse dynamics tau = M qdd + C qd + G + J^T f_tip (armature included).

    ``f_tip`` is the (6,) wrench [force; moment about the tool point] that the robot
    exerts on the environment, in the base frame.  Gravity enters as a base
    acceleration of +9.81 m/s^2 along z.
    """
    if frames is None:
        frames = fk_all(q)
    base_acc = -GRAVITY if gravity else np.zeros(3)
    return _rnea_core(_link_geometry(frames), qd, qdd, base_acc, f_tip)


def _mass_matrix_from_geom(geom):
    M = np.empty((6, 6))
    zero = np.zeros(6)
    zacc = np.zeros(3)
    for j in range(6):
        e = np.zeros(6)
        e[j] = 1.0
        M[:, j] = _rnea_core(geom, zero, e, zacc, None)   # armature comes with RNEA
    return M


def mass_matrix(q, frames=None):
    """Joint-space inertia: 6 RNEA calls with unit qdd, zero qd, zero gravity.

    The RNEA includes the armature term Jm G^2 qdd, so M includes Jm G^2 on its diagonal.
    """
    if frames is None:
        frames = fk_all(q)
    return _mass_matrix_from_geom(_link_geometry(frames))


def forward_dynamics(q, qd, tau, f_tip=None, frames=None):
    """qdd = M(q)^-1 (tau - rnea(q, qd, 0, f_tip))."""
    if frames is None:
        frames = fk_all(q)
    geom = _link_geometry(frames)
    bias = _rnea_core(geom, qd, np.zeros(6), -GRAVITY, f_tip)
    return np.linalg.solve(_mass_matrix_from_geom(geom), tau - bias)


# ----------------------------------------------------------------------------
# Matrix exponential and the impedance filter
# ----------------------------------------------------------------------------

def expm(A):
    """Matrix exponential by scaling and squaring with a degree-20 Taylor series.

    After scaling to ||A/2^s||_1 <= 1/2 the truncation error is below 1e-24
    relative, so the result is accurate to rounding (~1e-15 times a few s).
    """
    A = np.asarray(A, dtype=float)
    norm = np.linalg.norm(A, 1)
    s = 0
    if norm > 0.5:
        s = int(math.ceil(math.log2(norm / 0.5)))
    X = A / (2.0 ** s)
    n = A.shape[0]
    E = np.eye(n)
    term = np.eye(n)
    for k in range(1, 21):
        term = term @ X / k
        E = E + term
    for _ in range(s):
        E = E @ E
    return E


def impedance_zoh(m, b, k, dt):
    """Exact ZOH of m dx'' + b dx' + k dx = u: returns (Phi (2x2), Gamma (2,))."""
    Mbig = np.zeros((3, 3))
    Mbig[0, 1] = 1.0
    Mbig[1, 0] = -k / m
    Mbig[1, 1] = -b / m
    Mbig[1, 2] = 1.0 / m
    E = expm(dt * Mbig)
    return E[:2, :2].copy(), E[:2, 2].copy()


# ----------------------------------------------------------------------------
# Task
# ----------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Task:
    dt: float = 1e-3
    duration: float = 2.0
    k_env: float = 500.0
    b_env: float = 0.0
    x_wall: float = 0.6
    start: tuple = (0.5, -0.1501, 0.0)
    ramp_slope: float = 0.8
    x_goal: float = 0.6
    f_desired: float = 30.0
    ref_time_constant: float = 0.2
    K1: tuple = (1000.0, 100.0, 100.0, 10.0, 10.0, 10.0)
    K2: tuple = (50.0, 20.0, 20.0, 1.0, 1.0, 1.0)
    feedforward: str = "velocity"      # "velocity" | "full" | "none"
    ik_iters: int = 1
    ik_damping: float = 1e-3
    ik_gain: float = 1.0

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.dt))


def as_task(task=None) -> Task:
    if task is None:
        return Task()
    if isinstance(task, Task):
        return task
    return Task(**dict(task))


def initial_pose(task):
    """(R0 target rotation, T_start, q0) of DESIGN.md section 1."""
    R0 = fk(QN)[:3, :3]
    T_start = np.eye(4)
    T_start[:3, :3] = R0
    T_start[:3, 3] = task.start
    q0 = ik(T_start, QN, iters=50, damping=task.ik_damping, gain=1.0)
    return R0, T_start, q0


# ----------------------------------------------------------------------------
# One particle: plain Python loop
# ----------------------------------------------------------------------------

def _run(params, task, record, stop_on_failure):
    task = as_task(task)
    if task.feedforward not in ("velocity", "full", "none"):
        raise ValueError(f"unknown feedforward {task.feedforward!r}")
    m, b, kk = (float(v) for v in params)
    dt = task.dt
    n_steps = task.n_steps
    Phi, Gam = impedance_zoh(m, b, kk, dt)
    p00, p01, p10, p11 = Phi[0, 0], Phi[0, 1], Phi[1, 0], Phi[1, 1]
    g0, g1 = Gam
    beta = 1.0 - math.exp(-dt / task.ref_time_constant)
    K1 = np.asarray(task.K1, dtype=float)
    K2 = np.asarray(task.K2, dtype=float)
    sx, sy, sz = (float(v) for v in task.start)
    x_wall, k_env, b_env = task.x_wall, task.k_env, task.b_env

    R0, _, q0 = initial_pose(task)
    T_t = np.eye(4)
    T_t[:3, :3] = R0
    T_t[1, 3] = sy
    T_t[2, 3] = sz

    q = q0.copy()
    qd = np.zeros(6)
    q_d_prev = q0.copy()
    qd_d_prev = np.zeros(6)
    dx = dxd = 0.0
    f_r = 0.0
    on = False
    ise = 0.0
    failed = False

    if record:
        rec = {k: np.full(n_steps, np.nan) for k in ("t", "x", "f", "f_r", "x_c")}
        rec["q"] = np.full((n_steps, 6), np.nan)

    for k in range(n_steps):
        t = k * dt
        # 1. measure
        frames = fk_all(q)
        x, y, z = frames[6][:3, 3]
        J = _jacobian_from_frames(frames)
        xdot = J[0] @ qd
        # 2. wall force
        f = max(0.0, k_env * (x - x_wall) + b_env * xdot) if x > x_wall else 0.0
        # 3. reference ramp, latched switch
        x_ref = min(sx + task.ramp_slope * t, task.x_goal)
        on = on or (x > x_wall) or (x_ref >= task.x_goal)
        # 4. force reference filter
        f_r = f_r + beta * (task.f_desired * on - f_r)
        # 5. ISE
        err = f_r - f
        ise += err * err * dt
        # 6. impedance filter (exact ZOH)
        dx, dxd = p00 * dx + p01 * dxd + g0 * err, p10 * dx + p11 * dxd + g1 * err
        # 7. commanded pose
        x_c = x_ref + dx
        T_t[0, 3] = x_c
        # 8. IK and finite differences
        q_d = ik(T_t, q_d_prev, task.ik_iters, task.ik_damping, task.ik_gain)
        qd_d = (q_d - q_d_prev) / dt
        qdd_d = (qd_d - qd_d_prev) / dt
        # 9. computed-torque reference acceleration
        if task.feedforward == "none":
            qdd_r = K1 * (q_d - q) - K2 * qd
        else:
            qdd_r = K1 * (q_d - q) + K2 * (qd_d - qd)
            if task.feedforward == "full":
                qdd_r = qdd_r + qdd_d
        # 10. controller torque (same kinematics as the plant)
        F = np.array([f, 0.0, 0.0, 0.0, 0.0, 0.0])
        geom = _link_geometry(frames)
        tau = _rnea_core(geom, qd, qdd_r, -GRAVITY, F)
        # 11. plant: forward dynamics + semi-implicit Euler
        bias = _rnea_core(geom, qd, np.zeros(6), -GRAVITY, F)
        qdd = np.linalg.solve(_mass_matrix_from_geom(geom), tau - bias)
        qd = qd + dt * qdd
        q = q + dt * qd
        # 12. failure
        failed = failed or (not np.all(np.isfinite(qd))) or abs(x - x_wall) > 0.3 \
            or math.hypot(y - sy, z - sz) > 0.3
        # 13. shift
        q_d_prev = q_d
        qd_d_prev = qd_d

        if record:
            rec["t"][k] = t
            rec["x"][k] = x
            rec["f"][k] = f
            rec["f_r"][k] = f_r
            rec["x_c"][k] = x_c
            rec["q"][k] = q   # q after this step's integration
        if failed and stop_on_failure:
            break

    fitness = math.inf if (failed or not math.isfinite(ise)) else ise
    if record:
        rec.update(ise=ise, fitness=fitness, failed=failed)
        return rec
    return fitness


def simulate_ise(params, task=None, stop_on_failure=True):
    """Fitness (ISE, or +inf on failure) of one particle params = (m, b, k).

    With ``stop_on_failure`` the loop stops at the first failed step (the fitness is
    +inf either way).
    """
    return _run(params, task, record=False, stop_on_failure=stop_on_failure)


def simulate(params, task=None, stop_on_failure=False):
    """Run one particle and return per-step arrays for debugging.

    Keys: t, x (measured tool x at step start), f (wall force), f_r (force
    reference), x_c (commanded x), q (joint angles after the step's integration),
    plus scalars ise, fitness, failed.
    """
    return _run(params, task, record=True, stop_on_failure=stop_on_failure)


# ----------------------------------------------------------------------------
# Many particles: vectorised over the particle axis (still a loop over time)
# ----------------------------------------------------------------------------

def _bcross(a, b):
    """Broadcasting cross product over the last axis."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def fk_all_batched(q):
    """q (n, 6) -> frames (n, 7, 4, 4)."""
    n = q.shape[0]
    ct, st = np.cos(q), np.sin(q)
    A = np.zeros((n, 6, 4, 4))
    A[..., 0, 0] = ct
    A[..., 0, 1] = -st * _CA
    A[..., 0, 2] = st * _SA
    A[..., 0, 3] = DH_A * ct
    A[..., 1, 0] = st
    A[..., 1, 1] = ct * _CA
    A[..., 1, 2] = -ct * _SA
    A[..., 1, 3] = DH_A * st
    A[..., 2, 1] = _SA
    A[..., 2, 2] = _CA
    A[..., 2, 3] = DH_D
    A[..., 3, 3] = 1.0
    frames = np.empty((n, 7, 4, 4))
    frames[:, 0] = np.eye(4)
    for i in range(6):
        frames[:, i + 1] = frames[:, i] @ A[:, i]
    return frames


def _jacobian_batched(frames):
    z = frames[:, :6, :3, 2]                       # (n, 6, 3)
    p = frames[:, :6, :3, 3]
    p6 = frames[:, 6:7, :3, 3]
    Jv = _bcross(z, p6 - p)                        # (n, 6, 3): column i
    return np.concatenate([Jv, z], axis=-1).transpose(0, 2, 1)   # (n, 6, 6)


def _pose_error_batched(T, T_t):
    R, Rt = T[:, :3, :3], T_t[:, :3, :3]
    eo = 0.5 * _bcross(R.transpose(0, 2, 1), Rt.transpose(0, 2, 1)).sum(axis=1)
    return np.concatenate([T_t[:, :3, 3] - T[:, :3, 3], eo], axis=-1)


def _ik_batched(T_t, q_init, iters, damping, gain):
    theta = q_init
    lam2 = damping * damping * np.eye(6)
    for _ in range(iters):
        frames = fk_all_batched(theta)
        e = _pose_error_batched(frames[:, 6], T_t)
        J = _jacobian_batched(frames)
        y = np.linalg.solve(J @ J.transpose(0, 2, 1) + lam2, e[..., None])[..., 0]
        theta = theta + gain * np.einsum("nji,nj->ni", J, y)
    return theta


def _link_geometry_batched(frames):
    """z_{j-1}, p_{j-1}, p_j, c_j (n, 6, 3) and inertias (n, 6, 3, 3), base frame."""
    z = frames[:, :6, :3, 2]
    p_prev = frames[:, :6, :3, 3]
    R = frames[:, 1:, :3, :3]
    p = frames[:, 1:, :3, 3]
    c = p + np.einsum("njab,jb->nja", R, COM)
    I = np.einsum("njab,jb,njcb->njac", R, INERTIA_DIAG, R)
    return z, p_prev, p, c, I


def _rnea_batched(geom, qd, qdd, base_acc, f_tip):
    """Batched RNEA.  geom arrays have a particle axis n; qd, qdd are (n, ..., 6) where
    the extra axes (e.g. the 6 unit columns of the mass matrix) broadcast."""
    z, p_prev, p, c, I = geom
    extra = qdd.ndim - 2
    # insert broadcast axes after the particle axis for the extra dims
    idx = (slice(None),) + (None,) * extra
    z, p_prev, p, c, I = (a[idx] for a in (z, p_prev, p, c, I))
    shape = np.broadcast_shapes(qd.shape, qdd.shape)[:-1] + (3,)
    w = np.zeros(shape)
    wd = np.zeros(shape)
    acc = np.broadcast_to(base_acc, shape)
    forces, moments = [], []
    for j in range(6):
        zj = z[..., j, :]
        zqd = zj * qd[..., j, None]
        wd = wd + zj * qdd[..., j, None] + _bcross(w, zqd)
        w = w + zqd
        r = p[..., j, :] - p_prev[..., j, :]
        acc = acc + _bcross(wd, r) + _bcross(w, _bcross(w, r))
        rc = c[..., j, :] - p[..., j, :]
        acc_c = acc + _bcross(wd, rc) + _bcross(w, _bcross(w, rc))
        Ij = I[..., j, :, :]
        forces.append(MASS[j] * acc_c)
        moments.append(np.einsum("...ab,...b->...a", Ij, wd)
                       + _bcross(w, np.einsum("...ab,...b->...a", Ij, w)))
    if f_tip is None:
        f = np.zeros(shape)
        n = np.zeros(shape)
    else:
        f = np.broadcast_to(f_tip[..., :3], shape)
        n = np.broadcast_to(f_tip[..., 3:], shape)
    tau = np.empty(shape[:-1] + (6,))
    for j in range(5, -1, -1):
        pj, ppj = p[..., j, :], p_prev[..., j, :]
        n = n + _bcross(pj - ppj, f) + _bcross(c[..., j, :] - ppj, forces[j]) + moments[j]
        f = f + forces[j]
        tau[..., j] = (z[..., j, :] * n).sum(-1) + ARMATURE[j] * qdd[..., j]
    return tau


def simulate_ise_batched(params, task=None):
    """Fitness of n particles at once; params (n, 3) rows (m, b, k) -> (n,).

    Vectorised over particles.  A particle that fails is frozen (its state stops
    updating) so it cannot overflow; its fitness is +inf.  The loop stops early
    once every particle has failed.
    """
    task = as_task(task)
    if task.feedforward not in ("velocity", "full", "none"):
        raise ValueError(f"unknown feedforward {task.feedforward!r}")
    params = np.atleast_2d(np.asarray(params, dtype=float))
    n = params.shape[0]
    dt = task.dt
    zoh = [impedance_zoh(m, b, k, dt) for m, b, k in params]
    Phi = np.stack([z[0] for z in zoh])             # (n, 2, 2)
    Gam = np.stack([z[1] for z in zoh])             # (n, 2)
    beta = 1.0 - math.exp(-dt / task.ref_time_constant)
    K1 = np.asarray(task.K1, dtype=float)
    K2 = np.asarray(task.K2, dtype=float)
    sx, sy, sz = (float(v) for v in task.start)

    R0, _, q0 = initial_pose(task)
    T_t = np.tile(np.eye(4), (n, 1, 1))
    T_t[:, :3, :3] = R0
    T_t[:, 1, 3] = sy
    T_t[:, 2, 3] = sz

    q = np.tile(q0, (n, 1))
    qd = np.zeros((n, 6))
    q_d_prev = q.copy()
    qd_d_prev = np.zeros((n, 6))
    s = np.zeros((n, 2))               # impedance state [dx, dxd]
    f_r = np.zeros(n)
    on = np.zeros(n, dtype=bool)
    ise = np.zeros(n)
    failed = np.zeros(n, dtype=bool)
    eye6 = np.broadcast_to(np.eye(6), (n, 6, 6))
    g_acc = -GRAVITY
    F = np.zeros((n, 6))

    with np.errstate(all="ignore"):
        for k in range(task.n_steps):
            t = k * dt
            frames = fk_all_batched(q)
            pos = frames[:, 6, :3, 3]
            x, y, z = pos[:, 0], pos[:, 1], pos[:, 2]
            J = _jacobian_batched(frames)
            xdot = np.einsum("nj,nj->n", J[:, 0], qd)
            contact = x > task.x_wall
            f = np.where(contact,
                         np.maximum(0.0, task.k_env * (x - task.x_wall) + task.b_env * xdot),
                         0.0)
            x_ref = min(sx + task.ramp_slope * t, task.x_goal)
            on = on | contact | (x_ref >= task.x_goal)
            f_r = f_r + beta * (task.f_desired * on - f_r)
            err = f_r - f
            ise = np.where(failed, ise, ise + err * err * dt)
            s = np.einsum("nab,nb->na", Phi, s) + Gam * err[:, None]
            x_c = x_ref + s[:, 0]
            T_t[:, 0, 3] = x_c
            q_d = _ik_batched(T_t, q_d_prev, task.ik_iters, task.ik_damping, task.ik_gain)
            qd_d = (q_d - q_d_prev) / dt
            qdd_d = (qd_d - qd_d_prev) / dt
            if task.feedforward == "none":
                qdd_r = K1 * (q_d - q) - K2 * qd
            else:
                qdd_r = K1 * (q_d - q) + K2 * (qd_d - qd)
                if task.feedforward == "full":
                    qdd_r = qdd_r + qdd_d
            F[:, 0] = f
            geom = _link_geometry_batched(frames)
            # tau (controller) and bias (plant) in one call: stack along an extra axis
            qdd_pair = np.stack([qdd_r, np.zeros_like(qdd_r)], axis=1)   # (n, 2, 6)
            tb = _rnea_batched(geom, qd[:, None, :], qdd_pair, g_acc, F[:, None, :])
            tau, bias = tb[:, 0], tb[:, 1]
            # mass matrix: the 6 unit-acceleration RNEA columns in one call
            Mcols = _rnea_batched(geom, np.zeros((n, 1, 6)), eye6, np.zeros(3), None)
            M = Mcols.transpose(0, 2, 1)        # Mcols[n, j, :] = column j
            qdd = np.linalg.solve(M, (tau - bias)[..., None])[..., 0]
            qd_new = qd + dt * qdd
            q_new = q + dt * qd_new
            bad = (~np.all(np.isfinite(qd_new), axis=1)) | (np.abs(x - task.x_wall) > 0.3) \
                | (np.hypot(y - sy, z - sz) > 0.3)
            # A failed particle (before or at this step) is frozen at its last
            # accepted, finite state, so it cannot overflow; its fitness is +inf.
            failed = failed | bad
            keep = failed[:, None]
            qd = np.where(keep, qd, qd_new)
            q = np.where(keep, q, q_new)
            q_d_prev = np.where(keep, q_d_prev, q_d)
            qd_d_prev = np.where(keep, qd_d_prev, qd_d)
            if failed.all():
                break

    return np.where(failed | ~np.isfinite(ise), np.inf, ise)


# ----------------------------------------------------------------------------
# Many particles, written for speed: structure of arrays, particle axis last
# ----------------------------------------------------------------------------
#
# What a careful NumPy programmer does once the batched version above is too slow:
# every vector is a (3, n) array and every matrix a list of such columns, so each
# operation is one NumPy call over all particles on contiguous memory; no tiny
# 4x4 products, no einsum over 3x3 blocks, no per-matrix LAPACK calls (the 6x6
# systems are solved by an unrolled Cholesky); the joint-space inertia comes from
# the composite-rigid-body algorithm instead of six RNEA passes.

_ROLL1 = np.array([1, 2, 0])
_ROLL2 = np.array([2, 0, 1])
_COM_MASS = [(MASS[j], COM[j], INERTIA_DIAG[j]) for j in range(6)]


def _scross(a, b):
    """Cross product of (3, n) arrays (or a (3, 1) constant against (3, n))."""
    return a[_ROLL1] * b[_ROLL2] - a[_ROLL2] * b[_ROLL1]


def _sdot(a, b):
    """Inner product over the first axis: (3, n) x (3, n) -> (n,)."""
    return (a * b).sum(axis=0)


def fk_soa(q):
    """q (6, n) -> 7 frames, each (X, Y, Z, p): axes and origin as (3, n) arrays, base frame."""
    n = q.shape[1]
    ct, st = np.cos(q), np.sin(q)
    eye = np.eye(3)
    X, Y, Z = (np.repeat(eye[:, i:i + 1], n, axis=1) for i in range(3))
    p = np.zeros((3, n))
    frames = [(X, Y, Z, p)]
    for i in range(6):
        c, s, ca, sa = ct[i], st[i], _CA[i], _SA[i]
        Xn = X * c + Y * s                 # columns of R_{i-1} Rz(theta) Tz Tx Rx(alpha)
        u = Y * c - X * s
        Yn = u * ca + Z * sa
        Zn = Z * ca - u * sa
        p = p + DH_A[i] * Xn + DH_D[i] * Z
        X, Y, Z = Xn, Yn, Zn
        frames.append((X, Y, Z, p))
    return frames


def _jacobian_soa(frames):
    """6 columns [z_{i-1} x (p6 - p_{i-1}); z_{i-1}], each (6, n)."""
    p6 = frames[6][3]
    return [np.concatenate([_scross(f[2], p6 - f[3]), f[2]]) for f in frames[:6]]


def _cholesky_solve_soa(A, b):
    """Solves A x = b for SPD A given as A[i][j] (n,) arrays (lower part), b (6, n)."""
    m = len(b)
    L = [[None] * m for _ in range(m)]
    inv = [None] * m
    for j in range(m):
        s = A[j][j] - sum(L[j][k] * L[j][k] for k in range(j)) if j else A[j][j]
        L[j][j] = np.sqrt(s)
        inv[j] = 1.0 / L[j][j]
        for i in range(j + 1, m):
            t = A[i][j] - sum(L[i][k] * L[j][k] for k in range(j)) if j else A[i][j]
            L[i][j] = t * inv[j]
    y = [None] * m
    for i in range(m):
        t = b[i] - sum(L[i][k] * y[k] for k in range(i)) if i else b[i]
        y[i] = t * inv[i]
    x = [None] * m
    for i in reversed(range(m)):
        t = y[i] - sum(L[k][i] * x[k] for k in range(i + 1, m)) if i < m - 1 else y[i]
        x[i] = t * inv[i]
    return np.array(x)


def _ik_soa(target_p, R0cols, q_init, iters, damping, gain):
    q = q_init
    lam2 = damping * damping
    for _ in range(iters):
        frames = fk_soa(q)
        X, Y, Z, p = frames[6]
        e = np.concatenate([target_p - p,
                            0.5 * (_scross(X, R0cols[0]) + _scross(Y, R0cols[1])
                                   + _scross(Z, R0cols[2]))])
        Jc = np.array(_jacobian_soa(frames))                   # (6 cols, 6 rows, n)
        JJt = [[_sdot(Jc[:, r], Jc[:, c]) + (lam2 if r == c else 0.0) for c in range(r + 1)]
               for r in range(6)]
        A = [[JJt[max(r, c)][min(r, c)] for c in range(6)] for r in range(6)]
        y = _cholesky_solve_soa(A, e)
        q = q + gain * (Jc * y[None]).sum(axis=1)                # J^T y
    return q


def _geometry_soa(frames):
    """Per link j: (z_{j-1}, p_{j-1}, p_j, COM c_j, (X, Y, Z) of frame j)."""
    out = []
    for j in range(6):
        X, Y, Z, p = frames[j + 1]
        c = p + COM[j][0] * X + COM[j][1] * Y + COM[j][2] * Z
        out.append((frames[j][2], frames[j][3], p, c, (X, Y, Z)))
    return out


def _inertia_times(axes, diag, v):
    """I v for the base-frame inertia R diag R^T (axes = columns of R), v (3, n)."""
    return sum(d * a * _sdot(a, v) for d, a in zip(diag, axes) if d != 0.0)


def _rnea_soa(geom, qd, qdd, base_acc, f_tip):
    n = qd.shape[1]
    w = np.zeros((3, n))
    wd = np.zeros((3, n))
    acc = np.repeat(np.asarray(base_acc, dtype=float)[:, None], n, axis=1)
    forces, moments = [], []
    for j in range(6):
        z, p_prev, p, c, axes = geom[j]
        zqd = z * qd[j]
        wd = wd + z * qdd[j] + _scross(w, zqd)
        w = w + zqd
        r = p - p_prev
        acc = acc + _scross(wd, r) + _scross(w, _scross(w, r))
        rc = c - p
        acc_c = acc + _scross(wd, rc) + _scross(w, _scross(w, rc))
        forces.append(MASS[j] * acc_c)
        diag = INERTIA_DIAG[j]
        moments.append(_inertia_times(axes, diag, wd) + _scross(w, _inertia_times(axes, diag, w)))
    f = f_tip[:3].copy()
    nm = f_tip[3:].copy()
    tau = np.empty((6, n))
    for j in range(5, -1, -1):
        z, p_prev, p, c, _ = geom[j]
        nm = nm + _scross(p - p_prev, f) + _scross(c - p_prev, forces[j]) + moments[j]
        f = f + forces[j]
        tau[j] = _sdot(z, nm) + ARMATURE[j] * qdd[j]
    return tau


def _crba_soa(geom):
    """M[i][j] (n,) arrays: M_ij = z_i.(Io_j z_j + s_j x m_j) + (z_j x s_j + Mc_j m_j).m_i."""
    axes = [g[0] for g in geom]
    moms = [_scross(g[1], g[0]) for g in geom]                   # p_{j-1} x z_{j-1}
    M = [[None] * 6 for _ in range(6)]
    mc = 0.0
    s = 0.0
    Io = None                                                    # (3, 3, n) about the base origin
    for j in range(5, -1, -1):
        _, _, _, c, (X, Y, Z) = geom[j]
        m = MASS[j]
        I = sum(d * a[:, None] * a[None] for d, a in zip(INERTIA_DIAG[j], (X, Y, Z)) if d != 0.0)
        if m != 0.0:
            I = I + m * (_sdot(c, c) * np.eye(3)[:, :, None] - c[:, None] * c[None])
        Io = I if Io is None else Io + I
        mc = mc + m
        s = s + m * c
        z, mj = axes[j], moms[j]
        L = (Io * z[None]).sum(axis=1) + _scross(s, mj)
        h = _scross(z, s) + mc * mj
        for i in range(j + 1):
            M[i][j] = M[j][i] = _sdot(axes[i], L) + _sdot(h, moms[i])
        M[j][j] = M[j][j] + ARMATURE[j]
    return M


def simulate_ise_soa(params, task=None):
    """Fitness of n particles at once, params (n, 3) -> (n,), structure-of-arrays NumPy.

    Same loop and the same failure handling as ``simulate_ise_batched`` (a failed particle is
    frozen, the loop stops once all have failed); agrees with ``simulate_ise`` to rounding.
    """
    task = as_task(task)
    if task.feedforward not in ("velocity", "full", "none"):
        raise ValueError(f"unknown feedforward {task.feedforward!r}")
    params = np.atleast_2d(np.asarray(params, dtype=float))
    n = params.shape[0]
    dt = task.dt
    zoh = [impedance_zoh(m, b, k, dt) for m, b, k in params]
    p00, p01, p10, p11 = (np.array([z[0][i, j] for z in zoh]) for i, j in ((0, 0), (0, 1), (1, 0), (1, 1)))
    g0, g1 = (np.array([z[1][i] for z in zoh]) for i in range(2))
    beta = 1.0 - math.exp(-dt / task.ref_time_constant)
    K1 = np.asarray(task.K1, dtype=float)[:, None]
    K2 = np.asarray(task.K2, dtype=float)[:, None]
    sx, sy, sz = (float(v) for v in task.start)

    R0, _, q0 = initial_pose(task)
    R0cols = [R0[:, i:i + 1] for i in range(3)]
    target = np.empty((3, n))
    target[1] = sy
    target[2] = sz

    q = np.repeat(q0[:, None], n, axis=1)
    qd = np.zeros((6, n))
    q_d_prev = q.copy()
    qd_d_prev = np.zeros((6, n))
    dx = np.zeros(n)
    dxd = np.zeros(n)
    f_r = np.zeros(n)
    on = np.zeros(n, dtype=bool)
    ise = np.zeros(n)
    failed = np.zeros(n, dtype=bool)
    F = np.zeros((6, n))
    zeros6 = np.zeros((6, n))
    g_acc = -GRAVITY

    with np.errstate(all="ignore"):
        for k in range(task.n_steps):
            t = k * dt
            frames = fk_soa(q)
            x, y, z = frames[6][3]
            J = _jacobian_soa(frames)
            xdot = sum(J[i][0] * qd[i] for i in range(6))
            contact = x > task.x_wall
            f = np.where(contact, np.maximum(0.0, task.k_env * (x - task.x_wall) + task.b_env * xdot), 0.0)
            x_ref = min(sx + task.ramp_slope * t, task.x_goal)
            on = on | contact | (x_ref >= task.x_goal)
            f_r = f_r + beta * (task.f_desired * on - f_r)
            err = f_r - f
            ise = np.where(failed, ise, ise + err * err * dt)
            dx, dxd = p00 * dx + p01 * dxd + g0 * err, p10 * dx + p11 * dxd + g1 * err
            target[0] = x_ref + dx
            q_d = _ik_soa(target, R0cols, q_d_prev, task.ik_iters, task.ik_damping, task.ik_gain)
            qd_d = (q_d - q_d_prev) / dt
            if task.feedforward == "none":
                qdd_r = K1 * (q_d - q) - K2 * qd
            else:
                qdd_r = K1 * (q_d - q) + K2 * (qd_d - qd)
                if task.feedforward == "full":
                    qdd_r = qdd_r + (qd_d - qd_d_prev) / dt
            F[0] = f
            geom = _geometry_soa(frames)
            tau = _rnea_soa(geom, qd, qdd_r, g_acc, F)
            bias = _rnea_soa(geom, qd, zeros6, g_acc, F)
            qdd = _cholesky_solve_soa(_crba_soa(geom), tau - bias)
            qd_new = qd + dt * qdd
            q_new = q + dt * qd_new
            bad = (~np.all(np.isfinite(qd_new), axis=0)) | (np.abs(x - task.x_wall) > 0.3) \
                | (np.hypot(y - sy, z - sz) > 0.3)
            failed = failed | bad
            qd = np.where(failed, qd, qd_new)
            q = np.where(failed, q, q_new)
            q_d_prev = np.where(failed, q_d_prev, q_d)
            qd_d_prev = np.where(failed, qd_d_prev, qd_d)
            if failed.all():
                break

    return np.where(failed | ~np.isfinite(ise), np.inf, ise)


# ----------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------

def _main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=2000, help="time steps (default 2000 = 2 s)")
    ap.add_argument("--particles", type=int, default=10, help="particles (default 10)")
    ap.add_argument("--params", type=float, nargs=3, default=(1.0, 60.0, 10.0),
                    metavar=("M", "B", "K"), help="impedance params of every particle")
    ap.add_argument("--random", action="store_true",
                    help="draw particles log-uniformly in [0.1, 1000]^3 instead (seed 0)")
    ap.add_argument("--k-env", type=float, default=500.0)
    ap.add_argument("--feedforward", default="velocity", choices=("velocity", "full", "none"))
    ap.add_argument("--mode", default="both", choices=("single", "batched", "soa", "both"),
                    help="per-particle loop, batched over particles (plain or structure of "
                         "arrays), or single + batched + soa")
    ap.add_argument("--json", action="store_true", help="print one JSON line at the end")
    args = ap.parse_args(argv)

    task = Task(dt=1e-3, duration=args.steps * 1e-3, k_env=args.k_env,
                feedforward=args.feedforward)
    if args.random:
        rng = np.random.default_rng(0)
        params = 10.0 ** rng.uniform(-1.0, 3.0, size=(args.particles, 3))
    else:
        params = np.tile(np.asarray(args.params, dtype=float), (args.particles, 1))
    work = args.particles * task.n_steps
    out = {"steps": task.n_steps, "particles": args.particles, "k_env": args.k_env,
           "feedforward": args.feedforward}

    if args.mode in ("single", "both"):
        t0 = time.perf_counter()
        ise_s = np.array([simulate_ise(p, task, stop_on_failure=False) for p in params])
        el = time.perf_counter() - t0
        out.update(single_seconds=el, single_particle_steps_per_s=work / el,
                   single_ise=ise_s.tolist())
        print(f"per-particle: {el:.3f} s, {work / el:,.0f} particle-steps/s")
        print("  ISE:", " ".join(f"{v:.10g}" for v in ise_s))
    if args.mode in ("batched", "both"):
        t0 = time.perf_counter()
        ise_b = simulate_ise_batched(params, task)
        el = time.perf_counter() - t0
        out.update(batched_seconds=el, batched_particle_steps_per_s=work / el,
                   batched_ise=ise_b.tolist())
        print(f"batched:      {el:.3f} s, {work / el:,.0f} particle-steps/s")
        print("  ISE:", " ".join(f"{v:.10g}" for v in ise_b))
    if args.mode in ("soa", "both"):
        t0 = time.perf_counter()
        ise_a = simulate_ise_soa(params, task)
        el = time.perf_counter() - t0
        out.update(soa_seconds=el, soa_particle_steps_per_s=work / el, soa_ise=ise_a.tolist())
        print(f"soa:          {el:.3f} s, {work / el:,.0f} particle-steps/s")
        print("  ISE:", " ".join(f"{v:.10g}" for v in ise_a))
    if args.mode == "both":
        for name, other in (("batched", ise_b), ("soa", ise_a)):
            fin = np.isfinite(ise_s) & np.isfinite(other)
            rel = np.max(np.abs(ise_s[fin] - other[fin]) / np.abs(ise_s[fin])) if fin.any() else 0.0
            same_inf = bool(np.all(np.isfinite(ise_s) == np.isfinite(other)))
            out.update({f"max_rel_diff_{name}": float(rel), f"same_failures_{name}": same_inf})
            print(f"  max rel diff single vs {name}: {rel:.2e}; same failures: {same_inf}")
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(_main())
