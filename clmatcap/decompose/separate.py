"""Low-/high-frequency separation by a hemispherical morphological opening (paper §4.1).

The low-frequency component is the opening dilate(erode(v)) of each colour
channel, where the neighbourhood of a pixel is its whole hemisphere and the
cosine n_p·n_q weights the values::

    erode(p)  = min_{q: n_p·n_q > 0} v_q / (n_p·n_q)
    dilate(p) = max_{q: n_p·n_q > 0} v_q · (n_p·n_q)

The high-frequency component is the input minus the opening.  Since an
opening never exceeds its input, both are ≥ 0 and add up to the input.

Real files break the literal definition: one black pixel anywhere in a
hemisphere (a dead pixel, an outline, the dark anti-aliased rim most MatCaps
have) drives the erosion's minimum to 0 over that whole hemisphere, and the
low component vanishes.  So by default (``sources="trusted"``) the erosion
takes its minimum over *trusted* sources only:

* untrusted rim pixels are left out as sources (:func:`untrusted_rim`): the
  dark anti-aliased blend with the background in the outer ``RIM_BAND_PX``
  pixels, and a dark ring (an outline, or a margin the disk detection kept)
  that runs round the rim;
* a dark speck is replaced by its surroundings: a pixel that a small
  grey-level closing (``SPECK_PX`` × ``SPECK_PX``) raises by more than
  ``SPECK_CONTRAST`` of the closed value is a dead pixel, an outline or a
  thin dark line, and takes the closed value.  Smooth shading is left exactly
  as it is: a closing raises it by a tiny fraction at most.

The dilation is the paper's, over every pixel, and the result is clipped to
the input (the closing only raises sources, so the opening of the trusted
sources may exceed the input at a dark speck: there the low component is the
input and the high component 0).  On a clean MatCap the rim is trusted and
the closing changes next to nothing, so the result stays within a stated
tolerance of the exact opening (``tests/test_real_art.py``: mean ≤ 0.1 %,
max ≤ 5 % of the peak).  ``sources="all"`` is the paper's literal opening.

Two exact evaluations share ``kernels/separate.cl``:

``reference``
    The definition itself, every pixel against every pixel: O(M²).
``blocks`` (the default)
    Branch and bound over 8×8 blocks of disk pixels (see the kernel file);
    the surviving pairs are evaluated with the reference's arithmetic, so
    the two give the same floats.
"""

from __future__ import annotations

import functools
import logging
import time
from dataclasses import dataclass

import numpy as np
import pyopencl as cl
from scipy import ndimage

from clmatcap.conventions import Disk, disk_mask, disk_normals, disk_uv, luminance
from clmatcap.opencl.device import get_program, get_queue, round_up

log = logging.getLogger(__name__)

METHODS = ("blocks", "reference")
SOURCES = ("trusted", "all")
# Anti-aliased and outlined rims are 1-3 px wide whatever the image size.
RIM_BAND_PX = 3.0
SPECK_PX = 5
# A ring is a dark rim when it is at most this fraction of the disk's typical
# level (the median inside ρ < 0.8), along more than half of the circumference.
DARK_RIM_LEVEL = 0.1
DARK_RIM_MAX = 0.15  # the widest band, as a fraction of the radius
# An anti-aliased rim pixel is darker than this fraction of its neighbour
# AA_REACH_PX further in; smooth shading, even a cosine falling to the rim,
# changes less over that reach, except a cosine in its last pixel or two.
AA_RATIO = 0.8
AA_REACH_PX = 2.5
AA_RING_FRACTION = 0.9
AA_RATIO_MAPS = 0.55
SPECK_CONTRAST = 0.25
BLOCK = 8
SLOTS = BLOCK * BLOCK
SUPER = 4  # blocks per super-block side
# Cone angles are widened by this much (radians) so float rounding in the
# bounds can never prune a block that holds the true extremum.
CONE_SLACK = 2e-3
REFERENCE_LOCAL = 64
TILE_LOCAL = 8
# Room for the surviving-block lists (an int per entry); a block that keeps
# more is handled by a second pass with a larger slab.
CANDIDATE_SLAB_BYTES = 128 << 20


