"""Fusion cuts for the scalar (structure-of-arrays) physics, so that its derivatives compile fast.

XLA CPU's default (MLIR) fusion emitters take time that grows much faster than linearly with the
size of a fusion (the emitter's inliner rescans a function's calls for every call it inlines),
and the scalar programs of ``_algebra`` fuse into very large ones: every cheap elementwise
producer with several users is duplicated into each consumer fusion, so one closed-loop step
becomes a handful of fusions of ~8,000 scalar ops, and its JVP / VJP far larger ones.

``lax.optimization_barrier`` does not help on CPU: the CPU pipeline removes barriers
(``OptimizationBarrierExpander``) before fusion. What XLA's fusion does respect is that an
*expensive* op with several users is never duplicated, so it ends a fusion. ``cut`` divides
every traced scalar by a run-time 1.0 that the compiler cannot see through (``opaque_one``):
exact in IEEE arithmetic (x / 1 == x for every x, ±0, ±inf and NaN included), one division per
value, and it carries over to the derivative programs by itself — the tangent of x / 1 is
t / 1 and its transpose ct / 1, so the JVP and the VJP are cut at the same places.

Usage: a stage marks its cut points with ``cut(values)``; the caller enables them for the
code it traces with ``with cuts(opaque_one(k, dtype)):`` (k any traced scalar that the
compiler cannot constant-fold, e.g. the step index of the scan). Outside a ``cuts`` block
``cut`` is the identity, so the public kinematics / dynamics functions are unchanged.

The forward programs need the opposite of the derivatives' many cuts: few, large fusions, but
without recomputing expensive shared values. ``share`` marks those (the joints' cosines and
sines, the torques and accelerations, the Cholesky factors and substitutions of the linear
solves, the CRBA's composite inertias) and cuts them only in a ``cuts(one, everywhere=False)``
block, which leaves ``cut`` off. They are for XLA's default fusion, which copies producers into
their users; under its multi-output fusion (``jaxforce.fusion.MULTI_OUTPUT_FUSION``, set by the
command line, and by ``jaxforce.fusion``'s helper for the swarm's programs) no value is copied,
the shares cost a division each and change little, and the recomputation they cannot reach (the
Newton–Euler recursions') goes too.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator
from typing import Any, TypeVar

import jax
import jax.numpy as jnp

T = TypeVar("T")

_STATE = threading.local()  # per-thread stack of the active run-time ones (trace time only)


def _ones() -> list:
    if not hasattr(_STATE, "ones"):
        _STATE.ones = []
    return _STATE.ones


def opaque_one(token: Any, dtype: Any) -> jax.Array:
    """Returns 1 (as ``dtype``) computed from the traced ``token``, so XLA cannot fold it away.

    ``(bits(token) | 1) & 1`` is 1 for every value of ``token``; XLA's simplifier folds
    comparisons such as ``|t| >= 0`` but not this bit arithmetic. ``token`` is any traced scalar
    (float, int or bool), e.g. the scan's step index; it gets no gradient.
    """
    t = jax.lax.stop_gradient(jnp.asarray(token))
    if jnp.issubdtype(t.dtype, jnp.floating):
        t = jax.lax.bitcast_convert_type(t, jnp.dtype(f"uint{8 * t.dtype.itemsize}"))
    elif t.dtype == jnp.bool_:
        t = t.astype(jnp.uint8)
    return ((t | 1) & 1).astype(dtype)


@contextlib.contextmanager
def cuts(one: jax.Array, everywhere: bool = True) -> Iterator[None]:
    """Enables ``cut`` (dividing by ``one``) for the code traced inside the block, or with
    ``everywhere=False`` only ``share``."""
    _ones().append((one, everywhere))
    try:
        yield
    finally:
        _ones().pop()


def _is_traced(x: Any) -> bool:
    return (
        not isinstance(x, (bool, int, float, complex))
        and x is not None
        and jnp.issubdtype(jnp.result_type(x), jnp.floating)
    )


def cut(tree: T) -> T:
    """Returns ``tree`` with every traced floating leaf divided by the active run-time one.

    The identity (no operation) outside a ``cuts`` block and in one that is not ``everywhere``;
    Python numbers always pass through.
    """
    ones = _ones()
    if not ones or not ones[-1][1]:
        return tree
    return _divide(tree, ones[-1][0])


def share(tree: T) -> T:
    """Returns ``tree`` cut like ``cut``, but only in a ``cuts`` block that is not ``everywhere``
    (the forward programs; the derivative programs' cuts already end fusions near these values):
    for values that many fusions use and that cost far more to recompute than to load (sines and
    cosines of the joint angles, the factor and the substituted values of a Cholesky solve, the
    CRBA's composite inertias), and for the outputs of a stage (torques, accelerations) so that
    later stages, e.g. RK4's, do not fuse into one program that XLA compiles slowly.

    XLA CPU duplicates such producers into every consumer fusion: without these cuts one
    forward step evaluated each joint's cos and sin about 13 times, and ran 3-4x slower, and
    each output of a 6x6 solve recomputed the factorisation.
    """
    return _divide(tree, _ones()[-1][0]) if sharing() else tree


def sharing() -> bool:
    """Returns whether the code being traced is in a ``cuts`` block that is not ``everywhere``
    (a forward program), where ``share`` cuts."""
    ones = _ones()
    return bool(ones) and not ones[-1][1]


def _divide(tree: T, one: jax.Array) -> T:
    def leaf(x):
        if not _is_traced(x):
            return x
        dtype = jnp.result_type(x)
        o = one if one.dtype == dtype else one.astype(dtype)
        aval: Any = getattr(x, "aval", None)
        if isinstance(x, jax.core.Tracer) and aval.shape == () and not aval.weak_type:
            return jax.lax.div(x, o)  # the primitive: the jnp operator costs far more to trace
        return x / o

    return jax.tree.map(leaf, tree)
