"""The robot description: a frozen pytree with the joint table and inertial parameters of a serial arm.

A ``Robot`` is a serial chain of n revolute or prismatic joints in one joint model (Pinocchio's
``jointPlacement`` followed by the joint's motion, and a URDF joint's ``<origin>`` then its
``<axis>``): joint i is

- a fixed **placement** ``P_i`` (a rigid transform) of joint i's frame in link i−1's frame
  (link 0 is the base frame), then
- its **motion** about (revolute) or along (prismatic) the unit ``axis`` u_i of that frame, by
  ``x_i = q_i + offset_i`` (rad or m): ``Rot(u_i, x_i)`` or ``Trans(x_i u_i)``.

Link i's frame is joint i's frame after the motion, ``T_i = T_{i−1} P_i Motion_i(x_i)`` with
``T_0 = base``, and the tool pose is ``T_n · tool`` (paper eq. 1–4). Link i's mass, centre of
mass and inertia are in link i's frame. Standard and modified Denavit–Hartenberg tables fill the
same table (``from_dh``): the modified ``Rx(α_{i−1}) Tx(a_{i−1}) Rz(θ_i) Tz(d_i)`` is
``P_i = Rx(α_{i−1}) Tx(a_{i−1}) Tz(d_i)`` and a turn about z; the standard
``A_i = Rz(θ_i) Tz(d_i) Tx(a_i) Rx(α_i)`` puts ``Tz(d_{i−1}) Tx(a_{i−1}) Rx(α_{i−1})`` into
``P_i`` (``P_1`` = identity) and the last one into the tool, and moves each link's inertial
parameters into the frame before it (a constant rigid transform). URDF files fill it too
(``jaxforce.urdf.from_urdf``).

Like Pinocchio's ``Model``, a ``Robot`` is built once and passed to free functions (``fk``,
``rnea`` ...); it holds no per-call results. Its array fields are pytree leaves, so robots of one
structure stack and vmap (``jax.tree.map(jnp.stack, *robots)``); ``joints`` and ``name`` are
static (changing them recompiles).

Presets: ``puma560()`` (Corke's classic model, docs/model.md "The robot"), ``ur5()`` and ``panda()`` (the
toolbox's ``models.DH.UR5`` and ``models.DH.Panda``, release 1.5).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import numpy as np

from jaxforce._checks import fail as _fail

CONVENTIONS = ("standard", "modified")
JOINT_TYPES = ("revolute", "prismatic")

# PUMA 560 motor inertia (kg m^2) and gear ratios, referred to the joint side as Jm G^2 (the
# toolbox's armature model) and used for the optional plant friction.
_JM = np.array([200e-6, 200e-6, 200e-6, 33e-6, 33e-6, 33e-6])
_GEAR = np.array([-62.6111, 107.815, -53.7063, 76.0364, 71.923, 76.686])
# Motor-side viscous (N m s/rad) and Coulomb (N m, [positive, negative] direction) friction of the
# toolbox's Puma560.
_B_MOTOR = np.array([1.48e-3, 0.817e-3, 1.38e-3, 71.2e-6, 82.6e-6, 36.7e-6])
_TC_MOTOR = np.array(
    [
        [0.395, -0.435],
        [0.126, -0.071],
        [0.132, -0.105],
        [11.2e-3, -16.9e-3],
        [9.26e-3, -14.5e-3],
        [3.96e-3, -10.5e-3],
    ]
)
_DEG = np.pi / 180

# Reflected rotor inertia Jm G^2 (kg m^2) for the UR5 and the Panda. Neither maker publishes rotor
# inertias and the toolbox models have none, which leaves the UR5's M(q) singular (point-mass
# links: the wrist joints see no inertia at all). Estimate: strain-wave gears of ratio G ≈ 100
# (101:1 is the figure usually quoted for both arms) behind rotors of about 1e-5 kg m² give
# Jm G² ≈ 0.1 kg m²; MuJoCo Menagerie's UR5e and Panda models use the same armature="0.1" on every
# joint. One value for all joints keeps the wrist's joint-space inertia away from zero.
_ARMATURE_UR5 = 0.1
_ARMATURE_PANDA = 0.1


def _static(default: Any) -> Any:
    return dataclasses.field(default=default, metadata=dict(static=True))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True, eq=False)
class Robot:
    """A serial arm of n revolute or prismatic joints (SI units; per-link quantities in link frames).

    ``inertia`` rows are ``[Ixx, Iyy, Izz, Ixy, Iyz, Ixz]``, the elements of the inertia tensor
    about the link's centre of mass in link-frame axes, ``I = [[Ixx, Ixy, Ixz], [Ixy, Iyy, Iyz],
    [Ixz, Iyz, Izz]]`` (so ``Ixy = −∫ x y dm``), the toolbox's ordering and sign.
    Frames, ``base`` and ``gravity`` are in the world frame that ``fk`` reports poses in. Angles
    are rad for a revolute joint and lengths m for a prismatic one (``offset``, ``qlim``,
    ``q_nominal``; torques N m or forces N, inertias kg m² or masses kg).
    """

    placement: np.ndarray  # (n, 4, 4) pose of joint i's frame in link i−1's frame (link 0: base)
    axis: np.ndarray  # (n, 3) unit axis of joint i in its frame
    offset: np.ndarray  # (n,) joint offsets: the motion is x_i = q_i + offset_i, rad | m
    mass: np.ndarray  # (n,) link masses, kg
    com: np.ndarray  # (n, 3) centre of mass of link i in frame i, m
    inertia: np.ndarray  # (n, 6) [Ixx, Iyy, Izz, Ixy, Iyz, Ixz] about the COM, frame-i axes, kg m^2
    armature: np.ndarray  # (n,) reflected motor inertia Jm G^2 added to M's diagonal, kg m^2 | kg
    viscous: np.ndarray  # (n,) joint-side viscous friction G^2 B, N m s/rad | N s/m
    coulomb: np.ndarray  # (n, 2) joint-side Coulomb friction |G| Tc for q̇ > 0 and q̇ < 0, N m | N
    base: np.ndarray  # (4, 4) pose of frame 0 in the world frame
    tool: np.ndarray  # (4, 4) pose of the tool point in frame n
    qlim: np.ndarray  # (n, 2) joint limits [low, high] (descriptive; the physics ignores them)
    velocity_limit: np.ndarray  # (n,) joint speed limits, rad/s | m/s (inf: none given; descriptive)
    effort_limit: np.ndarray  # (n,) joint torque or force limits, N m | N (inf: none given; descriptive)
    q_nominal: np.ndarray  # (n,) nominal ("ready") configuration
    gravity: np.ndarray  # (3,) gravitational acceleration in the world frame, m/s^2
    joints: tuple[str, ...] = _static(())  # n joint types, each "revolute" | "prismatic"
    name: str = _static("robot")

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(np.shape(self.offset)[-1])

    def _key(self) -> tuple:
        """Returns the robot's content (static fields, then each table's shape, dtype and bytes)."""
        tables = tuple(
            (np.shape(v), np.asarray(v).dtype.str, np.asarray(v).tobytes())
            for v in (getattr(self, f.name) for f in dataclasses.fields(self) if not f.metadata.get("static"))
        )
        return (self.joints, self.name) + tables

    def __eq__(self, other: object) -> bool:
        """Robots are equal when their tables are (a ``Task`` compiles its controller model in)."""
        return isinstance(other, Robot) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def _replace(self, **changes) -> Robot:
        """Returns a copy with ``changes`` applied (NamedTuple-style)."""
        return dataclasses.replace(self, **changes)


def _clean(x: float) -> float:
    """Returns x rounded to 0 or ±1 within 1e-12 of it, so cos(π/2) is 0 in the tables."""
    for c in (0.0, 1.0, -1.0):
        if abs(x - c) < 1e-12:
            return c
    return x


def _rot_x(alpha: float) -> np.ndarray:
    c, s = _clean(math.cos(alpha)), _clean(math.sin(alpha))
    T = np.eye(4)
    T[1:3, 1:3] = [[c, -s], [s, c]]
    return T


def _translation(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def _translation_z(h: float) -> np.ndarray:
    return _translation(z=h)


def move_inertials(com: np.ndarray, inertia: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Returns (com, inertia rows) of a link re-expressed in the frame F with ``T`` = pose of the
    old frame in F: ``com' = R com + t``, ``I' = R I Rᵀ`` (about the same centre of mass)."""
    R, t = T[:3, :3], T[:3, 3]
    I = R @ inertia_tensors(inertia) @ R.T
    return R @ com + t, np.array([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[1, 2], I[0, 2]])


