"""Generator of ``puma560_rtb_reference.json`` (a record; not run by the test suite).

Independent oracle data for the jaxforce PUMA 560 physics, produced with
Robotics Toolbox for Python (RTB) in a scratch virtualenv outside the repo:

    python3 -m venv /tmp/rtbenv
    /tmp/rtbenv/bin/pip install roboticstoolbox-python      # 1.5.0 was used
    /tmp/rtbenv/bin/python tests/data/make_rtb_reference.py

Model: ``rtb.models.DH.Puma560()`` with the first link's d set to 0 (base
frame = shoulder frame, docs/model.md "The robot") and friction removed
(``nofriction(coulomb=True, viscous=True)``).  Everything else is the toolbox
model as shipped.

Besides writing the data, the script cross-checks RTB against a small
independent numpy implementation (DH forward kinematics, geometric Jacobian,
M(q) from COM Jacobians, gravity from potential energy, Coriolis from
Christoffel symbols of M, the tool wrench as J_e^T w) and the C ``frne``
against RTB's pure-Python ``rne_python``; it fails loudly if they disagree.
"""

import json
import os
from math import pi

import numpy as np
import roboticstoolbox as rtb

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "puma560_rtb_reference.json")

# ---------------------------------------------------------------------------
# docs/model.md "The robot", typed in by hand for the parameter comparison and for
# the independent cross-check implementation below.
MODEL = dict(
    a=[0, 0.4318, 0.0203, 0, 0, 0],
    d=[0, 0, 0.15005, 0.4318, 0, 0],
    alpha=[pi / 2, 0, -pi / 2, pi / 2, -pi / 2, 0],
    offset=[0, 0, 0, 0, 0, 0],
    m=[0, 17.4, 4.8, 0.82, 0.34, 0.09],
    r=[
        [0, 0, 0],
        [-0.3638, 0.006, 0.2275],
        [-0.0203, -0.0141, 0.070],
        [0, 0.019, 0],
        [0, 0, 0],
        [0, 0, 0.032],
    ],
    I=[
        [0, 0.35, 0],
        [0.13, 0.524, 0.539],
        [0.066, 0.086, 0.0125],
        [1.8e-3, 1.3e-3, 1.8e-3],
        [0.3e-3, 0.4e-3, 0.3e-3],
        [0.15e-3, 0.15e-3, 0.04e-3],
    ],
    Jm=[200e-6, 200e-6, 200e-6, 33e-6, 33e-6, 33e-6],
    G=[-62.6111, 107.815, -53.7063, 76.0364, 71.923, 76.686],
    gravity=[0, 0, -9.81],
    qn=[0, pi / 4, pi, 0, pi / 4, 0],
)


def build_models():
    base = rtb.models.DH.Puma560()
    stock_d1 = float(base.links[0].d)
    base.links[0].d = 0.0
    robot = base.nofriction(coulomb=True, viscous=True)
    for L in robot.links:
        assert L.B == 0.0 and np.all(np.asarray(L.Tc) == 0.0), (L.B, L.Tc)
    assert robot.links[0].d == 0.0
    noarm = robot.nofriction(coulomb=True, viscous=True)  # a fresh copy
    for L in noarm.links:
        L.Jm = 0.0
    assert all(L.Jm == 0.0 for L in noarm.links)
    assert all(L.Jm != 0.0 for L in robot.links)
    return robot, noarm, stock_d1, base


