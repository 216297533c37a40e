"""Edits (paper §5): what each one does to the rendered pixels."""

from __future__ import annotations

import colorsys
import json
import math

import jsonschema
import numpy as np
import pytest

from clmatcap.conventions import Disk, mu_of_nu, normal_to_pixel, paraboloid_directions, unwarp
from clmatcap.edit.appearance import Appearance, Layer, rotation_matrix
from clmatcap.edit.edits import apply_edits, load_edits, map_lobe, parse_rotate
from clmatcap.edit.render import hermite, render_sphere, sphere_normals
from clmatcap.format.sidecar import schema
from clmatcap.io.images import write_image

N = 128
LIGHT = np.array([-0.7, 0.2, 0.68]) / np.linalg.norm([-0.7, 0.2, 0.68])


def lobe_map(size: int, direction, variance: float) -> np.ndarray:
    d = paraboloid_directions(size)
    ang = np.arccos(np.clip(d @ np.asarray(direction), -1, 1))
    return np.repeat(np.exp(-(ang**2) / (2 * variance))[..., None], 3, axis=2).astype(np.float32)


def scene(*, high_mu: float = 0.8, high_nu: float = 0.02, low_color=(0.6, 0.2, 0.1)) -> Appearance:
    """Grey uniform low layer; a sharp light at LIGHT in the high layer (map lobe (1 + µ)²ν)."""
    s = 64
    low = Layer("low", np.ones((s, 2 * s, 3), np.float32), low_color, 0.9, mu_of_nu(0.9))
    high = Layer("high", lobe_map(s, LIGHT, (1 + high_mu) ** 2 * high_nu), (0.5, 0.5, 0.5), high_nu, high_mu)
    return Appearance(low=low, high=high)


def only(app: Appearance, name: str) -> Appearance:
    other = app.copy()
    other.layer("high" if name == "low" else "low").intensity = 0.0
    return other


def pixel_of(direction, mu: float) -> np.ndarray:
    n, seen = unwarp(np.asarray(direction, dtype=np.float64), mu)
    assert seen
    x, y = normal_to_pixel(n, Disk.inscribed(N, N))
    return np.array([float(x), float(y)])


def peak(image: np.ndarray) -> np.ndarray:
    lum = image[..., :3].sum(-1)
    j, i = np.unravel_index(np.argmax(lum), lum.shape)
    return np.array([i + 0.5, j + 0.5])


def test_rotate_moves_the_highlight_to_the_rotated_light(ctx):
    app = scene()
    before = render_sphere(ctx, only(app, "high"), N)
    assert np.linalg.norm(peak(before) - pixel_of(LIGHT, 0.8)) < 1.5
    after = render_sphere(ctx, only(app, "high"), N, edits=[{"op": "rotate", "axis": "y", "degrees": 90}])
    # right-handed about +y: x -> -z, z -> x
    rotated = np.array([LIGHT[2], LIGHT[1], -LIGHT[0]])
    assert np.allclose(rotation_matrix("y", 90) @ LIGHT, rotated)
    assert np.linalg.norm(peak(after) - pixel_of(rotated, 0.8)) < 1.5
    assert np.linalg.norm(peak(after) - peak(before)) > 20


def test_rotations_compose_in_order_and_per_component(ctx):
    app = scene()
    edits = [
        {"op": "rotate", "axis": "x", "degrees": 30},
        {"op": "rotate", "axis": [0, 0, 2], "degrees": 50, "component": "high"},
    ]
    out = apply_edits(ctx, app, edits)
    assert np.allclose(out.high.rotation, rotation_matrix("z", 50) @ rotation_matrix("x", 30))
    assert np.allclose(out.low.rotation, rotation_matrix("x", 30))
    assert np.array_equal(app.high.rotation, np.eye(3))  # the input is not mutated
    # rotating only the high layer leaves the low layer's pixels alone
    rot_high = [{"op": "rotate", "axis": "y", "degrees": 40, "component": "high"}]
    a = render_sphere(ctx, only(app, "low"), N)
    b = render_sphere(ctx, only(app, "low"), N, edits=rot_high)
    assert np.array_equal(a, b)
    c = render_sphere(ctx, only(app, "high"), N, edits=rot_high)
    assert np.abs(c - render_sphere(ctx, only(app, "high"), N)).max() > 0.1


def _hsv(rgb):
    return np.array(colorsys.rgb_to_hsv(*rgb))


