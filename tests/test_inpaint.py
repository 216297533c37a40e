"""Blind-spot filling (clmatcap.decompose.inpaint, paper §4.2): the Poisson solver on cases with a known
answer (a manufactured solution, a harmonic function), the radial guidance against its closed-form
solution on a disc, and the full inpainting of unwarped maps."""

from __future__ import annotations

import logging
import time

import numpy as np
import pytest

from clmatcap import conventions
from clmatcap.conventions import Disk, paraboloid_directions
from clmatcap.decompose import inpaint
from clmatcap.decompose.inpaint import inpaint_blind_spot, poisson_fill, radial_guidance
from clmatcap.decompose.paraboloid import unwarp_to_paraboloid

log = logging.getLogger(__name__)


def polar_grid(size: int):
    """Offsets (x right, y up) of the texel centres from the centre of a size × size image."""
    c = np.arange(size) + 0.5 - size / 2
    x, y = np.broadcast_arrays(c[None, :], -c[:, None])
    return x, y, np.hypot(x, y), np.arctan2(y, x)


def forward_differences(f: np.ndarray):
    return f[:, 1:] - f[:, :-1], f[1:, :] - f[:-1, :]


def poisson_residual(f, unknown, gx, gy):
    """Σ_q (f_q - f_p - v_pq) over the in-image 4-neighbours q of each unknown p, v the forward guidance."""
    res = np.zeros_like(f)
    res[:, :-1] += f[:, 1:] - f[:, :-1] - gx  # right neighbour
    res[:, 1:] += f[:, :-1] - f[:, 1:] + gx  # left neighbour
    res[:-1, :] += f[1:, :] - f[:-1, :] - gy  # neighbour below
    res[1:, :] += f[:-1, :] - f[1:, :] + gy  # neighbour above
    return res[unknown]


def smooth_map_component(disk: Disk) -> np.ndarray:
    n, _ = conventions.disk_normals(disk)
    _, phi = conventions.theta_phi(n)
    return np.stack(
        [0.6 + 0.4 * n[..., 0], 0.5 + 0.3 * np.cos(5 * phi), 0.2 + 0.8 * n[..., 1] ** 2], axis=-1
    ).astype(np.float32)


# --- the solver ----------------------------------------------------------------------------


@pytest.mark.parametrize("channels", [None, 3])
def test_manufactured_solution(channels):
    """Guidance = the discrete gradient of f: the solution is f itself."""
    size = 96
    x, y, rho, _ = polar_grid(size)
    f = np.sin(0.07 * x) * np.cos(0.05 * y) + 1e-3 * x * y + 0.5
    if channels:
        f = np.stack([f, f**2, np.exp(-rho / 40)], axis=-1)
    unknown = np.hypot(x - 7, y + 4) < 30
    image = f.copy()
    image[unknown] = 123.0  # ignored
    gx, gy = forward_differences(f)
    got = poisson_fill(image, unknown, gx, gy, tol=1e-12)
    assert got.shape == f.shape and got.dtype == np.float64
    assert np.abs(got - f).max() < 1e-5
    np.testing.assert_array_equal(got[~unknown], f[~unknown])


def test_manufactured_solution_touching_the_border():
    """The image border is a zero-flux boundary: still exact for an unknown region that reaches it."""
    size = 64
    x, y, _, _ = polar_grid(size)
    f = np.cos(0.1 * x + 0.05 * y)
    unknown = (x > 5) & (np.abs(y) < 20)  # reaches the right border
    gx, gy = forward_differences(f)
    got = poisson_fill(np.where(unknown, 0.0, f), unknown, gx, gy, tol=1e-12)
    assert np.abs(got - f).max() < 1e-5


