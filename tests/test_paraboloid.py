"""Spherical mapping (clmatcap.decompose.paraboloid, paper §4.2): the unwarp kernel against its numpy
reference, the dual paraboloid conventions (a known direction lands on a known texel and back),
and the blind spot's extent for µ = 0 and µ = 1."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.ndimage import map_coordinates

from clmatcap import conventions
from clmatcap.conventions import Disk
from clmatcap.decompose.paraboloid import blind_spot_zmin, unwarp_reference, unwarp_to_paraboloid

#: Kernel (float32, polynomial atan/sin/cos) against the float64 reference, on values in [0, 2].
KERNEL_TOL = 2e-5

DISKS = {
    "inscribed64": Disk.inscribed(64, 64),
    "margin80x70": Disk(41.3, 33.7, 30.2, 80, 70),  # off-centre, fractional, with a margin
    "inscribed-odd45": Disk.inscribed(45, 45),
}


def component_for(disk: Disk, seed: int = 0) -> np.ndarray:
    """A white-balanced component with smooth shading, sharp features and noise, in [0, 2]."""
    n, _ = conventions.disk_normals(disk)
    theta, phi = conventions.theta_phi(n)
    rng = np.random.default_rng(seed)
    img = np.stack(
        [
            0.6 + 0.4 * n[..., 0],
            0.5 + 0.4 * np.cos(7 * phi) * np.sin(theta),
            np.exp(-((n[..., 0] - 0.3) ** 2 + (n[..., 1] - 0.4) ** 2) / 0.02),
        ],
        axis=-1,
    )
    img += 0.2 * rng.random(img.shape)
    return img.astype(np.float32)


def normal_component(disk: Disk) -> np.ndarray:
    """The normal's (u, v) as colour (and n_z): bilinear lookups of u and v are exact."""
    n, _ = conventions.disk_normals(disk)
    return n.astype(np.float32)


@pytest.mark.parametrize("mu", [0.0, 0.37, 0.8, 1.0])
@pytest.mark.parametrize("size", [31, 48])
@pytest.mark.parametrize("disk_name", sorted(DISKS))
def test_kernel_matches_reference(ctx, disk_name, size, mu):
    disk = DISKS[disk_name]
    comp = component_for(disk, seed=size)
    pmap, known = unwarp_to_paraboloid(ctx, comp, disk, mu=mu, size=size)
    ref, ref_known = unwarp_reference(comp, disk, mu=mu, size=size)
    assert pmap.shape == (size, 2 * size, 3) and pmap.dtype == np.float32
    assert known.shape == (size, 2 * size) and known.dtype == bool
    np.testing.assert_array_equal(known, ref_known)
    assert np.abs(pmap - ref).max() <= KERNEL_TOL
    assert (pmap[~known] == 0).all()


def test_outside_disk_takes_no_part(ctx):
    disk = DISKS["margin80x70"]
    comp = component_for(disk)
    garbage = comp.copy()
    garbage[~conventions.disk_mask(disk)] = np.nan
    a, ka = unwarp_to_paraboloid(ctx, comp, disk, mu=0.5, size=40)
    b, kb = unwarp_to_paraboloid(ctx, garbage, disk, mu=0.5, size=40)
    np.testing.assert_array_equal(ka, kb)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("size", [29, 40])
def test_untrusted_pixels_make_their_texels_unknown(ctx, size):
    """A texel whose lookup touches an untrusted pixel is unknown, in the kernel as in the reference."""
    disk = DISKS["margin80x70"]
    comp = component_for(disk, seed=2)
    u, v = conventions.disk_uv(disk)
    rho = np.hypot(u, v)
    untrusted = (rho > 0.45) & (rho < 0.55) & conventions.disk_mask(disk)
    pmap, known = unwarp_to_paraboloid(ctx, comp, disk, mu=0.4, size=size, untrusted=untrusted)
    ref, ref_known = unwarp_reference(comp, disk, mu=0.4, size=size, untrusted=untrusted)
    clean, clean_known = unwarp_to_paraboloid(ctx, comp, disk, mu=0.4, size=size)
    np.testing.assert_array_equal(known, ref_known)
    assert np.abs(pmap - ref).max() <= KERNEL_TOL
    lost = clean_known & ~known
    assert lost.sum() > size  # a whole ring of texels went unknown ...
    assert not (known & ~clean_known).any()  # ... and none became known
    assert (pmap[lost] == 0).all() and np.isfinite(pmap).all()
    # Those texels look up the untrusted ring: their normals sit at rho within a pixel of it.
    n, _ = conventions.unwarp(conventions.paraboloid_directions(size), 0.4)
    ring = np.hypot(n[..., 0], n[..., 1])[lost]
    assert (np.abs(ring - 0.5) < 0.05 + 2.0 / disk.r).all()


# --- conventions: known directions, known texels --------------------------------------------


