"""Remake the README's pictures of what `bake`, `envmap` and `report` give.

    python docs/make_output_figures.py      # writes docs/images/outputs_*.png

For one real MatCap: the input; `bake --rotate y=60` to PNG; the Blender
studio-light EXR read back (its diffuse and specular layers); and the lat-long
environment map (`envmap --component both`).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from clmatcap.decompose.pipeline import decompose, write_outputs
from clmatcap.edit.appearance import Appearance
from clmatcap.export.bake import bake
from clmatcap.export.envmap import envmap
from clmatcap.io.images import read_exr, srgb_encode, write_image
from clmatcap.opencl.device import get_context

HERE = Path(__file__).resolve().parent
SHARED = HERE.parent.parent / "shared" / "matcaps"
NAME = "polyscope_jade.jpg"
SIZE = 200


def read_png(path: Path) -> np.ndarray:
    buf = oiio.ImageBuf(str(path))
    rgba = buf.get_pixels(oiio.FLOAT)
    return rgba[..., :3] * rgba[..., 3:] + (1 - rgba[..., 3:])  # over white, still sRGB


def main() -> int:
    if not SHARED.is_dir():
        print(f"sample MatCaps not found at {SHARED}", file=sys.stderr)
        return 1
    ctx = get_context()
    with tempfile.TemporaryDirectory() as scratch:
        scratch = Path(scratch)
        dec = decompose(ctx, SHARED / NAME)
        write_outputs(dec, scratch, "jade")
        app = Appearance.load(scratch / "jade.json")
        rotated = bake(
            ctx, app, scratch / "rotated.png", size=SIZE, edits=[{"op": "rotate", "axis": "y", "degrees": 60}]
        )
        initial = bake(ctx, app, scratch / "initial.png", size=SIZE)
        blender = bake(ctx, app, scratch / "blender.exr", size=SIZE)
        layers, attrs = read_exr(blender)
        names = attrs["channels"]
        diffuse = layers[..., [names.index(f"diffuse.{c}") for c in "RGB"]]
        specular = layers[..., [names.index(f"specular.{c}") for c in "RGB"]]
        latlong, _ = read_exr(envmap(ctx, app, scratch / "latlong.exr", width=2 * SIZE * 2))
        gap = np.ones((SIZE, 6, 3), np.float32)
        row = np.concatenate(
            [
                read_png(initial),
                gap,
                read_png(rotated),
                gap,
                srgb_encode(np.clip(diffuse, 0, 1)),
                gap,
                srgb_encode(np.clip(specular, 0, 1)),
            ],
            axis=1,
        )
    write_image(HERE / "images" / "outputs_bake.png", row, colorspace="linear")  # already sRGB-encoded
    write_image(HERE / "images" / "outputs_latlong.png", np.clip(latlong, 0, 1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
