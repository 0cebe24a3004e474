"""Shared fixtures.  Randomness is always seeded locally (np.random.default_rng(seed))."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
EXTERNAL = SHARED / "data" / "external"


@pytest.fixture
def rng():
    import numpy as np
    return np.random.default_rng(7)


def hil_env(var: str) -> str | None:
    """The real device a hardware-in-the-loop test may use, or None."""
    return os.environ.get(var) or None
