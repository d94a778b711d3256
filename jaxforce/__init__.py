"""jaxforce: PUMA 560 impedance force control in JAX, tuned by vmapped particle swarm optimisation.

Reproduces "PSO based Adaptive Force Controller for 6 DOF Robot Manipulators" (Thunyajareern,
Seeboonruang, Kaitwanidvilai). Importing the package changes no global JAX configuration.
"""

from jaxforce import integrators, loop, pso, refine
from jaxforce.checking import checked, validate
from jaxforce.dynamics import coriolis_torque, forward_dynamics, gravity_torque, mass_matrix, rnea
from jaxforce.export import export
from jaxforce.kinematics import fk, fk_links, ik, jacobian, pose_error
from jaxforce.pareto import ParetoFront, hypervolume, pareto_front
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
from jaxforce.task import Adapter, Sensor, Switch, Task, Wall
from jaxforce.tune import SpaceResult, TuneResult, tune, tune_sweep
from jaxforce.urdf import from_urdf

__all__ = [
    "Adapter",
    "Entry",
    "ParetoFront",
    "Robot",
    "Sensor",
    "Space",
    "SpaceResult",
    "Switch",
    "Task",
    "Trajectory",
    "TuneResult",
    "Wall",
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
    "pose_error",
    "pso",
    "puma560",
    "refine",
    "rnea",
    "simulate",
    "tune",
    "tune_sweep",
    "ur5",
    "validate",
    "with_payload",
]
