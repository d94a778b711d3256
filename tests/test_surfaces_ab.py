"""benchmarks/surfaces_ab.py: each round's ratios (paper B/A, sliding/paper on B), hand-computed,
its Markdown table, and the program hash that ignores source locations only."""

import pytest

from benchmarks import surfaces_ab


def _run(program, side, round_, median_s, cpu_s, sha="aa", prog="p", ok=True):
    return {
        "program": program,
        "side": side,
        "round": round_,
        "ok": ok,
        "median_s": median_s,
        "cpu_s_per_call": cpu_s,
        "compile_s": 1.0,
        "rate": 10.0 / median_s,
        "rate_per_cpu_s": 10.0 / cpu_s,
        "n_failed": 0,
        "sha1": sha,
        "program_sha1": prog,
    }


def test_summary_takes_each_rounds_ratios_and_their_medians():
    runs = [
        _run("paper", "A", 0, 1.0, 2.0),
        _run("paper", "B", 0, 0.5, 2.0),
        _run("sliding", "B", 0, 1.0, 4.0),
        _run("paper", "A", 1, 1.0, 2.0),
        _run("paper", "B", 1, 1.0, 1.0),
        _run("sliding", "B", 1, 0.5, 1.0),
        _run("paper", "A", 2, 1.0, 1.0),
        _run("paper", "B", 2, 4.0, 1.0),
        _run("sliding", "B", 2, 1.0, 1.0, ok=False),
    ]
    s = surfaces_ab.summary({"runs": runs, "rounds": 3})
    assert s["same_bits"] and s["same_program"]
    assert s["paper_B_over_A"] == {"median": 1.0, "lo": 0.25, "hi": 2.0, "n": 3}  # 2, 1, 1/4
    assert s["paper_B_over_A_cpu"]["median"] == pytest.approx(1.0)  # 1, 2, 1
    assert s["sliding_over_paper"] == {"median": 1.25, "lo": 0.5, "hi": 2.0, "n": 2}  # 0.5, 2
    assert s["sliding_over_paper_cpu"]["median"] == pytest.approx(0.75)  # 0.5, 1
    record = {
        "runs": runs,
        "rounds": 3,
        "host": "h",
        "date": "2026-01-01T00:00",
        "baseline": "abc",
        "candidate": "def",
        "particles": 8,
        "steps": 2,
        "loadavg_start": [1.0],
        "loadavg_end": [2.0],
    }
    table = surfaces_ab.markdown(record)
    assert "| paper_B_over_A | 1.000x | 0.250x | 2.000x | 3 |" in table
    assert "same compiled XLA program (instructions, source locations aside): True" in table


def test_program_hash_ignores_source_locations_and_nothing_else():
    def text(tree):
        op = '%x = f32[] add(f32[] %a, f32[] %b), metadata={op_name="x" source_file="/' + tree + '/loop.py"}'
        return "\n".join(["HloModule m", op, f'1 "/{tree}/loop.py"'])

    a, b = text("A"), text("B")
    c = b.replace("add", "multiply")
    assert surfaces_ab._program_sha1(a) == surfaces_ab._program_sha1(b) != surfaces_ab._program_sha1(c)
