"""Reading MatCaps and writing images, with OpenImageIO.

Reading (:func:`read_matcap`)
-----------------------------
* Formats: whatever OpenImageIO reads (PNG, JPEG, TIFF, OpenEXR, Radiance
  HDR, ...), 8/16-bit integer, half and float; greyscale is made RGB.  Only
  the first subimage is read; EXIF ``Orientation`` is applied; an EXR data
  window smaller than its display window is placed in it (zeros elsewhere).
* Colour: the pipeline works in linear light.  Integer images are taken as
  sRGB-encoded unless the file says otherwise: OpenImageIO's
  ``oiio:ColorSpace`` (``lin_*`` → linear, ``gNN_*``/``oiio:Gamma`` → a pure
  power law).  OpenImageIO reports untagged PNGs, JPEGs and TIFFs as sRGB too,
  so a 16-bit PNG holding linear values without a ``gAMA``/``sRGB`` chunk
  cannot be told apart: pass ``colorspace="linear"`` for those (the source
  record says whether the file carried a tag).  sRGB is decoded with the
  exact IEC 61966-2-1 piecewise curve in float64 (a lookup table for integer
  data).  Float images are linear; OpenEXR and HDR always are.
* Values are never clipped: HDR values above 1 stay, and so do the tiny
  negatives that lossy (DWA) EXR compression leaves (down to about -7e-4).
  :attr:`MatCap.negative_min` records them and :meth:`MatCap.nonnegative`
  gives the arrays clamped at 0, which is what the opening (paper §4.1, a
  min/max of v_q / (n_p·n_q)) needs.
* Alpha: read as stored (no (un)premultiplication).  A constant alpha is
  ignored; one that varies marks the sphere (the disk is fitted to its
  alpha > 0.5 region, see :mod:`clmatcap.io.disk`).
* Blender studio-light MatCaps: EXRs with the layers ``diffuse.{R,G,B}`` and
  ``specular.{R,G,B}`` (found by name, in any order, layer names
  case-insensitive) are the artist's own split (paper §4.1): they become
  ``layers = (low, high) = (diffuse, specular)`` and ``rgb`` their sum;
  ``separate=True`` drops the layers so that the pipeline runs the opening on
  the sum.

Writing
-------
:func:`write_exr` (half or float, zip-compressed, header attributes) and
:func:`write_image` (8-bit sRGB PNG/JPEG/TIFF previews, or EXR) write to a
temporary name in the target folder and ``os.replace`` it: a file appears
whole or not at all, and a failed write leaves the old file in place.

Size: about 1000 lines, kept as one module because reading and writing share
the OpenImageIO error handling, the sRGB curve and the pixel budget, and every
other module imports its image functions from here.
"""

from __future__ import annotations

import logging
import math
import os
import re
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from clmatcap.conventions import Disk, all_finite
from clmatcap.errors import BudgetError, InputError
from clmatcap.format.files import hash_file, write_atomic
from clmatcap.io.disk import DiskDetection, detect_disk

log = logging.getLogger(__name__)

#: Largest accepted image side, in pixels.
MAX_SIDE = 16384
#: Smallest usable disk radius, in pixels: below it there is no MatCap to speak of.
MIN_DISK_RADIUS = 8.0
#: A given disk may overhang the frame by this much (rounding of measured values).
DISK_FIT_TOLERANCE_PX = 0.5

#: Pixel budget when none is given: the largest data or display window read (4096² px).  A worker's
#: memory is about 200 MB plus at most 450 bytes per input pixel (peak RSS of ``convert``, 1024² to
#: 4096²; about 280 from 3072² up), so a 4096² MatCap peaks near 3.5 GB; ``--max-pixels`` (or
#: :data:`MAX_PIXELS_ENV`) raises or lowers it.
DEFAULT_MAX_PIXELS = 1 << 24
#: Environment variable holding the pixel budget (inherited by worker processes).
MAX_PIXELS_ENV = "CLMATCAP_MAX_PIXELS"
#: Largest map clmatcap writes (2S x S with S = 8192): reading its own maps never needs more.
MAX_MAP_PIXELS = 2 * 8192 * 8192

COLORSPACES = ("auto", "srgb", "linear")
_HALF_MAX = 65504.0
#: The maps' EXR compression: zip (deflate) at level 3, the fastest level before deflate's lazy
#: matching.  Against OpenEXR's default level, an 800² pair of maps writes 6-16% faster for
#: 0.2-2% more bytes; any EXR reader reads it (the level is the encoder's alone).
EXR_COMPRESSION = "zip:3"
_PREVIEW_SUFFIXES = {".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg", ".tif": "tiff", ".tiff": "tiff"}


# ----------------------------------------------------------------------------- sRGB


def srgb_decode(encoded: np.ndarray | float) -> np.ndarray:
    """sRGB-encoded values to linear light, the exact IEC 61966-2-1 curve.

    Parameters
    ----------
    encoded : array_like
        Encoded values; values outside [0, 1] follow the same formula,
        mirrored for negatives (``f(-x) = -f(x)``).

    Returns
    -------
    numpy.ndarray
        Linear values, float64.
    """
    v = np.asarray(encoded, dtype=np.float64)
    a = np.abs(v)
    lin = np.where(a <= 0.04045, a / 12.92, ((a + 0.055) / 1.055) ** 2.4)
    return np.copysign(lin, v)


