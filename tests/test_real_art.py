"""What real files carry: known filters through 16-bit, 8-bit and JPEG files, and damaged copies.

Forward-model MatCaps (:mod:`clmatcap.validation.groundtruth`: lights filtered by a
diffuse lobe of ν 0.5-0.8 and a specular lobe of ν 0.003-0.2, one to three
lights) are written as real files and decomposed through ``read_matcap``.
The targets are those of the issue on real MatCaps:

* |µ_low - µ_true| ≤ 0.1, |µ_high - µ_true| ≤ 0.02, ν_high within ×1.5;
* copies with a dark 3-px anti-aliased rim, a few dead pixels, or saved as
  JPEG quality 80 keep the low α0 within 20 % of the clean file's, ν_high
  within ×1.5, and a 60° light rotation within 3 dB of the clean file's.
"""

from __future__ import annotations

import numpy as np
import OpenImageIO as oiio
import pytest

from clmatcap.conventions import Disk, disk_mask, disk_uv, luminance, mu_of_nu
from clmatcap.decompose.pipeline import Settings, decompose, matcap_from_array
from clmatcap.decompose.separate import separate
from clmatcap.edit.appearance import Appearance, rotation_matrix
from clmatcap.edit.render import render_sphere
from clmatcap.io.images import srgb_encode
from clmatcap.validation.groundtruth import Scene, SGLight, _unit, inner_disk, psnr_srgb, render_scene

SIZE = 160
ONE = (SGLight(_unit((-0.4, 0.5, 0.77)), 1.0),)
TWO = (SGLight(_unit((0.5, 0.6, 0.62)), 1.0), SGLight(_unit((-0.7, -0.3, 0.6)), 0.5, (0.9, 0.9, 1.0)))
THREE = (
    SGLight(_unit((-0.5, 0.6, 0.62)), 1.0),
    SGLight(_unit((0.75, -0.25, 0.45)), 0.3, (0.8, 0.9, 1.0)),
    SGLight(_unit((0.3, 0.5, -0.3)), 0.4, (1.0, 0.95, 0.85)),
)
SCENES = (
    Scene("one light, sharp", ONE, (0.5, 0.2, 0.1), 0.55, (0.4, 0.4, 0.4), 0.003),
    Scene("two lights, glossy", TWO, (0.1, 0.3, 0.5), 0.6, (0.5, 0.5, 0.5), 0.01),
    Scene("three lights, satin", THREE, (0.2, 0.5, 0.15), 0.7, (0.3, 0.3, 0.3), 0.05),
    Scene("one light, rough", ONE, (0.6, 0.6, 0.55), 0.78, (0.3, 0.3, 0.3), 0.12),
    Scene("two lights, very rough", TWO, (0.4, 0.25, 0.1), 0.65, (0.4, 0.4, 0.4), 0.2),
)


def scene_image(scene: Scene, rotation=None) -> np.ndarray:
    """The scene's MatCap scaled to an LDR peak of 0.95, as a library file would hold it."""
    base = render_scene(scene, SIZE)
    scale = 0.95 / float(base["image"].max())
    if rotation is None:
        return base["image"] * scale
    return render_scene(scene, SIZE, rotation=rotation)["image"] * scale


def write_file(path, linear: np.ndarray, encoding: str):
    """An sRGB-encoded 16-bit PNG, 8-bit PNG or JPEG (quality 90 or 80) of a linear image."""
    code = srgb_encode(np.clip(linear, 0.0, 1.0))
    if encoding == "16bit":
        path = path.with_suffix(".png")
        data, fmt = np.rint(code * 65535).astype(np.uint16), "uint16"
    else:
        path = path.with_suffix(".png" if encoding == "8bit" else ".jpg")
        data, fmt = np.rint(code * 255).astype(np.uint8), "uint8"
    spec = oiio.ImageSpec(SIZE, SIZE, 3, fmt)
    if encoding.startswith("jpeg"):
        spec.attribute("Compression", f"jpeg:{encoding[4:] or 90}")
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec)
    assert out.write_image(np.ascontiguousarray(data))
    out.close()
    return path


def dark_rim(image: np.ndarray, disk, width: float = 3.0) -> np.ndarray:
    """An anti-aliased blend with a black background over the outer ``width`` pixels."""
    u, v = disk_uv(disk)
    depth = disk.r * (1.0 - np.sqrt(u * u + v * v))
    return image * np.clip(depth / width, 0.0, 1.0)[..., None]


def dead_pixels(image: np.ndarray, disk, count: int = 6, seed: int = 0) -> np.ndarray:
    u, v = disk_uv(disk)
    rows, cols = np.nonzero(disk_mask(disk) & (u * u + v * v < 0.8))
    pick = np.random.default_rng(seed).choice(rows.size, count, replace=False)
    out = image.copy()
    out[rows[pick], cols[pick]] = 0.0
    return out


def rotated_psnr(ctx, dec, scene: Scene, degrees: float = 60.0) -> float:
    q = rotation_matrix("y", degrees)
    truth = scene_image(scene, q)
    ours = render_sphere(
        ctx,
        Appearance.from_decomposition(dec),
        SIZE,
        edits=[{"op": "rotate", "axis": "y", "degrees": degrees, "component": "both"}],
    )
    return psnr_srgb(ours, truth, inner_disk(Disk.inscribed(SIZE, SIZE)))


