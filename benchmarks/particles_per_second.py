"""Closed-loop throughput of jaxforce: particle-steps per second, side by side with baselines.

One *particle-step* is one particle (one impedance parameter set (m, b, k)) through one 1 ms
control + plant step of the paper's task; one *particle* is the whole horizon (``--steps``,
default 500 of the paper's 2000: the rate per particle-step does not depend on it, which the
``--extra-horizons`` row checks at 2000). The same particles (log-uniform draws in the PSO box
[0.1, 1000]^3, seed 0, with particle 0 fixed to the paper-like (1, 60, 10) so that no swarm
fails as a whole) go through

1. ``vmap``: one jitted ``jax.vmap`` of the closed loop over the swarm, ``jaxforce.tune.swarm_ise``
   (what the PSO evaluates each iteration; each device's particles ``tune.CHUNK`` at a time) --
   the product;
2. ``loop``: a Python loop calling the jitted single-particle ``jaxforce.ise`` per particle
   (each call blocked on, as a serial search needs the fitness);
3. ``numpy``: ``benchmarks/numpy_reference.py`` per particle (float64, a Python loop over time);
4. ``numpy_batched``: the same, vectorised over particles the obvious way (4x4 matrices,
   einsum, batched ``np.linalg.solve``; float64);
5. ``numpy_soa``: vectorised over particles for speed (structure of arrays, particle axis last,
   CRBA, unrolled Cholesky; float64) -- the "careful NumPy" the floor is set against;
6. ``pinocchio`` (optional): Pinocchio's C++ FK / Jacobian / RNEA / CRBA driven from the same
   Python loop (float64); skipped cleanly when ``import pinocchio`` fails (it is no dependency:
   ``--pinocchio-python`` names an interpreter that has it, e.g. a venv with ``pip install pin``);

plus ``one_device`` (``vmap`` on one CPU device, so that the speed-up from the cores shows), a
horizon comparison, one whole ``jaxforce.tune`` (10 x 15 paper PSO, the paper's 2000 steps) and
the 6-stiffness ``tune_sweep``, and ``stages`` (``benchmarks/stages.py``): the step by stage
(FK, Jacobian, IK, RNEA, forward dynamics, the rest) as straight-line vmapped programs with
their XLA cost analysis and fusion counts, the machine's elementwise peak measured in the same
process (roofline fraction = achieved / peak GFLOP/s), and from the whole step's flops and bytes
a GPU cost model (``stages.H100``) that a first GPU run can be checked against.

JAX workers run with XLA CPU's multi-output fusion, as the ``jaxforce`` command does
(``--xla-fusion``, recorded in the machine's ``xla_flags``; ``jaxforce.fusion.MULTI_OUTPUT_FUSION``),
and with ``--cpu-devices`` host CPU devices (default one per core, ``jax_num_cpu_devices``); they
evaluate the swarm as ``tune`` does, through ``pso.evaluate``:
padded and split over every device (``jaxforce.mesh``; a swarm of fewer than 16 particles per
device runs whole on one), recorded as ``devices``; XLA's cost analysis of a sharded program is
one device's part, so it is multiplied by the devices. The stage table and the elementwise peak
place their inputs on the devices themselves. The NumPy and Pinocchio baselines run
``--numpy-steps`` (default 200) steps: a Python loop over time whose cost per step does not
depend on the horizon.

Every measurement runs in a fresh subprocess (a *worker*) so that compile time, x64 mode and
peak memory of one configuration do not leak into another: float32 workers leave
``jax_enable_x64`` off, float64 workers switch it on (``jax.config.update``) before anything is
traced; the output dtype is checked. Compile time (trace + lower + XLA compile) is reported
apart from the first call and from the steady state, the median of ``--repeats`` timed calls
after that warm-up call, each ended by ``block_until_ready``. Memory is the worker process's
resident set: ``peak_rss_mib`` is the whole process peak (VmHWM: imports, compile and run), and
``run_peak_rss_mib`` the peak during the timed calls only (VmHWM reset through
``/proc/self/clear_refs`` after compiling; null where the kernel refuses).

Slow baselines are run from the smallest size up and skipped -- not extrapolated -- once the
next size would take longer than ``--cap`` seconds judging from the rate already measured;
their repeats are cut to what fits the cap (the number used is recorded).

``--markdown RECORD.json`` prints a record as the Markdown tables of ``benchmarks/RESULTS.md``.
Each worker is a unit of work: an interrupted run (Ctrl-C: exit 130; a killed job) started again
with the same command resumes from the workers that finished (``harness.cases``; a failed worker
runs again).

Examples::

    python benchmarks/particles_per_second.py                       # the full record (minutes)
    python benchmarks/particles_per_second.py --sizes 4 --steps 50 --dtypes float32 \\
        --no-loop --no-tune --extra-horizons --one-device-sizes --stage-size 4 \\
        --peak-elements 4096 --out /tmp/bench                       # tiny mode (the test)

Writes ``<out>/<host>-<date>.json`` (``-gpu`` appended with ``--device gpu``) and prints a table.
Exit status: 0 on success, 1 if a measurement failed, 2 if ``--device gpu`` finds no GPU.
"""

from __future__ import annotations

import argparse
import datetime
import functools
import hashlib
import itertools
import json
import os
import socket
import statistics
import sys
import time
from pathlib import Path

import numpy as np

if __package__:
    from benchmarks import harness, stages
else:  # run as a script
    import harness
    import stages

HERE = Path(__file__).resolve().parent
DT = 1e-3
PAPER_PARAMS = (1.0, 60.0, 10.0)
SWEEP_K_ENVS = (250.0, 500.0, 1000.0, 2000.0, 5000.0, 10000.0)  # the reproduce command's sweep
CLASSIC_EMITTERS = "--xla_cpu_use_fusion_emitters=false"  # XLA CPU's classic emitters (--xla-emitters)
SCHEMA = 1


# ============================================================================================
# shared helpers (no JAX at module level: the NumPy and Pinocchio workers never import it)


def particles(n: int) -> np.ndarray:
    """Returns (n, 3) impedance parameters: log-uniform in [0.1, 1000]^3 (seed 0), row 0 = (1, 60, 10)."""
    p = 10.0 ** np.random.default_rng(0).uniform(-1.0, 3.0, size=(n, 3))
    p[0] = PAPER_PARAMS
    return p


def _proc_status_kib(field: str):
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


def peak_rss_mib() -> float:
    """Returns the peak resident set of this process so far (VmHWM, else ru_maxrss), MiB."""
    kib = _proc_status_kib("VmHWM")
    if kib is None:
        import resource

        kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    return kib / 1024.0


def rss_mib():
    """Returns the current resident set (VmRSS) in MiB, or None off Linux."""
    kib = _proc_status_kib("VmRSS")
    return None if kib is None else kib / 1024.0


