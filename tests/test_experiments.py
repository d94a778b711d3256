"""Tests of jaxforce.experiments through one reduced reproduction (``--quick``), shared with
test_claims: every output file is written, results.json is strict JSON that reads back into the
typed results and names the commit and code it ran (so the README quotes its time while that
code is today's), the figures follow the one style (150 dpi, 7 in wide), and a second run reuses
the compilation."""

import dataclasses
import datetime
import io
import json
import math
import shutil
import struct
import subprocess
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxforce import experiments as E
from jaxforce.cli import main
from jaxforce.experiments import figures, provenance, render, report, results, store
from jaxforce.experiments.results import PaperResults

ROOT = Path(__file__).resolve().parent.parent

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def summary(quick_reproduction):
    return E.summarize(quick_reproduction)


@pytest.fixture(scope="module")
def out_dir(quick_reproduction, tmp_path_factory):
    """`jaxforce reproduce --quick --out DIR` — the same shapes, so nothing is compiled again."""
    out = tmp_path_factory.mktemp("results")
    assert main(["reproduce", "--quick", "--quiet", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def results_json(out_dir):
    def no_nan_or_inf(token):
        raise AssertionError(f"results.json contains {token}, not strict JSON")

    return json.loads((out_dir / "results.json").read_text(), parse_constant=no_nan_or_inf)


def png_size_and_dpi(path):
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    width, height = struct.unpack(">II", data[16:24])
    i = data.find(b"pHYs")
    ppm_x = struct.unpack(">I", data[i + 4 : i + 8])[0]
    return width, height, ppm_x * 0.0254


def test_reproduce_writes_every_file(out_dir):
    for name in E.OUTPUT_FILES:
        assert (out_dir / name).stat().st_size > 0, name
    # and the finished units of work, for a resumed run (tests/test_resume.py)
    assert {*E.OUTPUT_FILES, store.UNITS} == {p.name for p in out_dir.iterdir()}


def test_figures_share_one_dpi_and_width(out_dir):
    for name in E.PAPER_FIGURES.values():
        width, height, dpi = png_size_and_dpi(out_dir / name)
        assert dpi == pytest.approx(figures.DPI, abs=0.5), name
        assert width in (figures.WIDTH * figures.DPI, figures.WIDE * figures.DPI), name
        assert height == round((figures.ROW_HEIGHT + figures.TITLE_HEIGHT) * figures.DPI), name


def test_results_json_reads_back_into_the_typed_results(out_dir, results_json):
    text = (out_dir / "results.json").read_text()
    typed = results.loads(PaperResults, text)
    # the file is the typed results and, after them, when the run began and which code it ran
    plain = {k: v for k, v in results_json.items() if k not in STAMP}
    assert isinstance(typed, PaperResults)
    assert results.dumps(typed) == json.dumps(plain, indent=1, ensure_ascii=False) + "\n"
    assert typed.config == E.Config.quick()
    assert [r.k_env for r in typed.rows] == list(E.SWEEP_K_ENVS)
    assert results_json["rows"][0]["fixed"]["metrics"]["ise"] == typed.rows[0].fixed.metrics.ise


def test_non_finite_numbers_are_strings_in_strict_json():
    text = results.dumps((math.inf, -math.inf, 2.5))
    assert json.loads(text) == ["inf", "-inf", 2.5]
    back = results.loads(tuple[float, ...], results.dumps((math.inf, math.nan, 1.0)))
    assert back[0] == math.inf and math.isnan(back[1]) and back[2] == 1.0
    with pytest.raises(TypeError):
        results.dumps(np.float32(1.0))


def test_fixed_gains_are_the_adaptive_gains_at_500(summary):
    r500 = summary.row(500.0)
    assert r500.adaptive.params == r500.fixed.params
    assert all(r.fixed.params == r500.fixed.params for r in summary.rows)
    assert r500.fixed.metrics.ise == r500.adaptive.metrics.ise


def test_adaptive_column_is_restart_0_of_the_standard_pso(summary, quick_reproduction):
    for j, row in enumerate(summary.rows):
        assert row.adaptive.metrics.ise == pytest.approx(
            float(quick_reproduction.standard.fitness[0, j]), rel=1e-5
        )
        assert row.standard.best_ise <= row.adaptive.metrics.ise * (1 + 1e-6)
        assert len(row.standard.ise_per_restart) == E.QUICK["n_seeds"]
        assert 0 <= row.comparison.restarts_within_10pct <= row.comparison.n_restarts


def test_restart_keys_follow_the_seed_convention():
    c = E.Config.quick(n_seeds=3)
    keys = c.restart_keys()
    pso = jax.random.fold_in(jax.random.key(0), E.STREAMS["pso"])
    for i in range(3):
        np.testing.assert_array_equal(
            jax.random.key_data(keys[i]), jax.random.key_data(jax.random.fold_in(pso, i))
        )
    # restart i does not depend on how many restarts run
    np.testing.assert_array_equal(
        jax.random.key_data(E.Config.quick(n_seeds=1).restart_keys()[0]), jax.random.key_data(keys[0])
    )
    streams = {name: jax.random.key_data(c.key(name)).tolist() for name in E.STREAMS}
    assert len({str(v) for v in streams.values()}) == len(E.STREAMS)
    with pytest.raises(ValueError, match="stream"):
        c.key("unknown")


def test_results_json_reports_timing_and_convergence(results_json):
    t = results_json["timings"]
    for name in ("standard", "comparison", "simulate"):
        assert t[name]["run_s"] > 0
        assert t[name]["reused"] is True  # the CLI run reused the fixture's compiled executables
    assert t["standard"]["particle_simulations"] == (
        E.QUICK["n_seeds"] * len(E.SWEEP_K_ENVS) * E.QUICK["n_particles"] * (E.QUICK["iters"] + 1)
    )
    assert [c["variant"] for c in results_json["convergence"]] == ["standard", "paper"]
    for conv in results_json["convergence"]:
        assert len(conv["history_gbest"]) == E.QUICK["iters"] + 1
        assert 0 <= conv["settle_iteration"] <= E.QUICK["iters"]
    assert results_json["command"] == "jaxforce reproduce --particles 4 --iters 2 --seeds 2 --duration 0.5"


def test_results_md_has_the_sweep_table_and_the_claim(out_dir):
    md = (out_dir / "results.md").read_text()
    for heading in (
        "## Stiffness sweep",
        "## What it means for the paper's claim",
        "## PSO convergence",
        "## Timing",
    ):
        assert heading in md
    lines = md.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("| k_env (N/m) |"))
    rows = lines[start + 2 : start + 2 + len(E.SWEEP_K_ENVS) + 1]
    assert [float(line.split("|")[1]) for line in rows[:-1]] == list(E.SWEEP_K_ENVS)
    assert not rows[-1].startswith("|")


def test_markdown_is_the_same_from_the_run_and_from_its_json(out_dir, summary):
    typed = results.loads(PaperResults, (out_dir / "results.json").read_text())
    assert report.sweep_table(typed) == report.sweep_table(summary)
    assert report.claims(typed) == report.claims(summary)


def test_figures_have_titles_units_and_legends(quick_reproduction, summary):
    figs = E.paper_figures(summary, quick_reproduction.fixed, quick_reproduction.adaptive)
    assert set(figs) == set(E.PAPER_FIGURES)
    for name, fig in figs.items():
        for ax in fig.axes:
            assert ax.get_legend() is not None, name
            assert "(" in ax.get_xlabel() and "(" in ax.get_ylabel(), name  # units
        title = fig.axes[0].get_title() if name != "sweep" else fig.get_suptitle()
        assert "(m, b, k) = (" in title, name
        if name != "sweep":
            assert "k_env = " in title and "N/m" in title, name


def test_second_grid_call_reuses_the_compilation(quick_reproduction):
    c = E.Config.quick()
    _, timing = E.tune_grid(
        c.task().replace(k_env=700.0), c.k_envs, c.restart_keys(), c.n_particles, c.iters, "standard"
    )
    assert timing.reused and timing.compile_s == 0.0


def test_pso_callback_reaches_the_running_progress():
    seen = []

    class Recorder(E.Progress):
        def update(self, iteration):
            seen.append(iteration)

    cache = E.CompileCache()
    cache.pso_callback(np.int32(3), 1.0, 2.0)  # nothing running: ignored
    out, timing = cache.run(("probe",), lambda x: x + 1, (np.float32(1.0),), Recorder(), "probe")
    assert out == 2.0 and not timing.reused and len(cache) == 1
    cache._active.append(Recorder())
    cache.pso_callback(np.int32(4), 1.0, 2.0)
    assert seen == [4]
    assert cache.pso_callback == cache.pso_callback  # hashable and stable: a static jit argument


def test_settle_iteration_and_last_improvement():
    h = [10.0, 5.0, 3.0, 3.0, 2.999, 2.999]
    assert E.settle_iteration(h) == 2  # within 1 % of 2.999 from iteration 2
    assert E.last_improvement(h) == 4
    assert E.settle_iteration([math.inf, math.inf]) is None
    assert E.last_improvement([1.0, 1.0]) == 0


@pytest.mark.parametrize(
    "change, name",
    [
        (dict(n_particles=0), "n_particles"),
        (dict(iters=0), "iters"),
        (dict(n_seeds=0), "n_seeds"),
        (dict(variant="fast"), "variant"),
        (dict(duration=float("nan")), "duration"),
        (dict(k_envs=(500.0, 2000.0)), "k_envs"),
        (dict(k_envs=(500.0, 1000.0, 2000.0, -1.0)), "k_envs"),
        (dict(noise_std=-1.0), "noise_std"),
    ],
)
def test_config_rejects_bad_values_naming_the_field(change, name):
    with pytest.raises(ValueError, match=f"Config.{name}"):
        E.Config(**change)


def test_config_is_one_record_of_both_runs():
    c = E.Config.quick()
    assert c.switch_time == c.duration / 2
    assert dataclasses.replace(c, seed=1).command() == (
        "jaxforce reproduce --seed 1 --particles 4 --iters 2 --seeds 2 --duration 0.5"
    )
    assert E.Config().command(extended=True) == "jaxforce reproduce --extended"


def test_progress_prints_compiling_and_a_line_per_quarter():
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


STAMP = ("date", "commit", "commit_date", "source", "dirty")


def _git(*args):
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, check=True).stdout


