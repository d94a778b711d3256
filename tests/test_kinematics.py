"""Kinematics against the toolbox oracle, hand values, autodiff and finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxforce as jf

QN = np.array([0.0, np.pi / 4, np.pi, 0.0, np.pi / 4, 0.0])


def test_fk_hand_values(x64):
    robot = jf.puma560()
    np.testing.assert_allclose(jf.fk(robot, np.zeros(6))[:3, 3], [0.4521, -0.15005, 0.4318], atol=1e-12)
    np.testing.assert_allclose(jf.fk(robot, QN)[:3, 3], [0.59630, -0.15005, -0.01435], atol=1e-5)
    # the qn = (0, pi/4, -pi, 0, pi/4, 0) is the same pose
    np.testing.assert_allclose(jf.fk(robot, QN * [1, 1, -1, 1, 1, 1]), jf.fk(robot, QN), atol=1e-12)


def test_base_height_lifts_the_tool(x64):
    q = np.array([0.3, -0.2, 0.5, 0.1, 0.4, -0.3])
    lifted = jf.fk(jf.puma560(base_height=0.6718), q)
    np.testing.assert_allclose(lifted[:3, 3], np.asarray(jf.fk(jf.puma560(), q)[:3, 3]) + [0, 0, 0.6718], atol=1e-12)


def test_fk_and_jacobian_match_robotics_toolbox(x64, rtb_reference):
    robot = jf.puma560()
    for s in rtb_reference["states"]:
        np.testing.assert_allclose(jf.fk(robot, s["q"]), s["fk"], atol=1e-9)
        np.testing.assert_allclose(jf.jacobian(robot, s["q"]), s["jacob0"], atol=1e-9)
    np.testing.assert_allclose(jf.fk(robot, np.zeros(6)), rtb_reference["fk_qz"], atol=1e-9)


def test_fk_links_last_frame_is_fk(x64):
    robot = jf.puma560()
    q = np.array([0.1, 0.7, 2.9, -0.4, 0.6, 1.1])
    links = jf.fk_links(robot, q)
    assert links.shape == (6, 4, 4)
    np.testing.assert_allclose(links[-1], jf.fk(robot, q), atol=1e-14)
    for T in links:  # every frame is a rigid transform
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)


def test_jacobian_matches_autodiff_and_finite_differences(x64):
    robot = jf.puma560()
    q = jnp.array([0.2, 0.9, 2.6, 0.3, -0.7, 0.5])
    J = jf.jacobian(robot, q)
    J_pos = jax.jacfwd(lambda q: jf.fk(robot, q)[:3, 3])(q)
    np.testing.assert_allclose(J[:3], J_pos, atol=1e-12)
    # angular part: (R(q + h e_i) - R(q - h e_i)) R^T / 2h is skew(omega_i)
    h = 1e-6
    R = jf.fk(robot, q)[:3, :3]
    for i in range(6):
        e = jnp.zeros(6).at[i].set(h)
        W = (jf.fk(robot, q + e)[:3, :3] - jf.fk(robot, q - e)[:3, :3]) @ R.T / (2 * h)
        np.testing.assert_allclose([W[2, 1], W[0, 2], W[1, 0]], J[3:, i], atol=1e-8)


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


def test_ik_converges_from_random_nearby_targets(x64):
    robot = jf.puma560()
    q_start = jnp.asarray(QN)
    key = jax.random.key(0)
    dq = jax.random.uniform(key, (100, 6), minval=-0.3, maxval=0.3)
    targets = jax.vmap(lambda d: jf.fk(robot, q_start + d))(dq)
    q, residual = jax.jit(jax.vmap(lambda T: jf.ik(robot, T, q_start, iters=30)))(targets)
    assert float(jnp.max(residual)) < 1e-8
    # FK o IK = id on the targets
    np.testing.assert_allclose(jax.vmap(lambda q: jf.fk(robot, q))(q), targets, atol=1e-8)


def test_ik_is_differentiable_and_float32_works():
    robot = jf.puma560()
    q0 = jnp.asarray(QN, jnp.float32)
    T = jf.fk(robot, q0 + 0.05)
    q, res = jax.jit(lambda T: jf.ik(robot, T, q0, iters=10))(T)
    assert q.dtype == jnp.float32 and float(res) < 1e-4
    g = jax.grad(lambda x: jf.ik(robot, jf.fk(robot, q0).at[0, 3].add(x), q0, iters=5)[0].sum())(0.01)
    assert np.isfinite(float(g))


@pytest.mark.parametrize("call, name", [
    (lambda r: jf.fk(r, np.zeros(5)), "q"),
    (lambda r: jf.fk(r, np.array([0, 0, np.nan, 0, 0, 0])), "q"),
    (lambda r: jf.jacobian(r, np.zeros((6, 1))), "q"),
    (lambda r: jf.pose_error(np.eye(3), np.eye(4)), "T"),
    (lambda r: jf.ik(r, np.eye(4), np.zeros(6), iters=0), "iters"),
    (lambda r: jf.ik(r, np.eye(4), np.full(6, np.inf)), "q_init"),
])
def test_bad_input_names_the_argument(call, name):
    with pytest.raises(ValueError, match=name):
        call(jf.puma560())
