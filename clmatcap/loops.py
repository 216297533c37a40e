"""Compiled loops (numba) of host stages outside the fit: each is exactly the numpy it replaced.

Imported where first needed, so that commands which never reach these stages
(``--help``, the viewer) do not load numba.  The lobe fit's loops are in
:mod:`clmatcap.decompose.lobe_loops`.
"""

from __future__ import annotations

import math

import numba

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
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


__all__ = ["ransac_scores"]
