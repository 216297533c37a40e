"""The whole decomposition of one MatCap (paper §3 and §4), and its files.

Stages, in order (each timed):

``read``      the image in the working space, its sphere's disk (:mod:`clmatcap.io.images`),
              JPEG inputs lightly smoothed;
``separate``  low/high components by the hemispherical opening over trusted
              sources (§4.1, :mod:`clmatcap.decompose.separate`), unless the file holds
              the artist's layers;
``estimate``  per component α0, ν, µ: by the fit of the §3 model
              (:mod:`clmatcap.decompose.lobes`), or by variance signatures in user boxes
              (§3.3, :mod:`clmatcap.decompose.estimate`); and the quality verdicts
              (:mod:`clmatcap.decompose.quality`);
``unwarp``    per component, divide by α0 and unwarp with µ into a dual
              paraboloid map (§4.2, :mod:`clmatcap.decompose.paraboloid`);
``inpaint``   fill the blind spot (§4.2, :mod:`clmatcap.decompose.inpaint`);
``write``     ``NAME.low.exr``, ``NAME.high.exr`` and ``NAME.json``.

Size: about 800 lines, one module because it is the stages' one caller: the
analysis that ``estimate`` shares with ``convert`` (input preparation, trust,
filters, verdicts) and the run that turns it into maps and files read as one
sequence; each stage's own work lives in its module.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pyopencl as cl
from scipy import ndimage

from clmatcap.conventions import Disk, disk_mask, luminance, mu_of_nu
from clmatcap.decompose.estimate import NU_FALLBACK, ComponentEstimate, base_color, estimate_component
from clmatcap.decompose.inpaint import inpaint_blind_spot, prepare_fill
from clmatcap.decompose.lobes import (
    NU_HIGH_BOUNDS,
    NU_LOW_BOUNDS,
    LobeFit,
    fit_lobes,
    noise_sigma,
    outlier_mask,
    seed_peaks,
)
from clmatcap.decompose.paraboloid import unwarp_to_paraboloid
from clmatcap.decompose.quality import (
    BLACK_FRACTION,
    BLACK_LEVEL,
    FIT_UNEXPLAINED_MAX,
    WEAK_LOW,
    WEAK_SIGNATURES,
    Verdict,
    combine,
)
from clmatcap.decompose.rois import saturation_mask
from clmatcap.decompose.separate import (
    AA_RATIO,
    AA_RATIO_MAPS,
    METHODS,
    RIM_BAND_PX,
    rim_band_mask,
    separate,
    untrusted_rim,
)
from clmatcap.decompose.signatures import SIGNALS
from clmatcap.format.sidecar import new_sidecar, write_set
from clmatcap.io.images import MatCap, read_matcap, srgb_encode, write_exr
from clmatcap.opencl.device import device_name
from clmatcap.settings import Settings

log = logging.getLogger(__name__)

Box = tuple[int, int, int, int]

# JPEG's block noise is carried by the warp from the rim over much of the
# back of the maps; a Gaussian of this std (pixels) removes most of it and
# widens a lobe by (σ/r)² rad², which the estimate takes off again.
JPEG_SIGMA_PX = 0.7

#: Maps of more texels than this (2·S², i.e. S > 1024) are made one component after
#: the other instead of side by side: each component's unwarp and blind-spot fill
#: needs several times its map's size at once (a 2048² MatCap peaks at 1.5 GB so,
#: 1.9 GB side by side, in the same time on 2 cores).  Smaller maps gain the second core.
SERIAL_MAP_TEXELS = 2 * 1024 * 1024

#: The forward-model fit starts ν_high at the automatic signatures' ν, unless they warn that
#: it was not measured (a fallback, or no window settled): it starts at a glossy lobe then.
#: A rough start on a sharp highlight stays in a rough basin (two 8-bit highlights of
#: Phong 300 and 900 at 400² were read as ν_high = 0.43, 23% unexplained; from 0.01,
#: ν_high = 8e-4 and 5% unexplained), while a glossy start still climbs to a rough lobe.
UNMEASURED_SIGNATURES = ("widest_window", "no_valid_signature")
NU_HIGH_START_UNMEASURED = 0.01


@dataclass
class Component:
    """One of the two components, from MatCap space to its dual paraboloid map."""

    name: str
    origin: str  # "opening" or "layer"
    image: np.ndarray  # (H, W, 3) MatCap space, linear
    estimate: ComponentEstimate
    pmap: np.ndarray  # (S, 2S, 3) white-balanced dual paraboloid map
    known: np.ndarray  # (S, 2S) texels seen by the MatCap (False: blind spot)
    quality: Verdict = field(default_factory=Verdict)
    fit: LobeFit | None = None  # the forward-model fit that gave ν, if one did

    @property
    def balanced(self) -> np.ndarray:
        """``image / α0``, what the map was unwarped from: made on each access, so a decomposition
        holds no full-size copy of it (a 4096² component is 200 MB)."""
        return _white_balance(self.image, self.estimate.base_color)


@dataclass
class Decomposition:
    matcap: MatCap
    settings: Settings
    size: int
    low: Component
    high: Component
    device: str
    timings_s: dict = field(default_factory=dict)
    untrusted: np.ndarray | None = None  # (H, W) rim pixels the maps leave out

    @property
    def components(self) -> tuple[Component, Component]:
        return self.low, self.high

    def sidecar(self, stem: str) -> dict:
        """The JSON sidecar (schema ``clmatcap.decomposition/1``) for files named ``stem.*``.

        Each call draws a fresh set identity (:class:`clmatcap.format.sidecar.Identity`).
        """
        source = dict(self.matcap.source)
        source.setdefault("colorspace", self.matcap.colorspace)
        source["layers"] = self.low.origin == "layer"
        disk = self.matcap.disk
        method = (source.get("disk") or {}).get("method", "inscribed")
        origin = {"background": "detected", "outline": "detected"}.get(method, method)
        rim = int(np.count_nonzero(self.untrusted)) if self.untrusted is not None else 0
        return new_sidecar(
            source=source,
            disk={"cx": disk.cx, "cy": disk.cy, "r": disk.r, "origin": origin, "untrusted_rim_pixels": rim},
            size=self.size,
            components={c.name: self._component_json(c, stem) for c in self.components},
            device=self.device,
            settings=self.settings.as_dict(),
            timings_s=self.timings_s,
            warnings=self.matcap.warnings,
            extra={
                "working_space": self.settings.working_space,
                "quality": combine({c.name: c.quality for c in self.components}),
            },
        )

    @staticmethod
    def _component_json(c: Component, stem: str) -> dict:
        data = c.estimate.to_json()
        data.update(
            {
                "file": f"{stem}.{c.name}.exr",
                "origin": c.origin,
                "estimator": estimator_of(c.estimate),
                "blind_spot_fraction": round(float(1.0 - c.known.mean()), 6),
                "quality": c.quality.to_json(),
            }
        )
        fit = c.fit
        if fit is not None:
            data["fit"] = {
                "unexplained": round(float(fit.residual), 6),
                "samples": fit.samples,
                "lights": [[round(float(x), 6) for x in d] for d in fit.lights],
            }
        return data


def _disk_peak(image: np.ndarray, disk: Disk) -> np.ndarray:
    """Each channel's maximum over the disk, channel by channel (ten times faster than a reduction
    over the pixels copied out), with no copy of the pixels."""
    if not image.size:
        return np.zeros(3)
    mask = disk_mask(disk)
    if not mask.any():
        return image[mask].max(axis=0)  # no disk pixel: the same error as indexing would give
    peaks = [np.max(image[..., c], where=mask, initial=-np.inf) for c in range(image.shape[-1])]
    return np.array(peaks, dtype=image.dtype)


def _fill_dark_channels(
    estimate: ComponentEstimate, image: np.ndarray, disk: Disk, peak: np.ndarray | None = None
) -> ComponentEstimate:
    """A channel that is 0 at the brightest pixel but not elsewhere takes its own maximum as α0.

    §3.2 reads α0 at the pixel of maximum luminance; when that pixel has, say,
    no blue while other parts of the component do (iridescent highlights),
    dividing by it would lose the blue entirely.  ``peak`` is ``_disk_peak(image, disk)``
    when the caller has it.
    """
    alpha0 = np.asarray(estimate.base_color, dtype=np.float64)
    peak = _disk_peak(image, disk) if peak is None else peak
    dark = (alpha0 <= 1e-6 * max(float(peak.max()), 1e-30)) & (peak > 0)
    if not dark.any():
        return estimate
    alpha0 = np.where(dark, peak, alpha0)
    return replace(
        estimate,
        base_color=tuple(float(c) for c in alpha0),
        warnings=[*estimate.warnings, "base_color_channel_from_max"],
    )


def _white_balance(image: np.ndarray, base_color) -> np.ndarray:
    """R* = R / α0 per channel (§4.2); a channel with α0 = 0 holds nothing and stays 0."""
    alpha0 = np.asarray(base_color, dtype=np.float32)
    safe = np.where(alpha0 > 0, alpha0, 1.0).astype(np.float32)
    # In place on the one quotient: no full-size temporaries beyond the result.
    out = np.divide(image, safe)
    out[..., ~(alpha0 > 0)] = 0.0
    return out.astype(np.float32, copy=False)


def matcap_from_array(
    rgb: np.ndarray,
    *,
    disk: Disk | None = None,
    layers: tuple[np.ndarray, np.ndarray] | None = None,
    name: str = "array",
) -> MatCap:
    """Wrap an in-memory linear MatCap (H, W, 3) for :func:`decompose` (tests, benchmarks)."""
    rgb = np.ascontiguousarray(rgb, dtype=np.float32)
    h, w = rgb.shape[:2]
    disk = disk if disk is not None else Disk.inscribed(w, h)
    digest = hashlib.sha256(rgb.tobytes()).hexdigest()
    source = {
        "path": name,
        "sha256": digest,
        "width": w,
        "height": h,
        "colorspace": "linear",
        "format": "array",
        "disk": {**disk.as_dict(), "method": "given"},
    }
    return MatCap(
        path=Path(name), rgb=rgb, layers=layers, alpha=None, disk=disk, colorspace="linear", source=source
    )


@dataclass
class Trust:
    """Which pixels of the input take part in the estimation, and why others do not."""

    trusted: np.ndarray  # (H, W) bool
    rim_band: np.ndarray  # (H, W) bool: the untrusted outer band
    saturated: np.ndarray  # (H, W) bool: clamped LDR pixels
    outliers: np.ndarray  # (H, W) bool: isolated specks (dead pixels)
    noise: float  # robust noise level of the luminance
    untrusted: np.ndarray | None = None  # rim pixels found untrusted (dark ring, anti-aliased blend)
    specks: int = 0  # dark specks the opening filled


def trust_map(
    rgb: np.ndarray, disk: Disk, untrusted: np.ndarray | None, *, lum: np.ndarray | None = None
) -> Trust:
    """The pixels the estimation may use: the disk less its outer band (at least ``RIM_BAND_PX``,
    and every untrusted rim pixel), clamped pixels and specks.

    ``lum`` is ``luminance(rgb)`` when the caller has it already.
    """
    mask = disk_mask(disk)
    band = rim_band_mask(disk, RIM_BAND_PX)
    if untrusted is not None:
        band = band | untrusted
    saturated = saturation_mask(rgb, disk)
    lum = luminance(rgb) if lum is None else lum
    inner = mask & ~band
    noise = noise_sigma(lum, inner)
    outliers = outlier_mask(lum, inner, noise)
    return Trust(inner & ~saturated & ~outliers, band, saturated, outliers, noise, untrusted)


def _base_color(
    image: np.ndarray, disk: Disk, trusted: np.ndarray, lum: np.ndarray
) -> tuple[float, float, float]:
    """α0 (§3.2) read over trusted pixels only: a hot pixel or a bright rim must not set it.

    ``lum`` is ``luminance(image)``: the luminance of the trusted pixels, 0 elsewhere, is that of
    the image with its untrusted pixels set to 0.
    """
    if not trusted.any():
        return base_color(image, disk, lum=lum)[0]
    return base_color(image, disk, lum=np.where(trusted, lum, np.float32(0.0)).astype(lum.dtype))[0]


def _fit_component_lobes(
    lum: np.ndarray,
    disk: Disk,
    trust: Trust,
    seeds: dict,
    origin: str,
    nu_high_start: float,
    peaks=None,
) -> dict[str, LobeFit]:
    """The forward-model fit (:mod:`clmatcap.decompose.lobes`) that gives each component's ν, {name: fit}.

    ``seeds`` holds each component's luminance; ``peaks`` their :func:`_seed_peaks`, when found
    already (the opening's components only).
    """
    if origin == "opening":
        fit = fit_lobes(
            lum,
            disk,
            trusted=trust.trusted,
            seeds_high=seeds["high"],
            seeds_low=seeds["low"],
            nu_high_start=nu_high_start,
            noise=trust.noise,
            peaks=peaks,
        )
        return {} if fit is None else {"low": fit, "high": fit}
    # The artist's layers are separate filters of the same lights: each is
    # fitted alone, with lights seeded from the specular layer's highlights.
    fits = {}
    for name in ("low", "high"):
        fit = fit_lobes(
            seeds[name],
            disk,
            trusted=trust.trusted,
            seeds_high=seeds["high"],
            seeds_low=seeds["low"],
            filters=(name,),
            nu_high_start=nu_high_start,
        )
        if fit is not None:
            fits[name] = fit
    return fits


def _seed_peaks(lum: np.ndarray, disk: Disk, trusted: np.ndarray, high: np.ndarray, low: np.ndarray):
    """:func:`clmatcap.decompose.lobes.seed_peaks` on the pixels the opening's fit reads."""
    return seed_peaks(lum, disk, trusted & disk_mask(disk), high, low)


def _model_estimate(name: str, fit: LobeFit, color, verdict: Verdict) -> ComponentEstimate:
    """A component's estimate from the forward-model fit, with the verdicts its fit calls for."""
    nu = fit.nu[name]
    if fit.residual > FIT_UNEXPLAINED_MAX:
        verdict.add(
            "suspect",
            "poor_fit",
            f"the two-lobe model leaves {100 * fit.residual:.0f}% of the image unexplained: ν is approximate",
        )
    bounds = NU_LOW_BOUNDS if name == "low" else NU_HIGH_BOUNDS
    if not bounds[0] * 1.01 < nu < bounds[1] * 0.99:
        verdict.add("suspect", "nu_at_bound", f"ν = {nu:.3g} sits at the edge of its range")
    return ComponentEstimate(color, nu, mu_of_nu(nu), 0.0, "model", [], True, [])


def _weak_signatures(est: ComponentEstimate, verdict: Verdict, *, skip: tuple[str, ...] = ()) -> None:
    """The signature warnings that make a ν suspect, as verdicts."""
    for warning in est.warnings:
        if warning in WEAK_SIGNATURES and warning not in skip:
            verdict.add("suspect", warning, WEAK_SIGNATURES[warning])


def estimate_filters(
    ctx: cl.Context,
    rgb: np.ndarray,
    images: dict[str, np.ndarray],
    origin: str,
    disk: Disk,
    settings: Settings,
    trust: Trust | None = None,
    *,
    lum: np.ndarray | None = None,
) -> tuple[dict[str, ComponentEstimate], dict[str, Verdict], dict[str, LobeFit]]:
    """α0, ν and µ of both components, and their quality verdicts (paper §3).

    One path for ``convert`` and ``estimate``: a component with user ROIs is
    measured by the paper's variance signatures in those boxes, with its own
    signal; a component without is measured by the forward-model fit over the
    whole trusted disk.  A fit that fails, or boxes that give no valid
    signature, fall back to the other method, and the verdict says so.

    Parameters
    ----------
    rgb : (H, W, 3) the input in the working space, ≥ 0.
    images : {"low": ..., "high": ...} the two components, same space.
    origin : "opening" or "layer".
    lum : (H, W) ``luminance(rgb)``, when the caller has it already.
    """
    lum = luminance(rgb) if lum is None else lum
    trust = trust or trust_map(rgb, disk, untrusted_pixels(rgb, disk, settings, lum=lum), lum=lum)
    # Each component's luminance, computed once: it seeds the fit and picks α0 and the ROIs.
    lums = {name: luminance(img) for name, img in images.items()}
    rois = {"low": settings.rois_low, "high": settings.rois_high}
    verdicts = {name: Verdict() for name in ("low", "high")}
    estimates: dict[str, ComponentEstimate] = {}

    fits = None
    fitted: dict[str, LobeFit] = {}
    start = None
    later: dict = {}  # what a side thread computes beside the fit

    def automatic_signatures() -> ComponentEstimate:
        """The paper's signatures on the high component in automatic boxes, computed once when needed:
        they give the fit its starting ν_high (and so the density of its samples)."""
        nonlocal start
        if start is None:
            start = estimate_component(
                ctx, images["high"], disk, signal="auto", saturated=trust.saturated, lum=lums["high"]
            )
        return start

    for name in ("low", "high"):
        image = images[name]
        color = _base_color(image, disk, trust.trusted, lums[name])
        verdict = verdicts[name]
        est = None
        if rois[name]:
            est = estimate_component(
                ctx,
                image,
                disk,
                rois=[list(b) for b in rois[name]],
                signal=settings.signal_of(name),
                saturated=trust.saturated,
                lum=lums[name],
            )
            _weak_signatures(est, verdict)
            if "no_valid_signature" in est.warnings:
                est = None
        if est is None and color != (0.0, 0.0, 0.0):
            if fits is None:
                # The opening's fit seeds its lights at peaks that do not depend on the starting
                # ν: a side thread finds them while the signatures measure it (numpy and scipy
                # release the GIL); big images find them after, which bounds the memory.
                opening = origin == "opening"
                beside = opening and 2 * disk.width * disk.height <= SERIAL_MAP_TEXELS
                with ThreadPoolExecutor(max_workers=1) if beside else nullcontext() as side:
                    peaks = (
                        _beside(side, _seed_peaks, lum, disk, trust.trusted, lums["high"], lums["low"])
                        if opening
                        else lambda: None
                    )
                    if side is not None:  # and what the verdicts read, while the fit runs
                        later = {n: _beside(side, _disk_peak, images[n], disk) for n in ("low", "high")}
                        later["statistics"] = _beside(side, _trusted_statistics, lum, trust)
                    start_est = automatic_signatures()
                    nu_high_start = (
                        NU_HIGH_START_UNMEASURED
                        if any(w in UNMEASURED_SIGNATURES for w in start_est.warnings)
                        else float(np.clip(start_est.nu, 1e-3, 0.2))
                    )
                    fits = _fit_component_lobes(lum, disk, trust, lums, origin, nu_high_start, peaks())
            if name in fits:
                fitted[name] = fits[name]
                est = _model_estimate(name, fits[name], color, verdict)
            else:
                # No fit: the paper's signatures with automatic boxes, as they are.
                est = (
                    automatic_signatures()
                    if name == "high"
                    else estimate_component(
                        ctx,
                        image,
                        disk,
                        signal=settings.signal_of(name),
                        saturated=trust.saturated,
                        lum=lums[name],
                    )
                )
                verdict.add(
                    "suspect", "no_fit", "the forward-model fit failed: ν from automatic variance signatures"
                )
                _weak_signatures(est, verdict, skip=("no_valid_signature",))
        if est is None:  # black component
            est = ComponentEstimate(
                (0.0, 0.0, 0.0),
                NU_FALLBACK,
                mu_of_nu(NU_FALLBACK),
                0.0,
                "model",
                [],
                not rois[name],
                ["zero_component"],
            )
        est = replace(est, base_color=color) if color != (0.0, 0.0, 0.0) else est
        estimates[name] = _fill_dark_channels(est, image, disk, later[name]() if name in later else None)
    statistics = later["statistics"]() if "statistics" in later else _trusted_statistics(lum, trust)
    _judge_components(estimates, verdicts, statistics, trust, origin)
    return estimates, verdicts, fitted


def _trusted_statistics(lum: np.ndarray, trust: Trust) -> tuple[float, float, float]:
    """The input luminance's peak, the fraction of it that is black, and its median, over the
    trusted pixels: what :func:`_judge_components` reads."""
    values = lum[trust.trusted]  # taken out once for the statistics
    peak = float(values.max()) if values.size else 0.0
    bright = float(np.percentile(values, 99.0)) if values.size else 0.0
    black = float(np.mean(values <= BLACK_LEVEL * bright)) if bright > 0 else 1.0
    # "Nearly empty" is judged against the input's typical level, not its
    # peak: an HDR sun would make any diffuse layer look empty.
    typical = float(np.median(values)) if values.size else 0.0
    return peak, black, typical


def _judge_components(estimates, verdicts, statistics, trust: Trust, origin: str) -> None:
    """Verdicts on what the components hold (module :mod:`clmatcap.decompose.quality`), from the
    input luminance's :func:`_trusted_statistics`."""
    peak, black, typical = statistics
    low_peak = luminance(np.asarray(estimates["low"].base_color))
    if peak <= 0.0:
        for v in verdicts.values():
            v.add("degenerate", "black_input", "the input is black: nothing to decompose")
    elif low_peak <= 1e-4 * peak or low_peak < WEAK_LOW * typical:
        share = (
            f"{100 * low_peak / typical:.1f}% of the input's median"
            if typical > 0
            else "the input's median is 0"
        )
        if origin == "layer":
            verdicts["low"].add(
                "suspect", "black_base", f"the file's diffuse layer is (nearly) black ({share})"
            )
        elif black >= BLACK_FRACTION:
            verdicts["low"].add(
                "suspect",
                "black_base",
                f"low component (nearly) empty ({share}): the input's "
                f"base is black ({100 * black:.0f}% of the disk)",
            )
        elif low_peak <= 1e-4 * peak:
            verdicts["low"].add(
                "degenerate", "empty_low", "low component empty although the input's base is not black"
            )
        else:
            verdicts["low"].add("suspect", "weak_low", f"low component nearly empty ({share})")
    if peak > 0.0 and luminance(np.asarray(estimates["high"].base_color)) <= 0.0:
        verdicts["high"].add("suspect", "empty_high", "no high-frequency component: the input is smooth")
    if trust.untrusted is not None and trust.untrusted.any():
        verdicts["low"].add(
            "ok",
            "dark_rim_excluded",
            f"a dark rim ({int(trust.untrusted.sum())} px) was left out of the erosion and the estimate",
        )
    if trust.specks:
        verdicts["low"].add(
            "ok",
            "specks_filled",
            f"{trust.specks} dark speck pixel(s) (dead pixels, thin outlines) were filled before the erosion",
        )
    if trust.saturated.any():
        verdicts["high"].add(
            "ok",
            "clamped_highlight",
            "the input's highlight is clamped: its core is left out of the estimate",
        )


def untrusted_pixels(
    rgb: np.ndarray,
    disk: Disk,
    settings: Settings,
    *,
    ratio: float = AA_RATIO,
    ring: bool = True,
    lum: np.ndarray | None = None,
) -> np.ndarray | None:
    """The rim pixels left out: the band the settings give, or those found on the input.

    The paper's openings (``blocks``, ``reference``) trust every pixel unless
    a band is given.  ``ratio``, ``ring``: see :func:`clmatcap.decompose.separate.untrusted_rim`;
    ``lum`` is ``luminance(rgb)`` when the caller has it already.
    """
    if settings.rim_band is None and settings.opening in METHODS:
        return None
    lum = luminance(rgb) if lum is None else lum
    return untrusted_rim(lum, disk, band_px=settings.rim_band, ratio=ratio, ring=ring)


@dataclass
class Analysis:
    """The input split and measured (§3, §4.1): everything before the maps."""

    matcap: MatCap
    rgb: np.ndarray  # the input in the working space, ≥ 0 (denoised if lossy)
    images: dict[str, np.ndarray]  # "low", "high" components
    origin: str  # "opening" or "layer"
    estimates: dict[str, ComponentEstimate]
    verdicts: dict[str, Verdict]
    fits: dict[str, LobeFit]
    unseen: np.ndarray | None  # rim pixels the maps leave out


def prepared_input(matcap: MatCap | str | Path, settings: Settings):
    """The MatCap read, and its values (and layers) in the working space, lossy inputs smoothed.

    Returns ``(matcap, rgb, layers, sigma)``: ``sigma`` is the smoothing's
    std in pixels (0 when none), whose variance the estimate takes off again.
    """
    if not isinstance(matcap, MatCap):
        matcap = read_matcap(
            matcap, colorspace=settings.colorspace, disk=settings.disk, separate=settings.separate
        )
    rgb, layers = working_values(matcap, settings.working_space)
    sigma = _denoise_sigma(matcap, settings) if layers is None else 0.0
    if sigma > 0.0:
        rgb = denoise_lossy(rgb, matcap.disk, sigma)
    return matcap, rgb, layers, sigma


def estimator_of(est: ComponentEstimate) -> str:
    """How a ν was measured: ``signatures`` (user boxes, or the fallback) or ``fit``."""
    return "signatures" if est.signal in SIGNALS else "fit"


def _beside(pool: ThreadPoolExecutor | None, fn, *args, **kwargs):
    """A function giving ``fn(*args, **kwargs)``: computed on ``pool`` while the caller works
    on, or when called if there is no pool."""
    if pool is None:
        return functools.partial(fn, *args, **kwargs)
    return pool.submit(fn, *args, **kwargs).result


def analyse(
    ctx: cl.Context,
    matcap: MatCap | str | Path,
    *,
    settings: Settings = Settings(),  # noqa: B008 - frozen, immutable
    timings: dict | None = None,
) -> Analysis:
    """Read, separate and estimate one MatCap: the one path ``convert`` and ``estimate`` share.

    ``timings``, when given, receives the ``read``, ``separate`` and
    ``estimate`` stage times.
    """
    timings = {} if timings is None else timings
    t = time.perf_counter()
    matcap, rgb, layers, sigma = prepared_input(matcap, settings)
    timings["read"] = time.perf_counter() - t
    disk = matcap.disk
    t = time.perf_counter()
    lum = luminance(rgb)  # once: the rim tests, the trust map, the fit and the verdicts read it
    untrusted = untrusted_pixels(rgb, disk, settings, lum=lum)
    # The trust map and the maps' unseen pixels do not depend on the separation: a side thread
    # makes them while the host mostly waits on the device's opening (numpy releases the GIL).
    # Big images make them after it instead, which bounds the memory as the maps' stages do.
    beside = 2 * disk.width * disk.height <= SERIAL_MAP_TEXELS
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="clmatcap-trust") if beside else nullcontext()
    with pool as side:
        trusted = _beside(side, trust_map, rgb, disk, untrusted, lum=lum)
        unseen = _beside(
            side, untrusted_pixels, rgb, disk, settings, ratio=AA_RATIO_MAPS, ring=False, lum=lum
        )
        if side is not None:  # and the maps' fill's tables for their size, if it is new
            side.submit(prepare_fill, settings.paraboloid_size or disk.diameter)
        images, origin, specks = split_components(ctx, rgb, layers, disk, settings, untrusted)
        timings["separate"] = time.perf_counter() - t
        t = time.perf_counter()
        trust = replace(trusted(), specks=specks)
        unseen = unseen()

    estimates, verdicts, fits = estimate_filters(ctx, rgb, images, origin, disk, settings, trust, lum=lum)
    if sigma > 0.0:  # the blur's own variance, at the disk centre, is not the material's
        estimates = {name: _unblurred(est, (sigma / disk.r) ** 2) for name, est in estimates.items()}
        verdicts["high"].add("ok", "denoised", f"lossy input: smoothed by a {sigma:g} px Gaussian first")
    timings["estimate"] = time.perf_counter() - t
    return Analysis(matcap, rgb, images, origin, estimates, verdicts, fits, unseen)


