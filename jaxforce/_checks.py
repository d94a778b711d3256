"""Argument validation shared by the public functions: shapes and dtypes always, values when concrete.

Every rule goes through ``require``: a concrete failure raises ``ValueError`` at once; a traced
value is skipped, unless the rule runs in *checked* mode (``traced=True``, used by
``jaxforce.checks``), where it becomes a ``jax.experimental.checkify`` check with the same message.
"""

from __future__ import annotations

from typing import Any, NoReturn

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import checkify

RUN_DTYPES = ("float32", "float64")  # the dtypes the closed loop runs in


def fail(name: str, allowed: str, value: Any) -> NoReturn:
    """Raises ValueError("NAME must be ALLOWED, got VALUE"): the library's message for a bad argument."""
    raise ValueError(f"{name} must be {allowed}, got {value!r}")


def is_concrete(x: Any) -> bool:
    """Returns True when ``x`` holds values now (not a tracer inside jit/vmap/grad)."""
    return not isinstance(x, jax.core.Tracer)


def require(ok: Any, message: str, value: Any, traced: bool = False) -> None:
    """Raises ValueError(``message`` + ", got value") unless ``ok``.

    ``ok`` traced: skipped, or with ``traced=True`` a checkify check with the same message.
    """
    if not is_concrete(ok):
        if traced:
            checkify.check(ok, message + ", got {}", value)
        return
    if not bool(np.all(ok)):
        shown = value.tolist() if isinstance(value, np.ndarray) else value
        raise ValueError(f"{message}, got {shown!r}")


def run_dtype(x: Any, name: str = "params") -> np.dtype:
    """Returns the float dtype a computation on ``x`` runs in: x's own if float32/float64, the
    default float for integers and booleans; ValueError naming ``name`` for any other dtype."""
    dtype = np.dtype(jnp.result_type(x))
    if jnp.issubdtype(dtype, jnp.floating):
        if dtype.name not in RUN_DTYPES:
            raise ValueError(
                f"{name} must be float32 or float64 (float64 with jax_enable_x64), got dtype {dtype.name}"
            )
        return dtype
    if jnp.issubdtype(dtype, jnp.integer) or dtype == np.bool_:
        return np.dtype(jnp.result_type(float))
    raise ValueError(f"{name} must be real numbers (float32 or float64), got dtype {dtype.name}")


def overflow_message(name: str, dtype: Any) -> str:
    """Returns the message for a value that is finite in float64 but not in ``dtype``."""
    finfo = np.finfo(dtype)
    return (
        f"{name} must be finite in the run's dtype {np.dtype(dtype).name} (|x| <= {finfo.max:.3g}; "
        "for larger values run in float64 with jax_enable_x64)"
    )


def check_array(x: Any, name: str, shape: tuple[int, ...]) -> jax.Array:
    """Returns ``x`` as an array of its run dtype after checking its shape and, when concrete, that
    it is finite in that dtype. Raises ValueError naming ``name`` otherwise."""
    dtype = run_dtype(x, name)
    if np.shape(x) != shape:
        raise ValueError(f"{name} must have shape {shape}, got {np.shape(x)}")
    if is_concrete(x):
        raw = np.asarray(x, dtype=np.float64)
        require(np.isfinite(raw), f"{name} must be finite (no NaN or inf)", raw)
        with np.errstate(over="ignore"):
            require(np.isfinite(raw.astype(dtype)), overflow_message(name, dtype), raw)
    arr = x if isinstance(x, jax.Array) else jnp.asarray(x)
    return arr.astype(dtype)


def check_params(params: Any, traced: bool = False) -> jax.Array:
    """Returns impedance params (m, b, k) as a (3,) float32/float64 array after checking them:
    finite in their dtype, m > 0 (kg), b >= 0 (N s/m), k >= 0 (N/m). ValueError naming ``params``."""
    arr = check_array(params, "params", (3,))
    xp = np if is_concrete(arr) else jnp
    v = xp.asarray(arr)
    ok = xp.all(xp.isfinite(v)) & (v[0] > 0) & (v[1] >= 0) & (v[2] >= 0)
    require(ok, "params (m, b, k) must be finite with m > 0 (kg), b >= 0 (N s/m), k >= 0 (N/m)", v, traced)
    return arr


def check_samples(x: Any, name: str, low: float | None, unit: str, dtype: Any, traced: bool = False) -> Any:
    """Returns ``x`` (a scalar or 1-D array of samples) as ``dtype`` after checking that it is 1-D
    (or a scalar), non-empty, finite in ``dtype`` and >= ``low``. ValueError naming ``name``."""
    if np.ndim(x) > 1 or np.size(x) < 1:
        raise ValueError(f"{name} must be a number or a 1-D array of at least one, got shape {np.shape(x)}")
    allowed = f"{name} must be finite numbers" + (f" >= {low:g}" if low is not None else "") + f" ({unit})"
    if is_concrete(x):
        raw = np.asarray(x, dtype=np.float64)
        require(np.isfinite(raw) & (raw >= (-np.inf if low is None else low)), allowed, raw)
        with np.errstate(over="ignore"):
            require(np.isfinite(raw.astype(dtype)), overflow_message(name, dtype), raw)
        return jnp.asarray(raw, dtype)
    arr = jnp.asarray(x, dtype)
    require(jnp.all(jnp.isfinite(arr) & (arr >= (-jnp.inf if low is None else low))), allowed, arr, traced)
    return arr
