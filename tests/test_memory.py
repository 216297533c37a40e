"""Bounded memory for big MatCaps: components one at a time above a size, no full-size copies.

The path taken for big maps is forced here at a small size (the threshold
patched to 0) and must give exactly the maps of the side-by-side path.
"""

from __future__ import annotations

import numpy as np
import pytest

import clmatcap.decompose.pipeline as pipeline
from clmatcap.decompose.pipeline import decompose, matcap_from_array
from clmatcap.io.images import _finite_peak, read_exr, write_exr
from clmatcap.validation.synth import demo_components


@pytest.fixture(scope="module")
def demo():
    return demo_components(96)


def _decompose(ctx, demo, monkeypatch, threshold):
    monkeypatch.setattr(pipeline, "SERIAL_MAP_TEXELS", threshold)
    return decompose(ctx, matcap_from_array(demo["image"], name="demo"))


def test_big_maps_are_made_one_component_at_a_time_with_the_same_result(ctx, demo, monkeypatch):
    parallel = _decompose(ctx, demo, monkeypatch, 1 << 40)

    class NoPool:
        def __init__(self, *args, **kwargs):
            raise AssertionError("big maps must not be made side by side")

    monkeypatch.setattr(pipeline, "ThreadPoolExecutor", NoPool)
    serial = _decompose(ctx, demo, monkeypatch, 0)
    for a, b in zip(parallel.components, serial.components, strict=True):
        assert a.name == b.name
        np.testing.assert_array_equal(a.pmap, b.pmap)
        np.testing.assert_array_equal(a.known, b.known)
    assert serial.timings_s["unwarp"] > 0 and serial.timings_s["inpaint"] > 0


def test_balanced_is_the_component_over_its_base_colour_and_not_held(ctx, demo, monkeypatch):
    dec = _decompose(ctx, demo, monkeypatch, 1 << 40)
    assert "balanced" not in vars(dec.high)  # derived on access, not a stored full-size array
    alpha0 = np.asarray(dec.high.estimate.base_color, np.float32)
    np.testing.assert_array_equal(dec.high.balanced, (dec.high.image / alpha0).astype(np.float32))
    assert dec.high.balanced.dtype == np.float32


def test_white_balance_zeroes_channels_without_base_colour():
    rng = np.random.default_rng(3)
    image = rng.random((5, 7, 3), dtype=np.float32)
    alpha0 = (0.5, 0.0, 0.25)
    out = pipeline._white_balance(image, alpha0)
    safe = np.array([0.5, 1.0, 0.25], np.float32)
    expected = np.where(np.array(alpha0) > 0, image / safe, 0.0).astype(np.float32)
    np.testing.assert_array_equal(out, expected)
    assert out.dtype == np.float32 and not np.shares_memory(out, image)


def test_finite_peak_is_the_largest_magnitude_of_finite_values():
    a = np.zeros((37, 5, 3), np.float32)
    a[36, 4, 2] = -7.5
    a[20, 0, 1] = 3.0
    assert _finite_peak(a) == (True, 7.5)
    a[36, 4, 2] = 2.0
    assert _finite_peak(a) == (True, 3.0)
    assert _finite_peak(np.full((2, 2, 3), -0.0, np.float32)) == (True, 0.0)
    assert _finite_peak(np.zeros((0, 4, 3), np.float32)) == (True, 0.0)
    for bad in (np.nan, np.inf, -np.inf):
        a[35, 1, 0] = bad
        assert _finite_peak(a)[0] is False


def test_write_exr_still_refuses_non_finite_and_clips_half(tmp_path):
    a = np.ones((4, 4, 3), np.float32)
    a[3, 3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN or infinite"):
        write_exr(tmp_path / "bad.exr", a)
    a[3, 3, 1] = 1e6
    write_exr(tmp_path / "big.exr", a)
    assert float(read_exr(tmp_path / "big.exr")[0].max()) == 65504.0


def test_write_exr_makes_no_full_size_copy_of_the_image(tmp_path):
    import tracemalloc

    a = np.random.default_rng(1).random((512, 1024, 3), dtype=np.float32)  # 6 MB
    tracemalloc.start()
    try:
        write_exr(tmp_path / "map.exr", a)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # The finite and half-range checks are reductions: a full-size |a| or isfinite(a) would be 6 / 1.5 MB.
    assert peak < a.nbytes // 4
    np.testing.assert_array_equal(read_exr(tmp_path / "map.exr")[0], a.astype(np.float16).astype(np.float32))


def test_big_layouts_are_not_kept_and_separate_the_same(ctx, demo, monkeypatch):
    import clmatcap.decompose.blocks as blocks
    from clmatcap.decompose import separate as sep

    disk = demo["disk"]
    kept = sep.separate(ctx, demo["image"], disk)
    assert blocks.disk_geometry(disk) is blocks.disk_geometry(disk)
    monkeypatch.setattr(blocks, "CACHE_MAX_PIXELS", 0)
    assert blocks.disk_geometry(disk) is not blocks.disk_geometry(disk)
    fresh = sep.separate(ctx, demo["image"], disk)
    np.testing.assert_array_equal(kept.low, fresh.low)
    np.testing.assert_array_equal(kept.high, fresh.high)
    assert sep._morphology(ctx)._geometry_key is None  # its device copies went with it
