/* Unwarp a white-balanced MatCap component into a dual paraboloid map
 * (paper section 4.2, Fig. 9 left: inverse mapping, one texel at a time).
 *
 * One work item computes the eight texels (8g .. 8g + 7, j) of a row of the
 * 2S x S map, guard band (s^2 + t^2 > 1) included, in float8 lanes:
 *   omega = paraboloid_direction8(i, j, S)                (common.h)
 *   blind spot when omega.z < zmin, zmin = -sin(mu pi / 2): that is the
 *     unwarped elevation acos(omega.z) / (1 + mu) > pi / 2, without the acos
 *   n = direction at elevation atan2(|omega.xy|, omega.z) / (1 + mu) with
 *     the azimuth of omega: n = rot(omega, -mu theta) about e2 x omega
 *   colour = bilinear lookup of the component at n, over the four taps that
 *     are inside the disk and have a non-zero weight, the weights renormalised
 *     over those taps; no such tap: the texel is unknown.  A tap that holds
 *     NaN (an untrusted pixel, poisoned by the caller) makes the texel unknown.
 *
 * Inputs: component, 3 planes of H x W float32 (plane c = channel c), the
 * disk (cx, cy, r) in pixels, S, mu, zmin, and stride8, the work items per
 * map row (rows are 8 stride8 texels long; texels past 2S are padding).
 * Outputs: pmap, S x 8 stride8 x 3 float32 (0 where unknown), and known,
 * S x 8 stride8 uchar (1 = looked up, 0 = unknown).  The caller zeroes the
 * pixels outside the disk, so a tap outside weighs 0 times a finite value.
 *
 * Written on float8 with the polynomial helpers of common.h and no OpenCL
 * maths built-ins (out-of-line calls on PoCL, see STYLE.md): every lane does
 * the same arithmetic, selects with ?:, and loads clamped taps whose weight
 * is zero when they are out.
 */
#include "common.h"

/* The eight values of one plane at the tap indices k. */
#define GATHER(c, k) ((f8)((c)[(k).s0], (c)[(k).s1], (c)[(k).s2], (c)[(k).s3], \
                           (c)[(k).s4], (c)[(k).s5], (c)[(k).s6], (c)[(k).s7]))

