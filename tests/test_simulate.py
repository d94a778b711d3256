"""The closed loop against physics: analytic steady state, the ideal-follower 2nd-order response,
finite differences, batching, dtypes, failure handling and compile-once."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxforce as jf
from jaxforce.simulate import _ise, _simulate
from jaxforce.tune import CHUNK, swarm_ise

SHORT = jf.Task(duration=0.4)  # contact starts at ~0.17 s
GOOD = np.array([0.1, 13.0, 0.8])  # near the PSO optimum at k_env = 500


@pytest.fixture(scope="module")
def paper_run():
    old = jax.config.read("jax_enable_x64")
    jax.config.update("jax_enable_x64", True)
    traj = jf.simulate(jnp.array([0.1, 13.0, 50.0]), jf.Task())
    jax.config.update("jax_enable_x64", old)
    return jax.tree.map(np.asarray, traj)


def _tool_rotations(traj):
    robot = jf.puma560()
    return np.asarray(jax.vmap(lambda q: jf.fk(robot, q)[:3, :3])(jnp.asarray(traj.q)))


def test_free_motion_tracks_the_ramp_and_holds_the_other_axes(paper_run):
    t = paper_run
    before = t.t < 0.125  # ramp still moving, force reference off
    assert np.all(t.f[before] == 0.0)
    # With velocity feedforward the joint error obeys ë + K2 ė + K1 e = −q̈_d: a velocity step v
    # through the critically damped joints 2-3 (K1 = 100, K2 = 20, ω = 10) lags by v t e^(−ωt),
    # at most v / (e ω) = 29 mm. The tool lags about that much, never more.
    lag = t.x_ref[before] - t.tool[before, 0]
    bound = 0.8 / (np.e * 10.0)
    assert 0.8 * bound < np.max(lag) < 1.1 * bound
    assert np.max(np.abs(t.tool[:, 1] - (-0.1501))) < 1e-3
    assert np.max(np.abs(t.tool[:, 2] - 0.0)) < 1e-3


def _max_rotation_angle(R):
    cos = (np.einsum("nji,ji->n", R, R[0]) - 1.0) / 2.0
    return float(np.max(np.arccos(np.clip(cos, -1.0, 1.0))))


def test_orientation_is_held_with_full_feedforward_and_swings_with_the_paper_wrist_gains(paper_run, x64):
    # the horizon of the stiff-inner-loop test below (duration and feedforward are static, the
    # gains are leaves): one compiled program for both
    full = jf.simulate(jnp.array([0.1, 13.0, 50.0]), jf.Task(duration=1.0, feedforward="full"))
    assert _max_rotation_angle(_tool_rotations(full)) < 2e-3
    # With velocity feedforward the wrist (K1 = 10, K2 = 1: ω = 3.16 rad/s, ζ = 0.16) lags the
    # counter-rotation the approach needs and rings for seconds (decay time 1/(ζω) = 2 s). The tool
    # point is the wrist centre, so its position is unaffected (checked above) — a property of
    # the paper's gains, not an IK error: the same IK output tracked with "full" holds < 2 mrad.
    swing = _max_rotation_angle(_tool_rotations(paper_run))
    assert 0.02 < swing < 0.5


def test_steady_state_force_and_position_are_analytic(paper_run):
    t, k, k_env, f_d = paper_run, 50.0, 500.0, 30.0
    f_ss = k_env * f_d / (k_env + k)  # impedance and wall springs in series, x_goal = x_wall (docs/model.md)
    np.testing.assert_allclose(t.f[-1], f_ss, rtol=2e-3)
    np.testing.assert_allclose(t.tool[-1, 0], 0.6 + t.f[-1] / k_env, atol=1e-6)


def test_stiff_inner_loop_matches_the_closed_form_second_order_response(x64):
    m, b, k, k_env, c, f_d = 0.2, 20.0, 100.0, 500.0, 0.2, 30.0
    stiff = jf.Task(duration=1.0, K1=(4e4,) * 6, K2=(400.0,) * 6, feedforward="full")
    traj = jf.simulate(jnp.array([m, b, k]), stiff)
    t0 = 0.125  # the ramp reaches x_goal = x_wall: the force reference switches on
    # ideal follower, x = x_wall + Δx: state [Δx, Δẋ, f_r], f = k_env Δx
    A = np.array([[0, 1, 0], [-(k + k_env) / m, -b / m, 1 / m], [0, 0, -1 / c]])
    B = np.array([0, 0, f_d / c])
    aug = np.zeros((4, 4))
    aug[:3, :3], aug[:3, 3] = A, B
    ts = np.asarray(traj.t)
    after = ts >= t0 + 0.02
    ideal = np.array(
        [k_env * np.asarray(jax.scipy.linalg.expm(jnp.asarray(aug * (tt - t0))))[0, 3] for tt in ts[after]]
    )
    assert np.max(np.abs(np.asarray(traj.f)[after] - ideal)) < 0.02 * f_d


def test_vmapped_ise_equals_the_loop_and_float32_is_close(x64):
    P = np.exp(np.random.default_rng(0).uniform(np.log(0.1), np.log(200.0), (64, 3)))
    # swarm_ise pads 61 particles to 64 (tune.LANES) with copies of the first: no value changes
    batched = np.asarray(jax.jit(swarm_ise)(jnp.asarray(P[:61]), SHORT))
    looped = np.array([float(jf.ise(p, SHORT)) for p in P[:61]])
    np.testing.assert_allclose(batched, looped, rtol=1e-10)
    # ... nor does running it 24 particles at a time (3 slices of 24, the last padded), bit for bit
    sliced = jax.jit(functools.partial(swarm_ise, chunk=24))(jnp.asarray(P[:61]), SHORT)
    np.testing.assert_array_equal(np.asarray(sliced), batched)
    finite = np.isfinite(looped)
    assert finite.sum() > 32
    f32 = np.asarray(jax.jit(swarm_ise)(jnp.asarray(P[:61], jnp.float32), SHORT))
    assert f32.dtype == np.float32
    ok = finite & (looped < 1e4)
    np.testing.assert_allclose(f32[ok], looped[ok], rtol=1e-3)  # measured: at most 9.2e-5 (60 runs)


def test_swarm_ise_runs_a_large_swarm_on_a_cpu_in_slices_of_at_most_chunk():
    # 2 · CHUNK + 8 particles on one CPU device: three slices (lax.map, a scan of length 3) of
    # 672 (a multiple of tune.LANES); traced only
    jaxpr = jax.make_jaxpr(lambda p: swarm_ise(p, SHORT))(jnp.ones((2 * CHUNK + 8, 3)))
    scans = [e for e in jaxpr.jaxpr.eqns if e.primitive.name == "scan"]
    assert [e.params["length"] for e in scans] == [3]
    assert scans[0].invars[-1].aval.shape == (3, 672, 3)
    with pytest.raises(ValueError, match=r"chunk must be None or an integer >= 1 \(particles per"):
        swarm_ise(jnp.ones((8, 3)), SHORT, chunk=0)


def test_forward_mode_derivative_matches_central_differences(x64):
    # jax.jvp of ise takes the forward-sensitivity rule (reverse mode: test_grad_default_emitters)
    p, d = jnp.array([0.1, 13.0, 0.8]), jnp.array([0.3, -0.5, 0.8])
    value, slope = jax.jvp(lambda q: jf.ise(q, SHORT), (p,), (d,))
    e = 1e-6
    fd = (float(jf.ise(p + e * d, SHORT)) - float(jf.ise(p - e * d, SHORT))) / (2 * e)
    assert float(value) > 0.0  # in contact: a non-trivial derivative
    np.testing.assert_allclose(float(value), float(jf.ise(p, SHORT)), rtol=1e-12)
    np.testing.assert_allclose(float(slope), fd, rtol=1e-4)


# Rows of (m, b, k) and k_env, float32: four params outside the range and GOOD at 500 N/m, then
# GOOD at three stiffnesses. The two tests below share its shapes, so each of these programs (with
# and without the range rule) compiles once.
ROWS = (
    jnp.array([[0.1, 13.0, -0.8], [0.0, 13.0, 0.8], [0.1, -1.0, 0.8], [0.1, jnp.nan, 0.8]] + [GOOD] * 4),
    jnp.array([500.0] * 5 + [250.0, 500.0, 1000.0]),
)
_ise_rows = jax.jit(jax.vmap(lambda p, k: jf.ise(p, SHORT.replace(k_env=k))))
_raw_ise_rows = jax.jit(jax.vmap(lambda p, k: _ise(p, SHORT.replace(k_env=k))))  # no range rule


def test_vmap_over_stiffness():
    out = _ise_rows(*ROWS)[5:]
    for k, v in zip(ROWS[1][5:], out):
        np.testing.assert_allclose(v, jf.ise(GOOD, SHORT.replace(k_env=float(k))), rtol=1e-4)


def test_nan_producing_params_give_inf_not_nan():
    # Concrete ones are refused; the unchecked loop (traced params, as in the PSO) scores them +inf.
    for p in ([-1.0, 10.0, 10.0], [0.0, 10.0, 10.0], [1e-6, 1e-6, -1e6]):
        with pytest.raises(ValueError, match=r"params \(m, b, k\) must be finite with m > 0"):
            jf.ise(np.array(p), SHORT)
        assert float(_ise(jnp.array(p), SHORT)) == np.inf
    traj = _simulate(jnp.array([-1.0, 10.0, 10.0]), SHORT)
    assert bool(traj.failed) and float(jf.metrics(traj)["ise"]) == np.inf


def test_numeric_task_changes_do_not_recompile():
    jf.ise(GOOD, SHORT)
    size = _ise._cache_size()
    for task in (
        SHORT.replace(k_env=1234.0),
        SHORT.replace(x_wall=0.61, f_desired=20.0),
        SHORT.replace(K1=(900.0, 100, 100, 10, 10, 10)),
    ):
        jf.ise(GOOD, task)
    assert _ise._cache_size() == size
    jf.ise(GOOD, SHORT.replace(duration=0.3))
    assert _ise._cache_size() == size + 1


def test_metrics_of_a_hand_made_trajectory():
    n, dt = 1000, 1e-3
    t = np.arange(n) * dt
    f_ref = np.where(t >= 0.1, 30.0, 0.0)
    f = np.where(t >= 0.2, 30.0, 0.0)
    f[300] = 36.0  # one 20 % spike, after which it stays put
    traj = jf.Trajectory(
        t=jnp.asarray(t),
        q=None,
        qd=None,
        tool=jnp.zeros((n, 3)) + 0.61,
        x=jnp.zeros(n) + 0.61,
        x_ref=None,
        x_cmd=None,
        f=jnp.asarray(f),
        f_ref=jnp.asarray(f_ref),
        tau=None,
        f_measured=None,
        k_hat=None,
        f_desired=jnp.asarray(30.0),
        x_wall=jnp.asarray(0.6),
        wall_normal=jnp.array([1.0, 0.0, 0.0]),
        failed=jnp.asarray(False),
    )
    m = jf.metrics(traj)
    np.testing.assert_allclose(float(m["ise"]), 900.0 * 0.1 + 36.0 * dt, rtol=1e-5)
    np.testing.assert_allclose(float(m["overshoot_pct"]), 20.0, rtol=1e-5)
    np.testing.assert_allclose(float(m["settling_time"]), 0.301 - 0.1, rtol=1e-4)
    np.testing.assert_allclose(float(m["contact_time"]), 0.2, rtol=1e-6)
    assert float(m["steady_state_error"]) == 0.0 and float(m["final_x"]) == pytest.approx(0.61)


def test_params_shape_is_checked():
    with pytest.raises(ValueError, match="params"):
        jf.ise(np.ones(2), SHORT)


def test_traced_params_outside_the_range_score_inf_as_documented():
    traced = _ise_rows(*ROWS)
    assert np.all(np.isinf(np.asarray(traced[:4])))
    raw = _raw_ise_rows(*ROWS)  # the same runs without the range rule
    assert float(traced[4]) == float(raw[4]) and np.isfinite(float(raw[4]))  # in range: the same bits
    assert not np.all(np.isinf(np.asarray(raw[:4])))  # what the rule changes: a negative k ran finite
