"""The project's errors, and how an operating-system error reads in one line.

The command line maps each class to an exit status through one table
(:data:`clmatcap.cli.errors.EXIT_CODES`): :class:`UsageError` and its
subclasses exit 2 (the command was wrong), every other :class:`ClmatcapError`
and any :class:`OSError` exit 1 (an input or the system failed).
"""

from __future__ import annotations

import errno


class ClmatcapError(Exception):
    """Base class: a problem the user can fix, reported without a traceback."""


class InputError(ClmatcapError, ValueError):
    """An input file cannot be used as a MatCap; the message names the file."""


class BudgetError(InputError):
    """An input is larger than the pixel budget allows; the message names the file and the option."""


class NoDeviceError(ClmatcapError, RuntimeError):
    """No usable OpenCL platform or device."""


class UsageError(ClmatcapError, ValueError):
    """The request itself is wrong (an option, a setting, an edit, a manifest): exit status 2."""


class SettingsError(UsageError):
    """A decomposition setting has a wrong value or an unknown name."""


class EditError(UsageError):
    """An edit (a file's entry, or ``--rotate``) is malformed or names an unknown field."""


#: errno -> how the failure is named to the user.
_OS_REASONS = {
    errno.ENOSPC: "disk full",
    errno.EDQUOT: "disk quota exceeded",
    errno.EACCES: "permission denied",
    errno.EPERM: "permission denied",
    errno.EROFS: "read-only file system",
    errno.ENOENT: "no such file or folder",
    errno.ENOTDIR: "not a folder",
    errno.EISDIR: "is a folder",
    errno.EEXIST: "already exists",
    errno.ENAMETOOLONG: "file name too long",
    errno.EMFILE: "too many open files",
    errno.ELOOP: "too many levels of symbolic links",
    errno.EIO: "input/output error",
}


def one_line(text: object) -> str:
    """``text`` with every run of whitespace (newlines included) made one space."""
    return " ".join(str(text).split())


def os_error_reason(exc: OSError) -> str:
    """What an :class:`OSError` is, named plainly (``"disk full"``, ``"permission denied"``, ...).

    Parameters
    ----------
    exc : OSError

    Returns
    -------
    str
        One line; the file name is not included (callers put it first).
    """
    reason = _OS_REASONS.get(exc.errno)
    if reason is None:
        reason = exc.strerror or type(exc).__name__
        detail = str(exc) if not exc.strerror else ""
        if detail and detail != reason:
            reason = f"{reason}: {detail}"
    return one_line(reason)


def os_error_path(exc: OSError) -> str | None:
    """The file an :class:`OSError` concerns, when it says (``filename``), else None."""
    name = exc.filename if exc.filename is not None else None
    return None if name is None else str(name)
