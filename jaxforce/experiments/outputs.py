"""What ``jaxforce reproduce [--extended]`` writes into its output directory.

Both functions hold the folder's lock while they run, write every file atomically and keep
their finished units of work in ``out/.jaxforce-units`` (``store``): run again with the same
configuration, they resume from those units (``resume=False``: start afresh) and give the results
of an uninterrupted run. results.json also says when the run began and which code it ran
(``provenance``: commit and the tree of ``jaxforce/``), so the README quotes its times only while
they are true of the code.
"""

from __future__ import annotations

import datetime
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from jaxforce.experiments import figures, paper, provenance, report, store, studies
from jaxforce.experiments.config import Config
from jaxforce.experiments.results import ExtendedResults, PaperResults, dumps, to_plain
from jaxforce.experiments.runtime import CACHE, CompileCache, Progress

PAPER_JSON, PAPER_MD = "results.json", "results.md"
EXTENDED_JSON, EXTENDED_MD = "extended.json", "extended.md"
OUTPUT_FILES = (*figures.PAPER_FIGURES.values(), PAPER_MD, PAPER_JSON)
EXTENDED_OUTPUT_FILES = (EXTENDED_MD, EXTENDED_JSON, *figures.EXTENDED_FIGURES.values())


CHECKOUT = Path(__file__).resolve().parents[2]  # the folder that holds this jaxforce/


def run_stamp(root: Path = CHECKOUT) -> dict[str, Any]:
    """Returns what results.json records about the run begun now: ``date`` (UTC) and, when this
    jaxforce/ is the source folder of a git checkout, ``provenance.stamp`` (commit, commit_date,
    source, dirty); an installed copy outside a checkout records the date only."""
    stamp: dict[str, Any] = {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    }
    if (root / ".git").exists() and (root / provenance.SOURCE_DIR / "__init__.py").is_file():
        try:
            stamp.update(provenance.stamp(root))
        except provenance.ProvenanceError:
            pass  # no git: the record says when, not which code
    return stamp


def reproduce(
    out: os.PathLike | str = "results",
    config: Config = Config(),
    progress: Progress | None = None,
    cache: CompileCache = CACHE,
    extended: bool = False,
    resume: bool = True,
) -> PaperResults:
    """Runs the reproduction, writes ``OUTPUT_FILES`` into ``out`` and returns its results.

    ``extended`` only marks the command recorded in results.json (``reproduce_extended`` runs the
    studies). The units of work an earlier run of ``config`` finished in ``out`` are reused unless
    ``resume`` is False; ``store.Locked`` when another process writes into ``out``.
    """
    progress = progress or Progress()
    path = Path(out)
    path.mkdir(parents=True, exist_ok=True)
    with store.lock(path):
        stamp = run_stamp()  # the code as it is when the run begins
        units = _units(path, config, resume, progress)
        return _reproduce(path, config, progress, cache, extended, units, stamp)


def _units(path: Path, config: Config, resume: bool, progress: Progress) -> Path:
    store.remove_temporaries(path)  # left by a killed run
    units, why = store.open_units(path, store.fingerprint(to_plain(config)), fresh=not resume)
    if why:
        progress.stage(f"discarded the units of work in {units}/ ({'; '.join(why)})")
    elif store.kept(units):
        progress.stage(f"resuming from {', '.join(store.kept(units))} (finished earlier, in {units}/)")
    return units


def _reproduce(
    path: Path,
    config: Config,
    progress: Progress,
    cache: CompileCache,
    extended: bool,
    units: Path,
    stamp: dict[str, Any],
) -> PaperResults:
    rep = paper.run(config, progress, cache, units)
    progress.stage(f"writing figures and results into {path}/ ...")
    results = paper.summarize(rep, extended)
    history = {"standard": np.asarray(rep.standard.swarm.history_gbest[:, config.k_envs.index(500.0)])}
    if config.variant != "standard":
        history[config.variant] = np.asarray(
            rep.comparison.swarm.history_gbest[:, config.k_envs.index(500.0)]
        )
    figures.save(
        figures.paper_figures(results, rep.fixed, rep.adaptive, history), figures.PAPER_FIGURES, path
    )
    record = {**to_plain(results), **stamp}  # ``results.loads`` reads the results' fields only
    text = json.dumps(record, indent=1, ensure_ascii=False, allow_nan=False) + "\n"
    store.write_atomic(path / PAPER_JSON, text)
    store.write_atomic(path / PAPER_MD, report.paper_markdown(results))
    return results


def reproduce_extended(
    out: os.PathLike | str,
    config: Config,
    paper_results: PaperResults,
    progress: Progress | None = None,
    resume: bool = True,
) -> ExtendedResults:
    """Runs the studies beyond the paper on top of ``paper_results``, writes
    ``EXTENDED_OUTPUT_FILES`` into ``out`` and returns their results (each study one unit of
    work, resumed as in ``reproduce``)."""
    progress = progress or Progress()
    path = Path(out)
    path.mkdir(parents=True, exist_ok=True)
    with store.lock(path):
        units = _units(path, config, resume, progress)
        ext = studies.run(config, paper_results, progress, units)
        figures.save(figures.extended_figures(ext.results, ext.switch_traj), figures.EXTENDED_FIGURES, path)
        store.write_atomic(path / EXTENDED_JSON, dumps(ext.results))
        store.write_atomic(path / EXTENDED_MD, report.extended_markdown(ext.results))
    return ext.results
