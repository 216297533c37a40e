"""Spherical Gaussian blur of dual paraboloid maps (paper §5, the "rougher" edit).

Making a component rougher widens its filter: ν grows by the added variance
v, and since Gaussian filters convolve by adding variances (paper §3, "ν acts
as a simple additive term in variance"), the map is convolved *on the sphere*
with a Gaussian of angular variance v — not blurred as a 2D image, which
would stretch the kernel by the paraboloid's varying scale and leave a seam
between the halves.

What is computed (:func:`blur_paraboloid`)
    For every texel direction d of the map (guard band included, so that
    bilinear lookups stay seamless),

        out(d) = Σ_e w(d, e) Ω_e f_e / Σ_e w(d, e) Ω_e,
        w = exp(-γ(d, e)² / (2 v)),

    the sum running over the texels e of both halves, γ the angle between d
    and the texel's centre direction, Ω_e the texel's solid angle.  The kernel
    is the Gaussian in angle used by the forward model (:mod:`clmatcap.validation.synth`),
    not the von Mises-Fisher exp(κ(cos γ - 1)): the two agree for small v
    (κ = 1/v) and differ in the tails for wide ones.  The normalisation by
    Σ w Ω makes a constant map stay constant exactly and absorbs the sphere's
    curvature for wide kernels.

Solid angles (:func:`texel_solid_angles`)
    The paraboloid map is the stereographic projection of each hemisphere
    from the opposite pole, with area element dΩ = 4 / (1 + s² + t²)² ds dt.
    Only the part of a texel inside the unit disk s² + t² ≤ 1 counts (the
    rest is guard band, a duplicate of the other half), so each direction is
    counted once; the integral is taken on a 4 × 4 grid of sub-samples per
    texel, and the whole map sums to 4π within 1e-4 relative at S ≥ 32.

Cut-off and cost
    Only source texels within ``cutoff`` standard deviations (4 by default,
    where w = e^-8 ≈ 3e-4) are visited, and at least two texel pitches.  The
    kernel visits the bounding box of the cap's image in each half (a disc:
    stereographic projection maps circles to circles).  Cost is (output
    texels) × (texels per cap), which grows like S⁴v; so the blur runs on a
    working map of size S_w = S / 2^k, the smallest power-of-two reduction
    that still puts ``texels_per_sigma`` texels (3 by default) in one standard
    deviation at the centre of a half, where texels are widest (4/S_w rad).
    The source is reduced by solid-angle-weighted averages of 2^k × 2^k
    blocks (energy is kept); the blurred values are evaluated on the working
    grid plus two rings of texels beyond its border (their directions are
    given by the same formula) and interpolated by Catmull-Rom cubics, half
    by half, to the S × S halves, then clamped below at the working minimum
    (no undershoot below 0).  The result is smooth at the scale
    σ ≥ 3 working texels: against the full-resolution sum the difference is
    0.4 % of the peak for a sharp light (S = 128, v = 0.05) and less on
    smooth maps.  Pass ``texels_per_sigma=None`` for the full-resolution sum.
"""

from __future__ import annotations

import functools
import logging
import math

import numpy as np
import pyopencl as cl
import pyopencl.array as cl_array

from clmatcap import conventions
from clmatcap.opencl.device import F8_LANES, get_kernel, get_queue, round_up

log = logging.getLogger(__name__)

#: Work-group size of the blur kernel (PoCL needs an explicit one, see STYLE.md).
LOCAL_SIZE = 64
#: Cut-off of the kernel, in standard deviations.
DEFAULT_CUTOFF = 4.0
#: Standard deviation of the kernel, in working-map texels at the centre of a half.
DEFAULT_TEXELS_PER_SIGMA = 3.0
#: Sub-samples per texel side for the solid angles.
SOLID_ANGLE_SAMPLES = 4


