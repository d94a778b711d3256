"""Pareto fronts: hypervolume against hand-computed cases, the Chebyshev front search on a
problem whose front is known in closed form, and the closed loop's front (non-dominated, its
values reproducing its objectives)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxforce as jf
from jaxforce import objectives as O
from jaxforce import pareto


def test_hypervolume_2d_is_the_staircase_area():
    # (1,3), (2,2), (3,1) below (4,4): strips 3·1 + 2·1 + 1·1 = 6; a dominated point, a point
    # outside the reference and a repeated point add nothing
    pts = [[1, 3], [2, 2], [3, 1], [3, 3], [5, 0.5], [2, 2]]
    assert jf.hypervolume(pts, [4, 4]) == pytest.approx(6.0)
    assert jf.hypervolume([[1, 1]], [4, 4]) == pytest.approx(9.0)
    assert jf.hypervolume(np.zeros((0, 2)), [1, 1]) == 0.0


def test_hypervolume_3d_by_slices_is_the_union_of_boxes():
    # two boxes below (2,2,2): [0,2)×[1,2)×[0,2) (vol 4) and [1,2)×[0,2)×[1,2) (vol 2), overlap
    # [1,2)×[1,2)×[1,2) (vol 1): the union is 5
    assert jf.hypervolume([[0, 1, 0], [1, 0, 1]], [2, 2, 2]) == pytest.approx(5.0)
    assert jf.hypervolume([[0, 0, 0]], [1, 2, 3]) == pytest.approx(6.0)
    # a Monte-Carlo check of a random 3-D set
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 1, (8, 3))
    y = rng.uniform(0, 1, (200_000, 3))
    mc = np.mean(np.any(np.all(p[None] <= y[:, None], axis=2), axis=1))
    assert jf.hypervolume(p, [1, 1, 1]) == pytest.approx(mc, abs=5e-3)
    with pytest.raises(ValueError, match="points must be"):
        jf.hypervolume([[1, 2, 3, 4]], [5, 5, 5, 5])


def test_non_dominated_mask_by_hand():
    f = jnp.array([[1.0, 3.0], [2.0, 2.0], [2.0, 3.0], [jnp.inf, 0.0], [3.0, 1.0], [1.0, 3.0]])
    assert pareto.non_dominated(f).tolist() == [True, True, False, False, True, True]


def test_simplex_weights():
    w2 = pareto.simplex_weights(2, 5)
    np.testing.assert_allclose(w2.sum(axis=1), 1.0)
    assert w2.shape == (5, 2) and w2.min() > 0
    w3 = pareto.simplex_weights(3, 15)  # h = 4: 15 points
    assert w3.shape == (15, 3)
    np.testing.assert_allclose(w3.sum(axis=1), 1.0)
    with pytest.raises(ValueError, match="2 or 3"):
        pareto.simplex_weights(4, 10)


def _two_parabolas(x):
    # f1 = (x - 0)², f2 = (x - 2)² on [-3, 3]: the Pareto set is x in [0, 2], its front
    # f2 = (2 - sqrt(f1))², f1 in [0, 4]
    x = x[:, 0]
    return jnp.stack([x**2, (x - 2.0) ** 2], axis=1)


def test_front_search_finds_the_known_front():
    w = pareto.simplex_weights(2, 9)
    r = pareto.minimize_front(
        _two_parabolas, jax.random.key(0), jnp.array([-3.0]), jnp.array([3.0]), w, n_particles=8, iters=15
    )
    f = np.asarray(r.f)[np.asarray(r.front)]
    np.testing.assert_allclose(f[:, 1], (2 - np.sqrt(f[:, 0])) ** 2, atol=1e-4)  # on the front's curve
    # the returned set is non-dominated, and every candidate left out is dominated by one in it
    for i in range(len(f)):
        assert not np.any(np.all(f <= f[i], axis=1) & np.any(f < f[i], axis=1))
    for g in np.asarray(r.f)[~np.asarray(r.front)]:
        assert np.any(np.all(f <= g, axis=1) & np.any(f < g, axis=1)) or not np.all(np.isfinite(g))
    # each swarm's best is the minimiser of its augmented Chebyshev scalarisation, which a dense
    # NumPy grid of the same formula (with the search's z and s) locates independently
    grid = np.linspace(-3, 3, 600_001)
    fg = np.stack([grid**2, (grid - 2) ** 2], axis=1)
    z, sc = np.asarray(r.ideal, float), np.asarray(r.scale, float)
    for wi, xb in zip(np.asarray(r.weights, float), np.asarray(r.x)[-len(w) :, 0]):
        d = wi * (fg - z) / sc
        x_true = grid[np.argmin(d.max(axis=1) + pareto.RHO * d.sum(axis=1))]
        assert 0 <= x_true <= 2 and abs(xb - x_true) < 0.01
    # the true front's hypervolume below (4, 4): ∫₀⁴ (4 − (2 − √a)²) da = ∫₀⁴ (4√a − a) da = 40/3;
    # a finite set of points on it measures less, and a dense one tends to it
    t = np.linspace(0, 2, 4001)
    assert jf.hypervolume(np.stack([t**2, (t - 2) ** 2], axis=1), [4, 4]) == pytest.approx(40 / 3, rel=1e-3)
    assert 0.8 * 40 / 3 < jf.hypervolume(f, [4, 4]) <= 40 / 3


SHORT = jf.Task(duration=0.4, k_env=5000.0)  # test_objectives' horizon
SPACE = jf.Space(b=(5.0, 200.0), k=(50.0, 1000.0), ramp_slope=(0.6, 1.2, "linear"), fixed={"m": 0.1})


@pytest.fixture(scope="module")
def loop_front():
    return jf.pareto_front(
        SHORT,
        jax.random.key(1),
        ("ise", "peak_force"),
        space=SPACE,
        n_weights=4,
        n_particles=4,
        iters=2,
        n_probe=8,
    )


def test_closed_loop_front_is_non_dominated_and_reproduces(loop_front):
    f = loop_front.points
    assert f.shape[1] == 2 and len(f) >= 1 and np.all(np.isfinite(f))
    for i in range(len(f)):
        others = np.delete(f, i, axis=0)
        assert not np.any(np.all(others <= f[i], axis=1) & np.any(others < f[i], axis=1))
    assert list(loop_front.values) == ["b", "k", "ramp_slope"]
    assert np.all(np.diff(f[:, 0]) > 0) and np.all(np.diff(f[:, 1]) < 0)  # sorted, a trade-off
    # the values reproduce their objectives with the one-run metrics
    i = 0
    params, task = SPACE.resolve({n: float(v[i]) for n, v in loop_front.values.items()}, SHORT)
    m = O.run_metrics(params, task)
    np.testing.assert_allclose([float(m.ise), float(m.peak_force)], f[i], rtol=1e-4)
    assert loop_front.evaluations == 8 + 4 * (4 * 3 + 1)


def test_pareto_front_bad_input():
    with pytest.raises(ValueError, match="objectives"):
        jf.pareto_front(SHORT, jax.random.key(0), ("ise",))
    with pytest.raises(ValueError, match="objectives"):
        jf.pareto_front(SHORT, jax.random.key(0), ("ise", "speed"))
    with pytest.raises(ValueError, match="n_particles"):
        jf.pareto_front(SHORT, jax.random.key(0), n_particles=0)
