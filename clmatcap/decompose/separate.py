"""Low-/high-frequency separation by a hemispherical morphological opening (paper §4.1).

The low-frequency component is the opening dilate(erode(v)) of each colour
channel, where the neighbourhood of a pixel is its whole hemisphere and the
cosine n_p·n_q weights the values::

    erode(p)  = min_{q: n_p·n_q > 0} v_q / (n_p·n_q)
    dilate(p) = max_{q: n_p·n_q > 0} v_q · (n_p·n_q)

The high-frequency component is the input minus the opening.  Since an
opening never exceeds its input, both are ≥ 0 and add up to the input.

By default (``sources="trusted"``) the erosion takes its minimum over the
sources :mod:`clmatcap.decompose.trust` trusts: untrusted rim pixels left
out, dark specks filled.  The dilation is the paper's, over every pixel, and
the result is clipped to the input.  ``sources="all"`` is the paper's literal
opening.

Two exact evaluations share ``kernels/separate.cl``:

``reference``
    The definition itself, every pixel against every pixel: O(M²).
``blocks`` (the default)
    Branch and bound over ``BLOCK`` × ``BLOCK`` blocks of disk pixels (the
    side reaches the kernel as the ``-DBLOCK`` build option; 4 and 8 are
    supported and give the same result).  The erosion runs as a dilation of
    reciprocals, and a dilation is the support function of the points
    w_q n_q.  Each query block first gets an incumbent per channel, a source
    pixel that does well at its middle pixel.  Cone bounds (first order in
    the block's size) and the incumbent's tangent plane (second order: a
    source block whose box lies under it over the query block's cone cannot
    win) list, per query block, the source blocks that may matter, and every
    pixel starts from the incumbents' own products; an oriented box round each
    source block's points (second order near the direction in which the
    block wins) then tests them against each query pixel's best so far, so
    only the few blocks round each winner are evaluated, with the
    reference's arithmetic (only the channel that may gain, when one alone
    may): the two give the same floats.  The lists are made for a query
    super-block's 16 blocks at once (the lanes of one work item's vectors),
    in chunks whose lists fit in ``CANDIDATE_SLAB_BYTES``, so memory grows
    with the image, not with its square.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from clmatcap.conventions import Disk, luminance
from clmatcap.decompose.blocks import BLOCK, BLOCK_SIDES, SUPER, DiskGeometry, disk_geometry, is_cached
from clmatcap.decompose.trust import (
    AA_RATIO,
    AA_RATIO_MAPS,
    RIM_BAND_PX,
    rim_band_mask,
    trusted_sources,
    untrusted_rim,
)
from clmatcap.opencl.device import get_program, get_queue, round_up

log = logging.getLogger(__name__)

METHODS = ("blocks", "reference")
SOURCES = ("trusted", "all")
# Boxes are widened by this fraction of their block's largest value, above
# the float32 rounding of the kernel's products and of the box test itself.
BOX_SLACK = 4e-6
REFERENCE_LOCAL = 64
TILE_LOCAL = 8
# block_incumbents and block_candidates take a super-block's blocks (at most SUPER_BLOCKS) per work item,
# as the lanes of 16-wide vectors (kernels/separate.cl defines SUPER_BLOCKS 16 to match)
SUPER_BLOCKS = SUPER * SUPER
if SUPER_BLOCKS != 16:
    raise ImportError(f"clmatcap.decompose.blocks.SUPER must be 4 (16 lanes per super-block), got {SUPER}")
CANDIDATE_LOCAL = 4
# Room for the candidate lists (an int per entry): query blocks are run in
# chunks whose lists fit, so memory stays fixed whatever the image size.
CANDIDATE_SLAB_BYTES = 64 << 20
# Room per list in the first pass: most lists hold a few dozen blocks; the
# few longer ones are made again with more room (Morphology._dilate).
LIST_CAP = 4096


class Morphology:
    """Compiled erosion/dilation programs and per-disk device buffers for one context and block side."""

    def __init__(self, ctx: cl.Context, block: int = BLOCK):
        self.ctx = ctx
        self.block = block
        self.queue = get_queue(ctx)
        # Kernel objects are fetched once: pyopencl makes a new one per attribute access.
        self.kernels = {k.function_name: k for k in get_program(ctx, "separate", BLOCK=block).all_kernels()}
        self._geometry_key = None
        self._buffers: dict[str, cl.Buffer] = {}
        self.last_candidate_fraction = float("nan")
        self.last_work: dict[str, float] = {}  # fractions of block pairs: listed, tested, evaluated
        self.last_rerun = 0  # lists made again with more room in the last dilation
        # the candidate lists' slab, kept from one dilation to the next (a new one per dilation
        # was new memory, whose first touch costs page faults, for every file)
        self.candidates: cl.Buffer | None = None
        self.candidates_room = 0

    def _buffer(self, array: np.ndarray) -> cl.Buffer:
        return cl.Buffer(
            self.ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(array)
        )

    def _geometry(self, geo: DiskGeometry) -> dict[str, cl.Buffer]:
        """Device copies of a disk's layout, kept while the same disk comes back."""
        if geo.block != self.block:
            raise ValueError(f"geometry of {geo.block}² blocks given to the {self.block}² block program")
        if self._geometry_key is not geo:
            self._buffers = {}  # the old disk's buffers go first: big disks need the room
            padded_n = geo.padded_normals
            self._buffers = {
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
                "gcone": self._buffer(geo.gcone),
                "gcone_cs": self._buffer(geo.gcone_cs),
                "gstart": self._buffer(geo.gstart),
            }
            self._geometry_key = geo
        return self._buffers

    def forget(self) -> None:
        """Drop the device copies of the current layout (one not kept between files)."""
        self._buffers = {}
        self._geometry_key = None

    def apply(self, op: str, values: np.ndarray, geo: DiskGeometry, *, method: str = "blocks") -> np.ndarray:
        """Erode or dilate compact values (3, m) ≥ 0; returns (3, m) float32."""
        if method not in METHODS:
            raise ValueError(f"unknown opening method {method!r}; choose from {', '.join(METHODS)}")
        values = np.ascontiguousarray(values, dtype=np.float32)
        if method == "reference":
            return self._reference(op, values, geo)
        w = self._buffer(geo.padded(values))
        out = self._erode(w, geo) if op == "erode" else self._dilate(w, geo)
        return geo.compact(self._download(out, geo))

    def opening(self, values: np.ndarray, geo: DiskGeometry) -> tuple[np.ndarray, np.ndarray]:
        """(eroded, opened) of padded values (3, K·slots) by the block method, padded.  The
        values stay on the device from the erosion's first reciprocal to the opening."""
        eroded = self._erode(self._buffer(values), geo)
        opened = self._dilate(eroded, geo)
        return self._download(eroded, geo), self._download(opened, geo)

    def _reference(self, op: str, values: np.ndarray, geo: DiskGeometry) -> np.ndarray:
        buffers = self._geometry(geo)
        if "nx" not in buffers:  # the compact normals only the reference reads
            buffers.update(zip(("nx", "ny", "nz"), (self._buffer(c) for c in geo.normals)))
        out = np.empty_like(values)
        out_buf = cl.Buffer(self.ctx, cl.mem_flags.WRITE_ONLY, out.nbytes)
        self.kernels[f"morph_reference_{op}"](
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

    # -- block method: padded values (3, K·slots) in device buffers -------------

    def _new(self, floats: int) -> cl.Buffer:
        return cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE, 4 * floats)

    def _download(self, buf: cl.Buffer, geo: DiskGeometry) -> np.ndarray:
        out = np.empty((3, geo.nblocks * geo.slots), dtype=np.float32)
        cl.enqueue_copy(self.queue, out, buf)
        return out

    def _reciprocal(self, w: cl.Buffer, geo: DiskGeometry) -> cl.Buffer:
        """w -> 1 / w on disk pixels, padding stays 0 (the erosion as a dilation of reciprocals)."""
        n = geo.nblocks * geo.slots
        out = self._new(3 * n)
        self.kernels["reciprocal_inside"](
            self.queue,
            (round_up(n, REFERENCE_LOCAL),),
            (REFERENCE_LOCAL,),
            np.int32(n),
            self._geometry(geo)["pnz"],
            w,
            out,
        )
        return out

    def _erode(self, v: cl.Buffer, geo: DiskGeometry) -> cl.Buffer:
        """erode(v) = 1 / D(1 / v): see dilate_blocks in kernels/separate.cl."""
        return self._reciprocal(self._dilate(self._reciprocal(v, geo), geo), geo)

    def _group_stats(self, geo: DiskGeometry, w_buf: cl.Buffer) -> dict[str, cl.Buffer]:
        """Per block and group (super-, hyper- and giga-block): channel maxima, their normals and blocks."""
        buffers = self._geometry(geo)
        kernels = self.kernels
        nblocks = geo.nblocks
        s = {
            "ext": self._new(3 * nblocks),
            "own": self._new(3 * nblocks),
            "ext_n": self._new(12 * nblocks),
            "ext_q": self._new(3 * nblocks),
        }
        kernels["block_stats"](
            self.queue,
            (round_up(nblocks, 16),),
            (16,),
            np.int32(nblocks),
            np.int32(nblocks * geo.slots),
            buffers["count"],
            buffers["pnx"],
            buffers["pny"],
            buffers["pnz"],
            w_buf,
            s["ext"],
            s["ext_n"],
            s["own"],
            s["ext_q"],
        )
        # each level's groups from the level below: (prefix, count, starts, children's prefix and count)
        levels = (
            ("s", geo.nsupers, "sstart", "", nblocks),
            ("h", geo.nhypers, "hstart", "s", geo.nsupers),
            ("g", geo.ngigas, "gstart", "h", geo.nhypers),
        )
        for level, count, start, child, nchildren in levels:
            s.update(
                {
                    f"{level}ext": self._new(3 * count),
                    f"{level}ext_n": self._new(12 * count),
                    f"{level}best": self._new(3 * count),
                }
            )
            kernels["group_stats"](
                self.queue,
                (round_up(count, 16),),
                (16,),
                np.int32(count),
                np.int32(nchildren),
                buffers[start],
                s[f"{child}ext"],
                s[f"{child}ext_n"],
                np.int32(child == ""),
                s[f"{child}best" if child else "sbest"],  # unread when the children are blocks
                s[f"{level}ext"],
                s[f"{level}ext_n"],
                s[f"{level}best"],
            )
        return s

    def _boxes(self, geo: DiskGeometry, w_buf: cl.Buffer) -> tuple[cl.Buffer, cl.Buffer]:
        """Per channel and block, the oriented box holding the points w_q n_q, and the boxes
        of its 16-pixel strips in the same frame (see block_boxes)."""
        buffers = self._geometry(geo)
        out = self._new(3 * 16 * geo.nblocks)
        strips = self._new(3 * 8 * (geo.slots // 16) * geo.nblocks)
        self.kernels["block_boxes"](
            self.queue,
            (round_up(geo.nblocks, 16),),
            (16,),
            np.int32(geo.nblocks),
            np.int32(geo.nblocks * geo.slots),
            np.float32(BOX_SLACK),
            buffers["count"],
            buffers["pnx"],
            buffers["pny"],
            buffers["pnz"],
            w_buf,
            out,
            strips,
        )
        return out, strips

    def _group_boxes(self, geo: DiskGeometry, s: dict, box_buf: cl.Buffer) -> tuple[cl.Buffer, ...]:
        """Per channel, boxes holding each super-block's block boxes, then each hyper-block's
        super-block boxes and each giga-block's hyper-block boxes (see group_boxes)."""
        buffers = self._geometry(geo)

        def boxes(count: int, start, best, gext, children: cl.Buffer, nchildren: int) -> cl.Buffer:
            out = self._new(3 * 16 * count)
            self.kernels["group_boxes"](
                self.queue,
                (round_up(count, 16),),
                (16,),
                np.int32(count),
                np.int32(nchildren),
                np.int32(geo.nblocks),
                np.float32(BOX_SLACK),
                start,
                best,
                gext,
                box_buf,
                children,
                out,
            )
            return out

        sbox = boxes(geo.nsupers, buffers["sstart"], s["sbest"], s["sext"], box_buf, geo.nblocks)
        hbox = boxes(geo.nhypers, buffers["hstart"], s["hbest"], s["hext"], sbox, geo.nsupers)
        return sbox, hbox, boxes(geo.ngigas, buffers["gstart"], s["gbest"], s["gext"], hbox, geo.nhypers)

    def _incumbents(self, geo: DiskGeometry, w_buf: cl.Buffer, s: dict) -> cl.Buffer:
        """Per channel and block, a source pixel that does well at the block's middle pixel
        (``block_incumbents``): (3, K) int32 on the device."""
        buffers = self._geometry(geo)
        incumbent = cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE, 4 * 3 * geo.nblocks)
        self.kernels["block_incumbents"](
            self.queue,
            (round_up(geo.nsupers, CANDIDATE_LOCAL),),
            (CANDIDATE_LOCAL,),
            np.int32(geo.nblocks * geo.slots),
            np.int32(geo.nblocks),
            np.int32(geo.nsupers),
            np.int32(geo.nhypers),
            np.int32(geo.ngigas),
            buffers["pnx"],
            buffers["pny"],
            buffers["pnz"],
            w_buf,
            buffers["count"],
            buffers["sstart"],
            s["sext"],
            s["sext_n"],
            s["sbest"],
            buffers["hcone"],
            buffers["hcone_cs"],
            s["hext"],
            buffers["hstart"],
            buffers["gcone"],
            buffers["gcone_cs"],
            s["gext"],
            buffers["gstart"],
            s["ext_q"],
            incumbent,
        )
        return incumbent

    def _dilate(self, w_buf: cl.Buffer, geo: DiskGeometry) -> cl.Buffer:
        """D(w)(p) = max_q w_q (n_p·n_q) by branch and bound, w ≥ 0 (+inf allowed), padded layout,
        on the device.

        Query super-blocks run in chunks whose candidate lists, ``LIST_CAP``
        each, fit in ``CANDIDATE_SLAB_BYTES``, so memory grows with the
        image, not with its square.  The few lists that outgrow the cap (a
        2048² disk's longest holds 9,500 blocks, its mean 20 to 120) are
        made again afterwards with room for the longest of them, only for
        their super-blocks.
        """
        buffers = self._geometry(geo)
        nblocks = geo.nblocks
        s = self._group_stats(geo, w_buf)
        box_buf, strip_buf = self._boxes(geo, w_buf)
        sbox_buf, hbox_buf, gbox_buf = self._group_boxes(geo, s, box_buf)
        run = _Lists(
            self,
            geo,
            buffers,
            s,
            w_buf=w_buf,
            box_buf=box_buf,
            strip_buf=strip_buf,
            group_boxes=(sbox_buf, hbox_buf, gbox_buf),
            incumbent=self._incumbents(geo, w_buf, s),
        )
        cap = min(nblocks, LIST_CAP)
        run.lists(np.arange(geo.nsupers, dtype=np.int32), cap)
        count = np.empty(nblocks, dtype=np.int32)
        cl.enqueue_copy(self.queue, count, run.count_buf)
        over = count > cap
        self.last_rerun = int(over.sum())
        if self.last_rerun:  # their super-blocks again, with room for the longest list
            block_super = np.repeat(np.arange(geo.nsupers, dtype=np.int32), np.diff(geo.sstart))
            run.lists(np.unique(block_super[over]), int(count[over].max()))
        work = np.empty(2 * nblocks, dtype=np.int32)
        cl.enqueue_copy(self.queue, work, run.work_buf)
        pairs = float(nblocks) ** 2
        self.last_work = {
            "listed": float(count.sum(dtype=np.int64)) / pairs,
            "tested": float(work[0::2].sum(dtype=np.int64)) / pairs,
            "evaluated": float(work[1::2].sum(dtype=np.int64)) / pairs,
        }
        self.last_candidate_fraction = self.last_work["listed"]
        log.debug(
            "block pairs: %.3f%% listed, %.3f%% tested per pixel, %.3f%% evaluated; %d list(s) made again",
            *(100 * v for v in self.last_work.values()),
            self.last_rerun,
        )
        return run.out_buf


@dataclass
class _Lists:
    """One dilation's candidate lists and their evaluation, for chosen query super-blocks."""

    morph: Morphology
    geo: DiskGeometry
    buffers: dict
    stats: dict
    w_buf: cl.Buffer
    box_buf: cl.Buffer
    strip_buf: cl.Buffer
    group_boxes: tuple
    incumbent: cl.Buffer

    def __post_init__(self):
        ctx, nblocks = self.morph.ctx, self.geo.nblocks
        self.count_buf = cl.Buffer(ctx, cl.mem_flags.READ_WRITE, 4 * nblocks)
        self.work_buf = cl.Buffer(ctx, cl.mem_flags.READ_WRITE, 4 * 2 * nblocks)
        self.out_buf = self.morph._new(3 * nblocks * self.geo.slots)

    def lists(self, supers: np.ndarray, cap: int) -> None:
        """List and evaluate the blocks of ``supers`` (super-block ids) with room for ``cap``
        candidates each: in chunks that fit the slab, all queued without waiting."""
        morph, geo, buffers, s = self.morph, self.geo, self.buffers, self.stats
        per_chunk = max(1, CANDIDATE_SLAB_BYTES // (4 * SUPER_BLOCKS * cap))
        room = SUPER_BLOCKS * cap * min(per_chunk, supers.size)
        if room > morph.candidates_room:
            morph.candidates = None  # the old slab goes first
            morph.candidates = cl.Buffer(morph.ctx, cl.mem_flags.READ_WRITE, 4 * room)
            morph.candidates_room = room
        candidates = morph.candidates
        supers_buf = morph._buffer(supers.astype(np.int32))
        sbox, hbox, gbox = self.group_boxes
        for s0 in range(0, supers.size, per_chunk):
            nquery = min(per_chunk, supers.size - s0)
            morph.kernels["block_candidates"](
                morph.queue,
                (round_up(nquery, CANDIDATE_LOCAL),),
                (CANDIDATE_LOCAL,),
                np.int32(geo.nblocks),
                np.int32(geo.nsupers),
                np.int32(geo.nhypers),
                np.int32(geo.ngigas),
                supers_buf,
                np.int32(s0),
                np.int32(nquery),
                np.int32(cap),
                buffers["cone"],
                buffers["cone_cs"],
                s["ext"],
                s["ext_n"],
                s["own"],
                buffers["scone"],
                buffers["scone_cs"],
                s["sext"],
                s["sext_n"],
                s["sbest"],
                buffers["sstart"],
                buffers["hcone"],
                buffers["hcone_cs"],
                s["hext"],
                s["hext_n"],
                s["hbest"],
                buffers["hstart"],
                np.int32(geo.nblocks * geo.slots),
                buffers["pnx"],
                buffers["pny"],
                buffers["pnz"],
                self.w_buf,
                self.box_buf,
                self.incumbent,
                sbox,
                hbox,
                buffers["gcone"],
                buffers["gcone_cs"],
                s["gext"],
                s["gext_n"],
                s["gbest"],
                buffers["gstart"],
                gbox,
                self.count_buf,
                candidates,
            )
            morph.kernels["dilate_blocks"](
                morph.queue,
                (round_up(SUPER_BLOCKS * nquery, TILE_LOCAL),),
                (TILE_LOCAL,),
                np.int32(geo.nblocks * geo.slots),
                np.int32(geo.nblocks),
                supers_buf,
                buffers["sstart"],
                np.int32(s0),
                np.int32(nquery),
                buffers["pnx"],
                buffers["pny"],
                buffers["pnz"],
                self.w_buf,
                buffers["cone"],
                buffers["cone_cs"],
                s["ext"],
                self.box_buf,
                self.strip_buf,
                np.int32(cap),
                self.count_buf,
                candidates,
                self.incumbent,
                self.out_buf,
                self.work_buf,
            )


_local = threading.local()


def _morphology(ctx: cl.Context, block: int = BLOCK) -> Morphology:
    """This thread's Morphology for a context (kernel objects hold their arguments: one set per thread)."""
    cache = getattr(_local, "morphology", None)
    if cache is None:
        cache = _local.morphology = {}
    key = (ctx.int_ptr, block)
    if key not in cache:
        cache[key] = Morphology(ctx, block)
    return cache[key]


@dataclass
class Separation:
    """Result of :func:`separate`: the two components and what it cost."""

    low: np.ndarray
    high: np.ndarray
    eroded: np.ndarray | None  # (H, W, 3), zero off the disk; None unless asked for
    method: str
    timings_s: dict
    sources: str = "all"
    specks: int = 0  # dark specks filled in the erosion's sources


def separate(
    ctx: cl.Context,
    rgb: np.ndarray,
    disk: Disk,
    *,
    method: str = "blocks",
    sources: str = "trusted",
    untrusted: np.ndarray | None = None,
    block: int = BLOCK,
    erosion: bool = True,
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
    block : {4, 8}, keyword-only
        Block side of the branch and bound (``blocks``); the result is the
        same whichever is chosen, 8 is the fastest.
    erosion : bool, keyword-only
        Also return the erosion as an image (``eroded``); the pipeline does
        not read it and saves the copy (200 MB at 4096²).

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
    geo = disk_geometry(disk, block)
    clamped = np.maximum(np.asarray(rgb, dtype=np.float32), np.float32(0.0))
    specks = 0
    if sources == "all":
        source = clamped
    else:
        if untrusted is None:
            untrusted = untrusted_rim(luminance(clamped), disk)
        source, specks = trusted_sources(clamped, disk, untrusted)
    source_p = geo.gather(source)
    del source
    t1 = time.perf_counter()
    morph = _morphology(ctx, block)
    if method == "blocks":
        eroded_p, low_p = morph.opening(source_p, geo)
    else:
        eroded_c = morph.apply("erode", geo.compact(source_p), geo, method=method)
        eroded_p = geo.padded(eroded_c)
        low_p = geo.padded(morph.apply("dilate", eroded_c, geo, method=method))
    del source_p
    if not is_cached(geo):
        morph.forget()  # a big layout's device copies go with it
    t2 = time.perf_counter()
    low = geo.scatter(low_p)
    del low_p
    eroded = geo.scatter(eroded_p) if erosion else None
    del eroded_p
    # Float rounding of v·(n·n) may push the opening a hair above the input,
    # and trusted sources (raised specks) may push it well above at a speck.
    np.minimum(low, clamped, out=low)
    high = clamped  # not needed any more: the high component takes its place
    high -= low
    high[~geo.mask] = 0.0
    t3 = time.perf_counter()
    timings = {"opening": t2 - t1, "layout": (t1 - t0) + (t3 - t2)}
    return Separation(
        low=low, high=high, eroded=eroded, method=method, timings_s=timings, sources=sources, specks=specks
    )


__all__ = [
    "AA_RATIO",
    "AA_RATIO_MAPS",
    "BLOCK",
    "BLOCK_SIDES",
    "METHODS",
    "RIM_BAND_PX",
    "SOURCES",
    "DiskGeometry",
    "Morphology",
    "Separation",
    "disk_geometry",
    "rim_band_mask",
    "separate",
    "untrusted_rim",
]
