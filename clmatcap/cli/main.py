"""Command line: ``clmatcap convert``, ``bench``, ``estimate``, ``samples``, ``devices``.

A thin layer over the Python API; every error the user can fix comes out as
one line on stderr with a non-zero exit status, never a traceback.
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import click

from clmatcap import __version__
from clmatcap.errors import ClmatcapError
from clmatcap.options import CHOICES, RIM_BAND_MAX

log = logging.getLogger("clmatcap")


# ---------------------------------------------------------------- parameters


class NumberList(click.ParamType):
    """Comma-separated numbers, e.g. ``--disk 256,256,240`` or ``--roi 10,20,30,40``."""

    def __init__(self, count: int, kind=float, what: str = "numbers"):
        self.count, self.kind, self.what = count, kind, what
        self.name = what

    def convert(self, value, param, ctx):
        if isinstance(value, tuple):
            return value
        parts = [p.strip() for p in str(value).split(",")]
        try:
            numbers = tuple(self.kind(p) for p in parts)
        except ValueError:
            self.fail(f"{value!r} is not {self.count} comma-separated {self.what}", param, ctx)
        if len(numbers) != self.count:
            self.fail(f"{value!r}: expected {self.count} comma-separated {self.what}", param, ctx)
        return numbers


DISK = NumberList(3, float, "numbers CX,CY,R")
BOX = NumberList(4, int, "integers X0,Y0,X1,Y1")


def _check_boxes(boxes, param_name: str):
    for x0, y0, x1, y1 in boxes:
        if x1 <= x0 or y1 <= y0:
            raise click.BadParameter(
                f"box {x0},{y0},{x1},{y1} is empty (end is exclusive)", param_hint=param_name
            )
    return tuple(boxes)


class FriendlyGroup(click.Group):
    """Turns ClmatcapError into one line on stderr, exit status 1."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except ClmatcapError as exc:
            click.echo(f"clmatcap: error: {exc}", err=True)
            ctx.exit(1)


def _setup_logging(verbose: int, quiet: bool) -> None:
    level = logging.WARNING if quiet else (logging.DEBUG if verbose > 1 else logging.INFO)
    if verbose == 0 and not quiet:
        level = logging.INFO
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger("clmatcap")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False


@click.group(cls=FriendlyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="clmatcap")
@click.option(
    "--device",
    metavar="SPEC",
    default=None,
    help="OpenCL device: P:D indices or part of its name (default: $PYOPENCL_CTX, "
    "else the first device). `clmatcap devices` lists them.",
)
@click.option("-v", "--verbose", count=True, help="More log output (-vv for debug).")
@click.option("-q", "--quiet", is_flag=True, help="Only warnings and errors.")
@click.pass_context
def main(ctx, device, verbose, quiet):
    """Decompose MatCaps into editable low/high-frequency dual paraboloid maps.

    A MatCap is an image of a lit sphere.  clmatcap splits it into a
    low-frequency (diffuse-like) and a high-frequency (specular-like)
    component, estimates each one's material filter (base colour, variance
    ν, warp slope µ) and unwarps each into a white-balanced dual paraboloid
    environment map, following Zubiaga et al., "MatCap Decomposition for
    Dynamic Appearance Manipulation" (EGSR 2015).
    """
    _setup_logging(verbose, quiet)
    ctx.obj = {"device": device, "quiet": quiet}


def _context(click_ctx):
    from clmatcap.opencl.device import get_context

    return get_context(click_ctx.obj["device"])


# ------------------------------------------------------------------ convert


def _given(click_ctx, name: str) -> bool:
    """Whether an option was set on the command line (or its environment variable), not defaulted."""
    from click.core import ParameterSource

    return click_ctx.get_parameter_source(name) in (ParameterSource.COMMANDLINE, ParameterSource.ENVIRONMENT)