def puma560(armature: bool = True, base_height: float = 0.0, friction: bool = False) -> Robot:
    """Returns the PUMA 560 model of docs/model.md, "The robot" (Corke's parameters, base at the shoulder).

    ``armature`` adds the reflected motor inertia Jm·G² to the joint-space inertia (the toolbox
    default). ``base_height`` lifts the base frame (``base = Tz(base_height)``; Robotics Toolbox
    for Python puts the shoulder at 0.6718 m). ``friction`` turns on the toolbox's viscous +
    Coulomb joint friction (off by default; meant for a mismatched plant). ``q_nominal`` is the
    toolbox's nominal pose qn = (0, π/4, π, 0, π/4, 0) (the toolbox writes q3 = −π, the same pose).
    """
    if not np.isfinite(base_height):
        raise ValueError(f"base_height must be a finite number of metres, got {base_height!r}")
    zeros = np.zeros(6)
    return from_dh(
        a=np.array([0.0, 0.4318, 0.0203, 0.0, 0.0, 0.0]),
        d=np.array([0.0, 0.0, 0.15005, 0.4318, 0.0, 0.0]),
        alpha=np.array([np.pi / 2, 0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, 0.0]),
        offset=zeros,
        mass=np.array([0.0, 17.4, 4.8, 0.82, 0.34, 0.09]),
        com=np.array(
            [
                [0.0, 0.0, 0.0],
                [-0.3638, 0.006, 0.2275],
                [-0.0203, -0.0141, 0.070],
                [0.0, 0.019, 0.0],
                [0.0, 0.0, 0.0],
                [0.0, 0.0, 0.032],
            ]
        ),
        inertia=np.concatenate(
            [
                np.array(
                    [
                        [0.0, 0.35, 0.0],
                        [0.13, 0.524, 0.539],
                        [0.066, 0.086, 0.0125],
                        [1.8e-3, 1.3e-3, 1.8e-3],
                        [0.3e-3, 0.4e-3, 0.3e-3],
                        [0.15e-3, 0.15e-3, 0.04e-3],
                    ]
                ),
                np.zeros((6, 3)),
            ],
            axis=1,
        ),
        armature=_JM * _GEAR**2 if armature else zeros,
        viscous=_B_MOTOR * _GEAR**2 if friction else zeros,
        coulomb=_TC_MOTOR * np.abs(_GEAR)[:, None] if friction else np.zeros((6, 2)),
        base=_translation_z(float(base_height)),
        tool=np.eye(4),
        qlim=np.array([[-160, 160], [-45, 225], [-225, 45], [-110, 170], [-100, 100], [-266, 266]]) * _DEG,
        q_nominal=np.array([0.0, np.pi / 4, np.pi, 0.0, np.pi / 4, 0.0]),
        gravity=np.array([0.0, 0.0, -9.81]),
        name="Puma560",
    )


