"""The search space of a tune: which numbers are searched, their bounds and scales, and how a
point of it becomes the (impedance params, Task) pair the closed loop runs.

A ``Space`` is an ordered tuple of ``Entry`` (name, lower, upper, scale). Each name resolves to a
*target*, the small piece of code that writes the entry's value into the controller:

- ``"m"``, ``"b"``, ``"k"``: the impedance filter's mass (kg), damping (N s/m) and stiffness
  (N/m), entries of the (3,) params vector of ``jf.ise``;
- ``"K1_scale"``, ``"K2_scale"``, ``"bandwidth_scale"``: a factor s on the task's joint gains
  of eq. (13)–(15): K1·s and K2 unchanged, K2·s and K1 unchanged, or K1·s² and K2·s (every
  joint's bandwidth times s at its damping ratio: K1 = ω², K2 = 2ζω);
- any numeric scalar leaf of ``Task`` by its field or flat name (``ramp_slope``,
  ``ref_time_constant``, ``f_desired``, ``x_goal``, ``k_env``, ``b_env``, ``x_wall``, ...): that
  leaf alone is set (a direct pytree update inside the vmapped fitness, no re-derivation: searching
  ``x_wall`` leaves ``x_goal`` where the task has it, as ``robust.in_environment`` does).

- ``"mass_x"``, ``"damping_x"``, ``"stiffness_x"`` … ``"stiffness_rz"``: an axis of the 6-D
  admittance (``Task.admittance``; x, y, rx, ry, rz: the normal z is m, b, k), selected;
- the force PI's ``"k_p"``, ``"k_i"``, ``"pi_limit"`` and the sensor's ``"filter_coefficient"``
  are Task leaves (flat names) like the others: the task must have a ``force_pi`` / ``sensor``.

``TARGETS`` is the registry of the named targets; a new kind is a class with ``apply`` and
``check`` and one line in it. Impedance entries the space
does not search take the values in ``fixed``.

Scales: ``"log"`` searches log10 of the value (bounds > 0), ``"linear"`` the value itself. A
point of the *search box* (log10 or linear per entry) maps to values by ``to_values`` (10**u
clipped to the bounds, as ``pso`` does for its own log space), and values to the controller by
``apply``, which jit, vmap and forward-mode differentiation go through.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxforce import task as task_module
from jaxforce._checks import is_concrete
from jaxforce.task import FLAT, Task

SCALES = ("log", "linear")
IMPEDANCE = ("m", "b", "k")  # the (3,) params vector of jf.ise, in its order
PARAM_BOUNDS = (0.1, 1000.0)  # the paper's box, section III: every impedance entry of default()


@dataclasses.dataclass(frozen=True)
class Impedance:
    """Entry ``index`` of the impedance params (m, b, k); m > 0, b >= 0, k >= 0."""

    index: int
    low: float  # smallest allowed value
    strict: bool  # low itself excluded
    unit: str

    def apply(self, params: jax.Array, task: Task, value: jax.Array) -> tuple[jax.Array, Task]:
        return params.at[self.index].set(value), task

    def check(self, name: str, lower: float, upper: float, task: Task | None) -> None:
        if lower < self.low or (self.strict and lower == self.low):
            relation = ">" if self.strict else ">="
            raise ValueError(
                f"Space entry {name!r}: lower must be {relation} {self.low:g} ({self.unit}), got {lower!r}"
            )


@dataclasses.dataclass(frozen=True)
class GainScale:
    """A factor s on the joint gains: K1·s**k1_power, K2·s**k2_power (s > 0)."""

    k1_power: int
    k2_power: int

    def apply(self, params: jax.Array, task: Task, value: jax.Array) -> tuple[jax.Array, Task]:
        task = _set(task, "K1", jnp.asarray(task.K1) * value**self.k1_power)
        return params, _set(task, "K2", jnp.asarray(task.K2) * value**self.k2_power)

    def check(self, name: str, lower: float, upper: float, task: Task | None) -> None:
        if lower <= 0:
            raise ValueError(
                f"Space entry {name!r}: lower must be > 0 (a factor on the gains), got {lower!r}"
            )


@dataclasses.dataclass(frozen=True)
class TaskLeaf:
    """A numeric scalar leaf of ``Task``: a field (``("ramp_slope",)``) or a sub-config's field
    (``("wall", "k_env")``), named as ``Task`` names it."""

    name: str  # the field or flat name
    path: tuple[str, ...]

    def apply(self, params: jax.Array, task: Task, value: jax.Array) -> tuple[jax.Array, Task]:
        if len(self.path) == 1:
            return params, _set(task, self.path[0], value)
        sub, field = self.path
        return params, _set(task, sub, _set(getattr(task, sub), field, value))

    def check(self, name: str, lower: float, upper: float, task: Task | None) -> None:
        if task is None:
            return
        if len(self.path) == 2 and getattr(task, self.path[0]) is None:
            raise ValueError(
                f"Space entry {name!r} is a field of Task.{self.path[0]}, which is off (None) in this "
                f"task: give the task a {self.path[0]} first"
            )
        current = getattr(task, name)
        if current is None or np.shape(current) != () or isinstance(current, (bool, np.bool_)):
            raise ValueError(
                f"Space entry {name!r}: Task.{name} must be a number in this task, got {current!r}"
            )
        for bound in (lower, upper):  # the Task's own checks: the field's allowed range
            try:
                task.replace(**{name: bound})
            except (ValueError, TypeError) as e:
                raise ValueError(f"Space entry {name!r}: bound {bound!r} is not allowed: {e}") from None


@dataclasses.dataclass(frozen=True)
class AdmittanceAxis:
    """Entry ``index`` (an axis of ``task.AXES`` other than z) of ``Task.admittance``'s
    ``field`` ("mass", "damping" or "stiffness"); the axis must be selected."""

    field: str
    index: int

    def apply(self, params: jax.Array, task: Task, value: jax.Array) -> tuple[jax.Array, Task]:
        adm = task.admittance
        row = jnp.asarray(getattr(adm, self.field), value.dtype).at[self.index].set(value)
        return params, _set(task, "admittance", _set(adm, self.field, row))

    def check(self, name: str, lower: float, upper: float, task: Task | None) -> None:
        low, strict = (0.0, True) if self.field == "mass" else (0.0, False)
        if lower < low or (strict and lower == low):
            raise ValueError(
                f"Space entry {name!r}: lower must be {'>' if strict else '>='} 0 "
                f"({ADMITTANCE_UNITS[self.field][self.index >= 3]}), got {lower!r}"
            )
        if task is None:
            return
        if task.admittance is None:
            raise ValueError(
                f"Space entry {name!r} is a field of Task.admittance, which is off (None) in this task: "
                "give the task an Admittance first"
            )
        if not task.admittance.selected_axes[self.index]:
            raise ValueError(
                f"Space entry {name!r}: axis {task_module.AXES[self.index]!r} is not selected in "
                "Task.admittance.selected_axes, so its numbers have no effect"
            )


ADMITTANCE_FIELDS = ("mass", "damping", "stiffness")
ADMITTANCE_UNITS = {
    "mass": ("kg", "kg m²"),
    "damping": ("N s/m", "N m s/rad"),
    "stiffness": ("N/m", "N m/rad"),
}

Target = Impedance | GainScale | TaskLeaf | AdmittanceAxis

# The named targets (Task leaves resolve by name in ``target``). Adding a kind: one line here.
TARGETS: dict[str, Target] = {
    "m": Impedance(0, 0.0, True, "kg"),
    "b": Impedance(1, 0.0, False, "N s/m"),
    "k": Impedance(2, 0.0, False, "N/m"),
    "K1_scale": GainScale(1, 0),
    "K2_scale": GainScale(0, 1),
    "bandwidth_scale": GainScale(2, 1),
    # the 6-D admittance's axes other than z, whose numbers are m, b, k: mass_x … stiffness_rz
    **{
        f"{field}_{axis}": AdmittanceAxis(field, i)
        for field in ADMITTANCE_FIELDS
        for i, axis in enumerate(task_module.AXES)
        if i != task_module.NORMAL_AXIS
    },
}


def _set(obj: Any, name: str, value: Any) -> Any:
    """Returns a copy of the frozen pytree dataclass ``obj`` with ``name`` set, no validation
    (as unflattening does: the value may be a tracer)."""
    new = copy.copy(obj)
    object.__setattr__(new, name, value)
    return new


def _task_leaves() -> dict[str, tuple[str, ...]]:
    """Returns the names of Task's numeric (non-static) fields and flat names -> their path."""
    static = {f.name for f in dataclasses.fields(Task) if f.metadata.get("static")}
    numeric = set(task_module._SCALARS)
    leaves: dict[str, tuple[str, ...]] = {name: (name,) for name in sorted(numeric - static)}
    for flat, (sub, field) in FLAT.items():
        cls = task_module._SUBCONFIGS[sub]
        f = {f.name: f for f in dataclasses.fields(cls)}[field]
        if not f.metadata.get("static") and flat not in ("wall_normal", "noise_key", "schedule"):
            leaves[flat] = (sub, field)
    return leaves


