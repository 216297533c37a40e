"""Reading MatCaps and writing images (clmatcap.io.images), on files made with OpenImageIO in tmp_path."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
from helpers import coverage

from clmatcap.conventions import Disk
from clmatcap.errors import InputError
from clmatcap.io import images
from clmatcap.io.images import (
    MAX_SIDE,
    read_exr,
    read_matcap,
    srgb_decode,
    srgb_encode,
    write_exr,
    write_image,
)


def write_oiio(
    path: Path, pixels: np.ndarray, fmt: str, *, channels=None, attrs=None, alpha_channel=None
) -> Path:
    """Write a test image straight with OpenImageIO (independent of the code under test)."""
    a = np.asarray(pixels)
    if a.ndim == 2:
        a = a[:, :, None]
    h, w, c = a.shape
    spec = oiio.ImageSpec(w, h, c, fmt)
    if channels:
        spec.channelnames = tuple(channels)
    if alpha_channel is not None:
        spec.alpha_channel = alpha_channel
        spec.attribute("oiio:UnassociatedAlpha", 1)  # the values are straight: do not divide by alpha
    for k, v in (attrs or {}).items():
        spec.attribute(k, v)
    out = oiio.ImageOutput.create(str(path))
    assert out is not None, oiio.geterror()
    assert out.open(str(path), spec), out.geterror()
    assert out.write_image(np.ascontiguousarray(a)), out.geterror()
    out.close()
    return path


def sphere_disk_mask(w, h, cx, cy, r):
    x = np.arange(w)[None, :] + 0.5
    y = np.arange(h)[:, None] + 0.5
    return (x - cx) ** 2 + (y - cy) ** 2 < r * r


def ramp_rgb(h=48, w=64) -> np.ndarray:
    """Distinct values in every pixel and channel, in [0, 1]."""
    y, x = np.mgrid[0:h, 0:w]
    return np.stack([x / (w - 1), y / (h - 1), (x + y) / (w + h - 2)], axis=-1)


# ----------------------------------------------------------------------------- sRGB


def test_srgb_curve_exact_values():
    # IEC 61966-2-1: linear segment below 0.04045 / 0.0031308, power 2.4 above.
    assert srgb_decode(0.0) == 0.0 and srgb_decode(1.0) == pytest.approx(1.0, abs=1e-15)
    assert srgb_decode(0.5) == pytest.approx(((0.5 + 0.055) / 1.055) ** 2.4, abs=1e-15)
    assert srgb_decode(0.5) == pytest.approx(0.21404114048223255, abs=1e-15)
    assert srgb_decode(0.04) == pytest.approx(0.04 / 12.92, abs=1e-15)
    assert srgb_encode(0.5) == pytest.approx(1.055 * 0.5 ** (1 / 2.4) - 0.055, abs=1e-15)
    assert srgb_encode(0.003) == pytest.approx(0.003 * 12.92, abs=1e-15)
    assert srgb_decode(np.float32(0.5)).dtype == np.float64


def test_srgb_round_trip_mirror_and_above_one():
    x = np.linspace(-2.0, 3.0, 20001)
    assert np.abs(srgb_encode(srgb_decode(x)) - x).max() < 1e-7
    assert np.array_equal(srgb_decode(-x), -srgb_decode(x))
    assert srgb_decode(2.0) > 1.0  # not clipped


def test_srgb_decode_agrees_with_openimageio():
    v = np.linspace(0, 1, 256, dtype=np.float32)[None, :, None].repeat(3, axis=2)
    buf = oiio.ImageBuf(oiio.ImageSpec(256, 1, 3, "float"))
    buf.set_pixels(oiio.ROI(0, 256, 0, 1, 0, 1, 0, 3), v)
    lin = oiio.ImageBufAlgo.colorconvert(buf, "srgb_rec709_scene", "lin_rec709_scene").get_pixels(oiio.FLOAT)
    assert (
        np.abs(lin[0, :, 0] - srgb_decode(v[0, :, 0])).max() < 1e-4
    )  # OIIO's own is a float32 approximation


# ----------------------------------------------------------------------------- reading formats


def test_8bit_png_is_decoded_from_srgb_exactly(tmp_path):
    codes = (ramp_rgb() * 255).round().astype(np.uint8)
    p = write_oiio(tmp_path / "m.png", codes, "uint8")
    m = read_matcap(p)
    assert m.rgb.dtype == np.float32 and m.rgb.shape == (48, 64, 3)
    assert np.array_equal(m.rgb, srgb_decode(codes / 255.0).astype(np.float32))
    assert m.colorspace == "srgb" and m.layers is None and m.alpha is None
    src = m.source
    assert src["sha256"] == hashlib.sha256(p.read_bytes()).hexdigest()
    assert (src["width"], src["height"], src["format"], src["pixel_type"]) == (64, 48, "png", "uint8")
    assert src["bits_per_sample"] == 8 and src["channels"] == ["R", "G", "B"]
    assert src["colorspace"] == "srgb" and src["path"] == str(p)
    json.dumps(src)  # JSON-able


def test_the_compiled_decoding_is_the_tables_gather():
    """loops.lookup_channels is numpy's table[codes[:, :, channels]], for 8- and 16-bit codes,
    channels in any order or repeated, and codes that are a strided view."""
    from clmatcap.loops import lookup_channels

    rng = np.random.default_rng(5)
    for dtype, top in ((np.uint8, 255), (np.uint16, 65535)):
        table = rng.uniform(0, 1, top + 1).astype(np.float32)
        codes = rng.integers(0, top + 1, (9, 13, 4)).astype(dtype)
        for channels in ([0, 1, 2], [2, 1, 0], [3], [1, 1, 3]):
            for view in (codes, codes[::-1, 1::2]):
                out = np.empty((*view.shape[:2], len(channels)), np.float32)
                lookup_channels(view, np.array(channels), table, out)
                assert np.array_equal(out, table[view[:, :, channels]])


def test_16bit_png_and_the_linear_override(tmp_path):
    codes = (ramp_rgb() * 65535).round().astype(np.uint16)
    p = write_oiio(tmp_path / "m16.png", codes, "uint16")
    m = read_matcap(p)
    assert m.source["pixel_type"] == "uint16" and m.source["bits_per_sample"] == 16
    assert np.array_equal(m.rgb, srgb_decode(codes / 65535.0).astype(np.float32))
    lin = read_matcap(p, colorspace="linear")
    assert lin.colorspace == "linear" and lin.source["colorspace_origin"] == "user"
    assert np.array_equal(lin.rgb, (codes / 65535.0).astype(np.float32))


def test_untagged_png_is_srgb_by_default_and_says_so(tmp_path):
    # OpenImageIO writes sRGB/gAMA/cHRM chunks; strip them to get a PNG with no colour chunk at all.
    p = write_oiio(tmp_path / "tagged.png", (ramp_rgb() * 255).astype(np.uint8), "uint8")
    data = p.read_bytes()
    chunks, i = [], 8
    while i < len(data):
        n = int.from_bytes(data[i : i + 4], "big")
        kind = data[i + 4 : i + 8]
        if kind not in (b"sRGB", b"gAMA", b"cHRM", b"iCCP"):
            chunks.append(data[i : i + 12 + n])
        i += 12 + n
    bare = tmp_path / "bare.png"
    bare.write_bytes(data[:8] + b"".join(chunks))
    m_tagged, m_bare = read_matcap(p), read_matcap(bare)
    assert m_tagged.source["colorspace_origin"] == "file" and m_tagged.source["png_colour_chunks"]
    assert m_bare.source["colorspace_origin"] == "default" and m_bare.source["png_colour_chunks"] == []
    assert m_bare.colorspace == "srgb"
    assert np.array_equal(m_bare.rgb, m_tagged.rgb)


def test_png_tagged_linear_or_gamma_is_decoded_as_tagged(tmp_path):
    codes = (ramp_rgb() * 65535).round().astype(np.uint16)
    p = write_oiio(tmp_path / "lin.png", codes, "uint16", attrs={"oiio:ColorSpace": "lin_rec709_scene"})
    m = read_matcap(p)  # gAMA = 1.0: linear
    assert m.colorspace == "linear" and m.source["colorspace_origin"] == "file"
    assert np.array_equal(m.rgb, (codes / 65535.0).astype(np.float32))
    g = write_oiio(tmp_path / "g22.png", codes, "uint16", attrs={"oiio:ColorSpace": "g22_rec709_scene"})
    mg = read_matcap(g)
    assert mg.colorspace == "gamma2.2"
    assert np.allclose(mg.rgb, (codes / 65535.0) ** 2.2, atol=2e-7)
    assert np.array_equal(
        read_matcap(g, colorspace="srgb").rgb, srgb_decode(codes / 65535.0).astype(np.float32)
    )


def test_greyscale_jpeg_is_made_rgb(tmp_path):
    grey = (ramp_rgb()[..., 0] * 255).round().astype(np.uint8)
    p = write_oiio(tmp_path / "g.jpg", grey, "uint8")
    stored = oiio.ImageInput.open(str(p))
    codes = stored.read_image(0, 0, 0, 1, "uint8")[..., 0]
    stored.close()
    m = read_matcap(p)
    assert m.source["format"] == "jpeg" and m.source["channels"] == ["Y"]
    assert m.rgb.shape == (48, 64, 3)
    assert np.array_equal(m.rgb[..., 0], m.rgb[..., 2]) and np.array_equal(m.rgb[..., 0], m.rgb[..., 1])
    assert np.array_equal(m.rgb[..., 0], srgb_decode(codes / 255.0).astype(np.float32))


def test_grey_alpha_png_with_real_alpha_gives_the_disk(tmp_path):
    w, h, cx, cy, r = 96, 80, 44.0, 42.0, 30.0
    mask = sphere_disk_mask(w, h, cx, cy, r)
    y = (ramp_rgb(h, w)[..., 0] * 65535).astype(np.uint16)
    a = np.where(mask, 65535, 0).astype(np.uint16)
    p = write_oiio(
        tmp_path / "ya.png", np.stack([y, a], axis=-1), "uint16", channels=("Y", "A"), alpha_channel=1
    )
    m = read_matcap(p)
    assert m.rgb.shape == (h, w, 3) and np.array_equal(m.rgb[..., 0], m.rgb[..., 1])
    # Stored (straight) colour is kept even where alpha is 0.
    assert np.array_equal(m.rgb[..., 0], srgb_decode(y / 65535.0).astype(np.float32))
    assert m.alpha is not None and m.alpha.dtype == np.float32 and set(np.unique(m.alpha)) == {0.0, 1.0}
    assert m.source["disk"]["method"] == "alpha" and m.source["alpha"] == "varying"
    assert abs(m.disk.cx - cx) < 0.6 and abs(m.disk.cy - cy) < 0.6 and abs(m.disk.r - r) < 0.6


def test_rgba_png_with_antialiased_alpha_gives_a_subpixel_disk(tmp_path):
    w = h = 128
    cx, cy, r = 60.3, 67.8, 41.2
    cov = coverage(w, h, cx, cy, r, ss=8)
    rgba = np.concatenate([np.full((h, w, 3), 0.5), cov[..., None]], axis=-1)
    p = write_oiio(tmp_path / "rgba.png", (rgba * 255).round().astype(np.uint8), "uint8", alpha_channel=3)
    m = read_matcap(p)
    assert m.source["disk"]["method"] == "alpha"
    assert abs(m.disk.cx - cx) < 0.1 and abs(m.disk.cy - cy) < 0.1 and abs(m.disk.r - r) < 0.1
    # Colour is not premultiplied: every pixel still reads 0.5 encoded.
    assert np.all(m.rgb == np.float32(srgb_decode(128 / 255.0)))


def test_constant_alpha_is_ignored(tmp_path):
    rgba = np.concatenate([(ramp_rgb() * 255).astype(np.uint8), np.full((48, 64, 1), 255, np.uint8)], axis=-1)
    m = read_matcap(write_oiio(tmp_path / "opaque.png", rgba, "uint8", alpha_channel=3))
    assert m.alpha is None and m.source["alpha"] == "constant"
    assert m.disk == Disk.inscribed(64, 48)


def test_float_exr_keeps_values_above_one_and_tiny_negatives(tmp_path):
    rgb = ramp_rgb().astype(np.float32) * 4.0
    rgb[3, 5] = (157.875, -0.0007, 0.25)
    p = write_oiio(tmp_path / "hdr.exr", rgb, "float")
    m = read_matcap(p)
    assert m.colorspace == "linear" and m.source["format"] == "openexr" and m.source["pixel_type"] == "float"
    assert np.array_equal(m.rgb, rgb)
    assert m.rgb.max() == np.float32(157.875)
    assert m.negative_min == np.float32(-0.0007)
    clamped, layers = m.nonnegative()
    assert clamped.min() == 0.0 and layers is None and m.rgb.min() < 0  # the raw image is untouched
    assert m.source["value_range"] == [float(rgb.min()), float(rgb.max())]


def test_exr_data_window_is_placed_in_the_display_window(tmp_path):
    data = np.full((10, 12, 3), 2.0, np.float32)
    spec = oiio.ImageSpec(12, 10, 3, "float")
    spec.x, spec.y = 3, 4
    spec.full_x, spec.full_y, spec.full_width, spec.full_height = 0, 0, 20, 16
    p = tmp_path / "window.exr"
    out = oiio.ImageOutput.create(str(p))
    assert out.open(str(p), spec)
    out.write_image(data)
    out.close()
    m = read_matcap(p, disk=(10.0, 8.0, 8.0))
    assert m.rgb.shape == (16, 20, 3)
    assert np.all(m.rgb[4:14, 3:15] == 2.0) and m.rgb.sum() == 2.0 * data.size
    assert any("data window" in w for w in m.warnings)


def test_exr_colorspace_srgb_override(tmp_path):
    rgb = ramp_rgb().astype(np.float32)
    m = read_matcap(write_oiio(tmp_path / "e.exr", rgb, "float"), colorspace="srgb")
    assert np.array_equal(m.rgb, srgb_decode(rgb).astype(np.float32))


LAYERED_ORDER = [
    "specular.G",
    "diffuse.B",
    "diffuse.R",
    "specular.R",
    "diffuse.A",
    "specular.B",
    "diffuse.G",
    "specular.A",
]


def layered_exr(tmp_path, *, alpha_value=None, negative=False):
    h, w = 40, 40
    rng = np.random.default_rng(7)
    diffuse = rng.uniform(0, 1, (h, w, 3)).astype(np.float16).astype(np.float32)
    if negative:
        diffuse[5, 6, 1] = np.float16(-0.0007)
    specular = rng.uniform(0, 3, (h, w, 3)).astype(np.float16).astype(np.float32)
    alpha = np.ones((h, w), np.float32) if alpha_value is None else alpha_value
    planes = {
        "diffuse.R": diffuse[..., 0],
        "diffuse.G": diffuse[..., 1],
        "diffuse.B": diffuse[..., 2],
        "specular.R": specular[..., 0],
        "specular.G": specular[..., 1],
        "specular.B": specular[..., 2],
        "diffuse.A": alpha,
        "specular.A": alpha,
    }
    pix = np.stack([planes[n] for n in LAYERED_ORDER], axis=-1)
    p = write_oiio(tmp_path / "layered.exr", pix, "half", channels=LAYERED_ORDER)
    return p, diffuse, specular


def test_layered_exr_in_any_channel_order_gives_the_layers(tmp_path):
    p, diffuse, specular = layered_exr(tmp_path, negative=True)
    m = read_matcap(p)
    assert m.layers is not None
    low, high = m.layers
    assert np.array_equal(low, diffuse) and np.array_equal(high, specular)
    assert np.array_equal(m.rgb, low + high)
    assert m.source["layers"] == ["diffuse", "specular"] and m.source["layers_used"] is True
    assert sorted(m.source["channels"]) == sorted(LAYERED_ORDER)  # OpenEXR itself sorts the channel list
    assert m.alpha is None and m.source["alpha"] == "constant"  # diffuse.A = specular.A = 1
    # A DWA-like negative in one layer is kept, recorded, and clamped only on request.
    assert m.negative_min == float(np.float16(-0.0007)) and low.min() < 0
    rgb0, (low0, high0) = m.nonnegative()
    assert min(rgb0.min(), low0.min(), high0.min()) == 0.0 and np.array_equal(high0, high)


def test_layer_channels_are_found_by_name_in_any_order():
    # The channel order a file reports is not to be trusted (OpenEXR sorts it, other writers do not).
    warnings: list[str] = []
    names = [
        "ViewLayer.Specular.G",
        "diffuse.b",
        "Z",
        "ViewLayer.Diffuse.R",
        "specular.R",
        "diffuse.A",
        "specular.B",
        "diffuse.G",
    ]
    chosen = images._select_channels(names, -1, warnings)
    assert chosen["layers"] == ((3, 7, 1), (4, 0, 6)) and chosen["alpha"] == [5]
    assert warnings == ["channels ignored: Z"]
    plain = images._select_channels(["B", "A", "G", "R"], 1, [])
    assert plain == {"rgb": (3, 2, 0), "alpha": [1]}


def test_separate_drops_the_layers_and_keeps_their_sum(tmp_path):
    p, diffuse, specular = layered_exr(tmp_path)
    m = read_matcap(p, separate=True)
    assert m.layers is None and m.source["layers_used"] is False
    assert np.array_equal(m.rgb, diffuse + specular)


def test_layer_alpha_marks_the_disk(tmp_path):
    mask = sphere_disk_mask(40, 40, 19.0, 21.0, 15.0).astype(np.float32)
    p, _, _ = layered_exr(tmp_path, alpha_value=mask)
    m = read_matcap(p)
    assert m.alpha is not None and m.source["disk"]["method"] == "alpha"
    assert abs(m.disk.cx - 19.0) < 0.6 and abs(m.disk.cy - 21.0) < 0.6 and abs(m.disk.r - 15.0) < 0.6


def test_hdr_file_is_linear(tmp_path):
    rgb = (ramp_rgb() * 3.0 + 0.01).astype(np.float32)
    p = write_oiio(tmp_path / "m.hdr", rgb, "float")
    m = read_matcap(p)
    assert m.source["format"] == "hdr" and m.colorspace == "linear"
    # RGBE: an 8-bit mantissa per channel under the exponent of the pixel's largest channel.
    assert np.all(np.abs(m.rgb - rgb) <= rgb.max(axis=2, keepdims=True) / 128)
    assert m.rgb.max() > 2.9


def test_tiff_integer_is_srgb_and_float_is_linear(tmp_path):
    codes = (ramp_rgb() * 255).round().astype(np.uint8)
    m8 = read_matcap(write_oiio(tmp_path / "m.tif", codes, "uint8"))
    assert m8.source["format"] == "tiff" and m8.colorspace == "srgb"
    assert np.array_equal(m8.rgb, srgb_decode(codes / 255.0).astype(np.float32))
    f = ramp_rgb().astype(np.float32) * 2
    mf = read_matcap(write_oiio(tmp_path / "f.tif", f, "float"))
    assert mf.colorspace == "linear" and np.array_equal(mf.rgb, f)


@pytest.mark.parametrize("orientation", [2, 3, 4, 5, 6, 7, 8])
def test_exif_orientation_is_applied_as_openimageio_does(tmp_path, orientation):
    codes = (ramp_rgb(24, 40) * 255).round().astype(np.uint8)
    p = write_oiio(tmp_path / "o.tif", codes, "uint8", attrs={"Orientation": orientation})
    expected = oiio.ImageBufAlgo.reorient(oiio.ImageBuf(str(p))).get_pixels(oiio.UINT8)
    m = read_matcap(p)
    assert m.source["orientation"] == orientation
    assert np.array_equal(m.rgb, srgb_decode(expected / 255.0).astype(np.float32))


def test_a_margin_sphere_in_an_8bit_png_is_found(tmp_path):
    # Anti-aliased in the encoded values, as paint programs do: the edge is judged in sRGB.
    w = h = 160
    cx, cy, r = 82.0, 76.5, 61.0
    cov = coverage(w, h, cx, cy, r, ss=8)
    enc = cov[..., None] * np.array([0.8, 0.6, 0.4]) + (1 - cov[..., None]) * np.array([0.2, 0.2, 0.25])
    m = read_matcap(write_oiio(tmp_path / "margin.png", (enc * 255).round().astype(np.uint8), "uint8"))
    assert m.source["disk"]["method"] == "background"
    assert abs(m.disk.cx - cx) < 0.3 and abs(m.disk.cy - cy) < 0.3 and abs(m.disk.r - r) < 0.3


def test_given_disk_overrides_and_non_square_images_work(tmp_path):
    p = write_oiio(tmp_path / "wide.png", (ramp_rgb(48, 96) * 255).astype(np.uint8), "uint8")
    m = read_matcap(p, disk=(40.0, 24.0, 20.0))
    assert m.disk == Disk(40.0, 24.0, 20.0, 96, 48) and m.source["disk"]["method"] == "given"
    d = Disk(50.0, 24.0, 23.5, 96, 48)
    assert read_matcap(p, disk=d).disk == d


# ----------------------------------------------------------------------------- bad input


def assert_one_line_error(excinfo, path, *fragments):
    msg = str(excinfo.value)
    assert msg.startswith(str(path)), msg
    assert "\n" not in msg and len(msg) < 400, msg
    for f in fragments:
        assert f in msg, msg
    assert oiio.geterror() == ""  # nothing left in OpenImageIO's global error state


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(InputError) as e:
        read_matcap(tmp_path / "nope.png")
    assert_one_line_error(e, tmp_path / "nope.png", "no such file")
    with pytest.raises(InputError) as e:
        read_matcap(tmp_path)
    assert_one_line_error(e, tmp_path, "directory")


def test_zero_byte_file(tmp_path):
    p = tmp_path / "empty.png"
    p.write_bytes(b"")
    with pytest.raises(InputError) as e:
        read_matcap(p)
    assert_one_line_error(e, p, "empty")


@pytest.mark.parametrize("name", ["notes.png", "notes.txt", "notes.exr"])
def test_not_an_image(tmp_path, name):
    p = tmp_path / name
    p.write_text("this is not an image\n" * 20)
    with pytest.raises(InputError) as e:
        read_matcap(p)
    assert_one_line_error(e, p, "cannot read image")


@pytest.mark.parametrize("suffix,fmt", [(".png", "uint8"), (".exr", "half"), (".jpg", "uint8")])
def test_truncated_file(tmp_path, suffix, fmt):
    rng = np.random.default_rng(0)
    pix = rng.uniform(0, 1, (96, 96, 3))
    if fmt == "uint8":
        pix = (pix * 255).astype(np.uint8)
    whole = write_oiio(tmp_path / f"whole{suffix}", pix, fmt)
    p = tmp_path / f"cut{suffix}"
    p.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
    with pytest.raises(InputError) as e:
        read_matcap(p)
    assert_one_line_error(e, p)
    # The next read is not affected by the failure.
    assert read_matcap(whole).width == 96


def test_image_too_large(tmp_path):
    p = write_oiio(tmp_path / "long.png", np.zeros((1, MAX_SIDE + 1, 1), np.uint8), "uint8")
    with pytest.raises(InputError) as e:
        read_matcap(p)
    assert_one_line_error(e, p, str(MAX_SIDE))


def test_disk_less_image(tmp_path):
    p = write_oiio(tmp_path / "tiny.png", np.zeros((12, 40, 3), np.uint8), "uint8")
    with pytest.raises(InputError) as e:
        read_matcap(p)
    assert_one_line_error(e, p, "no usable disk")
    with pytest.raises(InputError) as e:
        read_matcap(p, disk=(20.0, 6.0, 5.0))
    assert_one_line_error(e, p, "no usable disk")


def test_given_disk_that_does_not_fit(tmp_path):
    p = write_oiio(tmp_path / "m.png", np.zeros((64, 64, 3), np.uint8), "uint8")
    for bad in [(32.0, 32.0, 40.0), (10.0, 32.0, 20.0), (32.0, 60.0, 10.0)]:
        with pytest.raises(InputError) as e:
            read_matcap(p, disk=bad)
        assert_one_line_error(e, p, "does not fit")
    with pytest.raises(InputError):
        read_matcap(p, disk=(32.0, 32.0, float("nan")))
    assert read_matcap(p, disk=(32.0, 32.0, 32.4)).disk.r == 32.4  # rounding slack of half a pixel


def test_malformed_arguments(tmp_path):
    p = write_oiio(tmp_path / "m.png", np.zeros((64, 64, 3), np.uint8), "uint8")
    with pytest.raises(ValueError, match="colorspace"):
        read_matcap(p, colorspace="rec2020")
    with pytest.raises(ValueError, match="disk"):
        read_matcap(p, disk=(1.0, 2.0))


# ----------------------------------------------------------------------------- writing


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if ".tmp" in p.name)


def test_write_exr_round_trip_with_attributes(tmp_path):
    img = (ramp_rgb(32, 64) * 10.0).astype(np.float32)
    attrs = {
        "clmatcap:layout": "dual-paraboloid",
        "clmatcap:nu": 0.12,
        "clmatcap:size": 32,
        "clmatcap:base_color": [0.9, 0.5, 0.25],
        "clmatcap:roi": [1.0, 2.0, 3.0, 4.0, 5.0],
        "clmatcap:names": ["low", "high"],
        "clmatcap:flag": True,
    }
    p = tmp_path / "pair.low.exr"
    write_exr(p, img, attributes=attrs)
    back, header = read_exr(p)
    assert back.shape == (32, 64, 3) and back.dtype == np.float32
    assert np.array_equal(back, img.astype(np.float16).astype(np.float32))  # half precision
    assert header["compression"] == "zip" and header["channels"] == ["R", "G", "B"]
    assert header["clmatcap:layout"] == "dual-paraboloid"
    assert header["clmatcap:nu"] == pytest.approx(0.12, rel=1e-7)  # stored as 32-bit float
    assert header["clmatcap:size"] == 32 and header["clmatcap:flag"] == 1
    assert header["clmatcap:base_color"] == pytest.approx([0.9, 0.5, 0.25], rel=1e-7)
    assert header["clmatcap:roi"] == pytest.approx([1, 2, 3, 4, 5])
    assert header["clmatcap:names"] == ["low", "high"]
    assert leftovers(tmp_path) == []


def test_write_exr_float_custom_channels_and_overwrite(tmp_path):
    p = tmp_path / "a.exr"
    write_exr(p, np.zeros((4, 4, 2), np.float32), channels=("Y", "A"), pixel_type="float")
    img = np.random.default_rng(2).normal(size=(8, 6, 2)).astype(np.float32)
    write_exr(p, img, channels=("Y", "A"), pixel_type="float")
    back, header = read_exr(p)
    assert np.array_equal(back, img) and header["channels"] == ["Y", "A"]
    assert leftovers(tmp_path) == []


def test_write_exr_rejects_bad_input_without_leaving_files(tmp_path):
    p = tmp_path / "bad.exr"
    with pytest.raises(ValueError, match="channels"):
        write_exr(p, np.zeros((4, 4, 4), np.float32))
    with pytest.raises(ValueError, match="NaN"):
        write_exr(p, np.full((4, 4, 3), np.nan, np.float32))
    with pytest.raises(ValueError, match="attribute"):
        write_exr(p, np.zeros((4, 4, 3), np.float32), attributes={"x": {"nested": 1}})
    with pytest.raises(ValueError, match="32 bits"):
        write_exr(p, np.zeros((4, 4, 3), np.float32), attributes={"x": 2**40})
    with pytest.raises(ValueError, match="pixel_type"):
        write_exr(p, np.zeros((4, 4, 3), np.float32), pixel_type="uint8")
    assert list(tmp_path.iterdir()) == []


def test_failed_rename_keeps_the_old_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    p = tmp_path / "keep.exr"
    write_exr(p, np.ones((4, 4, 3), np.float32))
    before = p.read_bytes()

    def broken_replace(src, dst):
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(images.os, "replace", broken_replace)
    with pytest.raises(OSError, match="simulated"):
        write_exr(p, np.zeros((4, 4, 3), np.float32))
    assert p.read_bytes() == before
    assert leftovers(tmp_path) == [] and sorted(x.name for x in tmp_path.iterdir()) == ["keep.exr"]


def test_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    p = tmp_path / "keep.png"
    write_image(p, np.full((4, 4, 3), 0.5))
    before = p.read_bytes()
    real = images._oiio_write

    def half_written(tmp, target, spec, pixels):
        real(tmp, target, spec, pixels)  # the temporary exists ...
        raise OSError(f"{target}: cannot write: simulated failure")  # ... and then the write fails

    monkeypatch.setattr(images, "_oiio_write", half_written)
    with pytest.raises(OSError, match="simulated"):
        write_image(p, np.zeros((4, 4, 3)))
    assert p.read_bytes() == before and leftovers(tmp_path) == []


def test_write_into_a_missing_folder_fails_cleanly(tmp_path):
    p = tmp_path / "no" / "such" / "dir" / "x.exr"
    with pytest.raises(OSError) as e:
        write_exr(p, np.zeros((4, 4, 3), np.float32))
    assert str(e.value).startswith(str(p))
    assert oiio.geterror() == ""


def test_write_image_png_is_8bit_srgb_with_the_exact_curve(tmp_path):
    img = ramp_rgb() * 1.2 - 0.1  # out of [0, 1] on purpose: clipped
    p = tmp_path / "preview.png"
    write_image(p, img)
    inp = oiio.ImageInput.open(str(p))
    stored = inp.read_image(0, 0, 0, 3, "uint8")
    assert inp.spec().format == oiio.TypeDesc("uint8")
    inp.close()
    assert np.array_equal(stored, np.rint(srgb_encode(np.clip(img, 0, 1)) * 255).astype(np.uint8))
    m = read_matcap(p)
    assert m.colorspace == "srgb" and np.abs(m.rgb - np.clip(img, 0, 1)).max() < 0.02


def test_write_image_linear_rgba_jpeg_tiff_and_exr(tmp_path):
    img = ramp_rgb()
    write_image(tmp_path / "lin.png", img, colorspace="linear")
    m = read_matcap(tmp_path / "lin.png")
    assert m.colorspace == "linear" and np.abs(m.rgb - img).max() <= 0.5 / 255 + 1e-7
    rgba = np.concatenate([img, np.linspace(0, 1, 64)[None, :, None].repeat(48, axis=0)], axis=-1)
    write_image(tmp_path / "a.png", rgba)
    inp = oiio.ImageInput.open(str(tmp_path / "a.png"))
    cfg_alpha = inp.read_image(0, 0, 0, 4, "uint8")[..., 3]
    inp.close()
    assert np.array_equal(cfg_alpha, np.rint(rgba[..., 3] * 255).astype(np.uint8))  # alpha not encoded
    write_image(tmp_path / "j.jpg", img)
    assert np.abs(read_matcap(tmp_path / "j.jpg").rgb - img).max() < 0.1
    write_image(tmp_path / "t.tif", img[..., 0])
    assert read_matcap(tmp_path / "t.tif").source["channels"] in (["Y"], ["R"])
    write_image(tmp_path / "e.exr", img * 5)
    back, header = read_exr(tmp_path / "e.exr")
    assert np.allclose(back, img * 5, rtol=1e-3, atol=1e-3) and header["compression"] == "zip"
    assert leftovers(tmp_path) == []
    with pytest.raises(ValueError, match="unsupported"):
        write_image(tmp_path / "x.bmp", img)
    with pytest.raises(ValueError, match="alpha"):
        write_image(tmp_path / "x.jpg", rgba)


# ----------------------------------------------------------------------------- the real sample set

LAYERED_BLENDER = {
    "basic_dark",
    "basic_side",
    "ceramic_dark",
    "ceramic_lightbulb",
    "check_rim_light",
    "clay_brown",
    "clay_studio",
    "fullmetal",
    "hard_surface_red",
    "metal_bronze",
    "metal_carpaint",
    "red_wax",
    "resin",
    "toon_dark",
}


@pytest.mark.realset
def test_every_real_matcap_reads_with_sensible_ranges(real_matcaps):
    files = sorted(p for p in real_matcaps.iterdir() if p.suffix in {".png", ".jpg", ".exr", ".hdr"})
    assert len(files) == 46
    layered = set()
    for p in files:
        m = read_matcap(p)
        assert m.rgb.dtype == np.float32 and m.rgb.ndim == 3 and m.rgb.shape[2] == 3, p
        assert np.all(np.isfinite(m.rgb)), p
        lo, hi = float(m.rgb.min()), float(m.rgb.max())
        assert lo >= -1e-3, (p, lo)  # only the tiny DWA negatives
        if p.suffix in {".png", ".jpg"}:
            assert lo >= 0.0 and hi <= 1.0, (p, lo, hi)
        else:
            assert hi <= 200.0, (p, hi)
        assert hi > 0.0 or p.name.startswith("wf_lcap"), p
        assert m.source["sha256"] == hashlib.sha256(p.read_bytes()).hexdigest()
        json.dumps(m.source)
        if m.layers is not None:
            layered.add(p.stem.removeprefix("blender53_"))
            assert np.array_equal(m.rgb, m.layers[0] + m.layers[1])
        if p.suffix in {".exr", ".hdr"}:
            assert m.colorspace == "linear"
        elif p.name.startswith("imp_"):
            assert m.source["colorspace_origin"] == "default"  # linear data in an untagged PNG: see the docs
    assert layered == LAYERED_BLENDER


@pytest.mark.realset
def test_real_alpha_files(real_matcaps):
    for name in [
        "plasticity_ceramic_dark.png",
        "plasticity_reflection_check_vertical.png",
        "blender53_fullmetal.exr",
    ]:
        m = read_matcap(real_matcaps / name)
        assert m.alpha is not None and m.source["alpha"] == "varying", name
    m = read_matcap(real_matcaps / "imp_basic_side.png")  # grey + constant alpha
    assert m.alpha is None and m.source["channels"] == ["Y", "A"] and m.rgb.shape == (512, 512, 3)
    assert m.source["pixel_type"] == "uint16"


@pytest.mark.realset
def test_real_layered_exr_with_separate(real_matcaps):
    m = read_matcap(real_matcaps / "blender53_ceramic_lightbulb.exr")
    assert m.layers is not None and float(m.layers[1].max()) == pytest.approx(157.875)
    s = read_matcap(real_matcaps / "blender53_ceramic_lightbulb.exr", separate=True)
    assert s.layers is None and np.array_equal(s.rgb, m.rgb)
    assert read_matcap(real_matcaps / "blender53_check_normal_plus_y.exr").layers is None
    bronze = read_matcap(real_matcaps / "blender53_metal_bronze.exr")
    assert float(np.abs(bronze.layers[0]).max()) == 0.0  # its diffuse layer is all zero
