"""Which code a record measured: the git commit, and the tree of ``jaxforce/`` it ran.

A time in the docs is true of the code that was measured, and of no later code. ``stamp(root)``
returns what a new record stores: ``commit`` (HEAD of the checkout when it was made) and its
``commit_date``, ``source`` (the git tree id of ``jaxforce/`` as it ran, uncommitted changes
included, so a record made just before its code is committed still names that code) and
``dirty`` (``jaxforce/`` differed from HEAD). ``is_current(record, root)`` says whether
``jaxforce/`` is still that tree. The renderers quote a record's absolute times only while it is
current (ratios within one record, counts and flops always), so after any change of the code,
rendering the docs again drops the times it made stale: no benchmark has to be rerun for the
docs to be true, and rerunning one brings its times back.

Both need git and the repository's checkout (CI's clone has them); without them they raise
``ProvenanceError`` rather than guess.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

SOURCE_DIR = "jaxforce"  # the code whose changes make a timing stale (docs and tests do not)


class ProvenanceError(RuntimeError):
    """git, or the checkout's history that a record's provenance needs, is not available."""


def _git(root: Path, *args: str, env: dict[str, str] | None = None) -> str:
    try:
        proc = subprocess.run(
            ["git", "-C", str(root), *args], capture_output=True, text=True, env=env, check=False
        )
    except FileNotFoundError as e:
        raise ProvenanceError("git is not installed: a record's provenance needs it") from e
    if proc.returncode != 0:
        raise ProvenanceError(
            f"git {' '.join(args)} failed in {root} ({proc.stderr.strip() or proc.returncode}): a "
            "record's provenance needs the repository's git checkout"
        )
    return proc.stdout.strip()


def _top(root: Path) -> Path:
    return Path(_git(Path(root), "rev-parse", "--show-toplevel"))


def source_tree(root: Path) -> str:
    """Returns the git tree id of ``jaxforce/`` in the checkout that holds ``root``, as it is in
    the working tree: tracked and untracked files that git does not ignore, committed or not (a
    scratch index, so the checkout's own index is left alone)."""
    root = _top(root)
    with tempfile.TemporaryDirectory(prefix="jaxforce-provenance-") as tmp:
        index = Path(tmp) / "index"
        own = Path(_git(root, "rev-parse", "--path-format=absolute", "--git-path", "index"))
        if own.is_file():
            shutil.copyfile(own, index)  # its file stats spare git rehashing unchanged files
        env = {**os.environ, "GIT_INDEX_FILE": str(index)}
        _git(root, "add", "--all", "--", SOURCE_DIR, env=env)
        return _git(root, "write-tree", f"--prefix={SOURCE_DIR}/", env=env)


def stamp(root: Path) -> dict[str, Any]:
    """Returns the provenance fields of a record made now from the checkout that holds ``root``."""
    root = _top(root)
    commit = _git(root, "rev-parse", "HEAD")
    source = source_tree(root)
    return {
        "commit": commit,
        "commit_date": _git(root, "show", "-s", "--format=%cI", commit),
        "source": source,
        "dirty": source != _git(root, "rev-parse", f"{commit}:{SOURCE_DIR}"),
    }


def is_current(record: dict, root: Path) -> bool:
    """Returns whether ``jaxforce/`` at ``root`` is the code ``record`` measured (False for a
    record that does not say). Raises ProvenanceError when git cannot tell."""
    return bool(record.get("source")) and record["source"] == source_tree(root)


def describe(record: dict) -> str:
    """Returns "made DATE, commit ABCDEF1" (the commit's first 7 hex digits; "with uncommitted
    changes of jaxforce/" when it was dirty; "commit not recorded" for a record made before
    records named their commit)."""
    date = f"made {str(record['date'])[:16].replace('T', ' ')}" if record.get("date") else "date not recorded"
    if not record.get("commit"):
        return f"{date}, commit not recorded"
    dirty = " with uncommitted changes of jaxforce/" if record.get("dirty") else ""
    return f"{date}, commit {record['commit'][:7]}{dirty}"


def stale_note(record: dict, command: str) -> str:
    """Returns the sentence a rendered block carries in place of a stale record's absolute times."""
    if record.get("source"):
        why = f"`jaxforce/` has changed since this record was made ({describe(record)})"
    else:
        why = f"the record names no commit ({describe(record)}), so the code it measured is unknown"
    return f"Absolute times left out: {why}; `{command}` measures them again."