def test_laplace_reproduces_a_harmonic_function():
    """Zero guidance: boundary values of a + b·x + c·y (discretely harmonic) are filled exactly."""
    size = 80
    x, y, _, _ = polar_grid(size)
    f = np.stack([0.3 + 0.01 * x - 0.02 * y, 1.0 - 0.005 * x, 2.0 + 0.0 * x], axis=-1)
    unknown = (np.abs(x) < 30) & (np.abs(y + 3) < 25) | (np.hypot(x + 20, y - 20) < 12)
    got = poisson_fill(np.where(unknown[..., None], -1.0, f).astype(np.float32), unknown)
    assert got.dtype == np.float32
    assert np.abs(got - f).max() < 1e-5


def test_direct_fallback_when_the_iteration_stops_short(caplog):
    size = 48
    x, y, _, _ = polar_grid(size)
    f = 0.5 + 0.2 * np.sin(0.2 * x) * np.sin(0.3 * y)
    unknown = np.hypot(x, y) < 15
    gx, gy = forward_differences(f)
    with caplog.at_level(logging.WARNING, logger="clmatcap.decompose.inpaint"):
        got = poisson_fill(f * ~unknown, unknown, gx, gy, tol=1e-15, maxiter=1)
    assert "solving" in caplog.text and "directly" in caplog.text
    assert np.abs(got - f).max() < 1e-10


def test_solver_is_built_once_per_mask():
    x, y, rho, _ = polar_grid(40)
    unknown = rho < 10
    first = inpaint._system(unknown)
    assert inpaint._system(unknown.copy()) is first
    assert inpaint._system(rho < 11) is not first


def test_solver_rejects_bad_input():
    img = np.zeros((16, 16))
    with pytest.raises(ValueError, match="touches no known"):
        poisson_fill(img, np.ones((16, 16), bool))
    with pytest.raises(ValueError, match="guidance_x"):
        poisson_fill(img, np.eye(16, dtype=bool), np.zeros((16, 16)))
    with pytest.raises(ValueError, match="does not match"):
        poisson_fill(img, np.zeros((8, 8), bool))
    bad = img.copy()
    bad[0, 0] = np.nan  # under the mask: ignored
    assert np.isfinite(poisson_fill(bad, np.eye(16, dtype=bool))).all()
    bad[0, 1] = np.nan  # a known pixel
    with pytest.raises(ValueError, match="non-finite"):
        poisson_fill(bad, np.eye(16, dtype=bool))


# --- the radial guidance -------------------------------------------------------------------


@pytest.mark.parametrize("k", [1, 3, 8])
def test_radial_fill_matches_the_disc_solution(k):
    """Boundary colours 1 + ½cos kφ around a disc of radius R: the guided fill carries mode k as
    F_k(ρ/R) = (k²x² − 4x^k)/(k² − 4) (module docstring), the membrane only as x^k."""
    size, radius = 160, 60.0
    _, _, rho, phi = polar_grid(size)
    unknown = rho < radius
    image = np.stack([1 + 0.5 * np.cos(k * phi), np.full_like(phi, 0.7), 1 + 0.3 * np.sin(k * phi)], -1)
    gx, gy, initial = radial_guidance(image, unknown)
    filled = poisson_fill(image, unknown, gx, gy, initial=initial, tol=1e-10)
    membrane = poisson_fill(image, unknown, tol=1e-10)
    np.testing.assert_allclose(filled[unknown, 1], 0.7, atol=1e-9)  # constant channel stays so
    for x in (0.25, 0.5, 0.8):
        ring = np.abs(rho / radius - x) < 0.02
        amplitude = 2 * np.mean((filled[ring, 0] - 1) * np.cos(k * phi[ring])) / 0.5
        amplitude_sin = 2 * np.mean((filled[ring, 2] - 1) * np.sin(k * phi[ring])) / 0.3
        theory = (k * k * x * x - 4 * x**k) / (k * k - 4)
        assert amplitude == pytest.approx(theory, rel=0.05)
        assert amplitude_sin == pytest.approx(theory, rel=0.05)
        lap = 2 * np.mean((membrane[ring, 0] - 1) * np.cos(k * phi[ring])) / 0.5
        assert lap == pytest.approx(x**k, rel=0.05, abs=2e-3)


