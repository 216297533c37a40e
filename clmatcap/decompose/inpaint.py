"""Blind-spot filling (paper §4.2, Fig. 9 right): Poisson image editing with a radial guidance.

Unwarping leaves a disc of the back paraboloid map around -z that the MatCap
never saw (the blind spot, wider for smaller µ).  The paper fills it "by
Poisson image editing [PGB03] with a radial guiding gradient that propagates
boundary colors of the blind spot toward its center".

The solver (:func:`poisson_fill`)
    The discrete Poisson equation of Pérez et al. (2003, §2): for every
    unknown texel p,

        |N_p| f_p - Σ_{q ∈ N_p ∩ Ω} f_q = Σ_{q ∈ N_p ∖ Ω} f*_q + Σ_{q ∈ N_p} v_pq,

    with N_p the 4-neighbours of p inside the image (the image border is a
    free, zero-flux boundary), Ω the unknown texels, f* the known values
    (Dirichlet conditions) and v_pq = -(guidance along p → q).  The guidance
    is given as forward differences, ``guidance_x[j, i] ≈ f[j, i+1] - f[j, i]``
    and ``guidance_y[j, i] ≈ f[j+1, i] - f[j, i]``; with the discrete gradient
    of some f as guidance, f itself is the solution.  The matrix is the
    5-point Laplacian restricted to Ω: symmetric positive definite as long as
    every connected part of Ω touches a known texel (checked).  Only Ω's
    bounding box (grown by its ring of known neighbours) is set up.  Each
    channel is solved by CG preconditioned with pyamg's Ruge-Stüben AMG
    (direct interpolation, forward/backward Gauss-Seidel), in float32 at the
    default tolerance; the hierarchy is built once per unknown mask and
    cached (the blind spot depends only on S, µ and the disk).  scipy's
    spsolve is the fallback should the iteration not converge.

The guidance (:func:`radial_guidance`)
    Let c be the centre of the back half (the direction -z, centre of the
    blind spot by the symmetry of the warp about e2) and (ρ, φ) polar
    coordinates about c in texels.

    1. Boundary colours b(φ): the known texels of the back half that touch an
       unknown one are the Dirichlet data; they are averaged in angular bins
       about c (about one bin per two texels of perimeter), and b(φ) and the
       boundary radius R(φ) are periodic linear interpolations of the bins.
    2. The radial extension g: g = b(φ) on the unknown texels, g = f* on the
       known ones.  Its gradient is tangential: a Poisson solve with guidance
       ∇g reproduces g, i.e. carries each boundary colour along its ray to the
       centre, where g is singular (all colours meet).
    3. The guidance is v = w ∇g with the fade w = min(1, (ρ/R(φ))²),
       evaluated at each edge's midpoint.  Why the square: for a tangential
       field w(ρ) b'(φ)/ρ e_φ the divergence is w b''(φ)/ρ², bounded at the
       centre exactly when w = O(ρ²); so (ρ/R)² is the weakest fade that
       leaves the source term bounded, and the fill is smooth (C¹) at -z
       instead of coming to a point as g does.  On a disc the solution is explicit, which says what
       the fill looks like: the angular harmonic a_k e^{ikφ} of the boundary
       colours becomes a_k [k²(ρ/R)² − 4(ρ/R)^k]/(k² − 4) e^{ikφ} (and
       a_2 (ρ/R)²(1 − ln(ρ/R)) e^{2iφ} for k = 2; tests check this): the
       mean colour (k = 0) fills the whole spot, and fine angular detail
       decays only like (ρ/R)² along the rays, against (ρ/R)^k for a plain
       membrane (zero guidance), which would blur it away within a few texels
       of the boundary.  Those are the streaks of the paper's Fig. 9 (right).

    The initial guess for the solver is that asymptotic form,
    ā + w (g − ā) with ā the mean boundary colour over angle.

After the solve the filled values are clipped to the range of the boundary
values of their channel (the discrete problem has no maximum principle with a
guidance; this keeps the fill ≥ 0 wherever the input is).  Unknown texels of
the front half (guard-band corners whose direction lies in the blind spot, and
lookups that missed the disk's rim) take the bilinear sample of the inpainted
back half at their direction, so the map is seamless across the halves.

One module for the fill (about 760 lines): the Poisson solve, its guidance and
the closed form for large discs share their boundary tables and caches.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import threading
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
import scipy.fft
import scipy.ndimage as ndi
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from clmatcap import conventions

log = logging.getLogger(__name__)

#: Default relative residual ||b - Af|| / ||b|| at which the solve stops.  The
#: maps are stored as half floats (relative precision 5e-4); at this tolerance the
#: fill is within ~1e-4 of the exact discrete solution (measured at S = 800).
DEFAULT_TOL = 1e-5

#: Tolerances from this one up iterate in float32, tighter ones in float64.
FLOAT32_TOL = 1e-5
#: Blind spots with at least this many texels, filling at least DISC_MIN_FILL of
#: the disc that holds them, are filled in closed form (a sparse solve of that
#: size takes a second or more).
DISC_MIN_TEXELS = 20000
DISC_MIN_FILL = 0.85
#: Map sizes up to this keep :func:`_front_lookup` (16 MB at 1024); bigger ones compute theirs.
FRONT_LOOKUP_CACHED = 1024


@dataclass
class _System:
    """The linear system of one unknown mask: A and its AMG hierarchy."""

    shape: tuple[int, int]
    rows: np.ndarray  # row index of each unknown texel
    cols: np.ndarray  # column index of each unknown texel
    neighbours: list  # per direction: flat neighbour index, -1 outside the image
    neighbour_known: list  # per direction: neighbour in the image and known
    matrix: sp.csr_matrix
    _solvers: dict = field(default_factory=dict, repr=False)

    def solver(self, dtype):
        """The pyamg Ruge-Stüben hierarchy in ``dtype``, built on first use."""
        dtype = np.dtype(dtype)
        if dtype not in self._solvers:
            import pyamg  # ~0.1 s to import: only when a solve needs it

            # Direct interpolation: a third cheaper to set up than classical,
            # as good a preconditioner on this 5-point Laplacian.  Forward
            # Gauss-Seidel before and backward after keep the V-cycle
            # symmetric (CG needs that) at half the symmetric sweeps' cost.
            self._solvers[dtype] = pyamg.ruge_stuben_solver(
                self.matrix.astype(dtype),
                interpolation="direct",
                presmoother=("gauss_seidel", {"sweep": "forward"}),
                postsmoother=("gauss_seidel", {"sweep": "backward"}),
            )
        return self._solvers[dtype]


_cache: OrderedDict = OrderedDict()
_cache_lock = threading.Lock()
_CACHE_SIZE = 4


def _mask_key(mask: np.ndarray) -> tuple:
    return mask.shape, hashlib.sha1(np.packbits(mask).tobytes()).hexdigest()


def _build_system(unknown: np.ndarray) -> _System:
    h, w = unknown.shape
    labels, count = ndi.label(unknown)  # 4-connected parts of Ω
    touching = np.unique(labels[conventions.grown(~unknown) & unknown])
    if count and touching.size < count:
        raise ValueError(
            "poisson_fill: a connected part of the unknown region touches no "
            "known pixel, so nothing determines its values"
        )
    rows, cols = np.nonzero(unknown)  # row-major: increasing flat index
    n = rows.size
    index = np.full(h * w, -1, np.int64)
    flat = rows * w + cols
    index[flat] = np.arange(n)
    # CSR built directly: the row of p lists up, left, p, right, down, in increasing column order.
    inside = {(-1, 0): rows > 0, (0, -1): cols > 0, (0, 1): cols < w - 1, (1, 0): rows < h - 1}
    columns = np.full((n, 5), -1, np.int64)
    columns[:, 2] = np.arange(n)
    neighbours, neighbour_known = [], []
    for slot, (dj, di) in zip((0, 1, 3, 4), ((-1, 0), (0, -1), (0, 1), (1, 0))):
        q = np.where(inside[dj, di], flat + dj * w + di, -1)
        qi = np.where(inside[dj, di], index[np.maximum(q, 0)], -1)
        columns[:, slot] = qi
        neighbours.append(q)
        neighbour_known.append(inside[dj, di] & (qi < 0))
    values = np.full((n, 5), -1.0)
    values[:, 2] = sum(m.astype(np.float64) for m in inside.values())  # |N_p|
    present = columns >= 0
    indptr = np.concatenate([[0], np.cumsum(present.sum(axis=1))])
    matrix = sp.csr_matrix((values[present], columns[present], indptr), shape=(n, n))
    matrix.has_sorted_indices = True
    return _System((h, w), rows, cols, neighbours, neighbour_known, matrix)


def _system(unknown: np.ndarray) -> _System:
    key = _mask_key(unknown)
    with _cache_lock:
        system = _cache.get(key)
        if system is not None:
            _cache.move_to_end(key)
            return system
    system = _build_system(unknown)
    with _cache_lock:
        _cache[key] = system
        while len(_cache) > _CACHE_SIZE:
            _cache.popitem(last=False)
    return system


def _divergence(gx: np.ndarray, gy: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Σ over the edges of each unknown texel of the forward guidance along p → q."""
    h, w = gy.shape[0] + 1, gx.shape[1] + 1
    div = np.zeros((h, w) + gx.shape[2:])  # edges beyond the border are absent
    div[:, :-1] += gx  # p → right neighbour
    div[:, 1:] -= gx  # p → left neighbour
    div[:-1] += gy  # p → neighbour below
    div[1:] -= gy  # p → neighbour above
    return div[rows, cols]


