/* Hemispherical erosion and dilation of a MatCap (paper section 4.1).
 *
 *   erode(p)  = min_{q : n_p.n_q > 0} v_q / (n_p . n_q)
 *   dilate(p) = max_{q : n_p.n_q > 0} v_q * (n_p . n_q)
 *
 * per colour channel, over every disk pixel q.  Disk pixels come as a
 * compact list (structure of arrays nx, ny, nz; values v[c * m + q] for
 * channel c) for the reference, and in the padded block-major layout
 * (block k holds slots k * SLOTS .. k * SLOTS + count[k] - 1, the rest zero)
 * for the branch and bound.
 *
 * Values are >= 0 (the caller clamps), so for the dilation a pair with
 * n_p.n_q <= 0 contributes v_q * (n_p.n_q) <= 0 <= the self term and needs no
 * test; the erosion must skip such pairs.
 *
 * Two ways to evaluate the same definition:
 *  - morph_reference_erode / _dilate: one work item per query pixel, all m
 *    pixels: O(m^2).
 *  - block_stats / group_stats / block_boxes / block_candidates /
 *    dilate_blocks: exact branch and bound over BLOCK x BLOCK blocks of
 *    pixels (and 4 x 4 super-blocks of blocks, 4 x 4 hyper-blocks of
 *    super-blocks, giga-blocks of hyper-blocks).  Each block has a cone (centre c, angle beta) bounding
 *    its normals and per-channel extreme values, so for a query block T and
 *    a source block N the value any pair can reach is bounded by the extreme
 *    value and the smallest possible angle between the cones.  A bound every
 *    pixel of T is sure to reach (the extreme pixel of some block, at the
 *    largest angle it can be from T) prunes the blocks that cannot beat it;
 *    the survivors are tested per pixel against an oriented box around each
 *    block's points w_q n_q (a second-order bound), and evaluated exactly, by
 *    the same products as the reference, so both agree to float rounding.
 *    Each query block also has an incumbent per channel (block_incumbents),
 *    a real pair that all its pixels start from; a source block whose box
 *    lies under the incumbent's tangent plane over the query block's cone is
 *    not listed (a second-order test, where the cone bounds are first order).
 *    Only the dilation runs this way; the erosion is 1 / D(1 / v) (see
 *    dilate_blocks).
 */
#include "common.h"

/* The block side comes from clmatcap.decompose.separate.BLOCK; a block's
 * SLOTS pixels are LANES 16-wide vectors in dilate_blocks. */
#ifndef BLOCK
#error "BLOCK is a build option (see clmatcap/decompose/separate.py)"
#endif
#define SLOTS (BLOCK * BLOCK)
#define LANES (SLOTS / 16)
#define STRIPS LANES   /* a block's 16-pixel runs of slots, each with its own box (block_boxes) */
#if LANES * 16 != SLOTS || (LANES != 1 && LANES != 4)
#error "BLOCK must be 4 or 8"
#endif

#define INF_F __builtin_inff()

/* ---------------------------------------------------------------- reference */

/* dilate: keep the largest v * d */
#define DILATE_ACC(r, v, d) { float t_ = (v) * (d); r = t_ > r ? t_ : r; }
/* erode: keep the smallest v / d over pairs in the same hemisphere */
#define ERODE_ACC(r, v, d) { float t_ = (d) > 0.0f ? (v) / (d) : INF_F; r = t_ < r ? t_ : r; }

/* One work item: query pixel p = get_global_id(0) < m; out[c * m + p]. */
#define REFERENCE_KERNEL(NAME, START, ACCUMULATE) \
__kernel void NAME(const int m, __global const float *nx, __global const float *ny, \
                   __global const float *nz, __global const float *v, __global float *out) \
{ \
    const int p = get_global_id(0); \
    if (p >= m) return; \
    const float px = nx[p], py = ny[p], pz = nz[p]; \
    float r0 = START, r1 = START, r2 = START; \
    for (int q = 0; q < m; ++q) { \
        const float d = pair_dot(px, py, pz, nx[q], ny[q], nz[q]); \
        ACCUMULATE(r0, v[q], d); \
        ACCUMULATE(r1, v[m + q], d); \
        ACCUMULATE(r2, v[2 * m + q], d); \
    } \
    out[p] = r0; \
    out[m + p] = r1; \
    out[2 * m + p] = r2; \
}

REFERENCE_KERNEL(morph_reference_erode, INF_F, ERODE_ACC)
REFERENCE_KERNEL(morph_reference_dilate, -INF_F, DILATE_ACC)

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

/* Keep a source block whose best case e * cc could beat the reachable bound
 * b; the tiny relative slack covers rounding of |n|^2 around 1. */
inline int may_beat(float e, float cc, float b)
{
    return e * cc > b * (1.0f - 1e-6f);
}

/* Whether any lane of m is set; |x| lane by lane (the built-ins are out-of-line calls in PoCL). */
inline int any16(int16 m)
{
    int8 a = m.lo | m.hi;
    int4 b = a.lo | a.hi;
    int2 c = b.lo | b.hi;
    return (c.x | c.y) != 0;
}

inline float16 abs16(float16 x) { return x < 0.0f ? -x : x; }

/* Cones: cone[k] = (centre xyz, angle) with the angle's cosine and sine in
 * cone_cs[k].  ext[c * K + k] is the largest value of channel c in block k,
 * at the pixel of normal ext_n[c * K + k]; own[c * K + k] is its smallest,
 * which every pixel of the block reaches through itself.  Super-blocks (4 x 4
 * blocks) have the same, plus the block holding their extreme (sbest) and
 * their blocks sstart[s] .. sstart[s + 1] - 1; hyper-blocks (4 x 4
 * super-blocks) likewise, with their super-blocks hstart[h] .. hstart[h + 1] - 1,
 * and giga-blocks (a side that grows with the disk) with their hyper-blocks
 * gstart[g] .. gstart[g + 1] - 1.  The descent goes giga-, hyper-, super-block,
 * block, so a query block looks at a few hundred groups instead of every
 * super-block (with three levels, a 4096² disk's hyper-blocks held 121
 * super-blocks each, and most of the tests were theirs). */

#define CONE_DOT(a, b) ((a).x * (b).x + (a).y * (b).y + (a).z * (b).z)

/* 16-lane forms of cos_closest and may_beat, the same expressions,
 * for kernels that take the blocks of a query super-block as the lanes of their vectors
 * (block_incumbents, block_candidates). */
