"""The command line's one table from error class to exit status, and the one-line message of each.

Exit 0: all done; 1: some input (or the system: disk full, permission
denied, no device) failed; 2: the command was wrong (an option, a setting,
an edit field, a manifest); 130: interrupted (SIGINT, Ctrl-C); 143: a
batch stopped by SIGTERM (128 + the signal's number, as shells report a
process the signal killed).  Every error is one line on
stderr, ``clmatcap: error: PATH: reason``; ``--debug`` adds the traceback.
"""

from __future__ import annotations

import click

from clmatcap.errors import ClmatcapError, UsageError, one_line, os_error_path, os_error_reason

#: (error class, exit status), first match wins: the one place exit codes are decided.
EXIT_CODES: tuple[tuple[type[BaseException], int], ...] = (
    (KeyboardInterrupt, 130),
    (click.exceptions.Abort, 130),
    (click.UsageError, 2),
    (UsageError, 2),
    (ClmatcapError, 1),
    (OSError, 1),
    (MemoryError, 1),
    (click.ClickException, 1),
    (Exception, 1),
)


#: The exit status of a batch a signal stopped (``totals.signal`` of its run report): 128 + its number.
SIGNAL_EXIT_CODES: dict[str, int] = {"SIGINT": 130, "SIGTERM": 143}


def signal_exit_code(name: str | None) -> int:
    """The exit status of a run the signal ``name`` stopped (:data:`SIGNAL_EXIT_CODES`; others 130)."""
    return SIGNAL_EXIT_CODES.get(name or "SIGINT", 130)


def exit_code(exc: BaseException) -> int:
    """The exit status for ``exc``, from :data:`EXIT_CODES`."""
    for kind, code in EXIT_CODES:
        if isinstance(exc, kind):
            return getattr(exc, "exit_code", code) if kind is click.ClickException else code
    return 1


def printable(text: object) -> str:
    """``text`` with control characters (a newline in a file name) escaped, so it stays on one line."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(text))


def error_message(exc: BaseException) -> str:
    """The one line (without the ``clmatcap: error:`` prefix) that says what went wrong.

    Parameters
    ----------
    exc : BaseException

    Returns
    -------
    str
        ``PATH: reason`` where a file is concerned; never more than one line.
    """
    if isinstance(exc, (KeyboardInterrupt, click.exceptions.Abort)):
        return "aborted; rerun the same command to finish the job"
    if isinstance(exc, click.UsageError):
        hint = ""
        if exc.ctx is not None:
            hint = f" (see '{exc.ctx.command_path} --help')"
        return one_line(printable(exc.format_message())) + hint
    if isinstance(exc, click.ClickException):
        return one_line(printable(exc.format_message()))
    if isinstance(exc, ClmatcapError):
        return one_line(printable(exc))
    if isinstance(exc, OSError):
        return printable(one_line(_os_message(exc)))
    if isinstance(exc, MemoryError):
        return "out of memory: lower --max-pixels or --jobs"
    return one_line(printable(f"internal error: {type(exc).__name__}: {exc} (--debug shows the traceback)"))


def _os_message(exc: OSError) -> str:
    """``FILE: what it is`` for an OSError, whichever way it was built.

    With a ``filename`` (``OSError(errno, strerror, filename)``): the file and the
    plain name of the errno.  Otherwise the text, which names the file where
    clmatcap built it (``"PATH: cannot write: ..."``), with the plain name of
    the errno added when the text does not already say it.
    """
    reason = os_error_reason(exc)
    path = os_error_path(exc)
    if path:
        return f"{path}: {reason}"
    text = exc.strerror if exc.strerror and exc.args and len(exc.args) > 1 else str(exc)
    if not text:
        return reason
    if exc.errno is not None and reason.lower() not in text.lower():
        text = f"{text} ({reason})"
    return text


def error_line(exc: BaseException) -> str:
    """``clmatcap: error: PATH: reason``, one line."""
    return f"clmatcap: error: {error_message(exc)}"
