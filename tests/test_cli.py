"""Tests of jaxforce.cli: --help everywhere, bad arguments exit 2 with one line naming them, and
the simulate/tune commands' JSON. In-process (``main(argv)``) so compilations are shared."""

import json
import os
import subprocess
import sys

import pytest

from jaxforce.cli import main
from jaxforce.fusion import MULTI_OUTPUT_FUSION, xla_flags_with_fusion

COMMANDS = ("reproduce", "simulate", "tune")


def run_main(argv, capsys):
    """Returns (exit status, stdout, stderr) of ``jaxforce argv``."""
    try:
        status = main(argv)
    except SystemExit as e:
        status = e.code
    out, err = capsys.readouterr()
    return status, out, err


@pytest.mark.parametrize("argv", [[], *([c] for c in COMMANDS)])
def test_help_exits_zero_and_describes_the_command(argv, capsys):
    status, out, _ = run_main([*argv, "--help"], capsys)
    assert status == 0
    assert out.startswith(f"usage: jaxforce{' ' + argv[0] if argv else ''}")


BAD = [
    (["tune", "--particles", "0"], "--particles"),
    (["tune", "--iters", "-1"], "--iters"),
    (["tune", "--variant", "gradient"], "--variant"),
    (["tune", "--k-env", "-500"], "--k-env"),
    (["tune", "--k-env", "inf"], "--k-env"),
    (["tune", "--seed", "1.5"], "--seed"),
    (["tune", "--refine-steps", "-3"], "--refine-steps"),
    (["tune", "--duration", "0"], "--duration"),
    (["simulate", "--m", "0", "--b", "1", "--k", "1"], "--m"),
    (["simulate", "--m", "1", "--b", "nan", "--k", "1"], "--b"),
    (["simulate", "--m", "1", "--b", "1", "--k", "-2"], "--k"),
    (["simulate", "--m", "1", "--b", "1", "--k", "abc"], "--k"),
    (["simulate", "--m", "1", "--b", "1"], "--k"),
    (["simulate", "--k-env", "-1", "--m", "1", "--b", "1", "--k", "1"], "--k-env"),
    (["simulate", "--m", "1", "--b", "1", "--k", "1", "--plot", "force.txt"], "--plot"),
    # Task's own ValueError, caught by the CLI:
    (["simulate", "--m", "1", "--b", "1", "--k", "1", "--duration", "1e-6"], "duration"),
    (["reproduce", "--particles", "0"], "--particles"),
    (["reproduce", "--seeds", "0"], "--seeds"),
    (["reproduce", "--variant", "fast"], "--variant"),
    (["reproduce", "--duration", "-1"], "--duration"),
    (["reproduce", "--iters", "nan"], "--iters"),
    (["frobnicate"], "frobnicate"),
    ([], "COMMAND"),
]


@pytest.mark.parametrize("argv, name", BAD, ids=[" ".join(a) or "no-command" for a, _ in BAD])
def test_bad_argument_exits_2_with_one_line_naming_it(argv, name, capsys):
    status, out, err = run_main(argv, capsys)
    assert status == 2
    assert out == ""
    assert err.count("\n") == 1 and err.endswith("\n"), err
    assert name in err
    assert "Traceback" not in err


