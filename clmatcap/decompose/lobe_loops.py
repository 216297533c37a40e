"""The lobe fit's per-sample arithmetic as single loops (numba), bit for bit numpy's.

:class:`clmatcap.decompose.lobes._Model` evaluates its lobes and their slopes
on (filter, light, sample) arrays of some 10⁴ values, hundreds of times per
fit.  Written as numpy expressions, each of the twenty-odd products and sums
is a pass over all of them with a fresh temporary; at that size the passes
cost more than the arithmetic.  Here each expression is one loop that reads
its inputs once.

Only the four basic operations, comparisons and the square root are done
here, in the order of the numpy expressions they replace (recorded in each
function's docstring, and checked in ``tests/test_lobes.py``), and numba
contracts nothing into fused multiply-adds without ``fastmath``: each value
is rounded as numpy rounds it, so the fit is the same, bit for bit.  The
transcendental functions (arccos, exp, sin, cos) stay in numpy, whose SIMD
versions are faster than scalar calls would be here; so do the reductions
and matrix products, whose summation order is BLAS's.

``error_model="numpy"``: a division by zero gives an infinity, as in numpy,
instead of raising.  ``cache=True`` keeps the compiled loops beside this
file (or in numba's cache folder), so only a first run compiles them
(about a second).
"""

from __future__ import annotations

import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def lobe_cosines(sin_t, cos_t, cos_d, sin_l, cos_l, out):
    """The cosine of the angle between each warped sample and each light, clipped to [-1, 1].

    ``out[f, k, n] = clip(sin_t[f, n] * (cos_d[k, n] * sin_l[k]) + cos_t[f, n] * cos_l[k], -1, 1)``,
    for sin_t, cos_t (F, N), cos_d (K, N), sin_l, cos_l (K,) and out (F, K, N).
    """
    nf, n = sin_t.shape
    nk = cos_d.shape[0]
    for f in range(nf):
        for k in range(nk):
            sl, cl = sin_l[k], cos_l[k]
            for i in range(n):
                v = sin_t[f, i] * (cos_d[k, i] * sl) + cos_t[f, i] * cl
                # np.clip: a NaN stays NaN
                if v < -1.0:
                    v = -1.0
                elif v > 1.0:
                    v = 1.0
                out[f, k, i] = v


@_jit
def lobe_exponents(ang, scale, out):
    """``out[f, k, n] = (ang[f, k, n] * ang[f, k, n]) * scale[f]``: the exponent of each lobe,
    for scale = -1 / (2 var) per filter (F,)."""
    nf, nk, n = ang.shape
    for f in range(nf):
        s = scale[f]
        for k in range(nk):
            for i in range(n):
                a = ang[f, k, i]
                out[f, k, i] = (a * a) * s


@_jit
def lobe_slopes(
    g, x, ang, var, sin_t, cos_t, dt, cos_d, sin_d, sin_l, cos_l, var_term, dnu_dz, d_nu, d_th, d_ph
):
    """The lobes' slopes in their filter's ν coordinate and their light's θ and φ (F, K, N each).

    For lobes g, their cosines x and angles ang (F, K, N), the filters' variances var (F,),
    the warp's sin_t, cos_t and dt (F, N), the lights' cos_d, sin_d (K, N) and sin_l, cos_l (K,),
    var_term = dvar / (2 var var) and dnu_dz (F,), as the numpy expressions::

        sin_a = sqrt(maximum(1 - x * x, 0))
        ratio = ang / sin_a where ang > 1e-4, else 1
        scale = g * ratio / var
        dx_nu = dt * (cos_t * (cos_d * sin_l) - sin_t * cos_l)
        dx_th = sin_t * (cos_d * cos_l) - cos_t * sin_l
        dx_ph = sin_t * (sin_d * sin_l)
        d_nu = (scale * dx_nu + g * (ang * ang) * var_term) * dnu_dz
        d_th = scale * dx_th
        d_ph = scale * dx_ph
    """
    nf, nk, n = g.shape
    for f in range(nf):
        v, vt, dz = var[f], var_term[f], dnu_dz[f]
        for k in range(nk):
            sl, cl = sin_l[k], cos_l[k]
            for i in range(n):
                xv, a, gv = x[f, k, i], ang[f, k, i], g[f, k, i]
                q = 1.0 - xv * xv
                if q < 0.0:  # np.maximum: a NaN stays NaN
                    q = 0.0
                ratio = a / np.sqrt(q) if a > 1e-4 else 1.0
                scale = gv * ratio / v
                st, ct, cd = sin_t[f, i], cos_t[f, i], cos_d[k, i]
                dx_nu = dt[f, i] * (ct * (cd * sl) - st * cl)
                dx_th = st * (cd * cl) - ct * sl
                dx_ph = st * (sin_d[k, i] * sl)
                d_nu[f, k, i] = (scale * dx_nu + gv * (a * a) * vt) * dz
                d_th[f, k, i] = scale * dx_th
                d_ph[f, k, i] = scale * dx_ph


@_jit
def amplitude_weighted(d_nu, d_th, d_ph, coef, out):
    """The slopes of the model (dA c, transposed): each lobe's slopes times its amplitude, summed.

    For slopes (F, K, N) and amplitudes coef (F, K), rows of out (F + 2K, N) as::

        out[:F] = (d_nu * coef[..., None]).sum(axis=1)        # a filter's ν: over its lights
        out[F::2] = (d_th * coef[..., None]).sum(axis=0)      # a light's θ: over the filters
        out[F + 1::2] = (d_ph * coef[..., None]).sum(axis=0)  # and its φ

    numpy sums over a middle or outer axis one slice after the other, as here.
    """
    nf, nk, n = d_nu.shape
    for f in range(nf):
        for i in range(n):
            acc = d_nu[f, 0, i] * coef[f, 0]
            for k in range(1, nk):
                acc = acc + d_nu[f, k, i] * coef[f, k]
            out[f, i] = acc
    for k in range(nk):
        for i in range(n):
            th = d_th[0, k, i] * coef[0, k]
            ph = d_ph[0, k, i] * coef[0, k]
            for f in range(1, nf):
                th = th + d_th[f, k, i] * coef[f, k]
                ph = ph + d_ph[f, k, i] * coef[f, k]
            out[nf + 2 * k, i] = th
            out[nf + 2 * k + 1, i] = ph


__all__ = ["amplitude_weighted", "lobe_cosines", "lobe_exponents", "lobe_slopes"]
