"""Shared fixtures. x64 is switched on per test (never at import), as the library leaves it alone.

The test run asks XLA CPU for its classic fusion emitters and for the multi-output fusion that
the ``jaxforce`` command uses (``jaxforce.fusion.MULTI_OUTPUT_FUSION``): together they compile the
closed loop in about a quarter of the time of XLA's defaults (benchmarks/RESULTS.md), and the
suite compiles it dozens of times. It also has XLA emit each program as one LLVM module (the
two pytest workers keep both cores busy, so splitting a module for parallel code generation
only adds the set-up of each part), skip LLVM's expensive passes, and generate code without
LLVM's optimiser (``--xla_backend_optimization_level=0``; XLA's own HLO passes, fusion
included, still run): the suite's programs run briefly, so the time LLVM's optimiser spends
(inlining, vectorising a swarm's loops) costs more than it saves. Unoptimised code makes the
same IEEE operations, but the optimiser may fuse a multiply and an add into one rounding, so
values can differ from an optimised build by rounding: ``test_optimisation.py`` checks,
in a fresh process at XLA's default code generation, that the swarm's closed-loop ISE agrees
(float64 to 1e-11). Nothing needs these options: ``test_grad_default_emitters.py`` checks
differentiation with XLA's default settings in a process of its own, ``test_fusion.py`` that
XLA's default fusion gives the same ISE, and the benchmarks measure the default emitters.
Set before JAX starts, so subprocesses (CLI, notebooks) inherit it.
Compiles dominate the suite's time; the README runs it on two pytest-xdist workers, grouped so
that test files sharing an expensive fixture run on one worker (``XDIST_GROUPS``); the tests
that must compile again in fresh processes form the slow tier (``SLOW_TIER``, run with
``--slow``).
"""

import os

if "xla_cpu_use_fusion_emitters" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + " --xla_cpu_use_fusion_emitters=false"
    ).strip()
if "xla_backend_extra_options" not in os.environ["XLA_FLAGS"]:
    os.environ["XLA_FLAGS"] += " --xla_backend_extra_options=xla_cpu_use_multi_output_fusion"
if "xla_cpu_parallel_codegen_split_count" not in os.environ["XLA_FLAGS"]:
    os.environ["XLA_FLAGS"] += (
        " --xla_cpu_parallel_codegen_split_count=1 --xla_llvm_disable_expensive_passes=true"
    )
if "xla_backend_optimization_level" not in os.environ["XLA_FLAGS"]:
    os.environ["XLA_FLAGS"] += " --xla_backend_optimization_level=0"
# One persistent compilation cache for the run, shared by xdist workers and subprocesses; it
# lives in the checkout's .pytest_cache, so a fresh clone starts empty.
os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR",
    os.path.join(
        os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".pytest_cache", "jax-compilation-cache"
    ),
)

import json  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture
def x64():
    """Runs the test in float64 and restores the previous setting."""
    old = jax.config.read("jax_enable_x64")
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", old)


@pytest.fixture(scope="session")
def rtb_reference():
    """Robotics Toolbox for Python's Puma560 (friction off, d1 = 0) on 20 random states."""
    data = json.loads((Path(__file__).parent / "data" / "puma560_rtb_reference.json").read_text())
    for state in data["states"]:
        for k, v in state.items():
            state[k] = np.asarray(v)
    return data


@pytest.fixture(scope="session")
def quick_reproduction():
    """The reproduction at ``--quick`` size (``Config.quick()``), computed once per test process;
    test_experiments and test_claims share it, and with it their compiled shapes.

    Its programs are traced into the store that ``jaxforce reproduce`` run in a subprocess with
    this environment reads (``experiments.programs``, next to the persistent compilation cache),
    and their executables written to that cache, so the resume tests' subprocesses load them
    instead of tracing and compiling them again (a stored program gives the same results, bit for
    bit: test_resume compares them)."""
    from jaxforce import experiments as E

    store, least = E.CACHE.store, jax.config.jax_persistent_cache_min_compile_time_secs
    E.CACHE.store = Path(os.environ["JAX_COMPILATION_CACHE_DIR"]) / "jaxforce-programs"
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    try:
        return E.run(E.Config.quick())
    finally:
        E.CACHE.store = store
        jax.config.update("jax_persistent_cache_min_compile_time_secs", least)


@pytest.fixture(scope="session")
def quick_outputs(quick_reproduction, tmp_path_factory):
    """The folder that an uninterrupted ``jaxforce reproduce --quick`` writes (its finished units of
    work included), written in this process once per test process (reusing quick_reproduction's
    compiled programs): the resume tests' reference."""
    from jaxforce import experiments as E

    out = tmp_path_factory.mktemp("quick_outputs")
    E.reproduce(out, E.Config.quick())
    return out


