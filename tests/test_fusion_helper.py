"""``jaxforce.fusion``: the swarm's programs compiled by a helper process with XLA CPU's
multi-output fusion, for a process that does not have it in ``XLA_FLAGS``.

The truth for the executable is this test process: the suite runs with the option in its own
``XLA_FLAGS`` (``conftest.py``), so a fresh process without it whose programs the helper
compiles must give this process's results bit for bit, and the float64 ISE pinned in
``tests/data/loop_regression.json``. The fallback, the key and the checks of the helper's reply
run here with ``XLA_FLAGS`` of the environment edited (what ``fusion`` reads per call; this
process's XLA keeps the flags it started with).
"""

import json
import os
import re
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxforce as jf
from jaxforce import fusion

ROOT = Path(__file__).resolve().parents[1]
PINNED = json.loads((ROOT / "tests" / "data" / "loop_regression.json").read_text())
TUNE = dict(n_particles=40, iters=2)  # 20 particles per device on two: split, one slice each

WORKER = textwrap.dedent("""
    import json, sys, warnings
    import jax
    jax.config.update("jax_num_cpu_devices", 2)
    import jax.numpy as jnp
    import jaxforce as jf
    from jaxforce import fusion
    warnings.simplefilter("error", RuntimeWarning)  # a fallback to this process's compile fails
    spec = json.loads(sys.argv[1])
    r = jf.tune(jf.Task(duration=0.3), jax.random.key(0), spec["n_particles"], spec["iters"])
    params = jnp.asarray(spec["params"], jnp.float64)
    ise = fusion.call(jax.jit(jax.vmap(jf.ise, (0, None))), params, jf.Task())
    print("RESULT " + json.dumps({
        "fitness": float(r.fitness), "params": [float(x) for x in r.params],
        "ise": [float(x) for x in ise],
        "programs": sorted(type(p).__name__ for p in fusion._PROGRAMS.values()),
        "devices": len(jax.devices()),
    }))
""")


@pytest.fixture
def without_the_option(monkeypatch):
    """XLA_FLAGS of the environment without --xla_backend_extra_options, and no executables kept."""
    monkeypatch.setenv("XLA_FLAGS", fusion.xla_flags_with_fusion(os.environ.get("XLA_FLAGS", ""), "default"))
    monkeypatch.delenv(fusion.OFF_SWITCH, raising=False)
    fusion.clear()
    yield
    fusion.clear()


def test_the_helpers_flags_are_the_callers_and_the_option():
    assert fusion.helper_flags("--a=1") == f"--a=1 {fusion.MULTI_OUTPUT_FUSION}"