def compare_params(robot):
    """Return a list of human-readable differences RTB vs docs/model.md."""
    diffs = []
    got = dict(
        a=[L.a for L in robot.links],
        d=[L.d for L in robot.links],
        alpha=[L.alpha for L in robot.links],
        offset=[L.offset for L in robot.links],
        m=[L.m for L in robot.links],
        r=[list(np.asarray(L.r).ravel()) for L in robot.links],
        I=[list(np.diag(L.I)) for L in robot.links],
        Jm=[L.Jm for L in robot.links],
        G=[L.G for L in robot.links],
        gravity=list(robot.gravity),
        qn=list(robot.qn),
    )
    for k, want in MODEL.items():
        g = np.asarray(got[k], float)
        w = np.asarray(want, float)
        if g.shape != w.shape or not np.array_equal(g, w):
            if g.shape == w.shape and np.allclose(g, w, rtol=0, atol=1e-15):
                continue
            diffs.append(f"{k}: RTB {g.tolist()} vs MODEL {w.tolist()}")
    for i, L in enumerate(robot.links):
        Imat = np.asarray(L.I)
        if np.any(Imat - np.diag(np.diag(Imat))):
            diffs.append(f"link {i + 1} inertia has off-diagonal terms: {Imat.tolist()}")
        if L.sigma != 0 or L.mdh:
            diffs.append(f"link {i + 1} is not a revolute standard-DH link")
    if not np.allclose(robot.base.A, np.eye(4)) or not np.allclose(robot.tool.A, np.eye(4)):
        diffs.append("base or tool transform is not identity")
    return diffs


# ---------------------------------------------------------------------------
# Independent numpy implementation (docs/model.md parameters), for cross-checks.
def dh(theta, d, a, alpha):
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array(
        [[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d], [0, 0, 0, 1.0]]
    )


def frames(q):
    T = [np.eye(4)]
    for i in range(6):
        T.append(T[-1] @ dh(q[i], MODEL["d"][i], MODEL["a"][i], MODEL["alpha"][i]))
    return T  # T[0] = base, T[i] = frame i


def my_jacob0(q):
    T = frames(q)
    pe = T[6][:3, 3]
    J = np.zeros((6, 6))
    for j in range(6):
        z, o = T[j][:3, 2], T[j][:3, 3]
        J[:3, j] = np.cross(z, pe - o)
        J[3:, j] = z
    return J


def my_inertia(q, armature=True):
    T = frames(q)
    M = np.zeros((6, 6))
    for i in range(6):
        R, p = T[i + 1][:3, :3], T[i + 1][:3, 3]
        pc = p + R @ np.asarray(MODEL["r"][i], float)
        Jv, Jw = np.zeros((3, 6)), np.zeros((3, 6))
        for j in range(i + 1):
            z, o = T[j][:3, 2], T[j][:3, 3]
            Jv[:, j] = np.cross(z, pc - o)
            Jw[:, j] = z
        Ib = R @ np.diag(MODEL["I"][i]) @ R.T
        M += MODEL["m"][i] * Jv.T @ Jv + Jw.T @ Ib @ Jw
    if armature:
        M += np.diag(np.asarray(MODEL["Jm"]) * np.asarray(MODEL["G"]) ** 2)
    return M


def my_potential(q):
    T = frames(q)
    g = np.asarray(MODEL["gravity"], float)
    V = 0.0
    for i in range(6):
        R, p = T[i + 1][:3, :3], T[i + 1][:3, 3]
        pc = p + R @ np.asarray(MODEL["r"][i], float)
        V -= MODEL["m"][i] * g @ pc
    return V


def num_grad(f, q, h=1e-6):
    out = []
    for k in range(6):
        e = np.zeros(6)
        e[k] = h
        out.append((f(q + e) - f(q - e)) / (2 * h))
    return np.array(out)  # out[k] = df/dq_k


def my_coriolis_qd(q, qd):
    dM = num_grad(my_inertia, q)  # dM[k] = dM/dq_k
    # c_i = sum_jk (dM_ij/dq_k - 0.5 dM_jk/dq_i) qd_j qd_k
    term1 = np.einsum("kij,j,k->i", dM, qd, qd)
    term2 = 0.5 * np.einsum("ijk,j,k->i", dM, qd, qd)
    return term1 - term2