@pytest.fixture(scope="session")
def quick_extended_outputs(quick_outputs, quick_reproduction, tmp_path_factory):
    """``quick_outputs`` with the studies of ``reproduce --extended --quick`` added, uninterrupted
    (minutes of compiling: for the slow tier only)."""
    import shutil

    from jaxforce import experiments as E

    out = tmp_path_factory.mktemp("quick_extended_outputs") / "out"
    shutil.copytree(quick_outputs, out)
    E.reproduce_extended(out, E.Config.quick(), E.summarize(quick_reproduction, extended=True))
    return out


# Test files that share a session fixture or compiled programs run on one xdist worker
# (``--dist loadgroup``), so each expensive computation is done once per run, not once per worker.
XDIST_GROUPS = {
    "test_experiments.py": "reproduction",
    "test_claims.py": "reproduction",
    "test_studies.py": "reproduction",
    "test_resume.py": "reproduction",
    "test_tune.py": "tune",
    "test_space.py": "tune",  # the 6 × 3 swarm on T = 0.5 s of test_tune: one worker, one compile
    "test_parallel.py": "tune",
    "test_robust.py": "tune",
    # test_simulate's SHORT horizon (float32 and float64) and the paper's float64 loop: on one
    # worker, one after the other, so that no two workers compile the same program at once
    "test_simulate.py": "short",
    "test_optimisation.py": "short",  # test_simulate's swarm programs, compiled once
    "test_errors.py": "short",
    "test_objectives.py": "short",
    "test_benchmarks.py": "short",
    "test_loop_regression.py": "short",
    "test_notebooks.py": "notebooks",
    "test_explorer.py": "notebooks",  # the notebooks' reduced horizon, compiled once
    "test_surfaces.py": "surfaces",  # its module fixtures' sliding programs, compiled once
    # module fixtures of their own: one worker each, so each fixture runs once per run
    "test_adapt.py": "adapt",
    "test_admittance.py": "admittance",
    "test_arms.py": "arms",
    "test_pareto.py": "pareto",
}


