"""Cost of the closed-loop step by stage, the machine's elementwise peak, and a GPU cost model.

``programs`` builds the stages of one ``jaxforce.loop.step`` as straight-line functions, each
vmapped over the swarm (no scan: XLA's cost analysis of a while/scan body counts the body once),
with its inputs taken from random states near the start pose of the paper's task:

- ``fk``: ``kinematics.link_frames`` + ``tool_frame`` at q;
- ``jacobian``: ``jacobian_from_frames`` from those frames;
- ``ik``: ``ik_rp`` with the task's ``ik_iters`` (one step of damped least squares, its own FK
  and Jacobian included) from the previous q_d towards a commanded point near the start;
- ``rnea``: the computed torque ``dynamics.rnea_frames`` (gravity, measured wall wrench);
- ``forward_dynamics``: ``forward_dynamics_frames`` (RNEA bias, CRBA, Cholesky);
- ``step``: the whole ``loop.step`` (new state only, as the ISE scan keeps it);

"rest" is ``step`` minus the five stages (sensing, outer loop, impedance filter, integrator,
failure checks, and whatever XLA shares or duplicates between stages: it can come out negative).
Every stage is traced as the forward loop traces it (``_barrier.cuts`` with ``everywhere=False``:
the joints' cosines and sines shared between fusions).

``fma_chain`` is the peak it is compared with: ``width`` independent chains of ``x = a·x + b``
(float32) over one large array, fused by XLA into one elementwise loop, as the physics is.

The rest of this module is arithmetic on the records the benchmark's ``stages`` worker writes:
per-particle-step costs, achieved GFLOP/s and roofline fractions, the GPU cost model, and the
Markdown tables of ``benchmarks/RESULTS.md``. No JAX at module level: the NumPy workers import
this module through ``particles_per_second``.
"""

from __future__ import annotations

import re

import numpy as np

STAGES = ("fk", "jacobian", "ik", "rnea", "forward_dynamics")
STEP = "step"
STAGE_LABELS = {
    "fk": "FK (`link_frames` + `tool_frame`)",
    "jacobian": "Jacobian (`jacobian_from_frames`)",
    "ik": "IK (`ik_rp`, the task's iterations)",
    "rnea": "RNEA computed torque (`rnea_frames`)",
    "forward_dynamics": "CRBA + Cholesky forward dynamics",
    "rest": "the rest (step minus the stages)",
    "step": "whole step, straight line",
    "loop": "closed loop (`swarm_ise` scan)",
}
FMA_CHAIN = 64  # a·x + b per chain and element
FMA_WIDTHS = (1, 4, 16)  # independent chains per element: the instruction-level parallelism

# One H100 SXM5, from NVIDIA's H100 Tensor Core GPU datasheet: 3.35 TB/s HBM3, 67 TFLOP/s FP32
# and 34 TFLOP/s FP64 without tensor cores (the physics is elementwise: no matmuls).
H100 = {
    "name": "NVIDIA H100 SXM5",
    "hbm_bytes_per_s": 3.35e12,
    "flops_per_s": {"float32": 67e12, "float64": 34e12},
    "source": "NVIDIA H100 Tensor Core GPU datasheet (SXM5): HBM3 3.35 TB/s, FP32 67 TFLOPS, "
    "FP64 34 TFLOPS (non-tensor)",
}


# ============================================================================================
# programs (JAX imported here, in the JAX workers only)