def srgb_encode(linear: np.ndarray | float) -> np.ndarray:
    """Linear light to sRGB-encoded values, the exact IEC 61966-2-1 curve.

    Parameters
    ----------
    linear : array_like
        Linear values; not clipped (mirrored for negatives, the power branch
        continues above 1).  Clip first for an 8-bit file.

    Returns
    -------
    numpy.ndarray
        Encoded values, float64.
    """
    v = np.asarray(linear, dtype=np.float64)
    a = np.abs(v)
    enc = np.where(a <= 0.0031308, a * 12.92, 1.055 * a ** (1.0 / 2.4) - 0.055)
    return np.copysign(enc, v)


def _gamma_decode(encoded: np.ndarray, gamma: float) -> np.ndarray:
    v = np.asarray(encoded, dtype=np.float64)
    return np.copysign(np.abs(v) ** gamma, v)


# ----------------------------------------------------------------------------- MatCap


@dataclass
class MatCap:
    """One MatCap image, in linear light, with its sphere's disk.

    Attributes
    ----------
    path : pathlib.Path
        The file read.
    rgb : numpy.ndarray
        (H, W, 3) float32, linear; for a layered EXR, ``layers[0] + layers[1]``.
    layers : tuple of numpy.ndarray or None
        ``(low, high)``, each (H, W, 3) float32, when the file holds the
        artist's split (Blender's ``diffuse``/``specular``); None otherwise.
    alpha : numpy.ndarray or None
        (H, W) float32 in [0, 1] when the file has an alpha channel that is
        not constant; None otherwise.
    disk : clmatcap.conventions.Disk
        The sphere: given, fitted to the alpha, detected, or inscribed.
    colorspace : str
        The encoding the values were decoded from: ``"srgb"``, ``"linear"``
        or ``"gamma<g>"``.
    source : dict
        JSON-able record of the input (path, sha256, size, format, channels,
        pixel type, colour space and where it came from, value range, how the
        disk was found).
    warnings : list of str
        Things the user should know about this input.
    """

    path: Path
    rgb: np.ndarray
    layers: tuple[np.ndarray, np.ndarray] | None
    alpha: np.ndarray | None
    disk: Disk
    colorspace: str
    source: dict
    warnings: list[str] = field(default_factory=list)

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def negative_min(self) -> float:
        """The most negative value in ``rgb`` and ``layers``, or 0.0 when none is negative.

        Lossy EXR compression (DWA) leaves values down to about -7e-4; they
        are kept in the arrays, and the decomposition clamps them at 0
        (:meth:`nonnegative`).
        """
        arrays = [self.rgb] + (list(self.layers) if self.layers is not None else [])
        return float(min(0.0, *(float(a.min()) for a in arrays)))

    def nonnegative(self) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
        """``rgb`` and ``layers`` clamped at 0 (new float32 arrays; unchanged ones are not copied).

        Returns
        -------
        rgb : numpy.ndarray
            (H, W, 3) float32, ≥ 0.
        layers : tuple of numpy.ndarray or None
            ``(low, high)`` clamped at 0, or None.
        """

        def clamp(a: np.ndarray) -> np.ndarray:
            return np.maximum(a, np.float32(0.0)) if a.min() < 0 else a

        layers = None if self.layers is None else (clamp(self.layers[0]), clamp(self.layers[1]))
        return clamp(self.rgb), layers


# ----------------------------------------------------------------------------- errors


def _one_line(message: str, limit: int = 240) -> str:
    """OpenImageIO error text (often several lines, repeated) as one short line."""
    parts: list[str] = []
    for line in message.splitlines():
        line = line.strip()
        if line and line not in parts:
            parts.append(line)
    text = "; ".join(parts) if parts else "unknown OpenImageIO error"
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _oiio_error(*sources: object) -> str:
    """Collect (and so clear) the error text of OpenImageIO objects and the global state."""
    texts = []
    for src in sources:
        try:
            if src is None:
                texts.append(oiio.geterror())
            elif hasattr(src, "geterror"):
                texts.append(src.geterror())
        except Exception:  # noqa: BLE001 - error reporting must never raise
            pass
    return "\n".join(t for t in texts if t)


# ----------------------------------------------------------------------------- colour space


def _classify_colorspace(tag: str, gamma: float) -> tuple[str | None, float | None, str | None]:
    """Map OpenImageIO's ``oiio:ColorSpace`` (and ``oiio:Gamma``) to (encoding, gamma, warning).

    encoding is ``"srgb"``, ``"linear"``, ``"gamma"`` or None (no tag, or one not understood).
    """
    name = tag.strip().lower()
    if not name:
        return None, None, None
    if name.startswith("lin_") or name in {"linear", "scene_linear", "acescg", "aces2065-1"}:
        warn = None
        if name not in {"linear", "scene_linear"} and not any(p in name for p in ("rec709", "srgb")):
            warn = (
                f"colour space {tag!r} is linear but not Rec.709/sRGB primaries; primaries are not converted"
            )
        return "linear", None, warn
    m = re.match(r"^g(\d)(\d)_", name)
    if m or (gamma > 0 and "srgb" not in name):
        g = gamma if gamma > 0 else int(m.group(1)) + int(m.group(2)) / 10.0
        return ("linear", None, None) if abs(g - 1.0) < 1e-6 else ("gamma", float(g), None)
    if "srgb" in name:
        return "srgb", None, None
    if name in {"raw", "data", "non_color", "non-color"}:
        return "linear", None, f"colour space {tag!r} (non-colour data) read without a transfer curve"
    return None, None, f"unrecognised colour space {tag!r}"


