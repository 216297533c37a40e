/* Render screen-space normals with a decomposition (paper section 5).
 *
 * One work item computes one output pixel (i, j):
 *   n      = the pixel's normal: computed from the disk (cx, cy, r) when
 *            `sphere` is 1 (a MatCap in the input's pixel convention), else
 *            read from `normals` (H x W x 3, renormalised) where `mask` is 1
 *   per layer L (low, high):
 *     omega  = warp(n, mu_L): elevation (1 + mu) theta, azimuth of n
 *     omega' = Q_L^-1 omega  (a light seen at d is seen at Q d afterwards)
 *     value  = seamless bilinear lookup of omega' in the layer's map
 *     energy = intensity_L * (alpha0_L + H_L(theta))   (Fig. 2, m0 = 0)
 *     colour += value * energy * texture_L(i, j)
 *   out(i, j) = (colour, 1); pixels outside the sphere or the mask are 0.
 *
 * Inputs: the two dual paraboloid maps (S_L x 2S_L x 3 float32 each), the
 * per-layer parameters (PARAMS floats each, laid out as in clmatcap/render.py:
 * mu, Q^-1 row-major (9), alpha0 (3), intensity, silhouette on, theta0, m1,
 * alpha1), optional screen-space multipliers (H x W x 3, used when has_tex_L).
 * Output: H x W x 4 float32 linear RGBA.
 *
 * Lookup: z >= 0 reads the front half, z < 0 the back half; the four taps are
 * clamped to that half.  Near the half's circle they land on guard-band texels
 * (s^2 + t^2 > 1) that hold the directions across the seam (conventions), so
 * the interpolation is continuous there.  No OpenCL maths built-ins in the
 * per-tap work (PoCL calls them out of line, STYLE.md); atan2/sin/cos run
 * once per layer per pixel.
 */
#include "common.h"

#define PARAMS 20

/* warp with slope mu, elevation from atan2 (acos loses precision near the pole) */
inline float3 warp_precise(float3 n, float mu, float *theta_out)
{
    float rho = sqrt_f(n.x * n.x + n.y * n.y);
    float theta = atan2(rho, n.z);
    *theta_out = theta;
    float tw = (1.0f + mu) * theta;
    float s = sin(tw), c = cos(tw);
    float cp = rho > 0.0f ? n.x / rho : 1.0f;
    float sp = rho > 0.0f ? n.y / rho : 0.0f;
    return (float3)(s * cp, s * sp, c);
}

inline float3 texel(__global const float *pmap, int size, int offset, int ix, int iy)
{
    ix = ix < 0 ? 0 : (ix > size - 1 ? size - 1 : ix);
    iy = iy < 0 ? 0 : (iy > size - 1 ? size - 1 : iy);
    int k = (iy * 2 * size + ix + offset) * 3;
    return (float3)(pmap[k], pmap[k + 1], pmap[k + 2]);
}

inline float3 lookup(__global const float *pmap, int size, float3 d)
{
    int front = d.z >= 0.0f;
    float denom = front ? 1.0f + d.z : 1.0f - d.z;
    float fs = (float)size;
    float x = (d.x / denom + 1.0f) * 0.5f * fs - 0.5f;
    float y = (1.0f - d.y / denom) * 0.5f * fs - 0.5f;
    /* x, y >= -0.5 (|s|, |t| <= 1 on a half): truncation of x + 1 is floor + 1 */
    float xf = (float)(int)(x + 1.0f) - 1.0f, yf = (float)(int)(y + 1.0f) - 1.0f;
    float fx = x - xf, fy = y - yf;
    int x0 = (int)xf, y0 = (int)yf;
    int offset = front ? 0 : size;
    float3 a = texel(pmap, size, offset, x0, y0);
    float3 b = texel(pmap, size, offset, x0 + 1, y0);
    float3 c = texel(pmap, size, offset, x0, y0 + 1);
    float3 e = texel(pmap, size, offset, x0 + 1, y0 + 1);
    float3 top = a * (1.0f - fx) + b * fx;
    float3 bottom = c * (1.0f - fx) + e * fx;
    return top * (1.0f - fy) + bottom * fy;
}

/* The Hermite silhouette function of Fig. 2: 0 up to theta0, then the cubic
 * from (theta0, 0, slope m0 = 0) to (pi/2, alpha1, slope m1). */
inline float hermite(float theta, float theta0, float m1, float alpha1)
{
    float span = 0.5f * PI_F - theta0;
    if (theta <= theta0 || span <= 0.0f) return 0.0f;
    float t = (theta - theta0) / span;
    t = t > 1.0f ? 1.0f : t;
    float t2 = t * t, t3 = t2 * t;
    return alpha1 * (3.0f * t2 - 2.0f * t3) + m1 * span * (t3 - t2);
}

inline float3 shade_layer(__global const float *pmap, int size, __global const float *p, float3 n)
{
    float theta;
    float3 w = warp_precise(n, p[0], &theta);
    float3 q = (float3)(p[1] * w.x + p[2] * w.y + p[3] * w.z,
                        p[4] * w.x + p[5] * w.y + p[6] * w.z,
                        p[7] * w.x + p[8] * w.y + p[9] * w.z);
    float h = p[14] > 0.0f ? hermite(theta, p[15], p[16], p[17]) : 0.0f;
    float3 energy = (float3)(p[10] + h, p[11] + h, p[12] + h) * p[13];
    return lookup(pmap, size, q) * energy;
}

__kernel void render(__global const float *normals, __global const uchar *mask,
                     const int width, const int height, const int sphere,
                     const float cx, const float cy, const float r,
                     __global const float *pmap_low, const int size_low,
                     __global const float *pmap_high, const int size_high,
                     __global const float *params,
                     __global const float *tex_low, const int has_tex_low,
                     __global const float *tex_high, const int has_tex_high,
                     __global float *out)
{
    const int i = get_global_id(0);
    const int j = get_global_id(1);
    if (i >= width || j >= height) return;
    const int pix = j * width + i;
    float3 n = (float3)(0.0f, 0.0f, 1.0f);
    int inside;
    if (sphere) {
        inside = pixel_normal(i, j, cx, cy, r, &n);
    } else {
        float3 m = (float3)(normals[3 * pix], normals[3 * pix + 1], normals[3 * pix + 2]);
        float len = sqrt_f(m.x * m.x + m.y * m.y + m.z * m.z);
        inside = mask[pix] != 0 && len > 0.0f;
        n = inside ? m / len : n;
    }
    if (!inside) {
        out[4 * pix] = 0.0f; out[4 * pix + 1] = 0.0f; out[4 * pix + 2] = 0.0f; out[4 * pix + 3] = 0.0f;
        return;
    }
    float3 lo = shade_layer(pmap_low, size_low, params, n);
    float3 hi = shade_layer(pmap_high, size_high, params + PARAMS, n);
    if (has_tex_low) lo *= (float3)(tex_low[3 * pix], tex_low[3 * pix + 1], tex_low[3 * pix + 2]);
    if (has_tex_high) hi *= (float3)(tex_high[3 * pix], tex_high[3 * pix + 1], tex_high[3 * pix + 2]);
    float3 c = lo + hi;
    out[4 * pix] = c.x; out[4 * pix + 1] = c.y; out[4 * pix + 2] = c.z; out[4 * pix + 3] = 1.0f;
}
