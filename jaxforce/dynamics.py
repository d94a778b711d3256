"""Rigid-body dynamics of a serial arm: RNEA, composite-rigid-body mass matrix, forward dynamics.

Paper eq. (9)–(10): ``M(q) q̈ + C(q, q̇) q̇ + G(q) = τ − Jᵀ F_ext``. Inverse dynamics is the
recursive Newton–Euler algorithm written in base-frame coordinates; the mass matrix is the
composite-rigid-body algorithm (CRBA); forward dynamics solves ``M q̈ = τ − bias`` with an
unrolled Cholesky factorisation. Gravity, the reflected motor inertia (armature) and, when the
robot has it, joint friction are included the way Robotics Toolbox's ``rne``/``inertia`` do.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast

import jax
import jax.numpy as jnp

from jaxforce import _algebra as A
from jaxforce._barrier import cut, share
from jaxforce._checks import check_array
from jaxforce.kinematics import Frame, joint_axes, link_frames, tool_point
from jaxforce.robot import Robot

_ZERO6 = (0.0,) * 6


def _com(robot: Robot, k: int, R: A.Mat3, p: A.Vec3) -> tuple[A.Vec3, A.Vec3]:
    """Returns (centre of mass in the world frame, lever R r_k from the frame origin) of link k (0-based)."""
    rc = A.matvec(R, tuple(A.entry(robot.com, k, j) for j in range(3)))
    return A.vadd(p, rc), rc


def _inertia(robot: Robot, k: int):
    """Returns (diagonal, (Ixy, Iyz, Ixz)) of link k's inertia about its COM, NumPy 0/1 folded."""
    row = [A.entry(robot.inertia, k, j) for j in range(6)]
    return tuple(row[:3]), tuple(row[3:])


def _inertia_times(diag, prod, w: A.Vec3) -> A.Vec3:
    """Returns I w for the symmetric tensor with ``diag`` (Ixx, Iyy, Izz) and ``prod`` (Ixy, Iyz, Ixz)."""
    xy, yz, xz = prod
    return (
        A.add(A.add(A.mul(diag[0], w[0]), A.mul(xy, w[1])), A.mul(xz, w[2])),
        A.add(A.add(A.mul(diag[1], w[1]), A.mul(xy, w[0])), A.mul(yz, w[2])),
        A.add(A.add(A.mul(diag[2], w[2]), A.mul(xz, w[0])), A.mul(yz, w[1])),
    )


def rnea_frames(
    robot: Robot,
    frames: list[Frame],
    qd: Sequence[A.Scalar],
    qdd: Sequence[A.Scalar],
    gravity: bool = True,
    f_tip: Sequence[A.Scalar] = _ZERO6,
    friction: bool = True,
    armature: bool = True,
) -> list[A.Scalar]:
    """Returns joint torques τ = M q̈ + C q̇ + G + Jᵀ f_tip (+ friction) by Newton–Euler (n scalars).

    World-frame formulation: the forward pass propagates ω, ω̇ and the acceleration of each link
    frame origin (gravity enters as a base acceleration of −g; the origin of frame i lies on joint
    i's axis: it moves with link i − 1, plus the joint's slide for a prismatic joint); the backward
    pass sums link forces and their moments about each joint's axis point, and projects the
    moment (revolute) or the force (prismatic) on the joint's axis. ``f_tip`` is the wrench
    [force; moment about the tool point] that the tool exerts on the environment, in the world
    frame. Python zeros in ``qd``/``qdd`` are folded away.
    """
    n_joints = robot.n
    axes = joint_axes(robot, frames)
    w: A.Vec3 = (0.0, 0.0, 0.0)
    wd: A.Vec3 = (0.0, 0.0, 0.0)
    acc: A.Vec3 = (
        tuple(A.sub(0.0, A.entry(robot.gravity, j)) for j in range(3)) if gravity else (0.0, 0.0, 0.0)
    )
    forces, moments, coms = [], [], []
    for k in range(n_joints):
        (_, p0), (R, p) = frames[k], frames[k + 1]
        z = axes[k][0]
        dp = A.vsub(p, p0)
        # the point of link k − 1 where joint k sits, then the joint's own motion
        acc = A.vadd(acc, A.vadd(A.cross(wd, dp), A.cross(w, A.cross(w, dp))))
        if robot.joints[k] == "prismatic":
            v_rel = A.vscale(qd[k], z)
            acc = A.vadd(acc, A.vadd(A.vscale(qdd[k], z), A.vscale(2.0, A.cross(w, v_rel))))
        else:
            w_prev = w
            w = A.vadd(w_prev, A.vscale(qd[k], z))
            wd = A.vadd(A.vadd(wd, A.vscale(qdd[k], z)), A.cross(w_prev, A.vscale(qd[k], z)))
        c, rc = _com(robot, k, R, p)
        acc_c = A.vadd(acc, A.vadd(A.cross(wd, rc), A.cross(w, A.cross(w, rc))))
        w, wd, acc = cut((w, wd, acc))
        forces.append(A.vscale(A.entry(robot.mass, k), acc_c))
        diag, prod = _inertia(robot, k)
        w_l, wd_l = A.matTvec(R, w), A.matTvec(R, wd)
        n_l = A.vadd(_inertia_times(diag, prod, wd_l), A.cross(w_l, _inertia_times(diag, prod, w_l)))
        moments.append(A.matvec(R, n_l))
        coms.append(c)
    forces, moments = cut((forces, moments))

    f: A.Vec3 = tuple(f_tip[:3])
    n: A.Vec3 = tuple(f_tip[3:])
    tau: list[A.Scalar] = [0.0] * n_joints
    o_next = tool_point(robot, frames)
    for k in reversed(range(n_joints)):
        z, o = axes[k]
        n = A.vadd(
            A.vadd(n, A.cross(A.vsub(o_next, o), f)),
            A.vadd(A.cross(A.vsub(coms[k], o), forces[k]), moments[k]),
        )
        f = A.vadd(f, forces[k])
        n, f = cut((n, f))
        o_next = o
        t = A.dot(f, z) if robot.joints[k] == "prismatic" else A.dot(n, z)
        if armature:
            t = A.add(t, A.mul(A.entry(robot.armature, k), qdd[k]))
        if friction:
            coulomb = (
                jnp.where(
                    qd[k] > 0,
                    A.entry(robot.coulomb, k, 0),
                    jnp.where(qd[k] < 0, A.entry(robot.coulomb, k, 1), 0.0),
                )
                if not isinstance(qd[k], (int, float))
                else 0.0
            )
            t = A.add(t, A.add(A.mul(A.entry(robot.viscous, k), qd[k]), coulomb))
        tau[k] = t
    return cut(tau)


