"""Data and builders several test modules share (imported as ``from helpers import ...``)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

#: The paper's Fig. 5 primitives: kind, theta, phi, variance; blobs are judged on R, edges on R'.
FIG5 = [
    ("blob", 0.70, 0.4, 0.005),
    ("blob", 0.90, 2.5, 0.01),
    ("blob", -0.60, -2.0, 0.02),
    ("blob", 0.50, 1.2, 0.05),
    ("blob", 0.45, -0.7, 0.1),
    ("edge", 0.80, 0.3, 0.005),
    ("edge", 0.60, 2.2, 0.02),
    ("edge", -0.50, -1.5, 0.05),
    ("edge", 0.45, -2.8, 0.1),
]

#: The stage timings every converted file records (sidecar and run report ``timings_s``).
STAGES = {"read", "separate", "estimate", "unwarp", "inpaint", "write", "total"}


def coverage(w: int, h: int, cx: float, cy: float, r: float, ss: int = 4) -> np.ndarray:
    """Fraction of each pixel inside the circle (ss x ss supersampling): an anti-aliased disk."""
    o = (np.arange(ss) + 0.5) / ss
    x = (np.arange(w)[:, None] + o[None, :]).ravel()
    y = (np.arange(h)[:, None] + o[None, :]).ravel()
    inside = (x[None, :] - cx) ** 2 + (y[:, None] - cy) ** 2 < r * r
    return inside.reshape(h, ss, w, ss).mean(axis=(1, 3))


def component_entry(name: str, stem: str = "m", **fields) -> dict:
    """A sidecar's ``components[name]`` entry for ``stem``, schema-valid, with ``fields`` set over it."""
    entry = {
        "file": f"{stem}.{name}.exr",
        "origin": "opening",
        "base_color": [0.5, 0.4, 0.3],
        "nu": 0.1,
        "mu": 0.7,
        "epsilon": 0.3,
        "signal": "value",
        "rois": [],
        "auto_roi": True,
    }
    entry.update(fields)
    return entry


def convert_command(inputs: Path, outdir: Path, *extra: str) -> list[str]:
    """``python -m clmatcap convert INPUTS -o OUTDIR EXTRA...`` as a subprocess argument list."""
    return [sys.executable, "-m", "clmatcap", "convert", str(inputs), "-o", str(outdir), *extra]
