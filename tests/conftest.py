"""Shared fixtures: one OpenCL context for the session, and the real sample set."""

from __future__ import annotations

from pathlib import Path

import pytest

from clmatcap.opencl.device import get_context

SHARED_MATCAPS = Path(__file__).resolve().parent.parent.parent / "shared" / "matcaps"


@pytest.fixture(scope="session")
def ctx():
    """The default OpenCL context (PoCL in CI)."""
    return get_context()


@pytest.fixture(scope="session")
def real_matcaps() -> Path:
    """The folder of real MatCaps beside the repo; tests using it skip when absent."""
    if not (SHARED_MATCAPS / "index.json").is_file():
        pytest.skip(
            f"real sample MatCaps not found at {SHARED_MATCAPS} (only present beside the team's checkout)"
        )
    return SHARED_MATCAPS
