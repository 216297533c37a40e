"""The commands that use a decomposition: ``render``, ``bake``, ``envmap`` and ``report`` (paper §5)."""

from __future__ import annotations

import logging
from pathlib import Path

import click

from clmatcap.cli.params import (
    absolute_paths_option,
    cl_context,
    edit_options,
    load_for_edit,
    naming_edits,
    output_option,
    sidecar_argument,
    size_option,
)

log = logging.getLogger(__name__)


# ------------------------------------------------------------------- render


@click.command()
@sidecar_argument
@output_option("Image to write: .png/.tif (8-bit sRGB with alpha) or .exr (linear, half float).")
@size_option(
    16384,
    "Side in pixels of the sphere or mesh render.  Default: the sphere at the input "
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
@edit_options(
    rotate_help="Rotate the lighting (both components), right-handed about the view-space axis "
    "x, y, z or X,Y,Z; repeatable, applied in order after --edit.",
    edit_help="JSON list of edits (rotate, color, intensity, roughness, silhouette, mix, paint, light, "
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
    from clmatcap.edit.edits import apply_edits
    from clmatcap.edit.render import render_normals, render_sphere
    from clmatcap.format.sidecar import frame_of
    from clmatcap.io.images import write_image

    if normals is not None and mesh is not None:
        raise click.UsageError("give --normals or --mesh, not both")
    suffix = output.suffix.lower()
    if suffix not in (".png", ".tif", ".tiff", ".exr"):
        raise click.BadParameter(f"{output}: use .png, .tif or .exr", param_hint="-o")
    edits, appearance, cl_ctx, base_dir = load_for_edit(click_ctx, sidecar, edit_file, rotations)
    with naming_edits(edit_file):
        edited = apply_edits(cl_ctx, appearance, edits, base_dir=base_dir)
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
        found = frame_of(appearance.sidecar)
        frame = Disk(*found) if found else Disk.inscribed(2 * appearance.low.size, 2 * appearance.low.size)
        image = render_sphere(cl_ctx, edited, disk=frame)
    output.parent.mkdir(parents=True, exist_ok=True)
    write_image(output, image)
    log.info("%s: rendered %dx%d px with %d edit(s)", output, image.shape[1], image.shape[0], len(edits))
    if save_as is not None:
        stem = save_as.name[:-5] if save_as.name.endswith(".json") else save_as.name
        edited.save(save_as.parent, stem)
        log.info("%s: edited decomposition written", save_as.parent / f"{stem}.json")


# --------------------------------------------------------------- bake, envmap, report


@click.command()
@sidecar_argument
@output_option(
    "MatCap to write: .png (8-bit sRGB, alpha 0 outside the disk), .jpg/.tif (8-bit sRGB, "
    "black outside), or .exr (a Blender studio-light MatCap: diffuse.* = low, specular.* = high)."
)
@size_option(16384, "Side in pixels.  Default: the input MatCap's disk diameter.")
@edit_options(
    rotate_help="Rotate the lighting (both components) about the view-space axis x, y, z or X,Y,Z; "
    "repeatable, applied in order after --edit.",
    edit_help="JSON list of edits (see `clmatcap render --help`); file names in it are relative to it.",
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
    from clmatcap.export.bake import IMAGE_SUFFIXES, bake_turntable
    from clmatcap.export.bake import bake as bake_one

    if output.suffix.lower() not in IMAGE_SUFFIXES + (".exr",):
        raise click.BadParameter(f"{output}: use {', '.join(IMAGE_SUFFIXES)} or .exr", param_hint="-o")
    edits, appearance, cl_ctx, base_dir = load_for_edit(click_ctx, sidecar, edit_file, rotations)
    with naming_edits(edit_file):
        if turntable:
            for path in bake_turntable(
                cl_ctx, appearance, output, turntable, size=size, edits=edits, base_dir=base_dir
            ):
                click.echo(str(path))
        else:
            click.echo(str(bake_one(cl_ctx, appearance, output, size=size, edits=edits, base_dir=base_dir)))


@click.command()
@sidecar_argument
@output_option("Lat-long (equirectangular) EXR to write, linear, half float.")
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
@edit_options(
    rotate_help="Rotate the lighting first (as for bake); repeatable.",
    edit_help="JSON list of edits applied first (rotation, colour, intensity, roughness, paint, ...).",
)
@click.pass_context
def envmap(click_ctx, sidecar, output, component, width, rotations, edit_file):
    """Write a decomposition's environment as a lat-long EXR for Blender and three.js.

    Top row = +y (up); centre column = +x; three quarters across = +z, the
    MatCap's centre: it faces three.js's default camera and, with Blender's
    world (X, Y, Z) = view (x, -z, y), the Front-view camera.
    """
    from clmatcap.export.envmap import envmap as write_env

    if output.suffix.lower() != ".exr":
        raise click.BadParameter(f"{output}: an environment map is written as .exr", param_hint="-o")
    if width is not None and width % 2:
        raise click.BadParameter(f"{width}: the width must be even", param_hint="--width")
    edits, appearance, cl_ctx, base_dir = load_for_edit(click_ctx, sidecar, edit_file, rotations)
    with naming_edits(edit_file):
        path = write_env(
            cl_ctx, appearance, output, component=component, width=width, edits=edits, base_dir=base_dir
        )
    click.echo(str(path))


@click.command()
@click.argument("outdir", type=click.Path(path_type=Path, file_okay=False, exists=True))
@output_option("The HTML page; thumbnails go to OUTPUT_STEM_files/ beside it unless --embed.")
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
@absolute_paths_option
@click.pass_context
def report(click_ctx, outdir, output, run_reports, thumb, rotate, embed, absolute_paths):
    """Write an HTML page with one row per converted MatCap found under OUTDIR, sortable by ν."""
    from clmatcap.edit.edits import parse_rotate
    from clmatcap.export.report import write_html_report

    try:
        parse_rotate(rotate)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--rotate") from None
    path = write_html_report(
        cl_context(click_ctx),
        outdir,
        output,
        run_reports=run_reports,
        thumb=thumb,
        rotate=rotate,
        embed=embed,
        absolute_paths=absolute_paths,
    )
    click.echo(str(path))
