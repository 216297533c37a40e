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


def median(a: np.ndarray):
    """``np.median`` of a 1-D array, the same value from one partition: numpy's partitions for
    both middle positions and the last (for NaN), four to five times this one's cost on a disk's
    pixels.  The middle order statistic, or numpy's mean of the two middle ones (in the array's
    dtype); numpy's own median where the array is empty or holds NaN.  Only a zero may come out
    with the other sign, where -0 and +0 tie in the middle: no caller's values have both (they
    are absolute values, or only differences are taken from them)."""
    a = np.asarray(a)
    n = a.size
    if a.ndim != 1 or n == 0 or np.isnan(a).any():
        return np.median(a)
    half = n // 2
    part = np.partition(a, half)
    if n % 2:
        return part[half]
    return np.mean(np.array([part[:half].max(), part[half]], dtype=a.dtype))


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


@compiled
def signature_spans(variance, k0, k_top, vs, n_out):
    """Step one of :func:`clmatcap.decompose.signatures.analyse_signatures`, per signature (row):
    the entries from ``k0`` that are finite and > 0, up to ``k_top[p]`` (exclusive), their count
    (``n_out``) and, from ``k0`` on, the curve smoothed as the numpy form smooths it (the ends
    kept); the rest of ``vs`` is 1."""
    n_pix, n_eps = variance.shape
    for p in range(n_pix):
        row = variance[p]
        k1 = k0
        while k1 < k_top[p] and np.isfinite(row[k1]) and row[k1] > 0:
            k1 += 1
        n = k1 - k0
        n_out[p] = n
        for k in range(n_eps):
            vs[p, k] = 1.0
        for k in range(n):
            i = k0 + k
            vs[p, i] = (
                row[i] if k == 0 or k == n - 1 else 0.25 * row[i - 1] + 0.5 * row[i] + 0.25 * row[i + 1]
            )


@compiled
def _fig4_pick(c, lc, epsilons, k0, step0, condition, settled, tol_rel, d1):
    """Fig. 4 on one smoothed curve ``c`` (from ε index ``k0``) and its log ``lc``: (k, case), k
    from the curve's start, case 0 "minimum", 1 "inflection", 2 "widest"; k = -1 for none."""
    n = c.size
    d1[0], d1[n - 1] = c[1] - c[0], c[n - 1] - c[n - 2]
    for k in range(1, n - 1):
        d1[k] = 0.5 * (c[k + 1] - c[k - 1])
    last_concave = -1
    for k in range(1, n - 1):
        d2 = c[k + 1] - 2.0 * c[k] + c[k - 1]
        tol = tol_rel * abs(c[k])
        if d2 < -tol:
            last_concave = k
        elif d2 > tol and last_concave >= 0:
            flat = last_concave  # the first of the flattest between the two inflections
            for j in range(last_concave + 1, k + 1):
                if abs(d1[j]) < abs(d1[flat]):
                    flat = j
            last_concave = -1
            slope = 0.5 * (lc[flat + 1] - lc[flat - 1]) / step0  # 0 < flat < n - 1
            w = epsilons[k0 + flat] / 3.0
            if slope <= settled and (np.isnan(condition) or c[flat] <= condition * (w * w)):
                k = flat
                while k + 1 < n and c[k + 1] <= c[k]:
                    k += 1
                return k, 0 if k > flat else 1
    if abs((lc[n - 1] - lc[n - 2]) / step0) > settled:
        return -1, -1
    return n - 1, 2


@compiled
def signature_picks(variance, vs, log_vs, balance, epsilons, log_eps, k0, n_span, value, limits, out):
    """Step two of :func:`clmatcap.decompose.signatures.analyse_signatures`, per row, with
    ``log_vs`` numpy's log of ``vs`` (numpy's SIMD log is not libm's): out[p] = (index, case),
    case as :func:`_fig4_pick` gives it, -1 for no pick, -2 where the ladder is not even in ln ε
    over the span (the caller takes the numpy form there).  ``limits`` holds the condition (NaN
    for none), the settled slope, the curvature tolerance and the balance limit, which ``value``
    picks must not exceed and derivative picks must reach.  Every value is the numpy form's, in
    its order.
    """
    condition, settled, tol_rel, balance_limit = limits[0], limits[1], limits[2], limits[3]
    d1 = np.empty(variance.shape[1])
    for p in range(variance.shape[0]):
        out[p, 0], out[p, 1] = -1, -1
        n = n_span[p]
        if n < 4:
            continue
        lo_step, hi_step = np.inf, -np.inf
        for j in range(k0, k0 + n - 1):
            step = log_eps[j + 1] - log_eps[j]
            lo_step, hi_step = min(lo_step, step), max(hi_step, step)
        if not hi_step - lo_step < 1e-9:
            out[p, 1] = -2
            continue
        step0 = log_eps[k0 + 1] - log_eps[k0]
        k, case = _fig4_pick(
            vs[p, k0 : k0 + n], log_vs[p, k0 : k0 + n], epsilons, k0, step0, condition, settled, tol_rel, d1
        )
        if k < 0:
            continue
        b = balance[p, k0 + k]
        if (value and not b <= balance_limit) or (not value and not b >= balance_limit):
            continue
        out[p, 0], out[p, 1] = k0 + k, case