def test_color_edits_alpha0_in_hsv(ctx):
    app = scene()
    edits = [{"op": "color", "component": "low", "hue": 40, "saturation": 0.5, "value": 1.5}]
    a = render_sphere(ctx, only(app, "low"), N)
    b = render_sphere(ctx, only(app, "low"), N, edits=edits)
    h0, s0, v0 = _hsv(a[N // 2, N // 2, :3])
    h1, s1, v1 = _hsv(b[N // 2, N // 2, :3])
    assert math.isclose((h1 - h0) % 1.0 * 360, 40.0, abs_tol=0.05)
    assert math.isclose(s1, 0.5 * s0, rel_tol=1e-4)
    assert math.isclose(v1, 1.5 * v0, rel_tol=1e-4)
    # the high layer's colour is untouched
    assert np.array_equal(apply_edits(ctx, app, edits).high.base_color, app.high.base_color)


def test_intensity_scales_one_component(ctx):
    app = scene()
    a = render_sphere(ctx, app, N)
    b = render_sphere(ctx, app, N, edits=[{"op": "intensity", "component": "high", "scale": 2.5}])
    high = render_sphere(ctx, only(app, "high"), N)
    assert np.abs((b - a)[..., :3] - 1.5 * high[..., :3]).max() < 1e-5


def test_silhouette_raises_the_rim_and_leaves_the_centre(ctx):
    app = scene()
    edit = {"op": "silhouette", "component": "low", "theta0": 45, "m1": 0.3, "alpha1": 0.4}
    a = render_sphere(ctx, only(app, "low"), N)
    b = render_sphere(ctx, only(app, "low"), N, edits=[edit])
    n, mask = sphere_normals(N)
    theta = np.arccos(np.clip(n[..., 2], -1, 1))
    centre = mask & (theta < math.radians(44))
    assert np.array_equal(a[centre], b[centre])
    rim = mask & (theta > math.radians(46))
    diff = (b - a)[..., :3]
    # the same energy is added to every channel: H(θ) times the (unit) map
    expected = hermite(theta, math.radians(45), 0.3, 0.4)
    assert np.abs(diff[mask] - expected[mask][:, None]).max() < 1e-4
    assert diff[rim].min() > 0
    outer = theta[mask].max()
    assert 0.35 < float(hermite(outer, math.radians(45), 0.3, 0.4)) <= 0.4 + 1e-9


def test_mix_takes_the_low_layer_of_one_and_the_high_of_another(ctx, tmp_path):
    a = scene()
    b = scene(high_mu=0.9, low_color=(0.1, 0.5, 0.2))
    b.high.pmap = lobe_map(64, [0.5, 0.5, 0.7], 0.05)
    a.save(tmp_path, "a")
    b.save(tmp_path, "b")
    edits = tmp_path / "mix.json"
    edits.write_text(json.dumps([{"op": "mix", "component": "high", "source": "b.json"}]))
    loaded_a = Appearance.load(tmp_path / "a.json")
    mixed = apply_edits(ctx, loaded_a, load_edits(edits), base_dir=tmp_path)
    out = render_sphere(ctx, mixed, N)
    loaded_b = Appearance.load(tmp_path / "b.json")
    expected = (
        render_sphere(ctx, only(loaded_a, "low"), N)[..., :3]
        + render_sphere(ctx, only(loaded_b, "high"), N)[..., :3]
    )
    assert np.abs(out[..., :3] - expected).max() < 1e-5
    assert mixed.high.mu == pytest.approx(0.9)
    assert mixed.low.base_color == pytest.approx((0.6, 0.2, 0.1), abs=1e-6)


def test_texture_multiplies_screen_space(ctx, tmp_path):
    app = scene()
    occlusion = np.ones((32, 32))
    occlusion[:, :16] = 0.5
    write_image(tmp_path / "ao.png", occlusion, colorspace="linear")
    a = render_sphere(ctx, app, N)
    b = render_sphere(
        ctx, app, N, edits=[{"op": "texture", "component": "both", "image": str(tmp_path / "ao.png")}]
    )
    _, mask = sphere_normals(N)
    left = mask.copy()
    left[:, N // 2 - 4 :] = False
    right = mask.copy()
    right[:, : N // 2 + 4] = False
    q = np.rint(0.5 * 255) / 255  # 8-bit value as stored
    assert np.abs(b[left, :3] - q * a[left, :3]).max() < 1e-5
    assert np.abs(b[right, :3] - a[right, :3]).max() < 1e-5


def test_roughness_blurs_the_map_on_the_sphere_and_lowers_mu(ctx):
    app = scene(high_mu=mu_of_nu(0.02), high_nu=0.02)
    out = apply_edits(ctx, app, [{"op": "roughness", "component": "high", "variance": 0.05}])
    assert out.high.nu == pytest.approx(0.07)
    assert out.high.mu == pytest.approx(mu_of_nu(0.07))
    # the map's lobe is now the one of the rougher filter, (1 + µ')² ν', with its energy kept
    # (2D Gaussians: the peak falls by the ratio of the variances)
    expected = lobe_map(64, LIGHT, map_lobe(out.high)) * (map_lobe(app.high) / map_lobe(out.high))
    assert np.abs(out.high.pmap - expected).max() < 0.03
    before = render_sphere(ctx, only(app, "high"), N)
    after = render_sphere(ctx, only(out, "high"), N)
    assert after[..., :3].max() < 0.8 * before[..., :3].max()
    # shinier: µ raised, nothing sharpened
    shiny = apply_edits(ctx, out, [{"op": "roughness", "component": "high", "variance": -0.06}])
    assert shiny.high.mu == pytest.approx(mu_of_nu(0.01)) and shiny.high.mu > out.high.mu
    assert np.array_equal(shiny.high.pmap, out.high.pmap)


def test_paint_puts_a_stroke_under_the_pixel(ctx):
    app = scene()
    app.high.pmap[:] = 0
    edit = {
        "op": "paint",
        "component": "high",
        "at": [90, 40],
        "size": N,
        "color": [1, 1, 1],
        "variance": 0.002,
    }
    out = render_sphere(ctx, only(app, "high"), N, edits=[edit])
    assert np.linalg.norm(peak(out) - np.array([90.5, 40.5])) < 1.5
    assert out[40, 90, :3].min() > 0.2
    with pytest.raises(ValueError, match="edit 1 .*'at'"):
        apply_edits(ctx, app, [{**edit, "at": [1, 1]}])


def test_light_is_placed_at_its_direction(ctx, tmp_path):
    app = scene()
    app.high.pmap[:] = 0
    rgba = np.ones((8, 8, 4))
    write_image(tmp_path / "light.png", rgba)
    d = [0.4, -0.3, 0.8]
    out = render_sphere(
        ctx,
        only(app, "high"),
        N,
        edits=[
            {
                "op": "light",
                "component": "high",
                "image": str(tmp_path / "light.png"),
                "direction": d,
                "angular_size": 0.3,
            }
        ],
    )
    assert np.linalg.norm(peak(out) - pixel_of(np.array(d) / np.linalg.norm(d), app.high.mu)) < 3
    assert out[..., :3].max() > 0.05  # a 0.3 rad light blurred by a lobe of σ = 0.25 rad, times α0 = 0.5


def test_saved_edits_render_the_same(ctx, tmp_path):
    app = scene(high_nu=0.08)
    edits = [
        {"op": "rotate", "axis": "y", "degrees": 35},
        {"op": "intensity", "component": "low", "scale": 0.5},
        {"op": "silhouette", "component": "high", "theta0": 60, "m1": 0, "alpha1": 0.3},
    ]
    edited = apply_edits(ctx, app, edits)
    data = edited.save(tmp_path, "ed")
    jsonschema.validate(data, schema())
    back = Appearance.load(tmp_path / "ed.json")
    assert np.array_equal(back.low.rotation, np.eye(3)) and back.high.silhouette is not None
    a = render_sphere(ctx, edited, N)
    b = render_sphere(ctx, back, N)
    assert np.abs(a - b).max() < 0.01  # half floats and one bilinear resampling


@pytest.mark.parametrize(
    "edit, message",
    [
        ({"op": "spin"}, "edit 2: 'op' must be one of"),
        ({"op": "rotate", "axis": "y"}, "edit 2 \\(rotate\\): field 'degrees': required"),
        ({"op": "color", "component": "middle"}, "field 'component'"),
        ({"op": "mix", "source": "x.json"}, "field 'component': mix replaces one layer"),
        ({"op": "mix", "component": "low", "source": "missing.json"}, "field 'source'.*not found"),
        ({"op": "intensity", "scale": -1}, "field 'scale'"),
        ({"op": "silhouette", "theta0": 95, "alpha1": 1}, "field 'theta0'"),
        ({"op": "paint", "color": [1, 1, 1]}, "field 'direction'"),
        ("rotate", "must be an object"),
    ],
)
def test_bad_edits_name_index_and_field(ctx, edit, message):
    with pytest.raises(ValueError, match=message):
        apply_edits(ctx, scene(), [{"op": "intensity", "scale": 1.0}, edit])


def test_parse_rotate():
    assert parse_rotate("y=30") == {"op": "rotate", "axis": "y", "degrees": 30.0, "component": "both"}
    assert parse_rotate("1,0,1=-45")["axis"] == [1.0, 0.0, 1.0]
    for bad in ("y", "y=abc", "1,2=3"):
        with pytest.raises(ValueError, match="rotation"):
            parse_rotate(bad)
