"""The whole decomposition of one MatCap: files, header attributes, sidecar, known answers."""

from __future__ import annotations

import json

import jsonschema
import numpy as np
import pytest
from helpers import STAGES

from clmatcap.conventions import Disk, disk_mask
from clmatcap.decompose.paraboloid import unwarp_reference
from clmatcap.decompose.pipeline import Settings, decompose, matcap_from_array, write_outputs
from clmatcap.format.sidecar import SCHEMA_ID, read_sidecar, schema
from clmatcap.io.images import read_exr, write_exr
from clmatcap.validation.synth import demo_components


@pytest.fixture(scope="module")
def demo():
    return demo_components(128)


@pytest.fixture(scope="module")
def demo_decomposition(ctx, demo):
    return decompose(ctx, matcap_from_array(demo["image"], name="demo"))


def test_components_add_up_and_match_the_known_split(demo, demo_decomposition):
    dec = demo_decomposition
    mask = disk_mask(demo["disk"])
    low, high = dec.low.image, dec.high.image
    assert (low >= 0).all() and (high >= 0).all()
    np.testing.assert_allclose((low + high)[mask], demo["image"][mask], atol=1e-6)
    # The opening recovers the forward model's diffuse part closely (it is smooth).
    err = np.abs(low[mask] - demo["low"][mask]).mean() / demo["image"][mask].mean()
    assert err < 0.05


def test_high_component_parameters_match_the_forward_model(demo, demo_decomposition):
    truth = demo["params"]["high"]
    est = demo_decomposition.high.estimate
    assert est.nu == pytest.approx(truth["nu"], rel=0.15)
    assert est.mu == pytest.approx(truth["mu"], abs=0.01)
    # α0 is the colour at the brightest pixel: the key light is white, so it is
    # the specular colour up to the lobe's value there (≤ 1).
    ratio = np.asarray(est.base_color) / np.asarray(truth["base_color"])
    assert np.allclose(ratio, ratio[0], rtol=0.02) and 0.9 <= ratio[0] <= 1.05


def test_low_component_parameters_match_the_forward_model(demo, demo_decomposition):
    # The demo's diffuse lobe is wider than any window: the forward-model fit measures it.
    truth = demo["params"]["low"]
    est = demo_decomposition.low.estimate
    assert est.mu == pytest.approx(truth["mu"], abs=0.05)
    assert est.nu == pytest.approx(truth["nu"], rel=0.1)
    assert demo_decomposition.low.fit is not None and demo_decomposition.low.fit.residual < 1e-3


def test_maps_are_the_unwarped_white_balanced_components(ctx, demo, demo_decomposition):
    dec = demo_decomposition
    for comp in dec.components:
        ref, known = unwarp_reference(
            comp.balanced, demo["disk"], mu=comp.estimate.mu, size=dec.size, untrusted=dec.untrusted
        )
        assert comp.pmap.shape == (dec.size, 2 * dec.size, 3)
        np.testing.assert_array_equal(comp.known, known)
        # where the MatCap sees, the map is its unwarp; elsewhere it is filled
        np.testing.assert_allclose(comp.pmap[known], ref[known], atol=2e-4)
        assert np.isfinite(comp.pmap).all() and (comp.pmap >= 0).all()