@functools.lru_cache(maxsize=8)
def texel_solid_angles(size: int) -> np.ndarray:
    """Solid angle of every texel of the 2S × S map, counting only its part with s² + t² ≤ 1.

    Parameters
    ----------
    size : int
        S.

    Returns
    -------
    ndarray, float64, shape (S, 2S)
        Read-only; the halves are identical and the total is ≈ 4π.
    """
    size = int(size)
    m = SOLID_ANGLE_SAMPLES
    sub = (np.arange(size * m, dtype=np.float64) + 0.5) / (size * m) * 2.0 - 1.0
    q = sub[None, :] ** 2 + sub[:, None] ** 2
    # Jacobian of the paraboloid (stereographic) mapping: dΩ = 4 / (1 + q)² ds dt.
    jac = np.where(q <= 1.0, 4.0 / (1.0 + q) ** 2, 0.0) * (2.0 / (size * m)) ** 2
    half = jac.reshape(size, m, size, m).sum(axis=(1, 3))
    out = np.concatenate([half, half], axis=1)
    out.flags.writeable = False
    return out


def working_size(
    size: int, variance: float, *, texels_per_sigma: float | None = DEFAULT_TEXELS_PER_SIGMA
) -> int:
    """The map size the blur of ``variance`` runs at (see the module docstring).

    The largest S / 2^k (k ≥ 0, S divisible by 2^k, at least 8) whose centre
    texel pitch 4 / S_w leaves ``texels_per_sigma`` texels in one standard
    deviation; S itself when ``texels_per_sigma`` is None.
    """
    size = int(size)
    if texels_per_sigma is None or variance <= 0:
        return size
    sigma = math.sqrt(variance)
    need = 4.0 * texels_per_sigma / sigma
    work = size
    while work % 2 == 0 and work // 2 >= max(8.0, need):
        work //= 2
    return work


def _check(pmap: np.ndarray, variance: float) -> np.ndarray:
    pmap = np.asarray(pmap)
    if pmap.ndim != 3 or pmap.shape[1] != 2 * pmap.shape[0] or not 1 <= pmap.shape[2] <= 4:
        raise ValueError(
            f"blur_paraboloid: expected a dual paraboloid map of shape (S, 2S, C), C <= 4, got {pmap.shape}"
        )
    if not np.all(np.isfinite(pmap)):
        raise ValueError("blur_paraboloid: the map holds non-finite values")
    if not (np.isfinite(variance) and variance >= 0):
        raise ValueError(f"blur_paraboloid: variance must be finite and >= 0, got {variance}")
    return pmap


def _cut(variance: float, work: int, cutoff: float) -> tuple[float, float]:
    """Cut-off angle (≥ two centre pitches, ≤ π) and its squared chord."""
    angle = max(cutoff * math.sqrt(variance), 2.0 * 4.0 / work)
    if angle >= math.pi:
        return math.pi, 4.0 + 1e-3
    return angle, (2.0 * math.sin(angle / 2.0)) ** 2


def _downsample(pmap: np.ndarray, factor: int) -> tuple[np.ndarray, np.ndarray]:
    """Solid-angle-weighted block averages and the blocks' solid angles."""
    size = pmap.shape[0]
    omega = texel_solid_angles(size)
    if factor == 1:
        return pmap.astype(np.float64), np.array(omega)
    work = size // factor
    c = pmap.shape[2]

    def blocks(a: np.ndarray) -> np.ndarray:
        return a.reshape(work, factor, 2 * work, factor, *a.shape[2:]).sum(axis=(1, 3))

    weight = blocks(omega)
    total = blocks(pmap.astype(np.float64) * omega[..., None])
    value = np.divide(
        total, weight[..., None], out=np.zeros((work, 2 * work, c)), where=weight[..., None] > 0
    )
    return value, weight


#: Rings of working texels evaluated beyond each half's border, for the cubic taps.
PAD = 2


def _padded_directions(work: int) -> np.ndarray:
    """Directions of the working grid plus PAD rings beyond each half's border, (2, S_w+2PAD, S_w+2PAD, 3)."""
    k = np.arange(-PAD, work + PAD, dtype=np.float64)
    return np.stack(
        [conventions.half_texel_directions(k[None, :], k[:, None], work, back=back) for back in (False, True)]
    )


