"""Kinematics against the toolbox oracle, hand values, autodiff and finite differences."""

import json
import sys
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxforce as jf
from jaxforce.kinematics import ik_rp, link_frames, tool_frame

QN = np.array([0.0, np.pi / 4, np.pi, 0.0, np.pi / 4, 0.0])
ROBOTS = {"puma560": jf.puma560, "ur5": jf.ur5, "panda": jf.panda}
ARMS = json.loads((Path(__file__).parent / "data" / "ur5_panda_rtb_reference.json").read_text())["robots"]


def _states(name):
    """The toolbox states of one arm as a dict of stacked arrays (leading axis: state)."""
    states = ARMS[name]["states"]
    return {k: np.asarray([s[k] for s in states]) for k in states[0]}


def test_fk_hand_values(x64):
    robot = jf.puma560()
    np.testing.assert_allclose(jf.fk(robot, np.zeros(6))[:3, 3], [0.4521, -0.15005, 0.4318], atol=1e-12)
    np.testing.assert_allclose(jf.fk(robot, QN)[:3, 3], [0.59630, -0.15005, -0.01435], atol=1e-5)
    # the toolbox's qn = (0, pi/4, -pi, 0, pi/4, 0) is the same pose
    np.testing.assert_allclose(jf.fk(robot, QN * [1, 1, -1, 1, 1, 1]), jf.fk(robot, QN), atol=1e-12)


def test_base_height_lifts_the_tool(x64):
    q = np.array([0.3, -0.2, 0.5, 0.1, 0.4, -0.3])
    lifted = jf.fk(jf.puma560(base_height=0.6718), q)
    np.testing.assert_allclose(
        lifted[:3, 3], np.asarray(jf.fk(jf.puma560(), q)[:3, 3]) + [0, 0, 0.6718], atol=1e-12
    )


def test_fk_and_jacobian_match_robotics_toolbox(x64, rtb_reference):
    robot = jf.puma560()
    Q = np.stack([s["q"] for s in rtb_reference["states"]])
    np.testing.assert_allclose(
        jax.vmap(lambda q: jf.fk(robot, q))(Q),
        np.stack([s["fk"] for s in rtb_reference["states"]]),
        atol=1e-9,
    )
    np.testing.assert_allclose(
        jax.vmap(lambda q: jf.jacobian(robot, q))(Q),
        np.stack([s["jacob0"] for s in rtb_reference["states"]]),
        atol=1e-9,
    )
    np.testing.assert_allclose(jf.fk(robot, np.zeros(6)), rtb_reference["fk_qz"], atol=1e-9)


@pytest.mark.parametrize("name", ["UR5", "Panda"])
def test_fk_and_jacobian_of_other_arms_match_robotics_toolbox(x64, name):
    robot = {"UR5": jf.ur5, "Panda": jf.panda}[name](armature=False)
    s = _states(name)
    assert robot.n == ARMS[name]["n"] and (_dh_args(robot)["convention"] == "modified") == ARMS[name]["mdh"]
    np.testing.assert_array_equal(_dh_args(robot)["tool"], ARMS[name]["tool"])
    # eager vmap: one dispatch per operation for all states, no compile
    np.testing.assert_allclose(jax.vmap(lambda q: jf.fk(robot, q))(s["q"]), s["fk"], atol=1e-9)
    np.testing.assert_allclose(jax.vmap(lambda q: jf.jacobian(robot, q))(s["q"]), s["jacob0"], atol=1e-9)


@pytest.mark.parametrize("name", ROBOTS)
def test_fk_links_last_frame_with_tool_is_fk(x64, name):
    robot = ROBOTS[name]()
    q = np.asarray(robot.q_nominal) + np.linspace(-0.3, 0.4, robot.n)
    links = jf.fk_links(robot, q)
    assert links.shape == (robot.n, 4, 4)
    np.testing.assert_allclose(links[-1] @ robot.tool, jf.fk(robot, q), atol=1e-14)
    for T in links:  # every frame is a rigid transform
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)


