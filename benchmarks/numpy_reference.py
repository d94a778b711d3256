"""Plain-NumPy reference implementation of the jaxforce closed loop.

This module is two things at once:

* the "what a user would write without JAX" baseline for the benchmark: a NumPy program with
  a Python loop over time steps; and
* an independent cross-check of jaxforce's physics. It imports nothing from ``jaxforce`` and
  reproduces its integral of squared force error (ISE) in float64 (``tests/test_benchmarks.py``
  states the tolerance).

It mirrors the model of ``docs/model.md``: PUMA 560 in standard DH with the base frame at the
shoulder, no tool transform, Corke's classic dynamic parameters with motor armature
``Jm * G**2``, no friction, gravity ``[0, 0, -9.81]``; a unilateral spring wall normal to x; an
impedance (admittance) filter on x discretised by exact zero-order hold; damped least-squares IK
per control step warm-started from the previous solution; computed-torque inner loop;
semi-implicit Euler plant at 1 ms.

There is **one** closed loop, ``run(params, task, physics)``, written against a small physics
interface (``Physics``: ``initial``, ``measure``, ``ik``, ``acceleration`` and the layout functions
``per_joint``, ``per_particle``, ``all_joints``). Backends:

* ``PerParticle``: one particle, (6,) vectors and 4x4 homogeneous transforms;
* ``Batched``: n particles, the obvious vectorisation ((n, 6) arrays, einsum, batched
  ``np.linalg.solve``);
* ``StructureOfArrays``: n particles written for speed: the particle axis last, (3, n) vectors,
  composite-rigid-body mass matrix, unrolled 6x6 Cholesky;
* ``PinocchioPhysics`` (optional): Pinocchio's C++ FK, Jacobian, RNEA and CRBA, one particle.

One step (k = 0 .. n_steps-1, t = k*dt), in this order:

 1. measure: tool position x, y, z and xdot = (J(q) qd)[0]
 2. f = max(0, k_env (x - x_wall) + b_env xdot) if x > x_wall else 0
 3. x_ref = min(start_x + ramp_slope t, x_goal);
    on |= (x > x_wall) or (x_ref >= x_goal)            (latched switch)
 4. f_r += beta (f_desired on - f_r),   beta = 1 - exp(-dt / c)
 5. ise += (f_r - f)**2 dt
 6. [dx, dxd] = Phi [dx, dxd] + Gamma (f_r - f)         (exact ZOH)
 7. x_c = x_ref + dx; target = (R0, (x_c, start_y, start_z))
 8. q_d = ik(target, q_d_prev); qd_d = (q_d - q_d_prev)/dt
 9. qdd_r = K1 (q_d - q) + K2 (qd_d - qd) [+ (qd_d - qd_d_prev)/dt if "full"]
    ("none": K1 (q_d - q) - K2 qd)
10. F = [f, 0, 0, 0, 0, 0] (wrench of the robot on the wall, base frame);
    tau = rnea(q, qd, qdd_r, F); qdd = forward_dynamics(q, qd, tau, F)
11. qd += dt qdd; q += dt qd
12. failed |= any(!isfinite(qd)) or |x - x_wall| > 0.3 or hypot(y - start_y, z - start_z) > 0.3;
    a failed particle is frozen at its last finite state; the loop stops once all have failed.

Fitness = ise, or +inf if the run failed or ise is not finite.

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
from typing import Any, Protocol

import numpy as np

# ----------------------------------------------------------------------------
# PUMA 560 model (docs/model.md, "The robot")
# ----------------------------------------------------------------------------

DH_A = np.array([0.0, 0.4318, 0.0203, 0.0, 0.0, 0.0])
DH_D = np.array([0.0, 0.0, 0.15005, 0.4318, 0.0, 0.0])
DH_ALPHA = np.array([np.pi / 2, 0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, 0.0])

MASS = np.array([0.0, 17.4, 4.8, 0.82, 0.34, 0.09])
COM = np.array(
    [
        [0.0, 0.0, 0.0],
        [-0.3638, 0.006, 0.2275],
        [-0.0203, -0.0141, 0.070],
        [0.0, 0.019, 0.0],
        [0.0, 0.0, 0.0],
        [0.0, 0.0, 0.032],
    ]
)
INERTIA_DIAG = np.array(
    [
        [0.0, 0.35, 0.0],
        [0.13, 0.524, 0.539],
        [0.066, 0.086, 0.0125],
        [1.8e-3, 1.3e-3, 1.8e-3],
        [0.3e-3, 0.4e-3, 0.3e-3],
        [0.15e-3, 0.15e-3, 0.04e-3],
    ]
)
JM = np.array([200e-6, 200e-6, 200e-6, 33e-6, 33e-6, 33e-6])
GEAR = np.array([-62.6111, 107.815, -53.7063, 76.0364, 71.923, 76.686])
ARMATURE = JM * GEAR**2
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
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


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
    eo = 0.5 * (_cross(R[:, 0], Rt[:, 0]) + _cross(R[:, 1], Rt[:, 1]) + _cross(R[:, 2], Rt[:, 2]))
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
    acc = np.array(base_acc, dtype=float)  # acceleration of the current frame origin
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
        n = np.zeros(3)  # moment about the current frame origin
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
        M[:, j] = _rnea_core(geom, zero, e, zacc, None)  # armature comes with RNEA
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
    X = A / (2.0**s)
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
    feedforward: str = "velocity"  # "velocity" | "full" | "none"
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
    """(R0 target rotation, T_start, q0): the start pose of docs/model.md, "The robot"."""
    R0 = fk(QN)[:3, :3]
    T_start = np.eye(4)
    T_start[:3, :3] = R0
    T_start[:3, 3] = task.start
    q0 = ik(T_start, QN, iters=50, damping=task.ik_damping, gain=1.0)
    return R0, T_start, q0


# ----------------------------------------------------------------------------
# Batched kernels: the particle axis first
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
    z = frames[:, :6, :3, 2]  # (n, 6, 3)
    p = frames[:, :6, :3, 3]
    p6 = frames[:, 6:7, :3, 3]
    Jv = _bcross(z, p6 - p)  # (n, 6, 3): column i
    return np.concatenate([Jv, z], axis=-1).transpose(0, 2, 1)  # (n, 6, 6)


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
        moments.append(
            np.einsum("...ab,...b->...a", Ij, wd) + _bcross(w, np.einsum("...ab,...b->...a", Ij, w))
        )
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
    X, Y, Z = (np.repeat(eye[:, i : i + 1], n, axis=1) for i in range(3))
    p = np.zeros((3, n))
    frames = [(X, Y, Z, p)]
    for i in range(6):
        c, s, ca, sa = ct[i], st[i], _CA[i], _SA[i]
        Xn = X * c + Y * s  # columns of R_{i-1} Rz(theta) Tz Tx Rx(alpha)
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
        e = np.concatenate(
            [target_p - p, 0.5 * (_scross(X, R0cols[0]) + _scross(Y, R0cols[1]) + _scross(Z, R0cols[2]))]
        )
        Jc = np.array(_jacobian_soa(frames))  # (6 cols, 6 rows, n)
        JJt = [
            [_sdot(Jc[:, r], Jc[:, c]) + (lam2 if r == c else 0.0) for c in range(r + 1)] for r in range(6)
        ]
        A = [[JJt[max(r, c)][min(r, c)] for c in range(6)] for r in range(6)]
        y = _cholesky_solve_soa(A, e)
        q = q + gain * (Jc * y[None]).sum(axis=1)  # J^T y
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
    moms = [_scross(g[1], g[0]) for g in geom]  # p_{j-1} x z_{j-1}
    M = [[None] * 6 for _ in range(6)]
    mc = 0.0
    s = 0.0
    Io = None  # (3, 3, n) about the base origin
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


# ----------------------------------------------------------------------------
# The physics interface and its backends
# ----------------------------------------------------------------------------


class Physics(Protocol):
    """Kinematics and dynamics of a batch of particles in one array layout.

    ``shape`` is the batch shape: () for one particle, (n,) for n. Joint vectors are in the
    backend's layout; per-particle scalars (x, f, masks) have the batch shape.
    """

    def initial(self, q0: np.ndarray, shape: tuple) -> tuple[Any, Any]:
        """Returns (q, qd) of the batch at q0, at rest."""

    def measure(self, q: Any, qd: Any) -> tuple[Any, Any, Any, Any, Any]:
        """Returns (x, y, z, xdot, cache): the tool position and x speed, and what
        ``acceleration`` reuses (frames, geometry) at the same q."""

    def ik(self, x_c: Any, q_init: Any) -> Any:
        """Returns q_d after the task's damped least-squares IK steps towards (R0, (x_c, y0, z0))."""

    def acceleration(self, cache: Any, q: Any, qd: Any, qdd_r: Any, f: Any) -> Any:
        """Returns qdd of the plant under the computed torque rnea(q, qd, qdd_r, F), F = [f, 0, ...]."""

    def per_joint(self, v: Any) -> Any:
        """Returns a (6,) constant shaped to multiply joint vectors."""

    def per_particle(self, mask: Any) -> Any:
        """Returns a batch-shaped mask shaped to select joint vectors."""

    def all_joints(self, a: Any) -> Any:
        """Returns the batch-shaped AND over the joints of a joint-vector mask."""


