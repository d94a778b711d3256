"""Generator of ``pinocchio_reference.json`` (a record; not run by the test suite).

Independent oracle data for ``jaxforce.from_urdf`` and the joint model's physics, produced with
Pinocchio's own URDF loader in a virtualenv of its own (Pinocchio is no dependency of jaxforce):

    python3 -m venv /path/to/oracle-venv
    /path/to/oracle-venv/bin/pip install pin example-robot-data     # pin 4.1.0, 6.0.0 were used
    /path/to/oracle-venv/bin/python tests/data/make_pinocchio_reference.py

For each vendored URDF in ``tests/data/urdf/`` (``ARMS``: file, base link, tip link) Pinocchio
builds the whole tree (``buildModelFromUrdf``), then locks every joint off the chain from the base
to the tip at its neutral position (``buildReducedModel``: what ``from_urdf`` does with side
branches). For ``N_STATES`` random states (q uniform within the limits, ±π for continuous
joints; q̇, q̈ standard normal; a tool wrench of normal force components (N) and moments (N m))
it writes the tip frame's pose (``fk``), its Jacobian in LOCAL_WORLD_ALIGNED axes (rows [v; ω]:
``jacobian``), the joint-space inertia (``crba``, symmetrised: ``M``), ``rnea(q, q̇, q̈)``,
the gravity torque (``computeGeneralizedGravity``) and ``rnea`` with the tool wrench
``f_tip`` that the tool exerts on the environment: Pinocchio's ``fext`` on the last joint is
the opposite wrench, moved from the tool point into that joint's frame. Pinocchio has no rotor
inertia or friction here: the test builds its robots with ``armature=0`` and compares the
frictionless torques.
"""

import json
import os
import re

import numpy as np
import pinocchio as pin

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "pinocchio_reference.json")
N_STATES = 20
# name: (file under urdf/, base link, tip link)
ARMS = {
    "ur5": ("ur5.urdf", "world", "tool0"),
    "panda": ("panda.urdf", "panda_link0", "panda_hand_tcp"),
    "kinova": ("kinova.urdf", "base", "j2s6s200_end_effector"),
    "xarm7": ("xarm7.urdf", "world", "link_eef"),
    "z1": ("z1.urdf", "world", "gripperStator"),
    "so100": ("so100.urdf", "base", "gripper"),
    "rpr": ("rpr.urdf", "base", "tip"),
}


def chain_joints(model, tip_frame):
    """Returns the ids of the joints from the root to the tip frame's parent joint."""
    ids, j = [], model.frames[tip_frame].parentJoint
    while j > 0:
        ids.append(j)
        j = model.parents[j]
    return ids[::-1]


def _rename_clashing_joints(text):
    """Returns the URDF text with each joint named like a link renamed ``<name>__joint``: Pinocchio
    4.1's buildReducedModel refuses a frame name held by both (the SO-100's "gripper")."""
    links = set(re.findall(r'<link\s+name="([^"]+)"', text))
    for name in set(re.findall(r'<joint\s+name="([^"]+)"', text)) & links:
        text = text.replace(f'<joint name="{name}"', f'<joint name="{name}__joint"')
    return text


def to_pin_q(model, theta):
    """Returns Pinocchio's configuration of joint values theta (continuous joints: cos, sin)."""
    q = []
    for j, t in zip(model.joints[1:], theta):
        q.extend([np.cos(t), np.sin(t)] if j.nq == 2 else [t])
    return np.array(q)


def arm_record(name, file, base, tip, rng):
    with open(os.path.join(HERE, "urdf", file)) as f:
        full = pin.buildModelFromXML(_rename_clashing_joints(f.read()))
    tip_full = full.getFrameId(tip, pin.BODY)
    keep = set(chain_joints(full, tip_full))
    lock = [j for j in range(1, full.njoints) if j not in keep]
    model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
    if base != full.frames[0].name and base not in ("world",):
        base_frame = model.getFrameId(base, pin.BODY)
        assert model.frames[base_frame].parentJoint == 0, "the base must be fixed to the root"
        oMb = model.frames[base_frame].placement
        assert np.allclose(oMb.homogeneous, np.eye(4)), f"{name}: base {base} is not at the root"
    data = model.createData()
    fid = model.getFrameId(tip, pin.BODY)
    n = model.nv
    lower, upper = [], []
    for j in model.joints[1:]:
        if j.nq == 2:
            lower.append(-np.pi)
            upper.append(np.pi)
        else:
            lower.append(model.lowerPositionLimit[j.idx_q])
            upper.append(model.upperPositionLimit[j.idx_q])
    states = []
    for _ in range(N_STATES):
        theta = rng.uniform(lower, upper)
        qd, qdd = rng.normal(size=n), rng.normal(size=n)
        f_tip = np.concatenate([rng.normal(0, 10, 3), rng.normal(0, 1, 3)])
        q = to_pin_q(model, theta)
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        oMt = data.oMf[fid]
        J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        tau = pin.rnea(model, data, q, qd, qdd).copy()
        g = pin.computeGeneralizedGravity(model, data, q).copy()
        # the environment pushes on the tool with -f_tip at the tool point: as a wrench about the
        # world origin, then in the frame of the tip's parent joint
        F, N = -f_tip[:3], -f_tip[3:]
        wrench_world = pin.Force(F, N + np.cross(oMt.translation, F))
        fext = [pin.Force.Zero() for _ in range(model.njoints)]
        jt = model.frames[fid].parentJoint
        fext[jt] = data.oMi[jt].actInv(wrench_world)
        tau_f = pin.rnea(model, data, q, qd, qdd, fext).copy()
        states.append(
            {
                "q": theta.tolist(),
                "qd": qd.tolist(),
                "qdd": qdd.tolist(),
                "f_tip": f_tip.tolist(),
                "fk": oMt.homogeneous.tolist(),
                "jacobian": np.asarray(J).tolist(),
                "M": np.asarray(M).tolist(),
                "rnea": tau.tolist(),
                "gravity": g.tolist(),
                "rnea_f_tip": tau_f.tolist(),
            }
        )
    return {
        "file": file,
        "base_link": base,
        "tip_link": tip,
        "n": n,
        "joints": [model.names[j] for j in range(1, model.njoints)],
        "locked": [full.names[j] for j in lock],
        "states": states,
    }


def main():
    rng = np.random.default_rng(20261221)
    out = {
        "generator": "tests/data/make_pinocchio_reference.py",
        "pinocchio": pin.__version__,
        "n_states": N_STATES,
        "arms": {name: arm_record(name, *spec, rng) for name, spec in ARMS.items()},
    }
    with open(OUT, "w") as f:
        json.dump(out, f)
        f.write("\n")
    for name, arm in out["arms"].items():
        print(name, arm["n"], "joints", arm["joints"], "locked", arm["locked"])
    print("wrote", OUT)


if __name__ == "__main__":
    main()