TASK_LEAVES = _task_leaves()


def target(name: str) -> Target:
    """Returns the target an entry name resolves to (ValueError naming it when there is none)."""
    if name in TARGETS:
        return TARGETS[name]
    if name in TASK_LEAVES:
        return TaskLeaf(name, TASK_LEAVES[name])
    normal = task_module.AXES[task_module.NORMAL_AXIS]
    for field, param in zip(ADMITTANCE_FIELDS, IMPEDANCE):
        if name == f"{field}_{normal}":
            raise ValueError(
                f"Space entry {name!r}: the admittance's normal axis {normal!r} takes the impedance "
                f"params: search {param!r}"
            )
    fields = {f.name: f for f in dataclasses.fields(Task)}
    if name in fields or name in FLAT:
        static = fields[name].metadata.get("static") if name in fields else name == "sensor_delay"
        why = "static (compiled in, not a leaf)" if static else "not a numeric scalar leaf"
        if name in ("K1", "K2"):
            why = "a vector: search K1_scale, K2_scale or bandwidth_scale"
        raise ValueError(f"Space entry {name!r} names Task.{name}, which is {why}")
    raise ValueError(
        f"Space entry {name!r} is not searchable: allowed are {tuple(TARGETS)} and the Task leaves "
        f"{tuple(TASK_LEAVES)}"
    )