def ur5(armature: bool = True) -> Robot:
    """Returns the Universal Robots UR5 of Robotics Toolbox for Python (``models.DH.UR5``).

    Standard DH, UR's published kinematic and mass parameters with point-mass links (zero inertia
    about each COM), no friction, base and tool identity. ``armature=False`` is the toolbox model
    exactly; its M(q) is singular (the last joint carries no inertia). ``armature=True`` adds an
    estimated reflected rotor inertia of 0.1 kg m² per joint (see ``_ARMATURE_UR5``), which the
    forward dynamics needs.

    ``q_nominal`` = (π, −π/2, π/2, −π/2, −π/2, 0): UR's usual home pose (upper arm up, forearm
    level, tool pointing down), turned by π about the base so the tool is in front of the base,
    at (0.487, 0.109, 0.432) m. The elbow is bent by 90° and the smallest singular value of the
    Jacobian is 0.22 (the toolbox's own qr has the arm stretched out: an elbow singularity).
    """
    n = 6
    return from_dh(
        a=np.array([0.0, -0.42500, -0.39225, 0.0, 0.0, 0.0]),
        d=np.array([0.089459, 0.0, 0.0, 0.10915, 0.09465, 0.0823]),
        alpha=np.array([np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0]),
        offset=np.zeros(n),
        mass=np.array([3.7000, 8.3930, 2.33, 1.2190, 1.2190, 0.1897]),
        com=np.array(
            [
                [0.0, -0.02561, 0.00193],
                [0.2125, 0.0, 0.11336],
                [0.15, 0.0, 0.0265],
                [0.0, -0.0018, 0.01634],
                [0.0, -0.0018, 0.01634],
                [0.0, 0.0, -0.001159],
            ]
        ),
        inertia=np.zeros((n, 6)),
        armature=np.full(n, _ARMATURE_UR5) if armature else np.zeros(n),
        viscous=np.zeros(n),
        coulomb=np.zeros((n, 2)),
        base=np.eye(4),
        tool=np.eye(4),
        qlim=np.tile([-np.pi, np.pi], (n, 1)),
        q_nominal=np.array([np.pi, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0]),
        gravity=np.array([0.0, 0.0, -9.81]),
        name="UR5",
    )


