"""Reads a serial chain out of a URDF file into a ``Robot`` (``from_urdf``).

The file is parsed with the standard library's ``xml.etree.ElementTree``: a URDF is plain XML
and only four elements matter to the physics (``<link>``/``<inertial>``, ``<joint>`` with its
``<origin>``, ``<axis>``, ``<limit>``, ``<dynamics>``, ``<mimic>``), so no URDF package is needed
and meshes are never opened (docs/model.md, "Any arm from a URDF file").

A URDF joint is a placement (``<origin xyz rpy>`` in the parent link's frame) followed by the
motion about/along ``<axis>`` — the joint model of ``jaxforce.robot`` itself. Fixed joints fold
into the placement of the next moving joint (or the tool); links hanging off the chain (through
fixed joints, or through moving joints held at 0, as Pinocchio's ``buildReducedModel`` locks
them) and the links beyond the tip are rigidly attached to the chain link they hang from.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np

from jaxforce.robot import Robot, from_joints

MOVING = {"revolute": "revolute", "continuous": "revolute", "prismatic": "prismatic"}
REFUSED = ("floating", "planar")
# The presets' estimate of the reflected rotor inertia (robot._ARMATURE_UR5: a ~100:1 gear behind
# a ~1e-5 kg m² rotor, MuJoCo Menagerie's armature="0.1"): URDF carries no rotor inertia.
ARMATURE = 0.1


def _floats(text: str | None, count: int, what: str, default: tuple[float, ...]) -> np.ndarray:
    if text is None:
        return np.array(default, dtype=float)
    try:
        values = [float(v) for v in text.split()]
    except ValueError:
        values = []
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise ValueError(f"{what} must be {count} finite number{'s' if count > 1 else ''}, got {text!r}")
    return np.array(values)


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """Returns URDF's rotation of roll, pitch, yaw (fixed axes x, y, z): Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _origin(elem: ET.Element | None, what: str) -> np.ndarray:
    T = np.eye(4)
    if elem is None:
        return T
    T[:3, :3] = rpy_matrix(_floats(elem.get("rpy"), 3, f"{what} <origin rpy>", (0.0, 0.0, 0.0)))
    T[:3, 3] = _floats(elem.get("xyz"), 3, f"{what} <origin xyz>", (0.0, 0.0, 0.0))
    return T


def _number(elem: ET.Element | None, attr: str, what: str, default: float) -> float:
    if elem is None or elem.get(attr) is None:
        return default
    return float(_floats(elem.get(attr), 1, f"{what} {attr}", (default,))[0])


def _inertial(link: ET.Element, what: str) -> tuple[float, np.ndarray, np.ndarray]:
    """Returns (mass, com, 3x3 inertia about the com) of a link in its own frame (zeros if none)."""
    inertial = link.find("inertial")
    if inertial is None:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    m = _number(inertial.find("mass"), "value", f"{what} <mass>", 0.0)
    if m < 0:
        raise ValueError(f"{what}: mass must be >= 0 kg, got {m!r}")
    e = inertial.find("inertia")
    names = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
    xx, xy, xz, yy, yz, zz = (_number(e, k, f"{what} <inertia>", 0.0) for k in names)
    I = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    scale = max(1e-300, float(np.abs(I).max()))
    if np.linalg.eigvalsh(I).min() < -1e-9 * scale:
        raise ValueError(
            f"{what}: the inertia tensor must be positive definite (or zero), got eigenvalues "
            f"{np.linalg.eigvalsh(I).tolist()}"
        )
    T = _origin(inertial.find("origin"), what)
    R = T[:3, :3]
    return m, T[:3, 3], R @ I @ R.T


class _Body:
    """Mass, first moment and inertia about the link frame's origin, summed over rigid parts."""

    def __init__(self) -> None:
        self.m, self.s, self.I = 0.0, np.zeros(3), np.zeros((3, 3))

    def add(self, T: np.ndarray, m: float, c: np.ndarray, I_c: np.ndarray) -> None:
        R, t = T[:3, :3], T[:3, 3]
        c_w = R @ c + t
        self.m += m
        self.s += m * c_w
        self.I += R @ I_c @ R.T + m * (float(c_w @ c_w) * np.eye(3) - np.outer(c_w, c_w))

    def com_inertia(self) -> tuple[np.ndarray, np.ndarray]:
        if self.m <= 0:  # no mass: a pure rotational inertia (the PUMA's link 1), the same about any point
            return np.zeros(3), self.I
        c = self.s / self.m
        return c, self.I - self.m * (float(c @ c) * np.eye(3) - np.outer(c, c))