def test_results_json_names_the_commit_and_code_it_ran_and_the_readme_quotes_its_time(out_dir, results_json):
    assert set(STAMP) <= set(results_json) and list(results_json)[-len(STAMP) :] == list(STAMP)
    assert results_json["commit"] == _git("rev-parse", "HEAD").strip()
    assert results_json["source"] == provenance.source_tree(ROOT)  # the tree of jaxforce/ as it ran
    began = datetime.datetime.fromisoformat(results_json["date"])
    assert began.tzinfo is not None and abs(datetime.datetime.now(datetime.timezone.utc) - began).days == 0
    text = (ROOT / "README.md").read_text(encoding="utf-8")

    def timing_block(rendered):
        lines = rendered.splitlines()
        return lines[lines.index("<!-- results:reproduce-timing -->") + 1]

    current = out_dir.parent / (out_dir.name + "-with-studies")  # the README renders the studies too
    shutil.copytree(out_dir, current)
    shutil.copy(ROOT / "docs" / "results" / "extended.json", current)
    quoted = timing_block(render.render_readme(text, current, checkout=ROOT))
    total = results_json["timings"]["total_s"]
    assert quoted.startswith(f"It takes {total:.0f} s for the run shown here")
    made = results_json["date"][:16].replace("T", " ")
    assert quoted.endswith(f"; run made {made}, commit {results_json['commit'][:7]}.")
    older = out_dir.parent / (out_dir.name + "-older")
    shutil.copytree(current, older)
    (older / "results.json").write_text(json.dumps({**results_json, "source": "0" * 40}))
    note = timing_block(render.render_readme(text, older, checkout=ROOT))
    assert note.startswith("Absolute times left out: `jaxforce/` has changed since this record was made")
