"""Kinematics of a serial arm: forward kinematics, geometric Jacobian, pose error, damped IK.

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


def _placement(robot: Robot, i: int) -> Frame:
    """Returns joint i's placement (R, p) in its parent link's frame, NumPy 0/±1 folded."""
    P = robot.placement

    def row(r: int) -> A.Vec3:
        return (A.entry(P, i, r, 0), A.entry(P, i, r, 1), A.entry(P, i, r, 2))

    return (row(0), row(1), row(2)), (A.entry(P, i, 0, 3), A.entry(P, i, 1, 3), A.entry(P, i, 2, 3))


def _axis(robot: Robot, i: int) -> A.Vec3:
    """Returns joint i's unit axis in its frame, NumPy 0/±1 folded."""
    return (A.entry(robot.axis, i, 0), A.entry(robot.axis, i, 1), A.entry(robot.axis, i, 2))


def _joint_transform(robot: Robot, i: int, q_i: A.Scalar) -> Frame:
    """Returns the pose of link i's frame in link i−1's frame: placement, then the joint's motion.

    A revolute joint turns by x = q_i + offset_i about its unit axis u, ``R = u uᵀ + cos x (I − u uᵀ)
    + sin x [u]×`` (Rodrigues), written entry by entry so that a constant axis folds: about z it
    is the plain ``Rz(x)``. A prismatic joint moves by x u. 0-based i.
    """
    x = A.add(q_i, A.entry(robot.offset, i))
    P_R, P_p = _placement(robot, i)
    u = _axis(robot, i)
    if robot.joints[i] == "prismatic":
        return P_R, A.vadd(P_p, A.matvec(P_R, A.vscale(x, u)))
    c, s = A.cos_sin(x)
    skew = ((0.0, A.neg(u[2]), u[1]), (u[2], 0.0, A.neg(u[0])), (A.neg(u[1]), u[0], 0.0))
    rows = []
    for r in range(3):
        row = []
        for k in range(3):
            uu = A.mul(u[r], u[k])
            row.append(A.add(uu, A.add(A.mul(c, A.sub(1.0 if r == k else 0.0, uu)), A.mul(s, skew[r][k]))))
        rows.append((row[0], row[1], row[2]))
    return A.matmul(P_R, (rows[0], rows[1], rows[2])), P_p


