"""Compiled loops (numba) of host stages outside the fit: each is exactly the numpy it replaced.

Imported where first needed, so that commands which never reach these stages
(``--help``, the viewer) do not load numba.  The lobe fit's loops are in
:mod:`clmatcap.decompose.lobe_loops`.
"""

from __future__ import annotations

import logging
import math

import numba
import numpy as np

log = logging.getLogger(__name__)


def compiled(fn):
    """``numba.njit`` as clmatcap's loops use it: no GIL, numpy's division by zero (an infinity,
    not an exception), and the machine code cached beside the source (or in ``$NUMBA_CACHE_DIR``)
    so that only a first run compiles it.  Where no cache folder is writable (a read-only install
    run by a user without a home), each process compiles its loops again instead of failing.
    """
    try:
        return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)
    except RuntimeError as exc:  # numba: "cannot cache function ...: no locator available"
        log.debug("%s: %s; compiling it in each process", fn.__qualname__, exc)
        return numba.njit(nogil=True, error_model="numpy")(fn)


@compiled
def ransac_scores(px, py, ux, uy, r, tolerance, scores):
    """How many points lie within ``tolerance`` of each candidate circle: per circle k, the count
    of |hypot(px - ux[k], py - uy[k]) - r[k]| < tolerance, as numpy computes it.

    hypot costs about 14 ns; the squared distance decides all but the points within a margin of
    the band's edges (10⁻⁶ of the radius, far beyond rounding), and those take hypot, as before.
    """
    for k in range(ux.size):
        cx, cy, rk = ux[k], uy[k], r[k]
        margin = 1e-6 * (rk + tolerance)
        lo, hi = rk - tolerance, rk + tolerance
        out_lo = (lo - margin) ** 2 if lo - margin > 0.0 else -1.0  # surely inside the band's hole
        in_lo = (lo + margin) ** 2 if lo + margin > 0.0 else -1.0  # surely past its inner edge
        in_hi, out_hi = (hi - margin) ** 2, (hi + margin) ** 2
        count = 0
        for i in range(px.size):
            dx, dy = px[i] - cx, py[i] - cy
            d2 = dx * dx + dy * dy
            if d2 < out_lo or d2 > out_hi:
                continue
            if in_lo < d2 < in_hi:
                count += 1
            elif abs(math.hypot(dx, dy) - rk) < tolerance:
                count += 1
        scores[k] = count


@compiled
def bilinear_taps(image, fx, fy, clamp, usable, use_mask, total, weight):
    """The four taps of :func:`clmatcap.conventions.bilinear` at each sample, summed.

    image (H, W, C) of any strides, fx and fy (N,) the coordinates less half a pixel, usable
    (H, W) bool read only with ``use_mask``; into total (N, C) and weight (N,).  As the numpy
    form: taps (0, 0), (1, 0), (0, 1), (1, 1) with weights (1 - ax)(1 - ay), ax (1 - ay),
    (1 - ax) ay and ax ay, their indices clamped to the image; a tap off the image (unless
    ``clamp`` without a mask) or on an unusable pixel weighs 0, and still multiplies its
    clamped pixel (0 times an infinity is NaN there too); sums in tap order from 0.
    """
    h, w, nc = image.shape
    for k in range(fx.size):
        x0, y0 = np.floor(fx[k]), np.floor(fy[k])
        ax, ay = fx[k] - x0, fy[k] - y0
        i0, j0 = int(x0), int(y0)
        wsum = 0.0
        for c in range(nc):
            total[k, c] = 0.0
        for tap in range(4):
            di, dj = tap & 1, tap >> 1
            wx = ax if di else 1 - ax
            wy = ay if dj else 1 - ay
            wt = wx * wy
            i, j = i0 + di, j0 + dj
            ic, jc = min(max(i, 0), w - 1), min(max(j, 0), h - 1)
            if use_mask or not clamp:
                keep = 0 <= i < w and 0 <= j < h
                if use_mask:
                    keep = keep and usable[jc, ic]
                if not keep:
                    wt = 0.0
            for c in range(nc):
                total[k, c] += wt * image[jc, ic, c]
            wsum += wt
        weight[k] = wsum


__all__ = ["bilinear_taps", "compiled", "ransac_scores"]
