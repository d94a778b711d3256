"""Contact geometry and friction: the surfaces a tool presses on (``Task.surface``) and ``Friction``.

A surface is a signed distance ``sd(p)`` (m), > 0 outside the part (where the tool starts), so
that ``depth = −sd`` > 0 in contact, with the contact normal ``n(p) = −∇sd`` (unit, pointing into
the part, like the wall's normal). Each shape has closed forms for ``sd``, ``n`` and the nearest
surface point; ``SignedDistance`` takes any JAX function (its normal by ``jax.grad``, its nearest
point by a few projection steps ``p ← p − sd ∇sd / |∇sd|²``). The type of a surface, ``inside``
and ``fn`` are static (they pick the loop's code at trace time, MJX-style); its numbers are
leaves. Inside the loop everything works on tuples of scalars (``_algebra``): ``_contact(p)``
gives (sd, n) at a point, ``_project(p)`` the nearest surface point and the normal there.

``Friction``: regularised Coulomb µ f_n tanh(|v_t|/v_s) plus viscous·|v_t| against the tool's
tangential velocity v_t, applied to the plant as part of the tool wrench (``loop``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxforce import _algebra as A
from jaxforce._checks import fail, is_concrete
from jaxforce.task import _check_number, _check_vector, _normalise, _pytree, _values, static

PROJECTION_STEPS = 4  # SignedDistance: projection steps to the nearest surface point


def _sqrt(x: Any) -> Any:
    # NumPy on concrete floats (construction-time checks in float64), jax.numpy on traced values
    if isinstance(x, (int, float)):
        return math.sqrt(x)
    return np.sqrt(x) if isinstance(x, np.floating) else jnp.sqrt(x)


def _vec(p: Any) -> A.Vec3:
    """Returns p (a (3,) array or 3 scalars) as a tuple of 3 scalars."""
    return (p[0], p[1], p[2])


def _stacked(v: Any) -> jax.Array:
    dtype = jnp.result_type(*[jnp.asarray(x) for x in v])
    return jnp.stack([jnp.asarray(x, dtype) for x in v])


def _unit_vector(name: str, v: Any, normalise: bool) -> Any:
    """Checks a (3,) direction: finite, nonzero; returns it normalised (``normalise``) or requires
    unit length (within 1e-6)."""
    allowed = "3 finite numbers, not all 0" if normalise else "3 finite numbers of unit length"
    _check_vector(name, v, (3,), False, allowed)
    if not is_concrete(v):
        return v
    x = np.asarray(_values(v), dtype=float)
    norm = float(np.linalg.norm(x))
    if normalise:
        if not norm > 0:
            fail(f"Task.{name}", allowed, tuple(x.tolist()))
        return x / norm
    if not abs(norm - 1.0) <= 1e-6:
        fail(f"Task.{name}", allowed, tuple(x.tolist()))
    return x


class Surface:
    """Base of the contact geometries: public methods on (3,) points, the loop's on tuples."""

    def _contact(self, p: A.Vec3) -> tuple[Any, A.Vec3]:  # (sd, n) at p
        raise NotImplementedError

    def _project(self, p: A.Vec3) -> tuple[A.Vec3, A.Vec3]:
        """Returns (nearest surface point, its normal) for a point p: p + sd(p) n(p) for the
        closed forms (exact: the normal at p is the normal at its nearest point)."""
        sd, n = self._contact(p)
        return A.vadd(p, A.vscale(sd, n)), n

    def signed_distance(self, p: Any) -> jax.Array:
        """Returns sd(p) (m): > 0 outside the part, < 0 inside (depth = −sd)."""
        return jnp.asarray(self._contact(_vec(jnp.asarray(p)))[0])

    def normal(self, p: Any) -> jax.Array:
        """Returns the (3,) unit contact normal n(p) = −∇sd (pointing into the part)."""
        return _stacked(self._contact(_vec(jnp.asarray(p)))[1])

    def nearest(self, p: Any) -> jax.Array:
        """Returns the (3,) surface point nearest to p (m)."""
        return _stacked(self._project(_vec(jnp.asarray(p)))[0])


