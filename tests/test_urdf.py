"""from_urdf against Pinocchio's own URDF loader (tests/data/make_pinocchio_reference.py), the
PUMA 560 written as a URDF against puma560(), and bad files."""

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxforce as jf
from jaxforce.robot import _DEG

DATA = Path(__file__).parent / "data"
REFERENCE = json.loads((DATA / "pinocchio_reference.json").read_text())["arms"]


def _stack(arm, key):
    return np.asarray([s[key] for s in arm["states"]])


def _oracle_robot(arm):
    robot = jf.from_urdf(DATA / "urdf" / arm["file"], arm["base_link"], arm["tip_link"], armature=0.0)
    # Pinocchio's rnea has no joint friction: compare the rigid-body torques
    return robot._replace(viscous=np.zeros(robot.n), coulomb=np.zeros((robot.n, 2)))


@pytest.mark.parametrize("name", REFERENCE)
def test_kinematics_and_dynamics_match_pinocchio(x64, name):
    """fk, Jacobian, M, RNEA, gravity and RNEA with a tool wrench at 20 random states; 1e-9
    (float64 round-off of the two implementations is ~1e-13 here)."""
    arm = REFERENCE[name]
    robot = _oracle_robot(arm)
    assert robot.n == arm["n"]
    q, qd, qdd, f = (jnp.asarray(_stack(arm, k)) for k in ("q", "qd", "qdd", "f_tip"))

    def physics(q, qd, qdd, f):
        return (
            jf.fk(robot, q),
            jf.jacobian(robot, q),
            jf.mass_matrix(robot, q),
            jf.rnea(robot, q, qd, qdd),
            jf.gravity_torque(robot, q),
            jf.rnea(robot, q, qd, qdd, f),
        )

    got = jax.vmap(physics)(q, qd, qdd, f)  # eager: one dispatch per operation for all states
    for value, key in zip(got, ("fk", "jacobian", "M", "rnea", "gravity", "rnea_f_tip")):
        np.testing.assert_allclose(value, _stack(arm, key), atol=1e-9, rtol=0, err_msg=f"{name} {key}")


def _puma_urdf():
    """The PUMA 560 of docs/model.md written as a URDF the way a DH table maps onto one: joint i at
    Tz(d_{i−1}) Tx(a_{i−1}) Rx(α_{i−1}) of the previous DH frame turning about z, and each DH
    frame a link fixed to its joint's link (Tz(d_i) Tx(a_i) Rx(α_i)) holding the inertial."""
    a = [0.0, 0.4318, 0.0203, 0.0, 0.0, 0.0]
    d = [0.0, 0.0, 0.15005, 0.4318, 0.0, 0.0]
    alpha = [np.pi / 2, 0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, 0.0]
    mass = [0.0, 17.4, 4.8, 0.82, 0.34, 0.09]
    com = [
        [0, 0, 0],
        [-0.3638, 0.006, 0.2275],
        [-0.0203, -0.0141, 0.070],
        [0, 0.019, 0],
        [0, 0, 0],
        [0, 0, 0.032],
    ]
    inertia = [[0, 0.35, 0], [0.13, 0.524, 0.539], [0.066, 0.086, 0.0125], [1.8e-3, 1.3e-3, 1.8e-3]]
    inertia += [[0.3e-3, 0.4e-3, 0.3e-3], [0.15e-3, 0.15e-3, 0.04e-3]]
    qlim = np.array([[-160, 160], [-45, 225], [-225, 45], [-110, 170], [-100, 100], [-266, 266]]) * _DEG
    parts = ['<robot name="Puma560">', '<link name="dh0"/>']
    for i in range(6):
        parent = f"dh{i}"
        xx, yy, zz = inertia[i]
        parts += [
            f'<link name="link{i + 1}"/>',
            f'<joint name="q{i + 1}" type="revolute"><parent link="{parent}"/>'
            f'<child link="link{i + 1}"/><axis xyz="0 0 1"/>'
            f'<limit lower="{float(qlim[i, 0])!r}" upper="{float(qlim[i, 1])!r}" effort="100" velocity="3"/>'
            "</joint>",
            f'<link name="dh{i + 1}"><inertial><origin xyz="{com[i][0]!r} {com[i][1]!r} {com[i][2]!r}"/>'
            f'<mass value="{mass[i]!r}"/>'
            f'<inertia ixx="{xx!r}" iyy="{yy!r}" izz="{zz!r}" ixy="0" ixz="0" iyz="0"/>'
            "</inertial></link>",
            f'<joint name="dh{i + 1}_fixed" type="fixed"><parent link="link{i + 1}"/>'
            f'<child link="dh{i + 1}"/><origin xyz="{a[i]!r} 0 {d[i]!r}" rpy="{alpha[i]!r} 0 0"/></joint>',
        ]
    return "\n".join(parts + ["</robot>"])