def decompose(
    ctx: cl.Context,
    matcap: MatCap | str | Path,
    *,
    settings: Settings = Settings(),  # noqa: B008 - frozen, immutable
) -> Decomposition:
    """Decompose one MatCap into two white-balanced dual paraboloid maps.

    Parameters
    ----------
    ctx : pyopencl.Context
        Device for the kernels.
    matcap : MatCap or path
        A MatCap already read, or a file to read (with ``settings.colorspace``,
        ``settings.disk`` and ``settings.separate``).
    settings : Settings, keyword-only

    Returns
    -------
    Decomposition
    """
    t0 = time.perf_counter()
    timings: dict = {}
    analysis = analyse(ctx, matcap, settings=settings, timings=timings)
    matcap, disk, images, estimates = (
        analysis.matcap,
        analysis.matcap.disk,
        analysis.images,
        analysis.estimates,
    )
    size = settings.paraboloid_size or disk.diameter
    unseen, origin, verdicts, fits = analysis.unseen, analysis.origin, analysis.verdicts, analysis.fits
    del analysis  # its working-space copy of the input is not needed for the maps

    def component_chain(name: str) -> dict:
        """§4.2 for one component, timed stage by stage."""
        stage = {}
        est = estimates[name]
        t = time.perf_counter()
        white = _white_balance(images[name], est.base_color)
        pmap, known = unwarp_to_paraboloid(ctx, white, disk, mu=est.mu, size=size, untrusted=unseen)
        del white  # Component.balanced makes it again on demand
        stage["unwarp"] = time.perf_counter() - t
        t = time.perf_counter()
        filled = inpaint_blind_spot(pmap, known, size=size, overwrite=True)
        del pmap
        stage["inpaint"] = time.perf_counter() - t
        return {"pmap": filled, "known": known, "timings": stage}

    if 2 * size * size > SERIAL_MAP_TEXELS:
        # Big maps: one component at a time bounds the peak memory; a stage's time is the sum.
        chains = {name: component_chain(name) for name in ("low", "high")}
        combine_time = sum
    else:
        # The two components are independent: run them side by side (numpy and
        # the queue release the GIL).  A stage's time is the longer of the two.
        with ThreadPoolExecutor(max_workers=2, thread_name_prefix="clmatcap-component") as pool:
            chains = dict(zip(("low", "high"), pool.map(component_chain, ("low", "high"))))
        combine_time = max
    for stage in ("unwarp", "inpaint"):
        timings[stage] = combine_time(chain["timings"][stage] for chain in chains.values())

    components = [
        Component(
            name=name,
            origin=origin,
            image=images[name],
            estimate=estimates[name],
            pmap=chains[name]["pmap"],
            known=chains[name]["known"],
            quality=verdicts[name],
            fit=fits.get(name),
        )
        for name in ("low", "high")
    ]
    timings["total"] = time.perf_counter() - t0
    return Decomposition(
        matcap=matcap,
        settings=settings,
        size=size,
        low=components[0],
        high=components[1],
        device=device_name(ctx),
        timings_s=timings,
        untrusted=unseen,
    )


