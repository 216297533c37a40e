"""Filter variances by fitting the paper's forward model to the whole MatCap (§3, automatic ROIs).

The paper measures ν at a few user-chosen pixels with variance signatures
(:mod:`clmatcap.decompose.estimate`).  That needs a sharp light in the right place and
cannot reach the wide lobes of a diffuse component: a window wide enough to
hold a lobe of ν ≈ 0.8 rad² (std 51°) is wider than the visible hemisphere.
Without a user, clmatcap instead fits the model of §3 itself to every trusted
pixel of the disk.

Model
    A MatCap is the sum of two filters (low and high) applied to the same
    few lights.  Filter f ∈ {low, high} has variance ν_f and slope
    µ_f = µ(ν_f); light k, of direction l_k, seen through it at normal n is the
    spherical Gaussian

        G_f,k(n) = exp(-∠(warp(n, µ_f), l_k)² / (2 (1 + µ_f)² ν_f))

    (the lobe has variance (1 + µ)²ν around the warped direction, so its image
    has variance ν along θ, as in :mod:`clmatcap.validation.synth` and
    :mod:`clmatcap.validation.groundtruth`).  The luminance is modelled as
    c + Σ_k a_k G_low,k + b_k G_high,k, with amplitudes a, b, c ≥ 0.

Fit
    Variable projection: for given (ν_low, ν_high, l_1..l_K) the amplitudes
    are the non-negative least-squares solution (:func:`nonnegative_lstsq`),
    so only 2 + 2K numbers are searched, by MINPACK's Levenberg-Marquardt
    with ν on a logistic scale between its bounds.  Lights start at the peaks
    of the high-frequency image (the opening's high component or the artist's
    specular layer), then of the data itself, then of the low-frequency
    image, warped with µ of the starting ν.  The search has many basins, so
    it goes in steps: lights and ν_high placed with ν_low held (at each of
    ``NU_LOW_HOLDS``, the second only for near-model fits), then up to
    ``SCAN_ROUNDS`` times a scan of ν_low on a grid with the rest held and a
    refinement of everything from the best point.  A near-model fit that
    still falls short gets one more light where its shortfall is largest
    (a light whose highlight merged into another's leaves no peak to seed
    it).  A fit at the noise floor ends the search.  A component given on
    its own (an artist's layer) is fitted with one filter.

Samples
    Disk pixels, taken on a grid thinned so that about ``SAMPLES_TARGET``
    remain (point samples, so the thinning adds no blur), but never so thin
    that the sharpest starting lobe spans fewer than ``SAMPLES_PER_STD``
    samples per standard deviation, nor thicker than ``SAMPLES_MAX``.
    Untrusted pixels are left out by the caller (:func:`clmatcap.decompose.pipeline.trust_map`:
    the rim band, clamped pixels); isolated outliers (dead pixels, specks:
    more than ``OUTLIER_NOISE`` noise levels from their 3×3 median) too.

Result
    ν_low, ν_high, the light directions and amplitudes, and the fraction of
    the data's variance the model leaves unexplained (``residual``), which the
    quality verdict uses.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage, optimize

from clmatcap.conventions import Disk, disk_mask, disk_uv, mu_of_nu

log = logging.getLogger(__name__)

SAMPLES_TARGET = 3000
SAMPLES_MAX = 4000
SAMPLES_PER_STD = 2.5
MAX_LIGHTS = 4
PEAK_FRACTION = 0.05
OUTLIER_NOISE = 6.0
NU_LOW_BOUNDS = (0.2, 2.5)
NU_HIGH_BOUNDS = (2e-4, 0.45)
# ν_low held while the lights are placed, one after the other (the basins differ).
NU_LOW_HOLDS = (1.0, 0.4)
NU_LOW_GRID = 16
SCAN_ROUNDS = 2
# The second hold is tried only for fits this far from exact (unexplained fraction):
# nearer, the first basin is the model's; further, the image is not the model.
RETRY_BAND = (1e-3, 0.05)
# A light is added where the model falls shortest for fits this far from exact.
GREEDY_BAND = (1e-3, 0.1)
MAX_EVALUATIONS = 150
# Relative change of the parameters and of the cost at which a refinement stops:
# ν to a part in 10⁴ is far finer than any MatCap tells it.
REFINE_TOL = 1e-5
STARTS_REFINED = 2
# A fit whose mean squared residual is within this factor of the noise variance is final.
NOISE_FLOOR = 1.5


@dataclass
class LobeFit:
    """Result of :func:`fit_lobes`."""

    nu: dict  # {"low": ν, "high": ν} for the filters fitted
    lights: np.ndarray  # (K, 3) unit directions
    amplitudes: dict  # {"low": (K,), "high": (K,), "ambient": float}
    residual: float  # unexplained fraction of the data's variance (0 = exact)
    samples: int
    converged: bool


def _theta_phi(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.arccos(np.clip(n[:, 2], -1.0, 1.0)), np.arctan2(n[:, 1], n[:, 0])


def _dirs(angles: np.ndarray) -> np.ndarray:
    th, ph = angles[0::2], angles[1::2]
    return np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1)


def _warped(theta: np.ndarray, phi: np.ndarray, nu: float) -> tuple[np.ndarray, float]:
    """warp(n, µ(ν)) of the samples (N, 3), and the lobe's variance (1 + µ)²ν around it."""
    mu = mu_of_nu(nu)
    t = (1.0 + mu) * theta
    s = np.sin(t)
    return np.stack([s * np.cos(phi), s * np.sin(phi), np.cos(t)], axis=-1), (1.0 + mu) ** 2 * nu


