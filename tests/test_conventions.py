"""The one vocabulary of geometry and sampling (clmatcap.conventions), and its OpenCL twin kernels/common.h.

The numpy functions are checked against independent formulas (scipy's rotations and interpolation,
Rodrigues by hand); common.h's helpers are compiled into tests/kernels/common_check.cl and checked
against the numpy functions with explicit float32 tolerances.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyopencl as cl
import pytest
from scipy.ndimage import map_coordinates
from scipy.spatial.transform import Rotation

from clmatcap import conventions
from clmatcap.conventions import Disk
from clmatcap.opencl.device import F8_LANES, define_literal, get_program, get_queue, kernel_dir

HARNESS = Path(__file__).resolve().parent / "kernels" / "common_check.cl"

#: float32 helpers (IEEE operators, polynomial atan/sin/cos/exp) against float64 numpy.
F32_TOL = 3e-6


def _unit_vectors(count: int, seed: int = 0) -> np.ndarray:
    d = np.random.default_rng(seed).normal(size=(count, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


# --- rotations ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "axis, degrees", [("x", 30.0), ("Y", -75.0), ("z", 180.0), ((1.0, 2.0, -0.5), 37.0), ((0, 0, 3), 90.0)]
)
def test_rotation_matrix_is_the_right_handed_rotation(axis, degrees):
    r = conventions.rotation_matrix(axis, degrees)
    vec = {"x": (1, 0, 0), "y": (0, 1, 0), "z": (0, 0, 1)}.get(str(axis).lower(), axis)
    a = np.asarray(vec, dtype=np.float64)
    want = Rotation.from_rotvec(np.radians(degrees) * a / np.linalg.norm(a)).as_matrix()
    np.testing.assert_allclose(r, want, atol=1e-14)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-14)


def test_rotation_matrix_turns_the_view_vector_as_named():
    # Right-handed: +90° about +y takes +z (toward the viewer) to +x; about +x takes +y to +z.
    np.testing.assert_allclose(conventions.rotation_matrix("y", 90) @ [0, 0, 1], [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(conventions.rotation_matrix("x", 90) @ [0, 1, 0], [0, 0, 1], atol=1e-15)


@pytest.mark.parametrize("axis", ["w", (0, 0, 0), (1, 2), (np.nan, 0, 1)])
def test_rotation_matrix_rejects_bad_axes(axis):
    with pytest.raises(ValueError, match="axis"):
        conventions.rotation_matrix(axis, 10.0)


def test_edit_modules_share_the_one_rotation():
    from clmatcap.edit import appearance, edits
    from clmatcap.validation import groundtruth

    assert appearance.rotation_matrix is conventions.rotation_matrix
    assert edits.rotation_matrix is conventions.rotation_matrix
    assert groundtruth.rotation_matrix is conventions.rotation_matrix


# --- pixels and normals ---------------------------------------------------------------------


def test_point_uv_inverts_normal_to_pixel_and_pixel_uv_is_its_centre():
    disk = Disk(41.3, 33.7, 30.2, 80, 70)
    n = _unit_vectors(200, seed=1)
    n[:, 2] = np.abs(n[:, 2])
    x, y = conventions.normal_to_pixel(n, disk)
    u, v = conventions.point_uv(x, y, disk)
    np.testing.assert_allclose(np.stack([u, v], -1), n[:, :2], atol=1e-13)
    i, j = np.meshgrid(np.arange(7), np.arange(5))
    np.testing.assert_allclose(conventions.pixel_uv(i, j, disk), conventions.point_uv(i + 0.5, j + 0.5, disk))
    # pixel (i, j) = (cx - .5, cy - .5) of an integer centre is the disk's centre (u, v) = 0
    assert conventions.pixel_uv(20, 20, Disk(20.5, 20.5, 10.0, 41, 41)) == (0.0, 0.0)


def test_uv_normal_is_unit_inside_and_zero_outside():
    u, v = np.meshgrid(np.linspace(-1.2, 1.2, 41), np.linspace(-1.2, 1.2, 37))
    n, inside = conventions.uv_normal(u, v)
    np.testing.assert_array_equal(inside, u * u + v * v < 1.0)
    np.testing.assert_allclose(np.linalg.norm(n[inside], axis=-1), 1.0, atol=1e-14)
    assert (n[inside][:, 2] > 0).all() and (n[~inside] == 0).all()
    disk = Disk(12.2, 9.9, 8.4, 25, 20)
    normals, mask = conventions.disk_normals(disk)
    want, want_mask = conventions.uv_normal(*conventions.disk_uv(disk))
    np.testing.assert_array_equal(normals, want)
    np.testing.assert_array_equal(mask, want_mask)


@pytest.mark.parametrize(
    "disk",
    [
        Disk.inscribed(40, 40),
        Disk(12.2, 9.9, 8.4, 25, 20),
        Disk(30.0, 7.5, 11.3, 41, 17),
        Disk(3.0, 40.0, 25.0, 33, 61),
    ],
)
def test_disk_mask_is_the_normals_mask_without_making_the_normals(disk):
    before = conventions.disk_normals.cache_info()
    mask = conventions.disk_mask(disk)
    assert conventions.disk_normals.cache_info().misses == before.misses  # no normals made for a mask
    assert mask.shape == (disk.height, disk.width) and mask.dtype == bool and not mask.flags.writeable
    np.testing.assert_array_equal(mask, conventions.uv_normal(*conventions.disk_uv(disk))[1])
    np.testing.assert_array_equal(mask, conventions.disk_normals(disk)[1])
    assert conventions.disk_mask(disk) is mask


def test_half_texel_directions_extend_the_map_past_its_border():
    size = 12
    j, i = np.mgrid[0:size, 0 : 2 * size]
    full = conventions.texel_directions(i, j, size)
    np.testing.assert_array_equal(
        conventions.half_texel_directions(i[:, :size], j[:, :size], size, back=False), full[:, :size]
    )
    np.testing.assert_array_equal(
        conventions.half_texel_directions(i[:, :size], j[:, :size], size, back=True), full[:, size:]
    )
    # Beyond the border the directions stay unit and cross to the other hemisphere.
    k = np.arange(-3, 0)
    beyond = conventions.half_texel_directions(k, np.full_like(k, size // 2), size, back=False)
    np.testing.assert_allclose(np.linalg.norm(beyond, axis=-1), 1.0, atol=1e-14)
    assert (beyond[:, 2] < 0).all()


# --- the one bilinear sampler and the one paraboloid lookup ----------------------------------


@pytest.mark.parametrize("outside, mode", [("clamp", "nearest"), ("zero", "grid-constant")])
def test_bilinear_matches_scipy(outside, mode):
    rng = np.random.default_rng(4)
    image = rng.random((9, 13, 2))
    x, y = rng.uniform(-2, 15, 300), rng.uniform(-2, 11, 300)
    got = conventions.bilinear(image, x, y, outside=outside)
    want = np.stack(
        [map_coordinates(image[..., c], [y - 0.5, x - 0.5], order=1, mode=mode, cval=0.0) for c in range(2)],
        -1,
    )
    np.testing.assert_allclose(got, want, atol=1e-12)


def _bilinear_reference(image, x, y, *, outside="clamp", usable=None):
    """conventions.bilinear as numpy passes over the four taps (its form before it was compiled)."""
    image = np.ascontiguousarray(image)
    h, w = image.shape[:2]
    fx, fy = np.broadcast_arrays(np.asarray(x, dtype=np.float64) - 0.5, np.asarray(y, dtype=np.float64) - 0.5)
    x0, y0 = np.floor(fx), np.floor(fy)
    ax, ay = fx - x0, fy - y0
    i0, j0 = x0.astype(np.int64), y0.astype(np.int64)
    extra = (None,) * (image.ndim - 2)
    total, weight = np.zeros(fx.shape + image.shape[2:]), np.zeros(fx.shape)
    for di, dj, wt in (
        (0, 0, (1 - ax) * (1 - ay)),
        (1, 0, ax * (1 - ay)),
        (0, 1, (1 - ax) * ay),
        (1, 1, ax * ay),
    ):
        i, j = i0 + di, j0 + dj
        ic, jc = np.clip(i, 0, w - 1), np.clip(j, 0, h - 1)
        tap = wt
        if outside == "zero" or usable is not None:
            keep = (i >= 0) & (i < w) & (j >= 0) & (j < h)
            if usable is not None:
                keep &= usable[jc, ic]
            tap = np.where(keep, wt, 0.0)
        total += tap[(...,) + extra] * image[jc, ic]
        weight += tap
    if usable is None:
        return total
    valid = weight > 0.0
    total /= np.where(valid, weight, 1.0)[(...,) + extra]
    return total, valid


def test_bilinear_is_its_numpy_form_bit_for_bit():
    """The compiled sampler against its numpy form: 2-D and 3-D images, float32 and float64, the
    halves of a map, channel slices, column steps and flipped views (read in place, whatever
    their strides), both edge modes, usable masks, and an infinity next to zero-weight taps."""
    rng = np.random.default_rng(6)
    parent = rng.random((9, 26, 4))
    x, y = rng.uniform(-2, 15, (20, 15)), rng.uniform(-2, 11, (20, 15))
    x[0, :5] = [0.5, 13.5, 12.5, -0.5, 6.0]  # exactly on texel centres and edges
    usable = rng.random((9, 13)) > 0.2
    hot = parent[:, 13:, :3].copy()
    hot[4, 12] = np.inf
    views = (parent[:, 13:, :3], parent[:, :13, 1], parent[:, ::2], parent[::-1, 3:16], hot)
    for view in views + tuple(v.astype(np.float32) for v in views):
        for kwargs in ({}, {"outside": "zero"}):
            with np.errstate(invalid="ignore"):
                want = _bilinear_reference(view, x, y, **kwargs)
            np.testing.assert_array_equal(conventions.bilinear(view, x, y, **kwargs), want)
        with np.errstate(invalid="ignore"):
            want = _bilinear_reference(view, x, y, usable=usable)
        for got, expected in zip(conventions.bilinear(view, x, y, usable=usable), want):
            np.testing.assert_array_equal(got, expected)
    assert conventions.bilinear(parent[:, :13, 0], 3.0, 4.0).shape == ()


def test_bilinear_usable_renormalises_over_usable_taps():
    image = np.arange(16.0).reshape(4, 4)
    usable = np.ones((4, 4), bool)
    usable[1, 2] = False
    # Halfway between pixels (1, 1), (2, 1), (1, 2), (2, 2): (2, 1) is unusable.
    value, ok = conventions.bilinear(image, 2.0, 2.0, usable=usable)
    assert ok and value == pytest.approx((image[1, 1] + image[2, 1] + image[2, 2]) / 3)
    value, ok = conventions.bilinear(image, 50.0, 2.0, usable=usable)
    assert not ok and value == 0.0
    with pytest.raises(ValueError, match="outside"):
        conventions.bilinear(image, 1.0, 1.0, outside="wrap")


def _smooth(d: np.ndarray) -> np.ndarray:
    return np.stack([d[..., 0] + 0.5 * d[..., 1] * d[..., 2], np.cos(2 * d[..., 2]), d[..., 1] ** 2], -1)


def test_paraboloid_lookup_reads_texel_centres_and_is_seamless():
    size = 32
    dirs = conventions.paraboloid_directions(size)
    pmap = _smooth(dirs)
    # At the centres of texels inside each half's disc the lookup is the texel (guard-band
    # texels hold directions of the other half, which reads them from its own disc).
    j, i = np.mgrid[0:size, 0 : 2 * size]
    s, t = (i % size + 0.5) / size * 2 - 1, 1 - (j + 0.5) / size * 2
    disc = s * s + t * t <= 1
    np.testing.assert_allclose(conventions.paraboloid_lookup(pmap, dirs[disc]), pmap[disc], atol=1e-12)
    # Across the seam (z = 0) both halves give the same, close to the field itself.
    phi = np.linspace(0, 2 * np.pi, 97)
    ring = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], -1)
    front = conventions.paraboloid_lookup(pmap, ring + [0, 0, 1e-9])
    back = conventions.paraboloid_lookup(pmap, ring - [0, 0, 1e-9])
    assert np.abs(front - back).max() < 0.05  # bilinear error at S = 32
    assert np.abs(front - _smooth(ring)).max() < 0.05
    # Anywhere, the lookup of a smooth field is within the bilinear error of it.
    d = _unit_vectors(500, seed=2)
    assert np.abs(conventions.paraboloid_lookup(pmap, d) - _smooth(d)).max() < 0.05


def test_paraboloid_lookup_is_bilinear_within_a_half():
    size = 16
    rng = np.random.default_rng(5)
    pmap = rng.random((size, 2 * size, 3))
    d = _unit_vectors(400, seed=3)
    px, py = conventions.direction_to_paraboloid(d, size)
    back = d[:, 2] < 0
    want = np.empty((400, 3))
    for half, sel in ((0, ~back), (1, back)):
        img = pmap[:, half * size : (half + 1) * size]
        coords = [py[sel] - 0.5, px[sel] - half * size - 0.5]
        want[sel] = np.stack(
            [map_coordinates(img[..., c], coords, order=1, mode="nearest") for c in range(3)], -1
        )
    np.testing.assert_allclose(conventions.paraboloid_lookup(pmap, d), want, atol=1e-12)
    with pytest.raises(ValueError, match="2S"):
        conventions.paraboloid_lookup(pmap[:, :20], d)


# --- kernels/common.h against conventions.py ------------------------------------------------


@pytest.fixture(scope="module")
def harness(ctx):
    return cl.Program(ctx, HARNESS.read_text(encoding="utf-8")).build(options=[f"-I{kernel_dir()}"])


def _run(ctx, harness, name, global_size, local_size, *args, out_floats):
    queue = get_queue(ctx)
    out = cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, 4 * out_floats)
    keep = [
        cl.Buffer(ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a))
        if isinstance(a, np.ndarray)
        else a
        for a in args
    ]
    cl.Kernel(harness, name)(queue, global_size, local_size, *keep, out)
    result = np.empty(out_floats, np.float32)
    cl.enqueue_copy(queue, result, out)
    return result.astype(np.float64)


@pytest.mark.parametrize("disk", [Disk(20.0, 12.0, 11.5, 40, 24), Disk(17.3, 11.8, 9.7, 40, 24)])
def test_common_pixel_normal_is_conventions(ctx, harness, disk):
    out = _run(
        ctx, harness, "check_pixel_normal", (40, 24), (8, 8),
        np.int32(40), np.float32(disk.cx), np.float32(disk.cy), np.float32(disk.r),
        out_floats=40 * 24 * 4,
    ).reshape(24, 40, 4)  # fmt: skip
    normals, mask = conventions.disk_normals(disk)
    u, v = conventions.disk_uv(disk)
    edge = np.abs(u * u + v * v - 1.0) < 1e-5  # float32 may round the in-disk test there
    np.testing.assert_array_equal(out[..., 0].astype(bool)[~edge], mask[~edge])
    both = mask & out[..., 0].astype(bool)
    assert np.abs(out[..., 1:][both] - normals[both]).max() < F32_TOL * 10  # sqrt(1 - rho²) near the rim


@pytest.mark.parametrize("mu", [0.0, 0.45, 1.0])
def test_common_directions_are_conventions(ctx, harness, mu):
    size = 37
    n = _unit_vectors(256, seed=7)
    n[:4] = [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, -1, 0]]  # poles and the seam
    out = _run(
        ctx, harness, "check_directions", (256,), (64,),
        n.astype(np.float32), np.float32(mu), np.int32(size), out_floats=256 * 10,
    ).reshape(256, 10)  # fmt: skip
    n32 = n.astype(np.float32).astype(np.float64)
    theta, phi = conventions.theta_phi(n32)
    # atan2 vs arccos: compare theta where arccos itself is well conditioned, the warp everywhere.
    np.testing.assert_allclose(out[:, 3], theta, atol=1e-3)
    np.testing.assert_allclose(out[4:, 3], theta[4:], atol=F32_TOL * 10)
    np.testing.assert_allclose(out[:, 0:3], conventions.warp(n32, mu), atol=F32_TOL * 10)
    rho = np.hypot(n32[:, 0], n32[:, 1])
    az = np.where(rho[:, None] > 0, np.stack([np.cos(phi), np.sin(phi)], -1), [1.0, 0.0])
    np.testing.assert_allclose(out[:, 4:6], az, atol=F32_TOL)
    px, py = conventions.direction_to_paraboloid(n32, size)
    np.testing.assert_allclose(out[:, 6:8], np.stack([px, py], -1), atol=F32_TOL * 2 * size)
    np.testing.assert_allclose(out[:, 8], np.sum(n32 * conventions.warp(n32, mu), -1), atol=F32_TOL * 10)
    np.testing.assert_allclose(out[:, 9], rho, atol=F32_TOL)


@pytest.mark.parametrize("size", [16, 21])
def test_common_texel_directions_are_conventions(ctx, harness, size):
    stride8 = (2 * size + 7) // 8
    out = _run(
        ctx, harness, "check_texels", (stride8, size), (stride8, 1),
        np.int32(size), np.int32(stride8), out_floats=size * stride8 * 24,
    )  # fmt: skip
    got = out.reshape(size, stride8, 3, 8).transpose(0, 1, 3, 2).reshape(size, 8 * stride8, 3)
    np.testing.assert_allclose(got[:, : 2 * size], conventions.paraboloid_directions(size), atol=F32_TOL)


def test_common_f8_has_the_lanes_the_host_sizes_by(ctx, harness):
    assert _run(ctx, harness, "check_lanes", (1,), (1,), out_floats=1)[0] == F8_LANES == 8


def test_common_float8_maths(ctx, harness):
    rng = np.random.default_rng(11)
    count = 512
    a = np.concatenate([[0.0, 1e-6, 0.25 * np.pi, 0.5 * np.pi], rng.uniform(0, 0.5 * np.pi, count - 4)])
    b = np.concatenate([[-2.0, -0.5, 0.0, 3.0], rng.uniform(-20, 20, count - 4)])
    out = _run(
        ctx, harness, "check_maths8", (count // 8,), (16,),
        a.astype(np.float32), b.astype(np.float32), out_floats=count * 8,
    ).reshape(count // 8, 8, 8).transpose(1, 0, 2).reshape(8, count)  # fmt: skip
    a32, b32 = a.astype(np.float32).astype(np.float64), b.astype(np.float32).astype(np.float64)
    np.testing.assert_array_equal(out[0], np.floor(b32))
    np.testing.assert_allclose(out[1], np.arctan(a32), atol=F32_TOL)
    np.testing.assert_allclose(out[2], np.arctan2(a32, b32), atol=F32_TOL * 2)
    np.testing.assert_allclose(out[3], np.sin(a32), atol=F32_TOL)
    np.testing.assert_allclose(out[4], np.cos(a32), atol=F32_TOL)
    np.testing.assert_allclose(out[5], np.exp(-a32), rtol=F32_TOL)
    np.testing.assert_allclose(out[6], np.sqrt(a32), rtol=F32_TOL, atol=1e-30)
    b2 = (b.astype(np.float32) * b.astype(np.float32)).astype(np.float64)  # up to 400: the underflow too
    assert (b2 > 100).any()
    # float32 rounds the exponent x log2(e) to ~6e-8 of itself: a relative error growing with x.
    want = np.exp(-b2)
    assert (np.abs(out[7] - want) <= 1e-7 * (10.0 + b2) * want + 1e-37).all()


# --- constants reach kernels as build options -----------------------------------------------


def test_define_literals():
    assert define_literal("BLOCK", 8) == "8"
    assert define_literal("ON", True) == "1"
    assert define_literal("DERIV_BALANCE", 0.25) == "0.25f"
    assert define_literal("TINY", 1e-5) == "1e-05f"
    assert define_literal("LIT", "0.5f") == "0.5f"
    for name, value in (("BAD NAME", 1), ("1X", 1), ("X", float("nan")), ("X", "a b"), ("X", None)):
        with pytest.raises(ValueError, match="define"):
            define_literal(name, value)


def test_render_kernel_needs_its_layout_as_build_options(ctx):
    from clmatcap.edit.render import PARAM_DEFINES, PARAM_FIELDS, PARAMS

    assert PARAM_DEFINES["PARAMS"] == PARAMS == 18
    spans = sorted(PARAM_FIELDS.values())
    assert all(a + n == b for (a, n), (b, _) in zip(spans, spans[1:]))  # packed, no overlap
    with pytest.raises(cl.RuntimeError, match="build options"):
        get_program(ctx, "render")
    assert get_program(ctx, "render", **PARAM_DEFINES) is get_program(ctx, "render", **PARAM_DEFINES)


def test_image_of_disk_is_checked_by_shape_and_frame():
    disk = Disk(8.0, 6.0, 5.0, 16, 12)
    image = np.zeros((12, 16, 3), np.float32)
    assert conventions.check_image_of_disk(image, disk) is image
    with pytest.raises(ValueError, match=r"component must be an \(H, W, 3\) RGB image"):
        conventions.check_image_of_disk(np.zeros((12, 16)), disk)
    with pytest.raises(ValueError, match="map of 12x16 px does not match the disk's 16x12 image"):
        conventions.check_image_of_disk(np.zeros((16, 12, 3)), disk, "map")


def test_all_finite_sees_every_nan_and_infinity():
    from clmatcap.conventions import all_finite

    a = np.zeros((9, 7, 3), np.float32)
    assert all_finite(a) and all_finite(np.zeros(0)) and all_finite(np.arange(5))
    for bad in (np.nan, np.inf, -np.inf):
        for at in ((0, 0, 0), (8, 6, 2), (4, 3, 1)):
            b = a.copy()
            b[at] = bad
            assert not all_finite(b)
