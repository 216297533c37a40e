"""Baking back to MatCaps: pixels against the renderer, the Blender EXR's channels and parts,
turntables, CLI."""

from __future__ import annotations

import json

import numpy as np
import OpenImageIO as oiio
import pytest

from clmatcap.cli.main import main
from clmatcap.conventions import Disk, disk_mask, paraboloid_directions
from clmatcap.edit.appearance import Appearance, Layer
from clmatcap.edit.render import render_sphere
from clmatcap.export.bake import BLENDER_CHANNELS, bake, bake_turntable, frame_path, gif_supported
from clmatcap.io.images import srgb_encode

SIZE = 64


def lobe_map(size: int, centre, width: float, floor: float) -> np.ndarray:
    """A map with a smooth lobe around ``centre`` over a constant floor, at every texel direction."""
    d = paraboloid_directions(size)
    c = np.asarray(centre, dtype=np.float64)
    c = c / np.linalg.norm(c)
    lobe = np.exp((d @ c - 1.0) / width)
    return (floor + lobe[..., None] * np.array([1.0, 0.9, 0.8])).astype(np.float32)


@pytest.fixture()
def sidecar(tmp_path):
    """A decomposition on disk with a broad low lobe (up-left) and a sharp high lobe (right)."""
    low = Layer("low", lobe_map(32, [-0.4, 0.6, 0.7], 0.5, 0.1), (0.6, 0.3, 0.2), 0.4, 0.7)
    high = Layer("high", lobe_map(32, [0.6, 0.2, 0.77], 0.02, 0.0), (0.5, 0.5, 0.5), 0.01, 0.99)
    Appearance(low=low, high=high).save(tmp_path / "dec", "gold")
    return tmp_path / "dec" / "gold.json"


def read_all(path):
    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    try:
        spec = inp.spec()
        subimages = 1
        while inp.seek_subimage(subimages, 0):
            subimages += 1
        inp.seek_subimage(0, 0)
        pixels = inp.read_image(0, 0, 0, spec.nchannels, "float")
        return np.asarray(pixels, np.float32), list(spec.channelnames), subimages, spec
    finally:
        inp.close()


def test_png_bake_reproduces_the_render(ctx, sidecar, tmp_path):
    app = Appearance.load(sidecar)
    out = bake(ctx, app, tmp_path / "gold.png", size=SIZE)
    pixels, names, parts, _ = read_all(out)
    assert names == ["R", "G", "B", "A"] and parts == 1 and pixels.shape == (SIZE, SIZE, 4)
    ref = render_sphere(ctx, app, SIZE)
    mask = disk_mask(Disk.inscribed(SIZE, SIZE))
    assert np.array_equal(pixels[..., 3] > 0.5, mask)
    assert np.all(pixels[~mask, 3] == 0)
    expected = srgb_encode(np.clip(ref[..., :3], 0, 1))
    assert np.abs(pixels[mask, :3] - expected[mask]).max() <= 0.5 / 255 + 1e-6
    # the high lobe sits right of centre, the low lobe up-left: the orientation survives the file
    lum = pixels[..., :3].sum(-1)
    row, col = np.unravel_index(np.argmax(lum), lum.shape)
    assert col > SIZE / 2


def test_jpeg_and_tiff_are_black_outside_the_disk(ctx, sidecar, tmp_path):
    app = Appearance.load(sidecar)
    mask = disk_mask(Disk.inscribed(SIZE, SIZE))
    for name in ("gold.jpg", "gold.tif"):
        pixels, names, parts, _ = read_all(bake(ctx, app, tmp_path / name, size=SIZE))
        assert names == ["R", "G", "B"] and parts == 1
        if name.endswith(".tif"):
            assert np.all(pixels[~mask] == 0)
        else:  # JPEG rings a little at the rim; the corners are black
            assert pixels[:6, :6].max() < 3 / 255 and np.median(pixels[~mask]) == 0
        assert pixels[mask].max() > 0.5