def test_guidance_is_tangential_and_fades_to_the_centre():
    size = 64
    x, y, rho, phi = polar_grid(size)
    unknown = rho < 24
    image = np.stack([1 + 0.5 * np.cos(3 * phi)] * 3, -1)
    gx, gy, initial = radial_guidance(image, unknown)
    # Only edges touching the spot carry guidance; none is larger than the ring's own gradient.
    touch_x = unknown[:, 1:] | unknown[:, :-1]
    assert not gx[~touch_x].any()
    assert np.abs(gx).max() <= np.abs(np.diff(image[..., 0], axis=1)).max() + 1e-12
    # Near the centre the fade w = (ρ/R)² makes the guidance vanish.
    centre = (np.abs(x[:, :-1] + 0.5) < 2) & (np.abs(y[:, :-1]) < 2)
    assert np.abs(gx[centre]).max() < 0.02
    np.testing.assert_array_equal(initial[~unknown], image[~unknown])


# --- the full inpainting -------------------------------------------------------------------


@pytest.mark.parametrize("mu", [0.0, 0.3, 0.8])
def test_constant_ring_gives_a_constant_fill(ctx, mu):
    disk, size = Disk.inscribed(64, 64), 48
    colour = np.array([0.8, 0.5, 0.25], np.float32)
    comp = np.broadcast_to(colour, (64, 64, 3)).copy()
    pmap, known = unwarp_to_paraboloid(ctx, comp, disk, mu=mu, size=size)
    assert (~known).any()
    out = inpaint_blind_spot(pmap, known, size=size)
    np.testing.assert_allclose(out, np.broadcast_to(colour, out.shape), atol=1e-6)


@pytest.mark.parametrize("mu", [0.0, 0.5])
def test_inpainted_map_is_whole_seamless_and_non_negative(ctx, mu):
    disk, size = Disk.inscribed(80, 80), 64
    comp = smooth_map_component(disk)
    comp += np.random.default_rng(1).random(comp.shape).astype(np.float32) * 0.3
    pmap, known = unwarp_to_paraboloid(ctx, comp, disk, mu=mu, size=size)
    out = inpaint_blind_spot(pmap, known, size=size)
    assert out.shape == pmap.shape and out.dtype == np.float32
    assert np.isfinite(out).all() and (out >= 0).all()
    np.testing.assert_array_equal(out[known], pmap[known])
    # Front-half unknowns (guard-band corners in the blind spot) hold the back half at their direction.
    front_unknown = ~known[:, :size]
    if mu == 0.0:
        assert front_unknown.sum() > 0.2 * size * size
    j, i = np.nonzero(front_unknown)
    omega = conventions.paraboloid_directions(size)[j, i]
    s, t = omega[:, 0] / (1 - omega[:, 2]), omega[:, 1] / (1 - omega[:, 2])
    bx, by = (s + 1) * 0.5 * size - 0.5, (1 - t) * 0.5 * size - 0.5
    back = out[:, size:].astype(np.float64)
    i0, j0 = np.clip(np.floor(bx).astype(int), 0, size - 2), np.clip(np.floor(by).astype(int), 0, size - 2)
    ax, ay = (bx - i0)[:, None], (by - j0)[:, None]
    want = (
        (1 - ax) * (1 - ay) * back[j0, i0]
        + ax * (1 - ay) * back[j0, i0 + 1]
        + (1 - ax) * ay * back[j0 + 1, i0]
        + ax * ay * back[j0 + 1, i0 + 1]
    )
    np.testing.assert_allclose(out[j, i], want, atol=1e-5)
    # The fill stays within the range of the colours that bound it.
    assert out.max() <= pmap[known].max() + 1e-6