def decomposition_options(command):
    """The options that shape a decomposition, shared by ``convert`` and ``estimate``.

    Both commands then accept the same settings, with the same help.
    """
    options = [
        click.option(
            "--opening",
            type=click.Choice(CHOICES["opening"]),
            default="robust",
            show_default=True,
            help="robust: the exact opening over trusted erosion sources (untrusted rim and dark specks "
            "left out); blocks: the paper's opening, exact branch and bound; reference: the paper's "
            "opening by its O(M²) definition.",
        ),
        click.option(
            "--rim-band",
            "rim_band",
            type=click.FloatRange(0, RIM_BAND_MAX),
            default=None,
            metavar="PX",
            help="Leave this many pixels of the rim out of the erosion, the estimate and the maps.  "
            "Default: the dark anti-aliased or outlined rim found on the image, if any.",
        ),
        click.option(
            "--working-space",
            "working_space",
            type=click.Choice(CHOICES["working_space"]),
            default="linear",
            show_default=True,
            help="Decompose linear light, or sRGB-encoded values as the paper's authors did (the renderer "
            "decodes the sum).",
        ),
        click.option(
            "--denoise",
            type=click.Choice(CHOICES["denoise"]),
            default="auto",
            show_default=True,
            help="auto: smooth JPEG inputs by a 0.7 px Gaussian first (its block noise would spread over "
            "the maps); off: never.",
        ),
        click.option(
            "--input-colorspace",
            "colorspace",
            type=click.Choice(CHOICES["colorspace"]),
            default="auto",
            show_default=True,
            help="Encoding of integer images; auto = the file's tag, sRGB when untagged.  EXR/HDR "
            "are linear.",
        ),
        click.option(
            "--separate",
            is_flag=True,
            help="Run the opening even on EXRs that hold Blender's diffuse/specular layers.",
        ),
        click.option(
            "--disk",
            type=DISK,
            default=None,
            help="The sphere's disk in pixels, CX,CY,R (default: detected).",
        ),
        click.option(
            "--roi-low",
            "rois_low",
            type=BOX,
            multiple=True,
            help="ROI for the low component's variance, X0,Y0,X1,Y1 (end exclusive); repeatable: ν is "
            "then read from the paper's variance signatures in it.  Default: the fit of the paper's "
            "filter model over the whole disk.",
        ),
        click.option(
            "--roi-high", "rois_high", type=BOX, multiple=True, help="ROI for the high component; repeatable."
        ),
        click.option(
            "--signal",
            type=click.Choice(CHOICES["signal"]),
            default="auto",
            show_default=True,
            help="Signal whose variance signatures give ν in user ROIs: R, its θ-derivative R′, "
            "or per box the one that fits the feature.",
        ),
        click.option(
            "--signal-low",
            "signal_low",
            type=click.Choice(CHOICES["signal_low"]),
            default=None,
            help="--signal for the low component only.",
        ),
        click.option(
            "--signal-high",
            "signal_high",
            type=click.Choice(CHOICES["signal_high"]),
            default=None,
            help="--signal for the high component only.",
        ),
    ]
    for option in reversed(options):
        command = option(command)
    return command