def _png_colour_chunks(head: bytes) -> list[str]:
    """Names of the colour chunks (sRGB, iCCP, gAMA, cHRM, cICP) before the first IDAT of a PNG."""
    found: list[str] = []
    if not head.startswith(b"\x89PNG\r\n\x1a\n"):
        return found
    i = 8
    while i + 8 <= len(head):
        (n,) = struct.unpack(">I", head[i : i + 4])
        kind = head[i + 4 : i + 8]
        if kind in (b"IDAT", b"IEND"):
            break
        if kind in (b"sRGB", b"iCCP", b"gAMA", b"cHRM", b"cICP"):
            found.append(kind.decode("ascii"))
        i += 12 + n
    return found


# ----------------------------------------------------------------------------- orientation


def _reorient(a: np.ndarray, orientation: int) -> np.ndarray:
    """Apply an EXIF Orientation (1-8) to an (H, W, ...) array, as ImageBufAlgo.reorient does."""
    if orientation == 2:
        return a[:, ::-1]
    if orientation == 3:
        return a[::-1, ::-1]
    if orientation == 4:
        return a[::-1]
    if orientation == 5:
        return np.swapaxes(a, 0, 1)
    if orientation == 6:
        return np.swapaxes(a, 0, 1)[:, ::-1]
    if orientation == 7:
        return np.swapaxes(a, 0, 1)[::-1, ::-1]
    if orientation == 8:
        return np.swapaxes(a, 0, 1)[::-1]
    return a


# ----------------------------------------------------------------------------- channels


def _find(names_lower: list[str], wanted: str) -> int | None:
    try:
        return names_lower.index(wanted)
    except ValueError:
        return None


def _layer_channels(names: Sequence[str]) -> dict[str, dict[str, int]]:
    """{layer (last path component, lower case): {channel letter (upper case): index}}."""
    layers: dict[str, dict[str, int]] = {}
    for idx, full in enumerate(names):
        if "." not in full:
            continue
        layer, chan = full.rsplit(".", 1)
        layers.setdefault(layer.rsplit(".", 1)[-1].lower(), {})[chan.upper()] = idx
    return layers


def _select_channels(names: Sequence[str], alpha_channel: int, warnings: list[str]) -> dict:
    """Decide which channels hold what.

    Returns a dict with either ``layers`` ((low RGB idx), (high RGB idx)) or ``rgb``
    (three indices, possibly repeated for grey), and ``alpha`` (a list of indices,
    combined by maximum; empty when none).
    """
    layers = _layer_channels(names)
    rgb_of = {k: tuple(v[c] for c in "RGB") for k, v in layers.items() if all(c in v for c in "RGB")}
    alpha_of = {k: v["A"] for k, v in layers.items() if "A" in v}
    if "diffuse" in rgb_of and "specular" in rgb_of:
        alpha = [alpha_of[k] for k in ("diffuse", "specular") if k in alpha_of]
        used = {*rgb_of["diffuse"], *rgb_of["specular"], *alpha}
        extra = [names[i] for i in range(len(names)) if i not in used]
        if extra:
            warnings.append(f"channels ignored: {', '.join(extra)}")
        return {"layers": (rgb_of["diffuse"], rgb_of["specular"]), "alpha": alpha}

    lower = [n.lower() for n in names]
    r, g, b = (_find(lower, c) for c in "rgb")
    a = alpha_channel if alpha_channel >= 0 else _find(lower, "a")
    alpha = [a] if a is not None else []
    if r is not None and g is not None and b is not None:
        used = {r, g, b, *alpha}
        rgb = (r, g, b)
    else:
        y = _find(lower, "y")
        if y is not None:
            rgb = (y, y, y)
            used = {y, *alpha}
        elif len(rgb_of) == 1:
            ((layer, rgb),) = rgb_of.items()
            warnings.append(f"using the only RGB layer {layer!r}")
            if layer in alpha_of and not alpha:
                alpha = [alpha_of[layer]]
            used = {*rgb, *alpha}
        else:
            colour = [i for i in range(len(names)) if i not in alpha]
            if not colour:
                raise ValueError("no colour channel")
            rgb = tuple(colour[:3]) if len(colour) >= 3 else (colour[0],) * 3
            used = {*rgb, *alpha}
            if len(colour) == 2:
                warnings.append(f"two colour channels {list(names)}: read the first as grey")
    extra = [names[i] for i in range(len(names)) if i not in used]
    if extra:
        warnings.append(f"channels ignored: {', '.join(extra)}")
    return {"rgb": rgb, "alpha": alpha}


# ----------------------------------------------------------------------------- reading


# Integer sample types read as stored (exact decoding through a lookup table); others as float.
_INT_TYPES = {"uint8": (np.uint8, 255.0), "uint16": (np.uint16, 65535.0)}


