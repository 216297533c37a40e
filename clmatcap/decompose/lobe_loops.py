"""The lobe fit's inner loops, compiled (numba).

:class:`clmatcap.decompose.lobes._Model` evaluates its lobes and their slopes
on (filter, light, sample) arrays of some 10⁴ values, and solves a
non-negative least-squares problem of at most eleven unknowns, hundreds of
times per fit.  As numpy expressions each of the twenty-odd products and sums
was a pass over all the values with a fresh temporary, and each step of the
active set a dozen calls on arrays of a few values: at these sizes the passes
and the calls cost more than the arithmetic.  Here each is one loop.

The per-sample arithmetic (:func:`lobe_cosines`, :func:`lobe_exponents`,
:func:`lobe_slopes`, :func:`amplitude_weighted`) is bit for bit numpy's: only
the four operations, comparisons and the square root, in the order of the
numpy expressions they replace (each docstring records its expression, and
``tests/test_lobes.py`` checks it with ``array_equal``), and numba contracts
nothing into fused multiply-adds without ``fastmath``.  The transcendental
functions (arccos, exp, sin, cos) and the Gram products (BLAS) stay in numpy.

The active set (:func:`active_set_nnls`) takes the same steps as its numpy
form did, with its own Gaussian elimination for the small solves instead of
LAPACK's, so its answers differ in the last bits: over the real set and the
bench files no fit's residual moved by more than 3·10⁻⁸ (relative), and one
ν moved along a valley the residual does not see (the README says which).

They are compiled as :func:`clmatcap.loops.compiled` says: a division by
zero gives an infinity, as in numpy, and the machine code is cached, so only
a first run compiles them (a few seconds, with the host stages' loops).
"""

from __future__ import annotations

import numpy as np

from clmatcap.loops import compiled


@compiled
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


@compiled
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


@compiled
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


@compiled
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


@compiled
def _solve_in_place(a, b) -> bool:
    """Solve a x = b by Gaussian elimination with partial pivoting, overwriting a and b (x in b).

    False, with a and b left partly reduced, where a pivot is exactly 0 (a singular matrix, as
    LAPACK's dgesv reports it).
    """
    n = a.shape[0]
    for c in range(n):
        p, best = c, abs(a[c, c])
        for r in range(c + 1, n):
            if abs(a[r, c]) > best:
                p, best = r, abs(a[r, c])
        if best == 0.0:
            return False
        if p != c:
            for k in range(n):
                a[c, k], a[p, k] = a[p, k], a[c, k]
            b[c], b[p] = b[p], b[c]
        for r in range(c + 1, n):
            f = a[r, c] / a[c, c]
            if f != 0.0:
                for k in range(c + 1, n):
                    a[r, k] -= f * a[c, k]
                b[r] -= f * b[c]
    for c in range(n - 1, -1, -1):
        acc = b[c]
        for k in range(c + 1, n):
            acc -= a[c, k] * b[k]
        b[c] = acc / a[c, c]
    return True


@compiled
def _solve_free(gram, rhs, free, ridge, x) -> bool:
    """x = the solution on the free columns (ridged), 0 elsewhere; False on a singular matrix."""
    idx = np.flatnonzero(free)
    k = idx.size
    sub = np.empty((k, k))
    y = np.empty(k)
    for i in range(k):
        y[i] = rhs[idx[i]]
        for j in range(k):
            sub[i, j] = gram[idx[i], idx[j]]
        sub[i, i] += ridge
    x[:] = 0.0
    if not _solve_in_place(sub, y):
        return False
    for i in range(k):
        x[idx[i]] = y[i]
    return True


@compiled
def _most_wanted(gram, rhs, free, x, limit) -> int:
    """The dropped column whose gradient rhs - gram x is largest and above ``limit``, or -1."""
    n = gram.shape[0]
    best, back = -np.inf, -1
    for i in range(n):
        if not free[i]:
            grad = rhs[i]
            for j in range(n):
                grad -= gram[i, j] * x[j]
            if grad > limit and grad > best:
                best, back = grad, i
    return back


@compiled
def active_set_nnls(gram, rhs, free, x):
    """min |A x - b|, x ≥ 0, on its normal equations (gram = AᵀA, rhs = Aᵀb), into x.

    The active set starts from ``free`` (bool, updated in place): solve for the free columns
    (with a ridge of 10⁻¹² of the mean diagonal), drop those that come out negative, and when
    none does, free the dropped column whose gradient most wants to grow (KKT), until none
    does; at most 2n + 1 steps.  Returns (ridge, solved): solved is False where a solve met a
    singular matrix.
    """
    n = gram.shape[0]
    trace, top = 0.0, 0.0
    for i in range(n):
        trace += gram[i, i]
        top = max(top, abs(rhs[i]))
    ridge = 1e-12 * max(trace / max(n, 1), 1e-300)
    limit = 1e-12 * max(top, 1e-300)
    x[:] = 0.0
    for _ in range(2 * n + 1):
        if not free.any():
            break
        if not _solve_free(gram, rhs, free, ridge, x):
            return ridge, False
        negative = x < 0.0
        if negative.any():
            free &= ~negative
            continue
        back = _most_wanted(gram, rhs, free, x, limit)
        if back < 0:
            break
        free[back] = True
    for i in range(n):
        x[i] = max(x[i], 0.0)
    return ridge, True


__all__ = ["active_set_nnls", "amplitude_weighted", "lobe_cosines", "lobe_exponents", "lobe_slopes"]
