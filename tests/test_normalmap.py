"""Reading screen-space normal maps: encodings, masks, round trips through PNG and EXR."""

from __future__ import annotations

import numpy as np
import OpenImageIO as oiio
import pytest

from clmatcap.conventions import Disk, disk_normals
from clmatcap.errors import InputError
from clmatcap.io.images import write_exr
from clmatcap.io.mesh import rasterize_normals, uv_sphere
from clmatcap.io.normalmap import encode_normal_map, read_normal_map

SIZE = 48


def write_int(path, values, pixel_type, *, colorspace="srgb_rec709_scene"):
    """Quantise [0, 1] values to an integer image, tagged sRGB (which the reader must ignore)."""
    scale = {"uint8": 255, "uint16": 65535}[pixel_type]
    q = np.rint(np.clip(values, 0, 1) * scale).astype(np.uint8 if scale == 255 else np.uint16)
    h, w, c = q.shape
    spec = oiio.ImageSpec(w, h, c, pixel_type)
    if c == 4:
        spec.alpha_channel = 3
        spec.attribute("oiio:UnassociatedAlpha", 1)
    spec.attribute("oiio:ColorSpace", colorspace)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec)
    assert out.write_image(q)
    out.close()


@pytest.fixture(scope="module")
def sphere():
    n, mask = disk_normals(Disk.inscribed(SIZE, SIZE))
    return np.array(n), np.array(mask)


def test_png16_round_trip(tmp_path, sphere):
    n, mask = sphere
    write_int(tmp_path / "n.png", encode_normal_map(n), "uint16")  # background encodes n = (-1, -1, -1)
    got, got_mask = read_normal_map(tmp_path / "n.png")
    assert got.dtype == np.float32 and got.shape == (SIZE, SIZE, 3)
    # The rim pixels with n_z = 0 exactly (none at this size) aside, the mask is the disk.
    assert (got_mask == (mask & (n[..., 2] > 0))).all()
    assert np.abs(got - n)[got_mask].max() < 1e-4  # 16-bit steps, then renormalised
    assert (got[~got_mask] == 0).all()


def test_png8_is_decoded_without_the_srgb_curve(tmp_path):
    n = np.zeros((4, 4, 3))
    n[...] = [0.6, 0.0, 0.8]
    write_int(tmp_path / "n8.png", encode_normal_map(n), "uint8")
    got, mask = read_normal_map(tmp_path / "n8.png")
    assert mask.all()
    # With an sRGB decode, 0.8 → 0.6 encodes would come back as about (0.21, -0.57, 0.59)/|·|.
    assert np.abs(got - [0.6, 0.0, 0.8]).max() < 0.01


def test_exr_round_trip_direct_values(tmp_path, sphere):
    n, mask = sphere
    write_exr(tmp_path / "n.exr", n.astype(np.float32), pixel_type="float")  # background 0: |n| = 0
    got, got_mask = read_normal_map(tmp_path / "n.exr")
    assert (got_mask == (mask & (n[..., 2] > 0))).all()
    assert np.abs(got - n)[got_mask].max() < 1e-6


def test_alpha_gives_the_mask(tmp_path):
    v, f = uv_sphere(rings=16, segments=32)
    n, mask = rasterize_normals(v, f, size=32, margin=0.1)
    write_int(tmp_path / "a.png", encode_normal_map(n, mask), "uint16")
    got, got_mask = read_normal_map(tmp_path / "a.png")
    assert (got_mask == mask).all()
    assert np.abs(got - n)[mask].max() < 1e-4
    # EXR with an alpha channel.
    rgba = np.concatenate([n, mask[..., None].astype(np.float32)], axis=2)
    write_exr(tmp_path / "a.exr", rgba, channels=("R", "G", "B", "A"), pixel_type="float")
    got, got_mask = read_normal_map(tmp_path / "a.exr")
    assert (got_mask == mask).all() and np.abs(got - n)[mask].max() < 1e-6


def test_constant_alpha_is_ignored_and_flat_background_kept(tmp_path):
    n = np.zeros((8, 8, 3))
    n[...] = [0, 0, 1]  # a flat surface: every pixel is a valid normal
    n[:2] = 0.0  # encoded 0.5 grey: n = 0, not a normal
    enc = np.concatenate([encode_normal_map(n), np.ones((8, 8, 1))], axis=2)
    write_int(tmp_path / "c.png", enc, "uint8")
    got, mask = read_normal_map(tmp_path / "c.png")
    assert not mask[:2].any() and mask[2:].all()


def test_encoding_override_and_flip_y(tmp_path, sphere):
    n, mask = sphere
    write_exr(tmp_path / "enc.exr", encode_normal_map(n).astype(np.float32), pixel_type="float")
    got, got_mask = read_normal_map(tmp_path / "enc.exr", encoding="offset", flip_y=True)
    flipped = n * [1, -1, 1]
    assert np.abs(got - flipped)[got_mask].max() < 1e-5
    assert got_mask.sum() >= mask.sum() - 4 * SIZE  # the disk, give or take its outermost ring


def test_bad_normal_maps(tmp_path):
    with pytest.raises(InputError, match="cannot read normal map"):
        read_normal_map(tmp_path / "missing.png")
    grey = tmp_path / "grey.png"
    write_int(grey, np.full((4, 4, 1), 0.5), "uint8")
    with pytest.raises(InputError, match="3 colour channels"):
        read_normal_map(grey)
    empty = tmp_path / "empty.png"
    write_int(empty, np.full((4, 4, 3), 0.5), "uint8")
    with pytest.raises(InputError, match="no valid normals") as info:
        read_normal_map(empty)
    assert str(info.value).startswith(str(empty))
    with pytest.raises(ValueError, match="encoding"):
        read_normal_map(empty, encoding="srgb")
