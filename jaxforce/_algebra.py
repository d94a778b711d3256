"""Scalar 3-vector, 3x3 and small-matrix algebra on tuples of arrays.

Everything in the physics is written on tuples of scalars (structure-of-arrays style) instead of
small ``jnp`` matrices: under ``jax.vmap`` each scalar becomes one array over the batch and every
operation is elementwise, which XLA fuses into a few loops. Batched 3x3 matmuls and 6x6 LAPACK
calls vectorise badly on CPU; this is several times faster.

Python numbers are treated as compile-time constants: ``mul(0.0, x)`` is ``0.0``,
``mul(1.0, x)`` is ``x`` and ``mul(-1.0, x)`` is ``-x``, so the base frame, joint placements made
of quarter turns, axes along a frame axis and zero velocities cost nothing.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from functools import reduce
from typing import Any, cast

import jax
import jax.numpy as jnp
import numpy as np

from jaxforce import _trig
from jaxforce._barrier import cut, share, sharing

Scalar = Any  # a jax/numpy scalar or a Python number (a constant)
Vec3 = tuple[Scalar, Scalar, Scalar]
Mat3 = tuple[Vec3, Vec3, Vec3]  # rows


def entry(table: Any, *index: int) -> Scalar:
    """Returns ``table[index]``; a concrete table gives a Python number, so that it folds.

    A robot table that holds values at trace time (NumPy, as in a ``Task``'s controller model)
    becomes weakly typed constants in the dtype of the computation: zeros and ones fold away
    (an identity base and tool, zero products of inertia, massless links). Traced tables (a
    vmapped plant) are indexed as they are.
    """
    if isinstance(table, jax.core.Tracer):
        return table[index]
    return snap(float(np.asarray(table)[index]))


def snap(x: float) -> float:
    """Returns x rounded to 0 or ±1 when within 1e-12 of it (cos(π/2) is 6e-17 in floating point)."""
    for c in (0.0, 1.0, -1.0):
        if abs(x - c) < 1e-12:
            return c
    return x


def cos_sin(angle: Scalar) -> tuple[Scalar, Scalar]:
    """Returns (cos, sin) of an angle: Python numbers (snapped) for a constant, arrays otherwise.

    In the forward programs (``_barrier.sharing``) the pair comes from one argument reduction in
    vectorised arithmetic (``_trig.cos_sin``), cut like the other shared values; elsewhere (the
    derivative programs, plain calls) from XLA's ``cos`` and ``sin``. The derivative programs do
    not cut the pair, and XLA copies whatever computes it into every fusion that uses it: one
    instruction per copy for XLA's functions, some forty for the polynomials, which made the
    vmapped JVP's program half as large again and its compile seconds longer.
    """
    if isinstance(angle, (int, float)):
        return snap(math.cos(angle)), snap(math.sin(angle))
    if sharing():
        return share(_trig.cos_sin(jnp.asarray(angle)))
    return jnp.cos(angle), jnp.sin(angle)


def _is(x: Scalar, c: float) -> bool:
    return isinstance(x, (int, float)) and x == c


def _strong_scalar(x: Scalar) -> Any:
    # The dtype of a traced, strongly typed scalar (the physics' working values), else None.
    if isinstance(x, jax.core.Tracer):
        aval: Any = x.aval  # a ShapedArray for a traced array
        if aval.shape == () and not getattr(aval, "weak_type", False):
            return aval.dtype
    return None


def _binary(prim: Any, fallback: Any, a: Scalar, b: Scalar) -> Scalar:
    # The lax primitive itself for the common case (two traced scalars of one dtype, or one and
    # a Python constant): a jnp operator adds a promotion layer and a nested jit per call, and
    # the physics makes thousands of calls, so tracing (and with it every derivative transform)
    # is several times faster this way. The result is the same operation in the same dtype;
    # anything else (weak types, mixed dtypes, arrays) goes through the jnp operator.
    da, db = _strong_scalar(a), _strong_scalar(b)
    if da is not None and db is not None and da == db:
        return prim(a, b)
    if da is not None and db is None and isinstance(b, (int, float)):
        return prim(a, np.asarray(b, da))
    if db is not None and da is None and isinstance(a, (int, float)):
        return prim(np.asarray(a, db), b)
    return fallback(a, b)


def add(a: Scalar, b: Scalar) -> Scalar:
    """Returns a + b, folding Python zeros."""
    if _is(a, 0.0):
        return b
    if _is(b, 0.0):
        return a
    return _binary(jax.lax.add, operator.add, a, b)


def sub(a: Scalar, b: Scalar) -> Scalar:
    """Returns a - b, folding Python zeros."""
    if _is(b, 0.0):
        return a
    if _is(a, 0.0):
        return -b
    return _binary(jax.lax.sub, operator.sub, a, b)


def neg(a: Scalar) -> Scalar:
    """Returns -a (a Python number stays one)."""
    return -a


def mul(a: Scalar, b: Scalar) -> Scalar:
    """Returns a * b, folding Python zeros and ±1 (a product by -1 is the exact negation)."""
    if _is(a, 0.0) or _is(b, 0.0):
        return 0.0
    if _is(a, 1.0):
        return b
    if _is(b, 1.0):
        return a
    if _is(a, -1.0):
        return neg(b)
    if _is(b, -1.0):
        return neg(a)
    return _binary(jax.lax.mul, operator.mul, a, b)


def dot(u: Sequence[Scalar], v: Sequence[Scalar]) -> Scalar:
    """Returns the inner product of two equal-length tuples."""
    return reduce(add, (mul(a, b) for a, b in zip(u, v)), 0.0)


def vadd(u: Vec3, v: Vec3) -> Vec3:
    """Returns u + v."""
    return tuple(add(a, b) for a, b in zip(u, v))


def vsub(u: Vec3, v: Vec3) -> Vec3:
    """Returns u - v."""
    return tuple(sub(a, b) for a, b in zip(u, v))


def vscale(s: Scalar, v: Vec3) -> Vec3:
    """Returns s * v."""
    return tuple(mul(s, a) for a in v)


def cross(u: Vec3, v: Vec3) -> Vec3:
    """Returns the cross product u x v."""
    return (
        sub(mul(u[1], v[2]), mul(u[2], v[1])),
        sub(mul(u[2], v[0]), mul(u[0], v[2])),
        sub(mul(u[0], v[1]), mul(u[1], v[0])),
    )


def matvec(R: Mat3, v: Vec3) -> Vec3:
    """Returns R v."""
    return tuple(dot(row, v) for row in R)


def matTvec(R: Mat3, v: Vec3) -> Vec3:
    """Returns R^T v."""
    return tuple(dot(col, v) for col in zip(*R))


def matmul(A: Mat3, B: Mat3) -> Mat3:
    """Returns A B."""
    cols = tuple(zip(*B))
    return cast(Mat3, tuple(tuple(dot(row, col) for col in cols) for row in A))


def column(R: Mat3, j: int) -> Vec3:
    """Returns column j of R."""
    return (R[0][j], R[1][j], R[2][j])


def cholesky_solve(A: Sequence[Sequence[Scalar]], b: Sequence[Scalar]) -> list[Scalar]:
    """Returns x with A x = b for symmetric positive definite A (unrolled Cholesky, lower part used).

    Non-positive pivots give NaN (sqrt of a negative), which the closed loop reports as a failed run.
    """
    n = len(b)
    L: list[list[Scalar]] = [[0.0] * n for _ in range(n)]
    inv_diag: list[Scalar] = [0.0] * n
    for j in range(n):
        s = sub(A[j][j], dot(L[j][:j], L[j][:j]))
        L[j][j] = jnp.sqrt(s)
        inv_diag[j] = 1.0 / L[j][j]
        for i in range(j + 1, n):
            L[i][j] = mul(sub(A[i][j], dot(L[i][:j], L[j][:j])), inv_diag[j])
        col = share(cut([L[i][j] for i in range(j, n)] + [inv_diag[j]]))
        for i in range(j, n):
            L[i][j] = col[i - j]
        inv_diag[j] = col[-1]
    y: list[Scalar] = [0.0] * n
    for i in range(n):
        y[i] = share(cut(mul(sub(b[i], dot(L[i][:i], y[:i])), inv_diag[i])))
    x: list[Scalar] = [0.0] * n
    for i in reversed(range(n)):
        x[i] = share(cut(mul(sub(y[i], dot([L[k][i] for k in range(i + 1, n)], x[i + 1 :])), inv_diag[i])))
    return x