class PerParticle:
    """One particle: (6,) vectors, 4x4 transforms, ``np.linalg.solve``."""

    def __init__(self, task: Task, R0: np.ndarray) -> None:
        self.task = task
        self.T_t = np.eye(4)
        self.T_t[:3, :3] = R0
        self.T_t[1, 3], self.T_t[2, 3] = task.start[1], task.start[2]

    def initial(self, q0, shape):
        return q0.copy(), np.zeros(6)

    def measure(self, q, qd):
        frames = fk_all(q)
        x, y, z = frames[6][:3, 3]
        return x, y, z, _jacobian_from_frames(frames)[0] @ qd, frames

    def ik(self, x_c, q_init):
        self.T_t[0, 3] = x_c
        return ik(self.T_t, q_init, self.task.ik_iters, self.task.ik_damping, self.task.ik_gain)

    def acceleration(self, frames, q, qd, qdd_r, f):
        F = np.array([float(f), 0.0, 0.0, 0.0, 0.0, 0.0])
        geom = _link_geometry(frames)
        tau = _rnea_core(geom, qd, qdd_r, -GRAVITY, F)
        bias = _rnea_core(geom, qd, np.zeros(6), -GRAVITY, F)
        return np.linalg.solve(_mass_matrix_from_geom(geom), tau - bias)

    def per_joint(self, v):
        return np.asarray(v, dtype=float)

    def per_particle(self, mask):
        return mask

    def all_joints(self, a):
        return np.all(a)