def pixel_budget() -> int:
    """The pixel budget in force: :data:`MAX_PIXELS_ENV` when set to a positive integer, else the default."""
    text = os.environ.get(MAX_PIXELS_ENV, "").strip()
    if text:
        try:
            value = int(text)
        except ValueError:
            value = 0
        if value > 0:
            return value
        log.warning("%s=%r is not a positive integer; using %d", MAX_PIXELS_ENV, text, DEFAULT_MAX_PIXELS)
    return DEFAULT_MAX_PIXELS


def check_pixel_budget(path: str | os.PathLike, spec: oiio.ImageSpec, max_pixels: int | None = None) -> None:
    """Refuse an image whose data or display window holds more pixels than the budget, from its header.

    Parameters
    ----------
    path : path-like
        The file (for the message).
    spec : OpenImageIO.ImageSpec
        Its header, as opened (no pixels read yet).
    max_pixels : int, optional
        The budget; default :func:`pixel_budget`.

    Raises
    ------
    BudgetError
        One line naming the file, the window, its size and how to raise the budget.
    """
    budget = pixel_budget() if max_pixels is None else int(max_pixels)
    windows = (("data", spec.width, spec.height), ("display", spec.full_width, spec.full_height))
    for name, w, h in windows:
        if w > 0 and h > 0 and w * h > budget:
            raise BudgetError(
                f"{path}: {name} window is {w}x{h} = {w * h} px, over the pixel budget of {budget} px "
                "(raise it with --max-pixels N)"
            )


def _read_pixels(path: Path, max_pixels: int | None = None) -> tuple[np.ndarray, oiio.ImageSpec, str, int]:
    """Pixels of subimage 0 (integer types kept native), the spec, the format name, subimage count."""
    oiio.geterror()  # clear anything an earlier call left behind
    config = oiio.ImageSpec()
    # Keep stored values: OpenImageIO would otherwise premultiply PNG/TIFF colour by alpha.
    config.attribute("oiio:UnassociatedAlpha", 1)
    inp = oiio.ImageInput.open(str(path), config)
    if inp is None:
        raise InputError(f"{path}: cannot read image: {_one_line(_oiio_error(None))}")
    try:
        spec = inp.spec()
        fmt = inp.format_name()
        if spec.deep:
            raise InputError(f"{path}: deep images are not supported")
        w, h = max(spec.width, spec.full_width), max(spec.height, spec.full_height)
        if w > MAX_SIDE or h > MAX_SIDE:
            raise InputError(f"{path}: image is {w}x{h} px, larger than {MAX_SIDE} px a side")
        check_pixel_budget(path, spec, max_pixels)
        if spec.width <= 0 or spec.height <= 0 or spec.nchannels <= 0:
            raise InputError(
                f"{path}: image has no pixels ({spec.width}x{spec.height}, {spec.nchannels} channels)"
            )
        if spec.depth > 1:
            raise InputError(f"{path}: volume images (depth {spec.depth}) are not supported")
        native = _INT_TYPES.get(str(spec.format))
        pixels = inp.read_image(0, 0, 0, spec.nchannels, str(spec.format) if native else "float")
        err = _oiio_error(inp, None)
        if pixels is None or err:
            raise InputError(f"{path}: truncated or corrupt image: {_one_line(err or 'no pixels read')}")
        subimages = 1
        while inp.seek_subimage(subimages, 0):
            subimages += 1
        _oiio_error(inp, None)
    finally:
        inp.close()
        oiio.geterror()
    pixels = np.asarray(pixels)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    return pixels, spec, fmt, subimages


def _place_in_display_window(a: np.ndarray, spec: oiio.ImageSpec, warnings: list[str]) -> np.ndarray:
    if (spec.x, spec.y, spec.width, spec.height) == (
        spec.full_x,
        spec.full_y,
        spec.full_width,
        spec.full_height,
    ):
        return a
    if spec.full_width <= 0 or spec.full_height <= 0:
        return a
    warnings.append(
        f"data window ({spec.x},{spec.y})+{spec.width}x{spec.height} differs from the display window "
        f"({spec.full_x},{spec.full_y})+{spec.full_width}x{spec.full_height}; filled with 0 outside"
    )
    out = np.zeros((spec.full_height, spec.full_width, a.shape[2]), dtype=a.dtype)
    x0, y0 = spec.x - spec.full_x, spec.y - spec.full_y
    dx0, dy0 = max(0, x0), max(0, y0)
    dx1, dy1 = min(spec.full_width, x0 + spec.width), min(spec.full_height, y0 + spec.height)
    if dx1 > dx0 and dy1 > dy0:
        out[dy0:dy1, dx0:dx1] = a[dy0 - y0 : dy1 - y0, dx0 - x0 : dx1 - x0]
    return out


def _decode(
    pixels: np.ndarray, channels: Sequence[int], native: tuple | None, encoding: str, gamma: float | None
) -> np.ndarray:
    """Stored values (native integers or float) of some channels of (H, W, C) pixels to linear float32."""
    if native is not None:
        from clmatcap.loops import lookup_channels  # numba: imported where first needed

        maxval = native[1]
        codes = np.arange(int(maxval) + 1, dtype=np.float64) / maxval
        if encoding == "srgb":
            lut = srgb_decode(codes)
        elif encoding == "gamma":
            lut = _gamma_decode(codes, gamma)
        else:
            lut = codes
        out = np.empty((*pixels.shape[:2], len(channels)), dtype=np.float32)
        lookup_channels(pixels, np.asarray(channels, dtype=np.int64), lut.astype(np.float32), out)
        return out
    values = pixels[:, :, list(channels)]
    v = values.astype(np.float64) if encoding != "linear" else values
    if encoding == "srgb":
        v = srgb_decode(v)
    elif encoding == "gamma":
        v = _gamma_decode(v, gamma)
    return np.ascontiguousarray(v, dtype=np.float32)


