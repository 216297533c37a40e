"""Command line: ``clmatcap convert``, ``estimate``, ``samples``, ``devices``.

A thin layer over the Python API; every error the user can fix comes out as
one line on stderr with a non-zero exit status, never a traceback.
"""

from __future__ import annotations

import json
import logging
import sys
import tempfile
from pathlib import Path

import click

from . import __version__
from .errors import ClmatcapError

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
            raise click.BadParameter(f"box {x0},{y0},{x1},{y1} is empty (end is exclusive)",
                                     param_hint=param_name)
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
@click.option("--device", metavar="SPEC", default=None,
              help="OpenCL device: P:D indices or part of its name (default: $PYOPENCL_CTX, "
                   "else the first device). `clmatcap devices` lists them.")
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
    from .device import get_context
    return get_context(click_ctx.obj["device"])


# ------------------------------------------------------------------ convert

@main.command()
@click.argument("inputs", nargs=-1, type=click.Path(path_type=Path))
@click.option("-o", "--output", "outdir", type=click.Path(path_type=Path, file_okay=False), required=True,
              help="Folder for NAME.low.exr, NAME.high.exr and NAME.json.")
@click.option("--opening", type=click.Choice(["blocks", "reference"]), default="blocks", show_default=True,
              help="Exact opening method: branch and bound over pixel blocks, or the O(M²) definition.")
@click.option("--size", "paraboloid_size", type=click.IntRange(8, 8192), default=None,
              help="Paraboloid half size S (maps are 2S × S).  Default: the disk's diameter.")
@click.option("--input-colorspace", "colorspace", type=click.Choice(["auto", "srgb", "linear"]),
              default="auto", show_default=True,
              help="Encoding of integer images; auto = the file's tag, sRGB when untagged.  EXR/HDR are linear.")
@click.option("--separate", is_flag=True,
              help="Run the opening even on EXRs that hold Blender's diffuse/specular layers.")
@click.option("--disk", type=DISK, default=None, help="The sphere's disk in pixels, CX,CY,R (default: detected).")
@click.option("--roi-low", "rois_low", type=BOX, multiple=True,
              help="ROI for the low component's variance, X0,Y0,X1,Y1 (end exclusive); repeatable.  "
                   "Default: found automatically.")
@click.option("--roi-high", "rois_high", type=BOX, multiple=True, help="ROI for the high component; repeatable.")
@click.option("--signal", type=click.Choice(["auto", "value", "derivative"]), default="auto", show_default=True,
              help="Signal whose variance signatures give ν: R, its θ-derivative R′, or the better of both.")
@click.option("--keep-layers", is_flag=True,
              help="Also write the MatCap-space components (NAME.low.matcap.exr, NAME.low.balanced.exr, ...).")
@click.pass_context
def convert(click_ctx, inputs, outdir, opening, paraboloid_size, colorspace, separate, disk,
            rois_low, rois_high, signal, keep_layers):
    """Decompose MatCap files into EXR pairs and JSON sidecars.

    With no INPUTS, converts clmatcap's built-in generated MatCap.
    """
    from .decompose import Settings, decompose, write_outputs

    settings = Settings(opening=opening, paraboloid_size=paraboloid_size, colorspace=colorspace,
                        separate=separate, disk=disk, rois_low=_check_boxes(rois_low, "--roi-low"),
                        rois_high=_check_boxes(rois_high, "--roi-high"), signal=signal)
    cl_ctx = _context(click_ctx)
    with tempfile.TemporaryDirectory(prefix="clmatcap-") as scratch:
        if not inputs:
            from .samples import write_builtin_samples
            inputs = write_builtin_samples(Path(scratch), names=["demo"])
            log.info("no input given: converting the built-in demo MatCap")
        failures = 0
        for path in inputs:
            try:
                dec = decompose(cl_ctx, path, settings=settings)
                write_outputs(dec, outdir, path.stem, keep_layers=keep_layers)
            except ClmatcapError as exc:
                failures += 1
                click.echo(f"clmatcap: error: {exc}", err=True)
    if failures:
        click_ctx.exit(1)


# ----------------------------------------------------------------- estimate

@main.command()
@click.argument("image", type=click.Path(path_type=Path))
@click.option("--roi", "rois", type=BOX, multiple=True,
              help="Pixel box X0,Y0,X1,Y1 (end exclusive) around a sharp feature; repeatable.  Default: automatic.")
@click.option("--signal", type=click.Choice(["auto", "value", "derivative"]), default="auto", show_default=True)
@click.option("--component", type=click.Choice(["full", "low", "high"]), default="full", show_default=True,
              help="Estimate on the image as it is, or on one of its separated components.")
@click.option("--input-colorspace", "colorspace", type=click.Choice(["auto", "srgb", "linear"]), default="auto")
@click.option("--disk", type=DISK, default=None, help="The sphere's disk in pixels, CX,CY,R.")
@click.option("--separate", is_flag=True, help="Separate layered EXRs by the opening too.")
@click.option("--plot", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Draw the variance signatures (as the paper's Fig. 4) into this PNG.")
@click.pass_context
def estimate(click_ctx, image, rois, signal, component, colorspace, disk, separate, plot):
    """Estimate a MatCap's filter parameters (α0, ν, µ) and print them as JSON."""
    from .estimate import estimate_component
    from .images import read_matcap
    from .separate import separate as split

    rois = _check_boxes(rois, "--roi")
    cl_ctx = _context(click_ctx)
    matcap = read_matcap(image, colorspace=colorspace, disk=disk, separate=separate)
    rgb, layers = matcap.nonnegative()
    if component == "full":
        target = rgb
    elif layers is not None:
        target = layers[0] if component == "low" else layers[1]
    else:
        parts = split(cl_ctx, rgb, matcap.disk)
        target = parts.low if component == "low" else parts.high
    result = estimate_component(cl_ctx, target, matcap.disk, rois=[list(b) for b in rois] or None,
                                signal=signal)
    data = result.to_json()
    data.update({"image": str(image), "component": component, "disk": matcap.disk.as_dict()})
    click.echo(json.dumps(data, indent=2))
    if plot is not None:
        from .plot import plot_signatures
        plot_signatures(result, plot, title=f"{image.name} ({component})")
        log.info("signatures drawn in %s", plot)


# ------------------------------------------------------------ small helpers

@main.command()
@click.argument("outdir", type=click.Path(path_type=Path, file_okay=False))
def samples(outdir):
    """Write clmatcap's built-in generated MatCaps (linear EXR) into OUTDIR."""
    from .samples import write_builtin_samples
    for path in write_builtin_samples(outdir):
        click.echo(str(path))


@main.command()
def devices():
    """List the OpenCL devices clmatcap can use, as P:D for --device."""
    from .device import list_devices
    for line in list_devices():
        click.echo(line)