class Batched:
    """n particles, vectorised the obvious way: (n, 6) joint vectors, (n, 4, 4) transforms."""

    def __init__(self, task: Task, R0: np.ndarray) -> None:
        self.task, self.R0 = task, R0

    def initial(self, q0, shape):
        (n,) = shape
        self.T_t = np.tile(np.eye(4), (n, 1, 1))
        self.T_t[:, :3, :3] = self.R0
        self.T_t[:, 1, 3], self.T_t[:, 2, 3] = self.task.start[1], self.task.start[2]
        self.F = np.zeros((n, 6))
        self.eye6 = np.broadcast_to(np.eye(6), (n, 6, 6))
        return np.tile(q0, (n, 1)), np.zeros((n, 6))

    def measure(self, q, qd):
        frames = fk_all_batched(q)
        pos = frames[:, 6, :3, 3]
        xdot = np.einsum("nj,nj->n", _jacobian_batched(frames)[:, 0], qd)
        return pos[:, 0], pos[:, 1], pos[:, 2], xdot, frames

    def ik(self, x_c, q_init):
        self.T_t[:, 0, 3] = x_c
        return _ik_batched(self.T_t, q_init, self.task.ik_iters, self.task.ik_damping, self.task.ik_gain)

    def acceleration(self, frames, q, qd, qdd_r, f):
        n = q.shape[0]
        self.F[:, 0] = f
        geom = _link_geometry_batched(frames)
        # tau (controller) and bias (plant) in one call: stack along an extra axis
        qdd_pair = np.stack([qdd_r, np.zeros_like(qdd_r)], axis=1)  # (n, 2, 6)
        tb = _rnea_batched(geom, qd[:, None, :], qdd_pair, -GRAVITY, self.F[:, None, :])
        # mass matrix: the 6 unit-acceleration RNEA columns in one call
        M = _rnea_batched(geom, np.zeros((n, 1, 6)), self.eye6, np.zeros(3), None).transpose(0, 2, 1)
        return np.linalg.solve(M, (tb[:, 0] - tb[:, 1])[..., None])[..., 0]

    def per_joint(self, v):
        return np.asarray(v, dtype=float)

    def per_particle(self, mask):
        return mask[:, None]

    def all_joints(self, a):
        return np.all(a, axis=1)


