"""The notebooks are stored with the outputs of their present code (``python -m
jaxforce.experiments.notebooks`` at full size), and run top to bottom (reduced sizes,
JAXFORCE_QUICK=1)."""

import json
from pathlib import Path

import pytest

from jaxforce.experiments import notebooks

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))


def test_both_notebooks_exist():
    assert {p.name for p in NOTEBOOKS} == set(notebooks.NOTEBOOKS)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_stored_outputs_come_from_the_present_code_at_full_size(path):
    nb = json.loads(path.read_text(encoding="utf-8"))
    assert notebooks.stale_cells(nb) == [], "a code cell changed after its outputs were made: rerun " + (
        notebooks.COMMAND
    )
    assert nb["metadata"]["jaxforce"] == {"command": notebooks.COMMAND, "quick": False}
    code = [c for c in nb["cells"] if c["cell_type"] == "code"]
    assert all(isinstance(c["execution_count"], int) for c in code)
    outputs = [o for c in code for o in c["outputs"]]
    assert not [o for o in outputs if o["output_type"] == "error"]
    images = [o["data"]["image/png"] for o in outputs if "image/png" in o.get("data", {})]
    assert images, "no figure was stored"
    # modest PNGs (80 dpi): the largest, the sweep's six panels, is 108 kB of base64 text; the
    # notebooks are 291 and 362 kB
    assert max(len(i) for i in images) < 150_000 and path.stat().st_size < 600_000


def test_an_edited_code_cell_is_stale():
    nb = json.loads(NOTEBOOKS[0].read_text(encoding="utf-8"))
    i = next(i for i, c in enumerate(nb["cells"]) if c["cell_type"] == "code")
    nb["cells"][i]["source"] = ["x = 1\n"] + list(nb["cells"][i]["source"])
    assert notebooks.stale_cells(nb) == [i]
    del nb["cells"][i]["metadata"]["jaxforce"]
    nb["cells"][i]["source"] = nb["cells"][i]["source"][1:]
    assert notebooks.stale_cells(nb) == [i]  # never run by the command


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path):
    pytest.importorskip("nbclient")
    # The kernel inherits the environment: conftest's persistent compilation cache (the CLI tests
    # compile the same reduced shapes); JAXFORCE_QUICK=1 is the reduced-size switch.
    nb, _ = notebooks.execute(path, quick=True, timeout=300)
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    assert any("image/png" in o.get("data", {}) for o in outputs), "no figure was displayed"
    assert notebooks.stale_cells(json.loads(json.dumps(nb))) == []
