"""Errors that the CLI turns into one line on stderr."""


class ClmatcapError(Exception):
    """Base class: a problem the user can fix, reported without a traceback."""


class InputError(ClmatcapError, ValueError):
    """An input file cannot be used as a MatCap; the message names the file."""


class NoDeviceError(ClmatcapError, RuntimeError):
    """No usable OpenCL platform or device."""