def test_a_process_without_the_option_gets_the_commands_executable_bit_for_bit(x64):
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_ENABLE_X64="1", PYTHONPATH=str(ROOT))
    env["XLA_FLAGS"] = fusion.xla_flags_with_fusion(env.get("XLA_FLAGS", ""), "default")
    env.pop(fusion.OFF_SWITCH, None)
    spec = dict(TUNE, params=PINNED["params"])
    proc = subprocess.run(
        [sys.executable, "-c", WORKER, json.dumps(spec)], env=env, capture_output=True, text=True, timeout=900
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT "))[7:])
    assert out["devices"] == 2
    assert out["programs"] == ["Program", "Program"]  # both compiled by the helper, none here
    # this process has the option itself (one device: the split swarm gives the same bits)
    r = jf.tune(jf.Task(duration=0.3), jax.random.key(0), **TUNE)
    assert out["fitness"] == float(r.fitness)
    assert out["params"] == [float(x) for x in r.params]
    ise = jax.jit(jax.vmap(jf.ise, (0, None)))(jnp.asarray(PINNED["params"], jnp.float64), jf.Task())
    assert out["ise"] == [float(x) for x in ise]
    np.testing.assert_allclose(out["ise"], PINNED["ise"]["paper"], rtol=1e-12)


def test_the_helpers_executable_runs_like_jit_and_is_kept_per_program(without_the_option):
    f = jax.jit(lambda key, x: {"y": x * jax.random.normal(key, x.shape), "key": jax.random.split(key)[0]})
    key, x = jax.random.key(3), jnp.arange(4.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        t0 = time.perf_counter()
        out = fusion.call(f, key, x)
        wall = time.perf_counter() - t0
    ref = f(key, x)
    # where the compile went: this process's export, wait and load add up to at most the call's
    # wall clock, and the helper's lower, compile and serialize all lie within the wait
    (seconds,) = fusion.timings()
    mine, helpers = ("export", "wait", "load"), ("lower", "compile", "serialize")
    assert set(seconds) == {*mine, "helper_import", *(f"helper_{k}" for k in helpers)}
    assert all(v > 0 for v in seconds.values())
    assert sum(seconds[k] for k in mine) <= wall
    assert sum(seconds[f"helper_{k}"] for k in helpers) <= seconds["wait"]
    np.testing.assert_array_equal(out["y"], ref["y"])
    assert jnp.all(jax.random.key_data(out["key"]) == jax.random.key_data(ref["key"]))
    (program,) = fusion._PROGRAMS.values()
    assert isinstance(program, fusion.Program)
    np.testing.assert_array_equal(fusion.call(f, key, x + 1)["y"], f(key, x + 1)["y"])
    assert list(fusion._PROGRAMS.values()) == [program]  # the same program: no second helper
    fusion.call(f, key, jnp.arange(5.0))  # another shape is another program
    assert len(fusion._PROGRAMS) == 2


def test_a_failed_helper_falls_back_to_this_process_with_a_warning(without_the_option, monkeypatch):
    monkeypatch.setattr(fusion, "HELPER", "import sys; sys.exit('no helper here')")
    f = jax.jit(lambda x: jnp.sin(x) * 2)
    x = jnp.linspace(0, 1, 5)
    with pytest.warns(RuntimeWarning, match="no helper here"):
        out = fusion.call(f, x)
    np.testing.assert_array_equal(out, f(x))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        np.testing.assert_array_equal(fusion.call(f, x), f(x))  # decided once per program
    assert list(fusion._PROGRAMS.values()) == [f]


def test_an_executable_that_fails_its_first_run_falls_back(without_the_option, monkeypatch):
    def broken(self, *args):
        raise jax.errors.JaxRuntimeError("NOT_FOUND: Function fusion_kernel not found")

    monkeypatch.setattr(fusion.Program, "__call__", broken)
    f = jax.jit(lambda x: x - 1)
    with pytest.warns(RuntimeWarning, match="fusion_kernel not found"):
        np.testing.assert_array_equal(fusion.call(f, jnp.ones(2)), jnp.zeros(2))
    assert list(fusion._PROGRAMS.values()) == [f]


def test_no_interpreter_to_start_falls_back_too(without_the_option, monkeypatch):
    monkeypatch.setattr(fusion.sys, "executable", "/nonexistent/python")
    f = jax.jit(lambda x: x * 3)
    with pytest.warns(RuntimeWarning, match="did not start"):
        np.testing.assert_array_equal(fusion.call(f, jnp.ones(2)), jnp.full(2, 3.0))


def test_a_program_with_a_host_callback_is_compiled_here_silently(without_the_option):
    f = jax.jit(lambda x: jax.debug.callback(lambda v: None, x) or x + 1)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        np.testing.assert_array_equal(fusion.call(f, jnp.ones(3)), jnp.full(3, 2.0))
    assert list(fusion._PROGRAMS.values()) == [f]


def test_where_the_helper_applies(without_the_option, monkeypatch):
    assert fusion.applies((jnp.ones(2),))
    seen = []
    jax.jit(lambda x: seen.append(fusion.applies((x,))) or x)(jnp.ones(2))
    assert seen == [False]  # under an outer jit: the caller's program compiles it
    monkeypatch.setenv(fusion.OFF_SWITCH, "0")
    assert not fusion.applies((jnp.ones(2),))
    monkeypatch.setenv(fusion.OFF_SWITCH, "1")
    monkeypatch.setenv("XLA_FLAGS", fusion.MULTI_OUTPUT_FUSION)  # the command's process, or the caller's own
    assert not fusion.applies((jnp.ones(2),))


def test_the_key_separates_every_program():
    task = jf.Task(duration=0.3)
    f = jax.jit(lambda x, t: x)
    key = fusion.program_key(f, (jnp.ones(3), task), {"n": 1})
    assert key == fusion.program_key(f, (jnp.zeros(3), task.replace(k_env=10.0)), {"n": 1})  # values only
    assert key != fusion.program_key(f, (jnp.ones(3), task), {"n": 2})
    assert key != fusion.program_key(f, (jnp.ones(4), task), {"n": 1})
    assert key != fusion.program_key(f, (jnp.ones(3, jnp.int32), task), {"n": 1})
    assert key != fusion.program_key(f, (jnp.ones(3), jf.Task(duration=0.4)), {"n": 1})  # a static field
    assert key != fusion.program_key(jax.jit(lambda x, t: x), (jnp.ones(3), task), {"n": 1})


def test_a_reply_that_is_not_this_programs_executable_is_refused():
    module = b"module"
    good = {
        "payload": b"",
        "in_tree": None,
        "out_tree": None,
        "digest": __import__("hashlib").sha256(module).hexdigest(),
        "runtime": fusion._runtime(),
        "xla_flags": fusion.helper_flags(os.environ.get("XLA_FLAGS", "")),
    }
    fusion.check_reply(good, module)
    with pytest.raises(fusion.HelperError, match="another program"):
        fusion.check_reply(good, b"other module")
    with pytest.raises(fusion.HelperError, match="the helper ran"):
        fusion.check_reply(dict(good, runtime=("0.0.1", *good["runtime"][1:])), module)
    with pytest.raises(fusion.HelperError, match="other XLA_FLAGS"):
        fusion.check_reply(dict(good, xla_flags=""), module)
    with pytest.raises(fusion.HelperError, match="not an executable"):
        fusion.check_reply({"payload": b""}, module)


PROBE = textwrap.dedent("""
    import jax, jax.numpy as jnp, os
    f = jax.jit(lambda x: (jnp.sin(x) + 1, jnp.sin(x) * 2))
    text = f.lower(jnp.ones(1024)).compile().as_text()
    print("RESULT", text.count(" sine("), len(jax.devices()), os.cpu_count())
""")


def _probe(code: str) -> list[int]:
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env.update(JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT"))
    return [int(v) for v in line.split()[1:]]


def test_the_readmes_snippet_gives_the_whole_process_the_option():
    # XLA's default fusion copies the shared sine into both outputs' fusions; the option computes it once
    tour = (ROOT / "README.md").read_text().split("## API tour", 1)[1]
    snippet = next(b for b in re.findall(r"```python\n(.*?)```", tour, re.S) if "XLA_FLAGS" in b)
    assert snippet.startswith("import os\n") and fusion.MULTI_OUTPUT_FUSION.lstrip("-") in snippet
    sines, devices, cores = _probe(snippet + PROBE)
    assert sines == 1 and devices == cores
    assert _probe(PROBE)[0] == 2
