"""The paper's experiments and the studies beyond it: configuration, runs, typed results,
markdown reports and figures. ``jaxforce reproduce [--extended]`` is ``reproduce`` (and
``reproduce_extended``) of this package.

- ``config``: ``Config`` (sizes, stiffnesses) and the seed convention shared by everything;
- ``runtime``: progress display, timing, the ``CompileCache`` of compiled calls;
- ``results``: the typed results (NamedTuples) and their JSON form;
- ``paper``: the reproduction (Fig. 3–8, the stiffness sweep); ``studies``: beyond the paper;
- ``figures`` and ``report``: one figure style, the markdown; ``outputs``: what is written;
- ``render``: the README's results blocks from the JSON files;
- ``store``: the finished units of work of a run, its lock and atomic files (resuming);
- ``explorer``: the notebooks' live explorer; ``notebooks``: runs the notebooks, keeps outputs.
"""

from jaxforce.experiments.config import (
    FIXED_K_ENV,
    PAPER_SETTLE_ITERATION,
    QUICK,
    RETUNED_K_ENV,
    STREAMS,
    SWEEP_K_ENVS,
    Config,
)
from jaxforce.experiments.figures import (
    DPI,
    EXTENDED_FIGURES,
    PAPER_FIGURES,
    force_figure,
    paper_figures,
    params_label,
    position_figure,
    response_figure,
)
from jaxforce.experiments.outputs import EXTENDED_OUTPUT_FILES, OUTPUT_FILES, reproduce, reproduce_extended
from jaxforce.experiments.paper import (
    PaperRun,
    evaluate,
    last_improvement,
    run,
    settle_iteration,
    summarize,
    tune_grid,
    tune_timed,
)
from jaxforce.experiments.report import METRIC_UNITS, sweep_table
from jaxforce.experiments.results import ExtendedResults, PaperResults, Timing
from jaxforce.experiments.runtime import CACHE, CompileCache, Progress, StderrProgress

__all__ = [
    "CACHE",
    "DPI",
    "EXTENDED_FIGURES",
    "EXTENDED_OUTPUT_FILES",
    "FIXED_K_ENV",
    "METRIC_UNITS",
    "OUTPUT_FILES",
    "PAPER_FIGURES",
    "PAPER_SETTLE_ITERATION",
    "QUICK",
    "RETUNED_K_ENV",
    "STREAMS",
    "SWEEP_K_ENVS",
    "CompileCache",
    "Config",
    "ExtendedResults",
    "PaperResults",
    "PaperRun",
    "Progress",
    "StderrProgress",
    "Timing",
    "evaluate",
    "force_figure",
    "last_improvement",
    "paper_figures",
    "params_label",
    "position_figure",
    "reproduce",
    "reproduce_extended",
    "response_figure",
    "run",
    "settle_iteration",
    "summarize",
    "sweep_table",
    "tune_grid",
    "tune_timed",
]
