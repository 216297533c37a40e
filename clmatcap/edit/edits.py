"""Appearance edits (paper §5): an ordered, JSON-serialisable list applied to a copy.

Each edit is an object with ``"op"``; ``"component"`` is ``"low"``,
``"high"`` or ``"both"`` (default ``"both"``; ``mix`` needs one layer):

``rotate``      ``axis`` ("x", "y", "z" or [x, y, z]), ``degrees``: right-handed
                about the view-space axis; a light seen at d is seen at Q·d
                afterwards (the render looks up Q⁻¹ω, §5.1).  Rotations compose
                in order: Q ← R·Q.
``color``       ``hue`` (degrees added), ``saturation`` and ``value`` (scales):
                α0 edited in HSV (§5.2); saturation is clipped to [0, 1].
``intensity``   ``scale``: multiplies the component's energy.
``roughness``   ``variance`` Δ (rad²): ν' = ν + Δ, µ' = µ(ν').  Δ > 0 blurs the
                map on the sphere (``clmatcap.edit.blur.blur_paraboloid``) by the
                variance that takes the map's own lobe from (1 + µ)²ν to
                (1 + µ')²ν' (the warp scales angles by 1 + µ, see
                :mod:`clmatcap.validation.synth`); Δ < 0 only raises µ (ν' floored at 0):
                no sharpening, as in the paper (it raises noise).
``silhouette``  ``theta0`` (degrees), ``m1``, ``alpha1``: the Hermite function of
                Fig. 2 added to every channel of α0 (m0 = 0).
``mix``         ``source``: another sidecar (relative to the edit file); this
                layer is replaced by that decomposition's layer of the same
                name (Fig. 13), resampled to this map size.
``paint``       ``color`` [r, g, b], ``variance``, and ``direction`` [x, y, z]
                (map space) or ``at`` [column, row] with ``size`` N (a pixel of
                the N×N sphere render, its centre is used; the current rotation
                and µ of the layer map it to the map): a Gaussian brush
                accumulated into the map, blurred by the layer's lobe (§5.1,
                Fig. 10).
``light``       ``image`` (file, sRGB unless ``colorspace`` is "data"; alpha is
                its coverage), ``direction`` (map space), ``angular_size``
                (radians): a bitmap light composited over the map (it replaces
                what is behind it), blurred by the layer's lobe.
``texture``     ``image`` (file), optional ``colorspace`` ("data", the default:
                values as stored, or "srgb"): a screen-space multiplier
                (Figs. 15, 16), resampled to the render's size.

Painted colours and lights are in the map's units: rendered times α0.  The
lobe passed to the painting functions is the map-space (1 + µ)²ν.
Every other field is an error (a typo such as ``"sat"`` for ``"saturation"``
would otherwise be ignored).  Validation errors are
:class:`clmatcap.errors.EditError` (a ValueError) naming the edit's position,
counted from 1, and its field.
"""

from __future__ import annotations

import colorsys
import json
import logging
import math
from pathlib import Path

import numpy as np

from clmatcap.conventions import mu_of_nu, rotation_matrix
from clmatcap.edit.appearance import LAYER_NAMES, Appearance, Layer, resample_map
from clmatcap.errors import EditError, os_error_reason

log = logging.getLogger(__name__)

OPS = ("rotate", "color", "intensity", "roughness", "silhouette", "mix", "paint", "light", "texture")
#: The fields each op takes, besides "op" and "component".
FIELDS = {
    "rotate": ("axis", "degrees"),
    "color": ("hue", "saturation", "value"),
    "intensity": ("scale",),
    "roughness": ("variance",),
    "silhouette": ("theta0", "m1", "alpha1"),
    "mix": ("source",),
    "paint": ("color", "variance", "direction", "at", "size"),
    "light": ("image", "colorspace", "direction", "angular_size"),
    "texture": ("image", "colorspace"),
}


