"""Tuning over a distribution of environments: robust PSO (mean / worst / CVaR of the ISE) and
the gain schedule of the online adapter (one vmapped PSO over a stiffness grid).

Beyond the paper, which tunes for one known wall. An *environment batch* is a dict of arrays with
a common leading axis E — ``k_env`` (N/m), ``x_wall`` (m), ``b_env`` (N s/m) and optionally
``plant`` (a ``Robot`` whose leaves are stacked along E) — that replaces those ``Task`` fields.
A swarm is scored with one nested ``jax.vmap`` (particles × environments) per PSO iteration.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxforce import pso
from jaxforce import space as space_module
from jaxforce._checks import check_samples
from jaxforce.adapt import GainSchedule
from jaxforce.robot import Robot
from jaxforce.simulate import _ise
from jaxforce.task import WORKSPACE_RADIUS, Task, check_dtype
from jaxforce.tune import LOWER, UPPER, SpaceResult, TuneResult, tune_sweep, warn_if_all_failed

OBJECTIVES = ("mean", "worst", "cvar")


def environments(
    task: Task,
    k_env_samples: Any,
    x_wall_offsets: Any = None,
    b_env_samples: Any = None,
    plants: Sequence[Robot] | None = None,
) -> dict:
    """Returns the environment batch: environment i is (k_env[i], x_wall + offset[i], b_env[i], plant[i]).

    Every given sample array has the same length E (a scalar is broadcast); omitted ones keep the
    task's value. ``plants`` (E robots of one structure, e.g. ``with_payload(puma560(friction=True), m)``)
    replaces the simulated arm only; the controller keeps ``task.robot``. Concrete samples must be
    finite, stiffness and damping >= 0 and offsets within the failure box (ValueError naming them).
    """
    dtype = jnp.result_type(float)
    k_env_samples = check_samples(k_env_samples, "k_env_samples", 0.0, "N/m", dtype)
    if b_env_samples is not None:
        b_env_samples = check_samples(b_env_samples, "b_env_samples", 0.0, "N s/m", dtype)
    if x_wall_offsets is not None:
        x_wall_offsets = check_samples(x_wall_offsets, "x_wall_offsets", None, "m", dtype)
        _check_offsets(task, x_wall_offsets)
    k = jnp.atleast_1d(jnp.asarray(k_env_samples, dtype))
    n = k.shape[0]
    if plants is not None:
        n = max(n, len(plants))
    sizes = [np.size(v) for v in (k_env_samples, x_wall_offsets, b_env_samples) if v is not None]
    if plants is not None:
        sizes.append(len(plants))
    if any(s not in (1, n) for s in sizes) or n < 1:
        raise ValueError(
            f"environment samples must share one length E >= 1 (or be scalars), got sizes {sizes}"
        )

    def full(v):
        return jnp.broadcast_to(jnp.atleast_1d(jnp.asarray(v, dtype)), (n,))

    envs = {"k_env": full(k)}
    if x_wall_offsets is not None:
        envs["x_wall"] = task.x_wall + full(x_wall_offsets)
    if b_env_samples is not None:
        envs["b_env"] = full(b_env_samples)
    if plants is not None:
        plants = list(plants) * (n if len(plants) == 1 else 1)
        envs["plant"] = jax.tree.map(
            lambda *leaves: jnp.stack([jnp.asarray(x, dtype) for x in leaves]), *plants
        )
    return envs


def _check_offsets(task: Task, offsets: Any) -> None:
    """Raises ValueError when a concrete wall offset puts the wall outside the failure box."""
    values = (offsets, task.x_wall, task.start, task.wall.normal)
    if any(isinstance(v, jax.core.Tracer) for v in values):
        return
    x_start = float(np.asarray(task.wall.normal, float) @ np.asarray(task.start, float))
    gap = float(task.x_wall) + np.atleast_1d(np.asarray(offsets, float)) - x_start
    if np.any(np.abs(gap) >= WORKSPACE_RADIUS):
        raise ValueError(
            f"x_wall_offsets must keep the wall within {WORKSPACE_RADIUS} m of the start point along "
            f"the wall normal (x_wall = {float(task.x_wall):g} m, start at {x_start:g} m): a run fails "
            f"beyond, got {np.asarray(offsets).tolist()}"
        )


def env_ise(params: jax.Array, task: Task, envs: dict) -> jax.Array:
    """Returns the (E,) ISE (N² s, +inf for a failed run) of impedance params (m, b, k) per environment."""
    return jax.vmap(lambda env: _ise(params, in_environment(task, env)))(envs)


def in_environment(task: Task, env: dict) -> Task:
    """Returns ``task`` in one environment (its k_env, x_wall, b_env, plant): the world changes,
    the controller's plan does not, so the ramp still stops at the nominal ``x_goal``."""
    return task.replace(**{"x_goal": task.x_goal, **env})


def worst_mean(values: jax.Array, n_worst: jax.Array) -> jax.Array:
    """Returns the mean of the ``n_worst`` largest entries of ``values`` (E,) (+inf if any of them is)."""
    ranked = jnp.sort(values)[::-1]
    take = jnp.arange(values.shape[0]) < n_worst
    return jnp.sum(jnp.where(take, ranked, 0.0)) / n_worst


def swarm_env_ise(positions: jax.Array, task: Task, envs: dict) -> jax.Array:
    """Returns the (n, E) ISE of every particle (n, 3) in every environment: one nested vmap."""
    return jax.vmap(env_ise, in_axes=(0, None, None))(positions, task, envs)


