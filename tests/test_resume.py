"""Long runs survive interruption: ``jaxforce reproduce`` killed part-way (SIGINT, SIGKILL) and run
again gives the files of an uninterrupted run, bit for bit; every file it leaves is complete; a
second writer is refused; a changed configuration is never mixed in (``experiments.store``).

The uninterrupted references are the ``quick_outputs`` and ``quick_extended_outputs`` session
fixtures (written in this process);
the interrupted runs are ``python -m jaxforce`` subprocesses on one CPU device, like this process,
so that their units' fingerprint equals the reference's and the extended test can start from the
reference's finished paper units.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import matplotlib.image
import numpy as np
import pytest

from jaxforce import experiments as E
from jaxforce.cli import main
from jaxforce.experiments import store

ROOT = Path(__file__).resolve().parent.parent
PAPER_UNITS = ("grid-standard", "grid-paper", "evaluation")
STUDY_UNITS = ("study-robust", "study-switch", "study-mismatch")
VOLATILE = ("timings", "environment", "total_s", "date")  # wall times, load averages, start: never equal


def _start(out: Path, *extra: str) -> subprocess.Popen:
    command = [sys.executable, "-m", "jaxforce", "reproduce", "--quick", "--quiet", "--cpu-devices", "1"]
    return subprocess.Popen(
        [*command, "--out", str(out), *extra],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _stop_after(proc: subprocess.Popen, out: Path, unit: str, sig: int) -> tuple[int, str]:
    """Sends ``sig`` as soon as ``unit`` is in out's units (polled); returns (status, stderr)."""
    path = out / store.UNITS / f"{unit}.npz"
    deadline = time.monotonic() + 300
    while not path.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert proc.poll() is None, f"the run ended before it could be stopped: {proc.communicate()}"
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=300)
    return proc.returncode, err


def _finish(out: Path, *extra: str) -> str:
    proc = _start(out, *extra)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    return err


def _written(out: Path) -> dict[str, int]:
    """Returns the write time (ns) of each finished unit in ``out``."""
    return {n: (out / store.UNITS / f"{n}.npz").stat().st_mtime_ns for n in store.kept(out / store.UNITS)}


def _assert_complete(out: Path, temporaries_allowed: bool) -> None:
    """Every file in ``out`` reads back whole; only a SIGKILL may leave a temporary file."""
    for p in sorted(out.rglob("*")):
        if p.is_dir():
            continue
        if p.name.startswith(store.TMP_PREFIX):
            assert temporaries_allowed, p
        elif p.suffix == ".json":
            json.loads(p.read_text(encoding="utf-8"))
        elif p.suffix == ".png":
            assert matplotlib.image.imread(p).size > 0, p  # a truncated PNG does not decode
        elif p.suffix == ".npz":
            assert store.load_unit(p.parent, p.stem) is not None, p
        elif p.suffix == ".md":
            assert p.read_text(encoding="utf-8").endswith("\n"), p
        else:
            assert p.name == store.LOCK and int(p.read_text()) > 0, p


def _plain(path: Path) -> dict:
    """The file's results: without wall times, and with the command as if without --extended (the
    reference was made with it)."""
    data = json.loads(path.read_text(encoding="utf-8"))
    data["command"] = data["command"].replace(" --extended", "")
    return {k: v for k, v in data.items() if k not in VOLATILE}


def _assert_equal_runs(out: Path, reference: Path, units: tuple, files: tuple) -> None:
    for name in units:
        got, want = store.load_unit(out / store.UNITS, name), store.load_unit(reference / store.UNITS, name)
        assert got is not None and want is not None, name
        assert got[0].keys() == want[0].keys(), name
        for key, a in want[0].items():
            b = got[0][key]
            assert (a.dtype, a.shape, a.tobytes()) == (b.dtype, b.shape, b.tobytes()), (name, key)
    for name in files:
        if name.endswith(".json"):
            assert _plain(out / name) == _plain(reference / name), name
        elif name.endswith(".png"):
            assert (out / name).read_bytes() == (reference / name).read_bytes(), name


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def test_reproduce_killed_by_sigint_then_sigkill_resumes_to_the_same_bits(quick_outputs, tmp_path):
    out = tmp_path / "out"
    status, err = _stop_after(_start(out), out, "grid-standard", signal.SIGINT)
    line = _one_line(err)
    assert status == 130, err
    assert line.startswith("jaxforce reproduce: interrupted; kept") and "grid-standard" in line, line
    assert line.endswith("run the same command again to resume"), line
    assert not (out / "results.json").exists() and not (out / store.LOCK).exists()
    _assert_complete(out, temporaries_allowed=False)
    first = store.kept(out / store.UNITS)
    assert first[0] == "grid-standard" and "evaluation" not in first, first

    rest = [u for u in PAPER_UNITS if u not in first]
    status, _ = _stop_after(_start(out), out, rest[0], signal.SIGKILL)
    assert status == -signal.SIGKILL
    _assert_complete(out, temporaries_allowed=True)
    assert (out / store.LOCK).exists()  # left by the killed run, taken over by the next

    before = _written(out)
    _finish(out)
    assert {k: v for k, v in _written(out).items() if k in before} == before  # resumed, not redone
    _assert_complete(out, temporaries_allowed=False)
    assert set(store.kept(out / store.UNITS)) == set(PAPER_UNITS)
    _assert_equal_runs(out, quick_outputs, PAPER_UNITS, E.OUTPUT_FILES)