@main.command()
@click.argument("inputs", nargs=-1, type=click.Path(path_type=Path))
@click.option(
    "-o",
    "--output",
    "outdir",
    type=click.Path(path_type=Path, file_okay=False),
    default=None,
    help="Folder for NAME.low.exr, NAME.high.exr and NAME.json.  Input folders are mirrored "
    "below it.  Required unless the manifest names one (then this overrides it).",
)
@decomposition_options
@click.option(
    "--size",
    "paraboloid_size",
    type=click.IntRange(8, 8192),
    default=None,
    help="Paraboloid half size S (maps are 2S × S).  Default: the disk's diameter.",
)
@click.option(
    "--keep-layers",
    is_flag=True,
    help="Also write the MatCap-space components (NAME.low.matcap.exr, NAME.low.balanced.exr, ...).",
)
@click.option(
    "-m",
    "--manifest",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="A TOML job (see manifests/): inputs, output folder, defaults, per-file overrides.  "
    "Options given here override its defaults.",
)
@click.option(
    "-j",
    "--jobs",
    type=click.IntRange(1, 1024),
    default=None,
    help="Worker processes, each with its own OpenCL context (default: the cores; 1 converts in "
    "this process).  With --scheduler: files in flight (default: the cluster's threads).",
)
@click.option("--force", is_flag=True, help="Convert even files whose outputs are current.")
@click.option(
    "--scheduler",
    metavar="tcp://HOST:PORT",
    default=None,
    help="Run on a Dask distributed cluster (pip install 'clmatcap[dask]'); the workers must "
    "see the same paths.",
)
@click.option(
    "--report",
    "report_path",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="Write the run's report (JSON: per-file status, stage timings, ν and µ, totals) here.",
)
@click.option(
    "--json", "as_json", is_flag=True, help="Print the report as JSON on stdout instead of the summary."
)
@click.option(
    "-q", "--quiet", is_flag=True, help="No progress, no per-file lines, no summary: only failures."
)
@click.option(
    "--report-html",
    "report_html",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="After the run, write the HTML library report of OUTDIR here (as `clmatcap report`).",
)
@click.pass_context
def convert(
    click_ctx,
    inputs,
    outdir,
    opening,
    rim_band,
    working_space,
    denoise,
    paraboloid_size,
    colorspace,
    separate,
    disk,
    rois_low,
    rois_high,
    signal,
    signal_low,
    signal_high,
    keep_layers,
    manifest,
    jobs,
    force,
    scheduler,
    report_path,
    as_json,
    quiet,
    report_html,
):
    """Decompose MatCap files into EXR pairs and JSON sidecars.

    INPUTS are files, folders (walked recursively for every image format
    OpenImageIO reads) or globs.  Files whose outputs are current (same
    source hash, tool version and settings) are skipped, so an interrupted
    run is finished by running it again.  Exit status: 0 when every file was
    converted or skipped, 1 when some failed, 2 on a usage error, 130 when
    interrupted.

    With no INPUTS, converts clmatcap's built-in generated MatCap.
    """
    from clmatcap.batch.manifest import ManifestError, load_manifest
    from clmatcap.batch.runner import discover, make_executor, plan_jobs, run_batch, summary_table
    from clmatcap.decompose.pipeline import Settings

    if quiet or click_ctx.obj.get("quiet"):
        logging.getLogger("clmatcap").setLevel(logging.WARNING)
    rois_low = _check_boxes(rois_low, "--roi-low")
    rois_high = _check_boxes(rois_high, "--roi-high")
    values = {
        "opening": opening,
        "paraboloid_size": paraboloid_size,
        "colorspace": colorspace,
        "separate": separate,
        "disk": disk,
        "rois_low": rois_low,
        "rois_high": rois_high,
        "signal": signal,
        "signal_low": signal_low,
        "signal_high": signal_high,
        "rim_band": rim_band,
        "working_space": working_space,
        "denoise": denoise,
    }
    if manifest is not None and inputs:
        raise click.UsageError("give INPUTS or --manifest, not both")

    job_file = None
    if manifest is not None:
        try:
            job_file = load_manifest(manifest)
        except ManifestError as exc:
            click.echo(f"clmatcap: error: {exc}", err=True)
            click_ctx.exit(2)
        outdir = outdir if outdir is not None else job_file.output
        if outdir is None:
            raise click.UsageError(f"{manifest} names no output folder: give -o/--output")
        explicit = {k: v for k, v in values.items() if _given(click_ctx, k)}
        base = Settings(**{**job_file.defaults, **explicit})
        keep_layers = keep_layers if _given(click_ctx, "keep_layers") else job_file.keep_layers
    else:
        if outdir is None:
            raise click.UsageError("Missing option '-o' / '--output'.")
        base = Settings(**values)

    sources = []
    if job_file is not None:
        sources = discover([p for p, _ in job_file.inputs], outdir=outdir, exclude=job_file.excluded)
        if job_file.builtin:
            sources = (
                _builtin_sources(outdir, None if job_file.builtin is True else job_file.builtin) + sources
            )
    elif inputs:
        sources = discover(inputs, outdir=outdir)
    else:
        sources = _builtin_sources(outdir, ["demo"])
        log.info("no input given: converting the built-in demo MatCap")
    if not sources:
        log.warning("no input files found")

    def settings_for(path):
        if job_file is None:
            return base, False, None
        return job_file.settings_for(path, base)

    try:
        planned = plan_jobs(sources, outdir, settings_for)
    except ManifestError as exc:
        click.echo(f"clmatcap: error: {exc}", err=True)
        click_ctx.exit(2)
    for job in planned:
        job.keep_layers = keep_layers
    if job_file is not None:
        for rule in job_file.unused_rules([s.path for s in sources]):
            log.warning(
                "%s:%s: [[file]] path %s matches no input", job_file.path, rule.line, ", ".join(rule.patterns)
            )

    device = click_ctx.obj["device"]
    device_label = None
    if scheduler is None:
        from clmatcap.opencl.device import find_device

        found = find_device(device)  # fail here, once, rather than in every worker
        device_label = f"{found.name.strip()} ({found.platform.name.strip()})"

    def executor_factory(count):
        return make_executor(jobs=jobs, scheduler=scheduler, device=device, todo=count)

    try:
        report = run_batch(
            planned,
            executor_factory,
            force=force,
            progress=False if quiet else None,
            window=jobs if scheduler else None,
            output=outdir,
            manifest=job_file.path if job_file else None,
            device=device_label,
        )
    except KeyboardInterrupt:  # a second Ctrl-C: no report, but the outputs written are whole
        click.echo("clmatcap: aborted; rerun the same command to finish the job", err=True)
        click_ctx.exit(130)
    if report_path is not None:
        from clmatcap.format.sidecar import write_json_atomic

        report_path.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(report_path, report)
    if as_json:
        click.echo(json.dumps(report, indent=2))
    elif not quiet:
        click.echo(summary_table(report))
    if report_html is not None:
        from clmatcap.export.report import write_html_report

        Path(outdir).mkdir(parents=True, exist_ok=True)  # a run that converted nothing made no folder
        write_html_report(
            _context(click_ctx),
            outdir,
            report_html,
            run_reports=[report_path] if report_path is not None else [report],
        )
    totals = report["totals"]
    if totals["interrupted"]:
        click_ctx.exit(130)
    if totals["failed"]:
        click_ctx.exit(1)