@compiled
def ray_taps(planes, fx, fy, out):
    """The bilinear samples of :class:`clmatcap.io.disk._Rays` at (fx, fy), pixel coordinates less
    half a pixel already clipped to the frame: per plane (P, H, W) float32, its value at each
    point into out (P, N), as the numpy form takes it: the lower taps at the floor (at most the
    second-to-last pixel), the upper ones a pixel on unless on the last, then
    top + (bottom - top) wy of the rows' top = a + (b - a) wx, all in float32."""
    n_planes, h, w = planes.shape
    for k in range(fx.size):
        x0 = min(int(fx[k]), max(w - 2, 0))
        y0 = min(int(fy[k]), max(h - 2, 0))
        wx = np.float32(fx[k] - x0)
        wy = np.float32(fy[k] - y0)
        x1, y1 = min(x0 + 1, w - 1), min(y0 + 1, h - 1)
        for c in range(n_planes):
            a, b = planes[c, y0, x0], planes[c, y0, x1]
            d, e = planes[c, y1, x0], planes[c, y1, x1]
            top = a + (b - a) * wx
            bottom = d + (e - d) * wx
            out[c, k] = top + (bottom - top) * wy


@compiled
def lookup_channels(codes, channels, table, out):
    """``table[codes[:, :, channels]]`` into out (H, W, len(channels)): the decoding of a file's
    integer codes, without numpy's gathered copy of the codes and its checked gather (a third of
    their time).  Codes are unsigned integers below ``table.size``."""
    h, w = out.shape[0], out.shape[1]
    for y in range(h):
        for x in range(w):
            for c in range(channels.size):
                out[y, x, c] = table[codes[y, x, channels[c]]]


@compiled
def near_colours(p0, p1, p2, colours, tolerances, out):
    """Whether each pixel of three planes lies within a colour's tolerance, for any colour: the
    largest channel difference |p - colour| against it, each colour in turn, as
    :mod:`clmatcap.io.disk` compares them (in the planes' dtype, so the tolerances come in it).
    A channel that is NaN is near no colour, as numpy's NaN maximum is not."""
    h, w = out.shape
    for y in range(h):
        for x in range(w):
            a, b, c = p0[y, x], p1[y, x], p2[y, x]
            near = False
            for k in range(colours.shape[0]):
                t = tolerances[k]
                if (
                    abs(a - colours[k, 0]) <= t
                    and abs(b - colours[k, 1]) <= t
                    and abs(c - colours[k, 2]) <= t
                ):
                    near = True
                    break
            out[y, x] = near


@compiled
def frame_connected(near, out):
    """The pixels of ``near`` joined to the frame through 4-neighbours in ``near``: the labels of
    ``ndimage.label`` (its default cross) that touch the frame, found by one flood from it."""
    h, w = near.shape
    out[:] = False
    stack = np.empty(h * w, np.int64)
    top = 0
    for y in range(h):
        for x in range(w):
            if (y == 0 or y == h - 1 or x == 0 or x == w - 1) and near[y, x] and not out[y, x]:
                out[y, x] = True
                stack[top] = y * w + x
                top += 1
    while top > 0:
        top -= 1
        y, x = divmod(stack[top], w)
        for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            v, u = y + dy, x + dx
            if 0 <= v < h and 0 <= u < w and near[v, u] and not out[v, u]:
                out[v, u] = True
                stack[top] = v * w + u
                top += 1


@compiled
def count_beyond(mask, cx, cy, limit):
    """How many pixels of ``mask`` have their centre's squared distance to (cx, cy) above
    ``limit``: (x + 0.5 - cx)² + (y + 0.5 - cy)² in float64, as numpy adds them."""
    h, w = mask.shape
    count = 0
    for y in range(h):
        dy = y + 0.5 - cy
        dy2 = dy * dy
        for x in range(w):
            if mask[y, x]:
                dx = x + 0.5 - cx
                if dx * dx + dy2 > limit:
                    count += 1
    return count


