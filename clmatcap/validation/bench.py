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
the disk's scaled normals), a smooth glossy sphere, a rough clay (broad, weak
highlight: smooth everywhere, where pruning has least to work with), a pure
Lambertian one and a constant disk (every point on the hull).  The real-art
classes (``art:NAME``) are 8-bit MatCaps from the shared sample folder
(``../shared/matcaps`` beside the repository, or ``$CLMATCAP_ART``),
resampled to each size; they are skipped, with a note, where the folder is
absent.
"""

from __future__ import annotations

import contextlib
import logging
import os
import statistics
import tempfile
from pathlib import Path

import numpy as np

from clmatcap.conventions import Disk, disk_normals
from clmatcap.decompose import fit_helper

log = logging.getLogger(__name__)

GENERATED = ("sharp-noisy-8-bit", "smooth", "rough-clay", "pure-diffuse", "constant")
#: Real 8-bit MatCaps: ``art:`` + the file's stem in the sample folder.
ART_FILES = {
    "polyscope_jade": "polyscope_jade.jpg",
    "imp_clay_muddy": "imp_clay_muddy.png",
    "liltoon_matcap_metal_realistic": "liltoon_matcap_metal_realistic.png",
    "wf_lcap_rubber_gloss_12": "wf_lcap_rubber_gloss_12.png",
}
ART = tuple(f"art:{name}" for name in ART_FILES)
CLASSES = GENERATED + ART
#: The paper's end-to-end time per MatCap, seconds, by square size (§6).
PAPER_SECONDS = {400: 2.0, 800: 6.0}
PAPER_DEVICE = "NVIDIA GeForce GTX 555"
STAGES = ("read", "separate", "estimate", "unwarp", "inpaint", "write", "total")
#: The issue's required and goal speed-ups over the paper, for the table's footer.
TARGETS = {"required": 6.0, "goal": 10.0}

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


def art_folder() -> Path:
    """Where the real-art MatCaps are: ``$CLMATCAP_ART``, else ``../shared/matcaps`` beside the repository."""
    env = os.environ.get("CLMATCAP_ART")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[3] / "shared" / "matcaps"


def available_art(folder: str | Path | None = None) -> list[str]:
    """The ``art:`` classes whose file is in the folder (:func:`art_folder` by default)."""
    folder = Path(folder) if folder is not None else art_folder()
    return [f"art:{name}" for name, file in ART_FILES.items() if (folder / file).is_file()]


def generate(name: str, size: int, *, seed: int = 0) -> np.ndarray:
    """A synthetic MatCap of one benchmark class, linear RGB, black outside the inscribed disk.

    Parameters
    ----------
    name : {"sharp-noisy-8-bit", "smooth", "rough-clay", "pure-diffuse", "constant"}
        ``sharp-noisy-8-bit``: a diffuse base with two sharp highlights
        (Phong exponents 300 and 900), Gaussian noise of 1.5/255 and 8-bit
        sRGB quantisation (returned decoded, so it is exactly representable
        as an 8-bit sRGB file); ``smooth``: diffuse plus a broad lobe
        (exponent 6); ``rough-clay``: a warm diffuse base under a key, a
        fill and a rim light, with a weak rough highlight (exponent 12);
        ``pure-diffuse``: Lambertian shading under two lights; ``constant``:
        one colour.
    size : int
        Width and height in pixels.
    seed : int, keyword-only
        Seed of the noise.

    Returns
    -------
    numpy.ndarray
        (size, size, 3) float32, linear, ≥ 0.
    """
    if name not in GENERATED:
        raise ValueError(f"unknown MatCap class {name!r}; choose from {', '.join(GENERATED)}")
    if not 16 <= size <= 8192:
        raise ValueError(f"size must be within 16..8192, got {size}")
    n, mask = disk_normals(Disk.inscribed(size, size))
    key, fill = (-0.5, 0.6, 0.65), (0.7, -0.2, 0.4)
    if name == "constant":
        rgb = np.broadcast_to(np.array([0.55, 0.35, 0.2]), n.shape).copy()
    elif name == "pure-diffuse":
        shade = 0.85 * _lambert(n, key) + 0.25 * _lambert(n, fill) + 0.03
        rgb = shade[..., None] * np.array([0.8, 0.45, 0.3])
    elif name == "rough-clay":
        rim = (0.1, 0.3, -0.95)
        shade = 0.75 * _lambert(n, key) + 0.3 * _lambert(n, fill) + 0.2 * _lambert(n, rim) + 0.06
        rgb = shade[..., None] * np.array([0.62, 0.42, 0.3]) + 0.08 * _phong(n, key, 12.0)[..., None]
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


def _write_art(name: str, size: int, folder: Path, source_folder: Path) -> Path:
    """Resample a real-art MatCap to size × size and write it as an 8-bit PNG (as such art ships)."""
    import OpenImageIO as oiio

    stem = name.removeprefix("art:")
    source = source_folder / ART_FILES[stem]
    buf = oiio.ImageBuf(str(source))
    if buf.has_error:
        raise FileNotFoundError(f"{source}: cannot read the real-art MatCap ({buf.geterror()})")
    spec = buf.spec()
    roi = oiio.ROI(0, size, 0, size, 0, 1, 0, min(spec.nchannels, 3))
    rgb = oiio.ImageBufAlgo.channels(buf, tuple(range(min(spec.nchannels, 3))))
    small = oiio.ImageBufAlgo.resize(rgb, roi=roi)
    path = folder / f"{stem}-{size}.png"
    if not small.write(str(path), "uint8"):
        raise OSError(f"{path}: cannot write the resampled MatCap ({small.geterror()})")
    return path


def write_case(
    name: str, size: int, folder: str | Path, *, seed: int = 0, art: str | Path | None = None
) -> Path:
    """Write a benchmark MatCap as a file.

    Generated classes: 8-bit sRGB PNG for the 8-bit class, half EXR
    otherwise.  ``art:`` classes: the real file resampled to ``size``, 8-bit
    PNG, from ``art`` (default :func:`art_folder`).
    """
    from clmatcap.io.images import write_exr, write_image

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if name in ART:
        return _write_art(name, size, folder, Path(art) if art is not None else art_folder())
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


def _ratios(median: dict, paper: float | None) -> dict | None:
    """paper / ours for the total and for every stage (None off the paper's sizes, or for a 0 s stage)."""
    if not paper:
        return None
    return {k: (round(paper / v, 2) if v > 0 else None) for k, v in median.items()}


def _cases(files, sizes, classes, scratch: Path, art) -> tuple[list[tuple[str | None, Path]], list[str]]:
    """The (class, file) pairs to time, and notes on the classes left out."""
    if files:
        return [(None, Path(f)) for f in files], []
    folder = Path(art) if art is not None else art_folder()
    present = set(available_art(folder))
    missing = [c for c in classes if c in ART and c not in present]
    notes = []
    if missing:
        notes.append(f"skipped {', '.join(missing)}: not found in {folder}")
        log.warning("bench: %s", notes[-1])
    todo = [
        (c, write_case(c, size, scratch / "in", art=folder))
        for size in sizes
        for c in classes
        if c not in missing
    ]
    return todo, notes


@contextlib.contextmanager
def _stopping(helper):
    """Stop ``helper`` (the fit helper this run started, if any) at the end."""
    try:
        yield
    finally:
        if helper is not None:
            fit_helper.stop()


def run_bench(
    ctx,
    *,
    files=(),
    sizes=(400, 800),
    classes=CLASSES,
    repeats: int = 3,
    warmup: int = 1,
    settings=None,
    art: str | Path | None = None,
) -> dict:
    """Time the decomposition of generated and real-art MatCaps, or of given files.

    Parameters
    ----------
    ctx : pyopencl.Context
    files : sequence of path-like, keyword-only
        Files to time; when given, nothing is generated.
    sizes : sequence of int
        Square sizes of the generated (and resampled real-art) MatCaps.
    classes : sequence of str
        Classes (:data:`CLASSES`): generated ones and ``art:`` ones; an
        ``art:`` class whose file is absent is skipped with a note.
    repeats : int
        Timed runs per MatCap.
    warmup : int
        Untimed runs before them.
    settings : clmatcap.decompose.pipeline.Settings, optional
    art : path-like, optional
        Folder of the real-art MatCaps (default :func:`art_folder`).

    Returns
    -------
    dict
        ``device``, ``repeats``, ``warmup``, ``fit_helper`` (whether the fit's
        helper process took part, to the end), ``paper`` (device and seconds by
        size), ``notes`` (classes left out, and why) and ``cases``: per
        MatCap its ``class`` (or None for a file), ``file``, ``width``,
        ``height``, ``median_s`` per stage, ``runs_s`` (every run's total),
        ``paper_s``, ``paper_over_ours`` (the total's ratio) and
        ``paper_over_stage`` (the paper's total over each stage's median);
        the last three are None off the paper's sizes.
    """
    from clmatcap.decompose.pipeline import Settings, decompose, write_outputs
    from clmatcap.opencl.device import device_name

    if repeats < 1 or warmup < 0:
        raise ValueError(f"repeats must be ≥ 1 and warmup ≥ 0, got {repeats} and {warmup}")
    settings = settings or Settings()
    cases = []
    # As ``convert --jobs 1`` over several files: the fit's helper process on the other core.
    helper = None if fit_helper.current() else fit_helper.start()
    used = fit_helper.current()
    with tempfile.TemporaryDirectory(prefix="clmatcap-bench-") as scratch, _stopping(helper):
        scratch = Path(scratch)
        todo, notes = _cases(files, sizes, classes, scratch, art)
        for label, path in todo:
            runs = []
            width = height = None
            for k in range(warmup + repeats):
                dec = decompose(ctx, path, settings=settings)
                write_outputs(dec, scratch / "out", path.stem)
                width, height = dec.matcap.width, dec.matcap.height
                if k >= warmup:
                    runs.append(dict(dec.timings_s))
            median = {k: round(v, 4) for k, v in _median_timings(runs).items()}
            paper = PAPER_SECONDS.get(width) if width == height else None
            ratios = _ratios(median, paper)
            cases.append(
                {
                    "class": label,
                    "file": None if label is not None else str(path),
                    "width": width,
                    "height": height,
                    "median_s": median,
                    "runs_s": [round(float(r["total"]), 4) for r in runs],
                    "paper_s": paper,
                    "paper_over_ours": ratios["total"] if ratios else None,
                    "paper_over_stage": ratios,
                }
            )
            log.info("%s %dx%d: median %.3f s", label or path.name, width, height, median["total"])
        helped = used is not None and used.alive  # to the end: a helper that dies is dropped
    return {
        "device": device_name(ctx),
        "repeats": repeats,
        "warmup": warmup,
        "fit_helper": helped,
        "settings": settings.as_dict(),
        "paper": {"device": PAPER_DEVICE, "seconds": {str(k): v for k, v in PAPER_SECONDS.items()}},
        "notes": notes,
        "cases": cases,
    }


def _ratio_cell(value, width: int) -> str:
    return f"{value:>{width - 1}.1f}x" if value else f"{'-':>{width}}"


def bench_table(result: dict) -> str:
    """The benchmark as a text table.

    Per MatCap one row of median seconds per stage, the paper's time and
    paper/ours; at the paper's sizes a second row gives the paper's total
    over each stage (how many times the stage fits in the paper's time).
    """
    label_w = 34
    head = (
        f"{'size':>9}  {'MatCap':<{label_w}}"
        + "".join(f"{s:>9}" for s in STAGES)
        + f"{'paper':>8}{'paper/ours':>12}"
    )
    lines = [
        f"clmatcap bench on {result['device']}: median of {result['repeats']} run(s) after "
        f"{result['warmup']} warm-up, seconds; paper: {result['paper']['device']}"
        + ("" if result.get("fit_helper", True) else "; without the fit's helper process"),
        head,
        "-" * len(head),
    ]
    for case in result["cases"]:
        label = case["class"] or Path(case["file"]).name
        if len(label) > label_w:
            label = label[: label_w - 1] + "…"
        size = f"{case['width']}x{case['height']}"
        stages = "".join(f"{case['median_s'][s]:>9.3f}" for s in STAGES)
        paper = f"{case['paper_s']:>8.1f}" if case["paper_s"] else f"{'-':>8}"
        lines.append(
            f"{size:>9}  {label:<{label_w}}{stages}{paper}{_ratio_cell(case['paper_over_ours'], 12)}"
        )
        ratios = case.get("paper_over_stage")
        if ratios:
            cells = "".join(_ratio_cell(ratios[s], 9) for s in STAGES)
            lines.append(f"{'':>9}  {'  paper/stage':<{label_w}}{cells}")
    seconds = result["paper"]["seconds"]
    lines.append(
        "targets: "
        + ", ".join(
            f"{name} {factor:g}x ("
            + " / ".join(f"≤ {float(t) / factor:.2f} s at {size}²" for size, t in seconds.items())
            + ")"
            for name, factor in TARGETS.items()
        )
    )
    lines.extend(f"note: {note}" for note in result.get("notes", []))
    return "\n".join(lines)


__all__ = [
    "ART",
    "CLASSES",
    "GENERATED",
    "PAPER_DEVICE",
    "PAPER_SECONDS",
    "art_folder",
    "available_art",
    "bench_table",
    "generate",
    "run_bench",
    "write_case",
]
