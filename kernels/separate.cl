/* Hemispherical erosion and dilation of a MatCap (paper section 4.1).
 *
 *   erode(p)  = min_{q : n_p.n_q > 0} v_q / (n_p . n_q)
 *   dilate(p) = max_{q : n_p.n_q > 0} v_q * (n_p . n_q)
 *
 * per colour channel, over every disk pixel q.  Built twice: -DDILATE=1 gives
 * the dilation, -DDILATE=0 the erosion.  Disk pixels come as a compact list
 * (structure of arrays nx, ny, nz; values v[c * m + q] for channel c) in
 * block-major order: block k holds the pixels start[k] .. start[k] + count[k].
 *
 * Values are >= 0 (the caller clamps), so for the dilation a pair with
 * n_p.n_q <= 0 contributes v_q * (n_p.n_q) <= 0 <= the self term and needs no
 * test; the erosion must skip such pairs.
 *
 * Two ways to evaluate the same definition:
 *  - morph_reference: one work item per query pixel, all m pixels: O(m^2).
 *  - block_stats / super_stats / block_candidates / dilate_blocks: exact
 *    branch and bound over 8 x 8 blocks of pixels (and 4 x 4 super-blocks of
 *    blocks).  Each block has a cone (centre c, angle beta) bounding its
 *    normals and per-channel extreme values, so for a query block T and a
 *    source block N the value any pair can reach is bounded by the extreme
 *    value and the smallest possible angle between the cones.  A bound every
 *    pixel of T is sure to reach (the extreme pixel of some block, at the
 *    largest angle it can be from T) prunes the blocks that cannot beat it;
 *    the survivors are evaluated exactly, by the same products as the
 *    reference, so both agree to float rounding.
 */
#include "common.h"

#ifndef DILATE
#error "build with -DDILATE=0 (erosion) or -DDILATE=1 (dilation)"
#endif

#define INF_F __builtin_inff()

#if DILATE
#define START_VALUE (-INF_F)
/* dilate: keep the largest v * d */
#define ACCUMULATE(r, v, d) { float t_ = (v) * (d); r = t_ > r ? t_ : r; }
#else
#define START_VALUE INF_F
/* erode: keep the smallest v / d over pairs in the same hemisphere */
#define ACCUMULATE(r, v, d) { float t_ = (d) > 0.0f ? (v) / (d) : INF_F; r = t_ < r ? t_ : r; }
#endif

/* ---------------------------------------------------------------- reference */

/* One work item: query pixel p = get_global_id(0) < m; out[c * m + p]. */
__kernel void morph_reference(const int m,
                              __global const float *nx, __global const float *ny,
                              __global const float *nz, __global const float *v,
                              __global float *out)
{
    const int p = get_global_id(0);
    if (p >= m) return;
    const float px = nx[p], py = ny[p], pz = nz[p];
    float r0 = START_VALUE, r1 = START_VALUE, r2 = START_VALUE;
    for (int q = 0; q < m; ++q) {
        const float d = pair_dot(px, py, pz, nx[q], ny[q], nz[q]);
        ACCUMULATE(r0, v[q], d);
        ACCUMULATE(r1, v[m + q], d);
        ACCUMULATE(r2, v[2 * m + q], d);
    }
    out[p] = r0;
    out[m + p] = r1;
    out[2 * m + p] = r2;
}

/* ------------------------------------------------------------ branch & bound */

/* Cosine of the smallest angle possible between a normal in cone (c1, b1) and
 * one in cone (c2, b2): cos(max(0, a - b1 - b2)) with cos a = c1.c2, from the
 * cosines and sines of the cone angles (no trigonometric calls). */
inline float cos_closest(float ca, float cb1, float sb1, float cb2, float sb2)
{
    const float cb = cb1 * cb2 - sb1 * sb2;   /* cos(b1 + b2) */
    const float sb = sb1 * cb2 + cb1 * sb2;   /* sin(b1 + b2) */
    /* b1 + b2 >= pi (sin < 0 past it): the cones overlap whatever a is */
    if (sb < 0.0f || ca >= cb) return 1.0f;
    const float s2 = 1.0f - ca * ca;
    const float sa = s2 > 0.0f ? sqrt_f(s2) : 0.0f;
    return ca * cb + sa * sb;
}

