"""Bad input never gives a raw traceback or a silent wrong answer: a ValueError naming the argument
(exit 2 and one stderr line in the CLI), or the finite / +inf result the docs promise, never NaN.

Property-based (hypothesis) over Task fields, parameter arrays, PSO bounds and sizes and CLI
argument vectors, plus docs/errors.md's table run row by row. Most examples are refused before
anything compiles; the ones that simulate share one compiled shape each (the PSO rows reuse
test_tune's 6 particles × 3 iterations at T = 0.5 s, the params property test_simulate's T = 0.4 s).
"""

import math
import os
import re
import shlex
import subprocess
import sys
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import jaxforce as jf
from jaxforce import cli, robust
from jaxforce.experiments import runtime
from jaxforce.task import check_dtype

ROOT = Path(__file__).resolve().parents[1]
SHORT = jf.Task(duration=0.4)  # test_simulate's horizon: one compiled shape for every valid params draw
FAST = settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


def sphere(x):
    return jnp.sum(x**2, axis=1)


def run_main(argv, capsys):
    """Returns (exit status, stdout, stderr) of ``jaxforce argv`` run in this process."""
    try:
        status = cli.main(argv)
    except SystemExit as e:
        status = e.code
    out, err = capsys.readouterr()
    return status, out, err


# ------------------------------------------------------------------------------------------
# docs/errors.md: every row's example gives what the row says


def table_rows():
    text = (ROOT / "docs" / "errors.md").read_text()
    block = text.split("<!-- errors:table -->")[1].split("<!-- /errors:table -->")[0]
    rows = []
    for line in block.strip().splitlines()[2:]:
        what, example, outcome = (c.strip() for c in line.strip().strip("|").split(" | "))
        spans = re.findall(r"`([^`]*)`", outcome)
        rows.append((what, re.findall(r"`([^`]*)`", example)[0], spans[0], spans[-1]))
    return rows


ROWS = table_rows()
NAMESPACE = dict(jax=jax, jnp=jnp, np=np, jf=jf, robust=robust, sphere=sphere)


@pytest.mark.parametrize("what, example, kind, text", ROWS, ids=[r[0] for r in ROWS])
def test_errors_table_row_gives_what_it_says(what, example, kind, text, capsys):
    if kind.startswith("exit"):
        words = shlex.split(example)
        env = dict(w.split("=", 1) for w in words if re.match(r"^[A-Z_]+=", w))
        argv = [w for w in words if w not in {f"{k}={v}" for k, v in env.items()}]
        assert argv[0] == "jaxforce"
        if env:  # the backend is chosen once per process: this row runs in a process of its own
            proc = subprocess.run(
                [sys.executable, "-m", "jaxforce", *argv[1:]],
                capture_output=True,
                text=True,
                timeout=120,
                env={**os.environ, **env},
            )
            status, out, err = proc.returncode, proc.stdout, proc.stderr
        else:
            status, out, err = run_main(argv[1:], capsys)
        assert status == int(kind.split()[1]), err
        assert err.count("\n") == 1 and err.endswith("\n") and "Traceback" not in err, err
        assert text in err
    elif kind in ("ValueError", "TypeError"):
        with pytest.raises({"ValueError": ValueError, "TypeError": TypeError}[kind]) as e:
            eval(example, NAMESPACE)
        assert text in str(e.value)
    elif kind == "RuntimeWarning":
        with pytest.warns(RuntimeWarning, match=re.escape(text)):
            assert bool(eval(example, NAMESPACE))
    elif kind == "+inf":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            assert float(eval(example, NAMESPACE)) == math.inf
    else:
        raise AssertionError(f"unknown outcome {kind!r} in docs/errors.md")


def test_errors_table_covers_each_kind_of_outcome():
    kinds = {r[2] for r in ROWS}
    assert kinds == {"ValueError", "TypeError", "+inf", "RuntimeWarning", "exit 1", "exit 2"}


# ------------------------------------------------------------------------------------------
# Task fields