class StructureOfArrays:
    """n particles written for speed: (6, n) joint vectors, (3, n) vectors, CRBA, unrolled Cholesky."""

    def __init__(self, task: Task, R0: np.ndarray) -> None:
        self.task = task
        self.R0cols = [R0[:, i : i + 1] for i in range(3)]

    def initial(self, q0, shape):
        (n,) = shape
        self.target = np.empty((3, n))
        self.target[1], self.target[2] = self.task.start[1], self.task.start[2]
        self.F = np.zeros((6, n))
        self.zeros6 = np.zeros((6, n))
        return np.repeat(q0[:, None], n, axis=1), np.zeros((6, n))

    def measure(self, q, qd):
        frames = fk_soa(q)
        x, y, z = frames[6][3]
        J = _jacobian_soa(frames)
        return x, y, z, sum(J[i][0] * qd[i] for i in range(6)), frames

    def ik(self, x_c, q_init):
        self.target[0] = x_c
        t = self.task
        return _ik_soa(self.target, self.R0cols, q_init, t.ik_iters, t.ik_damping, t.ik_gain)

    def acceleration(self, frames, q, qd, qdd_r, f):
        self.F[0] = f
        geom = _geometry_soa(frames)
        tau = _rnea_soa(geom, qd, qdd_r, -GRAVITY, self.F)
        bias = _rnea_soa(geom, qd, self.zeros6, -GRAVITY, self.F)
        return _cholesky_solve_soa(_crba_soa(geom), tau - bias)

    def per_joint(self, v):
        return np.asarray(v, dtype=float)[:, None]

    def per_particle(self, mask):
        return mask[None, :]

    def all_joints(self, a):
        return np.all(a, axis=0)


def pinocchio_model(pin):
    """Returns the PUMA 560 of this module as a Pinocchio model: joint i turns about z_{i-1}."""
    model = pin.Model()
    parent, placement = 0, pin.SE3.Identity()
    for i in range(6):
        jid = model.addJoint(parent, pin.JointModelRZ(), placement, f"j{i + 1}")
        # DH link transform Tz(d) Tx(a) Rx(alpha) from the joint frame to DH frame i.
        ca, sa = math.cos(DH_ALPHA[i]), math.sin(DH_ALPHA[i])
        rot = np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
        link = pin.SE3(rot, np.array([DH_A[i], 0.0, DH_D[i]]))
        com = link.act(COM[i])
        inertia = rot @ np.diag(INERTIA_DIAG[i]) @ rot.T
        model.appendBodyToJoint(jid, pin.Inertia(MASS[i], com, inertia), pin.SE3.Identity())
        parent, placement = jid, link
    model.armature = ARMATURE.copy()
    model.gravity = pin.Motion(GRAVITY.copy(), np.zeros(3))
    return model


class PinocchioPhysics(PerParticle):
    """One particle with Pinocchio's FK, Jacobian, RNEA and CRBA (``import pinocchio`` required)."""

    def __init__(self, task: Task, R0: np.ndarray, pin: Any = None) -> None:
        super().__init__(task, R0)
        if pin is None:
            import pinocchio as pin
        self.pin, self.R0 = pin, R0
        self.model = pinocchio_model(pin)
        self.data = self.model.createData()
        self.world = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        self.fext = [pin.Force.Zero() for _ in range(self.model.njoints)]
        self.lam2 = task.ik_damping**2 * np.eye(6)

    def measure(self, q, qd):
        pin = self.pin
        pin.computeJointJacobians(self.model, self.data, q)
        oM6 = self.data.oMi[6]
        x, y, z = oM6.translation
        J = pin.getJointJacobian(self.model, self.data, 6, self.world)
        return x, y, z, J[0] @ qd, oM6.rotation.copy()

    def ik(self, x_c, q_init):
        pin, R0, t = self.pin, self.R0, self.task
        target = np.array([float(x_c), t.start[1], t.start[2]])
        q = np.array(q_init, dtype=float)
        for _ in range(t.ik_iters):
            pin.computeJointJacobians(self.model, self.data, q)
            Mi = self.data.oMi[6]
            R = Mi.rotation
            e = np.concatenate(
                [
                    target - Mi.translation,
                    0.5
                    * (
                        np.cross(R[:, 0], R0[:, 0])
                        + np.cross(R[:, 1], R0[:, 1])
                        + np.cross(R[:, 2], R0[:, 2])
                    ),
                ]
            )
            J = pin.getJointJacobian(self.model, self.data, 6, self.world)
            q = q + t.ik_gain * (J.T @ np.linalg.solve(J @ J.T + self.lam2, e))
        return q

    def acceleration(self, R6, q, qd, qdd_r, f):
        pin = self.pin
        # The wall pushes the tool with -f along x; Pinocchio's fext is the force ON the joint,
        # in its local frame, about its origin (the tool point here).
        self.fext[6] = pin.Force(R6.T @ np.array([-float(f), 0.0, 0.0]), np.zeros(3))
        tau = pin.rnea(self.model, self.data, q, qd, qdd_r, self.fext).copy()
        bias = pin.rnea(self.model, self.data, q, qd, np.zeros(6), self.fext).copy()
        M = pin.crba(self.model, self.data, q)
        M = np.triu(M) + np.triu(M, 1).T
        return np.linalg.solve(M, tau - bias)


