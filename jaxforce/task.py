"""The force-control task: an immutable, validated configuration and its optional sub-configs.

``Task`` and its sub-configs (``Wall``, ``Sensor``, ``Switch``, ``Adapter``) are pytrees. Numeric
fields are leaves (changing k_env, the wall, f_desired ... does not recompile, and they can be
vmapped); fields that set shapes or code paths are marked ``static`` on the field itself
(``dataclasses.field(metadata={"static": True})``). An optional feature is a sub-config that is
``None`` when off, so a disabled feature costs nothing in the loop.

The wall is a plane with unit normal n (pointing into the wall) at offset ``x_wall``: the points p
with n·p = x_wall. Throughout, "x" is the coordinate along n (x = n·p): the approach ramp
x_r(t), the commanded x_c, the goal ``x_goal`` and the wall offset are all measured along n, and
the tool's tangential position (its start point's) and orientation are held. For the paper's
wall, n = +x and x is the base-frame x.

Beyond the wall (``surfaces``, ``paths``): ``surface`` (a Sphere, Cylinder or SignedDistance; a
Plane is stored as the Wall, and on a curved surface the Wall is derived as the tangent plane
below the start), ``friction``, ``path``, ``settle``, ``orientation`` and ``force_limit``.

The flat names of the paper's parameters work on construction, on reading and in ``replace``:
``Task(k_env=1000.0)``, ``task.x_wall``, ``task.replace(k_env=k, switch_time=1.0)``.

Defaults: the paper's case (section III; ``docs/model.md``) for the PUMA 560, and for the other
presets a reachable start point, a wall in front of it and joint gains listed in
``ROBOT_DEFAULTS``; any other arm gets them from a rule (``default_rule``: the tool point of
``q_nominal``, a table below it, critically damped joint gains at ``BANDWIDTH``), and the Task's
repr shows the numbers picked.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from jaxforce._checks import fail, is_concrete, overflow_message, require
from jaxforce.adapt import GainSchedule
from jaxforce.control import FEEDFORWARDS
from jaxforce.integrators import INTEGRATORS
from jaxforce.kinematics import jacobian_from_frames, link_frames, tool_frame, tool_point
from jaxforce.robot import Robot, puma560


def static(default: Any) -> Any:
    """Returns a dataclass field marked static: part of the compiled structure, not a leaf."""
    return dataclasses.field(default=default, metadata={"static": True})


class _Given:
    """The names a ``Task``'s user set (``Task.replace`` re-derives the others), carried through
    ``jax.tree`` operations as auxiliary data that equals every other ``_Given``: which fields
    were typed never splits ``jax.jit``'s cache (``Task()`` and ``Task(x_wall=0.6)`` share one
    compiled program). The price: inside a jitted function that takes the Task as an argument,
    ``replace`` re-derives fields as the Task of the first trace said (a cache hit does not trace
    again); pass what must follow explicitly there (``robust.in_environment`` passes x_goal)."""

    __slots__ = ("names",)

    def __init__(self, names: Any) -> None:
        self.names = frozenset(names)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Given)

    def __hash__(self) -> int:
        return 0


def _pytree(cls):
    """Registers a frozen dataclass as a pytree with its ``static`` fields as auxiliary data (and
    a ``Task``'s ``_given``, see ``_Given``).

    Unflattening skips ``__init__`` (and so validation): leaves may be tracers or placeholders.
    """
    fields = dataclasses.fields(cls)
    data = tuple(f.name for f in fields if not f.metadata.get("static"))
    meta = tuple(f.name for f in fields if f.metadata.get("static"))
    hidden = ("_given",) if cls.__name__ == "Task" else ()

    def flatten(x):
        aux = tuple(getattr(x, n) for n in meta) + tuple(getattr(x, n, _Given(())) for n in hidden)
        return [getattr(x, n) for n in data], aux

    def unflatten(aux, children):
        x = object.__new__(cls)
        for n, v in zip(data + meta + hidden, tuple(children) + tuple(aux)):
            object.__setattr__(x, n, v)
        return x

    jax.tree_util.register_pytree_node(cls, flatten, unflatten)
    return cls


def _fail(name: str, allowed: str, value: Any) -> None:
    fail(f"Task.{name}", allowed, value)


def _xp(v: Any) -> Any:
    """Returns the array module for v: NumPy (in float64) when concrete, jax.numpy when traced."""
    return np if is_concrete(v) else jnp


def _not_numbers(v: Any) -> bool:
    """Returns whether v holds anything but real numbers: a bool, a string, bytes (also as an
    element of a sequence) or an array of another dtype kind. NumPy would read True as 1 and
    '30' as 30.0; a Task refuses both."""
    if isinstance(v, (bool, np.bool_, str, bytes)):
        return True
    if isinstance(v, (list, tuple)):
        return any(_not_numbers(x) for x in v)
    dtype = getattr(v, "dtype", None)
    return dtype is not None and np.dtype(dtype).kind not in "iuf"


def _values(v: Any) -> Any:
    """Returns v as float64 NumPy when concrete (NaN when it is no number, so every check fails)."""
    if not is_concrete(v):
        return v
    if _not_numbers(v):
        return np.asarray(np.nan)
    try:
        return np.asarray(v, dtype=float)
    except (TypeError, ValueError, OverflowError):
        return np.asarray(np.nan)


def _shape(v: Any) -> tuple | None:
    """Returns the shape of v (None for a ragged sequence)."""
    try:
        return np.shape(v)
    except ValueError:
        return None


def _check_number(
    name: str, v: Any, low: float | None, strict: bool, allowed: str, traced: bool = False
) -> None:
    """Checks a scalar: finite and above ``low`` (``strict``: > low, else >=); a traced one only
    in checked mode (``traced``)."""
    if v is None:
        return
    if _shape(v) != () or _not_numbers(v):
        _fail(name, allowed, v)
    xp, x = _xp(v), _values(v)
    ok = xp.isfinite(x)
    if low is not None:
        ok = ok & ((x > low) if strict else (x >= low))
    require(ok, f"Task.{name} must be {allowed}", v, traced)


def _check_vector(
    name: str, v: Any, shape: tuple, positive: bool, allowed: str, traced: bool = False
) -> None:
    """Checks an array field: its shape, finite entries (> 0 if ``positive``); traced: in checked mode."""
    if _shape(v) != shape or _not_numbers(v):
        _fail(name, allowed, v)
    xp, x = _xp(v), _values(v)
    ok = xp.all(xp.isfinite(x))
    if positive:
        ok = ok & xp.all(x > 0)
    require(ok, f"Task.{name} must be {allowed}", v, traced)


def _as_floats(v: Any) -> Any:
    """Returns a concrete v as a float64 array (unchanged when it is no array of numbers)."""
    if v is None or not is_concrete(v) or _not_numbers(v):
        return v
    try:
        return np.asarray(v, dtype=float)
    except (TypeError, ValueError, OverflowError):
        return v


def _as_float(v: Any) -> Any:
    """Returns a concrete real scalar as a Python float, so that an int, a NumPy or a JAX scalar
    and a float give one compiled program (a Python float is a weakly typed leaf in the run's
    dtype); anything else (a tracer, None, no number) unchanged, for the checks to judge."""
    if v is None or not is_concrete(v) or _not_numbers(v) or _shape(v) != ():
        return v
    try:
        return float(v)
    except (TypeError, ValueError, OverflowError):
        return v


def _normalise(x: Any, names: tuple[str, ...]) -> None:
    """Sets each scalar field in ``names`` of the frozen dataclass ``x`` to ``_as_float`` of it."""
    for name in names:
        object.__setattr__(x, name, _as_float(getattr(x, name)))


@_pytree
@dataclasses.dataclass(frozen=True, eq=False)
class Wall:
    """The compliant wall, eq. (18): a plane n·p = offset; force k_env·depth (+ b_env·speed) along −n."""

    normal: Any = (1.0, 0.0, 0.0)  # (3,) unit normal pointing into the wall (the approach direction)
    offset: Any = 0.6  # () n·p of the plane's points, m ("x_wall")
    k_env: Any = 500.0  # () stiffness, N/m
    b_env: Any = 0.0  # () damping while in contact, N s/m

    def __post_init__(self) -> None:
        object.__setattr__(self, "normal", _as_floats(self.normal))
        _normalise(self, ("offset", "k_env", "b_env"))
        self._check()

    def _check(self, traced: bool = False) -> None:
        n, allowed = self.normal, "3 finite numbers of unit length"
        _check_vector("wall_normal", n, (3,), False, allowed, traced)
        xp, x = _xp(n), _values(n)
        tol = 1e-6 if is_concrete(n) else 10 * float(jnp.finfo(x.dtype).eps)
        with np.errstate(over="ignore"):  # a huge finite component: |n| = inf, refused below
            unit = xp.abs(xp.sqrt(xp.sum(x * x)) - 1.0) <= tol
        require(unit, f"Task.wall_normal must be {allowed}", n, traced)
        _check_number("x_wall", self.offset, None, False, "a finite number (m)", traced)
        _check_number("k_env", self.k_env, 0.0, False, "a finite number >= 0 (N/m)", traced)
        _check_number("b_env", self.b_env, 0.0, False, "a finite number >= 0 (N s/m)", traced)


@_pytree
@dataclasses.dataclass(frozen=True, eq=False)
class Sensor:
    """The force sensor the controller reads: Gaussian noise and a delay (the plant sees the truth),
    then the controller's low-pass on the reading (ros2_control admittance_controller's
    ``ft_sensor.filter_coefficient``: y_k = α u_k + (1 − α) y_{k−1}, y_{−1} = 0; None: off)."""

    noise_std: Any = 0.0  # () noise standard deviation, N
    noise_key: Any = None  # a jax.random.key (required when noise_std > 0); one draw for every particle
    delay: int = static(0)  # delay in control steps, [0, 100]
    filter_coefficient: Any = None  # () α in [0, 1] of the low-pass (1: no filtering; None: off)

    def __post_init__(self) -> None:
        _normalise(self, ("noise_std", "filter_coefficient"))
        self._check()

    def _check(self, traced: bool = False) -> None:
        _check_number("force_noise_std", self.noise_std, 0.0, False, "a finite number >= 0 (N)", traced)
        if is_concrete(self.noise_std) and self.noise_key is None and float(self.noise_std) > 0:
            _fail("noise_key", "a jax.random.key when force_noise_std > 0", None)
        d = self.delay
        if not isinstance(d, int) or isinstance(d, bool) or not 0 <= d <= 100:
            _fail("sensor_delay", "an integer number of steps in [0, 100]", d)
        a = self.filter_coefficient
        if a is not None:
            allowed = "None or a number in [0, 1] (1: no filtering)"
            if _shape(a) != () or _not_numbers(a):
                _fail("filter_coefficient", allowed, a)
            require(
                (_values(a) >= 0) & (_values(a) <= 1), f"Task.filter_coefficient must be {allowed}", a, traced
            )


@_pytree
@dataclasses.dataclass(frozen=True, eq=False)
class Switch:
    """A mid-task change of material: from ``time`` on the wall has k_env_after / x_wall_after."""

    time: Any = float("inf")  # () switch time, s (inf: never)
    k_env_after: Any = None  # () stiffness after, N/m (None: unchanged)
    x_wall_after: Any = None  # () wall offset after, m (None: unchanged)

    def __post_init__(self) -> None:
        _normalise(self, ("time", "k_env_after", "x_wall_after"))
        self._check()

    def _check(self, traced: bool = False) -> None:
        st, allowed = self.time, "a number >= 0 (s) or inf (no switch)"
        if _shape(st) != () or _not_numbers(st):
            _fail("switch_time", allowed, st)
        require(_values(st) >= 0, f"Task.switch_time must be {allowed}", st, traced)  # NaN >= 0 is False
        changes = self.k_env_after is not None or self.x_wall_after is not None
        if changes and is_concrete(st) and not math.isfinite(float(_values(st))):
            _fail(
                "switch_time",
                "a finite time >= 0 (s) when k_env_after or x_wall_after is given (at inf the wall "
                "never changes)",
                st,
            )
        _check_number(
            "k_env_after", self.k_env_after, 0.0, False, "None or a finite number >= 0 (N/m)", traced
        )
        _check_number("x_wall_after", self.x_wall_after, None, False, "None or a finite number (m)", traced)


@_pytree
@dataclasses.dataclass(frozen=True, eq=False)
class Adapter:
    """Online re-tuning: an RLS estimate of k_env picks gains from a schedule when it drifts."""

    schedule: Any = None  # an adapt.GainSchedule
    forgetting: Any = (
        0.95  # () RLS forgetting factor; memory ~20 steps (0.995 took > 0.9 s to follow 500 -> 2000 N/m)
    )
    retune_ratio: Any = 1.1  # () re-tune when k̂ drifts by more than this factor

    def __post_init__(self) -> None:
        if not isinstance(self.schedule, GainSchedule):
            _fail("schedule", "None or an adapt.GainSchedule", type(self.schedule).__name__)
        _normalise(self, ("forgetting", "retune_ratio"))
        self._check()

    def _check(self, traced: bool = False) -> None:
        lam = self.forgetting
        if _shape(lam) != () or _not_numbers(lam):
            _fail("rls_forgetting", "a number in (0, 1]", lam)
        require(
            (_values(lam) > 0) & (_values(lam) <= 1),
            "Task.rls_forgetting must be a number in (0, 1]",
            lam,
            traced,
        )
        _check_number("retune_ratio", self.retune_ratio, 1.0, False, "a finite number >= 1", traced)


# The task frame's axes, in admittance_controller's order: x = t1 (the direction of travel), y =
# t2 = n × t1, z = n (the contact normal, into the part), then rotations about them.
AXES = ("x", "y", "z", "rx", "ry", "rz")
NORMAL_AXIS = 2  # z: the paper's filter, whose (m, b, k) are the params of ``jf.ise``


@_pytree
@dataclasses.dataclass(frozen=True, eq=False)
class Admittance:
    """The 6-D admittance of the outer loop: per axis of the task frame (x = t1, y = t2, z = n;
    rx, ry, rz about them) M ẍ + D ẋ + K x = w_d − w, each discretised exactly (zero-order hold).

    The normal axis z is the paper's filter: its numbers are the impedance params (m, b, k) of
    ``jf.ise(params, task)``, which replace ``mass[2]``, ``damping[2]``, ``stiffness[2]`` (those
    entries are checked like the others and otherwise not used). ``selected_axes`` (static) as
    admittance_controller's: an unselected axis reads no force and stays at its reference; z
    must be selected (the force reference acts along it). See docs/model.md, "6-D admittance".
    """

    mass: Any = None  # (6,) M, kg on x, y, z; kg m² on rx, ry, rz; > 0
    damping: Any = None  # (6,) D, N s/m; N m s/rad; >= 0
    stiffness: Any = None  # (6,) K, N/m; N m/rad; >= 0
    selected_axes: tuple = static((True, True, True, False, False, False))

    def __post_init__(self) -> None:
        for name in ("mass", "damping", "stiffness"):
            object.__setattr__(self, name, _as_floats(getattr(self, name)))
        sel = self.selected_axes
        if isinstance(sel, (list, np.ndarray)):
            object.__setattr__(self, "selected_axes", tuple(bool(x) for x in np.asarray(sel).tolist()))
        self._check()

    def _check(self, traced: bool = False) -> None:
        _check_vector(
            "admittance.mass", self.mass, (6,), True, "6 finite numbers > 0 (kg; kg m² on rx, ry, rz)", traced
        )
        for name, unit in (("damping", "N s/m; N m s/rad"), ("stiffness", "N/m; N m/rad")):
            v, allowed = getattr(self, name), f"6 finite numbers >= 0 ({unit} on rx, ry, rz)"
            _check_vector(f"admittance.{name}", v, (6,), False, allowed, traced)
            require(_xp(v).all(_values(v) >= 0), f"Task.admittance.{name} must be {allowed}", v, traced)
        sel = self.selected_axes
        allowed = f"6 bools (True or False) for the axes {AXES}"
        if (
            not isinstance(sel, tuple)
            or len(sel) != 6
            or not all(isinstance(x, (bool, np.bool_)) for x in sel)
        ):
            _fail("admittance.selected_axes", allowed, sel)
        if not sel[NORMAL_AXIS]:
            _fail(
                "admittance.selected_axes",
                f"{allowed} with z (index {NORMAL_AXIS}, the contact normal) True: the force "
                "reference acts along it",
                sel,
            )


@_pytree
@dataclasses.dataclass(frozen=True, eq=False)
class ForcePI:
    """A force PI on the normal filter's input: u = k_p e + I, I ← clip(I + k_i e dt, −limit,
    limit), e = f_r − f_measured (N). k_p = 1, k_i = 0 is the paper's filter input e."""

    k_p: Any = 1.0  # () proportional gain (dimensionless), >= 0
    k_i: Any = 0.0  # () integral gain, 1/s, >= 0
    limit: Any = None  # () anti-windup clamp on |I|, the integral's contribution, N (None: f_d)

    def __post_init__(self) -> None:
        _normalise(self, ("k_p", "k_i", "limit"))
        self._check()

    def _check(self, traced: bool = False) -> None:
        _check_number("k_p", self.k_p, 0.0, False, "a finite number >= 0", traced)
        _check_number("k_i", self.k_i, 0.0, False, "a finite number >= 0 (1/s)", traced)
        _check_number("pi_limit", self.limit, 0.0, True, "None or a finite number > 0 (N)", traced)