def test_reproduce_extended_killed_part_way_resumes_to_the_same_bits(quick_extended_outputs, tmp_path):
    quick_outputs = quick_extended_outputs
    out = tmp_path / "out"
    (out / store.UNITS).mkdir(parents=True)
    for name in (*PAPER_UNITS, store.FINGERPRINT[: -len(".json")]):  # the paper part done earlier
        suffix = ".json" if name == "fingerprint" else ".npz"
        shutil.copy(quick_outputs / store.UNITS / f"{name}{suffix}", out / store.UNITS)
    before = _written(out)
    status, err = _stop_after(_start(out, "--extended"), out, "study-robust", signal.SIGKILL)
    assert status == -signal.SIGKILL, err
    assert {k: v for k, v in _written(out).items() if k in before} == before  # resumed, not redone
    _assert_complete(out, temporaries_allowed=True)
    status, err = _stop_after(_start(out, "--extended"), out, "study-switch", signal.SIGINT)
    assert status == 130 and "study-switch" in _one_line(err), err
    _assert_complete(out, temporaries_allowed=False)
    _finish(out, "--extended")
    _assert_complete(out, temporaries_allowed=False)
    assert set(store.kept(out / store.UNITS)) == {*PAPER_UNITS, *STUDY_UNITS}
    files = (*E.OUTPUT_FILES, *E.EXTENDED_OUTPUT_FILES)
    _assert_equal_runs(out, quick_outputs, (*PAPER_UNITS, *STUDY_UNITS), files)


def test_a_second_writer_is_refused_and_a_dead_ones_lock_taken_over(tmp_path, capsys):
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time\nfrom jaxforce.experiments import store\n"
            "with store.lock(sys.argv[1]):\n    print('held', flush=True)\n    time.sleep(600)",
            str(tmp_path),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline() == "held\n"
        with pytest.raises(SystemExit) as exited:
            main(["reproduce", "--quick", "--quiet", "--out", str(tmp_path)])
        err = capsys.readouterr().err
        assert exited.value.code == 1 and f"is in use by another run (pid {holder.pid}" in _one_line(err), err
        assert not (tmp_path / store.UNITS).exists()  # refused before anything was computed
    finally:
        holder.kill()
        holder.wait()
    assert int((tmp_path / store.LOCK).read_text()) == holder.pid  # left by the killed holder
    with store.lock(tmp_path):
        assert int((tmp_path / store.LOCK).read_text()) == os.getpid()
        with store.lock(tmp_path):  # nested in one process
            pass
        assert (tmp_path / store.LOCK).exists()
    assert not (tmp_path / store.LOCK).exists()


def test_a_changed_configuration_discards_the_units(tmp_path):
    seed0 = store.fingerprint({"seed": 0})
    folder, why = store.open_units(tmp_path, seed0)
    assert why == [] and store.kept(folder) == ()
    store.save_unit(folder, "a", {"x": np.arange(3.0)}, {"timing": [1.0]})
    assert store.open_units(tmp_path, seed0) == (folder, []) and store.kept(folder) == ("a",)
    folder, why = store.open_units(tmp_path, store.fingerprint({"seed": 1}))
    assert why == ["config.seed: 0 → 1"] and store.kept(folder) == ()
    store.save_unit(folder, "a", {"x": np.arange(3.0)})
    assert store.open_units(tmp_path, store.fingerprint({"seed": 1}), fresh=True)[1] == [
        "a fresh run was asked for"
    ]
    assert store.kept(folder) == ()