@dataclasses.dataclass(frozen=True)
class Entry:
    """One searched number: ``lower <= value <= upper`` on a ``"log"`` or ``"linear"`` scale."""

    name: str
    lower: float
    upper: float
    scale: str = "log"

    def __post_init__(self) -> None:
        if not isinstance(self.name, str):
            raise ValueError(f"Space entry names must be strings, got {self.name!r}")
        for bound in ("lower", "upper"):
            v = getattr(self, bound)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise ValueError(f"Space entry {self.name!r}: {bound} must be a finite number, got {v!r}")
            if not math.isfinite(float(v)):
                raise ValueError(f"Space entry {self.name!r}: {bound} must be a finite number, got {v!r}")
            object.__setattr__(self, bound, float(v))
        if self.scale not in SCALES:
            raise ValueError(f"Space entry {self.name!r}: scale must be one of {SCALES}, got {self.scale!r}")
        if not self.lower < self.upper:
            raise ValueError(
                f"Space entry {self.name!r}: lower must be < upper, got lower={self.lower}, "
                f"upper={self.upper}"
            )
        if self.scale == "log" and self.lower <= 0:
            raise ValueError(
                f"Space entry {self.name!r}: a log scale needs lower > 0, got {self.lower} "
                "(use scale 'linear')"
            )
        target(self.name).check(self.name, self.lower, self.upper, None)


