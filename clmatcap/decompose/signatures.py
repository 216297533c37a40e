"""Scale-space variance signatures of one MatCap component, and the pick of ε* on them (paper §3.3).

Variance signatures (§3.3, Eq. 5 and 6, Fig. 4)
    For a pixel (θ, φ) the luminance is sampled along θ at fixed φ, every
    ``STEP_PX / r`` radians (half a pixel at the disk centre), bilinearly from
    in-disk taps only; a line that crosses the pole goes on at φ + π, and it
    stops at the rim.  It is weighted by the truncated Gaussian W_ε of std ε/3
    on [-ε, ε] for each ε of a geometric ladder of ``WINDOW_COUNT`` sizes from
    ``WINDOW_MIN`` to π/2 (ratio ≈ 1.14: a constant step in log ε, the natural
    axis of a scale space, so small windows are resolved as finely, relatively,
    as large ones).  The variance of the windowed, energy-normalised signal is
    undone by Eq. 6, derived from the product of two Gaussians (variances s²
    and w² multiply into s²w²/(s² + w²)):

        Var[R] = Var[R_ε] Var[W] / (Var[W] - Var[R_ε]),   Var[W] = (ε/3)²

    (the extracted paper text has the denominator's sign swapped).  Var[W] is
    the Gaussian's own parameter, not the variance of the truncated window:
    the product formula is about the untruncated Gaussians, and the truncation
    at 3 std is negligible once the window holds the feature.

    Two signals (§3.3 "Material variance"): the value R, for point or line
    lights (blobs), and its θ-derivative R', for edge lights.  R' is used as a
    signed distribution normalised by its signed energy: an erf edge of
    variance s² has a Gaussian derivative of variance s², whichever way it
    faces (a falling edge has negative energy and the ratio is unchanged),
    whereas |R'| of a blob would give two lobes and about 2 s².  Windows where
    R' changes sign (balance |ΣWR'| / ΣW|R'| < 0.9) hold no single edge and
    give no derivative variance.

    The scalar signal is the luminance: α0 is one multiplicative colour per
    component (Eq. 2), so every channel, and any positive mix of them, has the
    same normalised statistics; luminance is the mix with the best
    signal-to-noise ratio for ordinary colours and the one α0 is read with.  A
    per-channel maximum would not be a linear mix and would bend Gaussians.

    Evaluation is per pixel in OpenCL (``kernels/signatures.cl``), one work item
    computing every window size of its pixel for both signals;
    :func:`signatures_reference` is the numpy twin.  The kernel's constants
    (``MIN_SAMPLES``, ``DERIV_BALANCE_MIN``, ``N_OUT``) are this module's, passed
    as build options (:func:`signature_program`); the kernel has none of its own.

Signature analysis (Fig. 4), per pixel
    Window sizes whose window std is below ``RESOLUTION_PX`` pixels are drawn
    but not analysed (below that the bilinear image has no θ-structure to
    measure), nor are those reaching past the rim by more than a third of
    their half-width (ε > ``RIM_REACH`` (π/2 - θ): the rim would cut the
    signal there and make it look narrower).  On the run of valid entries
    that follows, with the curvature taken on a [1, 2, 1]-smoothed copy in
    log ε, with a tolerance of ``CURVATURE_TOL`` times the local value: the
    second inflection is the first change from concave to convex (the end of
    the initial increase; the flattest entry between the two is taken); ε* is
    the next minimum after it if the curve goes down, else the second
    inflection itself.  Without a second inflection ε* is the widest window,
    π/2 unless the signature turned invalid before (then its widest valid
    window), provided the curve has settled there (log-log slope within
    ±``SETTLED_SLOPE``; case ``widest``, warning ``widest_window``).

    A concave-to-convex change is a wiggle of the initial increase, not the
    second inflection, where the curve still climbs steeply (log-log slope
    above ``SETTLED_SLOPE``) or, for the derivative, where the variance it
    reports exceeds ``CONDITION_MAX`` = 3 times the window's own variance
    (ε/3)² (then Var[R_ε] > 3/4 Var[W], and Eq. 6 multiplies any error of
    Var[R_ε] by more than 4).  An 8-bit file turns a gentle edge's R' into a
    train of spikes, one per code step; a window holding one or two of them
    has a lumpy initial increase whose false plateaus sit at 6 to 40 times
    (ε/3)², while the true plateaus of the Fig. 5 primitives (5 x 5 boxes,
    8-bit or float) lie below 0.4 times it.  The value is exempt: under a
    pedestal (a highlight on a diffuse base) its signature climbs through ν
    while the window is still narrower than the blob, and the inflection
    there is the paper's pick.

    Signatures with fewer than four valid entries are degenerate and
    discarded (Fig. 4d), as are picks whose window does not hold the kind of
    feature the signal assumes: the value needs both flanks of a peak in the
    window (balance of R' at most ``VALUE_BALANCE_MAX``).  µ = µ(ν)
    (:func:`clmatcap.conventions.mu_of_nu`).

Size: about 520 lines, one module because the kernel driver, its float64
reference and the ε* pick read the same window ladder and must stay in step.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from clmatcap.conventions import Disk, bilinear, disk_mask, pixel_uv
from clmatcap.opencl.device import get_kernel, get_program, get_queue, round_up, to_device

log = logging.getLogger(__name__)

WINDOW_COUNT = 32
WINDOW_MIN = 0.025
WINDOW_MAX = math.pi / 2
STEP_PX = 0.5
RESOLUTION_PX = 2.0
CURVATURE_TOL = 2e-3
SETTLED_SLOPE = 0.3
CONDITION_MAX = 3.0
VALUE_BALANCE_MAX = 0.5
RIM_REACH = 1.5

#: Passed to ``kernels/signatures.cl`` as build options (the kernel has no defaults):
#: the fewest samples a window needs, and the least balance of R' that holds one edge.
MIN_SAMPLES = 5
DERIV_BALANCE_MIN = 0.9

SIGNALS = ("value", "derivative")
_LOCAL = 8
#: Rows per pixel of the kernel's output (Var[R], Var[R'], both windowed, balance, variation, centroids).
N_OUT = 8


def window_ladder(
    count: int = WINDOW_COUNT, *, smallest: float = WINDOW_MIN, largest: float = WINDOW_MAX
) -> np.ndarray:
    """The window half-widths ε (radians): a geometric ladder ending at π/2.

    Parameters
    ----------
    count : int
        Number of window sizes.
    smallest, largest : float
        First and last ε, in radians.

    Returns
    -------
    numpy.ndarray
        ``count`` increasing float64 values.
    """
    if count < 2 or not 0.0 < smallest < largest <= math.pi / 2:
        raise ValueError(f"bad window ladder: count={count}, smallest={smallest}, largest={largest}")
    return np.geomspace(smallest, largest, count)


def _by_signal(signal: str, value, derivative):
    """``value`` or ``derivative``, as ``signal`` ("value" or "derivative") names."""
    if signal == "value":
        return value
    if signal == "derivative":
        return derivative
    raise ValueError(f"unknown signal {signal!r}; expected one of {SIGNALS}")


@dataclass
class Signatures:
    """Variance signatures of a list of pixels, for both signals.

    Each array is (P, K) for P pixels and K window sizes; NaN marks an invalid
    entry.  ``value`` and ``derivative`` are Var[R] after Eq. 6,
    ``value_windowed`` and ``derivative_windowed`` are Var[R_ε] before it,
    ``balance`` is |Σ W R'| / Σ W |R'| in the window, ``variation`` the
    weighted total variation h Σ W |R'| (in units of R: twice the height of a
    peak the window holds, once the rise of an edge), and ``value_centre``
    and ``derivative_centre`` the centroids (radians along θ from the pixel)
    of W R and of the dominant-sign part of W R' (NaN where the variance is).
    """

    pixels: np.ndarray
    epsilons: np.ndarray
    value: np.ndarray
    derivative: np.ndarray
    value_windowed: np.ndarray
    derivative_windowed: np.ndarray
    balance: np.ndarray
    variation: np.ndarray | None = None
    value_centre: np.ndarray | None = None
    derivative_centre: np.ndarray | None = None

    def centres(self, signal: str) -> np.ndarray:
        """The centroid offsets (P, K) of ``signal`` ("value" or "derivative")."""
        return _by_signal(signal, self.value_centre, self.derivative_centre)

    def subset(self, keep: np.ndarray) -> Signatures:
        """The signatures of the pixels selected by ``keep`` (a mask or index array)."""

        def cut(a):
            return None if a is None else a[keep]

        return Signatures(
            self.pixels[keep],
            self.epsilons,
            self.value[keep],
            self.derivative[keep],
            self.value_windowed[keep],
            self.derivative_windowed[keep],
            self.balance[keep],
            cut(self.variation),
            cut(self.value_centre),
            cut(self.derivative_centre),
        )

    def curves(self, signal: str) -> np.ndarray:
        """The corrected variance curves (P, K) of ``signal`` ("value" or "derivative")."""
        return _by_signal(signal, self.value, self.derivative)


def _check_pixels(pixels, disk: Disk) -> np.ndarray:
    pix = np.asarray(pixels)
    if pix.ndim != 2 or pix.shape[1] != 2:
        raise ValueError(f"pixels must be an (N, 2) array of (column, row), got shape {pix.shape}")
    pix = pix.astype(np.int64)
    if pix.size and (
        pix[:, 0].min() < 0
        or pix[:, 0].max() >= disk.width
        or pix[:, 1].min() < 0
        or pix[:, 1].max() >= disk.height
    ):
        raise ValueError(f"pixels outside the {disk.width}x{disk.height} image")
    return pix.astype(np.int32)


def check_luminance(lum: np.ndarray, disk: Disk) -> np.ndarray:
    """``lum`` as an array, after checking that it is the (H, W) luminance of the disk's image."""
    lum = np.asarray(lum)
    if lum.shape != (disk.height, disk.width):
        raise ValueError(
            f"luminance of shape {lum.shape} does not match the disk's image {disk.height}x{disk.width}"
        )
    return lum


