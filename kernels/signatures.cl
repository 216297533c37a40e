/* Scale-space variance signatures (paper section 3.3, Eq. 5 and 6, Fig. 4).
 *
 * One work item computes the whole signature of one MatCap pixel, for every
 * window size and for both signals (the value R and its theta-derivative R').
 *
 * Inputs:  lum       luminance image, row-major height x width (linear light)
 *          disk      cx, cy, r (pixels); only taps inside the disk are read
 *          pixels    n_pixels (col, row) pairs
 *          eps       n_eps window half-widths epsilon (radians), increasing
 *          h         sample step along theta (radians); samples at t = n h,
 *                    |n| <= n_half, so n_half h >= the largest epsilon
 *          ch, sh    cos h, sin h (computed in double on the host)
 * Scratch: 2 * (2 n_half + 3) floats per pixel: the line of samples of R and
 *          of R' along theta through the pixel.
 * Output:  out[(p * N_OUT + q) * n_eps + k], q = 0: Var[R] (Eq. 6 corrected)
 *          of the value, 1: the same for R', 2: Var[R_eps] (windowed) of the
 *          value, 3: the same for R', 4: balance |sum W R'| / sum W |R'|,
 *          5: variation h sum W |R'| (the signal's weighted total variation
 *          in the window, in units of R: twice a peak's height, once an
 *          edge's rise), 6: centroid of W R (radians from the pixel), 7:
 *          centroid of the dominant-sign part of W R'.  Invalid entries
 *          (degenerate, too few samples) are NaN; 6 and 7 are NaN where 0
 *          and 1 are invalid.
 *
 * The line runs at fixed azimuth through the pixel; elevations below 0 are
 * the same great circle continued at phi + pi (the signed sine does that).
 * It stops at the first sample that has no in-disk tap: the rest of the
 * window is dropped.  The window is the truncated Gaussian of std eps/3 on
 * [-eps, eps]; each sample stands for a cell of width h and is weighted by
 * the part of its cell inside [-eps, eps], so signatures vary smoothly with
 * eps instead of jumping when a sample enters the window.
 */
#include "common.h"

/* Constants come from clmatcap/decompose/signatures.py as build options
 * (signature_program): the fewest samples a window needs, the rows per pixel
 * of the output, and the least balance of R' that holds a single edge. */
#if !defined(MIN_SAMPLES) || !defined(N_OUT) || !defined(DERIV_BALANCE)
#error "build signatures.cl with -DMIN_SAMPLES, -DN_OUT and -DDERIV_BALANCE (clmatcap.decompose.signatures)"
#endif

/* exp(-x) for 0 <= x < ~80, inline (the exp built-in is an out-of-line call
 * on PoCL): 2^y with y = -x log2(e) split into round(y) and a fraction in
 * [-.5, .5], whose 2^f is a degree-6 Taylor polynomial (relative error
 * below 2e-7).  A recurrence g *= q would need q = exp(-a) with a ~ 1e-6 for
 * the widest windows, which float32 holds to only ~1%. */
inline float exp_neg(float x)
{
    float y = -1.44269504f * x;
    float n = floor(y + 0.5f);
    float f = (y - n) * 0.69314718f;
    float p = __builtin_fmaf(f, 1.0f / 720.0f, 1.0f / 120.0f);
    p = __builtin_fmaf(p, f, 1.0f / 24.0f);
    p = __builtin_fmaf(p, f, 1.0f / 6.0f);
    p = __builtin_fmaf(p, f, 0.5f);
    p = __builtin_fmaf(p, f, 1.0f);
    p = __builtin_fmaf(p, f, 1.0f);
    return p * as_float(((int)n + 127) << 23);
}

/* Bilinear lookup that uses only taps inside the disk (renormalised);
 * returns 0 when no tap is usable. */