/* Cosine of the largest angle possible between a normal in cone (c, b) and
 * the fixed normal m: cos(a + b) with cos a = c.m (may go negative). */
inline float cos_farthest(float ca, float cb, float sb)
{
    const float s2 = 1.0f - ca * ca;
    const float sa = s2 > 0.0f ? sqrt_f(s2) : 0.0f;
    return ca * cb - sa * sb;
}

/* Bound that every pixel of a query block reaches through the largest value
 * e of a source block, seen at cosine cf at worst. */
inline float reachable(float e, float cf)
{
    return cf > 0.0f ? e * cf : 0.0f;
}

/* Keep a source block whose best case e * cc could beat the reachable bound
 * b; the tiny relative slack covers rounding of |n|^2 around 1. */
inline int may_beat(float e, float cc, float b)
{
    return e * cc > b * (1.0f - 1e-6f);
}

/* Cones: cone[k] = (centre xyz, angle) with the angle's cosine and sine in
 * cone_cs[k].  ext[c * K + k] is the largest value of channel c in block k,
 * at the pixel of normal ext_n[c * K + k]; own[c * K + k] is its smallest,
 * which every pixel of the block reaches through itself.  Super-blocks (4 x 4
 * blocks) have the same, plus the block holding their extreme (sbest) and
 * their blocks sstart[s] .. sstart[s + 1] - 1; hyper-blocks (4 x 4
 * super-blocks) likewise, with their super-blocks hstart[h] .. hstart[h + 1] - 1.
 * The descent goes hyper-block, super-block, block, so a query block looks at
 * a few hundred groups instead of every super-block. */

#define CONE_DOT(a, b) ((a).x * (b).x + (a).y * (b).y + (a).z * (b).z)

/* One work item per query block T: the bound b_c that all its pixels reach
 * (and the block k_c that gives it), then the source blocks that may beat
 * it, found by descending from the super-blocks; the bound tightens as the
 * descent meets blocks whose extreme pixel every pixel of T reaches.  They
 * are listed in T's slab candidates[T * cap ...], T and the final k_c first
 * so that the evaluation starts from a good bound; count[T] says how many
 * there are, even past cap (the caller then runs it again with a larger cap). */
/* The bound every pixel of the query block (cone ct, cst) reaches through
 * group g's extreme pixel, per channel, raising b_c (and its block k_c). */
#define REACH_GROUP(gext_, gext_n_, gbest_, count_, g, set_k) { \
    const float r0 = reachable(gext_[g], cos_farthest(CONE_DOT(ct, gext_n_[g]), cst.x, cst.y)); \
    const float r1 = reachable(gext_[count_ + g], cos_farthest(CONE_DOT(ct, gext_n_[count_ + g]), cst.x, cst.y)); \
    const float r2 = reachable(gext_[2 * count_ + g], cos_farthest(CONE_DOT(ct, gext_n_[2 * count_ + g]), cst.x, cst.y)); \
    if (r0 > b0) { b0 = r0; if (set_k) k0 = gbest_[g]; } \
    if (r1 > b1) { b1 = r1; if (set_k) k1 = gbest_[count_ + g]; } \
    if (r2 > b2) { b2 = r2; if (set_k) k2 = gbest_[2 * count_ + g]; } }

/* May some pixel of group g (cone gcone, gcs; maxima gext) beat the bounds? */
/* May some pixel of a group (cone gc, gcs; channel maxima e0..e2) beat the bounds? */
inline int group_may_beat(float4 ct, float2 cst, float4 gc, float2 gcs,
                          float e0, float e1, float e2, float b0, float b1, float b2)
{
    const float cc = cos_closest(CONE_DOT(ct, gc), cst.x, cst.y, gcs.x, gcs.y);
    return may_beat(e0, cc, b0) || may_beat(e1, cc, b1) || may_beat(e2, cc, b2);
}

