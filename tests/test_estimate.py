"""Filter-parameter estimation (paper §3): signature kernel vs numpy, Fig. 4 analysis, Fig. 5, ROIs."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pyopencl as cl
import pytest
from helpers import FIG5

from clmatcap.conventions import Disk, disk_mask, luminance, mu_of_nu, normal_to_pixel, unwarp
from clmatcap.decompose import signatures
from clmatcap.decompose.estimate import NU_FALLBACK, ComponentEstimate, base_color, estimate_component
from clmatcap.decompose.rois import SATURATION_LEVEL, find_roi_candidates, noise_level
from clmatcap.decompose.signatures import (
    DERIV_BALANCE_MIN,
    SIGNALS,
    _corrected,
    analyse_signature,
    analysis_ceiling,
    analysis_floor,
    compute_signatures,
    signature_program,
    signatures_reference,
    window_ladder,
)
from clmatcap.opencl.device import kernel_dir
from clmatcap.validation.synth import Primitive, demo_components, primitive_matcap


def _rel_err(nu: float, truth: float) -> float:
    return abs(nu / truth - 1.0)


# --- window ladder and Eq. 6 -------------------------------------------------


def test_window_ladder_is_geometric_up_to_half_pi():
    eps = window_ladder()
    assert eps[-1] == pytest.approx(math.pi / 2)
    ratios = eps[1:] / eps[:-1]
    np.testing.assert_allclose(ratios, ratios[0], rtol=1e-12)
    assert ratios[0] > 1.0
    with pytest.raises(ValueError):
        window_ladder(1)
    with pytest.raises(ValueError):
        window_ladder(8, smallest=2.0)


def test_eq6_undoes_the_product_of_gaussians():
    # a Gaussian of variance s2 windowed by one of variance w2 has variance s2 w2 / (s2 + w2)
    s2 = np.array([0.001, 0.01, 0.1, 0.3])
    w2 = np.array([0.3, 0.05, 0.2, 0.274])
    windowed = s2 * w2 / (s2 + w2)
    np.testing.assert_allclose(_corrected(windowed, w2), s2, rtol=1e-12)
    # no variance when the windowed signal is as wide as the window or wider
    assert np.isnan(_corrected(np.array([0.3]), np.array([0.3])))[0]
    assert np.isnan(_corrected(np.array([-0.1]), np.array([0.3])))[0]


# --- kernel vs numpy reference ----------------------------------------------


def _test_image(size=64):
    img, disk, _ = primitive_matcap(
        size,
        [Primitive("blob", 0.6, 0.4, 0.02), Primitive("edge", -0.5, 2.0, 0.01, rising=False)],
        background=0.05,
    )
    rng = np.random.default_rng(3)
    img = img + (rng.random(img.shape) * 0.01).astype(np.float32)
    return luminance(img).astype(np.float32), disk


def test_signature_kernel_matches_numpy_reference(ctx):
    lum, disk = _test_image(64)
    # centre, pole, near the rim, on the features, and one pixel outside the disk
    pixels = np.array(
        [[32, 32], [31, 31], [40, 20], [3, 30], [60, 33], [20, 50], [45, 25], [12, 12], [50, 47], [0, 0]]
    )
    dev = compute_signatures(ctx, lum, disk, pixels)
    ref = signatures_reference(lum, disk, pixels)
    var_w = (dev.epsilons / 3.0) ** 2
    for name in ("value", "derivative", "value_windowed", "derivative_windowed", "balance"):
        a, b = getattr(dev, name), getattr(ref, name)
        assert a.shape == b.shape == (len(pixels), dev.epsilons.size)
        mismatch = np.isfinite(a) != np.isfinite(b)
        if mismatch.any():
            # only where the reference sits on a validity threshold
            borderline = (
                (np.abs(ref.balance - DERIV_BALANCE_MIN) < 1e-3)
                | (np.abs(ref.value_windowed / var_w - 1.0) < 1e-3)
                | (np.abs(ref.derivative_windowed / var_w - 1.0) < 1e-3)
            )
            assert np.all(borderline[mismatch]), name
        both = np.isfinite(a) & np.isfinite(b)
        assert both.sum() > 50, name
        if name == "balance":
            assert np.max(np.abs(a[both] - b[both])) <= 2e-4
        elif name.endswith("windowed"):
            # Var[R_eps] as a fraction of the window's variance
            assert np.max(np.abs(a - b)[both] / np.broadcast_to(var_w, a.shape)[both]) <= 2e-5, name
        else:
            # Eq. 6 amplifies errors where Var[R_eps] nears Var[W]; compare where it is well conditioned
            win = ref.value_windowed if name == "value" else ref.derivative_windowed
            ok = both & (win / var_w < 0.8)
            assert ok.sum() > 30
            assert np.max(np.abs(a - b)[ok] / np.broadcast_to(var_w, a.shape)[ok]) <= 1e-4, name
    assert np.all(np.isnan(dev.value[-1])) and np.all(np.isnan(dev.derivative[-1]))


def test_signature_kernel_extra_rows_match_numpy_reference(ctx):
    # variation h sum W |R'| and the centroids of W R and of the dominant part of W R'
    lum, disk = _test_image(64)
    pixels = np.array([[32, 32], [40, 20], [3, 30], [60, 33], [20, 50], [45, 25], [12, 12], [50, 47], [0, 0]])
    dev = compute_signatures(ctx, lum, disk, pixels)
    ref = signatures_reference(lum, disk, pixels)
    for name, valid in (("variation", None), ("value_centre", "value"), ("derivative_centre", "derivative")):
        a, b = getattr(dev, name), getattr(ref, name)
        assert a.shape == b.shape == (len(pixels), dev.epsilons.size)
        if valid is not None:
            # defined exactly where the variance is
            np.testing.assert_array_equal(np.isfinite(a), np.isfinite(getattr(dev, valid)))
            np.testing.assert_array_equal(np.isfinite(b), np.isfinite(getattr(ref, valid)))
        both = np.isfinite(a) & np.isfinite(b)
        assert both.sum() > 30, name
        if name == "variation":
            assert np.max(np.abs(a - b)[both]) <= 1e-4 * max(1.0, float(np.max(np.abs(b[both]))))
        else:
            # radians along θ, relative to the window's half-width
            scale = np.broadcast_to(dev.epsilons, a.shape)[both]
            assert np.max(np.abs(a - b)[both] / scale) <= 1e-4, name
    assert np.all(np.isnan(dev.value_centre[-1])) and np.all(np.isnan(dev.variation[-1]))
    # on a centred edge the derivative's centroid is near 0, and its variation is the rise
    img, disk, _ = primitive_matcap(128, Primitive("edge", 0.6, 0.0, 0.01, amplitude=0.5))
    x, y = Primitive("edge", 0.6, 0.0, 0.01).centre_pixel(disk)
    sig = compute_signatures(ctx, luminance(img).astype(np.float32), disk, [[int(x), int(y)]])
    k = int(np.searchsorted(sig.epsilons, 0.5))
    assert abs(sig.derivative_centre[0, k]) < 0.02
    assert sig.variation[0, -1] == pytest.approx(0.5, rel=0.05)


def test_signature_kernel_takes_its_constants_from_python(ctx):
    """signatures.cl has no defaults of its own: built without the Python constants it fails."""
    source = (kernel_dir() / "signatures.cl").read_text(encoding="utf-8")
    with pytest.raises(cl.Error, match="DMIN_SAMPLES"):
        cl.Program(ctx, source).build(options=[f"-I{kernel_dir()}"])
    program = signature_program(ctx)
    assert program.get_info(cl.program_info.KERNEL_NAMES) == "signatures"


def test_min_samples_reaches_the_kernel(ctx, monkeypatch):
    """The kernel reads MIN_SAMPLES from the Python module: raising it there empties short windows."""
    lum, disk = _test_image(64)
    pixels = np.array([[32, 32], [40, 20], [20, 50], [45, 25]])
    base = compute_signatures(ctx, lum, disk, pixels)
    monkeypatch.setattr(signatures, "MIN_SAMPLES", 41)
    fewer = compute_signatures(ctx, lum, disk, pixels)
    ref = signatures_reference(lum, disk, pixels)  # the reference reads the patched constant too
    assert np.isnan(fewer.value).sum() > np.isnan(base.value).sum()
    np.testing.assert_array_equal(np.isnan(fewer.value), np.isnan(ref.value))


def test_signatures_of_no_pixels(ctx):
    lum, disk = _test_image(32)
    sig = compute_signatures(ctx, lum, disk, np.zeros((0, 2), int))
    assert sig.value.shape == (0, sig.epsilons.size)


def test_signature_inputs_are_checked(ctx):
    lum, disk = _test_image(32)
    with pytest.raises(ValueError, match="outside"):
        compute_signatures(ctx, lum, disk, [[40, 3]])
    with pytest.raises(ValueError, match="shape"):
        compute_signatures(ctx, lum, disk, [1, 2, 3])
    with pytest.raises(ValueError, match="match"):
        compute_signatures(ctx, lum[:, :10], disk, [[3, 3]])


# --- Fig. 4 analysis ---------------------------------------------------------


def _curves():
    eps = window_ladder()
    u = np.log(eps / 0.1)
    rise = 1.0 / (1.0 + np.exp(-2.5 * u))  # the initial increase, settling at 1
    return eps, u, rise


def test_analysis_widest_window_when_no_second_inflection():
    eps, u, rise = _curves()
    pick = analyse_signature(rise, np.zeros_like(eps), eps, floor=0.03, signal="value")
    assert pick.case == "widest" and pick.index == eps.size - 1
    assert pick.epsilon == pytest.approx(math.pi / 2)
    assert pick.variance == pytest.approx(rise[-1])


def test_analysis_second_inflection_when_the_curve_rises_again():
    eps, u, rise = _curves()
    v = rise + 0.5 * np.exp(3.0 * (u - np.log(1.0 / 0.1)))  # neighbours enter near ε = 1
    pick = analyse_signature(v, np.zeros_like(eps), eps, floor=0.03, signal="value")
    assert pick.case == "inflection"
    assert 0.25 < pick.epsilon < 1.0
    assert pick.variance == pytest.approx(1.0, rel=0.05)


def test_analysis_next_minimum_after_an_overshoot():
    eps, u, rise = _curves()
    bump = 0.3 * np.exp(-((u - np.log(0.3 / 0.1)) ** 2) / 0.3)  # overshoot near ε = 0.3
    v = rise + bump + 0.5 * np.exp(3.0 * (u - np.log(1.2 / 0.1)))
    pick = analyse_signature(v, np.zeros_like(eps), eps, floor=0.03, signal="value")
    assert pick.case == "minimum"
    k = pick.index
    assert v[k] <= v[k - 1] and v[k] <= v[k + 1]
    assert pick.epsilon > 0.3


def test_analysis_discards_degenerate_signatures():
    eps, u, rise = _curves()
    neg = -rise
    assert analyse_signature(neg, np.zeros_like(eps), eps, floor=0.03, signal="value") is None
    nan = np.full(eps.size, np.nan)
    assert analyse_signature(nan, np.zeros_like(eps), eps, floor=0.03, signal="value") is None
    # a curve still climbing steeply where it stops never settled (a flat signal: 36 (ε/3)²)
    steep = 4.0 * eps**2
    assert analyse_signature(steep, np.zeros_like(eps), eps, floor=0.03, signal="value") is None


def test_analysis_feature_tests():
    eps, u, rise = _curves()
    # the value needs both flanks of a peak in the window
    assert analyse_signature(rise, np.ones_like(eps), eps, floor=0.03, signal="value") is None
    assert analyse_signature(rise, np.ones_like(eps), eps, floor=0.03, signal="derivative") is not None
    assert analyse_signature(rise, np.zeros_like(eps), eps, floor=0.03, signal="derivative") is None
    with pytest.raises(ValueError):
        analyse_signature(rise, np.zeros_like(eps), eps, floor=0.03, signal="both")


def test_analysis_condition_rejects_plateaus_narrower_than_the_feature():
    eps = window_ladder()
    u = np.log(eps)
    nu = 0.01

    def step(centre):
        return 1.0 / (1.0 + np.exp(-6.0 * (u - math.log(centre))))

    # the initial increase of an 8-bit R' of one or two code steps: a shelf at 0.3 ν around
    # ε = 0.06, where the window's own variance (ε/3)² is 7 times smaller, then the true ν
    v = nu * (0.3 * step(0.035) + 0.7 * step(0.25))
    k_shelf = int(np.argmin(np.abs(eps - 0.06)))
    assert v[k_shelf] > 3.0 * (eps[k_shelf] / 3.0) ** 2
    free = analyse_signature(v, np.ones_like(eps), eps, floor=0.025, signal="derivative")
    cond = analyse_signature(v, np.ones_like(eps), eps, floor=0.025, signal="derivative", condition=3.0)
    assert free.variance < 0.5 * nu  # the shelf is taken for the second inflection
    assert cond.variance == pytest.approx(nu, rel=0.02)
    assert cond.variance <= 3.0 * (cond.epsilon / 3.0) ** 2
    # a curve whose plateau is well conditioned is analysed the same either way
    clean = nu * step(0.25)
    a = analyse_signature(clean, np.ones_like(eps), eps, floor=0.025, signal="derivative")
    b = analyse_signature(clean, np.ones_like(eps), eps, floor=0.025, signal="derivative", condition=3.0)
    assert a == b and a.variance == pytest.approx(nu, rel=0.02)


def test_analysis_floor_and_ceiling():
    disk = Disk.inscribed(256, 256)
    assert analysis_floor(disk) == pytest.approx(6.0 / 128)
    assert analysis_ceiling(disk, (128, 128)) == pytest.approx(math.pi / 2)
    assert analysis_ceiling(disk, (250, 128)) < 0.5
    eps, u, rise = _curves()
    pick = analyse_signature(rise, np.zeros_like(eps), eps, floor=0.03, ceiling=0.5, signal="value")
    assert pick.epsilon <= 0.5


def _random_signatures(rng, eps, count):
    """Curves of every shape Fig. 4 meets: initial rises, second rises, overshoots, shelves, noise,
    8-bit steps, NaN and negative entries, and their balances."""
    u = np.log(eps)
    rows = []
    for _ in range(count):
        v = 10.0 ** rng.uniform(-3, 0.3) / (1.0 + np.exp(-rng.uniform(1, 8) * (u - rng.uniform(-4, 0))))
        if rng.uniform() < 0.6:
            v = v + v[-1] * rng.uniform(0, 1) * np.exp(rng.uniform(1, 4) * (u - rng.uniform(-2, 0.5)))
        if rng.uniform() < 0.4:
            v = v + rng.uniform(0, 0.5) * np.exp(-((u - rng.uniform(-3, 0)) ** 2) / rng.uniform(0.05, 0.5))
        v = v * (1.0 + rng.normal(scale=rng.choice([0.0, 1e-3, 3e-2]), size=v.size))
        if rng.uniform() < 0.3:
            v = np.round(v * 64.0) / 64.0
        if rng.uniform() < 0.2:
            v[rng.integers(0, v.size)] = rng.choice([np.nan, -1.0, 0.0])
        rows.append(v)
    return np.array(rows), rng.uniform(0, 1, size=(count, eps.size))


@pytest.mark.parametrize("signal", signatures.SIGNALS)
@pytest.mark.parametrize("condition", [None, 3.0])
def test_the_compiled_fig4_picks_are_the_numpy_ones(signal, condition):
    """analyse_signatures (compiled) gives analyse_signature's pick on every row: the same index,
    ε, variance and case, or None."""
    rng = np.random.default_rng(len(signal) + int(condition or 0))
    eps = window_ladder()
    variances, balances = _random_signatures(rng, eps, 1500)
    ceilings = rng.uniform(0.2, math.pi / 2, size=1500)
    floor = 0.03
    got = signatures.analyse_signatures(
        variances, balances, eps, floor=floor, signal=signal, ceilings=ceilings, condition=condition
    )
    expected = [
        analyse_signature(v, b, eps, floor=floor, signal=signal, ceiling=c, condition=condition)
        for v, b, c in zip(variances, balances, ceilings)
    ]
    assert got == expected
    cases = {pick.case for pick in expected if pick is not None}
    # the condition leaves few plateaus narrow enough to reach a minimum after them
    assert cases >= ({"inflection", "widest"} if condition else {"minimum", "inflection", "widest"})
    assert None in expected


def test_the_compiled_fig4_picks_take_the_numpy_form_on_an_uneven_ladder():
    rng = np.random.default_rng(5)
    eps = np.sort(rng.uniform(0.01, math.pi / 2, size=40))
    variances, balances = _random_signatures(rng, eps, 50)
    ceilings = np.full(50, math.pi / 2)
    got = signatures.analyse_signatures(
        variances, balances, eps, floor=0.02, signal="value", ceilings=ceilings
    )
    expected = [analyse_signature(v, b, eps, floor=0.02, signal="value") for v, b in zip(variances, balances)]
    assert got == expected and any(pick is not None for pick in expected)
    with pytest.raises(ValueError, match="signal"):
        signatures.analyse_signatures(variances, balances, eps, floor=0.02, signal="both", ceilings=ceilings)


# --- Fig. 5: accuracy on analytic primitives --------------------------------


def test_fig5_accuracy_at_three_resolutions(ctx):
    results = {}
    for size in (128, 256, 512):
        errs = []
        for kind, theta, phi, var in FIG5:
            prim = Primitive(kind, theta, phi, var, rising=phi > 0)
            img, disk, _ = primitive_matcap(size, prim)
            est = estimate_component(
                ctx, img, disk, rois=[prim.roi(disk)], signal="value" if kind == "blob" else "derivative"
            )
            assert est.signal == ("value" if kind == "blob" else "derivative")
            assert not est.auto_roi and est.rois == [prim.roi(disk)]
            results[(size, kind, theta, var)] = est.nu
            errs.append(_rel_err(est.nu, var))
        assert np.median(errs) <= 0.05, (size, errs)
        assert np.max(errs) <= 0.15, (size, errs)
    # independent of resolution
    for kind, theta, _phi, var in FIG5:
        nus = [results[(size, kind, theta, var)] for size in (128, 256, 512)]
        assert (max(nus) - min(nus)) / var <= 0.05, (kind, var, nus)


@pytest.mark.parametrize("size, width", [(128, 21), (256, 21), (512, 21), (256, 64)])
def test_fig5_float_in_wide_boxes(ctx, size, width):
    # user boxes wider than the feature: far-flank and off-feature pixels must not decide ν
    errs = []
    for kind, theta, phi, var in FIG5:
        prim = Primitive(kind, theta, phi, var, rising=phi > 0)
        img, disk, _ = primitive_matcap(size, prim)
        est = estimate_component(ctx, img, disk, rois=[prim.box(disk, width)], signal="auto")
        assert est.signal == ("value" if kind == "blob" else "derivative"), (kind, var)
        bp = est.box_picks[0]
        assert bp.pixel == est.best_pixel and bp.reliable.size >= 5
        errs.append(_rel_err(est.nu, var))
    assert np.median(errs) <= 0.05 and np.max(errs) <= 0.05, (size, width, errs)


def test_several_primitives_in_one_matcap(ctx):
    prims = [
        Primitive("blob", 0.7, 0.3, 0.005),
        Primitive("blob", 0.8, 2.4, 0.02),
        Primitive("edge", 0.75, -1.8, 0.01),
    ]
    img, disk, truth = primitive_matcap(256, prims)
    for prim in truth:
        est = estimate_component(
            ctx, img, disk, rois=[prim.roi(disk)], signal="value" if prim.kind == "blob" else "derivative"
        )
        assert _rel_err(est.nu, prim.variance) <= 0.05


@pytest.mark.parametrize("kind, var", [("blob", 0.005), ("blob", 0.02), ("edge", 0.01), ("edge", 0.05)])
def test_auto_signal_matches_the_feature(ctx, kind, var):
    prim = Primitive(kind, 0.6, 1.0, var)
    img, disk, _ = primitive_matcap(128, prim)
    est = estimate_component(ctx, img, disk, rois=[prim.roi(disk)], signal="auto")
    assert est.signal == ("value" if kind == "blob" else "derivative")
    assert _rel_err(est.nu, var) <= 0.05
    assert est.mu == pytest.approx(mu_of_nu(est.nu))


# --- automatic ROIs ------------------------------------------------------------


@pytest.mark.parametrize("size", [128, 256])
@pytest.mark.parametrize("kind, theta, var", [("blob", 0.7, 0.005), ("blob", 0.8, 0.02), ("edge", 0.8, 0.01)])
def test_auto_roi_on_rings(ctx, size, kind, theta, var):
    # a ring is the same profile along θ at every azimuth: every slice is exact
    prim = Primitive(kind, theta, 0.0, var, ring=True)
    img, disk, _ = primitive_matcap(size, prim)
    est = estimate_component(ctx, img, disk)
    assert est.auto_roi and est.rois
    assert est.signal == ("value" if kind == "blob" else "derivative")
    assert _rel_err(est.nu, var) <= 0.15
    # the boxes sit on the ring
    for x0, y0, x1, y1 in est.rois:
        u = ((x0 + x1) / 2 - disk.cx) / disk.r
        v = (disk.cy - (y0 + y1) / 2) / disk.r
        assert abs(math.asin(min(1.0, math.hypot(u, v))) - theta) <= 3.0 * math.sqrt(var) + 4.0 / disk.r


@pytest.mark.parametrize("size", [128, 256])
def test_auto_roi_on_the_demo_specular(ctx, size):
    demo = demo_components(size)
    disk = demo["disk"]
    truth = demo["params"]["high"]
    est = estimate_component(ctx, demo["high"], disk)
    assert est.auto_roi and est.signal == "value"
    assert _rel_err(est.nu, truth["nu"]) <= 0.05
    # one of the boxes holds the key light's highlight: the normal that warps onto it
    n_key, seen = unwarp(np.asarray(demo["lights"][0].direction), truth["mu"])
    assert seen
    kx, ky = normal_to_pixel(n_key, disk)
    assert any(x0 - 3 <= kx <= x1 + 3 and y0 - 3 <= ky <= y1 + 3 for x0, y0, x1, y1 in est.rois)
    np.testing.assert_allclose(est.base_color, truth["base_color"], rtol=0.01)


def test_auto_roi_avoids_a_clamped_highlight(ctx):
    size = 128
    clamped = Primitive("blob", 0.2, 0.8, 0.01, amplitude=3.0)  # its top is clipped to 1
    other = Primitive("blob", 0.8, 0.0, 0.005, amplitude=0.7, ring=True)
    img, disk, _ = primitive_matcap(size, [clamped, other])
    img = np.minimum(img, 1.0)
    sat = img.max(axis=-1) >= SATURATION_LEVEL
    assert sat.sum() > 20
    est = estimate_component(ctx, img, disk)
    assert est.auto_roi and est.rois
    for x0, y0, x1, y1 in est.rois:
        assert not sat[max(0, y0 - 2) : y1 + 2, max(0, x0 - 2) : x1 + 2].any()
    assert _rel_err(est.nu, other.variance) <= 0.15
    # the same when the mask is given, as for a high-frequency component of a clamped input
    high = img * 0.5
    est2 = estimate_component(ctx, high, disk, saturated=sat)
    for x0, y0, x1, y1 in est2.rois:
        assert not sat[max(0, y0 - 2) : y1 + 2, max(0, x0 - 2) : x1 + 2].any()


def test_auto_roi_ignores_noise_and_flat_regions(ctx):
    size = 128
    disk = Disk.inscribed(size, size)
    mask = disk_mask(disk)
    rng = np.random.default_rng(7)
    # grey noise on a flat background, and the speckle a high-pass of such noise leaves
    grey = (0.5 + rng.normal(0.0, 0.02, (size, size))) * mask
    speckle = rng.random((size, size)) * 0.05 * mask
    for lum in (grey, speckle):
        assert noise_level(lum, disk) > 0.004
        assert find_roi_candidates(lum, disk) == []
        img = np.repeat(lum[..., None], 3, axis=-1).astype(np.float32)
        est = estimate_component(ctx, img, disk)
        assert est.nu > 0.05  # never a noise-sized variance (~1e-4 rad² here)
    flat = np.where(mask[..., None], 0.4, 0.0).astype(np.float32) * np.ones(3, np.float32)
    assert find_roi_candidates(luminance(flat), disk) == []
    est = estimate_component(ctx, flat, disk)
    assert "no_valid_signature" in est.warnings and est.nu == NU_FALLBACK


def test_auto_roi_finds_a_blob_in_noise(ctx):
    prim = Primitive("blob", 0.6, 0.5, 0.01, ring=True)
    img, disk, _ = primitive_matcap(256, prim, background=0.1)
    rng = np.random.default_rng(11)
    img = img + (rng.normal(0.0, 0.005, img.shape[:2])[..., None] * disk_mask(disk)[..., None]).astype(
        np.float32
    )
    est = estimate_component(ctx, img, disk)
    assert est.signal == "value" and _rel_err(est.nu, prim.variance) <= 0.15


# --- base colour, results, errors --------------------------------------------


def test_base_color_is_read_at_the_maximum_luminance():
    img, disk, _ = primitive_matcap(64, Primitive("blob", 0.5, 1.0, 0.01), color=(0.9, 0.5, 0.2))
    color, (i, j) = base_color(img, disk)
    lum = np.where(disk_mask(disk), luminance(img), -1)
    assert lum[j, i] == lum.max()
    np.testing.assert_allclose(color, img[j, i])


def test_zero_component(ctx):
    disk = Disk.inscribed(32, 32)
    est = estimate_component(ctx, np.zeros((32, 32, 3), np.float32), disk)
    assert est.base_color == (0.0, 0.0, 0.0)
    assert "zero_component" in est.warnings
    assert math.isfinite(est.nu) and 0.0 <= est.mu <= 1.0


def test_to_json(ctx):
    prim = Primitive("blob", 0.6, 0.5, 0.01)
    img, disk, _ = primitive_matcap(64, prim)
    est = estimate_component(ctx, img, disk, rois=[prim.roi(disk), (10, 10, 20, 20)])
    doc = est.to_json()
    assert set(doc) == {"base_color", "nu", "mu", "epsilon", "signal", "rois", "auto_roi", "warnings"}
    assert doc["rois"] == [prim.roi(disk), [10, 10, 20, 20]] and doc["auto_roi"] is False
    assert doc["signal"] in SIGNALS
    json.dumps(doc, allow_nan=False)
    assert isinstance(est, ComponentEstimate) and est.signatures.value.shape[0] == len(est.pixel_roi)


def test_bad_inputs(ctx):
    img, disk, _ = primitive_matcap(32, Primitive("blob", 0.6, 0.5, 0.01))
    with pytest.raises(ValueError, match="signal"):
        estimate_component(ctx, img, disk, signal="colour")
    with pytest.raises(ValueError, match="RGB"):
        estimate_component(ctx, img[..., 0], disk)
    with pytest.raises(ValueError, match="match"):
        estimate_component(ctx, img[:20], disk)
    bad = img.copy()
    bad[16, 16, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        estimate_component(ctx, bad, disk)
    for roi, why in [
        ((5, 5, 5, 9), "non-empty"),
        ((0, 0, 40, 4), "non-empty"),
        ((0, 0, 2, 2), "disk"),
        ((1.5, 2, 6, 7), "integers"),
        ((1, 2, 3), "integers"),
        (("a", 2, 3, 4), "integers"),
    ]:
        with pytest.raises(ValueError, match=why):
            estimate_component(ctx, img, disk, rois=[roi])
    with pytest.raises(ValueError, match="empty"):
        estimate_component(ctx, img, disk, rois=[])
    with pytest.raises(ValueError, match="saturated"):
        estimate_component(ctx, img, disk, saturated=np.zeros((3, 3), bool))


# --- plot ------------------------------------------------------------------------


def test_plot_signatures(ctx, tmp_path):
    pytest.importorskip("matplotlib")
    from clmatcap.export.plot import plot_signatures

    demo = demo_components(96)
    est = estimate_component(ctx, demo["high"], demo["disk"])
    out = plot_signatures(est, tmp_path / "sig.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    empty = estimate_component(ctx, np.zeros((32, 32, 3), np.float32), Disk.inscribed(32, 32))
    assert plot_signatures(empty, tmp_path / "empty.png").stat().st_size > 0


def test_plot_without_matplotlib(ctx, tmp_path, monkeypatch):
    from clmatcap.export.plot import plot_signatures

    monkeypatch.setitem(sys.modules, "matplotlib", None)
    est = estimate_component(ctx, np.zeros((32, 32, 3), np.float32), Disk.inscribed(32, 32))
    with pytest.raises(RuntimeError, match="matplotlib"):
        plot_signatures(est, tmp_path / "x.png")
