"""Block-major layout of a disk's pixels, with bounding cones, for the opening's branch and bound.

The disk's pixels are grouped in ``BLOCK`` × ``BLOCK`` blocks, blocks in
``SUPER`` × ``SUPER`` super-blocks, those in ``HYPER`` × ``HYPER``
hyper-blocks and those in giga-blocks; each group has a cone holding its
normals (:func:`disk_geometry`).  Values travel in the
padded layout (``slots`` per block, zeros in the padding), the one
``kernels/separate.cl`` reads.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass

import numpy as np

from clmatcap.conventions import Disk, disk_mask, pixel_uv, uv_normal_planes

log = logging.getLogger(__name__)

#: Side of the pixel blocks of the branch and bound; the kernel gets it as a
#: build option (``-DBLOCK``) and holds a block's pixels as 16-wide vectors.
BLOCK = 8
BLOCK_SIDES = (4, 8)
SUPER = 4  # blocks per super-block side
HYPER = 4  # super-blocks per hyper-block side
# Hyper-blocks per giga-block side: every query block scans all giga-blocks,
# then the hyper-blocks of those it cannot rule out, so the side grows with the
# disk to keep both about the square root of the hyper-block count.
GIGA_MIN = 4
# Cone angles are widened by this much (radians) so float rounding in the
# bounds can never prune a block that holds the true extremum.
CONE_SLACK = 2e-3


@dataclass(frozen=True)
class DiskGeometry:
    """Disk pixels in block-major order, with a bounding cone per block."""

    block: int  # block side in pixels
    shape: tuple[int, int]  # (H, W) of the image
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
    gstart: np.ndarray  # (G + 1,) int32: giga-block g holds hyper-blocks gstart[g]..gstart[g+1]-1
    gcone: np.ndarray  # (G, 4) float32
    gcone_cs: np.ndarray  # (G, 2) float32

    @property
    def slots(self) -> int:
        """Pixels per block in the padded layout."""
        return self.block * self.block

    @property
    def nhypers(self) -> int:
        return self.hstart.size - 1

    @property
    def ngigas(self) -> int:
        return self.gstart.size - 1

    @property
    def nsupers(self) -> int:
        return self.sstart.size - 1

    @functools.cached_property
    def padded_index(self) -> np.ndarray:
        """Where each compact pixel sits in the layout padded to ``slots`` per block."""
        return (np.repeat(np.arange(self.nblocks), self.count) * self.slots + self.slot).astype(np.int64)

    @functools.cached_property
    def padded_normals(self) -> np.ndarray:
        """(3, K·slots) float32 normals in the padded layout, zeros in the padding."""
        return self.padded(self.normals)

    def padded(self, compact: np.ndarray) -> np.ndarray:
        """(3, m) compact values to (3, K·slots), zeros in the padding."""
        out = np.zeros((compact.shape[0], self.nblocks * self.slots), dtype=np.float32)
        out[:, self.padded_index] = compact
        return out

    def compact(self, padded: np.ndarray) -> np.ndarray:
        """(3, K·slots) padded values back to (3, m)."""
        return np.ascontiguousarray(padded[:, self.padded_index])

    @functools.cached_property
    def mask(self) -> np.ndarray:
        """(H, W) bool: the disk pixels."""
        mask = np.zeros(self.shape, dtype=bool)
        mask[self.rows, self.cols] = True
        return mask

    @functools.cached_property
    def _flat(self) -> np.ndarray:
        return self.rows.astype(np.int64) * self.shape[1] + self.cols

    def gather(self, image: np.ndarray) -> np.ndarray:
        """(H, W, 3) image to its disk pixels in the padded layout (3, K·slots)."""
        from clmatcap.loops import gather_channels  # numba: imported where first needed

        out = np.zeros((3, self.nblocks * self.slots), dtype=np.float32)
        flat = np.ascontiguousarray(image, dtype=np.float32).reshape(-1, 3)
        gather_channels(flat, self._flat, self.padded_index, out)
        return out

    def scatter(self, padded: np.ndarray) -> np.ndarray:
        """(3, K·slots) padded values to an (H, W, 3) float32 image, zero off the disk."""
        from clmatcap.loops import scatter_channels  # numba: imported where first needed

        out = np.zeros((*self.shape, 3), dtype=np.float32)
        scatter_channels(
            np.ascontiguousarray(padded, dtype=np.float32), self._flat, self.padded_index, out.reshape(-1, 3)
        )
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


def giga_side(columns: int, rows: int) -> int:
    """Hyper-blocks per giga-block side for columns × rows hyper-blocks: about count^¼, ≥ GIGA_MIN."""
    return max(GIGA_MIN, int(round((columns * rows) ** 0.25)))


#: Layouts of images of more pixels than this are built for each file and not
#: kept: a 4096² layout holds about 0.7 GB, room the map stages after the
#: separation need (building one takes about a second, against tens of seconds for the file).
CACHE_MAX_PIXELS = 2048 * 2048


def disk_geometry(disk: Disk, block: int = BLOCK) -> DiskGeometry:
    """Block-major layout of a disk's pixels with block and super-block cones.

    Cached up to :data:`CACHE_MAX_PIXELS` image pixels: it depends on the disk
    only, so a library of same-size MatCaps computes it once.
    """
    if disk.width * disk.height > CACHE_MAX_PIXELS:
        return _layout(disk, block)
    return _cached_layout(disk, block)


def is_cached(geo: DiskGeometry) -> bool:
    """Whether ``geo`` is kept between files (so its device copies are worth keeping too)."""
    return geo.shape[0] * geo.shape[1] <= CACHE_MAX_PIXELS


def _block_major(mask: np.ndarray, block: int) -> tuple[np.ndarray, ...]:
    """The disk's pixels in block-major order: giga-blocks, their hyper-blocks, super-blocks and
    blocks in row-major order at each level, each block's pixels row-major.

    Returns the pixels' flat image indices in that order, and per block its pixel count and its
    super-, hyper- and giga-block ids.  The blocks are ordered among themselves (a few hundred thousand at
    4096²) and the pixels follow as tiles of an index image, cut into blocks by a reshape:
    linear, where a sort of the pixels on six keys took seconds.
    """
    ys, xs = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))  # not empty
    height, width = mask.shape
    r0, c0 = int(ys[0]), int(xs[0])
    rows_of_blocks, columns = -(-(int(ys[-1]) + 1 - r0) // block), -(-(int(xs[-1]) + 1 - c0) // block)
    # the flat image index of each disk pixel on the block grid over the disk, -1 elsewhere
    dtype = np.int32 if height * width < 2**31 else np.int64
    index = np.full((rows_of_blocks * block, columns * block), -1, dtype)
    inside = mask[r0 : r0 + index.shape[0], c0 : c0 + index.shape[1]]
    h, w = inside.shape
    flat = np.arange(r0, r0 + h, dtype=dtype)[:, None] * width + np.arange(c0, c0 + w, dtype=dtype)
    index[:h, :w] = np.where(inside, flat, -1)
    tiles = index.reshape(rows_of_blocks, block, columns, block).transpose(0, 2, 1, 3)
    tiles = tiles.reshape(rows_of_blocks * columns, block * block)
    ids = np.flatnonzero((tiles >= 0).any(axis=1))  # the grid blocks that hold disk pixels
    gy, gx = ids // columns, ids % columns
    sx, sy = gx // SUPER, gy // SUPER
    super_id = sy * (int(sx.max()) + 1) + sx
    hx, hy = sx // HYPER, sy // HYPER
    hyper_id = hy * (int(hx.max()) + 1) + hx
    giga = giga_side(int(hx.max()) + 1, int(hy.max()) + 1)
    ux, uy = hx // giga, hy // giga
    giga_id = uy * (int(ux.max()) + 1) + ux
    order = np.lexsort((ids, super_id, hyper_id, giga_id))
    chosen = tiles[ids[order]]
    valid = chosen >= 0
    flat = chosen[valid]  # row by row: block after block, each block's pixels row-major
    return flat, valid.sum(axis=1), super_id[order], hyper_id[order], giga_id[order]


def _layout(disk: Disk, block: int) -> DiskGeometry:
    if block not in BLOCK_SIDES:
        raise ValueError(f"block side must be one of {BLOCK_SIDES}, got {block}")
    mask = disk_mask(disk)
    if not mask.any():
        raise ValueError(f"disk {disk} holds no pixel")
    flat, count, super_id, hyper_id, giga_id = _block_major(mask, block)
    rows, cols = (a.astype(np.int32, copy=False) for a in np.divmod(flat, disk.width))
    first = np.cumsum(count) - count
    start = np.append(first, rows.size).astype(np.int32)
    slot = (np.arange(rows.size, dtype=np.int32) - np.repeat(first, count)).astype(np.int32, copy=False)
    # (3, m) float64, the values of disk_normals at these pixels, without making its 400 MiB at 4096²
    n = uv_normal_planes(*pixel_uv(cols, rows, disk))[0]
    centre, angle = _cones(n, first, count)
    cone, cone_cs = _cone_arrays(centre, angle)
    # Each level groups consecutive groups of the level below.
    sfirst, scount = _runs(super_id)
    s_centre, s_angle = _group_cones(centre, angle, count, sfirst, scount)
    scone, scone_cs = _cone_arrays(s_centre, s_angle)
    s_weight = np.add.reduceat(count, sfirst)
    hfirst, hcount = _runs(hyper_id[sfirst])
    h_centre, h_angle = _group_cones(s_centre, s_angle, s_weight, hfirst, hcount)
    hcone, hcone_cs = _cone_arrays(h_centre, h_angle)
    gfirst, gcount = _runs(giga_id[sfirst][hfirst])
    g_centre, g_angle = _group_cones(h_centre, h_angle, np.add.reduceat(s_weight, hfirst), gfirst, gcount)
    gcone, gcone_cs = _cone_arrays(g_centre, g_angle)
    log.debug(
        "disk geometry: %d pixels, %d blocks of %d², %d super-, %d hyper- and %d giga-blocks",
        rows.size,
        count.size,
        block,
        sfirst.size,
        hfirst.size,
        gfirst.size,
    )
    return DiskGeometry(
        block=block,
        shape=(disk.height, disk.width),
        rows=rows,
        cols=cols,
        normals=np.ascontiguousarray(n, dtype=np.float32),
        start=start,
        count=count.astype(np.int32),
        slot=slot,
        cone=cone,
        cone_cs=cone_cs,
        sstart=np.append(sfirst, count.size).astype(np.int32),
        scone=scone,
        scone_cs=scone_cs,
        hstart=np.append(hfirst, sfirst.size).astype(np.int32),
        hcone=hcone,
        hcone_cs=hcone_cs,
        gstart=np.append(gfirst, hfirst.size).astype(np.int32),
        gcone=gcone,
        gcone_cs=gcone_cs,
    )


_cached_layout = functools.lru_cache(maxsize=2)(_layout)
