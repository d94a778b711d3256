"""Differentiation through the closed loop compiles with XLA's default settings.

This test removes XLA_FLAGS (and the suite's compilation cache) in a fresh process, so it checks
the program as users get it by default: ``jax.value_and_grad`` of ``jf.ise`` (reverse mode, through
``ise``'s forward-sensitivity rule; forward mode is checked in ``test_simulate.py``). Without
the fusion cuts of ``jaxforce._barrier`` and that rule, reverse mode took more than 15 minutes
to compile. No timing is asserted (the machine may be shared); the gradient is checked against
central differences.
"""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

WORKER = textwrap.dedent("""
    import json, time
    import jax
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_enable_compilation_cache", False)
    import jax.numpy as jnp
    import jaxforce as jf

    task = jf.Task(duration=0.3)
    p = jnp.array([0.1, 13.0, 0.8])
    t0 = time.perf_counter()
    value, g = jax.value_and_grad(lambda q: jf.ise(q, task))(p)
    g.block_until_ready()
    t_grad = time.perf_counter() - t0
    h = 1e-5 * p  # FD error ~4e-6 relative on the smallest component (1e-6: 6e-5, rounding)
    # the finite differences by the values of the same compiled program (one compile in all)
    vals = [float(jax.value_and_grad(lambda q: jf.ise(q, task))(q)[0])
            for q in (*(p + jnp.diag(h)), *(p - jnp.diag(h)))]
    fd = [(vals[i] - vals[i + 3]) / (2 * float(h[i])) for i in range(3)]
    print("RESULT " + json.dumps({"grad": [float(v) for v in g], "fd": fd, "ise": float(value),
                                  "grad_first_call_s": t_grad}))
""")


def test_grad_matches_central_differences_with_default_settings():
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    proc = subprocess.run(
        [sys.executable, "-c", WORKER], capture_output=True, text=True, timeout=1800, env=env, cwd=str(ROOT)
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    res = json.loads(line[len("RESULT ") :])
    assert res["ise"] > 0.0  # the run touches the wall: a non-trivial gradient
    for g, fd in zip(res["grad"], res["fd"]):
        assert abs(g - fd) <= 1e-4 * max(abs(fd), 1e-8), (res["grad"], res["fd"])
    assert any(abs(g) > 1e-6 for g in res["grad"]), res["grad"]