inline int bilinear_in_disk(__global const float *lum, int width, int height,
                            float cx, float cy, float r, float x, float y, float *value)
{
    float fx = x - 0.5f, fy = y - 0.5f;
    float x0f = floor(fx), y0f = floor(fy);
    int i0 = (int)x0f, j0 = (int)y0f;
    float ax = fx - x0f, ay = fy - y0f;
    float num = 0.0f, den = 0.0f;
    for (int dj = 0; dj < 2; ++dj) {
        int j = j0 + dj;
        float wy = dj ? ay : 1.0f - ay;
        if (j < 0 || j >= height) continue;
        float v = (cy - (float)j - 0.5f) / r;
        for (int di = 0; di < 2; ++di) {
            int i = i0 + di;
            float wx = di ? ax : 1.0f - ax;
            if (i < 0 || i >= width) continue;
            float u = ((float)i + 0.5f - cx) / r;
            if (!(u * u + v * v < 1.0f)) continue;
            float w = wx * wy;
            num += w * lum[j * width + i];
            den += w;
        }
    }
    if (!(den > 0.0f)) return 0;
    *value = num / den;
    return 1;
}

/* Eq. 6 from the product of Gaussians: Var[R] = Var[R_eps] Var[W] / (Var[W] - Var[R_eps]). */
inline float corrected_variance(float var_win, float var_w)
{
    return (var_win > 0.0f && var_win < var_w) ? var_win * var_w / (var_w - var_win) : NAN;
}