@dataclasses.dataclass(frozen=True, init=False)
class Space:
    """A declarative search space: ordered entries and the fixed impedance values it does not search.

    ``Space(m=(0.1, 1000), b=(0.1, 1000), k=(0.1, 1000), ramp_slope=(0.2, 2.0, "linear"))``:
    keyword entries ``name=(lower, upper)`` or ``(lower, upper, scale)`` (scale "log" unless
    given), in the order given; or ``Entry`` objects positionally. ``fixed={"m": 2.0}`` gives the
    impedance values a space that does not search them uses. Hashable (a static argument of the
    compiled tune: a new space compiles anew, as new bounds or options do).
    """

    entries: tuple[Entry, ...]
    fixed: tuple[tuple[str, float], ...]

    def __init__(self, *entries: Entry, fixed: Mapping[str, float] | None = None, **named: Any) -> None:
        items = list(entries)
        for name, spec in named.items():
            if isinstance(spec, Entry):
                raise ValueError(
                    f"Space entry {name!r}: give an Entry positionally or (lower, upper[, scale])"
                )
            if not isinstance(spec, (tuple, list)) or len(spec) not in (2, 3):
                raise ValueError(
                    f"Space entry {name!r} must be (lower, upper) or (lower, upper, scale), got {spec!r}"
                )
            items.append(Entry(name, *spec))
        if not items:
            raise ValueError("a Space needs at least one entry")
        if not all(isinstance(e, Entry) for e in items):
            raise ValueError(f"Space entries must be Entry objects, got {[type(e).__name__ for e in items]}")
        names = [e.name for e in items]
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise ValueError(f"Space entries must have distinct names, got {repeated} more than once")
        fixed = dict(fixed or {})
        for name, value in fixed.items():
            if name not in IMPEDANCE:
                raise ValueError(
                    f"Space fixed {name!r}: only the impedance values {IMPEDANCE} are fixed by a space "
                    "(the task holds the others)"
                )
            if name in names:
                raise ValueError(f"Space fixed {name!r} is also searched: give it once")
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float)):
                raise ValueError(f"Space fixed {name!r} must be a number, got {value!r}")
            TARGETS[name].check(name, float(value), float(value), None)
        missing = [n for n in IMPEDANCE if n not in names and n not in fixed]
        if missing:
            raise ValueError(
                f"Space fixed must give the impedance values the space does not search: {missing} "
                f"(e.g. fixed={{{missing[0]!r}: 1.0}})"
            )
        object.__setattr__(self, "entries", tuple(items))
        object.__setattr__(self, "fixed", tuple((n, float(fixed[n])) for n in IMPEDANCE if n in fixed))

    @classmethod
    def default(cls) -> Space:
        """Returns today's space: m, b, k in the paper's box [0.1, 1000] on a log scale."""
        return cls(*(Entry(name, *PARAM_BOUNDS) for name in IMPEDANCE))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(e.name for e in self.entries)

    @property
    def scales(self) -> tuple[str, ...]:
        return tuple(e.scale for e in self.entries)

    @property
    def lower(self) -> np.ndarray:
        """(d,) lower bounds of the values."""
        return np.array([e.lower for e in self.entries])

    @property
    def upper(self) -> np.ndarray:
        """(d,) upper bounds of the values."""
        return np.array([e.upper for e in self.entries])

    @property
    def is_impedance_box(self) -> bool:
        """Whether the space is the (m, b, k) box in that order on one scale (tune's classic path)."""
        return self.names == IMPEDANCE and len(set(self.scales)) == 1

    @property
    def structure(self) -> tuple:
        """What the compiled fitness depends on: names and scales (bounds and fixed values are data)."""
        return tuple((e.name, e.scale) for e in self.entries), tuple(n for n, _ in self.fixed)

    def check(self, task: Task, *, taken: tuple[str, ...] = ()) -> None:
        """Raises ValueError when an entry cannot be searched on ``task`` (its leaf off, a bound out
        of the field's range) or names a field in ``taken`` (one a sweep or environment sets)."""
        for e in self.entries:
            if e.name in taken:
                raise ValueError(f"Space entry {e.name!r} is set by the sweep or the environments: remove it")
            target(e.name).check(e.name, e.lower, e.upper, task)
        if "ramp_slope" in self.names:
            _check_ramp_reaches_the_goal(self.entries[self.names.index("ramp_slope")], task)

    def search_box(self, dtype: Any) -> tuple[jax.Array, jax.Array]:
        """Returns the (d,) search box: log10 of the bounds of log entries, the bounds of linear ones."""
        lo, hi = jnp.asarray(self.lower, dtype), jnp.asarray(self.upper, dtype)
        log = jnp.asarray([s == "log" for s in self.scales])
        return jnp.where(log, jnp.log10(lo), lo), jnp.where(log, jnp.log10(hi), hi)

    def base_params(self, dtype: Any) -> jax.Array:
        """Returns the (3,) impedance params before the entries apply: the fixed values, else 0."""
        fixed = dict(self.fixed)
        return jnp.asarray([fixed.get(n, 0.0) for n in IMPEDANCE], dtype)

    def values(self, x: Any) -> dict[str, jax.Array]:
        """Returns {name: value} of a (..., d) vector of values (the entries in order)."""
        x = jnp.asarray(x)
        return {name: x[..., i] for i, name in enumerate(self.names)}

    def vector(self, values: Mapping[str, Any]) -> jax.Array:
        """Returns the (d,) vector of a {name: value} mapping (ValueError naming a missing name)."""
        missing = [n for n in self.names if n not in values]
        if missing:
            raise ValueError(f"values must give every entry of the space, missing {missing}")
        return jnp.stack([jnp.asarray(values[n]) for n in self.names])

    def apply(self, x: jax.Array, task: Task, base: jax.Array | None = None) -> tuple[jax.Array, Task]:
        """Returns (impedance params (3,), Task) of the values ``x`` (d,): jit/vmap/jvp-able."""
        x = jnp.asarray(x)
        base = self.base_params(x.dtype) if base is None else base
        return apply(self.structure, x, task, base)

    def resolve(self, x: Any, task: Task) -> tuple[jax.Array, Task]:
        """Returns (params, Task) of concrete values ``x`` (a vector or a {name: value} mapping),
        the Task rebuilt through ``Task.replace`` (validated) so it can be simulated as given."""
        x = self.vector(x) if isinstance(x, Mapping) else jnp.asarray(x)
        params, _ = self.apply(x, task)
        changes: dict[str, Any] = {}
        for i, e in enumerate(self.entries):
            t = target(e.name)
            if isinstance(t, TaskLeaf):
                changes[e.name] = float(x[i])
            elif isinstance(t, AdmittanceAxis):
                adm: Any = changes.get("admittance", task.admittance)
                row = np.asarray(getattr(adm, t.field), float).copy()
                row[t.index] = float(x[i])
                changes["admittance"] = dataclasses.replace(adm, **{t.field: row})
            elif isinstance(t, GainScale):
                s = float(x[i])
                k1 = np.asarray(changes.get("K1", task.K1), float) * s**t.k1_power
                changes["K1"] = k1
                changes["K2"] = np.asarray(changes.get("K2", task.K2), float) * s**t.k2_power
        if "x_wall" in changes and "x_goal" not in changes:
            changes["x_goal"] = task.x_goal  # as in the fitness: the leaf alone
        return params, task.replace(**changes) if changes else task