SCALARS = [
    "k_env",
    "b_env",
    "x_wall",
    "ramp_slope",
    "x_goal",
    "f_desired",
    "ref_time_constant",
    "ik_damping",
    "ik_gain",
    "posture_gain",
    "switch_time",
    "k_env_after",
    "x_wall_after",
]
# fields a value also moves: x_wall sets the default x_goal; a switch needs something to change
RELATED = {"x_wall": ("x_goal",), "switch_time": (), "x_wall_after": ()}
NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e39, -1e39, 1e-50, 5e-324, 0.45, 0.55, 0.65, 0.95]),
    st.integers(min_value=-(10**400), max_value=10**400),
    st.sampled_from(["abc", "", None, [1.0], (1.0, 2.0), {}]),
)


@FAST
@given(field=st.sampled_from(SCALARS), value=NUMBERS)
def test_task_scalar_is_refused_naming_it_or_kept_finite_in_float32(field, value):
    kwargs = {field: value}
    if field in ("k_env_after", "x_wall_after"):
        kwargs["switch_time"] = 1.0
    try:
        task = jf.Task(**kwargs)
    except ValueError as e:
        names = (field, *RELATED.get(field, ()))
        assert any(f"Task.{n} must be" in str(e) for n in names), str(e)
        assert "\n" not in str(e)
        return
    if value is None:
        return  # None means the default (or "off") for these fields
    stored = getattr(task, field)
    if field == "switch_time" and task.switch is None:
        return  # a switch that changes nothing stays off
    assert np.isfinite(float(stored)) or (field == "switch_time" and float(stored) == math.inf)
    try:
        check_dtype(task, np.float32)
    except ValueError as e:
        assert f"Task.{field} must" in str(e)
        return
    assert np.isfinite(np.float32(stored)) or field == "switch_time"


@FAST
@given(
    field=st.sampled_from(["start", "K1", "K2", "wall_normal"]),
    value=st.one_of(
        hnp.arrays(np.float64, st.sampled_from([(3,), (6,), (2,), (3, 1)]), elements=st.floats()),
        st.sampled_from(["abc", [[1.0], [1.0, 2.0]], (0.0, 0.0, 0.0), (2.0, 0.0, 0.0), (1.0, 1.0, 0.0)]),
    ),
)
def test_task_vector_is_refused_naming_it_or_valid(field, value):
    try:
        task = jf.Task(**{field: value})
    except ValueError as e:
        # a new start or normal also moves the default wall (x_wall, x_goal)
        names = {"start": ("start", "x_wall", "x_goal"), "wall_normal": ("wall_normal", "x_wall", "x_goal")}
        assert any(f"Task.{n} must be" in str(e) for n in names.get(field, (field,))), str(e)
        return
    assert np.all(np.isfinite(np.asarray(getattr(task, field), dtype=float)))


def test_checked_mode_gives_the_same_message_as_the_concrete_check():
    for field, bad in [("k_env", -1.0), ("f_desired", 0.0), ("x_wall", 0.95), ("ramp_slope", np.nan)]:
        with pytest.raises(ValueError) as concrete:
            jf.Task(**{field: bad})
        with pytest.raises(ValueError) as traced:
            jf.checked(lambda v, f=field: jf.validate(jf.Task().replace(**{f: v})))(jnp.float32(bad))
        assert str(traced.value).startswith(str(concrete.value).split(", got")[0] + ", got"), traced.value
    # valid traced values pass, and the pipeline's output comes back
    ok = jf.checked(lambda k: jf.validate(jf.Task().replace(k_env=k)) or k * 2)(jnp.float32(500.0))
    assert float(ok) == 1000.0


def test_validate_without_checkify_refuses_traced_checks():
    with pytest.raises(ValueError, match="checkify"):
        jax.jit(lambda k: jf.validate(jf.Task().replace(k_env=k)))(1.0)


# ------------------------------------------------------------------------------------------
# parameter arrays

DTYPES = st.sampled_from([np.float16, np.float32, np.float64, np.int32, np.bool_, np.complex64])
PARAMS = st.one_of(
    hnp.arrays(DTYPES, st.sampled_from([(3,), (3,), (3,), (2,), (4,), (3, 1), ()])),
    hnp.arrays(np.float64, (3,), elements=st.sampled_from([0.1, 13.0, 0.8, 1e39, 1e-50, -1.0, 0.0, np.nan])),
    st.builds(lambda a: jnp.asarray(a, jnp.bfloat16), hnp.arrays(np.float32, (3,))),
)


