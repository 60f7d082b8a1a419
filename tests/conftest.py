"""Shared fixtures: small virtual-rig captures rendered once per session."""

from __future__ import annotations

import numpy as np
import pytest

from globallocal.config import SimulateConfig
from globallocal.simulate import simulate_capture


@pytest.fixture(scope="session")
def clean_zigzag():
    """(capture, workpiece) of the zig-zag workpiece, test profile, clean noise."""
    return simulate_capture(SimulateConfig(workpiece="zigzag", profile="test", noise="clean", seed=1))


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(12345)
