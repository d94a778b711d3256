"""The suite compiles without LLVM's optimiser (``conftest.py``); users' programs are optimised.
Both make the same IEEE operations, except that the optimiser may fuse a multiply and an add into
one rounding: the closed loop's values may differ by rounding (which a stiff contact's steps
amplify, as they amplify any), and by nothing else.

A fresh process at XLA's default code generation (the suite's code-generation flags removed,
its fusion options kept) computes the swarm's ISE of test_simulate's 61 particles in float64;
this process computes the same program unoptimised. float64, because there the agreement is
tight enough to show that only rounding differs (float32 programs make the same operations at
half the width, and a rounding difference grows over a stiff contact's steps to about 1e-5).
"""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxforce as jf
from jaxforce.tune import swarm_ise

ROOT = Path(__file__).resolve().parents[1]
SHORT = jf.Task(duration=0.4)  # test_simulate's horizon: its swarm programs, compiled once
SUITE_CODEGEN = (
    "--xla_backend_optimization_level",
    "--xla_cpu_parallel_codegen_split_count",
    "--xla_llvm_disable_expensive_passes",
)

CASES = textwrap.dedent("""
    import jax, jax.numpy as jnp, numpy as np
    import jaxforce as jf
    from jaxforce.tune import swarm_ise
    P = np.exp(np.random.default_rng(0).uniform(np.log(0.1), np.log(200.0), (64, 3)))[:61]
    SHORT = jf.Task(duration=0.4)
    def ises():
        return [float(v) for v in jax.jit(swarm_ise)(jnp.asarray(P), SHORT)]
""")


def _default_codegen(flags: str) -> str:
    return " ".join(f for f in flags.split() if not f.startswith(SUITE_CODEGEN))


def test_the_suite_compiles_unoptimised_and_the_fresh_process_does_not():
    flags = os.environ["XLA_FLAGS"]
    assert "--xla_backend_optimization_level=0" in flags.split()
    kept = _default_codegen(flags)
    assert "xla_backend_optimization_level" not in kept and "xla_cpu_parallel_codegen" not in kept
    assert "--xla_cpu_use_fusion_emitters=false" in kept.split()


def test_optimised_code_gives_the_unoptimised_swarms_ise(x64):
    env = dict(os.environ, XLA_FLAGS=_default_codegen(os.environ["XLA_FLAGS"]), JAX_ENABLE_X64="1")
    env["PYTHONPATH"] = str(ROOT)
    worker = CASES + 'import json\nprint("RESULT " + json.dumps(ises()))\n'
    proc = subprocess.run(
        [sys.executable, "-c", worker], env=env, capture_output=True, text=True, timeout=600, cwd=ROOT
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    optimised = json.loads(next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT "))[7:])
    P = np.exp(np.random.default_rng(0).uniform(np.log(0.1), np.log(200.0), (64, 3)))[:61]
    f64 = np.asarray(jax.jit(swarm_ise)(jnp.asarray(P), SHORT))
    finite = np.isfinite(f64)
    assert finite.sum() > 32  # most of the draw is a finite run, the rest scores +inf either way
    optimised = np.asarray(optimised)
    np.testing.assert_array_equal(np.isfinite(optimised), finite)
    np.testing.assert_allclose(optimised[finite], f64[finite], rtol=1e-11)  # measured: 6.3e-14
