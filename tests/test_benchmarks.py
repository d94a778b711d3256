"""Tests of benchmarks/: the NumPy reference reproduces jaxforce's ISE, and the benchmark script runs.

The NumPy reference imports nothing from jaxforce, so agreement to 1e-12 in float64 cross-checks the
physics (FK, Jacobian, DLS IK, RNEA, mass matrix, impedance filter, wall) as well as the benchmark's
baseline. The benchmark runs in its tiny mode as a subprocess, so the script cannot rot.
"""

import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxforce
from benchmarks import numpy_reference, particles_per_second, render_docs, stages

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"

PAPER = (1.0, 60.0, 10.0)  # (m, b, k) of the paper's case


def _both(params, duration, k_env):
    task = jaxforce.Task(duration=duration, k_env=k_env)
    ours = float(jaxforce.ise(jnp.asarray(params, jnp.float64), task))
    ref = numpy_reference.simulate_ise(params, numpy_reference.Task(duration=duration, k_env=k_env))
    return ours, ref


@pytest.mark.parametrize(
    "params, k_env", [(PAPER, 500.0), ((0.1, 10.0, 0.1), 1000.0), ((30.0, 5.0, 300.0), 250.0)]
)
def test_numpy_reference_matches_ise_through_first_contact(x64, params, k_env):
    # 0.4 s covers the approach, the contact at ~0.17 s and the force transient; k_env is a Task
    # leaf, so the three cases share one compile.
    ours, ref = _both(params, 0.4, k_env)
    assert np.isfinite(ours) and ours > 0
    np.testing.assert_allclose(ours, ref, rtol=1e-12)  # measured: 2e-15 to 1.2e-14


def test_numpy_reference_matches_ise_on_the_papers_case(x64):
    ours, ref = _both(PAPER, 2.0, 500.0)
    np.testing.assert_allclose(ours, ref, rtol=1e-12)  # measured: 7e-16
    np.testing.assert_allclose(ours, 20.332136717400, rtol=1e-12)  # regression value (float64, this loop)


def test_batched_numpy_variants_match_the_per_particle_reference():
    # The last particle leaves the workspace (+inf) within 0.4 s: failures must match too.
    params = np.array([PAPER, (0.1, 10.0, 0.1), (30.0, 5.0, 300.0), (0.1, 0.1, 0.1)])
    task = numpy_reference.Task(duration=0.4)
    single = np.array([numpy_reference.simulate_ise(p, task, stop_on_failure=False) for p in params])
    for batched in (numpy_reference.simulate_ise_batched, numpy_reference.simulate_ise_soa):
        np.testing.assert_allclose(batched(params, task), single, rtol=1e-12)
    assert np.isinf(single[-1]) and np.all(np.isfinite(single[:-1]))


def test_pinocchio_backend_matches_the_reference_when_installed():
    pin = pytest.importorskip("pinocchio")
    task = numpy_reference.Task(duration=0.2)
    np.testing.assert_allclose(
        numpy_reference.simulate_ise_pinocchio(PAPER, task),
        numpy_reference.simulate_ise(PAPER, task),
        rtol=1e-12,
    )
    assert pin.__version__


