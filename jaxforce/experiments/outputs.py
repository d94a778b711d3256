"""What ``jaxforce reproduce [--extended]`` writes into its output directory."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from jaxforce.experiments import figures, paper, report, studies
from jaxforce.experiments.config import Config
from jaxforce.experiments.results import ExtendedResults, PaperResults, dumps
from jaxforce.experiments.runtime import CACHE, CompileCache, Progress

PAPER_JSON, PAPER_MD = "results.json", "results.md"
EXTENDED_JSON, EXTENDED_MD = "extended.json", "extended.md"
OUTPUT_FILES = (*figures.PAPER_FIGURES.values(), PAPER_MD, PAPER_JSON)
EXTENDED_OUTPUT_FILES = (EXTENDED_MD, EXTENDED_JSON, *figures.EXTENDED_FIGURES.values())


def reproduce(
    out: os.PathLike | str = "results",
    config: Config = Config(),
    progress: Progress | None = None,
    cache: CompileCache = CACHE,
    extended: bool = False,
) -> PaperResults:
    """Runs the reproduction, writes ``OUTPUT_FILES`` into ``out`` and returns its results.

    ``extended`` only marks the command recorded in results.json (``reproduce_extended`` runs the
    studies).
    """
    progress = progress or Progress()
    path = Path(out)
    path.mkdir(parents=True, exist_ok=True)
    rep = paper.run(config, progress, cache)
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
    (path / PAPER_JSON).write_text(dumps(results), encoding="utf-8")
    (path / PAPER_MD).write_text(report.paper_markdown(results), encoding="utf-8")
    return results


def reproduce_extended(
    out: os.PathLike | str, config: Config, paper_results: PaperResults, progress: Progress | None = None
) -> ExtendedResults:
    """Runs the studies beyond the paper on top of ``paper_results``, writes
    ``EXTENDED_OUTPUT_FILES`` into ``out`` and returns their results."""
    path = Path(out)
    path.mkdir(parents=True, exist_ok=True)
    ext = studies.run(config, paper_results, progress)
    figures.save(figures.extended_figures(ext.results, ext.switch_traj), figures.EXTENDED_FIGURES, path)
    (path / EXTENDED_JSON).write_text(dumps(ext.results), encoding="utf-8")
    (path / EXTENDED_MD).write_text(report.extended_markdown(ext.results), encoding="utf-8")
    return ext.results