__kernel void block_candidates(const int nblocks, const int nsupers, const int nhypers, const int cap,
                               __global const float4 *cone, __global const float2 *cone_cs,
                               __global const float *ext, __global const float4 *ext_n,
                               __global const float *own,
                               __global const float4 *scone, __global const float2 *scone_cs,
                               __global const float *sext, __global const float4 *sext_n,
                               __global const int *sbest, __global const int *sstart,
                               __global const float4 *hcone, __global const float2 *hcone_cs,
                               __global const float *hext, __global const float4 *hext_n,
                               __global const int *hbest, __global const int *hstart,
                               __global int *count, __global int *candidates)
{
    const int t = get_global_id(0);
    if (t >= nblocks) return;
    const float4 ct = cone[t];
    const float2 cst = cone_cs[t];
    float b0 = own[t], b1 = own[nblocks + t], b2 = own[2 * nblocks + t];
    int k0 = t, k1 = t, k2 = t;
    for (int h = 0; h < nhypers; ++h)
        REACH_GROUP(hext, hext_n, hbest, nhypers, h, 1)
    const int base = t * cap, limit = base + cap;
    int n = base;
    /* the seeds come first, without repeats */
    const int seed[4] = {t, k0, k1, k2};
    for (int i = 0; i < 4; ++i) {
        int seen = 0;
        for (int j = 0; j < i; ++j) seen |= seed[j] == seed[i];
        if (!seen) { if (n < limit) candidates[n] = seed[i]; ++n; }
    }
    const int nseeds = n - base;
    int p0 = -1, p1 = -1, p2 = -1;   /* list positions of better blocks met in the descent */
    for (int h = 0; h < nhypers; ++h) {
      if (!group_may_beat(ct, cst, hcone[h], hcone_cs[h], hext[h], hext[nhypers + h], hext[2 * nhypers + h],
                          b0, b1, b2))
          continue;
      for (int s = hstart[h]; s < hstart[h + 1]; ++s) {
        if (!group_may_beat(ct, cst, scone[s], scone_cs[s], sext[s], sext[nsupers + s], sext[2 * nsupers + s],
                            b0, b1, b2))
            continue;
        /* its best block lets every pixel of T reach this; that block is kept
         * below whatever the test says (an infinite bound beats nothing) */
        const float before0 = b0, before1 = b1, before2 = b2;
        REACH_GROUP(sext, sext_n, sbest, nsupers, s, 0)
        const int q0 = b0 > before0 ? sbest[s] : -1;
        const int q1 = b1 > before1 ? sbest[nsupers + s] : -1;
        const int q2 = b2 > before2 ? sbest[2 * nsupers + s] : -1;
        for (int k = sstart[s]; k < sstart[s + 1]; ++k) {
            if (k == seed[0] || k == seed[1] || k == seed[2] || k == seed[3]) continue;
            const float cc = cos_closest(CONE_DOT(ct, cone[k]), cst.x, cst.y, cone_cs[k].x, cone_cs[k].y);
            if (!(k == q0 || k == q1 || k == q2
                  || may_beat(ext[k], cc, b0) || may_beat(ext[nblocks + k], cc, b1)
                  || may_beat(ext[2 * nblocks + k], cc, b2)))
                continue;
            if (n < limit) candidates[n] = k;
            ++n;
            /* a kept block may raise the bound every pixel of T reaches */
            const float r0 = reachable(ext[k], cos_farthest(CONE_DOT(ct, ext_n[k]), cst.x, cst.y));
            const float r1 = reachable(ext[nblocks + k], cos_farthest(CONE_DOT(ct, ext_n[nblocks + k]), cst.x, cst.y));
            const float r2 = reachable(ext[2 * nblocks + k], cos_farthest(CONE_DOT(ct, ext_n[2 * nblocks + k]), cst.x, cst.y));
            if (r0 > b0) { b0 = r0; p0 = n - 1; }
            if (r1 > b1) { b1 = r1; p1 = n - 1; }
            if (r2 > b2) { b2 = r2; p2 = n - 1; }
        }
      }
    }
    count[t] = n - base;
    if (n > limit) return;
    /* move the blocks that gave the final bounds right after the seeds */
    int pos[3] = {p0, p1, p2};
    int front = base + nseeds;
    for (int i = 0; i < 3; ++i) {
        const int p = pos[i];
        if (p < front) continue;                 /* none, or already moved */
        const int tmp = candidates[front];
        candidates[front] = candidates[p];
        candidates[p] = tmp;
        for (int j = i + 1; j < 3; ++j) {
            if (pos[j] == p) pos[j] = -1;        /* the same block, now in front */
            else if (pos[j] == front) pos[j] = p; /* the displaced block moved to p */
        }
        ++front;
    }
}

