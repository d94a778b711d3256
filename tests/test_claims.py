"""The README's claims, checked at reduced size (``Config.quick()``: T = 0.5 s, 4 particles × 2
iterations, the same compiled shapes as test_experiments through the shared fixture):

- re-tuned ("adaptive") gains are at least as good as the fixed gains at every stiffness;
- the fixed gains degrade when the wall is twice as stiff as the one they were tuned on;
- beyond the paper: after a mid-task stiffness switch the online adapter beats the fixed gains,
  and the robust gains' worst case over the sweep is below the fixed gains' worst case.
"""

import pytest

from jaxforce import experiments as E
from jaxforce.experiments import studies


@pytest.fixture(scope="module")
def paper(quick_reproduction):
    return E.summarize(quick_reproduction)


def test_adaptive_ise_is_at_most_the_fixed_ise_at_every_stiffness(paper):
    for row in paper.rows:
        assert row.adaptive.metrics.ise <= row.fixed.metrics.ise * (1 + 1e-6), row.k_env
    assert paper.checks.adaptive_ise_le_fixed_every_k_env


def test_fixed_gains_degrade_at_twice_the_stiffness(paper):
    doubled = paper.row(2 * E.FIXED_K_ENV)
    assert doubled.fixed.metrics.ise > 1.5 * doubled.adaptive.metrics.ise


def test_adaptive_beats_fixed_after_a_stiffness_switch(paper):
    c = paper.config
    result, _ = studies.switch_study(
        c.task(), studies.schedule_of(paper), E.FIXED_K_ENV, c.switch_k_after, c.switch_time
    )
    assert result.run("adaptive").post_switch_ise < result.run("fixed").post_switch_ise


def test_robust_worst_case_is_below_the_fixed_worst_case(paper):
    r = studies.robust_study(paper.config, paper)
    assert r.curve("robust_worst").worst_ise < r.curve("fixed").worst_ise
    assert r.curve("fixed").ise == tuple(row.fixed.metrics.ise for row in paper.rows)  # shared gains
