"""Typed results of the reproduction and the extended studies, and their JSON form.

Every result is a ``NamedTuple`` of plain Python numbers, strings and tuples (no arrays), so it
can be written, read back and compared. JSON policy (the one place it is decided): the files are
strict JSON; a non-finite float is written as the string ``"inf"``, ``"-inf"`` or ``"nan"`` (a
failed run has ISE = inf, a response that never settles has settling time inf) and read back as
that float, so ``load(cls, dump(x)) == x``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from typing import Any, NamedTuple, TypeVar, Union

from jaxforce.experiments.config import Config

T = TypeVar("T")
Params = tuple[float, float, float]  # impedance (m, b, k): kg, N s/m, N/m
NON_FINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


class Timing(NamedTuple):
    """Wall times of one compiled call (s) and its throughput."""

    compile_s: float  # lower + compile; 0 when the executable was reused
    run_s: float  # execution, to the last result on the host
    n_tunes: int  # PSO runs in the call (0 for simulation calls)
    particle_simulations: int  # closed-loop simulations (n_tunes × n_particles × (iters + 1))
    reused: bool  # the executable came from this process's compile cache

    @property
    def simulations_per_s(self) -> float:
        """Returns closed-loop simulations (particles) per second of execution."""
        return self.particle_simulations / self.run_s if self.run_s > 0 else math.nan


class Environment(NamedTuple):
    """Where a run ran."""

    jax: str
    backend: str
    device: str
    cpu_count: int
    python: str
    platform: str
    load_average_start: float | None  # 1-minute load average at the start (None: unknown)
    load_average_end: float | None


class Metrics(NamedTuple):
    """Step-response figures of one closed-loop run (``jaxforce.simulate.metrics``), SI units."""

    ise: float  # N² s; inf when the run failed
    peak_force: float  # N
    overshoot_pct: float  # %
    steady_force: float  # N, mean over the last 10 % of the horizon
    steady_state_error: float  # N, f_d − steady_force
    settling_time: float  # s from the force switch-on; inf = not settled
    contact_time: float  # s; inf = never touched
    final_x: float  # m


class Response(NamedTuple):
    """One gain set at one stiffness."""

    params: Params
    metrics: Metrics
    failed: bool  # left the workspace or went non-finite


class VariantStats(NamedTuple):
    """One PSO variant over all restarts at one stiffness."""

    variant: str
    ise_per_restart: tuple[float, ...]  # N² s
    median_ise: float
    best_ise: float
    best_restart: int
    best_params: Params
    restarts_within_10pct: int  # restarts within 10 % of the best ISE of any variant here
    settle_iteration_per_restart: tuple[int | None, ...]

    @property
    def n_restarts(self) -> int:
        """Returns the number of restarts."""
        return len(self.ise_per_restart)


class SweepRow(NamedTuple):
    """Fixed vs adaptive gains and the PSO statistics at one wall stiffness."""

    k_env: float  # N/m
    expected_rest_x: float  # m, x_wall + f_d / k_env
    fixed: Response  # the gains tuned at 500 N/m
    adaptive: Response  # standard PSO, restart 0, re-tuned at this k_env
    standard: VariantStats
    comparison: VariantStats  # ``config.variant`` (equal to ``standard`` when that is "standard")
    best_ise_any_variant: float


class Convergence(NamedTuple):
    """Fig. 3: the gbest history of restart 0 of one variant at 500 N/m."""

    variant: str
    history_gbest: tuple[float, ...]  # N² s per PSO iteration (0 = initial swarm)
    history_mean: tuple[float, ...]  # swarm mean of the finite ISE values (nan: none finite)
    settle_iteration: int | None  # None: no finite ISE
    last_improvement: int
    params: Params
    fitness: float


class Checks(NamedTuple):
    """The physics the paper leads one to expect, measured."""

    adaptive_ise_le_fixed_every_k_env: bool
    k_envs_where_adaptive_ise_gt_fixed: tuple[float, ...]
    m_at_lower_bound: int  # stiffnesses where the adaptive m sits on 0.1 kg
    fixed_failed_k_envs: tuple[float, ...]
    adaptive_failed_k_envs: tuple[float, ...]
    max_rest_error: float  # m, max |final x − expected rest x| of the adaptive gains


class Timings(NamedTuple):
    """The compiled calls of a reproduction and its wall time."""

    standard: Timing
    comparison: Timing | None  # None when the comparison variant is the standard one
    simulate: Timing
    total_s: float


class PaperResults(NamedTuple):
    """results.json: the reproduction of the paper's section III and the stiffness sweep."""

    command: str
    config: Config
    x_wall: float  # m
    f_desired: float  # N
    dt: float  # s
    bounds: tuple[Params, Params]
    environment: Environment
    timings: Timings
    rows: tuple[SweepRow, ...]
    convergence: tuple[Convergence, ...]  # standard, then the comparison variant (if different)
    checks: Checks

    def row(self, k_env: float) -> SweepRow:
        """Returns the sweep row of ``k_env``."""
        return next(r for r in self.rows if r.k_env == k_env)