def _catmull_rom(t: np.ndarray) -> np.ndarray:
    """Catmull-Rom weights of the taps k0-1 .. k0+2 at fraction t, shape t.shape + (4,)."""
    t2, t3 = t * t, t * t * t
    return 0.5 * np.stack([-t3 + 2 * t2 - t, 3 * t3 - 5 * t2 + 2, -3 * t3 + 4 * t2 + t, t3 - t2], -1)


def _upsample(padded: np.ndarray, size: int) -> np.ndarray:
    """Cubic (Catmull-Rom) interpolation of padded working halves to the (S, 2S, C) map.

    Separable, half by half, in the texel grid: the working and the fine
    texel at the same (s, t) have the same direction.  Bilinear would cost
    ~1/(8 k²) of a feature's peak for σ = k working texels (1.4 % at k = 3);
    the cubic's error is O(k⁻⁴).
    """
    work = padded.shape[1] - 2 * PAD
    factor = size // work
    p = (np.arange(size, dtype=np.float64) + 0.5) / factor - 0.5 + PAD
    k0 = np.floor(p).astype(np.int64)
    w = _catmull_rom(p - k0)
    taps = k0[:, None] + np.arange(-1, 3)[None, :]
    halves = []
    for half in padded:
        rows = np.einsum("ik,ikxc->ixc", w, half[taps])
        halves.append(np.einsum("jk,ijkc->ijc", w, rows[:, taps]))
    return np.concatenate(halves, axis=1)


