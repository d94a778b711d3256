"""The store of exported programs: a second process neither traces nor gets a stale program."""

import jax
import jax.numpy as jnp
import numpy as np

import jaxforce as jf
from jaxforce.experiments import CompileCache, Progress, programs


def _fn(traces):
    def fn(task, key):
        traces.append(1)  # runs once per trace, never when the stored program is used
        key, sub = jax.random.split(key)
        gain = task.robot.mass.sum() * task.k_env + task.duration  # a table, a leaf, a static field
        return {"x": gain * jax.random.normal(sub, (3,)), "key": key}

    return fn


def _run(store, task, traces):
    out, _ = CompileCache(store).run(("demo",), _fn(traces), (task, jax.random.key(7)), Progress(), "demo")
    return out


def test_a_stored_program_is_not_traced_again_and_gives_the_jitted_result(tmp_path):
    task = jf.Task(duration=0.5)
    traces = []
    first = _run(tmp_path, task, traces)
    assert len(traces) == 1 and len(list(tmp_path.glob("*" + programs.SUFFIX))) == 1
    second = _run(tmp_path, task, traces)  # a new CompileCache: what a new process has
    assert len(traces) == 1
    expected = jax.jit(_fn([]))(task, jax.random.key(7))
    for out in (first, second):
        np.testing.assert_array_equal(out["x"], expected["x"])
        assert jnp.issubdtype(out["key"].dtype, jax.dtypes.prng_key)
        np.testing.assert_array_equal(jax.random.key_data(out["key"]), jax.random.key_data(expected["key"]))
    # a new leaf value is an argument of the same program
    _run(tmp_path, task.replace(k_env=900.0), traces)
    assert len(traces) == 1


def test_any_change_of_structure_or_static_content_gives_a_new_program(tmp_path):
    task = jf.Task(duration=0.5)
    heavier = jf.puma560()._replace(mass=jf.puma560().mass * 2)
    keys = {
        programs.program_key(("demo",), (t, jax.random.key(0)))
        for t in (task, jf.Task(duration=0.6), jf.Task(duration=0.5, robot=heavier))
    }
    keys.add(programs.program_key(("other",), (task, jax.random.key(0))))
    keys.add(programs.program_key(("demo",), (task, jnp.zeros(2, jnp.uint32))))
    assert len(keys) == 5
    # in one store, a heavier robot does not get the first robot's program
    traces = []
    light = _run(tmp_path, task, traces)
    heavy = _run(tmp_path, task.replace(robot=heavier), traces)
    assert len(traces) == 2 and len(list(tmp_path.glob("*" + programs.SUFFIX))) == 2
    expected = jax.jit(_fn([]))(task.replace(robot=heavier), jax.random.key(7))
    np.testing.assert_array_equal(heavy["x"], expected["x"])
    assert not np.array_equal(heavy["x"], light["x"])


def test_a_damaged_entry_is_rebuilt_and_a_callback_program_compiles_as_usual(tmp_path):
    task = jf.Task(duration=0.5)
    traces = []
    _run(tmp_path, task, traces)
    (entry,) = tmp_path.glob("*" + programs.SUFFIX)
    entry.write_bytes(b"not a program")
    out = _run(tmp_path, task, traces)
    assert len(traces) == 2 and entry.stat().st_size > 100
    np.testing.assert_array_equal(out["x"], jax.jit(_fn([]))(task, jax.random.key(7))["x"])

    seen = []

    def with_callback(x):
        jax.debug.callback(lambda v: seen.append(float(v)), x)
        return 2 * x

    out, _ = CompileCache(tmp_path / "cb").run(("cb",), with_callback, (jnp.float32(3.0),), Progress(), "cb")
    assert float(out) == 6.0 and seen == [3.0]
    assert not list((tmp_path / "cb").glob("*" + programs.SUFFIX))


def test_preload_loads_stored_programs_side_by_side_for_the_runs_that_follow(tmp_path):
    tasks = [jf.Task(duration=0.5), jf.Task(duration=0.6)]
    traces = []
    expected = [_run(tmp_path, t, traces)["x"] for t in tasks]  # stores both
    cache = CompileCache(tmp_path)
    # stand-in arguments of the same structure, shapes and dtypes; a third program is not stored
    stand_in = jax.random.key(0)
    cache.preload([(("demo",), (t, stand_in)) for t in tasks] + [(("other",), (tasks[0], stand_in))])
    assert len(cache) == 2 and len(traces) == 2
    for t, x in zip(tasks, expected):
        out, timing = cache.run(("demo",), _fn(traces), (t, jax.random.key(7)), Progress(), "demo")
        np.testing.assert_array_equal(out["x"], x)
        assert not timing.reused and timing.compile_s > 0  # its share of the load
    assert len(traces) == 2  # neither was traced
    CompileCache().preload([(("demo",), (tasks[0], stand_in))] * 2)  # no store: nothing to do
