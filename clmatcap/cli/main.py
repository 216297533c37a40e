"""The ``clmatcap`` command group: global options, logging, and the one error-to-exit path.

The commands live beside it (:mod:`clmatcap.cli.convert`, :mod:`clmatcap.cli.estimate`,
:mod:`clmatcap.cli.appearance`, :mod:`clmatcap.cli.tools`); every error they raise
leaves through :meth:`FriendlyGroup.main` as one line on stderr and the exit status
of :data:`clmatcap.cli.errors.EXIT_CODES`, never as a traceback (``--debug`` adds one).
"""

from __future__ import annotations

import logging
import sys
import traceback

import click

from clmatcap import __version__
from clmatcap.cli.errors import error_line, exit_code, printable
from clmatcap.cli.params import max_pixels_option
from clmatcap.process import prefer_small_pages

log = logging.getLogger(__name__)


class FriendlyGroup(click.Group):
    """A click group whose every failure is one line and an exit status from one table."""

    debug = False

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        """Run the command line; in standalone mode, exit with the table's status for any error."""
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        self.debug = False
        try:
            result = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except click.exceptions.Exit as exc:  # raised only outside a context
            sys.exit(exc.exit_code)
        except BaseException as exc:  # noqa: BLE001 - the one place that turns errors into exit codes
            if isinstance(exc, SystemExit):
                raise
            if self.debug and not isinstance(exc, (click.UsageError, KeyboardInterrupt, click.Abort)):
                traceback.print_exc(file=sys.stderr)
            click.echo(error_line(exc), err=True)
            sys.exit(exit_code(exc))
        sys.exit(result if isinstance(result, int) else 0)


class OneLineFormatter(logging.Formatter):
    """``LEVEL name: message`` with control characters escaped: one record, one line."""

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        if record.exc_info or record.stack_info:
            return text  # a traceback asked for (--debug) keeps its lines
        return printable(text)


def setup_logging(verbose: int, quiet: bool) -> None:
    """INFO by default; ``-v`` DEBUG; ``-q`` only warnings and errors."""
    level = logging.WARNING if quiet else (logging.DEBUG if verbose > 0 else logging.INFO)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(OneLineFormatter("%(levelname)s %(name)s: %(message)s"))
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
@click.option("-v", "--verbose", count=True, help="Debug logging: every stage's lines.")
@click.option(
    "-q", "--quiet", is_flag=True, help="Only warnings and errors: no progress, per-file lines or summary."
)
@click.option("--debug", is_flag=True, help="Debug logging, and a traceback with any error.")
@max_pixels_option
@click.pass_context
def main(ctx, device, verbose, quiet, debug):
    """Decompose MatCaps into editable low/high-frequency dual paraboloid maps.

    A MatCap is an image of a lit sphere.  clmatcap splits it into a
    low-frequency (diffuse-like) and a high-frequency (specular-like)
    component, estimates each one's material filter (base colour, variance
    ν, warp slope µ) and unwarps each into a white-balanced dual paraboloid
    environment map, following Zubiaga et al., "MatCap Decomposition for
    Dynamic Appearance Manipulation" (EGSR 2015).

    Exit status: 0 all done, 1 some input failed (or the system: disk full,
    permission denied, no device), 2 a usage error (a bad option, setting,
    manifest or edit field), 130 interrupted, 143 a batch stopped by SIGTERM.
    """
    ctx.command.debug = debug
    setup_logging(verbose + int(debug), quiet)
    prefer_small_pages()
    ctx.obj = {"device": device, "quiet": quiet}


def _register() -> None:
    from clmatcap.cli.appearance import bake, envmap, render, report
    from clmatcap.cli.convert import convert
    from clmatcap.cli.estimate import estimate
    from clmatcap.cli.tools import bench, devices, samples

    for command in (convert, bench, estimate, samples, devices, render, bake, envmap, report):
        main.add_command(command)
    try:
        from clmatcap.cli import web
    except ImportError as exc:  # the web commands are optional: the CLI works without them
        if getattr(exc, "name", None) not in ("clmatcap.cli.web",):
            log.debug("web commands unavailable: %s", exc)
        return
    for name in ("export_web", "view"):
        command = getattr(web, name, None)
        if isinstance(command, click.Command):
            main.add_command(command)


_register()
