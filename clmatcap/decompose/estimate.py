"""Filter parameters of one MatCap component: base colour α0, variance ν, slope µ (paper §3).

Base colour (§3.2)
    α0 is the linear RGB colour at the in-disk pixel of maximum luminance
    (grey-world white balance: the brightest light is taken to be white).  A
    component that is black everywhere gets α0 = (0, 0, 0) and the warning
    ``zero_component``.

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
    :func:`signatures_reference` is the numpy twin.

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

Reading ν in a box (replaces "the minimum over the ROI pixels" of §3.3)
    Every pixel of a box gets its pick, but not every pick measures the
    feature.  Three kinds go wrong, and the bare minimum over pixels finds
    them: pixels on the far flank of a feature, whose window holds the
    feature off-centre and truncated; pixels away from it, whose windows hold
    only a code step or two of an 8-bit file (one step's R' is a spike about
    a pixel wide, a variance of a pixel² or less); and, in a wide box, pixels
    whose slice crosses where the feature fades out across θ, which really
    are sharper there.  So a pick is *reliable* when

    * it is centred: the window's centroid c of the signal (W R, or the
      dominant-sign part of W R') places the feature's centre
      d = c (ν + (ε*/3)²) / (ε*/3)² away (a Gaussian d away times the
      window is centred at d (ε/3)² / (ν + (ε/3)²)), and
      |d| ≤ ``CENTRE_REACH`` √ν (= 1 √ν); if no pick of the box is centred,
      this test is skipped;
    * it is strong: the signal's variation in the window, h Σ W |R'| (twice
      a peak's height, once an edge's rise; the kernel's ``variation``), is
      at least ``STRENGTH_MIN`` = 1/2 of the largest among the box's centred
      picks.  A pixel whose window holds one 8-bit step fails this by a
      factor of a hundred or more; no quantisation step size needs to be
      known or detected, and the test works the same for any noise.

    A user box gives the (lower) median of its reliable picks' variances, an
    actual pick (whose pixel is ``best_pixel``, and whose ε* is reported):
    inside one feature every reliable pixel measures the same ν up to noise,
    and the median of many is what noise cannot pull, whereas the minimum of
    many noisy readings drifts down with the box's size.  An automatic box
    (5 x 5 pixels on a detected candidate) gives the minimum of its reliable
    picks, as in the paper: all its pixels lie within 2 px of the
    candidate, the candidate width check (``AUTO_SCALE_RATIO``) guards it,
    and the minimum is what tells the sharpest slice through a highlight.
    ν is then the minimum over boxes (§3.3: the user marks the sharpest
    features, and the sharpest box wins).

    ``signal="auto"`` evaluates both signals at every pixel and decides per
    box, not per pixel.  A signal without reliable picks in the box is not
    used.  With both, the box is an edge when its reliable derivative picks
    see single edges: at ``EDGE_REACH`` = 3 times each pick's ε* (capped at
    π/2) the median balance of R' is still at least ``DERIV_BALANCE_MIN``;
    else it holds a peak and is measured on R.  On a blob's flank R' is one
    lobe of the blob's derivative, narrower than the blob (about 0.4 s² for
    a Gaussian) with a clean plateau, but three windows out the opposite lobe
    is in (median balance 0.2 to 0.82 on the Fig. 5 blobs, boxes of 5 to
    64 pixels, 8-bit or float), while an edge's R' keeps one sign (1.0).
    Deciding per pixel let such a flank pixel, where the value gives no pick,
    answer for a blob's box with a variance half the blob's.

    Measured on the Fig. 5 primitives (nine, at 128, 256 and 512 px) read
    from 8-bit sRGB copies: with 5 x 5 boxes the old rule erred by up to
    77 % on edges (median 0.1 to 0.9 %), with 20 x 20 or 21 x 21 boxes by up
    to 98 %, with 64 x 64 by up to 100 % (median 94 % at 128 px); the rule
    above gives at most 1.5 %, 1.8 % and 2.5 % (medians at most 1 %), the
    same with the signal given or ``auto``, and boxes shifted by a third of
    their width off the feature at most 3.6 %.  Float images with tight
    boxes are as before (at most 2.1 %).  Two ideas were measured and not
    kept.  Light pre-smoothing along θ (σ of 1 or 2 pixels, its variance
    subtracted exactly) under the old rule fixed 128 and 256 px at σ = 2 but
    not 512 px, where a wide edge's code steps lie further apart than that
    (still 90 % off): the step spacing grows with resolution and edge width,
    and a smoothing that wide costs the small features their resolution.  An
    absolute quantisation test (the window's variation at least K times the
    8-bit sRGB step d(linear)/d(code) / 255 at the pixel's level) instead of
    the relative strength test left 30 % errors in 64 x 64 boxes at 128 px
    for every K from 2 to 16, since it cannot tell the fading ends of a
    feature, and it needs the code lattice to be known.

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

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pyopencl as cl

from clmatcap.conventions import Disk, disk_mask, luminance, mu_of_nu
from clmatcap.opencl.device import get_program, get_queue, round_up, to_device

log = logging.getLogger(__name__)

WINDOW_COUNT = 32
WINDOW_MIN = 0.025
WINDOW_MAX = math.pi / 2
STEP_PX = 0.5
RESOLUTION_PX = 2.0
CURVATURE_TOL = 2e-3
SETTLED_SLOPE = 0.3
CONDITION_MAX = 3.0
CENTRE_REACH = 1.0
STRENGTH_MIN = 0.5
EDGE_REACH = 3.0
AUTO_REDUCE = "min"
VALUE_BALANCE_MAX = 0.5
DERIV_BALANCE_MIN = 0.9  # kernels/signatures.cl DERIV_BALANCE
MIN_SAMPLES = 5  # kernels/signatures.cl MIN_SAMPLES
NU_FALLBACK = (WINDOW_MAX / 3.0) ** 2

SATURATION_LEVEL = 0.977  # linear value of sRGB 0.99
CONTRAST = 0.1
NOISE_FACTOR = 8.0
PROMINENCE_REACH = 0.35
RIM_RHO = 0.9
RIM_REACH = 1.5
AUTO_ROI_MAX = 6
AUTO_ROI_HALF = 2
AUTO_SCALE_RATIO = 8.0

SIGNALS = ("value", "derivative")
_LOCAL = 8
_N_OUT = 8  # kernels/signatures.cl N_OUT: rows per pixel of the kernel's output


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
        if signal == "value":
            return self.value_centre
        if signal == "derivative":
            return self.derivative_centre
        raise ValueError(f"unknown signal {signal!r}; expected one of {SIGNALS}")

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
        if signal == "value":
            return self.value
        if signal == "derivative":
            return self.derivative
        raise ValueError(f"unknown signal {signal!r}; expected one of {SIGNALS}")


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


def _check_lum(lum: np.ndarray, disk: Disk) -> np.ndarray:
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
    lum = _check_lum(lum, disk)
    pix = _check_pixels(pixels, disk)
    eps = window_ladder() if epsilons is None else np.asarray(epsilons, dtype=np.float64)
    n_pix, n_eps = pix.shape[0], eps.size
    if n_pix == 0:
        return Signatures(pix, eps, *(np.zeros((0, n_eps), np.float32) for _ in range(_N_OUT)))
    h, n_half = _sampling(disk, eps)
    queue = get_queue(ctx)
    program = get_program(ctx, "signatures")
    line = 2 * n_half + 3
    mf = cl.mem_flags
    lum_buf = to_device(queue, lum)
    pix_buf = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(pix))
    eps_buf = to_device(queue, eps)
    scratch = cl.Buffer(ctx, mf.READ_WRITE, size=4 * n_pix * 2 * line)
    out = np.empty((n_pix, _N_OUT, n_eps), np.float32)
    out_buf = cl.Buffer(ctx, mf.WRITE_ONLY, size=out.nbytes)
    kernel = cl.Kernel(program, "signatures")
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
    return Signatures(pix, eps, *(out[:, q] for q in range(_N_OUT)))


def bilinear_in_disk(
    lum: np.ndarray, disk: Disk, x: np.ndarray, y: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear lookup at continuous pixel coordinates using only in-disk taps.

    Pixel (i, j) has its centre at (i + .5, j + .5).  The weights of the
    usable taps are renormalised; where none is usable the result is invalid.

    Returns
    -------
    values, valid : numpy.ndarray
        float64 values (0 where invalid) and the validity mask.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    fx, fy = x - 0.5, y - 0.5
    x0, y0 = np.floor(fx), np.floor(fy)
    ax, ay = fx - x0, fy - y0
    i0, j0 = x0.astype(np.int64), y0.astype(np.int64)
    num = np.zeros(x.shape)
    den = np.zeros(x.shape)
    for di, dj, w in (
        (0, 0, (1 - ax) * (1 - ay)),
        (1, 0, ax * (1 - ay)),
        (0, 1, (1 - ax) * ay),
        (1, 1, ax * ay),
    ):
        i, j = i0 + di, j0 + dj
        ok = (i >= 0) & (i < disk.width) & (j >= 0) & (j < disk.height)
        u = (i + 0.5 - disk.cx) / disk.r
        v = (disk.cy - j - 0.5) / disk.r
        ok &= u * u + v * v < 1.0
        ic, jc = np.clip(i, 0, disk.width - 1), np.clip(j, 0, disk.height - 1)
        num += np.where(ok, w * lum[jc, ic], 0.0)
        den += np.where(ok, w, 0.0)
    valid = den > 0.0
    return np.where(valid, num / np.where(valid, den, 1.0), 0.0), valid


def _corrected(var_win: np.ndarray, var_w: np.ndarray) -> np.ndarray:
    # Eq. 6 (product of Gaussians): Var[R] = Var[R_eps] Var[W] / (Var[W] - Var[R_eps])
    ok = (var_win > 0.0) & (var_win < var_w)
    return np.where(ok, var_win * var_w / np.where(ok, var_w - var_win, 1.0), np.nan)


def signatures_reference(
    lum: np.ndarray, disk: Disk, pixels, *, epsilons: np.ndarray | None = None
) -> Signatures:
    """The numpy (float64) twin of :func:`compute_signatures`: same sampling, same rules."""
    lum = np.asarray(_check_lum(lum, disk), dtype=np.float64)
    pix = _check_pixels(pixels, disk)
    eps = window_ladder() if epsilons is None else np.asarray(epsilons, dtype=np.float64)
    h, n_half = _sampling(disk, eps)
    n_pix, n_eps = pix.shape[0], eps.size
    out = np.full((n_pix, _N_OUT, n_eps), np.nan)
    offsets = np.arange(-n_half - 1, n_half + 2)
    centre = n_half + 1
    for p, (i, j) in enumerate(pix):
        u = (i + 0.5 - disk.cx) / disk.r
        v = (disk.cy - j - 0.5) / disk.r
        rho2 = u * u + v * v
        if not rho2 < 1.0:
            continue
        rho = math.sqrt(rho2)
        cp, sp = (u / rho, v / rho) if rho > 0 else (1.0, 0.0)
        theta = math.atan2(rho, math.sqrt(1.0 - rho2)) + offsets * h
        s, c = np.sin(theta), np.cos(theta)
        f, ok = bilinear_in_disk(lum, disk, disk.cx + s * cp * disk.r, disk.cy - s * sp * disk.r)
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
    return Signatures(pix, eps, *(out[:, q] for q in range(_N_OUT)))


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
    i, j = int(pixel[0]), int(pixel[1])
    u = (i + 0.5 - disk.cx) / disk.r
    v = (disk.cy - j - 0.5) / disk.r
    rho = min(1.0, math.sqrt(u * u + v * v))
    return min(WINDOW_MAX, RIM_REACH * (math.pi / 2 - math.asin(rho)))


def _gradient(v: np.ndarray) -> np.ndarray:
    """np.gradient of a short curve on a unit grid (central inside, one-sided at the ends), without its overhead."""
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


def base_color(image: np.ndarray, disk: Disk) -> tuple[tuple[float, float, float], tuple[int, int] | None]:
    """α0 (§3.2): the linear RGB colour at the in-disk pixel of maximum luminance.

    Returns
    -------
    color : tuple of 3 floats
        (0, 0, 0) when the component is black everywhere.
    pixel : tuple (column, row) or None
        Where it was read; ``None`` for a black component.
    """
    mask = disk_mask(disk)
    lum = np.where(mask, luminance(image), -np.inf)
    flat = int(np.argmax(lum))
    j, i = divmod(flat, disk.width)
    if not lum[j, i] > 0.0:
        return (0.0, 0.0, 0.0), None
    c = image[j, i]
    return (float(c[0]), float(c[1]), float(c[2])), (i, j)


def saturation_mask(image: np.ndarray, disk: Disk) -> np.ndarray:
    """Pixels of an LDR component that look clamped: a channel ≥ ``SATURATION_LEVEL``.

    A component whose in-disk maximum exceeds 1 is HDR and has none.
    """
    mask = disk_mask(disk)
    peak = image.max(axis=-1)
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
    prof, ok = bilinear_in_disk(lum, disk, x, y)
    ok &= (np.cos(t) > 0.0)[None, :]
    return t, step, x, y, prof, ok


def _smooth_masked(prof: np.ndarray, ok: np.ndarray, sigma: float) -> np.ndarray:
    from scipy.ndimage import gaussian_filter1d

    w = ok.astype(np.float64)
    num = gaussian_filter1d(prof * w, sigma, axis=1, mode="constant")
    den = gaussian_filter1d(w, sigma, axis=1, mode="constant")
    return np.where(ok & (den > 1e-6), num / np.where(den > 1e-6, den, 1.0), np.nan)


def _one_sided(filt, a: np.ndarray, reach: int, *, left: bool) -> np.ndarray:
    """``filt`` (a scipy 1D rank filter) over [n - reach, n] (left) or [n, n + reach] along axis 1."""
    size = reach + 1
    origin = reach - size // 2 if left else -(size // 2)
    return filt(a, size, axis=1, origin=origin, mode="nearest")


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

    lum = np.asarray(_check_lum(lum, disk), dtype=np.float64)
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
    left_min = _one_sided(minimum_filter1d, big, reach, left=True)
    right_min = _one_sided(minimum_filter1d, big, reach, left=False)
    left_max = _one_sided(maximum_filter1d, low, reach, left=True)
    right_max = _one_sided(maximum_filter1d, low, reach, left=False)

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
        d_lo = np.minimum(
            _one_sided(minimum_filter1d, d_min, reach, left=True),
            _one_sided(minimum_filter1d, d_min, reach, left=False),
        )
        d_hi = np.maximum(
            _one_sided(maximum_filter1d, d_max, reach, left=True),
            _one_sided(maximum_filter1d, d_max, reach, left=False),
        )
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


def _box_around(x: int, y: int, half: int, disk: Disk) -> list[int]:
    return [max(0, x - half), max(0, y - half), min(disk.width, x + half + 1), min(disk.height, y + half + 1)]


def _check_rois(rois, disk: Disk) -> list[list[int]]:
    boxes = []
    for roi in rois:
        try:
            box = [int(v) for v in roi]
        except (TypeError, ValueError) as exc:
            raise ValueError(f"ROI {roi!r}: expected four integers X0,Y0,X1,Y1") from exc
        if len(box) != 4 or any(float(a) != float(b) for a, b in zip(box, roi)):
            raise ValueError(f"ROI {roi!r}: expected four integers X0,Y0,X1,Y1")
        x0, y0, x1, y1 = box
        if not (0 <= x0 < x1 <= disk.width and 0 <= y0 < y1 <= disk.height):
            raise ValueError(
                f"ROI {box}: not a non-empty box inside the {disk.width}x{disk.height} "
                "image (X0,Y0,X1,Y1 with the end exclusive)"
            )
        if not _box_pixels(box, disk).size:
            raise ValueError(f"ROI {box}: no pixel of the box lies inside the disk")
        boxes.append(box)
    if not boxes:
        raise ValueError("empty ROI list; pass None for automatic ROIs")
    return boxes


def _box_pixels(box: Sequence[int], disk: Disk, *, rho_max: float = 1.0) -> np.ndarray:
    x0, y0, x1, y1 = box
    jj, ii = np.mgrid[y0:y1, x0:x1]
    u = (ii + 0.5 - disk.cx) / disk.r
    v = (disk.cy - jj - 0.5) / disk.r
    inside = u * u + v * v < min(1.0, rho_max * rho_max) if rho_max < 1.0 else u * u + v * v < 1.0
    return np.stack([ii[inside], jj[inside]], axis=-1).astype(np.int32)


@dataclass
class ComponentEstimate:
    """Filter parameters of one component, with what the signature plot needs.

    ``signatures`` holds the curves of every ROI pixel (both signals),
    ``picks`` the ε* picked on each (per signal, ``None`` when degenerate),
    ``pixel_roi`` the index of each pixel's box in ``rois``,
    ``best_pixel`` the index of the pixel that gave ν, and ``box_picks``
    what each box gave (``None`` for a box without a pick).
    """

    base_color: tuple[float, float, float]
    nu: float
    mu: float
    epsilon: float
    signal: str
    rois: list[list[int]]
    auto_roi: bool
    warnings: list[str] = field(default_factory=list)
    signatures: Signatures | None = None
    picks: dict[str, list[SignaturePick | None]] = field(default_factory=dict)
    pixel_roi: np.ndarray | None = None
    best_pixel: int | None = None
    floor: float = 0.0
    box_picks: list[BoxPick | None] = field(default_factory=list)

    def to_json(self) -> dict:
        """The JSON-able summary (keys base_color, nu, mu, epsilon, signal, rois, auto_roi, warnings)."""
        return {
            "base_color": [float(c) for c in self.base_color],
            "nu": float(self.nu),
            "mu": float(self.mu),
            "epsilon": float(self.epsilon),
            "signal": self.signal,
            "rois": [[int(v) for v in box] for box in self.rois],
            "auto_roi": bool(self.auto_roi),
            "warnings": list(self.warnings),
        }


def _pick_all(
    sig: Signatures, signals: Sequence[str], floor: float, disk: Disk, wanted=None
) -> dict[str, list[SignaturePick | None]]:
    """Fig. 4 picks per signal and pixel; ``wanted(signal, pixel)`` False skips one (None)."""
    picks = {}
    for s in signals:
        curves = sig.curves(s)
        picks[s] = [
            analyse_signature(
                curves[p],
                sig.balance[p],
                sig.epsilons,
                floor=floor,
                signal=s,
                ceiling=analysis_ceiling(disk, sig.pixels[p]),
                condition=CONDITION_MAX if s == "derivative" else None,
            )
            if wanted is None or wanted(s, p)
            else None
            for p in range(curves.shape[0])
        ]
    return picks


@dataclass(frozen=True)
class BoxPick:
    """The variance one ROI box gives (module docstring, "Reading ν in a box").

    ``pixel`` is the index (into the estimate's signatures) of the pixel whose
    pick the box reports, and ``reliable`` the indices of the picks it was
    chosen among.
    """

    signal: str
    pixel: int
    pick: SignaturePick
    reliable: np.ndarray


def reliable_picks(
    sig: Signatures, picks: Sequence[SignaturePick | None], members: np.ndarray, signal: str
) -> np.ndarray:
    """The picks of one box and signal that ν is read from: centred on their feature, and strong.

    Parameters
    ----------
    sig : Signatures
        Signatures of the estimate's pixels.
    picks : sequence of SignaturePick or None
        The picks of ``signal``, one per pixel of ``sig``.
    members : numpy.ndarray
        Indices of the box's pixels in ``sig``.
    signal : str
        "value" or "derivative".

    Returns
    -------
    numpy.ndarray
        The indices (a subset of ``members``) of the reliable picks: those
        whose feature centre lies within ``CENTRE_REACH`` √ν of the pixel and
        whose window holds at least ``STRENGTH_MIN`` of the largest variation
        among them; when no pick is centred, the strong ones among all picks.
    """
    idx = np.array([m for m in members if picks[m] is not None], dtype=np.int64)
    if idx.size == 0 or sig.variation is None or sig.centres(signal) is None:
        return idx  # nothing to judge by (signatures built without the kernel's extra rows)
    k = np.array([picks[m].index for m in idx])
    nu = np.array([picks[m].variance for m in idx])
    var_w = (np.array([picks[m].epsilon for m in idx]) / 3.0) ** 2
    centroid = sig.centres(signal)[idx, k].astype(np.float64)
    strength = sig.variation[idx, k].astype(np.float64)
    # the product of Gaussians is centred at d var_w / (ν + var_w) for a feature d away
    offset = centroid * (nu + var_w) / var_w
    centred = np.abs(offset) <= CENTRE_REACH * np.sqrt(nu)
    if centred.any():
        idx, strength = idx[centred], strength[centred]
    return idx[strength >= STRENGTH_MIN * strength.max()]


def single_edge(sig: Signatures, picks: Sequence[SignaturePick | None], reliable: np.ndarray) -> bool:
    """Whether a box's derivative picks see single edges rather than one flank of a peak.

    At three times each pick's window (capped at the ladder's widest) the
    derivative of an edge still has one sign, whereas the window around one
    lobe of a peak's derivative now holds the opposite lobe too.  True when
    the median balance there is at least ``DERIV_BALANCE_MIN``.
    """
    if reliable.size == 0:
        return False
    eps = sig.epsilons
    wide = [min(int(np.searchsorted(eps, EDGE_REACH * picks[m].epsilon)), eps.size - 1) for m in reliable]
    return bool(np.median(sig.balance[reliable, wide]) >= DERIV_BALANCE_MIN)


def box_pick(
    sig: Signatures,
    picks: dict[str, list[SignaturePick | None]],
    members: np.ndarray,
    *,
    reduce: str = "median",
) -> BoxPick | None:
    """ν of one ROI box: the median (or minimum) of its reliable picks (module docstring).

    With picks of both signals (``signal="auto"``) the box is measured on
    the derivative if :func:`single_edge` says its derivative picks see an
    edge, else on the value; a signal without reliable picks is not used.
    ``reduce`` is "median" (user boxes: the lower median, an actual pick) or
    "min" (automatic boxes).  ``None`` when no pixel of the box has a pick.
    """
    sets = {
        s_name: reliable_picks(sig, picks[s_name], members, s_name) for s_name in SIGNALS if s_name in picks
    }
    sets = {s_name: idx for s_name, idx in sets.items() if idx.size}
    if not sets:
        return None
    if len(sets) == 2:
        s_name = "derivative" if single_edge(sig, picks["derivative"], sets["derivative"]) else "value"
    else:
        (s_name,) = sets
    idx = sets[s_name]
    order = idx[np.argsort([picks[s_name][m].variance for m in idx], kind="stable")]
    chosen = int(order[(order.size - 1) // 2 if reduce == "median" else 0])
    return BoxPick(s_name, chosen, picks[s_name][chosen], idx)


def estimate_component(
    ctx: cl.Context,
    image: np.ndarray,
    disk: Disk,
    *,
    rois=None,
    signal: str = "auto",
    saturated: np.ndarray | None = None,
) -> ComponentEstimate:
    """Estimate the filter parameters α0, ν, µ of one MatCap component (paper §3).

    Parameters
    ----------
    ctx : pyopencl.Context
        Context for the signature kernel.
    image : numpy.ndarray
        (H, W, 3) float32 linear RGB component.
    disk : Disk
        The sphere's disk in ``image``.
    rois : sequence of (x0, y0, x1, y1), optional
        Pixel boxes, end exclusive; ``None`` finds them automatically.
    signal : {"auto", "value", "derivative"}
        Which signal the variance is measured on (module docstring).
    saturated : numpy.ndarray, optional
        (H, W) bool mask of clamped input pixels for the automatic ROIs; by
        default the LDR clamp level is looked for in ``image`` itself.

    Returns
    -------
    ComponentEstimate
    """
    if signal not in ("auto",) + SIGNALS:
        raise ValueError(f"unknown signal {signal!r}; expected auto, value or derivative")
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"component must be an (H, W, 3) RGB array, got shape {image.shape}")
    if image.shape[:2] != (disk.height, disk.width):
        raise ValueError(
            f"component of {image.shape[1]}x{image.shape[0]} px does not match the "
            f"disk's {disk.width}x{disk.height} image"
        )
    image = np.asarray(image, dtype=np.float32)
    mask = disk_mask(disk)
    if not np.all(np.isfinite(image[mask])):
        raise ValueError("component has non-finite values inside the disk")
    if saturated is not None and np.shape(saturated) != mask.shape:
        raise ValueError(f"saturated mask of shape {np.shape(saturated)} does not match {mask.shape}")
    warnings: list[str] = []
    color, _ = base_color(image, disk)
    lum = luminance(image).astype(np.float32)
    auto = rois is None
    boxes = None if auto else _check_rois(rois, disk)
    signals = SIGNALS if signal == "auto" else (signal,)
    floor = analysis_floor(disk)

    if color == (0.0, 0.0, 0.0):
        warnings += ["zero_component", "no_valid_signature"]
        log.info("component is black everywhere: base colour 0 and ν = %.3f", NU_FALLBACK)
        return ComponentEstimate(
            color,
            NU_FALLBACK,
            mu_of_nu(NU_FALLBACK),
            WINDOW_MAX,
            signals[0],
            boxes or [],
            auto,
            warnings,
            floor=floor,
        )

    cands: list[RoiCandidate] = []
    if auto:
        sat = saturation_mask(image, disk) if saturated is None else np.asarray(saturated, bool)
        cands = find_roi_candidates(lum, disk, saturated=sat)
        boxes = [_box_around(c.x, c.y, AUTO_ROI_HALF, disk) for c in cands]
        if not boxes:
            usable = np.where(mask & ~sat, lum, -np.inf)
            j, i = divmod(int(np.argmax(usable)), disk.width)
            if np.isfinite(usable[j, i]):
                boxes = [_box_around(i, j, AUTO_ROI_HALF, disk)]
                warnings.append("auto_roi_fallback")
        log.debug("automatic ROI candidates: %s", cands)

    pixel_lists = [_box_pixels(b, disk, rho_max=RIM_RHO if auto else 1.0) for b in boxes]
    pixels = np.concatenate(pixel_lists) if pixel_lists else np.zeros((0, 2), np.int32)
    owner = (
        np.concatenate([np.full(len(pl), bi) for bi, pl in enumerate(pixel_lists)])
        if pixel_lists
        else np.zeros(0, np.int64)
    )
    sig = compute_signatures(ctx, lum, disk, pixels)
    wanted = None
    if auto and cands and signal == "auto":
        # each automatic box is measured on its candidate's signal only
        def wanted(s_name, p):
            return s_name == ("value" if cands[int(owner[p])].kind == "peak" else "derivative")

    picks = _pick_all(sig, signals, floor, disk, wanted)
    if auto and cands:
        for s_name, lst in picks.items():
            kept = []
            for p, pk in enumerate(lst):
                c = cands[int(owner[p])]
                if (
                    pk is not None
                    and signal == "auto"
                    and s_name != ("value" if c.kind == "peak" else "derivative")
                ):
                    pk = None  # each automatic box is measured on its candidate's signal
                if pk is not None and pk.variance < c.width2 / AUTO_SCALE_RATIO:
                    pk = None  # texture finer than the feature the box was placed on
                kept.append(pk)
            picks[s_name] = kept

    if auto:
        # keep the boxes where some pixel gave a valid signature
        alive = sorted({int(owner[p]) for lst in picks.values() for p, pk in enumerate(lst) if pk})
        if alive and len(alive) < len(boxes):
            keep = np.isin(owner, alive)
            remap = {old: new for new, old in enumerate(alive)}
            boxes = [boxes[b] for b in alive]
            sig = sig.subset(keep)
            picks = {s: [pk for pk, k in zip(lst, keep) if k] for s, lst in picks.items()}
            owner = np.array([remap[int(o)] for o in owner[keep]], dtype=np.int64)

    box_picks = [
        box_pick(sig, picks, np.nonzero(owner == b)[0], reduce=AUTO_REDUCE if auto else "median")
        for b in range(len(boxes))
    ]
    found = [bp for bp in box_picks if bp is not None]
    best = min(found, key=lambda bp: bp.pick.variance) if found else None
    if best is None:
        warnings.append("no_valid_signature")
        log.info(
            "no valid variance signature in %d ROI pixel(s): ν = %.3f (widest window)",
            len(pixels),
            NU_FALLBACK,
        )
        return ComponentEstimate(
            color,
            NU_FALLBACK,
            mu_of_nu(NU_FALLBACK),
            WINDOW_MAX,
            signals[0],
            boxes,
            auto,
            warnings,
            sig,
            picks,
            owner,
            None,
            floor,
            box_picks,
        )
    chosen_signal, p_best, pick = best.signal, best.pixel, best.pick
    if pick.case == "widest":
        warnings.append("widest_window")
    nu = pick.variance
    if nu < (1.0 / disk.r) ** 2:
        warnings.append("sub_pixel")
        log.warning(
            "ν = %.3g rad² is below one pixel² (%.3g): a hard edge or texture finer than the image resolves",
            nu,
            (1.0 / disk.r) ** 2,
        )
    log.debug(
        "ν = %.5f (%s, ε* = %.3f, %s) at pixel %s",
        nu,
        chosen_signal,
        pick.epsilon,
        pick.case,
        tuple(sig.pixels[p_best]),
    )
    return ComponentEstimate(
        color,
        nu,
        mu_of_nu(nu),
        pick.epsilon,
        chosen_signal,
        boxes,
        auto,
        warnings,
        sig,
        picks,
        owner,
        p_best,
        floor,
        box_picks,
    )
