"""tune: PSO joined to the closed-loop ISE (one vmap per iteration) and optional refinement."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxforce as jf
from jaxforce.tune import LOWER, UPPER, swarm_ise


def test_tune_beats_the_median_of_random_gains():
    task = jf.Task(k_env=500.0, duration=0.5)  # the horizon and swarm of the other tests: shared programs
    result = jf.tune(task, jax.random.key(0), 6, 3)
    samples = jax.random.uniform(jax.random.key(1), (1000, 3), minval=0.1, maxval=1000.0)
    random_ise = np.asarray(jax.jit(swarm_ise)(samples, task))
    median = np.median(np.where(np.isfinite(random_ise), random_ise, np.inf))
    assert np.isfinite(float(result.fitness)) and float(result.fitness) <= median
    np.testing.assert_allclose(float(jf.ise(result.params, task)), float(result.fitness), rtol=1e-5)
    hist = np.asarray(result.swarm.history_gbest)
    assert hist.shape == (4,) and np.all(np.diff(hist) <= 0)


def test_same_key_same_result_and_refinement_never_hurts():
    task = jf.Task(duration=0.5)
    a = jf.tune(task, jax.random.key(3), 6, 3, refine_steps=5)
    b = jf.tune(task, jax.random.key(3), 6, 3, refine_steps=5)
    np.testing.assert_array_equal(np.asarray(a.params), np.asarray(b.params))
    assert float(a.fitness) <= float(a.pso_fitness)
    # one particle's program against the swarm's: float32 rounding, amplified over the horizon
    np.testing.assert_allclose(float(jf.ise(a.params, task)), float(a.fitness), rtol=1e-4)
    assert a.refine_history.shape == (6,)


def test_sweep_is_one_vmapped_call_matching_single_tunes():
    task = jf.Task(duration=0.5)
    k_envs = jnp.array([500.0, 2000.0])
    sweep = jf.tune_sweep(task, k_envs, jax.random.key(0), 6, 3)
    assert sweep.params.shape == (2, 3)
    for i, k in enumerate([500.0, 2000.0]):
        single = jf.tune(task.replace(k_env=k), jax.random.key(0), 6, 3)
        np.testing.assert_allclose(np.asarray(sweep.fitness[i]), np.asarray(single.fitness), rtol=1e-4)


def test_sweep_takes_bounds_as_arrays():
    task, k_envs = jf.Task(duration=0.5), jnp.array([500.0, 2000.0])
    # tune's own bounds, given: the same XLA program as the default sweep of the test above (bounds
    # are compiled in), which the persistent compilation cache then serves
    lo, hi = LOWER, UPPER
    as_tuples = jf.tune_sweep(task, k_envs, jax.random.key(0), 6, 3, lower=lo, upper=hi)
    default = jf.tune_sweep(task, k_envs, jax.random.key(0), 6, 3)
    np.testing.assert_array_equal(np.asarray(as_tuples.params), np.asarray(default.params))
    # was "non-hashable static argument"; the same program as the tuples' (one compile), the same bits
    as_arrays = jf.tune_sweep(task, k_envs, jax.random.key(0), 6, 3, lower=np.array(lo), upper=jnp.array(hi))
    np.testing.assert_array_equal(np.asarray(as_arrays.params), np.asarray(as_tuples.params))
    np.testing.assert_array_equal(np.asarray(as_arrays.fitness), np.asarray(as_tuples.fitness))


def test_tune_is_quiet_unless_progress_is_asked_for(capsys):
    task = jf.Task(duration=0.5)
    quiet = jf.tune(task, jax.random.key(0), 6, 3)
    assert capsys.readouterr().err == ""
    loud = jf.tune(task, jax.random.key(0), 6, 3, progress=True)
    jax.effects_barrier()
    lines = capsys.readouterr().err.strip().splitlines()
    assert "compiles the closed loop" in lines[0]
    assert [line.split(":")[1].strip() for line in lines[1:]] == [f"evaluation {i}/3" for i in range(4)]
    assert f"best {float(loud.pso_fitness):.6g}, mean" in lines[-1]
    np.testing.assert_array_equal(np.asarray(loud.params), np.asarray(quiet.params))  # the same swarm


def test_bad_tune_options_raise():
    with pytest.raises(ValueError, match="refine_steps"):
        jf.tune(jf.Task(duration=0.1), jax.random.key(0), refine_steps=-1)
    with pytest.raises(ValueError, match="n_particles"):
        jf.tune(jf.Task(duration=0.1), jax.random.key(0), 0)
    with pytest.raises(ValueError, match="variant"):
        jf.tune(jf.Task(duration=0.1), jax.random.key(0), variant="genetic")


def test_restarts_return_the_best_of_independent_swarms_with_split_keys():
    task = jf.Task(duration=0.5)
    key = jax.random.key(7)
    both = jf.tune(task, key, 6, 3, restarts=2)
    singles = [jf.tune(task, k, 6, 3) for k in jax.random.split(key, 2)]
    best = min(singles, key=lambda r: float(r.fitness))
    np.testing.assert_allclose(float(both.fitness), float(best.fitness), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(both.params), np.asarray(best.params), rtol=1e-6)
    assert float(both.fitness) <= min(float(r.fitness) for r in singles)


def test_refinement_that_does_not_beat_the_pso_keeps_the_pso_answer_bit_for_bit():
    # learning_rate = 0: refinement only re-evaluates the PSO's best with the one-particle
    # program, whose rounding differs from the swarm's (seed 1: its value is above the PSO's).
    task = jf.Task(duration=0.5)  # the shapes of test_same_key_same_result_and_refinement_never_hurts
    for seed in (0, 1):
        r = jf.tune(task, jax.random.key(seed), 6, 3, refine_steps=5, learning_rate=0.0)
        history, pso_fitness = np.asarray(r.refine_history), float(r.pso_fitness)
        assert float(r.fitness) == min(pso_fitness, float(history.min()))
        if history.min() >= pso_fitness:
            assert float(r.fitness) == pso_fitness
            np.testing.assert_array_equal(np.asarray(r.params), np.asarray(r.swarm.best_position))