__kernel void signatures(__global const float *lum, const int width, const int height,
                         const float cx, const float cy, const float r,
                         __global const int *pixels, const int n_pixels,
                         __global const float *eps, const int n_eps,
                         const float h, const float ch, const float sh, const int n_half,
                         __global float *scratch, __global float *out)
{
    const int p = get_global_id(0);
    if (p >= n_pixels) return;
    const int line = 2 * n_half + 3;
    __global float *val = scratch + (size_t)p * 2 * line + n_half + 1;   /* val[n], |n| <= n_half + 1 */
    __global float *der = val + line;                                    /* der[n], |n| <= n_half */
    __global float *o = out + (size_t)p * N_OUT * n_eps;

    float3 n0;
    if (!pixel_normal(pixels[2 * p], pixels[2 * p + 1], cx, cy, r, &n0)) {
        for (int k = 0; k < N_OUT * n_eps; ++k) o[k] = NAN;
        return;
    }
    const float rho = sqrt_f(n0.x * n0.x + n0.y * n0.y);
    const float cp = rho > 0.0f ? n0.x / rho : 1.0f;
    const float sp = rho > 0.0f ? n0.y / rho : 0.0f;

    /* Sample R along theta, outward from the pixel in both directions; the
     * elevation is advanced by rotating (sin, cos) by +-h. */
    int n_lo = 0, n_hi = 0;
    for (int dir = -1; dir <= 1; dir += 2) {
        float s = rho, c = n0.z;
        int alive = 1;
        for (int m = (dir < 0 ? 1 : 0); m <= n_half + 1; ++m) {
            if (m > 0) {
                float s1 = s * ch + (float)dir * c * sh;
                c = c * ch - (float)dir * s * sh;
                s = s1;
            }
            float f = 0.0f;
            if (alive) {
                alive = c > 0.0f
                        && bilinear_in_disk(lum, width, height, cx, cy, r,
                                            cx + s * cp * r, cy - s * sp * r, &f);
                if (alive) { if (dir < 0) n_lo = -m; else n_hi = m; }
                else f = 0.0f;
            }
            val[dir * m] = f;
        }
    }
    /* R' by central differences where both neighbours are in the run. */
    const float inv2h = 0.5f / h;
    for (int m = -n_half; m <= n_half; ++m)
        der[m] = (m > n_lo && m < n_hi) ? (val[m + 1] - val[m - 1]) * inv2h : 0.0f;

    for (int k = 0; k < n_eps; ++k) {
        const float e = eps[k] / h + 0.5f;        /* sample n has a cell part inside iff n < e */
        int nk = (int)e;
        nk = nk < n_half ? nk : n_half;
        const float a = 4.5f * h * h / (eps[k] * eps[k]);   /* W(n) = exp(-n^2 h^2 / (2 (eps/3)^2)) */
        float w = e < 1.0f ? e : 1.0f;
        float s0 = w * val[0], s1 = 0.0f, s2 = 0.0f;
        /* R' split by sign: positive part p*, magnitude of the negative part q* */
        float p0 = w * (der[0] > 0.0f ? der[0] : 0.0f), p1 = 0.0f, p2 = 0.0f;
        float q0 = w * (der[0] < 0.0f ? -der[0] : 0.0f), q1 = 0.0f, q2 = 0.0f;
        for (int m = 1; m <= nk; ++m) {
            const float fm = (float)m;
            float frac = e - fm;
            frac = frac < 1.0f ? frac : 1.0f;
            w = exp_neg(a * fm * fm) * frac;
            const float wm = w * fm, wmm = wm * fm;
            const float vp = val[m], vm = val[-m];
            const float dp = der[m], dm = der[-m];
            const float pp = dp > 0.0f ? dp : 0.0f, pm = dm > 0.0f ? dm : 0.0f;
            const float qp = dp < 0.0f ? -dp : 0.0f, qm = dm < 0.0f ? -dm : 0.0f;
            s0 = __builtin_fmaf(w, vp + vm, s0);
            s1 = __builtin_fmaf(wm, vp - vm, s1);
            s2 = __builtin_fmaf(wmm, vp + vm, s2);
            p0 = __builtin_fmaf(w, pp + pm, p0);
            p1 = __builtin_fmaf(wm, pp - pm, p1);
            p2 = __builtin_fmaf(wmm, pp + pm, p2);
            q0 = __builtin_fmaf(w, qp + qm, q0);
            q1 = __builtin_fmaf(wm, qp - qm, q1);
            q2 = __builtin_fmaf(wmm, qp + qm, q2);
        }
        const float var_w = (eps[k] / 3.0f) * (eps[k] / 3.0f);
        const int lo = -nk > n_lo ? -nk : n_lo, hi = nk < n_hi ? nk : n_hi;
        const int dlo = -nk > n_lo + 1 ? -nk : n_lo + 1, dhi = nk < n_hi - 1 ? nk : n_hi - 1;

        float vwin = NAN, vcor = NAN, vmean = NAN;
        if (hi - lo + 1 >= MIN_SAMPLES && s0 > 0.0f) {
            float mean = s1 / s0;
            vwin = (s2 / s0 - mean * mean) * h * h;
            vcor = corrected_variance(vwin, var_w);
            if (!isnan(vcor)) vmean = mean * h;
        }
        const float tot = p0 + q0;
        const float balance = tot > 0.0f ? (p0 > q0 ? p0 - q0 : q0 - p0) / tot : 0.0f;
        float dwin = NAN, dcor = NAN, dmean = NAN;
        /* R' as a distribution: its dominant-sign part in the window (a
         * falling edge is a negative Gaussian); the other sign belongs to
         * other edges.  A window where the other sign holds more than 5 % of
         * the mass (balance < 0.9) holds no single edge: no variance. */
        if (dhi - dlo + 1 >= MIN_SAMPLES && tot > 0.0f && balance >= DERIV_BALANCE) {
            const int pos = p0 >= q0;
            const float m0 = pos ? p0 : q0, m1 = pos ? p1 : q1, m2 = pos ? p2 : q2;
            float mean = m1 / m0;
            dwin = (m2 / m0 - mean * mean) * h * h;
            dcor = corrected_variance(dwin, var_w);
            if (!isnan(dcor)) dmean = mean * h;
        }
        o[k] = vcor;
        o[n_eps + k] = dcor;
        o[2 * n_eps + k] = vwin;
        o[3 * n_eps + k] = dwin;
        o[4 * n_eps + k] = balance;
        o[5 * n_eps + k] = tot * h;
        o[6 * n_eps + k] = vmean;
        o[7 * n_eps + k] = dmean;
    }
}
