"""Studies: plant mismatch changes the plant only (by construction), the post-switch ISE, the
switch study end to end on a fixed schedule, and the extended report and figures from typed
results (the full ``studies.run`` is in the slow tier: it compiles eight loops)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxforce as jf
from jaxforce import experiments as E
from jaxforce.adapt import GainSchedule
from jaxforce.experiments import figures, report, results, studies
from jaxforce.experiments.results import (
    ExtendedResults,
    GainCurve,
    MismatchResult,
    MismatchSet,
    RobustResult,
    SwitchResult,
    SwitchRun,
)

SHORT = jf.Task(duration=0.4)  # the structure of test_simulate's SHORT: shares its compile
GOOD = jnp.array([0.1, 13.0, 0.8])
# the structure of test_adapt's SWITCH loop (6-point schedule, 1 s): shares its compile
GRID = jnp.array([250.0, 500.0, 1000.0, 2000.0, 5000.0, 10000.0])
SCHEDULE = GainSchedule(
    GRID,
    jnp.array(
        [
            [0.1, 7.19, 0.173],
            [0.1, 13.16, 0.793],
            [0.1, 27.92, 0.184],
            [0.1, 37.57, 29.56],
            [0.1, 50.49, 2.23],
            [0.1, 70.06, 31.72],
        ]
    ),
)


def test_plant_mismatch_changes_the_plant_only(x64):
    good = np.asarray(GOOD, dtype=np.float64)
    nominal = jax.tree.map(np.asarray, jf.simulate(good, SHORT))
    heavy_task = SHORT.replace(plant=jf.with_payload(jf.puma560(), 2.0))
    heavy = jax.tree.map(np.asarray, jf.simulate(good, heavy_task))
    same = jax.tree.map(np.asarray, jf.simulate(good, SHORT.replace(plant=jf.puma560())))
    # the controller's model is untouched ...
    assert heavy_task.robot == jf.puma560() and heavy_task.plant != jf.puma560()
    # ... so from the same start state it computes the same torque (to rounding: the two programs
    # fuse differently); only the arm then moves differently
    scale = np.max(np.abs(nominal.tau[0]))
    np.testing.assert_allclose(heavy.tau[0], nominal.tau[0], rtol=1e-12, atol=1e-13 * scale)
    assert np.max(np.abs(heavy.q[-1] - nominal.q[-1])) > 1e-4
    # a plant identical to the robot is the plant=None loop, to rounding (float64: the controller's
    # tables are compiled-in constants with cos(π/2) folded to 0, the plant's are traced leaves)
    for name, a, b in zip(jf.Trajectory._fields, same, nominal):
        if b is None:  # a record of an option this task leaves off (the 6-D admittance's)
            assert a is None, name
            continue
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6, err_msg=name)


def test_post_switch_ise_sums_only_after_the_switch():
    t = np.arange(0.0, 1.0, 0.01)
    traj = jf.Trajectory(*([None] * len(jf.Trajectory._fields)))._replace(
        t=t, f=np.zeros_like(t), f_ref=np.where(t >= 0.5, 2.0, 1.0)
    )
    assert studies.post_switch_ise(traj, 0.5) == pytest.approx(50 * 4.0 * 0.01)
    assert studies.post_switch_ise(traj, 0.0) == pytest.approx((50 * 1.0 + 50 * 4.0) * 0.01)


@pytest.fixture(scope="module")
def switch():
    return studies.switch_study(jf.Task(duration=1.0), SCHEDULE, switch_time=0.5)


def test_switch_study_result_and_trajectories(switch):
    result, traj = switch
    assert traj.f.shape == (3, 1000)
    assert [r.name for r in result.runs] == ["fixed", "adaptive", "oracle"]
    assert all(np.isfinite(r.post_switch_ise) and r.post_switch_ise <= r.total_ise for r in result.runs)
    assert result.run("adaptive").post_switch_ise < result.run("fixed").post_switch_ise
    assert result.k_hat_within_2pct_after_s < 0.2
    assert result.run("oracle").params == pytest.approx(tuple(float(v) for v in SCHEDULE.params[3]))
    with pytest.raises(ValueError, match="grid"):
        studies.switch_study(jf.Task(duration=1.0), SCHEDULE, k_after=1500.0)


def _fake_extended(switch_result):
    ks = (500.0, 2000.0)
    robust = RobustResult(
        ks,
        (
            GainCurve("fixed", ((0.1, 13.0, 0.8),) * 2, (1.0, math.inf)),
            GainCurve("robust_worst", ((0.1, 20.0, 1.0),) * 2, (2.0, 3.0)),
            GainCurve("per_stiffness", ((0.1, 13.0, 0.8), (0.1, 37.0, 29.0)), (1.0, 2.5)),
        ),
    )
    mismatch = MismatchResult(
        500.0,
        0.5,
        ("nominal", "payload 2 kg"),
        (
            MismatchSet("nominal gains", (0.1, 13.0, 0.8), (1.0, 2.0), (5.0, 9.0)),
            MismatchSet("tuned on 'all'", (0.1, 14.0, 0.9), (1.2, 1.5), (0.0, 1.0)),
        ),
    )
    return ExtendedResults(
        "jaxforce reproduce --extended --quick", E.Config.quick(), robust, switch_result, mismatch, 12.0
    )


def test_extended_markdown_has_the_three_tables(switch):
    md = report.extended_markdown(_fake_extended(switch[0]))
    assert md.startswith("# Beyond the paper")
    assert "| 2000 | ∞ | 3 | 2.5 |" in md and "| **worst** | **∞** | **3** | **2.5** |" in md
    assert "| payload 2 kg | 2 / 9 | 1.5 / 1 |" in md
    assert "25 % on payload 2 kg" in md  # 1 − 1.5/2: re-tuning recovers a quarter of the ISE
    assert f"| adaptive | {switch[0].run('adaptive').post_switch_ise:.3g} |" in md


def test_extended_results_survive_json(switch):
    ext = _fake_extended(switch[0])
    back = results.loads(ExtendedResults, results.dumps(ext))
    assert back == ext and back.robust.curve("fixed").worst_ise == math.inf


def test_extended_figures_follow_the_style(switch):
    figs = figures.extended_figures(_fake_extended(switch[0]), switch[1])
    assert set(figs) == set(figures.EXTENDED_FIGURES)
    for name, fig in figs.items():
        assert fig.dpi == figures.DPI and fig.get_figwidth() == figures.WIDTH, name
        for ax in fig.axes:
            assert ax.get_legend() is not None and "(" in ax.get_ylabel(), name


def test_switch_result_type_is_exported():
    assert (
        SwitchResult._fields[:3] == ("k_before", "k_after", "switch_time") and SwitchRun._fields[0] == "name"
    )


def test_reproduce_extended_quick_writes_tables_and_figures(quick_reproduction, tmp_path):
    paper = E.summarize(quick_reproduction, extended=True)
    ext = E.reproduce_extended(tmp_path, E.Config.quick(), paper)
    for name in E.EXTENDED_OUTPUT_FILES:
        assert (tmp_path / name).stat().st_size > 0, name
    assert results.loads(ExtendedResults, (tmp_path / "extended.json").read_text()) == ext
