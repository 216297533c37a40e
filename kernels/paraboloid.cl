/* Unwarp a white-balanced MatCap component into a dual paraboloid map
 * (paper section 4.2, Fig. 9 left: inverse mapping, one texel at a time).
 *
 * One work item computes one texel (i, j) of the 2S x S map, guard band
 * (s^2 + t^2 > 1) included:
 *   omega = paraboloid_direction(i, j, S)                 (common.h)
 *   blind spot when omega.z < zmin, zmin = -sin(mu pi / 2): that is the
 *     unwarped elevation acos(omega.z) / (1 + mu) > pi / 2, without the acos
 *   n = direction at elevation atan2(|omega.xy|, omega.z) / (1 + mu) with
 *     the azimuth of omega: n = rot(omega, -mu theta) about e2 x omega
 *   colour = bilinear lookup of the component at n, over the four taps that
 *     are inside the disk and have a non-zero weight, the weights renormalised
 *     over those taps; no such tap: the texel is unknown.
 *
 * Inputs: component, H x W x 3 float32 (row-major, channels last), the disk
 * (cx, cy, r) in pixels, S, mu and zmin.  Outputs: pmap, S x 2S x 3 float32
 * (0 where unknown), and known, S x 2S uchar (1 = looked up, 0 = unknown).
 * The caller zeroes the pixels outside the disk, so a tap outside weighs 0
 * times a finite value.
 *
 * Written without branches or OpenCL maths built-ins (out-of-line calls on
 * PoCL, see STYLE.md): every work item does the same arithmetic, selects
 * with ?:, and loads clamped taps whose weight is zero when they are out.
 */
#include "common.h"

/* atan(x) for x >= 0, and sin, cos on [-pi/4, pi/4]: Cephes' single-precision
 * polynomials (atan reduced by tan(pi/8) and tan(3pi/8)), ~1e-7 relative. */
inline float atan_pos(float x)
{
    int big = x > 2.414213562373095f, mid = x > 0.4142135623730950f;
    float y = big ? 0.5f * PI_F : (mid ? 0.25f * PI_F : 0.0f);
    x = big ? -1.0f / x : (mid ? (x - 1.0f) / (x + 1.0f) : x);
    float z = x * x;
    float p = __builtin_fmaf(__builtin_fmaf(__builtin_fmaf(8.05374449538e-2f, z, -1.38776856032e-1f),
                                            z, 1.99777106478e-1f), z, -3.33329491539e-1f);
    return y + __builtin_fmaf(p * z, x, x);
}

inline float sin_quarter(float x)
{
    float z = x * x;
    float p = __builtin_fmaf(__builtin_fmaf(-1.9515295891e-4f, z, 8.3321608736e-3f), z, -1.6666654611e-1f);
    return __builtin_fmaf(p * z, x, x);
}

inline float cos_quarter(float x)
{
    float z = x * x;
    float p = __builtin_fmaf(__builtin_fmaf(2.443315711809948e-5f, z, -1.388731625493765e-3f),
                             z, 4.166664568298827e-2f);
    return __builtin_fmaf(p * z, z, __builtin_fmaf(-0.5f, z, 1.0f));
}