__kernel void unwarp_paraboloid(__global const float *component,
                                const int width, const int height,
                                const float cx, const float cy, const float r,
                                const int size, const float mu, const float zmin,
                                const int stride8,
                                __global float *pmap, __global uchar *known)
{
    const int g = get_global_id(0);
    const int j = get_global_id(1);
    if (g >= stride8 || j >= size) return;

    f8 wx, wy, wz;
    paraboloid_direction8((i8)(8 * g) + (i8)(0, 1, 2, 3, 4, 5, 6, 7), j, size, &wx, &wy, &wz);
    i8 seen = wz >= zmin;                    /* not in the blind spot */
    f8 rho = sqrt8(wx * wx + wy * wy);
    f8 theta = elevation8(rho, wz) / (1.0f + mu);   /* in [0, pi/2] where seen */
    f8 st, ct;
    sincos_quadrant8(theta, &st, &ct);
    f8 inv_rho = rho > 0.0f ? 1.0f / rho : 0.0f;    /* azimuth (1, 0) at the poles */
    f8 cp = rho > 0.0f ? wx * inv_rho : 1.0f;
    f8 sp = wy * inv_rho;

    /* normal_to_pixel, then bilinear taps: pixel (i, j) is centred at (i + .5, j + .5). */
    f8 x = cx + st * cp * r - 0.5f, y = cy - st * sp * r - 0.5f;
    i8 i0 = floor_i8(x), j0 = floor_i8(y);
    f8 ax = x - to_f8(i0), ay = y - to_f8(j0);

    /* Disk membership of the four taps, u^2 + v^2 < 1 in pixel units. */
    f8 dx0 = to_f8(i0) + 0.5f - cx, dx1 = dx0 + 1.0f;
    f8 dy0 = cy - to_f8(j0) - 0.5f, dy1 = dy0 - 1.0f;
    float r2 = r * r;
    i8 in_i0 = (i0 >= 0) & (i0 < width), in_i1 = (i0 + 1 >= 0) & (i0 + 1 < width);
    i8 in_j0 = (j0 >= 0) & (j0 < height), in_j1 = (j0 + 1 >= 0) & (j0 + 1 < height);
    f8 w00 = (in_i0 & in_j0 & (dx0 * dx0 + dy0 * dy0 < r2)) ? (1.0f - ax) * (1.0f - ay) : 0.0f;
    f8 w10 = (in_i1 & in_j0 & (dx1 * dx1 + dy0 * dy0 < r2)) ? ax * (1.0f - ay) : 0.0f;
    f8 w01 = (in_i0 & in_j1 & (dx0 * dx0 + dy1 * dy1 < r2)) ? (1.0f - ax) * ay : 0.0f;
    f8 w11 = (in_i1 & in_j1 & (dx1 * dx1 + dy1 * dy1 < r2)) ? ax * ay : 0.0f;
    f8 wsum = w00 + w10 + w01 + w11;
    i8 ok = seen & (wsum > 0.0f);

    /* Clamped tap indices: every load is in bounds; out taps weigh 0. */
    i8 ic0 = i0 < 0 ? 0 : (i0 >= width ? width - 1 : i0);
    i8 ic1 = i0 + 1 < 0 ? 0 : (i0 + 1 >= width ? width - 1 : i0 + 1);
    i8 jc0 = j0 < 0 ? 0 : (j0 >= height ? height - 1 : j0);
    i8 jc1 = j0 + 1 < 0 ? 0 : (j0 + 1 >= height ? height - 1 : j0 + 1);
    i8 k00 = jc0 * width + ic0, k10 = jc0 * width + ic1;
    i8 k01 = jc1 * width + ic0, k11 = jc1 * width + ic1;
    f8 inv = ok ? 1.0f / wsum : 0.0f;
    w00 *= inv; w10 *= inv; w01 *= inv; w11 *= inv;
    const int plane = width * height;
    __global const float *c0 = component, *c1 = component + plane, *c2 = component + 2 * plane;
    f8 p0 = w00 * GATHER(c0, k00) + w10 * GATHER(c0, k10) + w01 * GATHER(c0, k01) + w11 * GATHER(c0, k11);
    f8 p1 = w00 * GATHER(c1, k00) + w10 * GATHER(c1, k10) + w01 * GATHER(c1, k01) + w11 * GATHER(c1, k11);
    f8 p2 = w00 * GATHER(c2, k00) + w10 * GATHER(c2, k10) + w01 * GATHER(c2, k01) + w11 * GATHER(c2, k11);
    ok = ok & (p0 == p0) & (p1 == p1) & (p2 == p2);   /* NaN: a poisoned tap */
    p0 = ok ? p0 : 0.0f;
    p1 = ok ? p1 : 0.0f;
    p2 = ok ? p2 : 0.0f;

    const int first = j * 8 * stride8 + 8 * g;
    __global float *o = pmap + 3 * first;
    o[0] = p0.s0;  o[1] = p1.s0;  o[2] = p2.s0;  o[3] = p0.s1;  o[4] = p1.s1;  o[5] = p2.s1;
    o[6] = p0.s2;  o[7] = p1.s2;  o[8] = p2.s2;  o[9] = p0.s3;  o[10] = p1.s3; o[11] = p2.s3;
    o[12] = p0.s4; o[13] = p1.s4; o[14] = p2.s4; o[15] = p0.s5; o[16] = p1.s5; o[17] = p2.s5;
    o[18] = p0.s6; o[19] = p1.s6; o[20] = p2.s6; o[21] = p0.s7; o[22] = p1.s7; o[23] = p2.s7;
    __global uchar *kn = known + first;
    kn[0] = ok.s0 != 0; kn[1] = ok.s1 != 0; kn[2] = ok.s2 != 0; kn[3] = ok.s3 != 0;
    kn[4] = ok.s4 != 0; kn[5] = ok.s5 != 0; kn[6] = ok.s6 != 0; kn[7] = ok.s7 != 0;
}
