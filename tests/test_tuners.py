"""benchmarks/tuners.py and benchmarks/tune_study.py: the ask/tell PSO is jaxforce's PSO, the tiny
mode runs every optimiser through one shared evaluator, and the tables count what they claim."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import tune_study, tuners
from jaxforce import pso


def _sphere(params):
    # a cheap fitness with its minimum inside the box, in log10 space: (1, 10, 100)
    return jnp.sum((jnp.log10(params) - jnp.array([0.0, 1.0, 2.0])) ** 2, axis=-1)


@pytest.mark.parametrize("variant", ["standard", "paper"])
def test_ask_tell_pso_is_jaxforces_pso(variant):
    pop, generations = 5, 4
    opt = tuners.JaxforcePSO(variant, pop, generations)
    keys = jnp.stack([jax.random.key(7)])
    state = opt.init(keys)
    best = []
    for _ in range(generations):
        state, params = opt.ask(state)
        state = opt.tell(state, params, jax.vmap(_sphere)(params))
        best.append(float(state.gbest_fitness[0]))
    ref = pso.minimize(
        _sphere, jax.random.key(7), jnp.asarray(tuners.LOWER), jnp.asarray(tuners.UPPER), pop,
        generations - 1, variant=variant, log_space=variant == "standard",
    )  # fmt: skip
    np.testing.assert_allclose(best, np.asarray(ref.history_gbest), rtol=1e-5)  # f32: fusion order


def test_tiny_benchmark_runs_every_optimiser_through_one_evaluator(tmp_path):
    out = tmp_path / "tuners.json"
    assert tuners.main(["--tiny", "--out", str(out)]) == 0
    rec = json.loads(out.read_text())
    assert out.with_suffix(".png").stat().st_size > 0  # the figure, drawn from the record
    ran = [m for m in tuners.METHODS if tuners.available(m)]
    assert sorted(rec["curves"]) == sorted(ran)
    assert rec["skipped"] == [m for m in tuners.METHODS if m not in ran]  # absent peers: listed, not run
    for m in ran:
        for k in ("500", "5000"):
            curve = np.asarray(rec["curves"][m][k])
            assert curve.shape == (2, 2) and np.all(np.isfinite(curve)) and np.all(curve > 0), (m, k)
            assert np.all(np.diff(curve, axis=1) <= 0)  # best so far never rises
    table = tuners.markdown(rec, {"500": 1.0, "5000": 1.0})
    assert table.count("\n") == 2 + len(ran) * 2 + (len(tuners.METHODS) - len(ran))


def test_tables_count_runs_within_one_percent_of_the_best():
    best = {500.0: 2.0, 5000.0: 10.0}
    study = {
        "configs": {
            "paper-size": {"config": tune_study.CONFIGS["paper-size"], "ise": {"500": [2.0, 2.03, 2.019]}},
            "p40x15": {"config": tune_study.CONFIGS["p40x15"], "ise": {"5000": [10.1, 10.0, 20.0]}},
        }
    }
    rows = {r["name"]: r for r in tune_study.summary(study, best)}
    assert rows["paper-size"]["within"] == {"500": (2, 3)}  # 2.03 is 1.5 % above
    assert rows["p40x15"]["within"] == {"5000": (2, 3)} and rows["p40x15"]["worst_ratio"]["5000"] == 2.0
    bench = {"curves": {"random": {"500": [[3.0, 2.01], [2.5, 2.5]]}}, "methods": ["random", "pycma"]}
    bench.update(seeds=2, generations=2, population=4, duration=2.0)
    c = tuners.curves(bench, {"500": 2.0})["random"]["500"]
    np.testing.assert_allclose(c[0], [1.375, 1.1275])  # median of the ratios per generation
    assert list(c[3]) == [0, 1]
    assert "| pycma | not run |" in tuners.readme_block(bench, {"500": 2.0})


def test_the_study_record_measured_tunes_current_defaults():
    # the README's reliability sentence is about the configuration the record calls "default":
    # it must be what jf.tune does when called without options
    rec = json.loads((tune_study.OUT).read_text())
    config = {"restarts": 1, **tune_study.CONFIGS[rec["default"]]}
    assert config == tune_study.default_config()
    assert rec["configs"][rec["default"]]["config"] == tune_study.CONFIGS[rec["default"]]