def _unblurred(est: ComponentEstimate, blur: float) -> ComponentEstimate:
    nu = max(est.nu - blur, 0.5 * est.nu)
    return replace(est, nu=nu, mu=mu_of_nu(nu))


def denoise_lossy(rgb: np.ndarray, disk: Disk, sigma: float) -> np.ndarray:
    """A Gaussian blur of std ``sigma`` pixels over the disk only (normalised, so the rim keeps its level)."""
    mask = disk_mask(disk).astype(np.float32)
    num = ndimage.gaussian_filter(rgb * mask[..., None], (sigma, sigma, 0))
    den = ndimage.gaussian_filter(mask, sigma)[..., None]
    return np.where(mask[..., None] > 0, num / np.maximum(den, 1e-6), 0.0).astype(np.float32)


def _denoise_sigma(matcap: MatCap, settings: Settings) -> float:
    if settings.denoise == "auto" and str(matcap.source.get("format", "")).lower() in ("jpeg", "jpg"):
        return JPEG_SIGMA_PX
    return 0.0


def working_values(matcap: MatCap, space: str) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
    """The input (and its layers) ≥ 0 in the working space: linear light, or sRGB-encoded values.

    Encoded values are what the authors decomposed (their published maps
    reproduce their inputs only in that space); the renderer decodes the sum
    of the components again (sidecar ``working_space``).
    """
    rgb, layers = matcap.nonnegative()
    if space == "linear":
        return rgb, layers

    def encode(a):
        return srgb_encode(a).astype(np.float32)

    if layers is None:
        return encode(rgb), None
    # Layers add in linear light, and encoding does not distribute over a
    # sum: the encoded diffuse, and what the specular adds to it once encoded.
    low = encode(layers[0])
    return encode(rgb), (low, np.maximum(encode(rgb) - low, 0.0))


