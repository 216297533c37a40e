/* Test harness for kernels/common.h (tests/test_conventions.py): each kernel
 * evaluates one family of helpers on inputs from the test and writes the
 * results as plain floats, for comparison with clmatcap/conventions.py.
 */
#include "common.h"

/* One pixel per work item: in-disk flag and normal of pixel (i, j). */
__kernel void check_pixel_normal(const int width, const float cx, const float cy, const float r,
                                 __global float *out)
{
    const int i = get_global_id(0), j = get_global_id(1);
    float3 n = (float3)(0.0f, 0.0f, 0.0f);
    int inside = pixel_normal(i, j, cx, cy, r, &n);
    __global float *o = out + 4 * (j * width + i);
    o[0] = (float)inside; o[1] = n.x; o[2] = n.y; o[3] = n.z;
}

/* One unit normal per work item: warp (and theta), azimuth, paraboloid
 * coordinates of the normal, and pair_dot of the normal with the warp. */
__kernel void check_directions(__global const float *dirs, const float mu, const int size,
                               __global float *out)
{
    const int k = get_global_id(0);
    float3 n = (float3)(dirs[3 * k], dirs[3 * k + 1], dirs[3 * k + 2]);
    float theta;
    float3 w = warp_normal(n, mu, &theta);
    float2 a = azimuth(n);
    float2 p = direction_to_paraboloid(n, size);
    __global float *o = out + 10 * k;
    o[0] = w.x; o[1] = w.y; o[2] = w.z; o[3] = theta;
    o[4] = a.x; o[5] = a.y; o[6] = p.x; o[7] = p.y;
    o[8] = pair_dot(n.x, n.y, n.z, w.x, w.y, w.z);
    o[9] = sqrt_f(n.x * n.x + n.y * n.y);
}

/* Eight texels of a map row per work item: their directions. */
__kernel void check_texels(const int size, const int stride8, __global float *out)
{
    const int g = get_global_id(0), j = get_global_id(1);
    f8 x, y, z;
    paraboloid_direction8((i8)(8 * g) + (i8)(0, 1, 2, 3, 4, 5, 6, 7), j, size, &x, &y, &z);
    __global float *o = out + 3 * (j * 8 * stride8 + 8 * g);
    vstore8(x, 0, o);
    vstore8(y, 1, o);
    vstore8(z, 2, o);
}

/* Eight values per work item through the float8 maths helpers. */
__kernel void check_maths8(__global const float *x, __global const float *y, __global float *out)
{
    const int g = get_global_id(0);
    f8 a = vload8(g, x), b = vload8(g, y);
    f8 s, c;
    sincos_quadrant8(a, &s, &c);
    __global float *o = out + 64 * g;
    vstore8(to_f8(floor_i8(b)), 0, o);
    vstore8(atan_pos8(a), 1, o);
    vstore8(elevation8(a, b), 2, o);
    vstore8(s, 3, o);
    vstore8(c, 4, o);
    vstore8(exp_neg8(a), 5, o);
    vstore8(sqrt8(a), 6, o);
    vstore8(exp_neg8(b * b), 7, o);
}

/* The lane count of f8, which the host sizes its buffers by (F8_LANES). */
__kernel void check_lanes(__global float *out)
{
    out[0] = (float)vec_step(f8);
}
