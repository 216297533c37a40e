"""The fixed geometric conventions and the one sampler, in numpy; ``kernels/common.h`` is their OpenCL twin.

Every module and test speaks this vocabulary: pixel ↔ normal (:func:`pixel_uv`,
:func:`point_uv`, :func:`uv_normal`, :func:`normal_to_pixel`), warp
(:func:`warp`, :func:`unwarp`), rotation (:func:`rotation_matrix`), bilinear
lookup (:func:`bilinear`) and dual paraboloid addressing
(:func:`texel_directions`, :func:`direction_to_paraboloid`,
:func:`paraboloid_lookup`).  ``tests/test_conventions.py`` compiles
common.h's helpers and checks them against these functions.

View space: +x right, +y up, +z toward the viewer (e2).  A MatCap pixel
(column i, row j) of a disk with centre (cx, cy) and radius r, in pixels, has
screen-space normal n = (u, v, sqrt(1 - u² - v²)) with

    u = (i + .5 - cx) / r,   v = (cy - j - .5) / r,

θ = acos(n_z) and φ = atan2(v, u).  Only pixels with u² + v² < 1 belong to
the disk; the others take no part in any computation.

Warp with slope µ (paper §5): ω = rot(n, µθ) about e2 × n, the direction at
elevation (1 + µ)θ with the azimuth of n.  Unwarping (§4.2) divides the
elevation by 1 + µ; directions whose unwarped elevation exceeds π/2 were never
seen by the MatCap: they form the blind spot.

Dual paraboloid map of size S: one 2S × S image, front half (z ≥ 0) on the
left, back half (z ≤ 0) on the right.  Texel (i, j) of a half has
s = (i + .5)/S·2 - 1, t = 1 - (j + .5)/S·2 and direction
(2s, 2t, ±(1 - s² - t²)) / (1 + s² + t²).  Texels with s² + t² > 1 still
hold the direction the formula gives (it lies on the other hemisphere): a
free guard band that keeps bilinear lookups seamless.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Disk:
    """The sphere's disk in an image of ``width`` × ``height`` pixels."""

    cx: float
    cy: float
    r: float
    width: int
    height: int

    @classmethod
    def inscribed(cls, width: int, height: int) -> Disk:
        """The default: the largest disk centred in the image."""
        return cls(width / 2.0, height / 2.0, min(width, height) / 2.0, width, height)

    @property
    def diameter(self) -> int:
        return max(1, int(round(2.0 * self.r)))

    def as_dict(self) -> dict:
        return {"cx": self.cx, "cy": self.cy, "r": self.r}


def disk_uv(disk: Disk) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel (u, v) planes of shape (height, width), float64."""
    i = np.arange(disk.width, dtype=np.float64)
    j = np.arange(disk.height, dtype=np.float64)
    u, v = pixel_uv(i[None, :], j[:, None], disk)
    return np.broadcast_to(u, (disk.height, disk.width)), np.broadcast_to(v, (disk.height, disk.width))


@functools.lru_cache(maxsize=8)
def disk_mask(disk: Disk) -> np.ndarray:
    """True on the pixels that belong to the disk, u² + v² < 1 (read-only, cached per disk).

    Computed on its own, as :func:`uv_normal` decides it, so that asking for
    the mask does not make and cache the float64 normals (400 MiB at 4096²).
    """
    u, v = disk_uv(disk)
    mask = u * u + v * v < 1.0
    mask.flags.writeable = False
    return mask


@functools.lru_cache(maxsize=8)
def disk_normals(disk: Disk) -> tuple[np.ndarray, np.ndarray]:
    """Normals (height, width, 3) float64 and the disk mask; normals are 0 outside.

    Cached per disk (every stage asks for them) and returned read-only.
    """
    n, mask = uv_normal(*disk_uv(disk))
    n.flags.writeable = False
    mask.flags.writeable = False
    return n, mask


def normal_to_pixel(n: np.ndarray, disk: Disk) -> tuple[np.ndarray, np.ndarray]:
    """Continuous pixel coordinates (x, y) of normals; pixel (i, j) has centre (i + .5, j + .5)."""
    n = np.asarray(n, dtype=np.float64)
    return disk.cx + n[..., 0] * disk.r, disk.cy - n[..., 1] * disk.r


def theta_phi(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Elevation from the view vector and azimuth of unit directions."""
    n = np.asarray(n, dtype=np.float64)
    return np.arccos(np.clip(n[..., 2], -1.0, 1.0)), np.arctan2(n[..., 1], n[..., 0])


