"""Dynamics against the toolbox oracle and against independent formulations (Lagrange, energy)."""

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxforce as jf
from jaxforce.robot import inertia_tensors

ROBOTS = {"puma560": jf.puma560, "ur5": jf.ur5, "panda": jf.panda}
ARMS = json.loads((Path(__file__).parent / "data" / "ur5_panda_rtb_reference.json").read_text())["robots"]


def test_dynamics_match_robotics_toolbox(x64, rtb_reference):
    robot, bare = jf.puma560(), jf.puma560(armature=False)
    s = {k: np.stack([st[k] for st in rtb_reference["states"]]) for k in rtb_reference["states"][0]}
    q, qd, qdd, w = s["q"], s["qd"], s["qdd"], s["w_base"]

    # eager vmap: one dispatch per operation for all states, no compile
    def check(f, want, *args):
        return np.testing.assert_allclose(jax.vmap(f)(*args), want, atol=1e-9)

    check(lambda q: jf.mass_matrix(robot, q), s["inertia"], q)
    check(lambda q: jf.mass_matrix(bare, q), s["inertia_noarm"], q)
    check(lambda q, qd, qdd: jf.rnea(robot, q, qd, qdd), s["rne"], q, qd, qdd)
    check(lambda q, qd, qdd: jf.rnea(bare, q, qd, qdd), s["rne_noarm"], q, qd, qdd)
    check(lambda q: jf.gravity_torque(robot, q), s["gravload"], q)
    check(lambda q, qd: jf.coriolis_torque(robot, q, qd), s["coriolis_qd"], q, qd)
    check(lambda q, qd, qdd, w: jf.rnea(robot, q, qd, qdd, w), s["rne_wrench"], q, qd, qdd, w)


@pytest.mark.parametrize("name", ["UR5", "Panda"])
def test_dynamics_of_other_arms_match_robotics_toolbox(x64, name):
    """The toolbox's own models: no armature, no friction (the UR5's M is singular: compared only)."""
    robot = {"UR5": jf.ur5, "Panda": jf.panda}[name](armature=False)
    states = ARMS[name]["states"]
    s = {k: np.asarray([st[k] for st in states]) for k in states[0]}

    # eager vmap: one dispatch per operation for all states, no compile
    def check(f, want, *args):
        return np.testing.assert_allclose(jax.vmap(f)(*args), want, atol=1e-9)

    check(lambda q: jf.mass_matrix(robot, q), s["inertia"], s["q"])
    check(lambda q, qd, qdd: jf.rnea(robot, q, qd, qdd), s["rne"], s["q"], s["qd"], s["qdd"])
    check(lambda q: jf.gravity_torque(robot, q), s["gravload"], s["q"])
    check(lambda q, qd: jf.coriolis_torque(robot, q, qd), s["coriolis_qd"], s["q"], s["qd"])
    # the toolbox's fext (frame n, moment about its origin) converted to f_tip by the generator
    check(
        lambda q, qd, qdd, w: jf.rnea(robot, q, qd, qdd, w),
        s["rne_wrench"],
        s["q"],
        s["qd"],
        s["qdd"],
        s["f_tip"],
    )


def _com_positions(robot, q):
    links = jf.fk_links(robot, q)
    return jnp.einsum("kij,kj->ki", links[:, :3, :3], jnp.asarray(robot.com)) + links[:, :3, 3]


def _lagrangian(robot, q, qd):
    """Kinetic minus potential energy from link velocities (no RNEA, no CRBA)."""
    (coms, R), (vc, Rdot) = jax.jvp(
        lambda q: (_com_positions(robot, q), jf.fk_links(robot, q)[:, :3, :3]), (q,), (qd,)
    )
    # body angular velocity: skew(w_body) = R^T Rdot
    W = jnp.einsum("kji,kjl->kil", R, Rdot)
    w_body = jnp.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=-1)
    I = jnp.asarray(inertia_tensors(robot.inertia))
    kinetic = (
        0.5 * jnp.sum(robot.mass * jnp.sum(vc**2, -1))
        + 0.5 * jnp.einsum("ki,kij,kj->", w_body, I, w_body)
        + 0.5 * jnp.sum(robot.armature * qd**2)
    )
    potential = -jnp.sum(robot.mass * (coms @ jnp.asarray(robot.gravity)))
    return kinetic - potential


def test_rnea_equals_euler_lagrange(x64):
    _check_rnea_against_euler_lagrange(ROBOTS["puma560"]())


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_rnea_of_the_other_arms_equals_euler_lagrange(x64, name):
    # the slow tier: the toolbox's rnea and mass matrix of both arms are checked above at the same
    # tolerance; this is the second, derivation-independent truth
    _check_rnea_against_euler_lagrange(ROBOTS[name]())