# Flat names of sub-config fields: flat name -> (sub-config field, its field).
FLAT = {
    "k_env": ("wall", "k_env"),
    "b_env": ("wall", "b_env"),
    "x_wall": ("wall", "offset"),
    "wall_normal": ("wall", "normal"),
    "force_noise_std": ("sensor", "noise_std"),
    "noise_key": ("sensor", "noise_key"),
    "sensor_delay": ("sensor", "delay"),
    "switch_time": ("switch", "time"),
    "k_env_after": ("switch", "k_env_after"),
    "x_wall_after": ("switch", "x_wall_after"),
    "schedule": ("adapter", "schedule"),
    "rls_forgetting": ("adapter", "forgetting"),
    "retune_ratio": ("adapter", "retune_ratio"),
    "filter_coefficient": ("sensor", "filter_coefficient"),
    "k_p": ("force_pi", "k_p"),
    "k_i": ("force_pi", "k_i"),
    "pi_limit": ("force_pi", "limit"),
}
_SUBCONFIGS = {
    "wall": Wall,
    "sensor": Sensor,
    "switch": Switch,
    "adapter": Adapter,
    "force_pi": ForcePI,
    "admittance": Admittance,
}

# Per-robot defaults (by ``Robot.name``): start point (m, base frame), wall normal and the joint
# gains K1 (1/s²), K2 (1/s) of eq. (13)–(15). Unless given, the wall lies ``WALL_GAP`` beyond the
# start point along its normal (x_wall = n·start + 0.1 m: reached after 0.125 s of the paper's
# 0.8 m/s ramp) and the ramp stops on it (x_goal = x_wall). The PUMA's numbers are the paper's.
# The UR5 and the Panda start at their nominal configuration's tool point (``Robot.q_nominal``:
# tool pointing down) and press down (n = −z) on a table; every joint gets the same critically
# damped gains (ω = 20 rad/s, ζ = 1): with the paper's lightly damped wrist gains a tool point
# off the wrist centre swings by millimetres.
WALL_GAP = 0.1  # m
ROBOT_DEFAULTS = {
    "Puma560": dict(
        start=(0.5, -0.1501, 0.0),
        wall_normal=(1.0, 0.0, 0.0),
        K1=(1000.0, 100.0, 100.0, 10.0, 10.0, 10.0),
        K2=(50.0, 20.0, 20.0, 1.0, 1.0, 1.0),
    ),
    "UR5": dict(start=(0.487, 0.109, 0.432), wall_normal=(0.0, 0.0, -1.0), K1=(400.0,) * 6, K2=(40.0,) * 6),
    "Panda": dict(start=(0.484, 0.0, 0.413), wall_normal=(0.0, 0.0, -1.0), K1=(400.0,) * 7, K2=(40.0,) * 7),
}