@compiled
def _window_max(a, half, out, along_rows):
    """out[y, x] = max of a[y, x .. x + 2 half] along rows (a padded by ``half`` columns each
    side), else of a[y .. y + 2 half, x] (a padded by ``half`` rows), in passes over whole
    rows so that the compiler vectorises them (a transposed copy for the columns and the
    column reads of its result cost 5x at 4096² what they did at 2048²); max is exact in any
    order."""
    h, w = out.shape
    dy, dx = (0, 1) if along_rows else (1, 0)
    for y in range(h):
        for x in range(w):
            out[y, x] = a[y, x]
        for k in range(1, 2 * half + 1):
            for x in range(w):
                t = a[y + k * dy, x + k * dx]
                out[y, x] = t if t > out[y, x] else out[y, x]


@compiled
def _doubling_max(a, k, along_rows):
    """In place: a[i] becomes the maximum of a[i .. i + k - 1] along the axis, for the first
    n - k + 1 positions.  Windows of 2, 4, 8... by doubling, each pass over whole rows (the
    compiler vectorises them), then the largest power p ≤ k and a second one k - p further:
    log₂ k + 1 comparisons a value.  Exact, as max is in any order."""
    n = a.shape[1] if along_rows else a.shape[0]
    p = 1
    while 2 * p <= k:
        if along_rows:
            for y in range(a.shape[0]):
                for x in range(n - p):
                    t = a[y, x + p]
                    a[y, x] = t if t > a[y, x] else a[y, x]
        else:
            for y in range(n - p):
                for x in range(a.shape[1]):
                    t = a[y + p, x]
                    a[y, x] = t if t > a[y, x] else a[y, x]
        p *= 2
    q = k - p  # the window of k is the ones of p at i and at i + q
    if q:
        if along_rows:
            for y in range(a.shape[0]):
                for x in range(n - k + 1):
                    t = a[y, x + q]
                    a[y, x] = t if t > a[y, x] else a[y, x]
        else:
            for y in range(n - k + 1):
                for x in range(a.shape[1]):
                    t = a[y + q, x]
                    a[y, x] = t if t > a[y, x] else a[y, x]


@compiled
def window_maximum(a, half, out):
    """out = the maximum of each (2 half + 1)² window of a (H, W) cut at the image's edges: what
    ``scipy.ndimage.maximum_filter(a, size=2 half + 1)`` gives in its mode (reflect: the values
    it mirrors in lie in the cut window already), for values without NaN.  Rows, then
    columns, over a copy padded with -inf (:func:`_doubling_max`).  For the speck closing's
    5-pixel window :func:`_window_max`'s direct passes stay faster (11 against 16 ms at
    800², measured): doubling pays from the peak search's 31 pixels."""
    h, w = a.shape
    k = 2 * half + 1
    pad = np.full((h + 2 * half, w + 2 * half), -np.inf, a.dtype)
    for y in range(h):
        for x in range(w):
            pad[y + half, x + half] = a[y, x]
    _doubling_max(pad, k, True)
    _doubling_max(pad, k, False)
    for y in range(h):
        for x in range(w):
            out[y, x] = pad[y, x]


@compiled
def _reflected(i, n):
    """The index that scipy.ndimage's ``reflect`` mode reads for i on a line of n (d c b a | a b c d,
    repeated)."""
    i = i % (2 * n)
    return i if i < n else 2 * n - 1 - i


@compiled
def symmetric_blur(a, weights, out):
    """scipy.ndimage.gaussian_filter's arithmetic for an image (H, W) and a symmetric kernel of
    2r + 1 float64 ``weights`` (its ``_gaussian_kernel1d``), in ``reflect`` mode, bit for bit:
    columns, then rows, each in float64 and stored in a's dtype (as ``out`` and the columns'
    result are), each output the centre's product first and then, from the farthest pair in,
    (left + right) times the pair's weight, as its symmetric correlation adds them
    (ni_filters.c).  Whole rows at a time, so that the compiler vectorises them."""
    h, w = a.shape
    r = weights.size // 2
    centre = weights[r]
    acc = np.empty(w)
    tmp = np.empty((h, w), a.dtype)
    for y in range(h):
        for x in range(w):
            acc[x] = np.float64(a[y, x]) * centre
        for d in range(r, 0, -1):
            top, bottom, wd = _reflected(y - d, h), _reflected(y + d, h), weights[r - d]
            for x in range(w):
                acc[x] += (np.float64(a[top, x]) + np.float64(a[bottom, x])) * wd
        for x in range(w):
            tmp[y, x] = acc[x]
    line = np.empty(w + 2 * r)
    for y in range(h):
        for x in range(w):
            line[x + r] = tmp[y, x]
        for x in range(r):  # the reflected ends
            line[x] = tmp[y, _reflected(x - r, w)]
            line[w + r + x] = tmp[y, _reflected(w + x, w)]
        for x in range(w):
            acc[x] = line[x + r] * centre
        for d in range(r, 0, -1):
            wd = weights[r - d]
            for x in range(w):
                acc[x] += (line[x + r - d] + line[x + r + d]) * wd
        for x in range(w):
            out[y, x] = acc[x]