def programs(task, impedance: np.ndarray, dtype: str, seed: int = 0) -> list[tuple[str, object, tuple]]:
    """Returns [(stage name, vmapped function, its arguments)] for random states, one per row of
    the (n, 3) ``impedance`` parameters.

    The states are near the task's start pose q0: q = q0 + N(0, 0.02) rad, q̇ ~ N(0, 0.2) rad/s,
    the previous IK solution q_d = q + N(0, 1e-3) rad; every stage's inputs are the outputs of
    the stages before it, as in the loop. The step index is an argument (never a constant), so
    that the shared cosines and sines stay cut in the compiled programs.
    """
    import jax
    import jax.numpy as jnp

    from jaxforce import loop
    from jaxforce._barrier import cuts, opaque_one
    from jaxforce.dynamics import forward_dynamics_frames, rnea_frames
    from jaxforce.kinematics import ik_rp, jacobian_from_frames, link_frames, tool_frame
    from jaxforce.simulate import in_run_dtype

    rng = np.random.default_rng(seed)
    n = len(impedance)
    params = jnp.asarray(impedance, dtype)
    params, task = in_run_dtype(params, task)
    robot = task.robot
    nj = robot.n
    consts = loop.prepare(params[0], task)
    consts = consts._replace(zoh=jax.vmap(lambda p: loop.prepare(p, task).zoh)(params))
    consts_axes = loop.Consts(*(None,) * 6, 0, None)
    state = jax.vmap(loop.init, (0, None, consts_axes))(params, task, consts)

    def noise(scale, like):
        return tuple(jnp.asarray(a + scale * rng.standard_normal(n), dtype) for a in like)

    q = noise(0.02, consts.q0)
    state = state._replace(
        q=q,
        qd=noise(0.2, (0.0,) * nj),
        q_des=noise(1e-3, q),
        qd_des=noise(0.2, (0.0,) * nj),
        f_ref=jnp.asarray(rng.uniform(0.0, 10.0, n), dtype),
        on=jnp.asarray(rng.uniform(size=n) < 0.5),
    )
    k = jnp.asarray(100.0, dtype)  # a step index: only the cuts' run-time one comes from it

    def staged(fn):
        def run(k, *args):
            with cuts(opaque_one(k, k.dtype), everywhere=False):
                return fn(*args)

        return run

    def fk(q):
        frames = link_frames(robot, q)
        return frames, tool_frame(robot, frames)

    def jacobian(frames):
        return jacobian_from_frames(robot, frames)

    def ik(c, p_cmd, q_des):
        return ik_rp(
            robot, c.R0, p_cmd, q_des, task.ik_iters, task.ik_damping, task.ik_gain, c.q0, task.posture_gain
        )

    def rnea(c, frames, qd, qdd_ref, f):
        return tuple(rnea_frames(robot, frames, qd, qdd_ref, True, loop.wrench(c, f)))

    def forward_dynamics(c, frames, qd, tau, f):
        return tuple(forward_dynamics_frames(robot, frames, qd, tau, loop.wrench(c, f)))

    def step(k, c, s):
        return loop.step(task, c, s, k)[0]

    vm = lambda fn, axes: jax.vmap(staged(fn), (None, *axes))  # noqa: E731
    frames, _ = jax.jit(vm(fk, (0,)))(k, q)
    x_cmd = jnp.asarray(rng.normal(0.0, 0.01, n), dtype)
    p_cmd = tuple(pt + x_cmd * nv for pt, nv in zip(consts.p_tangent, consts.normal))
    qdd_ref = noise(1.0, (0.0,) * nj)
    f = jnp.asarray(rng.uniform(0.0, 20.0, n), dtype)
    tau = jax.jit(vm(rnea, (None, 0, 0, 0, 0)))(k, consts, frames, state.qd, qdd_ref, f)
    return [
        ("fk", vm(fk, (0,)), (k, q)),
        ("jacobian", vm(jacobian, (0,)), (k, frames)),
        ("ik", vm(ik, (None, 0, 0)), (k, consts, p_cmd, state.q_des)),
        ("rnea", vm(rnea, (None, 0, 0, 0, 0)), (k, consts, frames, state.qd, qdd_ref, f)),
        ("forward_dynamics", vm(forward_dynamics, (None, 0, 0, 0, 0)), (k, consts, frames, state.qd, tau, f)),
        (STEP, jax.vmap(step, (None, consts_axes, 0)), (k, consts, state)),
    ]


def fma_chain(width: int, chain: int = FMA_CHAIN):
    """Returns f(x, a, b): ``width`` independent chains of ``chain`` steps x ← a·x + b, summed
    (2 · width · chain flops per element, plus width − 1 for the sum)."""

    def f(x, a, b):
        ys = [x + i for i in range(width)]
        for _ in range(chain):
            ys = [a * y + b for y in ys]
        return sum(ys[1:], ys[0])

    return f


def hlo_counts(text: str) -> dict:
    """Returns the number of fusion and while instructions in an optimized HLO module's text."""
    return {"fusions": len(re.findall(r" fusion\(", text)), "loops": len(re.findall(r" while\(", text))}


# ============================================================================================
# arithmetic on the records


def per_particle_step(raw: dict, n: int, steps: int = 1) -> dict:
    """Returns the raw record's cost per particle-step: ``raw`` holds whole-call flops,
    transcendentals and bytes (summed over devices) and ``median_s`` for ``n`` particles."""
    out = {"ns": raw["median_s"] / (n * steps) * 1e9}
    for key in ("flops", "transcendentals", "bytes accessed"):
        if key in raw.get("cost", {}):
            out[key] = raw["cost"][key] / (n * steps)
    return out


def table(record: dict, loop_rate: float | None = None) -> list[dict]:
    """Returns the stage table of a ``stages`` record: one row per stage, "rest", the straight-line
    step and, given its particle-steps/s, the closed loop (at the step's flops per particle-step).

    Each row: ns, flops, transcendentals, bytes per particle-step, fusions, loops, achieved
    GFLOP/s and the roofline fraction against the record's all-device elementwise peak.
    """
    n, peak = record["size"], record["peak"]["gflops"]
    rows = []
    for name in (*STAGES, STEP):
        raw = record["stages"][name]
        rows.append({"stage": name, **per_particle_step(raw, n), **raw["hlo"]})
    step = rows[-1]
    rest = {"stage": "rest"}
    for key in ("ns", "flops", "transcendentals", "bytes accessed"):
        if key in step:
            rest[key] = step[key] - sum(r.get(key, 0.0) for r in rows[:-1])
    rows.insert(len(STAGES), rest)
    if loop_rate is not None and "flops" in step:
        rows.append({"stage": "loop", "ns": 1e9 / loop_rate, "flops": step["flops"]})
    for r in rows:
        if "flops" in r and r["ns"] > 0:
            r["gflops"] = r["flops"] / r["ns"]
            r["roofline"] = r["gflops"] / peak if peak else None
    return rows