PRESET_FIELDS = ("start", "wall_normal", "K1", "K2")  # what ROBOT_DEFAULTS gives per robot
# The rule for any other arm: joint gains critically damped (ζ = 1) at one bandwidth ω on every
# joint, K1 = ω², K2 = 2ζω (the UR5's and the Panda's 400 and 40 are ω = 20 rad/s).
BANDWIDTH = 20.0  # rad/s
TABLE_NORMAL = (0.0, 0.0, -1.0)  # press down on a table


def default_rule(robot: Robot) -> dict:
    """Returns the start, wall normal and joint gains the rule picks for ``robot``.

    Start: the tool point of ``robot.q_nominal`` (``from_urdf``: the middle of the joint limits
    unless given), computed in float64; wall normal −z (a table below the tool); K1 = ω² and
    K2 = 2ω on every joint, ω = ``BANDWIDTH`` (critically damped).
    """

    q = [float(x) for x in np.asarray(robot.q_nominal, dtype=float)]
    start = tuple(float(x) for x in tool_point(robot, link_frames(robot, q)))
    n = robot.n
    return dict(start=start, wall_normal=TABLE_NORMAL, K1=(BANDWIDTH**2,) * n, K2=(2.0 * BANDWIDTH,) * n)


def robot_defaults(robot: Robot, given: Any = ()) -> dict:
    """Returns the default start, wall normal and joint gains of ``Task(robot=robot)``.

    The presets' numbers (``ROBOT_DEFAULTS``, by ``Robot.name``), else those of ``default_rule``
    that ``given`` does not hold (the rule is not computed when all four are given).
    """
    if robot.name in ROBOT_DEFAULTS:
        return ROBOT_DEFAULTS[robot.name]
    if all(name in given for name in PRESET_FIELDS):
        return {}
    return default_rule(robot)


