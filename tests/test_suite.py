"""The suite's own set-up: every test conftest.py puts in the slow tier exists (a renamed test
would otherwise fall back into the default run unnoticed), the slow tier is skipped unless
``--slow`` is given, with its reason, and every file with a module or session fixture runs on
one xdist worker (else each worker computes the fixture again)."""

import ast
import subprocess
import sys
from pathlib import Path

from tests.conftest import SLOW_TIER, XDIST_GROUPS

TESTS = Path(__file__).resolve().parent


def test_every_slow_tier_entry_names_a_test_function_of_its_file():
    for name, tests in SLOW_TIER.items():
        tree = ast.parse((TESTS / name).read_text(encoding="utf-8"))
        defined = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
        assert set(tests) <= defined, (name, sorted(set(tests) - defined))


def test_the_slow_tier_is_skipped_with_its_reason_unless_slow_is_given():
    test = "tests/test_xla_options.py::test_worker_measures_the_swarm_evaluation_in_a_fresh_process"
    cmd = [sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", test]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=TESTS.parent, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:]
    assert "1 skipped" in proc.stdout and "slow tier (a worker): run with --slow" in proc.stdout


def test_every_file_with_a_module_or_session_fixture_has_an_xdist_group():
    ungrouped = []
    for path in sorted(TESTS.glob("test_*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.keyword) and node.arg == "scope":
                scope = node.value.value if isinstance(node.value, ast.Constant) else None
                if scope in ("module", "session") and path.name not in XDIST_GROUPS:
                    ungrouped.append(path.name)
    assert ungrouped == []
