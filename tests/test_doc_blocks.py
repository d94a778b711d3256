"""Every fenced ```python block of README.md and docs/*.md runs as written, from an empty directory
that links the checkout's ``tests/data`` (the README's paths, such as its vendored URDF files, are
relative to the checkout, where a reader runs them), with a namespace of its own. A block that
configures JAX or the process before JAX starts (``jax.config.update``, ``os.environ``,
``jax.distributed``), as the README tells readers to, runs in a fresh Python process; the others
run in the test process, in float32 as a reader's fresh process does (and share the compiled
programs of the suite, as a notebook does between its cells). A block that cannot run here says so
on the line above its fence, ``<!-- not run: why -->``: it is collected skipped with that reason,
and the collector's test parses it. One that takes a minute or more of CPU says
``<!-- slow: why -->`` there and runs in a fresh process in the slow tier (``--slow``). The
processes inherit the suite's XLA flags and persistent compilation cache (``conftest.py``)."""

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import matplotlib.pyplot as plt
import pytest

ROOT = Path(__file__).resolve().parents[1]
FENCE = re.compile(r"^(?P<indent>[ ]*)```python[ ]*\n(?P<code>.*?)^(?P=indent)```[ ]*$", re.S | re.M)
NOT_RUN = re.compile(r"<!--\s*not run:\s*(?P<why>.*?)\s*-->\s*$")
SLOW = re.compile(r"<!--\s*slow:\s*(?P<why>.*?)\s*-->\s*$")
# what a block can only do before JAX starts, so in a process of its own
FRESH = re.compile(r"\bjax\.config\.update\b|\bos\.environ\b|\bjax\.distributed\b")


def doc_blocks():
    """Yields pytest params (code, fresh process or not), one per ```python block, id file:line;
    those marked slow carry the slow marker with their reason, those marked not run a skip marker
    with theirs."""
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        text = path.read_text()
        for m in FENCE.finditer(text):
            line = text.count("\n", 0, m.start()) + 1
            before = text[: m.start()].rstrip("\n").splitlines()
            skip = NOT_RUN.search(before[-1]) if before else None
            slow = SLOW.search(before[-1]) if before else None
            marks = [pytest.mark.slow(reason=slow.group("why"))] if slow else []
            marks += [pytest.mark.skip(reason=skip.group("why"))] if skip else []
            code = textwrap.dedent(m.group("code"))
            where = f"{path.relative_to(ROOT)}:{line}"
            fresh = bool(slow or FRESH.search(code))
            yield pytest.param(code, fresh, id=where, marks=marks)


BLOCKS = list(doc_blocks())


def test_the_collector_finds_the_blocks_and_their_markers():
    ids = [p.id for p in BLOCKS]
    assert len(ids) >= 10 and any(i.startswith("README.md:") for i in ids)
    not_run = [(p, m) for p in BLOCKS for m in p.marks if m.name == "skip"]
    assert [m.kwargs["reason"] for _, m in not_run] == ["it needs four hosts"]
    for p, _ in not_run:
        compile(p.values[0], p.id, "exec")  # a block that cannot run here must still parse
    # the README's set-up block (devices and XLA flags before JAX starts) runs in a process of its own
    setup = [p for p in BLOCKS if p.id.startswith("README.md:") and "jax_num_cpu_devices" in p.values[0]]
    assert [p.values[1] for p in setup] == [True]
    assert sum(not p.values[1] for p in BLOCKS) >= 5
    slow = [p for p in BLOCKS if any(m.name == "slow" for m in p.marks)]
    assert sorted(p.id.split(":")[0] for p in slow) == ["README.md"] * 4 + ["docs/tuning.md"] * 2
    reasons = [m.kwargs["reason"] for p in slow for m in p.marks if m.name == "slow"]
    assert len(reasons) == 6 and all(r.startswith("a fresh process") for r in reasons)


@pytest.mark.parametrize("code, fresh", BLOCKS)
def test_doc_block_runs_as_written(code, fresh, tmp_path, monkeypatch):
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "data").symlink_to(ROOT / "tests" / "data", target_is_directory=True)
    if not fresh:
        assert not jax.config.read("jax_enable_x64")
        monkeypatch.chdir(tmp_path)
        try:
            exec(compile(code, "<doc block>", "exec"), {"__name__": "__main__"})
        finally:
            plt.close("all")
        return
    proc = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        env=dict(os.environ),
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, f"the block failed:\n{code}\n{proc.stderr[-3000:]}"
