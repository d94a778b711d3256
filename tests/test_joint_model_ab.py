"""benchmarks/joint_model_ab.py: each round's ratio of the working tree (B) to the baseline (A),
hand-computed, and its Markdown table."""

import pytest

from benchmarks import joint_model_ab


def _run(program, side, round_, median_s, sha="aa", flops=None, ok=True):
    extra = {"stage_flops": {"step": flops}, "particle_steps_per_cpu_s": 10.0 / median_s} if flops else {}
    return {
        **extra,
        "program": program,
        "side": side,
        "round": round_,
        "ok": ok,
        "median_s": median_s,
        "rate": 1.0 / median_s,
        "sha1": sha,
    }


def test_summary_pairs_each_round_and_takes_medians():
    runs = [
        _run("swarm", "A", 0, 1.0, flops=100.0),
        _run("swarm", "B", 0, 0.8, flops=90.0),
        _run("swarm", "A", 1, 2.0, flops=100.0),
        _run("swarm", "B", 1, 2.5, flops=90.0),
        _run("swarm", "A", 2, 1.0, flops=100.0),
        _run("swarm", "B", 2, 1.0, flops=90.0),
        _run("tune", "A", 0, 1.0),
        _run("tune", "B", 0, 1.0, sha="bb"),
        _run("tune", "B", 1, 1.0, ok=False),
    ]
    swarm, tune = joint_model_ab.summary({"runs": runs})
    assert swarm["rounds"] == 3 and swarm["same_bits"]
    assert swarm["ratio"] == pytest.approx(1.0)  # median of 1.25, 0.8, 1.0
    assert (swarm["ratio_lo"], swarm["ratio_hi"]) == pytest.approx((0.8, 1.25))
    assert (swarm["A_median_s"], swarm["B_median_s"]) == (1.0, 1.0)
    assert (swarm["A_flops"], swarm["B_flops"]) == (100.0, 90.0)
    assert tune["rounds"] == 1 and not tune["same_bits"] and tune["A_flops"] is None
    record = {
        "runs": runs,
        "host": "h",
        "date": "2026-01-01T00:00",
        "baseline": "abc",
        "candidate": "def",
        "rounds": 3,
        "particles": 8,
        "steps": 2,
        "devices": 2,
        "loadavg_start": [1.0],
        "loadavg_end": [2.0],
    }
    table = joint_model_ab.markdown(record)
    assert "| swarm | 1.000x | 0.800x | 1.250x | 1.000x | 100 / 90 | yes |" in table
    assert "| tune | 1.000x | 1.000x | 1.000x | – | – | no |" in table


def test_flops_table_lists_each_stage_and_the_change():
    stage = {"A": {"fk": 373.0, "step": 3874.0}, "B": {"fk": 360.0, "step": 3785.0}}
    runs = [{"side": s, "ok": True, "stage_flops": stage[s]} for s in "AB"]
    record = {"runs": runs, "host": "h", "date": "2026-01-01T00:00", "baseline": "a", "candidate": "b"}
    table = joint_model_ab.flops_markdown(record)
    assert "| fk | 373 | 360 | -13 |" in table and "| step | 3,874 | 3,785 | -89 |" in table
