"""The estimate's and the fill's host work, shared and trimmed: the same answers as the plain forms."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy import ndimage

from clmatcap import conventions
from clmatcap.conventions import Disk, disk_mask, luminance
from clmatcap.decompose import inpaint, lobes
from clmatcap.decompose import separate as sep
from clmatcap.decompose.estimate import base_color, estimate_component
from clmatcap.decompose.pipeline import (
    _disk_peak,
    estimate_filters,
    matcap_from_array,
    prepared_input,
    split_components,
    trust_map,
    untrusted_pixels,
)
from clmatcap.decompose.rois import SATURATION_LEVEL, saturation_mask
from clmatcap.settings import Settings
from clmatcap.validation.bench import generate
from clmatcap.validation.synth import demo_matcap


def _same_estimate(a, b) -> None:
    assert a.to_json() == b.to_json()
    assert a.best_pixel == b.best_pixel
    assert a.floor == b.floor


def test_estimate_component_takes_the_callers_luminance(ctx):
    rgb = np.asarray(demo_matcap(96), np.float32)
    disk = Disk.inscribed(96, 96)
    plain = estimate_component(ctx, rgb, disk)
    given = estimate_component(ctx, rgb, disk, lum=luminance(rgb))
    _same_estimate(plain, given)
    assert plain.nu > 0.0
    # a float64 component is measured on its float32 copy: a float64 luminance is not used for it
    wide = estimate_component(ctx, rgb.astype(np.float64), disk, lum=luminance(rgb.astype(np.float64)))
    _same_estimate(plain, wide)


def test_base_color_ranks_by_the_given_luminance():
    disk = Disk.inscribed(16, 16)
    image = np.zeros((16, 16, 3), np.float32)
    image[8, 8] = (1.0, 1.0, 1.0)
    image[5, 9] = (0.2, 0.1, 0.0)
    assert base_color(image, disk) == ((1.0, 1.0, 1.0), (8, 8))
    ranks = luminance(image)
    ranks[8, 8] = 0.0  # the caller has left that pixel out
    color, pixel = base_color(image, disk, lum=ranks)
    assert pixel == (9, 5)
    assert color == pytest.approx((0.2, 0.1, 0.0))


def test_trust_map_and_estimate_with_the_shared_luminance(ctx):
    settings = Settings()
    matcap, rgb, layers, _ = prepared_input(matcap_from_array(generate("sharp-noisy-8-bit", 128)), settings)
    disk = matcap.disk
    lum = luminance(rgb)
    untrusted = untrusted_pixels(rgb, disk, settings)
    assert np.array_equal(untrusted, untrusted_pixels(rgb, disk, settings, lum=lum))
    plain, given = trust_map(rgb, disk, untrusted), trust_map(rgb, disk, untrusted, lum=lum)
    for name in ("trusted", "rim_band", "saturated", "outliers"):
        assert np.array_equal(getattr(plain, name), getattr(given, name)), name
    assert plain.noise == given.noise > 0.0
    images, origin, _ = split_components(ctx, rgb, layers, disk, settings, untrusted)
    a = estimate_filters(ctx, rgb, images, origin, disk, settings, plain)
    b = estimate_filters(ctx, rgb, images, origin, disk, settings, given, lum=lum)
    for name in ("low", "high"):
        _same_estimate(a[0][name], b[0][name])
        assert a[1][name].to_json() == b[1][name].to_json()


def test_saturation_mask_per_channel_maximum():
    rng = np.random.default_rng(3)
    disk = Disk.inscribed(40, 40)
    image = rng.uniform(0.0, 1.0, (40, 40, 3)).astype(np.float32)
    image[10, 10, 2] = 0.99
    expected = disk_mask(disk) & (image.max(axis=-1) >= SATURATION_LEVEL)
    assert expected[10, 10]
    assert np.array_equal(saturation_mask(image, disk), expected)


def test_disk_peak_is_the_max_over_disk_pixels():
    rng = np.random.default_rng(4)
    disk = Disk(cx=20.0, cy=18.0, r=11.0, width=48, height=40)
    image = rng.uniform(0.0, 1.0, (40, 48, 3)).astype(np.float32)
    image[0, 0] = 5.0  # outside the disk: not counted
    assert np.array_equal(_disk_peak(image, disk), image[disk_mask(disk)].max(axis=0))


def _noise_sigma_numpy(lum, mask):
    """The numpy form lobes.noise_sigma replaced (its residuals are the compiled loop's)."""
    inner = ndimage.binary_erosion(mask)
    total = conventions.window_reduce(np.where(mask, lum, 0.0).astype(np.float64), np.add, 3)[inner]
    count = conventions.window_reduce(mask.astype(np.float64), np.add, 3)[inner]
    res = lum[inner] - total / np.maximum(count, 1e-9)
    if res.size < 16:
        return 0.0
    return float(1.4826 * np.median(np.abs(res - np.median(res))))


def _outlier_mask_numpy(lum, mask, sigma):
    """The numpy form lobes.outlier_mask replaced: candidates by separable bounds, then the
    exact median of the candidates' windows."""
    peak = float(np.max(np.abs(lum), where=mask, initial=0.0)) if mask.any() else 1.0
    limit = lobes.OUTLIER_NOISE * max(sigma, 1e-3 * peak)
    window_reduce = conventions.window_reduce
    low = window_reduce(np.where(mask, lum, np.inf), np.minimum, 3)
    high = window_reduce(np.where(mask, lum, -np.inf), np.maximum, 3)
    candidate = mask & ((lum - low > limit) | (high - lum > limit))
    whole = window_reduce(mask & np.isfinite(lum), np.minimum, 3, cval=False)
    if whole.any():
        p = np.pad(lum, 1, mode="edge")
        left, mid, right = p[:, :-2], p[:, 1:-1], p[:, 2:]
        row_median = np.maximum(np.minimum(left, mid), np.minimum(np.maximum(left, mid), right))
        lo = np.minimum(np.minimum(row_median[:-2], row_median[1:-1]), row_median[2:])
        hi = np.maximum(np.maximum(row_median[:-2], row_median[1:-1]), row_median[2:])
        candidate &= ~whole | (lum - lo > limit) | (hi - lum > limit)
    rows, cols = np.nonzero(candidate)
    out = np.zeros(mask.shape, bool)
    if rows.size == 0:
        return out
    padded, inside = np.pad(lum, 1), np.pad(mask, 1)
    taps = [(rows + dy, cols + dx) for dy in range(3) for dx in range(3)]
    window = np.stack([padded[t] for t in taps], axis=1).astype(np.float64)
    usable = np.stack([inside[t] for t in taps], axis=1) & ~np.isnan(window)
    window = np.sort(np.where(usable, window, np.inf), axis=1)
    counts = np.count_nonzero(usable, axis=1)
    upper = counts // 2
    lower = np.where(counts % 2 == 1, upper, upper - 1)
    pick = np.arange(rows.size)
    median = (window[pick, lower] + window[pick, upper]) / 2.0
    far = np.abs(lum[rows, cols] - median) > limit
    out[rows[far], cols[far]] = True
    return out


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_noise_and_outliers_compiled_equal_the_numpy_forms(dtype):
    """Bit for bit on smooth, noisy, 8-bit-quantised and real-component images, with hot and
    dead pixels, NaN and infinite values, holes in the mask and masks touching the border."""
    rng = np.random.default_rng(8)
    disk = Disk(cx=30.0, cy=27.0, r=26.0, width=61, height=56)
    images = [
        ndimage.gaussian_filter(rng.uniform(size=(56, 61)), 2.0) + rng.normal(0.0, 0.003, (56, 61)),
        np.round(ndimage.gaussian_filter(rng.uniform(size=(56, 61)), 1.5) * 255) / 255,  # ties
        rng.uniform(size=(56, 61)) ** 3,
        luminance(generate("sharp-noisy-8-bit", 61)[:56]),
    ]
    masks = [disk_mask(disk), rng.uniform(size=(56, 61)) > 0.1, np.ones((56, 61), bool)]
    for lum in images:
        lum = lum.astype(dtype)
        lum[20, 25], lum[30, 33], lum[5, 5] = 3.0, 0.0, -1.0
        for mask in masks:
            for special in (None, np.nan, np.inf):
                image = lum.copy()
                if special is not None:
                    image[28, 28] = special
                    image[0, 3] = special
                sigma = lobes.noise_sigma(image, mask)
                with np.errstate(invalid="ignore"):  # inf - inf in the numpy form
                    want = _noise_sigma_numpy(image, mask)
                assert sigma == want or (np.isnan(sigma) and np.isnan(want)), (special, sigma, want)
                for s in (sigma, 0.01, 0.0):
                    if not np.isfinite(s):
                        continue
                    with np.errstate(invalid="ignore"):
                        want = _outlier_mask_numpy(image, mask, s)
                    assert np.array_equal(lobes.outlier_mask(image, mask, s), want), (special, s)


def _peaks_reference(image, disk, trusted, count):
    """The peak finder with its maximum filter over the whole image."""
    sm = ndimage.gaussian_filter(np.where(trusted, image, 0.0), 1.0)
    w = ndimage.gaussian_filter(trusted.astype(np.float64), 1.0)
    sm = np.where(trusted & (w > 0.5), sm / np.maximum(w, 1e-9), -np.inf)
    top = float(np.max(sm))
    size = max(5, int(round(0.08 * disk.r)) | 1)
    rows, cols = np.nonzero((sm == ndimage.maximum_filter(sm, size=size)) & (sm >= lobes.PEAK_FRACTION * top))
    picked = []
    for idx in np.argsort(-sm[rows, cols]):
        r, c = int(rows[idx]), int(cols[idx])
        if all((r - pr) ** 2 + (c - pc) ** 2 >= (0.1 * disk.r) ** 2 for pr, pc in picked):
            picked.append((r, c))
            if len(picked) >= count:
                break
    return picked


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_peaks_in_the_bright_box_match_the_whole_image(seed):
    rng = np.random.default_rng(seed)
    disk = Disk.inscribed(120, 120)
    trusted = disk_mask(disk)
    image = ndimage.gaussian_filter(rng.uniform(size=(120, 120)), 3.0)
    # bright spots, one at the image's edge, where the filter's reflection matters
    for r, c in ((5, 60), (60, 60), (90, 30)):
        image[r, c] += 2.0
    found = lobes._peaks(image, disk, lobes._peak_support(trusted), 4)
    assert found == _peaks_reference(image, disk, trusted, 4)
    assert len(found) >= 2
    assert (
        lobes._peaks(image, disk, lobes._peak_support(trusted), 1)
        == _peaks_reference(image, disk, trusted, 1)
        == found[:1]
    )


def test_single_peak_with_a_tied_top_takes_the_full_search():
    disk = Disk.inscribed(64, 64)
    trusted = disk_mask(disk)
    image = np.full((64, 64), 0.5)  # a flat top: every pixel ties
    assert lobes._peaks(image, disk, lobes._peak_support(trusted), 1) == _peaks_reference(
        image, disk, trusted, 1
    )


def test_outlier_mask_and_noise_match_the_plain_forms():
    rng = np.random.default_rng(6)
    lum = ndimage.gaussian_filter(rng.uniform(size=(80, 80)), 2.0).astype(np.float32)
    lum += rng.normal(0.0, 0.002, lum.shape).astype(np.float32)
    lum[40, 41] = 2.0  # a hot pixel
    lum[12, 30] = 0.0  # a dead one
    mask = disk_mask(Disk.inscribed(80, 80))
    filled = np.where(mask, lum, 0.0).astype(np.float64)
    mean = ndimage.uniform_filter(filled, 3) / np.maximum(
        ndimage.uniform_filter(mask.astype(np.float64), 3), 1e-9
    )
    res = (lum - mean)[ndimage.binary_erosion(mask)]
    # the 3×3 sums by slicing round differently from scipy's running means: equal to 1e-9
    assert lobes.noise_sigma(lum, mask) == pytest.approx(
        float(1.4826 * np.median(np.abs(res - np.median(res)))), rel=1e-9
    )
    sigma = lobes.noise_sigma(lum, mask)
    out = lobes.outlier_mask(lum, mask, sigma)
    values = np.pad(np.where(mask, lum, np.nan).astype(np.float64), 1, constant_values=np.nan)
    windows = np.stack([values[dy : dy + 80, dx : dx + 80] for dy in range(3) for dx in range(3)], axis=-1)
    with warnings.catch_warnings():  # all-NaN windows outside the disk
        warnings.simplefilter("ignore", RuntimeWarning)
        median = np.nanmedian(np.where(mask[..., None], windows, np.nan), axis=-1)
    expected = mask & (
        np.abs(lum - median) > lobes.OUTLIER_NOISE * max(sigma, 1e-3 * float(np.abs(lum[mask]).max()))
    )
    assert np.array_equal(out, expected)
    assert out[40, 41] and out[12, 30]


def test_disc_fill_sparse_gather_is_the_four_tap_sum():
    rng = np.random.default_rng(7)
    bins = 40
    phi = rng.uniform(-np.pi, np.pi, 400)
    values = np.concatenate([rng.uniform(size=(400, 3)), np.full((400, 1), 30.0)], axis=1)
    table = inpaint._AngleTable(phi, values, bins)
    x, y = rng.uniform(-30, 30, 2000), rng.uniform(-30, 30, 2000)
    got = inpaint.disc_fill(table, 30.0, x, y, 3, key=("test-disc-fill", 7))
    angles, n_r, sampler = inpaint._disc_sampler((("test-disc-fill", 7), x.size), lambda: (x, y), bins, 30.0)
    assert np.array_equal(np.diff(sampler.indptr), np.full(x.size, 4))
    assert np.allclose(np.asarray(sampler.sum(axis=1)).ravel(), 1.0, atol=1e-6)
    # the reference: the polar grid sampled tap by tap
    modes = np.fft.rfft(table.table[:, :3], axis=0) / bins
    profiles = inpaint._mode_profiles(np.arange(modes.shape[0]), np.linspace(0.0, 1.0, n_r))
    polar = np.fft.irfft(profiles[:, :, None] * modes[None], n=angles, axis=1) * angles
    polar = np.concatenate([polar, polar[:, :1]], axis=1).reshape(-1, 3)
    dense = sampler.toarray().astype(np.float64)
    assert np.allclose(got, dense @ polar, atol=1e-5)
    # a constant boundary fills with that constant
    flat = inpaint._AngleTable(phi, np.concatenate([np.full((400, 3), 0.25), values[:, 3:]], axis=1), bins)
    assert np.allclose(inpaint.disc_fill(flat, 30.0, x, y, 3, key=("test-disc-fill", 8)), 0.25, atol=1e-6)


def test_disc_sampler_is_kept_by_its_key():
    rng = np.random.default_rng(8)
    x, y = rng.uniform(-20, 20, 300), rng.uniform(-20, 20, 300)
    first = inpaint._disc_sampler(("test-sampler-key", 300), lambda: (x, y), 32, 20.0)
    # a hit does not ask for the points (nor read or copy them): the key names them

    def unasked():
        raise AssertionError("the points were asked for on a hit")

    again = inpaint._disc_sampler(("test-sampler-key", 300), unasked, 32, 20.0)
    assert again is first
    other = inpaint._disc_sampler(("test-sampler-key", 300), lambda: (x, y), 32, 21.0)
    assert other is not first and other[1] == first[1] + 1


def test_disc_sampler_built_in_slices_is_the_one_shot_matrix(monkeypatch):
    rng = np.random.default_rng(9)
    x, y = rng.uniform(-25, 25, 1001), rng.uniform(-25, 25, 1001)
    whole = inpaint._make_sampler(x, y, 36, 25.0)[2]
    monkeypatch.setattr(inpaint, "_SAMPLER_CHUNK", 64)  # slices that do not divide the points
    sliced = inpaint._make_sampler(x, y, 36, 25.0)[2]
    assert whole.data.dtype == np.float32 and whole.indices.dtype == np.int32
    assert whole.indptr.dtype == np.int32
    for name in ("data", "indices", "indptr"):
        np.testing.assert_array_equal(getattr(sliced, name), getattr(whole, name))
    # the reference construction: the four taps of each point, tap by tap in float64
    angles, n_r = inpaint._make_sampler(x, y, 36, 25.0)[:2]
    rho = np.clip(np.hypot(x, y) / 25.0, 0.0, 1.0) * (n_r - 1)
    u = (((np.arctan2(y, x) + np.pi) / (2 * np.pi) - 0.5 / 36) % 1.0) * angles
    r0, u0 = np.minimum(rho.astype(int), n_r - 2), np.minimum(u.astype(int), angles - 1)
    base = r0 * (angles + 1) + u0
    want = np.stack([base, base + 1, base + angles + 1, base + angles + 2], axis=1).reshape(-1)
    np.testing.assert_array_equal(whole.indices, want)


def test_disc_sampler_cache_is_bounded_by_bytes(monkeypatch):
    rng = np.random.default_rng(10)
    x, y = rng.uniform(-20, 20, 500), rng.uniform(-20, 20, 500)
    one = inpaint._sampler_bytes(inpaint._make_sampler(x, y, 32, 20.0))
    monkeypatch.setattr(inpaint, "_samplers", type(inpaint._samplers)())
    monkeypatch.setattr(inpaint, "_SAMPLER_BYTES", 2 * one + one // 2)  # room for two
    first = inpaint._disc_sampler(("bytes-a", 500), lambda: (x, y), 32, 20.0)
    inpaint._disc_sampler(("bytes-b", 500), lambda: (x, y), 32, 20.0)
    assert inpaint._disc_sampler(("bytes-a", 500), lambda: (x, y), 32, 20.0) is first
    inpaint._disc_sampler(("bytes-c", 500), lambda: (x, y), 32, 20.0)  # evicts the least recently used, b
    assert len(inpaint._samplers) == 2
    assert [entry[0][0] for entry in inpaint._samplers] == ["bytes-a", "bytes-c"]
    # a sampler over the whole budget is built and returned, but not kept
    monkeypatch.setattr(inpaint, "_SAMPLER_BYTES", one - 1)
    big = inpaint._disc_sampler(("bytes-d", 500), lambda: (x, y), 32, 20.0)
    assert big[2].shape == first[2].shape
    assert all(entry[0][0] != "bytes-d" for entry in inpaint._samplers)


@pytest.mark.parametrize("size", [3, 5])
@pytest.mark.parametrize("shape", [(3, 3), (5, 9), (64, 48)])
def test_window_reduce_is_scipys_filter(shape, size):
    rng = np.random.default_rng(8)
    a = rng.uniform(size=shape).astype(np.float32)
    a[rng.uniform(size=shape) < 0.1] = np.inf
    b = np.where(np.isinf(a), -np.inf, a)
    for cval, mode in ((None, "nearest"), (np.inf, "constant")):
        kw = {"mode": mode} if cval is None else {"mode": mode, "cval": cval}
        got = conventions.window_reduce(a, np.minimum, size, cval=cval)
        assert np.array_equal(got, ndimage.minimum_filter(a, size=size, **kw))
        got = conventions.window_reduce(b, np.maximum, size, cval=None if cval is None else -cval)
        kw = {"mode": mode} if cval is None else {"mode": mode, "cval": -cval}
        assert np.array_equal(got, ndimage.maximum_filter(b, size=size, **kw))
    c = rng.uniform(size=shape)
    expected = ndimage.uniform_filter(c, size, mode="nearest") * size * size
    np.testing.assert_allclose(conventions.window_reduce(c, np.add, size), expected, rtol=1e-12)
    with pytest.raises(ValueError, match="odd"):
        conventions.window_reduce(c, np.add, 4)


def _roi_features_numpy(p, keep, pix_theta, step, reach, contrast, x, y):
    """The ROI finder's peaks and edges as numpy found them before they were compiled, sorted by
    s² (Python's stable sort): [(s², x, y, kind)]."""
    from scipy.ndimage import maximum_filter1d, minimum_filter1d

    def one_sided(filt, a):  # filt over [n - reach, n] and over [n, n + reach]
        size = reach + 1
        left = filt(a, size, axis=1, origin=reach - size // 2, mode="nearest")
        return left, filt(a, size, axis=1, origin=-(size // 2), mode="nearest")

    def shifted(a, k):  # a[:, n + k], the nearest valid end value beyond the line's ends
        out = a[:, np.clip(np.arange(a.shape[1]) + k, 0, a.shape[1] - 1)]
        return np.where(np.isfinite(out), out, a)

    valid = np.isfinite(p)
    left_min, right_min = one_sided(minimum_filter1d, np.where(valid, p, np.inf))
    left_max, right_max = one_sided(maximum_filter1d, np.where(valid, p, -np.inf))
    pix_theta, keep = pix_theta[None, 1:-1], keep[:, 1:-1]
    pl, pc, pr = p[:, :-2], p[:, 1:-1], p[:, 2:]
    cands = []
    with np.errstate(invalid="ignore", divide="ignore"):
        is_peak = (pc >= pl) & (pc > pr)
        prom = pc - np.maximum(left_min[:, 1:-1], right_min[:, 1:-1])
        curv = (pl - 2.0 * pc + pr) / (step * step)
        w2 = prom / -curv
        good = is_peak & keep & (prom >= contrast) & (curv < 0) & (w2 >= (1.5 * pix_theta) ** 2)
        for li, ni in zip(*np.nonzero(good & np.isfinite(w2))):
            cands.append((float(w2[li, ni]), float(x[li, ni + 1]), float(y[li, ni + 1]), "peak"))
        d = (pr - pl) / (2.0 * step)
        ad = np.abs(d)
        nan = np.full((ad.shape[0], 1), np.nan)
        is_edge = (ad >= np.concatenate([nan, ad[:, :-1]], axis=1)) & (
            ad > np.concatenate([ad[:, 1:], nan], axis=1)
        )
        rise = np.where(d > 0, right_max[:, 1:-1] - left_min[:, 1:-1], left_max[:, 1:-1] - right_min[:, 1:-1])
        far = shifted(p, reach)[:, 1:-1] - shifted(p, -reach)[:, 1:-1]
        dfull = np.full(p.shape, np.nan)
        dfull[:, 1:-1] = d
        d_lo = minimum_filter1d(
            np.where(np.isfinite(dfull), dfull, np.inf), 2 * reach + 1, axis=1, mode="nearest"
        )
        d_hi = maximum_filter1d(
            np.where(np.isfinite(dfull), dfull, -np.inf), 2 * reach + 1, axis=1, mode="nearest"
        )
        opposite = np.where(d > 0, -d_lo[:, 1:-1], d_hi[:, 1:-1])
        step_kept = (np.where(d > 0, far, -far) >= 0.5 * rise) & (opposite <= 0.25 * ad)
        w_e = rise / (math.sqrt(2.0 * math.pi) * ad)
        good = is_edge & keep & (rise >= contrast) & step_kept & np.isfinite(w_e) & (w_e >= 1.5 * pix_theta)
        for li, ni in zip(*np.nonzero(good)):
            cands.append((float(w_e[li, ni] ** 2), float(x[li, ni + 1]), float(y[li, ni + 1]), "edge"))
    cands.sort(key=lambda c: c[0])
    return cands


def _profiles(seed: int, lines: int = 40, n: int = 161):
    """Smoothed-looking profiles with blobs, steps, noise, flat stretches and NaN ends."""
    rng = np.random.default_rng(seed)
    t = np.linspace(-1.5, 1.5, n)
    p = np.zeros((lines, n))
    for line in range(lines):
        for _ in range(rng.integers(1, 5)):
            c, s, a = rng.uniform(-1.4, 1.4), rng.uniform(0.02, 0.3), rng.uniform(-1, 1)
            p[line] += a * (
                np.exp(-0.5 * ((t - c) / s) ** 2) if rng.uniform() < 0.5 else np.tanh((t - c) / s)
            )
        p[line] += rng.normal(scale=rng.choice([0.0, 1e-3, 3e-2]), size=n)
        if rng.uniform() < 0.3:
            p[line, rng.integers(20, n - 20) :] = p[line, 20]  # a flat stretch: ties in the windows
        if rng.uniform() < 0.4:
            p[line] = np.round(p[line] * 50.0) / 50.0  # coarse steps: equal values and slopes side by side
        cut = rng.integers(0, 12)
        if cut:
            p[line, :cut] = p[line, -cut:] = np.nan
    keep = np.isfinite(p) & (rng.uniform(size=p.shape) < 0.95)
    x, y = rng.uniform(0, 300, size=p.shape), rng.uniform(0, 300, size=p.shape)
    pix_theta = rng.uniform(0.001, 0.02, size=n)
    return p, keep, pix_theta, float(t[1] - t[0]), x, y


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("reach", [2, 7, 46])
def test_the_roi_finders_compiled_features_are_the_numpy_ones(seed, reach):
    """rois._features (clmatcap.loops.roi_features) finds the same peaks and edges, with the same
    s² to the bit and in the same order, as the numpy form it replaced."""
    from clmatcap.decompose import rois

    p, keep, pix_theta, step, x, y = _profiles(seed)
    seen = set()
    for contrast in (1e-3, 0.05, 0.3):
        expected = _roi_features_numpy(p, keep, pix_theta, step, reach, contrast, x, y)
        w2, cx, cy, is_edge = rois._features(p, keep, pix_theta, step, reach, contrast, x, y)
        got = [
            (a, b, c, "edge" if e else "peak")
            for a, b, c, e in zip(w2.tolist(), cx.tolist(), cy.tolist(), is_edge)
        ]
        assert got == expected
        seen |= {kind for *_, kind in expected}
    # a reach of 2 samples leaves the blobs' prominence to their noise, so peaks may be none there
    assert seen == {"peak", "edge"} if reach > 2 else "edge" in seen


def test_the_roi_finders_features_on_a_component_are_the_numpy_ones():
    """The same on the great-circle profiles of a real component (a bench MatCap's high part)."""
    from clmatcap.decompose import rois

    rgb = generate("sharp-noisy-8-bit", 200)
    disk = Disk.inscribed(200, 200)
    lum = luminance(np.asarray(rgb, np.float32)).astype(np.float64)
    t, step, x, y, prof, ok = rois._great_circle_profiles(lum, disk)
    p = rois._smooth_masked(prof, ok, 1.0)
    keep = np.isfinite(p) & (np.abs(np.sin(t)) <= rois.RIM_RHO)[None, :]
    pix_theta = 1.0 / (disk.r * np.maximum(np.cos(t), 1e-6))
    reach = max(2, int(round(rois.PROMINENCE_REACH / step)))
    expected = _roi_features_numpy(p, keep, pix_theta, step, reach, 0.01, x, y)
    w2, cx, cy, is_edge = rois._features(p, keep, pix_theta, step, reach, 0.01, x, y)
    assert len(expected) > 10
    assert [c[:3] for c in expected] == list(zip(w2.tolist(), cx.tolist(), cy.tolist()))


def _trusted_sources_numpy(values, disk, untrusted):
    """trust.trusted_sources as numpy took it before its closing was compiled (scipy's filters
    for the windows: minima and maxima are exact, whatever computes them)."""
    from clmatcap.decompose.trust import SPECK_CONTRAST, SPECK_PX

    mask = disk_mask(disk)
    ys, xs = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
    box = (slice(ys[0], ys[-1] + 1), slice(xs[0], xs[-1] + 1))
    inside = mask[box]
    out = np.array(values, dtype=np.float32)
    specks = np.zeros(mask.shape, bool)
    for c in range(values.shape[2]):
        v = out[box + (c,)]
        dilated = np.where(inside, v, -np.inf)
        grown = ndimage.maximum_filter(dilated, SPECK_PX, mode="constant", cval=-np.inf)
        dark = inside & (v < (1.0 - SPECK_CONTRAST) * grown)
        eroded = np.where(inside, grown, np.inf)
        closed = ndimage.minimum_filter(eroded, SPECK_PX, mode="constant", cval=np.inf)
        hit = dark & (v < (1.0 - SPECK_CONTRAST) * closed)
        v[hit] = closed[hit]
        specks[box] |= hit
    bad = ~mask | untrusted
    out[bad] = np.inf
    return out, int(np.count_nonzero(specks & ~bad))


@pytest.mark.parametrize("seed", range(4))
def test_the_compiled_speck_closing_is_the_numpy_one(seed):
    """trust.trusted_sources (loops.speck_closing) fills the same specks with the same values as
    the numpy closing it replaced: dead pixels, thin lines, clusters, HDR values, a dark rim,
    an off-centre disk whose bounding box is not the image's."""
    from clmatcap.decompose.trust import trusted_sources

    rng = np.random.default_rng(seed)
    h, w = 70 + seed, 90 - seed
    disk = Disk(cx=40.3 + seed, cy=36.7, r=30.5 + seed, width=w, height=h)
    rgb = rng.uniform(0.2, 1.0, size=(h, w, 3)).astype(np.float32)
    rgb *= np.float32(10.0 ** rng.uniform(-1, 2))  # HDR scales too
    for _ in range(30):  # dead pixels and 1-3 px clusters, in one channel or all
        y, x = rng.integers(0, h - 3), rng.integers(0, w - 3)
        size = rng.integers(1, 4)
        rgb[y : y + size, x : x + size, rng.integers(0, 3) if rng.uniform() < 0.5 else slice(None)] = 0.0
    rgb[30, 10:60] *= 0.1  # a thin dark line
    rgb = np.round(rgb * 64.0) / 64.0  # ties in the windows
    untrusted = sep.rim_band_mask(disk, 2.0)
    got, count = trusted_sources(rgb, disk, untrusted)
    expected, expected_count = _trusted_sources_numpy(rgb, disk, untrusted)
    assert count == expected_count and count > 0
    assert np.array_equal(got, expected)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_compiled_window_maximum_is_scipys_maximum_filter(dtype):
    from clmatcap.loops import window_maximum

    rng = np.random.default_rng(11)
    cases = [(1, 1, 0), (1, 9, 3), (7, 1, 5), (5, 6, 20), (40, 33, 15), (64, 64, 2)]
    cases += [(int(h), int(w), int(half)) for h, w, half in rng.integers(1, 50, (40, 3))]
    for k, (h, w, half) in enumerate(cases):
        a = rng.normal(size=(h, w))
        if k % 3 == 0:
            a[rng.random((h, w)) < 0.4] = -np.inf  # the peaks' smoothed image outside its support
        if k % 4 == 0:
            a = np.round(a)  # ties
        a = a.astype(dtype)
        out = np.empty_like(a)
        window_maximum(a, half, out)
        np.testing.assert_array_equal(
            out, ndimage.maximum_filter(a, size=2 * half + 1), err_msg=str((h, w, half))
        )


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_compiled_blur_is_scipys_gaussian_filter_bit_for_bit(dtype):
    from clmatcap.loops import symmetric_blur

    rng = np.random.default_rng(12)
    shapes = [(1, 1), (1, 7), (6, 1), (3, 4), (9, 9), (57, 70)]
    for k, (h, w) in enumerate(shapes + [tuple(int(v) for v in rng.integers(1, 60, 2)) for _ in range(20)]):
        sigma = (1.0, 0.6, 2.5)[k % 3]
        a = (rng.normal(size=(h, w)) * 10.0 ** rng.uniform(-4, 4)).astype(dtype)
        out = np.empty_like(a)
        symmetric_blur(a, lobes._peak_kernel(sigma), out)
        reference = ndimage.gaussian_filter(a, sigma)
        assert out.dtype == reference.dtype
        np.testing.assert_array_equal(out, reference, err_msg=str((h, w, sigma)))
    mask = disk_mask(Disk.inscribed(50, 50))
    np.testing.assert_array_equal(
        lobes._smoothed(mask.astype(np.float64)), ndimage.gaussian_filter(mask.astype(np.float64), 1.0)
    )


def test_the_one_partition_median_is_numpys():
    from clmatcap.loops import median

    rng = np.random.default_rng(13)
    arrays = [np.array([1.0]), np.array([2.0, 1.0]), np.array([3.0, np.nan, 1.0]), np.full(6, 0.25)]
    for k in range(400):
        n = int(rng.integers(1, 400)) if k % 10 else int(rng.integers(1000, 20000))
        x = rng.normal(size=n) * 10.0 ** rng.uniform(-6, 6)
        if k % 3 == 0:
            x = np.abs(np.round(x * 3))  # ties, and no negative zero (the one difference allowed)
        arrays.append(x.astype(np.float32) if k % 2 else x)
    for x in arrays:
        ours, theirs = median(x), np.median(x)
        assert type(ours) is type(theirs)
        assert np.asarray(ours).tobytes() == np.asarray(theirs).tobytes(), (x.size, x.dtype)
    with pytest.warns(RuntimeWarning):  # numpy's own answer for an empty array
        assert np.isnan(median(np.zeros(0)))
