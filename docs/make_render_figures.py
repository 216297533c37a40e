"""Remake the README's rendering pictures (paper Figs. 10, 11, 13) from a real MatCap.

    python docs/make_render_figures.py       # writes docs/images/edits_*.png, mesh_mix.png

Row 1: initial, lighting rotated 60° about y, rougher, recoloured, silhouette
effect, a painted reflection.  Row 2: the demo knot mesh shaded with each of
two MatCaps, then with the low component of one and the high of the other,
and the reverse (Fig. 13).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from clmatcap.decompose.pipeline import decompose
from clmatcap.edit.appearance import Appearance
from clmatcap.edit.render import render_normals, render_sphere
from clmatcap.io.images import write_image
from clmatcap.io.mesh import demo_mesh, rasterize_normals
from clmatcap.opencl.device import get_context

HERE = Path(__file__).resolve().parent
SHARED = HERE.parent.parent / "shared" / "matcaps"
SIZE = 200

EDITS = [
    ("initial", []),
    ("rotated y=60", [{"op": "rotate", "axis": "y", "degrees": 60}]),
    ("rougher", [{"op": "roughness", "component": "high", "variance": 0.03}]),
    (
        "recoloured",
        [
            {"op": "color", "component": "low", "hue": 150, "saturation": 1.4},
            {"op": "color", "component": "high", "value": 1.2},
        ],
    ),
    ("silhouette", [{"op": "silhouette", "component": "low", "theta0": 55, "m1": 2.0, "alpha1": 0.8}]),
    (
        "painted",
        [
            {
                "op": "paint",
                "component": "high",
                "at": [60, 140],
                "size": SIZE,
                "color": [3.0, 3.0, 3.0],
                "variance": 0.002,
            }
        ],
    ),
]


def on_white(rgba: np.ndarray) -> np.ndarray:
    return rgba[..., :3] * rgba[..., 3:] + (1.0 - rgba[..., 3:])


def strip(images) -> np.ndarray:
    h = images[0].shape[0]
    gap = np.ones((h, 6, 3), np.float32)
    out = []
    for im in images:
        out += [im, gap]
    return np.concatenate(out[:-1], axis=1)


def main() -> int:
    if not SHARED.is_dir():
        print(f"sample MatCaps not found at {SHARED}", file=sys.stderr)
        return 1
    ctx = get_context()
    first = Appearance.from_decomposition(decompose(ctx, SHARED / "polyscope_jade.jpg"))
    row = [on_white(render_sphere(ctx, first, SIZE, edits=edits)) for _, edits in EDITS]
    write_image(HERE / "images" / "edits_polyscope_jade.png", strip(row))

    second = Appearance.from_decomposition(decompose(ctx, SHARED / "liltoon_matcap_metal_realistic.png"))
    normals, mask = rasterize_normals(*demo_mesh("knot", detail=2), size=SIZE)
    mixed = first.copy()
    mixed.high = second.high
    reverse = second.copy()
    reverse.high = first.high
    row = [on_white(render_normals(ctx, a, normals, mask)) for a in (first, second, mixed, reverse)]
    write_image(HERE / "images" / "mesh_mix.png", strip(row))
    return 0


if __name__ == "__main__":
    sys.exit(main())
