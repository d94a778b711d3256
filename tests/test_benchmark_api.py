"""The library names the benchmarks measure through are public and do what their docstrings say:
``pso.evaluate`` (one swarm evaluation, as ``minimize`` runs it), ``mesh.layout`` (the blocks
both it and ``swarm_ise`` split a swarm into), ``simulate.in_run_dtype``, ``loop.wrench``,
``tune.fitness_fns`` and ``fusion.xla_flags_with_fusion`` (``tests/test_fusion.py``). Each is
checked against a direct computation; none compiles the closed loop."""

import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxforce as jf
from jaxforce import _checks, mesh, objectives, pso
from jaxforce.loop import wrench
from jaxforce.simulate import in_run_dtype
from jaxforce.tune import fitness_fns, swarm_ise


def _sphere(x, shift):
    return jnp.sum((x - shift) ** 2, axis=1)


def test_evaluate_is_the_fitness_of_every_particle_and_checks_its_shape():
    x = jnp.asarray(np.random.default_rng(0).normal(size=(5, 3)))
    np.testing.assert_array_equal(pso.evaluate(_sphere, x, (1.0,)), _sphere(x, 1.0))
    with pytest.raises(ValueError, match=r"one value per particle, shape \(5,\)"):
        pso.evaluate(lambda p: jnp.zeros(4), x)


def test_layout_pads_the_swarm_to_equal_blocks_one_per_device():
    swarm, blocks, rows = mesh.layout(37)
    d = jax.device_count()
    if swarm is None:  # one device, or a swarm too small to split
        assert (blocks, rows) == (1, 37)
    else:
        assert blocks == d and rows == -(-37 // d) and blocks * rows >= 37


def test_in_run_dtype_casts_the_task_to_the_params_dtype():
    p, task = in_run_dtype(jnp.asarray([1.0, 60.0, 10.0], jnp.float32), jf.Task())
    assert p.dtype == jnp.float32
    assert {x.dtype for x in jax.tree.leaves(task) if jnp.issubdtype(jnp.result_type(x), jnp.floating)} == {
        jnp.dtype(jnp.float32)
    }
    q, _ = in_run_dtype(jnp.asarray([1, 60, 10]), jf.Task())
    assert q.dtype == jnp.result_type(float)  # integer params run in JAX's default float


def test_wrench_is_the_normal_force_with_no_moment():
    n = (0.6, 0.0, -0.8)
    w = wrench(types.SimpleNamespace(normal=n), 5.0)
    np.testing.assert_allclose(np.asarray(w, float), [3.0, 0.0, -4.0, 0.0, 0.0, 0.0])


def test_fitness_fns_gives_the_ise_fast_path_and_a_vmapped_objective():
    assert fitness_fns(objectives.ise)[0] is swarm_ise
    ise_like = objectives.resolve("itae")
    swarm, one = fitness_fns(ise_like)
    assert fitness_fns(ise_like) == (swarm, one)  # cached: the same static functions


def test_fail_names_the_field_and_the_allowed_range():
    with pytest.raises(ValueError, match=r"^k must be a number >= 0, got -1$"):
        _checks.fail("k", "a number >= 0", -1)
