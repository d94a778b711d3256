"""The paper's closed loop reproduces the ISE pinned before the loop was split into stages.

Regression values (``tests/data/loop_regression.json``, written by ``make_loop_regression.py`` in
that folder from the implementation's own float64 output): they guard the refactor, they are not
an independent truth — the physics tests in ``test_simulate.py`` are.
"""

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import jaxforce as jf

DATA = json.loads((Path(__file__).parent / "data" / "loop_regression.json").read_text())


def test_paper_task_ise_matches_the_pinned_regression_values_in_float64(x64):
    params = jnp.array(DATA["params"], jnp.float64)
    # one particle at a time: the paper's case as jf.ise runs it
    ise = [float(jf.ise(p, jf.Task())) for p in params]
    np.testing.assert_allclose(ise, DATA["ise"]["paper"], rtol=1e-12)
