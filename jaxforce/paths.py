"""Paths on the surface (``Task.path``): where the tool's reference slides after the approach.

A path starts at c0, the surface point nearest the task's start point (where the approach ramp
presses), and is traversed with a trapezoidal speed profile (``profile``): constant acceleration
``accel`` up to ``speed``, cruise, constant deceleration to rest at the end; a path too short to
reach ``speed`` is a triangle (peak speed √(accel·L)). The arc length s is measured along the
path as given (before projection); each reference point is then projected onto the surface
(``Surface._project``), so on a curved surface a path that is not in it (a chord of a sphere)
moves at the projected speed. Numbers are leaves; the number of waypoints sets shapes.

- ``Line(end)``: the segment c0 → end;
- ``Arc(center, axis, angle)``: c0 turned by up to ``angle`` (rad, right-handed about ``axis``)
  about the line through ``center`` along ``axis``: radius ρ = the distance of c0 from that line;
- ``Waypoints(points)``: the polyline c0 → points[0] → … → points[−1], one speed profile over its
  whole length (the corners are passed at speed: the reference turns, it does not stop).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax.numpy as jnp
import numpy as np

from jaxforce import _algebra as A
from jaxforce._checks import fail, is_concrete
from jaxforce.task import _check_number, _check_vector, _normalise, _pytree, _values

_ALLOWED_SPEED = "a finite number > 0 (m/s)"
_ALLOWED_ACCEL = "a finite number > 0 (m/s²)"


def _norm(v: A.Vec3) -> Any:
    x = A.dot(v, v)
    return math.sqrt(x) if isinstance(x, (int, float, np.floating)) else jnp.sqrt(x)


def _vec(p: Any) -> A.Vec3:
    return (p[0], p[1], p[2])


class Path:
    """Base of the paths: ``_prepare(c0)`` gives the geometry (tuples), ``_length`` and ``_point``."""

    speed: Any
    accel: Any

    def _check_profile(self) -> None:
        _normalise(self, ("speed", "accel"))
        _check_number("path.speed", self.speed, 0.0, True, _ALLOWED_SPEED)
        _check_number("path.accel", self.accel, 0.0, True, _ALLOWED_ACCEL)

    def _prepare(self, c0: A.Vec3) -> tuple:
        raise NotImplementedError

    def _length(self, geo: tuple) -> Any:
        raise NotImplementedError

    def _point(self, geo: tuple, s: Any) -> A.Vec3:
        raise NotImplementedError

    def sample(self, c0: Any, n: int = 33) -> np.ndarray:
        """Returns (n, 3) points of the path (before projection) evenly spaced in arc length, float64."""
        x = np.asarray(c0, dtype=float)
        geo = self._prepare((float(x[0]), float(x[1]), float(x[2])))
        length = float(self._length(geo))
        if not length > 0:  # a path of no length (refused by the Task's checks)
            return np.tile(x, (n, 1))
        return np.array([[float(x) for x in self._point(geo, length * i / (n - 1))] for i in range(n)])


@_pytree
@dataclasses.dataclass(frozen=True, eq=False)
class Line(Path):
    """The straight segment from c0 to ``end`` (m, base frame)."""

    end: Any = (0.6, 0.0, 0.0)  # (3,) m
    speed: Any = 0.1  # () cruise speed, m/s
    accel: Any = 1.0  # () acceleration and deceleration, m/s²

    def __post_init__(self) -> None:
        _check_vector("path.end", self.end, (3,), False, "3 finite numbers (m)")
        object.__setattr__(self, "end", np.asarray(_values(self.end), float))
        self._check_profile()

    def _prepare(self, c0: A.Vec3) -> tuple:
        d = A.vsub(_vec(self.end), c0)
        return c0, d, _norm(d)

    def _length(self, geo: tuple) -> Any:
        return geo[2]

    def _point(self, geo: tuple, s: Any) -> A.Vec3:
        c0, d, length = geo
        return A.vadd(c0, A.vscale(s / length, d))


@_pytree
@dataclasses.dataclass(frozen=True, eq=False)
class Arc(Path):
    """c0 turned about the line through ``center`` along ``axis`` by up to ``angle`` rad
    (right-handed about the axis; negative turns the other way): a circle of radius ρ, the
    distance of c0 from the line, arc length ρ|angle|."""

    center: Any = (0.8, -0.1501, 0.0)  # (3,) a point on the axis, m
    axis: Any = (0.0, 0.0, 1.0)  # (3,) axis direction (any length > 0; stored unit)
    angle: Any = math.pi  # () rad, nonzero
    speed: Any = 0.1
    accel: Any = 1.0

    def __post_init__(self) -> None:
        _check_vector("path.center", self.center, (3,), False, "3 finite numbers (m)")
        object.__setattr__(self, "center", np.asarray(_values(self.center), float))
        _check_vector("path.axis", self.axis, (3,), False, "3 finite numbers, not all 0")
        axis = np.asarray(_values(self.axis), float)
        if is_concrete(self.axis) and not np.linalg.norm(axis) > 0:
            fail("Task.path.axis", "3 finite numbers, not all 0", tuple(axis.tolist()))
        object.__setattr__(self, "axis", axis / np.linalg.norm(axis))
        _normalise(self, ("angle",))
        _check_number("path.angle", self.angle, None, False, "a finite nonzero number (rad)")
        if is_concrete(self.angle) and float(self.angle) == 0:
            fail("Task.path.angle", "a finite nonzero number (rad)", self.angle)
        self._check_profile()

    def _prepare(self, c0: A.Vec3) -> tuple:
        u = _vec(self.axis)
        rel = A.vsub(c0, _vec(self.center))
        along = A.vscale(A.dot(rel, u), u)
        e1 = A.vsub(rel, along)  # from the axis to c0, length ρ
        e2 = A.cross(u, e1)  # a quarter turn further
        rho = _norm(e1)
        sign = (
            jnp.sign(self.angle)
            if not isinstance(self.angle, (int, float))
            else math.copysign(1.0, self.angle)
        )
        return A.vadd(_vec(self.center), along), e1, A.vscale(sign, e2), rho

    def _length(self, geo: tuple) -> Any:
        return A.mul(geo[3], abs(self.angle))

    def _point(self, geo: tuple, s: Any) -> A.Vec3:
        foot, e1, e2, rho = geo
        phi = s / rho
        c, sn = (
            (math.cos(phi), math.sin(phi)) if isinstance(phi, (int, float)) else (jnp.cos(phi), jnp.sin(phi))
        )
        return A.vadd(foot, A.vadd(A.vscale(c, e1), A.vscale(sn, e2)))


@_pytree
@dataclasses.dataclass(frozen=True, eq=False)
class Waypoints(Path):
    """The polyline from c0 through ``points`` ((N, 3), m) in order, one trapezoidal profile over
    its whole length."""

    points: Any = ((0.6, 0.0, 0.0),)  # (N, 3) m
    speed: Any = 0.1
    accel: Any = 1.0

    def __post_init__(self) -> None:
        shape = np.shape(self.points) if is_concrete(self.points) else None
        if shape is None or len(shape) != 2 or shape[0] < 1 or shape[1] != 3:
            fail("Task.path.points", "an (N, 3) array of points, N >= 1 (m)", shape)
        _check_vector("path.points", self.points, shape, False, "an (N, 3) array of finite numbers (m)")
        pts = np.asarray(_values(self.points), float)
        if np.any(np.linalg.norm(np.diff(pts, axis=0), axis=1) < 1e-9):
            fail("Task.path.points", "points of which no two in a row are equal (m)", pts.tolist())
        object.__setattr__(self, "points", pts)
        self._check_profile()

    def _prepare(self, c0: A.Vec3) -> tuple:
        corners = [c0] + [_vec(self.points[i]) for i in range(np.shape(self.points)[0])]
        steps = [A.vsub(b, a) for a, b in zip(corners[:-1], corners[1:])]
        lengths = [_norm(d) for d in steps]
        starts = [0.0]
        for length in lengths[:-1]:
            starts.append(A.add(starts[-1], length))
        return c0, steps, lengths, starts

    def _length(self, geo: tuple) -> Any:
        _, _, lengths, starts = geo
        return A.add(starts[-1], lengths[-1])

    def _point(self, geo: tuple, s: Any) -> A.Vec3:
        # the sum of each segment's clipped share: exact piecewise linear, no selects
        p, steps, lengths, starts = geo
        for d, length, start in zip(steps, lengths, starts):
            share = jnp.clip((s - start) / length, 0.0, 1.0)
            p = A.vadd(p, A.vscale(share, d))
        return p


def profile(tau: Any, length: Any, speed: Any, accel: Any) -> Any:
    """Returns the arc length s(τ) (m) of the trapezoidal profile τ s after the path's start:
    0 before, ``length`` after its end. Peak speed v = min(speed, √(accel·length)), ramps of
    t_a = v/accel, duration T = length/v + t_a (``duration``)."""
    v, t_a, total = timing(length, speed, accel)
    tau = jnp.clip(tau, 0.0, total)
    rise = 0.5 * accel * tau * tau
    cruise = v * tau - 0.5 * v * t_a
    fall = length - 0.5 * accel * (total - tau) ** 2
    return jnp.where(tau < t_a, rise, jnp.where(tau < total - t_a, cruise, fall))


def timing(length: Any, speed: Any, accel: Any) -> tuple[Any, Any, Any]:
    """Returns (peak speed v, ramp time t_a, duration T) of the trapezoidal profile (triangle
    when the path is shorter than speed²/accel)."""
    v = jnp.minimum(speed, jnp.sqrt(accel * length))
    t_a = v / accel
    return v, t_a, length / v + t_a
