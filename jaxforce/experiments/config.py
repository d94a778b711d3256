"""Sizes, stiffnesses and the seed convention of the reproduction and the extended studies.

One ``Config`` drives both. Seed convention: ``--seed N`` gives the master key
``jax.random.key(N)``; every consumer of random numbers gets its own named stream,
``fold_in(master, STREAMS[name])``, so adding a consumer never changes another's draw:

- ``"pso"``: the PSO restarts of the sweep; restart ``i`` uses ``fold_in(stream("pso"), i)``,
  whatever the number of restarts. Restart 0 of the standard PSO gives the "adaptive" gains
  (re-tuned per k_env) and, at 500 N/m, the "fixed" gains; the extended studies reuse exactly
  those gains (their per-stiffness schedule and their fixed set), so both reports quote one
  number for one run;
- ``"robust"``: the robust PSO (worst-case and mean objectives, common random numbers);
- ``"mismatch_noise"``: the force-sensor noise of the mismatch study;
- ``"mismatch_tune"``: the PSO runs of the mismatch study.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import numpy as np

from jaxforce.pso import VARIANTS
from jaxforce.task import Task

SWEEP_K_ENVS = (250.0, 500.0, 1000.0, 2000.0, 5000.0, 10000.0)  # N/m
FIXED_K_ENV = 500.0  # N/m: the paper's case, where the "traditional" fixed gains are tuned
RETUNED_K_ENV = 1000.0  # N/m: the paper's changed environment (Fig. 6, 8)
PAPER_SETTLE_ITERATION = 5  # Fig. 3: "the optimized value has been established at the iteration 5th"
SETTLE_RTOL = 0.01  # PSO "settled": gbest within 1 % of its final value
OPTIMUM_RTOL = 0.10  # a restart "found the optimum": ISE within 10 % of the best found at that k_env
QUICK = dict(duration=0.5, n_particles=4, iters=2, n_seeds=2)  # the reduced size of ``--quick``
STREAMS = {"pso": 0, "robust": 1, "mismatch_noise": 2, "mismatch_tune": 3}
# tune's options as the published results (docs/results/) were made, pinned so that a change of
# tune's defaults leaves them reproducible; swarm size and iterations are Config fields.
TUNE_PINNED: dict[str, Any] = {"refine_steps": 0, "restarts": 1, "objective": "ise"}


@dataclasses.dataclass(frozen=True)
class Config:
    """Sizes of a run (the paper's by default: 10 particles × 15 iterations, T = 2 s).

    ``variant`` is the PSO compared with the standard one (and shown in Fig. 3); both run
    ``n_seeds`` restarts (see the module docstring for the keys). ``k_envs`` must contain 500 and
    1000 N/m (Fig. 4–8) and ``switch_k_after``. The extended studies use the same horizon, swarm
    and stiffnesses; the wall switches from 500 N/m to ``switch_k_after`` at half the horizon, and
    the mismatch study's force noise has standard deviation ``noise_std`` (N).
    """

    seed: int = 0
    n_particles: int = 10
    iters: int = 15
    variant: str = "paper"
    n_seeds: int = 8
    duration: float = 2.0  # s
    k_envs: tuple[float, ...] = SWEEP_K_ENVS  # N/m
    switch_k_after: float = 2000.0  # N/m
    noise_std: float = 0.5  # N

    def __post_init__(self) -> None:
        for name, low in (("seed", 0), ("n_particles", 1), ("iters", 1), ("n_seeds", 1)):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < low:
                raise ValueError(f"Config.{name} must be an integer >= {low}, got {v!r}")
        if self.variant not in VARIANTS:
            raise ValueError(f"Config.variant must be one of {VARIANTS}, got {self.variant!r}")
        for name in ("duration", "noise_std"):
            v = getattr(self, name)
            if (
                not isinstance(v, (int, float))
                or not math.isfinite(v)
                or v < 0
                or (name == "duration" and v == 0)
            ):
                raise ValueError(f"Config.{name} must be a finite number > 0, got {v!r}")
        ks = tuple(float(k) for k in self.k_envs)
        if not all(math.isfinite(k) and k > 0 for k in ks):
            raise ValueError(f"Config.k_envs must be finite numbers > 0 (N/m), got {self.k_envs!r}")
        for k in (FIXED_K_ENV, RETUNED_K_ENV, float(self.switch_k_after)):
            if k not in ks:
                raise ValueError(f"Config.k_envs must contain {k:g} N/m, got {self.k_envs!r}")
        object.__setattr__(self, "k_envs", ks)
        object.__setattr__(self, "duration", float(self.duration))

    @classmethod
    def quick(cls, **changes: Any) -> Config:
        """Returns the reduced configuration of ``--quick`` (tests, notebooks), with ``changes``."""
        return cls(**{**QUICK, **changes})

    @property
    def switch_time(self) -> float:
        """Returns the time of the stiffness switch of the extended studies (s): half the horizon."""
        return self.duration / 2

    def task(self) -> Task:
        """Returns the paper's task with this horizon."""
        return Task(duration=self.duration)

    def key(self, stream: str) -> jax.Array:
        """Returns the key of the named random stream (``STREAMS``) of this seed."""
        if stream not in STREAMS:
            raise ValueError(f"stream must be one of {tuple(STREAMS)}, got {stream!r}")
        return jax.random.fold_in(jax.random.key(self.seed), STREAMS[stream])

    def restart_keys(self) -> jax.Array:
        """Returns the (n_seeds,) keys of the PSO restarts: restart i is fold_in(key("pso"), i)."""
        base = self.key("pso")
        return jax.vmap(lambda i: jax.random.fold_in(base, i))(np.arange(self.n_seeds))

    def command(self, extended: bool = False) -> str:
        """Returns the ``jaxforce reproduce`` command line of this configuration."""
        d = Config()
        parts = ["jaxforce reproduce"] + (["--extended"] if extended else [])
        for flag, name in (
            ("--seed", "seed"),
            ("--particles", "n_particles"),
            ("--iters", "iters"),
            ("--variant", "variant"),
            ("--seeds", "n_seeds"),
            ("--duration", "duration"),
        ):
            if getattr(self, name) != getattr(d, name):
                parts.append(f"{flag} {getattr(self, name)}")
        return " ".join(parts)
