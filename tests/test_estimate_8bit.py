"""Variance estimation on 8-bit inputs and on user boxes wider than the feature (paper §3.3, Fig. 5).

The Fig. 5 primitives of tests/test_estimate.py, each written to an 8-bit
sRGB image in memory (:func:`clmatcap.validation.synth.quantize_srgb8`: what reading an
8-bit PNG gives) and measured in user boxes 4x wider than the tight 5 x 5
ones, up to 64 x 64 pixels, with the signal given (R for blobs, R' for edges)
and with ``signal="auto"``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import FIG5

from clmatcap.decompose.estimate import estimate_component
from clmatcap.io.images import srgb_decode, srgb_encode
from clmatcap.validation.synth import Primitive, primitive_matcap, quantize_srgb8

SIZES = (128, 256, 512)

_cache: dict[tuple[int, int], tuple[np.ndarray, object, Primitive]] = {}


def _fig5_8bit(size: int, k: int):
    """The k-th Fig. 5 primitive at ``size`` px, quantised to 8-bit sRGB (cached: the tests share them)."""
    key = (size, k)
    if key not in _cache:
        kind, theta, phi, var = FIG5[k]
        prim = Primitive(kind, theta, phi, var, rising=phi > 0)
        img, disk, _ = primitive_matcap(size, prim)
        _cache[key] = (quantize_srgb8(img), disk, prim)
    return _cache[key]


def _wanted(kind: str) -> str:
    return "value" if kind == "blob" else "derivative"


_errors_cache: dict[tuple[int, int, str, int], list[float]] = {}


def _errors(ctx, size: int, width: int, signal: str, *, shift: int = 0) -> list[float]:
    """|ν / truth - 1| of the nine primitives in ``width``-pixel boxes (the feature ``shift`` px off)."""
    key = (size, width, signal, shift)
    if key not in _errors_cache:
        _errors_cache[key] = _measure(ctx, size, width, signal, shift)
    return _errors_cache[key]


def _measure(ctx, size: int, width: int, signal: str, shift: int) -> list[float]:
    errs = []
    for k, (kind, _, _, var) in enumerate(FIG5):
        img, disk, prim = _fig5_8bit(size, k)
        x0, y0, x1, y1 = prim.box(disk, width, clip=False)
        box = [max(0, x0 + shift), max(0, y0 + shift), min(size, x1 + shift), min(size, y1 + shift)]
        est = estimate_component(
            ctx, img, disk, rois=[box], signal=_wanted(kind) if signal == "given" else signal
        )
        assert est.signal == _wanted(kind), (size, width, signal, kind, var)
        errs.append(abs(est.nu / var - 1.0))
    return errs


# --- the 8-bit copy ---------------------------------------------------------------


def test_quantize_srgb8_is_an_8bit_file(tmp_path):
    rng = np.random.default_rng(5)
    lin = rng.random((9, 7, 3)).astype(np.float32) * 1.2 - 0.1  # out-of-range values are clipped
    q = quantize_srgb8(lin)
    assert q.dtype == np.float32 and q.shape == lin.shape
    codes = np.rint(srgb_encode(q) * 255.0)
    np.testing.assert_allclose(srgb_decode(codes / 255.0), q, rtol=1e-6, atol=1e-7)  # on the lattice
    np.testing.assert_array_equal(quantize_srgb8(q), q)  # idempotent
    # the same codes as an 8-bit PNG written by clmatcap.io.images.write_image
    oiio = pytest.importorskip("OpenImageIO")
    from clmatcap.io.images import write_image

    path = tmp_path / "q.png"
    write_image(path, lin)
    inp = oiio.ImageInput.open(str(path))
    try:
        png = inp.read_image(0, 0, 0, 3, oiio.UINT8)
    finally:
        inp.close()
    np.testing.assert_array_equal(np.asarray(png).reshape(codes.shape), codes.astype(np.uint8))


def test_primitive_box():
    img, disk, _ = primitive_matcap(64, Primitive("blob", 0.5, 1.0, 0.01))
    prim = Primitive("blob", 0.5, 1.0, 0.01)
    assert prim.box(disk, 5) == prim.roi(disk)
    x0, y0, x1, y1 = prim.box(disk, 20)
    assert (x1 - x0, y1 - y0) == (20, 20)
    x, y = prim.centre_pixel(disk)
    assert x0 + 10 == math.floor(x) and y0 + 10 == math.floor(y)
    big = prim.box(disk, 200)
    assert big == [0, 0, 64, 64]
    with pytest.raises(ValueError):
        prim.box(disk, 0)


# --- Fig. 5 on 8-bit files ------------------------------------------------------------


@pytest.mark.parametrize("size", SIZES)
def test_fig5_8bit_tight_boxes(ctx, size):
    errs = _errors(ctx, size, 5, "given")
    assert np.median(errs) <= 0.05 and max(errs) <= 0.15, (size, errs)


@pytest.mark.parametrize("size", SIZES)
@pytest.mark.parametrize("width, signal", [(20, "given"), (21, "given"), (20, "auto"), (21, "auto")])
def test_fig5_8bit_boxes_four_times_wider(ctx, size, width, signal):
    errs = _errors(ctx, size, width, signal)
    assert np.median(errs) <= 0.05, (size, width, signal, errs)
    assert max(errs) <= 0.15, (size, width, signal, errs)


@pytest.mark.parametrize("size, signal", [(128, "given"), (128, "auto"), (256, "auto"), (512, "auto")])
def test_fig5_8bit_64px_boxes(ctx, size, signal):
    # at 128 px a 64 x 64 box is a quarter of the image, cut by the image's edge.  With
    # the right signal chosen (asserted), "auto" reads the same picks as the given signal.
    errs = _errors(ctx, size, 64, signal)
    assert np.median(errs) <= 0.05, (size, signal, errs)
    assert max(errs) <= 0.15, (size, signal, errs)
    # no worse than the tight box by more than noise
    tight = _errors(ctx, size, 5, "given")
    assert max(abs(a - b) for a, b in zip(errs, tight)) <= 0.05, (errs, tight)


def test_result_does_not_degrade_as_the_box_grows(ctx):
    # the old rule's worst cases: wide edges at 256 and 512 px, 58-80 % low even in 5 x 5 boxes
    for size, k in ((256, 7), (256, 8), (512, 7)):
        img, disk, prim = _fig5_8bit(size, k)
        nus = [
            estimate_component(ctx, img, disk, rois=[prim.box(disk, w)], signal="derivative").nu
            for w in (5, 11, 21, 41, 64)
        ]
        assert max(abs(nu / prim.variance - 1.0) for nu in nus) <= 0.05, (size, k, nus)


@pytest.mark.parametrize("size", [128, 256])
def test_auto_signal_box_off_the_feature_does_not_collapse(ctx, size):
    # a box that holds the feature a third of its width off its centre: with the
    # old per-pixel choice, flank pixels of the blob answered on R' (about half the variance)
    errs = _errors(ctx, size, 21, "auto", shift=7)
    assert max(errs) <= 0.05, errs
    img, disk, prim = _fig5_8bit(size, 1)  # the blob of variance 0.01 near the rim
    for shift in (-7, 7):
        x0, y0, x1, y1 = prim.box(disk, 21)
        est = estimate_component(
            ctx, img, disk, rois=[[x0 + shift, y0 + shift, x1 + shift, y1 + shift]], signal="auto"
        )
        assert est.signal == "value" and abs(est.nu / prim.variance - 1.0) <= 0.05


def test_box_picks_are_reported(ctx):
    img, disk, prim = _fig5_8bit(256, 7)
    est = estimate_component(ctx, img, disk, rois=[prim.box(disk, 21), prim.box(disk, 5)], signal="auto")
    assert len(est.box_picks) == 2 and all(bp is not None for bp in est.box_picks)
    best = min(est.box_picks, key=lambda bp: bp.pick.variance)
    assert est.nu == best.pick.variance and est.best_pixel == best.pixel and est.epsilon == best.pick.epsilon
    for b, bp in enumerate(est.box_picks):
        assert bp.signal == "derivative"
        assert np.all(est.pixel_roi[bp.reliable] == b) and bp.pixel in bp.reliable
        # the lower median of the box's reliable picks
        v = sorted(est.picks["derivative"][m].variance for m in bp.reliable)
        assert bp.pick.variance == v[(len(v) - 1) // 2]
