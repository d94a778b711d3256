"""XLA CPU's multi-output fusion (what the ``jaxforce`` command and this suite run with) gives the
closed loop's ISE of XLA's default fusion, in float64.

The option changes which values XLA computes once and which it recomputes inside each loop that
uses them, never the arithmetic of a value, so the ISE may differ only by rounding. A fresh
process without the option (``xla_flags_with_fusion(..., "default")``) computes the ISE of each
case; this process (the suite's flags, ``conftest.py``) computes them with it.
"""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from jaxforce.fusion import MULTI_OUTPUT_FUSION, xla_flags_with_fusion

ROOT = Path(__file__).resolve().parents[1]

CASES = textwrap.dedent("""
    import jax, jax.numpy as jnp
    import jaxforce as jf
    PARAMS = jnp.array([[0.1, 13.0, 0.8], [1.0, 60.0, 10.0], [0.5, 30.0, 300.0]], jnp.float64)
    CASES = {
        "paper": jf.Task(duration=0.4),
        "delay_noise_damped_wall": jf.Task(duration=0.4, sensor_delay=3, force_noise_std=0.2,
                                           noise_key=jax.random.key(1), b_env=5.0),
        "panda_table": jf.Task(robot=jf.panda(), duration=0.3),
        "ur5_table": jf.Task(robot=jf.ur5(), duration=0.3),
    }
    def ise_of(task):
        return [float(v) for v in jax.jit(jax.vmap(jf.ise, (0, None)))(PARAMS, task)]
""")

WORKER = CASES + textwrap.dedent("""
    import json
    print("RESULT " + json.dumps({name: ise_of(task) for name, task in CASES.items()}))
""")


def test_xla_flags_with_fusion_adds_keeps_or_removes_the_option():
    assert xla_flags_with_fusion("", None) == MULTI_OUTPUT_FUSION
    assert xla_flags_with_fusion("--a=1", "multi-output") == f"--a=1 {MULTI_OUTPUT_FUSION}"
    own = "--a=1 --xla_backend_extra_options=xla_cpu_flatten_after_fusion"
    assert xla_flags_with_fusion(own, None) == own  # the caller's own extra options are kept
    assert xla_flags_with_fusion(own, "multi-output") == f"--a=1 {MULTI_OUTPUT_FUSION}"
    assert xla_flags_with_fusion(f"--a=1 {MULTI_OUTPUT_FUSION}", "default") == "--a=1"
    with pytest.raises(ValueError, match="fusion must be one of"):
        xla_flags_with_fusion("", "multi_output")


def test_the_benchmarks_set_the_commands_option():
    from benchmarks import compile_times

    assert compile_times._flags("classic", "multi-output") == f"{compile_times.CLASSIC} {MULTI_OUTPUT_FUSION}"
    assert compile_times._flags("default", "default") is None


def test_the_suite_runs_with_multi_output_fusion():
    # the premise of the comparison below: this process compiled with the option
    assert MULTI_OUTPUT_FUSION in os.environ["XLA_FLAGS"]


def test_multi_output_fusion_gives_the_default_fusions_ise_in_float64(x64):
    env = dict(os.environ)
    env["XLA_FLAGS"] = xla_flags_with_fusion(env.get("XLA_FLAGS", ""), "default")
    env["JAX_ENABLE_X64"] = "1"
    env["PYTHONPATH"] = str(ROOT)
    proc = subprocess.run(
        [sys.executable, "-c", WORKER], env=env, capture_output=True, text=True, timeout=600, cwd=ROOT
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    default = json.loads(next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT "))[7:])
    scope: dict = {}
    exec(CASES, scope)  # the same cases, compiled here with the option
    for name, task in scope["CASES"].items():
        ours = scope["ise_of"](task)
        assert np.all(np.isfinite(ours)), name
        np.testing.assert_allclose(ours, default[name], rtol=1e-9, err_msg=name)