def from_theta_phi(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    theta = np.asarray(theta, dtype=np.float64)
    phi = np.asarray(phi, dtype=np.float64)
    s = np.sin(theta)
    return np.stack([s * np.cos(phi), s * np.sin(phi), np.cos(theta)], axis=-1)


def warp(n: np.ndarray, mu: float) -> np.ndarray:
    """ω = rot(n, µθ) about e2 × n: elevation (1 + µ)θ, same azimuth."""
    theta, phi = theta_phi(n)
    return from_theta_phi((1.0 + mu) * theta, phi)


def unwarp(omega: np.ndarray, mu: float) -> tuple[np.ndarray, np.ndarray]:
    """The normal whose warp is ω, and whether ω is seen at all (False: blind spot)."""
    theta_w, phi = theta_phi(omega)
    theta = theta_w / (1.0 + mu)
    return from_theta_phi(theta, phi), theta <= np.pi / 2


def mu_of_nu(nu: float) -> float:
    """Slope as a function of filter variance, µ(ν) = 1 - 0.3ν - 1.1ν², clamped to [0, 1]."""
    nu = float(nu)  # Python floats: the fit asks for µ of one ν a few hundred times, np.clip costs 8 µs
    return min(max(1.0 - 0.3 * nu - 1.1 * nu * nu, 0.0), 1.0)


def half_texel_directions(i, j, size: int, *, back) -> np.ndarray:
    """Directions of texels (column i, row j) of one S × S half, shape i.shape + (3,).

    ``i`` counts from the half's own left edge and may lie beyond it (i < 0 or
    i ≥ S): the formula extends past the half's border, as the guard band does.
    """
    i, j, back = np.broadcast_arrays(np.asarray(i), np.asarray(j), np.asarray(back, dtype=bool))
    s = (i + 0.5) / size * 2.0 - 1.0
    t = 1.0 - (j + 0.5) / size * 2.0
    q = s * s + t * t
    z = np.where(back, -1.0, 1.0) * (1.0 - q)
    return np.stack([2 * s, 2 * t, z], axis=-1) / (1.0 + q)[..., None]


def texel_directions(i: np.ndarray, j: np.ndarray, size: int) -> np.ndarray:
    """Directions of texels (column i, row j) of the 2S × S dual paraboloid map, shape i.shape + (3,)."""
    i, j = np.broadcast_arrays(np.asarray(i), np.asarray(j))
    back = i >= size
    return half_texel_directions(np.where(back, i - size, i), j, size, back=back)


def paraboloid_directions(size: int) -> np.ndarray:
    """Directions of every texel of the 2S × S dual paraboloid map, shape (S, 2S, 3)."""
    j, i = np.mgrid[0:size, 0 : 2 * size]
    return texel_directions(i, j, size)


def direction_to_paraboloid(omega: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Continuous texel coordinates (x, y) in the 2S × S map; texel (i, j) has centre (i + .5, j + .5).

    z ≥ 0 goes to the front half (left), z < 0 to the back half (right).
    """
    omega = np.asarray(omega, dtype=np.float64)
    x, y, z = omega[..., 0], omega[..., 1], omega[..., 2]
    front = z >= 0
    denom = np.where(front, 1.0 + z, 1.0 - z)
    s, t = x / denom, y / denom
    px = (s + 1.0) * 0.5 * size + np.where(front, 0.0, size)
    py = (1.0 - t) * 0.5 * size
    return px, py


def grown(mask: np.ndarray, steps: int = 1) -> np.ndarray:
    """``scipy.ndimage.binary_dilation(mask, iterations=steps)`` of a 2D mask: each pixel that is,
    or has a 4-neighbour that is, in the mask, nothing beyond the edges, ``steps`` times; by
    shifted ORs, a tenth of scipy's time and less."""
    out = np.array(mask, dtype=bool)
    for _ in range(steps):
        prev = out.copy()
        out[1:] |= prev[:-1]
        out[:-1] |= prev[1:]
        out[:, 1:] |= prev[:, :-1]
        out[:, :-1] |= prev[:, 1:]
    return out


def all_finite(a: np.ndarray) -> bool:
    """Whether every value of ``a`` is finite, from its largest and smallest (a NaN or an
    infinity reaches them): two reductions and no temporary, where ``np.isfinite(a).all()``
    makes a full-size mask first."""
    a = np.asarray(a)
    return a.size == 0 or bool(np.isfinite(a.max()) and np.isfinite(a.min()))


def luminance(rgb: np.ndarray) -> np.ndarray:
    """Rec. 709 luminance of linear RGB (last axis)."""
    return rgb[..., 0] * 0.2126 + rgb[..., 1] * 0.7152 + rgb[..., 2] * 0.0722


def pixel_uv(i, j, disk: Disk) -> tuple[np.ndarray, np.ndarray]:
    """Disk coordinates (u, v) of pixel centres (column i, row j): the one pixel → normal formula."""
    return (np.asarray(i) + 0.5 - disk.cx) / disk.r, (disk.cy - np.asarray(j) - 0.5) / disk.r


def point_uv(x, y, disk: Disk) -> tuple[np.ndarray, np.ndarray]:
    """Disk coordinates (u, v) of continuous pixel coordinates (x, y), inverse of :func:`normal_to_pixel`."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    return (x - disk.cx) / disk.r, (disk.cy - y) / disk.r


def uv_normal(u, v) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (..., 3) of disk coordinates and whether they are in the disk (u² + v² < 1).

    Outside the disk the normal is (0, 0, 0).
    """
    planes, inside = uv_normal_planes(u, v)
    return np.stack(planes, axis=-1) * inside[..., None], inside


def uv_normal_planes(u, v) -> tuple[np.ndarray, np.ndarray]:
    """The x, y and z planes (3, ...) of :func:`uv_normal`, as they are inside the disk, and
    whether each point is: for point sets, where stacking the last axis would cost a copy."""
    u, v = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64))
    rho2 = u * u + v * v
    z = np.sqrt(np.clip(1.0 - rho2, 0.0, None))
    return np.stack([u, v, z]), rho2 < 1.0


