"""Shared fixtures: one OpenCL context for the session, and the real sample set."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from clmatcap.opencl.device import get_context

# No fit helper process for every in-process batch and bench of the suite (each would start a
# Python); tests/test_fit_helper.py starts its own.
os.environ["CLMATCAP_FIT_HELPER"] = "0"
# No warm-up conversion before each process's first file either (every CLI test and spawned
# worker would make two); tests/test_runner.py's warm-up tests turn it on.
os.environ["CLMATCAP_WARM_UP"] = "0"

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