def _gaussians(warped: tuple[np.ndarray, float], lights: np.ndarray) -> np.ndarray:
    """(N, K) spherical Gaussians around the warped samples, one column per light."""
    omega, var = warped
    ang = np.arccos(np.clip(omega @ lights.T, -1.0, 1.0))
    return np.exp(-ang * ang / (2.0 * var))


def noise_sigma(lum: np.ndarray, mask: np.ndarray) -> float:
    """Robust noise level: 1.4826 MAD of the residual to the 3×3 mean (inside the mask)."""
    filled = np.where(mask, lum, 0.0)
    weight = ndimage.uniform_filter(mask.astype(np.float64), 3)
    mean = ndimage.uniform_filter(filled, 3) / np.maximum(weight, 1e-9)
    inner = ndimage.binary_erosion(mask, iterations=1)
    res = (lum - mean)[inner]
    if res.size < 16:
        return 0.0
    return float(1.4826 * np.median(np.abs(res - np.median(res))))


def trusted_samples(lum: np.ndarray, disk: Disk, trusted: np.ndarray, *, stride: int) -> tuple:
    """Normals (N, 3) and luminance (N,) of the trusted pixels on a grid of ``stride``."""
    u, v = disk_uv(disk)
    rho2 = u * u + v * v
    keep = trusted & (rho2 < 1.0)
    grid = np.zeros_like(keep)
    off = stride // 2
    grid[off::stride, off::stride] = True
    keep &= grid
    n = np.stack([u[keep], v[keep], np.sqrt(np.maximum(0.0, 1.0 - rho2[keep]))], axis=-1)
    return n, lum[keep].astype(np.float64)


def outlier_mask(lum: np.ndarray, mask: np.ndarray, sigma: float) -> np.ndarray:
    """Pixels far from the median of their 3×3 neighbourhood (in the mask): dead pixels, specks.

    The median lies between the window's minimum and maximum, so only pixels
    that far from one of those (cheap, separable filters) can qualify; the
    exact median is taken for those alone.
    """
    scale = max(sigma, 1e-3 * float(np.max(np.abs(lum[mask])) if mask.any() else 1.0))
    limit = OUTLIER_NOISE * scale
    values = np.where(mask, lum, np.nan).astype(np.float64)
    low = ndimage.minimum_filter(np.where(mask, lum, np.inf), size=3, mode="nearest")
    high = ndimage.maximum_filter(np.where(mask, lum, -np.inf), size=3, mode="nearest")
    rows, cols = np.nonzero(mask & ((lum - low > limit) | (high - lum > limit)))
    out = np.zeros(mask.shape, bool)
    if rows.size == 0:
        return out
    padded = np.pad(values, 1, constant_values=np.nan)
    window = np.stack([padded[rows + dy, cols + dx] for dy in range(3) for dx in range(3)], axis=1)
    median = np.nanmedian(window, axis=1)
    far = np.abs(lum[rows, cols] - median) > limit
    out[rows[far], cols[far]] = True
    return out


