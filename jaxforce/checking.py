"""Opt-in checked mode: the library's argument checks on traced values, via ``jax.experimental.checkify``.

Outside ``jit``/``vmap`` every public function checks its concrete arguments and raises
``ValueError``. Inside a jitted or vmapped pipeline the numbers are tracers and those checks are
skipped: a bad value then gives ISE = +inf, or a finite number for a task that makes no sense.
``validate(task, params, k_envs)`` runs the same rules as checkify checks, and ``checked(fn)``
checkifies and jits ``fn`` and raises the first failed check as a ``ValueError`` (checkify's
``JaxRuntimeError``) carrying the library's message::

    def pipeline(k):
        task = jf.Task(duration=0.5).replace(k_env=k)
        jf.validate(task, params)
        return jf.ise(params, task)

    jf.checked(jax.vmap(pipeline))(jnp.array([500.0, -1.0]))
    # ValueError: Task.k_env must be a finite number >= 0 (N/m), got -1.0 (`check` failed)

``validate`` on traced values must run inside ``checkify.checkify`` (``checked`` does that);
JAX refuses a check that is not. The checks cost a few comparisons on the inputs, not on the loop.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from jax.experimental import checkify

from jaxforce._checks import check_params, check_samples
from jaxforce.task import Task, _validate, check_dtype


def validate(task: Task | None = None, params: Any = None, k_envs: Any = None) -> None:
    """Checks a task, impedance params (m, b, k) and a stiffness sweep with the library's rules:
    concrete values raise ValueError now, traced ones become checkify checks."""
    dtype = jnp.result_type(float)
    if params is not None:
        dtype = check_params(params, traced=True).dtype
    if task is not None:
        check_dtype(task, dtype)
        _validate(task, traced=True)
    if k_envs is not None:
        check_samples(k_envs, "k_envs", 0.0, "N/m", dtype, traced=True)


def checked(fn: Callable) -> Callable:
    """Returns ``fn`` checkified and jitted: it returns ``fn``'s output, or raises the first failed
    check (``validate`` or any ``checkify.check`` inside ``fn``) as a ValueError."""
    run = jax.jit(checkify.checkify(fn, errors=checkify.user_checks))

    @functools.wraps(fn)
    def call(*args: Any, **kwargs: Any) -> Any:
        error, out = run(*args, **kwargs)
        error.throw()
        return out

    return call