def main():
    robot, noarm, stock_d1, stock = build_models()
    diffs = compare_params(robot)
    rng = np.random.default_rng(0)

    states = []
    maxerr = {}

    def track(name, a, b):
        e = float(np.max(np.abs(np.asarray(a) - np.asarray(b))))
        maxerr[name] = max(maxerr.get(name, 0.0), e)

    for _ in range(20):
        q = rng.uniform(-pi, pi, 6)
        qd = rng.uniform(-2, 2, 6)
        qdd = rng.uniform(-2, 2, 6)
        w = rng.uniform(-20, 20, 6)

        fk = robot.fkine(q).A
        J0 = robot.jacob0(q)
        Je = robot.jacobe(q)
        M = robot.inertia(q)
        tau = robot.rne(q, qd, qdd)
        g = robot.gravload(q)
        cqd = robot.coriolis(q, qd) @ qd
        tau_w = robot.rne(q, qd, qdd, fext=w)
        M0 = noarm.inertia(q)
        tau0 = noarm.rne(q, qd, qdd)

        R = fk[:3, :3]
        w_base = np.r_[R @ w[:3], R @ w[3:]]

        # --- RTB self-consistency and C vs pure-Python rne
        track("rne C vs rne_python", tau, robot.rne_python(q, qd, qdd))
        track("rne_wrench C vs rne_python", tau_w, robot.rne_python(q, qd, qdd, fext=w))
        track("rne vs M qdd + C qd + g", tau, M @ qdd + cqd + g)
        track(
            "rne_noarm vs rne - JmG^2 qdd",
            tau0,
            tau - np.asarray(MODEL["Jm"]) * np.asarray(MODEL["G"]) ** 2 * qdd,
        )
        # --- fext convention
        track("rne_wrench - rne vs jacobe.T @ w", tau_w - tau, Je.T @ w)
        track("rne_wrench - rne vs jacob0.T @ w_base", tau_w - tau, J0.T @ w_base)
        # --- independent implementation
        T = frames(q)
        track("fk vs numpy DH", fk, T[6])
        track("jacob0 vs numpy", J0, my_jacob0(q))
        track("inertia vs numpy COM Jacobians", M, my_inertia(q))
        track("inertia_noarm vs numpy", M0, my_inertia(q, armature=False))
        track("gravload vs dV/dq (num)", g, num_grad(my_potential, q))
        track("coriolis_qd vs Christoffel(num dM)", cqd, my_coriolis_qd(q, qd))

        states.append(
            dict(
                q=q.tolist(),
                qd=qd.tolist(),
                qdd=qdd.tolist(),
                w=w.tolist(),
                w_base=w_base.tolist(),
                fk=fk.tolist(),
                jacob0=J0.tolist(),
                jacobe=Je.tolist(),
                inertia=M.tolist(),
                rne=tau.tolist(),
                gravload=g.tolist(),
                coriolis_qd=cqd.tolist(),
                rne_wrench=tau_w.tolist(),
                inertia_noarm=M0.tolist(),
                rne_noarm=tau0.tolist(),
            )
        )

    tol = {"gravload vs dV/dq (num)": 1e-7, "coriolis_qd vs Christoffel(num dM)": 1e-5}
    for k, e in maxerr.items():
        print(f"{k:45s} max abs err {e:.3e}")
        assert e < tol.get(k, 1e-10), (k, e)

    # gravity sign: gravload is the torque the joints must apply to hold the
    # arm still; at qz the upper arm is horizontal, so joint 2 must push up.
    g_qz = robot.gravload(robot.qz)
    qn = np.asarray(robot.qn, float)
    fk_qz = robot.fkine(robot.qz).A
    fk_qn = robot.fkine(qn).A
    assert np.allclose(fk_qn, robot.fkine(np.asarray(MODEL["qn"])).A, atol=1e-12)

    notes = {
        "frames": "All quantities in the base frame = shoulder frame (RTB Puma560 with "
        f"links[0].d set from {stock_d1:.5f} to 0). Standard DH, tool = base = identity; "
        "fk is the pose of frame 6 (wrist centre, no tool offset).",
        "jacob0": "Geometric Jacobian in the base frame, rows [v; omega], v of the frame-6 origin.",
        "jacobe": "Geometric Jacobian in the end-effector (frame 6) frame, rows [v; omega]: "
        "jacobe = blkdiag(R^T, R^T) @ jacob0 with R = fk[:3,:3].",
        "gravity": "robot.gravity = [0, 0, -9.81] (acceleration of gravity, base frame, z up). "
        "rne/gravload return the joint torques the ACTUATORS must supply, i.e. "
        "tau = M qdd + C qd + g(q) with g(q) = dV/dq, V = -sum m_i gravity.p_ci. "
        f"gravload(qz) = {np.round(g_qz, 6).tolist()} (joint 2 > 0: it holds the upper arm up).",
        "armature": "inertia and rne include Jm*G^2 on the diagonal / Jm*G^2*qdd "
        "(rne_python adds link.G**2 * link.Jm * qdd). The *_noarm fields use a copy "
        "with every link's Jm = 0.",
        "friction": "Removed: nofriction(coulomb=True, viscous=True); B = Tc = 0 on every link "
        "(checked). coriolis() strips friction itself as well.",
        "coriolis_qd": "robot.coriolis(q, qd) @ qd, equal to rne(q, qd, 0) with gravity 0.",
        "fext": "rne(q, qd, qdd, fext=w): w = [f; n] is expressed in the END-EFFECTOR frame "
        "(frame 6, moment about the frame-6 origin) and is the wrench the robot EXERTS "
        "ON the environment (it seeds the backward recursion as f_{n+1}, n_{n+1}, the "
        "force of link n on the 'next link'). Hence rne_wrench = rne + jacobe(q).T @ w "
        "= rne + jacob0(q).T @ w_base with w_base = [R f; R n], R = fk[:3,:3] "
        "(verified numerically to ~1e-14). Sign: a positive w raises the actuator torque "
        "by J^T w, i.e. the torque needed to push on the environment with w. If the "
        "environment exerts F_env (base frame) ON the tool, then w_base = -F_env and "
        "tau = rne - J0^T F_env; jaxforce's 'tau = RNEA + J^T F_ext' therefore matches "
        "RTB's fext when F_ext is the wrench the robot applies to the wall (= -F_env). "
        "The same convention holds in RTB's C frne and in rne_python (checked).",
        "qn": "RTB 1.5.0 defines qn = [0, pi/4, -pi, 0, pi/4, 0] (q3 = -pi, docs/model.md writes "
        "+pi); identical pose since joints are revolute. fk_qn below uses RTB's qn.",
        "random_states": "numpy.random.default_rng(0); per state, in this order: "
        "q = U(-pi,pi,6), qd = U(-2,2,6), qdd = U(-2,2,6), w = U(-20,20,6).",
        "cross_checks_max_abs_err": maxerr,
        "param_differences_vs_design": diffs or ["none (besides qn's q3 sign noted above)"],
    }

    data = dict(
        source=dict(
            package="roboticstoolbox-python",
            version=rtb.__version__,
            numpy=np.__version__,
            model=f"rtb.models.DH.Puma560(); links[0].d = 0 (stock {stock_d1:.5f}); "
            "robot = robot.nofriction(coulomb=True, viscous=True); "
            "noarm = copy with all links Jm = 0",
            generator="tests/data/make_rtb_reference.py",
        ),
        notes=notes,
        qn=qn.tolist(),
        fk_qz=fk_qz.tolist(),
        fk_qn=fk_qn.tolist(),
        gravload_qz=g_qz.tolist(),
        states=states,
    )
    with open(OUT, "w") as fh:
        json.dump(data, fh, indent=1)
    print("param differences:", diffs)
    print("fk_qz\n", np.array2string(fk_qz, precision=6, suppress_small=True))
    print("fk_qn\n", np.array2string(fk_qn, precision=6, suppress_small=True))
    print("wrote", OUT, os.path.getsize(OUT), "bytes")


if __name__ == "__main__":
    main()