@FAST
@given(params=PARAMS)
def test_params_are_refused_naming_them_or_give_a_finite_or_inf_ise(params):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # NumPy's own overflow in casting the draw
        try:
            value = float(jf.ise(params, SHORT))
        except ValueError as e:
            assert str(e).startswith("params"), str(e)
            event("refused")
            return
    event("simulated")
    assert not math.isnan(value) and (math.isfinite(value) or value == math.inf)
    assert np.asarray(params).shape == (3,) and np.all(np.isfinite(np.asarray(params, dtype=float)))


# ------------------------------------------------------------------------------------------
# PSO bounds and sizes

BOUND = st.one_of(
    hnp.arrays(np.float64, st.sampled_from([(3,), (3,), (2,), (3, 1), ()]), elements=st.floats(-10, 10)),
    hnp.arrays(np.float64, (3,), elements=st.sampled_from([np.nan, np.inf, -np.inf, 0.0, 1.0, -1.0])),
)


@st.composite
def box(draw):
    """(lower, upper, log_space): half the draws a valid 3-D box in log space (one compiled
    shape), half anything."""
    if draw(st.booleans()):
        lower = draw(hnp.arrays(np.float64, (3,), elements=st.floats(0.01, 5.0)))
        return lower, lower + draw(hnp.arrays(np.float64, (3,), elements=st.floats(0.1, 5.0))), True
    return draw(BOUND), draw(BOUND), draw(st.booleans())


SIZE = st.sampled_from([4, 4, 4, 0, -1, 2**40, True, None, 2.5])


@FAST
@given(bounds=box(), n=SIZE, iters=st.sampled_from([2, 2, 2, 0, 2**31, 1.5]))
def test_pso_refuses_bad_bounds_and_sizes_naming_them_or_finds_a_point_in_the_box(bounds, n, iters):
    lower, upper, log = bounds
    try:
        result = jf.pso.minimize(sphere, jax.random.key(0), lower, upper, n, iters, log_space=log)
    except ValueError as e:
        assert re.match(r"(lower|upper|n_particles|iters)\b", str(e)), str(e)
        event("refused")
        return
    event("optimised")
    assert np.isfinite(float(result.best_fitness))
    x = np.asarray(result.best_position)
    assert np.all((x >= np.asarray(lower, np.float32)) & (x <= np.asarray(upper, np.float32)))


# ------------------------------------------------------------------------------------------
# CLI argument vectors: one bad value among valid ones exits 2 with one line naming its flag

NOT_A_NUMBER = st.sampled_from(["nan", "inf", "-inf", "abc", "", "1e400", "0x", "--"])
NEGATIVE = st.floats(-1e30, -1e-3).map(repr)
OVERFLOW_F32 = st.floats(4e38, 1e300).map(repr)
BAD_INT = st.one_of(  # bad for every integer flag (0 is a valid seed and refine-steps)
    st.sampled_from(["1.5", "abc", "", "1e3", "99999999999999999999", "9223372036854775808"]),
    st.integers(-(10**6), -1).map(str),
)
BAD_SIZE = st.one_of(BAD_INT, st.just("0"), st.integers(2**31, 2**70).map(str))
FLOAT_FLAGS = {
    "--k-env": st.one_of(NOT_A_NUMBER, NEGATIVE, OVERFLOW_F32),
    "--m": st.one_of(NOT_A_NUMBER, NEGATIVE, OVERFLOW_F32, st.just("0")),
    "--b": st.one_of(NOT_A_NUMBER, NEGATIVE, OVERFLOW_F32),
    "--k": st.one_of(NOT_A_NUMBER, NEGATIVE, OVERFLOW_F32),
    "--duration": st.one_of(NOT_A_NUMBER, NEGATIVE, st.sampled_from(["0", "1e-4", "2e4", "1e39"])),
}
INT_FLAGS = {"--particles": BAD_SIZE, "--iters": BAD_SIZE, "--seed": BAD_INT, "--refine-steps": BAD_INT}
BASE = {"simulate": ["--m", "1", "--b", "60", "--k", "10"], "tune": []}