def swarm_robust_ise(positions: jax.Array, task: Task, envs: dict, n_worst: jax.Array) -> jax.Array:
    """Returns the (n,) robust fitness of a swarm: per particle, the mean ISE of its ``n_worst`` worst
    environments (E = mean, 1 = worst case, ceil(αE) = CVaR_α). One nested vmap: particles × environments.
    """
    per_env = swarm_env_ise(positions, task, envs)
    return jax.vmap(worst_mean, in_axes=(0, None))(per_env, n_worst)


def space_robust_fitness(structure: tuple):
    """Returns the swarm fitness of ``swarm_robust_ise`` over a space of this ``structure``:
    ``f(positions (n, d), task, envs, n_worst, base, lower, upper) -> (n,)``, each particle's
    values set by ``Space.apply`` before the environments replace their fields."""
    return _space_robust_fitness(structure)


@functools.lru_cache(maxsize=64)
def _space_robust_fitness(structure: tuple):
    def fitness(positions, task, envs, n_worst, base, lower, upper):
        values = space_module.to_values(positions, structure, lower, upper)

        def one(x):
            params, t = space_module.apply(structure, x, task, base)
            return worst_mean(env_ise(params, t, envs), n_worst)

        return jax.vmap(one)(values)

    return fitness


def n_worst_of(objective: str, n_envs: int, alpha: float = 0.2) -> int:
    """Returns how many worst environments the objective averages (mean: E, worst: 1, cvar: ceil(αE))."""
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    if objective == "mean":
        return n_envs
    if objective == "worst":
        return 1
    if not 0 < alpha <= 1:
        raise ValueError(f"alpha must be in (0, 1], got {alpha!r}")
    return max(1, math.ceil(alpha * n_envs - 1e-9))


def tune_robust(
    task: Task,
    k_env_samples: Any,
    key: jax.Array,
    objective: str = "mean",
    alpha: float = 0.2,
    n_particles: int = 10,
    iters: int = 15,
    *,
    x_wall_offsets: Any = None,
    b_env_samples: Any = None,
    plants: Sequence[Robot] | None = None,
    variant: str = "standard",
    log_space: bool | None = None,
    boundary: str = "clip",
    lower: Any = LOWER,
    upper: Any = UPPER,
    space: space_module.Space | None = None,
    **pso_options: Any,
) -> TuneResult | SpaceResult:
    """Returns impedance params (m, b, k) minimising the mean / worst / CVaR_α ISE over environments.

    The environments are ``environments(task, k_env_samples, x_wall_offsets, b_env_samples, plants)``;
    CVaR_α is the mean ISE of the worst ceil(α E) of them. A failed environment (+inf) makes the
    particle's fitness +inf under every objective. Same PSO as ``tune`` (same key and options with a
    single environment give the same result); ``pso_options`` go to ``pso.minimize``.

    ``space``: a ``jf.Space`` instead of ``lower``/``upper``/``log_space`` (as in ``tune``; it
    must not search a field the environments set); the result is then a ``SpaceResult``.
    """
    if log_space is None:
        log_space = variant != "paper"
    check_dtype(task, jnp.result_type(float))
    envs = environments(task, k_env_samples, x_wall_offsets, b_env_samples, plants)
    n_envs = envs["k_env"].shape[0]
    n_worst = jnp.asarray(n_worst_of(objective, n_envs, alpha), jnp.result_type(float))
    dtype = jnp.result_type(float)
    fitness_fn: Any = swarm_robust_ise
    args: tuple = (task, envs, n_worst)
    if space is not None:
        if not isinstance(space, space_module.Space):
            raise ValueError(f"space must be None or a jaxforce.Space, got {type(space).__name__}")
        if lower is not LOWER or upper is not UPPER:
            raise ValueError("give the bounds and scales in the space, not also lower or upper")
        space.check(task, taken=tuple(envs))
        lower, upper = space.lower, space.upper
        if space.is_impedance_box:
            log_space = space.scales[0] == "log"
    lower, upper = jnp.asarray(lower, dtype), jnp.asarray(upper, dtype)
    box = (lower, upper)
    if space is not None and not space.is_impedance_box:
        fitness_fn = space_robust_fitness(space.structure)
        args = (task, envs, n_worst, space.base_params(dtype), lower, upper)
        box, log_space = space.search_box(dtype), False
    swarm = pso.minimize(
        fitness_fn,
        key,
        box[0],
        box[1],
        n_particles,
        iters,
        args=args,
        variant=variant,
        log_space=log_space,
        boundary=boundary,
        **pso_options,
    )
    if space is not None and not space.is_impedance_box:
        to_values = functools.partial(
            space_module.to_values, space_structure=space.structure, lower=lower, upper=upper
        )
        swarm = swarm._replace(
            best_position=to_values(swarm.best_position), history_positions=to_values(swarm.history_positions)
        )
    result: TuneResult | SpaceResult = TuneResult(
        swarm.best_position, swarm.best_fitness, swarm.best_fitness, swarm, None
    )
    if space is not None:
        result = SpaceResult(*result[:5], values=space.values(result.params))
    warn_if_all_failed(result, task)
    return result


def gain_schedule(task: Task, k_grid: Any, key: jax.Array, **tune_options: Any) -> GainSchedule:
    """Returns the ``GainSchedule`` of gains tuned for every stiffness of ``k_grid`` (sorted ascending),
    from one vmapped PSO (``tune_sweep``, same key for every stiffness)."""
    k_grid = check_samples(k_grid, "k_grid", 0.0, "N/m", jnp.result_type(float))
    k_grid = jnp.sort(jnp.atleast_1d(k_grid))
    result = tune_sweep(task, k_grid, key, **tune_options)
    return GainSchedule(k_grid, result.params)