def split_components(
    ctx: cl.Context, rgb: np.ndarray, layers, disk: Disk, settings: Settings, untrusted: np.ndarray | None
) -> tuple[dict[str, np.ndarray], str, int]:
    """The low and high components: the artist's layers as they are, or the opening's (§4.1).

    Returns the components, their origin ("layer" or "opening") and the number
    of dark specks the robust opening filled.
    """
    if layers is not None and not settings.separate:
        return {"low": layers[0], "high": np.maximum(layers[1], 0.0)}, "layer", 0
    method = "blocks" if settings.opening == "robust" else settings.opening
    sources = "all" if untrusted is None and settings.opening in METHODS else "trusted"
    split = separate(
        ctx,
        rgb,
        disk,
        method=method,
        sources=sources,
        untrusted=untrusted if untrusted is not None else np.zeros(rgb.shape[:2], bool),
        erosion=False,
    )
    return {"low": split.low, "high": split.high}, "opening", split.specks


def write_outputs(dec: Decomposition, outdir: str | Path, stem: str, *, keep_layers: bool = False) -> dict:
    """Write ``stem.low.exr``, ``stem.high.exr`` and, last, ``stem.json`` into ``outdir``.

    Each file is written under a temporary name and renamed, the sidecar
    last, and all three carry the set's identity
    (:func:`clmatcap.format.sidecar.write_set`): maps from another write
    beside a sidecar are recognised.  Returns the sidecar (with
    ``timings_s`` including ``write`` and the final ``total``).
    """
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    if keep_layers:
        for c in dec.components:
            write_exr(
                outdir / f"{stem}.{c.name}.matcap.exr",
                c.image,
                attributes={"clmatcap:component": c.name, "clmatcap:space": "matcap"},
            )
            write_exr(
                outdir / f"{stem}.{c.name}.balanced.exr",
                c.balanced,
                attributes={"clmatcap:component": c.name, "clmatcap:space": "matcap white-balanced"},
            )

    def timed(sidecar: dict) -> None:
        # The sidecar's timings include the maps' write.
        dec.timings_s["write"] = time.perf_counter() - t
        dec.timings_s["total"] = dec.timings_s.get("total", 0.0) + dec.timings_s["write"]
        sidecar["timings_s"] = {k: round(float(v), 6) for k, v in dec.timings_s.items()}

    maps = {c.name: c.pmap for c in dec.components}
    sidecar = write_set(outdir, stem, dec.sidecar(stem), maps, write_exr, before_sidecar=timed)
    log.info(
        "%s: wrote %s.{low,high}.exr and %s.json in %s (%.2f s)",
        dec.matcap.path,
        stem,
        stem,
        outdir,
        dec.timings_s["total"],
    )
    return sidecar


__all__ = [
    "Settings",
    "Component",
    "Decomposition",
    "decompose",
    "write_outputs",
    "matcap_from_array",
]