@pytest.mark.parametrize("name", ROBOTS)
def test_jacobian_matches_autodiff_and_finite_differences(x64, name):
    robot = ROBOTS[name]()
    q = jnp.asarray(robot.q_nominal) + jnp.linspace(-0.4, 0.5, robot.n)
    J = jf.jacobian(robot, q)
    assert J.shape == (6, robot.n)
    J_pos = jax.jacfwd(lambda q: jf.fk(robot, q)[:3, 3])(q)
    np.testing.assert_allclose(J[:3], J_pos, atol=1e-12)
    # angular part: (R(q + h e_i) - R(q - h e_i)) R^T / 2h is skew(omega_i)
    h = 1e-6
    R = jf.fk(robot, q)[:3, :3]
    E = h * jnp.eye(robot.n)
    W = (
        (
            jax.vmap(lambda e: jf.fk(robot, q + e)[:3, :3])(E)
            - jax.vmap(lambda e: jf.fk(robot, q - e)[:3, :3])(E)
        )
        @ R.T
        / (2 * h)
    )
    np.testing.assert_allclose(jnp.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]]), J[3:], atol=1e-8)


def test_pose_error_is_zero_at_target_and_first_order_exact(x64):
    robot = jf.puma560()
    q = jnp.array([0.2, 0.9, 2.6, 0.3, -0.7, 0.5])
    T = jf.fk(robot, q)
    np.testing.assert_allclose(jf.pose_error(T, T), np.zeros(6), atol=1e-15)
    dq = 1e-5 * jnp.array([1.0, -2.0, 0.5, 3.0, -1.0, 2.0])
    e = jf.pose_error(T, jf.fk(robot, q + dq))
    np.testing.assert_allclose(e, jf.jacobian(robot, q) @ dq, atol=1e-9)


def test_ik_reaches_the_paper_start_point(x64):
    robot = jf.puma560()
    T_goal = jf.fk(robot, QN).at[:3, 3].set(jnp.array([0.5, -0.1501, 0.0]))
    q, residual = jf.ik(robot, T_goal, QN, iters=30)
    err = jf.pose_error(jf.fk(robot, q), T_goal)
    assert float(jnp.max(jnp.abs(err[:3]))) < 1e-8 and float(jnp.max(jnp.abs(err[3:]))) < 1e-8
    assert float(residual) < 1e-8


@pytest.mark.parametrize("name", ROBOTS)
def test_ik_converges_from_random_nearby_targets(x64, name):
    robot = ROBOTS[name]()
    q_start = jnp.asarray(robot.q_nominal)
    key = jax.random.key(0)
    dq = jax.random.uniform(key, (50, robot.n), minval=-0.3, maxval=0.3)
    targets = jax.vmap(lambda d: jf.fk(robot, q_start + d))(dq)
    q, residual = jax.jit(jax.vmap(lambda T: jf.ik(robot, T, q_start, iters=30)))(targets)
    assert q.shape == (50, robot.n)
    assert float(jnp.max(residual)) < 1e-8
    # FK o IK = id on the targets
    np.testing.assert_allclose(jax.vmap(lambda q: jf.fk(robot, q))(q), targets, atol=1e-8)


def test_null_space_posture_keeps_the_panda_elbow_while_the_tool_moves(x64):
    """A 0.1 m sideways line, 2000 steps of one IK iteration each (as in the closed loop)."""
    robot = jf.panda()
    q0 = jnp.asarray(robot.q_nominal)
    R0, p0 = tool_frame(robot, link_frames(robot, q0))
    steps = 2000

    @jax.jit
    def track(posture_gain):
        def step(q, k):
            p_t = (p0[0], p0[1] + 0.1 * (k + 1) / steps, p0[2])
            q = tuple(ik_rp(robot, R0, p_t, q, 1, 1e-3, 1.0, q0, posture_gain))
            return q, jnp.stack(q)

        q, qs = jax.lax.scan(step, tuple(q0[i] for i in range(robot.n)), jnp.arange(steps, dtype=q0.dtype))
        return jnp.stack(q), qs

    elbow = slice(2, 4)  # joints 3 and 4
    T_end = jf.fk(robot, q0).at[1, 3].add(0.1)
    q_free, qs_free = track(jnp.zeros(robot.n))
    q_held, qs_held = track(0.05 * jnp.array([0, 0, 1.0, 1.0, 0, 0, 0]))
    for q in (q_free, q_held):  # the tool follows the line either way
        assert float(jnp.max(jnp.abs(jf.pose_error(jf.fk(robot, q), T_end)))) < 1e-6
    drift_free = jnp.max(jnp.abs(qs_free[:, elbow] - q0[elbow]), axis=0)
    drift_held = jnp.max(jnp.abs(qs_held[:, elbow] - q0[elbow]), axis=0)
    assert float(drift_free[0]) > 0.1  # without the term joint 3 wanders along the self-motion
    assert float(drift_held[0]) < 0.01
    assert float(drift_held[1]) <= float(drift_free[1]) + 1e-3  # joint 4 moves only as the task needs
    assert float(jnp.linalg.norm(drift_held)) < 0.5 * float(jnp.linalg.norm(drift_free))