@pytest.mark.parametrize("encoding", ["16bit", "8bit", "jpeg"])
@pytest.mark.parametrize("scene", SCENES, ids=[s.name for s in SCENES])
def test_known_filters_through_real_files(ctx, tmp_path, scene, encoding):
    path = write_file(tmp_path / "fm", scene_image(scene), encoding)
    dec = decompose(ctx, path)
    low, high = dec.low.estimate, dec.high.estimate
    assert abs(low.mu - mu_of_nu(scene.low_nu)) <= 0.1, (low.nu, scene.low_nu)
    assert abs(high.mu - mu_of_nu(scene.high_nu)) <= 0.02, (high.nu, scene.high_nu)
    assert 1 / 1.5 <= high.nu / scene.high_nu <= 1.5, (high.nu, scene.high_nu)
    assert dec.sidecar("fm")["quality"]["verdict"] == "ok"


@pytest.fixture(scope="module")
def clean(ctx):
    """Each scene's clean decomposition: (low α0 luminance, 60° rotation PSNR)."""
    out = {}
    for scene in SCENES:
        dec = decompose(ctx, matcap_from_array(scene_image(scene)))
        out[scene.name] = (
            float(luminance(np.asarray(dec.low.estimate.base_color))),
            rotated_psnr(ctx, dec, scene),
        )
    return out


@pytest.mark.parametrize("damage", ["dark rim", "dead pixels", "jpeg 80"])
@pytest.mark.parametrize("scene", SCENES, ids=[s.name for s in SCENES])
def test_damaged_copies_keep_their_filters(ctx, tmp_path, clean, scene, damage):
    image = scene_image(scene)
    disk = Disk.inscribed(SIZE, SIZE)
    if damage == "dark rim":
        dec = decompose(ctx, matcap_from_array(dark_rim(image, disk), disk=disk))
    elif damage == "dead pixels":
        dec = decompose(ctx, matcap_from_array(dead_pixels(image, disk), disk=disk))
    else:
        dec = decompose(ctx, write_file(tmp_path / "fm", image, "jpeg80"))
    alpha_low, clean_db = clean[scene.name]
    got = float(luminance(np.asarray(dec.low.estimate.base_color)))
    assert got == pytest.approx(alpha_low, rel=0.2)
    assert 1 / 1.5 <= dec.high.estimate.nu / scene.high_nu <= 1.5, dec.high.estimate.nu
    assert rotated_psnr(ctx, dec, scene) >= clean_db - 3.0


def test_the_paper_opening_empties_on_damage_and_the_robust_one_does_not(ctx):
    # Four black pixels in a clean MatCap: the literal erosion's minimum is 0
    # over every hemisphere that sees one of them.
    scene = SCENES[1]
    image = scene_image(scene)
    disk = Disk.inscribed(SIZE, SIZE)
    hurt = dead_pixels(image, disk, count=4)
    literal = separate(ctx, hurt, disk, sources="all")
    robust = separate(ctx, hurt, disk)
    mask = disk_mask(disk)
    assert literal.low[mask].max() < 0.02 * image[mask].max()
    assert robust.low[mask].max() > 0.2 * image[mask].max()
    # Both still split the input exactly into two non-negative parts.
    for split in (literal, robust):
        assert (split.low >= 0).all() and (split.high >= 0).all()
        np.testing.assert_allclose((split.low + split.high)[mask], hurt[mask], atol=1e-6)


@pytest.mark.parametrize("scene", SCENES[:3], ids=[s.name for s in SCENES[:3]])
def test_robust_opening_equals_the_exact_one_on_clean_input(ctx, scene):
    # The stated tolerance (README): mean |Δ| ≤ 0.1 % and max |Δ| ≤ 5 % of the input's peak.
    image = scene_image(scene)
    disk = Disk.inscribed(SIZE, SIZE)
    mask = disk_mask(disk)
    exact = separate(ctx, image, disk, sources="all").low[mask]
    robust = separate(ctx, image, disk).low[mask]
    peak = float(image[mask].max())
    assert np.abs(exact - robust).mean() <= 1e-3 * peak
    assert np.abs(exact - robust).max() <= 5e-2 * peak


def test_a_black_base_is_said_not_failed(ctx):
    # A highlight painted on black (an additive LightCap): the low component is
    # legitimately empty, and the verdict says so.
    size = 96
    rgb = np.zeros((size, size, 3), np.float32)
    yy, xx = np.mgrid[0:size, 0:size]
    rgb[..., :] = np.exp(-((xx - 40) ** 2 + (yy - 36) ** 2) / 30.0)[..., None]
    dec = decompose(ctx, matcap_from_array(rgb))
    quality = dec.sidecar("x")["quality"]
    assert quality["verdict"] == "suspect"
    assert "low:black_base" in [r["code"] for r in quality["reasons"]]
    assert luminance(np.asarray(dec.low.estimate.base_color)) < 1e-3


def test_working_space_encoded_splits_the_encoded_values(ctx):
    scene = SCENES[0]
    image = scene_image(scene)
    disk = Disk.inscribed(SIZE, SIZE)
    mask = disk_mask(disk)
    enc = decompose(ctx, matcap_from_array(image, disk=disk), settings=Settings(working_space="encoded"))
    np.testing.assert_allclose((enc.low.image + enc.high.image)[mask], srgb_encode(image)[mask], atol=1e-5)
    lin = decompose(ctx, matcap_from_array(image, disk=disk))
    share = lambda d: luminance(d.low.image)[mask].sum() / luminance(d.low.image + d.high.image)[mask].sum()  # noqa: E731
    # Encoding lifts the darks: the low component carries more of the light (as in the authors' maps).
    assert share(enc) > share(lin)
    assert enc.sidecar("x")["working_space"] == "encoded"