def gpu_model(step_cost: dict, dtype: str, gpu: dict = H100) -> dict:
    """Returns the particle-steps/s one GPU can reach at most for the step's cost per
    particle-step: min(bandwidth / bytes, flop rate / flops), and which of the two binds."""
    bandwidth = gpu["hbm_bytes_per_s"] / step_cost["bytes accessed"]
    compute = gpu["flops_per_s"][dtype] / step_cost["flops"]
    return {
        "gpu": gpu["name"],
        "source": gpu["source"],
        "dtype": dtype,
        "hbm_bytes_per_s": gpu["hbm_bytes_per_s"],
        "flops_per_s": gpu["flops_per_s"][dtype],
        "flops_per_particle_step": step_cost["flops"],
        "bytes_per_particle_step": step_cost["bytes accessed"],
        "bandwidth_bound_particle_steps_per_s": bandwidth,
        "compute_bound_particle_steps_per_s": compute,
        "expected_particle_steps_per_s": min(bandwidth, compute),
        "bound_by": "memory bandwidth" if bandwidth <= compute else "flops",
    }


# ============================================================================================
# Markdown


def _num(v, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def markdown(
    records: dict, loop_rates: dict, models: list[dict], measured_gpu: dict, current: bool = True
) -> list[str]:
    """Returns the Markdown lines of the stage tables, the peak and the GPU cost model.

    ``records``: {dtype: stages record}; ``loop_rates``: {dtype: closed-loop particle-steps/s at
    the stage size}; ``measured_gpu``: {dtype: measured particle-steps/s on a GPU} (may be empty).
    A record that is not ``current`` (it measured older code) gives no times and rates: counts,
    flops, bytes and roofline fractions (ratios within the record) only, and no peak table.
    """
    out: list[str] = []
    for dtype, rec in records.items():
        if "stages" not in rec:
            out += ["", f"Stages, {dtype}: {rec.get('error') or rec.get('skipped')}"]
            continue
        pk = rec["peak"]
        peak = f"{pk['gflops']:,.1f} GFLOP/s " if current else "the "
        out += [
            "",
            f"Cost of one step by stage, {dtype}, {rec['size']:,} particles on {rec['devices']} "
            f"device(s) (per particle-step; XLA cost analysis; roofline fraction = achieved / "
            f"{peak}elementwise peak):",
            "",
            "| stage |"
            + (" ns |" if current else "")
            + " flops | transcendentals | bytes | fusions | loops |"
            + (" GFLOP/s |" if current else "")
            + " roofline |",
            "|---|" + "---:|" * (8 if current else 6),
        ]
        for r in table(rec, loop_rates.get(dtype)):
            ns = f" {r['ns']:,.1f} |" if current else ""
            gflops = f" {_num(r.get('gflops'), ',.2f')} |" if current else ""
            out.append(
                f"| {STAGE_LABELS[r['stage']]} |{ns} {_num(r.get('flops'), ',.0f')} | "
                f"{_num(r.get('transcendentals'), ',.0f')} | {_num(r.get('bytes accessed'), ',.0f')} | "
                f"{_num(r.get('fusions'), 'd')} | {_num(r.get('loops'), 'd')} |{gflops} "
                f"{_num(r.get('roofline'), '.3f')} |"
            )
        if not current:
            continue
        out += [
            "",
            f"Elementwise peak, {dtype} run (`x = a*x + b` in {dtype}, {FMA_CHAIN} per chain, "
            "independent chains per element; the best is the peak):",
            "",
            "| devices | chains | elements | GFLOP/s | cores busy |",
            "|---:|---:|---:|---:|---:|",
        ]
        for r in pk["runs"]:
            out.append(
                f"| {r['devices']} | {r['width']} | {r['elements']:,} | {r['gflops']:,.2f} | "
                f"{r['cores_busy']:.2f} |"
            )
    if models:
        out += [
            "",
            f"GPU cost model ({models[0]['gpu']}: {models[0]['source']}): expected particle-steps/s "
            "= min(bandwidth / bytes, flop rate / flops) per particle-step of the whole step:",
            "",
            "| dtype | flops | bytes | bandwidth bound | compute bound | expected | bound by | measured |",
            "|---|---:|---:|---:|---:|---:|---|---:|",
        ]
        for m in models:
            out.append(
                f"| {m['dtype']} | {m['flops_per_particle_step']:,.0f} | "
                f"{m['bytes_per_particle_step']:,.0f} | "
                f"{m['bandwidth_bound_particle_steps_per_s']:,.0f} | "
                f"{m['compute_bound_particle_steps_per_s']:,.0f} | "
                f"{m['expected_particle_steps_per_s']:,.0f} | {m['bound_by']} | "
                f"{_num(measured_gpu.get(m['dtype']), ',.0f')} |"
            )
    return out
