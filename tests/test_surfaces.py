"""Surfaces, friction and paths: the sliding physics against closed forms and identities.

One Task structure per surface type (a stiff inner loop, "full" feedforward, a 0.6 s horizon:
approach 0.125 s, settle 0.15 s, a 3 cm line at 0.1 m/s), compiled once per module in float64;
µ is a leaf, so the frictionless and the frictional runs share a program.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxforce as jf
from jaxforce import loop, objectives, paths

STIFF = dict(K1=(4e4,) * 6, K2=(400.0,) * 6, feedforward="full", ref_time_constant=0.02)
LINE = jf.Line((0.6, -0.1201, 0.0), speed=0.1, accel=4.0)
PARAMS = (0.1, 15.5, 100.0)  # ζ = 1 against k + k_env = 600 N/m
CENTER, RADIUS = (
    np.array([0.8, -0.1501, 0.0]),
    0.2,
)  # the sphere touches the paper's wall plane below the start


def _task(mu=0.0, **changes):
    base = dict(duration=0.6, settle=0.15, path=LINE, friction=jf.Friction(mu, 1e-3), **STIFF)
    return jf.Task(**{**base, **changes})


def _sphere_task(mu):
    arc = jf.Arc(tuple(CENTER), (0.0, 0.0, 1.0), -0.15, speed=0.1, accel=4.0)
    return _task(mu, surface=jf.Sphere(tuple(CENTER), RADIUS), path=arc)


@pytest.fixture(scope="module")
def f64():
    old = jax.config.read("jax_enable_x64")
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", old)


@pytest.fixture(scope="module")
def plane_runs(f64):
    return {mu: jf.simulate(jnp.array(PARAMS), _task(mu)) for mu in (0.0, 0.3)}


@pytest.fixture(scope="module")
def sphere_runs(f64):
    return {mu: jf.simulate(jnp.array(PARAMS), _sphere_task(mu)) for mu in (0.0, 0.3)}


def test_frictionless_sliding_on_a_plane_holds_the_series_spring_force_at_constant_speed(plane_runs):
    traj, task = plane_runs[0.0], _task()
    m, b, k = PARAMS
    f_ss = task.k_env * task.f_desired / (task.k_env + k)  # docs/model.md: impedance and wall in series
    sc = loop.surface_consts(task)
    t, phase = np.asarray(traj.t), np.asarray(traj.phase)
    v, t_a, t_path = (float(x) for x in paths.timing(sc.length, LINE.speed, LINE.accel))
    assert v == pytest.approx(0.1) and t_a == pytest.approx(0.025) and t_path == pytest.approx(0.325)
    # phases from the timeline: ramp 0.1 m at 0.8 m/s, settle 0.15 s, the path's 0.325 s
    half = 0.5e-3  # the times are multiples of dt: compare half a step before each switch
    expected = sum((t >= switch - half).astype(int) for switch in (0.125, 0.275, 0.6))
    np.testing.assert_array_equal(phase, expected)
    cruise = (t > float(sc.t_slide) + t_a + 0.02) & (t < float(sc.t_slide) + t_path - t_a)
    assert cruise.sum() > 200
    speed = np.gradient(np.asarray(traj.tool)[:, 1], t)[cruise]
    np.testing.assert_allclose(speed, 0.1, rtol=2e-3)  # the tool slides at the path's speed
    np.testing.assert_allclose(np.asarray(traj.f)[cruise], f_ss, rtol=1e-2)
    assert np.max(np.abs(np.asarray(traj.f)[cruise] / f_ss - 1)) < 1e-3  # measured 4.5e-4
    # the last step, dt before the path's end, is ½ accel dt² short of it
    np.testing.assert_allclose(np.asarray(traj.ref)[-1], LINE.end - [0, 0.5 * 4.0 * 1e-6, 0], atol=1e-12)


def _tool_wrench(traj, k, surface_normal, k_env, friction):
    """The wrench of eq. (18) along ``surface_normal(p)`` and the regularised friction, computed
    here from the recorded state (q, q̇) with jf.fk and jf.jacobian."""
    robot = jf.puma560()
    q, qd = traj.q[k], traj.qd[k]
    p = np.asarray(jf.fk(robot, q))[:3, 3]
    v = np.asarray(jf.jacobian(robot, q))[:3] @ np.asarray(qd)
    n, depth = surface_normal(p)
    f_n = max(0.0, k_env * depth)
    v_t = v - (n @ v) * n
    speed = np.linalg.norm(v_t)
    mu, v_s = friction
    f_t = mu * f_n * np.tanh(speed / v_s)
    return np.concatenate([f_n * n + f_t * v_t / speed, np.zeros(3)]), f_n, f_t


def _plane_normal(p):
    return np.array([1.0, 0.0, 0.0]), p[0] - 0.6


def _sphere_normal(p):
    r = p - CENTER
    return -r / np.linalg.norm(r), RADIUS - np.linalg.norm(r)


@pytest.mark.parametrize("surface", ["plane", "sphere"])
def test_the_plant_accelerates_under_the_contact_and_friction_wrench_computed_from_the_state(
    plane_runs, sphere_runs, surface
):
    # semi-implicit Euler: q̈_k = (q̇_{k+1} − q̇_k)/dt exactly, to be compared with forward dynamics
    # under the wrench computed here: normal force along the radius (sphere) and µ f tanh(|v_t|/v_s)
    runs, normal = (plane_runs, _plane_normal) if surface == "plane" else (sphere_runs, _sphere_normal)
    robot, dt = jf.puma560(), 1e-3
    for mu, traj in runs.items():
        sliding = np.flatnonzero(np.asarray(traj.phase) == 2)
        for k in sliding[[10, len(sliding) // 2, -10]]:
            w, f_n, f_t = _tool_wrench(traj, k, normal, 500.0, (mu, 1e-3))
            assert f_n > 20.0
            np.testing.assert_allclose(float(traj.f[k]), f_n, rtol=1e-9)
            np.testing.assert_allclose(float(traj.f_t[k]), f_t, rtol=1e-9, atol=1e-12)
            qdd = np.asarray(jf.forward_dynamics(robot, traj.q[k], traj.qd[k], traj.tau[k], jnp.asarray(w)))
            recorded = (np.asarray(traj.qd[k + 1]) - np.asarray(traj.qd[k])) / dt
            np.testing.assert_allclose(recorded, qdd, rtol=1e-9, atol=1e-9 * np.max(np.abs(qdd)))
        if mu > 0:  # sliding at ~0.1 m/s >> v_s: the full Coulomb force, µ f_n
            cruise = sliding[50:-50]
            np.testing.assert_allclose(
                np.asarray(traj.f_t)[cruise], mu * np.asarray(traj.f)[cruise], rtol=1e-6
            )


def test_on_a_sphere_the_contact_normal_is_along_the_radius(sphere_runs):
    traj = sphere_runs[0.3]
    r = np.asarray(traj.tool) - CENTER
    radial = -r / np.linalg.norm(r, axis=1, keepdims=True)
    assert np.max(np.linalg.norm(np.cross(np.asarray(traj.normal), radial), axis=1)) < 1e-9
    # the reference stays on the sphere and the tool presses into it
    ref = np.asarray(traj.ref)
    np.testing.assert_allclose(np.linalg.norm(ref - CENTER, axis=1), RADIUS, rtol=1e-12)
    phase = np.asarray(traj.phase)
    depth = RADIUS - np.linalg.norm(r, axis=1)
    assert np.all(depth[phase == 2] > 0.04)


def test_a_signed_distance_plane_reproduces_the_plane(plane_runs, f64):
    plane = jf.SignedDistance(lambda p: 0.6 - p[0])
    traj = jf.simulate(jnp.array(PARAMS), _task(0.3, surface=plane))
    ref = plane_runs[0.3]
    for name in ("q", "qd", "tool", "f", "f_t", "tau", "ref", "normal"):
        a, b = np.asarray(getattr(traj, name)), np.asarray(getattr(ref, name))
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * max(1.0, np.max(np.abs(b))), err_msg=name)


def test_a_signed_distance_cylinder_reproduces_the_cylinder(f64):
    point, axis, radius = np.array([0.8, -0.1, 0.05]), np.array([0.3, 0.2, 1.0]), 0.15
    u = axis / np.linalg.norm(axis)

    def sd(p):
        rel = p - point
        return jnp.linalg.norm(rel - jnp.dot(rel, u) * u) - radius

    rng = np.random.default_rng(0)
    pts = point + rng.uniform(-0.4, 0.4, (40, 3))
    for inside in (False, True):
        closed = jf.Cylinder(tuple(point), tuple(axis), radius, inside=inside)
        given = jf.SignedDistance((lambda p: -sd(p)) if inside else sd)
        for fn in ("signed_distance", "normal", "nearest"):
            a, b = (jax.vmap(getattr(s, fn))(jnp.asarray(pts)) for s in (given, closed))
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-10, atol=1e-10, err_msg=fn)
        # the closed form itself: the nearest point is at the radius, and p lies along its normal
        c = np.asarray(closed.nearest(jnp.asarray(pts[0])))
        rel = c - point
        assert abs(np.linalg.norm(rel - (rel @ u) * u) - radius) < 1e-12
        n = np.asarray(closed.normal(jnp.asarray(pts[0])))
        assert np.linalg.norm(np.cross(pts[0] - c, n)) < 1e-12


def test_the_sliding_objectives_gradient_matches_central_differences(f64):
    task = _task(0.3)
    p0 = jnp.array(PARAMS)

    def fit(p):
        return objectives.fitness(p, task, objectives.OBJECTIVES["sliding"])

    # one directional derivative along a direction that moves all three gains (relative steps)
    direction = p0 * jnp.array([0.3, -0.5, 0.8])
    value, slope = jax.jvp(fit, (p0,), (direction,))
    h = 1e-5
    fd = (float(fit(p0 + h * direction)) - float(fit(p0 - h * direction))) / (2 * h)
    np.testing.assert_allclose(float(slope), fd, rtol=1e-4)
    assert abs(fd) > 1e-3 * float(value)  # a slope that the check can see
    m = objectives.run_metrics(p0, task)
    assert float(m.slide_duration) == pytest.approx(0.325, abs=1.5e-3)
    assert float(m.slide_time_out_of_contact) == 0.0
    assert 0 < float(m.slide_rms_force_error) <= float(m.slide_max_force_error)
    assert float(objectives.sliding(m)) == pytest.approx(float(m.ise + m.slide_ise), rel=1e-12)


def test_the_trapezoidal_profile_reaches_its_length_and_a_short_path_is_a_triangle(f64):
    for length, v_peak in ((0.3, 0.1), (0.004, np.sqrt(1.0 * 0.004))):
        v, t_a, total = (float(x) for x in paths.timing(length, 0.1, 1.0))
        assert v == pytest.approx(v_peak) and total == pytest.approx(length / v + v / 1.0)
        tau = np.linspace(-0.1, total + 0.1, 20001)
        s = np.asarray(paths.profile(jnp.asarray(tau), length, 0.1, 1.0))
        speed = np.diff(s) / np.diff(tau)
        assert s[0] == 0 and s[-1] == pytest.approx(length)
        assert np.max(speed) == pytest.approx(v, rel=1e-3)
        assert np.max(np.abs(np.diff(speed) / np.diff(tau)[1:])) < 1.0 * 1.001  # |acceleration| <= accel


def test_arcs_and_waypoints_trace_their_circle_and_polyline_by_arc_length(f64):
    c0 = np.array([0.6, -0.1501, 0.0])
    arc = jf.Arc(tuple(CENTER), (0.0, 0.0, 2.0), 0.5)
    pts = arc.sample(c0, 11)
    np.testing.assert_allclose(np.linalg.norm(pts - CENTER, axis=1), RADIUS, rtol=1e-12)  # on the circle
    np.testing.assert_allclose(pts[0], c0, atol=1e-15)
    angles = np.unwrap(np.arctan2(pts[:, 1] - CENTER[1], pts[:, 0] - CENTER[0]))
    np.testing.assert_allclose(
        angles - angles[0], np.linspace(0, 0.5, 11), atol=1e-12
    )  # right-handed about +z
    corners = np.array([[0.6, -0.1, 0.0], [0.6, -0.1, 0.05]])
    way = jf.Waypoints(corners)
    pts = way.sample(c0, 2001)
    lengths = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    # evenly spaced along 0.0501 + 0.05 m (but for the one chord that cuts the corner)
    assert np.sum(np.abs(lengths / (0.1001 / 2000) - 1) > 1e-9) == 1
    assert np.min(np.linalg.norm(pts - corners[0], axis=1)) < 0.1001 / 2000  # passes the corner
    np.testing.assert_allclose(pts[-1], corners[-1], atol=1e-15)


def test_the_normal_orientation_turns_by_the_smallest_rotation_between_the_normals(f64):
    rng = np.random.default_rng(1)
    for _ in range(5):
        a, b = (v / np.linalg.norm(v) for v in rng.normal(size=(2, 3)))
        R = np.array(loop._turn(tuple(a), tuple(b)), dtype=float)
        np.testing.assert_allclose(R @ a, b, atol=1e-12)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(R @ np.cross(a, b), np.cross(a, b), atol=1e-12)  # about a × b
        assert np.linalg.det(R) == pytest.approx(1.0)


def test_a_plane_surface_is_the_paper_wall_and_compiles_to_the_same_program():
    a, b = jf.Task(surface=jf.Plane((1.0, 0.0, 0.0), 0.6)), jf.Task()
    assert a.surface is None and not loop.sliding(a)
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    sphere = jf.Task(surface=jf.Sphere(tuple(CENTER), RADIUS))  # its Wall: the tangent plane below the start
    np.testing.assert_allclose(sphere.wall_normal, (1.0, 0.0, 0.0), atol=1e-15)
    assert sphere.x_wall == pytest.approx(0.6) and sphere.x_goal == pytest.approx(0.6)


BAD = [
    (lambda: jf.Sphere((0.8, 0.0, 0.0), 0.0), "Task.surface.radius"),
    (lambda: jf.Sphere((0.8, 0.0, 0.0), -1.0), "Task.surface.radius"),
    (lambda: jf.Cylinder((0.8, 0.0, 0.0), (0.0, 0.0, 1.0), 0.0), "Task.surface.radius"),
    (lambda: jf.Cylinder((0.8, 0.0, 0.0), (0.0, 0.0, 0.0), 0.1), "Task.surface.axis"),
    (lambda: jf.Plane((1.0, 1.0, 0.0), 0.6), "Task.surface.normal"),
    (lambda: jf.SignedDistance(lambda p: p - 0.6), "Task.surface.fn"),
    (lambda: jf.SignedDistance("plane"), "Task.surface.fn"),
    (lambda: jf.Friction(-0.1, 1e-3), "Task.friction.mu"),
    (lambda: jf.Friction(0.3, 0.0), "Task.friction.v_s"),
    (lambda: jf.Friction(0.3, 1e-3, viscous=-1.0), "Task.friction.viscous"),
    (lambda: jf.Line((0.6, -0.12, 0.0), speed=0.0), "Task.path.speed"),
    (lambda: jf.Line((0.6, -0.12, 0.0), speed=-0.1), "Task.path.speed"),
    (lambda: jf.Line((0.6, -0.12, 0.0), accel=0.0), "Task.path.accel"),
    (lambda: jf.Arc((0.8, 0.0, 0.0), (0.0, 0.0, 1.0), 0.0), "Task.path.angle"),
    (lambda: jf.Waypoints(((0.6, 0.0, 0.0), (0.6, 0.0, 0.0))), "Task.path.points"),
    (lambda: jf.Task(surface=jf.Sphere((0.55, -0.1501, 0.0), 0.1)), "Task.start"),  # start inside the ball
    (lambda: jf.Task(surface=jf.Sphere((0.5, -0.1501, 0.0), 0.1)), "Task.start"),  # at its centre
    (lambda: jf.Task(path=jf.Line((0.61, -0.12, 0.0))), "Task.path"),  # 1 cm off the wall plane
    (lambda: jf.Task(path=jf.Line((0.6, -1.2, 0.0))), "Task.path"),  # out of the PUMA's reach
    (lambda: jf.Task(path=jf.Line((0.6, -0.1501, 0.0))), "Task.path"),  # ends where it starts
    (lambda: jf.Task(orientation="sideways"), "Task.orientation"),
    (lambda: jf.Task(settle=-1.0), "Task.settle"),
    (lambda: jf.Task(force_limit=0.0), "Task.force_limit"),
    (
        lambda: jf.Task(surface=jf.Sphere(tuple(CENTER), RADIUS), x_wall_after=0.61, switch_time=0.5),
        "x_wall_after",
    ),
    (lambda: jf.Task(surface=jf.Plane((1.0, 0.0, 0.0), 0.6), x_wall=0.62), "Task.surface"),
    (lambda: jf.Task(surface="ball"), "Task.surface"),
    (lambda: jf.Task(friction=0.3), "Task.friction"),
]


@pytest.mark.parametrize("make, field", BAD, ids=[f"{i}-{f}" for i, (_, f) in enumerate(BAD)])
def test_bad_input_is_refused_at_construction_naming_the_field(make, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        make()