def _builtin_sources(outdir: Path, names):
    """clmatcap's generated MatCaps, kept in OUTDIR/.sources so that reruns can skip them."""
    from clmatcap.batch.runner import builtin_sources

    try:
        return builtin_sources(Path(outdir) / ".sources", names)
    except ValueError as exc:  # an unknown name in a manifest's `builtin`
        raise click.UsageError(str(exc)) from exc


# -------------------------------------------------------------------- bench


@main.command()
@click.argument("files", nargs=-1, type=click.Path(path_type=Path, exists=True, dir_okay=False))
@click.option(
    "--sizes",
    default="400,800",
    show_default=True,
    help="Sizes of the generated MatCaps, comma-separated pixels (ignored with FILES).",
)
@click.option(
    "--classes",
    default=None,
    help="Generated MatCap classes, comma-separated (default: all of "
    "sharp-noisy-8-bit, smooth, pure-diffuse, constant).",
)
@click.option(
    "--repeats",
    type=click.IntRange(1, 1000),
    default=3,
    show_default=True,
    help="Timed runs per MatCap, after one warm-up run; medians are reported.",
)
@click.option(
    "--opening",
    type=click.Choice(CHOICES["opening"]),
    default="robust",
    show_default=True,
    help="Opening method, as for convert.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the results as JSON instead of the table.")
@click.pass_context
def bench(click_ctx, files, sizes, classes, repeats, opening, as_json):
    """Time the whole decomposition against the paper's figures.

    Converts generated MatCaps (400² and 800² by default, of every class) or
    the given FILES end to end (read, separate, estimate, unwarp, inpaint,
    write) in this warm process, several times each, and prints the median
    time of every stage beside the paper's 2 s (400²) and 6 s (800²) on a
    GeForce GTX 555, as paper/ours ratios.
    """
    from clmatcap.decompose.pipeline import Settings
    from clmatcap.validation.bench import CLASSES, bench_table, run_bench

    try:
        size_list = [int(s) for s in sizes.split(",") if s.strip()]
    except ValueError:
        raise click.BadParameter(
            f"{sizes!r} is not a comma-separated list of pixel sizes", param_hint="--sizes"
        ) from None
    if not size_list or any(not 16 <= s <= 8192 for s in size_list):
        raise click.BadParameter("sizes must be within 16..8192", param_hint="--sizes")
    class_list = [c.strip() for c in classes.split(",") if c.strip()] if classes else list(CLASSES)
    unknown = [c for c in class_list if c not in CLASSES]
    if unknown:
        raise click.BadParameter(
            f"unknown class {', '.join(unknown)} (choose from {', '.join(CLASSES)})", param_hint="--classes"
        )
    result = run_bench(
        _context(click_ctx),
        files=list(files),
        sizes=size_list,
        classes=class_list,
        repeats=repeats,
        settings=Settings(opening=opening),
    )
    click.echo(json.dumps(result, indent=2) if as_json else bench_table(result))


# ----------------------------------------------------------------- estimate