def panda(armature: bool = True) -> Robot:
    """Returns the Franka Emika Panda of Robotics Toolbox for Python (``models.DH.Panda``).

    Modified DH, 7 joints, full link inertia tensors, the toolbox's tool transform (the flange
    plus 0.103 m along z and −π/4 about z: ``tool = Tz(0.103) Rz(−π/4)``), no friction.
    ``armature=False`` is the toolbox model exactly; ``armature=True`` adds an estimated
    reflected rotor inertia of 0.1 kg m² per joint (see ``_ARMATURE_PANDA``).

    ``q_nominal`` is the toolbox's ready pose qr = (0, −0.3, 0, −2.2, 0, 2.0, π/4): tool in front
    of the base at (0.484, 0, 0.413) m pointing down, elbow (joint 4) bent by 2.2 rad, inside the
    joint limits, smallest Jacobian singular value 0.21.
    """
    n = 7
    tool = np.eye(4)
    c, s = np.cos(-np.pi / 4), np.sin(-np.pi / 4)
    tool[:2, :2] = [[c, -s], [s, c]]
    tool[2, 3] = 103 * 1e-3  # the toolbox's mm arithmetic, to the last bit
    return from_dh(
        a=np.array([0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088]),
        d=np.array([0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.107]),
        alpha=np.array([0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2]),
        offset=np.zeros(n),
        mass=np.array([4.970684, 0.646926, 3.228604, 3.587895, 1.225946, 1.666555, 7.35522e-01]),
        com=np.array(
            [
                [3.875e-03, 2.081e-03, 0.0],
                [-3.141e-03, -2.872e-02, 3.495e-03],
                [2.7518e-02, 3.9252e-02, -6.6502e-02],
                [-5.317e-02, 1.04419e-01, 2.7454e-02],
                [-1.1953e-02, 4.1065e-02, -3.8437e-02],
                [6.0149e-02, -1.4117e-02, -1.0517e-02],
                [1.0517e-02, -4.252e-03, -4.5403e-02],
            ]
        ),
        inertia=np.array(
            [
                [7.03370e-01, 7.06610e-01, 9.11700e-03, -1.39000e-04, 1.91690e-02, 6.77200e-03],
                [7.96200e-03, 2.81100e-02, 2.59950e-02, -3.92500e-03, 7.04000e-04, 1.02540e-02],
                [3.72420e-02, 3.61550e-02, 1.08300e-02, -4.76100e-03, -1.28050e-02, -1.13960e-02],
                [2.58530e-02, 1.95520e-02, 2.83230e-02, 7.79600e-03, 8.64100e-03, -1.33200e-03],
                [3.55490e-02, 2.94740e-02, 8.62700e-03, -2.11700e-03, 2.29000e-04, -4.03700e-03],
                [1.96400e-03, 4.35400e-03, 5.43300e-03, 1.09000e-04, 3.41000e-04, -1.15800e-03],
                [1.25160e-02, 1.00270e-02, 4.81500e-03, -4.28000e-04, -7.41000e-04, -1.19600e-03],
            ]
        ),
        armature=np.full(n, _ARMATURE_PANDA) if armature else np.zeros(n),
        viscous=np.zeros(n),
        coulomb=np.zeros((n, 2)),
        base=np.eye(4),
        tool=tool,
        qlim=np.array(
            [
                [-2.8973, 2.8973],
                [-1.7628, 1.7628],
                [-2.8973, 2.8973],
                [-3.0718, -0.0698],
                [-2.8973, 2.8973],
                [-0.0175, 3.7525],
                [-2.8973, 2.8973],
            ]
        ),
        q_nominal=np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, np.pi / 4]),
        gravity=np.array([0.0, 0.0, -9.81]),
        convention="modified",
        name="Panda",
    )