BACKENDS = {
    "single": PerParticle,
    "batched": Batched,
    "soa": StructureOfArrays,
    "pinocchio": PinocchioPhysics,
}


# ----------------------------------------------------------------------------
# The closed loop
# ----------------------------------------------------------------------------


def run(params, task=None, backend="single", record=False):
    """Returns the fitness (ISE, +inf on failure) of particles ``params`` (3,) or (n, 3).

    ``backend`` names a ``BACKENDS`` entry (or is a ``Physics`` class); "single" and "pinocchio"
    take one particle (3,), "batched" and "soa" n particles (n, 3). With ``record`` (one particle)
    returns a dict of per-step arrays instead (see ``simulate``).
    """
    task = as_task(task)
    if task.feedforward not in ("velocity", "full", "none"):
        raise ValueError(f"unknown feedforward {task.feedforward!r}")
    params = np.asarray(params, dtype=float)
    shape = params.shape[:-1]
    dt = task.dt
    zoh = [impedance_zoh(m, b, k, dt) for m, b, k in params.reshape(-1, 3)]
    p00, p01, p10, p11 = (
        np.array([z[0][i, j] for z in zoh]).reshape(shape) for i, j in ((0, 0), (0, 1), (1, 0), (1, 1))
    )
    g0, g1 = (np.array([z[1][i] for z in zoh]).reshape(shape) for i in range(2))
    beta = 1.0 - math.exp(-dt / task.ref_time_constant)
    sx, sy, sz = (float(v) for v in task.start)
    R0, _, q0 = initial_pose(task)
    physics = (BACKENDS[backend] if isinstance(backend, str) else backend)(task, R0)
    K1, K2 = physics.per_joint(task.K1), physics.per_joint(task.K2)

    q, qd = physics.initial(q0, shape)
    q_d_prev, qd_d_prev = q.copy(), np.zeros_like(qd)
    dx, dxd, f_r, ise = (np.zeros(shape) for _ in range(4))
    on, failed = np.zeros(shape, dtype=bool), np.zeros(shape, dtype=bool)
    n_steps = task.n_steps
    if record:
        rec = {k: np.full(n_steps, np.nan) for k in ("t", "x", "f", "f_r", "x_c")}
        rec["q"] = np.full((n_steps, 6), np.nan)

    with np.errstate(all="ignore"):
        for k in range(n_steps):
            t = k * dt
            x, y, z, xdot, cache = physics.measure(q, qd)
            contact = x > task.x_wall
            f = np.where(contact, np.maximum(0.0, task.k_env * (x - task.x_wall) + task.b_env * xdot), 0.0)
            x_ref = min(sx + task.ramp_slope * t, task.x_goal)
            on = on | contact | (x_ref >= task.x_goal)
            f_r = f_r + beta * (task.f_desired * on - f_r)
            err = f_r - f
            ise = np.where(failed, ise, ise + err * err * dt)
            dx, dxd = p00 * dx + p01 * dxd + g0 * err, p10 * dx + p11 * dxd + g1 * err
            x_c = x_ref + dx
            q_d = physics.ik(x_c, q_d_prev)
            qd_d = (q_d - q_d_prev) / dt
            if task.feedforward == "none":
                qdd_r = K1 * (q_d - q) - K2 * qd
            else:
                qdd_r = K1 * (q_d - q) + K2 * (qd_d - qd)
                if task.feedforward == "full":
                    qdd_r = qdd_r + (qd_d - qd_d_prev) / dt
            qdd = physics.acceleration(cache, q, qd, qdd_r, f)
            qd_new = qd + dt * qdd
            q_new = q + dt * qd_new
            bad = (
                ~physics.all_joints(np.isfinite(qd_new))
                | (np.abs(x - task.x_wall) > 0.3)
                | (np.hypot(y - sy, z - sz) > 0.3)
            )
            # A failed particle (before or at this step) is frozen at its last accepted, finite
            # state, so it cannot overflow; its fitness is +inf.
            failed = failed | bad
            keep = physics.per_particle(failed)
            qd = np.where(keep, qd, qd_new)
            q = np.where(keep, q, q_new)
            q_d_prev = np.where(keep, q_d_prev, q_d)
            qd_d_prev = np.where(keep, qd_d_prev, qd_d)
            if record:
                for name, v in (("t", t), ("x", x), ("f", f), ("f_r", f_r), ("x_c", x_c), ("q", q)):
                    rec[name][k] = v
            if np.all(failed):
                break

    fitness = np.where(failed | ~np.isfinite(ise), np.inf, ise)
    if record:
        rec.update(ise=float(ise), fitness=float(fitness), failed=bool(failed))
        return rec
    return float(fitness) if shape == () else fitness