__kernel void unwarp_paraboloid(__global const float *component,
                                const int width, const int height,
                                const float cx, const float cy, const float r,
                                const int size, const float mu, const float zmin,
                                __global float *pmap, __global uchar *known)
{
    const int i = get_global_id(0);
    const int j = get_global_id(1);
    if (i >= 2 * size || j >= size) return;
    const int out = j * 2 * size + i;

    float3 w = paraboloid_direction(i, j, size);
    int seen = w.z >= zmin;                 /* not in the blind spot */
    /* Elevation as atan2(rho, z), precise near both poles (acos is not). */
    float rho = sqrt_f(w.x * w.x + w.y * w.y);
    float az = w.z < 0.0f ? -w.z : w.z;
    int low = rho <= az;
    float ratio = low ? rho / az : az / rho;
    float a = atan_pos(ratio);
    float theta_w = low ? a : 0.5f * PI_F - a;
    theta_w = w.z < 0.0f ? PI_F - theta_w : theta_w;
    float theta = theta_w / (1.0f + mu);    /* in [0, pi/2] where seen */
    int q = theta <= 0.25f * PI_F;         /* sin, cos by quadrant halves */
    float arg = q ? theta : 0.5f * PI_F - theta;
    float sa = sin_quarter(arg), ca = cos_quarter(arg);
    float st = q ? sa : ca, ct = q ? ca : sa;
    float inv_rho = rho > 0.0f ? 1.0f / rho : 0.0f;   /* azimuth (1, 0) at the poles */
    float cp = rho > 0.0f ? w.x * inv_rho : 1.0f;
    float sp = w.y * inv_rho;

    /* normal_to_pixel, then bilinear taps: pixel (i, j) is centred at (i + .5, j + .5). */
    float px = cx + st * cp * r, py = cy - st * sp * r;
    float x = px - 0.5f, y = py - 0.5f;
    int i0 = (int)x, j0 = (int)y;
    i0 -= (float)i0 > x;                    /* floor, without the built-in */
    j0 -= (float)j0 > y;
    float ax = x - (float)i0, ay = y - (float)j0;

    /* Disk membership of the four taps, u^2 + v^2 < 1 in pixel units. */
    float dx0 = (float)i0 + 0.5f - cx, dx1 = dx0 + 1.0f;
    float dy0 = cy - (float)j0 - 0.5f, dy1 = dy0 - 1.0f;
    float r2 = r * r;
    int in_i0 = (i0 >= 0) & (i0 < width), in_i1 = (i0 + 1 >= 0) & (i0 + 1 < width);
    int in_j0 = (j0 >= 0) & (j0 < height), in_j1 = (j0 + 1 >= 0) & (j0 + 1 < height);
    float w00 = (in_i0 & in_j0 & (dx0 * dx0 + dy0 * dy0 < r2)) ? (1.0f - ax) * (1.0f - ay) : 0.0f;
    float w10 = (in_i1 & in_j0 & (dx1 * dx1 + dy0 * dy0 < r2)) ? ax * (1.0f - ay) : 0.0f;
    float w01 = (in_i0 & in_j1 & (dx0 * dx0 + dy1 * dy1 < r2)) ? (1.0f - ax) * ay : 0.0f;
    float w11 = (in_i1 & in_j1 & (dx1 * dx1 + dy1 * dy1 < r2)) ? ax * ay : 0.0f;
    float wsum = w00 + w10 + w01 + w11;
    int ok = seen & (wsum > 0.0f);

    /* Clamped tap indices: every load is in bounds; out taps weigh 0. */
    int ic0 = i0 < 0 ? 0 : (i0 >= width ? width - 1 : i0);
    int ic1 = i0 + 1 < 0 ? 0 : (i0 + 1 >= width ? width - 1 : i0 + 1);
    int jc0 = j0 < 0 ? 0 : (j0 >= height ? height - 1 : j0);
    int jc1 = j0 + 1 < 0 ? 0 : (j0 + 1 >= height ? height - 1 : j0 + 1);
    int k00 = 3 * (jc0 * width + ic0), k10 = 3 * (jc0 * width + ic1);
    int k01 = 3 * (jc1 * width + ic0), k11 = 3 * (jc1 * width + ic1);
    float inv = ok ? 1.0f / wsum : 0.0f;
    w00 *= inv; w10 *= inv; w01 *= inv; w11 *= inv;
    pmap[3 * out] = w00 * component[k00] + w10 * component[k10] + w01 * component[k01] + w11 * component[k11];
    pmap[3 * out + 1] = w00 * component[k00 + 1] + w10 * component[k10 + 1] + w01 * component[k01 + 1] + w11 * component[k11 + 1];
    pmap[3 * out + 2] = w00 * component[k00 + 2] + w10 * component[k10 + 2] + w01 * component[k01 + 2] + w11 * component[k11 + 2];
    known[out] = ok;
}