def _check_rnea_against_euler_lagrange(robot):
    rng = np.random.default_rng(1)
    Q, QD, QDD = (jnp.asarray(rng.uniform(-2, 2, (2, robot.n))) for _ in range(3))

    def lagrange(q, qd, qdd):
        def dL_dqd(q, qd):
            return jax.grad(_lagrangian, 2)(robot, q, qd)

        H = jax.jacfwd(dL_dqd, 1)(q, qd)
        # d/dt ∂L/∂q̇ = H q̈ + (∂²L/∂q̇∂q) q̇: one jvp of ∂L/∂q̇ along (q̇, q̈)
        _, ddt = jax.jvp(dL_dqd, (q, qd), (qd, qdd))
        return ddt - jax.grad(_lagrangian, 1)(robot, q, qd), H

    tau, H = jax.vmap(lagrange)(Q, QD, QDD)  # eager vmap: both states in one pass
    np.testing.assert_allclose(
        jax.vmap(lambda q, qd, qdd: jf.rnea(robot, q, qd, qdd))(Q, QD, QDD), tau, rtol=1e-9, atol=1e-9
    )
    np.testing.assert_allclose(jax.vmap(lambda q: jf.mass_matrix(robot, q))(Q), H, atol=1e-9)


@pytest.mark.parametrize("name", ROBOTS)
def test_mass_matrix_spd_and_skew_identity(x64, name):
    robot = ROBOTS[name]()
    rng = np.random.default_rng(2)
    for _ in range(3):
        q, qd = jnp.asarray(rng.uniform(-3, 3, robot.n)), jnp.asarray(rng.uniform(-2, 2, robot.n))
        M = jf.mass_matrix(robot, q)
        np.testing.assert_allclose(M, M.T, atol=1e-14)
        assert float(jnp.linalg.eigvalsh(M).min()) > 0
        Mdot = jax.jvp(lambda q: jf.mass_matrix(robot, q), (q,), (qd,))[1]
        # q̇ᵀ(Ṁ − 2C)q̇ = 0 with C q̇ = coriolis_torque
        assert abs(float(qd @ Mdot @ qd - 2 * qd @ jf.coriolis_torque(robot, q, qd))) < 1e-10


@pytest.mark.parametrize("name", ROBOTS)
def test_wrench_and_forward_dynamics_identities(x64, name):
    robot = ROBOTS[name]()
    rng = np.random.default_rng(3)
    q, qd, qdd = (jnp.asarray(rng.uniform(-2, 2, robot.n)) for _ in range(3))
    w = jnp.asarray(rng.uniform(-2, 2, 6))
    np.testing.assert_allclose(
        jf.rnea(robot, q, qd, qdd, w), jf.rnea(robot, q, qd, qdd) + jf.jacobian(robot, q).T @ w, atol=1e-12
    )
    tau = jf.rnea(robot, q, qd, qdd, w)
    np.testing.assert_allclose(jf.forward_dynamics(robot, q, qd, tau, w), qdd, atol=1e-10)
    np.testing.assert_allclose(jf.rnea(robot, q, 0 * qd, 0 * qdd), jf.gravity_torque(robot, q), atol=1e-12)


def _energy(robot, q, qd):
    return 0.5 * qd @ jf.mass_matrix(robot, q) @ qd - jnp.sum(
        robot.mass * (_com_positions(robot, q) @ jnp.asarray(robot.gravity))
    )


_RK4 = (0.0, 0.5, 0.5, 1.0), (1.0, 2.0, 2.0, 1.0)  # stage offsets and weights


@pytest.mark.parametrize("name", ROBOTS)
def test_passive_fall_conserves_energy(x64, name):
    robot = ROBOTS[name]()
    dt, n = 2e-3, 500
    zeros = jnp.zeros(robot.n)

    def rk4(x, _):
        # the four stages run as a scan, so forward dynamics is compiled once
        def stage(carry, cw):
            acc, k = carry
            c, weight = cw
            q, qd = (a + c * dt * b for a, b in zip(x, k))
            k = (qd, jf.forward_dynamics(robot, q, qd, zeros))
            return (tuple(a + weight * b for a, b in zip(acc, k)), k), None

        (acc, _), _ = jax.lax.scan(stage, ((zeros, zeros), (zeros, zeros)), jnp.asarray(_RK4).T)
        return tuple(a + dt / 6 * b for a, b in zip(x, acc)), None

    q0 = jnp.asarray(robot.q_nominal) + jnp.linspace(0.2, -0.3, robot.n)
    (q, qd), _ = jax.jit(lambda x: jax.lax.scan(rk4, x, None, length=n))((q0, zeros))
    e0, e1 = _energy(robot, q0, zeros), _energy(robot, q, qd)
    kinetic = 0.5 * qd @ jf.mass_matrix(robot, q) @ qd
    assert float(kinetic) > 1.0  # it really fell
    assert abs(float(e1 - e0)) / float(kinetic) < 1e-6


