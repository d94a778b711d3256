"""jaxforce.experiments.provenance and benchmarks.harness: a record names the commit and the tree
of ``jaxforce/`` it measured, and stops being current exactly when ``jaxforce/`` changes.

Checked in a scratch git repository against git itself: the tree id a clean checkout reports is
``git rev-parse HEAD:jaxforce``, and an uncommitted change gives the tree that committing it makes.
"""

import json
import os
import subprocess
import sys

import pytest

from benchmarks import harness
from jaxforce.experiments import provenance


def _git(root, *args):
    return subprocess.run(
        ["git", "-C", str(root), *args], capture_output=True, text=True, check=True
    ).stdout.strip()


@pytest.fixture
def repo(tmp_path):
    _git(tmp_path, "init", "-q")
    _git(tmp_path, "config", "user.email", "t@example.org")
    _git(tmp_path, "config", "user.name", "t")
    (tmp_path / "jaxforce").mkdir()
    (tmp_path / "jaxforce" / "a.py").write_text("x = 1\n")
    (tmp_path / "README.md").write_text("docs\n")
    (tmp_path / ".gitignore").write_text("__pycache__/\n")
    _git(tmp_path, "add", ".")
    _git(tmp_path, "commit", "-q", "-m", "one")
    return tmp_path


def test_a_clean_checkouts_record_names_head_and_its_tree(repo):
    s = provenance.stamp(repo)
    assert s["commit"] == _git(repo, "rev-parse", "HEAD")
    assert s["source"] == _git(repo, "rev-parse", "HEAD:jaxforce") and s["dirty"] is False
    assert s["commit_date"] == _git(repo, "show", "-s", "--format=%cI", "HEAD")
    assert provenance.is_current(s, repo)


def test_a_record_stays_current_through_docs_and_ignored_files_and_goes_stale_with_the_code(repo):
    record = provenance.stamp(repo)
    (repo / "README.md").write_text("other docs\n")
    (repo / "jaxforce" / "__pycache__").mkdir()
    (repo / "jaxforce" / "__pycache__" / "a.pyc").write_bytes(b"\0")
    _git(repo, "commit", "-qam", "docs")
    assert provenance.is_current(record, repo)
    (repo / "jaxforce" / "b.py").write_text("y = 2\n")  # untracked, not ignored: part of the code
    assert not provenance.is_current(record, repo)
    dirty = provenance.stamp(repo)
    assert dirty["dirty"] is True and dirty["commit"] == _git(repo, "rev-parse", "HEAD")
    assert _git(repo, "status", "--porcelain") == "?? jaxforce/b.py"  # its own index left alone
    _git(repo, "add", ".")
    _git(repo, "commit", "-q", "-m", "code")
    # the uncommitted code it measured is the tree that committing it made
    assert dirty["source"] == _git(repo, "rev-parse", "HEAD:jaxforce")
    assert provenance.is_current(dirty, repo) and not provenance.is_current(record, repo)


def test_a_record_without_provenance_is_never_current(repo):
    assert not provenance.is_current({"date": "2026-12-01T00:00:00"}, repo)
    assert (
        provenance.describe({"date": "2026-12-01T10:20:30"}) == "made 2026-12-01 10:20, commit not recorded"
    )
    s = {"date": "2026-12-21T18:00:00+00:00", "commit": "0123456789abcdef", "dirty": True}
    assert (
        provenance.describe(s)
        == "made 2026-12-21 18:00, commit 0123456 with uncommitted changes of jaxforce/"
    )


def test_without_the_checkout_it_fails_loudly(tmp_path):
    with pytest.raises(provenance.ProvenanceError, match="git checkout"):
        provenance.is_current({"source": "0" * 40}, tmp_path)


def test_the_harness_writes_a_record_with_provenance_machine_and_load(repo, tmp_path):
    record = harness.new_record("x.py", ["--a", "1"], 3, root=repo, answer=42)
    assert record["command"] == "python benchmarks/x.py --a 1" and record["schema"] == 3
    assert record["commit"] == _git(repo, "rev-parse", "HEAD") and record["answer"] == 42
    assert record["machine"]["cpu_count"] >= 1 and len(record["loadavg_start"]) == 3
    path = harness.write_record(record, tmp_path / "out" / "r.json", "table")
    back = json.loads(path.read_text())
    assert back == record and len(back["loadavg_end"]) == 3
    assert harness.current(back, repo)
    assert harness.heading(back, "what").startswith(f"Record {back['host']}, made ")


def test_a_worker_runs_in_a_fresh_process_and_its_failure_is_reported(tmp_path):
    script = tmp_path / "w.py"
    script.write_text(
        "import json, sys\n"
        "from benchmarks import harness\n"
        "spec = json.loads(sys.argv[2])\n"
        "if spec['fail']:\n"
        "    sys.exit('worker: bad spec')\n"
        "print('noise')\n"
        "harness.reply({'pid_differs': spec['pid'] != __import__('os').getpid()})\n"
    )
    env = harness.clean_env("--xla_dummy=1")
    assert env["XLA_FLAGS"] == "--xla_dummy=1" and "JAX_COMPILATION_CACHE_DIR" not in env
    ok = harness.run_worker(script, {"fail": False, "pid": os.getpid()}, env, 60, {"row": 1})
    assert ok == {"row": 1, "ok": True, "error": None, "pid_differs": True}
    bad = harness.run_worker(script, {"fail": True, "pid": 0}, env, 60, {"row": 2})
    assert bad == {"row": 2, "ok": False, "error": "worker: bad spec"}
    with pytest.raises(harness.WorkerError) as e:
        harness.spawn(script, {"fail": True, "pid": 0}, env, 60, python=sys.executable)
    assert e.value.returncode == 1


def test_reproduce_stamps_its_run_with_the_checkouts_provenance_or_the_date_alone(repo, tmp_path):
    from jaxforce.experiments import outputs

    (repo / "jaxforce" / "__init__.py").write_text("")  # uncommitted: the tree as it runs
    s = outputs.run_stamp(repo)
    assert s["commit"] == _git(repo, "rev-parse", "HEAD") and s["dirty"] and provenance.is_current(s, repo)
    assert list(s) == ["date", "commit", "commit_date", "source", "dirty"] and s["date"].endswith("+00:00")
    (tmp_path / "copy" / "jaxforce").mkdir(parents=True)  # an installed copy: no checkout around it
    (tmp_path / "copy" / "jaxforce" / "__init__.py").write_text("")
    assert list(outputs.run_stamp(tmp_path / "copy")) == ["date"]