/* One work item per query block T, its 64 pixel slots held as four 16-wide
 * vectors (lanes are query pixels).  It runs through T's surviving source
 * blocks, skips a block when no lane can gain from it (per-pixel cone bound
 * against that pixel's best so far, all 64 tested at once), and otherwise
 * takes the block's 64 source pixels one by one, each against all 64 query
 * pixels.  Blocks are padded to 64 slots with zero normals and zero values,
 * which can never win a maximum.
 *
 * Only the dilation D(w)(p) = max_q w_q (n_p . n_q) runs here: the erosion is
 * 1 / D(1 / v), since min_q v_q / d = 1 / max_q d / v_q over d > 0, and pairs
 * with d <= 0 give d / v_q <= 0 (or NaN for 0 * inf, which ?: ignores) below
 * the self term.  That trades three divisions per pair for one per pixel. */
#define SLOTS 64
#define MAX16(r, t) r = (t) > r ? (t) : r

inline int any16(int16 m)
{
    int8 a = m.lo | m.hi;
    int4 b = a.lo | a.hi;
    int2 c = b.lo | b.hi;
    return (c.x | c.y) != 0;
}

/* Lanes whose pixel may gain from a block of cone (ck, csk) and maxima e. */
inline int16 gains16(float16 px, float16 py, float16 pz, float4 ck, float2 csk,
                     float e0, float e1, float e2, float16 b0, float16 b1, float16 b2)
{
    const float16 ca = px * ck.x + py * ck.y + pz * ck.z;
    const float16 s2 = 1.0f - ca * ca;
    const float16 sa = sqrt(s2 > 0.0f ? s2 : 0.0f);
    const float16 cc = ca >= csk.x ? (float16)(1.0f) : ca * csk.x + sa * csk.y;
    const float16 slack = 1.0f - 1e-6f;
    return (e0 * cc > b0 * slack) | (e1 * cc > b1 * slack) | (e2 * cc > b2 * slack);
}

#define LANES_DECL(i) \
    const float16 px##i = vload16(4 * t + i, nx), py##i = vload16(4 * t + i, ny), pz##i = vload16(4 * t + i, nz); \
    float16 a##i = (float16)(-INF_F), b##i = (float16)(-INF_F), c##i = (float16)(-INF_F);

#define LANES_GAIN(i) gains16(px##i, py##i, pz##i, ck, csk, e0, e1, e2, a##i, b##i, c##i)