inline float16 cos_closest16(float16 ca, float16 cb1, float16 sb1, float cb2, float sb2)
{
    const float16 cb = cb1 * cb2 - sb1 * sb2;
    const float16 sb = sb1 * cb2 + cb1 * sb2;
    const float16 s2 = 1.0f - ca * ca;
    const float16 sa = sqrt(s2 > 0.0f ? s2 : 0.0f);
    return select(ca * cb + sa * sb, (float16)(1.0f), (sb < 0.0f) | (ca >= cb));
}

/* Cosine of the largest angle possible between a normal in cone (c, b) and
 * the fixed normal m: cos(a + b) with cos a = c.m (may go negative). */
inline float16 cos_farthest16(float16 ca, float16 cb, float16 sb)
{
    const float16 s2 = 1.0f - ca * ca;
    const float16 sa = sqrt(s2 > 0.0f ? s2 : 0.0f);
    return ca * cb - sa * sb;
}

/* Bound that every pixel of a query block reaches through the largest value
 * e of a source block, seen at cosine cf at worst. */
inline float16 reachable16(float e, float16 cf) { return cf > 0.0f ? e * cf : (float16)(0.0f); }

inline int16 may_beat16(float e, float16 cc, float16 b) { return e * cc > b * (1.0f - 1e-6f); }

/* The lanes (directions p) where some pixel of a group (cone gc, gcs; channel maxima
 * ext[c * count]) may beat the bests b_c: the cone test with p as a cone of angle 0. */
inline int16 group_may_beat16(float16 px, float16 py, float16 pz, float4 gc, float2 gcs,
                              __global const float *ext, int count, const float16 *b)
{
    const float16 cc = cos_closest16(px * gc.x + py * gc.y + pz * gc.z, (float16)(1.0f), (float16)(0.0f), gcs.x, gcs.y);
    return may_beat16(ext[0], cc, b[0]) | may_beat16(ext[count], cc, b[1]) | may_beat16(ext[2 * count], cc, b[2]);
}

/* Block k's pixels against direction p, raising each channel's best b_c and its pixel q_c. */
#define INCUMBENT_EVAL(k) { \
    const int q_end_ = (k) * SLOTS + pixels[k]; \
    for (int q = (k) * SLOTS; q < q_end_; ++q) { \
        const float d = p.x * nx[q] + p.y * ny[q] + p.z * nz[q]; \
        const float v0 = w[q] * d, v1 = w[n + q] * d, v2 = w[2 * n + q] * d; \
        if (v0 > b0) { b0 = v0; q0 = q; } \
        if (v1 > b1) { b1 = v1; q1 = q; } \
        if (v2 > b2) { b2 = v2; q2 = q; } } }

/* Per block t and channel, a source pixel that does well at the block's
 * middle pixel p, incumbent[c * nblocks + t]: the best of the block's own
 * pixels, of the extreme pixel of each super-block in the hyper-blocks (of
 * the giga-blocks) that may beat those, and of the pixels of the blocks
 * holding the best of them.  It is a real pair, not always the winner;
 * block_candidates drops the blocks that cannot beat it (beats_incumbent16)
 * and dilate_blocks starts every lane from it, so a better incumbent only
 * shortens the lists.  Measured: a full branch and bound for p, or climbing
 * to the neighbouring blocks, found better ones but cost more than the
 * shorter lists saved.  One work item per super-block, its blocks as lanes
 * for the descent (block_candidates); the blocks' own pixels one lane at a time. */
__kernel void block_incumbents(const int n, const int nblocks, const int nsupers, const int nhypers,
                               const int ngigas, __global const float *nx, __global const float *ny,
                               __global const float *nz, __global const float *w,
                               __global const int *pixels, __global const int *sstart,
                               __global const float *sext, __global const float4 *sext_n,
                               __global const int *sbest,
                               __global const float4 *hcone, __global const float2 *hcone_cs,
                               __global const float *hext, __global const int *hstart,
                               __global const float4 *gcone, __global const float2 *gcone_cs,
                               __global const float *gext, __global const int *gstart,
                               __global const int *ext_q, __global int *incumbent)
{
    const int i = get_global_id(0);
    if (i >= nsupers) return;
    const int first = sstart[i], lanes = sstart[i + 1] - first;
    /* lane j: block first + j, from the best of its own pixels; spare lanes repeat the last */
    float pa[3][16], ba[3][16];
    int qa[3][16];
    for (int j = 0; j < 16; ++j) {
        const int t = first + (j < lanes ? j : lanes - 1);
        const int mid = t * SLOTS + pixels[t] / 2;
        const float4 p = (float4)(nx[mid], ny[mid], nz[mid], 0.0f);
        float b0 = -INF_F, b1 = -INF_F, b2 = -INF_F;
        int q0 = mid, q1 = mid, q2 = mid;
        INCUMBENT_EVAL(t)
        pa[0][j] = p.x; pa[1][j] = p.y; pa[2][j] = p.z;
        ba[0][j] = b0; ba[1][j] = b1; ba[2][j] = b2;
        qa[0][j] = q0; qa[1][j] = q1; qa[2][j] = q2;
    }
    const float16 px = vload16(0, pa[0]), py = vload16(0, pa[1]), pz = vload16(0, pa[2]);
    float16 b[3] = {vload16(0, ba[0]), vload16(0, ba[1]), vload16(0, ba[2])};
    int16 q[3] = {vload16(0, qa[0]), vload16(0, qa[1]), vload16(0, qa[2])};
    const int16 on = (int16)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15) < lanes;
    /* the super-blocks of the hyper-blocks whose cone bound may beat the bests (every
     * super-block would cost the number of blocks times that of super-blocks) */
    for (int g = 0; g < ngigas; ++g) {
      const int16 live_g = on & group_may_beat16(px, py, pz, gcone[g], gcone_cs[g], gext + g, ngigas, b);
      if (!any16(live_g))
          continue;
      for (int h = gstart[g]; h < gstart[g + 1]; ++h) {
        const int16 live_h = live_g & group_may_beat16(px, py, pz, hcone[h], hcone_cs[h], hext + h, nhypers, b);
        if (!any16(live_h))
            continue;
        for (int s = hstart[h]; s < hstart[h + 1]; ++s) {
            for (int c = 0; c < 3; ++c) {
                const float4 e_n = sext_n[c * nsupers + s];
                const float16 v = sext[c * nsupers + s] * (px * e_n.x + py * e_n.y + pz * e_n.z);
                const int16 up = live_h & (v > b[c]);
                b[c] = select(b[c], v, up);
                q[c] = select(q[c], (int16)(ext_q[c * nblocks + sbest[c * nsupers + s]]), up);
            }
        }
      }
    }
    for (int c = 0; c < 3; ++c) { vstore16(b[c], 0, ba[c]); vstore16(q[c], 0, qa[c]); }
    for (int j = 0; j < lanes; ++j) {
        const int t = first + j;
        const float4 p = (float4)(pa[0][j], pa[1][j], pa[2][j], 0.0f);
        float b0 = ba[0][j], b1 = ba[1][j], b2 = ba[2][j];
        int q0 = qa[0][j], q1 = qa[1][j], q2 = qa[2][j];
        const int k0 = q0 / SLOTS, k1 = q1 / SLOTS, k2 = q2 / SLOTS;
        if (k0 != t) INCUMBENT_EVAL(k0)
        if (k1 != t && k1 != k0) INCUMBENT_EVAL(k1)
        if (k2 != t && k2 != k0 && k2 != k1) INCUMBENT_EVAL(k2)
        incumbent[t] = q0;
        incumbent[nblocks + t] = q1;
        incumbent[2 * nblocks + t] = q2;
    }
}

