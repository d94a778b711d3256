"""Robust tuning: the objective with one environment is plain ``tune``; worst >= CVaR >= mean;
a failed environment is +inf under every objective; the gain schedule is one sorted sweep."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxforce as jf
from jaxforce import robust

TASK = jf.Task(duration=0.5)  # test_tune's horizon and swarm: its tune and sweep programs are shared
PSO = {"n_particles": 6, "iters": 3}


@pytest.mark.parametrize("objective", ["mean", "worst", "cvar"])
def test_single_environment_robust_tune_equals_plain_tune(objective):
    key = jax.random.key(3)
    plain = jf.tune(TASK, key, **PSO)
    rob = robust.tune_robust(TASK, [TASK.k_env], key, objective, **PSO)
    np.testing.assert_array_equal(np.asarray(rob.params), np.asarray(plain.params))
    assert float(rob.fitness) == float(plain.fitness)
    np.testing.assert_array_equal(np.asarray(rob.swarm.history_gbest), np.asarray(plain.swarm.history_gbest))


def test_worst_is_at_least_cvar_is_at_least_mean_for_the_same_params():
    envs = robust.environments(
        TASK, [250.0, 1000.0, 4000.0], x_wall_offsets=[0.0, 0.005, -0.005], b_env_samples=[0.0, 5.0, 0.0]
    )
    positions = jnp.array([[0.1, 13.0, 0.8], [1.0, 30.0, 5.0]])
    per_env = np.asarray(jax.jit(robust.swarm_env_ise)(positions, TASK, envs))
    assert per_env.shape == (2, 3) and np.all(np.isfinite(per_env))
    for row in per_env:
        mean = float(robust.worst_mean(jnp.asarray(row), 3))
        cvar = float(robust.worst_mean(jnp.asarray(row), robust.n_worst_of("cvar", 3, 0.5)))
        worst = float(robust.worst_mean(jnp.asarray(row), 1))
        assert worst == pytest.approx(row.max()) and mean == pytest.approx(row.mean(), rel=1e-6)
        assert worst >= cvar >= mean
        assert worst > mean  # the environments really differ


def test_a_failed_environment_is_inf_under_every_objective():
    values = jnp.array([1.0, jnp.inf, 3.0, 2.0])
    for n in (4, 2, 1):
        assert float(robust.worst_mean(values, n)) == np.inf
    assert float(robust.worst_mean(jnp.array([1.0, 3.0, 2.0, 5.0]), 2)) == 4.0
    assert robust.n_worst_of("cvar", 10, 0.2) == 2 and robust.n_worst_of("cvar", 6, 0.2) == 2
    with pytest.raises(ValueError, match="objective"):
        robust.n_worst_of("median", 3)


def test_environments_broadcast_scalars_and_reject_mismatched_lengths():
    envs = robust.environments(TASK, [500.0, 1000.0], x_wall_offsets=0.01)
    np.testing.assert_allclose(np.asarray(envs["x_wall"]), [0.61, 0.61], rtol=1e-6)
    with pytest.raises(ValueError, match="share one length"):
        robust.environments(TASK, [500.0, 1000.0], b_env_samples=[0.0, 1.0, 2.0])


def test_gain_schedule_is_one_sweep_sorted_by_stiffness():
    sched = robust.gain_schedule(TASK, [2000.0, 500.0], jax.random.key(0), **PSO)
    np.testing.assert_array_equal(np.asarray(sched.k_grid), [500.0, 2000.0])
    assert sched.params.shape == (2, 3) and np.all(np.isfinite(np.asarray(sched.params)))
