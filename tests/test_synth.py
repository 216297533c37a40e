"""Synthetic MatCaps: analytic primitives of known variance, and the demo MatCap's forward model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import erf

from clmatcap.conventions import (
    Disk,
    bilinear,
    disk_mask,
    from_theta_phi,
    luminance,
    mu_of_nu,
    normal_to_pixel,
    unwarp,
    warp,
)
from clmatcap.decompose.estimate import base_color
from clmatcap.validation.synth import DEMO_PEAK, Primitive, demo_components, demo_matcap, primitive_matcap


def _slice(theta_c, phi, half=0.5, n=401):
    """Directions on the slice at azimuth phi, θ signed (negative: the φ + π side)."""
    t = np.linspace(theta_c - half, theta_c + half, n)
    d = from_theta_phi(np.abs(t), np.where(t >= 0, phi, phi + math.pi))
    return t, d


@pytest.mark.parametrize("theta", [0.7, 0.2, -0.4])
def test_blob_profile_is_the_gaussian_along_theta(theta):
    prim = Primitive("blob", theta, 1.1, 0.02, amplitude=0.8)
    t, d = _slice(theta, 1.1)
    expected = 0.8 * np.exp(-((t - theta) ** 2) / (2 * 0.02))
    np.testing.assert_allclose(prim.evaluate(d), expected, atol=1e-12)


def test_edge_derivative_is_gaussian_of_the_variance():
    var = 0.01
    for rising in (True, False):
        prim = Primitive("edge", 0.6, -0.3, var, rising=rising)
        t, d = _slice(0.6, -0.3, half=0.6, n=4001)
        f = prim.evaluate(d)
        s = math.sqrt(var)
        z = (t - 0.6) / (math.sqrt(2) * s)
        np.testing.assert_allclose(f, 0.4 * (1 + erf(z if rising else -z)), atol=1e-12)
        g = np.abs(np.gradient(f, t))
        mean = np.sum(g * t) / np.sum(g)
        assert np.sum(g * (t - mean) ** 2) / np.sum(g) == pytest.approx(var, rel=1e-3)


def test_slices_near_the_centre_line_see_the_same_profile():
    # inside the flat top of the window, a slice a little off φ sees the profile unchanged
    prim = Primitive("blob", 0.7, 0.5, 0.01)
    t, d1 = _slice(0.7, 0.5 + 0.05, n=2001)
    f = prim.evaluate(d1)
    mean = np.sum(f * t) / np.sum(f)
    assert np.sum(f * (t - mean) ** 2) / np.sum(f) == pytest.approx(0.01, rel=5e-3)
    # and far off it is gone (all slices meet at the pole, where the blob's tail is 5e-6)
    _, d2 = _slice(0.7, 0.5 + 1.2)
    assert np.max(prim.evaluate(d2)) < 1e-5


def test_ring_is_the_same_at_every_azimuth():
    prim = Primitive("blob", 0.6, 0.0, 0.01, ring=True)
    t, a = _slice(0.6, 0.3)
    _, b = _slice(0.6, 2.9)
    np.testing.assert_allclose(prim.evaluate(a), prim.evaluate(b), atol=1e-12)
    with pytest.raises(ValueError):
        Primitive("blob", -0.3, 0.0, 0.01, ring=True)


def test_primitive_matcap_image():
    prims = [Primitive("blob", 0.6, 0.4, 0.02), Primitive("edge", 0.8, 2.0, 0.01)]
    img, disk, truth = primitive_matcap(64, prims, background=0.1, color=(1.0, 0.5, 0.25))
    assert img.shape == (64, 64, 3) and img.dtype == np.float32
    assert truth == prims
    mask = disk_mask(disk)
    assert np.all(img[~mask] == 0)
    np.testing.assert_allclose(img[..., 1], 0.5 * img[..., 0], rtol=1e-6)
    again, _, _ = primitive_matcap(64, prims, background=0.1, color=(1.0, 0.5, 0.25))
    assert np.array_equal(img, again)
    # the pixel at the blob's centre holds the profile at its own normal
    x, y = prims[0].centre_pixel(disk)
    i, j = int(x), int(y)
    u, v = (i + 0.5 - disk.cx) / disk.r, (disk.cy - j - 0.5) / disk.r
    n = np.array([u, v, math.sqrt(1 - u * u - v * v)])
    expected = 0.1 + prims[0].evaluate(n) + prims[1].evaluate(n)
    assert img[j, i, 0] == pytest.approx(expected, rel=1e-6)
    box = prims[0].roi(disk)
    assert box[2] - box[0] == 5 and box[0] <= x < box[2] and box[1] <= y < box[3]


def test_primitive_validation():
    with pytest.raises(ValueError, match="kind"):
        Primitive("bump", 0.5, 0.0, 0.01)
    with pytest.raises(ValueError, match="variance"):
        Primitive("blob", 0.5, 0.0, 0.0)
    with pytest.raises(ValueError, match="size"):
        primitive_matcap(4, Primitive("blob", 0.5, 0.0, 0.01))


# --- demo MatCap -------------------------------------------------------------------


def test_demo_matcap_is_a_plausible_ldr_image():
    img = demo_matcap(128)
    assert img.shape == (128, 128, 3) and img.dtype == np.float32
    assert np.all(np.isfinite(img)) and img.min() >= 0.0
    assert img.max() == pytest.approx(DEMO_PEAK, rel=1e-6)
    mask = disk_mask(Disk.inscribed(128, 128))
    assert np.all(img[~mask] == 0)
    # red plastic with a white highlight: red dominates on average, the highlight is nearly grey
    mean = img[mask].mean(axis=0)
    assert mean[0] > 3 * mean[1]
    j, i = np.unravel_index(np.argmax(luminance(img)), img.shape[:2])
    assert img[j, i, 1] > 0.5 * img[j, i, 0]


def test_demo_is_deterministic_and_seeded():
    assert np.array_equal(demo_matcap(64), demo_matcap(64))
    assert np.array_equal(demo_matcap(64, seed=5), demo_matcap(64, seed=5))
    assert not np.array_equal(demo_matcap(64), demo_matcap(64, seed=5))


def test_demo_components_add_up_and_carry_their_parameters():
    d = demo_components(96)
    np.testing.assert_allclose(d["low"] + d["high"], d["image"], atol=1e-6)
    assert d["low"].min() >= 0 and d["high"].min() >= 0
    for name in ("low", "high"):
        p = d["params"][name]
        assert p["mu"] == pytest.approx(mu_of_nu(p["nu"]))
    assert d["params"]["low"]["nu"] > 0.5 and d["params"]["low"]["mu"] < 0.1
    assert d["params"]["high"]["nu"] < 0.05 and d["params"]["high"]["mu"] > 0.99
    # §3.2: the key light is white with unit intensity, so the specular's brightest pixel is its α0
    color, _ = base_color(d["high"], d["disk"])
    np.testing.assert_allclose(color, d["params"]["high"]["base_color"], rtol=0.01)


def test_demo_highlight_follows_the_warp_convention():
    d = demo_components(256)
    disk = d["disk"]
    mu = d["params"]["high"]["mu"]
    key = np.asarray(d["lights"][0].direction)
    n_star, seen = unwarp(key, mu)
    assert seen
    np.testing.assert_allclose(warp(n_star, mu), key, atol=1e-12)
    kx, ky = normal_to_pixel(n_star, disk)
    lum = np.where(disk_mask(disk), luminance(d["high"]), 0)
    j, i = np.unravel_index(np.argmax(lum), lum.shape)
    assert math.hypot(i + 0.5 - kx, j + 0.5 - ky) <= 1.5


def test_demo_specular_has_variance_nu_along_theta():
    # the lobe's angular variance around ω is (1 + µ)² ν, so along θ in the MatCap it is ν
    d = demo_components(256)
    disk = d["disk"]
    nu, mu = d["params"]["high"]["nu"], d["params"]["high"]["mu"]
    key = np.asarray(d["lights"][0].direction)
    n_star, _ = unwarp(key, mu)
    theta_k = math.acos(n_star[2])
    phi_k = math.atan2(n_star[1], n_star[0])
    t = np.linspace(theta_k - 0.45, theta_k + 0.45, 901)
    x, y = normal_to_pixel(from_theta_phi(t, np.full_like(t, phi_k)), disk)
    prof, ok = bilinear(luminance(d["high"]), x, y, usable=disk_mask(disk))
    assert ok.all()
    w = prof - prof.min()
    mean = np.sum(w * t) / np.sum(w)
    var = np.sum(w * (t - mean) ** 2) / np.sum(w)
    assert var == pytest.approx(nu, rel=0.05)