def _crop(unknown: np.ndarray) -> tuple[slice, slice]:
    """The bounding box of Ω grown by one texel (its Dirichlet ring), clipped to the image."""
    rows = np.nonzero(unknown.any(axis=1))[0]
    cols = np.nonzero(unknown.any(axis=0))[0]
    return (
        slice(max(rows[0] - 1, 0), min(rows[-1] + 2, unknown.shape[0])),
        slice(max(cols[0] - 1, 0), min(cols[-1] + 2, unknown.shape[1])),
    )


def poisson_fill(
    image: np.ndarray,
    unknown_mask: np.ndarray,
    guidance_x: np.ndarray | None = None,
    guidance_y: np.ndarray | None = None,
    *,
    initial: np.ndarray | None = None,
    tol: float = DEFAULT_TOL,
    maxiter: int = 200,
) -> np.ndarray:
    """Fill the unknown pixels of an image by Poisson image editing (Pérez et al. 2003).

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, C)
        Known values; those under ``unknown_mask`` are ignored.
    unknown_mask : ndarray of bool, shape (H, W)
        The pixels to solve for.  Every 4-connected part must touch a known
        pixel (its Dirichlet condition); the image border is zero-flux.
    guidance_x, guidance_y : ndarray, optional
        The guidance field as forward differences: ``guidance_x`` of shape
        (H, W-1[, C]) is the wanted f[j, i+1] - f[j, i], ``guidance_y`` of
        shape (H-1, W[, C]) the wanted f[j+1, i] - f[j, i].  Missing: zero
        (the membrane, Laplace's equation).
    initial : ndarray, optional
        Initial guess, shaped like ``image``; default: zero.
    tol : float
        Stop when ||b - Af|| < tol ||b|| for each channel (Euclidean norms,
        A and b the system above; iterations in float32 for tol >=
        ``FLOAT32_TOL``, in float64 below); a channel whose true relative
        residual (float64) still exceeds 2 tol afterwards is solved directly
        (scipy's spsolve).
    maxiter : int
        Most CG iterations per channel before that direct solve.

    Returns
    -------
    ndarray
        ``image`` (as float32, or float64 when it is float64) with the unknown
        pixels solved.

    Raises
    ------
    ValueError
        On mismatched shapes, non-finite known values or guidance, or an
        unknown part that touches no known pixel.
    """
    image = np.asarray(image)
    unknown = np.asarray(unknown_mask, dtype=bool)
    if image.ndim not in (2, 3) or image.shape[:2] != unknown.shape:
        raise ValueError(
            f"poisson_fill: image of shape {image.shape} does not match the mask of shape {unknown.shape}"
        )
    h, w = unknown.shape
    tail = image.shape[2:]
    for name, g, want in (
        ("guidance_x", guidance_x, (h, w - 1) + tail),
        ("guidance_y", guidance_y, (h - 1, w) + tail),
    ):
        if g is not None and np.shape(g) != want:
            raise ValueError(f"poisson_fill: {name} must have shape {want}, got {np.shape(g)}")
    if initial is not None and np.shape(initial) != image.shape:
        raise ValueError(f"poisson_fill: initial must have shape {image.shape}, got {np.shape(initial)}")
    out_dtype = np.float64 if image.dtype == np.float64 else np.float32
    result = image.astype(out_dtype, copy=True)
    if not unknown.any():
        return result
    # Only Ω and its ring of known neighbours take part: solve in their bounding box
    # (the system is the same; a box edge that is the image's border stays zero-flux).
    ys, xs = _crop(unknown)
    unknown = unknown[ys, xs]
    image = image[ys, xs]
    h, w = unknown.shape
    if not np.isfinite(image[~unknown]).all():
        raise ValueError("poisson_fill: non-finite known values")
    system = _system(unknown)
    rows, cols = system.rows, system.cols
    values = image.astype(np.float64).reshape(h * w, -1)
    channels = values.shape[1]
    rhs = np.zeros((rows.size, channels))
    for q, known in zip(system.neighbours, system.neighbour_known):
        rhs[known] += values[q[known]]
    if guidance_x is not None or guidance_y is not None:
        gx = (
            np.zeros((h, w - 1) + tail)
            if guidance_x is None
            else np.asarray(guidance_x, np.float64)[ys, xs.start : xs.stop - 1]
        )
        gy = (
            np.zeros((h - 1, w) + tail)
            if guidance_y is None
            else np.asarray(guidance_y, np.float64)[ys.start : ys.stop - 1, xs]
        )
        div = _divergence(gx, gy, rows, cols).reshape(rows.size, channels)
        if not np.isfinite(div).all():
            raise ValueError("poisson_fill: non-finite guidance")
        rhs -= div  # Σ_q v_pq with v_pq = -(forward guidance along p → q)
    x0 = (
        np.zeros((rows.size, channels))
        if initial is None
        else np.asarray(initial, np.float64)[ys, xs].reshape(h * w, -1)[rows * w + cols]
    )
    solution = np.empty_like(rhs)
    for c in range(channels):
        solution[:, c] = _solve(system, rhs[:, c], x0[:, c], tol, maxiter)
    result[ys, xs][rows, cols] = solution.reshape((rows.size,) + tail)  # a view: writes result
    return result