def test_jit_vmap_grad_and_float32():
    robot = jf.puma560()
    rng = np.random.default_rng(4)
    Q = jnp.asarray(rng.uniform(-2, 2, (8, 6)), jnp.float32)
    M = jax.jit(jax.vmap(lambda q: jf.mass_matrix(robot, q)))(Q)
    assert M.shape == (8, 6, 6) and M.dtype == jnp.float32
    for i in range(8):
        np.testing.assert_allclose(M[i], jf.mass_matrix(robot, Q[i]), rtol=1e-5, atol=1e-5)
    g = jax.grad(lambda q: jf.rnea(robot, q, q, q).sum())(Q[0])
    assert g.shape == (6,) and bool(jnp.all(jnp.isfinite(g)))
    tau = jax.vmap(lambda q: jf.forward_dynamics(robot, q, q, q))(Q)
    assert bool(jnp.all(jnp.isfinite(tau)))


def test_float32_agrees_with_float64(x64):
    robot = jf.puma560()
    q = np.array([0.3, 0.8, 2.7, -0.5, 0.9, 0.2])
    M64 = jf.mass_matrix(robot, q)
    M32 = jf.mass_matrix(robot, jnp.asarray(q, jnp.float32))
    robot32 = jax.tree.map(lambda x: np.asarray(x, np.float32), robot)
    M32 = jf.mass_matrix(robot32, jnp.asarray(q, jnp.float32))
    assert M32.dtype == jnp.float32
    np.testing.assert_allclose(M32, M64, rtol=1e-5, atol=1e-5)


def test_payload_and_friction_change_the_model(x64):
    q, qd = np.array([0.3, 0.8, 2.7, -0.5, 0.9, 0.2]), np.array([0.5, -0.4, 0.3, 0.2, -0.1, 0.6])
    base = jf.puma560()
    heavy = jf.with_payload(base, 2.0)
    # a point mass at the tool point: extra gravity torque = J_vᵀ (−m g)
    extra = jf.jacobian(base, q)[:3].T @ (-2.0 * np.asarray(base.gravity))
    np.testing.assert_allclose(jf.gravity_torque(heavy, q) - jf.gravity_torque(base, q), extra, atol=1e-12)
    rough = jf.puma560(friction=True)
    friction = jf.rnea(rough, q, qd, 0 * qd) - jf.rnea(base, q, qd, 0 * qd)
    assert np.all(np.sign(friction) == np.sign(qd))  # friction opposes motion


def test_off_axis_payload_keeps_the_full_inertia_tensor(x64):
    """A payload off the flange axis: the arm with it equals the arm plus a separate point mass."""
    panda = jf.panda()
    m, c = 1.5, np.array([0.03, -0.02, 0.08])
    heavy = jf.with_payload(panda, m, c)
    assert np.any(np.asarray(heavy.inertia)[-1, 3:] != 0)
    q = jnp.asarray(np.random.default_rng(5).uniform(-1, 1, 7))
    # the separate point mass: M_extra = m J_cᵀ J_c, G_extra = J_cᵀ (−m g) with J_c its position Jacobian
    J_c = jax.jacfwd(lambda q: (jf.fk_links(panda, q)[-1] @ jnp.append(c, 1.0))[:3])(q)
    np.testing.assert_allclose(
        jf.mass_matrix(heavy, q), jf.mass_matrix(panda, q) + m * J_c.T @ J_c, atol=1e-12
    )
    np.testing.assert_allclose(
        jf.gravity_torque(heavy, q),
        jf.gravity_torque(panda, q) - m * J_c.T @ jnp.asarray(panda.gravity),
        atol=1e-12,
    )


def test_ur5_armature_makes_its_mass_matrix_invertible(x64):
    q = jnp.asarray(jf.ur5().q_nominal)
    assert float(jnp.linalg.eigvalsh(jf.mass_matrix(jf.ur5(armature=False), q)).min()) < 1e-12
    M = jf.mass_matrix(jf.ur5(), q)
    assert float(jnp.linalg.eigvalsh(M).min()) >= 0.1 - 1e-12
    np.testing.assert_allclose(jnp.diag(M - jf.mass_matrix(jf.ur5(armature=False), q)), 0.1, atol=1e-12)


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda r: jf.rnea(r, np.zeros(6), np.zeros(5), np.zeros(6)), "qd"),
        (lambda r: jf.rnea(r, np.zeros(6), np.zeros(6), np.full(6, np.nan)), "qdd"),
        (lambda r: jf.rnea(r, np.zeros(6), np.zeros(6), np.zeros(6), np.zeros(3)), "f_tip"),
        (lambda r: jf.mass_matrix(r, np.zeros(7)), "q"),
        (lambda r: jf.forward_dynamics(r, np.zeros(6), np.zeros(6), np.zeros(2)), "tau"),
        (lambda r: jf.with_payload(r, -1.0), "payload mass"),
        (lambda r: jf.puma560(base_height=np.nan), "base_height"),
        (lambda r: jf.rnea(jf.panda(), np.zeros(7), np.zeros(6), np.zeros(7)), "qd"),
        (lambda r: jf.mass_matrix(jf.ur5(), np.zeros(7)), "q"),
        (lambda r: jf.forward_dynamics(jf.panda(), np.zeros(7), np.zeros(7), np.zeros(6)), "tau"),
    ],
)
def test_bad_input_names_the_argument(call, name):
    with pytest.raises(ValueError, match=name):
        call(jf.puma560())
