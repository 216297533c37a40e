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


def _loop_inputs(seed: int, nf: int, nk: int, n: int) -> dict:
    """Inputs for the fused loops as the model makes them, with the edge cases put in: cosines
    just outside [-1, 1] (rounding), exactly ±1, and angles at and below the 1e-4 switch."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(0.0, 1.6, (nf, n))
    dphi = rng.uniform(-np.pi, np.pi, (nk, n))
    th_l = rng.uniform(0.0, 1.5, nk)
    x = np.clip(rng.uniform(-1.0, 1.0, (nf, nk, n)), -1.0, 1.0)
    x.flat[:6] = [1.0, -1.0, np.cos(1e-4), np.cos(0.5e-4), np.nextafter(1.0, 0.0), 0.0]
    ang = np.arccos(x)
    var = rng.uniform(1e-4, 1.0, nf)
    return {
        "sin_t": np.sin(t),
        "cos_t": np.cos(t),
        "dt": rng.normal(size=(nf, n)),
        "cos_d": np.cos(dphi),
        "sin_d": np.sin(dphi),
        "sin_l": np.sin(th_l),
        "cos_l": np.cos(th_l),
        "x": x,
        "ang": ang,
        "var": var,
        "g": np.exp(-(ang * ang) / (2.0 * var[:, None, None])),
        "var_term": rng.normal(size=nf),
        "dnu_dz": rng.normal(size=nf),
    }


@pytest.mark.parametrize("nf, nk, n", [(2, 4, 301), (1, 1, 17), (2, 5, 1)])
def test_fused_loops_equal_the_numpy_expressions_bit_for_bit(nf, nk, n):
    """lobe_loops does in one loop what the numpy expressions below do in passes, each value
    rounded as numpy rounds it: the fit must not change by a bit."""
    from clmatcap.decompose.lobe_loops import amplitude_weighted, lobe_cosines, lobe_exponents, lobe_slopes

    a = _loop_inputs(nf * 100 + nk, nf, nk, n)
    sin_t, cos_t = a["sin_t"][:, None, :], a["cos_t"][:, None, :]
    sin_l, cos_l = a["sin_l"][:, None], a["cos_l"][:, None]
    var = a["var"][:, None, None]

    # cosines past ±1 by rounding are clipped
    wide = {k: a[k] * 1.0000001 for k in ("sin_t", "cos_t")}
    expected = np.clip(
        wide["sin_t"][:, None, :] * (a["cos_d"] * sin_l) + wide["cos_t"][:, None, :] * cos_l, -1, 1
    )
    got = np.empty((nf, nk, n))
    lobe_cosines(wide["sin_t"], wide["cos_t"], a["cos_d"], a["sin_l"], a["cos_l"], got)
    assert np.array_equal(got, expected)

    got = np.empty((nf, nk, n))
    lobe_exponents(a["ang"], -0.5 / a["var"], got)
    assert np.array_equal(got, (a["ang"] * a["ang"]) * (-0.5 / var))

    g, x, ang = a["g"], a["x"], a["ang"]
    sin_a = np.sqrt(np.maximum(1.0 - x * x, 0.0))
    with np.errstate(divide="ignore"):  # x = -1: a / sin a is infinite, in the loop as in numpy
        ratio = np.divide(ang, sin_a, out=np.ones_like(sin_a), where=ang > 1e-4)
    scale = g * ratio / var
    dx_nu = a["dt"][:, None, :] * (cos_t * (a["cos_d"] * sin_l) - sin_t * cos_l)
    dx_th = sin_t * (a["cos_d"] * cos_l) - cos_t * sin_l
    dx_ph = sin_t * (a["sin_d"] * sin_l)
    d_nu = (scale * dx_nu + g * (ang * ang) * a["var_term"][:, None, None]) * a["dnu_dz"][:, None, None]
    got = [np.empty((nf, nk, n)) for _ in range(3)]
    lobe_slopes(
        g,
        x,
        ang,
        a["var"],
        a["sin_t"],
        a["cos_t"],
        a["dt"],
        a["cos_d"],
        a["sin_d"],
        a["sin_l"],
        a["cos_l"],
        a["var_term"],
        a["dnu_dz"],
        *got,
    )
    for mine, theirs in zip(got, (d_nu, scale * dx_th, scale * dx_ph)):
        assert np.array_equal(mine, theirs)

    rng = np.random.default_rng(n)
    d_nu, d_th, d_ph = (rng.normal(size=(nf, nk, n)) for _ in range(3))  # finite, unlike at x = -1
    coef = rng.random((nf, nk))
    coef[0, 0] = 0.0  # a dropped amplitude
    got = np.empty((nf + 2 * nk, n))
    amplitude_weighted(d_nu, d_th, d_ph, coef, got)
    c = coef[..., None]
    assert np.array_equal(got[:nf], (d_nu * c).sum(axis=1))
    assert np.array_equal(got[nf::2], (d_th * c).sum(axis=0))
    assert np.array_equal(got[nf + 1 :: 2], (d_ph * c).sum(axis=0))


def _nnls_reference(gram, rhs, free=None):
    """The active set of _nnls_normal in numpy, with LAPACK's solves (its form before it was compiled)."""
    n = gram.shape[0]
    ridge = 1e-12 * max(float(np.trace(gram)) / max(n, 1), 1e-300)
    free = np.ones(n, bool) if free is None else free.copy()
    x = np.zeros(n)
    limit = 1e-12 * max(float(np.abs(rhs).max()), 1e-300)
    for _ in range(2 * n + 1):
        x[:] = 0.0
        idx = np.flatnonzero(free)
        if idx.size == 0:
            break
        sub = gram[idx[:, None], idx]
        sub.flat[:: idx.size + 1] += ridge
        x[idx] = np.linalg.solve(sub, rhs[idx])
        if np.all(x[idx] >= 0.0):
            grad = rhs - gram @ x
            back = (~free) & (grad > limit)
            if not back.any():
                break
            free[np.argmax(np.where(back, grad, -np.inf))] = True
            continue
        free[idx[x[idx] < 0.0]] = False
    return np.maximum(x, 0.0), ridge


