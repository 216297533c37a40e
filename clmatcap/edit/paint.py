"""Painting and light sources in a component's paraboloid map (paper §5.1, Fig. 10).

A brush stroke or a light is added in the map's own direction space (ω, after
the warp).  Since the map holds lighting already filtered by the component's
lobe of variance ν, a new feature must be filtered the same way: "we use
Gaussian footprints since they enable such a blurring analytically" (§5.1) —
a Gaussian of variance v blurred by one of variance ν is a Gaussian of
variance v + ν.

* :func:`paint_gaussian` adds color · exp(-γ² / (2 (v + ν))) at every texel
  (guard band included, so the footprint is seamless), γ the angle to the
  stroke's direction: the peak is ``color`` (the amplitude an artist picks),
  or, with ``conserve_energy=True``, color · v / (v + ν), the peak of the
  unblurred stroke's energy spread by the blur (planar approximation).
* :func:`place_bitmap` projects an image onto the sphere around a direction
  with the gnomonic projection (tangent plane), the larger image side
  spanning ``angular_size``, image up towards view-space +y (towards -z when
  the direction is ±y), and composites it *over* the map (a light replaces
  what was there): out = map · (1 - A) + L, with L the image's premultiplied
  colour and A its coverage, both blurred on the sphere by ν with
  :func:`clmatcap.edit.blur.blur_paraboloid` (a per-pixel analytic blur
  of a bitmap is not available).  Image pixels are sampled bilinearly at
  texel centres: an image much finer than the map's texels aliases.
* :func:`screen_to_direction` maps a point of an N × N rendered sphere to
  the direction its pixel looks up.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from clmatcap import conventions
from clmatcap.edit.blur import blur_paraboloid

log = logging.getLogger(__name__)


def _unit(direction, name: str) -> np.ndarray:
    d = np.asarray(direction, dtype=np.float64)
    if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d) == 0:
        raise ValueError(f"{name}: expected a non-zero 3-vector, got {direction!r}")
    return d / np.linalg.norm(d)


def _check_map(pmap, name: str) -> np.ndarray:
    pmap = np.asarray(pmap)
    if pmap.ndim != 3 or pmap.shape[1] != 2 * pmap.shape[0] or pmap.shape[2] != 3:
        raise ValueError(f"{name}: expected a dual paraboloid map of shape (S, 2S, 3), got {pmap.shape}")
    return pmap


def paint_gaussian(
    pmap: np.ndarray, *, direction, color, variance: float, nu: float, conserve_energy: bool = False
) -> np.ndarray:
    """Accumulate a Gaussian brush footprint into a dual paraboloid map (paper §5.1).

    Parameters
    ----------
    pmap : ndarray, shape (S, 2S, 3)
        The component's map; not modified.
    direction : sequence of 3 floats
        Centre of the stroke in the map's direction space (normalised here).
    color : sequence of 3 floats
        Linear RGB amplitude of the footprint at its centre.
    variance : float
        Angular variance of the brush, rad² (> 0, or ≥ 0 when ``nu`` > 0).
    nu : float
        The component's filter variance in the same direction space; the
        footprint's variance is ``variance + nu`` (Gaussians convolve by
        adding variances).
    conserve_energy : bool
        Scale the peak by variance / (variance + nu), as the blur of a
        stroke of peak ``color`` would.

    Returns
    -------
    ndarray, float32, shape (S, 2S, 3)
        pmap + footprint.
    """
    pmap = _check_map(pmap, "paint_gaussian")
    d = _unit(direction, "paint_gaussian: direction")
    color = np.asarray(color, dtype=np.float64)
    if color.shape != (3,) or not np.all(np.isfinite(color)):
        raise ValueError(f"paint_gaussian: color must be 3 finite floats, got {color!r}")
    total = float(variance) + float(nu)
    if not (variance >= 0 and nu >= 0 and total > 0):
        raise ValueError(
            f"paint_gaussian: need variance >= 0, nu >= 0, variance + nu > 0; "
            f"got variance={variance}, nu={nu}"
        )
    dirs = conventions.paraboloid_directions(pmap.shape[0])
    gamma = np.arccos(np.clip(dirs @ d, -1.0, 1.0))
    amplitude = color * (variance / total if conserve_energy else 1.0)
    footprint = np.exp(-(gamma**2) / (2.0 * total))[..., None] * amplitude
    return (pmap + footprint).astype(np.float32)


def tangent_frame(direction) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(right, up, d): an orthonormal frame at ``direction``, ``up`` towards +y (-z at the poles ±y)."""
    d = _unit(direction, "tangent_frame: direction")
    ref = np.array([0.0, 1.0, 0.0]) if abs(d[1]) < 0.999 else np.array([0.0, 0.0, -np.sign(d[1])])
    up = ref - (ref @ d) * d
    up /= np.linalg.norm(up)
    right = np.cross(up, d)
    return right, up, d


