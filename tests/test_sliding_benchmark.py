"""benchmarks/sliding.py: each case compared with the paper case of its own round (hand-computed
ratios), its Markdown table, and the committed record against what RESULTS.md shows."""

import json
import re
import statistics
from pathlib import Path

import pytest

from benchmarks import harness
from benchmarks import sliding as bench

ROOT = Path(__file__).resolve().parents[1]


def _run(case, round_, rate, cpu=None, ok=True):
    return {
        "case": case,
        "round": round_,
        "ok": ok,
        "median_rate": rate,
        "rate_per_cpu_s": cpu,
        "compile_s": 9.0,
    }


def test_summary_compares_each_case_with_the_paper_case_of_its_round():
    runs = [
        _run("paper", 0, 100.0, 50.0),
        _run("sliding", 0, 80.0, 45.0),
        _run("paper", 1, 200.0, 100.0),
        _run("sliding", 1, 120.0, 60.0),
        _run("paper", 2, 100.0, 50.0),
        _run("sliding", 2, 90.0, 40.0),
        _run("sliding_objective", 2, 0.0, ok=False),
    ]
    rows = bench.summary({"runs": runs})
    assert [r["case"] for r in rows] == ["paper", "sliding"]  # the failed case is left out
    paper, sliding = rows
    assert paper["ratio"] == 1.0 and paper["rounds"] == 3
    assert sliding["median_rate"] == 90.0
    assert sliding["ratio"] == pytest.approx(0.8)  # median of 0.8, 0.6, 0.9
    assert (sliding["ratio_lo"], sliding["ratio_hi"]) == pytest.approx((0.6, 0.9))
    assert sliding["cpu_ratio"] == pytest.approx(0.8)  # median of 0.9, 0.6, 0.8
    record = {"runs": runs, "host": "h", "date": "2026-01-01T00:00", "particles": 8, "steps": 2}
    table = bench.markdown({**record, "dtype": "float32", "devices": 2, "repeats": 1, "rounds": 3})
    assert f"| {bench.LABELS['sliding']} | 90 | 0.80x | 0.60x | 0.90x | 0.80x |" in table
    stale = bench.markdown({**record, "dtype": "float32", "devices": 2, "repeats": 1, "rounds": 3}, False)
    assert f"| {bench.LABELS['sliding']} | 0.80x | 0.60x | 0.90x | 0.80x |" in stale
    assert "Absolute times left out" in stale


def test_results_md_shows_the_committed_record_and_its_ratios():
    record = json.loads(bench.OUT.read_text())
    text = (ROOT / "benchmarks" / "RESULTS.md").read_text()
    block = re.search(r"<!-- sliding:table -->\n(.*?)<!-- /sliding:table -->", text, re.S).group(1)
    assert block == bench.markdown(record, harness.current(record, ROOT))
    runs = [r for r in record["runs"] if r["ok"]]
    assert {r["case"] for r in runs} == set(bench.CASES) and len(runs) == 3 * record["rounds"]
    for case in bench.CASES:  # every ratio, recomputed from the runs of the record
        ratios = [
            r["median_rate"]
            / next(p for p in runs if p["case"] == "paper" and p["round"] == r["round"])["median_rate"]
            for r in runs
            if r["case"] == case
        ]
        row = next(ln for ln in block.splitlines() if ln.startswith(f"| {bench.LABELS[case]} |"))
        assert f"| {statistics.median(ratios):.2f}x | {min(ratios):.2f}x | {max(ratios):.2f}x |" in row


def test_tiny_mode_writes_a_record_of_every_case(tmp_path):
    """Slow tier: three workers compile the paper and the sliding programs in fresh processes."""
    out = tmp_path / "s.json"
    argv = ["--particles", "16", "--steps", "20", "--rounds", "1", "--repeats", "1", "--out", str(out)]
    assert bench.main(argv) == 0
    record = json.loads(out.read_text())
    assert [r["case"] for r in record["runs"]] == list(bench.CASES) and all(r["ok"] for r in record["runs"])
    assert all(r["n_failed"] == 0 and r["median_rate"] > 0 for r in record["runs"])
    assert record["command"] == "python benchmarks/sliding.py " + " ".join(argv)
    assert not list(tmp_path.glob(".jaxforce-units-*"))  # the finished record leaves no units behind