def _parse_disk(disk: object, width: int, height: int, path: Path) -> Disk:
    if isinstance(disk, Disk):
        cx, cy, r = disk.cx, disk.cy, disk.r
    else:
        try:
            cx, cy, r = (float(v) for v in disk)  # type: ignore[union-attr]
        except (TypeError, ValueError) as exc:
            raise ValueError(f"disk must be (cx, cy, r) in pixels, got {disk!r}") from exc
    if not all(math.isfinite(v) for v in (cx, cy, r)) or r <= 0:
        raise InputError(f"{path}: invalid disk (cx={cx}, cy={cy}, r={r})")
    tol = DISK_FIT_TOLERANCE_PX
    if cx - r < -tol or cy - r < -tol or cx + r > width + tol or cy + r > height + tol:
        raise InputError(
            f"{path}: the given disk (cx={cx:g}, cy={cy:g}, r={r:g}) does not fit in the "
            f"{width}x{height} image"
        )
    return Disk(float(cx), float(cy), float(r), width, height)


def _file_digest(path: Path) -> tuple[int, str, bytes]:
    """Size, sha256 and first bytes of an input; one-line InputError when missing, empty or unreadable."""
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if path.is_dir():
        raise InputError(f"{path}: is a directory, not an image")
    try:
        size = path.stat().st_size
        if size == 0:
            raise InputError(f"{path}: empty file (0 bytes)")
        sha256, head = hash_file(path, head=65536)
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    return size, sha256, head


@dataclass(frozen=True)
class _Encoding:
    """What the stored values encode, and why clmatcap thinks so."""

    encoding: str  # "srgb", "linear" or "gamma"
    gamma: float | None
    origin: str  # "file" tag, "format" rule, "default" assumption, or "user"
    tag: str
    chunks: list[str]

    @property
    def name(self) -> str:
        return f"gamma{self.gamma:g}" if self.encoding == "gamma" else self.encoding


def _choose_encoding(
    path: Path, spec: oiio.ImageSpec, fmt: str, head: bytes, colorspace: str, warnings: list[str]
) -> _Encoding:
    """The encoding of the stored values: the user's, the format's rule, the file's tag, or the default."""
    tag = spec.get_string_attribute("oiio:ColorSpace", "")
    tag_gamma = spec.get_float_attribute("oiio:Gamma", 0.0)
    chunks = _png_colour_chunks(head) if fmt == "png" else []
    tag_encoding, gamma, tag_warning = _classify_colorspace(tag, tag_gamma)
    is_float = str(spec.format) in ("half", "float", "double")
    # OpenImageIO tags every PNG without a colour chunk as sRGB: that sRGB is an assumption.
    untagged_png = fmt == "png" and not chunks and tag_encoding == "srgb"
    if colorspace != "auto":
        encoding, gamma, origin = colorspace, None, "user"
    elif fmt in ("openexr", "hdr"):
        encoding, gamma, origin = "linear", None, "format"
        if tag_encoding not in (None, "linear"):
            warnings.append(f"file tags colour space {tag!r}, but {fmt} data is linear: read as linear")
    elif tag_encoding is not None and not untagged_png:
        encoding, origin = tag_encoding, "file"
        if tag_warning:
            warnings.append(tag_warning)
    else:
        encoding, gamma, origin = ("linear" if is_float else "srgb"), None, "default"
        if tag_warning:
            warnings.append(f"{tag_warning}; assuming {encoding}")
    if origin == "default":
        log.info("%s: no colour-space tag; taking the %s values as %s", path, spec.format, encoding)
    return _Encoding(encoding, gamma, origin, tag, chunks)


def _planes(pixels: np.ndarray, chosen: dict, enc: _Encoding, orientation: int, warnings: list[str]):
    """Linear rgb, the (low, high) layers or None, the varying alpha or None, and the alpha's kind."""
    native = _INT_TYPES.get(str(pixels.dtype))  # None: read as float

    def plane(indices: Sequence[int], *, colour: bool) -> np.ndarray:
        out = _decode(pixels, indices, native, enc.encoding if colour else "linear", enc.gamma)
        return np.ascontiguousarray(_reorient(out, orientation))

    layers: tuple[np.ndarray, np.ndarray] | None = None
    if "layers" in chosen:
        low = plane(chosen["layers"][0], colour=True)
        high = plane(chosen["layers"][1], colour=True)
        rgb = low + high  # float32: rgb == low + high exactly
        layers = (low, high)
    else:
        rgb = plane(chosen["rgb"], colour=True)
    alpha, alpha_kind = None, "none"
    if chosen["alpha"]:
        a = plane(chosen["alpha"], colour=False).max(axis=2)
        lo, hi = float(a.min()), float(a.max())
        if lo == hi:
            alpha_kind = "constant"
            if hi <= 0.0:
                warnings.append("alpha is 0 everywhere; ignored")
        else:
            alpha_kind = "varying"
            alpha = np.ascontiguousarray(a, dtype=np.float32)
    return rgb, layers, alpha, alpha_kind


