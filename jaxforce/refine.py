"""Gradient refinement of a positive, box-bounded parameter vector with optax, in log space.

Used after PSO (:mod:`jaxforce.pso`) to polish its best point; like the optimiser it knows nothing
about robots: it takes ``loss_fn(x (d,), *args) -> scalar`` and a box ``0 < lower < upper``.
The variable optimised is ``u = log(x)``; ``x = clip(exp(u), lower, upper)`` and ``u`` is clipped
to ``[log lower, log upper]`` after each step. The best finite iterate is returned, so the result
is never worse than the start. With ``scales`` (one ``"log"`` or ``"linear"`` per dimension) a
linear dimension is optimised as ``u = (x − lower) / (upper − lower)`` in [0, 1] instead (its bounds
may then be <= 0), so that a learning rate of 0.05 moves it by 5 % of its range.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

OPTIMIZERS = ("adam", "lbfgs")

LossFn = Callable[..., jax.Array]


class RefineResult(NamedTuple):
    """What :func:`refine` returns; x in parameter space."""

    x: jax.Array  # (d,) float; best finite iterate (x0 clipped to the box if none is finite)
    loss_before: jax.Array  # () float; loss at x0 clipped to the box
    loss_after: jax.Array  # () float; loss at x; <= loss_before (+inf if no iterate was finite)
    history: jax.Array  # (steps + 1,) float; loss of each iterate u_0..u_steps, non-finite -> +inf


def from_log(u: jax.Array, lower: jax.Array, upper: jax.Array) -> jax.Array:
    """Return the parameters ``clip(exp(u), lower, upper)`` of a log-space point ``u``."""
    return jnp.clip(jnp.exp(u), lower, upper)


def log_space_loss(
    loss_fn: LossFn, u: jax.Array, lower: jax.Array, upper: jax.Array, args: Any = ()
) -> jax.Array:
    """Return ``loss_fn(from_log(u), *args)``: the objective :func:`refine` differentiates."""
    return loss_fn(from_log(u, lower, upper), *args)


def _check(x0: Any, lower: Any, upper: Any, steps: int, optimizer: str, scales: Any = None) -> None:
    if optimizer not in OPTIMIZERS:
        raise ValueError(f"optimizer must be one of {OPTIMIZERS}, got {optimizer!r}")
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
        raise ValueError(f"steps must be an integer >= 0, got {steps!r}")
    shapes = (jnp.shape(x0), jnp.shape(lower), jnp.shape(upper))
    if len(shapes[0]) != 1 or shapes[0][0] < 1 or len(set(shapes)) != 1:
        raise ValueError(
            f"x0, lower and upper must be 1-D arrays of the same length d >= 1, got shapes {shapes}"
        )
    try:
        lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return
    if scales is not None:
        if len(scales) != shapes[0][0] or any(s not in ("log", "linear") for s in scales):
            raise ValueError(f"scales must be None or {shapes[0][0]} of 'log' / 'linear', got {scales!r}")
        log = np.array([s == "log" for s in scales])
    else:
        log = np.ones(shapes[0], bool)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo[log] > 0)):
        raise ValueError(f"lower and upper must be finite and > 0 (log space), got lower={lo}, upper={hi}")
    if not np.all(lo < hi):
        raise ValueError(f"lower must be < upper in every dimension, got lower={lo}, upper={hi}")


def _optimizer(name: str, learning_rate: jax.Array) -> optax.GradientTransformationExtraArgs:
    if name == "adam":
        return optax.with_extra_args_support(optax.adam(learning_rate))
    # L-BFGS takes its step from the zoom line search; learning_rate is not used.
    return optax.lbfgs()


@functools.partial(jax.jit, static_argnames=("loss_fn", "steps", "optimizer", "scales"))
def _refine(
    loss_fn: LossFn,
    x0: jax.Array,
    lower: jax.Array,
    upper: jax.Array,
    args: Any,
    learning_rate: jax.Array,
    *,
    steps: int,
    optimizer: str,
    scales: tuple[str, ...] | None = None,
) -> RefineResult:
    dtype = jnp.result_type(x0.dtype, lower.dtype, upper.dtype, float)
    if scales is None:
        lo_u = jnp.log(jnp.asarray(lower, dtype))
        hi_u = jnp.log(jnp.asarray(upper, dtype))
        lower, upper = jnp.asarray(lower, dtype), jnp.asarray(upper, dtype)
        u0 = jnp.clip(jnp.log(jnp.asarray(x0, dtype)), lo_u, hi_u)
        to_x: Callable[[jax.Array], jax.Array] = functools.partial(from_log, lower=lower, upper=upper)
    else:
        lower, upper = jnp.asarray(lower, dtype), jnp.asarray(upper, dtype)
        x0 = jnp.asarray(x0, dtype)
        log = jnp.asarray([s == "log" for s in scales])
        span = upper - lower
        # where() picks per dimension; the log of a linear dimension's bound is never used
        lo_u = jnp.where(log, jnp.log(jnp.where(log, lower, 1.0)), 0.0)
        hi_u = jnp.where(log, jnp.log(jnp.where(log, upper, 1.0)), 1.0)
        u0 = jnp.where(log, jnp.log(jnp.where(log, x0, 1.0)), (x0 - lower) / span)
        u0 = jnp.clip(u0, lo_u, hi_u)

        def to_x(u: jax.Array) -> jax.Array:
            # a linear dimension's u is in [0, 1] (clipped each step): its exp never overflows
            return jnp.clip(jnp.where(log, jnp.exp(u), lower + u * span), lower, upper)

    def objective(u: jax.Array) -> jax.Array:
        if scales is None:
            return log_space_loss(loss_fn, u, lower, upper, args)
        return loss_fn(to_x(u), *args)

    opt = _optimizer(optimizer, learning_rate)
    value_and_grad = optax.value_and_grad_from_state(objective)

    def body(carry, _):
        u, opt_state, best_u, best_loss = carry
        if optimizer == "lbfgs":
            value, grad = value_and_grad(u, state=opt_state)
        else:
            # Forward mode: a handful of parameters, and a long scan inside loss_fn — the JVP is
            # cheaper to run and much cheaper to compile than reverse mode here.
            grad, value = jax.jacfwd(lambda v: (lambda f: (f, f))(objective(v)), has_aux=True)(u)
        finite = jnp.isfinite(value) & jnp.all(jnp.isfinite(grad))
        value = jnp.where(finite, value, jnp.inf)
        is_best = value < best_loss
        best_u = jnp.where(is_best, u, best_u)
        best_loss = jnp.where(is_best, value, best_loss)

        safe_grad = jnp.where(finite, grad, 0.0)
        updates, new_state = opt.update(
            safe_grad, opt_state, u, value=value, grad=safe_grad, value_fn=objective
        )
        new_u = jnp.clip(optax.apply_updates(u, updates), lo_u, hi_u)
        # A non-finite loss or gradient must not poison the run: drop the update and restart
        # the optimiser (fresh state) from the best finite iterate so far.
        restart_state = opt.init(best_u)
        new_u = jnp.where(finite, new_u, best_u)
        new_state = jax.tree.map(lambda a, b: jnp.where(finite, a, b), new_state, restart_state)
        return (new_u, new_state, best_u, best_loss), value

    # steps + 1 evaluations: u_0 .. u_steps; the last update is computed and discarded, which
    # keeps loss_fn traced once (inside the scan) instead of once more after it.
    carry0 = (u0, opt.init(u0), u0, jnp.asarray(jnp.inf, dtype))
    (_, _, best_u, best_loss), history = jax.lax.scan(body, carry0, None, length=steps + 1)
    return RefineResult(x=to_x(best_u), loss_before=history[0], loss_after=best_loss, history=history)


def refine(
    loss_fn: LossFn,
    x0: jax.Array,
    lower: jax.Array,
    upper: jax.Array,
    *,
    args: Any = (),
    steps: int = 50,
    optimizer: str = "adam",
    learning_rate: float = 0.05,
    scales: tuple[str, ...] | None = None,
) -> RefineResult:
    """Return the best point found by ``steps`` optax steps on ``loss_fn`` in log space.

    Minimises ``L(u) = loss_fn(clip(exp(u), lower, upper), *args)`` from ``u_0 = log(x0)``
    (clipped to the box) with ``optimizer`` = ``"adam"`` (``optax.adam(learning_rate)``) or
    ``"lbfgs"`` (``optax.lbfgs()`` with its zoom line search, via
    ``optax.value_and_grad_from_state``; ``learning_rate`` is not used). After each step ``u``
    is clipped to ``[log lower, log upper]``. A fixed number of steps runs as one ``lax.scan``
    inside ``jax.jit`` (``loss_fn``, ``steps``, ``optimizer`` static; ``args`` and the numbers
    traced, so new values do not retrace; vmap-able).

    The best finite iterate is tracked and returned, so ``loss_after <= loss_before``. At an
    iterate whose loss or gradient is non-finite the update is skipped and the optimiser is
    restarted (fresh state) from the best finite iterate.

    Args:
      loss_fn: ``loss_fn(x (d,), *args) -> ()``, differentiable in x.
      x0: (d,) start point in parameter space.
      lower, upper: (d,) bounds, ``0 < lower < upper``, finite (ValueError when concrete).
      args: pytree passed to ``loss_fn`` after x.
      steps: number of optimiser steps >= 0 (``history`` has ``steps + 1`` entries).
      optimizer: ``"adam"`` or ``"lbfgs"``.
      learning_rate: Adam step size in log space (0.05 ~ 5 % relative change of x per step).
      scales: None (every dimension in log space) or one ``"log"`` / ``"linear"`` per dimension;
        a linear one is optimised as (x − lower) / (upper − lower), its bounds any finite numbers.
    """
    _check(x0, lower, upper, steps, optimizer, scales)
    return _refine(
        loss_fn,
        jnp.asarray(x0),
        jnp.asarray(lower),
        jnp.asarray(upper),
        args,
        jnp.asarray(learning_rate),
        steps=int(steps),
        optimizer=optimizer,
        scales=None if scales is None else tuple(scales),
    )
