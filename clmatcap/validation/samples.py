"""The built-in generated MatCaps: clmatcap's default input and its CI sample set.

Each is made by :mod:`clmatcap.validation.synth` from a known forward model, so its
decomposition can be checked against the truth.  They are written as linear
half-float EXR files (no colour-space guessing on the way back in).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from clmatcap.errors import UsageError
from clmatcap.io.images import write_exr
from clmatcap.validation.synth import Primitive, demo_matcap, primitive_matcap

SIZE = 256


def _blobs() -> np.ndarray:
    # Fig. 5 style: three blobs of different variance at different places
    prims = [
        Primitive("blob", 0.5, 0.4, 0.01),
        Primitive("blob", 0.9, 2.4, 0.03),
        Primitive("blob", 0.35, -1.9, 0.06, amplitude=0.7),
    ]
    return primitive_matcap(SIZE, prims, background=0.05, color=(0.9, 0.8, 0.6))[0]


def _edges() -> np.ndarray:
    prims = [
        Primitive("edge", 0.7, math.pi / 2, 0.008),
        Primitive("edge", 0.8, -math.pi / 2, 0.02, rising=False),
    ]
    return primitive_matcap(SIZE, prims, background=0.1, color=(0.5, 0.7, 0.9))[0]


BUILTIN: dict[str, Callable[[], np.ndarray]] = {
    "demo": lambda: demo_matcap(SIZE, seed=0),
    "demo_jitter1": lambda: demo_matcap(SIZE, seed=1),
    "demo_jitter2": lambda: demo_matcap(SIZE, seed=2),
    "primitives_blobs": _blobs,
    "primitives_edges": _edges,
}


def write_builtin_samples(outdir: str | Path, names: Sequence[str] | None = None) -> list[Path]:
    """Write the built-in MatCaps (all, or those named) as ``outdir/NAME.exr``.

    Parameters
    ----------
    outdir : path-like
        Created if missing.
    names : sequence of str, optional
        Names from :data:`BUILTIN` (default: all of them).

    Returns
    -------
    list of pathlib.Path

    Raises
    ------
    UsageError
        An unknown name (a ValueError).
    """
    outdir = Path(outdir)
    names = list(BUILTIN) if names is None else list(names)
    unknown = [n for n in names if n not in BUILTIN]
    if unknown:
        raise UsageError(f"unknown built-in sample(s) {unknown}; available: {', '.join(BUILTIN)}")
    outdir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in names:
        path = outdir / f"{name}.exr"
        write_exr(path, BUILTIN[name](), attributes={"clmatcap:generated": name})
        paths.append(path)
    return paths
