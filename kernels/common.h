/* Conventions shared by every kernel; clmatcap/conventions.py is the Python twin.
 *
 * View space +x right, +y up, +z toward the viewer.  Pixel (i, j) of a disk
 * (cx, cy, r): u = (i + .5 - cx) / r, v = (cy - j - .5) / r, n = (u, v,
 * sqrt(1 - u² - v²)); only u² + v² < 1 is in the disk.  Warp with slope mu:
 * elevation (1 + mu) theta, same azimuth.  Dual paraboloid map 2S x S, front
 * (z >= 0) left, back right; s = (i + .5)/S*2 - 1, t = 1 - (j + .5)/S*2.
 *
 * PoCL inlines plain operators and __builtin_* but calls out of line for the
 * OpenCL built-ins (sqrt, fmax, dot, ...): hot paths use the former.
 */
#ifndef CLMATCAP_COMMON_H
#define CLMATCAP_COMMON_H

#define PI_F 3.14159265358979323846f

/* No fused multiply-adds behind our back: the fast and the reference kernels
 * must round the same expressions the same way to agree bit for bit. */
#pragma OPENCL FP_CONTRACT OFF

inline float sqrt_f(float x) { return __builtin_sqrtf(x); }

/* Normal of pixel (i, j); returns 0 when the pixel is outside the disk. */
inline int pixel_normal(int i, int j, float cx, float cy, float r, float3 *n)
{
    float u = ((float)i + 0.5f - cx) / r;
    float v = (cy - (float)j - 0.5f) / r;
    float rho2 = u * u + v * v;
    if (!(rho2 < 1.0f)) return 0;
    *n = (float3)(u, v, sqrt_f(1.0f - rho2));
    return 1;
}

/* Continuous pixel coordinates of a normal (pixel centres at +.5). */
inline float2 normal_to_pixel(float3 n, float cx, float cy, float r)
{
    return (float2)(cx + n.x * r, cy - n.y * r);
}

/* Direction at elevation theta and azimuth given by the unit vector (cp, sp). */
inline float3 from_elevation(float theta, float cp, float sp)
{
    float s = sin(theta);
    return (float3)(s * cp, s * sp, cos(theta));
}

/* Azimuth of a direction as a unit 2D vector; (1, 0) at the poles. */
inline float2 azimuth(float3 d)
{
    float rho = sqrt_f(d.x * d.x + d.y * d.y);
    return rho > 0.0f ? (float2)(d.x / rho, d.y / rho) : (float2)(1.0f, 0.0f);
}

inline float elevation(float3 d)
{
    return acos(d.z < -1.0f ? -1.0f : (d.z > 1.0f ? 1.0f : d.z));
}

/* omega = rot(n, mu theta) about e2 x n. */
inline float3 warp_normal(float3 n, float mu)
{
    float2 a = azimuth(n);
    return from_elevation((1.0f + mu) * elevation(n), a.x, a.y);
}

/* Direction of texel (i, j) of the 2S x S dual paraboloid map. */
inline float3 paraboloid_direction(int i, int j, int size)
{
    int back = i >= size;
    int ih = back ? i - size : i;
    float s = ((float)ih + 0.5f) / (float)size * 2.0f - 1.0f;
    float t = 1.0f - ((float)j + 0.5f) / (float)size * 2.0f;
    float q = s * s + t * t;
    float z = 1.0f - q;
    return (float3)(2.0f * s, 2.0f * t, back ? -z : z) / (1.0f + q);
}

/* Continuous texel coordinates of a direction in the 2S x S map. */
inline float2 direction_to_paraboloid(float3 d, int size)
{
    int front = d.z >= 0.0f;
    float denom = front ? 1.0f + d.z : 1.0f - d.z;
    float s = d.x / denom, t = d.y / denom;
    float fs = (float)size;
    return (float2)((s + 1.0f) * 0.5f * fs + (front ? 0.0f : fs), (1.0f - t) * 0.5f * fs);
}

/* The cosine weight n_p . n_q of the paper's erosion and dilation (section 4.1),
 * always evaluated in this order so that every kernel rounds it identically. */
inline float pair_dot(float ax, float ay, float az, float bx, float by, float bz)
{
    return ax * bx + ay * by + az * bz;
}

#endif
