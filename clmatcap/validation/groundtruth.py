"""Ground truth for lighting rotation: MatCaps from a known forward model, and rotated.

Forward model (paper §3, as in :mod:`clmatcap.validation.synth`): each component is a
base colour α0 times the sum of spherical-Gaussian lights filtered by a lobe
around the warped direction ω = warp(n, µ), µ = µ(ν); the lobe has angular
variance (1 + µ)²ν around ω, so a light has image variance ν along θ.  A
scene has a wide (low) and a sharp (high) lobe.  Rotating the lighting by Q
moves each light l to Q·l: that is the rotated truth.

Two ways of rotating a MatCap are compared against it:

* ``decomposition``: decompose the unrotated MatCap
  (:func:`clmatcap.decompose.pipeline.decompose`), rotate both components
  (:mod:`clmatcap.edit.edits`) and render the sphere (:mod:`clmatcap.edit.render`);
* ``spherical mapping`` (the naive baseline a user has today, the paper's
  "spherical mapping"): the MatCap taken as an environment map over the whole
  sphere of normals — a direction d with d_z ≥ 0 holds the MatCap's colour at
  the normal d, a direction with d_z < 0 the colour at its mirror image
  (d_x, d_y, -d_z) — and the sphere rendered by looking that map up at Q⁻¹n
  (bilinear in the MatCap's pixels).

:func:`rotation_table` gives the PSNR of both (sRGB, over the disk away from
its outermost pixel ring) for each scene and rotation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from clmatcap.conventions import (
    Disk,
    bilinear,
    disk_normals,
    disk_uv,
    mu_of_nu,
    normal_to_pixel,
    rotation_matrix,
    warp,
)
from clmatcap.io.images import srgb_encode


@dataclass(frozen=True)
class SGLight:
    """A spherical-Gaussian light: view-space direction, intensity, colour and its own angular variance."""

    direction: tuple[float, float, float]
    intensity: float
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    variance: float = 0.0


@dataclass(frozen=True)
class Scene:
    """Lights, and the two lobes (α0, ν) of the material."""

    name: str
    lights: tuple[SGLight, ...]
    low_color: tuple[float, float, float]
    low_nu: float
    high_color: tuple[float, float, float]
    high_nu: float


def _unit(v) -> tuple[float, float, float]:
    v = np.asarray(v, dtype=np.float64)
    return tuple(float(x) for x in v / np.linalg.norm(v))


#: The test set: lights in front and to the sides, as in studio MatCaps, of several colours and sizes.
SCENES = (
    Scene(
        "red plastic",
        (
            SGLight(_unit((-0.5, 0.6, 0.62)), 1.0),
            SGLight(_unit((0.75, -0.25, 0.45)), 0.3, (0.8, 0.9, 1.0)),
            SGLight(_unit((0.3, 0.5, -0.3)), 0.4, (1.0, 0.95, 0.85)),
        ),
        (0.55, 0.08, 0.05),
        0.5,
        (0.45, 0.45, 0.45),
        0.01,
    ),
    Scene(
        "blue glossy",
        (
            SGLight(_unit((0.4, 0.7, 0.6)), 1.0, (1.0, 1.0, 1.0), 0.01),
            SGLight(_unit((-0.8, -0.1, 0.5)), 0.5, (1.0, 0.8, 0.6)),
        ),
        (0.08, 0.15, 0.5),
        0.4,
        (0.5, 0.5, 0.5),
        0.004,
    ),
    Scene(
        "green satin",
        (
            SGLight(_unit((0.0, 0.9, 0.4)), 0.9),
            SGLight(_unit((-0.6, -0.5, 0.6)), 0.4, (0.9, 1.0, 0.9)),
            SGLight(_unit((0.7, 0.0, 0.7)), 0.5),
        ),
        (0.1, 0.4, 0.12),
        0.6,
        (0.3, 0.35, 0.3),
        0.03,
    ),
)

#: Rotations of the table: several axes, up to 90°.  Rotations about the view axis z are left out:
#: they are image rotations, which both methods reproduce (the baseline exactly, at multiples of 90°).
ROTATIONS = (
    ("y", 30.0),
    ("y", 60.0),
    ("y", 90.0),
    ("x", 45.0),
    ("x", 90.0),
    ((1.0, 1.0, 0.0), 60.0),
    ((0.0, 1.0, 1.0), 90.0),
    ((1.0, -1.0, 1.0), 45.0),
)


def _component(n: np.ndarray, lights, nu: float, color, rotation: np.ndarray) -> np.ndarray:
    mu = mu_of_nu(nu)
    omega = warp(n, mu)
    out = np.zeros(n.shape)
    for li in lights:
        d = rotation @ np.asarray(li.direction)
        var = (1.0 + mu) ** 2 * nu + li.variance  # Gaussians add their variances (§3)
        ang = np.arccos(np.clip(omega @ d, -1.0, 1.0))
        out += li.intensity * np.exp(-(ang**2) / (2.0 * var))[..., None] * np.asarray(li.color)
    return out * np.asarray(color)


def render_scene(scene: Scene, size: int, *, rotation: np.ndarray | None = None) -> dict:
    """The scene's MatCap (inscribed disk, size × size px), its lights rotated by ``rotation``.

    Returns
    -------
    dict
        ``image``, ``low``, ``high`` ((size, size, 3) float32 linear, 0
        outside the disk) and ``disk``.
    """
    disk = Disk.inscribed(int(size), int(size))
    n, mask = disk_normals(disk)
    n = np.where(mask[..., None], n, np.array([0.0, 0.0, 1.0]))
    q = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    low = _component(n, scene.lights, scene.low_nu, scene.low_color, q) * mask[..., None]
    high = _component(n, scene.lights, scene.high_nu, scene.high_color, q) * mask[..., None]
    return {
        "image": (low + high).astype(np.float32),
        "low": low.astype(np.float32),
        "high": high.astype(np.float32),
        "disk": disk,
    }


def spherical_mapping(matcap: np.ndarray, disk: Disk, rotation: np.ndarray) -> np.ndarray:
    """The naive baseline: the MatCap mirrored into a full sphere, looked up at Q⁻¹n (module docstring).

    Taps are bilinear in the MatCap's pixels; pixels outside the disk are
    filled from the nearest ring first (so that a tap just outside the disk
    does not darken the rim).
    """
    from scipy import ndimage

    _, mask = disk_normals(disk)
    # fill outside pixels with the nearest disk pixel, so taps at the rim stay inside values
    idx = ndimage.distance_transform_edt(~mask, return_distances=False, return_indices=True)
    filled = matcap[idx[0], idx[1]]
    n, _ = disk_normals(disk)
    d = n[mask] @ np.asarray(rotation, dtype=np.float64)  # rows: Q^T n = Q^-1 n
    d = d * np.where(d[:, 2:3] < 0, np.array([1.0, 1.0, -1.0]), 1.0)  # mirror the back hemisphere
    x, y = normal_to_pixel(d, disk)
    out = np.zeros(matcap.shape, dtype=np.float64)
    out[mask] = bilinear(filled, x, y)
    return out


def inner_disk(disk: Disk) -> np.ndarray:
    """The disk's pixels away from its outermost pixel ring (ρ < 1 - 1.5/r)."""
    u, v = disk_uv(disk)
    return np.hypot(u, v) < 1.0 - 1.5 / disk.r


