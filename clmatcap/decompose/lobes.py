"""Filter variances by fitting the paper's forward model to the whole MatCap (§3, automatic ROIs).

The paper measures ν at a few user-chosen pixels with variance signatures
(:mod:`clmatcap.decompose.signatures`).  That needs a sharp light in the right place and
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

    The search over basins runs on every other sample (when at least
    ``SEARCH_SAMPLES_MIN`` remain), and its best result is refined once on
    all of them: which basin is best shows at half the density, and the
    final refinement gives the full-density answer.  The search's
    refinements stop at a relative change of ``SEARCH_TOL`` (10⁻³), the
    final one at ``REFINE_TOL`` (10⁻⁵): on the benchmark classes the looser
    search ends in the same basins (ν within 10⁻³) at 0.6 to 0.9 of the
    cost.  The Jacobian is the variable-projection one (Golub and Pereyra):
    the derivative of the residual with the amplitudes re-solved, taken with
    the set of non-zero amplitudes held, analytic in the light angles and in
    ν (through both the warp and the lobe's variance; µ(ν) is taken
    one-sided at its kink, where it reaches 0), from the angles and lobes
    the residual already evaluated.  It costs one small solve where
    differencing the residual cost one NNLS per parameter.  Each NNLS starts
    from the last one's set of non-zero amplitudes, which the KKT test
    usually confirms at once.

    One module for the model, its Jacobian and the search (about 780
    lines): they are read together.  The per-sample arithmetic of the lobes
    and their slopes, and the NNLS active set, run as compiled loops
    (:mod:`clmatcap.decompose.lobe_loops`, numba): the arithmetic bit for bit
    the numpy expressions it replaces, the NNLS to its last bits.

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
from typing import NamedTuple

import numpy as np
from scipy import optimize

from clmatcap.conventions import Disk, disk_mask, disk_uv, mu_of_nu, pixel_uv
from clmatcap.decompose import fit_helper
from clmatcap.decompose.lobe_loops import (
    active_set_nnls,
    amplitude_weighted,
    lobe_cosines,
    lobe_exponents,
    lobe_slopes,
)
from clmatcap.loops import local_mean_residuals, median, outlier_pixels, symmetric_blur, window_maximum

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
# Scans of ν_low per hold.  A second round (scanning again from the first's refinement)
# moved ν_high by 2-8% on 5 of the 46 sample MatCaps, changed no verdict and no bench
# class, and cost 9% of the estimate stage.
SCAN_ROUNDS = 1
# The second hold is tried only for fits this far from exact (unexplained fraction):
# nearer, the first basin is the model's; further, the image is not the model.
RETRY_BAND = (1e-3, 0.05)
# A light is added where the model falls shortest for fits this far from exact.
GREEDY_BAND = (1e-3, 0.1)
MAX_EVALUATIONS = 150
# Relative change of the parameters and of the cost at which a refinement stops:
# ν to a part in 10⁴ is far finer than any MatCap tells it.
REFINE_TOL = 1e-5
# The search over basins only has to tell which basin is best: it stops far sooner.
SEARCH_TOL = 1e-3
STARTS_REFINED = 2
# The search over basins uses every other sample when at least this many would remain.
SEARCH_SAMPLES_MIN = 1500
# A fit whose mean squared residual is within this factor of the noise variance is final.
NOISE_FLOOR = 1.5
# ν's logistic coordinate is clipped here (ν then lies within 5e-9 of its bound), and its slope
# beyond is 0, the clipped function's own.  With the unclipped slope (about e^-|z|) MINPACK's
# scaled step ran z to 1e11 at a bound and spent its trust region there, so the other
# parameters crawled: 33 refinement steps where 22 reach a cost as low or lower.
Z_CLIP = 20.0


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


def _mu_slope(nu: float) -> float:
    """dµ/dν of :func:`mu_of_nu`: 0 where µ is clamped at 0 (from ν ≈ 0.826 on, its kink), taken
    one-sided there as a forward difference would."""
    return 0.0 if mu_of_nu(nu) <= 0.0 else -0.3 - 2.2 * nu


@dataclass(frozen=True)
class _Warp:
    """warp(n, µ(ν)) of the samples for one ν, the lobe's variance (1 + µ)²ν around it, and their
    derivatives in ν.  The warp scales the polar angle θ by 1 + µ and keeps the azimuth, so the
    sine and cosine of the warped angle t = (1 + µ)θ say all of it."""

    sin: np.ndarray  # (N,) sin t
    cos: np.ndarray  # (N,) cos t
    var: float
    dt: np.ndarray  # (N,) dt/dν = θ µ'(ν)
    dvar: float


def _warp(theta: np.ndarray, nu: float, out: tuple[np.ndarray, ...] | None = None) -> _Warp:
    """The :class:`_Warp` of samples at polar angles θ; its sin t, cos t and dt/dν written into
    ``out`` (three (N,) arrays) when given."""
    mu, dmu = mu_of_nu(nu), _mu_slope(nu)
    sin_t, cos_t, dt = (np.empty(theta.shape) for _ in range(3)) if out is None else out
    t = (1.0 + mu) * theta
    np.sin(t, out=sin_t)
    np.cos(t, out=cos_t)
    np.multiply(theta, dmu, out=dt)
    dvar = 2.0 * (1.0 + mu) * dmu * nu + (1.0 + mu) ** 2
    return _Warp(sin_t, cos_t, (1.0 + mu) ** 2 * nu, dt, dvar)


def noise_sigma(lum: np.ndarray, mask: np.ndarray) -> float:
    """Robust noise level: 1.4826 MAD of the residual to the 3×3 mean (inside the mask)."""
    lum = np.ascontiguousarray(lum)
    res = np.empty(lum.size, np.float64)
    res = res[: local_mean_residuals(lum, np.ascontiguousarray(mask, dtype=bool), res)]
    if res.size < 16:
        return 0.0
    return float(1.4826 * median(np.abs(res - median(res))))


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

    The median lies between the window's minimum and maximum, and, where the
    whole window is in the mask and finite, between the smallest and largest
    of its three row medians (each row median has two of its row's values
    above it and the others' medians two more each, so at least six of the
    nine are above the smallest; likewise below the largest).  Only pixels
    that far from those bounds can qualify; the exact median is taken for
    those alone, in one compiled pass (:func:`clmatcap.loops.outlier_pixels`,
    the same pixels as the numpy form it replaced, at a fifth of its cost).
    """
    peak = float(np.max(np.abs(lum), where=mask, initial=0.0)) if mask.any() else 1.0
    scale = max(sigma, 1e-3 * peak)
    limit = OUTLIER_NOISE * scale
    lum = np.ascontiguousarray(lum)
    out = np.zeros(lum.shape, bool)
    # the bounds' test in lum's dtype (numpy casts a Python float to it), the median's in float64
    outlier_pixels(lum, np.ascontiguousarray(mask, dtype=bool), lum.dtype.type(limit), float(limit), out)
    return out


