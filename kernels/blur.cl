/* Spherical Gaussian blur of a dual paraboloid map (paper section 5,
 * "rougher": blur the map on the sphere, not its pixels in the plane).
 *
 * One work item computes one output direction d = out_dirs[k].xyz:
 *   acc[k]  = sum_e w(d, e) v[e]    (v = solid angle x value, premultiplied)
 *   norm[k] = sum_e w(d, e) om[e]   (om = solid angle of texel e)
 * over the source texels e of BOTH halves (so the blur is seamless) whose
 * centre direction e = (gx, gy, gz)[e] is within the cut-off angle c of d:
 * chord^2 |d - e|^2 <= c2cut.  w = exp(-gamma^2 / (2 v)), gamma the angle
 * between d and e (the Gaussian in angle of clmatcap.validation.synth), gamma^2
 * from the squared chord by Cephes' acos split and exp by common.h's exp_neg8,
 * all inlined polynomials on float8 (no OpenCL built-ins in the loop, STYLE.md).
 *
 * Only the bounding box of the cap's image in each half is visited: a half
 * is the stereographic projection from the opposite pole, which maps the cap
 * (angle alpha from the half's pole, radius c) to the disc with diameter
 * tan((alpha - c)/2) .. tan((alpha + c)/2) along the azimuth of d; a cap that
 * holds the projection pole (alpha + c >= pi) visits the whole half.
 *
 * The source is in structure-of-arrays form, each half's rows padded to
 * stride8 * 8 texels (padding has solid angle 0), so the inner loop runs on
 * float8 vectors of 8 neighbouring texels of a row.
 *
 * Inputs: out_dirs (n_out float4), gx, gy, gz (texel centre directions), om
 * (solid angles), v0..v3 (solid angle x channel value), each (2 size rows of
 * stride8 float8, front half's rows first), size, stride8, inv_two_var =
 * 1 / (2 v), c2cut, cos_cut, sin_cut.
 * Outputs: acc (n_out float4), norm (n_out float); the caller divides.
 */
#include "common.h"

/* asin(x) / x - 1 as a polynomial in z = x^2 for |x| <= 1/2: Cephes' asinf. */
inline f8 asin_poly(f8 z)
{
    return ((((4.2163199048e-2f * z + 2.4181311049e-2f) * z + 4.5470025998e-2f) * z
             + 7.4953002686e-2f) * z + 1.6666752422e-1f) * z;
}

/* gamma^2 for the squared chord c2 = |d - e|^2 = 2 - 2 cos(gamma), by Cephes'
 * acosf split: cos >= 1/2 (c2 <= 1): gamma = 2 asin(sqrt(c2) / 2), squared
 * without a square root; wide cut-offs (wide != 0, uniform) also take
 * |cos| < 1/2: pi/2 - asin(cos), and cos <= -1/2: pi - 2 asin(sqrt((1 + cos) / 2)). */
inline f8 angle2(f8 c2, int wide)
{
    f8 z = 0.25f * c2;
    f8 k = 1.0f + asin_poly(z);
    f8 g2 = c2 * k * k;
    if (wide) {
        f8 x = 1.0f - 0.5f * c2;
        f8 gm = 0.5f * PI_F - (x + x * asin_poly(x * x));
        f8 zz = 0.5f * (1.0f + x);
        zz = zz < 0.0f ? 0.0f : zz;
        f8 y = sqrt8(zz);
        f8 gl = PI_F - 2.0f * (y + y * asin_poly(zz));
        f8 g = x < -0.5f ? gl : gm;
        g2 = x > 0.5f ? g2 : g * g;
    }
    return g2;
}

/* Inclusive texel box (i0, i1, j0, j1) of a half holding every texel centre
 * within angle c of d, given cos, sin of the angle alpha between d and the
 * half's pole and the azimuth (ax, ay) of d. */
