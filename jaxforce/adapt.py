"""Online adaptation: recursive least-squares estimate of the wall stiffness and a gain schedule.

Beyond the paper (which re-tunes offline for a known stiffness): while in contact the controller
estimates k_env from the measured force and tool position, and when the estimate drifts from the
stiffness its current impedance gains were chosen for, it switches to the gains that a PSO tuned
for the nearest stiffness of a precomputed grid (``robust.gain_schedule``: one vmapped PSO over the
grid). The estimator assumes the wall position is known (the nominal ``Task.x_wall``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class GainSchedule(NamedTuple):
    """Impedance gains tuned per stiffness (grid sorted ascending)."""

    k_grid: jax.Array  # (G,) wall stiffnesses the gains were tuned for, N/m
    params: jax.Array  # (G, 3) tuned (m, b, k) per grid stiffness


def rls_update(
    k_hat: jax.Array, p: jax.Array, phi: jax.Array, f: jax.Array, forgetting: jax.Array, active: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Returns (k̂, P) after one scalar RLS step on f = k φ, φ = x − x_wall (only when ``active``).

    ``k̂ += K (f − φ k̂)``, ``K = P φ / (λ + φ² P)``, ``P = (1 − K φ) P / λ`` with forgetting λ.
    """
    gain = p * phi / (forgetting + phi * phi * p)
    k_new = k_hat + gain * (f - phi * k_hat)
    p_new = (1.0 - gain * phi) * p / forgetting
    return jnp.where(active, k_new, k_hat), jnp.where(active, p_new, p)


def nearest_index(schedule: GainSchedule, k: jax.Array) -> jax.Array:
    """Returns the index of the grid stiffness nearest to k in log scale."""
    return jnp.argmin(jnp.abs(jnp.log(schedule.k_grid) - jnp.log(jnp.maximum(k, 1e-9))))