def psnr_srgb(a: np.ndarray, b: np.ndarray, region: np.ndarray) -> float:
    """PSNR (dB) of two linear images in sRGB, clipped to [0, 1], over ``region``."""
    ea = srgb_encode(np.clip(a[..., :3], 0.0, 1.0))[region]
    eb = srgb_encode(np.clip(b[..., :3], 0.0, 1.0))[region]
    mse = float(np.mean((ea - eb) ** 2))
    return math.inf if mse == 0 else 10.0 * math.log10(1.0 / mse)


def rotation_table(ctx, *, size: int = 128, scenes=SCENES, rotations=ROTATIONS) -> list[dict]:
    """PSNR of the decomposition's and the naive rotation against the rotated truth.

    Parameters
    ----------
    ctx : pyopencl.Context
    size : int, keyword-only
        MatCap side, pixels.
    scenes, rotations : keyword-only
        The test set (default :data:`SCENES` × :data:`ROTATIONS`).

    Returns
    -------
    list of dict
        Per scene and rotation: ``scene``, ``axis``, ``degrees``,
        ``decomposition_db`` and ``spherical_mapping_db``.
    """
    from clmatcap.decompose.pipeline import decompose, matcap_from_array
    from clmatcap.edit.appearance import Appearance
    from clmatcap.edit.render import render_sphere

    rows = []
    for scene in scenes:
        base = render_scene(scene, size)
        disk = base["disk"]
        region = inner_disk(disk)
        appearance = Appearance.from_decomposition(
            decompose(ctx, matcap_from_array(base["image"], disk=disk))
        )
        for axis, degrees in rotations:
            q = rotation_matrix(axis, degrees)
            truth = render_scene(scene, size, rotation=q)["image"]
            edit = {
                "op": "rotate",
                "axis": list(axis) if not isinstance(axis, str) else axis,
                "degrees": degrees,
                "component": "both",
            }
            ours = render_sphere(ctx, appearance, size, edits=[edit])
            naive = spherical_mapping(base["image"], disk, q)
            rows.append(
                {
                    "scene": scene.name,
                    "axis": axis if isinstance(axis, str) else list(axis),
                    "degrees": degrees,
                    "decomposition_db": round(psnr_srgb(ours, truth, region), 2),
                    "spherical_mapping_db": round(psnr_srgb(naive, truth, region), 2),
                }
            )
    return rows


def format_table(rows: list[dict]) -> str:
    """The rotation table as Markdown."""
    lines = [
        "| scene | axis | degrees | decomposition (dB) | spherical mapping (dB) |",
        "|---|---|---:|---:|---:|",
    ]
    for r in rows:
        axis = r["axis"] if isinstance(r["axis"], str) else ",".join(f"{a:g}" for a in r["axis"])
        lines.append(
            f"| {r['scene']} | {axis} | {r['degrees']:g} | {r['decomposition_db']:.2f} | "
            f"{r['spherical_mapping_db']:.2f} |"
        )
    return "\n".join(lines)


__all__ = [
    "SGLight",
    "Scene",
    "SCENES",
    "ROTATIONS",
    "render_scene",
    "spherical_mapping",
    "inner_disk",
    "psnr_srgb",
    "rotation_table",
    "format_table",
]