@main.command()
@click.argument("image", type=click.Path(path_type=Path))
@click.option(
    "--component",
    type=click.Choice(["both", "low", "high", "full"]),
    default="both",
    show_default=True,
    help="Print both components' parameters, or one component's; full: measure the image itself, "
    "unseparated, by the paper's variance signatures (as for its Fig. 5).",
)
@click.option(
    "--roi",
    "rois",
    type=BOX,
    multiple=True,
    help="Pixel box X0,Y0,X1,Y1 (end exclusive) around a sharp feature of --component low or high; "
    "repeatable.  Default: the forward-model fit over the whole disk.",
)
@decomposition_options
@click.option(
    "--plot",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="Draw the variance signatures of --component's ROIs (as the paper's Fig. 4) into this PNG.",
)
@click.pass_context
def estimate(
    click_ctx,
    image,
    component,
    rois,
    rois_low,
    rois_high,
    signal,
    signal_low,
    signal_high,
    opening,
    rim_band,
    working_space,
    denoise,
    colorspace,
    disk,
    separate,
    plot,
):
    """Estimate a MatCap's filter parameters (α0, ν, µ) and print them as JSON.

    This runs exactly what ``convert`` runs before it writes maps (the same
    separation, trusted pixels, estimator and verdicts), so for the same
    options both give the same numbers.
    """
    from clmatcap.decompose.pipeline import Settings, analyse, estimator_of

    rois = _check_boxes(rois, "--roi")
    if rois and component == "both":
        raise click.UsageError("--roi needs --component low, high or full (or use --roi-low / --roi-high)")
    if plot is not None and component == "both":
        raise click.UsageError("--plot needs --component low, high or full")
    rois_low = _check_boxes(rois_low + (rois if component == "low" else ()), "--roi-low")
    rois_high = _check_boxes(rois_high + (rois if component == "high" else ()), "--roi-high")
    if plot is not None:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise click.UsageError("--plot needs matplotlib: pip install 'clmatcap[plot]'") from None
    try:
        settings = Settings(
            opening=opening,
            colorspace=colorspace,
            separate=separate,
            disk=disk,
            rois_low=rois_low,
            rois_high=rois_high,
            signal=signal,
            signal_low=signal_low,
            signal_high=signal_high,
            rim_band=rim_band,
            working_space=working_space,
            denoise=denoise,
        )
        if component == "full":
            est, disk = _estimate_full(_context(click_ctx), image, settings, [list(b) for b in rois] or None)
        else:
            result = analyse(_context(click_ctx), image, settings=settings)
    except ValueError as exc:
        raise ClmatcapError(f"{image}: {exc}") from None
    if component == "full":
        data = {
            **est.to_json(),
            "estimator": "signatures",
            "image": str(image),
            "component": "full",
            "disk": disk.as_dict(),
        }
        click.echo(json.dumps(data, indent=2))
        _plot(est, plot, image, component)
        return

    def one(name: str) -> dict:
        data = result.estimates[name].to_json()
        data["estimator"] = estimator_of(result.estimates[name])
        data["quality"] = result.verdicts[name].to_json()
        return data

    header = {"image": str(image), "disk": result.matcap.disk.as_dict(), "origin": result.origin}
    if component == "both":
        from clmatcap.decompose.quality import combine

        data = {**header, "low": one("low"), "high": one("high"), "quality": combine(result.verdicts)}
    else:
        data = {**one(component), **header, "component": component}
    click.echo(json.dumps(data, indent=2))
    if component != "both":
        _plot(result.estimates[component], plot, image, component)


def _estimate_full(cl_ctx, image, settings, rois):
    """The paper's signatures on the unseparated image, with the input and clamp mask that convert uses."""
    from clmatcap.decompose.estimate import estimate_component
    from clmatcap.decompose.pipeline import prepared_input, trust_map, untrusted_pixels

    matcap, rgb, _, _ = prepared_input(image, settings)
    trust = trust_map(rgb, matcap.disk, untrusted_pixels(rgb, matcap.disk, settings))
    est = estimate_component(
        cl_ctx, rgb, matcap.disk, rois=rois, signal=settings.signal, saturated=trust.saturated
    )
    return est, matcap.disk


def _plot(est, plot, image, component) -> None:
    if plot is None:
        return
    if est.signatures is None:
        raise ClmatcapError(
            f"{image}: no signatures to draw: the {component} component's ν comes from the "
            "forward-model fit; give --roi to measure signatures"
        )
    from clmatcap.export.plot import plot_signatures

    plot_signatures(est, plot, title=f"{image.name} ({component})")
    log.info("signatures drawn in %s", plot)


