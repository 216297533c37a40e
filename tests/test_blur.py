"""Spherical Gaussian blur of dual paraboloid maps: kernel vs numpy, and what it does to pixels."""

from __future__ import annotations

import numpy as np
import pytest

from clmatcap import conventions
from clmatcap.conventions import paraboloid_lookup as sample
from clmatcap.edit.blur import (
    blur_paraboloid,
    blur_reference,
    integrate,
    texel_solid_angles,
    working_size,
)


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _gaussian_map(size, d, variance, peak=1.0):
    dirs = conventions.paraboloid_directions(size)
    g = np.arccos(np.clip(dirs @ _unit(d), -1, 1))
    return (peak * np.exp(-(g**2) / (2 * variance)))[..., None].repeat(3, -1).astype(np.float32)


def _angular_variance(pmap, d):
    """Per-axis angular variance E[γ²] / 2 of a footprint about d (solid-angle weighted)."""
    dirs = conventions.paraboloid_directions(pmap.shape[0])
    g = np.arccos(np.clip(dirs @ _unit(d), -1, 1))
    w = texel_solid_angles(pmap.shape[0]) * pmap[..., 0]
    return float((w * g**2).sum() / w.sum() / 2.0)


def test_solid_angles_cover_the_sphere_once():
    assert texel_solid_angles(32).sum() == pytest.approx(4 * np.pi, rel=2e-3)
    assert texel_solid_angles(128).sum() == pytest.approx(4 * np.pi, rel=1e-4)


@pytest.mark.parametrize("variance", [0.003, 0.05, 0.6])
def test_kernel_matches_reference(ctx, variance):
    rng = np.random.default_rng(1)
    pmap = rng.random((24, 48, 3)).astype(np.float32)
    got = blur_paraboloid(ctx, pmap, variance=variance, texels_per_sigma=None)
    want = blur_reference(pmap, variance=variance)
    assert np.abs(got - want).max() < 2e-5


def test_variance_zero_is_a_copy(ctx):
    pmap = np.random.default_rng(2).random((16, 32, 3)).astype(np.float32)
    out = blur_paraboloid(ctx, pmap, variance=0.0)
    assert out is not pmap and np.array_equal(out, pmap)


@pytest.mark.parametrize("variance", [0.01, 0.2])
def test_constant_stays_constant(ctx, variance):
    pmap = np.full((64, 128, 3), 0.7, np.float32)
    assert np.abs(blur_paraboloid(ctx, pmap, variance=variance) - 0.7).max() < 1e-5


@pytest.mark.parametrize("variance", [0.01, 0.1, 0.4])
def test_energy_is_preserved(ctx, variance):
    pmap = _gaussian_map(64, [0.5, -0.3, 0.2], 0.004, peak=3.0)
    pmap[..., 1] += 0.5 * _gaussian_map(64, [0, 0.2, -1], 0.02)[..., 1]
    before, after = integrate(pmap), integrate(blur_paraboloid(ctx, pmap, variance=variance))
    assert np.allclose(after, before, rtol=1e-3)


@pytest.mark.parametrize("variance", [0.01, 0.05])
def test_blurred_sharp_light_has_the_summed_variance(ctx, variance):
    d = [0.3, 0.2, 0.9]
    sharp = _gaussian_map(64, d, 0.001)
    v0 = _angular_variance(sharp, d)
    out = blur_paraboloid(ctx, sharp, variance=variance)
    assert _angular_variance(out, d) == pytest.approx(v0 + variance, rel=0.04)
    # The peak stays at the light's direction.
    j, i = np.unravel_index(np.argmax(out[..., 0]), out.shape[:2])
    assert _unit(d) @ conventions.texel_directions(i, j, 64) > np.cos(2 * 4 / 64)


def test_variances_add(ctx):
    pmap = _gaussian_map(64, [0.6, 0.0, 0.8], 0.002, peak=2.0)
    twice = blur_paraboloid(ctx, blur_paraboloid(ctx, pmap, variance=0.01), variance=0.02)
    once = blur_paraboloid(ctx, pmap, variance=0.03)
    assert np.abs(twice - once).max() < 0.01 * once.max()


def test_continuous_across_the_seam(ctx):
    # A light on the equator: its blur straddles both halves.
    pmap = _gaussian_map(64, [1.0, 0.3, 0.0], 0.002)
    out = blur_paraboloid(ctx, pmap, variance=0.02)
    phi = np.linspace(-0.6, 0.9, 40)
    ring = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], -1)
    front = sample(out, ring + [0, 0, 1e-9])
    back = sample(out, ring - [0, 0, 1e-9])
    assert front.max() > 0.05
    assert np.abs(front - back).max() < 1e-4 * out.max()
    # And along a meridian crossing it, neighbouring samples differ only by the slope.
    theta = np.linspace(np.pi / 2 - 0.2, np.pi / 2 + 0.2, 81)
    meridian = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], -1)
    vals = sample(out, meridian)[:, 0]
    assert np.abs(np.diff(vals)).max() < 3 * np.abs(np.diff(vals)).mean() + 1e-3


def test_reduced_working_map_agrees_with_full_resolution(ctx):
    assert working_size(64, 0.4) == 32
    pmap = _gaussian_map(64, [0.2, 0.5, -0.6], 0.003, peak=2.0)
    fast = blur_paraboloid(ctx, pmap, variance=0.4)
    full = blur_paraboloid(ctx, pmap, variance=0.4, texels_per_sigma=None)
    assert np.abs(fast - full).max() < 0.01 * full.max()
    assert fast.min() >= 0.0


def test_bad_input(ctx):
    with pytest.raises(ValueError, match="shape"):
        blur_paraboloid(ctx, np.zeros((8, 8, 3), np.float32), variance=0.1)
    with pytest.raises(ValueError, match="variance"):
        blur_paraboloid(ctx, np.zeros((8, 16, 3), np.float32), variance=-1.0)
