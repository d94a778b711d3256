"""The README's results and benchmarks/RESULTS.md are generated from committed JSON: re-rendering
them in memory must give the files as committed, and the docs point only into the repository."""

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
