"""Low-/high-frequency separation: kernels against numpy, fast path against the reference."""

from __future__ import annotations

import threading

import numpy as np
import pyopencl as cl
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from clmatcap.conventions import Disk, disk_normals
from clmatcap.decompose import blocks
from clmatcap.decompose import separate as sep
from clmatcap.decompose.blocks import BLOCK_SIDES, HYPER, SUPER, giga_side
from clmatcap.decompose.separate import disk_geometry, separate
from clmatcap.opencl.device import get_program


def numpy_opening(rgb: np.ndarray, disk: Disk) -> tuple[np.ndarray, np.ndarray]:
    """The paper's definition, literally, in float64: (eroded, opened) on the disk pixels.

    Normals are rounded to float32 first, as the device holds them, so that
    what is compared is the kernels' arithmetic.
    """
    n, mask = disk_normals(disk)
    normals = n[mask].astype(np.float32).astype(np.float64)
    values = np.maximum(rgb[mask].astype(np.float64), 0.0)
    d = normals @ normals.T
    valid = d > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        eroded = np.stack(
            [np.where(valid, values[:, c][None, :] / d, np.inf).min(axis=1) for c in range(3)], axis=1
        )
    opened = np.stack(
        [np.where(valid, eroded[:, c][None, :] * d, -np.inf).max(axis=1) for c in range(3)], axis=1
    )
    return eroded, opened