def _link_of(joint: ET.Element, role: str) -> str:
    """Returns the link named by a joint's ``<parent>`` or ``<child>`` (checked when read)."""
    elem = joint.find(role)
    return str(elem.get("link")) if elem is not None else ""


def _read(path_or_xml: Any) -> tuple[ET.Element, str]:
    text = str(path_or_xml)
    if isinstance(path_or_xml, str) and text.lstrip().startswith("<"):
        source = "URDF text"
        try:
            return ET.fromstring(text), source
        except ET.ParseError as err:
            raise ValueError(f"{source}: not XML ({err})") from None
    path = Path(path_or_xml)
    source = str(path)
    if not path.is_file():
        raise ValueError(f"{source}: no such URDF file")
    try:
        return ET.parse(path).getroot(), source
    except ET.ParseError as err:
        raise ValueError(f"{source}: not XML ({err})") from None


def from_urdf(
    path_or_xml: Any,
    base_link: str | None = None,
    tip_link: str | None = None,
    *,
    armature: Any = ARMATURE,
    q_nominal: Any = None,
) -> Robot:
    """Returns the ``Robot`` of the serial chain from ``base_link`` to ``tip_link`` of a URDF.

    ``path_or_xml`` is a file path or the URDF text itself. ``base_link`` defaults to the root
    link, ``tip_link`` to the single leaf below the base (a ValueError names the candidates when
    there are several). The base link's frame is the world frame (``base`` identity, gravity
    −9.81 m/s² along its z) and the tip link's frame is the tool.

    Revolute, continuous and prismatic joints become the robot's joints (``<limit>`` into
    ``qlim``, ``velocity_limit``, ``effort_limit``; a continuous joint's ``qlim`` is ±π;
    ``<dynamics damping friction>`` into ``viscous`` and ``coulomb``); fixed joints fold into
    their neighbours; ``<inertial>`` (its origin's xyz and rpy) into each link's mass, centre of
    mass and inertia, links without one are massless. ``armature`` (scalar or one per joint, kg
    m² or kg) is the reflected rotor inertia URDF does not carry: by default the presets'
    estimate, 0.1 (``ARMATURE``). ``q_nominal`` defaults to the middle of the limits.

    Raises ValueError naming the file and the joint or link: a missing file, not XML, no chain
    between the links, a link with two parents, an unknown or refused joint type (floating,
    planar, ``<mimic>`` on the chain), a zero or non-unit axis, a negative mass, an inertia
    that is not positive definite.
    """
    root, source = _read(path_or_xml)
    if root.tag != "robot":
        raise ValueError(f"{source}: not a URDF (root element <{root.tag}>, expected <robot>)")
    links = {str(link.get("name")): link for link in root.findall("link")}
    joints = root.findall("joint")
    parent_of: dict[str, ET.Element] = {}
    children: dict[str, list[ET.Element]] = {name: [] for name in links}
    for joint in joints:
        name = joint.get("name")
        p, c = _link_of(joint, "parent"), _link_of(joint, "child")
        for role, link_name in (("parent", p), ("child", c)):
            if link_name not in links:
                raise ValueError(f"{source}: joint {name!r}: {role} link {link_name!r} is not a <link>")
        if c in parent_of:
            raise ValueError(
                f"{source}: link {c!r} is the child of two joints ({parent_of[c].get('name')!r} and "
                f"{name!r}): not a tree"
            )
        parent_of[c] = joint
        children[p].append(joint)
    roots = [name for name in links if name not in parent_of]
    if base_link is None:
        if len(roots) != 1:
            raise ValueError(f"{source}: {len(roots)} root links {roots}: give base_link")
        base_link = roots[0]
    if base_link not in links:
        raise ValueError(f"{source}: base_link {base_link!r} is not a link (links: {sorted(links)})")
    if tip_link is None:
        leaves, stack = [], [base_link]
        while stack:
            name = stack.pop()
            below = [str(j.find("child").get("link")) for j in children[name]]  # type: ignore[union-attr]
            stack.extend(below)
            if not below:
                leaves.append(name)
        if len(leaves) != 1:
            raise ValueError(
                f"{source}: the chain below {base_link!r} branches, {len(leaves)} leaf links "
                f"{sorted(leaves)}: give tip_link"
            )
        tip_link = leaves[0]
    if tip_link not in links:
        raise ValueError(f"{source}: tip_link {tip_link!r} is not a link (links: {sorted(links)})")
    path: list[ET.Element] = []
    name = tip_link
    while name != base_link:
        if name not in parent_of:
            raise ValueError(f"{source}: no chain from link {base_link!r} to link {tip_link!r}")
        path.append(parent_of[name])
        name = _link_of(parent_of[name], "parent")
    path.reverse()
    on_chain = {base_link} | {str(j.find("child").get("link")) for j in path}  # type: ignore[union-attr]

    placements, axes, kinds, qlim, vel, eff, damping, friction, bodies = ([] for _ in range(9))
    T_acc = np.eye(4)  # the pose of the current link in the last moving joint's child frame
    current: _Body | None = None  # the chain link being built (None: still fixed to the base)

    def attach(link_name: str, T: np.ndarray, skip: set[str]) -> None:
        """Adds link ``link_name`` (at pose T in the current body) and its off-chain subtree."""
        if current is None:
            return
        what = f"{source}: link {link_name!r}"
        current.add(T, *_inertial(links[link_name], what))
        for j in children[link_name]:
            child = _link_of(j, "child")
            if child not in skip:
                attach(child, T @ _origin(j.find("origin"), f"{source}: joint {j.get('name')!r}"), skip)

    for joint in path:
        jname = joint.get("name")
        what = f"{source}: joint {jname!r}"
        kind = joint.get("type")
        child = _link_of(joint, "child")
        T_origin = _origin(joint.find("origin"), what)
        if kind in REFUSED:
            raise ValueError(f"{what}: {kind} joints are not supported (a serial arm has one-DOF joints)")
        if kind != "fixed" and kind not in MOVING:
            raise ValueError(
                f"{what}: unknown joint type {kind!r} (allowed: fixed, revolute, continuous, prismatic)"
            )
        if joint.find("mimic") is not None:
            raise ValueError(f"{what}: <mimic> joints are not supported on the chain")
        if kind == "fixed":
            T_acc = T_acc @ T_origin
        else:
            u = _floats(
                joint.find("axis").get("xyz") if joint.find("axis") is not None else None,  # type: ignore[union-attr]
                3,
                f"{what} <axis xyz>",
                (1.0, 0.0, 0.0),
            )
            norm = float(np.linalg.norm(u))
            if abs(norm - 1.0) > 1e-6:
                raise ValueError(
                    f"{what}: <axis xyz> must be a unit vector, got {u.tolist()} (|u| = {norm:g})"
                )
            placements.append(T_acc @ T_origin)
            axes.append(u / norm)
            kinds.append(MOVING[kind])
            limit = joint.find("limit")
            if kind == "continuous":
                qlim.append((-math.pi, math.pi))
            else:
                if limit is None:
                    raise ValueError(f"{what}: a {kind} joint needs <limit lower upper>")
                low, high = _number(limit, "lower", what, 0.0), _number(limit, "upper", what, 0.0)
                if low > high:
                    raise ValueError(f"{what}: <limit> lower {low} > upper {high}")
                qlim.append((low, high))
            v, e = _number(limit, "velocity", what, math.inf), _number(limit, "effort", what, math.inf)
            vel.append(v if v > 0 else math.inf)
            eff.append(e if e > 0 else math.inf)
            dyn = joint.find("dynamics")
            damping.append(_number(dyn, "damping", what, 0.0))
            friction.append(_number(dyn, "friction", what, 0.0))
            current = _Body()
            bodies.append(current)
            T_acc = np.eye(4)
        attach(child, T_acc, on_chain)
    if not placements:
        raise ValueError(f"{source}: no moving joint between link {base_link!r} and link {tip_link!r}")
    n = len(placements)
    coms, inertias = zip(*(b.com_inertia() for b in bodies))
    qlim_arr = np.array(qlim)
    if q_nominal is None:
        q_nominal = qlim_arr.mean(axis=1)
    for field, values in (("damping", damping), ("friction", friction)):
        if any(v < 0 for v in values):
            raise ValueError(f"{source}: <dynamics {field}> must be >= 0, got {values}")
    return from_joints(
        np.stack(placements),
        np.stack(axes),
        [b.m for b in bodies],
        np.stack(coms),
        np.stack(inertias),
        joints=kinds,
        tool=T_acc,
        qlim=qlim_arr,
        velocity_limit=vel,
        effort_limit=eff,
        armature=np.broadcast_to(np.asarray(armature, dtype=float), (n,))
        if np.ndim(armature) == 0
        else armature,
        viscous=damping,
        coulomb=np.stack([np.array(friction), -np.array(friction)], axis=1),
        q_nominal=q_nominal,
        name=str(root.get("name") or "robot"),
    )
