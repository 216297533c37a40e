"""Sphere disk detection (clmatcap.io.disk): synthetic spheres with known disks, and the real sample set."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import coverage

from clmatcap.conventions import Disk
from clmatcap.io.disk import detect_disk, fit_circle
from clmatcap.io.images import read_matcap


def shaded_sphere(w, h, cx, cy, r, *, colour=(0.8, 0.5, 0.3), background=(0.0, 0.0, 0.0), noise=0.0, seed=0):
    """Linear RGB of a Lambert-shaded sphere (light from the upper left, some ambient), flat background."""
    i = np.arange(w) + 0.5
    j = np.arange(h) + 0.5
    u = (i[None, :] - cx) / r
    v = (cy - j[:, None]) / r
    z = np.sqrt(np.clip(1.0 - u * u - v * v, 0.0, None))
    light = np.array([-0.4, 0.5, 0.77])
    light /= np.linalg.norm(light)
    shade = 0.25 + 0.75 * np.clip(u * light[0] + v * light[1] + z * light[2], 0.0, None)
    sphere = shade[..., None] * np.asarray(colour)[None, None, :]
    cov = coverage(w, h, cx, cy, r)[..., None]
    img = cov * sphere + (1.0 - cov) * np.asarray(background)[None, None, :]
    if noise:
        img = img + np.random.default_rng(seed).normal(0.0, noise, img.shape)
    return img.astype(np.float32)


def assert_disk(found: Disk, cx, cy, r, tol):
    assert abs(found.cx - cx) <= tol and abs(found.cy - cy) <= tol and abs(found.r - r) <= tol, (
        f"found ({found.cx:.3f}, {found.cy:.3f}, {found.r:.3f}), expected ({cx}, {cy}, {r}) within {tol}"
    )


# ----------------------------------------------------------------------------- circle fit


def test_fit_circle_recovers_a_circle_through_noise_and_outliers():
    rng = np.random.default_rng(3)
    t = rng.uniform(0.2, 2 * np.pi - 0.2, 600)  # not quite a full circle
    x = 40.3 + 25.7 * np.cos(t) + rng.normal(0, 0.2, t.size)
    y = -12.1 + 25.7 * np.sin(t) + rng.normal(0, 0.2, t.size)
    xo = rng.uniform(0, 80, 250)  # 30 % gross outliers
    yo = rng.uniform(-50, 30, 250)
    cx, cy, r, inliers = fit_circle(np.r_[x, xo], np.r_[y, yo], tolerance=1.0)
    assert abs(cx - 40.3) < 0.1 and abs(cy + 12.1) < 0.1 and abs(r - 25.7) < 0.1
    assert inliers[:600].mean() > 0.95 and inliers[600:].mean() < 0.2


def test_fit_circle_respects_the_radius_range_and_needs_points():
    t = np.linspace(0, 2 * np.pi, 100, endpoint=False)
    small = (5 + 3 * np.cos(t), 5 + 3 * np.sin(t))
    assert fit_circle(*small, min_radius=10.0) is None
    assert fit_circle(np.arange(5.0), np.arange(5.0)) is None


# ----------------------------------------------------------------------------- synthetic spheres


@pytest.mark.parametrize(
    "background",
    [(0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (0.5, 0.5, 0.5), (0.02, 0.05, 0.3), (0.9, 0.1, 0.1)],
    ids=["black", "white", "grey", "dark-blue", "red"],
)
def test_margin_around_a_centred_sphere_is_found_on_any_background(background):
    img = shaded_sphere(128, 128, 64.0, 64.0, 50.0, background=background)
    found = detect_disk(img)
    assert found.method == "background", found.reason
    assert_disk(found.disk, 64.0, 64.0, 50.0, 0.3)


def test_off_centre_sphere():
    img = shaded_sphere(160, 160, 70.5, 88.0, 55.0, background=(0.3, 0.3, 0.35))
    found = detect_disk(img)
    assert found.method == "background", found.reason
    assert_disk(found.disk, 70.5, 88.0, 55.0, 0.3)


def test_non_square_image_with_margin():
    img = shaded_sphere(192, 128, 100.0, 62.0, 48.0, background=(0.1, 0.1, 0.1))
    found = detect_disk(img)
    assert (found.disk.width, found.disk.height) == (192, 128)
    assert_disk(found.disk, 100.0, 62.0, 48.0, 0.3)


def test_non_square_image_with_the_sphere_touching_top_and_bottom():
    img = shaded_sphere(200, 128, 70.0, 64.0, 64.0, background=(0.6, 0.6, 0.6))
    found = detect_disk(img)
    assert_disk(found.disk, 70.0, 64.0, 64.0, 0.3)


def test_noise_and_a_large_image_use_the_coarse_search():
    # 600 px: the search runs at 1/2 resolution and is polished at full resolution.
    img = shaded_sphere(600, 600, 290.0, 305.0, 260.0, background=(0.7, 0.7, 0.7), noise=0.004)
    found = detect_disk(img)
    assert_disk(found.disk, 290.0, 305.0, 260.0, 0.3)


@pytest.mark.parametrize("background", [(0.0, 0.0, 0.0), (0.9, 0.9, 0.9)], ids=["black", "white"])
def test_sphere_touching_the_frame_gives_the_inscribed_disk(background):
    img = shaded_sphere(128, 128, 64.0, 64.0, 64.0, background=background)
    found = detect_disk(img)
    assert found.method == "inscribed", found.reason
    assert found.disk == Disk.inscribed(128, 128)


def test_a_sphere_one_pixel_inside_the_frame_snaps_to_the_inscribed_disk():
    img = shaded_sphere(128, 128, 64.0, 64.0, 63.0, background=(0.0, 0.0, 0.0))
    assert detect_disk(img).disk == Disk.inscribed(128, 128)


def test_flat_image_gives_the_inscribed_disk():
    img = np.full((64, 96, 3), 0.4, dtype=np.float32)
    found = detect_disk(img)
    assert found.method == "inscribed"
    assert found.disk == Disk.inscribed(96, 64)


def test_highlights_on_a_background_of_the_spheres_colour_give_the_inscribed_disk():
    # Like an additive "light cap": black sphere on black, a few soft dots.
    img = np.zeros((128, 128, 3), dtype=np.float32)
    yy, xx = np.mgrid[0:128, 0:128] + 0.5
    for x0, y0 in [(40, 35), (90, 45), (35, 90), (85, 95)]:
        img += np.exp(-((xx - x0) ** 2 + (yy - y0) ** 2) / (2 * 6.0**2))[..., None]
    found = detect_disk(img)
    assert found.method == "inscribed", found.reason
    assert found.disk == Disk.inscribed(128, 128)


def test_painted_background_in_the_corners_gives_the_inscribed_disk():
    rng = np.random.default_rng(1)
    texture = rng.uniform(0.0, 1.0, (128, 128, 3)).astype(np.float32)
    cov = coverage(128, 128, 64.0, 64.0, 64.0)[..., None]
    img = cov * shaded_sphere(128, 128, 64.0, 64.0, 64.0) + (1 - cov) * texture
    found = detect_disk(img)
    assert found.disk == Disk.inscribed(128, 128)


def test_alpha_marks_the_disk():
    img = shaded_sphere(128, 128, 60.0, 66.0, 45.0, background=(0.6, 0.6, 0.6))
    alpha = coverage(128, 128, 60.0, 66.0, 45.0).astype(np.float32)
    # The colours alone would say the same; make them disagree so that alpha must win.
    img[:] = 0.5
    found = detect_disk(img, alpha=alpha)
    assert found.method == "alpha", found.reason
    assert_disk(found.disk, 60.0, 66.0, 45.0, 0.1)


def test_alpha_that_outlines_no_disk_falls_back_to_the_colours_with_a_warning():
    img = shaded_sphere(128, 128, 64.0, 64.0, 44.0, background=(0.0, 0.0, 0.0))
    alpha = np.ones((128, 128), dtype=np.float32)
    alpha[:, :20] = 0.0  # a straight edge, not a circle
    found = detect_disk(img, alpha=alpha)
    assert found.warning and "alpha" in found.warning
    assert_disk(found.disk, 64.0, 64.0, 44.0, 0.3)


def test_thin_flat_outline_ring_is_margin():
    # Sphere touching the frame, with a 3.5 px black outline inside its edge, grey corners.
    cov_out = coverage(256, 256, 128.0, 128.0, 128.0)[..., None]
    cov_in = coverage(256, 256, 128.0, 128.0, 124.5)[..., None]
    sphere = shaded_sphere(256, 256, 128.0, 128.0, 124.5, colour=(0.9, 0.9, 0.9))
    img = cov_in * sphere + (1 - cov_out) * 0.05
    found = detect_disk(img.astype(np.float32))
    assert found.method == "outline", found.reason
    assert_disk(found.disk, 128.0, 128.0, 124.5, 0.3)


def test_wide_dark_ring_and_gradual_rim_are_not_outlines():
    # A 20 % wide black band: part of the sphere, not an outline.
    cov_out = coverage(128, 128, 64.0, 64.0, 64.0)[..., None]
    cov_in = coverage(128, 128, 64.0, 64.0, 51.0)[..., None]
    img = cov_in * shaded_sphere(128, 128, 64.0, 64.0, 51.0) + (1 - cov_out) * 0.6
    assert detect_disk(img.astype(np.float32)).disk == Disk.inscribed(128, 128)
    # A rim light: bright at the silhouette, fading inwards.
    u = (np.arange(128) + 0.5 - 64.0) / 64.0
    rho = np.sqrt(u[None, :] ** 2 + u[:, None] ** 2)
    rim = np.clip((rho - 0.85) / 0.15, 0, 1) ** 2
    cov = coverage(128, 128, 64.0, 64.0, 64.0)
    img = (cov * (0.1 + 0.9 * rim))[..., None].repeat(3, axis=2)
    assert detect_disk(img.astype(np.float32)).disk == Disk.inscribed(128, 128)


def test_tiny_image_gives_the_inscribed_disk():
    assert detect_disk(np.zeros((10, 12, 3), np.float32)).disk == Disk.inscribed(12, 10)


# ----------------------------------------------------------------------------- real sample set

# Disks measured by eye on the files (edge pixels along the axes), in pixels.
MARGIN_FILES = {
    # light-grey margin of 16 px all round
    "wf_mcap_shaded_gloss_with_rim.png": (256.0, 256.0, 240.0),
    # grey ring edge at x = 27 and 496, y = 24 and 491
    "wf_mcap_shaded_stepped_shadow.png": (261.5, 257.5, 234.0),
    # black 5.7 px outline between the grey corners and the sphere (edge pixel 25 % covered, linear)
    "blender53_toon_dark.exr": (256.0, 256.0, 250.3),
    # black margin; the outline is not quite one circle (x 58-966, top at y = 22)
    "wf_lcap_shaded_skin_tan_v2_typeA.png": (512.0, 484.0, 458.0),
}


@pytest.mark.realset
@pytest.mark.parametrize("name,expected", sorted(MARGIN_FILES.items()))
def test_real_matcaps_with_a_margin(real_matcaps, name, expected):
    m = read_matcap(real_matcaps / name)
    cx, cy, r = expected
    tol = 3.0 if name.startswith("wf_lcap") else 1.0
    assert_disk(m.disk, cx, cy, r, tol)
    assert m.disk.r < min(m.width, m.height) / 2 - 4


@pytest.mark.realset
def test_real_matcaps_touching_the_frame_give_the_inscribed_disk(real_matcaps):
    files = sorted(p for p in real_matcaps.iterdir() if p.suffix in {".png", ".jpg", ".exr", ".hdr"})
    assert len(files) >= 40
    off = []
    for p in files:
        if p.name in MARGIN_FILES:
            continue
        m = read_matcap(p)
        ins = Disk.inscribed(m.width, m.height)
        dev = max(abs(m.disk.cx - ins.cx), abs(m.disk.cy - ins.cy), abs(m.disk.r - ins.r))
        if dev > 1.5:
            off.append(f"{p.name}: {m.disk} ({m.source['disk']['reason']})")
    assert not off, off


@pytest.mark.realset
def test_flat_real_matcap_gives_the_inscribed_disk(real_matcaps):
    m = read_matcap(real_matcaps / "wf_mcap_shaded_skin_tan_v2_face_tone.png")
    assert m.disk == Disk.inscribed(128, 128)
    assert np.all(m.rgb == m.rgb[0, 0])  # one flat colour: a degenerate MatCap, but a valid one


def test_ransac_scores_are_numpys_counts_at_the_band_edges_too():
    """The compiled RANSAC count decides most points by their squared distance; points at the
    band's edges (exactly r ± tolerance away, within rounding) go through hypot, as in numpy."""
    from clmatcap.loops import ransac_scores

    rng = np.random.default_rng(4)
    ux, uy = rng.normal(0, 5, 40), rng.normal(0, 5, 40)
    r = rng.uniform(0.5, 200.0, 40)
    r[:3] = [1.0, 1.5, 1.2]  # the band reaches the centre (r ≤ tolerance)
    tolerance = 1.5
    angles = rng.uniform(0, 2 * np.pi, 3000)
    pick = rng.integers(0, 40, 3000)
    offset = rng.choice([-tolerance, tolerance, 0.0, -2.0 * tolerance], 3000) + rng.normal(0, 1e-12, 3000)
    offset[::7] = rng.uniform(-50, 50, offset[::7].size)
    rad = np.maximum(r[pick] + offset, 0.0)
    px, py = ux[pick] + rad * np.cos(angles), uy[pick] + rad * np.sin(angles)
    got = np.empty(40, dtype=np.int64)
    ransac_scores(px, py, ux, uy, r, tolerance, got)
    dist = np.hypot(px[None, :] - ux[:, None], py[None, :] - uy[:, None])
    assert np.array_equal(got, (np.abs(dist - r[:, None]) < tolerance).sum(axis=1))