def test_compiled_nnls_is_the_numpy_active_set():
    """The compiled active set takes the same steps as the numpy one: the same zeros, and values
    within rounding (its small solves are its own elimination, not LAPACK's)."""
    rng = np.random.default_rng(11)
    for trial in range(300):
        n = int(rng.integers(1, 12))
        a = rng.random((200, n))
        collinear = trial % 5 == 0 and n > 1
        if collinear:
            a[:, -1] = a[:, 0] * (1 + 1e-9)  # the split between the two is the ridge's: compare fits
        b = a @ rng.normal(size=n) + 0.1 * rng.normal(size=200)
        start = None if trial % 2 else rng.random(n) < 0.5
        got, ridge = _nnls_normal(a.T @ a, a.T @ b, start)
        want, want_ridge = _nnls_reference(a.T @ a, a.T @ b, start)
        assert ridge == pytest.approx(want_ridge, rel=1e-14)
        if collinear:
            np.testing.assert_allclose(a @ got, a @ want, rtol=1e-6, atol=1e-9)
            continue
        assert np.array_equal(got > 0, want > 0), trial
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12 * np.abs(want).max(initial=1.0))


def test_compiled_small_solve_matches_lapack_and_reports_a_singular_matrix():
    from clmatcap.decompose.lobe_loops import _solve_in_place

    rng = np.random.default_rng(3)
    for n in range(1, 12):
        a, b = rng.normal(size=(n, n)), rng.normal(size=n)
        x = b.copy()
        assert _solve_in_place(a.copy(), x)
        np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-9, atol=1e-12)
    assert not _solve_in_place(np.array([[1.0, 2.0], [2.0, 4.0]]), np.ones(2))
    assert not _solve_in_place(np.zeros((3, 3)), np.ones(3))


def test_peaks_found_beforehand_give_the_same_fit():
    """The pipeline looks for the seed peaks on a side thread while the signatures run: handing
    them to the fit changes nothing, and they need the noise level (the fit's own pixels)."""
    from clmatcap.decompose.lobes import seed_peaks

    scene = Scene("t", TWO, (0.5, 0.5, 0.5), 0.6, (0.4, 0.4, 0.4), 0.02)
    parts = render_scene(scene, 96)
    disk = parts["disk"]
    lum, high, low = (luminance(parts[k]) for k in ("image", "high", "low"))
    trusted = disk_mask(disk)
    kwargs = dict(trusted=trusted, seeds_high=high, seeds_low=low, noise=1e-4)
    plain = fit_lobes(lum, disk, **kwargs)
    given = fit_lobes(lum, disk, peaks=seed_peaks(lum, disk, trusted & disk_mask(disk), high, low), **kwargs)
    assert plain.nu == given.nu and plain.residual == given.residual
    assert np.array_equal(plain.lights, given.lights)
    with pytest.raises(ValueError, match="noise"):
        fit_lobes(lum, disk, trusted=trusted, seeds_high=high, seeds_low=low, peaks=[])