def test_ik_posture_term_is_off_for_six_joints(x64):
    robot = jf.puma560()
    T = jf.fk(robot, QN + 0.1)
    plain = jf.ik(robot, T, QN, iters=3)[0]
    np.testing.assert_array_equal(jf.ik(robot, T, QN, iters=3, q_posture=QN, posture_gain=0.5)[0], plain)


def test_ik_is_differentiable_and_float32_works():
    robot = jf.puma560()
    q0 = jnp.asarray(QN, jnp.float32)
    T = jf.fk(robot, q0 + 0.05)
    q, res = jax.jit(lambda T: jf.ik(robot, T, q0, iters=10))(T)
    assert q.dtype == jnp.float32 and float(res) < 1e-4

    def moved(x):  # the IK's answer as the target slides along x
        return jf.ik(robot, jf.fk(robot, q0).at[0, 3].add(x), q0, iters=5)[0].sum()

    g = jax.jit(jax.grad(moved))(0.01)
    assert np.isfinite(float(g))


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda r: jf.fk(r, np.zeros(5)), "q"),
        (lambda r: jf.fk(r, np.array([0, 0, np.nan, 0, 0, 0])), "q"),
        (lambda r: jf.jacobian(r, np.zeros((6, 1))), "q"),
        (lambda r: jf.pose_error(np.eye(3), np.eye(4)), "T"),
        (lambda r: jf.ik(r, np.eye(4), np.zeros(6), iters=0), "iters"),
        (lambda r: jf.ik(r, np.eye(4), np.full(6, np.inf)), "q_init"),
    ],
)
def test_bad_input_names_the_argument(call, name):
    with pytest.raises(ValueError, match=name):
        call(jf.puma560())


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda r: jf.fk(r, np.zeros(6)), "q"),
        (lambda r: jf.jacobian(r, np.zeros(8)), "q"),
        (lambda r: jf.ik(r, np.eye(4), np.zeros(6)), "q_init"),
        (lambda r: jf.ik(r, np.eye(4), np.zeros(7), q_posture=np.zeros(6)), "q_posture"),
    ],
)
def test_shapes_are_checked_against_the_number_of_joints(call, name):
    with pytest.raises(ValueError, match=name):
        call(jf.panda())


PRESET_ARGS = {"Puma560": {}, "UR5": {"armature": False}, "Panda": {"armature": False}}
MAKERS = {"Puma560": jf.puma560, "UR5": jf.ur5, "Panda": jf.panda}


def _dh_args(robot):
    """The DH table a preset hands to ``from_dh`` (captured by wrapping it), DH-frame inertials."""
    captured = {}
    real = jf.robot.from_dh

    def spy(*args, **kwargs):
        captured.update(kwargs)
        return real(*args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(jf.robot, "from_dh", spy)
        MAKERS[robot.name](**PRESET_ARGS[robot.name])
    captured.setdefault("convention", "standard")
    return captured


def _dh_product(args, q):
    """The DH frames 1..n by the textbook product (NumPy), standard or modified."""

    def rz(t, d):
        c, s = np.cos(t), np.sin(t)
        return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, d], [0, 0, 0, 1.0]])

    def rx(al, a):
        c, s = np.cos(al), np.sin(al)
        return np.array([[1, 0, 0, a], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])

    T, frames = np.asarray(args["base"]), []
    offset = args.get("offset")
    offset = np.zeros(len(q)) if offset is None else np.asarray(offset)
    for i, qi in enumerate(q):
        a, d, al = args["a"][i], args["d"][i], args["alpha"][i]
        A = (
            rx(al, a) @ rz(qi + offset[i], d)
            if args["convention"] == "modified"
            else rz(qi + offset[i], d) @ rx(al, a)
        )
        T = T @ A
        frames.append(T)
    return frames