def test_a_urdf_written_from_the_puma_dh_table_has_puma560s_physics(x64):
    puma = jf.puma560()
    robot = jf.from_urdf(_puma_urdf(), armature=puma.armature, q_nominal=puma.q_nominal)
    assert robot.n == 6 and robot.name == "Puma560"
    np.testing.assert_allclose(robot.qlim, puma.qlim, atol=1e-15)
    rng = np.random.default_rng(0)
    q, qd, qdd = (jnp.asarray(rng.normal(size=(5, 6))) for _ in range(3))

    def physics(r):
        return jax.vmap(
            lambda q, qd, qdd: (
                jf.fk(r, q),
                jf.jacobian(r, q),
                jf.mass_matrix(r, q),
                jf.rnea(r, q, qd, qdd),
                jf.forward_dynamics(r, q, qd, qdd),
            )
        )(q, qd, qdd)

    for got, want in zip(physics(robot), physics(puma)):
        np.testing.assert_allclose(got, want, atol=1e-12, rtol=0)


RPR = DATA / "urdf" / "rpr.urdf"


def test_prismatic_jacobian_is_the_finite_difference_of_fk(x64):
    robot = jf.from_urdf(RPR, tip_link="tip")
    assert robot.joints == ("revolute", "prismatic", "revolute")
    q = jnp.array([0.4, 0.12, -0.8])
    h = 1e-6
    J = np.asarray(jf.jacobian(robot, q))
    R = np.asarray(jf.fk(robot, q))[:3, :3]
    for i in range(3):
        e = h * np.eye(3)[i]
        Tp, Tm = np.asarray(jf.fk(robot, q + e)), np.asarray(jf.fk(robot, q - e))
        np.testing.assert_allclose(J[:3, i], (Tp[:3, 3] - Tm[:3, 3]) / (2 * h), atol=1e-8)
        W = (Tp[:3, :3] - Tm[:3, :3]) @ R.T / (2 * h)
        np.testing.assert_allclose(J[3:, i], [W[2, 1], W[0, 2], W[1, 0]], atol=1e-8)
    np.testing.assert_array_equal(J[3:, 1], 0.0)  # a slide does not turn the tool


def test_prismatic_forward_dynamics_inverts_rnea_and_ik_reaches_a_pose(x64):
    robot = jf.from_urdf(RPR, tip_link="tip")
    q, qd, tau = jnp.array([0.3, 0.05, 1.1]), jnp.array([0.4, -0.2, 0.7]), jnp.array([2.0, -5.0, 0.3])
    qdd = jf.forward_dynamics(robot, q, qd, tau)
    np.testing.assert_allclose(jf.rnea(robot, q, qd, qdd), tau, atol=1e-12)
    q_star = jnp.array([0.2, 0.1, -0.5])
    q_found, residual = jf.ik(robot, jf.fk(robot, q_star), q_star + jnp.array([0.05, -0.03, 0.04]), iters=30)
    np.testing.assert_allclose(q_found, q_star, atol=1e-8)
    assert float(residual) < 1e-9


