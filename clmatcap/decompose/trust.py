"""The erosion sources the robust opening trusts (paper §4.1, made to survive real art).

Real files break the literal definition: one black pixel anywhere in a
hemisphere (a dead pixel, an outline, the dark anti-aliased rim most MatCaps
have) drives the erosion's minimum to 0 over that whole hemisphere, and the
low component vanishes.  So by default (``sources="trusted"``) the erosion
takes its minimum over *trusted* sources only:

* untrusted rim pixels are left out as sources (:func:`untrusted_rim`): the
  dark anti-aliased blend with the background in the outer ``RIM_BAND_PX``
  pixels, and a dark ring (an outline, or a margin the disk detection kept)
  that runs round the rim;
* a dark speck is replaced by its surroundings: a pixel that a small
  grey-level closing (``SPECK_PX`` × ``SPECK_PX``) raises by more than
  ``SPECK_CONTRAST`` of the closed value is a dead pixel, an outline or a
  thin dark line, and takes the closed value.  Smooth shading is left exactly
  as it is: a closing raises it by a tiny fraction at most.

The dilation is the paper's, over every pixel, and the result is clipped to
the input (the closing only raises sources, so the opening of the trusted
sources may exceed the input at a dark speck: there the low component is the
input and the high component 0).  On a clean MatCap the rim is trusted and
the closing changes next to nothing, so the result stays within a stated
tolerance of the exact opening (``tests/test_real_art.py``: mean ≤ 0.1 %,
max ≤ 5 % of the peak).  ``sources="all"`` is the paper's literal opening.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np

from clmatcap.conventions import Disk, disk_mask, disk_uv

# Anti-aliased and outlined rims are 1-3 px wide whatever the image size.
RIM_BAND_PX = 3.0
SPECK_PX = 5
# A ring is a dark rim when it is at most this fraction of the disk's typical
# level (the median inside ρ < 0.8), along more than half of the circumference.
DARK_RIM_LEVEL = 0.1
DARK_RIM_MAX = 0.15  # the widest band, as a fraction of the radius
# An anti-aliased rim pixel is darker than this fraction of its neighbour
# AA_REACH_PX further in; smooth shading, even a cosine falling to the rim,
# changes less over that reach, except a cosine in its last pixel or two.
AA_RATIO = 0.8
AA_REACH_PX = 2.5
AA_RING_FRACTION = 0.9
AA_RATIO_MAPS = 0.55
SPECK_CONTRAST = 0.25


@functools.lru_cache(maxsize=2)
def rim_depth(disk: Disk) -> np.ndarray:
    """(H, W) distance in pixels from each pixel centre to the rim, r(1 - ρ) (negative outside).

    Cached per disk (the rim tests ask for it several times per file) and read-only.
    """
    u, v = disk_uv(disk)
    depth = disk.r * (1.0 - np.sqrt(u * u + v * v))
    depth.flags.writeable = False
    return depth


def rim_band_mask(disk: Disk, band_px: float = RIM_BAND_PX) -> np.ndarray:
    """(H, W) bool: disk pixels within ``band_px`` of the rim."""
    depth = rim_depth(disk)
    return (depth > 0.0) & (depth <= band_px)


class _Ring(NamedTuple):
    """What :func:`dark_ring_width` reads of a disk alone: its core (ρ < 0.8), and its 360 radii's
    samples (pixel indices, whether each is in the disk, their depths and the deepest)."""

    core: np.ndarray
    xi: np.ndarray
    yi: np.ndarray
    inside: np.ndarray
    depth: np.ndarray
    limit: float


@functools.lru_cache(maxsize=2)
def _ring_geometry(disk: Disk) -> _Ring:
    """:class:`_Ring` of a disk, cached (both rim tests of a file ask for it)."""
    mask = disk_mask(disk)
    u, v = disk_uv(disk)
    core = mask & (u * u + v * v < 0.64)
    limit = DARK_RIM_MAX * disk.r
    depth = np.arange(0.5, max(limit, 1.0), 0.5)
    angle = np.linspace(0.0, 2.0 * np.pi, 360, endpoint=False)
    rad = disk.r - depth[None, :]
    xi = np.clip(np.floor(disk.cx + rad * np.cos(angle)[:, None]).astype(np.int64), 0, disk.width - 1)
    yi = np.clip(np.floor(disk.cy - rad * np.sin(angle)[:, None]).astype(np.int64), 0, disk.height - 1)
    for a in (core, xi, yi, depth):
        a.flags.writeable = False
    inside = mask[yi, xi]
    inside.flags.writeable = False
    return _Ring(core, xi, yi, inside, depth, limit)


def dark_ring_width(lum: np.ndarray, disk: Disk) -> float:
    """Width in pixels of a dark ring round the rim (an outline, or a margin the disk kept); 0 if none.

    Along 360 radii the depth from the rim to the first pixel brighter than
    ``DARK_RIM_LEVEL`` of the disk's typical level (the median inside ρ < 0.8)
    is measured.  A ring runs all round: the median depth exceeds
    ``RIM_BAND_PX``.  Its width then covers nine radii in ten, up to
    ``DARK_RIM_MAX`` of the radius.  A shadow that reaches the rim on one side
    is not a ring (its median depth is small) and is left alone.
    """
    from clmatcap.loops import median  # numba's module: imported where first needed

    ring = _ring_geometry(disk)
    if not ring.core.any():
        return 0.0
    typical = float(median(lum[ring.core]))
    if not typical > 0.0:
        return 0.0
    lit = (lum[ring.yi, ring.xi] > DARK_RIM_LEVEL * typical) & ring.inside
    limit = ring.limit
    reach = np.where(lit.any(axis=1), ring.depth[np.argmax(lit, axis=1)], limit)
    if float(np.median(reach)) <= RIM_BAND_PX:
        return 0.0
    return float(min(limit, np.percentile(reach, 90.0) + 1.0))


def untrusted_rim(
    lum: np.ndarray, disk: Disk, *, band_px: float | None = None, ratio: float = AA_RATIO, ring: bool = True
) -> np.ndarray:
    """(H, W) bool: rim pixels whose values are not the sphere's shading.

    With ``band_px`` given, simply the band of that width.  Otherwise (found
    on the image): a dark ring's band (:func:`dark_ring_width`), and, within
    ``RIM_BAND_PX`` of the rim, each pixel darker than ``ratio`` times the
    pixel ``AA_REACH_PX`` further in along its radius, when pixels darker than
    ``AA_RATIO`` times it make up ``AA_RING_FRACTION`` of the outermost ring:
    the anti-aliased blend with a dark background, which runs all round.
    The erosion leaves out everything darker than ``AA_RATIO`` (so the low
    component keeps its level); the maps only what is darker than
    ``AA_RATIO_MAPS``, since a half-dark rim pixel still tells the maps more
    about the back than the fill can.  ``ring=False`` leaves a dark ring in
    (the maps keep an outline: it is part of the art, and the identity
    render must show it).  A clean rim, whose shading runs on smoothly, is
    kept whole.
    """
    if band_px is not None:
        return rim_band_mask(disk, band_px)
    depth = rim_depth(disk)
    mask = depth > 0.0
    width = dark_ring_width(lum, disk)
    untrusted = mask & (depth <= width) if ring else np.zeros_like(mask)
    if width > 0.0 and not ring:
        return untrusted  # an outline's outer pixels are the outline, not a blend
    blend = _blend_ratios(lum, disk)
    if blend is not None:
        jj, ii, _, ratios = blend
        dark = ratios < ratio
        untrusted[jj[dark], ii[dark]] = True
    return untrusted


def _blend_ratios(lum: np.ndarray, disk: Disk):
    """Pixels within ``RIM_BAND_PX`` of the rim and their ratio to the pixel ``AA_REACH_PX`` further in,
    when the rim is blended with a dark background all round; None when it is not.

    A blend darkens the whole outer ring; smooth shading darkens it only where
    the light falls off toward the rim.
    """
    jj, ii, xi, yi, depth, outer = _blend_geometry(disk)
    inward = lum[yi, xi]
    with np.errstate(invalid="ignore", divide="ignore"):
        ratios = np.where(inward > 0, lum[jj, ii] / inward, 1.0)
    if not outer.any() or np.mean(ratios[outer] < AA_RATIO) < AA_RING_FRACTION:
        return None
    return jj, ii, depth, ratios


@functools.lru_cache(maxsize=2)
def _blend_geometry(disk: Disk) -> tuple[np.ndarray, ...]:
    """The pixels within ``RIM_BAND_PX`` of the rim (rows, columns), the pixels ``AA_REACH_PX``
    further in along their radii, their depths, and which are the outermost ring: cached
    per disk, read-only."""
    depth = rim_depth(disk)
    near = (depth > 0.0) & (depth <= RIM_BAND_PX)
    jj, ii = np.nonzero(near)
    x, y = ii + 0.5 - disk.cx, jj + 0.5 - disk.cy
    rad = np.hypot(x, y)
    scale = np.maximum(rad - AA_REACH_PX, 0.0) / np.maximum(rad, 1e-9)
    xi = np.clip(np.floor(disk.cx + x * scale).astype(np.int64), 0, disk.width - 1)
    yi = np.clip(np.floor(disk.cy + y * scale).astype(np.int64), 0, disk.height - 1)
    out = (jj, ii, xi, yi, depth[jj, ii], depth[jj, ii] <= 1.5)
    for a in out:
        a.flags.writeable = False
    return out


def trusted_sources(values: np.ndarray, disk: Disk, untrusted: np.ndarray) -> tuple[np.ndarray, int]:
    """The erosion's sources, and how many pixels were specks.

    Dark specks are filled by a closing, untrusted pixels and the outside are
    +inf.  ``values`` is (H, W, 3), ≥ 0.  The closing sees in-disk pixels
    only, so the outside of the disk never leaks in.  A speck is darker than
    ``1 - SPECK_CONTRAST`` of its closed value, which is at most the dilated
    one, so the erosion half of the closing runs only where the dilation
    leaves a pixel that dark (few pixels on smooth shading).
    """
    from clmatcap.loops import speck_closing  # numba: imported where first needed

    mask = disk_mask(disk)
    ys, xs = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
    box = (slice(ys[0], ys[-1] + 1), slice(xs[0], xs[-1] + 1))  # the disk's bounding box
    inside = mask[box]
    out = np.array(values, dtype=np.float32)
    specks = np.zeros(mask.shape, bool)
    factor = np.float32(1.0 - SPECK_CONTRAST)  # a float32 product, as numpy takes it for float32 values
    for c in range(values.shape[2]):
        speck_closing(out[box + (c,)], inside, int(SPECK_PX) // 2, factor, specks[box])
    bad = ~mask | untrusted
    out[bad] = np.inf
    return out, int(np.count_nonzero(specks & ~bad))
