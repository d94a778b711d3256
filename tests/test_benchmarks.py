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
from benchmarks import numpy_reference

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"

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
        "4",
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
    assert record["config"]["sizes"] == [4] and record["config"]["steps"] == 50

    vmap = record["results"]["vmap"]
    assert [(r["dtype"], r["size"], r["steps"]) for r in vmap] == [("float32", 4, 50)]
    for r in vmap:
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


@pytest.mark.skipif(bool(jax.devices()[0].platform == "gpu"), reason="a GPU is present")
def test_benchmark_without_a_gpu_exits_2_on_device_gpu(tmp_path):
    proc = _run_bench("--device", "gpu", "--sizes", "1", "--steps", "10", "--out", str(tmp_path))
    assert proc.returncode == 2
    assert "gpu" in proc.stderr.lower()
    assert not list(tmp_path.glob("*.json"))