# The slow tier (``--slow``): tests whose claim needs the closed loop compiled again in fresh
# processes -- under XLA's default settings, on several devices or jax.distributed processes, by
# the benchmark scripts' workers, by the command twice, or by a notebook's kernel -- or programs
# that no other test compiles (the studies, the Panda's derivative), each a minute or more of CPU
# on a 2-core machine, nothing shared with the rest of the suite -- and the long second checks of
# what a cheaper default test covers (the Euler-Lagrange identities beside the toolbox's numbers,
# the NumPy reference's 2 s loop beside its 0.4 s comparisons, the RK4 step's closed loop, marked
# in test_loop.py, beside the oscillator test). The README's examples marked
# ``<!-- slow: why -->`` join it (``test_doc_blocks.py``).
SLOW_TIER = {  # file: {test: what it compiles again}
    "test_admittance.py": {
        "test_the_paper_filter_is_the_normal_axis_alone": "the normal-only Admittance's loop",
        "test_a_tune_over_an_eleven_dimensional_space_returns_values_in_bounds_scored_as_resolved": (
            "an eleven-dimensional space's swarm"
        ),
    },
    "test_fusion.py": {"test_multi_output_fusion_gives_the_default_fusions_ise_in_float64": "default fusion"},
    "test_grad_default_emitters.py": {
        "test_grad_matches_central_differences_with_default_settings": "default emitters, reverse mode"
    },
    "test_parallel.py": {
        "test_tune_sweep_over_two_distributed_processes_equals_one_process": "two processes",
        "test_swarm_ise_split_over_devices_and_sliced_equals_it_whole_on_one_device_bit_for_bit": "2 devices",
    },
    "test_notebooks.py": {"test_notebook_runs": "a notebook's kernel"},
    "test_cli.py": {
        "test_tune_json_fills_the_cache_and_a_second_run_loads_it_with_the_same_result_and_progress": (
            "2 runs"
        ),
        "test_tune_a_task_file_over_a_space_file_and_export_the_admittance_yaml": (
            "the command's tune over a space"
        ),
    },
    "test_compile_times.py": {"test_tiny_mode_writes_record": "the benchmark's workers"},
    "test_space.py": {
        "test_sweep_restarts_and_robust_tunes_over_a_space_agree_with_single_tunes": (
            "a space's sweep, restarts and robust programs"
        ),
        "test_a_constrained_tune_of_the_approach_speed_finds_the_dense_grids_best_feasible_slope": (
            "a dense grid and a constrained tune"
        ),
    },
    "test_benchmarks.py": {
        "test_benchmark_tiny_mode_writes_a_valid_record": "the benchmark's workers",
        "test_numpy_reference_matches_ise_on_the_papers_case": (
            "the NumPy reference's 2 s loop in Python (~10 s); the 0.4 s comparisons run by default"
        ),
        "test_batched_numpy_variants_match_the_per_particle_reference": "the NumPy peers' batched loops",
    },
    "test_claims.py": {"test_robust_worst_case_is_below_the_fixed_worst_case": "the robust study's swarms"},
    "test_pso.py": {"test_two_host_devices_split_any_swarm_and_match_one_device_bit_for_bit": "2 devices"},
    "test_tuners.py": {"test_tiny_benchmark_runs_every_optimiser_through_one_evaluator": "the peers"},
    "test_xla_options.py": {"test_worker_measures_the_swarm_evaluation_in_a_fresh_process": "a worker"},
    "test_fusion_helper.py": {
        "test_a_process_without_the_option_gets_the_commands_executable_bit_for_bit": "no option, 2 devices"
    },
    "test_fusion_helper_benchmark.py": {"test_a_worker_reports_its_first_call_rate_and_bits": "a worker"},
    "test_sliding_study.py": {
        "test_the_quick_study_runs_the_physics_end_to_end": "four sliding loops, tuned"
    },
    "test_sliding_benchmark.py": {"test_tiny_mode_writes_a_record_of_every_case": "the benchmark's workers"},
    "test_sliding_cli.py": {
        "test_tune_json_of_a_sliding_task_minimises_the_sliding_objective": "a sliding loop, tuned"
    },
    "test_pareto.py": {
        "test_closed_loop_front_is_non_dominated_and_reproduces": "the closed loop's swarm of swarms (~60 s)"
    },
    "test_pareto_study.py": {"test_tiny_mode_writes_a_record_that_renders": "the study and its reference"},
    "test_tuners_highdim.py": {"test_tiny_mode_writes_a_record_that_renders": "every tuner of the benchmark"},
    "test_surfaces.py": {
        "test_the_sliding_objectives_gradient_matches_central_differences": "the sliding step's JVP, ~15 s"
    },
    "test_arms.py": {"test_gradient_through_the_panda_loop_is_finite": "the Panda's loop derivative"},
    "test_dynamics.py": {
        "test_rnea_equals_euler_lagrange": (
            "the PUMA's Lagrangian derivatives, op by op (~15 s); the toolbox checks its rnea, M, G and C"
        ),
        "test_rnea_of_the_other_arms_equals_euler_lagrange": (
            "two arms' Lagrangian derivatives, op by op (~10 s each); the toolbox checks their rnea"
        ),
    },
    "test_studies.py": {
        "test_reproduce_extended_quick_writes_tables_and_figures": "the studies' 8 loops",
        "test_plant_mismatch_changes_the_plant_only": "three plants' loops in float64",
    },
    "test_resume.py": {
        "test_reproduce_extended_killed_part_way_resumes_to_the_same_bits": "the studies' loops, 3 runs"
    },
}


def pytest_addoption(parser):
    parser.addoption(
        "--slow",
        action="store_true",
        help="also run the slow tier: the tests marked slow, each of which compiles the closed loop "
        "again in fresh processes (other XLA settings, several jax.distributed processes, the "
        "benchmark scripts' workers)",
    )


# The longest groups first (about 2 minutes of CPU each in the default run), so that the two
# workers end on short tests rather than one of them starting a long group last.
FIRST_GROUPS = ("short", "tune", "reproduction")


def pytest_collection_modifyitems(config, items):
    slow = config.getoption("--slow")
    rank = {g: i for i, g in enumerate(FIRST_GROUPS)}
    items.sort(key=lambda item: rank.get(XDIST_GROUPS.get(item.path.name), len(FIRST_GROUPS)))
    for item in items:
        why = SLOW_TIER.get(item.path.name, {}).get(item.originalname)
        group = XDIST_GROUPS.get(item.path.name)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
        if why is not None:
            item.add_marker(pytest.mark.slow)
        marked = item.get_closest_marker("slow")
        if not slow and marked:
            why = why or marked.kwargs.get("reason") or "marked slow"
            item.add_marker(pytest.mark.skip(reason=f"slow tier ({why}): run with --slow"))
