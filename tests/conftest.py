"""Shared fixtures. x64 is switched on per test (never at import), as the library leaves it alone."""

import json
from pathlib import Path

import jax
import numpy as np
import pytest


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