@_pytree
@dataclasses.dataclass(frozen=True, eq=False, init=False)
class Task:
    """Every number of the experiment (SI units); see ``docs/model.md``.

    Attributes:
      dt: control and integration step (s, static). duration: horizon T (s, static).
      wall: the ``Wall`` (normal n, offset x_wall, k_env, b_env).
      start: tool start point (m, base frame); the orientation is that of fk(robot.q_nominal).
      ramp_slope: approach speed of the reference along n (m/s). x_goal: where the ramp stops (m along n).
      f_desired: desired contact force f_d (N). ref_time_constant: c of Gr(s) = 1/(c s + 1) (s).
      K1, K2: joint position / velocity gains of eq. (13)–(15), one per joint.
      feedforward: "velocity" (default), "full" or "none" (static; ``control.joint_acceleration_ref``).
      ik_iters (static), ik_damping, ik_gain: damped least-squares IK per control step (eq. 5–8).
      posture_gain: null-space pull towards the start configuration of a redundant arm (1/step).
      integrator: "euler" (semi-implicit, default) or "rk4" (static).
      robot: the controller's model (static: its DH and inertia tables are compiled in as
        constants, so zeros and ones fold; a new robot compiles anew). plant: the simulated arm
        (None = same as ``robot``; a pytree leaf, so plants can be vmapped).
      sensor, switch, adapter: optional ``Sensor``, ``Switch``, ``Adapter`` (None = off).
      surface: the contact geometry (``surfaces``; None = the Wall's plane; a ``Plane`` is stored
        in the Wall). On a curved surface the Wall is the tangent plane at c0, the surface point
        nearest the start: wall_normal = the normal there, x_wall = its offset (derived).
      friction: ``surfaces.Friction`` on the tool (the plant's only). path: ``paths.Line``,
        ``Arc`` or ``Waypoints``, started ``settle`` s after the ramp reached x_goal (None:
        ``SETTLE`` = 0.5 s; None keeps the paper's Task free of a leaf its step does not use).
      orientation: "held" (fk(q_nominal)'s, default) or "normal" (static): turned with the
        local normal along the path. force_limit: the sliding metrics' limit (N; None: 1.5 f_d).
      admittance: ``Admittance``, the 6-D admittance in the task frame (None: the one-axis filter
        along the normal). force_pi: ``ForcePI`` on the normal filter's input (None: off).
    The controller sees the measured force (noisy, delayed); the ISE and the plant use the true one.
    """

    dt: float = static(1e-3)
    duration: float = static(2.0)
    wall: Wall = Wall()
    start: Any = None
    ramp_slope: Any = 0.8
    x_goal: Any = None
    f_desired: Any = 30.0
    ref_time_constant: Any = 0.2
    K1: Any = None
    K2: Any = None
    feedforward: str = static("velocity")
    ik_iters: int = static(1)
    ik_damping: Any = 1e-3
    ik_gain: Any = 1.0
    posture_gain: Any = 0.1
    integrator: str = static("euler")
    robot: Robot = static(None)  # the controller's model: compiled in, its tables fold as constants
    plant: Robot | None = None  # a leaf: a batch of plants can be vmapped
    sensor: Sensor | None = None
    switch: Switch | None = None
    adapter: Adapter | None = None
    surface: Any = None  # a surfaces.Sphere, Cylinder or SignedDistance (None: the Wall's plane)
    friction: Any = None  # a surfaces.Friction (None: frictionless)
    path: Any = None  # a paths.Line, Arc or Waypoints (None: press and hold)
    settle: Any = None  # () s from the ramp's end to the path's start (None: SETTLE)
    orientation: str = static("held")  # "held" or "normal" (tool turned with the local normal)
    force_limit: Any = None  # () N: the sliding metrics' force limit (None: 1.5 f_d)
    admittance: Admittance | None = None  # the 6-D admittance (None: the paper's one-axis filter)
    force_pi: ForcePI | None = None  # a PI on the normal filter's input (None: off)
    _given: ClassVar[_Given]  # set per instance: the derived fields its user set (see replace)

    def __init__(self, **kwargs: Any) -> None:
        names = {f.name for f in dataclasses.fields(Task)}
        unknown = set(kwargs) - names - set(FLAT)
        if unknown:
            raise TypeError(f"Task got unknown fields {sorted(unknown)}")
        robot = kwargs.get("robot")
        robot = puma560() if robot is None else robot
        if not isinstance(robot, Robot):
            _fail("robot", "a Robot (e.g. puma560())", type(robot).__name__)
        kwargs = _plane_into_wall(kwargs)
        given = dict(kwargs)
        if isinstance(kwargs.get("wall"), Wall):  # a Wall object gives the normal and the offset
            given.setdefault("wall_normal", kwargs["wall"].normal)
            given.setdefault("x_wall", kwargs["wall"].offset)
        defaults = {**robot_defaults(robot, given), **given}
        normal, start = defaults["wall_normal"], defaults["start"]
        x_wall = given.get("x_wall")
        if kwargs.get("surface") is not None:  # curved: the Wall is the tangent plane at c0
            normal, x_wall = _tangent_wall(kwargs, robot, start)
        if x_wall is None and _shape(normal) == (3,) and _shape(start) == (3,):
            x_wall = _wall_beyond(normal, start)
        values = {f.name: f.default for f in dataclasses.fields(Task)}
        values.update(
            robot=robot,
            start=start,
            x_goal=x_wall,
            K1=defaults["K1"],
            K2=defaults["K2"],
            wall=Wall(normal=normal, offset=0.0 if x_wall is None else x_wall),
        )
        _set_all(values, kwargs)
        for name, value in values.items():
            object.__setattr__(self, name, value)
        object.__setattr__(self, "_given", _Given(set(DERIVED) & _named(kwargs)))
        self._post()

    def _post(self) -> None:
        for name in ("start", "K1", "K2"):
            object.__setattr__(self, name, _as_floats(getattr(self, name)))
        _normalise(self, ("dt", "duration") + _SCALARS)
        _validate(self)

    @property
    def n_steps(self) -> int:
        """Number of control steps, round(duration / dt)."""
        return int(round(self.duration / self.dt))

    @property
    def geometry(self) -> Any:
        """The contact surface: ``surface``, or the Wall's plane as a ``surfaces.Plane``."""
        from jaxforce.surfaces import Plane

        return (
            self.surface
            if self.surface is not None
            else _raw(Plane, normal=self.wall.normal, offset=self.x_wall)
        )

    # Flat read access to the sub-configs (their "off" values when a sub-config is None).
    k_env = property(lambda self: self.wall.k_env, doc="Wall stiffness, N/m.")
    b_env = property(lambda self: self.wall.b_env, doc="Wall damping in contact, N s/m.")
    x_wall = property(lambda self: self.wall.offset, doc="Wall offset n·p along its normal, m.")
    wall_normal = property(lambda self: self.wall.normal, doc="Wall unit normal (3,).")
    force_noise_std = property(lambda self: self.sensor.noise_std if self.sensor else 0.0)
    noise_key = property(lambda self: self.sensor.noise_key if self.sensor else None)
    sensor_delay = property(lambda self: self.sensor.delay if self.sensor else 0)
    switch_time = property(lambda self: self.switch.time if self.switch else float("inf"))
    k_env_after = property(lambda self: self.switch.k_env_after if self.switch else None)
    x_wall_after = property(lambda self: self.switch.x_wall_after if self.switch else None)
    schedule = property(lambda self: self.adapter.schedule if self.adapter else None)
    rls_forgetting = property(lambda self: self.adapter.forgetting if self.adapter else Adapter.forgetting)
    retune_ratio = property(lambda self: self.adapter.retune_ratio if self.adapter else Adapter.retune_ratio)
    filter_coefficient = property(lambda self: self.sensor.filter_coefficient if self.sensor else None)
    k_p = property(lambda self: self.force_pi.k_p if self.force_pi else None)
    k_i = property(lambda self: self.force_pi.k_i if self.force_pi else None)
    pi_limit = property(lambda self: self.force_pi.limit if self.force_pi else None)

    def replace(self, **changes: Any) -> Task:
        """Returns a copy with ``changes`` (fields or flat names) applied: what ``Task(...)``
        gives for the fields this task was built from and ``changes``. A field that the
        constructor derives and its user did not set is derived anew from what it depends on
        when that changes (start, wall_normal, K1, K2 from the robot's presets; x_wall from start
        and wall_normal; x_goal from x_wall); every other field keeps its value. A sub-config
        object in ``changes`` (``wall=Wall(...)``) replaces the one the task had, flat names
        included. Validated; tracers allowed."""
        names = {f.name for f in dataclasses.fields(Task)}
        unknown = set(changes) - names - set(FLAT)
        if unknown:
            raise TypeError(f"Task.replace got unknown fields {sorted(unknown)}")
        given = self._given.names
        kwargs = {name: getattr(self, name) for name in names - {"wall"}}
        if "wall" not in changes:
            wall = self.wall
            kwargs.update(k_env=wall.k_env, b_env=wall.b_env, wall_normal=wall.normal, x_wall=wall.offset)
        changed = set(changes) | ({"wall_normal", "x_wall"} if "wall" in changes else set())
        for name in DERIVED:  # in the order of their dependencies
            if name not in given and name not in changed and changed & set(DEPENDS[name]):
                kwargs.pop(name, None)
                changed.add(name)
        if changes.get("surface", self.surface) is not None:
            # a curved surface derives its tangent plane (and x_goal on it) from the start
            kwargs.pop("wall_normal", None)
            kwargs.pop("x_wall", None)
            if "x_goal" not in given and "x_goal" not in changes:
                kwargs.pop("x_goal", None)
        elif self.surface is not None and "x_goal" not in given and "x_goal" not in changes:
            kwargs.pop("x_goal", None)
        new = Task(**{**kwargs, **changes})
        object.__setattr__(new, "_given", _Given(given | (set(DERIVED) & _named(changes))))
        return new


