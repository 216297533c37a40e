"""Lat-long environment maps: known directions on known pixels, the tools' formulas, values, header, CLI."""

from __future__ import annotations

import numpy as np
import pytest

from clmatcap.cli.main import main
from clmatcap.conventions import paraboloid_directions
from clmatcap.edit.appearance import Appearance, Layer, rotation_matrix
from clmatcap.export.envmap import CONVENTION, direction_to_latlong, envmap, latlong, latlong_directions
from clmatcap.io.images import read_exr

W = 128


def spot_map(size: int, centre, width: float = 0.004) -> np.ndarray:
    """A map that is dark but for a bright, narrow spot at direction ``centre``."""
    c = np.asarray(centre, dtype=np.float64)
    c /= np.linalg.norm(c)
    lobe = np.exp((paraboloid_directions(size) @ c - 1.0) / width)
    return np.repeat(lobe[..., None], 3, axis=-1).astype(np.float32)


def spot_appearance(low_at, high_at, size: int = 48) -> Appearance:
    return Appearance(
        low=Layer("low", spot_map(size, low_at), (0.5, 0.25, 0.125), 0.3, 0.8),
        high=Layer("high", spot_map(size, high_at), (2.0, 2.0, 2.0), 0.01, 0.99),
    )


def brightest(image: np.ndarray) -> tuple[int, int]:
    lum = image.sum(axis=-1)
    j, i = np.unravel_index(np.argmax(lum), lum.shape)
    return int(i), int(j)


@pytest.mark.parametrize(
    "direction, pixel",
    [
        ((0, 0, 1), (3 * W // 4, W // 4)),  # +z, the MatCap's centre: u = 3/4 on the equator
        ((1, 0, 0), (W // 2, W // 4)),  # +x: the centre of the image
        ((0, 0, -1), (W // 4, W // 4)),  # -z: u = 1/4
        ((-1, 0, 0), (0, W // 4)),  # -x: the left (and right) edge
    ],
)
def test_known_directions_land_on_their_pixels(direction, pixel):
    app = spot_appearance(direction, direction)
    image = latlong(app, component="high", width=W)
    assert image.shape == (W // 2, W, 3)
    i, j = brightest(image)
    # the spot lies on a pixel corner between the two nearest pixel centres
    assert abs(i - pixel[0]) <= 1 or abs(i - pixel[0]) >= W - 1
    assert abs(j - pixel[1]) <= 1


def test_up_is_the_top_row():
    image = latlong(spot_appearance((0, 1, 0), (0, -1, 0)), component="low", width=W)
    assert np.argmax(image.sum(-1).max(axis=1)) == 0
    image = latlong(spot_appearance((0, 1, 0), (0, -1, 0)), component="high", width=W)
    assert np.argmax(image.sum(-1).max(axis=1)) == W // 2 - 1


def test_directions_and_pixels_round_trip():
    d = latlong_directions(W)
    assert np.allclose(np.linalg.norm(d, axis=-1), 1.0)
    x, y = direction_to_latlong(d, W)
    assert np.allclose(x, np.arange(W)[None, :] + 0.5) and np.allclose(y, np.arange(W // 2)[:, None] + 0.5)


def test_threejs_and_blender_formulas_give_the_same_pixels():
    """three.js equirectUv on world = view, Blender's Cycles formula on world (X, Y, Z) = (x, -z, y)."""
    rng = np.random.default_rng(3)
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    x, y = direction_to_latlong(d, W)
    u, v_top = x / W, y / (W // 2)
    # three.js (src/shaders/ShaderChunk/common.glsl.js): v = 1 is the top row (flipY)
    u3 = np.arctan2(d[:, 2], d[:, 0]) / (2 * np.pi) + 0.5
    v3 = np.arcsin(d[:, 1]) / np.pi + 0.5
    # Cycles kernel/camera/projection.h, range (-2pi, pi, -pi, pi): v = 1 is the top row
    bx, by, bz = d[:, 0], -d[:, 2], d[:, 1]
    ub = (np.arctan2(by, bx) - np.pi) / (-2 * np.pi)
    vb = (np.arccos(bz) - np.pi) / (-np.pi)
    for uu, vv in ((u3, v3), (ub, vb)):
        assert np.allclose(np.mod(uu - u + 0.5, 1.0), 0.5, atol=1e-9)
        assert np.allclose(1.0 - vv, v_top, atol=1e-9)


def test_values_carry_alpha0_and_both_is_the_sum():
    low = Layer("low", np.full((16, 32, 3), 0.5, np.float32), (0.4, 0.2, 0.1), 0.3, 0.8)
    high = Layer("high", np.full((16, 32, 3), 2.0, np.float32), (0.25, 0.25, 0.25), 0.01, 0.99)
    app = Appearance(low=low, high=high)
    assert np.allclose(latlong(app, component="low", width=32), [0.2, 0.1, 0.05], atol=1e-6)
    assert np.allclose(latlong(app, component="high", width=32), 0.5, atol=1e-6)
    assert np.allclose(latlong(app, component="both", width=32), [0.7, 0.6, 0.55], atol=1e-6)
    with pytest.raises(ValueError, match="even"):
        latlong(app, width=33)


def test_rotation_moves_the_spot(ctx, tmp_path):
    app = spot_appearance((0, 0, 1), (0, 0, 1))
    # a light seen at d is seen at Q d: +z turned by 90 degrees about y goes to +x
    out = envmap(
        ctx,
        app,
        tmp_path / "r.exr",
        component="high",
        width=W,
        edits=[{"op": "rotate", "axis": "y", "degrees": 90}],
    )
    image, header = read_exr(out)
    assert np.allclose(rotation_matrix("y", 90) @ [0, 0, 1], [1, 0, 0], atol=1e-12)
    i, j = brightest(image)
    assert abs(i - W // 2) <= 1 and abs(j - W // 4) <= 1
    assert header["textureformat"] == "LatLong Environment"
    assert header["clmatcap:envmap"] == "latlong"
    assert header["clmatcap:envmap_convention"] == CONVENTION
    assert header["channels"] == ["R", "G", "B"] and header["clmatcap:component"] == "high"


def test_envmap_cli(tmp_path):
    from click.testing import CliRunner

    app = spot_appearance((0, 0, 1), (0, 1, 0), size=32)
    app.save(tmp_path, "spot")
    out = tmp_path / "env.exr"
    result = CliRunner().invoke(
        main, ["envmap", str(tmp_path / "spot.json"), "-o", str(out), "--width", "64", "--component", "both"]
    )
    assert result.exit_code == 0, result.output
    image, _ = read_exr(out)
    assert image.shape == (32, 64, 3)
    ref = latlong(Appearance.load(tmp_path / "spot.json"), component="both", width=64)
    assert np.abs(image - ref).max() < 2e-3 * max(1.0, float(ref.max()))
    result = CliRunner().invoke(main, ["envmap", str(tmp_path / "spot.json"), "-o", str(tmp_path / "e.png")])
    assert result.exit_code == 2