@pytest.mark.parametrize("name", MAKERS)
def test_from_dh_fills_the_joint_table_like_the_dh_product(x64, name):
    """Both DH conventions in the one joint model: tool pose and centres of mass as the textbook
    DH product places them (hand-written NumPy), at random configurations."""
    robot = MAKERS[name](**PRESET_ARGS[name])
    args = _dh_args(robot)
    rng = np.random.default_rng(3)
    for q in rng.uniform(-np.pi, np.pi, (3, robot.n)):
        dh = _dh_product(args, q)
        np.testing.assert_allclose(jf.fk(robot, q), dh[-1] @ np.asarray(args["tool"]), atol=1e-12)
        links = np.asarray(jf.fk_links(robot, q))
        com_link = np.einsum("kij,kj->ki", links[:, :3, :3], np.asarray(robot.com)) + links[:, :3, 3]
        com_dh = np.stack([T[:3, :3] @ c + T[:3, 3] for T, c in zip(dh, np.asarray(args["com"]))])
        np.testing.assert_allclose(com_link, com_dh, atol=1e-12)
    assert robot.joints == ("revolute",) * robot.n


def test_from_dh_takes_inertia_in_three_forms():
    # principal moments and 3x3 tensors are accepted too
    panda = jf.panda()
    args = {k: _dh_args(panda)[k] for k in ("a", "d", "alpha", "mass", "com", "inertia")}
    args["convention"] = "modified"
    I = np.asarray(jf.from_dh(**args).inertia)
    tensors = np.stack([[[i[0], i[3], i[5]], [i[3], i[1], i[4]], [i[5], i[4], i[2]]] for i in I])
    np.testing.assert_array_equal(jf.from_dh(**{**args, "inertia": tensors}).inertia, I)
    np.testing.assert_array_equal(jf.from_dh(**{**args, "inertia": I[:, :3]}).inertia[:, 3:], 0.0)


def _panda_table():
    args = _dh_args(jf.panda())
    return {k: args[k] for k in ("a", "d", "alpha", "mass", "com", "inertia", "convention")}


@pytest.mark.parametrize(
    "change, name",
    [
        (dict(a=[]), "a"),
        (dict(d=np.zeros(5)), "d"),
        (dict(alpha=np.full(7, np.nan)), "alpha"),
        (dict(mass=-np.ones(7)), "mass"),
        (dict(com=np.zeros((7, 2))), "com"),
        (dict(inertia=np.tile([1.0, 1.0, 1.0, 5.0, 0.0, 0.0], (7, 1))), "inertia"),
        (dict(convention="distal"), "convention"),
        (dict(base=2 * np.eye(4)), "base"),
        (dict(tool=np.eye(3)), "tool"),
        (dict(qlim=np.tile([1.0, -1.0], (7, 1))), "qlim"),
        (dict(armature=-np.ones(7)), "armature"),
        (dict(coulomb=np.tile([-1.0, 1.0], (7, 1))), "coulomb"),
        (dict(q_nominal=np.zeros(6)), "q_nominal"),
        (dict(gravity=[0.0, 9.81]), "gravity"),
    ],
)
def test_from_dh_rejects_bad_tables_naming_the_field(change, name):
    with pytest.raises(ValueError, match=name):
        jf.from_dh(**{**_panda_table(), **change})


def test_robots_stack_and_vmap_as_pytrees(x64):
    base = jf.panda()
    plants = [jf.with_payload(base, m, (0.0, 0.01, 0.05)) for m in (0.0, 1.0, 2.0)]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *plants)
    assert batch.n == 7 and batch.joints == ("revolute",) * 7 and batch.mass.shape == (3, 7)
    q = jnp.asarray(base.q_nominal)
    G = jax.vmap(lambda r: jf.gravity_torque(r, q))(batch)
    np.testing.assert_allclose(G[2], jf.gravity_torque(plants[2], q), atol=1e-12)
    assert base._replace(name="other").name == "other"