class GainCurve(NamedTuple):
    """ISE of one controller over the stiffnesses of the robust study."""

    name: str
    params: tuple[Params, ...]  # one set per stiffness (the same one repeated for a fixed set)
    ise: tuple[float, ...]  # N² s per stiffness

    @property
    def worst_ise(self) -> float:
        """Returns the largest ISE over the stiffnesses."""
        return max(self.ise)

    @property
    def mean_ise(self) -> float:
        """Returns the mean ISE over the stiffnesses."""
        return sum(self.ise) / len(self.ise)


class RobustResult(NamedTuple):
    """Gains tuned at 500 N/m vs robust gains vs gains re-tuned per stiffness."""

    k_envs: tuple[float, ...]  # N/m
    curves: tuple[GainCurve, ...]  # fixed, robust worst-case, robust mean, per stiffness

    def curve(self, name: str) -> GainCurve:
        """Returns the curve called ``name``."""
        return next(c for c in self.curves if c.name == name)


class SwitchRun(NamedTuple):
    """One controller through the stiffness switch."""

    name: str  # fixed, adaptive or oracle
    params: Params  # the gains it starts with
    post_switch_ise: float  # N² s after the switch
    total_ise: float  # N² s over the horizon


class SwitchResult(NamedTuple):
    """The wall stiffens mid-task; the online adapter re-tunes from its gain schedule."""

    k_before: float  # N/m
    k_after: float  # N/m
    switch_time: float  # s
    duration: float  # s
    runs: tuple[SwitchRun, ...]  # fixed, adaptive, oracle
    k_hat_within_2pct_after_s: float  # s after the switch until k̂ stays within 2 % (inf: never)
    rls_forgetting: float
    retune_ratio: float

    def run(self, name: str) -> SwitchRun:
        """Returns the run called ``name``."""
        return next(r for r in self.runs if r.name == name)


class MismatchSet(NamedTuple):
    """One gain set under every plant/sensor condition."""

    name: str
    params: Params
    ise: tuple[float, ...]  # N² s per condition
    overshoot_pct: tuple[float, ...]  # % per condition


class MismatchResult(NamedTuple):
    """Nominal gains and gains re-tuned under mismatch, on mismatched plants and sensors."""

    k_env: float  # N/m
    noise_std: float  # N
    conditions: tuple[str, ...]
    sets: tuple[MismatchSet, ...]

    def set(self, name: str) -> MismatchSet:
        """Returns the gain set called ``name``."""
        return next(s for s in self.sets if s.name == name)


class ExtendedResults(NamedTuple):
    """extended.json: the three studies beyond the paper."""

    command: str
    config: Config
    robust: RobustResult
    switch: SwitchResult
    mismatch: MismatchResult
    total_s: float  # wall time of the studies, s


# ------------------------------------------------------------------------------------------
# JSON


def to_plain(x: Any) -> Any:
    """Returns ``x`` as JSON-ready Python values (NamedTuples and dataclasses as objects)."""
    if isinstance(x, tuple) and hasattr(x, "_fields"):
        return {name: to_plain(v) for name, v in zip(x._fields, x)}
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: to_plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, (list, tuple)):
        return [to_plain(v) for v in x]
    if isinstance(x, bool) or x is None or isinstance(x, (int, str)):
        return x
    if isinstance(x, float):
        if math.isfinite(x):
            return x
        return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    raise TypeError(f"cannot write {type(x).__name__} to JSON")


def dumps(x: Any) -> str:
    """Returns the strict-JSON text of a result (non-finite floats as strings, see above)."""
    return json.dumps(to_plain(x), indent=1, ensure_ascii=False, allow_nan=False) + "\n"


def _from_plain(tp: Any, v: Any) -> Any:
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        options = [a for a in typing.get_args(tp) if a is not type(None)]
        return None if v is None else _from_plain(options[0], v)
    if origin is tuple:
        items = typing.get_args(tp)
        if len(items) == 2 and items[1] is Ellipsis:
            return tuple(_from_plain(items[0], x) for x in v)
        return tuple(_from_plain(a, x) for a, x in zip(items, v))
    if isinstance(tp, type) and issubclass(tp, tuple) and hasattr(tp, "_fields"):
        hints = typing.get_type_hints(tp)
        return tp(**{name: _from_plain(hints[name], v[name]) for name in tp._fields})
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        hints = typing.get_type_hints(tp)
        return tp(**{f.name: _from_plain(hints[f.name], v[f.name]) for f in dataclasses.fields(tp)})
    if tp is float:
        return NON_FINITE[v] if isinstance(v, str) else float(v)
    return v


def loads(cls: type[T], text: str) -> T:
    """Returns the ``cls`` result written by ``dumps``."""
    return typing.cast(T, _from_plain(cls, json.loads(text)))
