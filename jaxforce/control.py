"""Controller and environment laws of one control step: the paper's outer and inner loops.

Force reference through ``Gr(s) = 1/(c s + 1)`` (eq. 17, 24), linear spring wall (eq. 18),
impedance filter ``m Δẍ + b Δẋ + k Δx = f_r − f`` (eq. 16) discretised by exact zero-order hold,
and the computed-torque joint acceleration of eq. (13)–(15). All functions are for one particle
and one time step; the closed loop in ``loop`` composes them. x is the tool's coordinate along
the wall normal (``task``).
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp

FEEDFORWARDS = ("velocity", "full", "none")


def impedance_zoh(params: jax.Array, dt: float) -> tuple[jax.Array, jax.Array]:
    """Returns (Φ (2, 2), Γ (2,)): the exact ZOH discretisation of the impedance filter (eq. 16).

    State [Δx, Δẋ], input e = f_r − f held over a step: ``s⁺ = Φ s + Γ e``. Exact for any positive
    (m, b, k) — unlike explicit Euler, which goes unstable once b·dt/m > 2 inside the PSO bounds.
    Computed once per simulation, so its cost (a 3x3 matrix exponential) is off the hot path.
    """
    m, b, k = params[0], params[1], params[2]
    zero = jnp.zeros_like(m)
    aug = (
        jnp.stack(
            [
                jnp.stack([zero, jnp.ones_like(m), zero]),
                jnp.stack([-k / m, -b / m, 1.0 / m]),
                jnp.stack([zero, zero, zero]),
            ]
        )
        * dt
    )
    E = jax.scipy.linalg.expm(aug)
    return E[:2, :2], E[:2, 2]


def reference_gain(dt: float, time_constant: jax.Array) -> jax.Array:
    """Returns β = 1 − exp(−dt/c), the exact one-step gain of Gr(s) = 1/(c s + 1) (eq. 17)."""
    return 1.0 - jnp.exp(-dt / time_constant)


def contact_force(
    x: jax.Array, xd: jax.Array, k_env: jax.Array, b_env: jax.Array, x_wall: jax.Array
) -> jax.Array:
    """Returns the wall's normal force on the tool (N, ≥ 0), eq. (18) made unilateral.

    ``f = max(0, k_env (x − x_wall) + b_env ẋ)`` while x > x_wall, else 0: the wall pushes, never
    pulls. x is the coordinate along the wall normal n; the force acts along −n on the tool and
    the tool exerts +f n on the wall.
    """
    return jnp.where(x > x_wall, jnp.maximum(0.0, k_env * (x - x_wall) + b_env * xd), 0.0)


def ramp(t: jax.Array, x_start: jax.Array, slope: jax.Array, x_goal: jax.Array) -> jax.Array:
    """Returns the approach reference x_r(t) = min(x_start + slope·t, x_goal) (m)."""
    return jnp.minimum(x_start + slope * t, x_goal)


def joint_acceleration_ref(
    q: Sequence,
    qd: Sequence,
    q_des: Sequence,
    qd_des: Sequence,
    qdd_des: Sequence,
    K1: jax.Array,
    K2: jax.Array,
    feedforward: str,
) -> list:
    """Returns q̈_r of the computed-torque law (eq. 13–15), per joint.

    "velocity": K2 (q̇_d − q̇) + K1 (q_d − q); "full": adds q̈_d; "none": K1 (q_d − q) − K2 q̇.
    """
    out = []
    for i in range(len(q)):
        e = q_des[i] - q[i]
        if feedforward == "none":
            out.append(K1[i] * e - K2[i] * qd[i])
        else:
            a = K1[i] * e + K2[i] * (qd_des[i] - qd[i])
            out.append(a + qdd_des[i] if feedforward == "full" else a)
    return out


def low_pass(alpha: jax.Array, u: jax.Array, y_prev: jax.Array) -> jax.Array:
    """Returns y = α u + (1 − α) y⁻: the force/torque sensor's exponential smoothing, as
    ros2_control's admittance_controller applies it (control_toolbox ``exponentialSmoothing``
    with ``ft_sensor.filter_coefficient`` α; α = 1 passes u, α → 0 holds the last value)."""
    return alpha * u + (1.0 - alpha) * y_prev


def force_pi(
    err: jax.Array, integral: jax.Array, k_p: jax.Array, k_i: jax.Array, limit: jax.Array, dt: float
) -> tuple[jax.Array, jax.Array]:
    """Returns (u, I⁺): the PI's output u = k_p e + I⁺ and its integral contribution
    I⁺ = clip(I + k_i e dt, −limit, limit) (N), e the force error of this step.

    Anti-windup by clamping the contribution itself: at the clamp the integral stops growing, and
    it unwinds as soon as the error changes sign (no stored excess to work off)."""
    new = jnp.clip(integral + k_i * err * dt, -limit, limit)
    return k_p * err + new, new
