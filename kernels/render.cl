/* Render screen-space normals with a decomposition (paper section 5).
 *
 * One work item computes one output pixel (i, j):
 *   n      = the pixel's normal: computed from the disk (cx, cy, r) when
 *            `sphere` is 1 (a MatCap in the input's pixel convention), else
 *            read from `normals` (H x W x 3, renormalised) where `mask` is 1
 *   per layer L (low, high):
 *     omega  = warp_normal(n, mu_L) (common.h): elevation (1 + mu) theta, azimuth of n
 *     omega' = Q_L^-1 omega  (a light seen at d is seen at Q d afterwards)
 *     value  = seamless bilinear lookup of omega' in the layer's map
 *     energy = intensity_L * (alpha0_L + H_L(theta))   (Fig. 2, m0 = 0)
 *     colour += value * energy * texture_L(i, j)
 *   out(i, j) = (colour, 1); pixels outside the sphere or the mask are 0.
 *
 * Inputs: the two dual paraboloid maps (S_L x 2S_L x 3 float32 each), the
 * per-layer parameters (PARAMS floats each: mu, Q^-1 row-major (9), alpha0
 * (3), intensity, silhouette on, theta0, m1, alpha1, at the P_* indices that
 * clmatcap/edit/render.py passes as build options), optional screen-space
 * multipliers (H x W x 3, used when has_tex_L).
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

/* The layout of one layer's parameter block, from clmatcap/edit/render.py
 * (PARAM_DEFINES): build options, never defaults here. */
#if !defined(PARAMS) || !defined(P_MU) || !defined(P_QINV) || !defined(P_ALPHA0) || !defined(P_INTENSITY) \
    || !defined(P_SILHOUETTE) || !defined(P_THETA0) || !defined(P_M1) || !defined(P_ALPHA1)
#error "render.cl needs PARAMS and the P_* indices as build options (clmatcap.edit.render.PARAM_DEFINES)"
#endif

inline float3 texel(__global const float *pmap, int size, int offset, int ix, int iy)
{
    ix = ix < 0 ? 0 : (ix > size - 1 ? size - 1 : ix);
    iy = iy < 0 ? 0 : (iy > size - 1 ? size - 1 : iy);
    int k = (iy * 2 * size + ix + offset) * 3;
    return (float3)(pmap[k], pmap[k + 1], pmap[k + 2]);
}

/* conventions.paraboloid_lookup: bilinear in the direction's own half, taps
 * clamped to it (the guard band makes that seamless). */
inline float3 lookup(__global const float *pmap, int size, float3 d)
{
    float2 p = direction_to_paraboloid(d, size);
    int offset = d.z >= 0.0f ? 0 : size;
    float x = p.x - (float)offset - 0.5f;
    float y = p.y - 0.5f;
    /* x, y >= -0.5 (|s|, |t| <= 1 on a half): truncation of x + 1 is floor + 1 */
    float xf = (float)(int)(x + 1.0f) - 1.0f, yf = (float)(int)(y + 1.0f) - 1.0f;
    float fx = x - xf, fy = y - yf;
    int x0 = (int)xf, y0 = (int)yf;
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
    float3 w = warp_normal(n, p[P_MU], &theta);
    __global const float *qi = p + P_QINV;   /* Q^-1, row-major */
    float3 q = (float3)(qi[0] * w.x + qi[1] * w.y + qi[2] * w.z,
                        qi[3] * w.x + qi[4] * w.y + qi[5] * w.z,
                        qi[6] * w.x + qi[7] * w.y + qi[8] * w.z);
    float h = p[P_SILHOUETTE] > 0.0f ? hermite(theta, p[P_THETA0], p[P_M1], p[P_ALPHA1]) : 0.0f;
    __global const float *a0 = p + P_ALPHA0;
    float3 energy = (float3)(a0[0] + h, a0[1] + h, a0[2] + h) * p[P_INTENSITY];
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