def _solve(system: _System, b: np.ndarray, x0: np.ndarray, tol: float, maxiter: int) -> np.ndarray:
    norm_b = float(np.linalg.norm(b))
    if norm_b == 0.0:
        return np.zeros_like(b)
    residuals: list[float] = []
    # float32 halves the memory traffic of the V-cycles (a quarter faster) and CG
    # in float32 still reaches ~1e-6; tighter tolerances iterate in float64.
    dtype = np.float32 if tol >= FLOAT32_TOL else np.float64
    try:
        x = system.solver(dtype).solve(
            b.astype(dtype), x0=x0.astype(dtype), tol=tol, maxiter=maxiter, accel="cg", residuals=residuals
        )
        x = x.astype(np.float64)
        relative = float(np.linalg.norm(b - system.matrix @ x)) / norm_b
    except Exception as exc:  # pyamg's setup or iteration broke down: any such is a fallback
        log.warning("pyamg failed (%s); solving %d unknowns directly", exc, b.size)
        return spla.spsolve(system.matrix.tocsc(), b)
    # pyamg's CG stops on its recursive residual; allow the true one a factor 2 of drift.
    if np.isfinite(relative) and relative <= 2.0 * tol:
        log.debug(
            "poisson: %d unknowns, %d CG iterations, relative residual %.2e",
            b.size,
            max(len(residuals) - 1, 0),
            relative,
        )
        return x
    log.warning(
        "pyamg did not converge (relative residual %.2e after %d iterations); solving %d unknowns directly",
        relative,
        max(len(residuals) - 1, 0),
        b.size,
    )
    return spla.spsolve(system.matrix.tocsc(), b)