/* ------------------------------------------------ candidate lists, in packets
 *
 * One work item per query super-block: its blocks T (up to SUPER_BLOCKS, one
 * per lane of 16-wide vectors) descend the tree together.  Each lane keeps
 * its own bounds, incumbents and list and takes exactly the tests a block
 * descending alone would (a group a lane has ruled out is not tested for it
 * below), but a group's cone, maxima and boxes are loaded once for all the
 * lanes and tested for all of them in one vector expression: neighbouring
 * blocks rule in and out nearly the same groups.
 *
 * Per lane T: the bound b_c that all its pixels reach (and the block k_c that
 * gives it), then the source blocks that may beat it, found by descending
 * from the giga-blocks; the bound tightens as the descent meets groups and
 * blocks whose extreme pixel every pixel of T reaches.  The query
 * super-blocks of a launch are supers[s0 .. s0 + nquery - 1]; lane j of the
 * i-th lists its block's candidates in the slab candidates[(16 i + j) * cap ...],
 * T and the final k_c first so that the evaluation starts from a good bound;
 * count[T] says how many there are, even past cap (the caller then runs its
 * super-block again with a larger cap).  A group or block is also dropped
 * when it cannot beat T's incumbent in any channel it might beat the bound in
 * (beats_incumbent). */
#define SUPER_BLOCKS 16   /* clmatcap.decompose.blocks.SUPER squared: the lanes of a float16 */

/* A lane's query cone (centre, cos and sin of its angle, chord) and, per channel c,
 * its bound b_c and incumbent point o_c of value ow_c. */
typedef struct {
    float16 x, y, z, cs, sn, chord;
    float16 b[3], ox[3], oy[3], oz[3], ow[3];
} Lanes;

/* The lanes whose query block group or block k (box, largest value e) may beat, somewhere
 * in the lane's query cone (centre ct; chord: how far a unit normal in it can be from ct),
 * at the incumbent point o = w_q n_q of value ow (channel c) that every pixel of the
 * query block has evaluated (block_incumbents).  The block cannot if its box's support
 * less o . n stays below 0 over the cone: all its points lie under the
 * incumbent's tangent plane there.  Near the incumbent the box is small and
 * so is this bound, so the test is second order in the block's size where
 * the cone test is first order.  The margin covers the float32 rounding of
 * the products on both sides; anything not finite (an infinite block or
 * incumbent, an overflow) keeps the block. */
inline int16 beats_incumbent16(__global const float4 *box, float e, const Lanes *l, int c)
{
    if (!(e < INF_F)) return (int16)(-1);
    const float4 k = box[0], a1 = box[1], a2 = box[2], a3 = box[3];
    const float16 dx = k.x - l->ox[c], dy = k.y - l->oy[c], dz = k.z - l->oz[c];
    const float16 f = (dx * l->x + dy * l->y + dz * l->z) + a1.w * abs16(a1.x * l->x + a1.y * l->y + a1.z * l->z)
        + a2.w * abs16(a2.x * l->x + a2.y * l->y + a2.z * l->z) + a3.w * abs16(a3.x * l->x + a3.y * l->y + a3.z * l->z);
    const float16 lip = sqrt(dx * dx + dy * dy + dz * dz) + a1.w + a2.w + a3.w;
    return !(f + l->chord * lip <= -1e-5f * (e + l->ow[c])) | !(l->ow[c] < INF_F);
}

/* The lanes of `live` that may beat, in some channel, both their bound and their incumbent
 * through group or block g (cone gcone_[g], maxima gext_, boxes gbox_ of count_ each). */
#define MAY_WIN16(live, gcone_, gcs_, gext_, gbox_, count_, g) \
    may_win16(live, &l, gcone_[g], gcs_[g], gext_ + (g), gbox_ + 4 * (g), count_)

inline int16 may_win16(int16 live, const Lanes *l, float4 gc, float2 gcs, __global const float *ext,
                       __global const float4 *box, int count)
{
    const float16 cc = cos_closest16(l->x * gc.x + l->y * gc.y + l->z * gc.z, l->cs, l->sn, gcs.x, gcs.y);
    int16 win = (int16)(0);
    for (int c = 0; c < 3; ++c) {
        const float e = ext[c * count];
        const int16 m = live & ~win & may_beat16(e, cc, l->b[c]);
        if (any16(m))
            win |= m & beats_incumbent16(box + 4 * c * count, e, l, c);
    }
    return win;
}

/* Lanes of `live` whose bound the extreme pixel of group or block g raises: b_c goes up
 * there and best_c takes `value` (an expression that may use the channel c) there; elsewhere
 * best_c keeps its value, or becomes -1 with `fresh`. */
#define REACH16(live, gext_, gext_n_, count_, g, best, value, fresh) \
    for (int c = 0; c < 3; ++c) { \
        const float4 n_ = gext_n_[c * (count_) + (g)]; \
        const float16 r_ = reachable16(gext_[c * (count_) + (g)], \
                                       cos_farthest16(l.x * n_.x + l.y * n_.y + l.z * n_.z, l.cs, l.sn)); \
        const int16 up_ = (live) & (r_ > l.b[c]); \
        l.b[c] = select(l.b[c], r_, up_); \
        best[c] = select((fresh) ? (int16)(-1) : best[c], (value), up_); \
    }

inline int lane(int16 v, int j) { int a[16]; vstore16(v, 0, a); return a[j]; }