@st.composite
def bad_argv(draw):
    command = draw(st.sampled_from(["simulate", "tune", "reproduce"]))
    if command == "reproduce":  # argparse-level only: a parsed reproduce would start writing results/
        flag = draw(
            st.sampled_from(["--particles", "--iters", "--seed", "--seeds", "--duration", "--variant"])
        )
        value = {
            "--duration": st.one_of(NOT_A_NUMBER, NEGATIVE, st.just("0")),
            "--variant": st.text(max_size=5).filter(lambda t: t not in jf.pso.VARIANTS),
            "--seed": BAD_INT,
        }.get(flag, BAD_SIZE)
        values = [draw(value)]
    else:
        flags = {
            **FLOAT_FLAGS,
            **(INT_FLAGS if command == "tune" else {}),
            "--robot": None,
            "--wall-normal": None,
        }
        if command == "tune":
            for name in ("--m", "--b", "--k"):
                flags.pop(name)
        flag = draw(st.sampled_from(sorted(flags)))
        if flag == "--robot":
            values = [draw(st.text(max_size=8).filter(lambda t: t not in cli.ROBOTS))]
        elif flag == "--wall-normal":
            values = draw(st.sampled_from([["0", "0", "0"], ["nan", "1", "0"], ["1", "0"], ["a", "b", "c"]]))
        else:
            values = [draw(flags[flag])]
    base = list(BASE.get(command, []))
    if flag in base:
        i = base.index(flag)
        del base[i : i + 2]
    return [command, *base, "--quiet", flag, *values], flag


@FAST
@given(case=bad_argv())
def test_cli_bad_argument_exits_2_with_one_line_naming_it(case, capsys):
    argv, flag = case
    status, out, err = run_main(argv, capsys)
    assert status == 2, (argv, err)
    assert out == "" and err.count("\n") == 1 and "Traceback" not in err, (argv, err)
    assert flag in err, (argv, err)


def test_debug_adds_the_traceback(capsys):
    argv = ["simulate", "--k-env", "1e39", "--m", "1", "--b", "1", "--k", "1"]
    status, _, err = run_main([*argv, "--debug"], capsys)
    assert status == 2 and "Traceback" in err
    assert err.strip().splitlines()[-1].startswith("jaxforce simulate: error: argument --k-env:")


# ------------------------------------------------------------------------------------------
# every particle failed; a swarm too large for memory


@pytest.fixture(scope="module")
def failed_tune():
    """A wall far too stiff for dt = 1 ms: every particle's run blows up (the table's example)."""
    task = jf.Task(duration=0.5, k_env=1e9)
    with pytest.warns(RuntimeWarning, match="every particle failed"):
        return task, jf.tune(task, jax.random.key(0), 6, 3)


def test_all_failed_tune_is_flagged_and_the_cli_says_why(failed_tune):
    task, result = failed_tune
    assert bool(result.all_failed) and float(result.fitness) == math.inf
    assert np.all(np.isinf(np.asarray(result.swarm.history_gbest)))
    with pytest.raises(cli._Failed, match=r"every particle failed .* left the 0\.3 m failure box"):
        cli._fail_if_all_failed(result, task)


def test_failure_hint_names_a_wall_too_soft_to_push_back():
    # f_d / k_env = 30 m of depth: far beyond the failure box
    assert "too soft" in jf.task.failure_hint(jf.Task(k_env=1.0))


def test_memory_check_compares_xla_estimate_with_available_memory(monkeypatch):
    compiled = jax.jit(lambda x: jnp.ones((1000, 1000)) * x).lower(1.0).compile()  # 4 MB output
    monkeypatch.setattr(runtime, "available_memory", lambda: 10**9)
    runtime.check_memory(compiled, "small")
    monkeypatch.setattr(runtime, "available_memory", lambda: 10**6)
    with pytest.raises(MemoryError, match=r"small needs 0\.004 GB .* 0\.001 GB are available"):
        runtime.check_memory(compiled, "small")
    assert "out of memory" in cli._runtime_message(MemoryError("x needs 9 GB"))


def test_a_write_that_fails_during_the_run_exits_1_with_one_line(monkeypatch, capsys):
    def full_disk(args):
        raise OSError(28, "No space left on device", "results/tune.json")

    monkeypatch.setitem(cli._COMMANDS, "tune", full_disk)
    status, out, err = run_main(["tune", "--quiet"], capsys)
    assert status == 1 and out == "" and err.count("\n") == 1
    assert "cannot write 'results/tune.json': No space left on device" in err
