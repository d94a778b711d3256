"""benchmarks/compile_times.py: the tiny mode runs and writes a well-formed record."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "compile_times.py"


def test_tiny_mode_writes_record(tmp_path):
    out = tmp_path / "compile_times.json"
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--tiny", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=900,
        cwd=str(ROOT),
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    record = json.loads(out.read_text())
    assert record["schema"] == 1
    assert record["tiny"] is True and record["emitters"] == "default" and record["xla_flags"] is None
    for key in ("date", "host", "duration", "batch", "params", "results", "jax", "jaxlib"):
        assert key in record, key
    results = record["results"]
    assert [(r["case"], r["dtype"]) for r in results] == [("ise", "float32")]
    for r in results:
        assert r["ok"] is True and r["error"] is None
        for key in ("lower_s", "compile_s", "run_s", "first_call_s", "second_call_s", "cpu_s"):
            assert isinstance(r[key], float) and r[key] >= 0.0, (key, r[key])
        assert abs(r["first_call_s"] - (r["lower_s"] + r["compile_s"] + r["run_s"])) < 1e-6
        assert isinstance(r["value"], float)
    # the Markdown table is printed
    assert "| case | dtype | emitters |" in proc.stdout
    assert proc.stdout.count("| float32 | default |") == 1