inline int4 cap_box(float ca, float sa, float ax, float ay, float cc, float sc, int size)
{
    float sin_hi = sa * cc + ca * sc;   /* sin(alpha + c) */
    float cos_hi = ca * cc - sa * sc;
    float sin_lo = sa * cc - ca * sc;   /* sin(alpha - c), < 0 when c > alpha */
    float cos_lo = ca * cc + sa * sc;
    if (sin_hi < 1e-4f)   /* alpha + c >= pi (or within 1e-4 of it) */
        return (int4)(0, size - 1, 0, size - 1);
    float r_hi = sin_hi / (1.0f + cos_hi);
    float r_lo = sin_lo / (1.0f + cos_lo);
    float m = 0.5f * (r_lo + r_hi), rad = 0.5f * (r_hi - r_lo);
    float cs = m * ax, ct = m * ay, h = 0.5f * (float)size;
    /* texel centre i: s = (i + .5) / h - 1; t = 1 - (j + .5) / h; one texel of slack */
    float fi0 = (cs - rad + 1.0f) * h - 1.5f, fi1 = (cs + rad + 1.0f) * h + 0.5f;
    float fj0 = (1.0f - ct - rad) * h - 1.5f, fj1 = (1.0f - ct + rad) * h + 0.5f;
    float top = (float)(size - 1);
    /* written so that a NaN (inf * 0 when the cap nearly holds the pole)
     * widens the box to the whole half instead of indexing out of it */
    fi0 = fi0 >= 0.0f ? (fi0 <= top ? fi0 : top + 1.0f) : 0.0f;
    fj0 = fj0 >= 0.0f ? (fj0 <= top ? fj0 : top + 1.0f) : 0.0f;
    fi1 = fi1 <= top ? (fi1 >= -1.0f ? fi1 : -1.0f) : top;
    fj1 = fj1 <= top ? (fj1 >= -1.0f ? fj1 : -1.0f) : top;
    return (int4)((int)fi0, (int)fi1, (int)fj0, (int)fj1);
}

__kernel void blur_directions(__global const float4 *out_dirs, const int n_out,
                              __global const f8 *gx, __global const f8 *gy,
                              __global const f8 *gz, __global const f8 *om,
                              __global const f8 *v0, __global const f8 *v1,
                              __global const f8 *v2, __global const f8 *v3,
                              const int size, const int stride8, const float inv_two_var,
                              const float c2cut, const float cos_cut, const float sin_cut,
                              __global float4 *acc, __global float *norm)
{
    int k = get_global_id(0);
    if (k >= n_out) return;
    float4 d = out_dirs[k];
    float rho = sqrt_f(d.x * d.x + d.y * d.y);
    float2 az = azimuth(d.xyz);
    int wide = c2cut > 1.0f;
    f8 a0 = 0.0f, a1 = 0.0f, a2 = 0.0f, a3 = 0.0f, an = 0.0f;
    for (int hb = 0; hb < 2; ++hb) {
        /* front: pole +z, alpha = theta; back: pole -z, alpha = pi - theta */
        float ca = hb ? -d.z : d.z;
        int4 box = cap_box(ca, rho, az.x, az.y, cos_cut, sin_cut, size);
        int last = box.y >> 3;
        for (int j = box.z; j <= box.w; ++j) {
            int row = (hb * size + j) * stride8;
            for (int i = box.x >> 3; i <= last; ++i) {
                int e = row + i;
                f8 dx = gx[e] - d.x, dy = gy[e] - d.y, dz = gz[e] - d.z;
                f8 c2 = dx * dx + dy * dy + dz * dz;
                f8 w = exp_neg8(angle2(c2, wide) * inv_two_var);
                w = c2 <= c2cut ? w : 0.0f;
                a0 += w * v0[e];
                a1 += w * v1[e];
                a2 += w * v2[e];
                a3 += w * v3[e];
                an += w * om[e];
            }
        }
    }
    acc[k] = (float4)(a0.s0 + a0.s1 + a0.s2 + a0.s3 + a0.s4 + a0.s5 + a0.s6 + a0.s7,
                      a1.s0 + a1.s1 + a1.s2 + a1.s3 + a1.s4 + a1.s5 + a1.s6 + a1.s7,
                      a2.s0 + a2.s1 + a2.s2 + a2.s3 + a2.s4 + a2.s5 + a2.s6 + a2.s7,
                      a3.s0 + a3.s1 + a3.s2 + a3.s3 + a3.s4 + a3.s5 + a3.s6 + a3.s7);
    norm[k] = an.s0 + an.s1 + an.s2 + an.s3 + an.s4 + an.s5 + an.s6 + an.s7;
}