# ------------------------------------------------------------ small helpers


@main.command()
@click.argument("outdir", type=click.Path(path_type=Path, file_okay=False))
def samples(outdir):
    """Write clmatcap's built-in generated MatCaps (linear EXR) into OUTDIR."""
    from clmatcap.validation.samples import write_builtin_samples

    for path in write_builtin_samples(outdir):
        click.echo(str(path))


@main.command()
def devices():
    """List the OpenCL devices clmatcap can use, as P:D for --device."""
    from clmatcap.opencl.device import list_devices

    for line in list_devices():
        click.echo(line)


# ------------------------------------------------------------------- render


@main.command()
@click.argument("sidecar", type=click.Path(path_type=Path, dir_okay=False))
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path, dir_okay=False),
    required=True,
    help="Image to write: .png/.tif (8-bit sRGB with alpha) or .exr (linear, half float).",
)
@click.option(
    "--size",
    type=click.IntRange(8, 16384),
    default=None,
    help="Side in pixels of the sphere or mesh render.  Default: the sphere at the input "
    "MatCap's size and disk; 512 for meshes.  Normal maps render at their own size.",
)
@click.option(
    "--normals",
    type=click.Path(path_type=Path, dir_okay=False, exists=True),
    default=None,
    help="Render a screen-space normal map (EXR: n; PNG/TIFF/JPEG: 0.5 n + 0.5; mask from alpha).",
)
@click.option(
    "--mesh",
    default=None,
    metavar="FILE.obj|FILE.ply|demo:knot|demo:blob",
    help="Render a triangle mesh, rasterised orthographically with smooth shading.",
)
@click.option(
    "--rotate",
    "rotations",
    multiple=True,
    metavar="AXIS=DEG",
    help="Rotate the lighting (both components), right-handed about the view-space axis "
    "x, y, z or X,Y,Z; repeatable, applied in order after --edit.",
)
@click.option(
    "--edit",
    "edit_file",
    type=click.Path(path_type=Path, dir_okay=False, exists=True),
    default=None,
    help="JSON list of edits (rotate, color, intensity, roughness, silhouette, mix, paint, light, "
    "texture); file names in it are relative to it.",
)
@click.option(
    "--save-as",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="Also write the edited decomposition as STEM.json + STEM.{low,high}.exr.",
)
@click.pass_context
def render(click_ctx, sidecar, output, size, normals, mesh, rotations, edit_file, save_as):
    """Render a decomposition: the sphere, a normal map or a mesh, with edits (paper §5)."""
    from clmatcap.conventions import Disk
    from clmatcap.edit.appearance import Appearance
    from clmatcap.edit.edits import apply_edits, load_edits, parse_rotate
    from clmatcap.edit.render import render_normals, render_sphere
    from clmatcap.io.images import write_image

    if normals is not None and mesh is not None:
        raise click.UsageError("give --normals or --mesh, not both")
    suffix = output.suffix.lower()
    if suffix not in (".png", ".tif", ".tiff", ".exr"):
        raise click.BadParameter(f"{output}: use .png, .tif or .exr", param_hint="-o")
    edits = load_edits(edit_file) if edit_file is not None else []
    try:
        edits = edits + [parse_rotate(spec) for spec in rotations]
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--rotate") from None
    # The sidecar first: a wrong file (an image, a hostile sidecar) is one InputError line naming it,
    # which FriendlyGroup prints, and needs no OpenCL device to say so.
    appearance = Appearance.load(sidecar)
    cl_ctx = _context(click_ctx)
    try:
        edited = apply_edits(
            cl_ctx, appearance, edits, base_dir=edit_file.parent if edit_file is not None else None
        )
    except ValueError as exc:
        where = edit_file if edit_file is not None else "--rotate"
        click.echo(f"clmatcap: error: {where}: {exc}", err=True)
        click_ctx.exit(2)
    if normals is not None:
        from clmatcap.io.normalmap import read_normal_map

        n, mask = read_normal_map(normals)
        image = render_normals(cl_ctx, edited, n, mask)
    elif mesh is not None:
        from clmatcap.io.mesh import demo_mesh, load_mesh, rasterize_normals

        if mesh.startswith("demo:"):
            try:
                vertices, faces = demo_mesh(mesh[5:])
            except ValueError as exc:
                raise click.BadParameter(str(exc), param_hint="--mesh") from None
        else:
            if not Path(mesh).is_file():
                raise click.BadParameter(f"{mesh}: file not found", param_hint="--mesh")
            vertices, faces = load_mesh(mesh)
        n, mask = rasterize_normals(vertices, faces, size=size or 512)
        image = render_normals(cl_ctx, edited, n, mask)
    elif size is not None:
        image = render_sphere(cl_ctx, edited, size)
    else:
        source, disk = appearance.sidecar.get("source", {}), appearance.sidecar.get("disk", {})
        try:
            frame = Disk(
                float(disk["cx"]),
                float(disk["cy"]),
                float(disk["r"]),
                int(source["width"]),
                int(source["height"]),
            )
        except (KeyError, TypeError, ValueError):
            frame = Disk.inscribed(2 * appearance.low.size, 2 * appearance.low.size)
        image = render_sphere(cl_ctx, edited, disk=frame)
    output.parent.mkdir(parents=True, exist_ok=True)
    write_image(output, image)
    log.info("%s: rendered %dx%d px with %d edit(s)", output, image.shape[1], image.shape[0], len(edits))
    if save_as is not None:
        stem = save_as.name[:-5] if save_as.name.endswith(".json") else save_as.name
        edited.save(save_as.parent, stem)
        log.info("%s: edited decomposition written", save_as.parent / f"{stem}.json")