def _raw(cls: Any, **fields: Any) -> Any:
    """Returns an instance of a pytree dataclass with ``fields`` set, unchecked (leaves may be traced)."""
    x = object.__new__(cls)
    for name, value in fields.items():
        object.__setattr__(x, name, value)
    return x


def _plane_into_wall(kwargs: dict) -> dict:
    """Returns ``kwargs`` with a ``surface=Plane(n, o)`` moved into the Wall's flat names (refused
    next to wall_normal or x_wall, which would give the plane twice)."""
    from jaxforce.surfaces import Plane, Surface

    surface = kwargs.get("surface")
    if surface is None:
        return kwargs
    if not isinstance(surface, Surface):
        _fail(
            "surface",
            "None or a jaxforce Plane, Sphere, Cylinder or SignedDistance",
            type(surface).__name__,
        )
    clash = sorted({"wall_normal", "x_wall", "wall"} & {k for k, v in kwargs.items() if v is not None})
    if clash:
        _fail(
            "surface",
            f"given without {' or '.join(clash)} (the surface is the contact geometry; on a curved "
            "surface the Wall is derived as the tangent plane below the start, and a Plane is the Wall)",
            type(surface).__name__,
        )
    if isinstance(surface, Plane):
        return {**kwargs, "surface": None, "wall_normal": surface.normal, "x_wall": surface.offset}
    return kwargs


def _tangent_wall(kwargs: dict, robot: Robot, start: Any) -> tuple[Any, Any]:
    """Returns (wall normal, x_wall) of a curved surface: its tangent plane at c0, the surface point
    nearest ``start`` (concrete only; refuses a start inside the part)."""
    from jaxforce.surfaces import tangent_plane

    surface = kwargs["surface"]
    if _shape(start) != (3,) or _not_numbers(start) or not is_concrete(start):
        return TABLE_NORMAL, None  # the start's own checks refuse it, or a traced start
    leaves = jax.tree.leaves(surface)
    if not all(is_concrete(x) for x in leaves):
        return TABLE_NORMAL, None
    with np.errstate(all="ignore"):
        n0, x_wall, sd = tangent_plane(surface, start)
    if not (np.all(np.isfinite(n0)) and math.isfinite(x_wall) and sd > 0):
        shown = tuple(float(c) for c in np.asarray(start, dtype=float))
        _fail(
            "start",
            f"a point outside the part of Task.surface (signed distance > 0; here {sd:.4g} m: "
            "the tool starts in front of the surface and approaches along its normal)",
            shown,
        )
    return tuple(float(c) for c in n0), x_wall


def _named(kwargs: dict) -> set:
    """Returns the names of the derived fields that ``kwargs`` set (a Wall sets its normal and offset)."""
    names = {name for name, value in kwargs.items() if value is not None}
    if isinstance(kwargs.get("wall"), Wall):
        names |= {"wall_normal", "x_wall"}
    return names


# The fields the constructor derives unless given, in the order of their dependencies, and what
# each is derived from.
DERIVED = ("start", "wall_normal", "K1", "K2", "x_wall", "x_goal")
DEPENDS = {
    "start": ("robot",),
    "wall_normal": ("robot",),
    "K1": ("robot",),
    "K2": ("robot",),
    "x_wall": ("start", "wall_normal"),
    "x_goal": ("x_wall",),
}


# The scalar number fields of a Task (its sub-configs normalise their own).
_SCALARS = (
    "ramp_slope",
    "x_goal",
    "f_desired",
    "ref_time_constant",
    "ik_damping",
    "ik_gain",
    "posture_gain",
    "settle",
    "force_limit",
)


def _wall_beyond(normal: Any, start: Any) -> Any:
    """Returns the default wall offset: ``WALL_GAP`` beyond the start point along the normal
    (a Python float when both are concrete numbers, else traced or left to the checks)."""
    if _not_numbers(normal) or _not_numbers(start):
        return None
    if is_concrete(normal) and is_concrete(start):
        with np.errstate(all="ignore"):
            x = float(np.dot(np.asarray(normal, dtype=float), np.asarray(start, dtype=float)))
        return x + WALL_GAP
    return jnp.dot(jnp.asarray(normal), jnp.asarray(start)) + WALL_GAP


