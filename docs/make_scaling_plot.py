"""Remake docs/images/scaling.png: per-stage time against pixel count, 128² to 2048².

    python docs/make_scaling_plot.py [--repeats 1] [--classes smooth,sharp-noisy-8-bit]

Runs clmatcap's benchmark (generated MatCaps, end to end in a warm process) at
each size and draws the median time of every stage on log-log axes, with a
line of slope 1 (cost proportional to the pixel count) for reference.  The
numbers go to docs/images/scaling.json.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from clmatcap.opencl.device import get_context  # noqa: E402
from clmatcap.validation.bench import run_bench  # noqa: E402

HERE = Path(__file__).resolve().parent
SIZES = (128, 256, 512, 1024, 2048)
STAGES = ("read", "separate", "estimate", "unwarp", "inpaint", "write", "total")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--classes", default="smooth,sharp-noisy-8-bit")
    args = parser.parse_args()
    ctx = get_context()
    classes = args.classes.split(",")
    result = run_bench(ctx, sizes=SIZES, classes=classes, repeats=args.repeats)
    (HERE / "images" / "scaling.json").write_text(json.dumps(result, indent=2))
    fig, axes = plt.subplots(1, len(classes), figsize=(6 * len(classes), 4.5), squeeze=False)
    for ax, cls in zip(axes[0], classes):
        cases = [c for c in result["cases"] if c["class"] == cls]
        pixels = [c["width"] * c["height"] for c in cases]
        for stage in STAGES:
            ax.loglog(
                pixels,
                [max(c["median_s"][stage], 1e-4) for c in cases],
                "o-",
                lw=2.5 if stage == "total" else 1.2,
                label=stage,
            )
        ref = cases[-1]["median_s"]["total"]
        ax.loglog(pixels, [ref * p / pixels[-1] for p in pixels], "k:", label="∝ pixels")
        ax.set_xticks(pixels, [f"{c['width']}²" for c in cases])
        ax.set_xlabel("MatCap size")
        ax.set_ylabel("seconds (median)")
        ax.set_title(f"{cls}: {result['device'].split(' (')[0]}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(HERE / "images" / "scaling.png", dpi=100)


if __name__ == "__main__":
    main()