@compiled
def gather_channels(pixels, at, slot, out):
    """out[c, slot[i]] = pixels[at[i], c]: an (N, C) image's pixels into a (C, K) layout, one pass
    for all channels (numpy's fancy indexing takes one per channel, and a third of the time)."""
    for i in range(at.size):
        p, q = at[i], slot[i]
        for c in range(out.shape[0]):
            out[c, q] = pixels[p, c]


@compiled
def scatter_channels(values, at, slot, out):
    """out[at[i], c] = values[c, slot[i]]: :func:`gather_channels` the other way."""
    for i in range(at.size):
        p, q = at[i], slot[i]
        for c in range(values.shape[0]):
            out[p, c] = values[c, q]


@compiled
def speck_closing(v, inside, half, factor, specks):
    """One channel of :func:`clmatcap.decompose.trust.trusted_sources`, in place: each in-disk
    pixel darker than ``factor`` times the largest in-disk value of its (2 half + 1)² window,
    and still darker than ``factor`` times that window's smallest such maximum (the closing),
    takes the closing's value and is marked in ``specks``.  v (H, W) float32 of any strides,
    inside (H, W) bool, factor float32; beyond the image the windows read nothing.  Minima,
    maxima and the float32 products are exact, so the values are the numpy form's; every test
    reads the values before any is filled."""
    h, w = v.shape
    pad = np.full((h + 2 * half, w + 2 * half), -np.inf, np.float32)
    for y in range(h):
        for x in range(w):
            if inside[y, x]:
                pad[y + half, x + half] = v[y, x]
    rows = np.empty((h + 2 * half, w), np.float32)
    _window_max(pad, half, rows, True)
    # the columns' maximum of the rows' is the window's
    grown = np.empty((h, w), np.float32)
    _window_max(rows, half, grown, False)
    for y in range(h):
        for x in range(w):
            if not (inside[y, x] and v[y, x] < factor * grown[y, x]):
                continue
            closed = np.float32(np.inf)
            for yy in range(max(y - half, 0), min(y + half, h - 1) + 1):
                for xx in range(max(x - half, 0), min(x + half, w - 1) + 1):
                    if inside[yy, xx] and grown[yy, xx] < closed:
                        closed = grown[yy, xx]
            if v[y, x] < factor * closed:
                v[y, x] = closed
                specks[y, x] = True


@compiled
def local_mean_residuals(lum, mask, out):
    """:func:`clmatcap.decompose.lobes.noise_sigma`'s residuals: at each pixel of the mask's
    4-neighbour erosion (the border excluded), in row-major order into out, its value less the
    mean of its 3×3 window's mask pixels, all in float64 and summed as window_reduce sums (each
    column's three rows, then the three columns).  Returns how many were written."""
    h, w = lum.shape
    k = 0
    for y in range(1, h - 1):
        for x in range(1, w - 1):
            if not (mask[y, x] and mask[y - 1, x] and mask[y + 1, x] and mask[y, x - 1] and mask[y, x + 1]):
                continue
            total = 0.0
            count = 0.0
            for j in range(3):
                xx = x - 1 + j
                column = 0.0
                weight = 0.0
                for i in range(3):
                    yy = y - 1 + i
                    v = np.float64(lum[yy, xx]) if mask[yy, xx] else 0.0
                    m = 1.0 if mask[yy, xx] else 0.0
                    column = v if i == 0 else column + v
                    weight = m if i == 0 else weight + m
                total = column if j == 0 else total + column
                count = weight if j == 0 else count + weight
            out[k] = np.float64(lum[y, x]) - total / max(count, 1e-9)
            k += 1
    return k