def test_limits_friction_and_nominal_come_from_the_file():
    robot = jf.from_urdf(RPR, tip_link="tip", armature=[0.1, 0.2, 0.3])
    np.testing.assert_array_equal(robot.qlim, [[-2.5, 2.5], [-0.1, 0.3], [-np.pi, np.pi]])
    np.testing.assert_array_equal(robot.velocity_limit, [2.0, 0.5, np.inf])
    np.testing.assert_array_equal(robot.effort_limit, [50.0, 200.0, np.inf])
    np.testing.assert_array_equal(robot.viscous, [0.5, 0.0, 0.0])
    np.testing.assert_array_equal(robot.coulomb, [[0.2, -0.2], [0.0, 0.0], [0.0, 0.0]])
    np.testing.assert_array_equal(robot.armature, [0.1, 0.2, 0.3])
    np.testing.assert_allclose(robot.q_nominal, [0.0, 0.1, 0.0], atol=1e-15)  # mid-limits
    assert jf.from_urdf(RPR, tip_link="tip").armature.tolist() == [0.1] * 3  # the presets' estimate


def _arm(
    joint='<joint name="j" type="revolute"><parent link="a"/><child link="b"/>'
    '<axis xyz="0 0 1"/><limit lower="-1" upper="1"/></joint>',
    link_b='<link name="b"/>',
):
    return f'<robot name="t"><link name="a"/>{link_b}{joint}</robot>'


@pytest.mark.parametrize(
    "source, match",
    [
        (DATA / "urdf" / "missing.urdf", "missing.urdf: no such URDF file"),
        ("<robot><link", "URDF text: not XML"),
        (_arm().replace('type="revolute"', 'type="floating"'), "joint 'j': floating joints"),
        (_arm().replace('type="revolute"', 'type="planar"'), "joint 'j': planar joints"),
        (_arm().replace('type="revolute"', 'type="spherical"'), "joint 'j': unknown joint type"),
        (_arm().replace("</joint>", '<mimic joint="k"/></joint>'), "joint 'j': <mimic>"),
        (_arm().replace('xyz="0 0 1"', 'xyz="0 0 0"'), "joint 'j': <axis xyz> must be a unit vector"),
        (_arm().replace('xyz="0 0 1"', 'xyz="0 0 2"'), "joint 'j': <axis xyz> must be a unit vector"),
        (
            _arm(link_b='<link name="b"><inertial><mass value="-1"/></inertial></link>'),
            "link 'b': mass must be >= 0",
        ),
        (
            _arm(link_b='<link name="b"><inertial><inertia ixx="1" iyy="1" izz="-1"/></inertial></link>'),
            "link 'b': the inertia tensor must be positive definite",
        ),
        (
            _arm().replace('<child link="b"/>', '<child link="c"/>'),
            "joint 'j': child link 'c' is not a <link>",
        ),
    ],
)
def test_bad_files_name_the_file_and_the_joint_or_link(source, match):
    with pytest.raises(ValueError, match=match):
        jf.from_urdf(source)


def test_chain_errors_name_the_links():
    two_roots = '<robot name="t"><link name="a"/><link name="b"/></robot>'
    with pytest.raises(ValueError, match=r"2 root links \['a', 'b'\]: give base_link"):
        jf.from_urdf(two_roots)
    with pytest.raises(ValueError, match="no chain from link 'l2' to link 'l1'"):
        jf.from_urdf(RPR, "l2", "l1")
    panda = DATA / "urdf" / "panda.urdf"
    with pytest.raises(
        ValueError, match=r"panda.urdf: the chain below 'panda_link0' branches.*panda_leftfinger"
    ):
        jf.from_urdf(panda)
    with pytest.raises(ValueError, match="tip_link 'nope' is not a link"):
        jf.from_urdf(panda, tip_link="nope")
    twice = _arm() + ""
    twice = twice.replace(
        "</robot>",
        '<link name="c"/><joint name="k" type="fixed"><parent link="c"/><child link="b"/></joint></robot>',
    )
    with pytest.raises(ValueError, match="link 'b' is the child of two joints"):
        jf.from_urdf(twice)