def _run_kernel(
    ctx: cl.Context,
    dirs: np.ndarray,
    value: np.ndarray,
    weight: np.ndarray,
    work: int,
    variance: float,
    cutoff: float,
) -> tuple[np.ndarray, np.ndarray]:
    """acc (n, 4) and norm (n,) of the kernel at directions ``dirs`` (n, 3)."""
    queue = get_queue(ctx)
    n = dirs.shape[0]
    out_dirs = np.zeros((n, 4), np.float32)
    out_dirs[:, :3] = dirs
    # Structure of arrays, (half, row, texel) with rows padded to a multiple of
    # 8 texels of zero solid angle: the kernel's inner loop runs on float8.
    stride = round_up(work, F8_LANES)
    planes = np.zeros((8, 2, work, stride), np.float32)

    def split(a: np.ndarray) -> np.ndarray:
        return np.stack([a[:, :work], a[:, work:]])

    src_dirs = conventions.paraboloid_directions(work)
    for axis in range(3):
        planes[axis, :, :, :work] = split(src_dirs[..., axis])
    planes[3, :, :, :work] = split(weight)
    for channel in range(value.shape[2]):
        planes[4 + channel, :, :, :work] = split(value[..., channel] * weight)
    angle, c2cut = _cut(variance, work, cutoff)
    acc = cl_array.empty(queue, (n, 4), np.float32)
    norm = cl_array.empty(queue, (n,), np.float32)
    inputs = [cl_array.to_device(queue, out_dirs)] + [cl_array.to_device(queue, plane) for plane in planes]
    get_kernel(ctx, "blur", "blur_directions")(
        queue,
        (round_up(n, LOCAL_SIZE),),
        (LOCAL_SIZE,),
        inputs[0].data,
        np.int32(n),
        *(a.data for a in inputs[1:]),
        np.int32(work),
        np.int32(stride // F8_LANES),
        np.float32(0.5 / variance),
        np.float32(c2cut),
        np.float32(math.cos(angle)),
        np.float32(math.sin(angle)),
        acc.data,
        norm.data,
    )
    return acc.get(), norm.get()


def blur_paraboloid(
    ctx: cl.Context,
    pmap: np.ndarray,
    *,
    variance: float,
    cutoff: float = DEFAULT_CUTOFF,
    texels_per_sigma: float | None = DEFAULT_TEXELS_PER_SIGMA,
) -> np.ndarray:
    """Convolve a dual paraboloid map with a spherical Gaussian, on OpenCL (paper §5, rougher).

    Parameters
    ----------
    ctx : pyopencl.Context
        The context to run on (:func:`clmatcap.opencl.device.get_context`).
    pmap : ndarray, shape (S, 2S, C), C ≤ 4
        Dual paraboloid map (layout of :mod:`clmatcap.conventions`), guard
        band included.
    variance : float
        Angular variance v of the Gaussian, rad² (the kernel is
        exp(-γ² / (2v)) in the angle γ).  0 returns a copy.
    cutoff : float
        Source texels beyond ``cutoff`` standard deviations are ignored.
    texels_per_sigma : float or None
        Standard deviation, in texels of the working map, below which the
        working map is not reduced further (module docstring); None: no
        reduction, the exact sum at full resolution.

    Returns
    -------
    ndarray, float32, shape (S, 2S, C)
        The blurred map, every texel (guard band included) holding the blur
        at its own direction, so it is seamless across the halves.
    """
    pmap = _check(pmap, variance)
    size, c = pmap.shape[0], pmap.shape[2]
    if variance == 0:
        return pmap.astype(np.float32, copy=True)
    work = working_size(size, variance, texels_per_sigma=texels_per_sigma)
    value, weight = _downsample(pmap, size // work)
    if work == size:
        dirs = conventions.paraboloid_directions(size).reshape(-1, 3)
    else:
        dirs = _padded_directions(work).reshape(-1, 3)
    acc, norm = _run_kernel(ctx, dirs, value, weight, work, variance, cutoff)
    ok = norm > 0
    out = np.divide(acc[:, :c], norm[:, None], out=np.zeros((norm.size, c), np.float32), where=ok[:, None])
    if work == size:
        # Variances far below a texel: every weight underflows, the texel keeps its value.
        out = out.reshape(size, 2 * size, c)
        out[~ok.reshape(size, 2 * size)] = pmap[~ok.reshape(size, 2 * size)]
        result = out
    else:
        padded = out.reshape(2, work + 2 * PAD, work + 2 * PAD, c)
        if not ok.all():
            raise RuntimeError("blur_paraboloid: empty kernel window on the reduced map")
        # The cubic may undershoot near a sharp feature: never below the working minimum
        # (non-negative maps stay so); no upper clamp, a peak between samples is real.
        result = np.maximum(_upsample(padded, size), padded.min(axis=(0, 1, 2)))
    log.debug(
        "blurred S=%d v=%.4g on S_w=%d (cut-off %.3f rad)",
        size,
        variance,
        work,
        _cut(variance, work, cutoff)[0],
    )
    return result.astype(np.float32)


def blur_reference(pmap: np.ndarray, *, variance: float, cutoff: float = DEFAULT_CUTOFF) -> np.ndarray:
    """Numpy twin of the kernel at full resolution: a dense sum, for small maps in tests.

    Same weights, solid angles and cut-off as :func:`blur_paraboloid` with
    ``texels_per_sigma=None``, in float64 with the exact arccos.
    """
    pmap = _check(pmap, variance)
    size, c = pmap.shape[0], pmap.shape[2]
    if variance == 0:
        return pmap.astype(np.float32, copy=True)
    dirs = conventions.paraboloid_directions(size).reshape(-1, 3)
    omega = texel_solid_angles(size).reshape(-1)
    values = pmap.reshape(-1, c).astype(np.float64)
    _, c2cut = _cut(variance, size, cutoff)
    out = np.empty((dirs.shape[0], c))
    for start in range(0, dirs.shape[0], 512):
        d = dirs[start : start + 512]
        c2 = ((d[:, None, :] - dirs[None, :, :]) ** 2).sum(-1)
        gamma = 2.0 * np.arcsin(np.clip(np.sqrt(c2) / 2.0, 0.0, 1.0))
        w = np.where(c2 <= c2cut, np.exp(-(gamma**2) / (2.0 * variance)), 0.0) * omega[None, :]
        norm = w.sum(1)
        own = values[start : start + 512]
        out[start : start + 512] = np.where(
            norm[:, None] > 0, (w @ values) / np.where(norm > 0, norm, 1.0)[:, None], own
        )
    return out.reshape(size, 2 * size, c).astype(np.float32)


def integrate(pmap: np.ndarray) -> np.ndarray:
    """Solid-angle-weighted integral of a map over the sphere, per channel (energy)."""
    pmap = np.asarray(pmap, dtype=np.float64)
    return np.tensordot(texel_solid_angles(pmap.shape[0]), pmap, axes=([0, 1], [0, 1]))
