"""Renders the README's generated blocks from the JSON files of ``jaxforce reproduce --extended``.

A generated block sits between marker comments, ``<!-- results:NAME -->`` and
``<!-- /results:NAME -->``; everything between them is replaced by ``report.readme_blocks``
rendered from ``docs/results/results.json`` and ``extended.json``. Run from the repository root::

    python -m jaxforce.experiments.render           # rewrite README.md (and the reports)
    python -m jaxforce.experiments.render --check   # exit 1 if one of them is out of date

It also re-renders results.md and extended.md of the results directory from their JSON, so a
change of the report's wording reaches every copy.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from jaxforce.experiments import outputs, provenance, report
from jaxforce.experiments.results import ExtendedResults, PaperResults, loads

RESULTS_DIR = Path("docs") / "results"
_BLOCK = re.compile(
    r"(<!-- (?P<tag>[\w-]+):(?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /(?P=tag):(?P=name) -->)", re.DOTALL
)


def replace_blocks(text: str, blocks: dict[str, str], tag: str = "results") -> str:
    """Returns ``text`` with the body of every ``<!-- tag:NAME -->`` block replaced by blocks[NAME].

    Raises ValueError for a block of ``tag`` whose NAME is not in ``blocks``, or a name of
    ``blocks`` that has no block in ``text``.
    """
    seen: set[str] = set()

    def sub(m: re.Match) -> str:
        if m.group("tag") != tag:
            return m.group(0)
        name = m.group("name")
        if name not in blocks:
            raise ValueError(f"no content for the block <!-- {tag}:{name} -->")
        seen.add(name)
        return m.group(1) + blocks[name] + m.group(5)

    out = _BLOCK.sub(sub, text)
    missing = sorted(set(blocks) - seen)
    if missing:
        raise ValueError(f"no block for {', '.join(missing)} (<!-- {tag}:NAME --> ... <!-- /{tag}:NAME -->)")
    return out


def load_results(results_dir: Path = RESULTS_DIR) -> tuple[PaperResults, ExtendedResults | None]:
    """Returns the results read from ``results_dir`` (extended: None when it has no extended.json)."""
    paper = loads(PaperResults, (results_dir / outputs.PAPER_JSON).read_text(encoding="utf-8"))
    ext_path = results_dir / outputs.EXTENDED_JSON
    ext = loads(ExtendedResults, ext_path.read_text(encoding="utf-8")) if ext_path.exists() else None
    return paper, ext


def reports(results_dir: Path = RESULTS_DIR) -> dict[Path, str]:
    """Returns {path: markdown} of results.md (and extended.md) re-rendered from the JSON files."""
    paper, ext = load_results(results_dir)
    out = {results_dir / outputs.PAPER_MD: report.paper_markdown(paper)}
    if ext is not None:
        out[results_dir / outputs.EXTENDED_MD] = report.extended_markdown(ext)
    return out


def render_readme(text: str, results_dir: Path = RESULTS_DIR, checkout: Path | None = None) -> str:
    """Returns the README ``text`` with its results blocks rendered from ``results_dir``.

    The run's times (``reproduce-timing``) are quoted, with the run's date and commit, only while
    results.json is of the ``jaxforce/`` of ``checkout`` (default: the one that holds
    ``results_dir``; ``provenance.is_current``; a results.json that names no commit never is):
    after a change of the code the block says the run is older instead, so rendering again
    keeps the README true without rerunning the reproduction."""
    paper, ext = load_results(results_dir)
    blocks = report.readme_blocks(paper, ext)
    raw = json.loads((results_dir / outputs.PAPER_JSON).read_text(encoding="utf-8"))
    if provenance.is_current(raw, checkout or results_dir):
        blocks["reproduce-timing"] = (
            f"It takes {report.timing_sentence(paper)}; run {provenance.describe(raw)}.\n"
        )
    else:
        command = "jaxforce reproduce --extended --out docs/results"
        blocks["reproduce-timing"] = provenance.stale_note(raw, command) + "\n"
    return replace_blocks(text, blocks)


def main(argv: Sequence[str] | None = None) -> int:
    """Rewrites (or with --check, compares) README.md and the reports; returns the exit status."""
    ap = argparse.ArgumentParser(prog="python -m jaxforce.experiments.render", description=__doc__)
    ap.add_argument("--check", action="store_true", help="exit 1 if the file is out of date")
    ap.add_argument("--readme", default="README.md", help="the file to render (default: README.md)")
    ap.add_argument("--results", default=str(RESULTS_DIR), help="directory of the JSON files")
    args = ap.parse_args(argv)
    readme = Path(args.readme)
    text = readme.read_text(encoding="utf-8")
    files = {readme: (text, render_readme(text, Path(args.results)))}
    for path, new in reports(Path(args.results)).items():
        files[path] = (path.read_text(encoding="utf-8") if path.exists() else "", new)
    stale = [path for path, (old, new) in files.items() if old != new]
    if args.check:
        if stale:
            print(
                f"out of date: {', '.join(map(str, stale))}: run python -m jaxforce.experiments.render",
                file=sys.stderr,
            )
            return 1
        return 0
    for path in stale:
        path.write_text(files[path][1], encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
