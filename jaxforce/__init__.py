"""jaxforce: PUMA 560 impedance force control in JAX, tuned by vmapped particle swarm optimisation.

Reproduces "PSO based Adaptive Force Controller for 6 DOF Robot Manipulators" (Thunyajareern,
Seeboonruang, Kaitwanidvilai). Importing the package changes no global JAX configuration.
"""

from jaxforce import integrators, loop, paths, pso, refine, surfaces
from jaxforce.checking import checked, validate
from jaxforce.dynamics import coriolis_torque, forward_dynamics, gravity_torque, mass_matrix, rnea
from jaxforce.export import export
from jaxforce.kinematics import fk, fk_links, ik, jacobian, pose_error
from jaxforce.pareto import ParetoFront, hypervolume, pareto_front
from jaxforce.paths import Arc, Line, Waypoints
from jaxforce.robot import (
    Robot,
    from_dh,
    from_joints,
    from_roboticstoolbox,
    panda,
    puma560,
    ur5,
    with_payload,
)
from jaxforce.simulate import Trajectory, ise, metrics, simulate
from jaxforce.space import Entry, Space
from jaxforce.surfaces import Cylinder, Friction, Plane, SignedDistance, Sphere
from jaxforce.task import Adapter, Admittance, ForcePI, Sensor, Switch, Task, Wall
from jaxforce.tune import SpaceResult, TuneResult, tune, tune_sweep
from jaxforce.urdf import from_urdf

__all__ = [
    "Adapter",
    "Admittance",
    "Arc",
    "Cylinder",
    "Entry",
    "ForcePI",
    "Friction",
    "Line",
    "ParetoFront",
    "Plane",
    "Robot",
    "Sensor",
    "SignedDistance",
    "Space",
    "SpaceResult",
    "Sphere",
    "Switch",
    "Task",
    "Trajectory",
    "TuneResult",
    "Wall",
    "Waypoints",
    "checked",
    "coriolis_torque",
    "export",
    "fk",
    "fk_links",
    "forward_dynamics",
    "from_dh",
    "from_joints",
    "from_roboticstoolbox",
    "from_urdf",
    "gravity_torque",
    "hypervolume",
    "ik",
    "integrators",
    "ise",
    "jacobian",
    "loop",
    "mass_matrix",
    "metrics",
    "panda",
    "pareto_front",
    "paths",
    "pose_error",
    "pso",
    "puma560",
    "refine",
    "rnea",
    "simulate",
    "surfaces",
    "tune",
    "tune_sweep",
    "ur5",
    "validate",
    "with_payload",
]
