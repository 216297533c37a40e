"""The whole decomposition of one MatCap (paper §3 and §4), and its files.

Stages, in order (each timed):

``read``      the image in linear light and its sphere's disk (:mod:`clmatcap.images`);
``separate``  low/high components by the hemispherical opening (§4.1,
              :mod:`clmatcap.separate`), unless the file holds the artist's layers;
``estimate``  per component α0, ν, µ from variance signatures (§3, :mod:`clmatcap.estimate`);
``unwarp``    per component, divide by α0 and unwarp with µ into a dual
              paraboloid map (§4.2, :mod:`clmatcap.paraboloid`);
``inpaint``   fill the blind spot (§4.2, :mod:`clmatcap.inpaint`);
``write``     ``NAME.low.exr``, ``NAME.high.exr`` and ``NAME.json``.
"""

from __future__ import annotations

import hashlib
import logging
from concurrent.futures import ThreadPoolExecutor
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import pyopencl as cl

from . import __version__
from .conventions import Disk, disk_mask, mu_of_nu
from .device import device_name
from .estimate import ComponentEstimate, estimate_component, saturation_mask
from .images import MatCap, read_matcap, write_exr, write_image
from .inpaint import inpaint_blind_spot
from .paraboloid import unwarp_to_paraboloid
from .separate import METHODS, separate
from .sidecar import SCHEMA_ID, write_json_atomic

log = logging.getLogger(__name__)

LAYOUT = "dual-paraboloid front-left back-right"
CONVENTION = ("view space +x right, +y up, +z toward the viewer; texel (i, j) of a half of size S: "
              "s = (i+.5)/S*2-1, t = 1-(j+.5)/S*2, front direction (2s, 2t, 1-s^2-t^2)/(1+s^2+t^2), "
              "back direction (2s, 2t, -(1-s^2-t^2))/(1+s^2+t^2); values are white-balanced "
              "(divided by base_color); render: base_color * map(warp(n, mu))")
Box = tuple[int, int, int, int]

# The opening's structuring function is the clamped cosine n_p·n_q, so no
# feature it leaves in the low component is narrower than a cosine lobe, whose
# variance along θ is π²/4 - 2 (∫t² cos t / ∫cos t over [-π/2, π/2]).
NU_OPENING = math.pi ** 2 / 4 - 2
# Where µ(ν) = 1 - 0.3ν - 1.1ν² reaches 0: the diffuse end of the correlation.
NU_DIFFUSE = (-0.3 + math.sqrt(0.09 + 4.4)) / 2.2


@dataclass(frozen=True)
class Settings:
    """Everything that shapes a decomposition's result (recorded in the sidecar)."""

    opening: str = "blocks"
    paraboloid_size: int | None = None
    colorspace: str = "auto"
    separate: bool = False
    disk: tuple[float, float, float] | None = None
    rois_low: tuple[Box, ...] = ()
    rois_high: tuple[Box, ...] = ()
    signal: str = "auto"

    def __post_init__(self):
        if self.opening not in METHODS:
            raise ValueError(f"opening must be one of {METHODS}, got {self.opening!r}")
        if self.paraboloid_size is not None and not 8 <= self.paraboloid_size <= 8192:
            raise ValueError(f"paraboloid size must be within 8..8192, got {self.paraboloid_size}")

    def as_dict(self) -> dict:
        data = asdict(self)
        data["disk"] = list(self.disk) if self.disk is not None else None
        data["rois_low"] = [list(b) for b in self.rois_low]
        data["rois_high"] = [list(b) for b in self.rois_high]
        return data


@dataclass
class Component:
    """One of the two components, from MatCap space to its dual paraboloid map."""

    name: str
    origin: str                      # "opening" or "layer"
    image: np.ndarray                # (H, W, 3) MatCap space, linear
    estimate: ComponentEstimate
    balanced: np.ndarray             # image / α0
    pmap: np.ndarray                 # (S, 2S, 3) white-balanced dual paraboloid map
    known: np.ndarray                # (S, 2S) texels seen by the MatCap (False: blind spot)


@dataclass
class Decomposition:
    matcap: MatCap
    settings: Settings
    size: int
    low: Component
    high: Component
    device: str
    timings_s: dict = field(default_factory=dict)

    @property
    def components(self) -> tuple[Component, Component]:
        return self.low, self.high

    def sidecar(self, stem: str) -> dict:
        """The JSON sidecar (schema ``clmatcap.decomposition/1``) for files named ``stem.*``."""
        source = dict(self.matcap.source)
        source.setdefault("colorspace", self.matcap.colorspace)
        source["layers"] = self.low.origin == "layer"
        disk = self.matcap.disk
        method = (source.get("disk") or {}).get("method", "inscribed")
        origin = {"background": "detected", "outline": "detected"}.get(method, method)
        return {
            "schema": SCHEMA_ID,
            "source": source,
            "disk": {"cx": disk.cx, "cy": disk.cy, "r": disk.r, "origin": origin},
            "paraboloid": {"size": self.size, "width": 2 * self.size, "height": self.size,
                           "layout": LAYOUT, "convention": CONVENTION},
            "components": {c.name: self._component_json(c, stem) for c in self.components},
            "tool": {"name": "clmatcap", "version": __version__},
            "device": self.device,
            "settings": self.settings.as_dict(),
            "timings_s": {k: round(float(v), 6) for k, v in self.timings_s.items()},
            "warnings": list(self.matcap.warnings),
        }

    @staticmethod
    def _component_json(c: Component, stem: str) -> dict:
        data = c.estimate.to_json()
        data.update({"file": f"{stem}.{c.name}.exr", "origin": c.origin,
                     "blind_spot_fraction": round(float(1.0 - c.known.mean()), 6)})
        return data


