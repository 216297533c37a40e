"""``clmatcap bench``: end-to-end timings beside the paper's.

The paper (Zubiaga et al. 2015, §6) reports about 2 s for a 400×400 MatCap
and 6 s for an 800×800 one on a GeForce GTX 555, dominated by the low/high
separation.  This module times clmatcap's whole decomposition of one file —
read, separate, estimate, unwarp, inpaint, write — in a warm process (one
untimed warm-up run per MatCap compiles the kernels and fills the per-size
caches, as a batch run would have), several times, and reports the median of
every stage and of the total, with paper/ours ratios at the paper's sizes.

The generated MatCaps (:func:`generate`) span what makes the separation hard
or easy: sharp highlights with 8-bit noise (few points on the convex hull of
the disk's scaled normals), a smooth glossy sphere, a pure Lambertian one and
a constant disk (every point on the hull).
"""

from __future__ import annotations

import logging
import statistics
import tempfile
from pathlib import Path

import numpy as np

from clmatcap.conventions import Disk, disk_normals

log = logging.getLogger(__name__)

CLASSES = ("sharp-noisy-8-bit", "smooth", "pure-diffuse", "constant")
#: The paper's end-to-end time per MatCap, seconds, by square size (§6).
PAPER_SECONDS = {400: 2.0, 800: 6.0}
PAPER_DEVICE = "NVIDIA GeForce GTX 555"
STAGES = ("read", "separate", "estimate", "unwarp", "inpaint", "write", "total")

_VIEW = np.array([0.0, 0.0, 1.0])


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _lambert(n: np.ndarray, light) -> np.ndarray:
    return np.clip(n @ _unit(light), 0.0, None)


def _phong(n: np.ndarray, light, exponent: float) -> np.ndarray:
    # Mirror direction of the view about the normal, r = 2(n·v)n - v, against the light.
    r = 2.0 * n[..., 2:3] * n - _VIEW
    return np.clip(r @ _unit(light), 0.0, None) ** exponent


def generate(name: str, size: int, *, seed: int = 0) -> np.ndarray:
    """A synthetic MatCap of one benchmark class, linear RGB, black outside the inscribed disk.

    Parameters
    ----------
    name : {"sharp-noisy-8-bit", "smooth", "pure-diffuse", "constant"}
        ``sharp-noisy-8-bit``: a diffuse base with two sharp highlights
        (Phong exponents 300 and 900), Gaussian noise of 1.5/255 and 8-bit
        sRGB quantisation (returned decoded, so it is exactly representable
        as an 8-bit sRGB file); ``smooth``: diffuse plus a broad lobe
        (exponent 6); ``pure-diffuse``: Lambertian shading under two lights;
        ``constant``: one colour.
    size : int
        Width and height in pixels.
    seed : int, keyword-only
        Seed of the noise.

    Returns
    -------
    numpy.ndarray
        (size, size, 3) float32, linear, ≥ 0.
    """
    if name not in CLASSES:
        raise ValueError(f"unknown MatCap class {name!r}; choose from {', '.join(CLASSES)}")
    if not 16 <= size <= 8192:
        raise ValueError(f"size must be within 16..8192, got {size}")
    n, mask = disk_normals(Disk.inscribed(size, size))
    key, fill = (-0.5, 0.6, 0.65), (0.7, -0.2, 0.4)
    if name == "constant":
        rgb = np.broadcast_to(np.array([0.55, 0.35, 0.2]), n.shape).copy()
    elif name == "pure-diffuse":
        shade = 0.85 * _lambert(n, key) + 0.25 * _lambert(n, fill) + 0.03
        rgb = shade[..., None] * np.array([0.8, 0.45, 0.3])
    elif name == "smooth":
        diffuse = (0.7 * _lambert(n, key) + 0.2 * _lambert(n, fill) + 0.05)[..., None] * np.array(
            [0.3, 0.45, 0.7]
        )
        rgb = diffuse + 0.35 * _phong(n, key, 6.0)[..., None]
    else:
        diffuse = (0.6 * _lambert(n, key) + 0.2 * _lambert(n, fill) + 0.04)[..., None] * np.array(
            [0.6, 0.12, 0.1]
        )
        spec = 0.9 * _phong(n, key, 300.0) + 0.5 * _phong(n, fill, 900.0)
        rgb = diffuse + spec[..., None]
        from clmatcap.io.images import srgb_decode, srgb_encode

        rng = np.random.default_rng(seed)
        encoded = srgb_encode(np.clip(rgb, 0.0, 1.0)) + rng.normal(0.0, 1.5 / 255.0, rgb.shape)
        levels = np.clip(np.rint(encoded * 255.0), 0, 255)
        rgb = srgb_decode(levels / 255.0)
    rgb = np.where(mask[..., None], rgb, 0.0)
    return np.ascontiguousarray(rgb, dtype=np.float32)