# --------------------------------------------------------------- bake, envmap, report (issue 5)


def _edits_from_options(edit_file, rotations) -> list:
    """The --edit file's edits, then one rotate edit per --rotate (as ``render`` does)."""
    from clmatcap.edit.edits import load_edits, parse_rotate

    edits = load_edits(edit_file) if edit_file is not None else []
    try:
        return edits + [parse_rotate(spec) for spec in rotations]
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--rotate") from None


@main.command()
@click.argument("sidecar", type=click.Path(path_type=Path, dir_okay=False))
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path, dir_okay=False),
    required=True,
    help="MatCap to write: .png (8-bit sRGB, alpha 0 outside the disk), .jpg/.tif (8-bit sRGB, "
    "black outside), or .exr (a Blender studio-light MatCap: diffuse.* = low, specular.* = high).",
)
@click.option(
    "--size",
    type=click.IntRange(8, 16384),
    default=None,
    help="Side in pixels.  Default: the input MatCap's disk diameter.",
)
@click.option(
    "--rotate",
    "rotations",
    multiple=True,
    metavar="AXIS=DEG",
    help="Rotate the lighting (both components) about the view-space axis x, y, z or X,Y,Z; "
    "repeatable, applied in order after --edit.",
)
@click.option(
    "--edit",
    "edit_file",
    type=click.Path(path_type=Path, dir_okay=False, exists=True),
    default=None,
    help="JSON list of edits (see `clmatcap render --help`); file names in it are relative to it.",
)
@click.option(
    "--turntable",
    type=click.IntRange(1, 3600),
    default=None,
    metavar="K",
    help="Write K frames OUT_0000.ext … of the lighting turning about the vertical axis, 360/K "
    "degrees apart, and OUT.gif when OpenImageIO writes GIF.",
)
@click.pass_context
def bake(click_ctx, sidecar, output, size, rotations, edit_file, turntable):
    """Bake a decomposition (edited, rotated) back into a MatCap other tools read as it is."""
    from clmatcap.edit.appearance import Appearance
    from clmatcap.export.bake import IMAGE_SUFFIXES, bake_turntable
    from clmatcap.export.bake import bake as bake_one

    if output.suffix.lower() not in IMAGE_SUFFIXES + (".exr",):
        raise click.BadParameter(f"{output}: use {', '.join(IMAGE_SUFFIXES)} or .exr", param_hint="-o")
    edits = _edits_from_options(edit_file, rotations)
    # The sidecar first: a wrong file (an image, a hostile sidecar) is one InputError line naming it,
    # which FriendlyGroup prints, and needs no OpenCL device to say so.
    appearance = Appearance.load(sidecar)
    cl_ctx = _context(click_ctx)
    base_dir = edit_file.parent if edit_file is not None else None
    try:
        if turntable:
            for path in bake_turntable(
                cl_ctx, appearance, output, turntable, size=size, edits=edits, base_dir=base_dir
            ):
                click.echo(str(path))
        else:
            click.echo(str(bake_one(cl_ctx, appearance, output, size=size, edits=edits, base_dir=base_dir)))
    except ValueError as exc:
        click.echo(f"clmatcap: error: {edit_file if edit_file is not None else '--rotate'}: {exc}", err=True)
        click_ctx.exit(2)