def crba_frames(robot: Robot, frames: list[Frame]) -> list[list[A.Scalar]]:
    """Returns the n x n joint-space inertia M(q) (nested rows) by the composite-rigid-body algorithm.

    For the composite of links j..n (mass M_j, first moment s_j and inertia Io_j about the world
    origin) moved by joint j's twist at the world origin (ω_j, v_j) — (z_j, o_j × z_j) for a
    revolute joint about z_j through o_j, (0, z_j) for a prismatic one — with momentum
    ``h_j = ω_j × s_j + M_j v_j`` and moment of momentum ``L_j = Io_j ω_j + s_j × v_j``:
    ``M_ij = ω_i · L_j + v_i · h_j`` for i ≤ j, plus armature.
    """
    n = robot.n
    # each joint's motion as a twist at the world origin: (ω, v) = (z, o × z) revolute, (0, z) prismatic
    zero: A.Vec3 = (0.0, 0.0, 0.0)
    twists = [
        (zero, z) if kind == "prismatic" else (z, A.cross(o, z))
        for kind, (z, o) in zip(robot.joints, joint_axes(robot, frames))
    ]
    axes = [w for w, _ in twists]
    moms = [v for _, v in twists]
    M: list[list[A.Scalar]] = [[0.0] * n for _ in range(n)]
    mc: A.Scalar = 0.0
    s: A.Vec3 = (0.0, 0.0, 0.0)
    Io = [[0.0] * 3 for _ in range(3)]
    pairs = ((0, 1, 0), (1, 2, 1), (0, 2, 2))  # (row, column, index into (Ixy, Iyz, Ixz))
    for j in reversed(range(n)):
        R, p = frames[j + 1]
        c, _ = _com(robot, j, R, p)
        m = A.entry(robot.mass, j)
        mc = A.add(mc, m)
        s = A.vadd(s, A.vscale(m, c))
        cc = A.dot(c, c)
        diag, prod = _inertia(robot, j)
        for a_ in range(3):
            for b_ in range(a_, 3):
                # (R I Rᵀ)_ab: the principal part first, then the products of inertia
                rot = A.dot([A.mul(R[a_][k], diag[k]) for k in range(3)], [R[b_][k] for k in range(3)])
                for k, l, x in pairs:
                    rot = A.add(
                        rot, A.mul(prod[x], A.add(A.mul(R[a_][k], R[b_][l]), A.mul(R[a_][l], R[b_][k])))
                    )
                shift = A.mul(m, A.sub(cc if a_ == b_ else 0.0, A.mul(c[a_], c[b_])))
                Io[a_][b_] = A.add(Io[a_][b_], A.add(rot, shift))
                Io[b_][a_] = Io[a_][b_]
        mc, s, Io = share(cut((mc, s, Io)))
        z, mj = axes[j], moms[j]
        L = A.vadd(A.matvec(cast(A.Mat3, tuple(tuple(r) for r in Io)), z), A.cross(s, mj))
        h = A.vadd(A.cross(z, s), A.vscale(mc, mj))
        for i in range(j + 1):
            M[i][j] = A.add(A.dot(axes[i], L), A.dot(h, moms[i]))
            M[j][i] = M[i][j]
        M[j][j] = A.add(M[j][j], A.entry(robot.armature, j))
    return cut(M)


