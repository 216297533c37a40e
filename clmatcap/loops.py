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


@compiled
def _block_scans(a, width, sign, prefix, suffix):
    """van Herk and Gil-Werman's running extremes: in blocks of ``width`` samples from 0, the
    extreme (min for sign 1, max for sign -1) from the block's start to each sample (prefix) and
    from each sample to the block's end (suffix).  NaN counts as the worst value."""
    n = a.size
    for start in range(0, n, width):
        stop = min(start + width, n)
        best = np.inf
        for i in range(start, stop):
            v = sign * a[i]
            if v < best:
                best = v
            prefix[i] = best
        best = np.inf
        for i in range(stop - 1, start - 1, -1):
            v = sign * a[i]
            if v < best:
                best = v
            suffix[i] = best


@compiled
def _behind(prefix, suffix, i, reach):
    """The extreme over [i - reach, i] cut to the line, from :func:`_block_scans` of width reach + 1."""
    return prefix[i] if i - reach <= 0 else min(suffix[i - reach], prefix[i])


@compiled
def _ahead(prefix, suffix, i, reach):
    """The extreme over [i, i + reach] cut to the line, from :func:`_block_scans` of width reach + 1."""
    last = prefix.size - 1
    end = min(i + reach, last)
    if end == last and i // (reach + 1) == last // (reach + 1):
        return suffix[i]
    return min(suffix[i], prefix[end])


@compiled
def roi_features(p, keep, pix_theta, step, reach, contrast, peaks, edges):
    """The peaks and edges along each profile of :func:`clmatcap.decompose.rois.find_roi_candidates`.

    p (L, N) the smoothed profiles (NaN off the disk), keep (L, N) bool, pix_theta (N,); peaks
    and edges (L·N, 3) receive (line, sample, s²) rows (for an edge its s, not squared), line by
    line, sample by sample; returns their counts.  Each expression is the numpy form's, in its
    order; its rank filters' windows (NaN read as ±inf, cut to the line as their "nearest" mode
    does) are exact whatever the order of comparisons.  where(d > 0, a, b) is a when d > 0 and
    b otherwise (NaN included); comparisons with NaN are false.  The tests that need a window
    over the slopes come last, for the few samples left.
    """
    n_lines, n = p.shape
    step2, two_step = step * step, 2.0 * step
    root_two_pi = math.sqrt(2.0 * math.pi)
    d = np.empty(n)
    low_pre, low_suf, high_pre, high_suf = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    n_peaks = n_edges = 0
    for line in range(n_lines):
        row = p[line]
        # the lowest and (signs flipped) highest values within reach on either side
        _block_scans(row, reach + 1, 1.0, low_pre, low_suf)
        _block_scans(row, reach + 1, -1.0, high_pre, high_suf)
        d[0] = d[n - 1] = np.nan
        for i in range(1, n - 1):
            d[i] = (row[i + 1] - row[i - 1]) / two_step
        for i in range(1, n - 1):
            if not keep[line, i]:
                continue
            pl, pc, pr = row[i - 1], row[i], row[i + 1]
            limit = 1.5 * pix_theta[i]
            # a peak (a blob along θ): its drop to the higher of the minima within reach
            if pc >= pl and pc > pr:
                base = max(_behind(low_pre, low_suf, i, reach), _ahead(low_pre, low_suf, i, reach))
                prom = pc - base
                curv = (pl - 2.0 * pc + pr) / step2
                w2 = prom / -curv
                if prom >= contrast and curv < 0 and w2 >= limit * limit and np.isfinite(w2):
                    peaks[n_peaks, 0], peaks[n_peaks, 1], peaks[n_peaks, 2] = line, i, w2
                    n_peaks += 1
            # an edge (a step along θ): a local maximum of |R'|, between two valid slopes
            di = d[i]
            ad = abs(di)
            if not (1 < i < n - 2 and ad >= abs(d[i - 1]) and ad > abs(d[i + 1])):
                continue
            if di > 0:
                rise = -_ahead(high_pre, high_suf, i, reach) - _behind(low_pre, low_suf, i, reach)
            else:
                rise = -_behind(high_pre, high_suf, i, reach) - _ahead(low_pre, low_suf, i, reach)
            if not rise >= contrast:
                continue
            ahead, behind = row[min(i + reach, n - 1)], row[max(i - reach, 0)]
            far = (ahead if np.isfinite(ahead) else pc) - (behind if np.isfinite(behind) else pc)
            if not (far if di > 0 else -far) >= 0.5 * rise:
                continue
            # no slope of the other sign over a quarter of this one's within reach either side
            lo_d, hi_d = np.inf, -np.inf
            for j in range(max(i - reach, 0), min(i + reach, n - 1) + 1):
                if np.isfinite(d[j]):
                    lo_d, hi_d = min(lo_d, d[j]), max(hi_d, d[j])
            opposite = -lo_d if di > 0 else hi_d
            w_e = rise / (root_two_pi * ad)
            if opposite <= 0.25 * ad and np.isfinite(w_e) and w_e >= limit:
                edges[n_edges, 0], edges[n_edges, 1], edges[n_edges, 2] = line, i, w_e
                n_edges += 1
    return n_peaks, n_edges


__all__ = ["bilinear_taps", "compiled", "ransac_scores", "roi_features"]
