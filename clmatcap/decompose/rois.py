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

from clmatcap.conventions import Disk, bilinear, disk_mask, grown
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
    from clmatcap.loops import median  # numba's module: imported where first needed

    mask = disk_mask(disk)
    inner = mask[1:-1, 1:-1] & mask[:-2, 1:-1] & mask[2:, 1:-1] & mask[1:-1, :-2] & mask[1:-1, 2:]
    if not inner.any():
        return 0.0
    resid = lum[1:-1, 1:-1] - 0.25 * (lum[:-2, 1:-1] + lum[2:, 1:-1] + lum[1:-1, :-2] + lum[1:-1, 2:])
    r = resid[inner]
    # the residual of white noise has std sqrt(1 + 1/4) times the noise
    return float(1.4826 * median(np.abs(r - median(r))) / math.sqrt(1.25))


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


def _features(p, keep, pix_theta, step: float, reach: int, contrast: float, x, y):
    """Every peak, then every edge, along the profiles (module docstring), sharpest first:
    ``(s², x, y, is_edge)`` arrays, in a stable order (of two with the same s², the one found
    first).  The rule, spelled out, is :func:`clmatcap.loops.roi_features`; an edge's s² is
    ``math.pow(s, 2)``, as numpy's scalar ``s ** 2`` is.
    """
    from clmatcap.loops import roi_features  # numba: imported where first needed

    size = p.shape[0] * p.shape[1]
    peaks, edges = np.empty((size, 3)), np.empty((size, 3))
    n_peaks, n_edges = roi_features(
        p, keep, pix_theta, float(step), int(reach), float(contrast), peaks, edges
    )
    found = np.concatenate([peaks[:n_peaks], edges[:n_edges]])
    w2 = found[:, 2]
    w2[n_peaks:] = [math.pow(w, 2.0) for w in w2[n_peaks:].tolist()]
    order = np.argsort(w2, kind="stable")
    line, at = found[order, 0].astype(np.int64), found[order, 1].astype(np.int64)
    return w2[order], x[line, at], y[line, at], order >= n_peaks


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
    reach = max(2, int(round(PROMINENCE_REACH / step)))
    rho = np.abs(np.sin(t))[None, :]
    cos_t = np.cos(t)
    pix_theta = 1.0 / (disk.r * np.maximum(cos_t, 1e-6))  # θ extent of one pixel
    keep = np.isfinite(p) & (rho <= RIM_RHO) & (rho * disk.r <= disk.r - 3.0)
    if sat.any():
        near_sat = grown(sat, 3)  # scipy's binary_dilation(sat, iterations=3)
        xi = np.clip(np.floor(x).astype(np.int64), 0, disk.width - 1)
        yi = np.clip(np.floor(y).astype(np.int64), 0, disk.height - 1)
        keep &= ~near_sat[yi, xi]
    w2, cx, cy, is_edge = _features(p, keep, pix_theta, step, reach, contrast, x, y)
    sep = max(5.0, 0.05 * disk.r)
    chosen: list[RoiCandidate] = []
    for k in range(w2.size):
        px, py = float(cx[k]), float(cy[k])
        if all((px - (c.x + 0.5)) ** 2 + (py - (c.y + 0.5)) ** 2 >= sep * sep for c in chosen):
            kind = "edge" if is_edge[k] else "peak"
            chosen.append(RoiCandidate(int(math.floor(px)), int(math.floor(py)), kind, float(w2[k])))
            if len(chosen) >= AUTO_ROI_MAX:
                break
    return chosen


def box_around(x: int, y: int, half: int, disk: Disk) -> list[int]:
    """The box [x0, y0, x1, y1) of ``2 half + 1`` pixels a side around (x, y), cut to the image."""
    return [max(0, x - half), max(0, y - half), min(disk.width, x + half + 1), min(disk.height, y + half + 1)]