def _table(x: Any, name: str, shape: tuple[int, ...], allowed: str) -> np.ndarray:
    try:
        arr = np.array(x, dtype=float)
    except (TypeError, ValueError):
        _fail(name, allowed, x)
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        _fail(name, allowed, x)
    return arr


def _is_rigid(T: np.ndarray) -> bool:
    R = T[:3, :3]
    return bool(
        np.allclose(R @ R.T, np.eye(3), atol=1e-9)
        and np.linalg.det(R) > 0
        and np.array_equal(T[3], [0.0, 0.0, 0.0, 1.0])
    )


def _rigid(x: Any, name: str) -> np.ndarray:
    allowed = "a (4, 4) rigid transform (orthonormal rotation with det +1, last row 0 0 0 1)"
    T = _table(np.eye(4) if x is None else x, name, (4, 4), allowed)
    if not _is_rigid(T):
        _fail(name, allowed, x)
    return T


def _inertia6(x: Any, n: int) -> np.ndarray:
    allowed = (
        f"({n}, 6) [Ixx, Iyy, Izz, Ixy, Iyz, Ixz], ({n}, 3) principal moments or ({n}, 3, 3) "
        "symmetric positive semidefinite tensors, finite (kg m^2)"
    )
    arr = np.array(x, dtype=float) if np.ndim(x) else None
    if arr is not None and arr.shape == (n, 3):
        arr = np.concatenate([arr, np.zeros((n, 3))], axis=1)
    elif arr is not None and arr.shape == (n, 3, 3):
        if not np.allclose(arr, np.swapaxes(arr, 1, 2), atol=1e-12):
            _fail("inertia", allowed, x)
        arr = np.stack(
            [arr[:, 0, 0], arr[:, 1, 1], arr[:, 2, 2], arr[:, 0, 1], arr[:, 1, 2], arr[:, 0, 2]], 1
        )
    arr = _table(arr if arr is not None else x, "inertia", (n, 6), allowed)
    for I in inertia_tensors(arr):
        if np.linalg.eigvalsh(I).min() < -1e-12 * max(1.0, np.abs(I).max()):
            _fail("inertia", allowed, x)
    return arr


def inertia_tensors(inertia: np.ndarray) -> np.ndarray:
    """Returns the (n, 3, 3) inertia tensors of ``inertia`` rows [Ixx, Iyy, Izz, Ixy, Iyz, Ixz]."""
    xx, yy, zz, xy, yz, xz = (np.asarray(inertia)[..., k] for k in range(6))
    return np.stack([np.stack([xx, xy, xz], -1), np.stack([xy, yy, yz], -1), np.stack([xz, yz, zz], -1)], -2)


