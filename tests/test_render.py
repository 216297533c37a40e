"""Rendering (paper §5): kernel against numpy, seamless lookup, the sphere reproduces its input, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from clmatcap.cli.main import main
from clmatcap.conventions import Disk, paraboloid_directions, paraboloid_lookup, rotation_matrix
from clmatcap.decompose.pipeline import decompose, matcap_from_array, write_outputs
from clmatcap.edit.appearance import Appearance, Layer
from clmatcap.edit.render import render_normals, render_reference, render_sphere, sphere_normals
from clmatcap.io.images import read_exr, read_matcap
from clmatcap.validation.groundtruth import inner_disk, psnr_srgb
from clmatcap.validation.synth import demo_matcap


def smooth_field(d: np.ndarray) -> np.ndarray:
    """A smooth colour field on the sphere, evaluated at directions (..., 3)."""
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    return np.stack([0.5 + 0.3 * x + 0.1 * z, 0.4 + 0.2 * y * x + 0.25 * z, 0.6 - 0.3 * z + 0.1 * y], axis=-1)


def field_layer(name: str, size: int, **kw) -> Layer:
    """A layer whose map holds ``smooth_field`` at every texel direction, guard band included."""
    pmap = smooth_field(paraboloid_directions(size)).astype(np.float32)
    return Layer(name=name, pmap=pmap, **kw)


def random_appearance(seed: int, size: int = 32) -> Appearance:
    rng = np.random.default_rng(seed)
    low = Layer(
        "low",
        rng.uniform(0, 1, (size, 2 * size, 3)).astype(np.float32),
        (0.6, 0.2, 0.1),
        0.5,
        0.4,
        rotation=rotation_matrix([0.3, 1.0, 0.2], 37.0),
        intensity=0.8,
        silhouette={"theta0": 0.6, "m1": 0.5, "alpha1": 0.7},
        textures=[rng.uniform(0.5, 1.0, (20, 24, 3)).astype(np.float32)],
    )
    high = Layer(
        "high",
        rng.uniform(0, 2, (size + 8, 2 * size + 16, 3)).astype(np.float32),
        (0.5, 0.5, 0.4),
        0.01,
        0.99,
        rotation=rotation_matrix("x", -70.0),
    )
    return Appearance(low=low, high=high)


@pytest.mark.parametrize("seed", [0, 1])
def test_kernel_matches_reference_sphere(ctx, seed):
    app = random_appearance(seed)
    out = render_sphere(ctx, app, 64)
    ref = render_reference(app, size=64)
    # float32 lookups of values up to ~4: a few ulps times the energy
    assert np.abs(out - ref).max() < 2e-4
    _, mask = sphere_normals(64)
    assert np.array_equal(out[..., 3] > 0, mask)
    assert np.all(out[~mask] == 0)


def test_kernel_matches_reference_normals(ctx):
    app = random_appearance(2)
    rng = np.random.default_rng(5)
    n = rng.normal(size=(40, 56, 3)) * np.array([1.0, 1.0, 0.5]) + np.array([0, 0, 0.6])
    n *= rng.uniform(0.5, 2.0, (40, 56, 1))  # not unit: the kernel renormalises
    mask = rng.uniform(size=(40, 56)) > 0.2
    out = render_normals(ctx, app, n, mask)
    ref = render_reference(app, n, mask)
    assert np.abs(out - ref).max() < 2e-4
    assert np.array_equal(out[..., 3] > 0, mask)


def test_normal_map_of_the_sphere_renders_the_sphere(ctx):
    app = random_appearance(3)
    n, mask = sphere_normals(48)
    a = render_sphere(ctx, app, 48)
    b = render_normals(ctx, app, n, mask)
    assert np.abs(a - b).max() < 1e-5


def test_lookup_is_seamless_across_the_front_back_border(ctx):
    """Directions on either side of z = 0 read the two halves; the values agree with the field."""
    size = 48
    pmap = smooth_field(paraboloid_directions(size))
    phi = np.linspace(-np.pi, np.pi, 97)
    for eps in (1e-4, 1e-2):
        front = np.stack(
            [np.cos(phi) * np.sqrt(1 - eps**2), np.sin(phi) * np.sqrt(1 - eps**2), np.full_like(phi, eps)], -1
        )
        back = front * np.array([1.0, 1.0, -1.0])
        a, b = paraboloid_lookup(pmap, front), paraboloid_lookup(pmap, back)
        # continuity: the jump across the seam is of the order of the field's change over 2 eps
        assert np.abs(a - b).max() < 0.02 + 0.7 * eps
        # and both are the field (bilinear error of a smooth field, and clamping at the 4 extreme points)
        assert np.abs(a - smooth_field(front)).max() < 0.02
    # The kernel: a 90° rotation about y puts the seam across the sphere's middle column.
    layer = field_layer("low", size, base_color=(1, 1, 1), nu=1.0, mu=0.0, rotation=rotation_matrix("y", 90))
    zero = Layer("high", np.zeros((8, 16, 3), np.float32), (0, 0, 0), 0.0, 1.0)
    out = render_sphere(ctx, Appearance(low=layer, high=zero), 64)
    n, mask = sphere_normals(64)
    truth = smooth_field(n @ rotation_matrix("y", 90))  # rows: Q^-1 n
    err = np.abs(out[..., :3] - truth)[mask]
    assert err.max() < 0.02
    cols = out[32, 24:40, :3]  # across the seam (n_x = 0 between columns 31 and 32)
    assert np.abs(np.diff(cols, axis=0)).max() < 0.03


def _reproduce(ctx, sidecar_path, rgb, disk) -> float:
    app = Appearance.load(sidecar_path)
    out = render_sphere(ctx, app, disk=disk)
    if disk.cx == disk.width / 2 and disk.r == disk.width / 2:
        same = render_sphere(ctx, app, disk.width)
        assert np.array_equal(out, same)
    return psnr_srgb(out, rgb, inner_disk(disk))


@pytest.mark.parametrize("size", [128, 192])
def test_sphere_reproduces_the_demo_input(ctx, tmp_path, size, record_property):
    rgb = demo_matcap(size)
    dec = decompose(ctx, matcap_from_array(rgb))
    write_outputs(dec, tmp_path, "demo")  # half-float EXRs, read back
    psnr = _reproduce(ctx, tmp_path / "demo.json", rgb, dec.matcap.disk)
    record_property(f"psnr_demo_{size}", psnr)
    assert psnr >= 40.0


@pytest.mark.realset
@pytest.mark.parametrize(
    "name", ["blender53_basic_side.exr", "imp_basic_2.png", "wf_mcap_shaded_gloss_with_rim.png"]
)
def test_sphere_reproduces_real_inputs(ctx, tmp_path, real_matcaps, name, record_property):
    dec = decompose(ctx, read_matcap(real_matcaps / name))
    write_outputs(dec, tmp_path, "m")
    psnr = _reproduce(ctx, tmp_path / "m.json", dec.matcap.rgb, dec.matcap.disk)
    record_property(f"psnr_{name}", psnr)
    assert psnr >= 40.0


def test_bad_normals_raise(ctx):
    app = random_appearance(0)
    with pytest.raises(ValueError, match="normals must be"):
        render_normals(ctx, app, np.zeros((4, 4)), None)
    with pytest.raises(ValueError, match="mask shape"):
        render_normals(ctx, app, np.ones((4, 4, 3)), np.ones((3, 3), bool))
    with pytest.raises(ValueError, match="size"):
        render_sphere(ctx, app, 0)


@pytest.fixture
def demo_sidecar(ctx, tmp_path):
    rgb = demo_matcap(96)
    write_outputs(decompose(ctx, matcap_from_array(rgb)), tmp_path, "demo")
    return tmp_path / "demo.json", rgb


def test_cli_render_sphere_png_and_exr(ctx, demo_sidecar, tmp_path):
    sidecar, rgb = demo_sidecar
    with pytest.raises(SystemExit) as ex:
        main(["render", str(sidecar), "-o", str(tmp_path / "a.exr")])
    assert ex.value.code == 0
    image, _ = read_exr(tmp_path / "a.exr")
    assert image.shape == (96, 96, 4)
    disk = Disk.inscribed(96, 96)
    assert psnr_srgb(image, rgb, inner_disk(disk)) > 40
    with pytest.raises(SystemExit) as ex:
        main(
            [
                "render",
                str(sidecar),
                "-o",
                str(tmp_path / "b.png"),
                "--size",
                "64",
                "--rotate",
                "y=90",
                "--rotate",
                "y=-90",
            ]
        )
    assert ex.value.code == 0
    png = read_matcap(tmp_path / "b.png")
    assert png.rgb.shape == (64, 64, 3) and png.alpha is not None
    # y=90 then y=-90 is no rotation
    direct = render_sphere(ctx, Appearance.load(sidecar), 64)
    inside = png.alpha > 0.5
    assert np.abs(png.rgb[inside] - np.clip(direct[inside, :3], 0, 1)).max() < 0.01


def test_cli_render_edits_mesh_and_errors(ctx, demo_sidecar, tmp_path, capsys):
    sidecar, _ = demo_sidecar
    edits = tmp_path / "e.json"
    edits.write_text(json.dumps([{"op": "color", "component": "low", "hue": 120}]))
    with pytest.raises(SystemExit) as ex:
        main(
            [
                "render",
                str(sidecar),
                "-o",
                str(tmp_path / "m.png"),
                "--mesh",
                "demo:blob",
                "--size",
                "64",
                "--edit",
                str(edits),
                "--save-as",
                str(tmp_path / "out" / "ed.json"),
            ]
        )
    assert ex.value.code == 0
    saved = Appearance.load(tmp_path / "out" / "ed.json")
    original = Appearance.load(sidecar)
    assert not np.allclose(saved.low.base_color, original.low.base_color)
    edits.write_text(json.dumps([{"op": "rotate", "axis": "w", "degrees": 3}]))
    with pytest.raises(SystemExit) as ex:
        main(["render", str(sidecar), "-o", str(tmp_path / "x.png"), "--edit", str(edits)])
    assert ex.value.code == 2
    assert "edit 1 (rotate): field 'axis'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as ex:
        main(["render", str(sidecar), "-o", str(tmp_path / "x.png"), "--rotate", "y"])
    assert ex.value.code == 2