def test_back_half_without_known_texels_is_reached_from_the_front():
    # Small µ and a wide untrusted rim: only a disc around +z on the front half is known.
    size = 32
    j, i = np.mgrid[0:size, 0 : 2 * size]
    omega = paraboloid_directions(size)
    known = omega[..., 2] > 0.3
    pmap = np.zeros((size, 2 * size, 3), np.float32)
    pmap[known] = (0.5 + 0.4 * omega[known][:, :1]) * np.array([1.0, 0.5, 0.25], np.float32)
    out = inpaint_blind_spot(pmap, known, size=size)
    assert np.isfinite(out).all()
    np.testing.assert_array_equal(out[known], pmap[known])
    lo, hi = pmap[known].min(axis=0), pmap[known].max(axis=0)
    assert (out >= lo - 1e-5).all() and (out <= hi + 1e-5).all()
    with pytest.raises(ValueError, match="no known texel"):
        inpaint_blind_spot(pmap, np.zeros_like(known), size=size)
    with pytest.raises(ValueError, match="want a"):
        inpaint_blind_spot(np.zeros((size, size, 3), np.float32), np.ones((size, size), bool), size=size)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_values_are_refused_on_known_texels_only(bad):
    size = 32
    omega = paraboloid_directions(size)
    known = omega[..., 2] > -0.5
    pmap = np.zeros((size, 2 * size, 3), np.float32)
    pmap[known] = (0.5 + 0.4 * omega[known][:, :1]) * np.array([1.0, 0.5, 0.25], np.float32)
    clean = inpaint_blind_spot(pmap, known, size=size)
    unknown_at = tuple(np.argwhere(~known)[0])
    pmap[unknown_at + (1,)] = bad  # an unknown texel's value is never read
    np.testing.assert_array_equal(inpaint_blind_spot(pmap, known, size=size), clean)
    pmap[tuple(np.argwhere(known)[0]) + (2,)] = bad
    with pytest.raises(ValueError, match="non-finite values on known texels"):
        inpaint_blind_spot(pmap, known, size=size)


def test_convergence_on_a_512_map(ctx, record_property):
    """µ = 0 (the whole back disc unknown, 206k texels): the solve's residual is small."""
    size = 512
    disk = Disk.inscribed(256, 256)
    comp = smooth_map_component(disk)
    pmap, known = unwarp_to_paraboloid(ctx, comp, disk, mu=0.0, size=size)
    back, unknown = pmap[:, size:].astype(np.float64), ~known[:, size:]
    assert unknown.sum() > 0.78 * size * size
    gx, gy, initial = radial_guidance(back, unknown)
    start = time.perf_counter()
    filled = poisson_fill(back, unknown, gx, gy, initial=initial)
    solve_s = time.perf_counter() - start
    # The documented criterion, ||b - Af|| <= tol ||b||, with b the residual of f = 0 on Ω ...
    residual = poisson_residual(filled, unknown, gx, gy)
    rhs = poisson_residual(np.where(unknown[..., None], 0.0, back), unknown, gx, gy)
    for c in range(3):
        assert np.linalg.norm(residual[:, c]) <= 2 * inpaint.DEFAULT_TOL * np.linalg.norm(rhs[:, c])
    assert np.abs(residual).max() < 1e-4
    # ... and the solution agrees with a solve run to 1e-10.
    tight = poisson_fill(back, unknown, gx, gy, initial=filled, tol=1e-10)
    assert np.abs(filled - tight).max() < 1e-4
    inpaint._cache.clear()
    start = time.perf_counter()
    out = inpaint_blind_spot(pmap, known, size=size)
    total_s = time.perf_counter() - start
    assert np.isfinite(out).all()
    record_property("poisson_solve_512_s", round(solve_s, 3))
    record_property("inpaint_512_s", round(total_s, 3))
    log.info("S=512, mu=0: solve %.3f s, inpaint (uncached) %.3f s", solve_s, total_s)


