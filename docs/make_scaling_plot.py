"""Remake docs/images/scaling.png: per-stage time against pixel count, 512² to 4096².

    python docs/make_scaling_plot.py [--repeats 1] [--warmup 1] [--sizes 512,1024,2048,4096]
                                     [--classes rough-clay,art:polyscope_jade]

Runs clmatcap's benchmark (generated MatCaps and real art resampled from
``../shared/matcaps``, end to end in a warm process) at each size and draws
the median time of every stage on log-log axes, with a line of slope 1 (cost
proportional to the pixel count) for reference, one panel per class.  The
numbers go to docs/images/scaling.json, with the device that gave them.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402

from clmatcap.opencl.device import get_context  # noqa: E402
from clmatcap.process import prefer_small_pages  # noqa: E402
from clmatcap.validation.bench import STAGES, run_bench  # noqa: E402

HERE = Path(__file__).resolve().parent
SIZES = "512,1024,2048,4096"
CLASSES = "rough-clay,art:polyscope_jade"


def draw(result: dict, path: Path) -> None:
    """One log-log panel per class: seconds per stage against pixels, and a slope-1 guide."""
    classes = list(dict.fromkeys(c["class"] for c in result["cases"]))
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
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel("MatCap size")
        ax.set_ylabel("seconds (median)")
        ax.set_title(f"{cls}: {result['device'].split(' (')[0]}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--sizes", default=SIZES)
    parser.add_argument("--classes", default=CLASSES)
    parser.add_argument("--from-json", type=Path, help="Redraw from a saved scaling.json instead of running.")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.from_json:
        result = json.loads(args.from_json.read_text())
    else:
        prefer_small_pages()  # as the command line does
        result = run_bench(
            get_context(),
            sizes=[int(s) for s in args.sizes.split(",")],
            classes=args.classes.split(","),
            repeats=args.repeats,
            warmup=args.warmup,
        )
        (HERE / "images" / "scaling.json").write_text(json.dumps(result, indent=2))
    draw(result, HERE / "images" / "scaling.png")


if __name__ == "__main__":
    main()