__kernel void block_candidates(const int nblocks, const int nsupers, const int nhypers, const int ngigas,
                               __global const int *supers, const int s0, const int nquery, const int cap,
                               __global const float4 *cone, __global const float2 *cone_cs,
                               __global const float *ext, __global const float4 *ext_n,
                               __global const float *own,
                               __global const float4 *scone, __global const float2 *scone_cs,
                               __global const float *sext, __global const float4 *sext_n,
                               __global const int *sbest, __global const int *sstart,
                               __global const float4 *hcone, __global const float2 *hcone_cs,
                               __global const float *hext, __global const float4 *hext_n,
                               __global const int *hbest, __global const int *hstart,
                               const int npix, __global const float *nx, __global const float *ny,
                               __global const float *nz, __global const float *w,
                               __global const float4 *box, __global const int *incumbent,
                               __global const float4 *sbox, __global const float4 *hbox,
                               __global const float4 *gcone, __global const float2 *gcone_cs,
                               __global const float *gext, __global const float4 *gext_n,
                               __global const int *gbest, __global const int *gstart,
                               __global const float4 *gbox,
                               __global int *count, __global int *candidates)
{
    const int i = get_global_id(0);
    if (i >= nquery) return;
    const int super = supers[s0 + i], first = sstart[super], lanes = sstart[super + 1] - first;
    /* lane j holds block first + j; lanes past the super-block's blocks repeat its last and stay off */
    int tl[16];
    float a[6][16], b[3][16], o[4][3][16];
    for (int j = 0; j < 16; ++j) {
        const int t = first + (j < lanes ? j : lanes - 1);
        tl[j] = t;
        const float4 ct = cone[t];
        const float2 cst = cone_cs[t];
        a[0][j] = ct.x; a[1][j] = ct.y; a[2][j] = ct.z; a[3][j] = cst.x; a[4][j] = cst.y;
        /* the largest distance of a unit normal in T's cone from its centre, rounded up */
        a[5][j] = sqrt_f(2.0f * (1.0f - cst.x)) * (1.0f + 1e-5f) + 1e-6f;
        for (int c = 0; c < 3; ++c) {
            const int q = incumbent[c * nblocks + t];
            const float v = w[c * npix + q];
            b[c][j] = own[c * nblocks + t];
            o[0][c][j] = v * nx[q]; o[1][c][j] = v * ny[q]; o[2][c][j] = v * nz[q]; o[3][c][j] = v;
        }
    }
    Lanes l;
    l.x = vload16(0, a[0]); l.y = vload16(0, a[1]); l.z = vload16(0, a[2]);
    l.cs = vload16(0, a[3]); l.sn = vload16(0, a[4]); l.chord = vload16(0, a[5]);
    for (int c = 0; c < 3; ++c) {
        l.b[c] = vload16(0, b[c]);
        l.ox[c] = vload16(0, o[0][c]); l.oy[c] = vload16(0, o[1][c]); l.oz[c] = vload16(0, o[2][c]);
        l.ow[c] = vload16(0, o[3][c]);
    }
    const int16 on = (int16)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15) < lanes;
    const int16 self = vload16(0, tl);
    int16 k[3] = {self, self, self};
    for (int g = 0; g < ngigas; ++g)
        REACH16(on, gext, gext_n, ngigas, g, k, (int16)(gbest[c * ngigas + g]), 0)
    /* the seeds come first, without repeats */
    int n[16], nseeds[16], seed[4][16];
    for (int j = 0; j < lanes; ++j) {
        const int base = (SUPER_BLOCKS * i + j) * cap;
        seed[0][j] = tl[j];
        seed[1][j] = lane(k[0], j); seed[2][j] = lane(k[1], j); seed[3][j] = lane(k[2], j);
        n[j] = 0;
        for (int s = 0; s < 4; ++s) {
            int seen = 0;
            for (int r = 0; r < s; ++r) seen |= seed[r][j] == seed[s][j];
            if (!seen) { if (n[j] < cap) candidates[base + n[j]] = seed[s][j]; ++n[j]; }
        }
        nseeds[j] = n[j];
    }
    int16 p[3] = {(int16)(-1), (int16)(-1), (int16)(-1)};   /* list positions of better blocks met in the descent */
    for (int g = 0; g < ngigas; ++g) {
     const int16 live_g = MAY_WIN16(on, gcone, gcone_cs, gext, gbox, ngigas, g);
     if (!any16(live_g))
         continue;
     for (int h = gstart[g]; h < gstart[g + 1]; ++h) {
      const int16 live_h = MAY_WIN16(live_g, hcone, hcone_cs, hext, hbox, nhypers, h);
      if (!any16(live_h))
          continue;
      /* its best block lets every pixel of T reach this; that block (and the
       * super-block holding it) is kept below whatever the tests say */
      int16 j[3];
      REACH16(live_h, hext, hext_n, nhypers, h, j, (int16)(hbest[c * nhypers + h]), 1)
      for (int s = hstart[h]; s < hstart[h + 1]; ++s) {
        const int from = sstart[s], to = sstart[s + 1];
        const int16 holds = live_h & (((j[0] >= from) & (j[0] < to)) | ((j[1] >= from) & (j[1] < to))
                                      | ((j[2] >= from) & (j[2] < to)));
        const int16 live_s = holds | MAY_WIN16(live_h & ~holds, scone, scone_cs, sext, sbox, nsupers, s);
        if (!any16(live_s))
            continue;
        /* likewise for the super-block's best block (an infinite bound beats nothing) */
        int16 q[3];
        REACH16(live_s, sext, sext_n, nsupers, s, q, (int16)(sbest[c * nsupers + s]), 1)
        for (int kk = from; kk < to; ++kk) {
            const int16 seeded = (self == kk) | (k[0] == kk) | (k[1] == kk) | (k[2] == kk);
            const int16 forced = (q[0] == kk) | (q[1] == kk) | (q[2] == kk) | (j[0] == kk) | (j[1] == kk) | (j[2] == kk);
            const int16 test = live_s & ~seeded & ~forced;
            const int16 kept = (live_s & ~seeded & forced)
                | (any16(test) ? MAY_WIN16(test, cone, cone_cs, ext, box, nblocks, kk) : (int16)(0));
            if (!any16(kept))
                continue;
            int at[16], keep[16];
            vstore16(kept, 0, keep);
            for (int m = 0; m < lanes; ++m) {
                at[m] = n[m];
                if (keep[m]) { if (n[m] < cap) candidates[(SUPER_BLOCKS * i + m) * cap + n[m]] = kk; ++n[m]; }
            }
            /* a kept block may raise the bound every pixel of T reaches */
            const int16 pos = vload16(0, at);
            REACH16(kept, ext, ext_n, nblocks, kk, p, pos, 0)
        }
      }
     }
    }
    /* per lane: move the blocks that gave the final bounds right after the seeds */
    int pl[3][16];
    for (int c = 0; c < 3; ++c) vstore16(p[c], 0, pl[c]);
    for (int m = 0; m < lanes; ++m) {
        count[tl[m]] = n[m];
        if (n[m] > cap) continue;
        const int base = (SUPER_BLOCKS * i + m) * cap;
        int pos[3] = {pl[0][m], pl[1][m], pl[2][m]};
        int front = nseeds[m];
        for (int c = 0; c < 3; ++c) {
            const int at = pos[c];
            if (at < front) continue;                 /* none, or already moved */
            const int tmp = candidates[base + front];
            candidates[base + front] = candidates[base + at];
            candidates[base + at] = tmp;
            for (int d = c + 1; d < 3; ++d) {
                if (pos[d] == at) pos[d] = -1;        /* the same block, now in front */
                else if (pos[d] == front) pos[d] = at; /* the displaced block moved to at */
            }
            ++front;
        }
    }
}