def from_joints(
    placement,
    axis,
    mass,
    com,
    inertia,
    *,
    joints=None,
    offset=None,
    base=None,
    tool=None,
    qlim=None,
    velocity_limit=None,
    effort_limit=None,
    armature=None,
    viscous=None,
    coulomb=None,
    q_nominal=None,
    gravity=(0.0, 0.0, -9.81),
    name: str = "robot",
) -> Robot:
    """Returns a validated ``Robot`` from its joint table (the module docstring's model; SI units).

    ``placement`` (n, 4, 4) rigid transforms, ``axis`` (n, 3) unit vectors, ``joints`` n of
    ``JOINT_TYPES`` (default all revolute); ``mass`` (n,) kg; ``com`` (n, 3) m in link frames;
    ``inertia`` about each COM as (n, 6) ``[Ixx, Iyy, Izz, Ixy, Iyz, Ixz]``, (n, 3) principal
    moments or (n, 3, 3). Omitted: ``offset``, ``armature``, ``viscous``, ``coulomb`` zero;
    ``base``, ``tool`` identity; ``qlim`` ±π; ``velocity_limit``, ``effort_limit`` inf (none);
    ``q_nominal`` zero. Raises ValueError naming the field and its allowed range.
    """
    if not isinstance(name, str):
        _fail("name", "a string", name)
    shape = np.shape(placement)
    if len(shape) != 3 or shape[0] < 1 or shape[1:] != (4, 4):
        _fail("placement", "an (n, 4, 4) stack of n >= 1 rigid transforms", placement)
    n = int(shape[0])
    allowed_p = f"({n}, 4, 4) finite rigid transforms (orthonormal rotation with det +1, last row 0 0 0 1)"
    p_arr = _table(placement, "placement", (n, 4, 4), allowed_p)
    for i, T in enumerate(p_arr):
        if not _is_rigid(T):
            _fail(f"placement[{i}]", allowed_p, T.tolist())
    joints = ("revolute",) * n if joints is None else tuple(joints)
    if len(joints) != n or any(j not in JOINT_TYPES for j in joints):
        _fail("joints", f"{n} of {JOINT_TYPES}", joints)
    allowed_u = f"({n}, 3) finite unit vectors (|u| within 1e-6 of 1)"
    axis_arr = _table(axis, "axis", (n, 3), allowed_u)
    norms = np.linalg.norm(axis_arr, axis=1)
    if np.any(np.abs(norms - 1.0) > 1e-6):
        _fail("axis", allowed_u, axis)
    axis_arr = np.array([[_clean(v) for v in u / m] for u, m in zip(axis_arr, norms)])

    def vec(x, field, allowed, default=0.0):
        return _table(np.full(n, default) if x is None else x, field, (n,), f"{n} {allowed}")

    mass_arr = vec(mass, "mass", "finite numbers >= 0 (kg)")
    if np.any(mass_arr < 0):
        _fail("mass", f"{n} finite numbers >= 0 (kg)", mass)
    com_arr = _table(com, "com", (n, 3), f"({n}, 3) finite numbers (m, link frames)")
    inertia_arr = _inertia6(inertia, n)
    armature_arr = vec(armature, "armature", "finite numbers >= 0 (kg m^2)")
    viscous_arr = vec(viscous, "viscous", "finite numbers >= 0 (N m s/rad)")
    for field, arr, raw in (("armature", armature_arr, armature), ("viscous", viscous_arr, viscous)):
        if np.any(arr < 0):
            _fail(field, f"{n} finite numbers >= 0", raw)
    allowed_c = f"({n}, 2) finite [q̇ > 0 value >= 0, q̇ < 0 value <= 0] (N m)"
    coulomb_arr = _table(np.zeros((n, 2)) if coulomb is None else coulomb, "coulomb", (n, 2), allowed_c)
    if np.any(coulomb_arr[:, 0] < 0) or np.any(coulomb_arr[:, 1] > 0):
        _fail("coulomb", allowed_c, coulomb)
    allowed_q = f"({n}, 2) finite [low, high] with low <= high (rad)"
    qlim_arr = _table(np.tile([-np.pi, np.pi], (n, 1)) if qlim is None else qlim, "qlim", (n, 2), allowed_q)
    if np.any(qlim_arr[:, 0] > qlim_arr[:, 1]):
        _fail("qlim", allowed_q, qlim)
    limits = {}
    for field, x in (("velocity_limit", velocity_limit), ("effort_limit", effort_limit)):
        arr = np.full(n, np.inf) if x is None else np.array(x, dtype=float)
        if arr.shape != (n,) or np.any(np.isnan(arr)) or np.any(arr <= 0):
            _fail(field, f"{n} numbers > 0 (inf: no limit)", x)
        limits[field] = arr
    return Robot(
        placement=p_arr,
        axis=axis_arr,
        offset=vec(offset, "offset", "finite numbers (rad | m)"),
        mass=mass_arr,
        com=com_arr,
        inertia=inertia_arr,
        armature=armature_arr,
        viscous=viscous_arr,
        coulomb=coulomb_arr,
        base=_rigid(base, "base"),
        tool=_rigid(tool, "tool"),
        qlim=qlim_arr,
        velocity_limit=limits["velocity_limit"],
        effort_limit=limits["effort_limit"],
        q_nominal=vec(q_nominal, "q_nominal", "finite numbers (rad | m)"),
        gravity=_table(gravity, "gravity", (3,), "3 finite numbers (m/s^2, world frame)"),
        joints=joints,
        name=name,
    )


