"""Each stage of ``loop.step`` against a hand-derived value or an identity, one step at a time."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxforce as jf
from jaxforce import integrators, loop
from jaxforce.simulate import _cast

PARAMS = jnp.array([0.5, 30.0, 50.0])


def _setup(task, params=PARAMS):
    params = jnp.asarray(params, jnp.float64)
    task = _cast(task, jnp.float64)
    consts = loop.prepare(params, task)
    return params, task, consts, loop.init(params, task, consts)


def _pressed(task, consts, state, depth, sideways=(0.0, 0.0, 0.0)):
    """Returns ``state`` with the arm moved so the tool is ``depth`` past the wall and ``sideways``
    off the start line (one IK solve)."""
    R0 = consts.R0
    p = np.asarray(consts.p_tangent) + (float(task.x_wall) + depth) * np.asarray(consts.normal)
    p = p + np.asarray(sideways)
    T = jnp.asarray(jf.fk(task.robot, jnp.stack(state.q))).at[:3, :3].set(jnp.asarray(R0)).at[:3, 3].set(p)
    q, residual = jf.ik(task.robot, T, jnp.stack(state.q), iters=60)
    assert float(residual) < 1e-10
    return state._replace(q=tuple(q))


def test_semi_implicit_euler_and_rk4_on_a_harmonic_oscillator():
    w, dt = 3.0, 0.01

    def accel(q, qd, t):
        return (-w * w * q[0],)

    q, qd = (1.0,), (0.0,)
    q1, qd1 = integrators.semi_implicit_euler(accel, q, qd, 0.0, dt, accel(q, qd, 0.0))
    assert qd1[0] == pytest.approx(-w * w * dt) and q1[0] == pytest.approx(1.0 - w * w * dt * dt)
    # RK4: local error O(dt^5) against the exact solution cos(wt)
    q4, qd4 = integrators.rk4(accel, q, qd, 0.0, dt, accel(q, qd, 0.0))
    assert abs(q4[0] - np.cos(w * dt)) < (w * dt) ** 5 / 100
    assert abs(qd4[0] + w * np.sin(w * dt)) < w * (w * dt) ** 5 / 100


def test_sense_gives_k_env_times_depth_along_a_tilted_normal_and_delays_the_measurement(x64):
    n = np.array([np.cos(0.3), np.sin(0.3), 0.0])
    task = jf.Task(
        wall_normal=tuple(n), x_wall=float(n @ np.array([0.6, -0.1501, 0.0])), k_env=800.0, sensor_delay=2
    )
    params, task, consts, state = _setup(task)
    pressed = _pressed(task, consts, state, 2e-3)
    frames = jf.kinematics.link_frames(task.robot, jnp.stack(pressed.q))
    s = loop.sense(task, consts, pressed, frames, jnp.asarray(0.0), jnp.asarray(0.0))
    assert float(s.x) == pytest.approx(float(task.x_wall) + 2e-3, abs=1e-12)
    assert float(s.f) == pytest.approx(800.0 * 2e-3, rel=1e-9)
    # the sensor reports the force of two steps ago (zero: at rest before), then shifts the line
    assert float(s.f_meas) == 0.0 and [float(v) for v in s.f_past] == [0.0, pytest.approx(1.6)]


def test_sense_adds_the_keyed_noise_of_the_step(x64):
    key = jax.random.key(7)
    params, task, consts, state = _setup(jf.Task(force_noise_std=0.5, noise_key=key))
    frames = jf.kinematics.link_frames(task.robot, jnp.stack(state.q))
    k = jnp.asarray(3.0)
    s = loop.sense(task, consts, state, frames, k, k * task.dt)
    expected = 0.5 * float(jax.random.normal(jax.random.fold_in(key, 3), (), jnp.float64))
    assert float(s.f) == 0.0 and float(s.f_meas) == pytest.approx(expected, rel=1e-12)


def test_outer_filters_the_reference_and_steps_the_impedance_filter_by_its_exact_zoh(x64):
    params, task, consts, state = _setup(jf.Task())
    m, b, k = map(float, PARAMS)
    state = state._replace(on=jnp.array(True), dx=(jnp.asarray(1e-3), jnp.asarray(-0.01)))
    sensed = loop.Sensed((0.6, -0.1501, 0.0), jnp.asarray(0.601), jnp.asarray(4.0), jnp.asarray(5.0), None)
    out = loop.outer(task, consts, state, sensed, jnp.asarray(0.05))
    beta = 1.0 - np.exp(-1e-3 / 0.2)
    assert float(out.f_ref) == pytest.approx(beta * 30.0, rel=1e-12)
    assert float(out.ise) == pytest.approx((beta * 30.0 - 4.0) ** 2 * 1e-3, rel=1e-12)
    assert float(out.x_ref) == pytest.approx(0.5 + 0.8 * 0.05, rel=1e-12)
    # exact ZOH of m Δẍ + b Δẋ + k Δx = e by the eigen-decomposition of the 2x2 system
    Ac = np.array([[0.0, 1.0], [-k / m, -b / m]])
    lam, V = np.linalg.eig(Ac)
    Phi = (V @ np.diag(np.exp(lam * 1e-3)) @ np.linalg.inv(V)).real
    Gamma = (V @ np.diag((np.exp(lam * 1e-3) - 1.0) / lam) @ np.linalg.inv(V) @ np.array([0.0, 1.0 / m])).real
    err = beta * 30.0 - 5.0  # the measured force drives the filter
    expected = Phi @ np.array([1e-3, -0.01]) + Gamma * err
    np.testing.assert_allclose([float(v) for v in out.dx], expected, rtol=1e-9)
    assert float(out.x_cmd) == pytest.approx(float(out.x_ref) + expected[0], rel=1e-12)


def test_inner_at_rest_on_target_commands_gravity_plus_the_wall_wrench(x64):
    params, task, consts, state = _setup(jf.Task())
    q0 = jnp.stack(state.q)
    frames = jf.kinematics.link_frames(task.robot, q0)
    q_des, qd_des, tau = loop.inner(task, consts, state, frames, consts.x_start, jnp.asarray(12.0))
    np.testing.assert_allclose(np.stack(q_des), q0, atol=1e-9)  # the start pose is an IK fixed point
    wrench = jnp.array([12.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    expected = jf.gravity_torque(task.robot, q0) + jf.jacobian(task.robot, q0).T @ wrench
    # q_d − q ~ 1e-12 rad times K1 = 1000: a residual torque of order 1e-9 N m at most
    np.testing.assert_allclose(np.stack(tau), expected, atol=1e-6)


def test_plant_of_the_controllers_own_model_realises_the_computed_acceleration(x64):
    # With the plant equal to the model and exact force sensing, computed torque cancels the
    # dynamics: the plant's q̈ equals q̈_r of eq. (13)–(15) to rounding.
    params, task, consts, state = _setup(jf.Task(k_env=900.0))
    pressed = _pressed(task, consts, state, 1e-3)
    rng = np.random.default_rng(1)
    pressed = pressed._replace(qd=tuple(jnp.asarray(rng.normal(0, 0.1, 6))))
    frames = jf.kinematics.link_frames(task.robot, jnp.stack(pressed.q))
    sensed = loop.sense(task, consts, pressed, frames, jnp.asarray(0.0), jnp.asarray(0.0))
    x_cmd = sensed.x + 1e-3
    q_des, qd_des, tau = loop.inner(task, consts, pressed, frames, x_cmd, sensed.f)
    q, qd = loop.plant(task, consts, pressed, tau, jnp.asarray(0.0), frames, sensed.f)
    qdd = (np.stack(qd) - np.stack(pressed.qd)) / task.dt
    qdd_des = (np.stack(qd_des) - np.stack(pressed.qd_des)) / task.dt
    qdd_ref = jf.control.joint_acceleration_ref(
        pressed.q, pressed.qd, q_des, qd_des, tuple(qdd_des), task.K1, task.K2, task.feedforward
    )
    np.testing.assert_allclose(qdd, np.stack(qdd_ref), rtol=1e-9, atol=1e-9)


def test_step_flags_a_tool_that_goes_sideways_out_of_the_box(x64):
    """The failure rule's other half: on the wall plane, farther than WORKSPACE_RADIUS from the
    start line (across n) fails; just inside does not."""
    params, task, consts, state = _setup(jf.Task())
    for side, fails in ((0.29, False), (0.31, True)):
        moved = _pressed(task, consts, state, 0.0, sideways=(0.0, 0.0, side))  # along z, across n = +x
        tool = np.asarray(jf.fk(task.robot, jnp.stack(moved.q)))[:3, 3]
        np.testing.assert_allclose(tool - np.asarray(consts.p_tangent), (0.6, 0.0, side), atol=1e-9)
        new, _ = loop.step(task, consts, moved, jnp.asarray(0.0))
        assert bool(new.failed) == fails, side


def test_step_flags_a_tool_that_leaves_the_workspace(x64):
    params, task, consts, state = _setup(jf.Task())
    far = _pressed(task, consts, state, -0.31)  # 0.31 m in front of the wall
    new, _ = loop.step(task, consts, far, jnp.asarray(0.0))
    assert bool(new.failed) and not bool(state.failed)


# Each option with a tolerance about 10x the relative miss measured at t = 0.8 s (float32):
# rk4 3.2e-3, full 3.8e-6, none 3.4e-6, delay 4.9e-3 (still settling), damped wall 2.8e-4.
@pytest.mark.parametrize(
    "options, rtol",
    [
        # the largest forward program (four dynamics evaluations a step): integrators.rk4 is
        # checked on an oscillator above, its closed loop in the slow tier
        pytest.param(
            dict(integrator="rk4"), 0.03, marks=pytest.mark.slow(reason="the RK4 step's closed loop")
        ),
        (dict(feedforward="full"), 4e-5),
        # without feedforward the servo lags by K2 q̇_d / K1: stiff joint gains keep that small
        (dict(feedforward="none", K1=(4e4,) * 6, K2=(400.0,) * 6), 4e-5),
        (dict(sensor_delay=3), 0.05),
        (dict(b_env=20.0), 3e-3),
    ],
    ids=["rk4", "full-feedforward", "no-feedforward-stiff-servo", "sensor-delay", "damped-wall"],
)
def test_every_step_option_settles_at_the_series_spring_force(options, rtol):
    # A stiff impedance and a fast reference: every option must reach f = k_env f_d / (k_env + k)
    # (the analytic rest point of impedance and wall springs in series; delay and wall damping
    # change the transient only).
    task = jf.Task(duration=0.8, ref_time_constant=0.05, **options)
    traj = jf.simulate(jnp.array([0.2, 20.0, 100.0]), task)
    assert not bool(traj.failed)
    np.testing.assert_allclose(float(traj.f[-1]), 500.0 * 30.0 / 600.0, rtol=rtol)


def test_batched_like_changes_no_value_and_batches_every_leaf_under_vmap():
    # The scan carry of a rollout at rest does not depend on the params; tied to them, every
    # leaf is batched under vmap (so JAX batches the scan body once), with the same values, for
    # any params (NaN ones included: select(p, x, x) is x either way).
    tree = (jnp.zeros(()), jnp.asarray(True), jnp.arange(3.0), jnp.asarray(7, jnp.int32), 2.0)
    params = jnp.array([[0.5, 30.0, 50.0], [jnp.nan, 1.0, 1.0], [jnp.inf, 0.0, 0.0]])
    out = jax.vmap(lambda p: loop.batched_like(tree, p))(params)
    for leaf, got in zip(tree[:4], out[:4]):
        assert got.shape == (3, *leaf.shape) and got.dtype == leaf.dtype
        np.testing.assert_array_equal(got, np.broadcast_to(leaf, got.shape))
    same = loop.batched_like(tree, params[0])
    assert all(jnp.array_equal(a, b) for a, b in zip(same[:4], tree[:4]))
    assert same[4] == 2.0 and isinstance(same[4], float)  # Python numbers stay compile-time constants
