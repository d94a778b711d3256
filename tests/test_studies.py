"""Studies: plant mismatch changes the plant only (by construction), the post-switch ISE and the
markdown writer, and the switch study end to end on a fixed schedule (the full ``run_all`` is
opt-in, JAXFORCE_SLOW_TESTS=1: it compiles eight closed loops)."""

import json
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxforce as jf
from jaxforce import studies
from jaxforce.adapt import GainSchedule

SHORT = jf.Task(duration=0.4)  # the structure of test_simulate's SHORT: shares its compile
GOOD = jnp.array([0.1, 13.0, 0.8])


def test_plant_mismatch_changes_the_plant_only():
    nominal = jax.tree.map(np.asarray, jf.simulate(GOOD, SHORT))
    heavy_task = SHORT.replace(plant=jf.with_payload(jf.puma560(), 2.0))
    heavy = jax.tree.map(np.asarray, jf.simulate(GOOD, heavy_task))
    same = jax.tree.map(np.asarray, jf.simulate(GOOD, SHORT.replace(plant=jf.puma560())))
    # the controller's model is untouched ...
    for a, b in zip(heavy_task.robot, jf.puma560()):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # ... so from the same start state it computes the same torque; only the arm then moves differently
    np.testing.assert_array_equal(heavy.tau[0], nominal.tau[0])
    assert np.max(np.abs(heavy.q[-1] - nominal.q[-1])) > 1e-4
    # a plant identical to the robot is the plant=None loop
    for a, b in zip(same, nominal):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)


def test_post_switch_ise_sums_only_after_the_switch():
    t = np.arange(0.0, 1.0, 0.01)
    traj = jf.Trajectory(*([None] * 14))._replace(t=t, f=np.zeros_like(t), f_ref=np.where(t >= 0.5, 2.0, 1.0))
    assert studies.post_switch_ise(traj, 0.5) == pytest.approx(50 * 4.0 * 0.01)
    assert studies.post_switch_ise(traj, 0.0) == pytest.approx((50 * 1.0 + 50 * 4.0) * 0.01)


def _fake_results():
    r = {"k_env": [500.0, 2000.0], "ise": {"fixed_500": [1.0, math.inf], "robust_worst": [2.0, 3.0]},
         "worst_ise": {"fixed_500": math.inf, "robust_worst": 3.0}, "mean_ise": {"fixed_500": math.inf, "robust_worst": 2.5},
         "params": {"fixed_500": [0.1, 13.0, 0.8], "robust_worst": [0.1, 20.0, 1.0]}}
    s = {"k_before": 500.0, "k_after": 2000.0, "switch_time": 1.0, "duration": 2.0,
         "post_switch_ise": {"fixed": 3.0, "adaptive": 2.0, "oracle": 1.0},
         "total_ise": {"fixed": 4.0, "adaptive": 3.0, "oracle": 2.0},
         "k_hat_within_2pct_after_s": 0.05, "rls_forgetting": 0.95, "retune_ratio": 1.1}
    m = {"conditions": ["nominal", "payload 2 kg"], "ise": {"nominal gains": [1.0, 2.0]},
         "overshoot_pct": {"nominal gains": [5.0, 9.0]}, "params": {}, "noise_std": 0.5, "k_env": 500.0}
    return {"robust": r, "switch": s, "mismatch": m}


def test_markdown_has_the_three_tables():
    md = studies._markdown(_fake_results())
    assert md.startswith("# Beyond the paper")
    assert "| 2000 | inf | 3 |" in md and "| **worst** | **inf** | **3** |" in md
    assert "| adaptive | 2 | 3 |" in md and "| payload 2 kg | 2 / 9 |" in md


def test_switch_study_table_and_figure(tmp_path):
    # the structure of test_adapt's SWITCH loop (6-point schedule, 1 s): shares its compile
    grid = jnp.array([250.0, 500.0, 1000.0, 2000.0, 5000.0, 10000.0])
    sched = GainSchedule(grid, jnp.array([[0.1, 7.19, 0.173], [0.1, 13.16, 0.793], [0.1, 27.92, 0.184],
                                          [0.1, 37.57, 29.56], [0.1, 50.49, 2.23], [0.1, 70.06, 31.72]]))
    table, fig, traj = studies.switch_study(jf.Task(duration=1.0), sched, switch_time=0.5)
    assert traj.f.shape == (3, 1000)
    post = table["post_switch_ise"]
    assert set(post) == {"fixed", "adaptive", "oracle"} and all(np.isfinite(list(post.values())))
    assert post["adaptive"] < post["fixed"]
    assert table["k_hat_within_2pct_after_s"] < 0.2
    fig.savefig(tmp_path / "switch.png")
    assert (tmp_path / "switch.png").stat().st_size > 1000
    with pytest.raises(ValueError, match="grid"):
        studies.switch_study(jf.Task(duration=1.0), sched, k_after=1500.0)


@pytest.mark.skipif(os.environ.get("JAXFORCE_SLOW_TESTS") != "1", reason="compiles 8 loops (minutes)")
def test_run_all_quick_writes_tables_and_figures(tmp_path):
    results = studies.run_all(tmp_path, quick=True)
    for name in ("extended.md", "extended.json", "robust.png", "switch.png", "mismatch.png"):
        assert (tmp_path / name).exists()
    assert json.loads((tmp_path / "extended.json").read_text())["quick"] is True
    assert set(results) == {"quick", "robust", "switch", "mismatch"}