def reset_peak_rss() -> bool:
    """Resets VmHWM to the current RSS (Linux >= 4.0); returns whether it worked."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


loadavg = harness.loadavg


def _median_time(fn, repeats: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def _cpu_s() -> float:
    """Returns the CPU time (user + system, all threads) of this process so far, s."""
    return time.process_time()


def _per_cpu_s(work: float, cpu_s: float):
    """Returns work per CPU-second, or None when the CPU time is too short to tell."""
    return work / cpu_s if cpu_s > 0 else None


# ============================================================================================
# JAX workers


def _setup_jax(spec):
    """Imports jax with the spec's dtype, host CPU device count and device; returns (jax, jnp, devices)."""
    import jax

    jax.config.update("jax_enable_x64", spec["dtype"] == "float64")
    if spec.get("cpu_devices"):  # before the backend starts (read when the CPU client is made)
        jax.config.update("jax_num_cpu_devices", int(spec["cpu_devices"]))
    # Compile times are part of the record: never read them from a persistent cache (the test
    # suite's conftest points JAX_COMPILATION_CACHE_DIR at one and subprocesses inherit it).
    jax.config.update("jax_enable_compilation_cache", False)
    import jax.numpy as jnp

    platform_ = spec.get("device", "cpu")
    try:
        devices = jax.devices(platform_)
    except RuntimeError as e:
        raise DeviceMissing(f"--device {platform_}: JAX sees no {platform_} device ({e})") from e
    jax.config.update("jax_default_device", devices[0])
    return jax, jnp, devices


class DeviceMissing(RuntimeError):
    pass


def _task(spec, **changes):
    import jaxforce

    return jaxforce.Task(dt=DT, duration=spec["steps"] * DT, k_env=spec["k_env"], **changes)


def _cost(compiled, devices: int = 1) -> dict:
    """Returns XLA's flops, transcendentals and bytes accessed of a compiled call, summed over its
    ``devices`` (the cost analysis of a sharded program is that of one device's part)."""
    try:
        ca = compiled.cost_analysis()
    except Exception as e:  # cost analysis is best effort (not every backend provides it)
        return {"error": repr(e)}
    if isinstance(ca, (list, tuple)):
        ca = ca[0] if ca else {}
    return {k: devices * float(ca[k]) for k in ("flops", "transcendentals", "bytes accessed") if k in ca}


def _swarm_mesh(devices, n: int):
    """Returns (mesh, d): a 1-D "swarm" mesh of the first d devices, d the most that divide n."""
    from jax.sharding import Mesh

    d = max(k for k in range(1, len(devices) + 1) if n % k == 0)
    return Mesh(np.asarray(devices[:d]), ("swarm",)), d


def _put_swarm(tree, mesh, n: int):
    """Returns ``tree`` on ``mesh``: leaves with a leading axis of n sharded along it, others replicated."""
    import jax
    from jax.sharding import NamedSharding, PartitionSpec

    swarm, replicated = NamedSharding(mesh, PartitionSpec("swarm")), NamedSharding(mesh, PartitionSpec())
    return jax.tree.map(
        lambda x: jax.device_put(x, swarm if np.ndim(x) >= 1 and np.shape(x)[0] == n else replicated), tree
    )


def _device_peak_bytes(device):
    try:
        stats = device.memory_stats()
    except Exception:
        return None
    return None if not stats else stats.get("peak_bytes_in_use")


def _jax_env(devices) -> dict:
    import jax
    import jaxlib

    d = devices[0]
    return {
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "platform": d.platform,
        "device": str(d),
        "device_kind": getattr(d, "device_kind", None),
        "device_count": len(devices),
    }


def worker_info(spec):
    _, _, devices = _setup_jax(spec)
    return _jax_env(devices)


def worker_vmap(spec):
    """One swarm size: compile, first call, steady state, memory and XLA cost of one PSO swarm
    evaluation (``pso.evaluate`` of ``swarm_ise``: split over the devices exactly as in ``tune``;
    ``spec["chunk"]``, if given, its particles per slice instead of ``swarm_ise``'s default)."""
    jax, jnp, devices = _setup_jax(spec)
    from jaxforce import mesh, pso
    from jaxforce.tune import swarm_ise

    n, steps = spec["size"], spec["steps"]
    task = _task(spec)
    dtype = jnp.dtype(spec["dtype"])
    positions = jnp.asarray(particles(n), dtype)
    swarm = mesh.swarm_mesh(n)
    n_dev = 1 if swarm is None else swarm.size
    chunk = spec.get("chunk")  # None: swarm_ise's default (tune.CHUNK on a CPU)
    record = {"dtype": spec["dtype"], "size": n, "steps": steps, "devices": n_dev, "sharded": n_dev > 1}
    record["chunk"] = chunk

    def evaluate(positions, task):
        return pso.evaluate(functools.partial(swarm_ise, chunk=chunk), positions, (task,))

    rss_before = rss_mib()
    t0 = time.perf_counter()
    compiled = jax.jit(evaluate).lower(positions, task).compile()
    compile_s = time.perf_counter() - t0
    peak_after_compile = peak_rss_mib()
    rss_after_compile = rss_mib()
    can_reset = reset_peak_rss()
    t0 = time.perf_counter()
    out = compiled(positions, task).block_until_ready()
    first_s = time.perf_counter() - t0
    if out.dtype != dtype or out.shape != (n,):
        raise AssertionError(f"swarm_ise returned {out.dtype}{out.shape}, expected {dtype}({n},)")
    cpu0 = _cpu_s()
    median_s, times = _median_time(lambda: compiled(positions, task).block_until_ready(), spec["repeats"])
    cpu_s = _cpu_s() - cpu0
    run_peak = peak_rss_mib()
    ise = np.asarray(out)
    record.update(
        compile_s=compile_s,
        first_call_s=first_s,
        median_s=median_s,
        times_s=times,
        repeats=len(times),
        particle_steps_per_s=n * steps / median_s,
        particles_per_s=n / median_s,
        cores_busy=cpu_s / sum(times),
        particle_steps_per_cpu_s=_per_cpu_s(n * steps * len(times), cpu_s),
        out_dtype=str(out.dtype),
        n_failed=int(np.sum(~np.isfinite(ise))),
        ise_particle0=float(ise[0]),
        ise_sha1=hashlib.sha1(ise.tobytes()).hexdigest(),  # every particle's ISE, bit for bit
        rss_before_compile_mib=rss_before,
        rss_after_compile_mib=rss_after_compile,
        peak_rss_after_compile_mib=peak_after_compile,
        run_peak_rss_mib=run_peak if can_reset else None,
        peak_rss_mib=max(peak_after_compile, run_peak),
        device_peak_bytes=_device_peak_bytes(devices[0]),
        loadavg=loadavg(),
        cost=_cost(compiled, n_dev) if spec.get("cost", True) else None,
        env=_jax_env(devices),
    )
    return record


