"""Shared fixtures: the repository's example rigs."""

from __future__ import annotations

from pathlib import Path

import pytest

from ballcal.schemas import Rig, load_rig

REPO = Path(__file__).resolve().parent.parent
RIGS = REPO / "rigs"


@pytest.fixture
def lab_rig() -> Rig:
    """The 4-camera lab rig (rgb reference, mono, ir, depth)."""
    return load_rig(RIGS / "lab4.yaml")


@pytest.fixture
def car_rig() -> Rig:
    """The ATLASCAR2-like car rig of the paper's section 4."""
    return load_rig(RIGS / "atlascar2.yaml")