def _peaks(image: np.ndarray, disk: Disk, trusted: np.ndarray, count: int) -> list[tuple[int, int]]:
    """Up to ``count`` local maxima (row, col) of a smoothed image, brightest first, well apart."""
    sm = ndimage.gaussian_filter(np.where(trusted, image, 0.0), 1.0)
    w = ndimage.gaussian_filter(trusted.astype(np.float64), 1.0)
    sm = np.where(trusted & (w > 0.5), sm / np.maximum(w, 1e-9), -np.inf)
    top = float(np.max(sm)) if np.isfinite(sm).any() else 0.0
    if not top > 0.0:
        return []
    size = max(5, int(round(0.08 * disk.r)) | 1)
    is_max = (sm == ndimage.maximum_filter(sm, size=size)) & (sm >= PEAK_FRACTION * top)
    rows, cols = np.nonzero(is_max)
    order = np.argsort(-sm[rows, cols])
    picked: list[tuple[int, int]] = []
    sep2 = (0.1 * disk.r) ** 2
    for idx in order:
        r, c = int(rows[idx]), int(cols[idx])
        if all((r - pr) ** 2 + (c - pc) ** 2 >= sep2 for pr, pc in picked):
            picked.append((r, c))
            if len(picked) >= count:
                break
    return picked


def _pixel_normal(disk: Disk, row: int, col: int) -> np.ndarray:
    u = (col + 0.5 - disk.cx) / disk.r
    v = (disk.cy - row - 0.5) / disk.r
    return np.array([u, v, math.sqrt(max(0.0, 1.0 - u * u - v * v))])


def _warp_one(n: np.ndarray, mu: float) -> tuple[float, float]:
    th = math.acos(max(-1.0, min(1.0, float(n[2])))) * (1.0 + mu)
    return min(th, math.pi), math.atan2(float(n[1]), float(n[0]))


