"""The forward-model fit of ν (clmatcap.decompose.lobes): exact on its own model; helpers vs references."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import optimize

from clmatcap.conventions import Disk, disk_mask, luminance
from clmatcap.decompose.lobes import (
    _Model,
    _nnls_normal,
    _theta_phi,
    fit_lobes,
    nonnegative_lstsq,
    outlier_mask,
    trusted_samples,
)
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


def test_nnls_warm_start_gives_the_same_answer():
    rng = np.random.default_rng(5)
    for _ in range(20):
        a = rng.random((300, 9))
        b = a @ rng.normal(size=9) + 0.1 * rng.normal(size=300)
        cold, _ = _nnls_normal(a.T @ a, a.T @ b)
        for start in (cold > 0, ~(cold > 0), rng.random(9) < 0.5):
            warm, _ = _nnls_normal(a.T @ a, a.T @ b, start)
            np.testing.assert_allclose(warm, cold, rtol=1e-9, atol=1e-12)


def _model_problem(seed: int):
    """The fit's model on the samples of a two-light scene, at parameters near (not at) the truth."""
    scene = Scene("t", TWO, (0.5, 0.5, 0.5), 0.6, (0.4, 0.4, 0.4), 0.03)
    parts = render_scene(scene, 96)
    disk = parts["disk"]
    normals, data = trusted_samples(luminance(parts["image"]), disk, disk_mask(disk), stride=2)
    theta, phi = _theta_phi(normals)
    model = _Model(theta, phi, data, ("low", "high"), 1e-3)
    rng = np.random.default_rng(seed)
    angles = []
    for light in TWO:
        d = light.direction
        angles += [np.arccos(d[2]) + rng.normal(0, 0.05), np.arctan2(d[1], d[0]) + rng.normal(0, 0.05)]
    z = np.concatenate([model.unparams(np.array([0.5, 0.04])), angles])
    return model, z


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_projection_jacobian_matches_differences_of_the_residual(seed):
    """The variable-projection Jacobian (analytic in the angles) against central differences of
    the residual with its amplitudes re-solved at each point."""
    model, z = _model_problem(seed)
    jac = model.jacobian(z)
    num = np.empty_like(jac)
    for i in range(z.size):
        h = 1e-6
        up, down = z.copy(), z.copy()
        up[i] += h
        down[i] -= h
        num[:, i] = (model.residual(up) - model.residual(down)) / (2 * h)
    scale = np.abs(num).max(axis=0)
    assert np.all(np.abs(jac - num).max(axis=0) <= 1e-3 * scale + 1e-9), np.abs(jac - num).max(axis=0) / scale


def test_projection_jacobian_of_some_parameters_is_those_columns():
    model, z = _model_problem(0)
    which = np.array([1, 3, 4])
    np.testing.assert_allclose(model.jacobian(z, which), model.jacobian(z)[:, which], rtol=1e-9, atol=1e-11)