def _radial(d: A.Vec3, inside: bool) -> tuple[Any, A.Vec3, Any]:
    """Returns (|d|, n, sign) for an outward radial vector d: n = −d/|d| outside, +d/|d| inside."""
    r = _sqrt(A.dot(d, d))
    u = A.vscale(1.0 / r, d)
    return r, (u if inside else A.vscale(-1.0, u)), (-1.0 if inside else 1.0)


@_pytree
@dataclasses.dataclass(frozen=True, eq=False)
class Plane(Surface):
    """The plane n·p = offset, n its unit normal pointing into the part: the ``Wall``'s geometry.

    Given as ``Task(surface=Plane(n, o))`` it is ``Task(wall_normal=n, x_wall=o)``: the task keeps
    it in its ``Wall`` (``task.surface`` is None, ``task.geometry`` gives the plane back)."""

    normal: Any = (1.0, 0.0, 0.0)  # (3,) unit normal into the part
    offset: Any = 0.6  # () n·p of the plane's points, m

    def __post_init__(self) -> None:
        object.__setattr__(self, "normal", _unit_vector("surface.normal", self.normal, False))
        _normalise(self, ("offset",))
        _check_number("surface.offset", self.offset, None, False, "a finite number (m)")

    def _contact(self, p: A.Vec3) -> tuple[Any, A.Vec3]:
        n = _vec(self.normal)
        return A.sub(self.offset, A.dot(n, p)), n


@_pytree
@dataclasses.dataclass(frozen=True, eq=False)
class Sphere(Surface):
    """A ball of ``radius`` about ``center``; ``inside=True``: the hollow (a bowl), whose inside
    is where the tool is."""

    center: Any = (0.8, -0.1501, 0.0)  # (3,) m
    radius: Any = 0.2  # () m
    inside: bool = static(False)

    def __post_init__(self) -> None:
        _check_vector("surface.center", self.center, (3,), False, "3 finite numbers (m)")
        object.__setattr__(self, "center", np.asarray(_values(self.center), float))
        _normalise(self, ("radius",))
        _check_number("surface.radius", self.radius, 0.0, True, "a finite number > 0 (m)")
        _check_inside(self.inside)

    def _contact(self, p: A.Vec3) -> tuple[Any, A.Vec3]:
        r, n, sign = _radial(A.vsub(p, _vec(self.center)), self.inside)
        return A.mul(sign, A.sub(r, self.radius)), n


@_pytree
@dataclasses.dataclass(frozen=True, eq=False)
class Cylinder(Surface):
    """An infinite circular cylinder of ``radius`` about the line through ``point`` along ``axis``
    (normalised at construction); ``inside=True``: a bore."""

    point: Any = (0.8, -0.1501, 0.0)  # (3,) a point on the axis, m
    axis: Any = (0.0, 0.0, 1.0)  # (3,) axis direction (any length > 0; stored unit)
    radius: Any = 0.2  # () m
    inside: bool = static(False)

    def __post_init__(self) -> None:
        _check_vector("surface.point", self.point, (3,), False, "3 finite numbers (m)")
        object.__setattr__(self, "point", np.asarray(_values(self.point), float))
        object.__setattr__(self, "axis", _unit_vector("surface.axis", self.axis, True))
        _normalise(self, ("radius",))
        _check_number("surface.radius", self.radius, 0.0, True, "a finite number > 0 (m)")
        _check_inside(self.inside)

    def _contact(self, p: A.Vec3) -> tuple[Any, A.Vec3]:
        u = _vec(self.axis)
        rel = A.vsub(p, _vec(self.point))
        d = A.vsub(rel, A.vscale(A.dot(rel, u), u))
        r, n, sign = _radial(d, self.inside)
        return A.mul(sign, A.sub(r, self.radius)), n


