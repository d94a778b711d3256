"""Dynamics against the toolbox oracle and against independent formulations (Lagrange, energy)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxforce as jf


def test_dynamics_match_robotics_toolbox(x64, rtb_reference):
    robot, bare = jf.puma560(), jf.puma560(armature=False)
    for s in rtb_reference["states"]:
        q, qd, qdd, w = s["q"], s["qd"], s["qdd"], s["w_base"]
        np.testing.assert_allclose(jf.mass_matrix(robot, q), s["inertia"], atol=1e-9)
        np.testing.assert_allclose(jf.mass_matrix(bare, q), s["inertia_noarm"], atol=1e-9)
        np.testing.assert_allclose(jf.rnea(robot, q, qd, qdd), s["rne"], atol=1e-9)
        np.testing.assert_allclose(jf.rnea(bare, q, qd, qdd), s["rne_noarm"], atol=1e-9)
        np.testing.assert_allclose(jf.gravity_torque(robot, q), s["gravload"], atol=1e-9)
        np.testing.assert_allclose(jf.coriolis_torque(robot, q, qd), s["coriolis_qd"], atol=1e-9)
        np.testing.assert_allclose(jf.rnea(robot, q, qd, qdd, w), s["rne_wrench"], atol=1e-9)


def _com_positions(robot, q):
    links = jf.fk_links(robot, q)
    return jnp.einsum("kij,kj->ki", links[:, :3, :3], jnp.asarray(robot.com)) + links[:, :3, 3]


def _lagrangian(robot, q, qd):
    """Kinetic minus potential energy from link velocities (no RNEA, no CRBA)."""
    (coms, R), (vc, Rdot) = jax.jvp(lambda q: (_com_positions(robot, q), jf.fk_links(robot, q)[:, :3, :3]), (q,), (qd,))
    # body angular velocity: skew(w_body) = R^T Rdot
    W = jnp.einsum("kji,kjl->kil", R, Rdot)
    w_body = jnp.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=-1)
    kinetic = 0.5 * jnp.sum(robot.mass * jnp.sum(vc**2, -1)) + 0.5 * jnp.sum(robot.inertia * w_body**2) \
        + 0.5 * jnp.sum(robot.armature * qd**2)
    potential = -jnp.sum(robot.mass * (coms @ jnp.asarray(robot.gravity)))
    return kinetic - potential


def test_rnea_equals_euler_lagrange(x64):
    robot = jf.puma560()
    rng = np.random.default_rng(1)
    for _ in range(3):
        q, qd, qdd = (jnp.asarray(rng.uniform(-2, 2, 6)) for _ in range(3))
        dL_dqd = lambda q, qd: jax.grad(_lagrangian, 2)(robot, q, qd)
        H = jax.jacfwd(dL_dqd, 1)(q, qd)
        mixed = jax.jacfwd(dL_dqd, 0)(q, qd)
        tau = H @ qdd + mixed @ qd - jax.grad(_lagrangian, 1)(robot, q, qd)
        np.testing.assert_allclose(jf.rnea(robot, q, qd, qdd), tau, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(jf.mass_matrix(robot, q), H, atol=1e-9)


def test_mass_matrix_spd_and_skew_identity(x64):
    robot = jf.puma560()
    rng = np.random.default_rng(2)
    for _ in range(5):
        q, qd = jnp.asarray(rng.uniform(-3, 3, 6)), jnp.asarray(rng.uniform(-2, 2, 6))
        M = jf.mass_matrix(robot, q)
        np.testing.assert_allclose(M, M.T, atol=1e-14)
        assert float(jnp.linalg.eigvalsh(M).min()) > 0
        Mdot = jax.jvp(lambda q: jf.mass_matrix(robot, q), (q,), (qd,))[1]
        # q̇ᵀ(Ṁ − 2C)q̇ = 0 with C q̇ = coriolis_torque
        assert abs(float(qd @ Mdot @ qd - 2 * qd @ jf.coriolis_torque(robot, q, qd))) < 1e-10


def test_wrench_and_forward_dynamics_identities(x64):
    robot = jf.puma560()
    rng = np.random.default_rng(3)
    q, qd, qdd, w = (jnp.asarray(rng.uniform(-2, 2, 6)) for _ in range(4))
    np.testing.assert_allclose(jf.rnea(robot, q, qd, qdd, w),
                               jf.rnea(robot, q, qd, qdd) + jf.jacobian(robot, q).T @ w, atol=1e-12)
    tau = jf.rnea(robot, q, qd, qdd, w)
    np.testing.assert_allclose(jf.forward_dynamics(robot, q, qd, tau, w), qdd, atol=1e-10)
    np.testing.assert_allclose(jf.rnea(robot, q, 0 * qd, 0 * qdd), jf.gravity_torque(robot, q), atol=1e-12)


def _energy(robot, q, qd):
    return 0.5 * qd @ jf.mass_matrix(robot, q) @ qd - jnp.sum(robot.mass * (_com_positions(robot, q) @ jnp.asarray(robot.gravity)))


def test_passive_fall_conserves_energy(x64):
    robot = jf.puma560()
    dt, n = 2e-3, 500

    def f(x):
        q, qd = x
        return qd, jf.forward_dynamics(robot, q, qd, jnp.zeros(6))

    def rk4(x, _):
        k1 = f(x)
        k2 = f(jax.tree.map(lambda a, b: a + 0.5 * dt * b, x, k1))
        k3 = f(jax.tree.map(lambda a, b: a + 0.5 * dt * b, x, k2))
        k4 = f(jax.tree.map(lambda a, b: a + dt * b, x, k3))
        return jax.tree.map(lambda a, b, c, d, e: a + dt / 6 * (b + 2 * c + 2 * d + e), x, k1, k2, k3, k4), None

    q0 = jnp.array([0.0, 0.3, 2.5, 0.2, 0.5, 0.0])
    (q, qd), _ = jax.jit(lambda x: jax.lax.scan(rk4, x, None, length=n))((q0, jnp.zeros(6)))
    e0, e1 = _energy(robot, q0, jnp.zeros(6)), _energy(robot, q, qd)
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


@pytest.mark.parametrize("call, name", [
    (lambda r: jf.rnea(r, np.zeros(6), np.zeros(5), np.zeros(6)), "qd"),
    (lambda r: jf.rnea(r, np.zeros(6), np.zeros(6), np.full(6, np.nan)), "qdd"),
    (lambda r: jf.rnea(r, np.zeros(6), np.zeros(6), np.zeros(6), np.zeros(3)), "f_tip"),
    (lambda r: jf.mass_matrix(r, np.zeros(7)), "q"),
    (lambda r: jf.forward_dynamics(r, np.zeros(6), np.zeros(6), np.zeros(2)), "tau"),
    (lambda r: jf.with_payload(r, -1.0), "payload mass"),
    (lambda r: jf.puma560(base_height=np.nan), "base_height"),
])
def test_bad_input_names_the_argument(call, name):
    with pytest.raises(ValueError, match=name):
        call(jf.puma560())