class _PeakSupport(NamedTuple):
    """What :func:`_peaks` needs of the trusted mask, made once for all the seeds."""

    trusted: np.ndarray
    weight: np.ndarray  # the smoothed mask, kept from 0: each smoothed seed's normaliser
    valid: np.ndarray  # trusted pixels whose neighbourhood is more than half trusted


def _peak_kernel(sigma: float, truncate: float = 4.0) -> np.ndarray:
    """``scipy.ndimage.gaussian_filter``'s weights for ``sigma`` (its ``_gaussian_kernel1d``, the
    same expressions)."""
    x = np.arange(-int(truncate * sigma + 0.5), int(truncate * sigma + 0.5) + 1)
    phi_x = np.exp(-0.5 / (sigma * sigma) * x**2)
    return phi_x / phi_x.sum()


_PEAK_KERNEL = _peak_kernel(1.0)


def _smoothed(image: np.ndarray) -> np.ndarray:
    """``ndimage.gaussian_filter(image, 1.0)`` bit for bit, in half of its time
    (:func:`clmatcap.loops.symmetric_blur`)."""
    out = np.empty(image.shape, image.dtype)
    symmetric_blur(np.ascontiguousarray(image), _PEAK_KERNEL, out)
    return out


def _peak_support(trusted: np.ndarray) -> _PeakSupport:
    weight = _smoothed(trusted.astype(np.float64))
    return _PeakSupport(trusted, np.maximum(weight, 1e-9), trusted & (weight > 0.5))


