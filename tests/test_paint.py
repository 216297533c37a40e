"""Painting, bitmap lights and screen picking in paraboloid maps: checked on the pixels."""

from __future__ import annotations

import numpy as np
import pytest

from clmatcap import conventions
from clmatcap.conventions import paraboloid_lookup as sample
from clmatcap.edit.blur import texel_solid_angles
from clmatcap.edit.paint import (
    paint_gaussian,
    place_bitmap,
    project_bitmap,
    screen_to_direction,
    tangent_frame,
)

S = 64


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _angular_variance(pmap, d, channel=0):
    dirs = conventions.paraboloid_directions(pmap.shape[0])
    g = np.arccos(np.clip(dirs @ _unit(d), -1, 1))
    w = texel_solid_angles(pmap.shape[0]) * pmap[..., channel]
    return float((w * g**2).sum() / w.sum() / 2.0)


def test_peak_lands_on_the_texel_of_the_direction():
    d = _unit([0.31, -0.42, 0.7])
    out = paint_gaussian(
        np.zeros((S, 2 * S, 3), np.float32), direction=d, color=[1, 0.5, 0.2], variance=0.004, nu=0.002
    )
    px, py = conventions.direction_to_paraboloid(d, S)
    j, i = np.unravel_index(np.argmax(out[..., 0]), out.shape[:2])
    assert (i, j) == (int(np.floor(px)), int(np.floor(py)))


def test_colour_amplitude_and_variance():
    d = conventions.texel_directions(np.array(20), np.array(37), S)  # exactly a texel centre
    color = np.array([0.8, 0.4, 0.1])
    out = paint_gaussian(
        np.zeros((S, 2 * S, 3), np.float32), direction=d, color=color, variance=0.01, nu=0.02
    )
    assert np.allclose(out[37, 20], color, atol=1e-6)
    assert np.allclose(out[..., 1] / color[1], out[..., 0] / color[0], atol=1e-6)
    assert _angular_variance(out, d) == pytest.approx(0.03, rel=0.03)
    kept = paint_gaussian(
        np.zeros((S, 2 * S, 3), np.float32),
        direction=d,
        color=color,
        variance=0.01,
        nu=0.02,
        conserve_energy=True,
    )
    assert np.allclose(kept[37, 20], color / 3.0, atol=1e-6)


def test_strokes_add():
    base = np.random.default_rng(3).random((S, 2 * S, 3)).astype(np.float32)
    a = dict(direction=[0, 0, 1], color=[1, 0, 0], variance=0.02, nu=0.01)
    b = dict(direction=[0.5, 0.5, -0.7], color=[0, 0.3, 1], variance=0.005, nu=0.01)
    zero = np.zeros_like(base)
    both = paint_gaussian(paint_gaussian(base, **a), **b)
    assert np.allclose(both, base + paint_gaussian(zero, **a) + paint_gaussian(zero, **b), atol=1e-6)


def test_footprint_is_seamless_on_the_equator():
    out = paint_gaussian(
        np.zeros((S, 2 * S, 3), np.float32), direction=[0, 1, 0], color=[1, 1, 1], variance=0.01, nu=0.01
    )
    phi = np.linspace(np.pi / 2 - 0.5, np.pi / 2 + 0.5, 41)
    ring = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], -1)
    front, back = sample(out, ring + [0, 0, 1e-9]), sample(out, ring - [0, 0, 1e-9])
    assert front.max() > 0.9
    assert np.abs(front - back).max() < 0.01
    # Both halves hold their share: the front half's rim and the back half's rim agree with the formula.
    g = np.arccos(np.clip(ring @ [0, 1, 0], -1, 1))
    assert np.abs(front[:, 0] - np.exp(-(g**2) / 0.04)).max() < 0.02


def test_place_bitmap_replaces_and_orients():
    d = _unit([0.2, 0.1, 0.9])
    image = np.zeros((8, 16, 3))
    image[:, :8] = [1.0, 0.0, 0.0]  # left half red
    image[:, 8:] = [0.0, 1.0, 0.0]  # right half green
    base = np.full((S, 2 * S, 3), 5.0, np.float32)
    out = place_bitmap(base, image, direction=d, angular_size=0.8, nu=0.0)
    right, up, _ = tangent_frame(d)

    def look(a, b):
        return sample(out, _unit(d + a * right + b * up))

    assert np.allclose(look(0.2, 0.0), [0, 1, 0], atol=0.05)  # right of centre: green
    assert np.allclose(look(-0.2, 0.0), [1, 0, 0], atol=0.05)  # left: red
    assert np.allclose(look(0.0, 0.5), [5, 5, 5], atol=1e-4)  # above the image: untouched
    assert np.allclose(sample(out, -d), [5, 5, 5], atol=1e-6)  # far side untouched


def test_place_bitmap_blurs_by_nu(ctx):
    d = _unit([0.0, 0.3, 1.0])
    image = np.ones((5, 5, 3))
    sharp = place_bitmap(np.zeros((S, 2 * S, 3), np.float32), image, direction=d, angular_size=0.1, nu=0.0)
    blurred = place_bitmap(
        np.zeros((S, 2 * S, 3), np.float32), image, direction=d, angular_size=0.1, nu=0.02, ctx=ctx
    )
    v_sharp = _angular_variance(sharp, d)
    assert _angular_variance(blurred, d) == pytest.approx(v_sharp + 0.02, rel=0.03)
    # Energy of the light is kept by the blur.
    omega = texel_solid_angles(S)[..., None]
    assert (blurred * omega).sum() == pytest.approx((sharp * omega).sum(), rel=1e-3)


def test_bitmap_alpha_is_coverage():
    image = np.zeros((4, 4, 4))
    image[..., 0] = 1.0
    image[..., 3] = 0.25
    layer = project_bitmap(image, direction=[0, 0, 1], angular_size=0.5, size=S)
    c = layer[S // 2, S // 2 - 1]
    assert np.allclose(c, [0.25, 0, 0, 0.25], atol=1e-6)


@pytest.mark.parametrize("mu", [0.0, 0.6, 1.0])
def test_screen_to_direction_round_trip(mu):
    n_px = 128
    disk = conventions.Disk.inscribed(n_px, n_px)
    rng = np.random.default_rng(4)
    normals, mask = conventions.disk_normals(disk)
    picks = normals[mask][rng.integers(0, mask.sum(), 50)]
    x, y = conventions.normal_to_pixel(picks, disk)
    angle = 0.7
    q = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    omega = screen_to_direction(x, y, size=n_px, mu=mu, rotation=q)
    assert np.allclose(omega @ q.T, conventions.warp(picks, mu), atol=1e-9)
    # An integer pixel index i is the pixel's centre at i + .5.
    i, j = 40, 90
    assert np.allclose(
        screen_to_direction(i + 0.5, j + 0.5, size=n_px, mu=mu),
        conventions.warp(normals[j, i], mu),
        atol=1e-12,
    )


def test_screen_to_direction_outside_the_disk():
    with pytest.raises(ValueError, match="outside"):
        screen_to_direction(0.5, 0.5, size=64, mu=0.5)


def test_paint_bad_input():
    with pytest.raises(ValueError, match="direction"):
        paint_gaussian(np.zeros((8, 16, 3)), direction=[0, 0, 0], color=[1, 1, 1], variance=0.1, nu=0.0)
    with pytest.raises(ValueError, match="variance"):
        paint_gaussian(np.zeros((8, 16, 3)), direction=[0, 0, 1], color=[1, 1, 1], variance=0.0, nu=0.0)