def _set_all(values: dict, changes: dict) -> None:
    """Applies field and flat-name changes to ``values`` (a dict of Task fields), building sub-configs.

    A flat name creates its sub-config when that is off, unless the values given leave the
    feature off: a switch with nothing to change, a sensor without noise or delay (and turns it
    off when the values leave it so). The adapter
    needs a schedule; ``schedule=None`` turns it off.
    """
    flat: dict[str, dict] = {}
    for name, value in changes.items():
        if name in FLAT:
            sub, field = FLAT[name]
            flat.setdefault(sub, {})[field] = value
        else:
            values[name] = value
    for sub, fields in flat.items():
        current, cls = values[sub], _SUBCONFIGS[sub]
        if sub == "adapter" and fields.get("schedule", 0) is None:
            values[sub] = None
            continue
        if current is not None:
            changed = dataclasses.replace(current, **fields)
            values[sub] = None if _is_off(sub, changed) else changed
            continue
        candidate = cls(**fields) if sub != "adapter" or "schedule" in fields else None
        if sub == "adapter" and candidate is None:
            _fail(
                "rls_forgetting" if "forgetting" in fields else "retune_ratio",
                "given together with a schedule (the adapter is off without one)",
                None,
            )
        values[sub] = None if _is_off(sub, candidate) else candidate


def _is_off(sub: str, candidate: Any) -> bool:
    """Returns whether a sub-config built from flat names leaves its feature off."""
    if sub == "switch":
        return candidate.k_env_after is None and candidate.x_wall_after is None
    if sub == "sensor":
        return candidate.noise_key is None and candidate.delay == 0 and candidate.filter_coefficient is None
    return False


# The largest number of control steps: lax.scan counts in int32, and the loop's step counter
# k (t = k·dt) is in the run's dtype, exact up to 2**24 in float32.
MAX_STEPS = 2**31 - 1
MAX_STEPS_FLOAT32 = 2**24
# The failure box (loop): a run fails once the tool is farther than this from the wall plane or
# sideways from its start line, so a wall this far from the start fails every run at t = 0.
WORKSPACE_RADIUS = 0.3  # m: the failure box around the wall plane and the start line


def _validate(task: Task, traced: bool = False) -> None:
    """Checks every field of ``task``: structure always, numbers when concrete (or, with
    ``traced``, as checkify checks when traced)."""
    for name in ("dt", "duration"):
        v = getattr(task, name)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v <= 0:
            _fail(name, "a finite number > 0 (s)", v)
    if task.n_steps < 1:
        _fail("duration", f">= dt = {task.dt}", task.duration)
    if task.n_steps > MAX_STEPS:
        _fail("duration", f"at most {MAX_STEPS} control steps of dt = {task.dt:g} s", task.duration)
    if task.feedforward not in FEEDFORWARDS:
        _fail("feedforward", f"one of {FEEDFORWARDS}", task.feedforward)
    if task.integrator not in INTEGRATORS:
        _fail("integrator", f"one of {tuple(INTEGRATORS)}", task.integrator)
    if not isinstance(task.ik_iters, int) or isinstance(task.ik_iters, bool) or task.ik_iters < 1:
        _fail("ik_iters", "an integer >= 1", task.ik_iters)
    if not isinstance(task.robot, Robot):
        _fail("robot", "a Robot (e.g. puma560())", type(task.robot).__name__)
    if task.plant is not None and (not isinstance(task.plant, Robot) or task.plant.n != task.robot.n):
        _fail(
            "plant", f"None or a Robot with {task.robot.n} joints like Task.robot", type(task.plant).__name__
        )
    for name, cls in _SUBCONFIGS.items():
        sub = getattr(task, name)
        if (name == "wall" and not isinstance(sub, Wall)) or (sub is not None and not isinstance(sub, cls)):
            _fail(name, f"{'a' if name == 'wall' else 'None or a'} {cls.__name__}", type(sub).__name__)
        if traced and sub is not None:
            sub._check(traced)
    numbers = {
        "ramp_slope": (0.0, True, "a finite number > 0 (m/s)"),
        "x_goal": (None, False, "a finite number (m along the wall normal)"),
        "f_desired": (0.0, True, "a finite number > 0 (N)"),
        "ref_time_constant": (0.0, True, "a finite number > 0 (s)"),
        "ik_damping": (0.0, False, "a finite number >= 0"),
        "ik_gain": (0.0, True, "a finite number > 0"),
        "posture_gain": (0.0, False, "a finite number >= 0"),
    }
    for name, (low, strict, allowed) in numbers.items():
        _check_number(name, getattr(task, name), low, strict, allowed, traced)
    n = task.robot.n
    for name in ("K1", "K2"):
        _check_vector(
            name, getattr(task, name), (n,), True, f"{n} finite numbers > 0 (one per joint)", traced
        )
    _check_vector("start", task.start, (3,), False, "3 finite numbers (m)", traced)
    if is_concrete(task.start) and not _reachable(task.robot, np.asarray(task.start)):
        _fail("start", f"a point inside the arm's reach ({_reach_text(task.robot)})", tuple(task.start))
    _check_start_ik(task)
    _check_geometry(task, traced)
    _check_sliding(task, traced)


# A path's points (Line.end, the waypoints, points along an arc) may lie this far off the surface
# (they are projected onto it); farther means they were meant for another surface.
PATH_TOLERANCE = 1e-3  # m
SETTLE = 0.5  # s: the default settle time between the approach and the path
ORIENTATIONS = ("held", "normal")