def simulate_ise(params, task=None, stop_on_failure=True):
    """Fitness (ISE, or +inf on failure) of one particle params = (m, b, k), per-particle backend.

    The loop stops at the first failed step either way (the fitness is +inf);
    ``stop_on_failure`` is accepted for compatibility.
    """
    return run(params, task, "single")


def simulate(params, task=None):
    """Runs one particle; returns per-step arrays: t, x (measured tool x at step start), f (wall
    force), f_r (force reference), x_c (commanded x), q (joint angles after the step), and the
    scalars ise, fitness, failed. Steps after a failure stay NaN."""
    return run(params, task, "single", record=True)


def simulate_ise_batched(params, task=None):
    """Fitness of n particles at once, params (n, 3) -> (n,), vectorised over particles."""
    return run(np.atleast_2d(params), task, "batched")


def simulate_ise_soa(params, task=None):
    """Fitness of n particles at once, params (n, 3) -> (n,), structure-of-arrays NumPy."""
    return run(np.atleast_2d(params), task, "soa")


def simulate_ise_pinocchio(params, task=None):
    """Fitness of one particle with Pinocchio's dynamics (``import pinocchio`` must work)."""
    return run(params, task, "pinocchio")


# ----------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------


def _main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=2000, help="time steps (default 2000 = 2 s)")
    ap.add_argument("--particles", type=int, default=10, help="particles (default 10)")
    ap.add_argument(
        "--params",
        type=float,
        nargs=3,
        default=(1.0, 60.0, 10.0),
        metavar=("M", "B", "K"),
        help="impedance params of every particle",
    )
    ap.add_argument(
        "--random", action="store_true", help="draw particles log-uniformly in [0.1, 1000]^3 instead (seed 0)"
    )
    ap.add_argument("--k-env", type=float, default=500.0)
    ap.add_argument("--feedforward", default="velocity", choices=("velocity", "full", "none"))
    ap.add_argument(
        "--mode",
        default="both",
        choices=("single", "batched", "soa", "both"),
        help="per-particle loop, batched over particles (plain or structure of "
        "arrays), or single + batched + soa",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON line at the end")
    args = ap.parse_args(argv)

    task = Task(dt=1e-3, duration=args.steps * 1e-3, k_env=args.k_env, feedforward=args.feedforward)
    if args.random:
        rng = np.random.default_rng(0)
        params = 10.0 ** rng.uniform(-1.0, 3.0, size=(args.particles, 3))
    else:
        params = np.tile(np.asarray(args.params, dtype=float), (args.particles, 1))
    work = args.particles * task.n_steps
    out = {
        "steps": task.n_steps,
        "particles": args.particles,
        "k_env": args.k_env,
        "feedforward": args.feedforward,
    }

    if args.mode in ("single", "both"):
        t0 = time.perf_counter()
        ise_s = np.array([simulate_ise(p, task, stop_on_failure=False) for p in params])
        el = time.perf_counter() - t0
        out.update(single_seconds=el, single_particle_steps_per_s=work / el, single_ise=ise_s.tolist())
        print(f"per-particle: {el:.3f} s, {work / el:,.0f} particle-steps/s")
        print("  ISE:", " ".join(f"{v:.10g}" for v in ise_s))
    if args.mode in ("batched", "both"):
        t0 = time.perf_counter()
        ise_b = simulate_ise_batched(params, task)
        el = time.perf_counter() - t0
        out.update(batched_seconds=el, batched_particle_steps_per_s=work / el, batched_ise=ise_b.tolist())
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