def _peaks(image: np.ndarray, disk: Disk, support: _PeakSupport, count: int) -> list[tuple[int, int]]:
    """Up to ``count`` local maxima (row, col) of a smoothed image, brightest first, well apart.

    The image is smoothed over its trusted pixels (normalised by the smoothed mask) and read
    where ``support.valid``.
    """
    sm = _smoothed(np.where(support.trusted, image, 0.0))
    sm = np.divide(sm, support.weight, out=np.full(sm.shape, -np.inf), where=support.valid)
    top = float(np.max(sm))
    if not top > 0.0:  # nothing valid (-inf), or nothing bright
        return []
    if count == 1:
        # The brightest pixel is a maximum of its window: when it alone holds the top value,
        # it is the answer, without the window filter.
        at_top = np.flatnonzero(sm == top)
        if at_top.size == 1:
            r, c = divmod(int(at_top[0]), sm.shape[1])
            return [(r, c)]
    size = max(5, int(round(0.08 * disk.r)) | 1)
    bright = sm >= PEAK_FRACTION * top
    # Only bright pixels can be peaks, and their windows lie within half a window of them:
    # the maximum filter runs on that box alone (where it meets the image's edge, so does the box).
    ys, xs = np.flatnonzero(bright.any(axis=1)), np.flatnonzero(bright.any(axis=0))
    half = size // 2
    r0, c0 = max(int(ys[0]) - half, 0), max(int(xs[0]) - half, 0)
    box = (slice(r0, int(ys[-1]) + half + 1), slice(c0, int(xs[-1]) + half + 1))
    crop = sm[box]
    local_max = np.empty(crop.shape)
    window_maximum(np.ascontiguousarray(crop), size // 2, local_max)  # ndimage.maximum_filter(crop, size)
    rows, cols = np.nonzero((crop == local_max) & bright[box])
    rows, cols = rows + r0, cols + c0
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
    u, v = pixel_uv(col, row, disk)
    return np.array([u, v, math.sqrt(max(0.0, 1.0 - u * u - v * v))])


def _warp_one(n: np.ndarray, mu: float) -> tuple[float, float]:
    th = math.acos(max(-1.0, min(1.0, float(n[2])))) * (1.0 + mu)
    return min(th, math.pi), math.atan2(float(n[1]), float(n[0]))


def nonnegative_lstsq(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """min |a x - b| with x ≥ 0, for a few columns: normal equations and an active set.

    scipy's ``nnls`` works on the tall matrix itself and costs 100× more here,
    where the fit calls this thousands of times with under ten columns.
    """
    return _nnls_normal(a.T @ a, a.T @ b)[0]


def _nnls_normal(
    gram: np.ndarray, rhs: np.ndarray, free: np.ndarray | None = None
) -> tuple[np.ndarray, float]:
    """The active-set NNLS of :func:`nonnegative_lstsq` on its normal equations, and its ridge.

    ``free`` is the set of columns to start from (all by default): the fit's
    designs change little from one call to the next, and the last answer's
    set usually is the answer, which the KKT test confirms in one solve
    (:func:`clmatcap.decompose.lobe_loops.active_set_nnls`).
    """
    n = gram.shape[0]
    free = np.ones(n, bool) if free is None else np.array(free, dtype=bool)
    x = np.empty(n)
    ridge, solved = active_set_nnls(
        np.ascontiguousarray(gram, dtype=np.float64), np.ascontiguousarray(rhs, dtype=np.float64), free, x
    )
    if not solved:
        raise np.linalg.LinAlgError("Singular matrix")
    return x, ridge


class _Point(NamedTuple):
    """Everything :class:`_Model` evaluated at one z: the residual, and for the Jacobian at the
    same z its factors (the class docstring: sin t and cos t (F, N), the variances (F,),
    sin θ_l and cos θ_l (K,), cos and sin of φ - φ_l (K, N)) and the lobes' cosines and
    angles (F, K, N)."""

    p: np.ndarray
    warps: list
    sin_t: np.ndarray
    cos_t: np.ndarray
    dt: np.ndarray
    var: np.ndarray
    sin_l: np.ndarray
    cos_l: np.ndarray
    cos_d: np.ndarray
    sin_d: np.ndarray
    x: np.ndarray
    ang: np.ndarray
    design: np.ndarray  # transposed (columns, N): the ambient (with a low filter), then the lobes
    coef: np.ndarray
    r: np.ndarray
    ridge: float
    gram: np.ndarray


class _Model:
    """The §3 model on the samples, for the variable-projection search of :func:`fit_lobes`.

    Parameters z are (logit-scaled ν per filter, θ and φ per light); the
    amplitudes are solved for (NNLS), so ``residual(z)`` is the weighted
    misfit of the best amplitudes.  Everything evaluated at the last z is
    kept, since MINPACK asks for the residual and then the Jacobian at the
    same point.

    The cosine between a warped sample (t, φ) and a light (θ_l, φ_l) is
    sin t sin θ_l cos(φ - φ_l) + cos t cos θ_l: the warp's factors are per
    filter and sample, the light's per light and sample, so the lobes and all
    their slopes are products of those.  Arrays are laid out (filter, light,
    sample), the samples innermost: numpy's loops then run over N, not over
    the few lights (4× faster than samples first).
    """

    def __init__(self, theta, phi, data, filters, weight_scale):
        self.theta, self.phi, self.data = theta, phi, data
        self._azimuth = np.stack([np.cos(phi), np.sin(phi)])  # (2, N)
        self._warps: dict[float, _Warp] = {}
        self.filters = filters
        self.nfilt = len(filters)
        self.weight_scale = weight_scale
        self.ambient = "low" in filters
        bounds = np.array([NU_LOW_BOUNDS if f == "low" else NU_HIGH_BOUNDS for f in filters])
        self.log_lo, self.log_span = np.log(bounds[:, 0]), np.log(bounds[:, 1] / bounds[:, 0])
        self._key = None
        self._jacobian_key = None
        self._free = None
        self.evaluations = 0

    # ν is searched on a logistic scale between its bounds, so the search is
    # unconstrained and MINPACK's Levenberg-Marquardt (QR, no SVD per step)
    # does it; angles need no bounds.
    def params(self, z: np.ndarray) -> np.ndarray:
        """(ν per filter, angles) of search parameters z."""
        nf = self.nfilt
        nu = np.exp(self.log_lo + self.log_span / (1.0 + np.exp(-np.clip(z[:nf], -Z_CLIP, Z_CLIP))))
        return np.concatenate([nu, z[nf:]])

    def unparams(self, nu: np.ndarray) -> np.ndarray:
        """The search coordinates of ν per filter."""
        frac = np.clip((np.log(nu) - self.log_lo) / self.log_span, 1e-6, 1 - 1e-6)
        return np.log(frac / (1.0 - frac))

    def warped(self, nus) -> tuple[list[_Warp], np.ndarray, np.ndarray, np.ndarray]:
        """:func:`_warp` of the samples for each filter's ν, and their sin t, cos t and dt/dν
        (F, N).  Warps are kept for the last few ν (a held ν is asked for often); a new one is
        written straight into its rows."""
        sin_t, cos_t, dt = (np.empty((len(nus), self.theta.size)) for _ in range(3))
        ws = []
        for i, nu in enumerate(nus):
            hit = self._warps.get(nu)
            if hit is None:
                if len(self._warps) >= 8:
                    self._warps.pop(next(iter(self._warps)))
                hit = self._warps[nu] = _warp(self.theta, nu, (sin_t[i], cos_t[i], dt[i]))
            else:
                sin_t[i], cos_t[i], dt[i] = hit.sin, hit.cos, hit.dt
            ws.append(hit)
        return ws, sin_t, cos_t, dt

    def solve(self, design: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """Amplitudes ≥ 0 for a transposed design (columns, N), the residual, the NNLS ridge and
        the Gram matrix, warm-started from the last solve."""
        free = self._free if self._free is not None and self._free.size == design.shape[0] else None
        gram = design @ design.T
        coef, ridge = _nnls_normal(gram, design @ self.data, free)
        self._free = coef > 0.0
        return coef, coef @ design - self.data, ridge, gram

    def _at(self, z: np.ndarray) -> _Point:
        key = z.tobytes()
        if key != self._key:
            p = self.params(z)
            nf, off = self.nfilt, int(self.ambient)
            ws, sin_t, cos_t, dt = self.warped(p[:nf].tolist())
            var = np.array([w.var for w in ws])
            th, ph = p[nf::2], p[nf + 1 :: 2]
            sin_l, cos_l = np.sin(th), np.cos(th)
            cos_p, sin_p = np.cos(ph), np.sin(ph)
            cos_d = np.stack([cos_p, sin_p], axis=1) @ self._azimuth
            sin_d = np.stack([-sin_p, cos_p], axis=1) @ self._azimuth
            k, n = th.size, self.data.size
            x = np.empty((nf, k, n))
            lobe_cosines(sin_t, cos_t, cos_d, sin_l, cos_l, x)
            ang = np.arccos(x)
            design = np.empty((off + nf * k, n))
            design[:off] = 1.0
            lobes = design[off:].reshape(nf, k, n)
            lobe_exponents(ang, -0.5 / var, lobes)
            np.exp(lobes, out=lobes)
            coef, r, ridge, gram = self.solve(design)
            self._key = key
            self._state = _Point(
                p, ws, sin_t, cos_t, dt, var, sin_l, cos_l, cos_d, sin_d, x, ang, design, coef, r, ridge, gram
            )
            self.evaluations += 1
        return self._state

    def residual(self, z: np.ndarray) -> np.ndarray:
        """Weighted residual of the best amplitudes at z."""
        return self._at(z).r / self.weight_scale

    def cost(self, z: np.ndarray) -> float:
        """The sum of squared weighted residuals at z."""
        return float(np.sum(self.residual(z) ** 2))

    def amplitudes(self, z: np.ndarray) -> np.ndarray:
        """The amplitudes at z: the ambient (with a low filter), then each filter's per light."""
        return self._at(z).coef

    def _slopes(self, z: np.ndarray, s: _Point) -> tuple[np.ndarray, ...]:
        """dG/dz of every lobe for its filter's ν coordinate, and dG/dθ and dG/dφ for its light's
        angles (F, K, N each), all analytic from the point ``s`` that the residual evaluated."""
        nf, off = self.nfilt, int(self.ambient)
        # d ν / d z of the logistic scale (params)
        frac = 1.0 / (1.0 + np.exp(-np.clip(z[:nf], -Z_CLIP, Z_CLIP)))
        dnu_dz = s.p[:nf] * self.log_span * frac * (1.0 - frac) * (np.abs(z[:nf]) < Z_CLIP)
        dvar = np.array([w.dvar for w in s.warps])
        # G = exp(-a²/2v), a = acos(x): dG/dx = G a / (v sin a), with a / sin a → 1 at a = 0
        # (within 2e-9 below a = 1e-4); sin a from x = cos a.  dx/dν is through the warp (dt),
        # dx/dθ_l and dx/dφ_l through the light, and ν also moves the variance: dG/dv = G a² / 2v²
        # (lobe_loops.lobe_slopes spells the expressions out).
        d_nu, d_th, d_ph = (np.empty(s.x.shape) for _ in range(3))
        lobe_slopes(
            s.design[off:].reshape(s.x.shape),
            s.x,
            s.ang,
            s.var,
            s.sin_t,
            s.cos_t,
            s.dt,
            s.cos_d,
            s.sin_d,
            s.sin_l,
            s.cos_l,
            dvar / (2.0 * s.var * s.var),
            dnu_dz,
            d_nu,
            d_th,
            d_ph,
        )
        return d_nu, d_th, d_ph

    def jacobian(self, z: np.ndarray, which: np.ndarray | None = None) -> np.ndarray:
        """The variable-projection Jacobian of the residual (columns ``which``, default all).

        With the active set F of the amplitudes fixed, (A_FᵀA_F + λ) dc = -dA_Fᵀ r - A_Fᵀ dA c and
        dr = dA c + A_F dc (Golub and Pereyra's derivative of the projection): one small solve
        for all parameters instead of one NNLS per parameter.  A ν moves its filter's block of
        columns, an angle its light's column in each block; all slopes are analytic
        (:meth:`_slopes`), from the lobes the residual evaluated.
        """
        key = (z.tobytes(), None if which is None else which.tobytes())
        if key == self._jacobian_key:  # leastsq checks the Jacobian's shape at the start, then
            return self._jacobian  # MINPACK asks for it there again
        s = self._at(z)
        nf, off = self.nfilt, int(self.ambient)
        m, n = s.design.shape
        k = (m - off) // nf
        d_nu, d_th, d_ph = self._slopes(z, s)
        # dA c, transposed: a ν's row is its block times its amplitudes, an angle's the sum over
        # filters of its light's rows times theirs (θ and φ interleaved, as in z)
        dac = np.empty((z.size, n))
        amplitude_weighted(d_nu, d_th, d_ph, s.coef[off:].reshape(nf, k), dac)
        # dAᵀ r, every design column (rows) against every parameter; only the free rows are used
        dat = np.zeros((m, z.size))
        rows = off + np.arange(nf * k).reshape(nf, k)
        dat[rows, np.arange(nf)[:, None]] = d_nu @ s.r
        dat[rows, nf + 2 * np.arange(k)] = d_th @ s.r
        dat[rows, nf + 1 + 2 * np.arange(k)] = d_ph @ s.r
        free = np.flatnonzero(s.coef > 0.0)
        dar = dat[free]
        if which is not None:
            dac, dar = dac[which], dar[:, which]
        if free.size:
            af = s.design[free]
            gram = s.gram[free[:, None], free]
            gram.flat[:: free.size + 1] += s.ridge
            dc = -np.linalg.solve(gram, dar + af @ dac.T)
            dr = dac + dc.T @ af
        else:
            dr = dac
        # (N, P) as a view of a C-ordered (P, N): MINPACK takes the (P, N) rows as they are
        self._jacobian_key, self._jacobian = key, (dr / self.weight_scale).T
        return self._jacobian


class _Refined(NamedTuple):
    """What the search reads of a refinement (scipy's OptimizeResult fields of the same names)."""

    x: np.ndarray
    cost: float  # half the sum of squared weighted residuals
    nfev: int
    success: bool
    message: str


def _least_squares(model: _Model, z0: np.ndarray, free: np.ndarray | None = None, *, tol: float = REFINE_TOL):
    """Levenberg-Marquardt from z0 over the free parameters (a bool mask; all by default), to ``tol``."""
    if free is None:
        fun, jac, x0 = model.residual, model.jacobian, z0
    else:
        which = np.flatnonzero(free)

        def full(x):
            z = z0.copy()
            z[free] = x
            return z

        def fun(x):
            return model.residual(full(x))

        def jac(x):
            return model.jacobian(full(x), which)

        x0 = z0[free]
    try:
        if not np.all(np.isfinite(fun(x0))):
            raise ValueError("residuals are not finite at the start")
        # MINPACK's lmder as least_squares(method="lm", x_scale="jac") calls it, through
        # leastsq: least_squares evaluates the Jacobian once more at the answer, for an
        # optimality figure the search does not read.
        # col_deriv: the Jacobian's columns handed over as C-ordered rows, no transposed copies.
        x, _, info, message, status = optimize.leastsq(
            fun,
            x0,
            Dfun=lambda x: jac(x).T,
            col_deriv=True,
            full_output=True,
            ftol=tol,
            xtol=tol,
            gtol=1e-8,
            maxfev=MAX_EVALUATIONS,
        )
    except (ValueError, np.linalg.LinAlgError) as exc:  # degenerate design
        log.debug("lobe fit from %s failed: %s", model.params(z0)[: model.nfilt], exc)
        return None
    res = _Refined(
        full(x) if free is not None else x,
        0.5 * float(info["fvec"] @ info["fvec"]),
        int(info["nfev"]),
        status in (1, 2, 3, 4),
        message,
    )
    log.debug(
        "from ν=%s: cost %.3g after %d evaluations", model.params(z0)[: model.nfilt], res.cost, res.nfev
    )
    return res


def _answer(pending: fit_helper.Pending | None, model: _Model, z0: np.ndarray, free, tol: float):
    """The refinement ``_least_squares(model, z0, free, tol=tol)``: the fit helper's answer when it
    was handed to it (``pending``), else (or when the helper was lost) made here."""
    if pending is not None:
        try:
            return pending.result()
        except fit_helper.HelperLost:
            pass
    return _least_squares(model, z0, free, tol=tol)


def _costs(model: _Model, zs: list[np.ndarray]) -> list[float]:
    """``model.cost`` at each z, in order: the back half of what is left handed to the fit helper
    as soon as it can take it (at the start, or between two of this process's costs, when it
    has finished the second hold's placement), while this process works through the front."""
    helper = fit_helper.current()
    pending, end = None, len(zs)
    mine: list[float] = []
    while len(mine) < end:
        left = end - len(mine)
        if pending is None and helper is not None and left >= 2:
            split = end - left // 2
            pending = helper.try_costs(model, zs[split:end])
            end = split if pending is not None else end
        mine.append(model.cost(zs[len(mine)]))
    if pending is None:
        return mine
    try:
        return mine + pending.result()
    except fit_helper.HelperLost:
        return mine + [model.cost(z) for z in zs[end:]]


def _refine_each(model: _Model, starts: list[np.ndarray], tol: float = SEARCH_TOL) -> list:
    """``_least_squares`` from each start, in order: the last ones handed to the fit helper while
    this process refines the first (the same answers, :mod:`clmatcap.decompose.fit_helper`)."""
    helper = fit_helper.current()
    ahead: dict[int, fit_helper.Pending] = {}
    for i in range(len(starts) - 1, 0, -1) if helper is not None else ():
        pending = helper.try_refine(model, starts[i], None, tol)
        if pending is None:  # not ready or busy: this process refines the rest
            break
        ahead[i] = pending
    return [_answer(ahead.get(i), model, z, None, tol) for i, z in enumerate(starts)]


class _Search:
    """The steps of the fit's search over basins (module docstring, "Fit").

    The landscape has many basins (lights trade places, a wide low lobe
    stands in for two).  So: (1) place the lights and ν_high with ν_low held
    at a middling value, (2) scan ν_low on a grid with those held (each step
    is one non-negative solve), (3) refine everything from the best few grid
    points.
    """

    def __init__(self, model: _Model, sigma: float, nu_high: float):
        self.model = model
        self.filters = model.filters
        self.sigma = sigma
        self.nu_high = nu_high
        self.var = float(np.var(model.data))
        self._scans: dict[bytes, object] = {}

    def start(self, nu_low: float, angles: np.ndarray) -> np.ndarray:
        """Search coordinates with ν_low, the starting ν_high and the lights at ``angles``."""
        nus = np.array([nu_low if f == "low" else self.nu_high for f in self.filters])
        return np.concatenate([self.model.unparams(nus), angles])

    def unexplained(self, res) -> float:
        """Fraction of the data's variance the fit ``res`` leaves unexplained."""
        m = self.model
        return float(np.mean((m.residual(res.x) * m.weight_scale) ** 2) / self.var) if self.var > 0 else 0.0

    def settled(self, res) -> bool:
        """Whether ``res`` is at the noise floor."""
        m = self.model
        size = m.data.size
        return 2.0 * res.cost <= NOISE_FLOOR * size * (self.sigma / m.weight_scale) ** 2 + 1e-9 * size

    def scan(self, res):
        """ν_low over a grid with the rest of ``res`` held, then a full refinement from the best point.

        The answer is kept per starting point: a later hold that places its lights no better
        starts its scans from the best so far, which an earlier hold has scanned already.
        """
        key = res.x.tobytes()
        if key not in self._scans:
            self._scans[key] = self._scan(res)
        return self._scans[key]

    def _scan(self, res):
        m = self.model
        low = self.filters.index("low")
        grid = []
        for nu_l in np.geomspace(NU_LOW_BOUNDS[0], NU_LOW_BOUNDS[1], NU_LOW_GRID):
            z = res.x.copy()
            z[low] = m.unparams(np.array([nu_l if f == "low" else 0.01 for f in self.filters]))[low]
            grid.append(z)
        starts = [grid[i] for i in np.argsort(_costs(m, grid), kind="stable")[:STARTS_REFINED]]
        found = [r for r in _refine_each(m, starts) if r is not None]
        return min(found, key=lambda r: r.cost, default=None)

    def _placing(self, hold: float, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The start and the free parameters of step (1) at one held ν_low."""
        low = self.filters.index("low")
        return self.start(hold, angles), np.arange(angles.size + self.model.nfilt) != low

    def _hold(self, hold: float, angles: np.ndarray, best, ahead: fit_helper.Pending | None = None):
        """Step (1) at one held ν_low (``ahead``: its refinement, handed to the fit helper
        beforehand), then the scans (2)-(3); the best fit so far."""
        z0, free = self._placing(hold, angles)
        placed = _answer(ahead, self.model, z0, free, SEARCH_TOL)
        if placed is None:
            return best
        if best is None or placed.cost < best.cost:
            best = placed
        for _ in range(SCAN_ROUNDS):
            better = self.scan(best if best.cost < placed.cost else placed)
            if better is None or better.cost >= 0.999 * best.cost:
                break
            best = better
            if self.settled(best):
                break
        return best

    def run(self, angles: np.ndarray):
        """Steps (1)-(3) from lights at ``angles``; the best refinement, or None."""
        if "low" not in self.filters:
            return _least_squares(self.model, self.start(NU_LOW_HOLDS[0], angles), tol=SEARCH_TOL)
        # The later holds' placements do not depend on the first's outcome: the fit helper, if
        # there is one, starts the second while this process does the first.
        helper = fit_helper.current()
        ahead = {}
        if helper is not None and len(NU_LOW_HOLDS) > 1:
            ahead[1] = helper.try_refine(self.model, *self._placing(NU_LOW_HOLDS[1], angles), SEARCH_TOL)
        best = None
        for i, hold in enumerate(NU_LOW_HOLDS):
            best = self._hold(hold, angles, best, ahead.get(i))
            if best is None:
                continue
            if self.settled(best) or not RETRY_BAND[0] < self.unexplained(best) < RETRY_BAND[1]:
                break  # at the noise floor, or so far from the model that another basin will not matter
        return best

    def one_more_light(self, best, normals: np.ndarray):
        """A light whose highlight merged into another's leaves no peak to seed it: for a
        near-model fit, one more light goes where the model falls shortest."""
        m = self.model
        p = m.params(best.x)
        shortfall = -m.residual(best.x)
        where = int(np.argmax(shortfall))
        mu_high = mu_of_nu(float(p[self.filters.index("high")]))
        th, ph = _warp_one(normals[where], mu_high)
        more = _least_squares(m, np.concatenate([best.x, [th, ph]]), tol=SEARCH_TOL)
        if more is not None and "low" in self.filters:
            more = min((r for r in (more, self.scan(more)) if r is not None), key=lambda r: r.cost)
        return more if more is not None and more.cost < best.cost else best


def _stride(mask: np.ndarray, disk: Disk, sharpest: float) -> int:
    """Sample grid spacing (module docstring, "Samples")."""
    count = int(mask.sum())
    stride_density = max(1, int(math.sqrt(count / SAMPLES_TARGET)))
    stride_detail = max(1, int(math.sqrt(sharpest) * disk.r / SAMPLES_PER_STD))
    stride_cap = max(1, int(math.ceil(math.sqrt(count / SAMPLES_MAX))))
    return max(stride_cap, min(stride_density, stride_detail))


def seed_peaks(lum, disk: Disk, mask, seeds_high, seeds_low) -> list[tuple[bool, list[tuple[int, int]]]]:
    """The pixels whose normals seed the fit's lights, and whether each set is warped as a
    highlight: the peaks of the high-frequency image, then of the data itself (a weak, broad
    highlight may be gone from the high-frequency image), then the brightest of the
    low-frequency image, all smoothed over ``mask``.  They do not depend on the starting ν, so
    a caller may look for them while it measures that (:func:`fit_lobes`, ``peaks``).
    """
    support = _peak_support(mask)
    seeds = ((seeds_high, True, MAX_LIGHTS), (lum, True, MAX_LIGHTS), (seeds_low, False, 1))
    return [(high, _peaks(seed, disk, support, count)) for seed, high, count in seeds if seed is not None]


def _starting_lights(disk: Disk, peaks, nu_high_start: float) -> np.ndarray:
    """Light angles (θ, φ pairs) at the :func:`seed_peaks`, warped with µ of the starting ν (of
    0.6 for the low image's), each well apart from those before it."""
    mu_high, mu_low = mu_of_nu(nu_high_start), mu_of_nu(0.6)
    starts: list[tuple[float, float]] = []
    for high, pixels in peaks:
        for r, c in pixels:
            th, ph = _warp_one(_pixel_normal(disk, r, c), mu_high if high else mu_low)
            if all(math.hypot(th - a, (ph - b) * math.sin(th)) > 0.15 for a, b in starts):
                starts.append((th, ph))
    return np.array([a for pair in starts[: MAX_LIGHTS + 1] for a in pair])


def _lobe_fit(model: _Model, best, stride: int, fraction: float) -> LobeFit:
    """The :class:`LobeFit` of the search's best result."""
    filters, nfilt = model.filters, model.nfilt
    x = model.params(best.x)
    k = (x.size - nfilt) // 2
    log.debug("lobe fit: cost %.3g after %d evaluations (%s)", best.cost, best.nfev, best.message)
    coef = model.amplitudes(best.x)
    nus = {f: float(x[i]) for i, f in enumerate(filters)}
    amps: dict = {}
    pos = 0
    if model.ambient:
        amps["ambient"] = float(coef[0])
        pos = 1
    for f in filters:
        amps[f] = coef[pos : pos + k]
        pos += k
    log.debug(
        "lobe fit: ν=%s, %d lights, %d samples (stride %d), unexplained %.2e, %d evaluations",
        nus,
        k,
        model.data.size,
        stride,
        fraction,
        model.evaluations,
    )
    return LobeFit(
        nu=nus,
        lights=_dirs(x[nfilt:]),
        amplitudes=amps,
        residual=fraction,
        samples=int(model.data.size),
        converged=bool(best.success),
    )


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
    peaks=None,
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
    peaks : ``seed_peaks(lum, disk, trusted & disk_mask(disk), seeds_high, seeds_low)``, when the
        caller has them already; only with ``noise`` given (else the fit leaves its outliers
        out first, and looks for the peaks on what remains).

    Returns
    -------
    LobeFit, or None when there is nothing to fit (no trusted pixel or no light).
    """
    if peaks is not None and noise is None:
        raise ValueError("fit_lobes: peaks found beforehand need the noise level given too")
    mask = trusted & disk_mask(disk)
    if mask.sum() < 32:
        return None
    if noise is None:  # a caller that passes the noise level has left its outliers out already
        sigma = noise_sigma(lum, mask)
        mask = mask & ~outlier_mask(lum, mask, sigma)
    else:
        sigma = float(noise)
    sharpest = nu_high_start if "high" in filters else NU_LOW_HOLDS[-1]
    stride = _stride(mask, disk, sharpest)
    normals, data = trusted_samples(lum, disk, mask, stride=stride)
    if data.size < 32 or not np.any(data > 0):
        return None
    if peaks is None:
        peaks = seed_peaks(lum, disk, mask, seeds_high, seeds_low)
    angles0 = _starting_lights(disk, peaks, nu_high_start)
    if angles0.size == 0:
        return None
    theta, phi = _theta_phi(normals)
    weight_scale = max(sigma, 1e-3 * float(data.max()))
    nu_high = float(np.clip(nu_high_start, *NU_HIGH_BOUNDS))
    model = _Model(theta, phi, data, tuple(filters), weight_scale)
    # The search over basins runs on every other sample, the final refinement on all of them.
    thin = slice(None, None, 2) if data.size >= 2 * SEARCH_SAMPLES_MIN else slice(None)
    # contiguous, as the fit helper receives them
    samples = (np.ascontiguousarray(a[thin]) for a in (theta, phi, data))
    coarse = _Model(*samples, tuple(filters), weight_scale)
    search = _Search(coarse, sigma, nu_high)
    best = search.run(angles0)
    if (
        best is not None
        and "high" in filters
        and angles0.size // 2 <= MAX_LIGHTS
        and GREEDY_BAND[0] < search.unexplained(best) < GREEDY_BAND[1]
    ):
        best = search.one_more_light(best, normals[thin])
    if best is None:
        return None
    if coarse is not model:
        final = _least_squares(model, best.x)
        best = final if final is not None else best
    return _lobe_fit(model, best, stride, _Search(model, sigma, nu_high).unexplained(best))
