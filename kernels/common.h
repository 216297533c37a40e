/* Conventions shared by every kernel; clmatcap/conventions.py is the Python twin,
 * and tests/test_conventions.py compiles each helper here and checks it against it.
 *
 * View space +x right, +y up, +z toward the viewer.  Pixel (i, j) of a disk
 * (cx, cy, r): u = (i + .5 - cx) / r, v = (cy - j - .5) / r, n = (u, v,
 * sqrt(1 - u² - v²)); only u² + v² < 1 is in the disk.  Warp with slope mu:
 * elevation (1 + mu) theta, same azimuth.  Dual paraboloid map 2S x S, front
 * (z >= 0) left, back right; s = (i + .5)/S*2 - 1, t = 1 - (j + .5)/S*2.
 *
 * PoCL inlines plain operators and __builtin_* but calls out of line for the
 * OpenCL built-ins (sqrt, fmax, dot, exp, ...): hot paths use the former, and
 * the float8 helpers (suffix 8) evaluate eight work items' worth of texels
 * with polynomials.  Those exist because PoCL's SLP pass pairs the x and y
 * halves of scalar code into 2-wide vectors, which then stops the work-item
 * loop from vectorising; a kernel written on float8 is vector code already.
 */
#ifndef CLMATCAP_COMMON_H
#define CLMATCAP_COMMON_H

#define PI_F 3.14159265358979323846f

/* No fused multiply-adds behind our back: the fast and the reference kernels
 * must round the same expressions the same way to agree bit for bit. */
#pragma OPENCL FP_CONTRACT OFF

typedef float8 f8;
typedef int8 i8;

inline float sqrt_f(float x) { return __builtin_sqrtf(x); }

/* ---- scalar ------------------------------------------------------------ */

/* Normal of pixel (i, j) (conventions.pixel_uv, uv_normal); returns 0 when
 * the pixel is outside the disk. */
inline int pixel_normal(int i, int j, float cx, float cy, float r, float3 *n)
{
    float u = ((float)i + 0.5f - cx) / r;
    float v = (cy - (float)j - 0.5f) / r;
    float rho2 = u * u + v * v;
    if (!(rho2 < 1.0f)) return 0;
    *n = (float3)(u, v, sqrt_f(1.0f - rho2));
    return 1;
}

/* Azimuth of a direction as a unit 2D vector; (1, 0) at the poles. */
inline float2 azimuth(float3 d)
{
    float rho = sqrt_f(d.x * d.x + d.y * d.y);
    return rho > 0.0f ? (float2)(d.x / rho, d.y / rho) : (float2)(1.0f, 0.0f);
}

/* conventions.warp: omega = rot(n, mu theta) about e2 x n, the direction at
 * elevation (1 + mu) theta with the azimuth of n; theta (from atan2, precise
 * near the pole where acos is not) goes to *theta_out.  Once per pixel: the
 * atan2, sin and cos built-ins are affordable there. */
inline float3 warp_normal(float3 n, float mu, float *theta_out)
{
    float rho = sqrt_f(n.x * n.x + n.y * n.y);
    float theta = atan2(rho, n.z);
    *theta_out = theta;
    float tw = (1.0f + mu) * theta;
    float s = sin(tw), c = cos(tw);
    float2 a = azimuth(n);
    return (float3)(s * a.x, s * a.y, c);
}

/* conventions.direction_to_paraboloid: continuous texel coordinates (x, y) of
 * a unit direction in the 2S x S map, texel (i, j) centred at (i + .5, j + .5). */
inline float2 direction_to_paraboloid(float3 d, int size)
{
    int front = d.z >= 0.0f;
    float denom = front ? 1.0f + d.z : 1.0f - d.z;
    float fs = (float)size;
    return (float2)((d.x / denom + 1.0f) * 0.5f * fs + (front ? 0.0f : fs), (1.0f - d.y / denom) * 0.5f * fs);
}

/* The cosine weight n_p . n_q of the paper's erosion and dilation (section 4.1),
 * always evaluated in this order so that every kernel rounds it identically. */
inline float pair_dot(float ax, float ay, float az, float bx, float by, float bz)
{
    return ax * bx + ay * by + az * bz;
}

/* ---- float8 ------------------------------------------------------------ */

inline f8 to_f8(i8 x) { return __builtin_convertvector(x, f8); }