@_pytree
@dataclasses.dataclass(frozen=True, eq=False)
class SignedDistance(Surface):
    """Any part given by a JAX function ``fn(p) -> ()`` of a (3,) point: its signed distance, > 0
    outside the part (m). The normal is −∇fn/|∇fn| (``jax.grad``); the nearest point takes
    ``PROJECTION_STEPS`` steps p ← p − fn(p) ∇fn/|∇fn|² from the point (exact in one step for an
    exact distance to a plane, sphere or cylinder; a distance that is not exact, |∇fn| ≠ 1,
    converges like Newton's method). ``fn`` is static: a new function compiles anew."""

    fn: Callable = static(None)

    def __post_init__(self) -> None:
        if not callable(self.fn):
            fail(
                "Task.surface.fn", "a JAX function of a (3,) point returning a scalar", type(self.fn).__name__
            )
        allowed = "a JAX function of a (3,) point returning a floating scalar (shape ())"
        try:
            out = jax.eval_shape(self.fn, jax.ShapeDtypeStruct((3,), jnp.float32))
        except Exception as e:  # the user's function does not trace on a (3,) point
            fail("Task.surface.fn", allowed, repr(e)[:200])
        shape = getattr(out, "shape", None)
        if shape != () or not jnp.issubdtype(getattr(out, "dtype", np.int32), jnp.floating):
            fail("Task.surface.fn", allowed, f"{getattr(out, 'dtype', type(out).__name__)}{shape}")

    def _value_and_grad(self, p: A.Vec3) -> tuple[Any, A.Vec3]:
        sd, g = jax.value_and_grad(self.fn)(_stacked(p))
        return sd, (g[0], g[1], g[2])

    def _contact(self, p: A.Vec3) -> tuple[Any, A.Vec3]:
        sd, g = self._value_and_grad(p)
        return sd, A.vscale(-1.0 / jnp.sqrt(A.dot(g, g)), g)

    def _project(self, p: A.Vec3) -> tuple[A.Vec3, A.Vec3]:
        for _ in range(PROJECTION_STEPS):
            sd, g = self._value_and_grad(p)
            p = A.vsub(p, A.vscale(sd / A.dot(g, g), g))
        return p, self._contact(p)[1]


def _check_inside(inside: Any) -> None:
    if not isinstance(inside, (bool, np.bool_)):
        fail("Task.surface.inside", "True or False", inside)


def tangent_plane(surface: Surface, start: Any) -> tuple[np.ndarray, float, float]:
    """Returns (n0, n0·c0, sd(start)) in float64 NumPy: the normal at the start's nearest surface
    point c0 and the offset of the tangent plane there (a Task's ``Wall`` on a curved surface)."""
    x = np.asarray(start, dtype=float)
    p: A.Vec3 = (x[0], x[1], x[2])  # NumPy float64: a degenerate point gives NaN, not an exception
    if isinstance(surface, SignedDistance):
        p = (jnp.asarray(p[0]), jnp.asarray(p[1]), jnp.asarray(p[2]))
    try:
        (c_t, n_t), sd_t = surface._project(p), surface._contact(p)[0]
    except ZeroDivisionError:  # a point on a sphere's centre or a cylinder's axis: no nearest point
        return np.full(3, np.nan), math.nan, math.nan
    c, n, sd = np.asarray(c_t, float), np.asarray(n_t, float), float(sd_t)
    n = n / np.linalg.norm(n)
    return n, float(n @ c), sd


@_pytree
@dataclasses.dataclass(frozen=True, eq=False)
class Friction:
    """Regularised Coulomb and viscous friction on the tool's tangential velocity v_t:
    F = −(µ f_n tanh(|v_t|/v_s)/|v_t| + viscous) v_t while in contact (depth > 0).

    tanh makes the Coulomb force smooth (differentiable) and proportional to |v_t| below v_s:
    there is no true stick, a tangential load creeps at |v_t| ≈ v_s·F/(µ f_n) (docs/model.md)."""

    mu: Any = 0.3  # () Coulomb coefficient µ, >= 0
    v_s: Any = 1e-3  # () regularisation speed, m/s, > 0
    viscous: Any = 0.0  # () viscous coefficient, N s/m, >= 0

    def __post_init__(self) -> None:
        _normalise(self, ("mu", "v_s", "viscous"))
        self._check()

    def _check(self, traced: bool = False) -> None:
        _check_number("friction.mu", self.mu, 0.0, False, "a finite number >= 0", traced)
        _check_number("friction.v_s", self.v_s, 0.0, True, "a finite number > 0 (m/s)", traced)
        _check_number("friction.viscous", self.viscous, 0.0, False, "a finite number >= 0 (N s/m)", traced)