def test_files_headers_and_sidecar(tmp_path, demo_decomposition):
    sidecar = write_outputs(demo_decomposition, tmp_path, "demo", keep_layers=True)
    jsonschema.validate(sidecar, schema())
    on_disk = read_sidecar(tmp_path / "demo.json")
    assert on_disk == json.loads(json.dumps(sidecar))
    assert on_disk["schema"] == SCHEMA_ID
    size = on_disk["paraboloid"]["size"]
    assert size == 128 and on_disk["paraboloid"]["width"] == 256
    assert set(on_disk["timings_s"]) >= STAGES
    for name in ("low", "high"):
        comp = on_disk["components"][name]
        pixels, attrs = read_exr(tmp_path / comp["file"])
        assert pixels.shape == (size, 2 * size, 3)
        assert attrs["channels"] == ["R", "G", "B"]
        assert attrs["compression"] == "zip"
        assert attrs["clmatcap:component"] == name
        assert attrs["clmatcap:layout"] == "dual-paraboloid front-left back-right"
        assert attrs["clmatcap:size"] == size
        assert attrs["clmatcap:mu"] == pytest.approx(comp["mu"], rel=1e-6)
        assert list(attrs["clmatcap:base_color"]) == pytest.approx(comp["base_color"], rel=1e-6)
        expected = getattr(demo_decomposition, name).pmap
        np.testing.assert_allclose(pixels, expected, rtol=1e-3, atol=1e-4)  # half floats
        for extra in ("matcap", "balanced"):
            assert (tmp_path / f"demo.{name}.{extra}.exr").is_file()
    assert not list(tmp_path.glob(".*tmp"))


def test_layered_exr_uses_the_artists_split(ctx, tmp_path, demo):
    path = tmp_path / "layered.exr"
    channels = ("diffuse.R", "diffuse.G", "diffuse.B", "specular.R", "specular.G", "specular.B")
    write_exr(
        path, np.concatenate([demo["low"], demo["high"]], axis=2), channels=channels, pixel_type="float"
    )
    dec = decompose(ctx, path)
    assert dec.low.origin == dec.high.origin == "layer"
    np.testing.assert_allclose(dec.low.image, demo["low"], atol=1e-7)
    np.testing.assert_allclose(dec.high.image, demo["high"], atol=1e-7)
    forced = decompose(ctx, path, settings=Settings(separate=True))
    assert forced.low.origin == "opening"
    assert not np.allclose(forced.low.image, demo["low"])


def test_zero_component_stays_zero(ctx):
    # A highlight-only MatCap on black (like an additive "LightCap"): its
    # opening is zero, so the low component is black with α0 = 0.
    size = 64
    disk = Disk.inscribed(size, size)
    rgb = np.zeros((size, size, 3), np.float32)
    rgb[20:24, 30:34] = 1.0
    dec = decompose(ctx, matcap_from_array(rgb, disk=disk))
    assert dec.low.estimate.base_color == (0.0, 0.0, 0.0)
    assert "zero_component" in dec.low.estimate.warnings
    assert not dec.low.pmap.any()
    assert dec.high.pmap.max() > 0


def test_settings_are_validated():
    with pytest.raises(ValueError, match="opening"):
        Settings(opening="fast")
    with pytest.raises(ValueError, match="paraboloid size"):
        Settings(paraboloid_size=4)


def test_given_size_and_roi(ctx, demo):
    box = (80, 40, 86, 46)
    dec = decompose(
        ctx, matcap_from_array(demo["image"]), settings=Settings(paraboloid_size=64, rois_high=(box,))
    )
    assert dec.size == 64 and dec.high.pmap.shape == (64, 128, 3)
    assert dec.high.estimate.rois == [list(box)] and not dec.high.estimate.auto_roi
    assert dec.low.estimate.auto_roi


def test_a_channel_dark_at_the_brightest_pixel_is_not_lost(ctx):
    # An iridescent highlight: the brightest pixel has no blue, another one is blue.
    size = 64
    disk = Disk.inscribed(size, size)
    rgb = np.zeros((size, size, 3), np.float32)
    rgb[20:23, 20:23] = (1.0, 0.9, 0.0)
    rgb[40:43, 36:39] = (0.0, 0.2, 0.8)
    dec = decompose(ctx, matcap_from_array(rgb, disk=disk))
    alpha0 = dec.high.estimate.base_color
    assert alpha0[2] == pytest.approx(0.8, rel=1e-6)
    assert "base_color_channel_from_max" in dec.high.estimate.warnings
    mask = disk_mask(disk)
    recon = dec.high.balanced * np.asarray(alpha0, np.float32)
    np.testing.assert_allclose(recon[mask], dec.high.image[mask], atol=1e-6)
