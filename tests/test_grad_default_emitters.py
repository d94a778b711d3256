"""Both modes of differentiation through the closed loop compile with XLA's default settings.

This test removes XLA_FLAGS (and the suite's compilation cache) in a fresh process, so it checks
the programs as users get them by default: ``jax.grad`` (reverse mode, through ``ise``'s
forward-sensitivity rule) and ``jax.jvp`` (forward mode) of ``jf.ise``. Without the fusion cuts
of ``jaxforce._barrier`` and that rule, reverse mode took more than 15 minutes to compile. No
timing is asserted (the machine may be shared); both are checked against central differences.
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
    g = jax.grad(lambda q: jf.ise(q, task))(p)
    g.block_until_ready()
    t_grad = time.perf_counter() - t0
    d = jnp.array([0.3, -0.5, 0.8])
    _, jvp = jax.jvp(lambda q: jf.ise(q, task), (p,), (d,))
    h = 1e-6 * p
    e = 1e-6
    # every finite-difference point (and p itself) in one vmapped call: one more compile, not five
    pts = jnp.concatenate([p + jnp.diag(h), p - jnp.diag(h), jnp.stack([p + e * d, p - e * d, p])])
    vals = jax.vmap(lambda q: jf.ise(q, task))(pts)
    fd = (vals[:3] - vals[3:6]) / (2 * h)
    fd_d = (vals[6] - vals[7]) / (2 * e)
    print("RESULT " + json.dumps({"grad": [float(v) for v in g], "fd": [float(v) for v in fd],
                                  "jvp": float(jvp), "fd_jvp": float(fd_d),
                                  "ise": float(vals[8]), "grad_first_call_s": t_grad}))
""")


def test_grad_and_jvp_match_central_differences_with_default_settings():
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
    assert abs(res["jvp"] - res["fd_jvp"]) <= 1e-4 * abs(res["fd_jvp"]), (res["jvp"], res["fd_jvp"])
    # the two modes agree with each other: jvp along d is grad . d
    assert abs(res["jvp"] - sum(g * x for g, x in zip(res["grad"], (0.3, -0.5, 0.8)))) <= 1e-9 * abs(
        res["jvp"]
    )
