"""XLA CPU's options that jaxforce's programs are measured and run with (read from ``XLA_FLAGS``).

XLA reads ``XLA_FLAGS`` once, when its backend starts: set it before the first computation of
the process (the ``jaxforce`` command does, ``--xla-fusion``; a benchmark sets it for its fresh
worker processes). Nothing here changes a running process.
"""

from __future__ import annotations

# XLA CPU option that compiles every value once: its fusion then never copies a producer into
# each of its users (which made the scalar physics recompute whole recursions, one copy per
# output), and it merges loops over the same inputs into multi-output ones: the closed loop runs
# in fewer flops and compiles faster (docs/parallel.md, benchmarks/RESULTS.md).
MULTI_OUTPUT_FUSION = "--xla_backend_extra_options=xla_cpu_use_multi_output_fusion"
XLA_FUSIONS = ("multi-output", "default")


def xla_flags_with_fusion(flags: str, fusion: str | None) -> str:
    """Returns XLA_FLAGS ``flags`` with the ``fusion`` choice: ``"multi-output"`` adds
    ``MULTI_OUTPUT_FUSION`` (and replaces any other --xla_backend_extra_options), ``"default"``
    removes every --xla_backend_extra_options, None adds it unless ``flags`` already has one.
    Raises ValueError for any other ``fusion``."""
    if fusion is not None and fusion not in XLA_FUSIONS:
        raise ValueError(f"fusion must be one of {XLA_FUSIONS} or None, got {fusion!r}")
    if fusion is None:
        if "xla_backend_extra_options" in flags:
            return flags
        fusion = "multi-output"
    kept = [f for f in flags.split() if not f.startswith("--xla_backend_extra_options")]
    if fusion == "multi-output":
        kept.append(MULTI_OUTPUT_FUSION)
    return " ".join(kept)
