"""Finding the sphere's disk in a MatCap image.

A MatCap is the orthographic image of a sphere; the pixels outside its disk
take no part in the decomposition, so the disk (centre and radius, in pixels)
must be right.  Most MatCaps are drawn with the sphere touching the frame:
the default is the disk inscribed in the image.  Some have a margin or a
background around a smaller, possibly off-centre sphere; this module finds
it, and keeps the inscribed disk unless the evidence for another disk is
clear.

The rule
--------
1. **Alpha.**  When the image has an alpha channel that varies, the sphere is
   its alpha > 0.5 region; its edge is where alpha crosses 0.5.
2. **Background.**  Otherwise the background colour is read in the four
   corners (squares of 4 % of the short side, outside any disk that fits in
   the frame); a corner that is not uniform (a painted environment) is not
   used.  Colours are compared sRGB-encoded and clipped to [0, 1], so that
   dark spheres on dark backgrounds still stand out.  A pixel is background
   when it is within ``τ = max(0.03, 5 × corner noise)`` of a corner colour
   (largest channel difference) *and* connected to the frame through such
   pixels; everything else (holes in the sphere included) is foreground.
3. **Fit.**  On a copy reduced to about 256 px (block means), a circle is
   fitted to the boundary between foreground and background: RANSAC over
   circles through three points (radius 35-100 % of the inscribed one), then
   geometric least squares (Gauss-Newton) with outlier rejection at three
   robust standard deviations.  The fit is then polished at full resolution
   on rays through its centre, within a few pixels of it: the edge is where
   alpha crosses 0.5, or, scanning each ray from the outside in, where the
   colour distance to the background crosses half-way between the outside
   level and the level 1.5 px inside the first sample that stands out (so a
   thin ring or a shading gradient inside the edge does not pull it inwards).
   The half-way point is taken in the domain where the file's anti-aliasing
   blended (linear for renders and EXR, sRGB-encoded for 8-bit paintings).
   Rays that run off the frame are skipped.  The circle is fitted again to
   these sub-pixel points.
4. **Accept** the circle only if it stays in the frame (1.5 px slack), is
   supported along ≥ 70 % of its circumference (foreground just inside,
   background or the frame just outside), has ≤ 2 % of the foreground outside
   it, and its support beats the inscribed disk's by ≥ 0.15.  A circle within
   1.5 px (centre and radius) of the inscribed disk *is* the inscribed disk.
5. **Outline.**  A ring of one flat colour (within 0.03), different from the
   background, just inside the edge, at most 3 % of the radius wide, that ends
   inwards in a step (> 0.1, reaching its plateau within 2.5 px) on ≥ 80 % of
   the circumference, is taken as margin: the disk is the ring's inner edge.
   This is the black outline drawn around Blender's ``toon_dark`` sphere (the
   sample set's notes count it as a ~6 px margin).  Rim lights and shaded
   silhouettes are ramps, not flat rings, and wide dark bands are part of the
   sphere: neither counts.
6. Otherwise: the **inscribed disk**, with the reason recorded.

The result says how the disk was found (``method``: ``"alpha"``,
``"background"``, ``"outline"``, ``"inscribed"``; the reader sets
``"given"`` for a disk passed in), its support, and why.  Flat images,
highlights on a background of the sphere's own colour, and spheres touching
the frame all give the inscribed disk.

Size: about 700 lines, one module because its steps (ray profiles, circle
fits, the outline test) serve only the one ordered rule above.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from clmatcap.conventions import Disk

log = logging.getLogger(__name__)

#: A fitted circle this close (px, centre and radius) to the inscribed disk is the inscribed disk.
SNAP_PX = 1.5
#: Fraction of the circumference that must show the edge.
MIN_SUPPORT = 0.70
#: How much better than the inscribed disk's support a fitted circle's must be.
MIN_GAIN = 0.15
#: Smallest radius considered, as a fraction of the inscribed radius.
MIN_RADIUS_FRACTION = 0.35
#: Largest foreground area allowed outside the circle, relative to the disk's area.
MAX_SPILL = 0.02
#: Corner squares, as a fraction of the short side.
CORNER_FRACTION = 0.04
#: Smallest background tolerance, in sRGB-encoded units (about 8/255).
TAU_MIN = 0.03
#: A corner whose robust noise exceeds this (sRGB units) is not a uniform background.
MAX_CORNER_NOISE = 0.05
#: The search runs on a copy whose short side is about this many pixels.
COARSE_SIDE = 256
#: Widest outline ring taken as margin, as a fraction of the radius.
OUTLINE_MAX_FRACTION = 0.03
#: Colour step (sRGB units) that ends an outline ring; the ring itself varies by under TAU_MIN.
OUTLINE_STEP = 0.1
#: Fraction of the circumference an outline ring must cover.
OUTLINE_COVERAGE = 0.8


@dataclass(frozen=True)
class DiskDetection:
    """How the disk of a MatCap was found.

    Attributes
    ----------
    disk : clmatcap.conventions.Disk
    method : str
        ``"alpha"``, ``"background"``, ``"outline"``, ``"inscribed"`` or ``"given"``.
    support : float or None
        Fraction of the circumference where the edge is seen (None when not measured).
    reason : str
        Why this disk (one line).
    warning : str or None
        Something the user should hear about (e.g. an alpha that outlines no disk).
    """

    disk: Disk
    method: str
    support: float | None
    reason: str
    warning: str | None = None


# ----------------------------------------------------------------------------- circle fitting


def _circumcircles(p: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a, b, c = p[idx[:, 0]], p[idx[:, 1]], p[idx[:, 2]]
    ax, ay, bx, by, cx, cy = a[:, 0], a[:, 1], b[:, 0], b[:, 1], c[:, 0], c[:, 1]
    d = 2.0 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
    a2, b2, c2 = ax * ax + ay * ay, bx * bx + by * by, cx * cx + cy * cy
    with np.errstate(divide="ignore", invalid="ignore"):
        ux = (a2 * (by - cy) + b2 * (cy - ay) + c2 * (ay - by)) / d
        uy = (a2 * (cx - bx) + b2 * (ax - cx) + c2 * (bx - ax)) / d
    return ux, uy, np.hypot(ax - ux, ay - uy)


def _geometric_fit(x: np.ndarray, y: np.ndarray, cx: float, cy: float, r: float, iterations: int = 10):
    """Gauss-Newton on sum (|p - c| - r)^2 from a starting circle."""
    for _ in range(iterations):
        dx, dy = x - cx, y - cy
        dist = np.maximum(np.hypot(dx, dy), 1e-12)
        jac = np.stack([-dx / dist, -dy / dist, -np.ones_like(dist)], axis=1)
        step, *_ = np.linalg.lstsq(jac, r - dist, rcond=None)
        cx, cy, r = cx + step[0], cy + step[1], r + step[2]
        if np.abs(step).max() < 1e-7:
            break
    return float(cx), float(cy), float(abs(r))


def fit_circle(
    x: np.ndarray,
    y: np.ndarray,
    *,
    min_radius: float = 0.0,
    max_radius: float = np.inf,
    tolerance: float = 1.5,
    iterations: int = 300,
    seed: int = 0,
) -> tuple[float, float, float, np.ndarray] | None:
    """Fit a circle to 2-D points robustly: RANSAC, then least squares with outlier rejection.

    Parameters
    ----------
    x, y : numpy.ndarray
        Point coordinates (1-D, same length).
    min_radius, max_radius : float
        RANSAC only considers circles with a radius in this range.
    tolerance : float
        RANSAC inlier distance, and the smallest rejection threshold of the
        least-squares stage (three robust standard deviations otherwise).
    iterations : int
        RANSAC samples, drawn deterministically from ``seed``.
    seed : int

    Returns
    -------
    (cx, cy, r, inliers) or None
        The circle and a boolean mask of the points it kept; None with fewer
        than 8 points or when no candidate circle is found.
    """
    x = np.asarray(x, dtype=np.float64).ravel()
    y = np.asarray(y, dtype=np.float64).ravel()
    n = x.size
    if n < 8 or y.size != n:
        return None
    rng = np.random.default_rng(seed)
    x0, y0 = x.mean(), y.mean()
    p = np.stack([x - x0, y - y0], axis=1)  # centred, for conditioning
    ps = p[rng.choice(n, size=min(n, 1500), replace=False)]
    ux, uy, r = _circumcircles(p, rng.integers(0, n, size=(iterations, 3)))
    ok = np.isfinite(ux) & np.isfinite(uy) & (r >= min_radius) & (r <= max_radius)
    if not ok.any():
        return None
    ux, uy, r = ux[ok], uy[ok], r[ok]
    from clmatcap.loops import ransac_scores  # numba: imported where first needed

    scores = np.empty(ux.size, dtype=np.int64)
    ransac_scores(
        np.ascontiguousarray(ps[:, 0]), np.ascontiguousarray(ps[:, 1]), ux, uy, r, tolerance, scores
    )
    best = int(np.argmax(scores))
    cx, cy, rr = float(ux[best]), float(uy[best]), float(r[best])
    inliers = np.abs(np.hypot(p[:, 0] - cx, p[:, 1] - cy) - rr) < 2.0 * tolerance
    for _ in range(8):
        if inliers.sum() < 8:
            return None
        cx, cy, rr = _geometric_fit(p[inliers, 0], p[inliers, 1], cx, cy, rr)
        res = np.hypot(p[:, 0] - cx, p[:, 1] - cy) - rr
        mad = 1.4826 * np.median(np.abs(res[inliers] - np.median(res[inliers])))
        new = np.abs(res) < max(tolerance, 3.0 * mad)
        if np.array_equal(new, inliers):
            break
        inliers = new
    return cx + x0, cy + y0, rr, inliers


# ----------------------------------------------------------------------------- image helpers


def _encode(x: np.ndarray) -> np.ndarray:
    """sRGB encoding of values clipped to [0, 1], in float32 (a comparison space, not output).

    Each step in float32 as ``np.where(x <= 0.0031308, 12.92 x, 1.055 x^(1/2.4) - 0.055)`` takes
    it, in one array: the power branch in place, then the linear one where it applies.
    """
    x = np.clip(np.asarray(x, dtype=np.float32), 0.0, 1.0)
    out = np.power(x, np.float32(1.0 / 2.4))
    out *= np.float32(1.055)
    out -= np.float32(0.055)
    np.multiply(x, np.float32(12.92), out=out, where=x <= np.float32(0.0031308))
    return out


def _downsample(a: np.ndarray, s: int) -> np.ndarray:
    """Block means over s x s pixels of a 2-D plane (remainder rows/columns dropped); float32."""
    a = np.asarray(a, dtype=np.float32)
    if s == 1:
        return a
    h, w = a.shape[0] // s, a.shape[1] // s
    acc = np.zeros((h, w), dtype=np.float32)
    for dy in range(s):
        for dx in range(s):
            acc += a[dy : dy + h * s : s, dx : dx + w * s : s]
    return acc / np.float32(s * s)


def _chebyshev(planes: list[np.ndarray], colour: np.ndarray) -> np.ndarray:
    """Largest channel difference between colour planes and one colour."""
    d = np.abs(planes[0] - np.float32(colour[0]))
    np.maximum(d, np.abs(planes[1] - np.float32(colour[1])), out=d)
    np.maximum(d, np.abs(planes[2] - np.float32(colour[2])), out=d)
    return d


def _border_connected(near: np.ndarray) -> np.ndarray:
    """The pixels of ``near`` that are connected (4-neighbours) to the frame."""
    from clmatcap.loops import frame_connected  # numba: imported where first needed

    out = np.empty(near.shape, dtype=bool)
    frame_connected(np.ascontiguousarray(near, dtype=bool), out)
    return out


def _near_corners(planes: list[np.ndarray], colours: list[np.ndarray], taus: list[float]) -> np.ndarray:
    """The pixels within a corner colour's tolerance (largest channel difference), for any corner."""
    from clmatcap.loops import near_colours  # numba: imported where first needed

    near = np.empty(planes[0].shape, dtype=bool)
    near_colours(
        *(np.ascontiguousarray(p, dtype=np.float32) for p in planes),
        np.array(colours, dtype=np.float32),
        np.array(taus, dtype=np.float32),  # a float32 plane meets a Python float in float32
        near,
    )
    return near


