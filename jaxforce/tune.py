"""Where the optimiser meets the robot: PSO (and optional optax refinement) of the impedance
parameters (m, b, k) on the closed-loop ISE.

``pso`` knows nothing about robots and ``simulate`` nothing about PSO; this module joins them.
Each PSO iteration evaluates the whole swarm with one ``jax.vmap`` of the closed-loop scan.
Defaults: the standard PSO in log10 space over the paper's bounds [0.1, 1000]³ with the paper's
swarm size (10 particles × 15 iterations); ``variant="paper"`` runs eq. 19–22 as printed.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxforce import pso, refine
from jaxforce._checks import check_samples, is_concrete
from jaxforce.simulate import _ise
from jaxforce.task import Task, check_dtype, failure_hint

LOWER = (0.1, 0.1, 0.1)  # paper section III: lower limit of m, b, k
UPPER = (1000.0, 1000.0, 1000.0)  # upper limit


class TuneResult(NamedTuple):
    """Outcome of ``tune`` (leading batch axes when vmapped)."""

    params: jax.Array  # (3,) tuned (m, b, k): kg, N s/m, N/m
    fitness: jax.Array  # () ISE of ``params``, N² s
    pso_fitness: jax.Array  # () ISE after PSO, before refinement
    swarm: pso.PSOResult  # per-iteration PSO history
    refine_history: jax.Array | None  # (refine_steps + 1,) ISE during refinement, or None

    @property
    def all_failed(self) -> jax.Array:
        """() bool (batched like ``fitness``): no particle ever had a finite ISE, so ``params``
        mean nothing; ``task.failure_hint(task)`` says what commonly causes it."""
        return jnp.isposinf(jnp.asarray(self.pso_fitness))


def swarm_ise(positions: jax.Array, task: Task) -> jax.Array:
    """Returns the (n,) ISE of every particle, in one ``jax.vmap`` call of the closed loop."""
    return jax.vmap(_ise, in_axes=(0, None))(positions, task)


def _tune(
    task: Task,
    key: jax.Array,
    n_particles: int,
    iters: int,
    variant: str,
    log_space: bool,
    boundary: str,
    refine_steps: int,
    lower,
    upper,
    callback: Callable | None,
    learning_rate: float,
) -> TuneResult:
    lower = jnp.asarray(lower, dtype=jnp.result_type(float))
    upper = jnp.asarray(upper, dtype=jnp.result_type(float))
    swarm = pso.minimize(
        swarm_ise,
        key,
        lower,
        upper,
        n_particles,
        iters,
        args=(task,),
        variant=variant,
        log_space=log_space,
        boundary=boundary,
        callback=callback,
    )
    params, fitness, history = swarm.best_position, swarm.best_fitness, None
    if refine_steps > 0:
        r = refine.refine(
            _ise, params, lower, upper, args=(task,), steps=refine_steps, learning_rate=learning_rate
        )
        params, fitness, history = r.x, r.loss_after, r.history
    return TuneResult(params, fitness, swarm.best_fitness, swarm, history)


def tune(
    task: Task,
    key: jax.Array,
    n_particles: int = 10,
    iters: int = 15,
    *,
    variant: str = "standard",
    log_space: bool | None = None,
    boundary: str = "clip",
    refine_steps: int = 0,
    lower: Any = LOWER,
    upper: Any = UPPER,
    callback: Callable | None = None,
    learning_rate: float = 0.05,
) -> TuneResult:
    """Returns impedance parameters (m, b, k) minimising the ISE of ``task`` (eq. 23).

    PSO (``pso.minimize``) over the box [lower, upper]; ``log_space`` defaults to True for the
    standard variant and False for the paper's (which searched the linear box). With
    ``refine_steps > 0`` the PSO best is polished by Adam in log-parameter space (``refine``),
    which never returns a worse point. Jit- and vmap-friendly: ``jax.vmap`` over keys gives
    independent restarts, over ``k_env`` (via ``task.replace``) a stiffness sweep in one call.

    When every particle failed (ISE = +inf throughout), ``result.all_failed`` is True and, outside
    jit/vmap, a RuntimeWarning says so.
    """
    if log_space is None:
        log_space = variant != "paper"
    if not isinstance(refine_steps, int) or refine_steps < 0:
        raise ValueError(f"refine_steps must be an integer >= 0, got {refine_steps!r}")
    check_dtype(task, jnp.result_type(float))
    result = _tune(
        task,
        key,
        n_particles,
        iters,
        variant,
        log_space,
        boundary,
        refine_steps,
        lower,
        upper,
        callback,
        learning_rate,
    )
    warn_if_all_failed(result, task)
    return result


def warn_if_all_failed(result: TuneResult, task: Task) -> None:
    """Warns (RuntimeWarning) when a concrete ``result`` has a row in which every particle failed."""
    failed = result.all_failed
    if is_concrete(failed) and bool(jnp.any(failed)):
        warnings.warn(
            f"every particle failed (ISE = +inf): the tuned params mean nothing. {failure_hint(task)}",
            RuntimeWarning,
            stacklevel=3,
        )


def tune_sweep(
    task: Task, k_envs: jax.Array, key: jax.Array, n_particles: int = 10, iters: int = 15, **options: Any
) -> TuneResult:
    """Returns ``tune`` results for every stiffness in ``k_envs`` (leading axis), in one vmapped call.

    The same key is used for every stiffness (common random numbers), so differences between
    rows come from the environment, not the draw. Compiled once per structure and options.
    ``k_envs`` must be finite and >= 0 (ValueError when concrete); ``result.all_failed`` flags
    the rows in which every particle failed.
    """
    dtype = jnp.result_type(float)
    k_envs = check_samples(k_envs, "k_envs", 0.0, "N/m", dtype)
    if k_envs.ndim != 1:
        raise ValueError(f"k_envs must be a 1-D array of stiffnesses, got shape {k_envs.shape}")
    check_dtype(task, dtype)
    result = _sweep(task, k_envs, key, n_particles, iters, tuple(sorted(options.items())))
    warn_if_all_failed(result, task)
    return result


@functools.partial(jax.jit, static_argnames=("n_particles", "iters", "options"))
def _sweep(
    task: Task, k_envs: jax.Array, key: jax.Array, n_particles: int, iters: int, options: tuple
) -> TuneResult:
    return jax.vmap(lambda k: tune(task.replace(k_env=k), key, n_particles, iters, **dict(options)))(k_envs)
