"""The Pareto study: its rendered table agrees with the records (hypervolumes recomputed from
the stored points), and the script runs in its tiny mode (slow tier)."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

import jaxforce as jf
from benchmarks import pareto_study

ROOT = Path(__file__).resolve().parents[1]
DIR = ROOT / "benchmarks" / "results" / "pareto"


def _block(text: str, tag: str) -> str:
    return text.split(f"<!-- {tag} -->")[1].split(f"<!-- /{tag} -->")[0]


def test_rendered_table_matches_the_records():
    record = json.loads((DIR / pareto_study.STUDY_NAME).read_text())
    ref = json.loads((DIR / pareto_study.REFERENCE_NAME).read_text())
    block = _block((ROOT / "benchmarks" / "RESULTS.md").read_text(), "pareto:table")
    # the hypervolumes, recomputed here from the stored fronts and reference point
    r_point = pareto_study.hv_reference(np.asarray(ref["front"]["points"]))
    np.testing.assert_allclose(r_point, record["hv_reference_point"], rtol=1e-12)
    hv_ref = jf.hypervolume(ref["front"]["points"], r_point)
    for f in record["fronts"]:
        ratio = jf.hypervolume(f["points"], r_point) / hv_ref
        row = f"| `pareto_front` seed {f['seed']} | {len(f['points'])} | {f['evaluations']} | {ratio:.4f} |"
        assert row in block
        assert ratio <= 1.0 + 1e-9 or not np.isfinite(ratio)  # the reference is the denser front
    # the answers' rows quote the record's points; "dominated" recomputed from the reference
    rp = np.asarray(ref["front"]["points"])
    for a in record["answers"]:
        p = np.asarray(a["point"])
        dominated = bool(np.any(np.all(rp <= p, axis=1) & np.any(rp < p, axis=1)))
        assert re.search(
            rf"\| {re.escape(a['label'])} \|[^\n]*\| {a['point'][0]:.4g} \| {a['point'][1]:.4g} \|", block
        )
        assert a["dominated"] == dominated
    assert f"`{ref['command']}`" in block


def test_tiny_mode_writes_a_record_that_renders(tmp_path):
    script = str(ROOT / "benchmarks" / "pareto_study.py")
    for extra in (["--reference"], []):
        proc = subprocess.run(
            [sys.executable, script, "--tiny", "--out", str(tmp_path), *extra],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=900,
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
    record = json.loads((tmp_path / pareto_study.STUDY_NAME).read_text())
    assert record["tiny"] and len(record["fronts"]) == 2 and (tmp_path / pareto_study.FIGURE_NAME).exists()
    ref = json.loads((tmp_path / pareto_study.REFERENCE_NAME).read_text())
    assert "hypervolume" in pareto_study.markdown(record, ref)