class _Edit:
    """Field access with errors that name the edit."""

    def __init__(self, index: int, data):
        number = index + 1  # people count entries from 1
        if not isinstance(data, dict):
            raise EditError(f"edit {number}: must be an object with 'op', got {type(data).__name__}")
        self.index, self.position, self.data = index, number, data
        self.op = data.get("op")
        if not isinstance(self.op, str) or self.op not in OPS:
            raise EditError(f"edit {number}: 'op' must be one of {', '.join(OPS)}, got {self.op!r}")
        allowed = ("op", "component") + FIELDS[self.op]
        for key in data:
            if key not in allowed:
                expected = ", ".join(allowed)
                raise EditError(
                    f"edit {number} ({self.op}): unknown field {key!r} (expected one of: {expected})"
                )

    def fail(self, name: str, why: str):
        raise EditError(f"edit {self.position} ({self.op}): field {name!r}: {why}")

    def number(self, name: str, default=None, *, low=None, high=None) -> float:
        value = self.data.get(name, default)
        if value is None:
            self.fail(name, "required")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            self.fail(name, f"must be a finite number, got {value!r}")
        if (low is not None and value < low) or (high is not None and value > high):
            self.fail(name, f"must lie in [{low}, {high}], got {value!r}")
        return float(value)

    def vector(self, name: str, length: int, default=None) -> np.ndarray:
        value = self.data.get(name, default)
        if value is None:
            self.fail(name, "required")
        try:
            a = np.asarray(value, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            self.fail(name, f"must be a list of {length} numbers, got {value!r}")
        if a.shape != (length,) or not np.all(np.isfinite(a)):
            self.fail(name, f"must be a list of {length} finite numbers, got {value!r}")
        return a

    def direction(self, name: str) -> np.ndarray:
        d = self.vector(name, 3)
        if np.linalg.norm(d) == 0:
            self.fail(name, "must be a non-zero vector")
        return d / np.linalg.norm(d)

    def components(self) -> tuple[str, ...]:
        comp = self.data.get("component", "both")
        if comp == "both":
            return LAYER_NAMES
        if comp not in LAYER_NAMES:
            self.fail("component", f"must be low, high or both, got {comp!r}")
        return (comp,)

    def path(self, name: str, base_dir: Path) -> Path:
        value = self.data.get(name)
        if not isinstance(value, str) or not value:
            self.fail(name, "must be a file name")
        p = Path(value)
        p = p if p.is_absolute() else base_dir / p
        if not p.is_file():
            self.fail(name, f"{p}: file not found")
        return p


def validate_edits(edits) -> None:
    """Check every edit's op and field names (not yet their values), before any work is done.

    Raises
    ------
    EditError
        An entry is not an object, has an unknown op or an unknown field; the
        message names its position, counted from 1.
    """
    for index, data in enumerate(edits):
        _Edit(index, data)


def load_edits(path: str | Path) -> list[dict]:
    """Read an edit list from a JSON file (a list, or an object with ``"edits"``) and check its fields.

    Parameters
    ----------
    path : path-like
        UTF-8 JSON (a byte order mark is allowed).

    Returns
    -------
    list of dict

    Raises
    ------
    EditError
        The file is not JSON text, not a list of edits, or an entry has an
        unknown op or field; the message starts with the path.
    OSError
        The file cannot be read.
    """
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8-sig")
        data = json.loads(text)
    except OSError as exc:
        raise EditError(f"{path}: cannot read the edit file: {os_error_reason(exc)}") from exc
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise EditError(f"{path}: not a JSON edit list: {' '.join(str(exc).split())}") from exc
    if isinstance(data, dict):
        data = data.get("edits")
    if not isinstance(data, list):
        raise EditError(f'{path}: an edit file holds a JSON list of edits (or {{"edits": [...]}})')
    try:
        validate_edits(data)
    except EditError as exc:
        raise EditError(f"{path}: {exc}") from exc
    return data


def parse_rotate(spec: str) -> dict:
    """``AXIS=DEG`` (e.g. ``y=30``, ``x=-45``, ``1,1,0=20``) as a rotate edit."""
    if "=" not in spec:
        raise EditError(f"rotation {spec!r}: expected AXIS=DEGREES, e.g. y=30")
    axis, _, deg = spec.partition("=")
    axis = axis.strip().lower()
    try:
        degrees = float(deg)
        parsed = axis if axis in ("x", "y", "z") else [float(v) for v in axis.split(",")]
    except ValueError:
        raise EditError(f"rotation {spec!r}: expected AXIS=DEGREES with AXIS x, y, z or X,Y,Z") from None
    if not isinstance(parsed, str) and len(parsed) != 3:
        raise EditError(f"rotation {spec!r}: an axis vector has 3 components")
    if not math.isfinite(degrees) or (not isinstance(parsed, str) and not all(map(math.isfinite, parsed))):
        raise EditError(f"rotation {spec!r}: the axis and the angle must be finite numbers")
    return {"op": "rotate", "axis": parsed, "degrees": degrees, "component": "both"}


def _colorspace(e: _Edit, default: str) -> str:
    """The edit's image ``colorspace`` field: 'data' or 'srgb' (``default`` when absent)."""
    colorspace = e.data.get("colorspace", default)
    if colorspace not in ("data", "srgb"):
        e.fail("colorspace", f"must be 'data' or 'srgb', got {colorspace!r}")
    return colorspace


def _read_image(path: Path, colorspace: str, *, alpha: bool = False) -> np.ndarray:
    """RGB (and straight alpha when asked and present) of an image file, linear if ``colorspace`` is srgb."""
    from clmatcap.io.images import read_exr, srgb_decode

    image, _ = read_exr(path)
    channels = image.shape[2]
    rgb = np.repeat(image[:, :, :1], 3, axis=2) if channels < 3 else image[:, :, :3]
    if colorspace == "srgb" and path.suffix.lower() not in (".exr", ".hdr"):
        rgb = srgb_decode(rgb).astype(np.float32)
    if alpha and channels in (2, 4):
        rgb = np.concatenate([rgb, image[:, :, -1:]], axis=2)
    return np.ascontiguousarray(rgb, dtype=np.float32)


def map_lobe(layer: Layer) -> float:
    """The angular variance of the layer's lobe around ω in its map, (1 + µ)²ν (the warp scales angles)."""
    return (1.0 + layer.mu) ** 2 * layer.nu


def _rotate(e: _Edit, layer: Layer, _ctx, _base) -> Layer:
    axis = e.data.get("axis")
    if axis is None:
        e.fail("axis", "required")
    try:
        r = rotation_matrix(axis, e.number("degrees"))
    except ValueError as exc:
        e.fail("axis", str(exc))
    layer.rotation = r @ layer.rotation
    return layer


def _color(e: _Edit, layer: Layer, _ctx, _base) -> Layer:
    hue = e.number("hue", 0.0)
    sat = e.number("saturation", 1.0, low=0.0)
    val = e.number("value", 1.0, low=0.0)
    h, s, v = colorsys.rgb_to_hsv(*(max(0.0, c) for c in layer.base_color))
    h = (h + hue / 360.0) % 1.0
    s = min(1.0, s * sat)
    layer.base_color = tuple(float(c) for c in colorsys.hsv_to_rgb(h, s, v * val))
    return layer


def _intensity(e: _Edit, layer: Layer, _ctx, _base) -> Layer:
    layer.intensity *= e.number("scale", low=0.0)
    return layer


def _roughness(e: _Edit, layer: Layer, ctx, _base) -> Layer:
    delta = e.number("variance")
    nu = max(0.0, layer.nu + delta)
    mu = mu_of_nu(nu)
    if delta > 0:
        from clmatcap.edit.blur import blur_paraboloid

        added = (1.0 + mu) ** 2 * nu - map_lobe(layer)
        if added > 0:
            layer.pmap = np.asarray(blur_paraboloid(ctx, layer.pmap, variance=float(added)), dtype=np.float32)
    layer.nu, layer.mu = nu, mu
    return layer


def _silhouette(e: _Edit, layer: Layer, _ctx, _base) -> Layer:
    theta0 = e.number("theta0", low=0.0, high=89.999)
    layer.silhouette = {
        "theta0": math.radians(theta0),
        "m1": e.number("m1", 0.0),
        "alpha1": e.number("alpha1"),
    }
    return layer


def _mix(e: _Edit, layer: Layer, _ctx, base: Path) -> Layer:
    source = Appearance.load(e.path("source", base)).layer(layer.name).copy()
    source.pmap = resample_map(source.pmap, layer.size)
    return source


def _paint(e: _Edit, layer: Layer, _ctx, _base) -> Layer:
    from clmatcap.edit.paint import paint_gaussian

    if "direction" in e.data:
        direction = e.direction("direction")
    elif "at" in e.data:
        from clmatcap.edit.paint import screen_to_direction

        x, y = e.vector("at", 2)
        size = e.number("size", low=1)
        try:  # pixel (column, row) -> its centre
            direction = np.asarray(
                screen_to_direction(x + 0.5, y + 0.5, size=int(size), mu=layer.mu, rotation=layer.rotation),
                dtype=np.float64,
            )
        except ValueError as exc:
            e.fail("at", str(exc))
    else:
        e.fail("direction", "give 'direction' [x, y, z] or 'at' [x, y] with 'size'")
    color = e.vector("color", 3)
    variance = e.number("variance", 0.01, low=0.0)
    layer.pmap = np.asarray(
        paint_gaussian(layer.pmap, direction=direction, color=color, variance=variance, nu=map_lobe(layer)),
        dtype=np.float32,
    )
    return layer


def _light(e: _Edit, layer: Layer, ctx, base: Path) -> Layer:
    from clmatcap.edit.paint import place_bitmap

    image = _read_image(e.path("image", base), _colorspace(e, "srgb"), alpha=True)
    layer.pmap = np.asarray(
        place_bitmap(
            layer.pmap,
            image,
            direction=e.direction("direction"),
            angular_size=e.number("angular_size", low=1e-6, high=math.pi),
            nu=map_lobe(layer),
            ctx=ctx,
        ),
        dtype=np.float32,
    )
    return layer


def _texture(e: _Edit, layer: Layer, _ctx, base: Path) -> Layer:
    layer.textures = [*layer.textures, _read_image(e.path("image", base), _colorspace(e, "data"))]
    return layer


_APPLY = {
    "rotate": _rotate,
    "color": _color,
    "intensity": _intensity,
    "roughness": _roughness,
    "silhouette": _silhouette,
    "mix": _mix,
    "paint": _paint,
    "light": _light,
    "texture": _texture,
}


def apply_edits(ctx, appearance: Appearance, edits, *, base_dir: str | Path | None = None) -> Appearance:
    """Apply an ordered list of edits to a copy of ``appearance``.

    Parameters
    ----------
    ctx : pyopencl.Context
        For the edits that run kernels (roughness).
    appearance : Appearance
        Left unchanged.
    edits : sequence of dict
        See the module docstring.
    base_dir : path, keyword-only
        Folder that relative file names (mix, light, texture) are relative to
        (the edit file's folder); default the current directory.

    Returns
    -------
    Appearance
        The edited copy.

    Raises
    ------
    EditError
        An edit is malformed; the message names its position (from 1) and field.
    """
    base = Path(base_dir) if base_dir is not None else Path.cwd()
    validate_edits(edits)  # every name checked before the first edit runs
    out = appearance.copy()
    for index, data in enumerate(edits):
        e = _Edit(index, data)
        names = e.components()
        if e.op == "mix" and len(names) != 1:
            e.fail("component", "mix replaces one layer: give 'low' or 'high'")
        for name in names:
            layer = _APPLY[e.op](e, out.layer(name), ctx, base)
            layer.name = name
            setattr(out, name, layer)
        log.debug("edit %d: %s on %s", index + 1, e.op, ", ".join(names))
    return out


__all__ = ["apply_edits", "load_edits", "validate_edits", "parse_rotate", "map_lobe", "OPS", "FIELDS"]