def _sampling(disk: Disk, epsilons: np.ndarray) -> tuple[float, int]:
    h = STEP_PX / disk.r
    n_half = int(math.ceil(float(epsilons.max()) / h + 0.5))
    return h, n_half


def _defines() -> dict:
    """The kernel's constants, from this module."""
    return {
        "MIN_SAMPLES": int(MIN_SAMPLES),
        "N_OUT": int(N_OUT),
        "DERIV_BALANCE": f"{float(DERIV_BALANCE_MIN)!r}f",
    }


def signature_program(ctx: cl.Context) -> cl.Program:
    """``kernels/signatures.cl`` built with its constants from this module (the kernel has no defaults)."""
    return get_program(ctx, "signatures", **_defines())


def compute_signatures(
    ctx: cl.Context, lum: np.ndarray, disk: Disk, pixels, *, epsilons: np.ndarray | None = None
) -> Signatures:
    """Evaluate the variance signatures of some pixels on the OpenCL device.

    Parameters
    ----------
    ctx : pyopencl.Context
        Context to run in.
    lum : numpy.ndarray
        (H, W) luminance of the component, linear.
    disk : Disk
        The sphere's disk; only in-disk taps are read.
    pixels : array_like
        (P, 2) integer (column, row) pixels; pixels outside the disk give NaN.
    epsilons : numpy.ndarray, optional
        Window half-widths in radians (default :func:`window_ladder`).

    Returns
    -------
    Signatures
    """
    lum = check_luminance(lum, disk)
    pix = _check_pixels(pixels, disk)
    eps = window_ladder() if epsilons is None else np.asarray(epsilons, dtype=np.float64)
    n_pix, n_eps = pix.shape[0], eps.size
    if n_pix == 0:
        return Signatures(pix, eps, *(np.zeros((0, n_eps), np.float32) for _ in range(N_OUT)))
    h, n_half = _sampling(disk, eps)
    queue = get_queue(ctx)
    line = 2 * n_half + 3
    mf = cl.mem_flags
    lum_buf = to_device(queue, lum)
    pix_buf = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(pix))
    eps_buf = to_device(queue, eps)
    scratch = cl.Buffer(ctx, mf.READ_WRITE, size=4 * n_pix * 2 * line)
    out = np.empty((n_pix, N_OUT, n_eps), np.float32)
    out_buf = cl.Buffer(ctx, mf.WRITE_ONLY, size=out.nbytes)
    kernel = get_kernel(ctx, "signatures", "signatures", **_defines())  # this thread's, made once
    kernel.set_args(
        lum_buf,
        np.int32(disk.width),
        np.int32(disk.height),
        np.float32(disk.cx),
        np.float32(disk.cy),
        np.float32(disk.r),
        pix_buf,
        np.int32(n_pix),
        eps_buf,
        np.int32(n_eps),
        np.float32(h),
        np.float32(math.cos(h)),
        np.float32(math.sin(h)),
        np.int32(n_half),
        scratch,
        out_buf,
    )
    cl.enqueue_nd_range_kernel(queue, kernel, (round_up(n_pix, _LOCAL),), (_LOCAL,))
    cl.enqueue_copy(queue, out, out_buf)
    queue.finish()
    return Signatures(pix, eps, *(out[:, q] for q in range(N_OUT)))