/* One work item per query block T, its SLOTS pixel slots held as LANES
 * 16-wide vectors (lanes are query pixels).  It runs through T's surviving
 * source blocks and skips a block when no lane can gain from it, and
 * otherwise takes the block's source pixels one by one, each against all
 * query pixels.  Blocks are padded to SLOTS slots with zero normals and zero
 * values, which can never win a maximum.
 *
 * A lane may gain from block k in channel c only if two upper bounds on
 * max_q w_q (n_p . n_q) over the block both exceed its best so far:
 *  - the cone bound e * cos(closest angle), first order in the block's size;
 *  - the box bound: the points w_q n_q of the block lie in an oriented box
 *    (centre, axes a_i with half-extents h_i; the thinnest axis is the
 *    normal of the surface they sample), and the support of a box in
 *    direction n is centre.n + sum_i h_i |a_i . n|.  Near the direction in
 *    which the block wins it is tight to second order, so blocks a few steps
 *    from the winner already fail it.  Blocks holding +inf (e = inf) have no
 *    box; the cone bound decides alone.
 * The host widens each box by a few float32 ulps of the block's largest
 * value, so a block the test skips cannot hold a product above the lane's
 * best (up to that rounding): the result is the reference's.
 *
 * Only the dilation D(w)(p) = max_q w_q (n_p . n_q) runs here: the erosion is
 * 1 / D(1 / v), since min_q v_q / d = 1 / max_q d / v_q over d > 0, and pairs
 * with d <= 0 give d / v_q <= 0 (or NaN for 0 * inf, which ?: ignores) below
 * the self term.  That trades three divisions per pair for one per pixel.
 *
 * The blocks of query super-blocks supers[s0 .. s0 + nquery - 1] run in one
 * launch, as block_candidates listed them: work item 16 i + j takes block j of
 * the i-th, whose list sits at candidates[(16 i + j) * cap ...], unless the
 * list outgrew cap (the caller runs it again).  work[2t], work[2t + 1]: how
 * many source blocks the lane test saw and how many were evaluated. */
#define MAX16(r, t) r = (t) > r ? (t) : r

/* Lanes whose pixel the box (c, a1, a2, a3; h_i in the axes' w) may lift above b. */
inline int16 box_gains16(float16 px, float16 py, float16 pz, __global const float4 *box, float16 b)
{
    const float4 c = box[0], a1 = box[1], a2 = box[2], a3 = box[3];
    const float16 s = px * c.x + py * c.y + pz * c.z
        + a1.w * abs16(px * a1.x + py * a1.y + pz * a1.z)
        + a2.w * abs16(px * a2.x + py * a2.y + pz * a2.z)
        + a3.w * abs16(px * a3.x + py * a3.y + pz * a3.z);
    return s > b;
}

/* Lanes whose pixel block k (cone ck, csk) may lift above b through its largest value e. */
inline int16 cone_gains16(float16 px, float16 py, float16 pz, float4 ck, float2 csk, float e, float16 b)
{
    const float16 ca = px * ck.x + py * ck.y + pz * ck.z;
    const float16 s2 = 1.0f - ca * ca;
    const float16 sa = sqrt(s2 > 0.0f ? s2 : 0.0f);
    const float16 cc = ca >= csk.x ? (float16)(1.0f) : ca * csk.x + sa * csk.y;
    return e * cc > b * (1.0f - 1e-6f);
}

/* May some lane gain in one channel?  The box test where the block's values
 * are finite (tighter, and no square roots), the cone test where not. */
inline int channel_gains(float16 px, float16 py, float16 pz, float4 ck, float2 csk, float e, float16 b,
                         __global const float4 *box)
{
    return any16(e < INF_F ? box_gains16(px, py, pz, box, b) : cone_gains16(px, py, pz, ck, csk, e, b));
}

inline float min16(float16 x)
{
    float8 a = x.lo < x.hi ? x.lo : x.hi;
    float4 b = a.lo < a.hi ? a.lo : a.hi;
    float2 c = b.lo < b.hi ? b.lo : b.hi;
    return c.x < c.y ? c.x : c.y;
}

#define MIN16(r, x) r = (x) < r ? (x) : r

/* Per channel, the smallest best-so-far over the block's lanes: a source
 * block that cannot beat it anywhere in the query cone helps no lane. */
#define LANES_MIN(i) MIN16(l0, a##i); MIN16(l1, b##i); MIN16(l2, c##i);

#define LANES_DECL(i) \
    const float16 px##i = vload16(LANES * t + i, nx), py##i = vload16(LANES * t + i, ny), \
                  pz##i = vload16(LANES * t + i, nz); \
    float16 a##i = (float16)(-INF_F), b##i = (float16)(-INF_F), c##i = (float16)(-INF_F);

/* g<c>_i: some lane of vector i may gain in channel c (one the block test let through);
 * f_i: in any channel */
#define LANES_GAIN(i) \
    const int g0##i = h0 && channel_gains(px##i, py##i, pz##i, ck, csk, e0, a##i, box0); \
    const int g1##i = h1 && channel_gains(px##i, py##i, pz##i, ck, csk, e1, b##i, box1); \
    const int g2##i = h2 && channel_gains(px##i, py##i, pz##i, ck, csk, e2, c##i, box2); \
    const int f##i = g0##i || g1##i || g2##i;

/* The block's source pixels against the lanes of vector i, if any may gain, a strip of 16
 * at a time: a strip whose box cannot lift a lane above its best is skipped (for a block
 * of finite values; the strips' boxes have the block's axes, so |a_j . p| is taken once for
 * all of them).  Most often one channel alone may gain (a highlight's hue, a colour's edge):
 * then only its products are taken, the cosines being the same; a channel no lane can gain
 * in would keep its bests. */
