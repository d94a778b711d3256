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


def test_time_to_force_is_the_first_sample_within_two_percent_of_f_d(swarm_metrics):
    m = swarm_metrics
    for i in range(2):
        traj = jax.tree.map(np.asarray, jf.simulate(PARAMS[i], SHORT))
        reached = np.flatnonzero(traj.f >= 0.98 * float(SHORT.f_desired))
        expected = traj.t[reached[0]] if reached.size else SHORT.duration  # the horizon if never
        # two programs round the force differently: a crossing may move by one step
        assert abs(float(m.time_to_force[i]) - float(expected)) <= SHORT.dt * 1.01, (i, expected)
    assert float(m.time_to_force[0]) < 0.4  # the stiff gains reach 30 N within the horizon


def test_constrained_scores_feasible_runs_by_the_objective_and_the_others_above_them_by_violation(
    swarm_metrics,
):
    c = O.Constrained("ise", (("overshoot_pct", "<=", 2.0), ("time_to_force", "<=", 0.5)))
    m = jax.tree.map(lambda x: x[0], swarm_metrics)
    f32 = np.float32
    ok = m._replace(ise=f32(4.0), overshoot_pct=f32(1.0), time_to_force=f32(0.3))
    assert float(c(ok)) == 4.0
    # by hand: 3 % against 2 % is 50 % over; 0.6 s against 0.5 s is 20 % over
    one = ok._replace(overshoot_pct=f32(3.0))
    both = one._replace(time_to_force=f32(0.6))
    assert float(c(one)) == pytest.approx(1e4 + 0.5, abs=2e-3)  # float32 at 1e4: steps of 1e-3
    assert float(c(both)) == pytest.approx(1e4 + 0.7, abs=2e-3)
    # feasibility first: a feasible run with a large ISE beats an infeasible run with none
    assert float(c(ok._replace(ise=f32(900.0)))) < float(c(one._replace(ise=f32(0.0))))
    at_least = O.Constrained("itae", (("steady_force", ">=", 29.0),))
    assert float(at_least(ok._replace(steady_force=f32(29.5)))) == float(ok.itae)
    assert float(at_least(ok._replace(steady_force=f32(14.5)))) == pytest.approx(1e4 + 0.5, abs=2e-3)
    # on the runs themselves: the stiff gains overshoot by more than 2 %, so they score above 1e4
    assert float(O.value(m, c)) > 1e4 and float(m.overshoot_pct) > 2.0


@pytest.mark.parametrize(
    "args, match",
    [
        (("ise", ()), "non-empty"),
        (("ise", (("overshoot", "<=", 2.0),)), "field must be one of"),
        (("ise", (("overshoot_pct", "<", 2.0),)), "op must be one of"),
        (("ise", (("overshoot_pct", "<=", float("nan")),)), "finite number"),
        (("isee", (("overshoot_pct", "<=", 2.0),)), "objective must be one of"),
    ],
)
def test_bad_constraints_raise_naming_the_part(args, match):
    with pytest.raises(ValueError, match=match):
        O.Constrained(*args)