def _corrected(var_win: np.ndarray, var_w: np.ndarray) -> np.ndarray:
    # Eq. 6 (product of Gaussians): Var[R] = Var[R_eps] Var[W] / (Var[W] - Var[R_eps])
    ok = (var_win > 0.0) & (var_win < var_w)
    return np.where(ok, var_win * var_w / np.where(ok, var_w - var_win, 1.0), np.nan)


def signatures_reference(
    lum: np.ndarray, disk: Disk, pixels, *, epsilons: np.ndarray | None = None
) -> Signatures:
    """The numpy (float64) twin of :func:`compute_signatures`: same sampling, same rules."""
    lum = np.asarray(check_luminance(lum, disk), dtype=np.float64)
    pix = _check_pixels(pixels, disk)
    inside = disk_mask(disk)
    eps = window_ladder() if epsilons is None else np.asarray(epsilons, dtype=np.float64)
    h, n_half = _sampling(disk, eps)
    n_pix, n_eps = pix.shape[0], eps.size
    out = np.full((n_pix, N_OUT, n_eps), np.nan)
    offsets = np.arange(-n_half - 1, n_half + 2)
    centre = n_half + 1
    for p, (i, j) in enumerate(pix):
        u, v = pixel_uv(i, j, disk)
        rho2 = u * u + v * v
        if not rho2 < 1.0:
            continue
        rho = math.sqrt(rho2)
        cp, sp = (u / rho, v / rho) if rho > 0 else (1.0, 0.0)
        theta = math.atan2(rho, math.sqrt(1.0 - rho2)) + offsets * h
        s, c = np.sin(theta), np.cos(theta)
        f, ok = bilinear(lum, disk.cx + s * cp * disk.r, disk.cy - s * sp * disk.r, usable=inside)
        ok &= c > 0.0
        # the run of valid samples around the pixel; the rest is dropped
        bad_hi = np.nonzero(~ok[centre:])[0]
        bad_lo = np.nonzero(~ok[centre::-1])[0]
        n_hi = (bad_hi[0] if bad_hi.size else n_half + 2) - 1
        n_lo = -((bad_lo[0] if bad_lo.size else n_half + 2) - 1)
        run = (offsets >= n_lo) & (offsets <= n_hi)
        val = np.where(run, f, 0.0)
        der = np.zeros_like(val)
        inner = (offsets > n_lo) & (offsets < n_hi)
        der[1:-1] = np.where(inner[1:-1], (val[2:] - val[:-2]) / (2.0 * h), 0.0)
        for k, e_k in enumerate(eps):
            e = e_k / h + 0.5
            nk = min(int(e), n_half)
            m = np.arange(0, nk + 1, dtype=np.float64)
            w = np.exp(-4.5 * h * h / (e_k * e_k) * m * m) * np.minimum(e - m, 1.0)
            w[0] = min(e, 1.0)
            mi = m.astype(np.int64)
            vp, vm = val[centre + mi], val[centre - mi]
            dp, dm = der[centre + mi], der[centre - mi]
            vm = np.where(mi == 0, 0.0, vm)
            dm = np.where(mi == 0, 0.0, dm)
            s0, s1, s2 = np.sum(w * (vp + vm)), np.sum(w * m * (vp - vm)), np.sum(w * m * m * (vp + vm))
            pos = [np.maximum(dp, 0.0), np.maximum(dm, 0.0)]
            neg = [np.maximum(-dp, 0.0), np.maximum(-dm, 0.0)]
            mom = [
                (np.sum(w * (a + b)), np.sum(w * m * (a - b)), np.sum(w * m * m * (a + b)))
                for a, b in (pos, neg)
            ]
            tot = mom[0][0] + mom[1][0]
            var_w = (e_k / 3.0) ** 2
            count = min(nk, n_hi) - max(-nk, n_lo) + 1
            dcount = min(nk, n_hi - 1) - max(-nk, n_lo + 1) + 1
            balance = abs(mom[0][0] - mom[1][0]) / tot if tot > 0 else 0.0
            if count >= MIN_SAMPLES and s0 > 0:
                vwin = (s2 / s0 - (s1 / s0) ** 2) * h * h
                out[p, 2, k] = vwin
                out[p, 0, k] = _corrected(np.array(vwin), np.array(var_w))
                if np.isfinite(out[p, 0, k]):
                    out[p, 6, k] = s1 / s0 * h
            if dcount >= MIN_SAMPLES and tot > 0 and balance >= DERIV_BALANCE_MIN:
                m0, m1, m2 = mom[0] if mom[0][0] >= mom[1][0] else mom[1]
                dwin = (m2 / m0 - (m1 / m0) ** 2) * h * h
                out[p, 3, k] = dwin
                out[p, 1, k] = _corrected(np.array(dwin), np.array(var_w))
                if np.isfinite(out[p, 1, k]):
                    out[p, 7, k] = m1 / m0 * h
            out[p, 4, k] = balance
            out[p, 5, k] = tot * h
    return Signatures(pix, eps, *(out[:, q] for q in range(N_OUT)))


