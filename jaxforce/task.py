"""The force-control task: an immutable, validated configuration with the paper's numbers.

``Task`` is a pytree: numeric fields are leaves (changing k_env, x_wall, f_desired ... does not
recompile, and they can be vmapped), while fields that set shapes or code paths (dt, duration,
feedforward, integrator, ik_iters) are static. Defaults are the paper's case (section III) read
as in DESIGN.md §2.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Optional

import jax
import numpy as np

from jaxforce._checks import is_concrete
from jaxforce.adapt import GainSchedule
from jaxforce.control import FEEDFORWARDS
from jaxforce.robot import Robot, puma560

INTEGRATORS = ("euler", "rk4")
STATIC_FIELDS = ("dt", "duration", "feedforward", "integrator", "ik_iters", "sensor_delay")


@dataclasses.dataclass(frozen=True, eq=False)
class Task:
    """Every number of the paper's experiment (SI units); see DESIGN.md §2.

    Attributes:
      dt: control and integration step (s). duration: horizon T (s).
      k_env, b_env: wall stiffness (N/m) and damping (N s/m, only in contact). x_wall: wall plane x (m).
      start: tool start point (m, base frame); the orientation is that of fk(qn).
      ramp_slope: approach speed of the x reference (m/s). x_goal: where the ramp saturates (m).
      f_desired: desired contact force f_d (N). ref_time_constant: c of Gr(s) = 1/(c s + 1) (s).
      K1, K2: joint position / velocity gains of eq. (13)–(15).
      feedforward: "velocity" (default), "full" or "none" (see ``control.joint_acceleration_ref``).
      ik_iters, ik_damping, ik_gain: damped least-squares IK per control step (eq. 5–8).
      integrator: "euler" (semi-implicit, default) or "rk4".
      robot: the controller's model. plant: the simulated arm (None = same as ``robot``).

    Beyond the paper (all off by default):
      switch_time, k_env_after, x_wall_after: at t >= switch_time the wall becomes
        (k_env_after, x_wall_after) (None = unchanged) — a soft-to-hard material change.
      force_noise_std, noise_key: Gaussian force-sensor noise (N) drawn from ``noise_key``
        (a ``jax.random.key``, required when the noise is on); the same draw for every particle.
      sensor_delay: force-sensor delay in control steps (static).
      schedule: an ``adapt.GainSchedule``; when set, an RLS estimate of k_env (forgetting
        ``rls_forgetting``) switches the impedance gains to the schedule's nearest entry whenever
        it drifts by more than the factor ``retune_ratio`` from the stiffness of the current gains.
    The controller sees the measured force (noisy, delayed); the ISE and the plant use the true one.
    """

    dt: float = 1e-3
    duration: float = 2.0
    k_env: Any = 500.0
    b_env: Any = 0.0
    x_wall: Any = 0.6
    start: Any = (0.5, -0.1501, 0.0)
    ramp_slope: Any = 0.8
    x_goal: Any = 0.6
    f_desired: Any = 30.0
    ref_time_constant: Any = 0.2
    K1: Any = (1000.0, 100.0, 100.0, 10.0, 10.0, 10.0)
    K2: Any = (50.0, 20.0, 20.0, 1.0, 1.0, 1.0)
    feedforward: str = "velocity"
    ik_iters: int = 1
    ik_damping: Any = 1e-3
    ik_gain: Any = 1.0
    integrator: str = "euler"
    robot: Robot = dataclasses.field(default_factory=puma560)
    plant: Optional[Robot] = None
    switch_time: Any = float("inf")
    k_env_after: Any = None
    x_wall_after: Any = None
    force_noise_std: Any = 0.0
    noise_key: Any = None
    sensor_delay: int = 0
    schedule: Any = None
    rls_forgetting: Any = 0.95  # memory ~20 steps: 0.995 took > 0.9 s to follow 500 -> 2000 N/m
    retune_ratio: Any = 1.1

    def __post_init__(self) -> None:
        for name in ("start", "K1", "K2"):
            value = getattr(self, name)
            if is_concrete(value):
                object.__setattr__(self, name, np.asarray(value, dtype=float))
        _validate(self)

    @property
    def n_steps(self) -> int:
        """Number of control steps, round(duration / dt)."""
        return int(round(self.duration / self.dt))

    def replace(self, **changes: Any) -> "Task":
        """Returns a copy with ``changes`` applied (validated; traced values are allowed)."""
        return dataclasses.replace(self, **changes)


def _fail(name: str, allowed: str, value: Any) -> None:
    raise ValueError(f"Task.{name} must be {allowed}, got {value!r}")


def _validate(task: Task) -> None:
    for name in ("dt", "duration"):
        v = getattr(task, name)
        if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            _fail(name, "a finite number > 0 (s)", v)
    if task.n_steps < 1:
        _fail("duration", f">= dt = {task.dt}", task.duration)
    if task.feedforward not in FEEDFORWARDS:
        _fail("feedforward", f"one of {FEEDFORWARDS}", task.feedforward)
    if task.integrator not in INTEGRATORS:
        _fail("integrator", f"one of {INTEGRATORS}", task.integrator)
    if not isinstance(task.ik_iters, int) or isinstance(task.ik_iters, bool) or task.ik_iters < 1:
        _fail("ik_iters", "an integer >= 1", task.ik_iters)
    if not isinstance(task.robot, Robot):
        _fail("robot", "a Robot (e.g. puma560())", type(task.robot).__name__)
    if task.plant is not None and not isinstance(task.plant, Robot):
        _fail("plant", "None or a Robot", type(task.plant).__name__)
    if not isinstance(task.sensor_delay, int) or isinstance(task.sensor_delay, bool) or not 0 <= task.sensor_delay <= 100:
        _fail("sensor_delay", "an integer number of steps in [0, 100]", task.sensor_delay)
    ranges = {
        "k_env": (0.0, False, "a finite number >= 0 (N/m)"),
        "b_env": (0.0, False, "a finite number >= 0 (N s/m)"),
        "x_wall": (None, None, "a finite number (m)"),
        "ramp_slope": (0.0, True, "a finite number > 0 (m/s)"),
        "x_goal": (None, None, "a finite number (m)"),
        "f_desired": (0.0, False, "a finite number >= 0 (N)"),
        "ref_time_constant": (0.0, True, "a finite number > 0 (s)"),
        "ik_damping": (0.0, False, "a finite number >= 0"),
        "ik_gain": (0.0, True, "a finite number > 0"),
        "force_noise_std": (0.0, False, "a finite number >= 0 (N)"),
        "k_env_after": (0.0, False, "None or a finite number >= 0 (N/m)"),
        "x_wall_after": (None, None, "None or a finite number (m)"),
        "retune_ratio": (1.0, False, "a finite number >= 1"),
    }
    for name, (low, strict, allowed) in ranges.items():
        v = getattr(task, name)
        if v is None and name.endswith("_after"):
            continue
        if not is_concrete(v):
            continue
        arr = np.asarray(v, dtype=float)
        if arr.shape != () or not np.isfinite(arr):
            _fail(name, allowed, v)
        if low is not None and (arr <= low if strict else arr < low):
            _fail(name, allowed, v)
    st = task.switch_time
    if is_concrete(st) and (np.shape(st) != () or np.isnan(st) or st < 0):
        _fail("switch_time", "a number >= 0 (s) or inf (no switch)", st)
    lam = task.rls_forgetting
    if is_concrete(lam) and (np.shape(lam) != () or not 0 < float(lam) <= 1):
        _fail("rls_forgetting", "a number in (0, 1]", lam)
    if is_concrete(task.force_noise_std) and task.noise_key is None and float(task.force_noise_std) > 0:
        _fail("noise_key", "a jax.random.key when force_noise_std > 0", None)
    if task.schedule is not None:
        if not isinstance(task.schedule, GainSchedule):
            _fail("schedule", "None or an adapt.GainSchedule", type(task.schedule).__name__)
    for name in ("K1", "K2"):
        v = getattr(task, name)
        if is_concrete(v) and (np.shape(v) != (6,) or not np.all(np.isfinite(v)) or np.any(np.asarray(v) <= 0)):
            _fail(name, "6 finite numbers > 0", v)
    if is_concrete(task.start):
        if np.shape(task.start) != (3,) or not np.all(np.isfinite(task.start)):
            _fail("start", "3 finite numbers (m)", task.start)
        if not _reachable(task.robot, np.asarray(task.start)):
            _fail("start", "a point inside the arm's reach (PUMA 560: about 0.15–0.86 m from the shoulder)",
                  tuple(task.start))
    if all(is_concrete(getattr(task, n)) for n in ("x_goal", "start")) and float(task.x_goal) < float(task.start[0]):
        _fail("x_goal", f">= start x = {float(task.start[0])} (the ramp moves towards +x)", task.x_goal)


def _reachable(robot: Robot, p: np.ndarray) -> bool:
    """Returns whether the wrist centre can reach p (PUMA geometry: shoulder offset d3, arm a2, forearm)."""
    a2, a3, d3, d4 = (float(np.asarray(robot.a)[1]), float(np.asarray(robot.a)[2]),
                      float(np.asarray(robot.d)[2]), float(np.asarray(robot.d)[3]))
    x, y, z = p[0], p[1], p[2] - float(np.asarray(robot.base)[2, 3])
    r2 = x * x + y * y - d3 * d3
    if r2 < 0:
        return False
    rho = math.sqrt(r2 + z * z)
    forearm = math.hypot(a3, d4)
    return abs(a2 - forearm) + 1e-9 < rho < a2 + forearm - 1e-9


def _flatten(task: Task):
    names = [f.name for f in dataclasses.fields(Task) if f.name not in STATIC_FIELDS]
    return [getattr(task, n) for n in names], (tuple(names), tuple(getattr(task, n) for n in STATIC_FIELDS))


def _unflatten(aux, children) -> Task:
    names, static = aux
    task = object.__new__(Task)  # no validation: leaves may be tracers or placeholders
    for n, v in zip(names, children):
        object.__setattr__(task, n, v)
    for n, v in zip(STATIC_FIELDS, static):
        object.__setattr__(task, n, v)
    return task


jax.tree_util.register_pytree_node(Task, _flatten, _unflatten)
