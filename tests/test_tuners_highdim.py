"""The high-dimensional tuner benchmark: its rendered tables (the stiff wall's 10-D space, the
sliding task's 12-D one) agree with their records (medians recomputed from the stored per-seed
bests), and the script runs in its tiny mode (slow tier)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from benchmarks import harness, tuners_highdim

ROOT = Path(__file__).resolve().parents[1]
RECORDS = ROOT / "benchmarks" / "results" / "tuners"


@pytest.mark.parametrize(
    "name, block_name, what",
    [("highdim.json", "table", "ISE"), ("highdim_sliding.json", "sliding", 'objective "sliding"')],
)
def test_rendered_table_matches_the_record(name, block_name, what):
    record = json.loads((RECORDS / name).read_text())
    block = (ROOT / "benchmarks" / "RESULTS.md").read_text().split(f"<!-- highdim:{block_name} -->")[1]
    block = block.split(f"<!-- /highdim:{block_name} -->")[0]
    best_known = min(min(r["best"]) for r in record["runs"].values())
    assert f"Best known {what} {best_known:.4g} N² s" in block
    assert f"{len(record['space'])}-D tuners" in block
    for m, r in record["runs"].items():
        ratio = np.asarray(r["best"]) / best_known
        assert len(ratio) == record["seeds"]
        row = [line for line in block.splitlines() if line.startswith(f"| {m} |")]
        assert len(row) == 1
        assert (
            f"{np.median(ratio):.3f} [{np.percentile(ratio, 25):.3f}, {np.percentile(ratio, 75):.3f}]"
            in row[0]
        )
        assert f"{int(np.sum(ratio <= 1.01))}/{record['seeds']}" in row[0]
        # equal cost: no method spends more than one gradient step (c) over the budget, nor
        # leaves more than one step of each of its candidates (CMA's population, Adam's starts)
        c = record["calibration"]["ratio"]
        slack = max(c * record["starts"], tuners_highdim.CMA_POP)
        assert record["budget"] - slack <= r["budget_used"] <= record["budget"] + c
    # the CPU seconds appear only while the record measured today's jaxforce/; the ratios always
    pso_cpu = record["runs"]["pso"]["run_cpu_s"]
    for m, r in record["runs"].items():
        row = next(line for line in block.splitlines() if line.startswith(f"| {m} |"))
        assert f"| {r['run_cpu_s'] / pso_cpu:.2f} |" in row
        assert (f"| {r['run_cpu_s']:.0f} |" in row) == harness.current(record, ROOT)


def test_tiny_mode_writes_a_record_that_renders(tmp_path):
    out = tmp_path / "highdim.json"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "tuners_highdim.py"), "--tiny", "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    record = json.loads(out.read_text())
    assert record["tiny"] and record["reduced"] and out.with_suffix(".png").exists()
    assert set(record["runs"]) >= {"pso", "pso+refine", "multistart-adam"}
    assert all(len(r["best"]) == 2 and np.all(np.isfinite(r["best"])) for r in record["runs"].values())
    assert "forward-equivalent" in tuners_highdim.markdown(record)