@dataclass(frozen=True)
class SignaturePick:
    """The window size ε* picked on one signature (Fig. 4) and its variance."""

    index: int
    epsilon: float
    variance: float
    case: str  # "minimum" | "inflection" | "widest"


def analysis_floor(disk: Disk) -> float:
    """Smallest ε analysed: the window std ε/3 spans ``RESOLUTION_PX`` pixels at the centre."""
    return 3.0 * RESOLUTION_PX / disk.r


def analysis_ceiling(disk: Disk, pixel) -> float:
    """Largest ε analysed at a pixel: the window may cross the rim by a third of its half-width.

    Along θ the rim is π/2 - θ away; a window reaching further past it loses
    the part of the signal that lies there, and the truncated signal looks
    narrower than it is.
    """
    u, v = pixel_uv(int(pixel[0]), int(pixel[1]), disk)
    rho = min(1.0, math.sqrt(u * u + v * v))
    return min(WINDOW_MAX, RIM_REACH * (math.pi / 2 - math.asin(rho)))


_CASES = ("minimum", "inflection", "widest")


def analyse_signatures(
    variances: np.ndarray,
    balances: np.ndarray,
    epsilons: np.ndarray,
    *,
    floor: float,
    signal: str,
    ceilings: np.ndarray,
    condition: float | None = None,
) -> list[SignaturePick | None]:
    """:func:`analyse_signature` of every row of ``variances`` (P, K) with its ``balances`` row and
    ceiling (P,): the same picks, in compiled loops (:mod:`clmatcap.loops`); the logarithms
    are numpy's, taken once for all rows."""
    from clmatcap.loops import signature_picks, signature_spans  # numba: imported where first needed

    if signal not in SIGNALS:
        raise ValueError(f"unknown signal {signal!r}; expected one of {SIGNALS}")
    variances = np.ascontiguousarray(variances, dtype=np.float64)
    balances = np.ascontiguousarray(balances)
    epsilons = np.asarray(epsilons, dtype=np.float64)
    ceilings = np.asarray(ceilings, dtype=np.float64)
    if variances.shape[0] == 0:
        return []
    k0 = int(np.searchsorted(epsilons, floor))
    k_top = np.searchsorted(epsilons, ceilings * (1.0 + 1e-9), side="right").astype(np.int64)
    vs, n_span = np.empty_like(variances), np.empty(variances.shape[0], np.int64)
    signature_spans(variances, k0, k_top, vs, n_span)
    value = signal == "value"
    out = np.empty((variances.shape[0], 2), np.int64)
    limits = np.array(
        [
            np.nan if condition is None else float(condition),
            SETTLED_SLOPE,
            CURVATURE_TOL,
            VALUE_BALANCE_MAX if value else DERIV_BALANCE_MIN,
        ]
    )
    signature_picks(
        variances, vs, np.log(vs), balances, epsilons, np.log(epsilons), k0, n_span, value, limits, out
    )
    picks: list[SignaturePick | None] = []
    for p, (index, case) in enumerate(out.tolist()):
        if case == -2:  # a ladder uneven in ln ε: the numpy form's non-uniform gradient
            picks.append(
                analyse_signature(
                    variances[p],
                    balances[p],
                    epsilons,
                    floor=floor,
                    signal=signal,
                    ceiling=float(ceilings[p]),
                    condition=condition,
                )
            )
        elif case < 0:
            picks.append(None)
        else:
            picks.append(
                SignaturePick(index, float(epsilons[index]), float(variances[p, index]), _CASES[case])
            )
    return picks