def _check_sliding(task: Task, traced: bool) -> None:
    """Checks the surface, friction and path fields: types, numbers, a start outside the part,
    and path points on the surface (within ``PATH_TOLERANCE``) and within the arm's reach."""
    from jaxforce.paths import Path
    from jaxforce.surfaces import Friction, Surface

    if task.surface is not None and not isinstance(task.surface, Surface):
        _fail(
            "surface",
            "None or a jaxforce Plane, Sphere, Cylinder or SignedDistance",
            type(task.surface).__name__,
        )
    if task.friction is not None and not isinstance(task.friction, Friction):
        _fail("friction", "None or a jaxforce Friction(mu, v_s, viscous)", type(task.friction).__name__)
    if task.friction is not None and traced:
        task.friction._check(traced)
    if task.path is not None and not isinstance(task.path, Path):
        _fail("path", "None or a jaxforce Line, Arc or Waypoints", type(task.path).__name__)
    if task.orientation not in ORIENTATIONS:
        _fail("orientation", f"one of {ORIENTATIONS}", task.orientation)
    _check_number("settle", task.settle, 0.0, False, "None or a finite number >= 0 (s)", traced)
    _check_number("force_limit", task.force_limit, 0.0, True, "None or a finite number > 0 (N)", traced)
    if task.surface is not None and task.x_wall_after is not None:
        _fail(
            "x_wall_after",
            "None on a curved surface (a Switch moves the plane; k_env_after changes the material)",
            task.x_wall_after,
        )
    if task.path is None or not all(
        is_concrete(x) for x in jax.tree.leaves((task.path, task.geometry, task.start))
    ):
        return
    surface = task.geometry
    start = np.asarray(task.start, dtype=float)
    c0 = np.asarray(start, dtype=float) + (
        float(task.x_wall) - float(np.asarray(task.wall.normal) @ start)
    ) * np.asarray(task.wall.normal, dtype=float)
    pts = task.path.sample(c0)
    length = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
    if not length > 1e-6:
        _fail(
            "path", "a path of length > 1 µm from c0, the surface point below the start", tuple(c0.tolist())
        )
    given = _given_points(task.path, pts)
    off = [abs(_sd(surface, p)) for p in given]
    worst = int(np.argmax(off))
    if not off[worst] <= PATH_TOLERANCE:
        _fail(
            "path",
            f"points on Task.surface (within {PATH_TOLERANCE:g} m; they are projected onto it): "
            f"the point ({', '.join(f'{c:.4g}' for c in given[worst])}) is {off[worst]:.3g} m off it",
            type(task.path).__name__,
        )
    projected = [p - _sd(surface, p) * _grad_sd(surface, p) for p in pts]
    for p in projected:
        if not _reachable(task.robot, p):
            _fail(
                "path",
                f"a path within the arm's reach ({_reach_text(task.robot)}): its point "
                f"({', '.join(f'{c:.3g}' for c in p)}) is out of reach",
                type(task.path).__name__,
            )
    end = projected[-1]
    miss = start_miss(task.robot, end)
    if not miss <= START_TOLERANCE:
        _fail(
            "path",
            f"a path whose end the arm reaches with its nominal tool orientation (IK from q_nominal "
            f"ends {miss:.3g} m from ({', '.join(f'{c:.4g}' for c in end)}))",
            type(task.path).__name__,
        )


def _given_points(path: Any, pts: np.ndarray) -> list:
    """Returns the points a path's user gave, which must lie on the surface: a line's end, the
    waypoints, the samples of an arc (whole circle arcs are in the surface or not at all)."""
    from jaxforce.paths import Line, Waypoints

    if isinstance(path, Line):
        return [np.asarray(path.end, dtype=float)]
    if isinstance(path, Waypoints):
        return list(np.asarray(path.points, dtype=float))
    return list(pts)


def _sd(surface: Any, p: np.ndarray) -> float:
    return float(surface._contact(tuple(_point_args(surface, p)))[0])


def _grad_sd(surface: Any, p: np.ndarray) -> np.ndarray:
    return -np.asarray([float(c) for c in surface._contact(tuple(_point_args(surface, p)))[1]])


def _point_args(surface: Any, p: np.ndarray) -> list:
    from jaxforce.surfaces import SignedDistance

    if isinstance(surface, SignedDistance):
        return [jnp.asarray(float(c)) for c in p]
    return [float(c) for c in p]


def _check_start_ik(task: Task) -> None:
    """Refuses a start point the start IK does not reach within ``START_TOLERANCE`` (concrete only)."""
    # A property of the point: the loop's start IK at the default damping and posture gain (a
    # large ik_damping slows the IK down, which is the user's choice, not an unreachable point).
    if not is_concrete(task.start) or task.robot is None:
        return
    miss = start_miss(task.robot, task.start)
    if not miss <= START_TOLERANCE:  # NaN too
        start = ", ".join(f"{float(c):g}" for c in np.asarray(task.start, dtype=float))
        _fail(
            "start",
            f"a point the arm reaches with its nominal tool orientation (the start IK from "
            f"q_nominal ends {miss:.3g} m from ({start}), more than {START_TOLERANCE:g} m; "
            f"{_reach_text(task.robot)})",
            tuple(float(c) for c in np.asarray(task.start, dtype=float)),
        )


def _check_geometry(task: Task, traced: bool) -> None:
    """Checks x_goal, and that every wall position is near enough to the start to be pressed on."""
    normal, start = _values(task.wall.normal), _values(task.start)
    concrete = is_concrete(normal) and is_concrete(start)
    if not (concrete or traced):
        return
    xp = np if concrete else jnp
    x_start = xp.sum(xp.asarray(normal) * xp.asarray(start))
    x_text = f"{float(x_start):g}" if is_concrete(x_start) else "n·start"
    require(
        _values(task.x_wall) >= x_start,
        f"Task.x_wall must be >= the start point's x along the wall normal = {x_text} (wall_normal "
        "points into the wall, the way the tool presses: for a wall whose outward normal is m, "
        "give wall_normal = -m)",
        task.x_wall,
        traced,
    )
    require(
        _values(task.x_goal) >= x_start,
        f"Task.x_goal must be >= the start point's x along the wall normal = {x_text} "
        "(the ramp moves towards the wall)",
        task.x_goal,
        traced,
    )
    for name, x_wall in (("x_wall", task.x_wall), ("x_wall_after", task.x_wall_after)):
        if x_wall is None:
            continue
        gap = _values(x_wall) - x_start
        require(
            _xp(gap).abs(gap) < WORKSPACE_RADIUS,
            f"Task.{name} must be within {WORKSPACE_RADIUS} m of the start point along the wall normal "
            f"(x = {x_text} m): a run fails once the tool is {WORKSPACE_RADIUS} m from the wall",
            x_wall,
            traced,
        )
        if is_concrete(gap) and is_concrete(start):
            contact = np.asarray(start) + float(gap) * np.asarray(normal)
            if not _reachable(task.robot, contact):
                _fail(
                    name,
                    f"a wall the arm can reach ({_reach_text(task.robot)}): its point nearest the "
                    f"start, ({', '.join(f'{c:.3g}' for c in contact)}), is out of reach",
                    x_wall,
                )


def check_dtype(task: Task, dtype: Any) -> None:
    """Raises ValueError naming the field when a number of ``task`` that is finite (or nonzero) in
    float64 overflows (or underflows to 0) in ``dtype``, the dtype the loop will run in, or when
    the horizon has more steps than ``dtype`` counts exactly. Traced leaves are skipped."""
    if not isinstance(task, Task):
        raise TypeError(f"task must be a jaxforce.Task, got {type(task).__name__}")
    dtype = np.dtype(dtype)
    if dtype == np.float32 and task.n_steps > MAX_STEPS_FLOAT32:
        _fail(
            "duration",
            f"at most {MAX_STEPS_FLOAT32} control steps in float32 (its step counter is exact up to "
            "there; run in float64 with jax_enable_x64 for longer)",
            task.duration,
        )
    for name, value in _named_numbers(task):
        for leaf in jax.tree.leaves(value):
            if not is_concrete(leaf) or not jnp.issubdtype(jnp.result_type(leaf), jnp.floating):
                continue
            raw = np.asarray(leaf, dtype=np.float64)
            with np.errstate(over="ignore", under="ignore"):
                cast = raw.astype(dtype)
            if np.any(np.isfinite(raw) & ~np.isfinite(cast)):
                raise ValueError(f"{overflow_message(f'Task.{name}', dtype)}, got {_shown(raw)}")
            if np.any((raw != 0) & (cast == 0)):
                raise ValueError(
                    f"Task.{name} must not round to 0 in the run's dtype {dtype.name} "
                    f"(|x| >= {np.finfo(dtype).tiny:.3g}), got {_shown(raw)}"
                )


def _shown(raw: np.ndarray) -> Any:
    return raw.item() if raw.shape == () else raw.tolist()