def _boundary_points(fg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Midpoints of the sides shared by a foreground and a background 4-neighbour."""
    jh, ih = np.nonzero(fg[:, :-1] != fg[:, 1:])
    jv, iv = np.nonzero(fg[:-1, :] != fg[1:, :])
    # Pixel (i, j) covers [i, i+1] x [j, j+1]: the shared side is at x = i + 1 (or y = j + 1).
    return np.concatenate([ih + 1.0, iv + 0.5]), np.concatenate([jh + 0.5, jv + 1.0])


def _alpha_points(alpha: np.ndarray, level: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Where alpha crosses ``level`` between 4-neighbours (pixel centres), interpolated linearly."""
    a0, a1 = alpha[:, :-1], alpha[:, 1:]
    jh, ih = np.nonzero((a0 > level) != (a1 > level))
    th = (level - a0[jh, ih]) / (a1[jh, ih] - a0[jh, ih])
    b0, b1 = alpha[:-1, :], alpha[1:, :]
    jv, iv = np.nonzero((b0 > level) != (b1 > level))
    tv = (level - b0[jv, iv]) / (b1[jv, iv] - b0[jv, iv])
    return np.concatenate([ih + 0.5 + th, iv + 0.5]), np.concatenate([jh + 0.5, jv + 0.5 + tv])


def _angles(r: float) -> np.ndarray:
    k = int(np.clip(round(np.pi * r), 90, 720))  # about one ray per 2 px of circumference, at most 720
    return (np.arange(k) + 0.5) * (2.0 * np.pi / k)


def _row_median(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Median of each row over its valid entries (0 for a row with none)."""
    n = valid.sum(axis=1)
    srt = np.sort(np.where(valid, values, np.inf), axis=1)
    rows = np.arange(values.shape[0])
    lo = srt[rows, np.maximum(n - 1, 0) // 2]
    hi = srt[rows, np.maximum(n // 2, 0)]
    hi = np.where(n % 2 == 1, lo, hi)
    return np.where(n > 0, 0.5 * (lo + hi), 0.0)


class _Rays:
    """Samples of full-resolution planes along rays through a circle's centre."""

    def __init__(self, planes: np.ndarray):
        """``planes`` (P, H, W) float32, taken as it is (no copy of a full-resolution image)."""
        self.planes = np.ascontiguousarray(planes, dtype=np.float32)
        self.h, self.w = self.planes.shape[1:]

    def sample(self, cx: float, cy: float, radii: np.ndarray, t: np.ndarray):
        """Bilinear samples (one array per plane, (rays, radii)) and whether each point is in the frame."""
        from clmatcap.loops import ray_taps  # numba: imported where first needed

        xs = cx + radii[None, :] * np.cos(t)[:, None]
        ys = cy + radii[None, :] * np.sin(t)[:, None]
        in_frame = (xs >= 0) & (xs <= self.w) & (ys >= 0) & (ys <= self.h)
        # Pixel (i, j) has its centre at (i + .5, j + .5); outside the frame the edge pixels repeat.
        fx = np.clip(xs - 0.5, 0.0, self.w - 1.0)
        fy = np.clip(ys - 0.5, 0.0, self.h - 1.0)
        out = np.empty((self.planes.shape[0], xs.size), np.float32)
        ray_taps(self.planes, fx.ravel(), fy.ravel(), out)
        return list(out.reshape((-1, *xs.shape))), in_frame, xs, ys


# ----------------------------------------------------------------------------- evidence


def _support(fg: np.ndarray, cx: float, cy: float, r: float) -> float:
    """Fraction of angles with foreground just inside the circle and background (or the frame) just outside.

    ``fg`` and the circle are in the same (coarse) pixel units.
    """
    h, w = fg.shape
    t = _angles(r)
    c, s = np.cos(t), np.sin(t)
    delta = max(2.0, 0.01 * r)

    def look(rad: float):
        xi = np.floor(cx + rad * c).astype(np.int64)
        yi = np.floor(cy + rad * s).astype(np.int64)
        inside = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
        val = np.zeros(t.size, dtype=bool)
        val[inside] = fg[yi[inside], xi[inside]]
        return val, inside

    fin, in_frame = look(r - delta)
    fout, _ = look(r + delta)
    return float((fin & in_frame & ~fout).mean())


def _spill(fg: np.ndarray, cx: float, cy: float, r: float) -> float:
    """Foreground area beyond a thin band outside the circle, relative to the circle's area."""
    from clmatcap.loops import count_beyond  # numba: imported where first needed

    delta = max(2.0, 0.01 * r)
    beyond = count_beyond(np.ascontiguousarray(fg, dtype=bool), float(cx), float(cy), (r + 2 * delta) ** 2)
    return float(beyond) / (np.pi * r * r)


def _crossings(prof: np.ndarray, in_frame: np.ndarray, off: np.ndarray, level: np.ndarray):
    """Per ray, the offset where ``prof`` falls through ``level`` (inside → outside) nearest 0; else NaN."""
    above = prof > level[:, None]
    flips = above[:, :-1] & ~above[:, 1:] & in_frame[:, 1:]
    far = np.where(flips, np.abs(off[:-1])[None, :], np.inf)
    m = np.argmin(far, axis=1)
    rows = np.arange(prof.shape[0])
    a0, a1 = prof[rows, m], prof[rows, m + 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        sk = off[m] + (a0 - level) / (a0 - a1) * (off[m + 1] - off[m])
    return np.where(np.isfinite(far[rows, m]), sk, np.nan)


def _polish(
    rays: _Rays,
    cx: float,
    cy: float,
    r: float,
    distance,
    *,
    level: float | None,
    min_contrast: float,
    window: float,
):
    """Sub-pixel edge points along rays near a circle known to within ``window`` px.

    ``distance`` turns plane samples into two profiles: one to judge contrast
    (in sRGB units) and one in the domain where the edge was anti-aliased, in
    which the edge is placed.  With a fixed ``level`` (alpha: 0.5) the edge is
    the crossing of that level nearest to the circle.  Otherwise each ray is
    scanned from the outside in: the outside level is the median beyond the
    window, the edge starts at the first sample that stands ``min_contrast``
    above it, the inside level is read 1.5 px further in (so that a thin ring
    or a gradual shading inside the edge does not pull the edge inwards), and
    the edge is where the profile crosses half-way between the two levels.
    Rays whose outside runs off the frame (the sphere touches it there) are
    skipped.  Returns (x, y, number of rays).
    """
    t = _angles(r)
    step = 0.25
    off = np.arange(-(window + 3.0), window + 3.0 + 1e-9, step)  # outward from the circle
    vals, in_frame, _, _ = rays.sample(cx, cy, r + off, t)
    judged, prof = distance(vals)
    rows = np.arange(t.size)
    if level is not None:
        sk = _crossings(prof, in_frame, off, np.full(t.size, level))
        k = np.nonzero(np.isfinite(sk) & (np.abs(sk) <= window + 1.0))[0]
        return cx + (r + sk[k]) * np.cos(t[k]), cy + (r + sk[k]) * np.sin(t[k]), t.size
    outer = off >= window
    usable = in_frame[:, outer].sum(axis=1) >= 4
    j_out = _row_median(judged[:, outer], in_frame[:, outer])
    p_out = _row_median(prof[:, outer], in_frame[:, outer])
    exceed = (judged - j_out[:, None] >= min_contrast) & (off < window)[None, :] & in_frame
    m = off.size - 1 - np.argmax(exceed[:, ::-1], axis=1)  # outermost sample standing out
    usable &= exceed.any(axis=1)
    back = int(round(1.5 / step))
    m_in = m - back
    usable &= m_in >= 0
    m_in = np.maximum(m_in, 0)
    p_in = prof[rows, m_in]
    lev = 0.5 * (p_in + p_out)
    usable &= np.abs(p_in - p_out) > 0
    # Last sample (from inside) still on the inside of the half level, between m_in and m + 1.
    idx = np.arange(off.size)[None, :]
    inside_side = (prof - lev[:, None]) * np.sign(p_in - p_out)[:, None] > 0
    span = (idx >= m_in[:, None]) & (idx <= np.minimum(m + 1, off.size - 2)[:, None])
    cand = inside_side & span
    usable &= cand.any(axis=1)
    i = off.size - 1 - np.argmax(cand[:, ::-1], axis=1)
    i = np.minimum(i, off.size - 2)
    a0, a1 = prof[rows, i], prof[rows, i + 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        sk = off[i] + (a0 - lev) / (a0 - a1) * step
    usable &= np.isfinite(sk) & (sk >= off[i]) & (sk <= off[i] + step)
    k = np.nonzero(usable)[0]
    return cx + (r + sk[k]) * np.cos(t[k]), cy + (r + sk[k]) * np.sin(t[k]), t.size


def _judge(fg: np.ndarray, scale: int, circle, inscribed: Disk, kind: str) -> tuple[str, float | None, str]:
    """Judge a fitted circle (full-resolution units) against the rule.

    Returns (verdict, support, reason); verdict is ``"accept"``, ``"inscribed"``
    (the circle is the inscribed disk) or ``"reject"``.
    """
    cx, cy, r = circle
    w, h = inscribed.width, inscribed.height
    where = f"{kind}: circle ({cx:.1f}, {cy:.1f}, {r:.1f})"
    if r < MIN_RADIUS_FRACTION * inscribed.r:
        return "reject", None, f"{where} too small"
    if cx - r < -SNAP_PX or cy - r < -SNAP_PX or cx + r > w + SNAP_PX or cy + r > h + SNAP_PX:
        return "reject", None, f"{where} leaves the frame"
    support = _support(fg, cx / scale, cy / scale, r / scale)
    if support < MIN_SUPPORT:
        return "reject", support, f"{where} seen on {support:.0%} of its edge"
    spill = _spill(fg, cx / scale, cy / scale, r / scale)
    if spill > MAX_SPILL:
        return "reject", support, f"{where} leaves {spill:.1%} of the foreground outside"
    if max(abs(cx - inscribed.cx), abs(cy - inscribed.cy), abs(r - inscribed.r)) <= SNAP_PX:
        return "inscribed", support, f"{kind}: the edge found is the inscribed disk's"
    s_in = _support(fg, inscribed.cx / scale, inscribed.cy / scale, inscribed.r / scale)
    if support < s_in + MIN_GAIN:
        reason = (
            f"{where} not clearly better than the inscribed disk (edge seen on {support:.0%} vs {s_in:.0%})"
        )
        return "reject", support, reason
    return "accept", support, f"{where} seen on {support:.0%} of its edge"


def _fit_and_polish(x, y, inscribed: Disk, scale: int, rays: _Rays, distance, *, level, min_contrast):
    """Coarse robust fit of boundary points (full-resolution units), then the refit of its :func:`_polish`.

    ``rays``, ``distance``, ``level`` and ``min_contrast`` are passed on to :func:`_polish`.
    """
    rin = inscribed.r
    fit = fit_circle(
        x, y, min_radius=MIN_RADIUS_FRACTION * rin, max_radius=rin + SNAP_PX, tolerance=max(1.5, 0.75 * scale)
    )
    if fit is None:
        return None
    cx, cy, r, _ = fit
    px, py, n_rays = _polish(
        rays, cx, cy, r, distance, level=level, min_contrast=min_contrast, window=max(2.0, float(scale))
    )
    if px.size >= max(16, 0.25 * n_rays):
        refit = fit_circle(px, py, min_radius=0.9 * r - 3, max_radius=1.1 * r + 3, tolerance=1.0)
        if refit is not None:
            cx, cy, r, _ = refit
    return cx, cy, r


def _corner_colours(planes: list[np.ndarray], linear: list[np.ndarray]):
    """Median colour (encoded, linear) and tolerance of each uniform corner square."""
    h, w = planes[0].shape
    k = max(2, int(round(CORNER_FRACTION * min(h, w))))
    colours, colours_lin, taus = [], [], []
    for sy, sx in (
        (slice(0, k), slice(0, k)),
        (slice(0, k), slice(w - k, w)),
        (slice(h - k, h), slice(0, k)),
        (slice(h - k, h), slice(w - k, w)),
    ):
        px = np.stack([p[sy, sx].ravel() for p in planes], axis=1)
        med = np.median(px, axis=0)
        noise = float((1.4826 * np.median(np.abs(px - med), axis=0)).max())
        if noise <= MAX_CORNER_NOISE:
            colours.append(med)
            colours_lin.append(np.median(np.stack([p[sy, sx].ravel() for p in linear], axis=1), axis=0))
            taus.append(max(TAU_MIN, 5.0 * noise))
    return colours, colours_lin, taus


def _outline(rays: _Rays, circle, colours: list[np.ndarray], tau: float, encoding: str):
    """A thin flat ring inside the circle ending in a sharp step: its inner edge (cx, cy, r, w) or None."""
    cx, cy, r = circle
    w_max = max(3.0, OUTLINE_MAX_FRACTION * r)
    step_px = 0.25
    off = np.arange(0.75, w_max + 6.0 + 1e-9, step_px)  # inward distances from the edge
    t = _angles(r)
    vals, in_frame, _, _ = rays.sample(cx, cy, r - off, t)
    enc = [_encode(v) for v in vals]
    at = int(np.searchsorted(off, 1.5))
    ring = np.array([np.median(e[:, at]) for e in enc])
    if any(float(np.abs(ring - c).max()) <= tau for c in colours):
        return None  # the ring has the background's colour: the edge fit already ends inside it
    d = _chebyshev(enc, ring)
    flat = d <= TAU_MIN
    # Skip the outer edge's own anti-aliasing: the ring is judged from 1.25 px in.
    start = off >= 1.25
    present = flat[:, start & (off <= 1.75)].all(axis=1) & in_frame.all(axis=1)
    if present.mean() < OUTLINE_COVERAGE:
        return None
    step = (d > OUTLINE_STEP) & start
    first_step = np.where(step.any(axis=1), np.argmax(step, axis=1), -1)
    bad = ~flat & start
    first_bad = np.where(bad.any(axis=1), np.argmax(bad, axis=1), off.size - 1)
    e = np.where(first_step >= 0, off[np.maximum(first_step, 0)], np.inf)
    # Flat up to within 1 px of the step, the step within the widest ring allowed, and a
    # step, not a ramp: having risen over 2.5 px, the colour changes by under a third of
    # that over the next 2.5 px.
    rows = np.arange(t.size)
    js = np.maximum(first_step, 0)
    n25 = int(round(2.5 / step_px))
    before = d[rows, np.maximum(js - 4, 0)]
    at_in = d[rows, np.minimum(js + n25, off.size - 1)]
    deeper = d[rows, np.minimum(js + 2 * n25, off.size - 1)]
    sharp = np.abs(deeper - at_in) <= (at_in - before) / 3.0
    ok = present & (first_step >= 0) & (e <= w_max) & (off[first_bad] >= e - 1.0) & sharp
    if ok.mean() < OUTLINE_COVERAGE:
        return None
    # Sub-pixel: where the distance to the ring colour (in the blending domain)
    # crosses half of its plateau value, 2.5 px inside the step.
    if encoding == "linear":
        d = _chebyshev(vals, np.array([np.median(v[:, at]) for v in vals]))
    k = np.nonzero(ok)[0]
    j = first_step[k]
    j_in = np.minimum(j + n25, off.size - 1)
    level = 0.5 * d[k, j_in]
    # First sample (going inwards, from 1 px before the step) above the level; interpolate before it.
    idx = np.arange(off.size)[None, :]
    above = (d[k] > level[:, None]) & (idx >= np.maximum(j - 4, 1)[:, None])
    i1 = np.argmax(above, axis=1)
    found = above[np.arange(k.size), i1]
    i0 = np.maximum(i1 - 1, 0)
    a0, a1 = d[k, i0], d[k, i1]
    with np.errstate(divide="ignore", invalid="ignore"):
        sk = np.where(found & (a1 > a0), off[i0] + (level - a0) / (a1 - a0) * (off[i1] - off[i0]), np.nan)
    good = np.isfinite(sk)
    k, sk = k[good], sk[good]
    if k.size < max(16, OUTLINE_COVERAGE * 0.5 * t.size):
        return None
    fit = fit_circle(
        cx + (r - sk) * np.cos(t[k]),
        cy + (r - sk) * np.sin(t[k]),
        min_radius=r - w_max - 3.0,
        max_radius=r,
        tolerance=1.0,
    )
    if fit is None:
        return None
    icx, icy, ir, inl = fit
    if np.hypot(icx - cx, icy - cy) > w_max or not (r - w_max - 2.0 <= ir <= r - 1.0):
        return None
    if inl.sum() < OUTLINE_COVERAGE * 0.5 * t.size:
        return None
    return icx, icy, ir, float(r - ir)


# ----------------------------------------------------------------------------- detection


def _disk(circle, w: int, h: int) -> Disk:
    cx, cy, r = circle
    return Disk(float(cx), float(cy), float(r), int(w), int(h))


def detect_disk(  # noqa: C901
    rgb: np.ndarray, *, alpha: np.ndarray | None = None, encoding: str = "linear"
) -> DiskDetection:
    """Find the sphere's disk in a MatCap (the rule is in the module docstring).

    Complexity: the module docstring's rule is an ordered fallback (alpha, background,
    outline, inscribed), each step with its acceptance test; kept as one readable sequence.

    Parameters
    ----------
    rgb : numpy.ndarray
        (H, W, 3) linear values.
    alpha : numpy.ndarray, optional
        (H, W) alpha in [0, 1]; pass it only when it is not constant.
    encoding : {"linear", "srgb"}
        Where the image's anti-aliased edges were blended: in linear values
        (renders, EXR) or in the stored sRGB-encoded values (most 8-bit
        paintings).  The sub-pixel edge is put half-way in that domain.

    Returns
    -------
    DiskDetection
    """
    if encoding not in ("linear", "srgb"):
        raise ValueError(f"encoding must be 'linear' or 'srgb', got {encoding!r}")
    rgb = np.asarray(rgb)
    h, w = rgb.shape[:2]
    inscribed = Disk.inscribed(w, h)
    if min(h, w) < 16:
        return DiskDetection(inscribed, "inscribed", None, "image too small to search")
    scale = max(1, min(h, w) // COARSE_SIDE)
    warning = None
    reasons: list[str] = []

    if alpha is not None:
        a = np.asarray(alpha, dtype=np.float32)
        a_c = _downsample(a, scale)
        fg = ~_border_connected(a_c <= 0.5)
        if fg.any() and not fg.all():
            x, y = _alpha_points(a_c)
            rays = _Rays(a[None])
            circle = _fit_and_polish(
                x * scale,
                y * scale,
                inscribed,
                scale,
                rays,
                lambda v: (v[0], v[0]),
                level=0.5,
                min_contrast=0.5,
            )
            if circle is not None:
                verdict, support, reason = _judge(fg, scale, circle, inscribed, "alpha")
                if verdict == "accept":
                    return DiskDetection(_disk(circle, w, h), "alpha", support, reason)
                if verdict == "inscribed":
                    return DiskDetection(inscribed, "inscribed", support, reason)
                reasons.append(reason)
            else:
                reasons.append("alpha: no circular edge")
        else:
            reasons.append("alpha: no edge at 0.5")
        warning = f"alpha does not outline a disk ({reasons[-1]}); the colours are used instead"

    planes_full = np.ascontiguousarray(np.moveaxis(rgb, 2, 0), dtype=np.float32)  # (3, H, W), one copy
    linear = [_downsample(p, scale) for p in planes_full]
    planes = [_encode(p) for p in linear]
    colours, colours_lin, taus = _corner_colours(planes, linear)
    rays = _Rays(planes_full)
    chosen: tuple[Disk, str, float | None, str] | None = None
    if not colours:
        reasons.append("no uniform background in the corners")
    else:
        tau = float(max(taus))
        fg = ~_border_connected(_near_corners(planes, colours, taus))
        if not fg.any() or fg.all():
            reasons.append("no foreground against the corner colour")
        else:

            def distance(vals):
                enc = [_encode(v) for v in vals]
                judged = np.minimum.reduce([_chebyshev(enc, c) for c in colours])
                if encoding == "srgb":
                    return judged, judged
                return judged, np.minimum.reduce([_chebyshev(vals, c) for c in colours_lin])

            x, y = _boundary_points(fg)
            circle = _fit_and_polish(
                x * scale, y * scale, inscribed, scale, rays, distance, level=None, min_contrast=tau
            )
            if circle is None:
                reasons.append("background: no circular edge")
            else:
                verdict, support, reason = _judge(fg, scale, circle, inscribed, "background")
                if verdict == "accept":
                    chosen = (_disk(circle, w, h), "background", support, reason)
                elif verdict == "inscribed":
                    chosen = (inscribed, "inscribed", support, reason)
                else:
                    reasons.append(reason)
    if chosen is None:
        chosen = (inscribed, "inscribed", None, "; ".join(reasons) or "default")
    disk, method, support, reason = chosen
    if colours:
        ring = _outline(rays, (disk.cx, disk.cy, disk.r), colours, float(max(taus)), encoding)
        if ring is not None:
            icx, icy, ir, width = ring
            reason = f"{reason}; a flat {width:.1f} px outline ring inside it is margin"
            disk, method = _disk((icx, icy, ir), w, h), "outline"
    log.debug("disk: %s (%.2f, %.2f, %.2f): %s", method, disk.cx, disk.cy, disk.r, reason)
    return DiskDetection(disk, method, support, reason, warning)
