"""Shared fixtures."""

import os
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The shared reference data folder ($BAYESBRDF_DATA); skip when it is not set."""
    d = os.environ.get("BAYESBRDF_DATA")
    if not d:
        pytest.skip("BAYESBRDF_DATA is not set: the shared reference data are needed")
    p = Path(d)
    if not (p / "nbrdf" / "merl_nbrdf.npz").is_file():
        pytest.skip(f"BAYESBRDF_DATA={d} does not hold nbrdf/merl_nbrdf.npz")
    return p