def test_blender_exr_channels_parts_and_pixels(ctx, sidecar, tmp_path):
    app = Appearance.load(sidecar)
    out = bake(ctx, app, tmp_path / "gold.exr", size=SIZE)
    pixels, names, parts, spec = read_all(out)
    theirs = oiio.ImageInput.open(str(out))
    try:
        assert theirs.spec().format == oiio.TypeDesc("half")
    finally:
        theirs.close()
    assert tuple(names) == BLENDER_CHANNELS and parts == 1
    assert spec.getattribute("BlenderMultiChannel")
    mask = disk_mask(Disk.inscribed(SIZE, SIZE))
    diffuse, specular = pixels[..., 0:3], pixels[..., 4:7]
    assert np.array_equal(pixels[..., 3] > 0, mask) and np.array_equal(pixels[..., 7] > 0, mask)
    full = render_sphere(ctx, app, SIZE)[..., :3]
    low_alone = render_sphere(ctx, app, SIZE, edits=[{"op": "intensity", "scale": 0.0, "component": "high"}])
    # half floats: relative error 2^-11
    tol = 1e-3 * max(1.0, float(full.max()))
    assert np.abs(diffuse[mask] - low_alone[mask, :3]).max() < tol
    assert np.abs(diffuse[mask] + specular[mask] - full[mask]).max() < 2 * tol
    assert specular[mask].max() > 0.1 and diffuse[mask].max() > 0.1
    # outside the disk: the rim's colour carried outwards, not black
    assert diffuse[~mask].min() > 0.0


def test_rotated_bake_matches_the_rotated_render(ctx, sidecar, tmp_path):
    app = Appearance.load(sidecar)
    rot = [{"op": "rotate", "axis": "y", "degrees": 60.0}]
    pixels, *_ = read_all(bake(ctx, app, tmp_path / "r.exr", size=SIZE, edits=rot))
    mask = disk_mask(Disk.inscribed(SIZE, SIZE))
    ref = render_sphere(ctx, app, SIZE, edits=rot)[..., :3]
    plain = render_sphere(ctx, app, SIZE)[..., :3]
    total = pixels[..., 0:3] + pixels[..., 4:7]
    assert np.abs(total[mask] - ref[mask]).max() < 2e-3 * max(1.0, float(ref.max()))
    assert np.abs(total[mask] - plain[mask]).max() > 0.1  # the rotation did something


def test_turntable_frames_and_gif(ctx, sidecar, tmp_path):
    app = Appearance.load(sidecar)
    files = bake_turntable(ctx, app, tmp_path / "turn.png", 4, size=32)
    frames = [frame_path(tmp_path / "turn.png", k) for k in range(4)]
    assert files[:4] == frames and all(f.is_file() for f in frames)
    # frame 1 is the lighting turned by 90° about y
    got, *_ = read_all(frames[1])
    ref = render_sphere(ctx, app, 32, edits=[{"op": "rotate", "axis": "y", "degrees": 90.0}])
    mask = disk_mask(Disk.inscribed(32, 32))
    assert np.abs(got[mask, :3] - srgb_encode(np.clip(ref[mask, :3], 0, 1))).max() <= 0.5 / 255 + 1e-6
    first, *_ = read_all(frames[0])
    assert np.abs(first - got).max() > 0.1
    if gif_supported():
        gif = tmp_path / "turn.gif"
        assert files[4] == gif
        _, _, parts, _ = read_all(gif)
        assert parts == 4
    else:
        assert len(files) == 4


def test_bake_cli(ctx, sidecar, tmp_path):
    from click.testing import CliRunner

    edits = tmp_path / "edits.json"
    edits.write_text(json.dumps([{"op": "color", "hue": 120, "component": "low"}]))
    runner = CliRunner()
    out = tmp_path / "cli.exr"
    result = runner.invoke(
        main, ["bake", str(sidecar), "-o", str(out), "--size", "48", "--rotate", "y=60", "--edit", str(edits)]
    )
    assert result.exit_code == 0, result.output
    pixels, names, *_ = read_all(out)
    app = Appearance.load(sidecar)
    ref = render_sphere(
        ctx,
        app,
        48,
        edits=[{"op": "color", "hue": 120, "component": "low"}, {"op": "rotate", "axis": "y", "degrees": 60}],
    )
    mask = disk_mask(Disk.inscribed(48, 48))
    assert np.abs(pixels[mask, 0:3] + pixels[mask, 4:7] - ref[mask, :3]).max() < 2e-3
    result = runner.invoke(
        main, ["bake", str(sidecar), "-o", str(tmp_path / "t.png"), "--size", "32", "--turntable", "3"]
    )
    assert result.exit_code == 0, result.output
    assert all(frame_path(tmp_path / "t.png", k).is_file() for k in range(3))
    result = runner.invoke(main, ["bake", str(sidecar), "-o", str(tmp_path / "x.bmp")])
    assert result.exit_code == 2 and "x.bmp" in result.output