def _find_sphere(path: Path, rgb, alpha, disk, enc: _Encoding, warnings: list[str]) -> DiskDetection:
    """The given disk (checked against the frame), else the detected one; refuses a too small disk."""
    height, width = rgb.shape[:2]
    if disk is not None:
        found = DiskDetection(_parse_disk(disk, width, height, path), "given", None, "given by the caller")
    else:
        # Anti-aliased edges blend in the stored values: sRGB/gamma files in their encoding.
        found = detect_disk(rgb, alpha=alpha, encoding="linear" if enc.encoding == "linear" else "srgb")
        if found.warning:
            warnings.append(found.warning)
    if found.disk.r < MIN_DISK_RADIUS:
        raise InputError(
            f"{path}: no usable disk: radius {found.disk.r:g} px in a {width}x{height} image "
            f"(at least {MIN_DISK_RADIUS:g} px needed)"
        )
    return found


def read_matcap(
    path: str | os.PathLike,
    *,
    colorspace: str = "auto",
    disk: Disk | Sequence[float] | None = None,
    separate: bool = False,
    max_pixels: int | None = None,
) -> MatCap:
    """Read a MatCap image into linear light and find its sphere.

    Parameters
    ----------
    path : str or path-like
        Any image OpenImageIO reads.
    colorspace : {"auto", "srgb", "linear"}
        How the stored values are encoded.  ``"auto"``: float data (EXR, HDR,
        float TIFF) is linear; integer data follows the file's colour-space
        tag and is sRGB when it has none.  ``"srgb"``/``"linear"`` force it.
    disk : (cx, cy, r) or Disk, optional
        The sphere's disk in pixels (the CLI's ``--disk CX,CY,R``); default:
        fitted to a varying alpha, else detected against the background, else
        the disk inscribed in the image (:func:`clmatcap.io.disk.detect_disk`).
    separate : bool
        Drop the artist's diffuse/specular layers (``rgb``, their sum, is
        kept) so that the pipeline separates the components itself.
    max_pixels : int, optional
        Pixel budget for the data and display windows, checked from the
        header before any pixel is read (default :func:`pixel_budget`).

    Returns
    -------
    MatCap

    Raises
    ------
    InputError
        The file is missing, empty, not an image, truncated or corrupt, over
        :data:`MAX_SIDE` px a side or over the pixel budget (:class:`BudgetError`),
        its disk has a radius under
        :data:`MIN_DISK_RADIUS` px, or the given disk does not fit in it.
        The message starts with the path and is one line.
    ValueError
        ``colorspace`` or ``disk`` is malformed.
    """
    if colorspace not in COLORSPACES:
        raise ValueError(f"colorspace must be one of {COLORSPACES}, got {colorspace!r}")
    path = Path(path)
    size, sha256, head = _file_digest(path)

    warnings: list[str] = []
    pixels, spec, fmt, subimages = _read_pixels(path, max_pixels)
    names = list(spec.channelnames) or [f"channel{i}" for i in range(spec.nchannels)]
    if subimages > 1:
        warnings.append(f"{subimages} subimages; only the first is read")
    pixels = _place_in_display_window(pixels, spec, warnings)
    enc = _choose_encoding(path, spec, fmt, head, colorspace, warnings)
    try:
        chosen = _select_channels(names, spec.alpha_channel, warnings)
    except ValueError as exc:
        raise InputError(f"{path}: {exc} in channels {names}") from exc
    orientation = spec.get_int_attribute("Orientation", 1)
    rgb, layers, alpha, alpha_kind = _planes(pixels, chosen, enc, orientation, warnings)
    height, width = rgb.shape[:2]
    for name, arr in [("rgb", rgb)] + ([] if layers is None else [("low", layers[0]), ("high", layers[1])]):
        if not all_finite(arr):
            raise InputError(f"{path}: {name} holds NaN or infinite values")
    found = _find_sphere(path, rgb, alpha, disk, enc, warnings)

    vmin = float(min(rgb.min(), *(layer.min() for layer in layers))) if layers else float(rgb.min())
    vmax = float(rgb.max())
    if vmin < -0.01 * max(vmax, 1e-6) and vmin < -1e-3:
        warnings.append(f"negative values down to {vmin:.3g}; the decomposition clamps them at 0")

    bits = spec.get_int_attribute("oiio:BitsPerSample", 0) or int(spec.format.size()) * 8
    source = {
        "path": str(path),
        "sha256": sha256,
        "bytes": int(size),
        "width": int(width),
        "height": int(height),
        "format": fmt,
        "channels": names,
        "pixel_type": str(spec.format),
        "bits_per_sample": int(bits),
        "colorspace": enc.name,
        "colorspace_origin": enc.origin,
        "colorspace_tag": enc.tag or None,
        "png_colour_chunks": enc.chunks if fmt == "png" else None,
        "alpha": alpha_kind,
        "layers": ["diffuse", "specular"] if "layers" in chosen else None,
        "layers_used": layers is not None and not separate,
        "orientation": int(orientation),
        "value_range": [vmin, vmax],
        "disk": {
            **found.disk.as_dict(),
            "method": found.method,
            "support": found.support,
            "reason": found.reason,
        },
    }
    icc = spec.get_string_attribute("ICCProfile:profile_description", "")
    if icc:
        source["icc_profile"] = icc
    if separate and layers is not None:
        log.info("%s: diffuse/specular layers dropped (separate=True); the opening runs on their sum", path)
        layers = None
    for w in warnings:
        log.warning("%s: %s", path, w)
    return MatCap(path, rgb, layers, alpha, found.disk, enc.name, source, warnings)


