"""The one settings model: every option that shapes a decomposition, and its rules.

:class:`Settings` is what the Python API takes, what TOML manifests
(:mod:`clmatcap.batch.manifest`) fill in and what the command line
(:mod:`clmatcap.cli`) builds.  All three validate through :func:`check_setting`,
so a rule is written once: ``Settings(colorspace="bogus")``, a manifest's
``colorspace = "bogus"`` and ``--input-colorspace bogus`` fail alike.

This module imports nothing heavy (no numpy, no OpenCL), so manifests can be
checked before a device is opened.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields

from clmatcap.errors import SettingsError

#: Setting name -> its allowed values (first: the default).
CHOICES = {
    "opening": ("robust", "blocks", "reference"),
    "colorspace": ("auto", "srgb", "linear"),
    "signal": ("auto", "value", "derivative"),
    "signal_low": ("auto", "value", "derivative"),
    "signal_high": ("auto", "value", "derivative"),
    "working_space": ("linear", "encoded"),
    "denoise": ("auto", "off"),
}

#: Largest untrusted rim band a user may ask for, pixels.
RIM_BAND_MAX = 256.0
#: Allowed paraboloid half sizes S (maps are 2S x S).
PARABOLOID_SIZE_RANGE = (8, 8192)
#: Settings whose value may be None ("decide from the image" or "same as signal").
_OPTIONAL = ("paraboloid_size", "signal_low", "signal_high", "disk", "rim_band")

Box = tuple[int, int, int, int]


def _is_int(value) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _is_real(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _fail(name: str, expected: str, value) -> SettingsError:
    return SettingsError(f"{name} must be {expected}, got {value!r}")


def _check_choice(name: str, value):
    if not isinstance(value, str) or value not in CHOICES[name]:
        raise _fail(name, "one of " + ", ".join(repr(c) for c in CHOICES[name]), value)
    return value


def _check_size(name: str, value):
    lo, hi = PARABOLOID_SIZE_RANGE
    if not _is_int(value):
        raise _fail(name, "an integer", value)
    if not lo <= value <= hi:
        raise _fail(name, f"within {lo}..{hi} (the paraboloid size S of the 2S x S maps)", value)
    return int(value)


def _check_rim_band(name: str, value):
    if not _is_real(value) or not math.isfinite(value):
        raise _fail(name, "a number of pixels", value)
    if not 0 <= value <= RIM_BAND_MAX:
        raise _fail(name, f"within 0..{RIM_BAND_MAX:g}", value)
    return float(value)


def _check_bool(name: str, value):
    if not isinstance(value, bool):
        raise _fail(name, "true or false", value)
    return value


def _check_disk(name: str, value):
    if (
        isinstance(value, (str, bytes))
        or not isinstance(value, Sequence)
        or len(value) != 3
        or not all(_is_real(v) and math.isfinite(v) for v in value)
    ):
        raise _fail(name, "[CX, CY, R] (three finite numbers, pixels)", value)
    if not value[2] > 0:
        raise _fail(name, "a disk with a positive radius", value)
    return tuple(float(v) for v in value)


def _check_boxes(name: str, value):
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise _fail(name, "a list of [X0, Y0, X1, Y1] boxes", value)
    boxes = []
    for box in value:
        if (
            isinstance(box, (str, bytes))
            or not isinstance(box, Sequence)
            or len(box) != 4
            or not all(_is_int(v) for v in box)
        ):
            raise _fail(name, "a list of [X0, Y0, X1, Y1] integer boxes", value)
        x0, y0, x1, y1 = (int(v) for v in box)
        if x1 <= x0 or y1 <= y0:
            raise SettingsError(
                f"{name}: box {[x0, y0, x1, y1]} is empty (X1 > X0 and Y1 > Y0 needed; end exclusive)"
            )
        boxes.append((x0, y0, x1, y1))
    return tuple(boxes)


_CHECKS = {
    "opening": _check_choice,
    "paraboloid_size": _check_size,
    "colorspace": _check_choice,
    "separate": _check_bool,
    "disk": _check_disk,
    "rois_low": _check_boxes,
    "rois_high": _check_boxes,
    "signal": _check_choice,
    "signal_low": _check_choice,
    "signal_high": _check_choice,
    "rim_band": _check_rim_band,
    "working_space": _check_choice,
    "denoise": _check_choice,
}


def check_setting(name: str, value):
    """Validate one setting and return it in the form :class:`Settings` stores.

    Parameters
    ----------
    name : str
        A :class:`Settings` field name.
    value : object
        Its value, as Python, TOML or the command line gives it (lists are
        accepted where tuples are stored).

    Returns
    -------
    object
        The value, normalised (tuples, floats).

    Raises
    ------
    SettingsError
        An unknown name or a wrong value; the message is one line naming the
        setting, what it must be and what it got.
    """
    check = _CHECKS.get(name)
    if check is None:
        raise SettingsError(f"unknown setting {name!r} (expected one of: {', '.join(_CHECKS)})")
    if value is None and name in _OPTIONAL:
        return None
    return check(name, value)


@dataclass(frozen=True)
class Settings:
    """Everything that shapes a decomposition's result (recorded in the sidecar).

    ``opening``: ``robust`` (the default: the exact opening over trusted
    erosion sources, :mod:`clmatcap.decompose.separate`), ``blocks`` (the paper's
    opening, exact branch and bound) or ``reference`` (the paper's opening by
    its O(M²) definition).  ``paraboloid_size``: S of the 2S x S maps (None: the
    disk's diameter).  ``colorspace``: the encoding of integer images.
    ``separate``: run the opening even on layered EXRs.  ``disk``: (cx, cy, r)
    in pixels (None: detected).  ``rois_low``/``rois_high``: (x0, y0, x1, y1)
    boxes, end exclusive, whose variance signatures give ν.  ``rim_band``:
    width in pixels of the untrusted rim band (None: the untrusted rim pixels
    are found, :func:`clmatcap.decompose.separate.untrusted_rim`).  ``signal``:
    the signal of user-ROI signatures for both components,
    ``signal_low``/``signal_high`` per component (None: ``signal``).
    ``working_space``: ``linear`` light (default) or sRGB-``encoded`` values.
    ``denoise``: ``auto`` smooths lossy (JPEG) inputs lightly before anything
    else, ``off`` never.

    Every field is checked by :func:`check_setting` on construction (and by
    :func:`dataclasses.replace`); a wrong one raises :class:`SettingsError`.
    """

    opening: str = "robust"
    paraboloid_size: int | None = None
    colorspace: str = "auto"
    separate: bool = False
    disk: tuple[float, float, float] | None = None
    rois_low: tuple[Box, ...] = ()
    rois_high: tuple[Box, ...] = ()
    signal: str = "auto"
    signal_low: str | None = None
    signal_high: str | None = None
    rim_band: float | None = None
    working_space: str = "linear"
    denoise: str = "auto"

    def __post_init__(self):
        for f in fields(self):
            object.__setattr__(self, f.name, check_setting(f.name, getattr(self, f.name)))

    def signal_of(self, component: str) -> str:
        """The signature signal of ``component`` ("low" or "high")."""
        own = self.signal_low if component == "low" else self.signal_high
        return own if own is not None else self.signal

    def as_dict(self) -> dict:
        """The settings as JSON-ready values (lists for tuples), as the sidecar records them."""
        data = asdict(self)
        data["disk"] = list(self.disk) if self.disk is not None else None
        data["rois_low"] = [list(b) for b in self.rois_low]
        data["rois_high"] = [list(b) for b in self.rois_high]
        return data


#: The names of the settings, in field order.
SETTING_NAMES = tuple(f.name for f in fields(Settings))

__all__ = ["CHOICES", "RIM_BAND_MAX", "PARABOLOID_SIZE_RANGE", "SETTING_NAMES", "Settings", "check_setting"]
