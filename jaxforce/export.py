"""Tuned values written as the parameter files real force controllers read (YAML, via PyYAML).

Formats (``FORMATS``):

- ``"ros2-admittance"``: ros2_control's ``admittance_controller`` (ros2_controllers,
  ``admittance_controller/src/admittance_controller_parameters.yaml``): ``admittance.mass``,
  ``admittance.damping_ratio`` (ζ = D / (2 √(M S)), the controller computes D back from it),
  ``admittance.stiffness`` and ``admittance.selected_axes`` (x, y, z, rx, ry, rz of the control
  frame), ``admittance.joint_damping`` (0: the filter alone), ``ft_sensor.filter_coefficient``
  (its exponential smoothing y = α u + (1 − α) y⁻), and ``controller_manager``'s
  ``update_rate`` (Hz), which fixes what one step of either filter is.
- ``"franka-impedance"``: the ``compliance_param`` dynamic-reconfigure parameters of franka_ros's
  ``cartesian_impedance_example_controller`` (``translational_stiffness``,
  ``rotational_stiffness``, ``nullspace_stiffness``), for ``dynparam load``.
- ``"franka-force"``: the ``desired_mass_param`` parameters of franka_ros's
  ``force_example_controller`` (``desired_mass``, ``k_p``, ``k_i``), for ``dynparam load``.

jaxforce's controller is one axis by default: the impedance filter m ẍ + b ẋ + k x = f_r − f
acts along the wall normal n, and every other direction holds its start pose; with a
``Task.admittance`` it is six axes of the task frame, written as such. ``docs/export.md`` says
which numbers map one to one, which do not, and the units. A value a controller's own parameter
bounds refuse raises ValueError naming the parameter and its range.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from jaxforce.task import AXES as TASK_AXES
from jaxforce.task import NORMAL_AXIS, Task

FORMATS = ("ros2-admittance", "franka-impedance", "franka-force")
AXES = TASK_AXES  # admittance_controller's order x, y, z, rx, ry, rz (the task frame's too)
GRAVITY = 9.81  # m/s², as force_example_controller renders desired_mass (desired_mass · −9.81 N along z)

# Parameter bounds of the controllers' own definitions (validation / dynamic-reconfigure ranges).
ROS2_MASS = (1e-4, 1e6)  # admittance.mass element_bounds, kg (kg m² on rotations)
ROS2_STIFFNESS = (0.0, 1e8)  # admittance.stiffness element_bounds, N/m (N m/rad)
FRANKA_TRANSLATIONAL = (0.0, 400.0)  # compliance_param.cfg, N/m
FRANKA_ROTATIONAL = (0.0, 30.0)  # N m/rad
FRANKA_NULLSPACE = (0.0, 100.0)
FRANKA_DESIRED_MASS = (0.0, 2.0)  # desired_mass_param.cfg, kg
FRANKA_GAIN = (0.0, 2.0)  # k_p, k_i
# franka_ros's defaults for what jaxforce does not tune (compliance_param.cfg)
FRANKA_ROTATIONAL_DEFAULT = 10.0
FRANKA_NULLSPACE_DEFAULT = 0.5


def export(
    params: Any,
    task: Task,
    format: str,
    path: str | Path | None = None,
    *,
    axis: str | None = None,
    controller: str | None = None,
    gains: Mapping[str, float] | None = None,
) -> dict:
    """Returns the parameter tree of ``format`` for impedance ``params`` (m, b, k) on ``task``, and
    writes it as YAML to ``path`` when given.

    ``params``: the (3,) (m, b, k) (kg, N s/m, N/m), a {"m", "b", "k"} mapping, a ``TuneResult``
    or a ``SpaceResult`` whose space searches m, b and k (for Task leaves in the space, pass the
    task it resolves: ``params, task = space.resolve(result.values, task)``).
    ``axis``: the control-frame axis the filter acts on ("x", "y" or "z"); by default the base
    axis the wall normal lies along (ValueError for an oblique normal: give the axis of a control
    frame aligned with it). ``controller``: the node name (default: the controller's own).
    ``gains``: for ``"franka-force"``, its force PI gains {"k_p": ..., "k_i": ...} (default: the
    task's ``force_pi``). With ``Task.admittance``, ``"ros2-admittance"`` writes its six axes
    (the normal z with ``params``) in the task frame as the control frame.
    """
    if format not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {format!r}")
    m, b, k = _impedance(params)
    header = _header(format, m, b, k, task)
    if format == "ros2-admittance" and task.admittance is not None:
        if axis is not None:
            raise ValueError(
                "axis: with Task.admittance the control frame is the task frame (x = t1, y = t2, "
                f"z = n), the normal is its z; give no axis, got {axis!r}"
            )
        tree = ros2_admittance_6d(m, b, k, task, controller=controller or "admittance_controller")
        header += (
            f"# control frame: the task frame (x: direction of travel, y = z × x, z: the contact "
            f"normal into the part); wrench reference: {float(task.f_desired):.9g} N along its z "
            "(~/wrench_reference), through that filter\n"
        )
    elif format == "ros2-admittance":
        tree = ros2_admittance(m, b, k, task, axis=axis, controller=controller or "admittance_controller")
        i = normal_axis(task, axis)
        sign = float(np.sign(np.asarray(task.wall.normal, dtype=float)[i])) if axis is None else 1.0
        header += (
            f"# wrench reference: {sign * float(task.f_desired):.9g} N along the control frame's "
            f"{AXES[i]} (~/wrench_reference, given in the sensor's frame), through that filter\n"
        )
    elif format == "franka-impedance":
        tree = franka_impedance(k)
        name = controller or "cartesian_impedance_example_controller"
        node = f"/{name}/dynamic_reconfigure_compliance_param_node"
    else:
        tree = franka_force(task, gains)
        node = "/dynamic_reconfigure_desired_mass_param_node"  # force_example_controller's, not namespaced
    if format != "ros2-admittance" and path is not None:
        header += f"# load with: rosrun dynamic_reconfigure dynparam load {node} {Path(path).name}\n"
    if path is not None:
        write(tree, path, header=header)
    return tree


def _impedance(params: Any) -> tuple[float, float, float]:
    named = params if isinstance(params, Mapping) else getattr(params, "values", None)
    if isinstance(named, Mapping):
        names = named
        missing = [n for n in ("m", "b", "k") if n not in names]
        if missing:
            raise ValueError(
                f"params: the result's space does not search {missing}: pass the (m, b, k) of "
                "space.resolve(result.values, task) and its task"
            )
        params = [names["m"], names["b"], names["k"]]
    elif hasattr(params, "params"):
        params = params.params
    x = np.asarray(params, dtype=float)
    if x.shape != (3,) or not np.all(np.isfinite(x)):
        raise ValueError(f"params must be 3 finite numbers (m, b, k), got {x.tolist()}")
    m, b, k = (float(v) for v in x)
    if not (m > 0 and b >= 0 and k >= 0):
        raise ValueError(f"params must have m > 0, b >= 0, k >= 0, got (m, b, k) = ({m:g}, {b:g}, {k:g})")
    return m, b, k


def normal_axis(task: Task, axis: str | None = None) -> int:
    """Returns the index (0, 1, 2 for x, y, z) of the control-frame axis the filter acts on."""
    if axis is not None:
        if axis not in AXES[:3]:
            raise ValueError(f"axis must be one of {AXES[:3]} (the filter is translational), got {axis!r}")
        return AXES.index(axis)
    n = np.asarray(task.wall.normal, dtype=float)
    i = int(np.argmax(np.abs(n)))
    if not math.isclose(abs(n[i]), 1.0, abs_tol=1e-9):
        raise ValueError(
            f"the wall normal {n.tolist()} is not a base axis: give axis= (the axis of a control "
            "frame aligned with the normal)"
        )
    return i


def damping_ratio(m: float, b: float, k: float) -> float:
    """Returns ζ = b / (2 √(m k)), admittance_controller's damping_ratio (k > 0)."""
    if not k > 0:
        raise ValueError(
            "admittance.damping_ratio: ros2's admittance_controller computes the damping as "
            f"D = 2 ζ √(M S), which is 0 at stiffness S = 0: b = {b:g} N s/m cannot be carried"
        )
    return b / (2.0 * math.sqrt(m * k))


def euler_spectral_radius(m: float, b: float, k: float, dt: float) -> float:
    """Returns the spectral radius of one semi-implicit Euler step of m ẍ + b ẋ + k x = 0
    (v⁺ = v − dt (k x + b v) / m, x⁺ = x + dt v⁺), as admittance_controller integrates: < 1 is
    stable. jaxforce's own filter is the exact ZOH discretisation, stable for every (m, b, k) > 0."""
    a = np.array([[1.0 - dt * dt * k / m, dt * (1.0 - dt * b / m)], [-dt * k / m, 1.0 - dt * b / m]])
    return float(np.max(np.abs(np.linalg.eigvals(a))))


def ros2_admittance(
    m: float,
    b: float,
    k: float,
    task: Task,
    *,
    axis: str | None = None,
    controller: str = "admittance_controller",
) -> dict:
    """Returns the ros2_control parameter tree of ``admittance_controller`` for the one-axis filter.

    The selected axis gets (m, ζ, k); the five others are not selected (their force is zeroed,
    so from rest they stay at the reference) and get the same numbers, so that every element is
    inside the controller's bounds and turning an axis on gives the same filter.
    """
    i = normal_axis(task, axis)
    _within("admittance.mass", m, ROS2_MASS, "kg")
    _within("admittance.stiffness", k, ROS2_STIFFNESS, "N/m")
    zeta = damping_ratio(m, b, k)
    _check_euler(m, b, k, task.dt, "")
    return _ros2_tree(controller, [j == i for j in range(6)], [m] * 6, [zeta] * 6, [k] * 6, task)


def ros2_admittance_6d(
    m: float, b: float, k: float, task: Task, *, controller: str = "admittance_controller"
) -> dict:
    """Returns the ros2_control parameter tree of ``admittance_controller`` for the 6-D admittance
    (``Task.admittance``): each axis's mass, ζ_i = D_i / (2 √(M_i S_i)) and stiffness, the normal
    z with the params (m, b, k), ``selected_axes`` as given. An axis with S_i = 0 carries only
    D_i = 0 (ζ_i = 0): admittance_controller computes D = 2 ζ √(M S)."""
    adm = task.admittance
    assert adm is not None
    mass, damping, stiffness = (
        np.asarray(getattr(adm, f), dtype=float).copy() for f in ("mass", "damping", "stiffness")
    )
    mass[NORMAL_AXIS], damping[NORMAL_AXIS], stiffness[NORMAL_AXIS] = m, b, k
    zetas = []
    for i, name in enumerate(AXES):
        unit = ("kg", "N/m") if i < 3 else ("kg m²", "N m/rad")
        _within(f"admittance.mass[{i}] ({name})", float(mass[i]), ROS2_MASS, unit[0])
        _within(f"admittance.stiffness[{i}] ({name})", float(stiffness[i]), ROS2_STIFFNESS, unit[1])
        if stiffness[i] == 0 and damping[i] == 0:
            zetas.append(0.0)
            continue
        try:
            zetas.append(damping_ratio(float(mass[i]), float(damping[i]), float(stiffness[i])))
        except ValueError as e:
            raise ValueError(f"axis {name} (index {i}): {e}") from None
        if adm.selected_axes[i]:
            _check_euler(float(mass[i]), float(damping[i]), float(stiffness[i]), task.dt, f" on axis {name}")
    return _ros2_tree(
        controller,
        [bool(x) for x in adm.selected_axes],
        [float(x) for x in mass],
        zetas,
        [float(x) for x in stiffness],
        task,
    )


def _check_euler(m: float, b: float, k: float, dt: float, where: str) -> None:
    rate = 1.0 / dt
    rho = euler_spectral_radius(m, b, k, dt)
    if not rho < 1.0:
        raise ValueError(
            f"admittance{where}: ros2's admittance_controller steps the filter by semi-implicit Euler "
            f"at update_rate = {rate:g} Hz, and with (m, b, k) = ({m:g}, {b:g}, {k:g}) that step "
            f"diverges (spectral radius {rho:.4g} >= 1; b·dt/m = {b * dt / m:.3g}): tune with "
            "smaller bounds on b/m"
        )


def _ros2_tree(controller: str, selected: list, mass: list, zeta: list, stiffness: list, task: Task) -> dict:
    rate = 1.0 / task.dt
    if not math.isclose(rate, round(rate), rel_tol=1e-9):
        raise ValueError(
            f"Task.dt = {task.dt:g} s is no whole number of Hz (controller_manager's update_rate "
            "is an integer)"
        )
    pi = task.force_pi
    if pi is not None and not (float(pi.k_p) == 1.0 and float(pi.k_i) == 0.0):
        raise ValueError(
            "Task.force_pi: ros2's admittance_controller has no force PI (its filter reads the "
            f"wrench error alone), got k_p = {float(pi.k_p):g}, k_i = {float(pi.k_i):g}: export a "
            "tune without it (k_p = 1, k_i = 0)"
        )
    alpha = task.filter_coefficient
    alpha = 1.0 if alpha is None else float(alpha)  # no low-pass: α = 1 is y = u
    return {
        controller: {
            "ros__parameters": {
                "admittance": {
                    "selected_axes": selected,
                    "mass": mass,
                    "damping_ratio": zeta,
                    "stiffness": stiffness,
                    # the controller adds −joint_damping · q̇ to its joint accelerations (default
                    # 5 1/s): a damping the tuned filter never had
                    "joint_damping": 0.0,
                },
                "ft_sensor": {"filter_coefficient": alpha},
            }
        },
        "controller_manager": {"ros__parameters": {"update_rate": int(round(rate))}},
    }


def franka_impedance(k: float) -> dict:
    """Returns the compliance parameters of franka_ros's Cartesian impedance example: the tuned
    stiffness as its ``translational_stiffness`` (one number for x, y, z; its damping is fixed
    at 2 √K), franka's defaults for the rotational and null-space stiffness."""
    _within("translational_stiffness", k, FRANKA_TRANSLATIONAL, "N/m")
    return {
        "translational_stiffness": k,
        "rotational_stiffness": FRANKA_ROTATIONAL_DEFAULT,
        "nullspace_stiffness": FRANKA_NULLSPACE_DEFAULT,
    }


def franka_force(task: Task, gains: Mapping[str, float] | None) -> dict:
    """Returns the parameters of franka_ros's force example: ``desired_mass`` = f_d / g (it
    presses with desired_mass · g along −z of the base) and the force PI's ``k_p``, ``k_i``."""
    n = np.asarray(task.wall.normal, dtype=float)
    if not np.allclose(n, (0.0, 0.0, -1.0), atol=1e-9):
        raise ValueError(
            f"Task.wall_normal must be (0, 0, -1) for franka-force (force_example_controller presses "
            f"down along the base's z), got {n.tolist()}"
        )
    if gains is None and task.force_pi is not None:
        gains = {"k_p": float(task.force_pi.k_p), "k_i": float(task.force_pi.k_i)}
    if gains is None or set(gains) != {"k_p", "k_i"}:
        raise ValueError(
            "gains must be {'k_p': ..., 'k_i': ...} for franka-force (or a Task.force_pi to take "
            f"them from), got {None if gains is None else dict(gains)}"
        )
    mass = float(task.f_desired) / GRAVITY
    _within(
        "desired_mass", mass, FRANKA_DESIRED_MASS, f"kg (f_d = {float(task.f_desired):g} N / {GRAVITY} m/s²)"
    )
    for name in ("k_p", "k_i"):
        _within(name, float(gains[name]), FRANKA_GAIN, "")
    return {
        "desired_mass": mass,
        "k_p": float(gains["k_p"]),
        "k_i": float(gains["k_i"]),
    }


def _within(name: str, value: float, bounds: tuple[float, float], unit: str) -> None:
    lo, hi = bounds
    if not lo <= value <= hi:
        raise ValueError(
            f"{name} must be in [{lo:g}, {hi:g}] {unit} (the controller's bounds), got {value:.6g}"
        )


def _header(format: str, m: float, b: float, k: float, task: Task) -> str:
    lines = [
        f"jaxforce export ({format}): impedance m = {m:.9g} kg, b = {b:.9g} N s/m, k = {k:.9g} N/m",
        f"along the wall normal {np.asarray(task.wall.normal, dtype=float).tolist()} (base frame);",
        f"f_d = {float(task.f_desired):.9g} N through 1/({float(task.ref_time_constant):.9g} s · s + 1),",
        f"approach {float(task.ramp_slope):.9g} m/s, dt = {task.dt:g} s. See docs/export.md.",
    ]
    return "".join(f"# {line}\n" for line in lines)


def write(tree: dict, path: str | Path, header: str = "") -> None:
    """Writes ``tree`` as YAML (``yaml.safe_dump``, keys in order, floats as Python's repr, so
    every number reads back exactly) to ``path``, after the comment lines ``header``."""
    yaml = _yaml()
    Path(path).write_text(
        header + yaml.safe_dump(tree, sort_keys=False, default_flow_style=None), encoding="utf-8"
    )


def _yaml() -> Any:
    try:
        import yaml
    except ImportError:
        raise ImportError("jaxforce.export writes YAML with PyYAML: pip install 'jaxforce[export]'") from None
    return yaml