def rotation_matrix(axis, degrees: float) -> np.ndarray:
    """Right-handed rotation by ``degrees`` about ``axis`` (Rodrigues' formula).

    Parameters
    ----------
    axis : {"x", "y", "z"} or array_like
        A view-space axis name (any case) or a non-zero 3-vector.
    degrees : float
        Angle, degrees; positive turns counter-clockwise seen from the axis' tip.

    Returns
    -------
    numpy.ndarray
        (3, 3) float64 with ``R @ v`` the rotated vector.
    """
    if isinstance(axis, str):
        named = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
        if axis.lower() not in named:
            raise ValueError(f"axis must be x, y, z or a 3-vector, got {axis!r}")
        axis = named[axis.lower()]
    a = np.asarray(axis, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) == 0:
        raise ValueError(f"axis must be a non-zero 3-vector, got {axis!r}")
    a = a / np.linalg.norm(a)
    t = math.radians(float(degrees))
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * (k @ k)


def bilinear(
    image: np.ndarray, x, y, *, outside: str = "clamp", usable: np.ndarray | None = None
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Bilinear samples of an (H, W) or (H, W, C) image at continuous pixel coordinates.

    Pixel (i, j) has its centre at (i + .5, j + .5), as everywhere in clmatcap.

    Parameters
    ----------
    image : numpy.ndarray
        (H, W) or (H, W, C) values.
    x, y : array_like
        Continuous coordinates (column, row), broadcast together.
    outside : {"clamp", "zero"}
        Taps beyond the image repeat the edge ("clamp") or read 0 ("zero").
    usable : numpy.ndarray, optional
        (H, W) bool: taps on False pixels (and outside the image) get no
        weight and the others are renormalised; the validity is returned too.

    Returns
    -------
    numpy.ndarray or (numpy.ndarray, numpy.ndarray)
        float64 samples of shape x.shape (+ (C,)); with ``usable``, also the
        mask of samples that had a usable tap (0 where none had).
    """
    if outside not in ("clamp", "zero"):
        raise ValueError(f"outside must be 'clamp' or 'zero', not {outside!r}")
    from clmatcap.loops import bilinear_taps  # numba: imported where first needed

    image = np.asarray(image)
    if image.dtype not in (np.float32, np.float64):
        image = image.astype(np.float64)
    fx = np.asarray(x, dtype=np.float64) - 0.5
    fy = np.asarray(y, dtype=np.float64) - 0.5
    fx, fy = np.broadcast_arrays(fx, fy)
    shape, channels = fx.shape, image.shape[2:]
    # Any strides: a half of a dual paraboloid map is read in place, with its parent's row pitch.
    planes = image.reshape(image.shape[:2] + (-1,)) if image.ndim != 3 else image
    mask = np.ones((1, 1), bool) if usable is None else np.asarray(usable, dtype=bool)
    total = np.empty((fx.size, planes.shape[2]))
    weight = np.empty(fx.size)
    bilinear_taps(planes, fx.ravel(), fy.ravel(), outside == "clamp", mask, usable is not None, total, weight)
    total = total.reshape(shape + channels)
    if usable is None:
        return total
    weight = weight.reshape(shape)
    valid = weight > 0.0
    total /= np.where(valid, weight, 1.0)[(...,) + (None,) * len(channels)]
    return total, valid


def window_reduce(a: np.ndarray, op, size: int, *, cval: float | None = None) -> np.ndarray:
    """``op`` (np.add, np.minimum or np.maximum) over each pixel's ``size`` × ``size`` window
    (odd size, centred) of a 2D image, separably by slicing.

    Beyond the image the window reads ``cval``, or the nearest edge value when it is None
    (scipy.ndimage's ``constant`` and ``nearest`` modes; ``nearest`` is also ``reflect`` for
    three taps).  Minima and maxima equal scipy's filters exactly, sums to rounding, at a
    fifth of the cost of its generic line filters on these small windows.
    """
    half = size // 2
    if size % 2 != 1:
        raise ValueError(f"window size must be odd, got {size}")
    if cval is None:
        p = np.pad(a, half, mode="edge")
    else:
        p = np.pad(a, half, mode="constant", constant_values=cval)
    h, w = a.shape
    if size == 1:
        return p
    # Each pass after the first reduces into the same buffer: no new full-size array per tap.
    rows = op(p[:h], p[1 : 1 + h])
    for k in range(2, size):
        op(rows, p[k : k + h], out=rows)
    out = op(rows[:, :w], rows[:, 1 : 1 + w])
    for k in range(2, size):
        op(out, rows[:, k : k + w], out=out)
    return out


def paraboloid_lookup(pmap: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Seamless bilinear lookup of unit directions in a 2S × S dual paraboloid map (float64).

    z ≥ 0 reads the front half, z < 0 the back half, each with :func:`bilinear`
    clamped to that half: near the half's circle the taps fall on guard-band
    texels (s² + t² > 1), which hold the directions just across the seam, so
    the interpolation is continuous there.  ``lookup`` in ``kernels/render.cl``
    is the OpenCL twin.

    Parameters
    ----------
    pmap : numpy.ndarray
        (S, 2S) or (S, 2S, C) map.
    omega : array_like
        (..., 3) unit directions.

    Returns
    -------
    numpy.ndarray
        (...,) or (..., C) float64 values.
    """
    pmap = np.asarray(pmap)
    size = pmap.shape[0]
    if pmap.ndim < 2 or pmap.shape[1] != 2 * size:
        raise ValueError(f"a dual paraboloid map has shape (S, 2S[, C]), got {pmap.shape}")
    omega = np.asarray(omega, dtype=np.float64)
    px, py = direction_to_paraboloid(omega, size)
    front = omega[..., 2] >= 0
    out = np.empty(front.shape + pmap.shape[2:])
    back = ~front
    out[front] = bilinear(pmap[:, :size], px[front], py[front])
    out[back] = bilinear(pmap[:, size:], px[back] - size, py[back])
    return out


def check_image_of_disk(image: np.ndarray, disk: Disk, what: str = "component") -> np.ndarray:
    """``image`` as an array, after checking it is an (H, W, 3) RGB image of the disk's frame.

    Raises
    ------
    ValueError
        Naming ``what`` and the shapes, when it is not.
    """
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"{what} must be an (H, W, 3) RGB image, got shape {image.shape}")
    if image.shape[:2] != (disk.height, disk.width):
        raise ValueError(
            f"{what} of {image.shape[1]}x{image.shape[0]} px does not match the "
            f"disk's {disk.width}x{disk.height} image"
        )
    return image
