"""Kinematics of a DH arm: forward kinematics, geometric Jacobian, pose error, damped IK.

Paper eq. (1)–(4) (forward kinematics as a product of joint and link transforms) and eq. (5)–(8)
(the Jacobian inverse technique, here as damped least squares). The work is done on rotation +
translation tuples (see ``_algebra``); the public functions return ordinary arrays for one
configuration — batch them with ``jax.vmap``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxforce import _algebra as A
from jaxforce._checks import check_array
from jaxforce.robot import Robot

Frame = tuple[A.Mat3, A.Vec3]  # (rotation rows, origin) of one link frame in the base frame


def link_frames(robot: Robot, q: jax.Array) -> list[Frame]:
    """Returns the 7 frames 0..6 (base, then links 1..6) as (R, p) tuples in the base frame.

    Frame i is ``T_i = A_1 ... A_i`` with ``A_i = Rz(θ_i) Tz(d_i) Tx(a_i) Rx(α_i)`` (eq. 4).
    """
    identity = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    frames: list[Frame] = [(identity, (0.0, 0.0, robot.base_height))]
    for i in range(6):
        ct, st = jnp.cos(q[i]), jnp.sin(q[i])
        ca, sa = jnp.cos(robot.alpha[i]), jnp.sin(robot.alpha[i])
        Ri = ((ct, -st * ca, st * sa), (st, ct * ca, -ct * sa), (0.0, sa, ca))
        pi = (robot.a[i] * ct, robot.a[i] * st, robot.d[i])
        R, p = frames[-1]
        frames.append((A.matmul(R, Ri), A.vadd(p, A.matvec(R, pi))))
    return frames


def tool_frame(robot: Robot, frames: list[Frame]) -> Frame:
    """Returns the tool frame (frame 6; the PUMA's tool transform is the identity)."""
    return frames[6]


def jacobian_from_frames(robot: Robot, frames: list[Frame]) -> list[list[A.Scalar]]:
    """Returns the 6x6 geometric Jacobian [v; ω] of the frame-6 origin as nested rows."""
    p_tool = frames[6][1]
    cols = []
    for i in range(6):
        R, p = frames[i]
        z = A.column(R, 2)
        cols.append(A.cross(z, A.vsub(p_tool, p)) + z)
    return [[cols[j][r] for j in range(6)] for r in range(6)]


def pose_error_rp(R: A.Mat3, p: A.Vec3, R_t: A.Mat3, p_t: A.Vec3) -> list[A.Scalar]:
    """Returns [p_t − p; ½ Σ_c col_c(R) × col_c(R_t)] (Siciliano eq. 3.85: r sin ϑ of R_t Rᵀ)."""
    e_o = (0.0, 0.0, 0.0)
    for c in range(3):
        e_o = A.vadd(e_o, A.cross(A.column(R, c), A.column(R_t, c)))
    return list(A.vsub(p_t, p)) + [A.mul(0.5, e) for e in e_o]


def dls_step(J: list[list[A.Scalar]], e: list[A.Scalar], damping: A.Scalar) -> list[A.Scalar]:
    """Returns dθ = Jᵀ (J Jᵀ + λ² I)⁻¹ e, the damped pseudo-inverse step of eq. (7)."""
    lam2 = damping * damping
    JJt = [[A.dot(J[r], J[c]) for c in range(6)] for r in range(6)]
    for r in range(6):
        JJt[r][r] = JJt[r][r] + lam2
    y = A.cholesky_solve(JJt, e)
    return [A.dot([J[r][j] for r in range(6)], y) for j in range(6)]


def ik_rp(robot: Robot, R_t: A.Mat3, p_t: A.Vec3, q_init, iters: int,
          damping: A.Scalar, gain: A.Scalar, q_posture=None, posture_gain=0.0) -> list[A.Scalar]:
    """Returns q (6 scalars) after ``iters`` damped least-squares steps towards (R_t, p_t) (eq. 5–8)."""

    def body(q):
        frames = link_frames(robot, q)
        R, p = frames[6]
        dq = dls_step(jacobian_from_frames(robot, frames), pose_error_rp(R, p, R_t, p_t), damping)
        return [qi + gain * dqi for qi, dqi in zip(q, dq)]

    if iters <= 4:
        # Unrolled: inside the closed-loop scan it fuses with the rest of the step. Scalars stay
        # separate (no stacking) so that XLA does not recompute shared terms per output element.
        q = [q_init[i] for i in range(6)]
        for _ in range(iters):
            q = body(q)
        return q
    q, _ = jax.lax.scan(lambda q, _: (tuple(body(q)), None), tuple(q_init[i] for i in range(6)),
                        None, length=iters)
    return list(q)


def _to_matrix(R: A.Mat3, p: A.Vec3, like: jax.Array) -> jax.Array:
    rows = [list(R[r]) + [p[r]] for r in range(3)] + [[0.0, 0.0, 0.0, 1.0]]
    return jnp.stack([jnp.stack([jnp.asarray(v, like.dtype) for v in row]) for row in rows])


def _split(T: jax.Array) -> tuple[A.Mat3, A.Vec3]:
    return tuple(tuple(T[r, c] for c in range(3)) for r in range(3)), tuple(T[r, 3] for r in range(3))


def fk(robot: Robot, q: jax.Array) -> jax.Array:
    """Returns the (4, 4) pose of the tool point (frame 6) in the base frame (eq. 1)."""
    q = check_array(q, "q", (6,))
    R, p = link_frames(robot, q)[6]
    return _to_matrix(R, p, q)


def fk_links(robot: Robot, q: jax.Array) -> jax.Array:
    """Returns the (6, 4, 4) poses of link frames 1..6 in the base frame (eq. 4 products)."""
    q = check_array(q, "q", (6,))
    return jnp.stack([_to_matrix(R, p, q) for R, p in link_frames(robot, q)[1:]])


def jacobian(robot: Robot, q: jax.Array) -> jax.Array:
    """Returns the (6, 6) geometric Jacobian of the tool point, rows [v; ω], base frame (eq. 5).

    Same convention as Robotics Toolbox's ``jacob0``: column i is [z_{i−1} × (p_6 − p_{i−1}); z_{i−1}].
    """
    q = check_array(q, "q", (6,))
    J = jacobian_from_frames(robot, link_frames(robot, q))
    return jnp.stack([jnp.stack([jnp.asarray(v, q.dtype) for v in row]) for row in J])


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


def ik(robot: Robot, T_target: jax.Array, q_init: jax.Array, iters: int = 20,
       damping: float = 1e-3, gain: float = 1.0) -> tuple[jax.Array, jax.Array]:
    """Returns (q, residual_norm): damped least-squares IK from ``q_init`` towards ``T_target``.

    Eq. (5)–(8) with the pseudo-inverse damped: ``dθ = Jᵀ (J Jᵀ + λ² I)⁻¹ de``, ``θ += k dθ``,
    a fixed number of ``iters`` (a scan, so it is jit/vmap/grad friendly); ``damping`` is λ (in
    the units of the pose error), ``gain`` is k. ``residual_norm`` is ‖pose_error(fk(q), T_target)‖.
    """
    if not isinstance(iters, int) or iters < 1:
        raise ValueError(f"iters must be an integer >= 1, got {iters!r}")
    T_target = check_array(T_target, "T_target", (4, 4))
    q_init = check_array(q_init, "q_init", (6,))
    R_t, p_t = _split(T_target)
    q = jnp.stack(ik_rp(robot, R_t, p_t, q_init, iters, damping, gain))
    R, p = link_frames(robot, q)[6]
    return q, jnp.linalg.norm(jnp.stack(pose_error_rp(R, p, R_t, p_t)))
