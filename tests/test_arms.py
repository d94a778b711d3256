"""The closed loop on the UR5 and the Panda (7 DOF, modified DH) pressing down on a table.

Independent truths: the analytic steady force of impedance + spring in series,
``f = k_env f_d / (k_env + k)`` (x_goal on the wall plane), the rest position ``x_wall + f/k_env``
on the plane's normal, the held tangential position, and a finite gradient.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxforce as jf

PARAMS = (0.5, 30.0, 50.0)  # (m, b, k): settles well inside the 2 s horizon on every arm


@pytest.fixture(scope="module", params=["ur5", "panda"])
def arm_run(request):
    old = jax.config.read("jax_enable_x64")
    jax.config.update("jax_enable_x64", True)
    task = jf.Task(robot=getattr(jf, request.param)())
    traj = jax.tree.map(np.asarray, jf.simulate(jnp.array(PARAMS), task))
    jax.config.update("jax_enable_x64", old)
    return task, traj


def test_steady_force_is_the_series_spring_value(arm_run):
    task, traj = arm_run
    m, b, k = PARAMS
    assert not traj.failed
    f_ss = float(task.k_env) * float(task.f_desired) / (float(task.k_env) + k)
    np.testing.assert_allclose(traj.f[-1], f_ss, rtol=1e-3)  # measured 1.2e-4 on both arms (float64)


def test_tool_rests_on_the_plane_at_the_spring_compression(arm_run):
    task, traj = arm_run
    np.testing.assert_allclose(traj.x[-1], float(task.x_wall) + traj.f[-1] / float(task.k_env), atol=1e-5)
    np.testing.assert_allclose(traj.x, traj.tool @ np.asarray(task.wall_normal), atol=1e-12)


def test_tangential_position_is_held(arm_run):
    task, traj = arm_run
    n, start = np.asarray(task.wall_normal), np.asarray(task.start)
    offset = traj.tool - start
    drift = np.linalg.norm(offset - (offset @ n)[:, None] * n, axis=1)
    assert drift.max() < 2e-3  # m, during the approach and the contact transient
    assert drift[-200:].max() < 1e-4  # m, at rest


def test_gradient_through_the_panda_loop_is_finite(x64):
    task = jf.Task(robot=jf.panda(), duration=0.3)
    g = jax.jacfwd(jf.ise)(jnp.array(PARAMS), task)  # forward mode: 3 parameters
    assert np.all(np.isfinite(np.asarray(g))) and np.any(np.asarray(g) != 0)


def test_every_vendored_urdf_arm_settles_at_the_series_spring_force():
    """The committed URDF study (docs/results/urdf_arms.json, python -m jaxforce.experiments.arms
    --study urdf): every arm of URDF_ARMS tuned, its final force within 2 % of k_env f_d / (k_env + k)."""
    import json
    from pathlib import Path

    from jaxforce.experiments import arms

    record = json.loads((Path(__file__).parents[1] / "docs" / "results" / arms.URDF_JSON_NAME).read_text())
    assert list(record["arms"]) == list(arms.URDF_ARMS)
    for name, r in record["arms"].items():
        m, b, k = r["params"]
        assert r["f_analytic"] == pytest.approx(500.0 * 30.0 / (500.0 + k)), name
        assert r["f_final"] == pytest.approx(r["f_analytic"], rel=0.02), name