@compiled
def _window_bounds(lum, mask, y, x):
    """The 3×3 window's minimum and maximum over the mask (the image's edge repeated beyond it),
    in lum's dtype; whether a NaN is among them; whether the whole window is in the image, the
    mask and finite."""
    h, w = lum.shape
    v = lum[y, x]
    lo, hi = v, v
    nan = False
    whole = 0 < y < h - 1 and 0 < x < w - 1
    for dy in range(-1, 2):
        yy = min(max(y + dy, 0), h - 1)
        for dx in range(-1, 2):
            xx = min(max(x + dx, 0), w - 1)
            if not mask[yy, xx]:
                whole = False
                continue
            t = lum[yy, xx]
            nan = nan or np.isnan(t)
            lo = t if t < lo else lo
            hi = t if t > hi else hi
            whole = whole and np.isfinite(t)
    return lo, hi, nan, whole


@compiled
def _row_median_bounds(lum, y, x):
    """The smallest and largest of the 3×3 window's row medians (the window inside the image),
    in lum's dtype as numpy's minimum and maximum give them."""
    rlo = rhi = lum[y, x]
    for dy in range(-1, 2):
        a, b, c = lum[y + dy, x - 1], lum[y + dy, x], lum[y + dy, x + 1]
        r = max(min(a, b), min(max(a, b), c))
        rlo = r if dy == -1 or r < rlo else rlo
        rhi = r if dy == -1 or r > rhi else rhi
    return rlo, rhi


@compiled
def _window_median(lum, mask, y, x, window):
    """The median of the 3×3 window's mask values that are not NaN, in float64: the mean of the
    middle two, or twice the middle one, as numpy's nanmedian takes it.  The values are kept
    in order by insertion (np.sort compiles slowly)."""
    h, w = lum.shape
    n = 0
    for yy in range(max(y - 1, 0), min(y + 1, h - 1) + 1):
        for xx in range(max(x - 1, 0), min(x + 1, w - 1) + 1):
            if mask[yy, xx] and not np.isnan(lum[yy, xx]):
                t = np.float64(lum[yy, xx])
                at = n
                while at > 0 and window[at - 1] > t:
                    window[at] = window[at - 1]
                    at -= 1
                window[at] = t
                n += 1
    upper = n // 2
    lower = upper if n % 2 == 1 else upper - 1
    return (window[lower] + window[upper]) / 2.0


@compiled
def outlier_pixels(lum, mask, limit, limit64, out):
    """:func:`clmatcap.decompose.lobes.outlier_mask` into out (H, W) bool, set where a mask pixel
    lies more than the limit from the median of its 3×3 window's mask pixels.

    As the numpy form: a pixel is a candidate when its value less the window's minimum, or the
    maximum less its value, exceeds ``limit`` (in lum's dtype; a NaN in the window making no
    candidate) and, where the whole window is in the mask and finite, also the same against
    the smallest and largest of its three row medians; a candidate is an outlier when it lies
    more than ``limit64`` from its window's median, in float64."""
    h, w = lum.shape
    window = np.empty(9, np.float64)
    for y in range(h):
        for x in range(w):
            if not mask[y, x]:
                continue
            v = lum[y, x]
            lo, hi, nan, whole = _window_bounds(lum, mask, y, x)
            if nan or not (v - lo > limit or hi - v > limit):
                continue
            if whole:
                rlo, rhi = _row_median_bounds(lum, y, x)
                if not (v - rlo > limit or rhi - v > limit):
                    continue
            out[y, x] = abs(np.float64(v) - _window_median(lum, mask, y, x, window)) > limit64


@compiled
def fill_clipped(box, unknown, values, lo, hi):
    """box[unknown] = np.clip(values, lo, hi) for a (H, W, C) box of any strides, values (M, C)
    in the row-major order of the unknown texels and bounds (C,): numpy's clip of each value,
    NaN kept (max(x, lo), then min(·, hi), each keeping x where it is NaN and taking the bound
    unless x is strictly past it), written in one pass."""
    h, w, nc = box.shape
    k = 0
    for y in range(h):
        for x in range(w):
            if not unknown[y, x]:
                continue
            for c in range(nc):
                t = values[k, c]
                if not np.isnan(t):
                    t = t if t > lo[c] else lo[c]
                if not np.isnan(t):
                    t = t if t < hi[c] else hi[c]
                box[y, x, c] = t
            k += 1


__all__ = [
    "bilinear_taps",
    "compiled",
    "count_beyond",
    "fill_clipped",
    "frame_connected",
    "gather_channels",
    "local_mean_residuals",
    "lookup_channels",
    "median",
    "near_colours",
    "outlier_pixels",
    "ransac_scores",
    "ray_taps",
    "roi_features",
    "scatter_channels",
    "signature_picks",
    "signature_spans",
    "speck_closing",
    "symmetric_blur",
    "window_maximum",
]