class _Link(types.SimpleNamespace):
    pass


def _fake_toolbox_robot(robot):
    """A stand-in for a toolbox DHRobot with the attributes the converter reads."""
    args = _dh_args(robot)
    I = np.asarray(args["inertia"])
    links = [
        _Link(
            a=args["a"][i],
            d=args["d"][i],
            alpha=args["alpha"][i],
            offset=robot.offset[i],
            m=robot.mass[i],
            r=np.asarray(args["com"])[i],
            I=[[I[i, 0], I[i, 3], I[i, 5]], [I[i, 3], I[i, 1], I[i, 4]], [I[i, 5], I[i, 4], I[i, 2]]],
            Jm=0.0,
            G=1.0,
            B=0.0,
            Tc=np.zeros(2),
            mdh=args["convention"] == "modified",
            isrevolute=True,
        )
        for i in range(robot.n)
    ]
    return types.SimpleNamespace(
        links=links,
        base=types.SimpleNamespace(A=robot.base),
        tool=types.SimpleNamespace(A=np.asarray(args["tool"])),
        qlim=np.asarray(robot.qlim).T,
        gravity=robot.gravity,
        name=robot.name,
        configs={"qr": robot.q_nominal},
    )


def test_from_roboticstoolbox_converts_and_explains_a_missing_toolbox(monkeypatch):
    monkeypatch.setitem(sys.modules, "roboticstoolbox", types.ModuleType("roboticstoolbox"))
    panda = jf.panda(armature=False)
    got = jf.from_roboticstoolbox(_fake_toolbox_robot(panda))
    assert got.name == "Panda"
    for x, y in zip(jax.tree.leaves(got), jax.tree.leaves(panda)):
        np.testing.assert_array_equal(x, y)
    monkeypatch.setitem(sys.modules, "roboticstoolbox", None)  # import fails
    with pytest.raises(ImportError, match="pip install roboticstoolbox-python"):
        jf.from_roboticstoolbox(object())


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_cos_sin_within_two_half_ulps_of_the_long_double_values(x64, dtype):
    # The joints' cosines and sines (``_trig.cos_sin``) against NumPy's long double cos and sin of
    # the same floating-point angles, over the stated range, the quadrant boundaries included;
    # the derivative is that of cos and sin; non-finite angles give NaN.
    from jaxforce._trig import EXACT_RANGE, cos_sin

    r = EXACT_RANGE[dtype]
    k = np.arange(-8, 9)
    x = np.concatenate(
        [
            np.random.default_rng(0).uniform(-r, r, 50_000),
            np.random.default_rng(1).uniform(-7.0, 7.0, 50_000),
            k * np.pi / 4,
            np.nextafter(k * np.pi / 4, np.inf),
            [0.0, -0.0, 1e-30, r, -r],
        ]
    ).astype(dtype)
    c, s = jax.jit(cos_sin)(jnp.asarray(x))
    assert c.dtype == s.dtype == jnp.dtype(dtype)
    exact = x.astype(np.longdouble)
    half_ulp = np.finfo(dtype).eps / 2
    assert np.max(np.abs(np.asarray(c, np.longdouble) - np.cos(exact))) < 2 * half_ulp
    assert np.max(np.abs(np.asarray(s, np.longdouble) - np.sin(exact))) < 2 * half_ulp
    assert np.all(np.isnan(np.asarray(cos_sin(jnp.asarray([np.inf, -np.inf, np.nan], dtype)))))
    grad = jax.grad(lambda v: cos_sin(v)[0] + 2.0 * cos_sin(v)[1])(jnp.asarray(0.3, dtype))
    assert float(grad) == pytest.approx(-np.sin(0.3) + 2.0 * np.cos(0.3), rel=10 * float(np.finfo(dtype).eps))


