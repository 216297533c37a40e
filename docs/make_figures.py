"""Remake the README's pictures from the real sample MatCaps beside the checkout.

    python docs/make_figures.py            # writes docs/images/*.png

Also the variance signatures of the built-in demo's high component.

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

from clmatcap.decompose import decompose
from clmatcap.device import device_name, get_context
from clmatcap.images import write_image

HERE = Path(__file__).resolve().parent
SHARED = HERE.parent.parent / "shared" / "matcaps"
EXAMPLES = ["polyscope_jade.jpg", "liltoon_matcap_metal_realistic.png", "blender53_ceramic_dark.exr"]
HEIGHT = 160


def fit(image: np.ndarray, height: int = HEIGHT) -> np.ndarray:
    """Resize to a given height (OpenImageIO's filtered resize)."""
    image = np.ascontiguousarray(image[..., :3], dtype=np.float32)
    width = int(round(image.shape[1] * height / image.shape[0]))
    out = oiio.ImageBufAlgo.resize(oiio.ImageBuf(image), roi=oiio.ROI(0, width, 0, height, 0, 1, 0, 3))
    return out.get_pixels(oiio.FLOAT)


def gap(height: int = HEIGHT, width: int = 6) -> np.ndarray:
    return np.ones((height, width, 3), np.float32)


def main() -> int:
    if not SHARED.is_dir():
        print(f"sample MatCaps not found at {SHARED}", file=sys.stderr)
        return 1
    ctx = get_context()
    timings = {}
    for name in EXAMPLES:
        dec = decompose(ctx, SHARED / name)
        parts = [fit(dec.matcap.rgb), gap(), fit(dec.low.image), gap(), fit(dec.high.image), gap(),
                 fit(dec.low.pmap), gap(), fit(dec.high.pmap)]
        row = np.concatenate(parts, axis=1)
        write_image(HERE / "images" / f"decomposition_{Path(name).stem}.png", row)
        timings[name] = {k: round(v, 3) for k, v in dec.timings_s.items()}
        timings[name]["nu_mu"] = {c.name: [round(c.estimate.nu, 4), round(c.estimate.mu, 3)] for c in dec.components}
    # Fig. 4 style signatures of the built-in demo MatCap's high component
    from clmatcap.decompose import matcap_from_array
    from clmatcap.plot import plot_signatures
    from clmatcap.synth import demo_matcap
    demo = decompose(ctx, matcap_from_array(demo_matcap(256), name="demo"))
    plot_signatures(demo.high.estimate, HERE / "images" / "signatures_demo_high.png", title="demo.exr (high)")
    (HERE / "images" / "timings.json").write_text(json.dumps({"device": device_name(ctx), "files": timings}, indent=2))
    print(json.dumps(timings, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