def project_bitmap(image: np.ndarray, *, direction, angular_size: float, size: int) -> np.ndarray:
    """Premultiplied RGB and coverage of an image projected onto the sphere, (S, 2S, 4).

    Gnomonic projection: a texel direction e with e · d > 0 lands at
    (e · right, e · up) / (e · d) in the tangent plane, the image spanning
    ±tan(angular_size / 2) along its larger side.  An RGBA image's alpha is
    its coverage (straight, not premultiplied); RGB images cover their rectangle.
    """
    image = np.asarray(image, dtype=np.float64)
    if image.ndim != 3 or image.shape[2] not in (3, 4) or min(image.shape[:2]) < 1:
        raise ValueError(f"place_bitmap: expected an (H, W, 3) or (H, W, 4) image, got {image.shape}")
    if not (0 < angular_size < math.pi):
        raise ValueError(f"place_bitmap: angular_size must be in (0, pi) radians, got {angular_size}")
    h, w = image.shape[:2]
    if image.shape[2] == 3:
        image = np.concatenate([image, np.ones((h, w, 1))], axis=2)
    rgba = np.concatenate([image[..., :3] * image[..., 3:], image[..., 3:]], axis=2)
    right, up, d = tangent_frame(direction)
    dirs = conventions.paraboloid_directions(size)
    depth = dirs @ d
    ahead = depth > 1e-6
    safe = np.where(ahead, depth, 1.0)
    half_span = math.tan(angular_size / 2.0)
    pixels = max(h, w) / (2.0 * half_span)  # image pixels per tangent-plane unit
    x = w / 2.0 + (dirs @ right) / safe * pixels
    y = h / 2.0 - (dirs @ up) / safe * pixels
    out = conventions.bilinear(rgba, x, y, outside="zero")
    out[~ahead] = 0.0
    return out


def place_bitmap(
    pmap: np.ndarray, image: np.ndarray, *, direction, angular_size: float, nu: float, ctx=None
) -> np.ndarray:
    """Place an image as a light source around a direction of the map (paper §5.1, Fig. 10).

    Parameters
    ----------
    pmap : ndarray, shape (S, 2S, 3)
        The component's map; not modified.
    image : ndarray, shape (H, W, 3) or (H, W, 4)
        Linear RGB (and straight alpha) of the light.
    direction : sequence of 3 floats
        Where the image's centre goes, in the map's direction space.
    angular_size : float
        Angle spanned by the image's larger side, radians, in (0, π).
    nu : float
        The component's filter variance: the light is blurred by it on the sphere.
    ctx : pyopencl.Context, optional
        Context for the blur (default :func:`clmatcap.opencl.device.get_context`).

    Returns
    -------
    ndarray, float32, shape (S, 2S, 3)
        map · (1 - A) + L: the light replaces what was behind it.
    """
    pmap = _check_map(pmap, "place_bitmap")
    if not (np.isfinite(nu) and nu >= 0):
        raise ValueError(f"place_bitmap: nu must be finite and >= 0, got {nu}")
    layer = project_bitmap(image, direction=direction, angular_size=angular_size, size=pmap.shape[0]).astype(
        np.float32
    )
    if nu > 0:
        if ctx is None:
            from clmatcap.opencl.device import get_context

            ctx = get_context()
        layer = blur_paraboloid(ctx, layer, variance=float(nu))
    coverage = np.clip(layer[..., 3:], 0.0, 1.0)
    return (pmap * (1.0 - coverage) + layer[..., :3]).astype(np.float32)


def screen_to_direction(x, y, *, size: int, mu: float, rotation=None) -> np.ndarray:
    """The map direction a point of an N × N rendered sphere looks up.

    Parameters
    ----------
    x, y : float or ndarray
        Continuous pixel coordinates (pixel (i, j) covers [i, i+1) × [j, j+1),
        its centre is (i + .5, j + .5), as in
        :func:`clmatcap.conventions.normal_to_pixel`); for an integer pixel
        index pass ``i + 0.5``.
    size : int
        N, the render's width and height (the disk is inscribed).
    mu : float
        The component's slope: ω = warp(n, µ).
    rotation : array_like (3, 3), optional
        The component's lighting rotation Q (a light seen at d is seen at Q·d),
        so the lookup is Q⁻¹ ω.

    Returns
    -------
    ndarray, shape broadcast(x, y).shape + (3,)
        Unit directions.

    Raises
    ------
    ValueError
        When a point is outside the sphere's disk.
    """
    disk = conventions.Disk.inscribed(int(size), int(size))
    x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    n, inside = conventions.uv_normal(*conventions.point_uv(x, y, disk))
    if not np.all(inside):
        raise ValueError(
            f"screen_to_direction: point(s) outside the sphere's disk of a "
            f"{size}x{size} render: x={x!r}, y={y!r}"
        )
    omega = conventions.warp(n, mu)
    if rotation is not None:
        q = np.asarray(rotation, dtype=np.float64)
        if q.shape != (3, 3):
            raise ValueError(f"screen_to_direction: rotation must be 3x3, got {q.shape}")
        omega = np.linalg.solve(q, omega.reshape(-1, 3).T).T.reshape(omega.shape)
        omega /= np.linalg.norm(omega, axis=-1, keepdims=True)
    return omega