def _bound_low(estimate: ComponentEstimate, origin: str) -> ComponentEstimate:
    """Keep the low component's ν within what it can be (see NU_OPENING, NU_DIFFUSE).

    A low component on which no signature settles is wider than the widest
    window measures: it is taken as diffuse, µ = 0 (paper §3.1).  An opening's
    low component estimated narrower than the structuring lobe has settled on
    a kink the opening leaves where it cut a highlight: it is raised to it.
    """
    if "no_valid_signature" in estimate.warnings:
        nu, note = NU_DIFFUSE, "wider_than_measurable"
    elif origin == "opening" and estimate.nu < NU_OPENING:
        nu, note = NU_OPENING, "raised_to_opening_width"
    else:
        return estimate
    return replace(estimate, nu=nu, mu=mu_of_nu(nu), warnings=[*estimate.warnings, note])


def _fill_dark_channels(estimate: ComponentEstimate, image: np.ndarray, disk: Disk) -> ComponentEstimate:
    """A channel that is 0 at the brightest pixel but not elsewhere takes its own maximum as α0.

    §3.2 reads α0 at the pixel of maximum luminance; when that pixel has, say,
    no blue while other parts of the component do (iridescent highlights),
    dividing by it would lose the blue entirely.
    """
    alpha0 = np.asarray(estimate.base_color, dtype=np.float64)
    peak = image[disk_mask(disk)].max(axis=0) if image.size else np.zeros(3)
    dark = (alpha0 <= 1e-6 * max(float(peak.max()), 1e-30)) & (peak > 0)
    if not dark.any():
        return estimate
    alpha0 = np.where(dark, peak, alpha0)
    return replace(estimate, base_color=tuple(float(c) for c in alpha0),
                   warnings=[*estimate.warnings, "base_color_channel_from_max"])


def _white_balance(image: np.ndarray, base_color) -> np.ndarray:
    """R* = R / α0 per channel (§4.2); a channel with α0 = 0 holds nothing and stays 0."""
    alpha0 = np.asarray(base_color, dtype=np.float32)
    safe = np.where(alpha0 > 0, alpha0, 1.0).astype(np.float32)
    return np.where(alpha0 > 0, image / safe, 0.0).astype(np.float32)


def matcap_from_array(rgb: np.ndarray, *, disk: Disk | None = None,
                      layers: tuple[np.ndarray, np.ndarray] | None = None, name: str = "array") -> MatCap:
    """Wrap an in-memory linear MatCap (H, W, 3) for :func:`decompose` (tests, benchmarks)."""
    rgb = np.ascontiguousarray(rgb, dtype=np.float32)
    h, w = rgb.shape[:2]
    disk = disk if disk is not None else Disk.inscribed(w, h)
    digest = hashlib.sha256(rgb.tobytes()).hexdigest()
    source = {"path": name, "sha256": digest, "width": w, "height": h, "colorspace": "linear",
              "format": "array", "disk": {**disk.as_dict(), "method": "given"}}
    return MatCap(path=Path(name), rgb=rgb, layers=layers, alpha=None, disk=disk,
                  colorspace="linear", source=source)