#define LANES_STEP(i) { \
    const float16 d = px##i * qx + py##i * qy + pz##i * qz; \
    MAX16(a##i, w0 * d); MAX16(b##i, w1 * d); MAX16(c##i, w2 * d); }

#define LANES_STORE(i) \
    vstore16(a##i, 4 * t + i, out); vstore16(b##i, 4 * t + i, out + n); vstore16(c##i, 4 * t + i, out + 2 * n);

__kernel void dilate_blocks(const int n, const int nblocks,
                            __global const float *nx, __global const float *ny,
                            __global const float *nz, __global const float *w,
                            __global const float4 *cone, __global const float2 *cone_cs,
                            __global const float *ext, const int cap,
                            __global const int *count, __global const int *candidates,
                            __global float *out)
{
    const int t = get_global_id(0);
    if (t >= nblocks) return;
    LANES_DECL(0) LANES_DECL(1) LANES_DECL(2) LANES_DECL(3)
    const int c_end = t * cap + count[t];
    for (int c = t * cap; c < c_end; ++c) {
        const int k = candidates[c];
        const float4 ck = cone[k];
        const float2 csk = cone_cs[k];
        const float e0 = ext[k], e1 = ext[nblocks + k], e2 = ext[2 * nblocks + k];
        if (!any16(LANES_GAIN(0) | LANES_GAIN(1) | LANES_GAIN(2) | LANES_GAIN(3)))
            continue;
        const int q_end = (k + 1) * SLOTS;
        for (int q = k * SLOTS; q < q_end; ++q) {
            const float qx = nx[q], qy = ny[q], qz = nz[q];
            const float w0 = w[q], w1 = w[n + q], w2 = w[2 * n + q];
            LANES_STEP(0) LANES_STEP(1) LANES_STEP(2) LANES_STEP(3)
        }
    }
    LANES_STORE(0) LANES_STORE(1) LANES_STORE(2) LANES_STORE(3)
}

/* One work item per block k: per channel the largest value (ext), the normal
 * of the pixel holding it (ext_n, first in slot order on ties) and the
 * smallest (own), over the block's count[k] pixels of the padded layout. */
__kernel void block_stats(const int nblocks, const int n, __global const int *count,
                          __global const float *nx, __global const float *ny,
                          __global const float *nz, __global const float *w,
                          __global float *ext, __global float4 *ext_n, __global float *own)
{
    const int k = get_global_id(0);
    if (k >= nblocks) return;
    const int first = k * SLOTS, last = first + count[k];
    for (int c = 0; c < 3; ++c) {
        const __global float *wc = w + c * n;
        float hi = -INF_F, lo = INF_F;
        int arg = first;
        for (int q = first; q < last; ++q) {
            const float x = wc[q];
            if (x > hi) { hi = x; arg = q; }
            lo = x < lo ? x : lo;
        }
        ext[c * nblocks + k] = hi;
        own[c * nblocks + k] = lo;
        ext_n[c * nblocks + k] = (float4)(nx[arg], ny[arg], nz[arg], 0.0f);
    }
}

/* One work item per group g (a super-block of blocks, or a hyper-block of
 * super-blocks): the largest child maximum per channel, the block holding it
 * (first on ties; child_best maps a child to its best block unless the
 * children are blocks) and that block's extreme normal. */
__kernel void group_stats(const int ngroups, const int nchildren, __global const int *gstart,
                          __global const float *ext, __global const float4 *ext_n,
                          const int children_are_blocks, __global const int *child_best,
                          __global float *gext, __global float4 *gext_n, __global int *gbest)
{
    const int g = get_global_id(0);
    if (g >= ngroups) return;
    for (int c = 0; c < 3; ++c) {
        float hi = -INF_F;
        int arg = gstart[g];
        for (int k = gstart[g]; k < gstart[g + 1]; ++k) {
            const float x = ext[c * nchildren + k];
            if (x > hi) { hi = x; arg = k; }
        }
        gext[c * ngroups + g] = hi;
        gbest[c * ngroups + g] = children_are_blocks ? arg : child_best[c * nchildren + arg];
        gext_n[c * ngroups + g] = ext_n[c * nchildren + arg];
    }
}

/* w -> 1 / w on disk pixels (nz > 0), padding stays 0: the erosion as a
 * dilation of reciprocals and back (see dilate_blocks). */
__kernel void reciprocal(const int n, __global const float *nz, __global const float *w,
                         __global float *out)
{
    const int i = get_global_id(0);
    if (i >= n) return;
    const float z = nz[i];
    for (int c = 0; c < 3; ++c)
        out[c * n + i] = z > 0.0f ? 1.0f / w[c * n + i] : 0.0f;
}
