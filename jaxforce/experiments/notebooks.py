"""Runs the notebooks and stores them with their outputs, so that they read with figures where
notebooks are shown without a kernel (GitHub). From the repository root::

    python -m jaxforce.experiments.notebooks            # notebooks/*.ipynb at full size

executes each notebook top to bottom in a fresh ``python3`` kernel of this environment (at the
paper's sizes; ``--quick`` sets ``JAXFORCE_QUICK=1`` for a smoke run and writes nothing unless
``--write``) and writes it back atomically with its outputs. Each code cell records the SHA-256 of
the source its outputs came from (``metadata.jaxforce.source_sha256``), and the notebook the
command and sizes (``metadata.jaxforce``); ``stale_cells`` lists the code cells edited since,
which the tests require to be none. Needs the ``[notebook]`` extra (nbclient, ipykernel).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from jaxforce.experiments.store import write_atomic

NOTEBOOKS = ("paper_reproduction.ipynb", "explore.ipynb")
COMMAND = "python -m jaxforce.experiments.notebooks"
KEY = "jaxforce"  # the metadata key of this module's records


def source_hash(source: str | Sequence[str]) -> str:
    """Returns the SHA-256 of a cell's source (a string or the list of lines nbformat stores)."""
    text = source if isinstance(source, str) else "".join(source)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def stale_cells(notebook: dict[str, Any]) -> list[int]:
    """Returns the indices of the code cells of a notebook (its JSON as a dict) whose outputs were
    not made from their present source: edited since, or never run by this module."""
    return [
        i
        for i, cell in enumerate(notebook["cells"])
        if cell["cell_type"] == "code"
        and cell.get("metadata", {}).get(KEY, {}).get("source_sha256") != source_hash(cell["source"])
    ]


def execute(path: Path, quick: bool = False, timeout: int = 1800) -> tuple[Any, float]:
    """Returns (the executed notebook, seconds): ``path`` run in a fresh kernel from its folder,
    every code cell's source hash recorded."""
    import nbclient
    import nbformat

    nb = nbformat.read(path, as_version=4)
    env = os.environ.copy()
    if quick:
        env["JAXFORCE_QUICK"] = "1"
    else:
        env.pop("JAXFORCE_QUICK", None)
    t0 = time.perf_counter()
    client = nbclient.NotebookClient(
        nb,
        timeout=timeout,
        kernel_name="python3",
        record_timing=False,
        resources={"metadata": {"path": str(path.parent)}},
    )
    client.execute(env=env)  # the kernel's environment
    seconds = time.perf_counter() - t0
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.metadata[KEY] = {"source_sha256": source_hash(cell.source)}
    nb.metadata[KEY] = {"command": COMMAND + (" --quick" if quick else ""), "quick": quick}
    return nb, seconds


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the notebooks and writes them back with their outputs; returns 0."""
    import nbformat

    ap = argparse.ArgumentParser(prog=COMMAND, description=__doc__.split("\n\n")[0])
    ap.add_argument("paths", nargs="*", type=Path, help="notebooks (default: notebooks/*.ipynb)")
    ap.add_argument("--quick", action="store_true", help="JAXFORCE_QUICK=1: reduced sizes")
    ap.add_argument("--write", action="store_true", help="write the notebooks back even with --quick")
    args = ap.parse_args(argv)
    paths = args.paths or [Path("notebooks") / name for name in NOTEBOOKS]
    for path in paths:
        nb, seconds = execute(path, args.quick)
        written = args.write or not args.quick
        if written:
            write_atomic(path, nbformat.writes(nb) + "\n")
        size = f"wrote {path.stat().st_size / 1e3:.0f} kB" if written else "not written (--quick)"
        print(f"{path}: ran in {seconds:.0f} s, {size}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