def decompose(ctx: cl.Context, matcap: MatCap | str | Path, *, settings: Settings = Settings()) -> Decomposition:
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
    timings = {}
    if not isinstance(matcap, MatCap):
        matcap = read_matcap(matcap, colorspace=settings.colorspace, disk=settings.disk,
                             separate=settings.separate)
    timings["read"] = time.perf_counter() - t0
    disk = matcap.disk
    rgb, layers = matcap.nonnegative()
    t = time.perf_counter()
    if layers is not None and not settings.separate:
        images, origin = layers, "layer"
    else:
        split = separate(ctx, rgb, disk, method=settings.opening)
        images, origin = (split.low, split.high), "opening"
    timings["separate"] = time.perf_counter() - t

    size = settings.paraboloid_size or disk.diameter
    rois = {"low": settings.rois_low, "high": settings.rois_high}
    # Clamped LDR highlights show in the input, not in the high component: the
    # automatic ROIs must stay off them in both components.
    saturated = saturation_mask(rgb, disk)

    def component_chain(name: str, image: np.ndarray) -> dict:
        """§3 then §4.2 for one component, timed stage by stage."""
        stage = {}
        t = time.perf_counter()
        est = estimate_component(ctx, image, disk, rois=[list(b) for b in rois[name]] or None,
                                 signal=settings.signal, saturated=saturated)
        if name == "low":
            est = _bound_low(est, origin)
        est = _fill_dark_channels(est, image, disk)
        stage["estimate"] = time.perf_counter() - t
        t = time.perf_counter()
        white = _white_balance(image, est.base_color)
        pmap, known = unwarp_to_paraboloid(ctx, white, disk, mu=est.mu, size=size)
        stage["unwarp"] = time.perf_counter() - t
        t = time.perf_counter()
        filled = inpaint_blind_spot(pmap, known, size=size)
        stage["inpaint"] = time.perf_counter() - t
        return {"estimate": est, "balanced": white, "pmap": filled, "known": known, "timings": stage}

    # The two components are independent: run them side by side (each call
    # makes its own kernel objects, and numpy and the queue release the GIL).
    # A stage's time is then the longer of the two components'.
    with ThreadPoolExecutor(max_workers=2, thread_name_prefix="clmatcap-component") as pool:
        chains = dict(zip(("low", "high"), pool.map(component_chain, ("low", "high"), images)))
    for stage in ("estimate", "unwarp", "inpaint"):
        timings[stage] = max(chain["timings"][stage] for chain in chains.values())
    estimates = {name: chain["estimate"] for name, chain in chains.items()}
    balanced = {name: chain["balanced"] for name, chain in chains.items()}
    filled = {name: chain["pmap"] for name, chain in chains.items()}
    maps = {name: (chain["pmap"], chain["known"]) for name, chain in chains.items()}

    components = [Component(name=name, origin=origin, image=image, estimate=estimates[name],
                            balanced=balanced[name], pmap=filled[name], known=maps[name][1])
                  for name, image in zip(("low", "high"), images)]
    timings["total"] = time.perf_counter() - t0
    return Decomposition(matcap=matcap, settings=settings, size=size, low=components[0], high=components[1],
                         device=device_name(ctx), timings_s=timings)


def write_outputs(dec: Decomposition, outdir: str | Path, stem: str, *, keep_layers: bool = False) -> dict:
    """Write ``stem.low.exr``, ``stem.high.exr`` and, last, ``stem.json`` into ``outdir``.

    Each file is written under a temporary name and renamed, and the sidecar
    comes last, so a sidecar present means its pair is complete.  Returns the
    sidecar (with ``timings_s`` including ``write`` and the final ``total``).
    """
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    sha = dec.matcap.source.get("sha256", "")

    def write_component(c: Component) -> None:
        est = c.estimate
        attributes = {
            "clmatcap:schema": SCHEMA_ID, "clmatcap:layout": LAYOUT, "clmatcap:size": dec.size,
            "clmatcap:component": c.name, "clmatcap:origin": c.origin,
            "clmatcap:base_color": [float(x) for x in est.base_color],
            "clmatcap:nu": float(est.nu), "clmatcap:mu": float(est.mu),
            "clmatcap:epsilon": float(est.epsilon), "clmatcap:signal": est.signal,
            "clmatcap:source_sha256": sha, "clmatcap:version": __version__,
        }
        write_exr(outdir / f"{stem}.{c.name}.exr", c.pmap, attributes=attributes)
        if keep_layers:
            write_exr(outdir / f"{stem}.{c.name}.matcap.exr", c.image,
                      attributes={"clmatcap:component": c.name, "clmatcap:space": "matcap"})
            write_exr(outdir / f"{stem}.{c.name}.balanced.exr", c.balanced,
                      attributes={"clmatcap:component": c.name, "clmatcap:space": "matcap white-balanced"})

    # The two EXRs compress side by side (OpenImageIO releases the GIL).
    with ThreadPoolExecutor(max_workers=2, thread_name_prefix="clmatcap-write") as pool:
        list(pool.map(write_component, dec.components))
    dec.timings_s["write"] = time.perf_counter() - t
    dec.timings_s["total"] = dec.timings_s.get("total", 0.0) + dec.timings_s["write"]
    sidecar = dec.sidecar(stem)
    write_json_atomic(outdir / f"{stem}.json", sidecar)
    log.info("%s: wrote %s.{low,high}.exr and %s.json in %s (%.2f s)",
             dec.matcap.path, stem, stem, outdir, dec.timings_s["total"])
    return sidecar


def preview(image: np.ndarray, path: str | Path, *, exposure: float = 1.0) -> None:
    """An sRGB PNG of a linear image, for looking at components and maps."""
    write_image(path, np.clip(image * exposure, 0.0, 1.0))


__all__ = ["Settings", "Component", "Decomposition", "decompose", "write_outputs", "matcap_from_array",
           "preview"]
