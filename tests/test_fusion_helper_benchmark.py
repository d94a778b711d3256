"""benchmarks/fusion_helper.py: the run order, the ratios to the command's run of the same round
and the target's verdict, on a hand-made record; and one worker run."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks import fusion_helper

ROOT = Path(__file__).resolve().parents[1]


def _run(config, n, round_, first, rate, bits="b"):
    return {
        "config": config,
        "n": n,
        "round": round_,
        "ok": True,
        "first_call_s": first,
        "median_rate": rate,
        "cpu_s": 1.0,
        "children_cpu_s": 0.5,
        "first_call_cpu_s": first / 2,
        "rate_per_cpu_s": rate / 2,
        "bits": bits,
        "warnings": [],
        "loadavg_start": [1.0, 1.0, 1.0],
    }


def test_every_round_runs_every_configuration_in_a_rotated_order():
    orders = [fusion_helper.order(r) for r in range(3)]
    assert all(sorted(o) == sorted(fusion_helper.CONFIGS) for o in orders)
    assert len({o[0] for o in orders}) == 3


def test_ratios_are_against_the_command_run_of_the_same_round():
    runs = [
        _run("command", 10, 0, 10.0, 100.0),
        _run("library", 10, 0, 11.0, 95.0),
        _run("default", 10, 0, 20.0, 50.0, bits="c"),
        _run("command", 10, 1, 20.0, 50.0),  # a slower round: the ratios stay those of its runs
        _run("library", 10, 1, 18.0, 50.0),
        _run("default", 10, 1, 40.0, 25.0, bits="c"),
    ]
    record = {"runs": runs, "sizes": [10], "steps": 5, "devices": 2, "repeats": 1, "rounds": 2}
    rows = {r["config"]: r for r in fusion_helper.summary(record)}
    assert rows["library"]["first_call_ratio"] == (1.0, 0.9, 1.1)
    assert rows["library"]["rate_ratio"] == (0.975, 0.95, 1.0)
    assert rows["default"]["rate_ratio"] == (0.5, 0.5, 0.5)
    assert rows["library"]["same_bits"] and not rows["default"]["same_bits"]
    assert rows["library"]["cpu_s"] == 1.5
    assert rows["library"]["first_call_cpu_s"] == 7.25 and rows["library"]["rate_per_cpu_s"] == 36.25
    assert rows["library"]["rate_per_cpu_ratio"] == 0.975 and rows["library"]["first_call_cpu_ratio"] == 1.0
    assert fusion_helper.meets_target(record) == {10: True}
    slow = dict(record, runs=[dict(r, first_call_s=30.0) if r["config"] == "library" else r for r in runs])
    assert fusion_helper.meets_target(slow) == {10: False}
    assert "| 10 | library | 14.5 | 1.00x | 0.90x | 1.10x |" in fusion_helper.markdown(
        dict(record, host="h", date="d")
    )
    assert (
        "0.97x the command's rate (0.95x to 1.00x over the rounds) with a first call of 1.00x the "
        "command's, 0.97x and 1.00x counted" in fusion_helper.readme_block(record)
    )
    new_fields = ("first_call_cpu_s", "rate_per_cpu_s")  # an older record has neither
    older = dict(record, runs=[{k: v for k, v in r.items() if k not in new_fields} for r in runs])
    assert "| 1.5 | – | – | yes |" in fusion_helper.markdown(dict(older, host="h", date="d"))
    assert "Where the first call goes" not in fusion_helper.markdown(dict(older, host="h", date="d"))


def test_the_first_calls_phases_are_multiples_of_the_command_runs_first_call():
    def phased(run, **phases):
        return dict(run, first_call_phases_s=dict(dict.fromkeys(fusion_helper.PHASES, 0.0), **phases))

    runs = [
        phased(_run("command", 10, 0, 10.0, 100.0), trace_lower=2.0, compile=7.0, rest=1.0),
        phased(
            _run("library", 10, 0, 12.0, 95.0), trace_lower=2.5, compile=7.0, helper=1.0, load=0.5, rest=1.0
        ),
        phased(_run("default", 10, 0, 20.0, 50.0), trace_lower=2.0, compile=17.0, rest=1.0),
        phased(_run("command", 10, 1, 20.0, 50.0), trace_lower=4.0, compile=14.0, rest=2.0),
        phased(_run("library", 10, 1, 22.0, 50.0), trace_lower=4.0, compile=14.0, helper=3.0, load=1.0),
        phased(_run("default", 10, 1, 40.0, 25.0), trace_lower=4.0, compile=34.0, rest=2.0),
    ]
    record = {"runs": runs, "sizes": [10], "steps": 5, "devices": 2, "repeats": 1, "rounds": 2}
    rows = {r["config"]: r for r in fusion_helper.summary(record)}
    assert rows["command"]["phases_ratio"] == {
        "trace_lower": 0.2,
        "compile": 0.7,
        "helper": 0,
        "load": 0,
        "rest": 0.1,
    }
    # the library's phases: round 0 gives 0.25, 0.7, 0.1, 0.05, 0.1; round 1 0.2, 0.7, 0.15, 0.05, 0
    lib = rows["library"]["phases_ratio"]
    assert lib == pytest.approx(
        {"trace_lower": 0.225, "compile": 0.7, "helper": 0.125, "load": 0.05, "rest": 0.05}
    )
    text = fusion_helper.markdown(dict(record, host="h", date="d"), current=False)
    assert "| 10 | library | 0.23x | 0.70x | 0.12x | 0.05x | 0.05x | 1.15x |" in text
    assert "| 10 | default | 0.20x | 1.70x | 0.00x | 0.00x | 0.10x | 2.00x |" in text
    assert "a first call of 1.15x the command's (the helper's own steps and the load: 0.17x)" in (
        fusion_helper.readme_block(record)
    )


def test_a_worker_reports_its_first_call_rate_and_bits():
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    spec = json.dumps({"n": 8, "steps": 20, "repeats": 1, "devices": 1})
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "fusion_helper.py"), "--worker", spec],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["first_call_s"] > 0 and out["median_rate"] > 0 and out["devices"] == 1
    assert len(out["bits"]) == 2 * 4 * 4  # float32 fitness and three params, hex
    assert out["warnings"] == []
    assert out["first_call_cpu_s"] > 0 and out["rate_per_cpu_s"] > 0
    # this suite's XLA_FLAGS have the option: the worker compiles the swarm itself, and JAX's own
    # trace, lower and compile seconds fit within the first call's wall clock
    phases = out["first_call_phases_s"]
    assert set(phases) == set(fusion_helper.PHASES) and phases["helper"] == phases["load"] == 0.0
    assert phases["trace_lower"] > 0 and phases["compile"] > 0 and phases["rest"] >= 0
