"""Kinematics of a serial DH arm: forward kinematics, geometric Jacobian, pose error, damped IK.

Paper eq. (1)–(4) (forward kinematics as a product of joint and link transforms) and eq. (5)–(8)
(the Jacobian inverse technique, here as damped least squares). The work is done on rotation +
translation tuples (see ``_algebra``); the public functions return ordinary arrays for one
configuration — batch them with ``jax.vmap``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, cast

import jax
import jax.numpy as jnp
import numpy as np

from jaxforce import _algebra as A
from jaxforce._barrier import cut
from jaxforce._checks import check_array
from jaxforce.robot import Robot

Frame = tuple[A.Mat3, A.Vec3]  # (rotation rows, origin) of one frame in the world frame


def _transform(T: jax.Array | np.ndarray) -> Frame:
    """Returns the (R, p) tuples of a (4, 4) robot table (base or tool), NumPy 0/1 folded."""
    return cast(
        Frame,
        (
            tuple(tuple(A.entry(T, r, c) for c in range(3)) for r in range(3)),
            tuple(A.entry(T, r, 3) for r in range(3)),
        ),
    )


def _link_transform(robot: Robot, i: int, q_i: A.Scalar) -> Frame:
    """Returns A_i, the pose of frame i in frame i−1, for joint angle q_i (0-based i)."""
    theta = A.add(q_i, A.entry(robot.offset, i))
    ct, st = A.cos_sin(theta)
    ca, sa = A.cos_sin(A.entry(robot.alpha, i))
    a, d = A.entry(robot.a, i), A.entry(robot.d, i)
    if robot.convention == "modified":
        # Rx(α_{i−1}) Tx(a_{i−1}) Rz(θ_i) Tz(d_i)
        R = (
            (ct, A.sub(0.0, st), 0.0),
            (A.mul(ca, st), A.mul(ca, ct), A.sub(0.0, sa)),
            (A.mul(sa, st), A.mul(sa, ct), ca),
        )
        return R, (a, A.mul(-sa, d), A.mul(ca, d))
    # Rz(θ_i) Tz(d_i) Tx(a_i) Rx(α_i)
    R = (
        (ct, A.sub(0.0, A.mul(st, ca)), A.mul(st, sa)),
        (st, A.mul(ct, ca), A.sub(0.0, A.mul(ct, sa))),
        (0.0, sa, ca),
    )
    return R, (A.mul(a, ct), A.mul(a, st), d)


def link_frames(robot: Robot, q: jax.Array | Sequence[A.Scalar]) -> list[Frame]:
    """Returns the n + 1 frames (base, then links 1..n) as (R, p) tuples in the world frame.

    Frame i is ``T_i = base · A_1 ⋯ A_i`` (eq. 4), ``A_i`` in the robot's DH convention (see
    ``jaxforce.robot``); frame 0 is ``base``.
    """
    frames: list[Frame] = [_transform(robot.base)]
    for i in range(robot.n):
        Ri, pi = _link_transform(robot, i, q[i])
        R, p = frames[-1]
        frames.append(cut((A.matmul(R, Ri), A.vadd(p, A.matvec(R, pi)))))
    return frames


def tool_frame(robot: Robot, frames: list[Frame]) -> Frame:
    """Returns the tool frame (R, p) in the world frame: frame n composed with ``robot.tool``."""
    R, p = frames[robot.n]
    R_t, p_t = _transform(robot.tool)
    return A.matmul(R, R_t), A.vadd(p, A.matvec(R, p_t))


def tool_point(robot: Robot, frames: list[Frame]) -> A.Vec3:
    """Returns the origin of the tool frame in the world frame."""
    R, p = frames[robot.n]
    return A.vadd(p, A.matvec(R, _transform(robot.tool)[1]))


def joint_axes(robot: Robot, frames: list[Frame]) -> list[tuple[A.Vec3, A.Vec3]]:
    """Returns (unit axis, point on the axis) of each joint in the world frame.

    Standard DH: joint i turns about z of frame i−1 through its origin; modified DH: about z of
    frame i through its origin.
    """
    first = 1 if robot.convention == "modified" else 0
    return [(A.column(R, 2), p) for R, p in frames[first : first + robot.n]]


def jacobian_from_frames(robot: Robot, frames: list[Frame]) -> list[list[A.Scalar]]:
    """Returns the 6 x n geometric Jacobian [v; ω] of the tool point (world frame) as nested rows."""
    p_tool = tool_point(robot, frames)
    cols = [A.cross(z, A.vsub(p_tool, o)) + z for z, o in joint_axes(robot, frames)]
    return cut([[col[r] for col in cols] for r in range(6)])


def pose_error_rp(R: A.Mat3, p: A.Vec3, R_t: A.Mat3, p_t: A.Vec3) -> list[A.Scalar]:
    """Returns [p_t − p; ½ Σ_c col_c(R) × col_c(R_t)] (Siciliano eq. 3.85: r sin ϑ of R_t Rᵀ)."""
    e_o = (0.0, 0.0, 0.0)
    for c in range(3):
        e_o = A.vadd(e_o, A.cross(A.column(R, c), A.column(R_t, c)))
    return list(A.vsub(p_t, p)) + [A.mul(0.5, e) for e in e_o]


def _damped_solve(J: list[list[A.Scalar]], e: list[A.Scalar], damping: A.Scalar) -> list[A.Scalar]:
    """Returns Jᵀ (J Jᵀ + λ² I)⁻¹ e, the damped pseudo-inverse J⁺ applied to a task-space e."""
    lam2 = damping * damping
    m = len(J)
    JJt = cut([[A.dot(J[r], J[c]) for c in range(m)] for r in range(m)])
    for r in range(m):
        JJt[r][r] = JJt[r][r] + lam2
    y = A.cholesky_solve(JJt, cut(e))
    return cut([A.dot([J[r][j] for r in range(m)], y) for j in range(len(J[0]))])


def dls_step(J: list[list[A.Scalar]], e: list[A.Scalar], damping: A.Scalar) -> list[A.Scalar]:
    """Returns dθ = Jᵀ (J Jᵀ + λ² I)⁻¹ e, the damped pseudo-inverse step of eq. (7)."""
    return _damped_solve(J, e, damping)


def dls_posture_step(
    J: list[list[A.Scalar]], e: list[A.Scalar], damping: A.Scalar, v: list[A.Scalar]
) -> list[A.Scalar]:
    """Returns dθ = J⁺ e + (I − J⁺ J) v, the damped step plus a joint velocity v in the null space.

    Written as ``v + J⁺ (e − J v)``: one factorisation of J Jᵀ + λ² I serves both terms.
    """
    e_rest = [A.sub(ei, A.dot(row, v)) for ei, row in zip(e, J)]
    return [A.add(vi, di) for vi, di in zip(v, _damped_solve(J, e_rest, damping))]


def ik_rp(
    robot: Robot,
    R_t: A.Mat3,
    p_t: A.Vec3,
    q_init,
    iters: int,
    damping: A.Scalar,
    gain: A.Scalar,
    q_posture=None,
    posture_gain: A.Scalar = 0.0,
) -> list[A.Scalar]:
    """Returns q (n scalars) after ``iters`` damped least-squares steps towards (R_t, p_t) (eq. 5–8).

    Each step is ``q += gain · dθ`` with ``dθ = Jᵀ(J Jᵀ + λ² I)⁻¹ e`` (λ = ``damping``, e the pose
    error of the tool frame). For a redundant arm (n > 6) with ``q_posture`` given, ``dθ`` gets the
    null-space term ``(I − J⁺J) · K · (q_posture − q)``, ``K = posture_gain`` (a number, or n
    per-joint gains to pull some joints harder): the self-motion that pulls the joints towards
    the posture without moving the tool (to first order), so the elbow does not drift along the
    redundancy while the tool tracks its target. For n <= 6 the term is left out.
    """
    n = robot.n
    posture = (
        n > 6 and q_posture is not None and not (isinstance(posture_gain, (int, float)) and posture_gain == 0)
    )
    q_post: list[Any] = [q_posture[i] for i in range(n)] if posture else []
    k_post = [posture_gain[i] for i in range(n)] if posture and np.ndim(posture_gain) else [posture_gain] * n

    def body(q):
        frames = link_frames(robot, q)
        R, p = tool_frame(robot, frames)
        J, e = jacobian_from_frames(robot, frames), pose_error_rp(R, p, R_t, p_t)
        if posture:
            dq = dls_posture_step(J, e, damping, [k * (qp - qi) for k, qp, qi in zip(k_post, q_post, q)])
        else:
            dq = dls_step(J, e, damping)
        return cut([qi + gain * dqi for qi, dqi in zip(q, dq)])

    if iters <= 4:
        # Unrolled: inside the closed-loop scan it fuses with the rest of the step. Scalars stay
        # separate (no stacking) so that XLA does not recompute shared terms per output element.
        q = [q_init[i] for i in range(n)]
        for _ in range(iters):
            q = body(q)
        return q
    q_last, _ = jax.lax.scan(
        lambda q, _: (tuple(body(q)), None), tuple(q_init[i] for i in range(n)), None, length=iters
    )
    return list(q_last)


def _to_matrix(R: A.Mat3, p: A.Vec3, like: jax.Array) -> jax.Array:
    rows = [list(R[r]) + [p[r]] for r in range(3)] + [[0.0, 0.0, 0.0, 1.0]]
    return jnp.stack([jnp.stack([jnp.asarray(v, like.dtype) for v in row]) for row in rows])


def _split(T: jax.Array) -> tuple[A.Mat3, A.Vec3]:
    rows = tuple(tuple(T[r, c] for c in range(3)) for r in range(3))
    return cast(A.Mat3, rows), cast(A.Vec3, tuple(T[r, 3] for r in range(3)))


def fk(robot: Robot, q: jax.Array) -> jax.Array:
    """Returns the (4, 4) world-frame pose of the tool (frame n composed with ``robot.tool``, eq. 1)."""
    q = check_array(q, "q", (robot.n,))
    R, p = tool_frame(robot, link_frames(robot, q))
    return _to_matrix(R, p, q)


def fk_links(robot: Robot, q: jax.Array) -> jax.Array:
    """Returns the (n, 4, 4) poses of link frames 1..n in the world frame (eq. 4 products, no tool)."""
    q = check_array(q, "q", (robot.n,))
    return jnp.stack([_to_matrix(R, p, q) for R, p in link_frames(robot, q)[1:]])


def jacobian(robot: Robot, q: jax.Array) -> jax.Array:
    """Returns the (6, n) geometric Jacobian of the tool point, rows [v; ω], world frame (eq. 5).

    Same convention as Robotics Toolbox's ``jacob0``: column i is [z_i × (p_tool − o_i); z_i] for
    joint i's axis z_i through o_i (see ``joint_axes``).
    """
    q = check_array(q, "q", (robot.n,))
    J = jacobian_from_frames(robot, link_frames(robot, q))
    return jnp.stack([jnp.stack([jnp.broadcast_to(jnp.asarray(v, q.dtype), ()) for v in row]) for row in J])


def pose_error(T: jax.Array, T_target: jax.Array) -> jax.Array:
    """Returns the (6,) error [p_target − p; orientation error r·sin ϑ] from pose T to T_target.

    The orientation part is ½ Σ n×n_t (Siciliano eq. 3.85): axis times sine of the angle of
    R_target Rᵀ, exact to first order and smooth everywhere (the arc-cosine form is not).
    """
    T = check_array(T, "T", (4, 4))
    T_target = check_array(T_target, "T_target", (4, 4))
    R, p = _split(T)
    R_t, p_t = _split(T_target)
    return jnp.stack(pose_error_rp(R, p, R_t, p_t))


def ik(
    robot: Robot,
    T_target: jax.Array,
    q_init: jax.Array,
    iters: int = 20,
    damping: float = 1e-3,
    gain: float = 1.0,
    q_posture: jax.Array | None = None,
    posture_gain: float = 0.0,
) -> tuple[jax.Array, jax.Array]:
    """Returns (q, residual_norm): damped least-squares IK from ``q_init`` towards ``T_target``.

    Eq. (5)–(8) with the pseudo-inverse damped: ``dθ = Jᵀ (J Jᵀ + λ² I)⁻¹ de``, ``θ += k dθ``,
    a fixed number of ``iters`` (a scan, so it is jit/vmap/grad friendly); ``damping`` is λ (in
    the units of the pose error), ``gain`` is k. For n > 6, ``q_posture`` and ``posture_gain``
    add the null-space posture term of ``ik_rp``. ``residual_norm`` is
    ‖pose_error(fk(q), T_target)‖.
    """
    if not isinstance(iters, int) or iters < 1:
        raise ValueError(f"iters must be an integer >= 1, got {iters!r}")
    T_target = check_array(T_target, "T_target", (4, 4))
    q_init = check_array(q_init, "q_init", (robot.n,))
    if q_posture is not None:
        q_posture = check_array(q_posture, "q_posture", (robot.n,))
    R_t, p_t = _split(T_target)
    q = jnp.stack(ik_rp(robot, R_t, p_t, q_init, iters, damping, gain, q_posture, posture_gain))
    R, p = tool_frame(robot, link_frames(robot, q))
    return q, jnp.linalg.norm(jnp.stack(pose_error_rp(R, p, R_t, p_t)))