# ----------------------------------------------------------------------------- writing


def _oiio_write(tmp: Path, target: Path, spec: oiio.ImageSpec, pixels: np.ndarray) -> None:
    oiio.geterror()
    out = oiio.ImageOutput.create(str(tmp))
    if out is None:
        raise OSError(f"{target}: cannot write: {_one_line(_oiio_error(None))}")
    try:
        if not out.open(str(tmp), spec):
            raise OSError(f"{target}: cannot write: {_one_line(_oiio_error(out, None))}")
        ok = out.write_image(pixels)
        err = _oiio_error(out, None)
        if not ok or err:
            raise OSError(f"{target}: cannot write: {_one_line(err or 'write_image failed')}")
    finally:
        out.close()
        closing = _oiio_error(out, None)
    if closing:
        raise OSError(f"{target}: cannot write: {_one_line(closing)}")


def _as_hwc(image: np.ndarray) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3 or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"image must be (H, W) or (H, W, C), got shape {np.shape(image)}")
    return a


def _set_attribute(spec: oiio.ImageSpec, name: str, value: object) -> None:
    if isinstance(value, bool):
        value = int(value)
    if isinstance(value, (np.integer, np.floating)):
        value = value.item()
    if isinstance(value, str):
        spec.attribute(name, value)
    elif isinstance(value, int):
        if not -(2**31) <= value < 2**31:
            raise ValueError(f"attribute {name!r}: integer {value} does not fit in 32 bits")
        spec.attribute(name, value)
    elif isinstance(value, float):
        spec.attribute(name, value)  # stored as a 32-bit float (OpenEXR attributes)
    elif isinstance(value, (list, tuple, np.ndarray)):
        items = [v.item() if isinstance(v, (np.generic,)) else v for v in list(value)]
        if not items:
            raise ValueError(f"attribute {name!r}: empty list")
        if all(isinstance(v, str) for v in items):
            spec.attribute(name, oiio.TypeDesc(f"string[{len(items)}]"), tuple(items))
        elif all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in items):
            spec.attribute(name, oiio.TypeDesc(f"float[{len(items)}]"), tuple(float(v) for v in items))
        else:
            raise ValueError(f"attribute {name!r}: lists must hold only numbers or only strings")
    else:
        raise ValueError(f"attribute {name!r}: unsupported type {type(value).__name__}")


def write_exr(
    path: str | os.PathLike,
    image: np.ndarray,
    *,
    attributes: Mapping[str, object] | None = None,
    channels: Sequence[str] = ("R", "G", "B"),
    pixel_type: str = "half",
) -> None:
    """Write a zip-compressed OpenEXR file atomically (:data:`EXR_COMPRESSION`).

    Parameters
    ----------
    path : str or path-like
        Target file; replaced whole, or left as it was on failure.
    image : numpy.ndarray
        (H, W) or (H, W, C) linear values, C = ``len(channels)``; must be finite.
        With ``pixel_type="half"``, magnitudes over 65504 are clipped (logged).
    attributes : mapping, optional
        Header attributes: str, int (32-bit), float (stored as 32-bit float),
        or lists of numbers (``float[n]``) or of strings (``string[n]``).  Names
        such as ``"clmatcap:layout"`` are kept as they are.
    channels : sequence of str
        Channel names.
    pixel_type : {"half", "float"}
        Stored sample type.

    Raises
    ------
    ValueError
        Bad shape, channel count, pixel type, non-finite values or attribute.
    OSError
        OpenImageIO or the file system failed; no file is left behind.
    """
    path = Path(path)
    if pixel_type not in ("half", "float"):
        raise ValueError(f"pixel_type must be 'half' or 'float', got {pixel_type!r}")
    a = _as_hwc(image)
    if a.shape[2] != len(channels):
        raise ValueError(f"{path}: image has {a.shape[2]} channels but {len(channels)} names were given")
    a = np.ascontiguousarray(a, dtype=np.float32)
    finite, peak = _finite_peak(a)
    if not finite:
        raise ValueError(f"{path}: image holds NaN or infinite values")
    if pixel_type == "half" and peak > _HALF_MAX:
        log.warning("%s: values beyond the half-float range (%g) clipped", path, _HALF_MAX)
        a = np.clip(a, -_HALF_MAX, _HALF_MAX)
    h, w, c = a.shape
    spec = oiio.ImageSpec(w, h, c, pixel_type)
    # No DateTime stamp: the same pixels and attributes give the same bytes.
    spec.attribute("DateTime", "")
    spec.channelnames = tuple(str(n) for n in channels)
    spec.attribute("compression", EXR_COMPRESSION)
    for name, value in (attributes or {}).items():
        _set_attribute(spec, str(name), value)
    write_atomic(path, lambda tmp: _oiio_write(tmp, path, spec, a), suffix_last=True)


