"""The robot description: a frozen pytree with the PUMA 560's DH table and inertial parameters.

Standard (distal) Denavit–Hartenberg convention, paper eq. (1)–(4) and DESIGN.md §1:
``A_i = Rz(θ_i) Tz(d_i) Tx(a_i) Rx(α_i)``. Numbers are Corke's classic PUMA 560 model (the one
in Robotics Toolbox for Python, ``rtb.models.DH.Puma560``), with the base frame at the shoulder
(d1 = 0) as in the classic MATLAB toolbox the paper uses. Like Pinocchio's ``Model``, a ``Robot``
is built once and passed to free functions (``fk``, ``rnea`` ...); it holds no per-call results.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

# Motor inertia (kg m^2) and gear ratios, referred to the joint side as Jm G^2 (the toolbox's
# armature model) and used for the optional plant friction.
_JM = np.array([200e-6, 200e-6, 200e-6, 33e-6, 33e-6, 33e-6])
_GEAR = np.array([-62.6111, 107.815, -53.7063, 76.0364, 71.923, 76.686])
# Motor-side viscous (N m s/rad) and Coulomb (N m, [positive, negative] direction) friction of the
# toolbox's Puma560.
_B_MOTOR = np.array([1.48e-3, 0.817e-3, 1.38e-3, 71.2e-6, 82.6e-6, 36.7e-6])
_TC_MOTOR = np.array(
    [[0.395, -0.435], [0.126, -0.071], [0.132, -0.105],
     [11.2e-3, -16.9e-3], [9.26e-3, -14.5e-3], [3.96e-3, -10.5e-3]]
)


class Robot(NamedTuple):
    """A serial arm with revolute joints in standard DH form (SI units, link frames)."""

    a: np.ndarray  # (6,) link lengths a_i, m
    d: np.ndarray  # (6,) link offsets d_i, m
    alpha: np.ndarray  # (6,) link twists α_i, rad
    mass: np.ndarray  # (6,) link masses, kg
    com: np.ndarray  # (6, 3) centre of mass of link i in frame i, m
    inertia: np.ndarray  # (6, 3) principal inertia [Ixx, Iyy, Izz] about the COM, frame i axes, kg m^2
    armature: np.ndarray  # (6,) reflected motor inertia Jm G^2 added to M's diagonal, kg m^2
    viscous: np.ndarray  # (6,) joint-side viscous friction G^2 B, N m s/rad
    coulomb: np.ndarray  # (6, 2) joint-side Coulomb friction |G| Tc for q̇ > 0 and q̇ < 0, N m
    base_height: np.ndarray  # () height of the shoulder frame above the world origin, m
    gravity: np.ndarray  # (3,) gravitational acceleration in the base frame, m/s^2

    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.a)

    @property
    def name(self) -> str:
        """The preset's name."""
        return "puma560"

    @property
    def base(self) -> np.ndarray:
        """(4, 4) base transform: the shoulder frame lifted by ``base_height``."""
        T = np.eye(4)
        T[2, 3] = float(self.base_height)
        return T

    @property
    def tool(self) -> np.ndarray:
        """(4, 4) tool transform (identity: the tool point is the wrist centre)."""
        return np.eye(4)

    @property
    def q_nominal(self) -> np.ndarray:
        """(6,) the toolbox's nominal pose qn."""
        return np.array([0.0, np.pi / 4, np.pi, 0.0, np.pi / 4, 0.0])


def puma560(armature: bool = True, base_height: float = 0.0, friction: bool = False) -> Robot:
    """Returns the PUMA 560 model of DESIGN.md §1 (Corke's parameters, base at the shoulder).

    ``armature`` adds the reflected motor inertia Jm·G² to the joint-space inertia (the toolbox
    default). ``base_height`` lifts the base frame (Robotics Toolbox for Python uses 0.6718 m).
    ``friction`` turns on the toolbox's viscous + Coulomb joint friction (off by default; meant for
    a mismatched plant).
    """
    if not np.isfinite(base_height):
        raise ValueError(f"base_height must be a finite number of metres, got {base_height!r}")
    zeros = np.zeros(6)
    return Robot(
        a=np.array([0.0, 0.4318, 0.0203, 0.0, 0.0, 0.0]),
        d=np.array([0.0, 0.0, 0.15005, 0.4318, 0.0, 0.0]),
        alpha=np.array([np.pi / 2, 0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, 0.0]),
        mass=np.array([0.0, 17.4, 4.8, 0.82, 0.34, 0.09]),
        com=np.array(
            [[0.0, 0.0, 0.0], [-0.3638, 0.006, 0.2275], [-0.0203, -0.0141, 0.070],
             [0.0, 0.019, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.032]]
        ),
        inertia=np.array(
            [[0.0, 0.35, 0.0], [0.13, 0.524, 0.539], [0.066, 0.086, 0.0125],
             [1.8e-3, 1.3e-3, 1.8e-3], [0.3e-3, 0.4e-3, 0.3e-3], [0.15e-3, 0.15e-3, 0.04e-3]]
        ),
        armature=_JM * _GEAR**2 if armature else zeros,
        viscous=_B_MOTOR * _GEAR**2 if friction else zeros,
        coulomb=_TC_MOTOR * np.abs(_GEAR)[:, None] if friction else np.zeros((6, 2)),
        base_height=np.asarray(float(base_height)),
        gravity=np.array([0.0, 0.0, -9.81]),
    )


def with_payload(robot: Robot, mass: float, com: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Robot:
    """Returns ``robot`` with a point mass (kg) rigidly attached to link 6 at ``com`` (frame 6, m).

    The combined link keeps a diagonal inertia about its new centre of mass (parallel-axis terms
    of the point mass; the off-diagonal products, zero for a payload on the z6 axis, are dropped).
    """
    if not (np.isfinite(mass) and mass >= 0):
        raise ValueError(f"payload mass must be a finite number >= 0 kg, got {mass!r}")
    com = np.asarray(com, dtype=float)
    if com.shape != (3,) or not np.all(np.isfinite(com)):
        raise ValueError(f"payload com must be 3 finite numbers (m, frame 6), got {com!r}")
    m6, c6, i6 = robot.mass[5], np.asarray(robot.com[5]), np.asarray(robot.inertia[5])
    m_new = m6 + mass
    c_new = (m6 * c6 + mass * com) / m_new if m_new > 0 else c6
    shift = lambda m, r: m * (np.sum(r**2) - r**2)  # diagonal of m(|r|^2 E - r r^T)
    i_new = i6 + shift(m6, c6 - c_new) + shift(mass, com - c_new)
    return robot._replace(
        mass=_set(robot.mass, 5, m_new),
        com=_set(robot.com, 5, c_new),
        inertia=_set(robot.inertia, 5, i_new),
    )


def _set(x: np.ndarray, i: int, value) -> np.ndarray:
    out = np.array(x, dtype=float, copy=True)
    out[i] = value
    return out