def _vec(x: jax.Array | None, name: str, n: int) -> list[A.Scalar]:
    if x is None:
        return [0.0] * n
    x = check_array(x, name, (n,))
    return [x[i] for i in range(n)]


def _out(v: Sequence[A.Scalar], like: jax.Array) -> jax.Array:
    return jnp.stack([jnp.broadcast_to(jnp.asarray(x, like.dtype), ()) for x in v])


def rnea(
    robot: Robot, q: jax.Array, qd: jax.Array, qdd: jax.Array, f_tip: jax.Array | None = None
) -> jax.Array:
    """Returns the (n,) joint torques τ = M(q) q̈ + C(q, q̇) q̇ + G(q) + Jᵀ f_tip (eq. 9–11).

    Recursive Newton–Euler with gravity and armature (and the robot's friction, zero for the
    default PUMA 560). ``f_tip`` is a (6,) wrench [force; moment about the tool point] in the world
    frame that the tool exerts on the environment, so
    ``rnea(..., f_tip) = rnea(...) + jacobian(q).T @ f_tip``.
    """
    q = check_array(q, "q", (robot.n,))
    frames = link_frames(robot, q)
    tau = rnea_frames(
        robot, frames, _vec(qd, "qd", robot.n), _vec(qdd, "qdd", robot.n), True, _vec(f_tip, "f_tip", 6)
    )
    return _out(tau, q)


def mass_matrix(robot: Robot, q: jax.Array) -> jax.Array:
    """Returns the (n, n) symmetric joint-space inertia M(q) of eq. (9)."""
    q = check_array(q, "q", (robot.n,))
    M = crba_frames(robot, link_frames(robot, q))
    return jnp.stack([_out(row, q) for row in M])


def gravity_torque(robot: Robot, q: jax.Array) -> jax.Array:
    """Returns the (n,) gravity torque G(q) of eq. (9) (what the motors must supply at rest)."""
    q = check_array(q, "q", (robot.n,))
    return _out(rnea_frames(robot, link_frames(robot, q), [0.0] * robot.n, [0.0] * robot.n), q)


def coriolis_torque(robot: Robot, q: jax.Array, qd: jax.Array) -> jax.Array:
    """Returns the (n,) Coriolis and centrifugal torque C(q, q̇) q̇ of eq. (9) (no gravity, no friction)."""
    q = check_array(q, "q", (robot.n,))
    tau = rnea_frames(
        robot, link_frames(robot, q), _vec(qd, "qd", robot.n), [0.0] * robot.n, gravity=False, friction=False
    )
    return _out(tau, q)


def forward_dynamics_frames(
    robot: Robot,
    frames: list[Frame],
    qd: Sequence[A.Scalar],
    tau: Sequence[A.Scalar],
    f_tip: Sequence[A.Scalar] = _ZERO6,
) -> list[A.Scalar]:
    """Returns q̈ solving eq. (10), M q̈ = τ − C q̇ − G − Jᵀ f_tip (− friction), by Cholesky."""
    bias = cut(rnea_frames(robot, frames, qd, [0.0] * robot.n, True, f_tip))
    return A.cholesky_solve(crba_frames(robot, frames), [A.sub(t, b) for t, b in zip(tau, bias)])


def forward_dynamics(
    robot: Robot, q: jax.Array, qd: jax.Array, tau: jax.Array, f_tip: jax.Array | None = None
) -> jax.Array:
    """Returns the (n,) joint accelerations q̈ of eq. (10) for torques τ and tool wrench f_tip.

    The inverse of ``rnea``: ``rnea(q, qd, forward_dynamics(q, qd, tau, f), f) == tau``.
    """
    q = check_array(q, "q", (robot.n,))
    qdd = forward_dynamics_frames(
        robot,
        link_frames(robot, q),
        _vec(qd, "qd", robot.n),
        _vec(tau, "tau", robot.n),
        _vec(f_tip, "f_tip", 6),
    )
    return _out(qdd, q)