def test_unwritable_out_dir_exits_2_naming_out(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    status, _, err = run_main(["reproduce", "--quick", "--out", str(blocker / "results")], capsys)
    assert status == 2
    assert err.count("\n") == 1 and "--out" in err and str(blocker) in err


def test_unwritable_plot_file_exits_2_naming_plot(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    status, _, err = run_main(
        ["simulate", "--m", "1", "--b", "1", "--k", "1", "--plot", str(blocker / "f.png")], capsys
    )
    assert status == 2 and err.count("\n") == 1 and "--plot" in err


def test_python_m_jaxforce_reports_bad_argument_without_traceback():
    proc = subprocess.run(
        [sys.executable, "-m", "jaxforce", "tune", "--particles", "0"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "jaxforce tune: error: argument --particles: must be an integer in [1, 2147483647], got '0'"
    ]


def run_cli(argv, env=None):
    """Returns (exit status, stdout, stderr) of `python -m jaxforce argv` in a subprocess, which
    inherits conftest's persistent compilation cache: the notebooks run the same reduced shapes."""
    proc = subprocess.run(
        [sys.executable, "-m", "jaxforce", *argv], capture_output=True, text=True, timeout=600, env=env
    )
    return proc.returncode, proc.stdout, proc.stderr


# The reduced sizes of the notebooks (experiments.QUICK): T = 0.5 s, 4 particles × 2 iterations.
QUICK_TUNE = ["--particles", "4", "--iters", "2", "--duration", "0.5"]


def test_simulate_json_prints_the_metrics_and_writes_the_plot(tmp_path, capsys):
    plot = tmp_path / "response.png"
    status, out, err = run_main(
        [
            "simulate",
            "--k-env",
            "1000",
            "--m",
            "0.1",
            "--b",
            "13",
            "--k",
            "0.8",
            "--duration",
            "0.5",
            "--json",
            "--plot",
            str(plot),
        ],
        capsys,
    )
    assert status == 0, err
    data = json.loads(out)
    assert data["k_env"] == 1000.0 and data["params"] == {"m": 0.1, "b": 13.0, "k": 0.8}
    assert set(data["metrics"]) >= {"ise", "overshoot_pct", "settling_time", "steady_state_error"}
    assert data["metrics"]["ise"] > 0 and data["failed"] is False
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "compiles" in err  # progress says that the first call compiles


def test_tune_json_fills_the_cache_and_a_second_run_loads_it_with_the_same_result_and_progress(tmp_path):
    # The command's own per-user cache (not conftest's): JAXFORCE_CACHE_DIR names it.
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["JAXFORCE_CACHE_DIR"] = str(tmp_path / "cache")
    # without the suite's multi-output fusion: the command adds it
    env["XLA_FLAGS"] = xla_flags_with_fusion(env.get("XLA_FLAGS", ""), "default")
    argv = ["tune", "--k-env", "800", "--seed", "2", "--quiet", "--json", *QUICK_TUNE]
    status, out, err = run_cli(argv, env)
    assert status == 0, err
    assert any((tmp_path / "cache").iterdir())  # the compiled programs were written there
    assert err == ""  # --quiet
    data = json.loads(out)
    assert set(data["params"]) == {"m", "b", "k"}
    assert all(0.1 <= v <= 1000 for v in data["params"].values())
    assert data["fitness"] == min(data["history_gbest"])
    assert len(data["history_gbest"]) == 3
    assert data["devices"] == len(os.sched_getaffinity(0))  # the command: one CPU device per core
    assert MULTI_OUTPUT_FUSION in data["xla_flags"].split()
    assert data["compile_s"] > 0 and data["run_s"] > 0 and data["particles_per_s"] > 0
    # The traced program was stored too: a second process loads it (not traced, nor rewritten)
    # and gives the same tune bit for bit.
    (program,) = (tmp_path / "cache" / "jaxforce-programs").glob("*.jaxforce-program")
    written = program.stat().st_mtime_ns
    status, again, err = run_cli(argv, env)
    assert status == 0, err
    assert program.stat().st_mtime_ns == written
    again = json.loads(again)
    assert {k: again[k] for k in ("params", "fitness", "history_gbest")} == {
        k: data[k] for k in ("params", "fitness", "history_gbest")
    }
    # Without --quiet and --json (another stiffness, a leaf: the same program): progress on
    # stderr and a summary on stdout.
    status, out, err = run_cli(["tune", "--k-env", "1200", *QUICK_TUNE], env)
    assert status == 0, err
    assert err.startswith("compiling standard PSO")
    assert "running standard PSO" in err
    assert "tuned (m, b, k) = (" in out and "particle simulations/s" in out
    assert len(list(program.parent.iterdir())) == 1


def test_reproduce_extended_runs_the_studies_into_the_same_directory(tmp_path, monkeypatch, capsys):
    from types import SimpleNamespace

    from jaxforce import experiments as E

    calls = {}
    paper = SimpleNamespace(timings=SimpleNamespace(total_s=0.0))

    def reproduce(out, config, progress, extended, resume):
        calls.update(config=config, extended=extended, resume=resume)
        return paper

    def reproduce_extended(out, config, paper_results, progress):
        calls.update(out=out, paper=paper_results, same_config=config is calls["config"])
        return SimpleNamespace(total_s=0.0)

    monkeypatch.setattr(E, "reproduce", reproduce)
    monkeypatch.setattr(E, "sweep_table", lambda results: "")
    monkeypatch.setattr(E, "reproduce_extended", reproduce_extended)
    status, out, _ = run_main(
        ["reproduce", "--quick", "--extended", "--quiet", "--out", str(tmp_path)], capsys
    )
    assert status == 0 and calls["extended"] is True and str(calls["out"]) == str(tmp_path)
    assert calls["resume"] is True  # resumes by default (--fresh: False)
    assert calls["config"] == E.Config.quick() and calls["paper"] is paper and calls["same_config"]
    assert "extended.md" in out


def test_simulate_a_urdf_arm_prints_a_settled_run(capsys):
    status, out, _ = run_main(
        [
            "simulate",
            "--urdf",
            "tests/data/urdf/z1.urdf",
            "--tip-link",
            "gripperStator",
            "--m",
            "0.5",
            "--b",
            "30",
            "--k",
            "50",
            "--duration",
            "0.6",
            "--json",
            "--quiet",
        ],
        capsys,
    )
    info = json.loads(out)
    assert (
        status == 0
        and info["robot"] == "z1_description (tests/data/urdf/z1.urdf)"
        and info["failed"] is False
    )
    # the 0.1 m gap is closed at 0.125 s: the tool is in contact and pushing
    assert info["metrics"]["contact_time"] < 0.2 and info["metrics"]["peak_force"] > 10.0


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["simulate", "--robot", "kuka", "--m", "1", "--b", "1", "--k", "1"], "--robot"),
        (["simulate", "--wall-normal", "0", "0", "0", "--m", "1", "--b", "1", "--k", "1"], "--wall-normal"),
        (["tune", "--wall-normal", "1", "0"], "--wall-normal"),
        (
            ["tune", "--urdf", "tests/data/urdf/missing.urdf"],
            "argument --urdf: tests/data/urdf/missing.urdf: no",
        ),
        (["tune", "--urdf", "tests/data/urdf/panda.urdf"], "give tip_link"),
        (["tune", "--urdf", "tests/data/urdf/z1.urdf", "--robot", "ur5"], "--urdf"),
        (["tune", "--tip-link", "tool0"], "--base-link/--tip-link: only with --urdf"),
    ],
)
def test_bad_robot_or_wall_exits_2_naming_it(argv, needle, capsys):
    status, _, err = run_main(argv, capsys)
    assert status == 2 and needle in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_no_cache_turns_the_persistent_compilation_cache_off_and_the_default_turns_it_on(
    tmp_path, monkeypatch
):
    import jax

    from jaxforce import cli

    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.setenv("JAXFORCE_CACHE_DIR", str(tmp_path / "c"))
    assert cli.cache_dir() == tmp_path / "c"
    assert cli.build_parser().parse_args(["tune", "--no-cache"]).no_cache
    names = ("jax_enable_compilation_cache", "jax_compilation_cache_dir")
    old = {n: getattr(jax.config, n) for n in names}
    try:
        cli._use_compilation_cache(True)
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "c")
        assert (tmp_path / "c").is_dir()
        cli._use_compilation_cache(False)
        assert jax.config.jax_enable_compilation_cache is False
    finally:
        for n, v in old.items():
            jax.config.update(n, v)


