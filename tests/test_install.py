"""The installed package finds its kernels and schema (checked on a non-editable install, as CI makes)."""

from __future__ import annotations

import json
from importlib import metadata
from pathlib import Path

import pytest

import clmatcap
from clmatcap.opencl.device import kernel_dir

REPO = Path(__file__).resolve().parent.parent


def _editable() -> bool:
    text = metadata.distribution("clmatcap").read_text("direct_url.json")
    return bool(text and json.loads(text).get("dir_info", {}).get("editable"))


def test_every_kernel_source_is_found():
    folder = kernel_dir()
    for name in ("common.h", "separate.cl", "signatures.cl", "paraboloid.cl"):
        assert (folder / name).is_file(), name


@pytest.mark.skipif(
    _editable(),
    reason="editable development install: the wheel layout is checked on CI's non-editable install",
)
def test_non_editable_install_ships_kernels_and_schema():
    package = Path(clmatcap.__file__).resolve().parent
    assert package != REPO / "clmatcap" and "site-packages" in package.parts, (
        f"tests imported the checkout ({package}), not the installed package"
    )
    assert kernel_dir() == package / "kernels"
    files = {str(f) for f in metadata.distribution("clmatcap").files or []}
    for name in (
        "kernels/common.h",
        "kernels/separate.cl",
        "kernels/signatures.cl",
        "kernels/paraboloid.cl",
        "schemas/decomposition-1.schema.json",
        "schemas/report-1.schema.json",
    ):
        assert f"clmatcap/{name}" in files, name