def write_case(name: str, size: int, folder: str | Path, *, seed: int = 0) -> Path:
    """Write a generated MatCap as a file: 8-bit sRGB PNG for the 8-bit class, half EXR otherwise."""
    from clmatcap.io.images import write_exr, write_image

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rgb = generate(name, size, seed=seed)
    if name == "sharp-noisy-8-bit":
        path = folder / f"{name}-{size}.png"
        write_image(path, rgb)
    else:
        path = folder / f"{name}-{size}.exr"
        write_exr(path, rgb)
    return path


def _median_timings(runs: list[dict]) -> dict:
    return {s: float(statistics.median(r.get(s, 0.0) for r in runs)) for s in STAGES}


def run_bench(
    ctx, *, files=(), sizes=(400, 800), classes=CLASSES, repeats: int = 3, warmup: int = 1, settings=None
) -> dict:
    """Time the decomposition of generated MatCaps or given files.

    Parameters
    ----------
    ctx : pyopencl.Context
    files : sequence of path-like, keyword-only
        Files to time; when given, nothing is generated.
    sizes : sequence of int
        Square sizes of the generated MatCaps.
    classes : sequence of str
        Classes of the generated MatCaps (:data:`CLASSES`).
    repeats : int
        Timed runs per MatCap.
    warmup : int
        Untimed runs before them.
    settings : clmatcap.decompose.pipeline.Settings, optional

    Returns
    -------
    dict
        ``device``, ``repeats``, ``warmup``, ``paper`` (device and seconds by
        size) and ``cases``: per MatCap its ``class`` (or None for a file),
        ``file``, ``width``, ``height``, ``median_s`` per stage, ``runs_s``
        (every run's total), ``paper_s`` and ``paper_over_ours`` (None off
        the paper's sizes).
    """
    from clmatcap.decompose.pipeline import Settings, decompose, write_outputs
    from clmatcap.opencl.device import device_name

    if repeats < 1 or warmup < 0:
        raise ValueError(f"repeats must be ≥ 1 and warmup ≥ 0, got {repeats} and {warmup}")
    settings = settings or Settings()
    cases = []
    with tempfile.TemporaryDirectory(prefix="clmatcap-bench-") as scratch:
        scratch = Path(scratch)
        if files:
            todo = [(None, Path(f)) for f in files]
        else:
            todo = [(c, write_case(c, s, scratch / "in")) for s in sizes for c in classes]
        for label, path in todo:
            runs = []
            width = height = None
            for k in range(warmup + repeats):
                dec = decompose(ctx, path, settings=settings)
                write_outputs(dec, scratch / "out", path.stem)
                width, height = dec.matcap.width, dec.matcap.height
                if k >= warmup:
                    runs.append(dict(dec.timings_s))
            median = _median_timings(runs)
            paper = PAPER_SECONDS.get(width) if width == height else None
            cases.append(
                {
                    "class": label,
                    "file": None if label is not None else str(path),
                    "width": width,
                    "height": height,
                    "median_s": {k: round(v, 4) for k, v in median.items()},
                    "runs_s": [round(float(r["total"]), 4) for r in runs],
                    "paper_s": paper,
                    "paper_over_ours": round(paper / median["total"], 2) if paper else None,
                }
            )
            log.info("%s %dx%d: median %.3f s", label or path.name, width, height, median["total"])
    return {
        "device": device_name(ctx),
        "repeats": repeats,
        "warmup": warmup,
        "settings": settings.as_dict(),
        "paper": {"device": PAPER_DEVICE, "seconds": {str(k): v for k, v in PAPER_SECONDS.items()}},
        "cases": cases,
    }


def bench_table(result: dict) -> str:
    """The benchmark as a text table: median seconds per stage, the paper's time and paper/ours."""
    head = (
        f"{'size':>9}  {'MatCap':<22}"
        + "".join(f"{s:>9}" for s in STAGES)
        + f"{'paper':>8}{'paper/ours':>12}"
    )
    lines = [
        f"clmatcap bench on {result['device']}: median of {result['repeats']} run(s) after "
        f"{result['warmup']} warm-up, seconds; paper: {result['paper']['device']}",
        head,
        "-" * len(head),
    ]
    for case in result["cases"]:
        label = case["class"] or Path(case["file"]).name
        if len(label) > 22:
            label = label[:21] + "…"
        size = f"{case['width']}x{case['height']}"
        stages = "".join(f"{case['median_s'][s]:>9.3f}" for s in STAGES)
        paper = f"{case['paper_s']:>8.1f}" if case["paper_s"] else f"{'-':>8}"
        ratio = f"{case['paper_over_ours']:>11.1f}x" if case["paper_over_ours"] else f"{'-':>12}"
        lines.append(f"{size:>9}  {label:<22}{stages}{paper}{ratio}")
    return "\n".join(lines)


__all__ = ["CLASSES", "PAPER_SECONDS", "PAPER_DEVICE", "generate", "write_case", "run_bench", "bench_table"]
