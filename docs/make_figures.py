"""Remake the README's pictures from the real sample MatCaps beside the checkout.

    python docs/make_figures.py            # writes docs/images/*.png

Also the variance signatures of the built-in demo's high component, and the
real-art figures: files the paper's literal opening empties, before (paper)
and after (robust default); and a damaged MatCap rotated.

Each row: the input MatCap, its low- and high-frequency components (MatCap
space), and their white-balanced dual paraboloid maps (front | back), all
shown in sRGB, clipped to [0, 1].
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from clmatcap.decompose.pipeline import decompose
from clmatcap.io.images import write_image
from clmatcap.opencl.device import device_name, get_context

HERE = Path(__file__).resolve().parent
SHARED = HERE.parent.parent / "shared" / "matcaps"
EXAMPLES = ["polyscope_jade.jpg", "liltoon_matcap_metal_realistic.png", "blender53_ceramic_dark.exr"]
COLLAPSED = [
    "plasticity_toon.exr",
    "wf_lcap_rubber_gloss_12.png",
    "wf_lcap_shaded_skin_tan_v2_typeA.png",
    "plasticity_ceramic_dark.png",
]
HEIGHT = 160


def fit(image: np.ndarray, height: int = HEIGHT) -> np.ndarray:
    """Resize to a given height (OpenImageIO's filtered resize)."""
    image = np.ascontiguousarray(image[..., :3], dtype=np.float32)
    width = int(round(image.shape[1] * height / image.shape[0]))
    out = oiio.ImageBufAlgo.resize(oiio.ImageBuf(image), roi=oiio.ROI(0, width, 0, height, 0, 1, 0, 3))
    return out.get_pixels(oiio.FLOAT)


def gap(height: int = HEIGHT, width: int = 6) -> np.ndarray:
    return np.ones((height, width, 3), np.float32)


def strip(*images: np.ndarray) -> list[np.ndarray]:
    """The images fitted to one height, a gap between each two: the parts of a figure row."""
    parts = [fit(images[0])]
    for image in images[1:]:
        parts += [gap(), fit(image)]
    return parts


def main() -> int:
    if not SHARED.is_dir():
        print(f"sample MatCaps not found at {SHARED}", file=sys.stderr)
        return 1
    ctx = get_context()
    timings = {}
    for name in EXAMPLES:
        dec = decompose(ctx, SHARED / name)
        parts = strip(dec.matcap.rgb, dec.low.image, dec.high.image, dec.low.pmap, dec.high.pmap)
        row = np.concatenate(parts, axis=1)
        write_image(HERE / "images" / f"decomposition_{Path(name).stem}.png", row)
        timings[name] = {k: round(v, 3) for k, v in dec.timings_s.items()}
        timings[name]["nu_mu"] = {
            c.name: [round(c.estimate.nu, 4), round(c.estimate.mu, 3)] for c in dec.components
        }
    # Fig. 4 style signatures of the built-in demo MatCap's high component, in a box on its key highlight
    from clmatcap.decompose.pipeline import Settings, matcap_from_array
    from clmatcap.export.plot import plot_signatures
    from clmatcap.validation.synth import demo_matcap

    image = demo_matcap(256)
    j, i = np.unravel_index(int(np.argmax(image.sum(axis=2))), image.shape[:2])
    box = (int(i) - 10, int(j) - 10, int(i) + 11, int(j) + 11)
    demo = decompose(
        ctx, matcap_from_array(image, name="demo"), settings=Settings(rois_high=(box,), signal="value")
    )
    plot_signatures(demo.high.estimate, HERE / "images" / "signatures_demo_high.png", title="demo.exr (high)")
    timings["signature_box"] = list(box)
    before_after(ctx)
    damaged_rotation(ctx)
    (HERE / "images" / "timings.json").write_text(
        json.dumps({"device": device_name(ctx), "files": timings}, indent=2)
    )
    print(json.dumps(timings, indent=2))
    return 0


def before_after(ctx) -> None:
    """Input | low (paper's opening) | low (robust) | high (robust), one row per collapsed file."""
    from clmatcap.decompose.pipeline import Settings

    rows = []
    for name in COLLAPSED:
        paper = decompose(ctx, SHARED / name, settings=Settings(opening="blocks"))
        robust = decompose(ctx, SHARED / name)
        parts = strip(robust.matcap.rgb, paper.low.image, robust.low.image, robust.high.image)
        rows += [np.concatenate(parts, axis=1), np.ones((6, sum(p.shape[1] for p in parts), 3), np.float32)]
    write_image(HERE / "images" / "real_art_before_after.png", np.concatenate(rows[:-1], axis=0))


def damaged_rotation(ctx) -> None:
    """A MatCap with a dark 3-px rim, its light rotated 90° about y: truth | paper's opening | robust."""
    from clmatcap.conventions import Disk, disk_uv
    from clmatcap.decompose.pipeline import Settings, matcap_from_array
    from clmatcap.edit.appearance import Appearance, rotation_matrix
    from clmatcap.edit.render import render_sphere
    from clmatcap.validation.groundtruth import SCENES, render_scene

    size = 256
    scene = SCENES[0]
    base = render_scene(scene, size)
    disk = Disk.inscribed(size, size)
    u, v = disk_uv(disk)
    rim = np.clip(disk.r * (1 - np.sqrt(u * u + v * v)) / 3.0, 0, 1)[..., None]
    scale = 0.95 / float(base["image"].max())
    hurt = base["image"] * scale * rim
    truth = render_scene(scene, size, rotation=rotation_matrix("y", 90))["image"] * scale
    edit = [{"op": "rotate", "axis": "y", "degrees": 90}]
    parts = [fit(truth), gap()]
    for opening in ("blocks", "robust"):
        dec = decompose(ctx, matcap_from_array(hurt, disk=disk), settings=Settings(opening=opening))
        parts += [fit(render_sphere(ctx, Appearance.from_decomposition(dec), size, edits=edit)), gap()]
    write_image(HERE / "images" / "damaged_rotation.png", np.concatenate(parts[:-1], axis=1))


if __name__ == "__main__":
    sys.exit(main())