def _finite_peak(a: np.ndarray) -> tuple[bool, float]:
    """Whether ``a`` is all finite, and its largest magnitude (when it is).

    Its largest and smallest values say both (a NaN makes them NaN, an infinity
    infinite), in two reductions that make no temporary: a 1600×800 map's
    ``isfinite`` and ``abs`` in bands had taken 7.6 ms, these take under a third.
    """
    if not a.size:
        return True, 0.0
    top, bottom = float(a.max()), float(a.min())
    if not (math.isfinite(top) and math.isfinite(bottom)):
        return False, float("nan")
    return True, max(top, -bottom, 0.0)


def write_image(path: str | os.PathLike, image: np.ndarray, *, colorspace: str = "srgb") -> None:
    """Write a preview image atomically: 8-bit PNG/JPEG/TIFF, or a half EXR.

    Parameters
    ----------
    path : str or path-like
        ``.png``, ``.jpg``/``.jpeg``, ``.tif``/``.tiff`` (8-bit) or ``.exr``
        (half float, linear, as :func:`write_exr`).
    image : numpy.ndarray
        (H, W) grey, (H, W, 3) RGB or (H, W, 4) RGBA, linear light.
    colorspace : {"srgb", "linear"}
        Encoding of the 8-bit file: ``"srgb"`` (the exact curve) or
        ``"linear"`` (tagged as such).  Values are clipped to [0, 1] first;
        alpha is never encoded.  Ignored for EXR, which is always linear.

    Raises
    ------
    ValueError
        Unknown suffix or colour space, bad shape, non-finite values.
    OSError
        The write failed; no file is left behind.
    """
    path = Path(path)
    if colorspace not in ("srgb", "linear"):
        raise ValueError(f"colorspace must be 'srgb' or 'linear', got {colorspace!r}")
    a = _as_hwc(image)
    suffix = path.suffix.lower()
    c = a.shape[2]
    if c not in (1, 3, 4):
        raise ValueError(f"{path}: image must have 1, 3 or 4 channels, got {c}")
    names = {1: ("Y",), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}[c]
    if suffix == ".exr":
        write_exr(path, a, channels=names)
        return
    if suffix not in _PREVIEW_SUFFIXES:
        raise ValueError(f"{path}: unsupported preview format {path.suffix!r} (use .png, .jpg, .tif or .exr)")
    if _PREVIEW_SUFFIXES[suffix] == "jpeg" and c == 4:
        raise ValueError(f"{path}: JPEG has no alpha channel")
    v = np.asarray(a, dtype=np.float64)
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{path}: image holds NaN or infinite values")
    v = np.clip(v, 0.0, 1.0)
    colour = v[:, :, : min(c, 3)]
    v[:, :, : min(c, 3)] = srgb_encode(colour) if colorspace == "srgb" else colour
    q = np.ascontiguousarray(np.rint(v * 255.0).astype(np.uint8))
    h, w, _ = q.shape
    spec = oiio.ImageSpec(w, h, c, "uint8")
    spec.channelnames = names
    if c == 4:
        spec.alpha_channel = 3
        spec.attribute("oiio:UnassociatedAlpha", 1)  # the values are straight: do not divide by alpha
    spec.attribute("oiio:ColorSpace", "srgb_rec709_scene" if colorspace == "srgb" else "lin_rec709_scene")
    if _PREVIEW_SUFFIXES[suffix] == "jpeg":
        spec.attribute("Compression", "jpeg:95")
        spec.attribute("jpeg:subsampling", "4:4:4")  # no chroma subsampling: a preview, not a photo
    write_atomic(path, lambda tmp: _oiio_write(tmp, path, spec, q), suffix_last=True)


def read_float(
    path: str | os.PathLike, *, what: str = "image", max_pixels: int | None = None
) -> tuple[np.ndarray, oiio.ImageSpec]:
    """Subimage 0 as stored, as float32 (H, W, C) (integers scaled to [0, 1], uncoloured); and the spec.

    Raises InputError (one line, starting with the path) when the file cannot be read, and
    BudgetError when its header asks for more than ``max_pixels`` (default :func:`pixel_budget`).
    """
    path = Path(path)
    oiio.geterror()
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise InputError(f"{path}: cannot read {what}: {_one_line(_oiio_error(None))}")
    try:
        spec = inp.spec()
        check_pixel_budget(path, spec, max_pixels)
        pixels = inp.read_image(0, 0, 0, spec.nchannels, "float")
        err = _oiio_error(inp, None)
        if pixels is None or err:
            raise InputError(f"{path}: truncated or corrupt image: {_one_line(err or 'no pixels read')}")
    finally:
        inp.close()
        oiio.geterror()
    a = np.asarray(pixels, dtype=np.float32)
    return (a[:, :, None] if a.ndim == 2 else a), spec


def read_exr(path: str | os.PathLike) -> tuple[np.ndarray, dict]:
    """Read an EXR (or any image) back as float32 with its header attributes.

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    image : numpy.ndarray
        (H, W, C) float32, as stored.
    attributes : dict
        Header attributes (tuples as lists), plus ``"channels"``: the channel names.

    Raises
    ------
    InputError
        The file cannot be read.
    """
    a, spec = read_float(path, max_pixels=max(pixel_budget(), MAX_MAP_PIXELS))
    attributes: dict = {}
    for p in spec.extra_attribs:
        value = p.value
        attributes[p.name] = list(value) if isinstance(value, tuple) else value
    attributes["channels"] = list(spec.channelnames)
    return a, attributes
