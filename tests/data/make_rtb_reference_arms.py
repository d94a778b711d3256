"""Generator of ``ur5_panda_rtb_reference.json`` (a record; not run by the test suite).

Independent oracle data for the jaxforce UR5 and Panda physics, produced with Robotics Toolbox
for Python (RTB) in a virtualenv of its own (the toolbox is no dependency of the package):

    python3 -m venv /path/to/rtb-venv
    /path/to/rtb-venv/bin/pip install roboticstoolbox-python      # 1.5.0 was used
    /path/to/rtb-venv/bin/python tests/data/make_rtb_reference_arms.py

Models: ``rtb.models.DH.UR5()`` (standard DH, point-mass links) and ``rtb.models.DH.Panda()``
(modified DH, 7 joints, full inertia tensors, tool = Tz(0.103) Rz(-pi/4)) exactly as shipped:
no motor inertia (Jm = 0), no friction (B = Tc = 0, checked). The UR5's M(q) is singular.

Besides writing the data, the script cross-checks RTB against a small independent numpy
implementation (DH forward kinematics in both conventions, geometric Jacobian of the tool point,
M(q) from COM Jacobians with full inertia tensors, gravity from the potential energy) and the C
``frne`` against RTB's pure-Python ``rne_python``; it fails loudly if they disagree. It also
establishes the frame of ``fext`` (see the notes written into the file).
"""

import json
import os

import numpy as np
import roboticstoolbox as rtb

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "ur5_panda_rtb_reference.json")
N_STATES = 10


def check_model(robot):
    for L in robot.links:
        assert L.Jm == 0.0 and L.B == 0.0 and np.all(np.asarray(L.Tc) == 0.0), (L.Jm, L.B, L.Tc)
        assert L.isrevolute and L.offset == 0.0
    assert np.allclose(robot.base.A, np.eye(4))


# ---------------------------------------------------------------------------
# Independent numpy implementation (from the link parameters), for cross-checks.
def link_transform(L, theta):
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(L.alpha), np.sin(L.alpha)
    if L.mdh:  # Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i) Tz(d_i)
        return np.array(
            [
                [ct, -st, 0, L.a],
                [ca * st, ca * ct, -sa, -sa * L.d],
                [sa * st, sa * ct, ca, ca * L.d],
                [0, 0, 0, 1.0],
            ]
        )
    return np.array(
        [
            [ct, -st * ca, st * sa, L.a * ct],
            [st, ct * ca, -ct * sa, L.a * st],
            [0, sa, ca, L.d],
            [0, 0, 0, 1.0],
        ]
    )


def frames(robot, q):
    T = [robot.base.A]
    for L, qi in zip(robot.links, q):
        T.append(T[-1] @ link_transform(L, qi))
    return T  # T[0] = base, T[i] = frame i


def joint_axes(robot, T):
    first = 1 if robot.links[0].mdh else 0
    return [(T[first + j][:3, 2], T[first + j][:3, 3]) for j in range(robot.n)]


def my_jacobian(robot, q, point):
    """Geometric Jacobian [v; omega] of a point given as point(T) (world frame)."""
    T = frames(robot, q)
    p = point(T)
    J = np.zeros((6, robot.n))
    for j, (z, o) in enumerate(joint_axes(robot, T)):
        J[:3, j] = np.cross(z, p - o)
        J[3:, j] = z
    return J


def my_inertia(robot, q):
    T = frames(robot, q)
    M = np.zeros((robot.n, robot.n))
    axes = joint_axes(robot, T)
    for i, L in enumerate(robot.links):
        R, p = T[i + 1][:3, :3], T[i + 1][:3, 3]
        pc = p + R @ np.asarray(L.r, float)
        Jv, Jw = np.zeros((3, robot.n)), np.zeros((3, robot.n))
        for j in range(i + 1):
            z, o = axes[j]
            Jv[:, j] = np.cross(z, pc - o)
            Jw[:, j] = z
        M += L.m * Jv.T @ Jv + Jw.T @ (R @ np.asarray(L.I) @ R.T) @ Jw
    return M


def my_potential(robot, q):
    T = frames(robot, q)
    g = np.asarray(robot.gravity, float)
    return -sum(
        L.m * g @ (T[i + 1][:3, 3] + T[i + 1][:3, :3] @ np.asarray(L.r, float))
        for i, L in enumerate(robot.links)
    )


def num_grad(f, q, h=1e-6):
    out = []
    for k in range(len(q)):
        e = np.zeros(len(q))
        e[k] = h
        out.append((f(q + e) - f(q - e)) / (2 * h))
    return np.array(out)