def test_closed_form_disc_fill_agrees_with_the_poisson_solve(ctx):
    """The large blind spots of small µ are filled in closed form: same problem, same answer."""
    from clmatcap.validation.synth import demo_components

    demo = demo_components(160)
    for mu in (0.0, 0.4):
        pmap, known = unwarp_to_paraboloid(ctx, demo["low"] / 0.5, demo["disk"], mu=mu, size=160)
        disc = inpaint_blind_spot(pmap, known, size=160, method="disc")
        poisson = inpaint_blind_spot(pmap, known, size=160, method="poisson")
        span = float(poisson[~known].max() - poisson[~known].min())
        diff = np.abs(disc - poisson)[~known]
        assert diff.mean() < 2e-3 * span and diff.max() < 0.05 * span, (mu, diff.mean(), diff.max(), span)
        np.testing.assert_array_equal(disc[known], pmap[known])


def test_auto_takes_the_closed_form_for_large_discs(monkeypatch):
    size = 180  # µ = 0: the whole back disc, ~25k texels
    directions = conventions.paraboloid_directions(size)
    known = directions[..., 2] >= 0
    pmap = np.where(known[..., None], 0.5 + 0.25 * directions, 0.0).astype(np.float32)
    calls = []
    monkeypatch.setattr(inpaint, "poisson_fill", lambda *a, **k: calls.append(1))
    filled = inpaint.inpaint_blind_spot(pmap, known, size=size)
    assert not calls and np.isfinite(filled).all()
    # the fill of a linear function of the direction stays within its boundary range
    assert filled[~known].min() >= 0.25 - 1e-6 and filled[~known].max() <= 0.75 + 1e-6


@pytest.mark.parametrize("front_only", [False, True])
def test_overwrite_fills_the_callers_map_in_place_with_the_same_values(front_only):
    size = 96  # µ = 0: the closed form; front_only: the back half is reached from the front first
    directions = conventions.paraboloid_directions(size)
    known = directions[..., 2] > (0.3 if front_only else 0.0)
    pmap = np.where(known[..., None], 0.5 + 0.25 * directions, 0.0).astype(np.float32)
    untouched = pmap.copy()
    copied = inpaint_blind_spot(pmap, known, size=size)
    np.testing.assert_array_equal(pmap, untouched)  # the default leaves the caller's map alone
    assert not np.shares_memory(copied, pmap)
    in_place = inpaint_blind_spot(pmap, known, size=size, overwrite=True)
    assert in_place is pmap
    np.testing.assert_array_equal(in_place, copied)


def test_the_compiled_clipped_fill_is_numpys():
    """loops.fill_clipped writes box[unknown] = np.clip(values, lo, hi) in one pass: the same
    bits, NaN and the sign of zero included, into a strided half of a map."""
    from clmatcap.loops import fill_clipped

    rng = np.random.default_rng(3)
    choices = np.float32([0.0, -0.0, 0.5, 1.0, 2.0, np.nan, -1.0, 0.25])
    for _ in range(100):
        h, w = rng.integers(1, 30, size=2)
        expected = np.zeros((h, 2 * w, 3), np.float32)
        got = expected.copy()
        unknown = rng.uniform(size=(h, w)) < 0.5
        values = rng.choice(choices, size=(int(unknown.sum()), 3)).astype(np.float32)
        lo = rng.choice(np.float32([0.0, -0.0, 0.25, -1.0]), size=3).astype(np.float32)
        hi = np.maximum(lo, rng.choice(np.float32([0.0, -0.0, 0.5, 1.0]), size=3)).astype(np.float32)
        expected[:, w:][unknown] = np.clip(values, lo, hi)
        fill_clipped(got[:, w:], unknown, values, lo, hi)
        assert np.array_equal(got, expected, equal_nan=True)
        assert np.array_equal(np.signbit(got), np.signbit(expected))


def test_the_four_neighbour_growth_is_scipys_binary_dilation():
    from scipy import ndimage

    from clmatcap.conventions import grown

    rng = np.random.default_rng(21)
    eye = np.eye(5, dtype=bool)
    masks = [np.zeros((1, 1), bool), np.ones((1, 1), bool), eye[:1], eye[:, :1]]
    masks += [rng.random(tuple(int(v) for v in rng.integers(1, 40, 2))) < rng.uniform() for _ in range(200)]
    for k, m in enumerate(masks):
        steps = 1 + k % 3
        expected = ndimage.binary_dilation(m, iterations=steps)
        np.testing.assert_array_equal(grown(m, steps), expected, err_msg=str((m.shape, steps)))


