"""Task validation: every invalid field raises a ValueError that names it and the allowed range."""

import jax
import numpy as np
import pytest

import jaxforce as jf

BAD = [
    ("dt", 0.0), ("dt", -1e-3), ("dt", float("nan")), ("duration", 0.0), ("duration", float("inf")),
    ("duration", 1e-5),
    ("k_env", -1.0), ("k_env", float("nan")), ("b_env", -0.5), ("x_wall", float("inf")),
    ("start", (0.5, 0.0)), ("start", (5.0, 0.0, 0.0)), ("start", (0.0, 0.0, 0.0)),
    ("ramp_slope", 0.0), ("x_goal", 0.3), ("x_goal", float("nan")), ("f_desired", -1.0),
    ("ref_time_constant", 0.0), ("K1", (1.0,) * 5), ("K1", (1.0, 1, 1, 1, 1, -1)),
    ("K2", (1.0, 1, 1, 1, 1, float("nan"))), ("feedforward", "acceleration"), ("ik_iters", 0),
    ("ik_iters", 1.5), ("ik_damping", -1.0), ("ik_gain", 0.0), ("integrator", "rk45"),
    ("robot", "puma"), ("plant", 3),
]


@pytest.mark.parametrize("field, value", BAD)
def test_invalid_field_raises_naming_it(field, value):
    with pytest.raises(ValueError, match=rf"Task\.{field} must be"):
        jf.Task(**{field: value})


def test_defaults_are_the_papers_case():
    t = jf.Task()
    assert (t.k_env, t.x_wall, t.f_desired, t.ref_time_constant, t.ramp_slope) == (500.0, 0.6, 30.0, 0.2, 0.8)
    np.testing.assert_array_equal(t.start, [0.5, -0.1501, 0.0])
    np.testing.assert_array_equal(t.K1, [1000, 100, 100, 10, 10, 10])
    np.testing.assert_array_equal(t.K2, [50, 20, 20, 1, 1, 1])
    assert t.n_steps == 2000 and t.feedforward == "velocity" and t.integrator == "euler"


def test_task_is_a_pytree_with_static_structure():
    t = jf.Task()
    leaves, treedef = jax.tree.flatten(t)
    rebuilt = jax.tree.unflatten(treedef, leaves)
    assert rebuilt.k_env == t.k_env and rebuilt.n_steps == t.n_steps
    assert jax.tree.structure(t.replace(k_env=1000.0)) == treedef
    assert jax.tree.structure(t.replace(integrator="rk4")) != treedef
