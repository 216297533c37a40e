"""Option types and option sets the commands share, and the settings they build."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import click

from clmatcap.errors import EditError, InputError, SettingsError
from clmatcap.io.images import MAX_PIXELS_ENV
from clmatcap.settings import CHOICES, RIM_BAND_MAX, Settings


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


def check_boxes(boxes, param_name: str) -> tuple:
    """The boxes, or a usage error naming the option when one is empty (the end is exclusive)."""
    for x0, y0, x1, y1 in boxes:
        if x1 <= x0 or y1 <= y0:
            raise click.BadParameter(
                f"box {x0},{y0},{x1},{y1} is empty (end is exclusive)", param_hint=param_name
            )
    return tuple(boxes)


def given(click_ctx, name: str) -> bool:
    """Whether an option was set on the command line (or its environment variable), not defaulted."""
    from click.core import ParameterSource

    return click_ctx.get_parameter_source(name) in (ParameterSource.COMMANDLINE, ParameterSource.ENVIRONMENT)


def make_settings(values: dict, *, option_names: dict | None = None) -> Settings:
    """:class:`Settings` from option values; a wrong value is a usage error naming the option.

    Parameters
    ----------
    values : dict
        Settings field -> value.
    option_names : dict, optional
        Settings field -> the option that set it (for the message).
    """
    try:
        return Settings(**values)
    except SettingsError as exc:
        name = str(exc).split(" ", 1)[0].rstrip(":")
        hint = (option_names or {}).get(name, "--" + name.replace("_", "-"))
        raise click.BadParameter(str(exc), param_hint=hint) from None


def cl_context(click_ctx):
    """The OpenCL context of the device the group's ``--device`` chose (the default one when none)."""
    from clmatcap.opencl.device import get_context

    obj = click_ctx.find_root().obj or {}
    return get_context(obj.get("device"))


#: The decomposition a command reads: its JSON sidecar.
sidecar_argument = click.argument("sidecar", type=click.Path(path_type=Path, dir_okay=False))


def output_option(help: str, *, folder: bool = False, required: bool = True, dest: str | None = None):
    """The ``-o/--output`` option: a file (or, with ``folder``, a folder) to write, described by ``help``."""
    kind = (
        click.Path(path_type=Path, file_okay=False) if folder else click.Path(path_type=Path, dir_okay=False)
    )
    names = ("-o", "--output") + ((dest,) if dest else ())
    return click.option(*names, type=kind, required=required, default=None, help=help)


def size_option(high: int, help: str, *, low: int = 8, default: int | None = None, dest: str | None = None):
    """The ``--size`` option: a side in pixels within ``low..high``, described by ``help``."""
    names = ("--size",) + ((dest,) if dest else ())
    return click.option(
        *names, type=click.IntRange(low, high), default=default, show_default=default is not None, help=help
    )


def edit_options(rotate_help: str, edit_help: str):
    """The ``--rotate AXIS=DEG`` (repeatable) and ``--edit FILE`` options, each with its command's help.

    They reach the command as ``rotations`` and ``edit_file``; :func:`edit_list` turns them into edits.
    """
    rotate = click.option("--rotate", "rotations", multiple=True, metavar="AXIS=DEG", help=rotate_help)
    edit = click.option(
        "--edit",
        "edit_file",
        type=click.Path(path_type=Path, dir_okay=False, exists=True),
        default=None,
        help=edit_help,
    )

    def decorate(command):
        return rotate(edit(command))

    return decorate


def set_pixel_budget(click_ctx, _param, value):
    """``--max-pixels``: the budget for this run and its worker processes (restored when the command ends)."""
    if value is None:
        return value
    previous = os.environ.get(MAX_PIXELS_ENV)
    os.environ[MAX_PIXELS_ENV] = str(int(value))

    def restore():
        if previous is None:
            os.environ.pop(MAX_PIXELS_ENV, None)
        else:
            os.environ[MAX_PIXELS_ENV] = previous

    click_ctx.call_on_close(restore)
    return value


def max_pixels_option(command):
    """The ``--max-pixels`` option (on the group and on the commands that read MatCaps)."""
    return click.option(
        "--max-pixels",
        type=click.IntRange(1, None),
        default=None,
        expose_value=False,
        is_eager=True,
        callback=set_pixel_budget,
        metavar="N",
        help="Refuse images whose data or display window holds more than N pixels, checked from the "
        "header before any pixel is read (default 16777216 = 4096²; a worker needs about 200 MB + "
        "at most 450 bytes per pixel).",
    )(command)


def absolute_paths_option(command):
    """The ``--absolute-paths`` flag of the HTML report (``report``, ``convert --report-html``)."""
    return click.option(
        "--absolute-paths",
        is_flag=True,
        help="Show sources and failures in the HTML report with their full local paths.  By default "
        "the report is shareable: absolute paths are cut to their file names.",
    )(command)


#: Settings field -> the option that sets it, where the names differ.
OPTION_NAMES = {"colorspace": "--input-colorspace", "paraboloid_size": "--size"}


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
    command = max_pixels_option(command)
    for option in reversed(options):
        command = option(command)
    return command


def load_for_edit(click_ctx, sidecar, edit_file, rotations):
    """The edits, the decomposition and the OpenCL context a ``--edit``/``--rotate`` command works on.

    The edits are checked and the sidecar read before any device is opened: a wrong file (an image, a
    hostile sidecar) is one InputError line naming it, which FriendlyGroup prints.

    Returns
    -------
    edits : list
        From :func:`edit_list`.
    appearance : clmatcap.edit.appearance.Appearance
        The decomposition.
    cl_ctx : pyopencl.Context
        From :func:`cl_context`.
    base_dir : pathlib.Path or None
        The folder file names in the edit file are relative to.
    """
    from clmatcap.edit.appearance import Appearance

    edits = edit_list(edit_file, rotations)
    appearance = Appearance.load(sidecar)
    base_dir = edit_file.parent if edit_file is not None else None
    return edits, appearance, cl_context(click_ctx), base_dir


def edit_list(edit_file, rotations) -> list:
    """The --edit file's edits (checked), then one rotate edit per --rotate."""
    from clmatcap.edit.edits import load_edits, parse_rotate

    edits = load_edits(edit_file) if edit_file is not None else []
    with naming_edits(None):
        return edits + [parse_rotate(spec) for spec in rotations]


@contextlib.contextmanager
def naming_edits(edit_file):
    """Edit errors raised inside become one :class:`EditError` line naming the edit file (or --rotate)."""
    try:
        yield
    except InputError:
        raise
    except ValueError as exc:  # EditError, or a value an edit's own code rejected
        where = edit_file if edit_file is not None else "--rotate"
        text = str(exc)
        raise EditError(text if text.startswith(f"{where}: ") else f"{where}: {text}") from exc
