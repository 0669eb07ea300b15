"""Shared test fixtures."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# ../shared next to the repository (developer machines and CI); override with CLOUDVISION_SHARED.
SHARED = Path(os.environ.get("CLOUDVISION_SHARED", REPO.parent / "shared"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real data folder; skips the test (with the reason) when it is absent."""
    data = SHARED / "data"
    if not data.is_dir():
        pytest.skip(f"shared data not found at {data} (set CLOUDVISION_SHARED)")
    return data