/* floor(x) as integers, without the built-in. */
inline i8 floor_i8(f8 x)
{
    i8 k = __builtin_convertvector(x, i8);   /* truncation */
    return k + (to_f8(k) > x);               /* comparisons are -1 where true */
}

/* conventions.texel_directions: the directions of texels (i, j) of the 2S x S map. */
inline void paraboloid_direction8(i8 i, int j, int size, f8 *x, f8 *y, f8 *z)
{
    i8 back = i >= size;
    f8 s = (to_f8(back ? i - size : i) + 0.5f) / (float)size * 2.0f - 1.0f;
    float t = 1.0f - ((float)j + 0.5f) / (float)size * 2.0f;
    f8 q = s * s + t * t;
    f8 zz = 1.0f - q;
    *x = 2.0f * s / (1.0f + q);
    *y = 2.0f * t / (1.0f + q);
    *z = (back ? -zz : zz) / (1.0f + q);
}

/* atan(x) for x >= 0: Cephes' single-precision polynomial, reduced by
 * tan(pi/8) and tan(3pi/8); ~1e-7 relative. */
inline f8 atan_pos8(f8 x)
{
    i8 big = x > 2.414213562373095f, mid = x > 0.4142135623730950f;
    f8 y = big ? 0.5f * PI_F : (mid ? 0.25f * PI_F : 0.0f);
    x = big ? -1.0f / x : (mid ? (x - 1.0f) / (x + 1.0f) : x);
    f8 z = x * x;
    f8 p = ((8.05374449538e-2f * z - 1.38776856032e-1f) * z + 1.99777106478e-1f) * z - 3.33329491539e-1f;
    return y + (p * z * x + x);
}

/* Elevation theta = atan2(rho, z) in [0, pi] of directions with rho = |(x, y)|
 * (conventions.theta_phi), precise near both poles. */
inline f8 elevation8(f8 rho, f8 z)
{
    f8 az = z < 0.0f ? -z : z;
    i8 low = rho <= az;
    f8 a = atan_pos8(low ? rho / az : az / rho);
    f8 theta = low ? a : 0.5f * PI_F - a;
    return z < 0.0f ? PI_F - theta : theta;
}

/* sin and cos of x in [0, pi/2]: Cephes' polynomials on [0, pi/4], the upper
 * half by the complement. */
inline void sincos_quadrant8(f8 x, f8 *s, f8 *c)
{
    i8 lower = x <= 0.25f * PI_F;
    f8 a = lower ? x : 0.5f * PI_F - x;
    f8 z = a * a;
    f8 ps = (-1.9515295891e-4f * z + 8.3321608736e-3f) * z - 1.6666654611e-1f;
    f8 pc = (2.443315711809948e-5f * z - 1.388731625493765e-3f) * z + 4.166664568298827e-2f;
    f8 sa = ps * z * a + a;
    f8 ca = pc * z * z + (1.0f - 0.5f * z);
    *s = lower ? sa : ca;
    *c = lower ? ca : sa;
}

/* exp(-x) for x >= 0: 2^n 2^f with n = round(-x log2 e) (by the 1.5 2^23
 * magic number), |f| <= 1/2, and the degree-6 Taylor polynomial of 2^f (~1e-7
 * relative); 0 below 2^-125. */
inline f8 exp_neg8(f8 x)
{
    f8 t = -(x * 1.4426950408889634f);
    i8 under = t < -125.0f;
    t = under ? -125.0f : t;
    f8 big = t + 12582912.0f;
    i8 n = as_int8(big) - 0x4b400000;
    f8 f = t - (big - 12582912.0f);
    f8 g = f * 0.6931471805599453f;
    f8 p = 1.0f + g * (1.0f + g * (0.5f + g * (1.6666666666666666e-1f + g * (4.1666666666666664e-2f
           + g * (8.333333333333333e-3f + g * 1.388888888888889e-3f)))));
    f8 scale = as_float8((n + 127) << 23);
    return under ? 0.0f : p * scale;
}

/* sqrt by three Newton steps on 1/sqrt from the bit-level first guess; 0 -> 0. */
inline f8 sqrt8(f8 z)
{
    f8 r = as_float8((i8)0x5f3759df - (as_int8(z) >> 1));
    r = r * (1.5f - 0.5f * z * r * r);
    r = r * (1.5f - 0.5f * z * r * r);
    r = r * (1.5f - 0.5f * z * r * r);
    return z * r;
}

#endif
