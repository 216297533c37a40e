"""The installed package finds its kernels and schemas (checked on a non-editable install, as CI makes).

The expected files are listed from the checkout (every file of ``kernels/``, every schema of
``clmatcap/format/schemas/``, every other data file of the package), so a new one cannot be forgotten.
"""

from __future__ import annotations

import json
from importlib import metadata
from pathlib import Path

import pytest

import clmatcap
from clmatcap.opencl.device import kernel_dir

REPO = Path(__file__).resolve().parent.parent
IGNORED_SUFFIXES = {".py", ".pyc", ".pyo"}


def _editable() -> bool:
    text = metadata.distribution("clmatcap").read_text("direct_url.json")
    return bool(text and json.loads(text).get("dir_info", {}).get("editable"))


def repo_kernels() -> list[str]:
    """Every kernel source and header of the checkout, by name."""
    return sorted(p.name for p in (REPO / "kernels").iterdir() if p.is_file())


def repo_package_data() -> list[str]:
    """Every non-Python file of the checkout's package, as a path inside the wheel (``clmatcap/...``)."""
    package = REPO / "clmatcap"
    return sorted(
        p.relative_to(REPO).as_posix()
        for p in package.rglob("*")
        if p.is_file() and p.suffix not in IGNORED_SUFFIXES and "__pycache__" not in p.parts
    )


def test_the_checkout_has_what_the_wheel_must_ship():
    kernels = repo_kernels()
    assert {"common.h", "separate.cl", "signatures.cl", "paraboloid.cl", "render.cl", "blur.cl"} <= set(
        kernels
    )
    schemas = [p for p in repo_package_data() if p.startswith("clmatcap/format/schemas/")]
    assert "clmatcap/format/schemas/decomposition-1.schema.json" in schemas
    assert "clmatcap/format/schemas/report-1.schema.json" in schemas


def test_every_kernel_source_is_found():
    folder = kernel_dir()
    for name in repo_kernels():
        assert (folder / name).is_file(), name


@pytest.mark.skipif(
    _editable(),
    reason="editable development install: the wheel layout is checked on CI's non-editable install",
)
def test_non_editable_install_ships_kernels_and_schemas():
    package = Path(clmatcap.__file__).resolve().parent
    assert package != REPO / "clmatcap" and "site-packages" in package.parts, (
        f"tests imported the checkout ({package}), not the installed package"
    )
    assert kernel_dir() == package / "kernels"
    files = {str(f) for f in metadata.distribution("clmatcap").files or []}
    missing = [
        f"clmatcap/kernels/{name}" for name in repo_kernels() if f"clmatcap/kernels/{name}" not in files
    ]
    missing += [name for name in repo_package_data() if name not in files]
    assert not missing, f"the wheel lacks {missing}"


def test_loops_compile_without_a_writable_cache(monkeypatch):
    """A read-only install run by a user without a home has no folder for numba's cache: the loops
    are compiled in each process instead of failing at import."""
    import numba
    import numpy as np

    from clmatcap import loops

    real = numba.njit

    def no_cache_folder(*args, cache=False, **kwargs):
        if cache:
            raise RuntimeError("cannot cache function 'f': no locator available for file 'x.py'")
        return real(*args, **kwargs)

    monkeypatch.setattr(numba, "njit", no_cache_folder)

    def double(a, out):
        for i in range(a.size):
            out[i] = 2.0 * a[i]

    out = np.empty(3)
    loops.compiled(double)(np.arange(3.0), out)
    assert out.tolist() == [0.0, 2.0, 4.0]