class _AngleTable:
    """Per-channel means over ``bins`` equal angular bins about the centre, interpolated periodically."""

    def __init__(self, phi: np.ndarray, values: np.ndarray, bins: int):
        self.bins = bins
        k = np.floor((phi + np.pi) * (bins / (2 * np.pi))).astype(np.int64) % bins
        count = np.bincount(k, minlength=bins)
        sums = np.stack([np.bincount(k, values[:, c], minlength=bins) for c in range(values.shape[1])], 1)
        full = np.nonzero(count > 0)[0]
        means = sums[full] / count[full][:, None]
        # Empty bins: periodic linear interpolation between their filled neighbours.
        centres = (np.arange(bins) + 0.5) * (2 * np.pi / bins) - np.pi
        self.table = np.stack(
            [
                np.interp(centres, centres[full], means[:, c], period=2 * np.pi)
                for c in range(values.shape[1])
            ],
            1,
        )

    def __call__(self, phi: np.ndarray) -> np.ndarray:
        """Periodic linear interpolation between bin centres, shape phi.shape + (K,)."""
        t = (phi + np.pi) * (self.bins / (2 * np.pi)) - 0.5
        k0 = np.floor(t)
        frac = (t - k0)[..., None]
        k0 = k0.astype(np.int64) % self.bins
        return self.table[k0] * (1.0 - frac) + self.table[(k0 + 1) % self.bins] * frac


def _boundary_table(image: np.ndarray, unknown: np.ndarray, centre: tuple[float, float] | None):
    """Known 4-neighbours of Ω, polar axes about the centre, and the angular table of their colours, radii."""
    h, w = unknown.shape
    boundary = ~unknown & conventions.grown(unknown)  # known 4-neighbours of Ω
    if not boundary.any():
        raise ValueError("radial_guidance: the unknown region has no known neighbour")
    # Polar coordinates about the centre, +x right, +y up (texel centres at +.5).
    cx, cy = (w / 2.0, h / 2.0) if centre is None else centre
    col = np.arange(w) + 0.5 - cx
    row = cy - (np.arange(h) + 0.5)
    bj, bi = np.nonzero(boundary)
    b_rho = np.hypot(col[bi], row[bj])
    bins = max(8, int(np.ceil(np.pi * float(np.median(b_rho)))))  # ~ one bin per 2 texels of perimeter
    table = _AngleTable(
        np.arctan2(row[bj], col[bi]), np.concatenate([image[bj, bi], b_rho[:, None]], axis=1), bins
    )
    return boundary, col, row, table


