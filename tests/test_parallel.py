"""The swarm on several devices and processes: the CLI's one device per core, and a tune_sweep
run by two ``jax.distributed`` CPU processes, equal bit for bit to one device (same key; the
sharded swarm on several devices of one process is checked in test_pso).

Device counts are fixed when JAX starts, so every multi-device run is a subprocess; the
one-device references run in the test process, at the shapes test_tune compiles (T = 0.5 s,
6 particles × 3 iterations), so they share its programs.
"""

import json
import os
import socket
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxforce as jf
from jaxforce.tune import swarm_ise

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _env(devices=None):
    """The test process's environment (conftest's XLA flags and compilation cache) with the
    checkout importable, the CPU as the platform and XLA_FLAGS forcing ``devices`` host devices
    (None: no count)."""
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    flags = [f for f in env.get("XLA_FLAGS", "").split() if "force_host_platform_device_count" not in f]
    if devices is not None:
        flags.append(f"--xla_force_host_platform_device_count={devices}")
    env["XLA_FLAGS"] = " ".join(flags)
    env["PYTHONPATH"] = REPO + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _result_line(stdout):
    line = [ln for ln in stdout.splitlines() if ln.startswith("RESULT")][-1]
    return json.loads(line[len("RESULT") :])


def test_cli_makes_one_cpu_device_per_core_and_keeps_an_xla_flags_count():
    script = (
        "from jaxforce import cli; cli._use_cpu_devices(None, one_per_core=True); "
        "import jax; print(jax.device_count())"
    )
    run = [sys.executable, "-c", script]
    default = subprocess.run(run, env=_env(), capture_output=True, text=True, timeout=120)
    assert default.returncode == 0, default.stderr
    assert int(default.stdout) == len(os.sched_getaffinity(0))
    kept = subprocess.run(run, env=_env(devices=3), capture_output=True, text=True, timeout=120)
    assert kept.returncode == 0, kept.stderr
    assert int(kept.stdout) == 3


def test_cli_cpu_devices_in_a_process_whose_jax_runs_exits_2_naming_it(capsys):
    from jaxforce.cli import main

    jax.devices()  # the backend runs: its device count is fixed
    with pytest.raises(SystemExit) as exit_:
        main(["simulate", "--cpu-devices", "3", "--m", "1", "--b", "1", "--k", "1"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2
    assert err.count("\n") == 1 and "argument --cpu-devices" in err and "already runs" in err


_MEMORY_ON_TWO_DEVICES = textwrap.dedent("""
    import jax, jax.numpy as jnp, numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec
    from jaxforce.experiments import runtime

    whole = NamedSharding(Mesh(np.asarray(jax.devices()), ("swarm",)), PartitionSpec())
    compiled = jax.jit(lambda x: jnp.ones((1000, 1000)) * x, out_shardings=whole).lower(1.0).compile()
    runtime.available_memory = lambda: 6 * 10**6  # room for one device's 4 MB, not for two
    try:
        runtime.check_memory(compiled, "two copies")
    except MemoryError as e:
        print("RESULT" + str(e))
""")


def test_memory_check_counts_every_cpu_device_in_the_host_ram():
    proc = subprocess.run(
        [sys.executable, "-c", _MEMORY_ON_TWO_DEVICES],
        env=_env(devices=2),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "RESULTtwo copies needs 0.008 GB" in proc.stdout


_SWEEP_PROCESS = textwrap.dedent("""
    import json, sys
    import jax
    jax.config.update("jax_num_cpu_devices", 1)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(sys.argv[1], num_processes=2, process_id=int(sys.argv[2]))
    import jax.numpy as jnp
    import jaxforce as jf

    r = jf.tune_sweep(jf.Task(duration=0.5), jnp.array([500.0, 2000.0]), jax.random.key(0), 6, 3)
    out = dict(processes=jax.process_count(), devices=jax.device_count(),
               local_devices=jax.local_device_count(), params=r.params.tolist(),
               fitness=r.fitness.tolist(), history_gbest=r.swarm.history_gbest.tolist(),
               history_positions=r.swarm.history_positions.tolist())
    print("RESULT" + json.dumps(out), flush=True)
    jax.distributed.shutdown()
""")


def _free_port():
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def test_tune_sweep_over_two_distributed_processes_equals_one_process():
    coordinator = f"localhost:{_free_port()}"
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _SWEEP_PROCESS, coordinator, str(i)],
            env=_env(),
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    try:
        outputs = [p.communicate(timeout=600) for p in procs]
    finally:
        for p in procs:
            p.kill()
    for p, (_, err) in zip(procs, outputs):
        assert p.returncode == 0, err[-3000:]
    results = [_result_line(out) for out, _ in outputs]
    for r in results:  # one device per process, the mesh over both, the whole result in each
        assert (r["processes"], r["devices"], r["local_devices"]) == (2, 2, 1)

    one = jf.tune_sweep(jf.Task(duration=0.5), jnp.array([500.0, 2000.0]), jax.random.key(0), 6, 3)
    for r in results:
        np.testing.assert_array_equal(np.float32(r["params"]), np.asarray(one.params))
        np.testing.assert_array_equal(np.float32(r["fitness"]), np.asarray(one.fitness))
        np.testing.assert_array_equal(np.float32(r["history_gbest"]), np.asarray(one.swarm.history_gbest))
        np.testing.assert_array_equal(
            np.float32(r["history_positions"]), np.asarray(one.swarm.history_positions)
        )


_SLICES_ON_TWO_DEVICES = textwrap.dedent("""
    import functools, json
    import jax, jax.numpy as jnp, numpy as np
    import jaxforce as jf
    from jaxforce import pso
    from jaxforce.tune import swarm_ise

    task = jf.Task(duration=0.3)
    P = jnp.asarray(json.loads(input()), jnp.float32)
    # 25 particles per device, run 8 at a time: 4 slices per device, the last padded
    split = jax.jit(lambda p: pso.evaluate(functools.partial(swarm_ise, chunk=8), p, (task,)))(P)
    print("RESULT" + json.dumps(dict(devices=jax.device_count(), split=np.asarray(split).tolist())))
""")


def test_swarm_ise_split_over_devices_and_sliced_equals_it_whole_on_one_device_bit_for_bit():
    P = np.exp(np.random.default_rng(1).uniform(np.log(0.1), np.log(200.0), (50, 3))).astype(np.float32)
    proc = subprocess.run(
        [sys.executable, "-c", _SLICES_ON_TWO_DEVICES],
        input=json.dumps(P.tolist()),
        env=_env(devices=2),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    out = _result_line(proc.stdout)
    assert out["devices"] == 2
    # here: one device, the swarm in one block and one slice of 56 (tune.LANES); the task a
    # constant of the program, as there (a traced task folds differently: float32's last bits)
    task = jf.Task(duration=0.3)
    whole = np.asarray(jax.jit(lambda p: swarm_ise(p, task))(jnp.asarray(P)))
    assert np.isfinite(whole).sum() > 25
    np.testing.assert_array_equal(np.float32(out["split"]), whole)