def _turned(T, axis, degrees):
    """T with its orientation turned by ``degrees`` about the world ``axis`` (Rodrigues), same point."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    th = np.radians(degrees)
    T = np.array(T)
    T[:3, :3] = (np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K) @ T[:3, :3]
    return T


def _angle(R, R_t):
    """The rotation angle between two orientations, arccos((tr(R_t Rᵀ) − 1)/2): NumPy, independent."""
    return float(np.arccos(np.clip((np.trace(R_t @ R.T) - 1) / 2, -1, 1)))


TURNS = [(axis, deg) for axis in ((0, 0, 1), (1, 1, 0), (0, 1, 0)) for deg in (90, 170, 180)]


@pytest.mark.parametrize("name", ROBOTS)
def test_ik_turns_the_tool_90_170_and_180_degrees(x64, name):
    robot = ROBOTS[name]()
    q0 = jnp.asarray(robot.q_nominal)
    T0 = np.asarray(jf.fk(robot, q0))
    targets = jnp.asarray(np.stack([_turned(T0, axis, deg) for axis, deg in TURNS]))
    q, residual = jax.jit(jax.vmap(lambda T: jf.ik(robot, T, q0, iters=100)))(targets)
    for qi, T, res in zip(q, np.asarray(targets), residual):
        Tq = np.asarray(jf.fk(robot, qi))
        # measured: angle <= 3e-8 rad (arccos's resolution near 1), point <= 4e-16 m, residual <= 6e-16
        assert _angle(Tq[:3, :3], T[:3, :3]) < 3e-7
        np.testing.assert_allclose(Tq[:3, 3], T[:3, 3], atol=1e-12)
        assert float(res) < 1e-12


def test_the_papers_orientation_error_does_not_see_a_half_turn(x64):
    robot = jf.ur5()
    q0 = jnp.asarray(robot.q_nominal)
    T0 = np.asarray(jf.fk(robot, q0))
    T = _turned(T0, (1, 1, 0), 180)
    e_paper = jf.pose_error(jnp.asarray(T0), jnp.asarray(T), orientation="paper")
    e_quat = jf.pose_error(jnp.asarray(T0), jnp.asarray(T))
    assert float(jnp.linalg.norm(e_paper)) < 1e-15  # sin 180° = 0: reads as on target
    np.testing.assert_allclose(float(jnp.linalg.norm(e_quat)), 2.0, atol=1e-12)  # 2 sin(90°)
    q, res = jf.ik(robot, jnp.asarray(T), q0, iters=100, orientation="paper")
    assert float(res) < 1e-12 and _angle(np.asarray(jf.fk(robot, q))[:3, :3], T[:3, :3]) > 3.1
    with pytest.raises(ValueError, match="orientation must be one of"):
        jf.ik(robot, jnp.asarray(T), q0, orientation="log")


def test_quaternion_error_is_2_sin_half_the_angle_about_the_axis(x64):
    rng = np.random.default_rng(1)
    for _ in range(20):
        axis, deg = rng.normal(size=3), rng.uniform(0, 180)
        T = _turned(np.eye(4), axis, deg)
        e = np.asarray(jf.pose_error(jnp.eye(4), jnp.asarray(T)))[3:]
        want = 2 * np.sin(np.radians(deg) / 2) * axis / np.linalg.norm(axis)
        np.testing.assert_allclose(e, want, atol=1e-12)


@pytest.mark.parametrize("name", ROBOTS)
def test_ik_reaches_far_targets(x64, name):
    """Targets from joint moves of up to 0.8 rad per joint: 0.22-0.59 m from the start point and
    turned; measured residual <= 5.6e-16 after 100 iterations on every arm, with the suite's XLA
    flags and with XLA's defaults. (At 1 rad one UR5 target of eight stalls at 0.45 with the
    suite's flags: damped least squares is a local method.)"""
    robot = ROBOTS[name]()
    q0 = jnp.asarray(robot.q_nominal)
    dq = jax.random.uniform(jax.random.key(1), (8, robot.n), minval=-0.8, maxval=0.8)
    targets = jax.vmap(lambda d: jf.fk(robot, q0 + d))(dq)
    far = np.linalg.norm(np.asarray(targets)[:, :3, 3] - np.asarray(jf.fk(robot, q0))[:3, 3], axis=1)
    assert far.min() > 0.2
    q, residual = jax.jit(jax.vmap(lambda T: jf.ik(robot, T, q0, iters=100)))(targets)
    assert float(jnp.max(residual)) < 1e-12
    np.testing.assert_allclose(jax.vmap(lambda q: jf.fk(robot, q))(q), targets, atol=1e-12)