def opening_cases(size: int, seed: int = 0) -> dict[str, np.ndarray]:
    """The classes the exactness requirement names, on a size × size MatCap."""
    rng = np.random.default_rng(seed)
    disk = Disk.inscribed(size, size)
    n, _ = disk_normals(disk)
    diffuse = np.clip(n @ np.array([0.4, 0.5, 0.77]), 0, None)[..., None] * np.array([0.9, 0.6, 0.3])
    spec = np.clip(n @ np.array([-0.3, 0.4, 0.87]), 0, None)[..., None] ** 60
    half_black = diffuse.copy()
    half_black[:, : size // 2] = 0.0
    saturated = np.minimum(diffuse * 3.0 + spec, 1.0)
    spot = np.zeros((size, size, 3))
    spot[size // 3, size // 2] = 1.0
    cases = {
        "constant": np.full((size, size, 3), 0.5),
        "black": np.zeros((size, size, 3)),
        "single_bright_pixel": spot,
        "pure_diffuse": diffuse,
        "glossy": diffuse + spec,
        "half_black": half_black,
        "saturated": saturated,
        "noise": rng.random((size, size, 3)),
        "hdr": (diffuse + 40.0 * spec),
    }
    return {k: v.astype(np.float32) for k, v in cases.items()}


@pytest.mark.parametrize("method", ["reference", "blocks"])
@pytest.mark.parametrize("size", [24, 61])
def test_kernels_match_numpy_definition(ctx, method, size):
    disk = Disk.inscribed(size, size)
    _, mask = disk_normals(disk)
    for name, rgb in opening_cases(size).items():
        eroded, opened = numpy_opening(rgb, disk)
        result = separate(ctx, rgb, disk, method=method, sources="all")
        scale = max(1.0, float(rgb.max()))
        # float32 dot products of nearly orthogonal normals lose a few digits
        np.testing.assert_allclose(result.eroded[mask], eroded, rtol=2e-5, atol=1e-6 * scale, err_msg=name)
        expected_low = np.minimum(opened, np.maximum(rgb[mask], 0))
        np.testing.assert_allclose(result.low[mask], expected_low, rtol=2e-5, atol=1e-6 * scale, err_msg=name)


@pytest.mark.parametrize("size", [64, 100])
def test_blocks_equal_reference(ctx, size):
    """The default fast path gives the reference's result (≤ 1e-5 on [0, 1] values)."""
    disk = Disk.inscribed(size, size)
    for name, rgb in opening_cases(size, seed=size).items():
        fast = separate(ctx, rgb, disk, method="blocks", sources="all")
        ref = separate(ctx, rgb, disk, method="reference", sources="all")
        scale = max(1.0, float(rgb.max()))
        assert np.abs(fast.low - ref.low).max() <= 1e-5 * scale, name
        assert np.abs(fast.eroded - ref.eroded).max() <= 1e-5 * scale, name


def test_off_centre_disk_in_non_square_image(ctx):
    disk = Disk(cx=40.5, cy=27.0, r=22.0, width=90, height=60)
    rng = np.random.default_rng(3)
    rgb = rng.random((60, 90, 3)).astype(np.float32)
    fast = separate(ctx, rgb, disk, sources="all")
    ref = separate(ctx, rgb, disk, method="reference", sources="all")
    _, mask = disk_normals(disk)
    assert np.abs(fast.low - ref.low).max() <= 1e-5
    # Outside the disk nothing is computed: both components are zero there.
    assert not fast.low[~mask].any() and not fast.high[~mask].any()
    eroded, opened = numpy_opening(rgb, disk)
    np.testing.assert_allclose(fast.low[mask], np.minimum(opened, rgb[mask]), atol=1e-6)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    size=st.integers(12, 48),
    gamma=st.floats(0.2, 6.0),
    zeros=st.floats(0.0, 0.5),
)
def test_opening_properties(ctx, seed, size, gamma, zeros):
    """erode ≤ input, opening ≤ input, both components ≥ 0, low + high = input."""
    rng = np.random.default_rng(seed)
    rgb = (rng.random((size, size, 3)) ** gamma).astype(np.float32)
    rgb[rng.random((size, size)) < zeros] = 0.0
    disk = Disk.inscribed(size, size)
    _, mask = disk_normals(disk)
    result = separate(ctx, rgb, disk, sources="all")
    assert (result.eroded[mask] <= rgb[mask] * (1 + 1e-6)).all()
    assert (result.low >= 0).all() and (result.high >= 0).all()
    assert (result.low[mask] <= rgb[mask]).all()
    np.testing.assert_allclose(result.low[mask] + result.high[mask], rgb[mask], rtol=1e-6, atol=1e-7)
    # The opening is idempotent: opening the low component gives it back.
    again = separate(ctx, result.low, disk, sources="all")
    np.testing.assert_allclose(again.low[mask], result.low[mask], rtol=1e-5, atol=1e-6)


def test_negative_values_are_clamped(ctx):
    disk = Disk.inscribed(32, 32)
    rgb = np.full((32, 32, 3), 0.25, dtype=np.float32)
    rgb[10, 10] = -0.0007
    result = separate(ctx, rgb, disk, sources="all")
    assert (result.low >= 0).all() and (result.high >= 0).all()
    # the clamped pixel is 0, so its whole hemisphere erodes toward it
    assert result.eroded[10, 10].max() == 0.0


def test_shape_mismatch_is_an_error(ctx):
    with pytest.raises(ValueError, match="expected an image of shape"):
        separate(ctx, np.zeros((10, 12, 3), np.float32), Disk.inscribed(12, 12))


def test_geometry_layout_is_a_permutation_of_the_disk():
    disk = Disk(cx=50.0, cy=40.0, r=33.3, width=101, height=83)
    geo = disk_geometry(disk)
    _, mask = disk_normals(disk)
    assert geo.m == mask.sum()
    assert len(set(zip(geo.rows.tolist(), geo.cols.tolist()))) == geo.m
    assert geo.count.max() <= 64 and geo.count.sum() == geo.m
    # every pixel's normal lies inside its block's cone
    block_of = np.repeat(np.arange(geo.nblocks), geo.count)
    cos = np.einsum("im,mi->m", geo.normals, geo.cone[block_of, :3])
    assert (cos >= np.cos(geo.cone[block_of, 3]) - 1e-6).all()
    # and every block cone inside its super-block's cone
    super_of = np.repeat(np.arange(geo.nsupers), np.diff(geo.sstart))
    gap = np.arccos(np.clip(np.einsum("ki,ki->k", geo.cone[:, :3], geo.scone[super_of, :3]), -1, 1))
    assert (gap + geo.cone[:, 3] <= geo.scone[super_of, 3] + 1e-5).all()
    # and every super-block cone inside its hyper-block's cone
    hyper_of = np.repeat(np.arange(geo.nhypers), np.diff(geo.hstart))
    gap = np.arccos(np.clip(np.einsum("ki,ki->k", geo.scone[:, :3], geo.hcone[hyper_of, :3]), -1, 1))
    assert (gap + geo.scone[:, 3] <= geo.hcone[hyper_of, 3] + 1e-5).all()
    # and every hyper-block cone inside its giga-block's cone
    giga_of = np.repeat(np.arange(geo.ngigas), np.diff(geo.gstart))
    gap = np.arccos(np.clip(np.einsum("ki,ki->k", geo.hcone[:, :3], geo.gcone[giga_of, :3]), -1, 1))
    assert (gap + geo.hcone[:, 3] <= geo.gcone[giga_of, 3] + 1e-5).all()
    assert geo.gstart[-1] == geo.nhypers and geo.hstart[-1] == geo.nsupers and geo.sstart[-1] == geo.nblocks


def _lexsorted_layout(disk: Disk, block: int) -> tuple[np.ndarray, ...]:
    """The block-major pixel order by a sort of the pixels on all six keys (what the layout's
    counting sort must reproduce): rows, columns, and each block's super-, hyper- and giga-block."""
    _, mask = disk_normals(disk)
    rows, cols = np.nonzero(mask)
    bx, by = (cols - cols.min()) // block, (rows - rows.min()) // block
    block_id = by * (bx.max() + 1) + bx
    sx, sy = bx // SUPER, by // SUPER
    super_id = sy * (sx.max() + 1) + sx
    hx, hy = sx // HYPER, sy // HYPER
    hyper_id = hy * (hx.max() + 1) + hx
    giga = giga_side(int(hx.max()) + 1, int(hy.max()) + 1)
    giga_id = (hy // giga) * ((hx // giga).max() + 1) + hx // giga
    order = np.lexsort((cols, rows, block_id, super_id, hyper_id, giga_id))
    first = np.flatnonzero(np.r_[True, block_id[order][1:] != block_id[order][:-1]])
    return rows[order], cols[order], np.diff(np.append(first, rows.size)), super_id[order][first]


@pytest.mark.parametrize("block", BLOCK_SIDES)
@pytest.mark.parametrize(
    "disk",
    [
        Disk.inscribed(64, 64),
        Disk(cx=50.0, cy=40.0, r=33.3, width=101, height=83),
        Disk(cx=7.5, cy=9.0, r=6.2, width=15, height=19),
        Disk(cx=300.7, cy=281.2, r=270.4, width=611, height=577),
    ],
)
def test_layout_is_the_six_key_sort_of_the_pixels(disk, block):
    geo = disk_geometry(disk, block)
    rows, cols, count, super_of_block = _lexsorted_layout(disk, block)
    np.testing.assert_array_equal(geo.rows, rows)
    np.testing.assert_array_equal(geo.cols, cols)
    np.testing.assert_array_equal(geo.count, count)
    runs = np.flatnonzero(np.r_[True, super_of_block[1:] != super_of_block[:-1], True])
    np.testing.assert_array_equal(np.diff(geo.sstart), np.diff(runs))
    normals, _ = disk_normals(disk)
    np.testing.assert_array_equal(geo.normals, normals[rows, cols].T.astype(np.float32))


def _smooth_rgb(size: int) -> np.ndarray:
    """A smooth glossy sphere: where the block bounds have least to work with."""
    n, mask = disk_normals(Disk.inscribed(size, size))
    diffuse = np.clip(n @ np.array([0.4, 0.5, 0.77]), 0, None)[..., None] * np.array([0.9, 0.6, 0.3])
    spec = np.clip(n @ np.array([-0.3, 0.4, 0.87]), 0, None)[..., None] ** 6
    return np.where(mask[..., None], diffuse + 0.3 * spec, 0.0).astype(np.float32)


@pytest.mark.parametrize("size", [40, 77])
def test_block_side_4_equals_reference(ctx, size):
    """Another block side reaches the kernel as a build option and gives the same opening."""
    disk = Disk.inscribed(size, size)
    cases = opening_cases(size, seed=7)
    cases["smooth"] = _smooth_rgb(size)
    for name, rgb in cases.items():
        fast = separate(ctx, rgb, disk, method="blocks", sources="all", block=4)
        ref = separate(ctx, rgb, disk, method="reference", sources="all")
        scale = max(1.0, float(rgb.max()))
        assert np.abs(fast.low - ref.low).max() <= 1e-5 * scale, name
        assert np.abs(fast.eroded - ref.eroded).max() <= 1e-5 * scale, name
    geo = disk_geometry(disk, 4)
    assert geo.slots == 16 and geo.count.max() <= 16


def test_block_side_is_a_required_build_option(ctx):
    """The kernel refuses to build without BLOCK, or with a side its lanes cannot hold."""
    with pytest.raises(cl.RuntimeError):
        get_program(ctx, "separate")
    with pytest.raises(cl.RuntimeError):
        get_program(ctx, "separate", BLOCK=6)
    with pytest.raises(ValueError, match="block side"):
        disk_geometry(Disk.inscribed(32, 32), 6)


def test_chunked_candidate_lists_equal_reference(ctx, monkeypatch):
    """With room for only a few lists at a time (many chunks, and lists past the cap made again
    for their super-blocks), still exact."""
    monkeypatch.setattr(sep, "CANDIDATE_SLAB_BYTES", 4 * 200)
    monkeypatch.setattr(sep, "LIST_CAP", 4)
    monkeypatch.setattr(sep, "_local", threading.local())  # a fresh Morphology
    size = 72
    disk = Disk.inscribed(size, size)
    reruns = []
    for name, rgb in {"smooth": _smooth_rgb(size), **opening_cases(size, seed=3)}.items():
        fast = separate(ctx, rgb, disk, method="blocks", sources="all")
        reruns.append(sep._morphology(ctx).last_rerun)
        ref = separate(ctx, rgb, disk, method="reference", sources="all")
        scale = max(1.0, float(rgb.max()))
        assert np.abs(fast.low - ref.low).max() <= 1e-5 * scale, name
        assert np.abs(fast.eroded - ref.eroded).max() <= 1e-5 * scale, name
    # some lists outgrew the first room and were made again
    assert max(reruns) > 0


def test_four_level_descent_equals_reference(ctx, monkeypatch):
    """Small groups (2 x 2 super-blocks per hyper-block, 2 x 2 of those per giga-block) give a
    small disk all four levels, several groups wide: the descent through them is still exact."""
    monkeypatch.setattr(blocks, "HYPER", 2)
    monkeypatch.setattr(blocks, "GIGA_MIN", 2)
    blocks._cached_layout.cache_clear()
    size = 124
    disk = Disk.inscribed(size, size)
    geo = disk_geometry(disk, 4)
    assert geo.ngigas >= 4 and geo.nhypers >= 4 * geo.ngigas - 4
    for name, rgb in {"smooth": _smooth_rgb(size), **opening_cases(size, seed=5)}.items():
        fast = separate(ctx, rgb, disk, method="blocks", sources="all", block=4)
        ref = separate(ctx, rgb, disk, method="reference", sources="all")
        scale = max(1.0, float(rgb.max()))
        assert np.abs(fast.low - ref.low).max() <= 1e-5 * scale, name
        assert np.abs(fast.eroded - ref.eroded).max() <= 1e-5 * scale, name
    blocks._cached_layout.cache_clear()


def _assert_boxes_hold(ctx, geo, w):
    """Each block's box (per channel) has orthonormal axes and holds every point w_q n_q of its
    block; a block holding +inf gets an infinite box.  Returns, per channel, the finite blocks'
    boxes, points (k, slots, 3), valid slots and largest values."""
    morph = sep._morphology(ctx)
    boxes = np.empty((3, geo.nblocks, 4, 4), np.float32)
    nstrips = geo.slots // 16
    strips = np.empty((3, geo.nblocks, nstrips, 2, 4), np.float32)
    box_buf, strip_buf = morph._boxes(geo, morph._buffer(w))
    cl.enqueue_copy(morph.queue, boxes, box_buf)
    cl.enqueue_copy(morph.queue, strips, strip_buf)
    normals = geo.padded_normals.reshape(3, geo.nblocks, geo.slots)
    valid = np.arange(geo.slots)[None, :] < geo.count[:, None]
    found = []
    for c in range(3):
        wc = w[c].reshape(geo.nblocks, geo.slots).astype(np.float64)
        infinite = ~np.isfinite(wc).all(axis=1)
        assert (boxes[c, infinite, 1:, 3] == np.inf).all()
        box = boxes[c, ~infinite].astype(np.float64)
        points = wc[~infinite][:, :, None] * normals[:, ~infinite].transpose(1, 2, 0)  # (k, slots, 3)
        axes = box[:, 1:, :3]
        np.testing.assert_allclose(
            np.einsum("kij,klj->kil", axes, axes), np.broadcast_to(np.eye(3), axes.shape), atol=1e-6
        )
        offset = np.einsum("ksj,kij->ksi", points - box[:, None, 0, :3], axes)
        scale = wc[~infinite].max(axis=1)[:, None, None]
        inside = np.abs(offset) <= box[:, None, 1:, 3] * (1 + 1e-6) + 1e-7 * np.maximum(scale, 1.0)
        assert inside[valid[~infinite]].all()
        # each 16-slot strip's box (the block's axes, its own centre and half-extents) holds
        # the strip's points; a strip of padding alone has negative extents (it lifts nothing)
        strip = strips[c, ~infinite].astype(np.float64)  # (k, strips, 2, 4)
        centre = strip[:, :, 0, :3]
        half = np.concatenate([strip[:, :, 0, 3:], strip[:, :, 1, :2]], axis=2)  # (k, strips, 3)
        slot_strip = np.arange(geo.slots) // 16
        offset = np.einsum("ksj,kij->ksi", points - centre[:, slot_strip], axes)
        inside = np.abs(offset) <= half[:, slot_strip] * (1 + 1e-6) + 1e-7 * np.maximum(scale, 1.0)
        assert inside[valid[~infinite]].all()
        empty = ~valid[~infinite].reshape(-1, nstrips, 16).any(axis=2)
        assert (half[empty] == -np.inf).all() and (half[~empty] >= 0).all()
        found.append((box, points, valid[~infinite], wc[~infinite].max(axis=1)))
    return found


def test_boxes_hold_their_blocks_points(ctx):
    """Each block's box holds every point w_q n_q; on smooth shading it is thin along its last axis."""
    size = 96
    disk = Disk.inscribed(size, size)
    geo = disk_geometry(disk)
    rgb = _smooth_rgb(size)
    rgb[40, 50] = np.inf  # a block with an infinite value gets an infinite box
    thin = []
    for box, points, ok, peak in _assert_boxes_hold(ctx, geo, geo.gather(rgb)):
        ok = ok[..., None]
        aabb = 0.5 * (np.where(ok, points, -np.inf).max(axis=1) - np.where(ok, points, np.inf).min(axis=1))
        lit = peak > 0.05
        thin.append(box[lit, 3, 3] / np.maximum(aabb[lit].min(axis=1), 1e-12))
    # the last axis is the normal of the sampled surface: far thinner than an axis-aligned box
    assert np.median(np.concatenate(thin)) < 0.5


def test_boxes_hold_the_erosions_reciprocals(ctx):
    """The erosion dilates 1 / v: for dark pixels (v down to 1e-12) the values span 12 decades,
    and the boxes must still hold their points (their squares would overflow float32)."""
    size = 46
    disk = Disk.inscribed(size, size)
    geo = disk_geometry(disk)
    rgb = (np.random.default_rng(0).random((size, size, 3)) ** 3.0).astype(np.float32)
    _assert_boxes_hold(ctx, geo, _reciprocal_numpy(geo.gather(rgb), geo))


def _reciprocal_numpy(w, geo):
    """1 / w on disk slots, 0 in the padding (1 / 0 and 1 / denormal are +inf)."""
    inside = geo.padded_normals[2] > 0.0
    out = np.zeros_like(w)
    with np.errstate(divide="ignore", over="ignore"):
        np.divide(np.float32(1.0), w, out=out, where=inside[None, :])
    return out


def test_device_reciprocal_is_numpys(ctx):
    """The erosion's reciprocals, taken on the device so the values stay there between the
    erosion and the dilation, are numpy's: zeros give +inf, denormals +inf, padding 0."""
    size = 37
    geo = disk_geometry(Disk.inscribed(size, size))
    rng = np.random.default_rng(3)
    w = geo.gather((rng.random((size, size, 3)) ** 4.0).astype(np.float32))
    w[:, ::7] = 0.0
    w[:, 3::11] = np.float32(1e-40)
    w[:, 5::13] = np.nan
    morph = sep._morphology(ctx)
    got = morph._download(morph._reciprocal(morph._buffer(w), geo), geo)
    np.testing.assert_array_equal(got, _reciprocal_numpy(w, geo))


def test_box_bound_prunes_smooth_shading(ctx):
    """Of the source blocks the cone bounds keep for a smooth sphere, the box bound evaluates few."""
    size = 400  # blocks must be small against the sphere for the second-order bound to tell
    disk = Disk.inscribed(size, size)
    separate(ctx, _smooth_rgb(size), disk, sources="all")
    work = sep._morphology(ctx).last_work
    nblocks = disk_geometry(disk).nblocks
    # a few blocks round each winner are evaluated, of the ~12 per block the lists keep
    assert 0 < work["evaluated"] < 0.5 * work["listed"]
    assert work["evaluated"] * nblocks <= 10
    # the incumbents' tangent planes list fewer than the ~18 per block the cone bounds alone keep
    assert work["listed"] * nblocks <= 14


def test_big_disk_memory_grows_with_the_image(ctx, monkeypatch):
    """Candidate lists live in one fixed slab: the device never holds more than it, whatever the size."""
    seen = []
    real_buffer = cl.Buffer

    def counting_buffer(context, flags, size=0, hostbuf=None):
        seen.append(size if hostbuf is None else hostbuf.nbytes)
        return (
            real_buffer(context, flags, size, hostbuf)
            if hostbuf is not None
            else real_buffer(context, flags, size)
        )

    monkeypatch.setattr(sep, "CANDIDATE_SLAB_BYTES", 1 << 16)
    monkeypatch.setattr(sep.cl, "Buffer", counting_buffer)
    size = 200
    disk = Disk.inscribed(size, size)
    geo = disk_geometry(disk)
    separate(ctx, _smooth_rgb(size), disk, sources="all")
    # the largest buffer is a per-pixel one (3 floats per padded slot), not a block-pair list
    assert max(seen) <= max(4 * 3 * geo.nblocks * geo.slots, 1 << 16)


@pytest.mark.parametrize("block", [4, 8])
def test_robust_sources_blocks_equal_reference(ctx, block):
    """The default (trusted sources: +inf where untrusted, filled specks) by blocks equals the reference."""
    size = 90
    disk = Disk.inscribed(size, size)
    rgb = _smooth_rgb(size)
    band = sep.rim_band_mask(disk, 2.0)
    rgb[band] *= 0.3  # a dark anti-aliased rim, left out: +inf sources
    rgb[30, 40] = rgb[31, 40] = 0.0  # dead pixels
    rgb[60, 20:26] = 0.0  # a short dark line
    fast = separate(ctx, rgb, disk, method="blocks", block=block, untrusted=band)
    ref = separate(ctx, rgb, disk, method="reference", untrusted=band)
    assert fast.specks > 0 and fast.sources == "trusted"
    assert np.abs(fast.low - ref.low).max() <= 1e-5
    finite = np.isfinite(ref.eroded)
    assert np.array_equal(finite, np.isfinite(fast.eroded))
    assert np.abs(fast.eroded[finite] - ref.eroded[finite]).max() <= 1e-5


def test_separation_without_the_erosion_image_gives_the_same_components(ctx):
    """The pipeline asks for no erosion image; the components do not change."""
    disk = Disk.inscribed(48, 48)
    rgb = _smooth_rgb(48)
    full = separate(ctx, rgb, disk)
    lean = separate(ctx, rgb, disk, erosion=False)
    assert lean.eroded is None and full.eroded is not None
    np.testing.assert_array_equal(lean.low, full.low)
    np.testing.assert_array_equal(lean.high, full.high)


@pytest.mark.parametrize("block", BLOCK_SIDES)
def test_the_layouts_compiled_gather_and_scatter_are_numpys_indexing(block):
    disk = Disk(cx=37.3, cy=35.8, r=30.6, width=75, height=72)
    geo = disk_geometry(disk, block)
    rng = np.random.default_rng(block)
    image = rng.random((72, 75, 3), dtype=np.float32)
    padded = geo.gather(image)
    expected = np.zeros_like(padded)
    flat = image.reshape(-1, 3)
    at = geo.rows.astype(np.int64) * 75 + geo.cols
    for c in range(3):
        expected[c, geo.padded_index] = flat[at, c]
    np.testing.assert_array_equal(padded, expected)
    back = geo.scatter(padded)
    np.testing.assert_array_equal(back, np.where(geo.mask[..., None], image, np.float32(0.0)))
    assert back.dtype == np.float32
