"""Spherical mapping (paper §4.2, Fig. 9 left): unwarp a component into a dual paraboloid map.

The caller has white-balanced the component (divided it by its base colour
α0).  The map is filled by inverse mapping, one texel q at a time, as the
paper describes: q has the direction ω_q (``paraboloid_direction``, guard band
included), which is rotated back to its normal n_q = rot(ω_q, -µθ) about
e2 × ω_q with θ = acos(e2 · ω_q) / (1 + µ), i.e. the direction at elevation
θ with the azimuth of ω_q; the colour is the MatCap's at n_q.

- Blind spot: directions whose unwarped elevation exceeds π/2 were never seen.
  Since cos is decreasing on [0, π], θ_ω / (1 + µ) > π/2 is ω_z < -sin(µπ/2)
  for µ in [0, 1]: the kernel tests that threshold instead of an acos, so for
  µ = 0 the blind spot is exactly ω_z < 0.  For µ = 1 nothing is blind by this
  rule; directions near -z then look up the very rim of the disk.
- Lookup: bilinear over the four pixels around the normal's pixel position,
  using only the taps inside the disk (pixels outside the disk take no part in
  any computation) with a non-zero weight, the weights renormalised over
  them.  A texel with no such tap is unknown too (it can only happen within a
  pixel of the rim, i.e. at the edge of the blind spot).

The OpenCL kernel is ``kernels/paraboloid.cl``; :func:`unwarp_reference` is
its numpy twin, written with :mod:`clmatcap.conventions` in float64.
"""

from __future__ import annotations

import logging

import numpy as np
import pyopencl as cl

from clmatcap import conventions
from clmatcap.conventions import Disk, check_image_of_disk
from clmatcap.opencl.device import (
    F8_LANES,
    disk_args,
    get_kernel,
    get_queue,
    host_buffer,
    read_back,
    round_up,
)

log = logging.getLogger(__name__)

#: Work-group shape of the unwarp kernel (work items of eight texels along a row, texel rows).
LOCAL_SIZE = (8, 8)


def _check(component: np.ndarray, disk: Disk, mu: float, size: int) -> np.ndarray:
    component = check_image_of_disk(component, disk)
    if not disk.r > 0:
        raise ValueError(f"disk radius must be positive, got {disk.r}")
    if not 0.0 <= mu <= 1.0:
        raise ValueError(f"mu must lie in [0, 1] (µ(ν) is clamped so), got {mu}")
    if int(size) != size or size < 1:
        raise ValueError(f"paraboloid size must be a positive integer, got {size}")
    return component


def _prepare(component: np.ndarray, disk: Disk, untrusted: np.ndarray | None, *, planar: bool) -> np.ndarray:
    """The component in float32, 0 outside the disk and NaN on untrusted pixels.

    Pixels outside the disk take no part: zeroing them keeps a tap weighted 0
    from multiplying whatever they held (NaN included).  Untrusted pixels
    become NaN, so any texel whose lookup touches one comes out non-finite and
    is made unknown.  ``planar`` gives the (3, H, W) layout of the kernel,
    else (H, W, 3).
    """
    inside = conventions.disk_mask(disk)
    if planar:
        out = np.zeros((3, disk.height, disk.width), np.float32)
        np.copyto(out, component.transpose(2, 0, 1), casting="unsafe", where=inside[None])
    else:
        out = np.zeros((disk.height, disk.width, 3), np.float32)
        np.copyto(out, component, casting="unsafe", where=inside[..., None])
    if not conventions.all_finite(out):
        raise ValueError("component has non-finite values inside the disk")
    if untrusted is not None:
        untrusted = np.asarray(untrusted, bool)
        if untrusted.any():
            if planar:
                out[:, untrusted] = np.nan
            else:
                out[untrusted] = np.nan
    return out


def blind_spot_zmin(mu: float) -> float:
    """The z below which directions are in the blind spot: θ_ω / (1 + µ) > π/2 ⇔ ω_z < -sin(µπ/2)."""
    return -float(np.sin(mu * np.pi / 2.0))


