"""Renders the generated blocks of README.md and benchmarks/RESULTS.md from committed JSON.

- README.md: ``<!-- results:NAME -->`` blocks from docs/results/results.json and extended.json
  (``jaxforce.experiments.render``), written by ``jaxforce reproduce --extended --out docs/results``;
  ``<!-- arms:table -->`` from docs/results/arms.json (``python -m jaxforce.experiments.arms --out
  docs/results``); ``<!-- urdf:table -->`` from docs/results/urdf_arms.json (``python -m
  jaxforce.experiments.arms --study urdf --out docs/results``); ``<!-- compile:table -->`` (the
  cases of ``README_COMPILE_CASES``) from
  benchmarks/results/compile/compile_times.json (``python benchmarks/compile_times.py``), its
  ``cli_*`` rows from compile_times_cli.json (the command's cases run on their own);
  ``<!-- tuning:NAME -->`` from benchmarks/results/tuners/ (``benchmarks/tune_study.py``,
  ``benchmarks/tuners.py``) and ``<!-- objectives:table -->`` from docs/results/objectives.json
  (``benchmarks/objective_study.py``);
- benchmarks/RESULTS.md: the ``<!-- bench:record -->`` block, the tables of the newest record in
  benchmarks/results/ (written by ``benchmarks/particles_per_second.py``), and
  ``<!-- bench:records -->``, the list of committed records; ``<!-- compile:table -->`` (every
  case) and ``<!-- compile:classic -->`` from compile_times_classic.json (``python
  benchmarks/compile_times.py --emitters classic --cases ise jvp grad --out
  benchmarks/results/compile/compile_times_classic.json``), ``<!-- compile:multi-output -->``
  from compile_times_multi_output.json (``python benchmarks/compile_times.py --fusion
  multi-output --cases ise jvp jacfwd grad grad_vmap jvp_vmap tune_refine --out
  benchmarks/results/compile/compile_times_multi_output.json``); the ``<!-- tuners:NAME -->`` tables
  of the tuner study and the tuner benchmark (benchmarks/results/tuners/); ``<!-- xla:table -->``
  from benchmarks/results/xla/xla_options.json (``python benchmarks/xla_options.py``);
  ``<!-- slices:table -->`` from benchmarks/results/slices/slices.json (``python
  benchmarks/slices.py``); ``<!-- joint:table -->`` from
  benchmarks/results/joint_model/joint_model_ab.json (``python benchmarks/joint_model_ab.py``) and
  ``<!-- joint:flops -->`` from joint_model_flops.json (its ``--programs swarm`` run);
  ``<!-- fusion:table -->`` (and the README's ``<!-- fusion:summary -->``) from
  benchmarks/results/fusion/fusion_helper.json (``python benchmarks/fusion_helper.py``);
  ``<!-- sliding:table -->`` (and the README's ``<!-- sliding:speed -->``) from
  benchmarks/results/sliding/sliding.json (``python benchmarks/sliding.py``), and the README's
  ``<!-- sliding:table -->`` from docs/results/sliding.json (``python -m
  jaxforce.experiments.sliding --out docs/results``);
  ``<!-- pareto:table -->`` from benchmarks/results/pareto/ (``python benchmarks/pareto_study.py
  --reference``, then ``python benchmarks/pareto_study.py``); ``<!-- highdim:table -->`` from
  benchmarks/results/tuners/highdim.json (``python benchmarks/tuners_highdim.py``) and
  ``<!-- highdim:sliding -->`` from highdim_sliding.json (its ``--task sliding`` run).

Every rendered table starts with its record's date and commit, and quotes the record's seconds
and rates only while the record measured today's ``jaxforce/`` (``harness.current``: the git tree
of ``jaxforce/`` it ran, ``jaxforce.experiments.provenance``); a record of older code is rendered
with its ratios, counts and flops and the command that measures it again. So after any change of
the code, rendering again (no benchmark rerun) makes the docs true, and tests/test_docs.py fails
until that is done; it needs git and the checkout, and fails (never skips) without them.

Run from the repository root: ``python benchmarks/render_docs.py`` rewrites both files;
``--check`` exits 1 when either is out of date (tests/test_docs.py does the same in memory).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script: make the repository's packages importable
    sys.path.insert(0, str(ROOT))

from benchmarks import (  # noqa: E402
    compile_times,
    fusion_helper,
    harness,
    joint_model_ab,
    objective_study,
    pareto_study,
    particles_per_second,
    slices,
    sliding,
    tune_study,
    tuners,
    tuners_highdim,
    xla_options,
)
from jaxforce.experiments import arms  # noqa: E402
from jaxforce.experiments import sliding as sliding_study  # noqa: E402
from jaxforce.experiments.render import render_readme, replace_blocks, reports  # noqa: E402

BENCH_RESULTS = ROOT / "benchmarks" / "results"
COMPILE_JSON = Path("benchmarks") / "results" / "compile" / "compile_times.json"
COMPILE_CLASSIC_JSON = COMPILE_JSON.with_name("compile_times_classic.json")
COMPILE_MULTI_OUTPUT_JSON = COMPILE_JSON.with_name("compile_times_multi_output.json")
# The command's cases, rerun on their own (``--cases cli_tune cli_tune_cached cli_reproduce
# cli_reproduce_cached --out …/compile_times_cli.json``); their rows replace the main record's.
COMPILE_CLI_JSON = COMPILE_JSON.with_name("compile_times_cli.json")
# What the README quotes; RESULTS.md has every case.
README_COMPILE_CASES = (
    "ise",
    "jvp",
    "grad",
    "grad_vmap",
    "jvp_vmap",
    "tune_refine",
    "cli_tune",
    "cli_tune_cached",
    "cli_reproduce",
    "cli_reproduce_cached",
)
TUNERS_DIR = Path("benchmarks") / "results" / "tuners"
XLA_OPTIONS_JSON = Path("benchmarks") / "results" / "xla" / "xla_options.json"
SLICES_JSON = Path("benchmarks") / "results" / "slices" / "slices.json"
FUSION_JSON = Path("benchmarks") / "results" / "fusion" / "fusion_helper.json"
JOINT_AB_JSON = Path("benchmarks") / "results" / "joint_model" / "joint_model_ab.json"
JOINT_FLOPS_JSON = JOINT_AB_JSON.with_name("joint_model_flops.json")
SLIDING_BENCH_JSON = Path("benchmarks") / "results" / "sliding" / "sliding.json"
PARETO_DIR = Path("benchmarks") / "results" / "pareto"
HIGHDIM_JSON = TUNERS_DIR / "highdim.json"
HIGHDIM_SLIDING_JSON = TUNERS_DIR / "highdim_sliding.json"


def _json(path: Path) -> dict:
    return json.loads(path.read_text(encoding="utf-8"))


def tuning_blocks(root: Path = ROOT) -> tuple[dict[str, str], dict[str, str]]:
    """Returns the README's ``tuning`` blocks and RESULTS.md's ``tuners`` blocks, from the tuner study
    (tune_study.json), the tuner benchmark (tuners.json) and the best known ISE they are measured by."""
    study = _json(root / TUNERS_DIR / "tune_study.json")
    bench = _json(root / TUNERS_DIR / "tuners.json")
    best = tune_study.best_known(root / "tests" / "data" / "best_ise.json")
    best_labels = {f"{k:g}": v for k, v in best.items()}
    current = harness.current(tune_study.timing(study), root)
    readme = {
        "reliability": tune_study.readme_block(study, best, current),
        "peers": tuners.readme_block(bench, best_labels),
    }
    results = {
        "study": tune_study.markdown(study, best, current),
        "table": tuners.markdown(bench, best_labels),
    }
    return readme, results


def records(results_dir: Path = BENCH_RESULTS) -> list[tuple[Path, dict]]:
    """Returns the benchmark records of ``results_dir``, oldest first (by their date field)."""
    out = [(p, json.loads(p.read_text(encoding="utf-8"))) for p in sorted(results_dir.glob("*.json"))]
    return sorted(out, key=lambda pr: pr[1]["date"])


def render_results_md(text: str, results_dir: Path = BENCH_RESULTS, root: Path | None = None) -> str:
    """Returns RESULTS.md ``text`` with its ``bench`` blocks rendered from ``results_dir``; ``root``
    is the checkout whose ``jaxforce/`` decides whether the newest record is current (by default
    the one that holds ``results_dir``, ``benchmarks/results``)."""
    recs = records(results_dir)
    if not recs:
        raise ValueError(f"no benchmark record in {results_dir}")
    path, newest = recs[-1]
    listing = "\n".join(f"- `benchmarks/results/{p.name}`: `{r['command']}`" for p, r in recs) + "\n"
    blocks = {
        "record": particles_per_second._markdown(
            newest, harness.current(newest, results_dir.parents[1] if root is None else root)
        ),
        "records": listing,
        "command": f"`{newest['command']}` (record `benchmarks/results/{path.name}`)\n",
    }
    return replace_blocks(text, blocks, tag="bench")


def rendered(root: Path = ROOT) -> dict[Path, tuple[str, str]]:
    """Returns {file: (current text, rendered text)} of README.md, benchmarks/RESULTS.md and the
    reports in docs/results/."""
    readme, results_md = root / "README.md", root / "benchmarks" / "RESULTS.md"
    out = {}
    text = readme.read_text(encoding="utf-8")
    new = render_readme(text, root / "docs" / "results")
    arms_record = json.loads((root / "docs" / "results" / arms.JSON_NAME).read_text(encoding="utf-8"))
    new = replace_blocks(new, {"table": arms.readme_block(arms_record)}, tag="arms")
    urdf_record = json.loads((root / "docs" / "results" / arms.URDF_JSON_NAME).read_text(encoding="utf-8"))
    new = replace_blocks(new, {"table": arms.urdf_readme_block(urdf_record)}, tag="urdf")
    compile_record = compile_records(root)
    compile_current = all(harness.current(r, root) for r in compile_record["records"])
    table = compile_times.markdown(compile_record, README_COMPILE_CASES, compile_current) + "\n"
    new = replace_blocks(new, {"table": table}, tag="compile")
    readme_tuning, results_tuning = tuning_blocks(root)
    new = replace_blocks(new, readme_tuning, tag="tuning")
    objectives_record = _json(root / "docs" / "results" / objective_study.JSON_NAME)
    new = replace_blocks(new, {"table": objective_study.readme_block(objectives_record)}, tag="objectives")
    fusion_record = _json(root / FUSION_JSON)
    new = replace_blocks(new, {"summary": fusion_helper.readme_block(fusion_record)}, tag="fusion")
    sliding_record = _json(root / "docs" / "results" / sliding_study.JSON_NAME)
    sliding_bench = _json(root / SLIDING_BENCH_JSON)
    sliding_current = harness.current(sliding_bench, root)
    blocks = {"table": sliding_study.readme_block(sliding_record)}
    blocks["speed"] = sliding.readme_block(sliding_bench, sliding_current)
    new = replace_blocks(new, blocks, tag="sliding")
    out[readme] = (text, new)
    text = results_md.read_text(encoding="utf-8")
    new = render_results_md(text, root / "benchmarks" / "results")
    blocks = {"table": compile_times.markdown(compile_record, None, compile_current) + "\n"}
    for name, path in (("classic", COMPILE_CLASSIC_JSON), ("multi-output", COMPILE_MULTI_OUTPUT_JSON)):
        record = _json(root / path)
        blocks[name] = compile_times.markdown(record, None, harness.current(record, root)) + "\n"
    new = replace_blocks(new, blocks, tag="compile")
    for tag, module, path in (("xla", xla_options, XLA_OPTIONS_JSON), ("slices", slices, SLICES_JSON)):
        record = _json(root / path)
        new = replace_blocks(new, {"table": module.markdown(record, harness.current(record, root))}, tag=tag)
    new = replace_blocks(
        new,
        {"table": fusion_helper.markdown(fusion_record, harness.current(fusion_record, root))},
        tag="fusion",
    )
    # the A/B records measure two named commits: their ratios and flops stay true
    joint = {"table": joint_model_ab.markdown(_json(root / JOINT_AB_JSON))}
    joint["flops"] = joint_model_ab.flops_markdown(_json(root / JOINT_FLOPS_JSON))
    new = replace_blocks(new, joint, tag="joint")
    new = replace_blocks(new, {"table": sliding.markdown(sliding_bench, sliding_current)}, tag="sliding")
    new = replace_blocks(new, results_tuning, tag="tuners")
    pareto_ref = _json(root / PARETO_DIR / pareto_study.REFERENCE_NAME)
    pareto_table = pareto_study.markdown(_json(root / PARETO_DIR / pareto_study.STUDY_NAME), pareto_ref)
    new = replace_blocks(new, {"table": pareto_table}, tag="pareto")
    highdim = {
        name: tuners_highdim.markdown(record, harness.current(record, root))
        for name, record in (
            ("table", _json(root / HIGHDIM_JSON)),
            ("sliding", _json(root / HIGHDIM_SLIDING_JSON)),
        )
    }
    new = replace_blocks(new, highdim, tag="highdim")
    out[results_md] = (text, new)
    for path, new in reports(root / "docs" / "results").items():
        out[path] = (path.read_text(encoding="utf-8"), new)
    return out


def compile_records(root: Path = ROOT) -> dict:
    """Returns the compile-time record with its ``cli_*`` rows taken from the CLI record
    (``records``: the two records, whose provenance the merged table states)."""
    record = json.loads((root / COMPILE_JSON).read_text(encoding="utf-8"))
    cli = json.loads((root / COMPILE_CLI_JSON).read_text(encoding="utf-8"))
    rows = [r for r in record["results"] if not r["case"].startswith("cli_")]
    return dict(record, results=rows + cli["results"], records=[record, cli])


def main(argv: list[str] | None = None) -> int:
    """Rewrites (or with --check, compares) the rendered files; returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if a file is out of date")
    args = ap.parse_args(argv)
    stale = []
    for path, (old, new) in rendered().items():
        if old == new:
            continue
        stale.append(path)
        if not args.check:
            path.write_text(new, encoding="utf-8")
    if args.check and stale:
        print(
            "out of date: "
            + ", ".join(str(p.relative_to(ROOT)) for p in stale)
            + " (run python benchmarks/render_docs.py)",
            file=sys.stderr,
        )
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
