"""The forward-model fit of ν (clmatcap.decompose.lobes): exact on its own model, and its helpers against references."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import optimize

from clmatcap.conventions import Disk, disk_mask, luminance
from clmatcap.decompose.lobes import fit_lobes, nonnegative_lstsq, outlier_mask
from clmatcap.validation.groundtruth import Scene, SGLight, _unit, render_scene

TWO = (SGLight(_unit((0.5, 0.6, 0.62)), 1.0), SGLight(_unit((-0.7, -0.3, 0.6)), 0.5))


@pytest.mark.parametrize("low_nu, high_nu", [(0.55, 0.004), (0.7, 0.05), (0.8, 0.15)])
def test_fit_is_exact_on_its_own_model(low_nu, high_nu):
    scene = Scene("t", TWO, (0.5, 0.5, 0.5), low_nu, (0.4, 0.4, 0.4), high_nu)
    parts = render_scene(scene, 128)
    disk = parts["disk"]
    fit = fit_lobes(
        luminance(parts["image"]),
        disk,
        trusted=disk_mask(disk),
        seeds_high=luminance(parts["high"]),
        seeds_low=luminance(parts["low"]),
        nu_high_start=0.01,
    )
    assert fit.nu["low"] == pytest.approx(low_nu, rel=1e-3)
    assert fit.nu["high"] == pytest.approx(high_nu, rel=1e-3)
    assert fit.residual < 1e-8
    # The lights are found: each true light has a fitted one within 1°.
    for light in TWO:
        assert max(float(np.dot(light.direction, d)) for d in fit.lights) > np.cos(np.radians(1.0))


def test_a_layer_is_fitted_with_one_filter():
    scene = Scene("t", TWO, (0.5, 0.5, 0.5), 0.6, (0.4, 0.4, 0.4), 0.02)
    parts = render_scene(scene, 128)
    disk = parts["disk"]
    fit = fit_lobes(
        luminance(parts["high"]),
        disk,
        trusted=disk_mask(disk),
        seeds_high=luminance(parts["high"]),
        seeds_low=None,
        filters=("high",),
        nu_high_start=0.01,
    )
    assert set(fit.nu) == {"high"} and fit.nu["high"] == pytest.approx(0.02, rel=1e-3)


def test_nothing_to_fit_gives_none():
    disk = Disk.inscribed(64, 64)
    black = np.zeros((64, 64))
    assert fit_lobes(black, disk, trusted=disk_mask(disk), seeds_high=black, seeds_low=black) is None


def test_nonnegative_lstsq_matches_scipy():
    rng = np.random.default_rng(3)
    for _ in range(20):
        a = rng.random((300, 7))
        b = a @ rng.normal(size=7) + 0.1 * rng.normal(size=300)
        ours = nonnegative_lstsq(a, b)
        ref, _ = optimize.nnls(a, b)
        assert (ours >= 0).all()
        assert np.linalg.norm(a @ ours - b) == pytest.approx(np.linalg.norm(a @ ref - b), rel=1e-6)


def test_outlier_mask_is_the_3x3_median_rule():
    rng = np.random.default_rng(1)
    lum = rng.random((60, 64))
    mask = np.hypot(*np.mgrid[-30:30, -32:32]) < 28
    lum[20, 25], lum[40, 30] = 6.0, -4.0
    sigma = 0.05
    got = outlier_mask(lum, mask, sigma)
    limit = 6.0 * max(sigma, 1e-3 * np.abs(lum[mask]).max())
    padded = np.pad(np.where(mask, lum, np.nan), 1, constant_values=np.nan)
    want = np.zeros_like(mask)
    for j, i in zip(*np.nonzero(mask)):
        want[j, i] = abs(lum[j, i] - np.nanmedian(padded[j : j + 3, i : i + 3])) > limit
    np.testing.assert_array_equal(got, want)
    assert got[20, 25] and got[40, 30]