@dataclass(frozen=True)
class DiskGeometry:
    """Disk pixels in block-major order, with a bounding cone per block."""

    rows: np.ndarray  # (m,) image row of each compact pixel
    cols: np.ndarray  # (m,) image column
    normals: np.ndarray  # (3, m) float32, structure of arrays
    start: np.ndarray  # (K + 1,) int32: block k holds start[k]..start[k+1]-1
    count: np.ndarray  # (K,) int32
    slot: np.ndarray  # (m,) position of each pixel inside its block
    cone: np.ndarray  # (K, 4) float32: centre xyz, angle
    cone_cs: np.ndarray  # (K, 2) float32: cos, sin of the angle
    sstart: np.ndarray  # (S + 1,) int32: super-block s holds blocks sstart[s]..sstart[s+1]-1
    scone: np.ndarray  # (S, 4) float32
    scone_cs: np.ndarray  # (S, 2) float32
    hstart: np.ndarray  # (H + 1,) int32: hyper-block h holds super-blocks hstart[h]..hstart[h+1]-1
    hcone: np.ndarray  # (H, 4) float32
    hcone_cs: np.ndarray  # (H, 2) float32

    @property
    def nhypers(self) -> int:
        return self.hstart.size - 1

    @property
    def nsupers(self) -> int:
        return self.sstart.size - 1

    @property
    def padded_index(self) -> np.ndarray:
        """Where each compact pixel sits in the layout padded to SLOTS per block."""
        return np.repeat(np.arange(self.nblocks), self.count) * SLOTS + self.slot

    def padded(self, compact: np.ndarray) -> np.ndarray:
        """(3, m) compact values to (3, K·SLOTS), zeros in the padding."""
        out = np.zeros((compact.shape[0], self.nblocks * SLOTS), dtype=np.float32)
        out[:, self.padded_index] = compact
        return out

    @property
    def m(self) -> int:
        return self.rows.size

    @property
    def nblocks(self) -> int:
        return self.count.size