_FLAT_NAMES = {v: k for k, v in FLAT.items()}


def _named_numbers(task: Task):
    """Yields (name, value) for every field of ``task`` that the loop casts to its dtype (flat names
    for sub-config fields; ``robot``/``plant`` with all their tables)."""
    yield "dt", task.dt
    for f in dataclasses.fields(Task):
        if f.metadata.get("static") and f.name != "robot":
            continue
        value = getattr(task, f.name)
        if f.name in _SUBCONFIGS:
            if value is not None:
                for sf in dataclasses.fields(type(value)):
                    if not sf.metadata.get("static"):
                        name = _FLAT_NAMES.get((f.name, sf.name), f"{f.name}.{sf.name}")
                        yield name, getattr(value, sf.name)
        elif value is not None:
            yield f.name, value


# The start IK (``loop.start_pose``) must end this close to the start point: else the point is
# out of the arm's reach (or of the nominal orientation's). Measured (``start_miss``, float64):
# at most 2.7e-7 m at the presets' default start points and points 5–14 cm from them (the loop's
# own start pose in float32: 1.2e-7 m); 0.21 m and more at out-of-reach points (the UR5 at
# (1, 0, 0.1), the Panda at (0.95, 0, 0.3)). One millimetre separates the two by far.
START_TOLERANCE = 1e-3  # m


def start_miss(robot: Robot, start: Any, ik_damping: Any = 1e-3, posture_gain: Any = 0.1) -> float:
    """Returns how far (m) the tool ends from ``start`` after the loop's start IK
    (``loop.start_pose``: ``START_IK_ITERS`` damped least-squares steps from ``robot.q_nominal``
    towards ``start`` with fk(q_nominal)'s orientation), computed in NumPy float64 (a few
    milliseconds, cached; ``tests/test_task.py`` checks it against the loop's JAX start pose)."""
    key = tuple(float(c) for c in np.asarray(start, dtype=float)), float(ik_damping), float(posture_gain)
    return _start_miss(robot, *key)


@functools.lru_cache(maxsize=1024)
def _start_miss(robot: Robot, start: tuple, damping: float, posture_gain: float) -> float:
    from jaxforce.loop import START_IK_ITERS

    q_nominal = np.asarray(robot.q_nominal, dtype=float)
    R_target = _tool_and_jacobian(robot, q_nominal)[0][:3, :3]
    p_target, q = np.asarray(start), q_nominal.copy()
    posture = robot.n > 6 and posture_gain != 0
    with np.errstate(all="ignore"):  # a diverging IK gives inf/NaN: a miss
        for _ in range(START_IK_ITERS):
            T, J = _tool_and_jacobian(robot, q)
            R = T[:3, :3]
            e = np.concatenate([p_target - T[:3, 3], 0.5 * np.cross(R.T, R_target.T).sum(axis=0)])
            v = posture_gain * (q_nominal - q) if posture else np.zeros(robot.n)
            y = np.linalg.solve(J @ J.T + damping**2 * np.eye(6), e - J @ v)
            q = q + v + J.T @ y
        miss = float(np.linalg.norm(_tool_and_jacobian(robot, q)[0][:3, 3] - p_target))
    return miss if math.isfinite(miss) else math.inf


def _tool_and_jacobian(robot: Robot, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Returns the (4, 4) tool pose and the (6, n) geometric Jacobian [v; ω] at q in float64
    NumPy: the loop's own kinematics on Python floats (no JAX dispatch, no compile)."""
    frames = link_frames(robot, [float(x) for x in q])
    R, p = tool_frame(robot, frames)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = np.array(R, dtype=float), np.array(p, dtype=float)
    return T, np.array(jacobian_from_frames(robot, frames), dtype=float)


def _reach_text(robot: Robot) -> str:
    if robot.name == "Puma560":
        return "PUMA 560: about 0.15–0.86 m from the shoulder"
    return f"{robot.name}: within {_reach_radius(robot):.2f} m of the base"


def _reach_radius(robot: Robot) -> float:
    """Returns an upper bound of the distance of the tool from the first joint's origin (m): the
    placements of the joints after it, their prismatic travel and the tool's offset."""
    placement = np.asarray(robot.placement, dtype=float)
    tool = np.asarray(robot.tool, dtype=float)
    travel = sum(
        float(np.max(np.abs(robot.qlim[i]))) for i, kind in enumerate(robot.joints) if kind == "prismatic"
    )
    links = float(np.sum(np.linalg.norm(placement[1:, :3, 3], axis=1)))
    return links + travel + float(np.linalg.norm(tool[:3, 3]))


def _reachable(robot: Robot, p: np.ndarray) -> bool:
    """Returns whether the tool can reach p: the PUMA's exact wrist-centre annulus, else a reach sphere."""
    with np.errstate(over="ignore", invalid="ignore"):  # a huge p is simply out of reach
        return _reachable_point(robot, p)


def _reachable_point(robot: Robot, p: np.ndarray) -> bool:
    base = np.asarray(robot.base, dtype=float)
    local = base[:3, :3].T @ (p - base[:3, 3])
    placement = np.asarray(robot.placement, dtype=float)
    if robot.name == "Puma560":
        # standard DH rows in the placements: joint i + 1's holds (a_i, 0, d_i)
        a2, a3 = float(placement[2, 0, 3]), float(placement[3, 0, 3])
        d3, d4 = float(placement[3, 2, 3]), float(placement[4, 2, 3])
        x, y, z = local
        r2 = x * x + y * y - d3 * d3
        if r2 < 0:
            return False
        rho = math.sqrt(r2 + z * z)
        forearm = math.hypot(a3, d4)
        return abs(a2 - forearm) + 1e-9 < rho < a2 + forearm - 1e-9
    local = local - placement[0, :3, 3]
    return bool(np.linalg.norm(local) < _reach_radius(robot))


def failure_hint(task: Task) -> str:
    """Returns a sentence on why every run of ``task`` may fail (ISE = +inf), for messages."""
    box = f"the {WORKSPACE_RADIUS} m failure box around the wall and the start line (docs/model.md)"
    values = (task.wall.normal, task.start, task.x_wall, task.k_env, task.f_desired)
    if all(is_concrete(v) for v in values):
        normal, start = np.asarray(task.wall.normal, float), np.asarray(task.start, float)
        x_start, k_env, f_d = float(normal @ start), float(task.k_env), float(task.f_desired)
        depth = f_d / k_env if k_env > 0 else math.inf
        rest = float(task.x_wall) + depth  # where the tool must go to press with f_d
        if rest - x_start >= WORKSPACE_RADIUS:
            return (
                f"The wall may be too soft: to push back f_d = {f_d:g} N at k_env = {k_env:g} N/m the "
                f"tool must go {depth:.3g} m into it, {rest - x_start:.3g} m from the start, beyond {box}."
            )
        if not _reachable(task.robot, start + (rest - x_start) * normal):
            return (
                f"The point where the tool presses with f_d = {f_d:g} N ({depth:.3g} m into the wall) "
                f"is beyond the arm's reach ({_reach_text(task.robot)})."
            )
    return (
        f"Every run blew up or left {box}: the wall may be too stiff for the gains in the bounds "
        "at this step size (try a smaller dt or other bounds)."
    )
