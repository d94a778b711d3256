"""space: a declarative search space mapped to (impedance params, Task), and tune over it."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxforce as jf
from jaxforce import refine
from jaxforce.space import Entry, Space, to_values

TASK = jf.Task(duration=0.5)  # the horizon and swarm (6 × 3) of tests/test_tune.py: shared programs


def test_apply_writes_each_entry_into_its_target_and_leaves_the_rest():
    space = Space(
        k=(0.1, 1000.0),
        ramp_slope=(0.2, 2.0, "linear"),
        k_env=(100.0, 5000.0),
        bandwidth_scale=(0.5, 2.0),
        fixed={"m": 2.0, "b": 30.0},
    )
    x = jnp.array([7.0, 1.5, 2500.0, 1.5])
    params, task = space.apply(x, TASK)
    np.testing.assert_array_equal(np.asarray(params), [2.0, 30.0, 7.0])
    assert float(task.ramp_slope) == 1.5 and float(task.k_env) == 2500.0
    # K1 = ω², K2 = 2ζω: the bandwidth times 1.5 is K1 · 2.25 and K2 · 1.5
    np.testing.assert_allclose(np.asarray(task.K1), np.asarray(TASK.K1) * 2.25, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(task.K2), np.asarray(TASK.K2) * 1.5, rtol=1e-6)
    assert task.f_desired == TASK.f_desired and task.x_wall == TASK.x_wall and TASK.ramp_slope == 0.8
    # under vmap the leaves get the batch axis, and the structure (static fields) is the task's
    batch = jnp.stack([x, x.at[1].set(0.5)])
    _, tasks = jax.vmap(space.apply, in_axes=(0, None))(batch, TASK)
    np.testing.assert_array_equal(np.asarray(tasks.ramp_slope), [1.5, 0.5])
    assert jax.tree.structure(tasks) == jax.tree.structure(task)


def test_a_searched_wall_offset_moves_the_wall_alone_and_resolve_builds_a_validated_task():
    space = Space(x_wall=(0.55, 0.65, "linear"), fixed={"m": 1.0, "b": 10.0, "k": 1.0})
    _, task = space.apply(jnp.array([0.62]), TASK)
    assert float(task.x_wall) == pytest.approx(0.62) and task.x_goal == TASK.x_goal  # the plan stays
    params, resolved = space.resolve({"x_wall": 0.62}, TASK)
    assert resolved.x_wall == pytest.approx(0.62) and resolved.x_goal == TASK.x_goal
    np.testing.assert_array_equal(np.asarray(params), [1.0, 10.0, 1.0])


def test_to_values_is_ten_to_the_u_for_log_entries_and_u_for_linear_ones_clipped_to_the_bounds():
    space = Space(m=(0.1, 1000.0), ramp_slope=(-1.0, 2.0, "linear"), fixed={"b": 1.0, "k": 1.0})
    lo, hi = space.search_box(jnp.float32)
    np.testing.assert_allclose(np.asarray(lo), [-1.0, -1.0]) and np.testing.assert_allclose(hi, [3.0, 2.0])
    u = jnp.array([[2.0, 0.5], [3.0001, 2.5]])
    v = to_values(u, space.structure, jnp.asarray(space.lower), jnp.asarray(space.upper))
    np.testing.assert_allclose(np.asarray(v), [[100.0, 0.5], [1000.0, 2.0]], rtol=1e-6)
    assert space.values(v[0]) == {"m": v[0, 0], "ramp_slope": v[0, 1]}


@pytest.mark.parametrize(
    "entries, match",
    [
        (dict(dt=(1e-4, 1e-3)), "static"),
        (dict(K1=(1.0, 2.0)), "K1_scale"),
        (dict(stiffness=(1.0, 2.0)), "not searchable"),
        (dict(m=(0.0, 1.0)), "log scale needs lower > 0"),
        (dict(m=(0.0, 1.0, "linear")), "lower must be > 0"),
        (dict(m=(2.0, 1.0)), "lower must be < upper"),
        (dict(m=(0.1, 1.0, "cubic")), "scale must be one of"),
        (dict(m=(0.1, float("inf"))), "finite"),
        (dict(bandwidth_scale=(0.0, 2.0, "linear")), "factor"),
    ],
)
def test_bad_entries_raise_naming_the_entry(entries, match):
    with pytest.raises(ValueError, match=match):
        Space(**entries, fixed={"m": 1.0, "b": 1.0, "k": 1.0} if "m" not in entries else {"b": 1.0, "k": 1.0})


def test_a_space_needs_the_impedance_it_does_not_search_and_checks_bounds_against_the_task():
    with pytest.raises(ValueError, match=r"fixed must give .*\['b', 'k'\]"):
        Space(m=(0.1, 10.0))
    with pytest.raises(ValueError, match="also searched"):
        Space(m=(0.1, 10.0), fixed={"m": 1.0, "b": 1.0, "k": 1.0})
    with pytest.raises(ValueError, match="distinct"):
        Space(Entry("m", 0.1, 1.0), m=(0.1, 1.0), fixed={"b": 1.0, "k": 1.0})
    fixed = {"m": 1.0, "b": 1.0, "k": 1.0}
    with pytest.raises(
        ValueError, match=r"'ramp_slope': bound -1.0 .*Task.ramp_slope must be a finite number > 0"
    ):
        Space(ramp_slope=(-1.0, 1.0, "linear"), fixed=fixed).check(TASK)
    # T = 0.5 s and the wall 0.1 m away: a ramp slower than 0.2 m/s may never touch it (ISE 0)
    with pytest.raises(ValueError, match=r"'ramp_slope': lower must be > 0.2 m/s"):
        Space(ramp_slope=(0.19, 1.0, "linear"), fixed=fixed).check(TASK)
    Space(ramp_slope=(0.21, 1.0, "linear"), fixed=fixed).check(TASK)
    with pytest.raises(ValueError, match=r"Task.switch, which is off"):
        Space(k_env_after=(100.0, 1000.0), fixed=fixed).check(TASK)
    with pytest.raises(ValueError, match="set by the sweep"):
        jf.tune_sweep(
            TASK, jnp.array([500.0]), jax.random.key(0), 6, 3, space=Space(k_env=(1.0, 2.0), fixed=fixed)
        )
    with pytest.raises(ValueError, match="not also lower"):
        jf.tune(TASK, jax.random.key(0), 6, 3, space=Space.default(), lower=(1.0, 1.0, 1.0))


def test_the_default_space_gives_tunes_own_result_bit_for_bit():
    plain = jf.tune(TASK, jax.random.key(0), 6, 3)
    named = jf.tune(TASK, jax.random.key(0), 6, 3, space=Space.default())
    np.testing.assert_array_equal(np.asarray(named.params), np.asarray(plain.params))
    assert float(named.fitness) == float(plain.fitness) and isinstance(named, jf.SpaceResult)
    assert list(named.values) == ["m", "b", "k"] and float(named.values["k"]) == float(plain.params[2])


@pytest.fixture(scope="module")
def ramp_space_result():
    space = Space(m=(0.1, 1000.0), b=(0.1, 1000.0), k=(0.1, 1000.0), ramp_slope=(0.6, 1.2, "linear"))
    return space, jf.tune(TASK, jax.random.key(0), 6, 3, space=space)


def test_a_tune_over_a_mixed_space_returns_values_in_bounds_scored_as_the_classic_loop_scores_them(
    ramp_space_result,
):
    space, result = ramp_space_result
    assert list(result.values) == ["m", "b", "k", "ramp_slope"] and result.params.shape == (4,)
    positions = np.asarray(result.swarm.history_positions)
    assert np.all(positions >= space.lower) and np.all(positions <= space.upper)
    assert np.all(np.diff(np.asarray(result.swarm.history_gbest)) <= 0)
    # independent truth: jf.ise on the Task that Task.replace builds from the tuned values
    params, task = space.resolve(result.values, TASK)
    assert task.ramp_slope == pytest.approx(float(result.values["ramp_slope"]))
    np.testing.assert_allclose(float(jf.ise(params, task)), float(result.fitness), rtol=1e-4)


def test_refine_with_a_linear_dimension_finds_a_quadratics_minimum_inside_the_box():
    # f(x) = (log x0 − log 3)² + (x1 + 0.25)², minimum at (3, −0.25); x1's bounds include negatives
    def loss(x):
        return (jnp.log(x[0]) - jnp.log(3.0)) ** 2 + (x[1] + 0.25) ** 2

    r = refine.refine(
        loss,
        jnp.array([1.0, 0.5]),
        jnp.array([0.1, -1.0]),
        jnp.array([10.0, 1.0]),
        steps=400,
        learning_rate=0.02,
        scales=("log", "linear"),
    )
    np.testing.assert_allclose(np.asarray(r.x), [3.0, -0.25], atol=2e-3)
    assert float(r.loss_after) <= float(r.loss_before)
    with pytest.raises(ValueError, match="scales"):
        refine.refine(
            loss, jnp.array([1.0, 0.5]), jnp.array([0.1, -1.0]), jnp.array([10.0, 1.0]), scales=("log",)
        )


def test_sweep_restarts_and_robust_tunes_over_a_space_agree_with_single_tunes(ramp_space_result):
    space, single = ramp_space_result  # k_env = 500 N/m
    sweep = jf.tune_sweep(TASK, jnp.array([500.0, 2000.0]), jax.random.key(0), 6, 3, space=space)
    assert list(sweep.values) == list(space.names) and sweep.params.shape == (2, 4)
    np.testing.assert_allclose(float(sweep.fitness[0]), float(single.fitness), rtol=1e-4)
    np.testing.assert_allclose(np.asarray(sweep.params[0]), np.asarray(single.params), rtol=1e-4)
    both = jf.tune(TASK, jax.random.key(7), 6, 3, space=space, restarts=2)
    singles = [jf.tune(TASK, k, 6, 3, space=space) for k in jax.random.split(jax.random.key(7), 2)]
    np.testing.assert_allclose(float(both.fitness), min(float(r.fitness) for r in singles), rtol=1e-6)
    from jaxforce.robust import tune_robust

    robust = tune_robust(TASK, [500.0], jax.random.key(0), "mean", n_particles=6, iters=3, space=space)
    np.testing.assert_allclose(float(robust.fitness), float(single.fitness), rtol=1e-4)
    assert list(robust.values) == list(space.names)


def test_a_constrained_tune_of_the_approach_speed_finds_the_dense_grids_best_feasible_slope():
    from jaxforce import objectives

    # gains that reach ~25 N at 500 N/m within T = 0.5 s; the impact peak grows with the approach
    # speed, and the least ISE (near 0.41 m/s) peaks above 22 N: the constraint binds
    space = Space(ramp_slope=(0.3, 1.2, "linear"), fixed={"m": 1.2, "b": 11.7, "k": 0.2})
    constrained = objectives.Constrained("ise", (("peak_force", "<=", 22.0),))
    slopes = jnp.linspace(0.3, 1.2, 91)  # the dense reference, 0.01 m/s apart

    def metrics(s):
        params, task = space.apply(jnp.array([s]), TASK)
        return objectives.run_metrics(params, task)

    grid = jax.jit(jax.vmap(metrics))(slopes)
    score = np.asarray(jax.vmap(lambda m: objectives.value(m, constrained))(grid))
    ise, peak = np.asarray(grid.ise), np.asarray(grid.peak_force)
    assert peak[np.argmin(ise)] > 22.0  # the unconstrained optimum is infeasible
    best = int(np.argmin(score))
    assert score[best] < 1e4 and peak[best] <= 22.0
    result = jf.tune(TASK, jax.random.key(0), 16, 5, space=space, objective=constrained)
    assert float(result.fitness) < 1e4  # feasible
    assert float(result.fitness) <= score[best] * (1 + 1e-4)  # at least as good as the grid's best
    assert abs(float(result.values["ramp_slope"]) - float(slopes[best])) <= 0.02


def test_apply_and_to_values_keep_float64_when_x64_is_on(x64):
    space = Space(k=(0.1, 1000.0), ramp_slope=(0.3, 1.2, "linear"), fixed={"m": 1.0, "b": 10.0})
    lo, hi = space.search_box(jnp.float64)
    v = to_values(jnp.array([1.0, 0.7]), space.structure, jnp.asarray(space.lower), jnp.asarray(space.upper))
    assert lo.dtype == hi.dtype == v.dtype == jnp.float64 and float(v[0]) == 10.0
    params, task = space.apply(v, TASK)
    assert params.dtype == jnp.float64 and task.ramp_slope.dtype == jnp.float64
    assert float(task.ramp_slope) == 0.7  # exactly the float64 value
