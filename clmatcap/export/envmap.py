"""Environment maps for other tools: the dual paraboloid maps as a lat-long (equirectangular) EXR.

Each layer's map is white balanced (divided by α0, paper §4.2); the
environment map puts α0 back, and the layer's edits that live in map space
(rotation Q, intensity, colour; §5): texel direction d holds

    α0 · intensity · map(Q⁻¹ d)

for one component, or the sum of both for ``"both"``.  The view-space edits
(silhouette, screen-space textures) have no meaning on an environment and are
left out (logged).

Axis convention (lat-long, W × H with H = W / 2)
------------------------------------------------
View space as everywhere in clmatcap: +x right, +y up, +z toward the viewer.
Pixel (column i, row j) has u = (i + .5) / W, v = (j + .5) / H, longitude
φ = 2π (u − ½) and latitude λ = π (½ − v); its direction is

    d = (cos λ cos φ,  sin λ,  cos λ sin φ).

So the top row is +y (up), the bottom row −y; along the equator the centre
column is +x, three quarters of the way across (u = ¾) is +z, the view
direction (the middle of the MatCap), u = ¼ is −z and the left and right
edges are −x.  This is chosen so that both tools put the MatCap's front in
front of their default camera:

* **three.js** (``EquirectangularReflectionMapping``, ``scene.environment`` /
  ``background``): its ``equirectUv(dir)`` is u = atan2(dir.z, dir.x)/2π + ½,
  v = asin(dir.y)/π + ½ with v = 1 the top row (``flipY``), and its default
  camera looks down −z from +z: three.js world space *is* clmatcap's view
  space, and a mirror sphere seen by that camera shows the MatCap.
* **Blender** (World → Environment Texture, default mapping): Cycles and
  EEVEE take u = ½ − atan2(Y, X)/2π, v = asin(Z)/π + ½ (v = 1 the top row),
  Z up.  With view space = Blender's *Front* view (numpad 1: camera on −Y
  looking toward +Y), that is world (X, Y, Z) = (x, −z, y), the same formula
  gives the same pixels.  The view direction +z is world −Y, which faces a
  camera placed as the Front view.

The EXR header says so: the standard OpenEXR ``envmap`` attribute is
LATLONG (OpenImageIO ``textureformat`` = "LatLong Environment"),
``clmatcap:envmap`` = "latlong" and ``clmatcap:envmap_convention`` holds the
sentence :data:`CONVENTION`.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from clmatcap.conventions import paraboloid_lookup
from clmatcap.edit.appearance import Appearance, Layer

log = logging.getLogger(__name__)

#: Written into the EXR header (``clmatcap:envmap_convention``).
CONVENTION = (
    "lat-long; view space +x right, +y up, +z toward the viewer; top row +y; centre column +x; "
    "u = 3/4 is +z (the MatCap's centre), u = 1/4 is -z, left/right edges -x; "
    "u = atan2(z, x)/2pi + 1/2, v(from top) = 1/2 - asin(y)/pi; "
    "three.js: world = view space (default camera looks down -z); "
    "Blender: world (X, Y, Z) = (x, -z, y), +z faces the Front-view camera"
)
COMPONENTS = ("low", "high", "both")


def latlong_directions(width: int) -> np.ndarray:
    """Unit directions (H, W, 3) float64 of the pixel centres of a W × W/2 lat-long map.

    Parameters
    ----------
    width : int
        W, even, ≥ 4.
    """
    width = _check_width(width)
    height = width // 2
    phi = 2.0 * np.pi * ((np.arange(width) + 0.5) / width - 0.5)
    lam = np.pi * (0.5 - (np.arange(height) + 0.5) / height)
    cl, sl = np.cos(lam)[:, None], np.sin(lam)[:, None]
    return np.stack(
        [cl * np.cos(phi)[None, :], np.broadcast_to(sl, (height, width)), cl * np.sin(phi)[None, :]], axis=-1
    )


def direction_to_latlong(d: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Continuous pixel coordinates (x, y) of unit directions (..., 3) in a W × W/2 lat-long map.

    ``x`` in [0, W), ``y`` in [0, H]; a pixel's centre is at (i + .5, j + .5).
    """
    width = _check_width(width)
    d = np.asarray(d, dtype=np.float64)
    u = np.arctan2(d[..., 2], d[..., 0]) / (2.0 * np.pi) + 0.5
    v = 0.5 - np.arcsin(np.clip(d[..., 1], -1.0, 1.0)) / np.pi
    return np.mod(u, 1.0) * width, v * (width // 2)


def default_width(appearance: Appearance) -> int:
    """A power of two ≥ π·S: the paraboloid map's finest texels (2/S rad, at its rim) are not lost."""
    size = max(appearance.low.size, appearance.high.size)
    return int(min(16384, max(64, 2 ** math.ceil(math.log2(math.pi * size)))))


def _layer_env(layer: Layer, dirs: np.ndarray) -> np.ndarray:
    looked = paraboloid_lookup(layer.pmap, dirs @ np.linalg.inv(layer.rotation).T)  # map(Q⁻¹ d)
    return looked * np.asarray(layer.base_color, dtype=np.float64) * layer.intensity


def latlong(appearance: Appearance, *, component: str = "both", width: int | None = None) -> np.ndarray:
    """Resample the dual paraboloid map(s) to a lat-long environment map.

    Parameters
    ----------
    appearance : Appearance
        Edits already applied (rotation, intensity and colour are used).
    component : {"low", "high", "both"}, keyword-only
        One layer, or their sum.
    width : int, keyword-only
        W (even); H = W / 2.  Default :func:`default_width`.

    Returns
    -------
    numpy.ndarray
        (H, W, 3) float32, linear, α0 included.
    """
    if component not in COMPONENTS:
        raise ValueError(f"component must be one of {', '.join(COMPONENTS)}, got {component!r}")
    width = default_width(appearance) if width is None else width
    dirs = latlong_directions(width)
    names = ("low", "high") if component == "both" else (component,)
    out = np.zeros(dirs.shape, dtype=np.float64)
    for name in names:
        layer = appearance.layer(name)
        if layer.silhouette or layer.textures:
            log.info(
                "%s layer: silhouette and screen-space textures are view-space edits, "
                "not part of the environment map",
                name,
            )
        out += _layer_env(layer, dirs)
    return out.astype(np.float32)


def write_envmap(
    path: str | Path, image: np.ndarray, *, component: str, attributes: dict | None = None
) -> Path:
    """Write a lat-long map as a half-float, zip EXR with the convention in its header."""
    from clmatcap.io.images import write_exr

    path = Path(path)
    if path.suffix.lower() != ".exr":
        raise ValueError(f"{path}: an environment map is written as .exr")
    attrs = {
        "textureformat": "LatLong Environment",  # the standard OpenEXR `envmap` attribute = LATLONG
        "clmatcap:envmap": "latlong",
        "clmatcap:envmap_convention": CONVENTION,
        "clmatcap:component": component,
    }
    attrs.update(attributes or {})
    path.parent.mkdir(parents=True, exist_ok=True)
    write_exr(path, image, attributes=attrs)
    return path


def envmap(
    ctx,
    appearance: Appearance,
    output: str | Path,
    *,
    component: str = "both",
    width: int | None = None,
    edits=(),
    base_dir: str | Path | None = None,
) -> Path:
    """Write a decomposition's environment as a lat-long EXR (see the module docstring).

    Parameters
    ----------
    ctx : pyopencl.Context
        For edits that run kernels.
    appearance : Appearance
    output : path
        ``.exr``.
    component : {"low", "high", "both"}, keyword-only
    width : int, keyword-only
        W, even; default :func:`default_width`.
    edits : sequence of dict, keyword-only
        Applied first (e.g. a rotate edit).
    base_dir : path, keyword-only
        Folder that file names in the edits are relative to.

    Returns
    -------
    pathlib.Path
    """
    from clmatcap.edit.edits import apply_edits

    output = Path(output)
    if output.suffix.lower() != ".exr":
        raise ValueError(f"{output}: an environment map is written as .exr")
    edited = apply_edits(ctx, appearance, list(edits), base_dir=base_dir) if edits else appearance
    image = latlong(edited, component=component, width=width)
    write_envmap(output, image, component=component, attributes={"clmatcap:edits": len(list(edits))})
    log.info("%s: %s lat-long environment, %d x %d px", output, component, image.shape[1], image.shape[0])
    return output


def _check_width(width) -> int:
    width = int(width)
    if width < 4 or width % 2 or width > 32768:
        raise ValueError(f"lat-long width must be even and within 4..32768, got {width}")
    return width


__all__ = [
    "latlong",
    "latlong_directions",
    "direction_to_latlong",
    "envmap",
    "write_envmap",
    "default_width",
    "CONVENTION",
    "COMPONENTS",
]