def make(robot, rng, maxerr):
    check_model(robot)
    n = robot.n
    qlim = np.asarray(robot.qlim, float)

    def track(name, a, b):
        e = float(np.max(np.abs(np.asarray(a) - np.asarray(b))))
        key = f"{robot.name}: {name}"
        maxerr[key] = max(maxerr.get(key, 0.0), e)

    states = []
    for _ in range(N_STATES):
        q = rng.uniform(qlim[0], qlim[1])
        qd = rng.uniform(-2, 2, n)
        qdd = rng.uniform(-2, 2, n)
        w = rng.uniform(-20, 20, 6)

        fk = robot.fkine(q).A
        J0 = robot.jacob0(q)
        M = robot.inertia(q)
        tau = robot.rne(q, qd, qdd)
        g = robot.gravload(q)
        cqd = robot.coriolis(q, qd) @ qd
        tau_w = robot.rne(q, qd, qdd, fext=w)

        T = frames(robot, q)
        Rn, pn = T[n][:3, :3], T[n][:3, 3]
        p_tool = fk[:3, 3]
        # fext = [f; m] is in frame n, the moment about the frame-n origin (no tool); as the
        # wrench on the environment in the world frame with the moment about the tool point:
        force = Rn @ w[:3]
        f_tip = np.r_[force, Rn @ w[3:] - np.cross(p_tool - pn, force)]

        track("rne C vs rne_python", tau, robot.rne_python(q, qd, qdd))
        track("rne_wrench C vs rne_python", tau_w, robot.rne_python(q, qd, qdd, fext=w))
        track("rne vs M qdd + C qd + g", tau, M @ qdd + cqd + g)
        track(
            "rne_wrench - rne vs J0(frame n origin).T @ [Rn f; Rn m]",
            tau_w - tau,
            my_jacobian(robot, q, lambda T: T[n][:3, 3]).T @ np.r_[Rn @ w[:3], Rn @ w[3:]],
        )
        track("rne_wrench - rne vs jacob0.T @ f_tip", tau_w - tau, J0.T @ f_tip)
        track("fk vs numpy DH with tool", fk, T[n] @ robot.tool.A)
        track(
            "jacob0 vs numpy (tool point)", J0, my_jacobian(robot, q, lambda T: (T[n] @ robot.tool.A)[:3, 3])
        )
        track("inertia vs numpy COM Jacobians", M, my_inertia(robot, q))
        track("gravload vs dV/dq (num)", g, num_grad(lambda q: my_potential(robot, q), q))

        states.append(
            dict(
                q=q.tolist(),
                qd=qd.tolist(),
                qdd=qdd.tolist(),
                w=w.tolist(),
                f_tip=f_tip.tolist(),
                fk=fk.tolist(),
                jacob0=J0.tolist(),
                inertia=M.tolist(),
                rne=tau.tolist(),
                gravload=g.tolist(),
                coriolis_qd=cqd.tolist(),
                rne_wrench=tau_w.tolist(),
            )
        )
    return dict(
        model=f"rtb.models.DH.{robot.name}()",
        n=n,
        mdh=bool(robot.links[0].mdh),
        tool=robot.tool.A.tolist(),
        qr=np.asarray(robot.qr, float).tolist(),
        states=states,
    )


def main():
    rng = np.random.default_rng(0)
    maxerr = {}
    robots = {
        "UR5": make(rtb.models.DH.UR5(), rng, maxerr),
        "Panda": make(rtb.models.DH.Panda(), rng, maxerr),
    }
    tol = {k: 1e-7 for k in maxerr if "dV/dq" in k}
    for k, e in maxerr.items():
        print(f"{k:70s} max abs err {e:.3e}")
        assert e < tol.get(k, 1e-10), (k, e)

    notes = {
        "frames": "All quantities in the world frame (base = identity for both). fk is the tool "
        "pose (frame n composed with robot.tool; the Panda's tool is Tz(0.103) Rz(-pi/4)), "
        "jacob0 the geometric Jacobian [v; omega] of the tool point.",
        "dynamics": "Toolbox models as shipped: Jm = 0 (no armature), no friction. rne/gravload "
        "are the actuator torques, tau = M qdd + C qd + g(q), gravity [0, 0, -9.81]. "
        "coriolis_qd = coriolis(q, qd) @ qd. The UR5 has point-mass links, so its "
        "inertia matrix is singular.",
        "fext": "rne(q, qd, qdd, fext=w): w = [f; m] is expressed in frame n (the last link frame, "
        "WITHOUT the tool transform), the moment about the frame-n origin, and is the wrench "
        "the robot exerts on the environment: rne_wrench - rne = J_n^T [Rn f; Rn m] with J_n "
        "the world-frame Jacobian of the frame-n origin (verified). f_tip is the same wrench "
        "in jaxforce's convention (world frame, moment about the TOOL point): "
        "f_tip = [Rn f; Rn m - (p_tool - p_n) x Rn f], so rne_wrench = rne + jacob0^T f_tip.",
        "random_states": "numpy.random.default_rng(0); UR5 first, then Panda; per state, in this "
        "order: q = U(qlim), qd = U(-2,2,n), qdd = U(-2,2,n), w = U(-20,20,6).",
        "cross_checks_max_abs_err": maxerr,
    }
    data = dict(
        source=dict(
            package="roboticstoolbox-python",
            version=rtb.__version__,
            numpy=np.__version__,
            generator="tests/data/make_rtb_reference_arms.py",
        ),
        notes=notes,
        robots=robots,
    )
    with open(OUT, "w") as fh:
        json.dump(data, fh, indent=1)
    print("wrote", OUT, os.path.getsize(OUT), "bytes")


if __name__ == "__main__":
    main()