def radial_guidance(
    image: np.ndarray, unknown_mask: np.ndarray, *, centre: tuple[float, float] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The radial guiding field for a blind spot (module docstring, steps 1-3).

    Parameters
    ----------
    image : ndarray, shape (H, W, C)
        The back half of a dual paraboloid map, or a box of it; values under
        the mask are ignored.
    unknown_mask : ndarray of bool, shape (H, W)
        The blind spot; it must have known 4-neighbours.
    centre : (float, float), optional
        The blind spot's centre (the direction -z) in continuous image
        coordinates (x along columns, y down rows; texel centres at +.5).
        Default: the centre of the image, as for a whole back half.

    Returns
    -------
    guidance_x, guidance_y : ndarray
        Forward-difference guidance, shapes (H, W-1, C) and (H-1, W, C), for
        :func:`poisson_fill`; zero on edges that touch no unknown texel.
    initial : ndarray, shape (H, W, C)
        An initial guess for the solve, ā + (ρ/R)²(g − ā) on Ω (ā the mean
        boundary colour over angle) and ``image`` on known texels.
    """
    image = np.asarray(image, np.float64)
    unknown = np.asarray(unknown_mask, dtype=bool)
    h, w = unknown.shape
    channels = image.shape[2]
    gx = np.zeros((h, w - 1, channels))
    gy = np.zeros((h - 1, w, channels))
    initial = image.copy()
    if not unknown.any():
        return gx, gy, initial
    boundary, col, row, table = _boundary_table(image, unknown, centre)

    # Work in the bounding box of Ω and its boundary.
    rows, cols = np.nonzero(boundary.any(axis=1))[0], np.nonzero(boundary.any(axis=0))[0]
    r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    box = unknown[r0:r1, c0:c1]
    x, y = col[None, c0:c1], row[r0:r1, None]
    phi = np.arctan2(y, x) + np.zeros(box.shape)
    looked = table(phi)
    colour, radius = looked[..., :channels], np.maximum(looked[..., channels], 0.5)
    # g: the radial extension of the boundary colours on Ω, the data elsewhere.
    g = np.where(box[..., None], colour, image[r0:r1, c0:c1])

    # Guidance w ∇g, w = min(1, (ρ/R)²) at the edge midpoint, R there the mean of its ends'.
    touch = box[:, 1:] | box[:, :-1]
    rr = (x[:, 1:] - 0.5) ** 2 + y**2
    fade = np.minimum(1.0, rr / (0.5 * (radius[:, 1:] + radius[:, :-1])) ** 2) * touch
    gx[r0:r1, c0 : c1 - 1] = fade[..., None] * (g[:, 1:] - g[:, :-1])
    touch = box[1:, :] | box[:-1, :]
    rr = x**2 + (y[1:, :] + 0.5) ** 2
    fade = np.minimum(1.0, rr / (0.5 * (radius[1:, :] + radius[:-1, :])) ** 2) * touch
    gy[r0 : r1 - 1, c0:c1] = fade[..., None] * (g[1:, :] - g[:-1, :])

    # Initial guess on Ω: ā + x² (g − ā), the fill's asymptotic form for fine angular detail.
    uj, ui = np.nonzero(box)
    ratio2 = np.minimum((x[0, ui] ** 2 + y[uj, 0] ** 2) / radius[uj, ui] ** 2, 1.0)
    mean = table.table[:, :channels].mean(axis=0)  # ā: the mean over angle
    guess = mean + ratio2[:, None] * (g[uj, ui] - mean)
    initial[r0 + uj, c0 + ui] = guess
    return gx, gy, initial


@functools.lru_cache(maxsize=8)
def _profile_table(modes: int, n_r: int) -> np.ndarray:
    """:func:`_mode_profiles` of harmonics 0..modes-1 on ``n_r`` radii from 0 to 1, kept (read-only)."""
    table = _mode_profiles(np.arange(modes), np.linspace(0.0, 1.0, n_r))
    table.flags.writeable = False
    return table


def _mode_profiles(k: np.ndarray, x: np.ndarray) -> np.ndarray:
    """P_k(x): how the angular harmonic k of the boundary colours decays toward the centre.

    The solution of the radially guided Poisson problem on a disc of radius R
    (module docstring): P_0 = 1, P_2 = x²(1 - ln x), otherwise
    (k²x² - 4x^k)/(k² - 4), with x = ρ/R; shape (len(x), len(k)).
    """
    x = np.clip(np.asarray(x, np.float64), 0.0, 1.0)[:, None]
    k = np.asarray(k, np.float64)[None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        general = (k * k * x * x - 4.0 * x**k) / (k * k - 4.0)
        two = x * x * (1.0 - np.log(np.where(x > 0, x, 1.0)))
    return np.where(k == 0, 1.0, np.where(k == 2, two, general))


_samplers: OrderedDict = OrderedDict()
# A budget in bytes, not entries: a 4096² blind spot's sampler (~0.5 GB) is rebuilt rather than kept.
_SAMPLER_BYTES = 256 << 20
# Points per slice while building a sampler: bounds its float64 temporaries to a few tens of MB.
_SAMPLER_CHUNK = 1 << 20


def _sampler_bytes(made: tuple) -> int:
    matrix = made[2]
    return int(matrix.data.nbytes + matrix.indices.nbytes + matrix.indptr.nbytes)


def _disc_sampler(key: tuple, points, bins: int, radius: float):
    """Where each point falls on the polar grid: it depends on the blind spot's shape only
    (S, µ and the disk), so a library of same-size MatCaps computes it once.

    ``key`` names the points, which ``points()`` gives as (x, y) arrays: it is called on a miss
    only, so a hit takes neither their coordinates nor a copy or hash of them.  The key and
    the grid's size key the cache, which holds at most ``_SAMPLER_BYTES``; a sampler larger
    than that is not kept.
    """
    entry = (key, bins, radius)
    with _cache_lock:
        hit = _samplers.get(entry)
        if hit is not None:
            _samplers.move_to_end(entry)
            return hit
    made = _make_sampler(*points(), bins, radius)
    size = _sampler_bytes(made)
    if size > _SAMPLER_BYTES:
        return made
    with _cache_lock:
        _samplers[entry] = made
        while sum(_sampler_bytes(kept) for kept in _samplers.values()) > _SAMPLER_BYTES:
            _samplers.popitem(last=False)
    return made


def _make_sampler(x: np.ndarray, y: np.ndarray, bins: int, radius: float):
    """:func:`_disc_sampler` uncached: the polar grid's size and the (points × grid) tap matrix.

    The four bilinear taps of each point form one row of a sparse (points ×
    grid) matrix: one product gathers and weighs them, in the same order and
    precision as summing the taps one by one.  The matrix is written straight
    into its CSR arrays (float32 weights, int32 indices where they fit), a
    slice of points at a time, so no int64 or float64 copy of all the taps exists.
    """
    angles = scipy.fft.next_fast_len(bins)  # the polar grid may be finer than the table
    n_r = max(2, int(np.ceil(radius)) + 2)
    count = x.size
    columns = n_r * (angles + 1)
    index = np.int32 if max(4 * count, columns) < np.iinfo(np.int32).max else np.int64
    data = np.empty((count, 4), np.float32)
    indices = np.empty((count, 4), index)
    for start in range(0, count, _SAMPLER_CHUNK):
        part = slice(start, min(start + _SAMPLER_CHUNK, count))
        xs, ys = x[part], y[part]
        rho = np.clip(np.hypot(xs, ys) / radius, 0.0, 1.0) * (n_r - 1)
        # table bin k is centred at angle (k + .5) 2π/bins - π
        u = (((np.arctan2(ys, xs) + np.pi) / (2 * np.pi) - 0.5 / bins) % 1.0) * angles
        r0 = np.minimum(rho.astype(np.int64), n_r - 2)
        u0 = np.minimum(u.astype(np.int64), angles - 1)
        ar = (rho - r0).astype(np.float32)
        au = (u - u0).astype(np.float32)
        block = data[part]
        block[:, 0] = (1 - ar) * (1 - au)
        block[:, 1] = (1 - ar) * au
        block[:, 2] = ar * (1 - au)
        block[:, 3] = ar * au
        base = r0 * (angles + 1) + u0
        taps = indices[part]
        taps[:, 0] = base
        taps[:, 1] = base + 1
        taps[:, 2] = base + angles + 1
        taps[:, 3] = base + angles + 2
    matrix = sp.csr_matrix(
        (data.reshape(-1), indices.reshape(-1), np.arange(0, 4 * count + 1, 4, dtype=index)),
        shape=(count, columns),
    )
    return angles, n_r, matrix


def disc_fill(
    table: _AngleTable,
    radius: float,
    x: np.ndarray,
    y: np.ndarray,
    channels: int,
    *,
    key: tuple | None = None,
) -> np.ndarray:
    """The radially guided fill of a disc in closed form, at points (x, y) about its centre.

    The boundary colours (an angular table) are split into harmonics by an
    FFT; each decays toward the centre by its profile P_k (:func:`_mode_profiles`),
    evaluated on a polar grid and sampled bilinearly: O(S² + S·M log M)
    instead of a sparse solve, for the large blind spots of small µ.  ``key``
    names the point set (the unknown mask) so its polar coordinates are cached.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    y = np.ascontiguousarray(y, dtype=np.float64)
    if key is None:
        key = (hashlib.sha1(x.tobytes() + y.tobytes()).hexdigest(),)
    return _disc_values(table, radius, lambda: (x, y), x.size, channels, key)


def _disc_values(table: _AngleTable, radius: float, points, count: int, channels: int, key: tuple):
    """:func:`disc_fill` at the ``count`` points that ``points()`` gives, named by ``key``."""
    bins = table.bins
    angles, n_r, sampler = _disc_sampler((key, count), points, bins, float(radius))
    modes = (scipy.fft.rfft(table.table[:, :channels], axis=0) / bins).astype(np.complex64)  # (bins//2+1, C)
    profiles = _profile_table(modes.shape[0], n_r).astype(np.float32)
    # One channel at a time, in single precision (the map is stored as half floats): a 4096²
    # blind spot's polar grid is (2k radii x 6k angles), a gigabyte of complex128 temporaries
    # for all channels at once, whose page faults cost more than the FFT.
    polar = np.empty((n_r, angles + 1, channels), np.float32)
    for c in range(channels):
        polar[:, :angles, c] = scipy.fft.irfft(profiles * modes[:, c], n=angles, axis=1)
    polar[:, :angles] *= np.float32(angles)
    polar[:, angles] = polar[:, 0]  # periodic in angle
    return sampler @ polar.reshape(-1, channels)


def _is_large_disc(unknown: np.ndarray, count: int, centre: tuple[float, float]) -> bool:
    """A blind spot (``unknown``, of ``count`` texels) big enough to be worth the closed form, and
    shaped like the disc it assumes."""
    if count < DISC_MIN_TEXELS:
        return False
    # The farthest texel of a row from the centre is its first or its last.
    rows = np.flatnonzero(unknown.any(axis=1))
    held = unknown[rows]
    first = np.argmax(held, axis=1)
    last = unknown.shape[1] - 1 - np.argmax(held[:, ::-1], axis=1)
    dy = centre[1] - (rows + 0.5)
    reach = max(np.hypot(first + 0.5 - centre[0], dy).max(), np.hypot(last + 0.5 - centre[0], dy).max())
    return count >= DISC_MIN_FILL * np.pi * reach**2


def _reach_the_back(
    pmap: np.ndarray, known: np.ndarray, size: int, *, overwrite: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """A blind spot that swallows the whole back half (small µ and a wide untrusted rim).

    The known texels then form a disc around +z on the front half.  Its
    colours are carried radially out to the front half's edge (the paper's
    radial guidance, at its simplest: constant along each radius), and the
    back half's guard band, which holds front directions, is looked up in
    the result; the back half then has a known ring again for the solve.
    ``overwrite``: fill a float32 ``pmap`` in place rather than a copy.
    """
    front_known = known[:, :size]
    if not front_known.any():
        raise ValueError("inpaint_blind_spot: the map has no known texel")
    # a row of s and a column of t, broadcast: full float64 grids are 128 MiB each at 4096²
    s = (np.arange(size, dtype=np.float64)[None, :] + 0.5) / size * 2.0 - 1.0
    t = 1.0 - (np.arange(size, dtype=np.float64)[:, None] + 0.5) / size * 2.0
    rho = np.hypot(s, t)
    edge = float(rho[front_known].max())
    # Keep a texel inside the known disc, where bilinear taps are all known.
    inner = max(0.0, edge - 2.0 * (2.0 / size))
    pmap = np.array(pmap, dtype=np.float32, copy=None if overwrite else True)
    known = known.copy()
    front = pmap[:, :size]
    out = ~front_known & (rho > 0)
    scale = np.minimum(1.0, inner / np.maximum(rho[out], 1e-12))
    s, t = np.broadcast_to(s, out.shape), np.broadcast_to(t, out.shape)
    xs, ts = s[out] * scale, t[out] * scale
    front[out] = conventions.bilinear(front, (xs + 1.0) * 0.5 * size, (1.0 - ts) * 0.5 * size)
    known[:, :size] = True
    jb, ib = np.nonzero(~known[:, size:])
    omega = conventions.texel_directions(ib + size, jb, size)
    ahead = omega[:, 2] >= 0.0
    fs = omega[ahead, 0] / (1.0 + omega[ahead, 2])
    ft = omega[ahead, 1] / (1.0 + omega[ahead, 2])
    pmap[jb[ahead], size + ib[ahead]] = conventions.bilinear(
        front, (fs + 1.0) * 0.5 * size, (1.0 - ft) * 0.5 * size
    )
    known[jb[ahead], size + ib[ahead]] = True
    if not known[:, size:].any():
        raise ValueError("inpaint_blind_spot: the back half has no known texel and no guard band")
    return pmap, known


def inpaint_blind_spot(
    pmap: np.ndarray,
    known: np.ndarray,
    *,
    size: int,
    tol: float = DEFAULT_TOL,
    method: str = "auto",
    overwrite: bool = False,
) -> np.ndarray:
    """Fill the unknown texels of a dual paraboloid map (paper §4.2, Fig. 9 right).

    Parameters
    ----------
    pmap : ndarray, shape (S, 2S, 3)
        Dual paraboloid map from :func:`clmatcap.decompose.paraboloid.unwarp_to_paraboloid`.
    known : ndarray of bool, shape (S, 2S)
        False on the texels to fill.
    size : int
        S.
    tol : float
        Relative residual at which the Poisson solve stops (:func:`poisson_fill`).
    method : {"auto", "disc", "poisson"}
        ``poisson``: the discrete solve.  ``disc``: the same problem's
        closed-form solution on a disc (:func:`disc_fill`), which the large
        blind spots of small µ are (a cap z < -sin(µπ/2) around -z); ``auto``
        takes it for discs of at least ``DISC_MIN_TEXELS`` texels.
    overwrite : bool
        Fill a float32 ``pmap`` in place and return it, for a caller that
        has no further use for the unfilled map (at 4096² a copy is 384 MiB).

    Returns
    -------
    ndarray, float32, shape (S, 2S, 3)
        The map with every texel filled: the back half's unknown texels by the
        radially guided Poisson solve, the front half's by sampling the filled
        back half at their direction.  Known texels are unchanged.

    Raises
    ------
    ValueError
        On mismatched shapes, non-finite known texels, or a map with no known
        texel at all.  A back half with none is reached from the front
        (:func:`_reach_the_back`).
    """
    size = int(size)
    pmap = np.asarray(pmap)
    known = np.asarray(known, dtype=bool)
    if pmap.shape != (size, 2 * size, 3) or known.shape != (size, 2 * size):
        raise ValueError(
            f"inpaint_blind_spot: want a ({size}, {2 * size}, 3) map and a "
            f"({size}, {2 * size}) mask, got {pmap.shape} and {known.shape}"
        )
    # The per-texel test only for maps with a NaN or an infinity somewhere (a fifth of its cost).
    if not conventions.all_finite(pmap):
        # per channel: a reduction over the last axis of 3 is ten times slower
        finite = np.isfinite(pmap[..., 0]) & np.isfinite(pmap[..., 1]) & np.isfinite(pmap[..., 2])
        if (known & ~finite).any():
            raise ValueError("inpaint_blind_spot: non-finite values on known texels")
    back_unknown = ~known[:, size:]
    if back_unknown.all():
        pmap, known = _reach_the_back(pmap, known, size, overwrite=overwrite)
        back_unknown = ~known[:, size:]
        overwrite = True  # pmap is now this function's own float32 copy (or the caller's, as asked)
    # Every unknown texel is written below and none is read first: what they hold does not matter.
    result = np.array(pmap, dtype=np.float32, copy=None if overwrite else True)
    if back_unknown.any():
        # Solve in the box of the blind spot and its ring; -z is the back half's centre.
        ys, xs = _crop(back_unknown)
        unknown = back_unknown[ys, xs]
        box = result[ys, size + xs.start : size + xs.stop]  # a view into result
        centre = (size / 2.0 - xs.start, size / 2.0 - ys.start)
        count = int(np.count_nonzero(unknown))
        if method == "auto":
            method = "disc" if _is_large_disc(unknown, count, centre) else "poisson"
        if method == "disc":
            # The closed form reads the boundary texels only: no float64 copy of the box.
            ring_mask, col, row, table = _boundary_table(box, unknown, centre)
            radius = float(np.median(table.table[:, 3]))

            def points():  # the unknown texels' coordinates, for a sampler not made yet
                uj, ui = np.nonzero(unknown)
                return col[ui], row[uj]

            values = _disc_values(table, radius, points, count, 3, _mask_key(unknown) + (centre,))
        elif method == "poisson":
            back = box.astype(np.float64)
            gx, gy, initial = radial_guidance(back, unknown, centre=centre)
            values = poisson_fill(back, unknown, gx, gy, initial=initial, tol=tol)[unknown]
            ring_mask = ~unknown & conventions.grown(unknown)
        else:
            raise ValueError(f"inpaint method must be auto, disc or poisson, got {method!r}")
        # The ring's values are float32 texels, so clipping in float32 clips exactly as in float64.
        from clmatcap.loops import fill_clipped  # numba: imported where first needed

        ring = box[ring_mask]
        values = values.astype(box.dtype, copy=False)
        fill_clipped(box, unknown, values, ring.min(axis=0), ring.max(axis=0))
    front_unknown = ~known[:, :size]
    if front_unknown.any():
        j, i = np.nonzero(front_unknown)
        if size <= FRONT_LOOKUP_CACHED:
            x, y = _front_lookup(size)
            x, y = x[j, i], y[j, i]
        else:
            x, y = _front_lookup_at(i, j, size)
        result[j, i] = conventions.bilinear(result[:, size:], x, y)
    return result


def prepare_fill(size: int) -> None:
    """Make ahead what every fill of a size-S map reads, whatever its MatCap: the front half's
    lookup table (:func:`_front_lookup`, kept per size up to ``FRONT_LOOKUP_CACHED``).  A
    caller runs it on a side thread while the file's separation runs: a new size's table took
    24 ms at 400², 66 ms at 800² (and up to 0.5 s inside a component's fill, beside the other
    component's unwarp)."""
    if size <= FRONT_LOOKUP_CACHED:
        _front_lookup(int(size))


def _front_lookup_at(i: np.ndarray, j: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Where front texels (column i, row j) read the back half: the texel's direction, projected
    onto the back paraboloid whatever its sign of z (in practice z < 0: guard-band corners in the
    blind spot, rim misses at its edge), as the back half's continuous texel coordinates."""
    omega = conventions.texel_directions(i, j, size)
    denom = np.maximum(1.0 - omega[..., 2], 1e-12)
    bs, bt = omega[..., 0] / denom, omega[..., 1] / denom
    return (bs + 1.0) * 0.5 * size, (1.0 - bt) * 0.5 * size


@functools.lru_cache(maxsize=2)
def _front_lookup(size: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_front_lookup_at` of every front texel, (S, S) each, read-only: cached per map size
    (each component's fill reads it; the same values texel by texel)."""
    j, i = np.mgrid[0:size, 0:size]
    x, y = _front_lookup_at(i, j, size)
    x.flags.writeable = y.flags.writeable = False
    return x, y
