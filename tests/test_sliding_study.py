"""The sliding study (jaxforce.experiments.sliding): it resumes case by case, its geometry is what
its docstring says (hand-derived points), and the committed record (docs/results/sliding.json)
is what the README's table shows and obeys the series-spring force while sliding."""

import json
import math
import re
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxforce.experiments import sliding, store

ROOT = Path(__file__).resolve().parents[1]
RECORD = ROOT / "docs" / "results" / sliding.JSON_NAME


def _fake_case(computed, interrupt_at=None):
    """A stand-in for ``sliding.case`` (the plumbing, not the physics): numbers that name its key."""

    def compute(name, key, duration, n_particles, iters, paper):
        if name == interrupt_at and interrupt_at not in computed:
            computed.append(interrupt_at)
            raise KeyboardInterrupt
        computed.append(name)
        n = 6
        phase = [0, 1, 2, 2, 2, 3]
        ref = [[0.6, -0.15 + 0.01 * i, 0.0] for i in range(n)]
        sets = {}
        for j, label in enumerate(("paper", "retuned")):
            metrics = {m: float(jax.random.key_data(key)[-1] % 97) / (j + 1) for m in sliding.SLIDE_METRICS}
            metrics.update(objective=1.0, ise=2.0, failed=False, slide_mean_force=30.0)
            sets[label] = dict(
                params=[0.1, 13.0, 0.1 + j], metrics=metrics, f_series_spring=30.0, f=[30.0] * n,
                f_t=[9.0] * n, phase=phase, tool=ref, ref=ref,
            )  # fmt: skip
        geometry = sliding.geometry(name)
        return dict(
            description=sliding.DESCRIPTIONS[name], geometry=geometry, mu=0.3, v_slip=0.005, k_env=500.0,
            f_desired=30.0, tune={"fitness": 1.0, "history_gbest": [2.0, 1.0]},
            t=[0.01 * i for i in range(n)], sets=sets,
        )  # fmt: skip

    return compute


def test_the_study_resumes_per_case_and_gives_the_uninterrupted_record(tmp_path, capsys, monkeypatch):
    computed: list[str] = []
    argv = ["--out", str(tmp_path / "a"), "--quick"]
    assert sliding.main(argv, compute=_fake_case(computed, interrupt_at="sphere")) == 130
    err = capsys.readouterr().err
    assert (
        "kept case-plane, case-plane_friction, case-plane_up, case-cylinder in" in err
        and err.count("\n") == 1
    )
    assert not (tmp_path / "a" / sliding.JSON_NAME).exists()
    assert sliding.main(argv, compute=_fake_case(computed)) == 0
    assert computed == [*sliding.CASES[:4], "sphere", "sphere", "bowl"]  # the first four loaded
    resumed = json.loads((tmp_path / "a" / sliding.JSON_NAME).read_text())
    for name in (sliding.FORCE_FIGURE, sliding.PATH_FIGURE):
        assert (tmp_path / "a" / name).read_bytes()[:4] == b"\x89PNG"
    for name in ("force_figure", "path_figure"):  # drawn once is enough
        monkeypatch.setattr(sliding, name, lambda record: __import__("matplotlib.figure").figure.Figure())
    assert sliding.main(["--out", str(tmp_path / "b"), "--quick"], compute=_fake_case([])) == 0
    whole = json.loads((tmp_path / "b" / sliding.JSON_NAME).read_text())
    assert resumed.pop("date") <= whole.pop("date")  # the time the record was made, and nothing else
    assert resumed == whole and list(whole["cases"]) == list(sliding.CASES)
    assert whole["commit"] and "source" in whole  # which code made it (provenance.stamp)
    assert whole["command"] == "python -m jaxforce.experiments.sliding --quick"
    assert not list((tmp_path / "a").glob(store.TMP_PREFIX + "*"))
    # another size is another configuration: its units are not mixed in
    assert sliding.main(["--out", str(tmp_path / "a")], compute=_fake_case(computed)) == 0
    assert "discarded the finished cases" in capsys.readouterr().err
    assert computed[-len(sliding.CASES) :] == list(sliding.CASES)


def _rotate(v, axis, angle):
    v, a = np.asarray(v, float), np.asarray(axis, float)
    return v * math.cos(angle) + np.cross(a, v) * math.sin(angle) + a * (a @ v) * (1 - math.cos(angle))


