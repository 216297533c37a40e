"""Small commands: ``bench`` (timings against the paper), ``samples`` and ``devices``."""

from __future__ import annotations

import json
from pathlib import Path

import click

from clmatcap.cli.params import cl_context
from clmatcap.settings import CHOICES


@click.command()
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
    help="MatCap classes, comma-separated (default: all generated classes, sharp-noisy-8-bit, smooth, "
    "rough-clay, pure-diffuse, constant, and the art: classes found in the real-art folder).",
)
@click.option(
    "--art",
    type=click.Path(path_type=Path, file_okay=False),
    default=None,
    help="Folder of the real-art MatCaps (default: ../shared/matcaps beside the repository, or "
    "$CLMATCAP_ART); art: classes whose file is absent are skipped with a note.",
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
def bench(click_ctx, files, sizes, classes, art, repeats, opening, as_json):
    """Time the whole decomposition against the paper's figures.

    Converts generated MatCaps (400² and 800² by default, of every class) or
    the given FILES end to end (read, separate, estimate, unwarp, inpaint,
    write) in this warm process, several times each, and prints the median
    time of every stage beside the paper's 2 s (400²) and 6 s (800²) on a
    GeForce GTX 555, as paper/ours ratios.
    """
    from clmatcap.settings import Settings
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
        cl_context(click_ctx),
        files=list(files),
        sizes=size_list,
        classes=class_list,
        repeats=repeats,
        settings=Settings(opening=opening),
        art=art,
    )
    click.echo(json.dumps(result, indent=2) if as_json else bench_table(result))


@click.command()
@click.argument("outdir", type=click.Path(path_type=Path, file_okay=False), default=Path("."), required=False)
def samples(outdir):
    """Write clmatcap's built-in generated MatCaps (linear EXR: demo.exr, ...) into OUTDIR (default: here)."""
    from clmatcap.validation.samples import write_builtin_samples

    for path in write_builtin_samples(outdir):
        click.echo(str(path))


@click.command()
def devices():
    """List the OpenCL devices clmatcap can use, as P:D for --device."""
    from clmatcap.opencl.device import list_devices

    for line in list_devices():
        click.echo(line)