def _gradient(v: np.ndarray) -> np.ndarray:
    """np.gradient of a short curve on a unit grid (central inside, one-sided at ends), minus its overhead."""
    g = np.empty_like(v)
    g[1:-1] = 0.5 * (v[2:] - v[:-2])
    g[0] = v[1] - v[0]
    g[-1] = v[-1] - v[-2]
    return g


def analyse_signature(
    variance: np.ndarray,
    balance: np.ndarray,
    epsilons: np.ndarray,
    *,
    floor: float,
    signal: str,
    ceiling: float = WINDOW_MAX,
    condition: float | None = None,
) -> SignaturePick | None:
    """Pick ε* on one signature as in Fig. 4; ``None`` for a degenerate signature.

    Parameters
    ----------
    variance : numpy.ndarray
        (K,) corrected variances, NaN where invalid.
    balance : numpy.ndarray
        (K,) balance of R' in each window (see :class:`Signatures`).
    epsilons : numpy.ndarray
        (K,) increasing window sizes of a geometric ladder.
    floor, ceiling : float
        Entries with ε outside [floor, ceiling] are not analysed
        (:func:`analysis_floor`, :func:`analysis_ceiling`).
    signal : str
        "value" or "derivative": which feature test the pick must pass.
    condition : float, optional
        If given, a second inflection whose variance exceeds ``condition``
        times the window's own variance (ε/3)² is a wiggle of the initial
        increase, not the end of it (Eq. 6 is ill-conditioned there; the
        estimator passes ``CONDITION_MAX``).  ``None`` analyses the curve's
        shape alone.

    Returns
    -------
    SignaturePick or None
    """
    if signal not in SIGNALS:
        raise ValueError(f"unknown signal {signal!r}; expected one of {SIGNALS}")
    variance = np.asarray(variance, dtype=np.float64)
    k0 = int(np.searchsorted(epsilons, floor))
    k_top = int(np.searchsorted(epsilons, ceiling * (1.0 + 1e-9), side="right"))
    k1 = k0
    while k1 < k_top and np.isfinite(variance[k1]) and variance[k1] > 0:
        k1 += 1
    n = k1 - k0
    if n < 4:
        return None
    v = variance[k0:k1]
    vs = v.copy()
    vs[1:-1] = 0.25 * v[:-2] + 0.5 * v[1:-1] + 0.25 * v[2:]
    d1 = _gradient(vs)
    d2 = np.zeros(n)
    d2[1:-1] = vs[2:] - 2.0 * vs[1:-1] + vs[:-2]
    tol = CURVATURE_TOL * np.abs(vs)
    log_eps = np.log(epsilons[k0:k1])
    step = np.diff(log_eps)
    if np.ptp(step) < 1e-9:  # the default ladder is even in ln ε
        slope = _gradient(np.log(vs)) / step[0]  # d ln V / d ln ε
    else:
        slope = np.gradient(np.log(vs), log_eps)
    var_w = (epsilons[k0:k1] / 3.0) ** 2
    last_concave = None
    k2 = None
    for k in range(1, n - 1):
        if d2[k] < -tol[k]:
            last_concave = k
        elif d2[k] > tol[k] and last_concave is not None:
            span = np.arange(last_concave, k + 1)
            flat = int(span[np.argmin(np.abs(d1[span]))])
            last_concave = None
            # else a wiggle of the initial increase: still climbing, or a window
            # narrower than the variance it reports (Eq. 6 ill-conditioned)
            if slope[flat] <= SETTLED_SLOPE and (condition is None or vs[flat] <= condition * var_w[flat]):
                k2 = flat
                break
    if k2 is not None:
        k = k2
        while k + 1 < n and vs[k + 1] <= vs[k]:
            k += 1
        case = "minimum" if k > k2 else "inflection"
    else:
        # Fig. 4c: no second inflection, the widest (valid) window, if the
        # curve has settled there
        k = n - 1
        if abs(slope[k]) > SETTLED_SLOPE:
            return None
        case = "widest"
    index = k0 + k
    b = float(balance[index])
    if signal == "value" and not b <= VALUE_BALANCE_MAX:
        return None  # the window does not hold both flanks of a peak
    if signal == "derivative" and not b >= DERIV_BALANCE_MIN:
        return None
    return SignaturePick(index, float(epsilons[index]), float(v[k]), case)
