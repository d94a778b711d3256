"""Online adapter: the RLS stiffness estimate converges (synthetic signal and closed loop), and after
a 500 -> 2000 N/m switch the scheduled controller's post-switch ISE is below the fixed one's."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxforce as jf
from jaxforce.adapt import GainSchedule, nearest_index, rls_update

DT = 1e-3
GRID = jnp.array([250.0, 500.0, 1000.0, 2000.0, 5000.0, 10000.0])
# gains a full PSO (10 × 15, key 0, 2 s horizon) found per grid stiffness (robust.gain_schedule)
TUNED = jnp.array(
    [
        [0.1, 7.19, 0.173],
        [0.1, 13.16, 0.793],
        [0.1, 27.92, 0.184],
        [0.1, 37.57, 29.56],
        [0.1, 50.49, 2.23],
        [0.1, 70.06, 31.72],
    ]
)
SCHEDULE = GainSchedule(GRID, TUNED)
# one task structure (schedule on, a switch) for every closed loop here: one compile
SWITCH = jf.Task(duration=1.0, k_env=500.0, switch_time=0.5, k_env_after=2000.0, schedule=SCHEDULE)


def _run_rls(phi, f, k0, forgetting):
    def body(carry, x):
        k, p = rls_update(*carry, x[0], x[1], forgetting, (x[1] > 0) & (x[0] > 1e-4))
        return (k, p), k

    return np.asarray(jax.lax.scan(body, (jnp.asarray(k0), jnp.asarray(1e6)), (phi, f))[1])


def test_rls_converges_within_2pct_in_0p2s_on_a_synthetic_contact():
    t = jnp.arange(0.0, 1.0, DT)
    depth = jnp.clip(0.08 * (t - 0.1), 0.0, 0.02) + 1e-3 * jnp.sin(30 * t) * (t > 0.1)
    k_true = jnp.where(t < 0.5, 800.0, 3000.0)
    k_hat = _run_rls(depth, k_true * depth, 500.0, 0.95)
    t = np.asarray(t)
    contact = t[np.argmax(np.asarray(depth) > 1e-4)]
    for start, k in ((contact, 800.0), (0.5, 3000.0)):
        window = (t >= start + 0.2) & (t < (0.5 if start < 0.5 else 1.0))
        assert np.max(np.abs(k_hat[window] / k - 1.0)) < 0.02


def test_nearest_index_is_log_scale():
    assert [int(nearest_index(SCHEDULE, k)) for k in (300.0, 720.0, 700.0, 1500.0, 1e5)] == [0, 2, 1, 3, 5]


@pytest.fixture(scope="module")
def closed_loops():
    wall_1000 = SWITCH.replace(switch_time=0.0, k_env_after=1000.0)  # nominal 500, true 1000
    fixed_rows = GainSchedule(GRID, jnp.broadcast_to(TUNED[1], TUNED.shape))  # re-tunes to itself
    runs = {
        "estimate": jf.simulate(TUNED[1], wall_1000),
        "adaptive": jf.simulate(TUNED[1], SWITCH),
        "fixed": jf.simulate(TUNED[1], SWITCH.replace(schedule=fixed_rows)),
    }
    return {k: jax.tree.map(np.asarray, v) for k, v in runs.items()}


def test_rls_estimate_converges_within_2pct_in_0p2s_of_contact_in_the_closed_loop(closed_loops):
    tr = closed_loops["estimate"]
    assert not tr.failed
    contact = tr.t[np.argmax(tr.f > 0)]
    later = tr.t >= contact + 0.2
    assert np.max(np.abs(tr.k_hat[later] / 1000.0 - 1.0)) < 0.02
    assert tr.k_hat[0] == 500.0  # starts from the nominal stiffness


def _post_switch_ise(tr, switch_time):
    after = tr.t >= switch_time
    return float(np.sum((tr.f_ref - tr.f)[after] ** 2) * DT)


def test_scheduled_controller_beats_fixed_gains_after_a_stiffness_switch(closed_loops):
    adaptive, fixed = closed_loops["adaptive"], closed_loops["fixed"]
    assert not adaptive.failed and not fixed.failed
    before = adaptive.t < 0.5
    np.testing.assert_array_equal(adaptive.f[before], fixed.f[before])  # same until the switch
    ise_adaptive, ise_fixed = _post_switch_ise(adaptive, 0.5), _post_switch_ise(fixed, 0.5)
    assert ise_adaptive < 0.8 * ise_fixed, (ise_adaptive, ise_fixed)
    assert abs(adaptive.k_hat[-1] / 2000.0 - 1.0) < 0.02
