"""The notebook's live explorer: each move of a slider draws exactly ``jf.simulate``'s force and
reference (its own compiled program keeps only those, stacked a chunk of steps at a time), without
compiling again."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxforce as jf
from jaxforce import experiments as E
from jaxforce.experiments.explorer import Explorer, _response, chunk_steps, sliders

TASK = jf.Task(duration=E.QUICK["duration"])  # the notebooks' reduced horizon: compiled once for both


def _assert_draws(explorer, params, k_env, f_d):
    traj = jf.simulate(jnp.asarray(params), TASK.replace(k_env=k_env, f_desired=f_d))
    for line, y in ((explorer.force_line, traj.f), (explorer.reference_line, traj.f_ref)):
        np.testing.assert_array_equal(line.get_xdata(), np.asarray(traj.t))
        np.testing.assert_array_equal(line.get_ydata(), np.asarray(y))
    assert explorer.last == {k: float(v) for k, v in jf.metrics(traj).items()}


def test_update_draws_the_simulated_force_without_compiling_again():
    explorer = Explorer(TASK, (1.0, 60.0, 10.0))
    _assert_draws(explorer, (1.0, 60.0, 10.0), 500.0, 30.0)
    assert chunk_steps(TASK.n_steps, 4) == 125  # 4 chunks of 125 float32 steps (500 bytes per record)
    compiled = _response._cache_size()
    m = explorer.update(2.0, 30.0, 5.0, 2000.0, 20.0)
    assert _response._cache_size() == compiled
    _assert_draws(explorer, (2.0, 30.0, 5.0), 2000.0, 20.0)
    assert m["ise"] == explorer.last["ise"] and "k_env = 2000 N/m, f_d = 20 N" in explorer.axes.get_title()
    lo, hi = explorer.axes.get_ylim()
    assert lo <= float(np.min(explorer.force_line.get_ydata())) and hi >= 20.0  # rescaled to the data


def test_sliders_move_the_explorer():
    pytest.importorskip("ipywidgets")
    explorer = Explorer(TASK, (1.0, 60.0, 10.0))
    box = sliders(explorer)
    by_name = {c.description.split()[0]: c for c in box.children if hasattr(c, "description")}
    assert {"m", "b", "k", "k_env", "f_d"} <= set(by_name)
    by_name["k_env"].value = 1000.0
    by_name["f_d"].value = 25.0
    assert (explorer.k_env, explorer.f_desired) == (1000.0, 25.0)
    _assert_draws(explorer, (1.0, 60.0, 10.0), 1000.0, 25.0)


def test_a_chunk_is_the_largest_divisor_of_the_steps_that_fits_512_bytes():
    assert [chunk_steps(n, 4) for n in (2000, 500, 300, 128, 7, 257)] == [125, 125, 100, 128, 7, 1]
    assert [chunk_steps(n, 8) for n in (2000, 300, 64, 97)] == [50, 60, 64, 1]
