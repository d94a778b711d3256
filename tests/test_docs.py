"""The README's results and benchmarks/RESULTS.md are generated from committed JSON: re-rendering
them in memory must give the files as committed, and the docs point only into the repository."""

import json
import re
from pathlib import Path

import pytest

from benchmarks import render_docs
from jaxforce.experiments.render import replace_blocks

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    "name", ["README.md", "benchmarks/RESULTS.md", "docs/results/results.md", "docs/results/extended.md"]
)
def test_generated_blocks_match_the_committed_json(name):
    old, new = render_docs.rendered(ROOT)[ROOT / name]
    assert old == new, f"{name} disagrees with its JSON: run python benchmarks/render_docs.py"


def test_replace_blocks_replaces_only_its_own_blocks():
    text = "a\n<!-- results:x -->\nold\n<!-- /results:x -->\n<!-- bench:y -->\nkeep\n<!-- /bench:y -->\n"
    assert replace_blocks(text, {"x": "new\n"}) == text.replace("old", "new")
    with pytest.raises(ValueError, match="no block for z"):
        replace_blocks(text, {"x": "", "z": ""})
    with pytest.raises(ValueError, match="no content"):
        replace_blocks(text, {}, tag="bench")


def test_readme_images_exist_and_no_doc_points_outside_the_repo():
    readme = (ROOT / "README.md").read_text()
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", readme)
    assert images and all((ROOT / p).is_file() and p.startswith("docs/results/") for p in images)
    # every markdown file a doc, the reporting code or a notebook names is one of the repo's own
    own = {p.name for p in ROOT.rglob("*.md") if ".venv" not in p.parts}
    for path in [
        ROOT / "README.md",
        *ROOT.glob("docs/*.md"),
        *ROOT.glob("jaxforce/**/*.py"),
        *ROOT.glob("benchmarks/*.py"),
        *ROOT.glob("notebooks/*.ipynb"),
    ]:
        text = path.read_text()
        named = set(re.findall(r"[\w.-]+\.md\b", text))
        assert named <= own, (path, sorted(named - own))
        links = re.findall(r"\]\(([^)]*)\)", text)
        assert not [link for link in links if link.startswith("..")], path


def _headers(text):
    return [ln for ln in text.splitlines() if ln.startswith("| ") and not ln.startswith("| -")]


TIME_COLUMN = re.compile(r"\| [^|]*\b(s|ns|GFLOP/s|particle-steps/s|particles/s)( \([^|]*\))? \|")


@pytest.mark.parametrize("name", ["compile", "xla", "slices", "bench", "tune_study"])
def test_a_record_of_older_code_is_rendered_without_its_times(name):
    # The renderers quote a record's seconds and rates only while it measured today's jaxforce/;
    # a stale record keeps its ratios, counts and flops and says how to measure it again.
    from benchmarks import compile_times, particles_per_second, slices, tune_study, xla_options

    results = ROOT / "benchmarks" / "results"
    best = tune_study.best_known()
    render = {
        "compile": lambda c: compile_times.markdown(render_docs.compile_records(ROOT), None, c),
        "xla": lambda c: xla_options.markdown(
            json.loads((results / "xla" / "xla_options.json").read_text()), c
        ),
        "slices": lambda c: slices.markdown(json.loads((results / "slices" / "slices.json").read_text()), c),
        "bench": lambda c: particles_per_second._markdown(render_docs.records(results)[-1][1], c),
        "tune_study": lambda c: tune_study.markdown(json.loads(tune_study.OUT.read_text()), best, c),
    }[name]
    fresh, stale = render(True), render(False)
    assert any(TIME_COLUMN.search(h) for h in _headers(fresh)), "the fresh table quotes times"
    assert not [h for h in _headers(stale) if TIME_COLUMN.search(h)]
    assert "Absolute times left out" in stale and " measures them again." in stale


def test_the_readmes_tuner_sentence_quotes_times_only_from_a_current_record():
    from benchmarks import tune_study

    record, best = json.loads(tune_study.OUT.read_text()), tune_study.best_known()
    stale = tune_study.readme_block(record, best, current=False)
    assert " s against " not in stale and "the time of the paper-size one" in stale