def link_frames(robot: Robot, q: jax.Array | Sequence[A.Scalar]) -> list[Frame]:
    """Returns the n + 1 frames (base, then links 1..n) as (R, p) tuples in the world frame.

    Frame i is ``T_i = T_{i−1} P_i Motion_i(q_i)`` (eq. 4 in the joint model of
    ``jaxforce.robot``); frame 0 is ``base``.
    """
    frames: list[Frame] = [_transform(robot.base)]
    for i in range(robot.n):
        Ri, pi = _joint_transform(robot, i, q[i])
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

    Joint i's axis is ``R_i u_i`` through the origin of link i's frame (its joint frame after the
    motion: the motion leaves the axis where it is).
    """
    return [(A.matvec(R, _axis(robot, i)), p) for i, (R, p) in enumerate(frames[1 : robot.n + 1])]


def jacobian_from_frames(robot: Robot, frames: list[Frame]) -> list[list[A.Scalar]]:
    """Returns the 6 x n geometric Jacobian [v; ω] of the tool point (world frame) as nested rows."""
    p_tool = tool_point(robot, frames)
    cols = [
        (z + (0.0, 0.0, 0.0)) if kind == "prismatic" else A.cross(z, A.vsub(p_tool, o)) + z
        for kind, (z, o) in zip(robot.joints, joint_axes(robot, frames))
    ]
    return cut([[col[r] for col in cols] for r in range(6)])


# The orientation errors of ``pose_error``/``ik``: "quaternion" (2 sign(w) v of the unit
# quaternion (w, v) of R_t Rᵀ, norm 2 sin(ϑ/2): zero only at ϑ = 0) and "paper"
# (½ Σ n × n_t, Siciliano eq. 3.85, norm sin ϑ: zero at ϑ = 0 and at ϑ = π, the closed loop's).
ORIENTATION_ERRORS = ("quaternion", "paper")


def pose_error_rp(
    R: A.Mat3, p: A.Vec3, R_t: A.Mat3, p_t: A.Vec3, orientation: str = "paper"
) -> list[A.Scalar]:
    """Returns [p_t − p; e_o], e_o the ``orientation`` error of R_t Rᵀ (see ``ORIENTATION_ERRORS``).

    "paper": ½ Σ_c col_c(R) × col_c(R_t) (Siciliano eq. 3.85: r sin ϑ), the closed loop's per-step
    IK (its numbers are the paper's); "quaternion": ``quaternion_error``.
    """
    if orientation == "quaternion":
        return list(A.vsub(p_t, p)) + quaternion_error(R, R_t)
    e_o = (0.0, 0.0, 0.0)
    for c in range(3):
        e_o = A.vadd(e_o, A.cross(A.column(R, c), A.column(R_t, c)))
    return list(A.vsub(p_t, p)) + [A.mul(0.5, e) for e in e_o]


def quaternion_error(R: A.Mat3, R_t: A.Mat3) -> list[jax.Array]:
    """Returns 2 sign(w) v for the unit quaternion (w, v) of R_t Rᵀ (Shepperd's method): r·2 sin(ϑ/2)
    for the rotation by ϑ about r, zero only at ϑ = 0, first-order exact (r ϑ for small ϑ).
    At ϑ = π it is 2 r (either sign): nonzero, so IK turns towards the target from there too."""
    m = [[jnp.asarray(A.dot(R_t[r], R[c])) for c in range(3)] for r in range(3)]  # R_t Rᵀ
    tr = m[0][0] + m[1][1] + m[2][2]
    big = [tr, m[0][0], m[1][1], m[2][2]]  # the largest picks the well-conditioned formula
    skew = (m[2][1] - m[1][2], m[0][2] - m[2][0], m[1][0] - m[0][1])
    sym = (m[0][1] + m[1][0], m[0][2] + m[2][0], m[1][2] + m[2][1])

    def candidate(k: int) -> list[jax.Array]:
        s = 2.0 * jnp.sqrt(jnp.maximum(1.0 + 2.0 * big[k] - tr, 1e-30))  # 4 × the chosen component
        if k == 0:
            return [s / 4, skew[0] / s, skew[1] / s, skew[2] / s]
        if k == 1:
            return [skew[0] / s, s / 4, sym[0] / s, sym[1] / s]
        if k == 2:
            return [skew[1] / s, sym[0] / s, s / 4, sym[2] / s]
        return [skew[2] / s, sym[1] / s, sym[2] / s, s / 4]

    best = jnp.argmax(jnp.stack(big))
    quats = [candidate(k) for k in range(4)]
    w, x, y, z = (
        jnp.select([best == k for k in range(3)], [quats[k][i] for k in range(3)], quats[3][i])
        for i in range(4)
    )
    sign = jnp.where(w < 0, -2.0, 2.0)
    return [sign * x, sign * y, sign * z]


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
    orientation: str = "paper",
) -> list[A.Scalar]:
    """Returns q (n scalars) after ``iters`` damped least-squares steps towards (R_t, p_t) (eq. 5–8).

    Each step is ``q += gain · dθ`` with ``dθ = Jᵀ(J Jᵀ + λ² I)⁻¹ e`` (λ = ``damping``, e the pose
    error of the tool frame, its orientation part ``orientation``: the closed loop's "paper" by
    default, see ``pose_error_rp``). For a redundant arm (n > 6) with ``q_posture`` given, ``dθ`` gets the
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
        J, e = jacobian_from_frames(robot, frames), pose_error_rp(R, p, R_t, p_t, orientation)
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
    a revolute joint i's axis z_i through o_i (see ``joint_axes``), [z_i; 0] for a prismatic one.
    """
    q = check_array(q, "q", (robot.n,))
    J = jacobian_from_frames(robot, link_frames(robot, q))
    return jnp.stack([jnp.stack([jnp.broadcast_to(jnp.asarray(v, q.dtype), ()) for v in row]) for row in J])


def pose_error(T: jax.Array, T_target: jax.Array, orientation: str = "quaternion") -> jax.Array:
    """Returns the (6,) error [p_target − p; orientation error] from pose T to T_target.

    For R_target Rᵀ a rotation by ϑ about r, the orientation part is, by ``orientation``:
    "quaternion" (default) r·2 sin(ϑ/2), zero only at ϑ = 0; "paper" ½ Σ n×n_t (Siciliano eq.
    3.85) r·sin ϑ, smooth but zero at ϑ = π as well (a tool turned half round reads as on
    target), the closed loop's form. Both are exact to first order.
    """
    _check_orientation(orientation)
    T = check_array(T, "T", (4, 4))
    T_target = check_array(T_target, "T_target", (4, 4))
    R, p = _split(T)
    R_t, p_t = _split(T_target)
    return jnp.stack(pose_error_rp(R, p, R_t, p_t, orientation))


def _check_orientation(orientation: str) -> None:
    if orientation not in ORIENTATION_ERRORS:
        raise ValueError(f"orientation must be one of {ORIENTATION_ERRORS}, got {orientation!r}")


def ik(
    robot: Robot,
    T_target: jax.Array,
    q_init: jax.Array,
    iters: int = 20,
    damping: float = 1e-3,
    gain: float = 1.0,
    q_posture: jax.Array | None = None,
    posture_gain: float = 0.0,
    orientation: str = "quaternion",
) -> tuple[jax.Array, jax.Array]:
    """Returns (q, residual_norm): damped least-squares IK from ``q_init`` towards ``T_target``.

    Eq. (5)–(8) with the pseudo-inverse damped: ``dθ = Jᵀ (J Jᵀ + λ² I)⁻¹ de``, ``θ += k dθ``,
    a fixed number of ``iters`` (a scan, so it is jit/vmap/grad friendly); ``damping`` is λ (in
    the units of the pose error), ``gain`` is k. For n > 6, ``q_posture`` and ``posture_gain``
    add the null-space posture term of ``ik_rp``. ``orientation`` is the orientation error
    (``pose_error``): "quaternion", zero only on target, or the closed loop's "paper", which
    does not see a tool turned 180° from the target. ``residual_norm`` is
    ‖pose_error(fk(q), T_target, orientation)‖.
    """
    _check_orientation(orientation)
    if not isinstance(iters, int) or iters < 1:
        raise ValueError(f"iters must be an integer >= 1, got {iters!r}")
    T_target = check_array(T_target, "T_target", (4, 4))
    q_init = check_array(q_init, "q_init", (robot.n,))
    if q_posture is not None:
        q_posture = check_array(q_posture, "q_posture", (robot.n,))
    R_t, p_t = _split(T_target)
    q = jnp.stack(ik_rp(robot, R_t, p_t, q_init, iters, damping, gain, q_posture, posture_gain, orientation))
    R, p = tool_frame(robot, link_frames(robot, q))
    return q, jnp.linalg.norm(jnp.stack(pose_error_rp(R, p, R_t, p_t, orientation)))
