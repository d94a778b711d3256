"""Time integrators of the plant, picked by name from ``INTEGRATORS`` (``Task.integrator``).

Each takes ``accel(q, qd, t) -> qdd`` (tuples of scalars, the joint torque held over the step),
the state (q, q̇) at time t, the step dt and ``qdd0 = accel(q, qd, t)`` (already computed by the
loop from kinematics it shares with the sensors), and returns (q, q̇) at t + dt.
"""

from __future__ import annotations

from collections.abc import Callable

Accel = Callable[[tuple, tuple, object], tuple]


def _axpy(a, x, y) -> tuple:
    """Returns a·x + y for tuples x, y."""
    return tuple(a * xi + yi for xi, yi in zip(x, y))


def semi_implicit_euler(accel: Accel, q: tuple, qd: tuple, t, dt: float, qdd0: tuple) -> tuple[tuple, tuple]:
    """Returns (q, q̇) after q̇ += dt q̈; q += dt q̇ (symplectic Euler: the new speed moves q)."""
    qd_new = _axpy(dt, qdd0, qd)
    return _axpy(dt, qd_new, q), qd_new


def rk4(accel: Accel, q: tuple, qd: tuple, t, dt: float, qdd0: tuple) -> tuple[tuple, tuple]:
    """Returns (q, q̇) after one classical Runge–Kutta step (the wall force re-evaluated per stage)."""
    k2v = _axpy(0.5 * dt, qdd0, qd)
    k2a = accel(_axpy(0.5 * dt, qd, q), k2v, t + 0.5 * dt)
    k3v = _axpy(0.5 * dt, k2a, qd)
    k3a = accel(_axpy(0.5 * dt, k2v, q), k3v, t + 0.5 * dt)
    k4v = _axpy(dt, k3a, qd)
    k4a = accel(_axpy(dt, k3v, q), k4v, t + dt)
    q_new = tuple(qi + dt / 6 * (a + 2 * b + 2 * c + d) for qi, a, b, c, d in zip(q, qd, k2v, k3v, k4v))
    qd_new = tuple(vi + dt / 6 * (a + 2 * b + 2 * c + d) for vi, a, b, c, d in zip(qd, qdd0, k2a, k3a, k4a))
    return q_new, qd_new


INTEGRATORS = {"euler": semi_implicit_euler, "rk4": rk4}
