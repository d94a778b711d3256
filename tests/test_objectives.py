"""Objectives: the figures carried by the scan against the stored trajectory, the built-in
objectives against their formulas, and tune with a user objective (NaN is never best)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxforce as jf
from jaxforce import objectives as O

SHORT = jf.Task(duration=0.4, k_env=5000.0)  # test_simulate's compiled shape; contact at ~0.17 s
PARAMS = np.array([[0.1, 24.5, 543.0], [0.1, 60.0, 10.0], [-1.0, 10.0, 10.0]])  # overshoots, slow, fails


_swarm_metrics = jax.jit(jax.vmap(O.run_metrics, (0, None)))  # one compile, shape (3, 3), for the file


@pytest.fixture(scope="module")
def swarm_metrics():
    return jax.tree.map(np.asarray, _swarm_metrics(jnp.asarray(PARAMS), SHORT))


def test_run_metrics_match_the_stored_trajectory(swarm_metrics):
    m = swarm_metrics
    assert list(m.failed) == [False, False, True]
    for i in range(2):
        traj = jax.tree.map(np.asarray, jf.simulate(PARAMS[i], SHORT))
        err = np.abs(traj.f_ref.astype(float) - traj.f)
        dt = SHORT.dt
        # float32, two programs (run_metrics keeps the derivative cuts, ise and simulate the
        # forward shares), so equal to rounding, not bit for bit. Measured relative differences
        # (max of the two runs): ise 8.8e-6, iae 2.9e-6, itae 2.1e-6, peak 1.5e-5, steady 3.9e-6,
        # final 3.1e-5; each tolerance about 10x its own.
        np.testing.assert_allclose(m.ise[i], float(jf.ise(PARAMS[i], SHORT)), rtol=1e-4)
        np.testing.assert_allclose(m.iae[i], np.sum(err) * dt, rtol=3e-5)
        np.testing.assert_allclose(m.itae[i], np.sum(traj.t * err) * dt, rtol=2e-5)
        np.testing.assert_allclose(m.peak_force[i], np.max(traj.f), rtol=1.5e-4)
        np.testing.assert_allclose(m.steady_force[i], np.mean(traj.f[-len(traj.t) // 10 :]), rtol=4e-5)
        np.testing.assert_allclose(m.final_force[i], traj.f[-1], rtol=3e-4)
        ref = jf.metrics(traj)
        # overshoot = 100 (peak - f_d) / f_d: the peak's tolerance, carried through
        tol = 100 * 1e-4 * float(np.max(traj.f)) / float(SHORT.f_desired)
        np.testing.assert_allclose(m.overshoot_pct[i], float(ref["overshoot_pct"]), rtol=0, atol=tol)
    assert m.overshoot_pct[0] > 5.0  # the stiff gains overshoot: the penalty below has work to do
    np.testing.assert_allclose(m.duration, 0.4, rtol=1e-6)


def test_builtin_objectives_are_their_formulas(swarm_metrics):
    m = swarm_metrics
    np.testing.assert_array_equal(O.OBJECTIVES["ise"](m), m.ise)
    np.testing.assert_array_equal(O.OBJECTIVES["itae"](m), m.itae)
    excess = np.maximum(0.0, m.peak_force - 1.01 * 30.0)
    pen = np.asarray(O.OBJECTIVES["ise+overshoot"](m))
    np.testing.assert_allclose(pen, m.ise + 10.0 * excess**2, rtol=1e-6)
    assert pen[0] > 2 * m.ise[0]  # 18 % overshoot costs more than the whole ISE
    # by hand: a 33 N peak against f_d = 30 N with 5 % allowed is 1.5 N over, times 2 s; 31.4 N is free
    hand = m._replace(ise=np.float32(4.0), peak_force=np.float32(33.0), f_desired=np.float32(30.0))
    penalty = O.OvershootPenalty(threshold_pct=5.0, weight=2.0)
    assert float(penalty(hand)) == pytest.approx(4.0 + 2.0 * 1.5**2, rel=1e-5)  # float32
    assert float(penalty(hand._replace(peak_force=np.float32(31.4)))) == 4.0
    assert O.OvershootPenalty() == O.OvershootPenalty(1.0, 10.0)  # equal static arguments, no retrace


def test_bad_objectives_raise_before_compiling():
    task = jf.Task(duration=0.1)
    with pytest.raises(ValueError, match="objective must be one of"):
        jf.tune(task, jax.random.key(0), objective="iae2")
    with pytest.raises(ValueError, match="objective must be one of"):
        jf.tune(task, jax.random.key(0), objective=3)
    with pytest.raises(ValueError, match="weight"):
        O.OvershootPenalty(weight=-1.0)
    with pytest.raises(ValueError, match="restarts"):
        jf.tune(task, jax.random.key(0), restarts=0)


def nan_above_31_newtons(m):
    # A user objective: ISE, but NaN (e.g. a bad formula) whenever the force passes 31 N.
    return jnp.where(m.peak_force > 31.0, jnp.nan, m.ise)


def test_nan_values_and_failed_runs_score_inf(swarm_metrics):
    m = swarm_metrics
    v = np.asarray(O.value(m, nan_above_31_newtons))
    assert m.peak_force[0] > 31.0 and v[0] == np.inf  # NaN from the formula
    assert m.failed[2] and v[2] == np.inf  # the failed run, whatever the formula says
    np.testing.assert_array_equal(np.asarray(O.value(m, O.itae))[:2], m.itae[:2])


def test_tune_takes_the_ise_fast_path_and_traces_user_objectives():
    from jaxforce.tune import fitness_fns, swarm_ise

    assert fitness_fns(O.ise)[0] is swarm_ise  # "ise": the vmapped ise tune always used
    # a user objective goes through jit, vmap and the PSO scan (traced, not compiled: cheap)
    out = jax.eval_shape(
        lambda key: jf.tune(SHORT, key, 6, 3, objective=nan_above_31_newtons), jax.random.key(0)
    )
    assert out.params.shape == (3,) and out.fitness.shape == ()