def _files(tmp_path, task=None, space=None):
    paths = []
    for name, data in (("task.json", task), ("space.json", space)):
        if data is not None:
            (tmp_path / name).write_text(data if isinstance(data, str) else json.dumps(data))
        paths.append(str(tmp_path / name))
    return paths


@pytest.mark.parametrize(
    "task, space, extra, needle",
    [
        ({"k_env": -3}, None, [], "argument --task: "),
        ({"stiffness": 1}, None, [], "key 'stiffness' is no Task field"),
        ('{"k_env": 1, "k_env": 2}', None, [], "key 'k_env' is given more than once"),
        (None, None, [], "task.json: cannot be read"),
        (
            {"duration": 0.5},
            {"dt": [1e-4, 1e-3], "fixed": {"m": 1, "b": 1, "k": 1}},
            [],
            "argument --space: ",
        ),
        ({"duration": 0.5}, {"k_env_after": [1, 2], "fixed": {"m": 1, "b": 1, "k": 1}}, [], "Task.switch"),
        ({"duration": 0.5}, None, ["--robot", "ur5"], "argument --robot: not allowed with argument --task"),
        ({"duration": 0.5}, None, ["--export", "ros2", "x.yaml"], "argument --export: FORMAT"),
        ({"duration": 0.5}, None, ["--export", "ros2-admittance", "x.txt"], "argument --export: FILE"),
    ],
)
def test_bad_task_space_or_export_files_exit_2_with_one_line_naming_them(
    tmp_path, capsys, task, space, extra, needle
):
    task_path, space_path = _files(tmp_path, task, space)
    argv = ["tune", "--task", task_path, *(["--space", space_path] if space is not None else []), *extra]
    status, out, err = run_main(argv, capsys)
    assert status == 2 and out == "" and "Traceback" not in err
    assert err.count("\n") == 1 and needle in err, err


def test_tune_a_task_file_over_a_space_file_and_export_the_admittance_yaml(tmp_path, capsys):
    yaml = pytest.importorskip("yaml")
    space = {"m": [0.1, 1000], "b": [0.1, 1000], "k": [0.1, 1000], "ramp_slope": [0.6, 1.2, "linear"]}
    task_path, space_path = _files(tmp_path, {"duration": 0.5, "k_env": 2000}, space)
    out_path = tmp_path / "admittance.yaml"
    argv = ["tune", "--task", task_path, "--space", space_path, "--particles", "6", "--iters", "3"]
    status, out, err = run_main(
        [*argv, "--export", "ros2-admittance", str(out_path), "--json", "--quiet"], capsys
    )
    assert status == 0, err
    info = json.loads(out)
    assert list(info["values"]) == ["m", "b", "k", "ramp_slope"] and info["k_env"] == 2000.0
    a = yaml.safe_load(out_path.read_text())["admittance_controller"]["ros__parameters"]["admittance"]
    m, b, k = (info["params"][n] for n in "mbk")
    assert a["mass"][0] == m and a["stiffness"][0] == k and a["selected_axes"][0] is True
    assert a["damping_ratio"][0] * 2 * (m * k) ** 0.5 == pytest.approx(b, rel=1e-12)