def _cones(normals: np.ndarray, first: np.ndarray, count: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre and half-angle (widened by CONE_SLACK) of consecutive groups of unit normals (3, m)."""
    mean = np.add.reduceat(normals, first, axis=1)
    centre = mean / np.linalg.norm(mean, axis=0, keepdims=True)
    cosines = np.einsum("im,im->m", np.repeat(centre, count, axis=1), normals)
    angle = np.arccos(np.clip(np.minimum.reduceat(cosines, first), -1.0, 1.0))
    return centre, np.minimum(angle + CONE_SLACK, np.pi)


def _runs(ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and length of each run of equal consecutive ids."""
    first = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
    return first, np.diff(np.append(first, ids.size))


def _group_cones(centre, angle, weight, first, count):
    """Cones holding consecutive groups of cones (centres (3, k), angles, weights)."""
    mean = np.add.reduceat(centre * weight, first, axis=1)
    g_centre = mean / np.linalg.norm(mean, axis=0, keepdims=True)
    spread = np.arccos(np.clip(np.einsum("im,im->m", np.repeat(g_centre, count, axis=1), centre), -1, 1))
    # No clipping below π: a group spanning more than a hemisphere of normals
    # (a small disk's hyper-block) must keep a cone that holds it.
    return g_centre, np.minimum(np.maximum.reduceat(spread + angle, first), np.pi)


def _cone_arrays(centre: np.ndarray, angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    cone = np.concatenate([centre.T, angle[:, None]], axis=1).astype(np.float32)
    cone_cs = np.stack([np.cos(angle), np.sin(angle)], axis=1).astype(np.float32)
    return cone, cone_cs


@functools.lru_cache(maxsize=16)
def disk_geometry(disk: Disk, block: int = BLOCK) -> DiskGeometry:
    """Block-major layout of a disk's pixels with block and super-block cones.

    Cached: it depends on the disk only, so a library of same-size MatCaps
    computes it once.
    """
    normals, mask = disk_normals(disk)
    rows, cols = np.nonzero(mask)
    if rows.size == 0:
        raise ValueError(f"disk {disk} holds no pixel")
    bx = (cols - cols.min()) // block
    by = (rows - rows.min()) // block
    block_id = by * (bx.max() + 1) + bx
    sx, sy = bx // SUPER, by // SUPER
    super_id = sy * (sx.max() + 1) + sx
    hx, hy = sx // SUPER, sy // SUPER
    hyper_id = hy * (hx.max() + 1) + hx
    order = np.lexsort((cols, rows, block_id, super_id, hyper_id))
    rows, cols, block_id, super_id, hyper_id = (a[order] for a in (rows, cols, block_id, super_id, hyper_id))
    first, count = _runs(block_id)
    start = np.append(first, rows.size).astype(np.int32)
    slot = np.arange(rows.size) - np.repeat(first, count)
    n = normals[rows, cols].T.astype(np.float64)  # (3, m)
    centre, angle = _cones(n, first, count)
    cone, cone_cs = _cone_arrays(centre, angle)
    # Super-blocks group consecutive blocks, hyper-blocks consecutive super-blocks.
    sfirst, scount = _runs(super_id[first])
    s_centre, s_angle = _group_cones(centre, angle, count, sfirst, scount)
    scone, scone_cs = _cone_arrays(s_centre, s_angle)
    hfirst, hcount = _runs(hyper_id[first][sfirst])
    h_centre, h_angle = _group_cones(s_centre, s_angle, np.add.reduceat(count, sfirst), hfirst, hcount)
    hcone, hcone_cs = _cone_arrays(h_centre, h_angle)
    log.debug(
        "disk geometry: %d pixels, %d blocks of %d², %d super-blocks, %d hyper-blocks",
        rows.size,
        count.size,
        block,
        sfirst.size,
        hfirst.size,
    )
    return DiskGeometry(
        rows,
        cols,
        np.ascontiguousarray(n, dtype=np.float32),
        start,
        count.astype(np.int32),
        slot,
        cone,
        cone_cs,
        np.append(sfirst, count.size).astype(np.int32),
        scone,
        scone_cs,
        np.append(hfirst, sfirst.size).astype(np.int32),
        hcone,
        hcone_cs,
    )


class Morphology:
    """Compiled erosion/dilation programs and per-disk device buffers for one context."""

    def __init__(self, ctx: cl.Context):
        self.ctx = ctx
        self.queue = get_queue(ctx)
        # Kernel objects are fetched once: pyopencl makes a new one per attribute access.
        self.kernels = {
            op: {
                k.function_name: k
                for k in get_program(ctx, "separate", DILATE=int(op == "dilate")).all_kernels()
            }
            for op in ("erode", "dilate")
        }
        self._geometry_key = None
        self._buffers: dict[str, cl.Buffer] = {}
        self.last_candidate_fraction = float("nan")
        self._cap_hint: dict[int, int] = {}  # by id of the (cached) geometry

    def _buffer(self, array: np.ndarray) -> cl.Buffer:
        return cl.Buffer(
            self.ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(array)
        )

    def _geometry(self, geo: DiskGeometry) -> dict[str, cl.Buffer]:
        """Device copies of a disk's layout, kept while the same disk comes back."""
        if self._geometry_key is not geo:
            padded_n = geo.padded(geo.normals)
            self._buffers = {
                "nx": self._buffer(geo.normals[0]),
                "ny": self._buffer(geo.normals[1]),
                "nz": self._buffer(geo.normals[2]),
                "pnx": self._buffer(padded_n[0]),
                "pny": self._buffer(padded_n[1]),
                "pnz": self._buffer(padded_n[2]),
                "cone": self._buffer(geo.cone),
                "cone_cs": self._buffer(geo.cone_cs),
                "scone": self._buffer(geo.scone),
                "scone_cs": self._buffer(geo.scone_cs),
                "sstart": self._buffer(geo.sstart),
                "count": self._buffer(geo.count),
                "hcone": self._buffer(geo.hcone),
                "hcone_cs": self._buffer(geo.hcone_cs),
                "hstart": self._buffer(geo.hstart),
            }
            self._geometry_key = geo
        return self._buffers

    def apply(self, op: str, values: np.ndarray, geo: DiskGeometry, *, method: str = "blocks") -> np.ndarray:
        """Erode or dilate compact values (3, m) ≥ 0; returns (3, m) float32."""
        if method not in METHODS:
            raise ValueError(f"unknown opening method {method!r}; choose from {', '.join(METHODS)}")
        values = np.ascontiguousarray(values, dtype=np.float32)
        if method == "reference":
            return self._reference(op, values, geo)
        w = self._upload_padded(values, geo)
        out = self._erode(w, geo) if op == "erode" else self._dilate(w, geo)
        return self._download_compact(out, geo)

    def opening(self, values: np.ndarray, geo: DiskGeometry) -> tuple[np.ndarray, np.ndarray]:
        """(eroded, opened) of compact values by the block method, kept on the device in between."""
        eroded = self._erode(self._upload_padded(values, geo), geo)
        opened = self._dilate(eroded, geo)
        return self._download_compact(eroded, geo), self._download_compact(opened, geo)

    def _reference(self, op: str, values: np.ndarray, geo: DiskGeometry) -> np.ndarray:
        buffers = self._geometry(geo)
        out = np.empty_like(values)
        out_buf = cl.Buffer(self.ctx, cl.mem_flags.WRITE_ONLY, out.nbytes)
        self.kernels[op]["morph_reference"](
            self.queue,
            (round_up(geo.m, REFERENCE_LOCAL),),
            (REFERENCE_LOCAL,),
            np.int32(geo.m),
            buffers["nx"],
            buffers["ny"],
            buffers["nz"],
            self._buffer(values),
            out_buf,
        )
        cl.enqueue_copy(self.queue, out, out_buf)
        return out

    # -- block method: values live on the device in the padded layout ------

    def _upload_padded(self, values: np.ndarray, geo: DiskGeometry) -> cl.Buffer:
        return cl.Buffer(
            self.ctx, cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR, hostbuf=geo.padded(values)
        )

    def _download_compact(self, buf: cl.Buffer, geo: DiskGeometry) -> np.ndarray:
        out = np.empty((3, geo.nblocks * SLOTS), dtype=np.float32)
        cl.enqueue_copy(self.queue, out, buf)
        return np.ascontiguousarray(out[:, geo.padded_index])

    def _new(self, floats: int) -> cl.Buffer:
        return cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE, 4 * floats)

    def _reciprocal(self, buf: cl.Buffer, geo: DiskGeometry) -> cl.Buffer:
        n = geo.nblocks * SLOTS
        out = self._new(3 * n)
        self.kernels["dilate"]["reciprocal"](
            self.queue, (round_up(n, 64),), (64,), np.int32(n), self._geometry(geo)["pnz"], buf, out
        )
        return out

    def _erode(self, v: cl.Buffer, geo: DiskGeometry) -> cl.Buffer:
        """erode(v) = 1 / D(1 / v): see dilate_blocks in kernels/separate.cl."""
        return self._reciprocal(self._dilate(self._reciprocal(v, geo), geo), geo)

    def _dilate(self, w: cl.Buffer, geo: DiskGeometry) -> cl.Buffer:
        """D(w)(p) = max_q w_q (n_p·n_q) by branch and bound, w ≥ 0 (+inf allowed), padded layout."""
        buffers = self._geometry(geo)
        kernels = self.kernels["dilate"]
        nblocks, nsupers, n = geo.nblocks, geo.nsupers, geo.nblocks * SLOTS
        ext, own, ext_n = self._new(3 * nblocks), self._new(3 * nblocks), self._new(12 * nblocks)
        kernels["block_stats"](
            self.queue,
            (round_up(nblocks, 16),),
            (16,),
            np.int32(nblocks),
            np.int32(n),
            buffers["count"],
            buffers["pnx"],
            buffers["pny"],
            buffers["pnz"],
            w,
            ext,
            ext_n,
            own,
        )
        nhypers = geo.nhypers
        sext, sext_n, sbest = self._new(3 * nsupers), self._new(12 * nsupers), self._new(3 * nsupers)
        kernels["group_stats"](
            self.queue,
            (round_up(nsupers, 16),),
            (16,),
            np.int32(nsupers),
            np.int32(nblocks),
            buffers["sstart"],
            ext,
            ext_n,
            np.int32(1),
            sbest,
            sext,
            sext_n,
            sbest,
        )
        hext, hext_n, hbest = self._new(3 * nhypers), self._new(12 * nhypers), self._new(3 * nhypers)
        kernels["group_stats"](
            self.queue,
            (round_up(nhypers, 16),),
            (16,),
            np.int32(nhypers),
            np.int32(nsupers),
            buffers["hstart"],
            sext,
            sext_n,
            np.int32(0),
            sbest,
            hext,
            hext_n,
            hbest,
        )
        count = np.empty(nblocks, dtype=np.int32)
        count_buf = cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE, count.nbytes)
        # Start from the largest list this disk needed before (the erosion's
        # dilation tells the opening's), so the pass rarely runs twice.
        cap = min(nblocks, max(64, CANDIDATE_SLAB_BYTES // (4 * nblocks), self._cap_hint.get(id(geo), 0)))
        while True:
            candidates = cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE, 4 * nblocks * cap)
            kernels["block_candidates"](
                self.queue,
                (round_up(nblocks, 16),),
                (16,),
                np.int32(nblocks),
                np.int32(nsupers),
                np.int32(nhypers),
                np.int32(cap),
                buffers["cone"],
                buffers["cone_cs"],
                ext,
                ext_n,
                own,
                buffers["scone"],
                buffers["scone_cs"],
                sext,
                sext_n,
                sbest,
                buffers["sstart"],
                buffers["hcone"],
                buffers["hcone_cs"],
                hext,
                hext_n,
                hbest,
                buffers["hstart"],
                count_buf,
                candidates,
            )
            cl.enqueue_copy(self.queue, count, count_buf)
            if count.max() <= cap:
                break
            cap = int(count.max())  # rare: some block keeps more candidates than the slab holds
            self._cap_hint[id(geo)] = cap
        self.last_candidate_fraction = float(count.sum()) / float(nblocks) ** 2
        log.debug("%.2f%% of block pairs survive the bounds", 100 * self.last_candidate_fraction)
        out = self._new(3 * n)
        kernels["dilate_blocks"](
            self.queue,
            (round_up(nblocks, TILE_LOCAL),),
            (TILE_LOCAL,),
            np.int32(n),
            np.int32(nblocks),
            buffers["pnx"],
            buffers["pny"],
            buffers["pnz"],
            w,
            buffers["cone"],
            buffers["cone_cs"],
            ext,
            np.int32(cap),
            count_buf,
            candidates,
            out,
        )
        return out


@functools.cache
def _morphology(ctx: cl.Context) -> Morphology:
    return Morphology(ctx)


@dataclass
class Separation:
    """Result of :func:`separate`: the two components and what it cost."""

    low: np.ndarray
    high: np.ndarray
    eroded: np.ndarray
    method: str
    timings_s: dict
    sources: str = "all"
    specks: int = 0  # dark specks filled in the erosion's sources


def rim_depth(disk: Disk) -> np.ndarray:
    """(H, W) distance in pixels from each pixel centre to the rim, r(1 - ρ) (negative outside)."""
    u, v = disk_uv(disk)
    return disk.r * (1.0 - np.sqrt(u * u + v * v))


def rim_band_mask(disk: Disk, band_px: float = RIM_BAND_PX) -> np.ndarray:
    """(H, W) bool: disk pixels within ``band_px`` of the rim."""
    depth = rim_depth(disk)
    return (depth > 0.0) & (depth <= band_px)


def dark_ring_width(lum: np.ndarray, disk: Disk) -> float:
    """Width in pixels of a dark ring round the rim (an outline, or a margin the disk kept); 0 if none.

    Along 360 radii the depth from the rim to the first pixel brighter than
    ``DARK_RIM_LEVEL`` of the disk's typical level (the median inside ρ < 0.8)
    is measured.  A ring runs all round: the median depth exceeds
    ``RIM_BAND_PX``.  Its width then covers nine radii in ten, up to
    ``DARK_RIM_MAX`` of the radius.  A shadow that reaches the rim on one side
    is not a ring (its median depth is small) and is left alone.
    """
    mask = disk_mask(disk)
    u, v = disk_uv(disk)
    core = mask & (u * u + v * v < 0.64)
    if not core.any():
        return 0.0
    typical = float(np.median(lum[core]))
    if not typical > 0.0:
        return 0.0
    limit = DARK_RIM_MAX * disk.r
    depth = np.arange(0.5, max(limit, 1.0), 0.5)
    angle = np.linspace(0.0, 2.0 * np.pi, 360, endpoint=False)
    rad = disk.r - depth[None, :]
    xi = np.clip(np.floor(disk.cx + rad * np.cos(angle)[:, None]).astype(np.int64), 0, disk.width - 1)
    yi = np.clip(np.floor(disk.cy - rad * np.sin(angle)[:, None]).astype(np.int64), 0, disk.height - 1)
    lit = (lum[yi, xi] > DARK_RIM_LEVEL * typical) & mask[yi, xi]
    reach = np.where(lit.any(axis=1), depth[np.argmax(lit, axis=1)], limit)
    if float(np.median(reach)) <= RIM_BAND_PX:
        return 0.0
    return float(min(limit, np.percentile(reach, 90.0) + 1.0))


def untrusted_rim(
    lum: np.ndarray, disk: Disk, *, band_px: float | None = None, ratio: float = AA_RATIO, ring: bool = True
) -> np.ndarray:
    """(H, W) bool: rim pixels whose values are not the sphere's shading.

    With ``band_px`` given, simply the band of that width.  Otherwise (found
    on the image): a dark ring's band (:func:`dark_ring_width`), and, within
    ``RIM_BAND_PX`` of the rim, each pixel darker than ``ratio`` times the
    pixel ``AA_REACH_PX`` further in along its radius, when pixels darker than
    ``AA_RATIO`` times it make up ``AA_RING_FRACTION`` of the outermost ring:
    the anti-aliased blend with a dark background, which runs all round.
    The erosion leaves out everything darker than ``AA_RATIO`` (so the low
    component keeps its level); the maps only what is darker than
    ``AA_RATIO_MAPS``, since a half-dark rim pixel still tells the maps more
    about the back than the fill can.  ``ring=False`` leaves a dark ring in
    (the maps keep an outline: it is part of the art, and the identity
    render must show it).  A clean rim, whose shading runs on smoothly, is
    kept whole.
    """
    if band_px is not None:
        return rim_band_mask(disk, band_px)
    depth = rim_depth(disk)
    mask = depth > 0.0
    width = dark_ring_width(lum, disk)
    untrusted = mask & (depth <= width) if ring else np.zeros_like(mask)
    if width > 0.0 and not ring:
        return untrusted  # an outline's outer pixels are the outline, not a blend
    blend = _blend_ratios(lum, disk)
    if blend is not None:
        jj, ii, _, ratios = blend
        dark = ratios < ratio
        untrusted[jj[dark], ii[dark]] = True
    return untrusted


def _blend_ratios(lum: np.ndarray, disk: Disk):
    """Pixels within ``RIM_BAND_PX`` of the rim and their ratio to the pixel ``AA_REACH_PX`` further in,
    when the rim is blended with a dark background all round; None when it is not.

    A blend darkens the whole outer ring; smooth shading darkens it only where
    the light falls off toward the rim.
    """
    depth = rim_depth(disk)
    near = (depth > 0.0) & (depth <= RIM_BAND_PX)
    jj, ii = np.nonzero(near)
    x, y = ii + 0.5 - disk.cx, jj + 0.5 - disk.cy
    rad = np.hypot(x, y)
    scale = np.maximum(rad - AA_REACH_PX, 0.0) / np.maximum(rad, 1e-9)
    xi = np.clip(np.floor(disk.cx + x * scale).astype(np.int64), 0, disk.width - 1)
    yi = np.clip(np.floor(disk.cy + y * scale).astype(np.int64), 0, disk.height - 1)
    inward = lum[yi, xi]
    with np.errstate(invalid="ignore", divide="ignore"):
        ratios = np.where(inward > 0, lum[jj, ii] / inward, 1.0)
    outer = depth[jj, ii] <= 1.5
    if not outer.any() or np.mean(ratios[outer] < AA_RATIO) < AA_RING_FRACTION:
        return None
    return jj, ii, depth[jj, ii], ratios


def trusted_sources(values: np.ndarray, disk: Disk, untrusted: np.ndarray) -> tuple[np.ndarray, int]:
    """The erosion's sources, and how many pixels were specks.

    Dark specks are filled by a closing, untrusted pixels and the outside are
    +inf.  ``values`` is (H, W, 3), ≥ 0.  The closing sees in-disk pixels
    only, so the outside of the disk never leaks in.
    """
    mask = disk_mask(disk)
    out = np.empty(values.shape, np.float32)
    size = (int(SPECK_PX), int(SPECK_PX))
    specks = np.zeros(mask.shape, bool)
    for c in range(values.shape[2]):
        grown = ndimage.grey_dilation(
            np.where(mask, values[..., c], -np.inf), size=size, mode="constant", cval=-np.inf
        )
        closed = ndimage.grey_erosion(np.where(mask, grown, np.inf), size=size, mode="constant", cval=np.inf)
        speck = mask & (values[..., c] < (1.0 - SPECK_CONTRAST) * closed)
        out[..., c] = np.where(speck, closed, values[..., c])
        specks |= speck
    bad = ~mask | untrusted
    out[bad] = np.inf
    return out, int(np.count_nonzero(specks & ~bad))


def separate(
    ctx: cl.Context,
    rgb: np.ndarray,
    disk: Disk,
    *,
    method: str = "blocks",
    sources: str = "trusted",
    untrusted: np.ndarray | None = None,
) -> Separation:
    """Split a MatCap into low- and high-frequency components (paper §4.1).

    Parameters
    ----------
    ctx : pyopencl.Context
        Where the erosion and dilation run.
    rgb : ndarray, shape (H, W, 3)
        Linear MatCap; negative values (lossy-compression noise) are taken as 0.
    disk : Disk
        The sphere; pixels outside it take no part and come out as 0.
    method : {"blocks", "reference"}, keyword-only
        Exact branch and bound (default) or the brute-force definition.
    sources : {"trusted", "all"}, keyword-only
        Erode over trusted sources (default; module docstring) or over every
        pixel (the paper's literal opening).
    untrusted : ndarray of bool, shape (H, W), keyword-only
        Rim pixels left out as sources with ``sources="trusted"`` (default:
        :func:`untrusted_rim` of the input's luminance).

    Returns
    -------
    Separation
        ``low`` = opening, ``high`` = input − opening, both (H, W, 3) float32
        and ≥ 0, with ``low + high`` equal to the clamped input on the disk.
    """
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[:2] != (disk.height, disk.width):
        raise ValueError(f"expected an image of shape ({disk.height}, {disk.width}, 3), got {rgb.shape}")
    t0 = time.perf_counter()
    if sources not in SOURCES:
        raise ValueError(f"unknown erosion sources {sources!r}; choose from {', '.join(SOURCES)}")
    geo = disk_geometry(disk)
    clamped = np.maximum(np.asarray(rgb, dtype=np.float32), 0.0)
    values = np.ascontiguousarray(clamped[geo.rows, geo.cols].T)
    specks = 0
    if sources == "all":
        source = clamped
    else:
        if untrusted is None:
            untrusted = untrusted_rim(luminance(clamped), disk)
        source, specks = trusted_sources(clamped, disk, untrusted)
    source_c = np.ascontiguousarray(source[geo.rows, geo.cols].T)
    t1 = time.perf_counter()
    morph = _morphology(ctx)
    if method == "blocks":
        eroded_c, low_c = morph.opening(source_c, geo)
    else:
        eroded_c = morph.apply("erode", source_c, geo, method=method)
        low_c = morph.apply("dilate", eroded_c, geo, method=method)
    t2 = t3 = time.perf_counter()
    # Float rounding of v·(n·n) may push the opening a hair above the input,
    # and trusted sources (raised specks) may push it well above at a speck.
    low_c = np.minimum(low_c, values)
    low = np.zeros_like(clamped)
    eroded = np.zeros_like(clamped)
    low[geo.rows, geo.cols] = low_c.T
    eroded[geo.rows, geo.cols] = eroded_c.T
    mask = np.zeros(clamped.shape[:2], dtype=bool)
    mask[geo.rows, geo.cols] = True
    high = np.where(mask[..., None], clamped - low, 0.0).astype(np.float32)
    t4 = time.perf_counter()
    timings = {"opening": t2 - t1, "layout": (t1 - t0) + (t4 - t3)}
    return Separation(
        low=low, high=high, eroded=eroded, method=method, timings_s=timings, sources=sources, specks=specks
    )