def _unknown_where_poisoned(pmap: np.ndarray, known: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    bad = ~np.isfinite(pmap).all(axis=-1)
    if bad.any():
        pmap[bad] = 0.0
        known = known & ~bad
    return pmap, known


def unwarp_to_paraboloid(
    ctx: cl.Context,
    component: np.ndarray,
    disk: Disk,
    *,
    mu: float,
    size: int,
    untrusted: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Unwarp a white-balanced MatCap component into a dual paraboloid map, on OpenCL.

    Parameters
    ----------
    ctx : pyopencl.Context
        The context to run on (:func:`clmatcap.opencl.device.get_context`).
    component : ndarray, shape (H, W, 3)
        Linear RGB component already divided by its base colour α0.  Only
        the pixels inside ``disk`` are read.
    disk : clmatcap.conventions.Disk
        The sphere's disk in the component's image.
    mu : float
        Filter slope µ in [0, 1] (paper §3, µ(ν)).
    size : int
        Paraboloid size S: the map is 2S × S, front half on the left.
    untrusted : ndarray of bool, shape (H, W), optional
        Pixels not to be looked up (a dark anti-aliased rim or ring): texels
        that would read them are unknown, part of the blind spot, and filled.
        This is what keeps the rim, which the warp squeezes into a pinwheel
        around -z, out of the maps.

    Returns
    -------
    pmap : ndarray, float32, shape (S, 2S, 3)
        The dual paraboloid map; 0 on unknown texels.
    known : ndarray, bool, shape (S, 2S)
        False on the blind spot and on texels whose lookup found no pixel of
        the disk; :func:`clmatcap.decompose.inpaint.inpaint_blind_spot` fills them.
    """
    planar = _prepare(_check(component, disk, mu, size), disk, untrusted, planar=True)
    size = int(size)
    stride8 = -(-2 * size // F8_LANES)  # work items per map row, F8_LANES texels each
    queue = get_queue(ctx)
    # Host buffers: on the CPU device the kernel reads and writes these arrays in place.
    pmap = np.empty((size, F8_LANES * stride8, 3), np.float32)
    known = np.empty((size, F8_LANES * stride8), np.uint8)
    src = host_buffer(ctx, planar)
    pmap_buf, known_buf = host_buffer(ctx, pmap, write=True), host_buffer(ctx, known, write=True)
    get_kernel(ctx, "paraboloid", "unwarp_paraboloid")(
        queue,
        (round_up(stride8, LOCAL_SIZE[0]), round_up(size, LOCAL_SIZE[1])),
        LOCAL_SIZE,
        src,
        *disk_args(disk),
        np.int32(size),
        np.float32(mu),
        np.float32(blind_spot_zmin(mu)),
        np.int32(stride8),
        pmap_buf,
        known_buf,
    )
    read_back(queue, (pmap_buf, pmap), (known_buf, known))
    known = known.view(bool)
    if pmap.shape[1] != 2 * size:  # rows padded to a multiple of F8_LANES texels
        pmap, known = np.ascontiguousarray(pmap[:, : 2 * size]), np.ascontiguousarray(known[:, : 2 * size])
    if log.isEnabledFor(logging.DEBUG):  # the count is a pass over the map
        log.debug("unwarped S=%d mu=%.4f: %d of %d texels unknown", size, mu, int((~known).sum()), known.size)
    return pmap, known


def unwarp_reference(
    component: np.ndarray, disk: Disk, *, mu: float, size: int, untrusted: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Numpy (float64) twin of :func:`unwarp_to_paraboloid`, for tests.

    Written directly with :mod:`clmatcap.conventions`: texel directions,
    ``unwarp`` for the normal and the blind spot, ``normal_to_pixel`` and
    ``bilinear`` over the disk's pixels for the lookup.  Same parameters and returns (pmap in
    float64).
    """
    component = _prepare(_check(component, disk, mu, size), disk, untrusted, planar=False)
    size = int(size)
    omega = conventions.paraboloid_directions(size)
    n, seen = conventions.unwarp(omega, mu)
    px, py = conventions.normal_to_pixel(n, disk)
    value, found = conventions.bilinear(component, px, py, usable=conventions.disk_mask(disk))
    known = found & seen
    value[~known] = 0.0
    return _unknown_where_poisoned(value, known)
