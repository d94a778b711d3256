"""The 6-D admittance, the force PI and the sensor low-pass against closed forms and replays.

Two Task structures, each compiled once in float64 with a short horizon: the paper's wall with
the low-pass and the PI (their numbers are leaves: neutral and active runs share a program),
and a sliding task (a 3 cm line on the paper's plane, friction µ a leaf: frictionless and
frictional runs share a program) with x, y and z selected. The comparison with an Admittance
selecting the normal alone compiles a third (the slow tier).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

import jaxforce as jf
from jaxforce import control, loop
from jaxforce.task import Admittance, ForcePI, Sensor

PAPER = (1.0, 50.0, 100.0)  # (m, b, k) on the normal
SHORT = dict(duration=0.3)  # contact at 0.125 s
ALPHA, K_P, K_I, LIMIT = 0.2, 0.8, 40.0, 1.5  # a low-pass and a PI whose clamp engages

STIFF = dict(K1=(4e4,) * 6, K2=(400.0,) * 6, feedforward="full", ref_time_constant=0.02)
LINE = jf.Line((0.6, -0.1201, 0.0), speed=0.1, accel=4.0)  # along +y on the plane x = 0.6
SLIDE_PARAMS = (0.1, 15.5, 100.0)
MASS = (10.0, 20.0, 1.0, 1.0, 1.0, 1.0)  # heavy: the friction loop (docs/model.md)
DAMPING = (400.0, 600.0, 1.0, 1.0, 1.0, 1.0)
STIFFNESS = (1000.0, 500.0, 1.0, 1.0, 1.0, 1.0)
XYZ = (True, True, True, False, False, False)
Z_ONLY = (False, False, True, False, False, False)


def _wall(alpha=ALPHA, k_p=K_P, k_i=K_I, **changes):
    return jf.Task(
        **SHORT,
        sensor=Sensor(filter_coefficient=alpha),
        force_pi=ForcePI(k_p, k_i, LIMIT),
        **changes,
    )


def _slide(mu):
    adm = Admittance(MASS, DAMPING, STIFFNESS, selected_axes=XYZ)
    return jf.Task(
        duration=0.6, settle=0.15, path=LINE, friction=jf.Friction(mu, 1e-3), admittance=adm, **STIFF
    )


@pytest.fixture(scope="module")
def f64():
    old = jax.config.read("jax_enable_x64")
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", old)


def _wall_runs(**extra):
    out = {}
    for leaves, (alpha, k_p, k_i) in (("neutral", (1.0, 1.0, 0.0)), ("active", (ALPHA, K_P, K_I))):
        task = _wall(alpha, k_p, k_i, **extra)
        out[leaves] = (task, jf.simulate(jnp.array(PAPER), task))
    return out


@pytest.fixture(scope="module")
def wall_runs(f64):
    """{leaves: (Task, Trajectory)}: the one-axis filter with the low-pass and the PI, neutral and active."""
    return _wall_runs()


@pytest.fixture(scope="module")
def z_only_runs(f64):
    """The same with an Admittance selecting the normal alone (another structure: the slow tier)."""
    return _wall_runs(admittance=Admittance((1.0,) * 6, (1.0,) * 6, (1.0,) * 6, selected_axes=Z_ONLY))


@pytest.fixture(scope="module")
def slide_runs(f64):
    return {mu: (_slide(mu), jf.simulate(jnp.array(SLIDE_PARAMS), _slide(mu))) for mu in (0.0, 0.3)}


def _step_response(m, b, k, u, t):
    """Returns (x, ẋ) of m ẍ + b ẋ + k x = u from rest at times t (closed forms)."""
    if k == 0 and b == 0:
        return u * t**2 / (2 * m), u * t / m
    if k == 0:
        a = b / m
        return u / b * (t - (1 - np.exp(-a * t)) / a), u / b * (1 - np.exp(-a * t))
    disc = b * b - 4 * m * k
    wn = math.sqrt(k / m)
    if abs(disc) < 1e-12 * b * b:  # critically damped
        return u / k * (1 - np.exp(-wn * t) * (1 + wn * t)), u / k * wn**2 * t * np.exp(-wn * t)
    if disc < 0:
        zeta = b / (2 * math.sqrt(m * k))
        wd = wn * math.sqrt(1 - zeta**2)
        decay = np.exp(-zeta * wn * t)
        x = u / k * (1 - decay * (np.cos(wd * t) + zeta * wn / wd * np.sin(wd * t)))
        return x, u / k * decay * wn**2 / wd * np.sin(wd * t)
    s1, s2 = (-b + math.sqrt(disc)) / (2 * m), (-b - math.sqrt(disc)) / (2 * m)
    x = u / k * (1 + (s2 * np.exp(s1 * t) - s1 * np.exp(s2 * t)) / (s1 - s2))
    return x, u / k * s1 * s2 * (np.exp(s1 * t) - np.exp(s2 * t)) / (s1 - s2)


def test_each_axis_of_the_6d_filter_is_the_exact_zoh_of_its_continuous_dynamics(f64):
    # six regimes: underdamped, overdamped, the normal (params), critically damped, a damper, a mass
    mass = (1.0, 1.0, 9.0, 0.5, 2.0, 3.0)
    damping = (2.0, 50.0, 9.0, 4.0, 10.0, 0.0)
    stiffness = (100.0, 100.0, 9.0, 8.0, 0.0, 0.0)
    params = jnp.array([1.0, 2.0 * math.sqrt(1.0 * 250.0) * 0.3, 250.0])  # ζ = 0.3 on z
    task = jf.Task(admittance=Admittance(mass, damping, stiffness, selected_axes=(True,) * 6))
    zoh = list(loop.admittance_consts(task, jnp.float64).zoh)
    assert zoh[2] is None  # the normal is the params' filter:
    zoh[2] = loop._zoh_tuple(*control.impedance_zoh(params, task.dt))
    rows = [(mass[i], damping[i], stiffness[i]) for i in range(6)]
    rows[2] = tuple(float(v) for v in params)
    n, u = 400, 3.0
    t = task.dt * np.arange(1, n + 1)
    for i, (m, b, k) in enumerate(rows):
        p00, p01, p10, p11, g0, g1 = (float(v) for v in zoh[i])
        x = v = 0.0
        xs, vs = [], []
        for _ in range(n):
            x, v = p00 * x + p01 * v + g0 * u, p10 * x + p11 * v + g1 * u
            xs.append(x)
            vs.append(v)
        x_true, v_true = _step_response(m, b, k, u, t)
        scale = max(np.max(np.abs(x_true)), 1e-3)
        np.testing.assert_allclose(xs, x_true, rtol=0, atol=1e-12 * scale, err_msg=f"axis {i} position")
        vscale = max(np.max(np.abs(v_true)), 1e-3)
        np.testing.assert_allclose(vs, v_true, rtol=0, atol=1e-12 * vscale, err_msg=f"axis {i} speed")


def test_the_paper_filter_is_the_normal_axis_alone(wall_runs, z_only_runs):
    for leaves in ("neutral", "active"):
        _, a = wall_runs[leaves]
        _, b = z_only_runs[leaves]
        for field in ("f", "f_ref", "x_cmd", "f_measured", "tool"):
            np.testing.assert_allclose(getattr(b, field), getattr(a, field), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(b.q, a.q, rtol=0, atol=1e-12)
        # τ holds q̈_d, a second difference of the IK's q_d over dt² = 1e-6 s²: a rounding-level
        # difference in q_d (the surface code adds the offset to c_ref, the wall's to the held point)
        # shows at 1e6 times its size
        np.testing.assert_allclose(b.tau, a.tau, rtol=1e-9, atol=1e-9)
        offset = np.asarray(b.offset)
        np.testing.assert_array_equal(offset[:, [0, 1, 3, 4, 5]], 0.0)  # unselected: at the reference
        np.testing.assert_allclose(offset[:, 2], np.asarray(a.x_cmd) - np.asarray(a.x_ref), atol=1e-15)


def test_the_low_pass_is_the_exponential_smoothing_recurrence(wall_runs):
    _, traj = wall_runs["active"]
    f, y, prev = np.asarray(traj.f), [], 0.0
    for u in f:  # y_k = α u_k + (1 − α) y_{k−1}, y_{−1} = 0 (no delay, no noise)
        prev = ALPHA * u + (1 - ALPHA) * prev
        y.append(prev)
    np.testing.assert_allclose(traj.f_measured, y, rtol=0, atol=1e-12)
    assert float(control.low_pass(1.0, 7.0, 3.0)) == 7.0 and float(control.low_pass(0.0, 7.0, 3.0)) == 3.0


def test_the_force_pi_integrates_the_error_and_clamps_its_contribution(wall_runs):
    task, traj = wall_runs["active"]
    e = np.asarray(traj.f_ref) - np.asarray(traj.f_measured)
    phi, gamma = (np.asarray(a) for a in control.impedance_zoh(jnp.array(PAPER), task.dt))
    integral, dx, clamped, offsets = 0.0, np.zeros(2), 0, []
    for err in e:  # by hand: I ← clip(I + k_i e dt, ±limit), u = k_p e + I, then eq. 16's ZOH
        raw = integral + K_I * err * task.dt
        integral = min(max(raw, -LIMIT), LIMIT)
        clamped += raw != integral
        dx = phi @ dx + gamma * (K_P * err + integral)
        offsets.append(dx[0])
    assert clamped > 10  # the anti-windup clamp engaged
    np.testing.assert_allclose(np.asarray(traj.x_cmd) - np.asarray(traj.x_ref), offsets, rtol=0, atol=1e-13)
    u, i_new = control.force_pi(2.0, 1.4, 0.5, 10.0, 1.5, 0.01)  # 1.4 + 10·2·0.01 = 1.6 -> 1.5
    assert float(i_new) == 1.5 and float(u) == pytest.approx(0.5 * 2.0 + 1.5, abs=1e-15)


def test_on_a_frictionless_plane_the_tangential_axes_see_no_force(slide_runs):
    _, traj = slide_runs[0.0]
    offset, wrench = np.asarray(traj.offset), np.asarray(traj.wrench)
    assert np.max(np.abs(offset[:, :2])) <= 1e-12 and np.max(np.abs(wrench[:, :2])) <= 1e-12
    assert np.max(np.abs(offset[:, 3:])) == 0.0 and np.max(np.abs(wrench[:, 3:])) == 0.0  # moments
    assert not bool(traj.failed) and np.max(np.asarray(traj.f)) > 10.0


def test_with_friction_the_travel_axis_reads_the_friction_force_and_yields_to_it(slide_runs, f64):
    task, traj = slide_runs[0.3]
    frame = np.asarray(traj.frame)
    np.testing.assert_allclose(frame[:, 0], np.broadcast_to([0.0, 1.0, 0.0], frame[:, 0].shape), atol=1e-15)
    sliding = np.asarray(traj.phase) == 2
    # the friction force from the state: µ f_n tanh(|v_t|/v_s), v = J(q) q̇ at the tool point
    J = jax.vmap(lambda q: jf.jacobian(task.robot, q))(jnp.asarray(traj.q)[sliding])
    v = np.einsum("kij,kj->ki", np.asarray(J)[:, :3], np.asarray(traj.qd)[sliding])
    n = np.asarray(traj.normal)[sliding]
    v_t = v - np.sum(v * n, axis=1, keepdims=True) * n
    speed = np.linalg.norm(v_t, axis=1)
    f_n = np.asarray(traj.f)[sliding]
    friction = 0.3 * f_n * np.tanh(speed / 1e-3)
    wrench = np.asarray(traj.wrench)[sliding]
    # the tool drags the part along its travel (+t1): the sensor reads +friction on x
    w_t = wrench[:, :1] * frame[sliding, 0] + wrench[:, 1:2] * frame[sliding, 1]
    np.testing.assert_allclose(np.linalg.norm(w_t, axis=1), friction, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(w_t, friction[:, None] * v_t / speed[:, None], rtol=1e-9, atol=1e-9)
    # while the tool moves (|v_t| > 10 v_s) the friction is along the travel, +x; as it starts
    # (|v_t| ~ v_s) the regularised friction flips with the tool's jitter (docs/model.md)
    moving = speed > 1e-2
    assert moving.sum() > 100
    np.testing.assert_allclose(wrench[moving, 0], friction[moving], rtol=1e-6)
    assert np.max(np.abs(wrench[moving, 1])) < 1e-3 * np.max(wrench[moving, 0])
    # and the x and y axes are their ZOH of −w (replayed from the record), x yields backwards
    adm = task.admittance
    for i in (0, 1):
        p = jnp.array([adm.mass[i], adm.damping[i], adm.stiffness[i]])
        phi, gamma = (np.asarray(a) for a in control.impedance_zoh(p, task.dt))
        s, out = np.zeros(2), []
        for w in np.asarray(traj.wrench)[:, i]:
            s = phi @ s + gamma * -w
            out.append(s[0])
        np.testing.assert_allclose(np.asarray(traj.offset)[:, i], out, rtol=0, atol=1e-12)
    last = np.where(sliding)[0][np.where(moving)[0][-1]]  # the end of the cruise: yielded backwards
    assert np.asarray(traj.offset)[last, 0] < -1e-3


def test_the_space_searches_the_admittance_axes_the_pi_and_the_filter():
    adm = Admittance(MASS, DAMPING, STIFFNESS, selected_axes=XYZ)
    task = jf.Task(admittance=adm, sensor=Sensor(filter_coefficient=0.5), force_pi=ForcePI(1.0, 1.0))
    space = jf.Space(
        m=(0.1, 10.0),
        b=(1.0, 100.0),
        k=(1.0, 1000.0),
        mass_x=(0.1, 10.0),
        damping_x=(1.0, 100.0),
        stiffness_x=(1.0, 1e4),
        mass_y=(0.1, 10.0),
        damping_y=(1.0, 100.0),
        stiffness_y=(1.0, 1e4),
        ramp_slope=(0.2, 2.0, "linear"),
        bandwidth_scale=(0.5, 2.0),
        k_i=(0.1, 10.0),
        filter_coefficient=(0.05, 1.0),
    )
    space.check(task)
    x = np.array([2.0, 20.0, 200.0, 3.0, 30.0, 300.0, 4.0, 40.0, 400.0, 0.7, 1.5, 2.5, 0.25])
    params, resolved = space.resolve(x, task)
    np.testing.assert_array_equal(params, [2.0, 20.0, 200.0])
    np.testing.assert_array_equal(resolved.admittance.mass[:2], [3.0, 4.0])
    np.testing.assert_array_equal(resolved.admittance.damping[:2], [30.0, 40.0])
    np.testing.assert_array_equal(resolved.admittance.stiffness[:2], [300.0, 400.0])
    assert resolved.k_i == 2.5 and resolved.filter_coefficient == 0.25 and resolved.ramp_slope == 0.7
    np.testing.assert_allclose(resolved.K1, np.asarray(task.K1) * 1.5**2)
    # the traced path (what the vmapped fitness runs) writes the same leaves
    p2, traced = jax.jit(lambda v: space.apply(v, task))(jnp.asarray(x))
    np.testing.assert_allclose(np.asarray(traced.admittance.stiffness), resolved.admittance.stiffness)
    assert float(traced.k_i) == 2.5 and float(traced.filter_coefficient) == 0.25


def test_export_writes_the_six_axes_and_the_franka_pi(tmp_path):
    damping = list(DAMPING)
    damping[4] = 0.0  # S = 0 carries only D = 0
    adm = Admittance(MASS, tuple(damping), (1000.0, 500.0, 1.0, 4.0, 0.0, 1.0), selected_axes=XYZ)
    task = jf.Task(admittance=adm, sensor=Sensor(filter_coefficient=0.0))
    path = tmp_path / "admittance.yaml"
    jf.export((2.0, 30.0, 200.0), task, "ros2-admittance", path)
    tree = yaml.safe_load(path.read_text())["admittance_controller"]["ros__parameters"]
    mass, stiffness = list(MASS), [1000.0, 500.0, 200.0, 4.0, 0.0, 1.0]
    mass[2], damping[2] = 2.0, 30.0  # the normal z: the params
    zeta = [d / (2 * math.sqrt(m * s)) if s > 0 else 0.0 for m, d, s in zip(mass, damping, stiffness)]
    assert tree["admittance"]["mass"] == mass and tree["admittance"]["stiffness"] == stiffness
    assert tree["admittance"]["damping_ratio"] == zeta
    assert tree["admittance"]["selected_axes"] == list(XYZ)
    assert tree["ft_sensor"]["filter_coefficient"] == 0.0  # α = 0 is kept, not read as "off"
    franka = jf.Task(robot=jf.panda(), f_desired=12.0, force_pi=ForcePI(0.5, 1.25))
    assert jf.export((1.0, 30.0, 100.0), franka, "franka-force") == pytest.approx(
        {"desired_mass": 12.0 / 9.81, "k_p": 0.5, "k_i": 1.25}, abs=0
    )


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: Admittance((-1.0,) + MASS[1:], DAMPING, STIFFNESS), "Task.admittance.mass"),
        (lambda: Admittance(MASS[:5], DAMPING, STIFFNESS), "Task.admittance.mass"),
        (lambda: Admittance(MASS, (-1.0,) * 6, STIFFNESS), "Task.admittance.damping"),
        (lambda: Admittance(MASS, DAMPING, np.ones((2, 3))), "Task.admittance.stiffness"),
        (
            lambda: Admittance(MASS, DAMPING, STIFFNESS, selected_axes=(True,) * 5),
            "Task.admittance.selected_axes",
        ),
        (lambda: Admittance(MASS, DAMPING, STIFFNESS, selected_axes=(1, 1, 1, 0, 0, 0)), "selected_axes"),
        (
            lambda: Admittance(MASS, DAMPING, STIFFNESS, selected_axes=(True,) * 2 + (False,) * 4),
            "selected_axes",
        ),
        (lambda: Sensor(filter_coefficient=1.5), "Task.filter_coefficient"),
        (lambda: Sensor(filter_coefficient=-0.1), "Task.filter_coefficient"),
        (lambda: jf.Task(filter_coefficient="0.5"), "Task.filter_coefficient"),
        (lambda: ForcePI(k_i=-1.0), "Task.k_i"),
        (lambda: ForcePI(k_p=float("nan")), "Task.k_p"),
        (lambda: ForcePI(limit=0.0), "Task.pi_limit"),
        (lambda: jf.Space(m=(0.1, 1.0), b=(0.1, 1.0), k=(0.1, 1.0), mass_z=(0.1, 1.0)), "'mass_z'"),
        (lambda: jf.Space(m=(0.1, 1.0), b=(0.1, 1.0), k=(0.1, 1.0), mass_x=(0.0, 1.0, "linear")), "'mass_x'"),
        (
            lambda: jf.Space(m=(0.1, 1.0), b=(0.1, 1.0), k=(0.1, 1.0), mass_rx=(0.1, 1.0)).check(
                jf.Task(admittance=Admittance(MASS, DAMPING, STIFFNESS))
            ),
            "'rx' is not selected",
        ),
        (
            lambda: jf.Space(m=(0.1, 1.0), b=(0.1, 1.0), k=(0.1, 1.0), damping_x=(0.1, 1.0)).check(jf.Task()),
            "Task.admittance, which is off",
        ),
        (
            lambda: jf.export(
                (1.0, 30.0, 100.0),
                jf.Task(admittance=Admittance(MASS, DAMPING, (0.0,) * 6)),
                "ros2-admittance",
            ),
            "axis x",
        ),
        (
            lambda: jf.export((1.0, 30.0, 100.0), jf.Task(k_i=1.0), "ros2-admittance"),
            "Task.force_pi",
        ),
    ],
)
def test_bad_input_is_refused_naming_the_field(make, field):
    with pytest.raises(ValueError, match=field.replace("(", r"\(").replace(".", r"\.")):
        make()


def test_a_task_file_gives_the_admittance_and_the_pi():
    from jaxforce import taskfile

    task = taskfile.task_from_dict(
        {
            "admittance": {
                "type": "Admittance",
                "mass": list(MASS),
                "damping": list(DAMPING),
                "stiffness": list(STIFFNESS),
                "selected_axes": list(XYZ),
            },
            "force_pi": {"type": "ForcePI", "k_i": 2.0, "limit": 5.0},
            "filter_coefficient": 0.3,
        }
    )
    assert task.admittance.selected_axes == XYZ and list(task.admittance.mass) == list(MASS)
    assert (task.k_p, task.k_i, task.pi_limit, task.filter_coefficient) == (1.0, 2.0, 5.0, 0.3)


def test_a_tune_over_an_eleven_dimensional_space_returns_values_in_bounds_scored_as_resolved(f64):
    # the 6-D admittance's translational numbers, ramp_slope and a joint-bandwidth scale
    space = jf.Space(
        m=(0.1, 10.0),
        b=(1.0, 100.0),
        k=(1.0, 1000.0),
        mass_x=(4.0, 40.0),
        damping_x=(10.0, 1000.0),
        stiffness_x=(100.0, 1e4),
        mass_y=(4.0, 40.0),
        damping_y=(10.0, 1000.0),
        stiffness_y=(100.0, 1e4),
        ramp_slope=(0.5, 1.5, "linear"),
        bandwidth_scale=(0.7, 1.4),
    )
    task = _slide(0.3)
    result = jf.tune(task, jax.random.key(0), 8, 2, space=space)
    x = np.array([float(result.values[name]) for name in space.names])
    assert np.all(x >= space.lower) and np.all(x <= space.upper)
    params, resolved = space.resolve(result.values, task)
    np.testing.assert_allclose(float(jf.ise(params, resolved)), float(result.fitness), rtol=1e-9)
