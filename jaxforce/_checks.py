"""Argument validation shared by the public functions: shapes always, finiteness when concrete."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


def is_concrete(x: Any) -> bool:
    """Returns True when ``x`` holds values now (not a tracer inside jit/vmap/grad)."""
    return not isinstance(x, jax.core.Tracer)


def check_array(x: Any, name: str, shape: tuple[int, ...]) -> jax.Array:
    """Returns ``x`` as an array after checking its shape and, when concrete, that it is finite.

    Raises ValueError naming ``name`` otherwise.
    """
    arr = x if isinstance(x, jax.Array) else jnp.asarray(x)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not jnp.issubdtype(arr.dtype, jnp.floating):
        arr = arr.astype(jnp.result_type(float))
    if is_concrete(arr) and not bool(np.all(np.isfinite(np.asarray(arr)))):
        raise ValueError(f"{name} must be finite (no NaN or inf), got {np.asarray(arr)}")
    return arr