def test_encode_decode_round_trip_keeps_every_bit():
    from jaxforce.pso import PSOResult, SwarmState
    from jaxforce.tune import TuneResult

    key = jax.random.fold_in(jax.random.key(3), 7)
    f = np.array([np.nan, np.inf, -0.0, 1e-300], dtype=np.float64)
    state = SwarmState(*(np.arange(k + 1.0) for k in range(10)), key)
    swarm = PSOResult(f, f[:1], np.int32(2), f, f, f.reshape(2, 2), state)
    tree = TuneResult(np.float32([1, 2, 3]), f[0], f[1], swarm, None)
    back = store.decode(TuneResult, store.encode(tree))
    assert back.refine_history is None
    assert jax.random.key_impl(back.swarm.state.key) == jax.random.key_impl(key)
    assert np.array_equal(jax.random.key_data(back.swarm.state.key), jax.random.key_data(key))
    for a, b in zip(jax.tree.leaves(store.encode(tree)), jax.tree.leaves(store.encode(back))):
        assert (a.dtype, a.tobytes()) == (b.dtype, b.tobytes())
    assert store.decode(dict, {"m/ise": f}, "m")["ise"] is f


def test_a_trajectory_round_trips_with_its_optional_fields_none_or_set():
    # Trajectory's optional fields are ``Any = None``: encode stores nothing for None, and decode
    # must give None back (reproduce --extended loads the paper's trajectories from their unit)
    from jaxforce.simulate import Trajectory

    arrays = {f: np.full((3,), i, np.float32) for i, f in enumerate(Trajectory._fields)}
    paper = Trajectory(**{**arrays, "frame": None, "offset": None, "wrench": None})
    back = store.decode(Trajectory, store.encode(paper, "traj"), "traj")
    assert (back.frame, back.offset, back.wrench) == (None, None, None)
    for name in Trajectory._fields:
        if getattr(paper, name) is not None:
            assert getattr(back, name).tobytes() == getattr(paper, name).tobytes(), name
    six_d = store.decode(Trajectory, store.encode(Trajectory(**arrays), "traj"), "traj")
    assert all(getattr(six_d, f).tobytes() == a.tobytes() for f, a in arrays.items())


def test_an_interrupted_write_leaves_the_old_file(tmp_path):
    path = store.write_atomic(tmp_path / "a.json", "{}\n")

    def fail(f):
        f.write(b'{"half": ')
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        store.write_atomic(path, fail)
    assert path.read_text() == "{}\n" and [p.name for p in tmp_path.iterdir()] == ["a.json"]


def test_a_benchmark_interrupted_between_cases_resumes_from_the_finished_ones(tmp_path, capsys):
    from benchmarks import harness

    out, measured = tmp_path / "record.json", []

    def measure(name, interrupt=False):
        if interrupt:
            raise KeyboardInterrupt
        measured.append(name)
        return {"case": name, "ise": float("inf")}

    with pytest.raises(SystemExit) as exited:
        with harness.cases(out, "tune_study.py", ["--seeds", "2"]) as case:
            case("a", lambda: measure("a"))
            case("b", lambda: measure("b", interrupt=True))
    assert exited.value.code == 130 and "kept 1 finished case(s)" in _one_line(capsys.readouterr().err)
    with harness.cases(out, "tune_study.py", ["--seeds", "2"]) as case:
        assert [case("a", lambda: measure("a")), case("b", lambda: measure("b"))] == [
            {"case": n, "ise": float("inf")} for n in "ab"
        ]
    assert measured == ["a", "b"]  # "a" was not measured again
    assert [p.name for p in tmp_path.iterdir()] == []  # the units go once the record is done


def test_the_arms_study_resumes_per_arm(tmp_path, monkeypatch, capsys):
    from jaxforce.experiments import arms

    computed = []

    def fake_arm(name, key, duration, n_particles, iters):  # the plumbing, not the physics
        if name == "panda" and not computed.count("panda-allowed"):
            raise KeyboardInterrupt
        computed.append(name)
        series = [0.0, 1.0]
        metrics = {"overshoot_pct": 0.0}
        return dict(
            dof=6,
            params=[1.0, 2.0, float(jax.random.key_data(key)[-1])],
            ise=1.5,
            metrics=metrics,
            f_analytic=1.0,
            f_final=1.0,
            drift_max_mm=0.0,
            drift_rest_mm=0.0,
            t=series,
            f=series,
            f_ref=series,
        )

    monkeypatch.setattr(arms, "arm", fake_arm)
    assert arms.main(["--out", str(tmp_path), "--duration", "0.5"]) == 130
    assert "kept arm-ur5" in _one_line(capsys.readouterr().err) and not (tmp_path / arms.JSON_NAME).exists()
    computed.append("panda-allowed")
    assert arms.main(["--out", str(tmp_path), "--duration", "0.5"]) == 0
    assert computed == ["ur5", "panda-allowed", "panda"]  # ur5 was loaded, not computed again
    record = json.loads((tmp_path / arms.JSON_NAME).read_text())
    assert list(record["arms"]) == ["ur5", "panda"] and record["arms"]["ur5"]["ise"] == 1.5
    _assert_complete(tmp_path, temporaries_allowed=False)


