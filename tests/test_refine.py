"""Tests of jaxforce.refine: monotone result, known minima, log-space gradient, bounds."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxforce import refine as rf


def ratio_bowl(x, centre):
    # Smooth on x > 0, minimum 0 at x = centre (x/c + c/x >= 2, equality at x = c).
    return jnp.sum(x / centre + centre / x) - 2.0 * x.shape[0]


def log_quadratic(x, centre):
    return jnp.sum((jnp.log(x) - jnp.log(centre)) ** 2)


CENTRE = jnp.array([0.5, 3.0, 40.0])
LOWER, UPPER = jnp.full(3, 0.1), jnp.full(3, 1000.0)
X0 = jnp.array([10.0, 10.0, 10.0])


@pytest.mark.parametrize("optimizer, steps, lr", [("adam", 150, 0.1), ("lbfgs", 25, 0.0)])
def test_reaches_the_minimum_of_a_smooth_positive_function(optimizer, steps, lr):
    res = rf.refine(
        ratio_bowl, X0, LOWER, UPPER, args=(CENTRE,), steps=steps, optimizer=optimizer, learning_rate=lr
    )
    chex.assert_shape(res.history, (steps + 1,))
    np.testing.assert_allclose(res.x, CENTRE, rtol=0.02)
    assert float(res.loss_after) < 1e-3
    np.testing.assert_allclose(res.loss_before, ratio_bowl(X0, CENTRE), rtol=1e-6)
    np.testing.assert_allclose(res.loss_after, ratio_bowl(res.x, CENTRE), rtol=1e-4, atol=1e-6)


def test_never_returns_a_higher_loss_even_when_adam_overshoots():
    # From near the optimum, Adam with lr = 3 (a factor e^3 per step in x) jumps far away.
    x0 = CENTRE * 1.05
    res = rf.refine(log_quadratic, x0, LOWER, UPPER, args=(CENTRE,), steps=20, learning_rate=3.0)
    h = np.asarray(res.history)
    assert h.max() > 10.0 * h[0]  # the iterates did overshoot ...
    assert float(res.loss_after) <= float(res.loss_before)  # ... the result did not
    np.testing.assert_allclose(res.loss_after, h.min(), rtol=1e-6)
    np.testing.assert_allclose(res.loss_after, log_quadratic(res.x, CENTRE), rtol=1e-5)


def test_respects_bounds_when_the_minimum_is_outside():
    centre = jnp.array([0.01, 3.0, 5000.0])  # first and last outside [0.1, 1000]
    for optimizer in ("adam", "lbfgs"):
        res = rf.refine(
            log_quadratic, X0, LOWER, UPPER, args=(centre,), steps=60, optimizer=optimizer, learning_rate=0.2
        )
        x = np.asarray(res.x)
        assert np.all(x >= 0.1) and np.all(x <= 1000.0)
        np.testing.assert_allclose(x, [0.1, 3.0, 1000.0], rtol=0.02)
    # x0 outside the box starts from its projection.
    res = rf.refine(log_quadratic, jnp.array([1e-3, 3.0, 1e6]), LOWER, UPPER, args=(centre,), steps=0)
    np.testing.assert_allclose(res.x, [0.1, 3.0, 1000.0], rtol=1e-5)


def test_nonfinite_loss_does_not_poison_the_result():
    def walled(x, centre):
        # NaN beyond x[0] = 2 (the unconstrained minimum is at 3): refine must stay finite.
        return jnp.where(x[0] > 2.0, jnp.nan, jnp.sum((x - centre) ** 2))

    centre = jnp.array([3.0, 3.0])
    for optimizer in ("adam", "lbfgs"):
        res = rf.refine(
            walled,
            jnp.ones(2),
            jnp.full(2, 0.1),
            jnp.full(2, 10.0),
            args=(centre,),
            steps=40,
            optimizer=optimizer,
            learning_rate=0.3,
        )
        assert np.all(np.isfinite(res.x)) and np.isfinite(res.loss_after)
        assert float(res.loss_after) < float(res.loss_before)
        assert float(res.x[0]) <= 2.0
        np.testing.assert_allclose(res.loss_after, walled(res.x, centre), rtol=1e-5)


def test_log_space_gradient_matches_central_difference(x64):
    u0 = jnp.log(jnp.array([0.7, 5.0, 120.0]))
    centre = jnp.array([0.5, 3.0, 40.0])

    def objective(u):
        return rf.log_space_loss(ratio_bowl, u, LOWER, UPPER, (centre,))

    grad = np.asarray(jax.grad(objective)(u0))
    eps = 1e-6
    fd = np.array([(objective(u0 + eps * e) - objective(u0 - eps * e)) / (2 * eps) for e in np.eye(3)])
    assert grad.dtype == np.float64
    np.testing.assert_allclose(grad, fd, rtol=1e-7, atol=1e-9)
    # Chain rule: dL/du = x dL/dx, dL/dx = 1/c - c/x^2.
    x = np.exp(np.asarray(u0))
    np.testing.assert_allclose(grad, x * (1 / centre - centre / x**2), rtol=1e-10)
    # And refine itself runs in float64 when given float64 inputs.
    res = rf.refine(ratio_bowl, jnp.exp(u0), LOWER, UPPER, args=(centre,), steps=5)
    assert res.x.dtype == jnp.float64


def test_new_args_do_not_retrace():
    traces = []

    def counted(x, centre):
        traces.append(1)
        return ratio_bowl(x, centre)

    rf.refine(counted, X0, LOWER, UPPER, args=(CENTRE,), steps=10)
    n = len(traces)
    res = rf.refine(counted, X0 * 2, LOWER, UPPER, args=(CENTRE * 2,), steps=10, learning_rate=0.2)
    assert len(traces) == n
    assert float(res.loss_after) < float(res.loss_before)


def test_vmap_over_start_points_matches_unbatched():
    x0s = jnp.array([[1.0, 1.0, 1.0], [10.0, 10.0, 10.0]])
    batched = jax.vmap(lambda x0: rf.refine(ratio_bowl, x0, LOWER, UPPER, args=(CENTRE,), steps=10))(x0s)
    for i in range(2):
        single = rf.refine(ratio_bowl, x0s[i], LOWER, UPPER, args=(CENTRE,), steps=10)
        np.testing.assert_allclose(batched.x[i], single.x, rtol=1e-5)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(optimizer="sgd"), "optimizer"),
        (dict(steps=-1), "steps"),
        (dict(lower=jnp.array([0.0, 0.1, 0.1])), "> 0"),
        (dict(lower=jnp.full(3, 2000.0)), "lower must be < upper"),
        (dict(x0=jnp.ones(2)), "same length"),
    ],
)
def test_invalid_arguments_raise_value_error(kwargs, field):
    call = dict(x0=X0, lower=LOWER, upper=UPPER)
    call.update(kwargs)
    x0, lower, upper = call.pop("x0"), call.pop("lower"), call.pop("upper")
    with pytest.raises(ValueError, match=field):
        rf.refine(ratio_bowl, x0, lower, upper, args=(CENTRE,), **call)