def test_the_disc_test_reads_each_rows_ends_from_the_mask():
    from clmatcap.decompose import inpaint

    def by_texels(uj, ui, centre):  # the texel-list form it replaced
        ends = np.flatnonzero(np.diff(uj))
        ends = np.concatenate([[0], ends, ends + 1, [uj.size - 1]])
        reach = np.hypot(ui[ends] + 0.5 - centre[0], centre[1] - (uj[ends] + 0.5)).max()
        return uj.size >= inpaint.DISC_MIN_FILL * np.pi * reach**2

    rng = np.random.default_rng(22)
    seen = set()
    for k in range(60):
        h, w = (int(v) for v in rng.integers(200, 340, 2))  # past DISC_MIN_TEXELS
        yy, xx = np.mgrid[0:h, 0:w]
        centre = (float(rng.uniform(0, w)), float(rng.uniform(0, h)))
        r = rng.uniform(60, 200)
        unknown = (xx + 0.5 - centre[0]) ** 2 + (yy + 0.5 - centre[1]) ** 2 < r * r
        if k % 2:
            unknown &= rng.random((h, w)) < rng.uniform(0.3, 1.0)  # ragged: some fail the test
        uj, ui = np.nonzero(unknown)
        if uj.size < inpaint.DISC_MIN_TEXELS:
            continue
        verdict = inpaint._is_large_disc(unknown, uj.size, centre)
        assert verdict == by_texels(uj, ui, centre)
        seen.add(verdict)
    assert seen == {True, False}


def test_the_cached_front_lookup_fills_as_the_computed_one(monkeypatch):
    from clmatcap.decompose import inpaint

    size = 48
    omega = paraboloid_directions(size)
    misses = np.random.default_rng(23).random(omega.shape[:2]) < 0.02  # rim misses too
    known = (omega[..., 2] > -0.3) & ~misses
    pmap = np.where(known[..., None], 0.5 + 0.3 * omega, 0.0).astype(np.float32)
    cached = inpaint_blind_spot(pmap, known, size=size)
    assert (~known[:, :size]).any()
    monkeypatch.setattr(inpaint, "FRONT_LOOKUP_CACHED", 0)
    np.testing.assert_array_equal(inpaint_blind_spot(pmap, known, size=size), cached)
    x, y = inpaint._front_lookup(size)
    assert not x.flags.writeable and x.shape == (size, size)


def test_the_fill_tables_made_ahead_are_those_the_fill_reads(ctx, monkeypatch):
    """prepare_fill(S) leaves the front half's lookup table of size S in its cache (sizes up to
    FRONT_LOOKUP_CACHED), and a decomposition asks for it, for its map size, beside its
    separation."""
    inpaint._front_lookup.cache_clear()
    inpaint.prepare_fill(48)
    assert inpaint._front_lookup.cache_info().currsize == 1
    j, i = np.mgrid[0:48, 0:48]
    made = inpaint._front_lookup(48)
    assert inpaint._front_lookup.cache_info().hits == 1
    for a, b in zip(made, inpaint._front_lookup_at(i, j, 48), strict=True):
        np.testing.assert_array_equal(a, b)
    inpaint.prepare_fill(inpaint.FRONT_LOOKUP_CACHED + 1)  # too big to keep: nothing made
    assert inpaint._front_lookup.cache_info().currsize == 1

    from clmatcap.decompose import pipeline
    from clmatcap.validation.bench import generate

    asked = []
    monkeypatch.setattr(pipeline, "prepare_fill", asked.append)
    pipeline.decompose(ctx, pipeline.matcap_from_array(generate("smooth", 72), name="s"))
    assert asked == [72]
