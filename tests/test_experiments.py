"""Tests of jaxforce.experiments through one reduced reproduction (``--quick``), shared by the module:
every output file is written, results.json is strict JSON with every k_env row, the figures are
150 dpi PNGs with titles stating k_env and (m, b, k), and a second run reuses the compilation."""

import json
import math
import struct

import numpy as np
import pytest

from jaxforce import experiments as E
from jaxforce.cli import main

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def reproduction():
    """The reduced reproduction's data (compiles the two PSO grids and the evaluation once)."""
    return E.run(E.Config.quick())


@pytest.fixture(scope="module")
def out_dir(reproduction, tmp_path_factory):
    """`jaxforce reproduce --quick --out DIR` — the same shapes, so nothing is compiled again."""
    out = tmp_path_factory.mktemp("results")
    assert main(["reproduce", "--quick", "--quiet", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def results(out_dir):
    def no_nan_or_inf(token):
        raise AssertionError(f"results.json contains {token}, not strict JSON")
    return json.loads((out_dir / "results.json").read_text(), parse_constant=no_nan_or_inf)


def png_size_and_dpi(path):
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    width, height = struct.unpack(">II", data[16:24])
    i = data.find(b"pHYs")
    ppm_x = struct.unpack(">I", data[i + 4:i + 8])[0]
    return width, height, ppm_x * 0.0254


def test_reproduce_writes_every_file(out_dir):
    for name in E.OUTPUT_FILES:
        assert (out_dir / name).stat().st_size > 0, name
    assert set(E.OUTPUT_FILES) == {p.name for p in out_dir.iterdir()}


def test_figures_are_150_dpi_pngs(out_dir):
    for name in E.FIGURES.values():
        width, height, dpi = png_size_and_dpi(out_dir / name)
        assert width > 500 and height > 300, name
        assert dpi == pytest.approx(E.DPI, abs=0.5), name
    assert png_size_and_dpi(out_dir / "fig4_force_k500.png")[:2] == (7 * E.DPI, round(4.2 * E.DPI))


def test_results_json_has_every_k_env_row(results):
    assert [r["k_env"] for r in results["rows"]] == list(E.SWEEP_K_ENVS)
    for row in results["rows"]:
        for col in ("fixed", "adaptive"):
            assert len(row[col]["params"]) == 3
            for key in ("ise", "overshoot_pct", "settling_time", "steady_state_error"):
                assert key in row[col]
        assert set(row["variants"]) == {"standard", "paper"}
        for stats in row["variants"].values():
            assert len(stats["ise_per_seed"]) == E.QUICK["n_seeds"]
            assert 0 <= stats["seeds_within_10pct"] <= stats["n_seeds"]


def test_fixed_gains_are_the_adaptive_gains_at_500(results):
    rows = {r["k_env"]: r for r in results["rows"]}
    fixed = rows[500.0]["fixed"]["params"]
    assert rows[500.0]["adaptive"]["params"] == fixed
    assert all(r["fixed"]["params"] == fixed for r in results["rows"])
    assert rows[500.0]["fixed"]["ise"] == rows[500.0]["adaptive"]["ise"]


def test_adaptive_column_is_the_first_standard_seed(results, reproduction):
    for j, row in enumerate(results["rows"]):
        assert row["adaptive"]["ise"] == pytest.approx(float(reproduction.standard.fitness[0, j]), rel=1e-5)
        assert row["variants"]["standard"]["best_ise"] <= row["adaptive"]["ise"] * (1 + 1e-6)


def test_results_json_reports_timing_and_convergence(results):
    t = results["timing"]
    for name in ("standard", "paper", "simulate"):
        assert t[name]["run_s"] > 0
        assert t[name]["reused"] is True  # the CLI run reused the fixture's compiled executables
    assert t["standard"]["particle_simulations"] == (
        E.QUICK["n_seeds"] * len(E.SWEEP_K_ENVS) * E.QUICK["n_particles"] * (E.QUICK["iters"] + 1))
    assert t["standard"]["particles_per_s"] > 0
    for v in ("standard", "paper"):
        fig3 = results["fig3"][v]
        assert len(fig3["history_gbest"]) == E.QUICK["iters"] + 1
        assert 0 <= fig3["settle_iteration"] <= E.QUICK["iters"]
    assert results["paper_settle_iteration"] == 5
    assert results["command"] == "jaxforce reproduce --particles 4 --iters 2 --seeds 2 --duration 0.5"


def test_results_md_has_the_sweep_table_and_the_claim(out_dir):
    md = (out_dir / "results.md").read_text()
    for heading in ("## Stiffness sweep", "## What it means for the paper's claim",
                    "## PSO convergence", "## Timing"):
        assert heading in md
    lines = md.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("| k_env (N/m) |"))
    rows = lines[start + 2:start + 2 + len(E.SWEEP_K_ENVS) + 1]
    assert [float(line.split("|")[1]) for line in rows[:-1]] == list(E.SWEEP_K_ENVS)
    assert not rows[-1].startswith("|")


def test_figures_have_titles_units_and_legends(reproduction):
    figs = E.figures(reproduction)
    assert set(figs) == set(E.FIGURES)
    for name, fig in figs.items():
        for ax in fig.axes:
            assert ax.get_legend() is not None, name
            assert "(" in ax.get_xlabel() and "(" in ax.get_ylabel(), name  # units
        title = fig.axes[0].get_title() if name != "sweep" else fig._suptitle.get_text()
        assert "(m, b, k) = (" in title, name
        if name != "sweep":
            assert "k_env = " in title and "N/m" in title, name


def test_second_grid_call_reuses_the_compilation(reproduction):
    c = E.Config.quick()
    _, timing = E.tune_grid(c.task().replace(k_env=700.0), c.k_envs, E.keys_for(5, c.n_seeds),
                            c.n_particles, c.iters, "standard")
    assert timing.reused and timing.compile_s == 0.0


def test_pso_callback_reaches_the_running_progress():
    seen = []

    class Recorder(E.Progress):
        def update(self, iteration):
            seen.append(iteration)

    E._pso_callback(np.int32(3), 1.0, 2.0)  # nothing running: ignored
    E._ACTIVE.append(Recorder())
    try:
        E._pso_callback(np.int32(4), 1.0, 2.0)
    finally:
        E._ACTIVE.pop()
    assert seen == [4]


def test_settle_iteration_and_last_improvement():
    h = [10.0, 5.0, 3.0, 3.0, 2.999, 2.999]
    assert E.settle_iteration(h) == 2  # within 1 % of 2.999 from iteration 2
    assert E.last_improvement(h) == 4
    assert E.settle_iteration([math.inf, math.inf]) is None
    assert E.last_improvement([1.0, 1.0]) == 0


@pytest.mark.parametrize("change, name", [
    (dict(n_particles=0), "n_particles"), (dict(iters=0), "iters"), (dict(n_seeds=0), "n_seeds"),
    (dict(variant="fast"), "variant"), (dict(duration=float("nan")), "duration"),
    (dict(k_envs=(500.0, 2000.0)), "k_envs"), (dict(k_envs=(500.0, 1000.0, -1.0)), "k_envs"),
])
def test_config_rejects_bad_values_naming_the_field(change, name):
    with pytest.raises(ValueError, match=f"Config.{name}"):
        E.Config(**change)


def test_progress_prints_compiling_and_a_line_per_quarter():
    import io

    stream = io.StringIO()
    p = E.StderrProgress(stream)
    p.stage("compiling x ...")
    p.start("x", 8)
    for i in range(8):
        p.update(i)
    p.finish()
    lines = stream.getvalue().splitlines()
    assert lines[0] == "compiling x ..."
    assert sum("swarm evaluations" in line for line in lines) == 5  # 0 %, 25 %, 50 %, 75 %, 100 %
    assert lines[-1].startswith("  done in")
    assert np.isfinite(float(lines[-1].split()[2]))