@pytest.mark.parametrize("size", [32, 33, 400])
def test_known_directions_land_on_known_texels(size):
    cases = {
        (0.0, 0.0, 1.0): (size / 2, size / 2),  # the view direction: centre of the front half
        (1.0, 0.0, 0.0): (size, size / 2),  # right edge of the front half, mid height
        (-1.0, 0.0, 0.0): (0.0, size / 2),  # left edge of the front half
        (0.0, 1.0, 0.0): (size / 2, 0.0),  # top edge of the front half (+y up)
        (0.0, 0.0, -1.0): (1.5 * size, size / 2),  # centre of the back half
        (0.0, -0.6, -0.8): (1.5 * size, size / 2 * (1 + 0.6 / 1.8)),
    }
    for d, want in cases.items():
        px, py = conventions.direction_to_paraboloid(np.array(d), size)
        np.testing.assert_allclose([px, py], want, atol=1e-12, err_msg=str(d))


def test_centre_texels_hold_the_poles():
    size = 33  # odd: a texel centre sits on each pole
    omega = conventions.paraboloid_directions(size)
    np.testing.assert_allclose(omega[16, 16], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(omega[16, size + 16], [0, 0, -1], atol=1e-15)
    # Right edge of the front half at mid height: s = 1 - 1/S, t = 0, almost +x.
    s = 1 - 1 / size
    np.testing.assert_allclose(
        omega[16, size - 1], [2 * s / (1 + s * s), 0, (1 - s * s) / (1 + s * s)], atol=1e-15
    )


@pytest.mark.parametrize("size", [16, 33])
def test_texel_direction_texel_round_trip(size):
    omega = conventions.paraboloid_directions(size)
    np.testing.assert_allclose(np.linalg.norm(omega, axis=-1), 1.0, atol=1e-14)
    px, py = conventions.direction_to_paraboloid(omega, size)
    j, i = np.mgrid[0:size, 0 : 2 * size]
    k = (np.arange(size) + 0.5) / size * 2 - 1
    q = k[None, :] ** 2 + k[:, None] ** 2
    q = np.concatenate([q, q], axis=1)
    disc = q < 1  # the guard band maps to the other half
    np.testing.assert_allclose(px[disc], i[disc] + 0.5, atol=1e-9)
    np.testing.assert_allclose(py[disc], j[disc] + 0.5, atol=1e-9)
    guard = ~disc
    other_half = (px[guard] >= size) != (i[guard] >= size)
    assert other_half.all()


def _texel_to_direction(px: np.ndarray, py: np.ndarray, size: int, back: np.ndarray) -> np.ndarray:
    """Continuous inverse of direction_to_paraboloid, from the layout's formulas (the half given:
    the halves share their edge, x = S)."""
    s = (px - np.where(back, size, 0)) / size * 2 - 1
    t = 1 - py / size * 2
    q = s * s + t * t
    z = np.where(back, -1.0, 1.0) * (1 - q)
    return np.stack([2 * s, 2 * t, z], axis=-1) / (1 + q)[..., None]


@settings(max_examples=200, deadline=None)
@given(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.sampled_from([17, 64, 512]))
def test_direction_texel_direction_round_trip(x, y, z, size):
    d = np.array([x, y, z])
    norm = np.linalg.norm(d)
    if norm < 1e-3:
        return
    d /= norm
    px, py = conventions.direction_to_paraboloid(d, size)
    assert 0 <= py <= size
    assert (size <= px <= 2 * size) if d[2] < 0 else (0 <= px <= size)
    np.testing.assert_allclose(_texel_to_direction(px, py, size, d[2] < 0), d, atol=1e-12)


@pytest.mark.parametrize("mu", [0.0, 0.6, 1.0])
def test_kernel_texel_holds_its_direction(ctx, mu):
    """direction → texel (numpy) → the kernel's normal there → warp → the same direction."""
    disk, size = Disk.inscribed(96, 96), 64
    pmap, known = unwarp_to_paraboloid(ctx, normal_component(disk), disk, mu=mu, size=size)
    rng = np.random.default_rng(3)
    d = rng.normal(size=(400, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    theta = np.arccos(d[:, 2])
    d = d[theta < 0.8 * (1 + mu) * np.pi / 2]  # seen, and pixels away from the rim
    px, py = conventions.direction_to_paraboloid(d, size)
    i, j = np.floor(px).astype(int), np.floor(py).astype(int)
    assert known[j, i].all()
    u, v = pmap[j, i, 0].astype(np.float64), pmap[j, i, 1].astype(np.float64)
    n = np.stack([u, v, np.sqrt(np.clip(1 - u * u - v * v, 0, None))], axis=-1)
    got = conventions.warp(n, mu)
    texel_dir = conventions.paraboloid_directions(size)[j, i]
    # The texel's own direction exactly (bilinear of u, v is exact), d within the texel's size.
    assert np.abs(got - texel_dir).max() < 2e-3
    assert np.abs(got - d).max() < 4.0 / size


# --- the blind spot -------------------------------------------------------------------------


@pytest.mark.parametrize("disk_name", sorted(DISKS))
def test_mu0_front_is_the_matcap_resampled_at_the_normal(ctx, disk_name):
    disk, size = DISKS[disk_name], 40
    comp = component_for(disk, seed=5)
    pmap, known = unwarp_to_paraboloid(ctx, comp, disk, mu=0.0, size=size)
    omega = conventions.paraboloid_directions(size)
    # The blind spot is exactly the z < 0 part of the sphere, in both halves.
    np.testing.assert_array_equal(~known, omega[..., 2] < 0)
    # Front half: plain bilinear resampling of the MatCap at n = ω, where all four taps are inside.
    front = omega[:, :size]
    x, y = conventions.normal_to_pixel(front, disk)
    coords = [y.ravel() - 0.5, x.ravel() - 0.5]
    want = np.stack(
        [
            map_coordinates(comp[..., c].astype(np.float64), coords, order=1).reshape(x.shape)
            for c in range(3)
        ],
        axis=-1,
    )
    inside = conventions.disk_mask(disk)
    i0, j0 = np.floor(x - 0.5).astype(int), np.floor(y - 0.5).astype(int)
    ok = (front[..., 2] >= 0) & (i0 >= 0) & (j0 >= 0) & (i0 + 1 < disk.width) & (j0 + 1 < disk.height)
    ic, jc = np.clip(i0, 0, disk.width - 2), np.clip(j0, 0, disk.height - 2)
    ok &= inside[jc, ic] & inside[jc, ic + 1] & inside[jc + 1, ic] & inside[jc + 1, ic + 1]
    assert ok.sum() > 0.6 * np.pi / 4 * size * size
    assert np.abs(pmap[:, :size][ok] - want[ok]).max() <= KERNEL_TOL


@pytest.mark.parametrize("disk_name", sorted(DISKS))
def test_mu1_blind_spot_is_a_small_disk_around_minus_z(ctx, disk_name):
    disk, size = DISKS[disk_name], 64
    pmap, known = unwarp_to_paraboloid(ctx, component_for(disk), disk, mu=1.0, size=size)
    omega = conventions.paraboloid_directions(size)
    # θ_ω / 2 <= π/2 everywhere: nothing is blind by elevation; only lookups that fall within a
    # pixel of the rim can miss the disk, and for µ = 1 those directions are within ~1/r of -z.
    angle_to_minus_z = np.arccos(np.clip(-omega[..., 2], -1, 1))
    assert (angle_to_minus_z[~known] < 2.0 / disk.r + 2.0 / size).all()
    assert (~known).sum() <= 4


@pytest.mark.parametrize("mu", [0.0, 0.25, 0.5, 0.8])
def test_blind_spot_is_the_unseen_cap(ctx, mu):
    disk, size = Disk.inscribed(64, 64), 48
    _, known = unwarp_to_paraboloid(ctx, component_for(disk), disk, mu=mu, size=size)
    omega = conventions.paraboloid_directions(size)
    _, seen = conventions.unwarp(omega, mu)
    assert (~known >= ~seen).all()  # every unseen direction is unknown
    assert not (~known)[:, :size][omega[:, :size, 2] >= 0].any()  # the front hemisphere is all known
    assert blind_spot_zmin(mu) == pytest.approx(np.cos((1 + mu) * np.pi / 2), abs=1e-15)
    # The blind spot shrinks with µ (paper §4.2: the smaller the slope, the wider the blind spot).
    if mu > 0:
        _, wider = unwarp_to_paraboloid(ctx, component_for(disk), disk, mu=mu / 2, size=size)
        assert (~known).sum() < (~wider).sum()


# --- bad input ------------------------------------------------------------------------------


def test_bad_input(ctx):
    disk = Disk.inscribed(32, 32)
    comp = component_for(disk)
    with pytest.raises(ValueError, match="shape"):
        unwarp_to_paraboloid(ctx, comp[..., :2], disk, mu=0.5, size=16)
    with pytest.raises(ValueError, match="does not match the disk.s 32x32 image"):
        unwarp_to_paraboloid(ctx, comp[:20], disk, mu=0.5, size=16)
    with pytest.raises(ValueError, match="mu"):
        unwarp_to_paraboloid(ctx, comp, disk, mu=1.5, size=16)
    with pytest.raises(ValueError, match="size"):
        unwarp_to_paraboloid(ctx, comp, disk, mu=0.5, size=0)
    bad = comp.copy()
    bad[16, 16, 1] = np.inf
    with pytest.raises(ValueError, match="non-finite"):
        unwarp_to_paraboloid(ctx, bad, disk, mu=0.5, size=16)