def dh_placements(a, d, alpha, convention: str) -> tuple[np.ndarray, np.ndarray]:
    """Returns (placements (n, 4, 4), after (4, 4)) of a DH table: joint i's placement in link
    i−1's frame (all turning about z) and the pose of DH frame n in link n's frame.

    Modified: ``P_i = Rx(α_{i−1}) Tx(a_{i−1}) Tz(d_i)`` (``Rz(θ)`` commutes with ``Tz(d)``), link
    frames are the DH frames. Standard: ``P_i = Tz(d_{i−1}) Tx(a_{i−1}) Rx(α_{i−1})``, ``P_1 = I``,
    and DH frame i is link i's frame times ``Tz(d_i) Tx(a_i) Rx(α_i)``.
    """
    rows = [(float(a_), float(d_), float(al)) for a_, d_, al in zip(a, d, alpha)]
    if convention == "modified":
        P = [_rot_x(al) @ _translation(x=a_) @ _translation(z=d_) for a_, d_, al in rows]
        return np.stack(P), np.eye(4)
    after = [_translation(z=d_) @ _translation(x=a_) @ _rot_x(al) for a_, d_, al in rows]
    return np.stack([np.eye(4)] + after[:-1]), after[-1]


def from_dh(
    a,
    d,
    alpha,
    mass,
    com,
    inertia,
    *,
    convention: str = "standard",
    offset=None,
    base=None,
    tool=None,
    qlim=None,
    armature=None,
    viscous=None,
    coulomb=None,
    q_nominal=None,
    gravity=(0.0, 0.0, -9.81),
    name: str = "robot",
) -> Robot:
    """Returns a validated ``Robot`` built from a DH table and inertial parameters (SI units).

    ``a, d, alpha`` (n,) are the DH rows in ``convention`` ("standard" or "modified", see the
    module docstring); ``mass`` (n,) kg; ``com`` (n, 3) m and ``inertia`` in the DH link frames
    (about each COM as (n, 6) ``[Ixx, Iyy, Izz, Ixy, Iyz, Ixz]``, (n, 3) principal moments or
    (n, 3, 3)); ``tool`` in DH frame n. The table becomes the joint model's (``dh_placements``;
    standard DH: inertials and tool moved into the link frames). Omitted: ``offset``,
    ``armature``, ``viscous``, ``coulomb`` zero; ``base``, ``tool`` identity; ``qlim`` ±π;
    ``q_nominal`` zero. Raises ValueError naming the field and its allowed range.
    """
    if convention not in CONVENTIONS:
        _fail("convention", f"one of {CONVENTIONS}", convention)
    if np.ndim(a) != 1 or np.size(a) < 1:
        _fail("a", "a 1-D sequence of n >= 1 link lengths (m)", a)
    n = int(np.size(a))
    a_arr = _table(a, "a", (n,), f"{n} finite numbers (m)")
    d_arr = _table(d, "d", (n,), f"{n} finite numbers (m)")
    alpha_arr = _table(alpha, "alpha", (n,), f"{n} finite numbers (rad)")
    com_arr = _table(com, "com", (n, 3), f"({n}, 3) finite numbers (m, link frames)")
    inertia_arr = _inertia6(inertia, n)
    tool_arr = _rigid(tool, "tool")
    placement, after = dh_placements(a_arr, d_arr, alpha_arr, convention)
    if convention == "standard":
        moved = [
            move_inertials(c, i_, T) for c, i_, T in zip(com_arr, inertia_arr, list(placement[1:]) + [after])
        ]
        com_arr = np.stack([c for c, _ in moved])
        inertia_arr = np.stack([i_ for _, i_ in moved])
        tool_arr = after @ tool_arr
    return from_joints(
        placement,
        np.tile([0.0, 0.0, 1.0], (n, 1)),
        mass,
        com_arr,
        inertia_arr,
        offset=offset,
        base=base,
        tool=tool_arr,
        qlim=qlim,
        armature=armature,
        viscous=viscous,
        coulomb=coulomb,
        q_nominal=q_nominal,
        gravity=gravity,
        name=name,
    )


