"""``clmatcap estimate``: a MatCap's filter parameters (α0, ν, µ) as JSON, as ``convert`` measures them."""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import click

from clmatcap.cli.params import (
    BOX,
    OPTION_NAMES,
    check_boxes,
    cl_context,
    decomposition_options,
    make_settings,
)
from clmatcap.errors import ClmatcapError, InputError

log = logging.getLogger(__name__)


def _require_matplotlib() -> None:
    """A usage error, before any work, when --plot cannot draw."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise click.UsageError("--plot needs matplotlib: pip install 'clmatcap[plot]'") from None


def _read(image: Path, settings):
    from clmatcap.io.images import read_matcap
    from clmatcap.validation.samples import BUILTIN

    if not image.exists() and image.suffix == ".exr" and image.stem in BUILTIN:
        raise InputError(f"{image}: no such file (`clmatcap samples` writes {image.name} into this folder)")

    return read_matcap(image, colorspace=settings.colorspace, disk=settings.disk, separate=settings.separate)


def check_boxes_in_disk(boxes, disk, option: str) -> None:
    """A usage error naming the option when a box lies outside the image or has no pixel in the disk.

    A pixel (i, j) is in the disk when its centre (i + 0.5, j + 0.5) is within r of the centre.
    """
    for x0, y0, x1, y1 in boxes:
        label = f"{x0},{y0},{x1},{y1}"
        if not (0 <= x0 < x1 <= disk.width and 0 <= y0 < y1 <= disk.height):
            raise click.BadParameter(
                f"box {label} is not inside the {disk.width}x{disk.height} image", param_hint=option
            )
        nx = min(max(disk.cx, x0 + 0.5), x1 - 0.5)
        ny = min(max(disk.cy, y0 + 0.5), y1 - 0.5)
        if math.hypot(nx - disk.cx, ny - disk.cy) >= disk.r:
            raise click.BadParameter(
                f"box {label} has no pixel inside the disk (cx={disk.cx:g}, cy={disk.cy:g}, r={disk.r:g})",
                param_hint=option,
            )


@click.command()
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
    from clmatcap.decompose.pipeline import analyse, estimator_of

    rois = check_boxes(rois, "--roi")
    if rois and component == "both":
        raise click.UsageError("--roi needs --component low, high or full (or use --roi-low / --roi-high)")
    if plot is not None and component == "both":
        raise click.UsageError("--plot needs --component low, high or full")
    rois_low = check_boxes(rois_low + (rois if component == "low" else ()), "--roi-low")
    rois_high = check_boxes(rois_high + (rois if component == "high" else ()), "--roi-high")
    if plot is not None:
        _require_matplotlib()
    settings = make_settings(
        {
            "opening": opening,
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
        },
        option_names=OPTION_NAMES,
    )
    matcap = _read(image, settings)
    boxes = {"--roi": rois, "--roi-low": rois_low, "--roi-high": rois_high}
    for option, option_boxes in boxes.items():
        check_boxes_in_disk(option_boxes, matcap.disk, option)
    try:
        if component == "full":
            est, disk = _estimate_full(
                cl_context(click_ctx), matcap, settings, [list(b) for b in rois] or None
            )
        else:
            result = analyse(cl_context(click_ctx), matcap, settings=settings)
    except ClmatcapError:
        raise
    except ValueError as exc:
        raise InputError(f"{image}: {exc}") from None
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
