"""Remake the README's screenshot of the viewer.

    python docs/make_viewer_figure.py      # writes docs/images/viewer.png

The built-in ``demo`` and ``primitives_blobs`` samples are converted, a
viewer page is written for both (``clmatcap view``), and headless Chromium
(WebGL2 on SwiftShader) screenshots it opened on the knot mesh, the light
turned, the low component's hue shifted and the high one a roughness level up.
"""

from __future__ import annotations

import logging
import subprocess
import sys
import tempfile
from pathlib import Path

from clmatcap.decompose.pipeline import decompose, write_outputs
from clmatcap.export.viewer import CHROMIUM_FLAGS, find_chromium, state_fragment, write_page
from clmatcap.io.images import read_matcap
from clmatcap.opencl.device import get_context
from clmatcap.validation.samples import write_builtin_samples

OUT = Path(__file__).resolve().parent / "images" / "viewer.png"
STATE = {
    "shape": "knot",
    "rotate": [{"axis": "y", "degrees": 35}, {"axis": "x", "degrees": -15}],
    "low": {"hue": -160, "saturation": 0.8},
    "high": {"level": 1},
}

log = logging.getLogger("make_viewer_figure")


def main() -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    browser = find_chromium()
    if browser is None:
        log.error("no Chromium: apt-get install chromium (or set CLMATCAP_CHROMIUM)")
        return 1
    ctx = get_context()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sidecars = []
        for image in write_builtin_samples(tmp / "samples", ["demo", "primitives_blobs"]):
            write_outputs(decompose(ctx, read_matcap(image)), tmp / "out", image.stem)
            sidecars.append(tmp / "out" / f"{image.stem}.json")
        page = write_page(ctx, sidecars, tmp / "view.html")
        url = page.as_uri() + state_fragment(STATE)
        args = [browser, *CHROMIUM_FLAGS, f"--user-data-dir={tmp / 'profile'}", "--hide-scrollbars"]
        args += ["--window-size=1600,1010", f"--screenshot={OUT}", url]
        subprocess.run(args, capture_output=True, timeout=300, check=True)
    log.info("%s written", OUT)
    return 0


if __name__ == "__main__":
    sys.exit(main())