#define LANES_EVAL(i) \
    if (f##i && g0##i + g1##i + g2##i == 1) { \
        const int ch = g0##i ? 0 : (g1##i ? 1 : 2); \
        const __global float *wc = w + ch * n; \
        float16 best = g0##i ? a##i : (g1##i ? b##i : c##i); \
        const float e = ch == 0 ? e0 : (ch == 1 ? e1 : e2); \
        __global const float4 *st = strip + 2 * STRIPS * (ch * nblocks + k); \
        AXES_OF(i, u, box + 4 * (ch * nblocks + k)) \
        for (int s = 0; s < STRIPS; ++s) { \
            if (e < INF_F && !any16(strip_support(px##i, py##i, pz##i, st + 2 * s, u1, u2, u3) > best)) \
                continue; \
            for (int q = k * SLOTS + 16 * s; q < k * SLOTS + 16 * (s + 1); ++q) { \
                const float qx = nx[q], qy = ny[q], qz = nz[q]; \
                const float16 d = LANE_COSINES(i); \
                MAX16(best, wc[q] * d); \
            } \
        } \
        if (g0##i) a##i = best; else if (g1##i) b##i = best; else c##i = best; \
    } else if (f##i) { \
        AXES_OF(i, r, box0) AXES_OF(i, v, box1) AXES_OF(i, z, box2) \
        for (int s = 0; s < STRIPS; ++s) { \
            if (!((g0##i && STRIP_MAY(i, e0, strip + 2 * (STRIPS * k + s), r, a##i)) \
                  || (g1##i && STRIP_MAY(i, e1, strip + 2 * (STRIPS * (nblocks + k) + s), v, b##i)) \
                  || (g2##i && STRIP_MAY(i, e2, strip + 2 * (STRIPS * (2 * nblocks + k) + s), z, c##i)))) \
                continue; \
            for (int q = k * SLOTS + 16 * s; q < k * SLOTS + 16 * (s + 1); ++q) { \
                const float qx = nx[q], qy = ny[q], qz = nz[q]; \
                const float w0 = w[q], w1 = w[n + q], w2 = w[2 * n + q]; \
                LANES_STEP(i) \
            } \
        } \
    }

/* |a_j . p| over the lanes p of vector i for the axes of box bx, as u_1..u_3 (prefix u) */
#define AXES_OF(i, u, bx) \
    const float16 u##1 = abs16(px##i * (bx)[1].x + py##i * (bx)[1].y + pz##i * (bx)[1].z); \
    const float16 u##2 = abs16(px##i * (bx)[2].x + py##i * (bx)[2].y + pz##i * (bx)[2].z); \
    const float16 u##3 = abs16(px##i * (bx)[3].x + py##i * (bx)[3].y + pz##i * (bx)[3].z);

/* May a strip (box st, in the frame whose |a_j . p| are u_1..u_3) of a block whose largest
 * value is e lift some lane above its best b?  Always, for a block of infinite values. */
#define STRIP_MAY(i, e, st, u, b) \
    (!((e) < INF_F) || any16(strip_support(px##i, py##i, pz##i, st, u##1, u##2, u##3) > (b)))

/* The support of a strip's box over the lanes p: its centre . p + sum_j h_j |a_j . p| (it
 * holds every point w_q n_q of the strip, so no product there exceeds it) */
inline float16 strip_support(float16 px, float16 py, float16 pz, __global const float4 *st, float16 u1,
                             float16 u2, float16 u3)
{
    const float4 c = st[0], h = st[1];
    return px * c.x + py * c.y + pz * c.z + c.w * u1 + h.x * u2 + h.y * u3;
}

/* n_p . n_q for the lanes of vector i: one expression wherever it is taken, so it rounds alike */
#define LANE_COSINES(i) (px##i * qx + py##i * qy + pz##i * qz)

#define LANES_STEP(i) { \
    const float16 d = LANE_COSINES(i); \
    MAX16(a##i, w0 * d); MAX16(b##i, w1 * d); MAX16(c##i, w2 * d); }

#define LANES_STORE(i) \
    vstore16(a##i, LANES * t + i, out); vstore16(b##i, LANES * t + i, out + n); \
    vstore16(c##i, LANES * t + i, out + 2 * n);

/* The lane vectors of one query block, unrolled (private arrays would spill). */
#if LANES == 1
#define FOR_LANES(X) X(0)
#define ANY_GAIN() (f0)
#elif LANES == 4
#define FOR_LANES(X) X(0) X(1) X(2) X(3)
#define ANY_GAIN() (f0 || f1 || f2 || f3)
#endif

/* Source pixel q against every lane, all channels: a real pair, so a valid start. */
#define SEED_STEP(q_) { \
    const int q = (q_); \
    const float qx = nx[q], qy = ny[q], qz = nz[q]; \
    const float w0 = w[q], w1 = w[n + q], w2 = w[2 * n + q]; \
    FOR_LANES(LANES_STEP) }

__kernel void dilate_blocks(const int n, const int nblocks, __global const int *supers,
                            __global const int *sstart, const int s0, const int nquery,
                            __global const float *nx, __global const float *ny,
                            __global const float *nz, __global const float *w,
                            __global const float4 *cone, __global const float2 *cone_cs,
                            __global const float *ext, __global const float4 *box,
                            __global const float4 *strip, const int cap,
                            __global const int *count, __global const int *candidates,
                            __global const int *incumbent, __global float *out, __global int *work)
{
    const int i = get_global_id(0);
    if (i >= SUPER_BLOCKS * nquery) return;
    const int super = supers[s0 + i / SUPER_BLOCKS], t = sstart[super] + i % SUPER_BLOCKS;
    if (t >= sstart[super + 1] || count[t] > cap) return;
    int tested = 0, evaluated = 0;
    FOR_LANES(LANES_DECL)
    const float4 ct = cone[t];
    const float2 cst = cone_cs[t];
    /* every lane starts from the block's incumbents, which the listing pruned against */
    SEED_STEP(incumbent[t]) SEED_STEP(incumbent[nblocks + t]) SEED_STEP(incumbent[2 * nblocks + t])
    float m0, m1, m2;   /* smallest lane bests, per channel */
    {
        float16 l0 = (float16)(INF_F), l1 = (float16)(INF_F), l2 = (float16)(INF_F);
        FOR_LANES(LANES_MIN)
        m0 = min16(l0); m1 = min16(l1); m2 = min16(l2);
    }
    const int c_end = i * cap + count[t];
    for (int c = i * cap; c < c_end; ++c) {
        const int k = candidates[c];
        const float4 ck = cone[k];
        const float2 csk = cone_cs[k];
        const float e0 = ext[k], e1 = ext[nblocks + k], e2 = ext[2 * nblocks + k];
        __global const float4 *box0 = box + 4 * k, *box1 = box + 4 * (nblocks + k),
                              *box2 = box + 4 * (2 * nblocks + k);
        /* the whole block first, with scalars: a channel helps no lane if its largest value
         * at the closest angle of the two cones cannot beat the smallest lane best.  (The box's
         * bound over the whole query cone, its 8 corners with two square roots each, cost as
         * much as the lane vectors' own box tests below, and less was left for those: the
         * opening 0.65-0.9x without it.) */
        const float cc = cos_closest(CONE_DOT(ct, ck), cst.x, cst.y, csk.x, csk.y);
        const int h0 = may_beat(e0, cc, m0), h1 = may_beat(e1, cc, m1), h2 = may_beat(e2, cc, m2);
        if (!(h0 || h1 || h2))
            continue;
        ++tested;
        FOR_LANES(LANES_GAIN)
        if (!ANY_GAIN())
            continue;
        ++evaluated;
        const int q_end = (k + 1) * SLOTS;
        FOR_LANES(LANES_EVAL)
        float16 l0 = (float16)(INF_F), l1 = (float16)(INF_F), l2 = (float16)(INF_F);
        FOR_LANES(LANES_MIN)
        m0 = min16(l0); m1 = min16(l1); m2 = min16(l2);
    }
    FOR_LANES(LANES_STORE)
    work[2 * t] = tested;
    work[2 * t + 1] = evaluated;
}

/* The erosion's reciprocals, out = 1 / w on disk slots (nz > 0) and 0 in the padding, for
 * the 3 channels of n slots: one work item per slot.  1 / 0 is +inf. */
__kernel void reciprocal_inside(const int n, __global const float *nz, __global const float *w,
                                __global float *out)
{
    const int q = get_global_id(0);
    if (q >= n) return;
    const int inside = nz[q] > 0.0f;
    for (int c = 0; c < 3; ++c)
        out[c * n + q] = inside ? 1.0f / w[c * n + q] : 0.0f;
}

/* One work item per block k: per channel the largest value (ext), the normal
 * of the pixel holding it (ext_n, first in slot order on ties) and the
 * smallest (own), over the block's count[k] pixels of the padded layout. */
__kernel void block_stats(const int nblocks, const int n, __global const int *count,
                          __global const float *nx, __global const float *ny,
                          __global const float *nz, __global const float *w,
                          __global float *ext, __global float4 *ext_n, __global float *own,
                          __global int *ext_q)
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
        ext_q[c * nblocks + k] = arg;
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

/* One work item per block k: per channel c the oriented box that holds the
 * block's points w_q n_q, written as four float4 at box[4 * (c * K + k)]:
 * the centre, then the axes a_1..a_3 with their half-extents in .w.  The
 * last axis is the normal of the plane the points lie nearest to (cross
 * product of two rows of their covariance, exact for a flat patch), so the
 * box's support near that direction is tight to second order.  Any
 * orthonormal frame bounds correctly; each half-extent is widened by
 * slack * (the block's largest value) for float32 rounding.  A channel
 * whose largest value is infinite gets an infinite box. */
inline float3 unit3(float3 v, float3 fallback)
{
    const float l2 = v.x * v.x + v.y * v.y + v.z * v.z;
    return l2 > 1e-30f ? v * (1.0f / sqrt_f(l2)) : fallback;
}

__kernel void block_boxes(const int nblocks, const int n, const float slack, __global const int *count,
                          __global const float *nx, __global const float *ny,
                          __global const float *nz, __global const float *w, __global float4 *box,
                          __global float4 *strip)
{
    const int k = get_global_id(0);
    if (k >= nblocks) return;
    const int first = k * SLOTS, last = first + count[k];
    const float inv = 1.0f / (float)(last - first);
    for (int c = 0; c < 3; ++c) {
        const __global float *wc = w + c * n;
        __global float4 *out = box + 4 * (c * nblocks + k);
        __global float4 *sout = strip + 2 * STRIPS * (c * nblocks + k);
        float e = 0.0f, mx = 0.0f, my = 0.0f, mz = 0.0f;
        for (int q = first; q < last; ++q)
            e = wc[q] > e ? wc[q] : e;
        /* the box is fitted to the points divided by e (above 1): the squares and cross
         * products below would overflow for the large values of an erosion's reciprocals */
        const float scale = e > 1.0f ? 1.0f / e : 1.0f;
        for (int q = first; q < last; ++q) {
            const float x = wc[q] * scale;
            mx += x * nx[q]; my += x * ny[q]; mz += x * nz[q];
        }
        if (!(e < INF_F)) {
            out[0] = (float4)(0.0f);
            out[1] = (float4)(1.0f, 0.0f, 0.0f, INF_F);
            out[2] = (float4)(0.0f, 1.0f, 0.0f, INF_F);
            out[3] = (float4)(0.0f, 0.0f, 1.0f, INF_F);
            for (int s = 0; s < STRIPS; ++s) {   /* unread: dilate_blocks tests no strip of such a block */
                sout[2 * s] = (float4)(0.0f, 0.0f, 0.0f, INF_F);
                sout[2 * s + 1] = (float4)(INF_F, INF_F, 0.0f, 0.0f);
            }
            continue;
        }
        mx *= inv; my *= inv; mz *= inv;
        float cxx = 0.0f, cxy = 0.0f, cxz = 0.0f, cyy = 0.0f, cyz = 0.0f, czz = 0.0f;
        for (int q = first; q < last; ++q) {
            const float x = wc[q] * scale;
            const float dx = x * nx[q] - mx, dy = x * ny[q] - my, dz = x * nz[q] - mz;
            cxx += dx * dx; cxy += dx * dy; cxz += dx * dz;
            cyy += dy * dy; cyz += dy * dz; czz += dz * dz;
        }
        const float3 r0 = (float3)(cxx, cxy, cxz), r1 = (float3)(cxy, cyy, cyz), r2 = (float3)(cxz, cyz, czz);
        const float3 x01 = cross(r0, r1), x02 = cross(r0, r2), x12 = cross(r1, r2);
        const float l01 = CONE_DOT(x01, x01), l02 = CONE_DOT(x02, x02), l12 = CONE_DOT(x12, x12);
        const float3 thin = l01 >= l02 && l01 >= l12 ? x01 : (l02 >= l12 ? x02 : x12);
        const float3 a3 = unit3(thin, (float3)(0.0f, 0.0f, 1.0f));
        const float n0 = CONE_DOT(r0, r0), n1 = CONE_DOT(r1, r1), n2 = CONE_DOT(r2, r2);
        const float3 wide = n0 >= n1 && n0 >= n2 ? r0 : (n1 >= n2 ? r1 : r2);
        const float3 other = (a3.x * a3.x < 0.5f) ? (float3)(1.0f, 0.0f, 0.0f) : (float3)(0.0f, 1.0f, 0.0f);
        const float3 a1 = unit3(wide - CONE_DOT(wide, a3) * a3,
                                unit3(other - CONE_DOT(other, a3) * a3, (float3)(0.0f, 1.0f, 0.0f)));
        const float3 a2 = unit3(cross(a3, a1), (float3)(0.0f, 0.0f, 1.0f));
        /* the extents along the axes, of the block and of each strip (16 slots) of it */
        float3 lo[STRIPS], hi[STRIPS];
        for (int s = 0; s < STRIPS; ++s) { lo[s] = (float3)(INF_F); hi[s] = (float3)(-INF_F); }
        for (int q = first; q < last; ++q) {
            const float x = wc[q] * scale;
            const float3 d = (float3)(x * nx[q] - mx, x * ny[q] - my, x * nz[q] - mz);
            const float3 t = (float3)(CONE_DOT(d, a1), CONE_DOT(d, a2), CONE_DOT(d, a3));
            const int s = (q - first) / 16;
            lo[s] = t < lo[s] ? t : lo[s];
            hi[s] = t > hi[s] ? t : hi[s];
        }
        float3 blo = lo[0], bhi = hi[0];
        for (int s = 1; s < STRIPS; ++s) { blo = lo[s] < blo ? lo[s] : blo; bhi = hi[s] > bhi ? hi[s] : bhi; }
        const float pad = slack * e + 1e-30f, unscale = e > 1.0f ? e : 1.0f;
        const float3 m = (float3)(mx, my, mz);
#define BOX_CENTRE(l, h) (m + 0.5f * ((l).x + (h).x) * a1 + 0.5f * ((l).y + (h).y) * a2 + 0.5f * ((l).z + (h).z) * a3)
        out[0] = (float4)(BOX_CENTRE(blo, bhi) * unscale, 0.0f);
        out[1] = (float4)(a1, 0.5f * (bhi.x - blo.x) * unscale + pad);
        out[2] = (float4)(a2, 0.5f * (bhi.y - blo.y) * unscale + pad);
        out[3] = (float4)(a3, 0.5f * (bhi.z - blo.z) * unscale + pad);
        /* a strip's box: the block's axes (so a query pixel's |a_i . p| serve all strips),
         * its own centre and half-extents; a strip of padding alone can lift nothing */
        for (int s = 0; s < STRIPS; ++s) {
            if (16 * s >= last - first) {
                sout[2 * s] = (float4)(0.0f, 0.0f, 0.0f, -INF_F);
                sout[2 * s + 1] = (float4)(-INF_F, -INF_F, 0.0f, 0.0f);
                continue;
            }
            const float3 h = 0.5f * (hi[s] - lo[s]) * unscale + pad;
            sout[2 * s] = (float4)(BOX_CENTRE(lo[s], hi[s]) * unscale, h.x);
            sout[2 * s + 1] = (float4)(h.y, h.z, 0.0f, 0.0f);
        }
#undef BOX_CENTRE
    }
}

/* One work item per group g (a super-block of blocks, or a hyper-block of
 * super-blocks): per channel c the box holding its children's boxes
 * child[4 * (c * nchildren + k)] (so every point w_q n_q of the group), in the
 * frame of the box of the group's best block gbest[c * G + g], at
 * gbox[4 * (c * G + g)] like block_boxes; widened by slack * the largest
 * value.  A channel whose largest value is infinite gets an infinite box. */
__kernel void group_boxes(const int ngroups, const int nchildren, const int nblocks, const float slack,
                          __global const int *gstart, __global const int *gbest, __global const float *gext,
                          __global const float4 *box, __global const float4 *child, __global float4 *gbox)
{
    const int g = get_global_id(0);
    if (g >= ngroups) return;
    for (int c = 0; c < 3; ++c) {
        __global float4 *out = gbox + 4 * (c * ngroups + g);
        const float e = gext[c * ngroups + g];
        if (!(e < INF_F)) {
            out[0] = (float4)(0.0f);
            out[1] = (float4)(1.0f, 0.0f, 0.0f, INF_F);
            out[2] = (float4)(0.0f, 1.0f, 0.0f, INF_F);
            out[3] = (float4)(0.0f, 0.0f, 1.0f, INF_F);
            continue;
        }
        __global const float4 *frame = box + 4 * (c * nblocks + gbest[c * ngroups + g]);
        const float3 a1 = frame[1].xyz, a2 = frame[2].xyz, a3 = frame[3].xyz;
        float lo1 = INF_F, hi1 = -INF_F, lo2 = INF_F, hi2 = -INF_F, lo3 = INF_F, hi3 = -INF_F;
        for (int k = gstart[g]; k < gstart[g + 1]; ++k) {
            __global const float4 *b = child + 4 * (c * nchildren + k);
            const float3 cc = b[0].xyz, u = b[1].xyz * b[1].w, v = b[2].xyz * b[2].w, z = b[3].xyz * b[3].w;
#define SPAN(a, lo, hi) { \
            const float m_ = CONE_DOT(cc, a); \
            const float r_ = __builtin_fabsf(CONE_DOT(u, a)) + __builtin_fabsf(CONE_DOT(v, a)) \
                + __builtin_fabsf(CONE_DOT(z, a)); \
            lo = m_ - r_ < lo ? m_ - r_ : lo; hi = m_ + r_ > hi ? m_ + r_ : hi; }
            SPAN(a1, lo1, hi1) SPAN(a2, lo2, hi2) SPAN(a3, lo3, hi3)
#undef SPAN
        }
        const float pad = slack * e + 1e-30f;
        out[0] = (float4)(0.5f * (lo1 + hi1) * a1 + 0.5f * (lo2 + hi2) * a2 + 0.5f * (lo3 + hi3) * a3, 0.0f);
        out[1] = (float4)(a1, 0.5f * (hi1 - lo1) + pad);
        out[2] = (float4)(a2, 0.5f * (hi2 - lo2) + pad);
        out[3] = (float4)(a3, 0.5f * (hi3 - lo3) + pad);
    }
}
