"""The ``export-web`` and ``view`` commands: real-time shading outside clmatcap.

Registered on the main group with ``main.add_command(export_web)`` and
``main.add_command(view)``.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import click

from clmatcap.cli.params import cl_context, output_option, sidecar_argument, size_option

log = logging.getLogger(__name__)


class _Levels(click.ParamType):
    """Comma-separated roughness variances, starting at 0."""

    name = "D0,D1,..."

    def convert(self, value, param, ctx):
        if isinstance(value, tuple):
            return value
        from clmatcap.export.web import check_levels

        try:
            return check_levels(float(v) for v in str(value).split(","))
        except ValueError as exc:
            self.fail(str(exc), param, ctx)


LEVELS_OPTION = click.option(
    "--levels",
    type=_Levels(),
    default="0,0.01,0.03,0.1",
    show_default=True,
    help="Prefiltered roughness levels: variances Δ (rad²) added to each component's ν, as the "
    "roughness edit does; the first must be 0.",
)


@click.command("export-web")
@sidecar_argument
@output_option(
    "Folder to write NAME.web.json, NAME.{low,high}.exr, clmatcap.glsl and clmatcap-material.js.",
    folder=True,
)
@LEVELS_OPTION
@click.option(
    "--demo", is_flag=True, help="Also write index.html, a three.js page using the material, and three/."
)
@click.pass_context
def export_web(click_ctx, sidecar, output, levels, demo):
    """Write what a real-time engine needs: maps (half EXR), parameters (JSON) and the GLSL shader."""
    from clmatcap.edit.appearance import Appearance
    from clmatcap.export.web import export_web as write_web

    Appearance.load(sidecar)  # a wrong file is one InputError line before any device is opened
    for path in write_web(cl_context(click_ctx), sidecar, output, levels=levels, demo=demo):
        click.echo(str(path))


@click.command()
@click.argument("sidecars", nargs=-1, required=True, type=click.Path(path_type=Path, dir_okay=False))
@output_option("HTML page to write.  Default: NAME.view.html beside the first sidecar.", required=False)
@size_option(4096, "Canvas side in pixels.", default=512)
@LEVELS_OPTION
@click.option("--serve", is_flag=True, help="Also serve the page on http://127.0.0.1:PORT/ until Ctrl-C.")
@click.option(
    "--port",
    type=click.IntRange(0, 65535),
    default=0,
    show_default=True,
    help="Port for --serve (0: any free).",
)
@click.pass_context
def view(click_ctx, sidecars, output, size, levels, serve, port):
    """Write a self-contained interactive viewer page (WebGL2, works offline) for SIDECAR….

    The first decomposition is the one edited; the others are sources for
    mixing components.  The page exports its edit as the JSON that
    ``render --edit`` and ``bake --edit`` read.
    """
    from clmatcap.edit.appearance import Appearance
    from clmatcap.export.viewer import serve as serve_page
    from clmatcap.export.viewer import write_page

    for sidecar in sidecars:
        Appearance.load(sidecar)  # one InputError line naming a wrong file, before any device
    if output is None:
        first = sidecars[0]
        stem = first.name[:-5] if first.name.endswith(".json") else first.stem
        output = first.with_name(f"{stem}.view.html")
    page = write_page(cl_context(click_ctx), sidecars, output, levels=levels, size=size)
    click.echo(str(page))
    if serve:
        server = serve_page(page, port=port)
        click.echo(f"serving http://127.0.0.1:{server.server_address[1]}/ (Ctrl-C stops)")
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            pass
        finally:
            server.shutdown()


__all__ = ["export_web", "view"]