def _check_ramp_reaches_the_goal(entry: Entry, task: Task) -> None:
    """Refuses a ramp_slope lower bound whose ramp ends after the horizon: the force reference
    switches on at contact or at x_goal, so such a run may never see an error (ISE 0)."""
    values = (task.wall.normal, task.start, task.x_goal)
    if not all(is_concrete(v) for v in values):
        return
    distance = float(task.x_goal) - float(np.asarray(task.wall.normal, float) @ np.asarray(task.start, float))
    if entry.lower * task.duration <= distance:
        raise ValueError(
            f"Space entry 'ramp_slope': lower must be > {distance / task.duration:.4g} m/s, the slope whose "
            f"ramp reaches x_goal ({distance:.4g} m from the start) at the horizon T = {task.duration:g} s: "
            "slower runs may never touch the wall, and the force error counts from contact (ISE 0)"
        )


def apply(structure: tuple, x: jax.Array, task: Task, base: jax.Array) -> tuple[jax.Array, Task]:
    """Returns (impedance params (3,), Task) of the values ``x`` (d,) of a space of this
    ``structure`` (``Space.structure``), from the impedance params ``base`` (3,)."""
    params = jnp.asarray(base, x.dtype)
    for i, (name, _) in enumerate(structure[0]):
        params, task = target(name).apply(params, task, x[i])
    return params, task


def to_values(u: jax.Array, space_structure: tuple, lower: jax.Array, upper: jax.Array) -> jax.Array:
    """Returns the values (..., d) of search-box points ``u``: 10**u for log entries, u for linear
    ones, clipped to [lower, upper] (10**log10(upper) can round past it)."""
    scales = [s for _, s in space_structure[0]]
    log = jnp.asarray([s == "log" for s in scales])
    return jnp.clip(jnp.where(log, jnp.power(10.0, u), u), lower, upper)