def from_roboticstoolbox(dh_robot: Any, q_nominal: Any | None = None) -> Robot:
    """Returns the ``Robot`` of a Robotics Toolbox for Python ``DHRobot`` (revolute joints only).

    Copies the DH table (standard or modified), masses, COMs, full inertia tensors, base, tool,
    joint limits and gravity, and refers the motor parameters to the joint side the way the
    toolbox's ``rne`` does: armature Jm G², viscous B G², Coulomb |G| Tc. ``q_nominal`` defaults to
    the robot's ``qn`` configuration, else ``qr``, else zeros.
    """
    try:
        import roboticstoolbox  # noqa: F401  (only to give a clear message when it is missing)
    except ImportError as err:
        raise ImportError(
            "from_roboticstoolbox needs Robotics Toolbox for Python: pip install roboticstoolbox-python"
        ) from err
    links = list(dh_robot.links)
    if any(not L.isrevolute for L in links):
        raise ValueError("dh_robot must have revolute joints only, got a prismatic joint")
    if len({bool(L.mdh) for L in links}) != 1:
        raise ValueError("dh_robot must use one DH convention for all links")
    G = np.array([float(L.G) for L in links])
    if q_nominal is None:
        configs = getattr(dh_robot, "configs", {}) or {}
        q_nominal = configs.get("qn", configs.get("qr"))
    qlim = getattr(dh_robot, "qlim", None)
    if qlim is not None:
        qlim = np.asarray(qlim, dtype=float).T
    return from_dh(
        [L.a for L in links],
        [L.d for L in links],
        [L.alpha for L in links],
        [L.m for L in links],
        [np.asarray(L.r, dtype=float).ravel() for L in links],
        [np.asarray(L.I, dtype=float) for L in links],
        convention="modified" if links[0].mdh else "standard",
        offset=[L.offset for L in links],
        base=np.asarray(dh_robot.base.A, dtype=float),
        tool=np.asarray(dh_robot.tool.A, dtype=float),
        qlim=qlim,
        armature=[L.Jm * g**2 for L, g in zip(links, G)],
        viscous=[L.B * g**2 for L, g in zip(links, G)],
        coulomb=[np.asarray(L.Tc, dtype=float).ravel() * abs(g) for L, g in zip(links, G)],
        q_nominal=q_nominal,
        gravity=np.asarray(dh_robot.gravity, dtype=float),
        name=str(getattr(dh_robot, "name", "robot")),
    )


def with_payload(robot: Robot, mass: float, com: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Robot:
    """Returns ``robot`` with a point mass (kg) rigidly attached to the last link at ``com`` (frame n, m).

    The combined link's mass, centre of mass and full inertia tensor about the new centre of mass
    (parallel-axis terms of both parts, products of inertia included) replace the last link's.
    """
    if not (np.isfinite(mass) and mass >= 0):
        raise ValueError(f"payload mass must be a finite number >= 0 kg, got {mass!r}")
    c_p = np.asarray(com, dtype=float)
    if c_p.shape != (3,) or not np.all(np.isfinite(c_p)):
        raise ValueError(f"payload com must be 3 finite numbers (m, frame n), got {c_p!r}")
    k = robot.n - 1
    m_k, c_k, i_k = float(robot.mass[k]), np.asarray(robot.com[k], float), np.asarray(robot.inertia[k], float)
    m_new = m_k + mass
    c_new = (m_k * c_k + mass * c_p) / m_new if m_new > 0 else c_k
    i_new = i_k + _shift(m_k, c_k - c_new) + _shift(mass, c_p - c_new)
    return robot._replace(
        mass=_set(robot.mass, k, m_new),
        com=_set(robot.com, k, c_new),
        inertia=_set(robot.inertia, k, i_new),
    )


def _shift(m: float, r: np.ndarray) -> np.ndarray:
    """Returns m(|r|² E − r rᵀ) as [xx, yy, zz, xy, yz, xz] (parallel-axis term of a point mass)."""
    x, y, z = r
    return m * np.array([y * y + z * z, x * x + z * z, x * x + y * y, -x * y, -y * z, -x * z])


def _set(x: np.ndarray, i: int, value) -> np.ndarray:
    out = np.array(x, dtype=float, copy=True)
    out[i] = value
    return out