@pytest.mark.parametrize("name", sliding.CASES)
def test_every_part_touches_the_papers_wall_point_and_the_path_is_path_length_long(name):
    g = sliding.geometry(name)
    contact = np.asarray(sliding.CONTACT)
    if g["surface"] == "plane":
        end = np.asarray(g["end"])
        assert end[0] == contact[0] and np.linalg.norm(end - contact) == pytest.approx(sliding.PATH_LENGTH)
        assert (end - contact)[2 if name == "plane_up" else 1] == pytest.approx(sliding.PATH_LENGTH)
        return
    c = np.asarray(g["center"])
    radial = contact - c
    if g["surface"] == "cylinder":
        radial = radial - (radial @ np.asarray(g["axis"])) * np.asarray(g["axis"])
    assert np.linalg.norm(radial) == pytest.approx(g["radius"], abs=1e-12)  # the contact is on it
    # convex parts bulge towards the tool (centre beyond the contact), the bowl curves round it
    assert bool(c[0] > contact[0]) == (not g["inside"])
    end = c + _rotate(contact - c, g["arc_axis"], g["angle"])
    assert np.linalg.norm(end - c) == pytest.approx(g["radius"], abs=1e-12)
    assert g["angle"] * g["radius"] == pytest.approx(sliding.PATH_LENGTH)
    moves = end - contact
    assert (moves[2] > 0) if name == "cylinder" else (moves[1] > 0 and abs(moves[2]) < 1e-12)


def _table_rows(text):
    return [ln for ln in text.splitlines() if ln.startswith("| ") and "---" not in ln][1:]


def test_the_readme_table_quotes_the_committed_record():
    record = json.loads(RECORD.read_text())
    readme = (ROOT / "README.md").read_text()
    block = re.search(r"<!-- sliding:table -->\n(.*?)<!-- /sliding:table -->", readme, re.S).group(1)
    rows = _table_rows(block)
    assert len(rows) == 2 * len(sliding.CASES) == 2 * len(record["cases"])
    for i, (name, c) in enumerate(record["cases"].items()):
        for j, label in enumerate(("paper", "retuned")):
            cells = [x.strip() for x in rows[2 * i + j].strip("|").split("|")]
            m = c["sets"][label]["metrics"]
            assert cells[1] == label
            assert float(cells[3]) == pytest.approx(m["objective"], rel=5e-4), name
            rms, peak = (float(x) for x in cells[4].split(" / "))
            assert rms == pytest.approx(m["slide_rms_force_error"], rel=5e-3), name
            assert peak == pytest.approx(m["slide_max_force_error"], rel=5e-3), name
            assert float(cells[5]) == pytest.approx(m["slide_time_out_of_contact"], rel=5e-3, abs=1e-9)
            assert float(cells[7]) == pytest.approx(m["slide_rms_path_error"] * 1e3, rel=5e-3, abs=1e-9)
        before = c["sets"]["paper"]["metrics"]["slide_rms_force_error"]
        after = c["sets"]["retuned"]["metrics"]["slide_rms_force_error"]
        gain = [x.strip() for x in rows[2 * i + 1].strip("|").split("|")][-1]
        assert float(gain.lstrip("×")) == pytest.approx(before / after, rel=0.05)


def test_the_committed_record_obeys_the_series_spring_force_and_its_own_bounds():
    record = json.loads(RECORD.read_text())
    assert list(record["cases"]) == list(sliding.CASES)
    assert record["n_particles"] == sliding.N_PARTICLES and record["iters"] == sliding.ITERS
    assert record["paper_params"] == sliding.paper_params()
    for name, c in record["cases"].items():
        for label, s in c["sets"].items():
            m = s["metrics"]
            k = s["params"][2]
            assert s["f_series_spring"] == pytest.approx(500.0 * 30.0 / (500.0 + k), rel=1e-12)
            assert not m["failed"], (name, label)
            assert 0.0 <= m["slide_rms_force_error"] <= m["slide_max_force_error"], (name, label)
            phase = np.asarray(s["phase"])
            slide_s = np.count_nonzero(phase == 2) * (c["t"][1] - c["t"][0])
            assert 0.0 < slide_s and m["slide_time_out_of_contact"] <= slide_s + 0.01, (name, label)
        # the PSO's objective of its winner is what the record scored the re-tuned gains at
        assert c["tune"]["fitness"] == pytest.approx(c["sets"]["retuned"]["metrics"]["objective"], rel=1e-3)
    # frictionless sliding on the plane at constant speed: the static force of the series springs
    plane = record["cases"]["plane"]["sets"]["paper"]
    assert plane["metrics"]["slide_mean_force"] == pytest.approx(plane["f_series_spring"], rel=0.01)


def test_the_quick_study_runs_the_physics_end_to_end(tmp_path, capsys):
    """Slow tier: every case compiled and tuned at --quick size (minutes on two cores)."""
    assert sliding.main(["--out", str(tmp_path), "--quick"]) == 0
    record = json.loads((tmp_path / sliding.JSON_NAME).read_text())
    assert record["command"] == "python -m jaxforce.experiments.sliding --quick"
    for name, c in record["cases"].items():
        tuned, paper = c["sets"]["retuned"], c["sets"]["paper"]
        assert tuned["metrics"]["objective"] == pytest.approx(c["tune"]["fitness"], rel=1e-3), name
        assert any(p == 2 for p in paper["phase"]), name  # the horizon reaches the sliding phase
        k = paper["params"][2]
        assert paper["f_series_spring"] == pytest.approx(500.0 * 30.0 / (500.0 + k))
    assert sliding.readme_block(record) in capsys.readouterr().out