def _run_bench(*args, timeout=240):
    cmd = [sys.executable, str(BENCH / "particles_per_second.py"), *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def test_benchmark_tiny_mode_writes_a_valid_record(tmp_path):
    proc = _run_bench(
        "--sizes",
        "32",
        "--steps",
        "50",
        "--dtypes",
        "float32",
        "--repeats",
        "2",
        "--no-loop",
        "--no-tune",
        "--no-pinocchio",
        "--extra-horizons",
        "--one-device-sizes",
        "--numpy-sizes",
        "4",
        "--numpy-batched-sizes",
        "4",
        "--numpy-soa-sizes",
        "4",
        "--cpu-devices",
        "2",
        "--stage-size",
        "4",
        "--stage-repeats",
        "2",
        "--stage-min-s",
        "0.001",
        "--peak-elements",
        "512",
        "--out",
        str(tmp_path),
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    (path,) = tmp_path.glob("*.json")
    record = json.loads(path.read_text())
    assert {"schema", "host", "date", "command", "machine", "config", "results", "floors"} <= set(record)
    machine = record["machine"]
    assert machine["jax"] == jax.__version__ and machine["cpu_count"] >= 1
    assert machine["platform"] and machine["device"] and len(machine["loadavg_start"]) == 3
    assert machine["device_count"] == 2
    assert record["config"]["sizes"] == [32] and record["config"]["steps"] == 50

    vmap = record["results"]["vmap"]
    assert [(r["dtype"], r["size"], r["steps"]) for r in vmap] == [("float32", 32, 50)]
    for r in vmap:
        # the swarm of 32 over both host devices, as tune splits it (16 per device, mesh's minimum)
        assert r["devices"] == 2 and r["sharded"]
        assert r["out_dtype"] == "float32" and r["repeats"] == 2 and len(r["times_s"]) == 2
        assert r["compile_s"] > 0 and r["median_s"] > 0 and r["peak_rss_mib"] > 0
        np.testing.assert_allclose(r["particle_steps_per_s"], r["size"] * 50 / r["median_s"])
        assert r["cost"]["flops"] > 0
    for key in ("numpy", "numpy_batched", "numpy_soa"):
        assert [r["size"] for r in record["results"][key]] == [4]
        assert all(r["particle_steps_per_s"] > 0 for r in record["results"][key])
    # Particle 0 is the same in every implementation: float32 jaxforce vs float64 NumPy.
    np.testing.assert_allclose(
        vmap[0]["ise_particle0"], record["results"]["numpy"][0]["ise_particle0"], rtol=1e-3, atol=1e-6
    )
    assert all({"name", "floor", "measured", "met"} <= set(f) for f in record["floors"])
    assert "particle-steps/s" in proc.stdout
    _check_stages(record, tmp_path)


def _check_stages(record, tmp_path):
    rec = record["results"]["stages"]["float32"]
    assert rec["size"] == 4 and rec["devices"] == 2
    assert set(rec["stages"]) == {*stages.STAGES, stages.STEP}
    for raw in rec["stages"].values():
        assert raw["cost"]["flops"] > 0 and raw["hlo"]["fusions"] >= 1 and raw["median_s"] > 0
    # The straight-line step does the stages' work and more (sensing, filter, integrator ...).
    step = rec["stages"][stages.STEP]["cost"]["flops"]
    assert step > max(rec["stages"][s]["cost"]["flops"] for s in stages.STAGES)
    # The peak's flops as XLA counts them, summed over the devices: 2 per a·x + b, the chains'
    # w - 1 offsets and w - 1 additions of the sum, per element.
    peak = rec["peak"]
    assert {r["devices"] for r in peak["runs"]} == {1, 2}
    for r in peak["runs"]:
        w = r["width"]
        assert r["elements"] == 512 * r["devices"]
        assert r["flops"] == r["elements"] * (2 * w * stages.FMA_CHAIN + 2 * (w - 1))
        np.testing.assert_allclose(r["gflops"], r["flops"] / r["median_s"] / 1e9)
    assert peak["gflops"] == max(r["gflops"] for r in peak["runs"] if r["devices"] == 2)

    rows = {r["stage"]: r for r in stages.table(rec)}
    for key in ("ns", "flops", "bytes accessed"):
        parts = sum(rows[s][key] for s in (*stages.STAGES, "rest"))
        np.testing.assert_allclose(parts, rows["step"][key], rtol=1e-12)
    for s in stages.STAGES:
        raw = rec["stages"][s]
        np.testing.assert_allclose(rows[s]["flops"], raw["cost"]["flops"] / 4)
        np.testing.assert_allclose(rows[s]["ns"], raw["median_s"] / 4 * 1e9)
        np.testing.assert_allclose(rows[s]["roofline"], rows[s]["flops"] / rows[s]["ns"] / peak["gflops"])

    (model,) = record["gpu_model"]
    flops, nbytes = rows["step"]["flops"], rows["step"]["bytes accessed"]
    assert model["flops_per_particle_step"] == flops and model["bytes_per_particle_step"] == nbytes
    np.testing.assert_allclose(model["expected_particle_steps_per_s"], min(3.35e12 / nbytes, 67e12 / flops))

    # RESULTS.md's tables show the record's numbers.
    md = particles_per_second._markdown(record)
    for s in stages.STAGES:
        line = next(x for x in md.splitlines() if x.startswith(f"| {stages.STAGE_LABELS[s]} |"))
        assert f"| {rows[s]['flops']:,.0f} |" in line and f"| {rec['stages'][s]['hlo']['fusions']} |" in line
    assert f"| {model['expected_particle_steps_per_s']:,.0f} |" in md
    text = (
        "<!-- bench:records -->\n<!-- /bench:records -->\n<!-- bench:command -->\n<!-- /bench:command -->\n"
    )
    text += "<!-- bench:record -->\n<!-- /bench:record -->\n"
    assert md in render_docs.render_results_md(text, tmp_path, ROOT)  # the record measured this checkout


@pytest.mark.skipif(bool(jax.devices()[0].platform == "gpu"), reason="a GPU is present")
def test_benchmark_without_a_gpu_exits_2_on_device_gpu(tmp_path):
    proc = _run_bench("--device", "gpu", "--sizes", "1", "--steps", "10", "--out", str(tmp_path))
    assert proc.returncode == 2
    assert "gpu" in proc.stderr.lower()
    assert not list(tmp_path.glob("*.json"))