def nonnegative_lstsq(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """min |a x - b| with x ≥ 0, for a few columns: normal equations and an active set.

    scipy's ``nnls`` works on the tall matrix itself and costs 100× more here,
    where the fit calls this thousands of times with under ten columns.
    """
    gram, rhs = a.T @ a, a.T @ b
    n = gram.shape[0]
    ridge = 1e-12 * max(float(np.trace(gram)) / max(n, 1), 1e-300)
    free = np.ones(n, bool)
    x = np.zeros(n)
    for _ in range(2 * n + 1):
        x[:] = 0.0
        idx = np.flatnonzero(free)
        if idx.size == 0:
            break
        sub = gram[np.ix_(idx, idx)] + ridge * np.eye(idx.size)
        x[idx] = np.linalg.solve(sub, rhs[idx])
        if np.all(x[idx] >= 0.0):
            # KKT: no dropped column would lower the cost if freed
            grad = rhs - gram @ x
            back = (~free) & (grad > 1e-12 * max(float(np.abs(rhs).max()), 1e-300))
            if not back.any():
                break
            free[np.argmax(np.where(back, grad, -np.inf))] = True
            continue
        free[idx[x[idx] < 0.0]] = False
    return np.maximum(x, 0.0)


def fit_lobes(
    lum: np.ndarray,
    disk: Disk,
    *,
    trusted: np.ndarray,
    seeds_high: np.ndarray | None,
    seeds_low: np.ndarray | None,
    filters: tuple[str, ...] = ("low", "high"),
    nu_high_start: float = 0.01,
    noise: float | None = None,
) -> LobeFit | None:
    """Fit ν of one or two filters, with shared lights, to a MatCap's luminance.

    Parameters
    ----------
    lum : (H, W) linear luminance of the data to fit (the input, or one layer).
    disk : the sphere's disk.
    trusted : (H, W) bool, the pixels that take part.
    seeds_high, seeds_low : (H, W) images whose peaks seed the lights (the
        high- and low-frequency parts); either may be None.
    filters : which filters the model holds: ("low", "high"), ("low",) or ("high",).
    nu_high_start : starting ν of the high filter (sets the sampling density).
    noise : the data's noise level (default: measured).

    Returns
    -------
    LobeFit, or None when there is nothing to fit (no trusted pixel or no light).
    """
    mask = trusted & disk_mask(disk)
    if mask.sum() < 32:
        return None
    if noise is None:  # a caller that passes the noise level has left its outliers out already
        sigma = noise_sigma(lum, mask)
        mask = mask & ~outlier_mask(lum, mask, sigma)
    else:
        sigma = float(noise)
    sharpest = nu_high_start if "high" in filters else NU_LOW_HOLDS[-1]
    stride_density = max(1, int(math.sqrt(mask.sum() / SAMPLES_TARGET)))
    stride_detail = max(1, int(math.sqrt(sharpest) * disk.r / SAMPLES_PER_STD))
    stride_cap = max(1, int(math.ceil(math.sqrt(mask.sum() / SAMPLES_MAX))))
    stride = max(stride_cap, min(stride_density, stride_detail))
    normals, data = trusted_samples(lum, disk, mask, stride=stride)
    if data.size < 32 or not np.any(data > 0):
        return None
    theta, phi = _theta_phi(normals)

    mu_h0 = mu_of_nu(nu_high_start)
    starts: list[tuple[float, float]] = []
    # Highlights place lights best; a weak, broad highlight may be gone from
    # the high-frequency image, so the data's own peaks come next.
    seeds = ((seeds_high, mu_h0, MAX_LIGHTS), (lum, mu_h0, MAX_LIGHTS), (seeds_low, mu_of_nu(0.6), 1))
    for seed, mu0, count in seeds:
        if seed is None:
            continue
        for r, c in _peaks(seed, disk, mask, count):
            th, ph = _warp_one(_pixel_normal(disk, r, c), mu0)
            if all(math.hypot(th - a, (ph - b) * math.sin(th)) > 0.15 for a, b in starts):
                starts.append((th, ph))
    starts = starts[: MAX_LIGHTS + 1]
    if not starts:
        return None
    k = len(starts)
    angles0 = np.array([a for pair in starts for a in pair])
    weight_scale = max(sigma, 1e-3 * float(data.max()))

    nfilt = len(filters)
    ambient = [np.ones((data.size, 1))] if "low" in filters else []

    def blocks(p: np.ndarray) -> list[np.ndarray]:
        """Lobe columns (N, K) per filter for parameters p = (ν per filter, angles)."""
        lights = _dirs(p[nfilt:])
        return [_gaussians(_warped(theta, phi, float(p[i])), lights) for i in range(nfilt)]

    def solve_design(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        coef = nonnegative_lstsq(a, data)
        return coef, a @ coef - data

    def solve(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return solve_design(np.hstack(ambient + blocks(p)))

    # ν is searched on a logistic scale between its bounds, so the search is
    # unconstrained and MINPACK's Levenberg-Marquardt (QR, no SVD per step)
    # does it; angles need no bounds.
    nfilt = len(filters)
    bounds = np.array([NU_LOW_BOUNDS if f == "low" else NU_HIGH_BOUNDS for f in filters])
    log_lo, log_span = np.log(bounds[:, 0]), np.log(bounds[:, 1] / bounds[:, 0])

    def params(z: np.ndarray) -> np.ndarray:
        nu = np.exp(log_lo + log_span / (1.0 + np.exp(-np.clip(z[:nfilt], -30, 30))))
        return np.concatenate([nu, z[nfilt:]])

    def unparams(nu: np.ndarray) -> np.ndarray:
        frac = np.clip((np.log(nu) - log_lo) / log_span, 1e-6, 1 - 1e-6)
        return np.log(frac / (1.0 - frac))

    def residual(z: np.ndarray) -> np.ndarray:
        return solve(params(z))[1] / weight_scale

    def jacobian(z: np.ndarray) -> np.ndarray:
        """Forward differences that recompute only the columns a parameter moves:
        a ν moves its filter's block, an angle its light's column in each block."""
        p = params(z)
        base = blocks(p)
        r0 = solve_design(np.hstack(ambient + base))[1]
        warps = [_warped(theta, phi, float(p[i])) for i in range(nfilt)]
        jac = np.empty((data.size, z.size))
        for i in range(z.size):
            step = 1e-4 * max(1.0, abs(float(z[i])))
            z1 = z.copy()
            z1[i] += step
            p1 = params(z1)
            cols = list(base)
            if i < nfilt:
                cols[i] = _gaussians(_warped(theta, phi, float(p1[i])), _dirs(p1[nfilt:]))
            else:
                light = (i - nfilt) // 2
                moved = _dirs(p1[nfilt + 2 * light : nfilt + 2 * light + 2])
                for f in range(nfilt):
                    cols[f] = base[f].copy()
                    cols[f][:, light] = _gaussians(warps[f], moved)[:, 0]
            jac[:, i] = (solve_design(np.hstack(ambient + cols))[1] - r0) / (step * weight_scale)
        return jac

    nu_h = float(np.clip(nu_high_start, *NU_HIGH_BOUNDS))

    def refine(z0: np.ndarray, free: np.ndarray | None = None):
        """Levenberg-Marquardt from z0 over the free parameters (all by default)."""
        if free is None:
            fun, jac, x0 = residual, jacobian, z0
        else:

            def full(x):
                z = z0.copy()
                z[free] = x
                return z

            fun = lambda x: residual(full(x))  # noqa: E731
            jac = lambda x: jacobian(full(x))[:, free]  # noqa: E731
            x0 = z0[free]
        try:
            res = optimize.least_squares(
                fun,
                x0,
                jac=jac,
                method="lm",
                x_scale="jac",
                max_nfev=MAX_EVALUATIONS,
                xtol=REFINE_TOL,
                ftol=REFINE_TOL,
            )
        except (ValueError, np.linalg.LinAlgError) as exc:  # degenerate design
            log.debug("lobe fit from %s failed: %s", params(z0)[:nfilt], exc)
            return None
        if free is not None:
            res.x = full(res.x)
        log.debug("from ν=%s: cost %.3g after %d evaluations", params(z0)[:nfilt], res.cost, res.nfev)
        return res

    def cost(z: np.ndarray) -> float:
        return float(np.sum(residual(z) ** 2))

    # The landscape has many basins (lights trade places, a wide low lobe
    # stands in for two).  So: (1) place the lights and ν_high with ν_low held
    # at a middling value, (2) scan ν_low on a grid with those held (each
    # step is one non-negative solve), (3) refine everything from the best
    # few grid points.
    def start(nu_low: float, angles: np.ndarray) -> np.ndarray:
        return np.concatenate([unparams(np.array([nu_low if f == "low" else nu_h for f in filters])), angles])

    var = float(np.var(data))

    def unexplained(res) -> float:
        return float(np.mean((residual(res.x) * weight_scale) ** 2) / var) if var > 0 else 0.0

    def settled(res) -> bool:
        return 2.0 * res.cost <= NOISE_FLOOR * data.size * (sigma / weight_scale) ** 2 + 1e-9 * data.size

    def scan(res):
        """ν_low over a grid with the rest of ``res`` held, then a full refinement from the best point."""
        low = filters.index("low")
        grid = []
        for nu_l in np.geomspace(NU_LOW_BOUNDS[0], NU_LOW_BOUNDS[1], NU_LOW_GRID):
            z = res.x.copy()
            z[low] = unparams(np.array([nu_l if f == "low" else 0.01 for f in filters]))[low]
            grid.append(z)
        found = [r for r in (refine(z) for z in sorted(grid, key=cost)[:STARTS_REFINED]) if r is not None]
        return min(found, key=lambda r: r.cost, default=None)

    def search(angles: np.ndarray):
        """Steps (1)-(3) from lights at ``angles``; the best refinement, or None."""
        if "low" not in filters:
            return refine(start(NU_LOW_HOLDS[0], angles))
        low = filters.index("low")
        best = None
        for hold in NU_LOW_HOLDS:
            placed = refine(start(hold, angles), free=np.arange(angles.size + nfilt) != low)
            if placed is None:
                continue
            if best is None or placed.cost < best.cost:
                best = placed
            for _ in range(SCAN_ROUNDS):
                better = scan(best if best.cost < placed.cost else placed)
                if better is None or better.cost >= 0.999 * best.cost:
                    break
                best = better
                if settled(best):
                    break
            if settled(best) or not RETRY_BAND[0] < unexplained(best) < RETRY_BAND[1]:
                break  # at the noise floor, or so far from the model that another basin will not matter
        return best

    best = search(angles0)
    # A light whose highlight merged into another's leaves no peak to seed it:
    # for a near-model fit, one more light goes where the model falls shortest.
    if (
        best is not None
        and "high" in filters
        and angles0.size // 2 <= MAX_LIGHTS
        and GREEDY_BAND[0] < unexplained(best) < GREEDY_BAND[1]
    ):
        p = params(best.x)
        shortfall = -solve(p)[1]
        where = int(np.argmax(shortfall))
        mu_high = mu_of_nu(float(p[filters.index("high")]))
        th, ph = _warp_one(normals[where], mu_high)
        more = refine(np.concatenate([best.x, [th, ph]]))
        if more is not None and "low" in filters:
            more = min((r for r in (more, scan(more)) if r is not None), key=lambda r: r.cost)
        if more is not None and more.cost < best.cost:
            best = more
    if best is None:
        return None
    fraction = unexplained(best)
    best.x = params(best.x)
    k = (best.x.size - nfilt) // 2
    log.debug("lobe fit: cost %.3g after %d evaluations (%s)", best.cost, best.nfev, best.message)
    coef, _ = solve(best.x)
    nus = {f: float(best.x[i]) for i, f in enumerate(filters)}
    lights = _dirs(best.x[len(filters) :])
    amps: dict = {}
    pos = 0
    if "low" in filters:
        amps["ambient"] = float(coef[0])
        pos = 1
    for f in filters:
        amps[f] = coef[pos : pos + k]
        pos += k
    log.debug(
        "lobe fit: ν=%s, %d lights, %d samples (stride %d), unexplained %.2e",
        nus,
        k,
        data.size,
        stride,
        fraction,
    )
    return LobeFit(
        nu=nus,
        lights=lights,
        amplitudes=amps,
        residual=fraction,
        samples=int(data.size),
        converged=bool(best.success),
    )