def _interrupted_then_resumed(main, argv, monkeypatch, module, name, fake, capsys):
    """Runs ``main(argv)`` with ``module.name`` replaced by ``fake`` (which records its calls),
    interrupted (Ctrl-C) at the second measured case, then again; returns both passes' calls."""
    calls, passes = [], []

    def measured(*args, **kwargs):
        calls.append(args[0])
        if len(passes) == 0 and len(calls) == 2:
            raise KeyboardInterrupt
        return fake(*args, **kwargs)

    monkeypatch.setattr(module, name, measured)
    with pytest.raises(SystemExit) as exited:
        main(argv)
    assert exited.value.code == 130 and "kept 1 finished case(s)" in capsys.readouterr().err.splitlines()[-1]
    passes.append(list(calls))
    calls.clear()
    main(argv)
    passes.append(list(calls))
    return passes


def _row(option_or_spec, args=None):
    base = option_or_spec if isinstance(option_or_spec, dict) else {"option": option_or_spec}
    return {**base, "ok": True, "median_rate": 2.0, "compile_s": 1.0, "ise_sha1": "aa", "n_failed": 0}


def test_the_xla_options_and_slices_benchmarks_resume_per_run(tmp_path, monkeypatch, capsys):
    from benchmarks import slices, xla_options

    out = tmp_path / "xla.json"
    argv = ["--options", "xla_a=1", "--out", str(out)]
    resumed = _interrupted_then_resumed
    first, second = resumed(xla_options.main, argv, monkeypatch, xla_options, "_run", _row, capsys)
    assert first == ["", "--xla_a=1"] and second == ["--xla_a=1", ""]  # the finished default run kept
    assert [r["option"] for r in json.loads(out.read_text())["runs"]] == ["", "--xla_a=1", ""]

    out = tmp_path / "slices.json"
    argv = ["--chunks", "0", "--dtypes", "float32", "--rounds", "2", "--out", str(out)]
    first, second = resumed(slices.main, argv, monkeypatch, slices, "_run", _row, capsys)
    assert [s["round"] for s in first] == [0, 1] and [s["round"] for s in second] == [1]
    assert [r["round"] for r in json.loads(out.read_text())["runs"]] == [0, 1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["slices.json", "xla.json"]  # no units left


def test_the_throughput_and_tuner_benchmarks_resume_per_worker_and_stiffness(tmp_path, monkeypatch, capsys):
    from benchmarks import particles_per_second as pps
    from benchmarks import tuners

    def worker(spec, args, python=None):  # a worker's reply, without its measurement
        return {"env": {"jax": "0", "device": "cpu"}, "kind": spec["kind"], "size": spec.get("size")}

    argv = ["--sizes", "8", "16", "--dtypes", "float32", "--no-loop", "--no-stages", "--no-numpy"]
    argv += ["--no-pinocchio", "--no-tune", "--one-device-sizes", "--out", str(tmp_path / "pps")]
    resumed = _interrupted_then_resumed
    first, second = resumed(pps.main, argv, monkeypatch, pps, "spawn_worker", worker, capsys)
    assert [s["size"] for s in first] == [8, 16] and second[0] == first[1] and first[0] not in second
    (record,) = (tmp_path / "pps").glob("*.json")
    assert [r["size"] for r in json.loads(record.read_text())["results"]["vmap"]] == [8, 16]

    def curves(methods, k, seeds, pop, generations, duration):
        return {m: [[k] * generations] * seeds for m in methods}

    out = tmp_path / "tuners" / "tuners.json"
    argv = ["--methods", "random", "--k-envs", "500", "5000", "--seeds", "1", "--out", str(out)]
    monkeypatch.setattr(tuners, "figure", lambda *a: None)
    first, second = resumed(tuners.main, argv, monkeypatch, tuners, "run_k_env", curves, capsys)
    assert first == [["random"]] * 2 and len(second) == 1  # 500 N/m kept, 5000 N/m measured again
    want = {"random": {"500": [[500.0] * 20], "5000": [[5000.0] * 20]}}
    assert json.loads(out.read_text())["curves"] == want