def _ray_samples_numpy(planes, w, h, cx, cy, radii, t):
    """disk._Rays.sample as numpy took it before its taps were compiled."""
    xs = cx + radii[None, :] * np.cos(t)[:, None]
    ys = cy + radii[None, :] * np.sin(t)[:, None]
    fx = np.clip(xs - 0.5, 0.0, w - 1.0)
    fy = np.clip(ys - 0.5, 0.0, h - 1.0)
    x0 = np.minimum(fx.astype(np.intp), max(w - 2, 0))
    y0 = np.minimum(fy.astype(np.intp), max(h - 2, 0))
    wx = (fx - x0).astype(np.float32)
    wy = (fy - y0).astype(np.float32)
    dx = np.minimum(x0 + 1, w - 1) - x0
    i00 = y0 * w + x0
    i10 = i00 + (np.minimum(y0 + 1, h - 1) - y0) * w
    vals = []
    for p in planes:
        flat = p.ravel()
        top = flat[i00] + (flat[i00 + dx] - flat[i00]) * wx
        bottom = flat[i10] + (flat[i10 + dx] - flat[i10]) * wx
        vals.append(top + (bottom - top) * wy)
    return vals


@pytest.mark.parametrize("shape", [(64, 48), (7, 5), (1, 9), (6, 1), (2, 2)])
def test_the_ray_samples_are_the_numpy_bilinear_taps(shape):
    """loops.ray_taps gives _Rays.sample's values to the bit, inside the frame, past its edges and on
    frames one or two pixels wide."""
    from clmatcap.io import disk as disk_module

    rng = np.random.default_rng(shape[0] * 31 + shape[1])
    planes = [rng.uniform(0, 4, size=shape).astype(np.float32) for _ in range(3)]
    h, w = shape
    rays = disk_module._Rays(np.stack(planes))
    for cx, cy in ((w / 2, h / 2), (0.0, h + 0.3), (w * 0.9, 0.2)):
        radii = np.linspace(0.0, 1.5 * max(h, w), 37)
        t = rng.uniform(0, 2 * np.pi, size=29)
        got, in_frame, xs, ys = rays.sample(cx, cy, radii, t)
        expected = _ray_samples_numpy(planes, w, h, cx, cy, radii, t)
        assert len(got) == 3 and not in_frame.all() and in_frame.any()
        for a, b in zip(got, expected):
            assert a.dtype == np.float32 and a.shape == b.shape and np.array_equal(a, b)