def worker_loop(spec):
    """Python loop of the jitted single-particle ``jaxforce.ise``, sizes ascending under a time cap."""
    _, jnp, devices = _setup_jax(spec)
    import jaxforce

    task, steps = _task(spec), spec["steps"]
    dtype = np.dtype(spec["dtype"])
    rows = [np.asarray(p, dtype) for p in particles(max(spec["sizes"]))]
    t0 = time.perf_counter()
    first = jaxforce.ise(rows[0], task).block_until_ready()
    compile_s = time.perf_counter() - t0
    if first.dtype != dtype:
        raise AssertionError(f"ise returned {first.dtype}, expected {dtype}")
    # A rate to size the repeats with (not reported as a figure).
    t0 = time.perf_counter()
    for p in rows[:3]:
        jaxforce.ise(p, task).block_until_ready()
    rate = 3 * steps / (time.perf_counter() - t0)
    results = []
    for n in sorted(spec["sizes"]):
        record = {"dtype": spec["dtype"], "size": n, "steps": steps}
        est = n * steps / rate
        if est > spec["cap_s"]:
            results.append(dict(record, skipped=f"~{est:.0f} s per repeat > --cap {spec['cap_s']:g} s"))
            continue
        repeats = max(1, min(spec["repeats"], int(spec["cap_s"] // est)))

        def run(n=n):
            for p in rows[:n]:
                jaxforce.ise(p, task).block_until_ready()

        cpu0 = _cpu_s()
        median_s, times = _median_time(run, repeats)
        cpu_s = _cpu_s() - cpu0
        rate = n * steps / median_s
        results.append(
            dict(
                record,
                first_call_s=compile_s,
                median_s=median_s,
                times_s=times,
                repeats=repeats,
                particle_steps_per_s=rate,
                particles_per_s=n / median_s,
                cores_busy=cpu_s / sum(times),
                particle_steps_per_cpu_s=_per_cpu_s(n * steps * repeats, cpu_s),
                loadavg=loadavg(),
            )
        )
    return {
        "records": results,
        "first_call_s": compile_s,
        "peak_rss_mib": peak_rss_mib(),
        "env": _jax_env(devices),
    }


def _tune_record(fn, repeats):
    t0 = time.perf_counter()
    out = fn()
    first_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = fn()
    second_s = time.perf_counter() - t0
    median_s, times = _median_time(fn, repeats)
    return out, {
        "first_call_s": first_s,
        "second_call_s": second_s,
        "median_s": median_s,
        "times_s": times,
        "repeats": repeats,
    }


def worker_tune(spec):
    """One ``tune`` (10 x 15 paper PSO) and the 6-stiffness ``tune_sweep``, first call and steady."""
    jax, jnp, devices = _setup_jax(spec)
    import jaxforce

    task, steps = _task(spec), spec["steps"]
    n, iters, variant = spec["n_particles"], spec["iters"], spec["variant"]
    key = jax.random.key(0)
    evals = n * (iters + 1)  # minimize evaluates the initial swarm and then every iteration

    def tune():
        r = jaxforce.tune(task, key, n, iters, variant=variant)
        return jax.block_until_ready(r)

    r, tune_rec = _tune_record(tune, spec["repeats"])
    tune_rec.update(
        n_particles=n,
        iters=iters,
        variant=variant,
        steps=steps,
        k_env=spec["k_env"],
        particle_evaluations=evals,
        particle_steps_per_s=evals * steps / tune_rec["median_s"],
        best_fitness=float(r.fitness),
        best_params=np.asarray(r.params).tolist(),
        fitness_dtype=str(r.fitness.dtype),
    )

    k_envs = jnp.asarray(spec["k_envs"], jnp.result_type(float))

    def sweep():
        return jax.block_until_ready(jaxforce.tune_sweep(task, k_envs, key, n, iters, variant=variant))

    # tune_sweep as the reproduce command calls it: first and second call (a second call that
    # costs as much as the first has recompiled).
    t0 = time.perf_counter()
    s = sweep()
    sweep_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    sweep()
    sweep_second = time.perf_counter() - t0
    # Steady state of the same computation behind one stable outer jit.
    stable = jax.jit(lambda k, key_: jaxforce.tune_sweep(task, k, key_, n, iters, variant=variant))
    _, steady = _tune_record(lambda: jax.block_until_ready(stable(k_envs, key)), spec["repeats"])
    sweep_rec = {
        "k_envs": list(spec["k_envs"]),
        "n_particles": n,
        "iters": iters,
        "variant": variant,
        "steps": steps,
        "first_call_s": sweep_first,
        "second_call_s": sweep_second,
        "outer_jit_first_call_s": steady["first_call_s"],
        "outer_jit_median_s": steady["median_s"],
        "outer_jit_times_s": steady["times_s"],
        "repeats": steady["repeats"],
        "particle_steps_per_s": len(spec["k_envs"]) * evals * steps / steady["median_s"],
        "best_fitness": np.asarray(s.fitness).tolist(),
        "best_params": np.asarray(s.params).tolist(),
    }
    return {
        "tune": tune_rec,
        "sweep": sweep_rec,
        "peak_rss_mib": peak_rss_mib(),
        "loadavg": loadavg(),
        "env": _jax_env(devices),
    }


def _steady(call, repeats: int, min_s: float) -> dict:
    """Times a compiled ``call`` after one warm-up: the median over ``repeats`` timings of as
    many calls as make one timing last ``min_s``, per call; and how busy the cores were."""
    t0 = time.perf_counter()
    call()
    first_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    call()
    calls = max(1, int(np.ceil(min_s / max(time.perf_counter() - t0, 1e-9))))

    def run():
        for _ in range(calls):
            call()

    cpu0 = _cpu_s()
    median_s, times = _median_time(run, repeats)
    cpu_s = _cpu_s() - cpu0
    return {
        "first_call_s": first_s,
        "median_s": median_s / calls,
        "calls_per_timing": calls,
        "times_s": times,
        "repeats": repeats,
        "cores_busy": cpu_s / sum(times),
    }


def _peak(jax, jnp, devices, spec, device_counts) -> dict:
    """Returns the elementwise peak (``stages.fma_chain``, the spec's dtype) on the first d
    devices for each d in ``device_counts``, every chain width; ``gflops`` is the best run on
    the most devices."""
    runs = []
    for d in device_counts:
        mesh, _ = _swarm_mesh(devices[:d], d)
        size = spec["peak_elements"] * d
        x = _put_swarm(jnp.full((size,), 0.5, spec["dtype"]), mesh, size)
        a, b = (jnp.asarray(v, spec["dtype"]) for v in (0.999, 0.001))
        for width in stages.FMA_WIDTHS:
            compiled = jax.jit(stages.fma_chain(width)).lower(x, a, b).compile()
            flops = _cost(compiled, d)["flops"]
            call = lambda c=compiled, x=x, a=a, b=b: c(x, a, b).block_until_ready()  # noqa: E731
            timing = _steady(call, spec["repeats"], spec["min_s"])
            runs.append(
                dict(
                    timing,
                    devices=d,
                    width=width,
                    elements=size,
                    flops=flops,
                    gflops=flops / timing["median_s"] / 1e9,
                    hlo=stages.hlo_counts(compiled.as_text()),
                )
            )
    best = max(r["gflops"] for r in runs if r["devices"] == max(device_counts))
    return {"dtype": spec["dtype"], "chain": stages.FMA_CHAIN, "gflops": best, "runs": runs}


def worker_stages(spec):
    """The step by stage (``stages.programs``), each a straight-line vmapped program sharded over
    the devices, and the machine's elementwise peak in the same process."""
    jax, jnp, devices = _setup_jax(spec)
    n = spec["size"]
    mesh, n_dev = _swarm_mesh(devices, n)
    out = {}
    for name, fn, args in stages.programs(_task(spec), particles(n), spec["dtype"]):
        args = _put_swarm(args, mesh, n)
        t0 = time.perf_counter()
        compiled = jax.jit(fn).lower(*args).compile()
        compile_s = time.perf_counter() - t0
        call = lambda c=compiled, args=args: jax.block_until_ready(c(*args))  # noqa: E731
        timing = _steady(call, spec["repeats"], spec["min_s"])
        out[name] = dict(
            timing,
            compile_s=compile_s,
            cost=_cost(compiled, n_dev),
            hlo=stages.hlo_counts(compiled.as_text()),
        )
    return {
        "dtype": spec["dtype"],
        "size": n,
        "devices": n_dev,
        "stages": out,
        "peak": _peak(jax, jnp, devices, spec, sorted({1, n_dev})),
        "loadavg": loadavg(),
        "env": _jax_env(devices),
    }


# ============================================================================================
# NumPy and Pinocchio workers (float64, no JAX)


def _numpy_reference():
    sys.path.insert(0, str(HERE))
    import numpy_reference

    return numpy_reference


def _sizes_under_cap(spec, make_run) -> list[dict]:
    """Times ``make_run(particles)()`` for each size, ascending, skipping sizes over the time cap.

    Nothing here needs warming up, so the first run counts as a repeat; repeats are cut to what
    fits in ``cap_s``. A size is skipped when the rate measured so far says it would take longer.
    """
    steps, cap = spec["steps"], spec["cap_s"]
    results, rate = [], None
    for n in sorted(spec["sizes"]):
        record = {"dtype": "float64", "size": n, "steps": steps}
        if rate is not None and n * steps / rate > cap:
            results.append(dict(record, skipped=f"~{n * steps / rate:.0f} s per repeat > --cap {cap:g} s"))
            continue
        run = make_run(particles(n))
        cpu0 = _cpu_s()
        t0 = time.perf_counter()
        ise = np.asarray(run(), dtype=float)
        times = [time.perf_counter() - t0]
        repeats = max(1, min(spec["repeats"], int(cap // times[0])))
        if repeats > 1:
            times += _median_time(run, repeats - 1)[1]
        cpu_s = _cpu_s() - cpu0
        median_s = statistics.median(times)
        rate = n * steps / median_s
        results.append(
            dict(
                record,
                median_s=median_s,
                times_s=times,
                repeats=len(times),
                particle_steps_per_s=rate,
                particles_per_s=n / median_s,
                cores_busy=cpu_s / sum(times),
                particle_steps_per_cpu_s=_per_cpu_s(n * steps * len(times), cpu_s),
                n_failed=int(np.sum(~np.isfinite(ise))),
                ise_particle0=float(ise[0]),
                loadavg=loadavg(),
            )
        )
    return results


def worker_numpy(spec):
    """NumPy reference, per particle or batched over particles, sizes ascending under a time cap."""
    ref = _numpy_reference()
    task = ref.Task(dt=DT, duration=spec["steps"] * DT, k_env=spec["k_env"])
    if spec["mode"] == "batched":
        make_run = lambda p: lambda: ref.simulate_ise_batched(p, task)  # noqa: E731
    elif spec["mode"] == "soa":
        make_run = lambda p: lambda: ref.simulate_ise_soa(p, task)  # noqa: E731
    else:

        def make_run(p):
            return lambda: [
                ref.simulate_ise(row, task, stop_on_failure=False)  # noqa: E731
                for row in p
            ]

    return {
        "records": _sizes_under_cap(spec, make_run),
        "numpy": np.__version__,
        "peak_rss_mib": peak_rss_mib(),
    }


def worker_pinocchio(spec):
    try:
        import pinocchio as pin
    except Exception as e:  # ImportError, or a broken binary install
        return {"skipped": f"pinocchio not importable ({type(e).__name__}: {e})"}
    ref = _numpy_reference()
    steps = spec["steps"]
    task = ref.Task(dt=DT, duration=steps * DT, k_env=spec["k_env"])
    if task.feedforward != "velocity":
        raise NotImplementedError("the Pinocchio baseline implements feedforward='velocity' only")
    R0 = ref.initial_pose(task)[0]
    physics = lambda task, _: ref.PinocchioPhysics(task, R0, pin)  # noqa: E731
    make_run = lambda p: lambda: [ref.run(row, task, physics) for row in p]  # noqa: E731
    records = _sizes_under_cap(spec, make_run)
    # Same model and loop as the NumPy reference: particle 0 must agree to rounding.
    check = ref.simulate_ise(PAPER_PARAMS, task, stop_on_failure=False)
    measured = next((r["ise_particle0"] for r in records if "ise_particle0" in r), None)
    rel = None if measured is None or check == 0 else abs(measured - check) / abs(check)
    return {
        "records": records,
        "pinocchio": pin.__version__,
        "numpy_reference_ise_particle0": check,
        "rel_diff_particle0_vs_numpy_reference": rel,
    }


WORKERS = {
    "info": worker_info,
    "vmap": worker_vmap,
    "loop": worker_loop,
    "tune": worker_tune,
    "stages": worker_stages,
    "numpy": worker_numpy,
    "pinocchio": worker_pinocchio,
}


def _worker_main(spec_json: str) -> int:
    spec = json.loads(spec_json)
    try:
        out = WORKERS[spec["kind"]](spec)
    except DeviceMissing as e:
        print(str(e), file=sys.stderr)
        return 2
    harness.reply(out)
    return 0


# ============================================================================================
# driver


def _xla_flags(args) -> str:
    """Returns the XLA_FLAGS the workers run with: the caller's, with the --xla-fusion and the
    --xla-emitters choices."""
    from jaxforce.fusion import xla_flags_with_fusion  # the driver only: workers set no flags

    flags = xla_flags_with_fusion(os.environ.get("XLA_FLAGS", ""), args.xla_fusion)
    if args.xla_emitters == "classic" and "xla_cpu_use_fusion_emitters" not in flags:
        flags = f"{flags} {CLASSIC_EMITTERS}".strip()
    return flags


def spawn_worker(spec, args, python=None):
    """Runs one worker in a fresh process (``harness.spawn``; XLA_FLAGS from ``_xla_flags``, the
    caller's environment otherwise); returns its JSON result (or {"error": ...})."""
    env = dict(os.environ, XLA_FLAGS=_xla_flags(args))
    label = " ".join(
        f"{k}={v}" for k, v in spec.items() if k in ("kind", "mode", "dtype", "size", "steps", "shard")
    )
    print(f"[bench] {label} ...", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    try:
        out = harness.spawn(Path(__file__).resolve(), spec, env, args.worker_timeout, python)
    except harness.WorkerError as e:
        if e.returncode == 2:
            return {"device_missing": str(e)}
        why = f"exited {e.returncode}" if e.returncode is not None else "timed out"
        return {"error": f"worker {why}: {e}", "spec": spec}
    print(f"[bench]   done in {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    return out


def _rate(records, **match):
    for r in records or []:
        if all(r.get(k) == v for k, v in match.items()) and "particle_steps_per_s" in r:
            return r["particle_steps_per_s"]
    return None


def _floors(res, steps):
    vm = res.get("vmap", [])
    f32_1000 = _rate(vm, dtype="float32", size=1000)
    f64_1000 = _rate(vm, dtype="float64", size=1000)
    f32_10k = _rate(vm, dtype="float32", size=10000)
    f64_10k = _rate(vm, dtype="float64", size=10000)
    loop32 = [r for r in res.get("loop", []) if r.get("dtype") == "float32" and "particle_steps_per_s" in r]
    loop32_rate = loop32[-1]["particle_steps_per_s"] if loop32 else None  # serial: any size's rate
    np_single = [r for r in res.get("numpy", []) if "particle_steps_per_s" in r]
    np_single_rate = np_single[-1]["particle_steps_per_s"] if np_single else None
    np_b = _rate(res.get("numpy_soa", []), size=1000)
    np_b_10k = _rate(res.get("numpy_soa", []), size=10000)
    np_plain = _rate(res.get("numpy_batched", []), size=1000)
    tune = (res.get("tune") or {}).get("float32", {}).get("tune", {})
    paper_sized = tune.get("variant") == "paper" and tune.get("n_particles") == 10
    tune_s = tune.get("median_s") if paper_sized else None
    ratio = lambda a, b: None if a is None or b is None else a / b  # noqa: E731
    big = [r for r in vm if r.get("dtype") == "float32" and r.get("size") == 10000 and "peak_rss_mib" in r]
    floors = [
        ("vmap float32 @10000, particle-steps/s", 1_200_000.0, f32_10k),
        ("vmap float32 @1000, particle-steps/s", 1_000_000.0, f32_1000),
        (
            "vmap float32 @10000 / batched NumPy (structure of arrays) @10000 (float64)",
            30.0,
            ratio(f32_10k, np_b_10k),
        ),
        ("vmap float64 @10000 / vmap float32 @10000", 0.5, ratio(f64_10k, f32_10k)),
        ("vmap float32 @1000 / Python loop of jitted ise (float32)", 15.0, ratio(f32_1000, loop32_rate)),
        (
            "vmap float32 @1000 / NumPy reference per particle (float64)",
            300.0,
            ratio(f32_1000, np_single_rate),
        ),
        (
            "vmap float64 @1000 / NumPy reference per particle (float64)",
            300.0,
            ratio(f64_1000, np_single_rate),
        ),
        (
            "vmap float32 @1000 / batched NumPy (structure of arrays) @1000 (float64)",
            3.0,
            ratio(f32_1000, np_b),
        ),
        (
            "vmap float64 @1000 / batched NumPy (structure of arrays) @1000 (float64)",
            3.0,
            ratio(f64_1000, np_b),
        ),
        ("vmap float32 @1000 / plain batched NumPy @1000 (float64)", 3.0, ratio(f32_1000, np_plain)),
    ]
    out = [
        {"name": n, "floor": f, "measured": m, "met": None if m is None else bool(m >= f), "steps": steps}
        for n, f, m in floors
    ]
    mib = big[0]["peak_rss_mib"] if big else None
    ceilings = [
        ("peak RSS, vmap float32, 10000 particles (MiB)", 4096.0, mib, steps),
        ("tune, 10 x 15 paper PSO, float32, warm call (s)", 1.0, tune_s, tune.get("steps")),
    ]
    out += [
        {"name": n, "floor": c, "measured": m, "steps": st, "kind": "ceiling"}
        | {"met": None if m is None else bool(m < c)}
        for n, c, m, st in ceilings
    ]
    return out


def _gpu_models(res) -> list[dict]:
    """Returns ``stages.gpu_model`` of the whole step, per dtype with a stage record."""
    out = []
    for dtype, rec in (res.get("stages") or {}).items():
        if "stages" in rec:
            cost = stages.per_particle_step(rec["stages"][stages.STEP], rec["size"])
            if "flops" in cost and "bytes accessed" in cost:
                out.append(stages.gpu_model(cost, dtype))
    return out


def _stage_markdown(result, current: bool = True) -> list[str]:
    """Returns the Markdown lines of the stage tables, the peak and the GPU cost model (if any)."""
    res = result["results"]
    recs = res.get("stages") or {}
    loop_rates = {d: _rate(res.get("vmap"), dtype=d, size=r["size"]) for d, r in recs.items() if "size" in r}
    gpu = result["config"].get("device") == "gpu"
    measured = {m["dtype"]: loop_rates.get(m["dtype"]) for m in result.get("gpu_model", [])} if gpu else {}
    return stages.markdown(recs, loop_rates, result.get("gpu_model", []), measured, current)


def _fmt_rate(v):
    return "-" if v is None else f"{v:,.0f}"


def _fmt_measured(v):
    return "-" if v is None else (f"{v:,.1f}" if abs(v) >= 10 else f"{v:.3f}")


def _serial_rate(records, **match):
    """Returns the rate of the largest size run of a serial (per-particle) baseline, or None."""
    rows = [r for r in records or [] if all(r.get(k) == v for k, v in match.items())]
    rows = [r for r in rows if "particle_steps_per_s" in r]
    return max(rows, key=lambda r: r["size"])["particle_steps_per_s"] if rows else None


def _stale_markdown(result) -> list[str]:
    """Returns the main table of a record that measured older code: the vmap rows' speed-ups over
    each baseline (ratios within the record), cores busy and memory, no time or rate."""
    res = result["results"]
    rate = lambda key, **kw: _rate(res.get(key) or [], **kw)  # noqa: E731
    out = [
        "Speed-up of the vmapped swarm over each baseline (its particle-steps/s over theirs, one record):",
        "",
        "| dtype | particles | devices | cores busy | peak RSS MiB | × vmap, 1 device | × loop of jitted ise "
        "| × NumPy | × NumPy batched | × NumPy SoA | × Pinocchio |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in res.get("vmap", []):
        if "particle_steps_per_s" not in r:
            continue
        d, n, v = r["dtype"], r["size"], r["particle_steps_per_s"]
        others = [
            rate("one_device", dtype=d, size=n),
            _serial_rate(res.get("loop"), dtype=d),
            _serial_rate(res.get("numpy")),
            rate("numpy_batched", size=n),
            rate("numpy_soa", size=n),
            _serial_rate(res.get("pinocchio")),
        ]
        cells = [d, f"{n:,}", str(r.get("devices", 1)), f"{r['cores_busy']:.2f}", f"{r['peak_rss_mib']:.0f}"]
        cells += ["-" if o is None else f"{v / o:,.1f}" for o in others]
        out.append("| " + " | ".join(cells) + " |")
    return out


def _markdown(result, current: bool = True) -> str:
    """Returns the record as the Markdown tables of benchmarks/RESULTS.md. A record that is not
    ``current`` (it measured older code, ``harness.current``) gives no times or rates: speed-ups
    and counts within the record, the floors that are ratios."""
    res, m, cfg = result["results"], result["machine"], result["config"]
    steps = cfg["steps"]
    rate = lambda key, **kw: _rate(res.get(key) or [], **kw)  # noqa: E731
    np_steps = cfg.get("numpy_steps", steps)
    what = (
        f"{steps} steps of {DT * 1e3:g} ms "
        f"(NumPy and Pinocchio: {np_steps}), {m['device']} ({m['cpu_count']} CPUs, {m['cpu_model']}), "
        f"{m.get('device_count', 1)} JAX device(s), jax {m['jax']}, "
        f"XLA_FLAGS `{m.get('xla_flags') or ''}`, load average {m['loadavg_start']} at the start "
        f"and {m['loadavg_end']} at the end."
    )
    out = [harness.heading(result, what), ""]
    if not current:
        out += [harness.stale_note(result), ""]
        out += _stale_markdown(result)
        out += _stage_markdown(result, current=False)
        out += [
            "",
            "| floor (a ratio within the record) | measured | floor | verdict |",
            "|---|---:|---:|---|",
        ]
        for f in result["floors"]:
            if " / " not in f["name"]:
                continue
            v = f["measured"]
            verdict = "not measured" if v is None else ("met" if f["met"] else "**missed**")
            out.append(f"| {f['name']} | {_fmt_measured(v)} | >= {f['floor']:,.10g} | {verdict} |")
        return "\n".join(out) + "\n"
    out += [
        "Particle-steps per second (wall clock; median of the repeats):",
        "",
        "| dtype | particles | devices | compile s | steady s | vmap | particles/s | cores busy "
        "| vmap per CPU-s | peak RSS MiB | run RSS MiB | vmap, 1 device | loop of jitted ise | NumPy "
        "| NumPy batched | NumPy SoA | Pinocchio |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in res.get("vmap", []):
        if "particle_steps_per_s" not in r:
            continue
        d, n = r["dtype"], r["size"]
        cells = [
            d,
            f"{n:,}",
            str(r.get("devices", 1)),
            f"{r['compile_s']:.1f}",
            f"{r['median_s']:.3f}",
            _fmt_rate(r["particle_steps_per_s"]),
            f"{r['particles_per_s']:,.1f}",
            f"{r['cores_busy']:.2f}",
            _fmt_rate(r.get("particle_steps_per_cpu_s")),
            f"{r['peak_rss_mib']:.0f}",
            "-" if r.get("run_peak_rss_mib") is None else f"{r['run_peak_rss_mib']:.0f}",
            _fmt_rate(rate("one_device", dtype=d, size=n)),
            _fmt_rate(_serial_rate(res.get("loop"), dtype=d)),
            _fmt_rate(_serial_rate(res.get("numpy"))),
            _fmt_rate(rate("numpy_batched", size=n)),
            _fmt_rate(rate("numpy_soa", size=n)),
            _fmt_rate(_serial_rate(res.get("pinocchio"))),
        ]
        out.append("| " + " | ".join(cells) + " |")
    out += [
        "",
        "NumPy and Pinocchio columns are float64 whatever the row's dtype (they have no float32 "
        "path); the serial ones (loop of jitted ise, NumPy per particle, Pinocchio) at their "
        "largest size run; `-` = not run or skipped (see the JSON for why).",
    ]
    hz = [r for r in res.get("horizon", []) if "particle_steps_per_s" in r]
    if hz:
        out += [
            "",
            "| horizon (steps) | dtype | particles | steady s | particle-steps/s | cores busy | per CPU-s |",
            "|---:|---|---:|---:|---:|---:|---:|",
        ]
        main = [
            r
            for r in res.get("vmap", [])
            if r.get("dtype") == hz[0]["dtype"] and r.get("size") == hz[0]["size"] and "median_s" in r
        ]
        for r in sorted(hz + main, key=lambda r: r["steps"]):
            out.append(
                f"| {r['steps']} | {r['dtype']} | {r['size']:,} | {r['median_s']:.3f} | "
                f"{_fmt_rate(r['particle_steps_per_s'])} | {r['cores_busy']:.2f} | "
                f"{_fmt_rate(r.get('particle_steps_per_cpu_s'))} |"
            )
    tune = res.get("tune") or {}
    if tune:
        out += [
            "",
            "| dtype | what | first call s | second call s | steady s (median) | particle-steps/s |",
            "|---|---|---:|---:|---:|---:|",
        ]
        for d, t in tune.items():
            if "tune" not in t:
                out.append(f"| {d} | tune | {t.get('error', t)} | | | |")
                continue
            a, s = t["tune"], t["sweep"]
            out.append(
                f"| {d} | `tune`, {a['n_particles']} x {a['iters']} {a['variant']} | "
                f"{a['first_call_s']:.2f} | {a['second_call_s']:.2f} | {a['median_s']:.3f} | "
                f"{_fmt_rate(a['particle_steps_per_s'])} |"
            )
            out.append(
                f"| {d} | `tune_sweep`, {len(s['k_envs'])} stiffnesses | {s['first_call_s']:.2f} | "
                f"{s['second_call_s']:.2f} | {s['outer_jit_median_s']:.3f} | "
                f"{_fmt_rate(s['particle_steps_per_s'])} |"
            )
    out += _stage_markdown(result)
    out += ["", "| floor | measured | floor | verdict |", "|---|---:|---:|---|"]
    for f in result["floors"]:
        v = f["measured"]
        verdict = "not measured" if v is None else ("met" if f["met"] else "**missed**")
        cmp = "<" if f.get("kind") == "ceiling" else ">="
        out.append(f"| {f['name']} | {_fmt_measured(v)} | {cmp} {f['floor']:,.10g} | {verdict} |")
    return "\n".join(out) + "\n"


def _print_table(result):
    res = result["results"]
    print()
    print(
        f"jaxforce closed loop, {result['config']['steps']} steps of {DT * 1e3:g} ms, "
        f"{result['machine']['device']} ({result['machine']['cpu_count']} CPUs), "
        f"jax {result['machine']['jax']}; particle-steps/s"
    )
    head = (
        f"{'dtype':8} {'size':>6} | {'compile s':>9} {'steady s':>9} {'vmap':>11} {'particles/s':>11} "
        f"{'cores':>5} {'RSS MiB':>8} {'devs':>4} | {'1 device':>11} {'loop':>9} | {'numpy':>7} "
        f"{'np batch':>9} {'np SoA':>9} {'pinocchio':>9}"
    )
    print(head)
    print("-" * len(head))
    others = {
        k: res.get(k) or []
        for k in ("loop", "numpy", "numpy_batched", "numpy_soa", "pinocchio", "one_device")
    }
    for r in res.get("vmap", []):
        if "particle_steps_per_s" not in r:
            continue
        d, n = r["dtype"], r["size"]
        np_rates = [
            _serial_rate(others["numpy"]),
            _rate(others["numpy_batched"], size=n),
            _rate(others["numpy_soa"], size=n),
            _serial_rate(others["pinocchio"]),
        ]
        print(
            f"{d:8} {n:>6} | {r['compile_s']:>9.2f} {r['median_s']:>9.3f} "
            f"{_fmt_rate(r['particle_steps_per_s']):>11} {r['particles_per_s']:>11,.1f} "
            f"{r['cores_busy']:>5.2f} {r['peak_rss_mib']:>8.0f} {r.get('devices', 1):>4} | "
            f"{_fmt_rate(_rate(others['one_device'], dtype=d, size=n)):>11} "
            f"{_fmt_rate(_serial_rate(others['loop'], dtype=d)):>9} | "
            + " ".join(f"{_fmt_rate(v):>{w}}" for v, w in zip(np_rates, (7, 9, 9, 9)))
        )
    for r in res.get("horizon", []):
        if "particle_steps_per_s" in r:
            print(
                f"horizon {r['steps']} steps, {r['dtype']} x {r['size']}: {r['median_s']:.3f} s, "
                f"{_fmt_rate(r['particle_steps_per_s'])} particle-steps/s"
            )
    for dtype, t in (res.get("tune") or {}).items():
        if "tune" in t:
            a, s = t["tune"], t["sweep"]
            print(
                f"tune {dtype} ({a['n_particles']} x {a['iters']} {a['variant']}): first call "
                f"{a['first_call_s']:.2f} s, steady {a['median_s']:.3f} s | sweep x{len(s['k_envs'])}: "
                f"first {s['first_call_s']:.2f} s, second {s['second_call_s']:.2f} s, "
                f"steady (outer jit) {s['outer_jit_median_s']:.3f} s"
            )
        else:
            print(f"tune {dtype}: {t}")
    for line in _stage_markdown(result):
        print(line)
    for key in ("vmap", "loop", "numpy", "numpy_batched", "numpy_soa", "pinocchio", "one_device", "horizon"):
        for r in res.get(key) or []:
            if isinstance(r, dict) and "skipped" in r:
                where = f" {r['dtype']} x {r['size']}" if "size" in r else ""
                print(f"{key}{where}: skipped, {r['skipped']}")
    print()
    for f in result["floors"]:
        m = f["measured"]
        verdict = "not measured" if m is None else ("met" if f["met"] else "MISSED")
        cmp = "<" if f.get("kind") == "ceiling" else ">="
        print(f"  {f['name']}: {_fmt_measured(m)} ({cmp} {f['floor']:,.10g}): {verdict}")
    for e in _errors(res):
        print("  ERROR:", e["error"][-600:])


def _parse(argv):
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--sizes",
        type=int,
        nargs="+",
        default=[1000, 10000],
        help="swarm sizes of the vmap rows (default 1000 10000; 100000 fits in memory too)",
    )
    ap.add_argument(
        "--steps",
        type=int,
        default=500,
        help="horizon of the vmap rows in 1 ms steps (default 500: the rate per particle-step does "
        "not depend on it, see --extra-horizons)",
    )
    ap.add_argument("--dtypes", nargs="+", default=["float32", "float64"], choices=["float32", "float64"])
    ap.add_argument("--repeats", type=int, default=3, help="timed calls after warm-up (median; default 3)")
    ap.add_argument(
        "--large-size", type=int, default=10000, help="sizes >= this use --large-repeats (default 10000)"
    )
    ap.add_argument(
        "--large-repeats",
        type=int,
        default=2,
        help="repeats for sizes >= --large-size (default 2)",
    )
    ap.add_argument("--k-env", type=float, default=500.0, help="wall stiffness, N/m (paper case: 500)")
    ap.add_argument("--device", default="cpu", choices=["cpu", "gpu"])
    ap.add_argument(
        "--cpu-devices",
        type=int,
        default=os.cpu_count() or 1,
        help="host CPU devices of the JAX workers, the swarm sharded over them (default: one per "
        "core, %(default)s here; set by jax_num_cpu_devices)",
    )
    ap.add_argument(
        "--one-device-sizes",
        type=int,
        nargs="*",
        default=[10000],
        help="also run vmap float32 on one CPU device at these sizes (default 10000)",
    )
    ap.add_argument(
        "--cap",
        type=float,
        default=150.0,
        help="seconds per size for the slow baselines (loop, NumPy, Pinocchio; default 150)",
    )
    ap.add_argument("--loop-sizes", type=int, nargs="+", default=[10], help="Python loop sizes (default 10)")
    ap.add_argument(
        "--numpy-steps",
        type=int,
        default=None,
        help="horizon of the NumPy and Pinocchio baselines (default min(--steps, 200): a Python "
        "loop over time, the same work every step)",
    )
    ap.add_argument("--numpy-sizes", type=int, nargs="+", default=[1], help="NumPy per particle (default 1)")
    ap.add_argument(
        "--numpy-batched-sizes",
        type=int,
        nargs="+",
        default=[1000],
        help="sizes of the plain batched NumPy (default 1000)",
    )
    ap.add_argument(
        "--numpy-soa-sizes",
        type=int,
        nargs="+",
        default=[1000, 10000],
        help="sizes of the structure-of-arrays batched NumPy (default 1000 10000)",
    )
    ap.add_argument("--pinocchio-sizes", type=int, nargs="+", default=[1])
    ap.add_argument("--no-loop", action="store_true", help="skip the Python loop of jitted ise")
    ap.add_argument("--no-numpy", action="store_true", help="skip the NumPy baselines")
    ap.add_argument("--no-pinocchio", action="store_true", help="skip the Pinocchio baseline")
    ap.add_argument(
        "--pinocchio-python",
        default=None,
        help="interpreter with pinocchio (and numpy) for that baseline (default: this one)",
    )
    ap.add_argument("--no-tune", action="store_true", help="skip timing tune and tune_sweep")
    ap.add_argument("--tune-variant", default="paper", choices=["paper", "standard"])
    ap.add_argument("--tune-steps", type=int, default=2000, help="tune's horizon (default 2000, the paper's)")
    ap.add_argument("--tune-dtypes", nargs="+", default=["float32"], choices=["float32", "float64"])
    ap.add_argument(
        "--tune-repeats",
        type=int,
        default=3,
        help="timed calls of tune and of the sweep after warm-up (default 3)",
    )
    ap.add_argument("--no-stages", action="store_true", help="skip the step by stage and the peak")
    ap.add_argument("--stage-size", type=int, default=10000, help="swarm of the stage programs")
    ap.add_argument("--stage-repeats", type=int, default=5, help="timings per stage program (default 5)")
    ap.add_argument(
        "--stage-min-s", type=float, default=0.05, help="least seconds per stage timing (default 0.05)"
    )
    ap.add_argument(
        "--peak-elements",
        type=int,
        default=1 << 20,
        help="elements per device of the elementwise peak (default 2^20)",
    )
    ap.add_argument(
        "--extra-horizons",
        type=int,
        nargs="*",
        default=[2000],
        help="also time vmap float32 at --horizon-size with these horizons (default 2000)",
    )
    ap.add_argument("--horizon-size", type=int, default=1000)
    ap.add_argument(
        "--xla-emitters",
        default="default",
        choices=["classic", "default"],
        help="XLA CPU emitters: 'default' leaves XLA's own choice (what the library and the "
        "jaxforce command run with); 'classic' adds " + CLASSIC_EMITTERS + " (unless XLA_FLAGS "
        "already chooses), as the test suite does",
    )
    ap.add_argument(
        "--xla-fusion",
        default="multi-output",
        choices=["multi-output", "default"],
        help="XLA CPU fusion: 'multi-output' (default) adds jaxforce.fusion.MULTI_OUTPUT_FUSION, as the "
        "jaxforce command does; 'default' removes XLA_FLAGS' --xla_backend_extra_options (XLA's own "
        "fusion, what a Python caller gets who does not set it)",
    )
    ap.add_argument("--no-cost", action="store_true", help="skip XLA cost analysis")
    ap.add_argument("--worker-timeout", type=float, default=3600.0)
    ap.add_argument("--out", default=str(HERE / "results"), help="directory of the JSON record")
    args = ap.parse_args(argv)
    if args.numpy_steps is None:
        args.numpy_steps = min(args.steps, 200)
    if args.cpu_devices < 1:
        ap.error(f"--cpu-devices must be >= 1, got {args.cpu_devices}")
    return args


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--worker"]:
        return _worker_main(argv[1])
    if argv[:1] == ["--markdown"]:  # the tables of RESULTS.md from a record
        print(_markdown(json.loads(Path(argv[1]).read_text())), end="")
        return 0
    args = _parse(argv)
    started = datetime.datetime.now()
    common = {"steps": args.steps, "k_env": args.k_env, "device": args.device}
    common["cpu_devices"] = args.cpu_devices
    if args.device != "cpu":  # fail fast, before minutes of measurements
        info = spawn_worker(dict(common, kind="info", dtype="float32"), args)
        if "device_missing" in info:
            print(f"error: {info['device_missing']}", file=sys.stderr)
            return 2
        if "error" in info:
            print(f"error: {info['error']}", file=sys.stderr)
            return 1
    host = socket.gethostname()
    suffix = "-gpu" if args.device == "gpu" else ""
    # Each worker is a unit of work that an interrupted run resumes from (harness.cases: the same
    # command, script and jaxforce source); a worker that failed is not kept, so it runs again.
    with harness.cases(
        Path(args.out) / f"{host}{suffix}.json", "particles_per_second.py", list(argv)
    ) as case:
        count = itertools.count()

        def spawn(spec, args, python=None):
            digest = hashlib.sha256(json.dumps([spec, python], sort_keys=True).encode()).hexdigest()[:12]
            name = f"{next(count):03d}-{spec.get('kind', 'worker')}-{digest}"
            return case(name, lambda: spawn_worker(spec, args, python), keep=_succeeded)

        load_start = loadavg()
        res: dict = {"vmap": []}

        def repeats_for(n):
            return args.large_repeats if (args.large_repeats and n >= args.large_size) else args.repeats

        def vmap_spec(dtype, n, **kw):
            spec = dict(
                common, kind="vmap", dtype=dtype, size=n, repeats=repeats_for(n), cost=not args.no_cost
            )
            return dict(spec, **kw)

        for dtype in args.dtypes:  # each dtype's loop right after its vmap runs: similar machine load
            for n in args.sizes:
                res["vmap"].append(spawn(vmap_spec(dtype, n), args))
            if not args.no_loop:
                out = spawn(
                    dict(
                        common,
                        kind="loop",
                        dtype=dtype,
                        sizes=args.loop_sizes,
                        repeats=args.repeats,
                        cap_s=args.cap,
                    ),
                    args,
                )
                res.setdefault("loop", []).extend(out.get("records", [out]))
        if args.one_device_sizes and args.device == "cpu":
            res["one_device"] = [
                spawn(vmap_spec("float32", n, cpu_devices=1, cost=False), args) for n in args.one_device_sizes
            ]
        if not args.no_stages:
            res["stages"] = {
                d: spawn(
                    dict(
                        common,
                        kind="stages",
                        dtype=d,
                        size=args.stage_size,
                        repeats=args.stage_repeats,
                        min_s=args.stage_min_s,
                        peak_elements=args.peak_elements,
                    ),
                    args,
                )
                for d in args.dtypes
            }
        np_common = dict(common, steps=args.numpy_steps, repeats=args.repeats, cap_s=args.cap)
        if not args.no_numpy:
            for mode, key, sizes in (
                ("single", "numpy", args.numpy_sizes),
                ("batched", "numpy_batched", args.numpy_batched_sizes),
                ("soa", "numpy_soa", args.numpy_soa_sizes),
            ):
                out = spawn(dict(np_common, kind="numpy", mode=mode, sizes=sizes), args)
                res[key] = out.get("records", [out])
        if not args.no_pinocchio:
            out = spawn(
                dict(np_common, kind="pinocchio", sizes=args.pinocchio_sizes),
                args,
                python=args.pinocchio_python,
            )
            res["pinocchio"] = out.get("records", [out])
            res["pinocchio_info"] = {k: v for k, v in out.items() if k != "records"}
        if args.extra_horizons:
            res["horizon"] = [
                spawn(vmap_spec("float32", args.horizon_size, steps=s, cost=False), args)
                for s in args.extra_horizons
            ]
        if not args.no_tune:
            res["tune"] = {
                d: spawn(
                    dict(
                        common,
                        kind="tune",
                        dtype=d,
                        steps=args.tune_steps,
                        n_particles=10,
                        iters=15,
                        variant=args.tune_variant,
                        k_envs=list(SWEEP_K_ENVS),
                        repeats=args.tune_repeats,
                    ),
                    args,
                )
                for d in args.tune_dtypes
            }

        info = _first_env(res) or spawn(dict(common, kind="info", dtype="float32"), args)
        result = harness.new_record("particles_per_second.py", list(argv), SCHEMA)
        result.update(
            host=host,
            date=started.isoformat(timespec="seconds"),
            wall_s=(datetime.datetime.now() - started).total_seconds(),
            loadavg_start=load_start,
        )
        result.update(
            {
                "machine": {
                    **harness.machine(),
                    "numpy": np.__version__,
                    "loadavg_start": load_start,
                    "loadavg_end": loadavg(),
                    "xla_flags": _xla_flags(args),
                    **info,
                },
                "config": {
                    "sizes": args.sizes,
                    "steps": args.steps,
                    "dtypes": args.dtypes,
                    "dt": DT,
                    "k_env": args.k_env,
                    "repeats": args.repeats,
                    "large_size": args.large_size,
                    "large_repeats": args.large_repeats,
                    "cap_s": args.cap,
                    "device": args.device,
                    "xla_emitters": args.xla_emitters,
                    "xla_fusion": args.xla_fusion,
                    "tune_variant": args.tune_variant,
                    "tune_steps": args.tune_steps,
                    "numpy_steps": args.numpy_steps,
                    "cpu_devices": args.cpu_devices,
                    "stage_size": args.stage_size,
                    "particles": "log-uniform in [0.1, 1000]^3, seed 0, row 0 = (1, 60, 10)",
                },
                "results": res,
            }
        )
        result["floors"] = _floors(res, args.steps)
        result["gpu_model"] = _gpu_models(res)
        _print_table(result)
        harness.write_record(result, Path(args.out) / f"{host}-{started.date().isoformat()}{suffix}.json", "")
    return 1 if _errors(res) else 0


def _succeeded(result) -> bool:
    """Returns whether a worker's result holds no error (only those are kept for a resumed run)."""
    return not _errors(result) and "device_missing" not in result


def _first_env(tree):
    """Returns the first JAX environment record (jax version, device) a worker reported."""
    if isinstance(tree, dict):
        if isinstance(tree.get("env"), dict):
            return tree["env"]
        tree = list(tree.values())
    if isinstance(tree, list):
        for v in tree:
            env = _first_env(v)
            if env:
                return env
    return None


def _errors(tree) -> list:
    """Returns every worker error record found in the results tree."""
    if isinstance(tree, dict):
        return [tree] if "error" in tree else [e for v in tree.values() for e in _errors(v)]
    if isinstance(tree, list):
        return [e for v in tree for e in _errors(v)]
    return []


if __name__ == "__main__":
    sys.exit(main())
