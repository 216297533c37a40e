"""Screen-space normal maps read from images, for rendering with a decomposition (paper §5).

A normal map holds, per pixel, the view-space normal n (+x right, +y up, +z
toward the viewer, the MatCap's convention of :mod:`clmatcap.conventions`):

* float images (OpenEXR, float TIFF, HDR): the values are n;
* integer images (8/16-bit PNG, JPEG, TIFF): the usual 0.5·n + 0.5 encoding,
  decoded as plain numbers: a normal map is data, so no sRGB or gamma curve is
  undone, whatever the file is tagged with.

The mask is the alpha channel (> 0.5) when the file has one that is not
constant; otherwise the pixels whose decoded |n| is within ``tolerance`` of 1
and whose n_z > 0 (a zero or mid-grey background decodes to |n| far from 1).
Normals are renormalised inside the mask and zero outside.  EXIF orientation
is not applied (it would have to rotate the vectors too).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from clmatcap.errors import InputError
from clmatcap.io.images import read_float

log = logging.getLogger(__name__)

ENCODINGS = ("auto", "direct", "offset")


def read_normal_map(
    path: str | os.PathLike,
    *,
    encoding: str = "auto",
    tolerance: float = 0.1,
    flip_y: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Read a screen-space normal map and its mask.

    Parameters
    ----------
    path : str or path-like
        Any image OpenImageIO reads with 3 colour channels (R, G, B = n_x,
        n_y, n_z), optionally an alpha channel.
    encoding : {"auto", "direct", "offset"}
        ``"direct"``: values are n; ``"offset"``: values are 0.5·n + 0.5 in
        [0, 1]; ``"auto"``: direct for float/half files, offset for integer ones.
    tolerance : float
        Without a varying alpha, a pixel belongs to the mask when
        ``abs(|n| - 1) < tolerance`` and n_z > 0.
    flip_y : bool
        Negate n_y (maps written with +y down, "DirectX" style).

    Returns
    -------
    normals : numpy.ndarray
        (H, W, 3) float32 unit normals inside the mask, zero outside.
    mask : numpy.ndarray
        (H, W) bool.

    Raises
    ------
    InputError
        The file cannot be read, has too few channels, holds non-finite
        values, or no pixel qualifies as a normal.
    ValueError
        Bad ``encoding`` or ``tolerance``.
    """
    path = Path(path)
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
    if not 0.0 < tolerance < 1.0:
        raise ValueError(f"tolerance must lie in (0, 1), got {tolerance!r}")
    # integer data is scaled linearly to [0, 1]; no colour transform is applied
    pixels, spec = read_float(path, what="normal map")
    a = pixels.astype(np.float64)
    names = [n.lower() for n in spec.channelnames]
    alpha_index = spec.alpha_channel
    is_float = spec.format.basetype in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE)
    if alpha_index < 0 and "a" in names:
        alpha_index = names.index("a")
    colour = [c for c in range(a.shape[2]) if c != alpha_index]
    if len(colour) < 3:
        raise InputError(f"{path}: a normal map needs 3 colour channels (n_x, n_y, n_z), got {len(colour)}")
    if all(c in names for c in "rgb"):
        colour = [names.index(c) for c in "rgb"]
    else:
        colour = colour[:3]
    if not np.all(np.isfinite(a)):
        raise InputError(f"{path}: normal map holds NaN or infinite values")
    n = a[:, :, colour]
    offset = encoding == "offset" or (encoding == "auto" and not is_float)
    if offset:
        n = 2.0 * n - 1.0
    if flip_y:
        n[:, :, 1] = -n[:, :, 1]
    length = np.linalg.norm(n, axis=2)

    alpha = a[:, :, alpha_index] if alpha_index >= 0 else None
    if alpha is not None and alpha.min() != alpha.max():
        mask = alpha > 0.5
        source = "alpha"
    else:
        mask = (np.abs(length - 1.0) < tolerance) & (n[:, :, 2] > 0.0)
        source = f"|n| within {tolerance:g} of 1 and n_z > 0"
    mask &= length > 1e-6  # a zero vector has no direction
    if not mask.any():
        raise InputError(
            f"{path}: no valid normals (mask from {source} is empty; encoding "
            f"{'0.5 n + 0.5' if offset else 'direct'})"
        )
    out = np.zeros(n.shape, np.float32)
    out[mask] = (n[mask] / length[mask][:, None]).astype(np.float32)
    log.debug(
        "%s: %dx%d normal map, %s encoding, %d pixels in the mask (%s)",
        path,
        a.shape[1],
        a.shape[0],
        "offset" if offset else "direct",
        int(mask.sum()),
        source,
    )
    return out, mask


def encode_normal_map(normals: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Normals in the 0.5·n + 0.5 encoding of integer normal maps, zero (RGB and alpha) outside the mask.

    Parameters
    ----------
    normals : numpy.ndarray
        (H, W, 3) unit normals.
    mask : numpy.ndarray, optional
        (H, W) bool; when given, an alpha channel (1 inside) is appended.

    Returns
    -------
    numpy.ndarray
        (H, W, 3) or (H, W, 4) float64 in [0, 1], ready to quantise without any transfer curve.
    """
    n = np.asarray(normals, dtype=np.float64)
    if n.ndim != 3 or n.shape[2] != 3:
        raise ValueError(f"normals must be (H, W, 3), got {n.shape}")
    enc = np.clip(0.5 * n + 0.5, 0.0, 1.0)
    if mask is None:
        return enc
    m = np.asarray(mask, dtype=bool)
    enc = enc * m[..., None]
    return np.concatenate([enc, m[..., None].astype(np.float64)], axis=2)


__all__ = ["read_normal_map", "encode_normal_map"]