def test_the_compiled_background_steps_are_the_numpy_ones():
    """The corner-colour test, the flood from the frame, the spill count and the encoding give
    what their numpy forms (ndimage.label for the flood) gave, to the bit, with ties at the
    tolerances, NaN channels and islands of background inside the sphere."""
    from scipy import ndimage

    from clmatcap.io import disk as disk_module

    rng = np.random.default_rng(21)
    for k in range(12):
        h, w = (int(v) for v in rng.integers(1, 60, 2))
        planes = [(np.round(rng.uniform(0, 1, (h, w)) * 16) / 16).astype(np.float32) for _ in range(3)]
        if k % 3 == 0:
            planes[1][rng.random((h, w)) < 0.05] = np.nan
        colours = [np.array(rng.choice(np.arange(17) / 16.0, 3), dtype=np.float32) for _ in range(1 + k % 4)]
        taus = [float(t) for t in rng.choice([0.03, 1 / 16, 0.1, 0.2], len(colours))]  # 1/16: exact ties
        expected = np.zeros((h, w), dtype=bool)
        for med, tc in zip(colours, taus):
            expected |= disk_module._chebyshev(planes, med) <= tc
        near = disk_module._near_corners(planes, colours, taus)
        assert np.array_equal(near, expected), k
        labels, count = ndimage.label(near)
        keep = np.zeros(count + 1, dtype=bool)
        keep[np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))] = True
        keep[0] = False
        assert np.array_equal(disk_module._border_connected(near), keep[labels]), k
        fg = ~keep[labels]
        cx, cy, r = w * rng.uniform(0.3, 0.7), h * rng.uniform(0.3, 0.7), max(h, w) * rng.uniform(0.1, 0.5)
        ys, xs = np.nonzero(fg)
        delta = max(2.0, 0.01 * r)
        d2 = (xs + 0.5 - cx) ** 2 + (ys + 0.5 - cy) ** 2
        assert disk_module._spill(fg, cx, cy, r) == float(np.count_nonzero(d2 > (r + 2 * delta) ** 2)) / (
            np.pi * r * r
        )
    x = np.concatenate([rng.uniform(-0.5, 1.5, 5000), [0.0, 0.0031308, 1.0, np.nan]]).astype(np.float32)
    x = np.clip(x, 0.0, 1.0)
    expected = np.where(
        x <= np.float32(0.0031308),
        x * np.float32(12.92),
        np.float32(1.055) * np.power(x, np.float32(1.0 / 2.4)) - np.float32(0.055),
    ).astype(np.float32)
    got = disk_module._encode(x)
    assert got.dtype == np.float32 and np.array_equal(got, expected, equal_nan=True)
