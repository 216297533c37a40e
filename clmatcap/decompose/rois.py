"""Automatic ROIs: where the variance signatures of one component are read without a user.

Automatic ROIs (the paper leaves this to future work)
    Used when no ROI is given (batch conversion).  The luminance is resampled
    on great circles through the view direction (lines of constant φ, θ from
    -π/2 to π/2, so each line is one of the paper's 1D slices), at about one
    pixel per sample (at most 256 samples across the disk), lightly smoothed
    along θ (σ = 1 sample).  Candidates are

    * peaks along θ (blobs, for R): a local maximum whose prominence (drop to
      the higher of the two minima within ±``PROMINENCE_REACH`` rad) is at
      least ``CONTRAST`` of the component's luminance range and
      ``NOISE_FACTOR`` times its noise level; their width is estimated as
      s² ≈ (R - base) / -R'';
    * edges along θ (for R'): a local maximum of |R'| across which R climbs by
      at least the same contrast and stays up: R at ±``PROMINENCE_REACH``
      still differs by half the climb, and no slope of the other sign over a
      quarter of this one's lies within that reach (a step, not the flank of
      a peak); s ≈ height / (√(2π) |R'|max).

    Candidates (and the pixels of their boxes) are rejected beyond
    ρ = ``RIM_RHO`` (θ ≈ 64°: nearer the rim a pixel spans several θ samples,
    and the rim cuts the features it holds) or within 3 px of the rim, when
    their estimated width is under 1.5 px (aliasing, specks), or when a
    saturated pixel lies within 3 px (the clamped white core of an LDR
    highlight, whose flat top and hard rim give false variances).  Saturated
    means a channel ≥ ``SATURATION_LEVEL`` (sRGB 0.99) in an LDR component, or
    the mask the caller passes (``saturated=``, e.g. taken on the input image
    when estimating its high-frequency part).  The noise level is 1.4826 times
    the median absolute deviation of the pixel-minus-neighbour-mean residual,
    so noise peaks are not taken for features.  The sharpest candidates (the
    smallest estimated s², since ν is a minimum) are kept, no two closer than
    5 px or 5 % of the radius, at most ``AUTO_ROI_MAX`` of them; each gives a
    box of ``2 * AUTO_ROI_HALF + 1`` pixels a side where the signatures are
    evaluated, and boxes whose pixels all give degenerate signatures are
    dropped, and so are picks under 1/``AUTO_SCALE_RATIO`` of the variance
    the box's candidate was found with (texture finer than the feature, such
    as quantisation steps or compression blocks, which tiny windows take for
    a sharp feature).  With ``signal="auto"`` each box is measured on the signal of
    its candidate (R for a peak, R' for an edge): the profile at the scale of
    the reach tells a blob's flank from an edge better than one pixel's
    signatures do.  Each box gives the minimum of its reliable picks, ν the
    minimum over boxes (above).  When no candidate survives, the box around
    the brightest unsaturated pixel is tried (warning ``auto_roi_fallback``).  When no
    signature is valid at all (flat or empty component), ν falls back to the
    widest window's own variance (π/6)² with the warning
    ``no_valid_signature``.  A ν under one pixel² at the disk centre,
    (1/r)², is reported with the warning ``sub_pixel`` (a hard edge, or
    texture finer than the image resolves).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from clmatcap.conventions import Disk, bilinear, disk_mask
from clmatcap.decompose.signatures import check_luminance

SATURATION_LEVEL = 0.977  # linear value of sRGB 0.99
CONTRAST = 0.1
NOISE_FACTOR = 8.0
PROMINENCE_REACH = 0.35
RIM_RHO = 0.9
AUTO_ROI_MAX = 6
AUTO_ROI_HALF = 2


def saturation_mask(image: np.ndarray, disk: Disk) -> np.ndarray:
    """Pixels of an LDR component that look clamped: a channel ≥ ``SATURATION_LEVEL``.

    A component whose in-disk maximum exceeds 1 is HDR and has none.
    """
    mask = disk_mask(disk)
    # channel by channel: numpy's reduction over a last axis of 3 is some fifty times slower
    peak = image[..., 0]
    for c in range(1, image.shape[-1]):
        peak = np.maximum(peak, image[..., c])
    if float(np.max(np.where(mask, peak, 0.0))) > 1.0 + 1e-3:
        return np.zeros(mask.shape, bool)
    return mask & (peak >= SATURATION_LEVEL)


def noise_level(lum: np.ndarray, disk: Disk) -> float:
    """Robust noise std of the luminance: MAD of pixel minus its 4-neighbour mean."""
    mask = disk_mask(disk)
    inner = mask[1:-1, 1:-1] & mask[:-2, 1:-1] & mask[2:, 1:-1] & mask[1:-1, :-2] & mask[1:-1, 2:]
    if not inner.any():
        return 0.0
    resid = lum[1:-1, 1:-1] - 0.25 * (lum[:-2, 1:-1] + lum[2:, 1:-1] + lum[1:-1, :-2] + lum[1:-1, 2:])
    r = resid[inner]
    # the residual of white noise has std sqrt(1 + 1/4) times the noise
    return float(1.4826 * np.median(np.abs(r - np.median(r))) / math.sqrt(1.25))


@dataclass(frozen=True)
class RoiCandidate:
    """An automatic ROI centre: a peak (for R) or an edge (for R') along θ."""

    x: int
    y: int
    kind: str  # "peak" | "edge"
    width2: float  # estimated feature variance s², rad²


def _great_circle_profiles(lum: np.ndarray, disk: Disk):
    """Luminance on lines of constant φ through the pole, θ signed in (-π/2, π/2)."""
    r_eff = min(disk.r, 128.0)
    step = 1.0 / r_eff
    n = int(math.floor((math.pi / 2) / step))
    t = np.arange(-n, n + 1) * step
    n_lines = max(16, int(math.ceil(math.pi * r_eff / 2.0)))
    phi = np.arange(n_lines) * (math.pi / n_lines)
    s = np.sin(t)[None, :]
    x = disk.cx + s * np.cos(phi)[:, None] * disk.r
    y = disk.cy - s * np.sin(phi)[:, None] * disk.r
    prof, ok = bilinear(lum, x, y, usable=disk_mask(disk))
    ok &= (np.cos(t) > 0.0)[None, :]
    return t, step, x, y, prof, ok


def _smooth_masked(prof: np.ndarray, ok: np.ndarray, sigma: float) -> np.ndarray:
    from scipy.ndimage import gaussian_filter1d

    w = ok.astype(np.float64)
    num = gaussian_filter1d(prof * w, sigma, axis=1, mode="constant")
    den = gaussian_filter1d(w, sigma, axis=1, mode="constant")
    return np.where(ok & (den > 1e-6), num / np.where(den > 1e-6, den, 1.0), np.nan)


def _one_sided(filt, a: np.ndarray, reach: int) -> tuple[np.ndarray, np.ndarray]:
    """``filt`` (a scipy 1D rank filter) along axis 1 over [n - reach, n] and over [n, n + reach].

    One pass: beyond the line's end the "nearest" mode repeats its last value, so the window
    [n, n + reach] is the window [m - reach, m] at m = n + reach of the line extended by that
    many copies of it.
    """
    size = reach + 1
    ext = np.concatenate([a, np.repeat(a[:, -1:], reach, axis=1)], axis=1)
    left = filt(ext, size, axis=1, origin=reach - size // 2, mode="nearest")
    return left[:, : a.shape[1]], left[:, reach:]


def _shifted(a: np.ndarray, k: int) -> np.ndarray:
    """a[:, n + k] at column n, the nearest valid end value beyond the line's ends."""
    n = a.shape[1]
    idx = np.clip(np.arange(n) + k, 0, n - 1)
    out = a[:, idx]
    return np.where(np.isfinite(out), out, a)


def find_roi_candidates(
    lum: np.ndarray, disk: Disk, *, saturated: np.ndarray | None = None
) -> list[RoiCandidate]:
    """Automatic ROI centres, sharpest first (rule in the module docstring).

    Parameters
    ----------
    lum : numpy.ndarray
        (H, W) luminance of the component.
    disk : Disk
        The sphere's disk.
    saturated : numpy.ndarray, optional
        (H, W) bool mask of clamped pixels, to stay away from.

    Returns
    -------
    list of RoiCandidate
        At most ``AUTO_ROI_MAX``, no two closer than max(5 px, 0.05 r).
    """
    from scipy.ndimage import binary_dilation, maximum_filter1d, minimum_filter1d

    lum = np.asarray(check_luminance(lum, disk), dtype=np.float64)
    mask = disk_mask(disk)
    sat = np.zeros(mask.shape, bool) if saturated is None else np.asarray(saturated, bool) & mask
    usable = mask & ~sat
    if not usable.any():
        return []
    lo, hi = np.percentile(lum[usable], [0.5, 99.5])
    span = float(hi - lo)
    if not span > 1e-6 * max(1.0, abs(float(hi))):
        return []  # flat
    contrast = max(CONTRAST * span, NOISE_FACTOR * noise_level(lum, disk))

    t, step, x, y, prof, ok = _great_circle_profiles(lum, disk)
    p = _smooth_masked(prof, ok, 1.0)
    valid = np.isfinite(p)
    reach = max(2, int(round(PROMINENCE_REACH / step)))
    big = np.where(valid, p, np.inf)
    low = np.where(valid, p, -np.inf)
    # one-sided minima / maxima over [n - reach, n] and [n, n + reach]
    left_min, right_min = _one_sided(minimum_filter1d, big, reach)
    left_max, right_max = _one_sided(maximum_filter1d, low, reach)

    rho = np.abs(np.sin(t))[None, :]
    cos_t = np.cos(t)[None, :]
    pix_theta = 1.0 / (disk.r * np.maximum(cos_t, 1e-6))  # θ extent of one pixel
    keep = valid & (rho <= RIM_RHO) & (rho * disk.r <= disk.r - 3.0)
    if sat.any():
        near_sat = binary_dilation(sat, iterations=3)
        xi = np.clip(np.floor(x).astype(np.int64), 0, disk.width - 1)
        yi = np.clip(np.floor(y).astype(np.int64), 0, disk.height - 1)
        keep &= ~near_sat[yi, xi]

    pl, pc, pr = p[:, :-2], p[:, 1:-1], p[:, 2:]
    cands: list[tuple[float, float, float, str]] = []
    with np.errstate(invalid="ignore", divide="ignore"):
        # peaks (blobs along θ)
        is_peak = (pc >= pl) & (pc > pr)
        base = np.maximum(left_min[:, 1:-1], right_min[:, 1:-1])
        prom = pc - base
        curv = (pl - 2.0 * pc + pr) / (step * step)
        w2 = prom / -curv
        good = (
            is_peak
            & keep[:, 1:-1]
            & (prom >= contrast)
            & (curv < 0)
            & (w2 >= (1.5 * pix_theta[:, 1:-1]) ** 2)
            & np.isfinite(w2)
        )
        for li, ni in zip(*np.nonzero(good)):
            cands.append((float(w2[li, ni]), float(x[li, ni + 1]), float(y[li, ni + 1]), "peak"))
        # edges (steps along θ, for R')
        d = (pr - pl) / (2.0 * step)
        ad = np.abs(d)
        ad_l = np.concatenate([np.full((ad.shape[0], 1), np.nan), ad[:, :-1]], axis=1)
        ad_r = np.concatenate([ad[:, 1:], np.full((ad.shape[0], 1), np.nan)], axis=1)
        is_edge = (ad >= ad_l) & (ad > ad_r)
        rise = np.where(d > 0, right_max[:, 1:-1] - left_min[:, 1:-1], left_max[:, 1:-1] - right_min[:, 1:-1])
        # a step, not the flank of a peak: the far ends still differ by half
        # the rise, and no opposite slope of a quarter of this one's is in reach
        far = _shifted(p, reach)[:, 1:-1] - _shifted(p, -reach)[:, 1:-1]
        dfull = np.full(p.shape, np.nan)
        dfull[:, 1:-1] = d
        d_min = np.where(np.isfinite(dfull), dfull, np.inf)
        d_max = np.where(np.isfinite(dfull), dfull, -np.inf)
        # the extremes over both sides of the reach, [n - reach, n + reach]
        d_lo = minimum_filter1d(d_min, 2 * reach + 1, axis=1, mode="nearest")
        d_hi = maximum_filter1d(d_max, 2 * reach + 1, axis=1, mode="nearest")
        opposite = np.where(d > 0, -d_lo[:, 1:-1], d_hi[:, 1:-1])
        step_kept = (np.where(d > 0, far, -far) >= 0.5 * rise) & (opposite <= 0.25 * ad)
        w_e = rise / (math.sqrt(2.0 * math.pi) * ad)
        good = (
            is_edge
            & keep[:, 1:-1]
            & (rise >= contrast)
            & step_kept
            & np.isfinite(w_e)
            & (w_e >= 1.5 * pix_theta[:, 1:-1])
        )
        for li, ni in zip(*np.nonzero(good)):
            cands.append((float(w_e[li, ni] ** 2), float(x[li, ni + 1]), float(y[li, ni + 1]), "edge"))
    cands.sort(key=lambda c: c[0])
    sep = max(5.0, 0.05 * disk.r)
    chosen: list[RoiCandidate] = []
    for w2_c, cx, cy, kind in cands:
        if all((cx - (c.x + 0.5)) ** 2 + (cy - (c.y + 0.5)) ** 2 >= sep * sep for c in chosen):
            chosen.append(RoiCandidate(int(math.floor(cx)), int(math.floor(cy)), kind, w2_c))
            if len(chosen) >= AUTO_ROI_MAX:
                break
    return chosen


def box_around(x: int, y: int, half: int, disk: Disk) -> list[int]:
    """The box [x0, y0, x1, y1) of ``2 half + 1`` pixels a side around (x, y), cut to the image."""
    return [max(0, x - half), max(0, y - half), min(disk.width, x + half + 1), min(disk.height, y + half + 1)]