@main.command()
@click.argument("sidecar", type=click.Path(path_type=Path, dir_okay=False))
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path, dir_okay=False),
    required=True,
    help="Lat-long (equirectangular) EXR to write, linear, half float.",
)
@click.option(
    "--component",
    type=click.Choice(["low", "high", "both"]),
    default="both",
    show_default=True,
    help="One component's environment (times its α0), or their sum.",
)
@click.option(
    "--width",
    type=click.IntRange(4, 32768),
    default=None,
    help="Width W in pixels (even; height W/2).  Default: a power of two ≥ π·S.",
)
@click.option(
    "--rotate",
    "rotations",
    multiple=True,
    metavar="AXIS=DEG",
    help="Rotate the lighting first (as for bake); repeatable.",
)
@click.option(
    "--edit",
    "edit_file",
    type=click.Path(path_type=Path, dir_okay=False, exists=True),
    default=None,
    help="JSON list of edits applied first (rotation, colour, intensity, roughness, paint, ...).",
)
@click.pass_context
def envmap(click_ctx, sidecar, output, component, width, rotations, edit_file):
    """Write a decomposition's environment as a lat-long EXR for Blender and three.js.

    Top row = +y (up); centre column = +x; three quarters across = +z, the
    MatCap's centre: it faces three.js's default camera and, with Blender's
    world (X, Y, Z) = view (x, -z, y), the Front-view camera.
    """
    from clmatcap.edit.appearance import Appearance
    from clmatcap.export.envmap import envmap as write_env

    if output.suffix.lower() != ".exr":
        raise click.BadParameter(f"{output}: an environment map is written as .exr", param_hint="-o")
    if width is not None and width % 2:
        raise click.BadParameter(f"{width}: the width must be even", param_hint="--width")
    edits = _edits_from_options(edit_file, rotations)
    # The sidecar first: a wrong file (an image, a hostile sidecar) is one InputError line naming it,
    # which FriendlyGroup prints, and needs no OpenCL device to say so.
    appearance = Appearance.load(sidecar)
    cl_ctx = _context(click_ctx)
    try:
        path = write_env(
            cl_ctx,
            appearance,
            output,
            component=component,
            width=width,
            edits=edits,
            base_dir=edit_file.parent if edit_file is not None else None,
        )
    except ValueError as exc:
        click.echo(f"clmatcap: error: {edit_file if edit_file is not None else '--rotate'}: {exc}", err=True)
        click_ctx.exit(2)
    click.echo(str(path))


@main.command()
@click.argument("outdir", type=click.Path(path_type=Path, file_okay=False, exists=True))
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path, dir_okay=False),
    required=True,
    help="The HTML page; thumbnails go to OUTPUT_STEM_files/ beside it unless --embed.",
)
@click.option(
    "--run-report",
    "run_reports",
    type=click.Path(path_type=Path, dir_okay=False, exists=True),
    multiple=True,
    help="A run report (convert --report) whose failures to list; repeatable.  Run "
    "reports found under OUTDIR are read too.",
)
@click.option(
    "--thumb", type=click.IntRange(16, 1024), default=128, show_default=True, help="Thumbnail side in pixels."
)
@click.option(
    "--rotate",
    default="y=60",
    show_default=True,
    metavar="AXIS=DEG",
    help="The lighting rotation of the re-rendered column.",
)
@click.option("--embed", is_flag=True, help="Embed the thumbnails as data URIs: one file, larger.")
@click.pass_context
def report(click_ctx, outdir, output, run_reports, thumb, rotate, embed):
    """Write an HTML page with one row per converted MatCap found under OUTDIR, sortable by ν."""
    from clmatcap.edit.edits import parse_rotate
    from clmatcap.export.report import write_html_report

    try:
        parse_rotate(rotate)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--rotate") from None
    path = write_html_report(
        _context(click_ctx), outdir, output, run_reports=run_reports, thumb=thumb, rotate=rotate, embed=embed
    )
    click.echo(str(path))
