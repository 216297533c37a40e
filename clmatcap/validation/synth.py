"""Synthetic MatCaps with known filter parameters (numpy, deterministic).

Two kinds:

* Analytic primitives in the style of the paper's Fig. 5
  (:func:`primitive_matcap`): a blob whose value along θ is a Gaussian of a
  known variance, or an erf edge whose θ-derivative is.  Each primitive lives
  on the great circle through the view direction at azimuth φ: with a the unit
  vector (cos φ, sin φ, 0) and c = a × e2, a direction d has the angle
  β = atan2(d·a, d·e2) along that circle (β = θ on the half at φ, β = -θ on
  the half at φ + π, so the paper's 1D slices through the pole see one
  continuous profile) and the angle γ = asin(d·c) away from it.  The profile
  is a function of β times a flat-topped window in γ (1 up to ``flat``, then a
  cos² fall-off to 0 at ``flat + falloff``), so every slice through the ROI
  pixels sees the exact 1D profile, with no extra slope from the window.
  Pixels take the profile's value at their centre (no area averaging), so the
  ground truth is the primitive's own variance.  Slices that cross the
  window's fall-off are sharper than the centre one (the window's decrease
  multiplies the profile), so judge such a primitive with an ROI on its
  centre; a ``ring`` primitive (the profile in θ at every azimuth) is exact on
  every slice, for tests of the automatic ROIs.

* A built-in demo MatCap (:func:`demo_matcap`, :func:`demo_components`): a
  glossy red plastic lit by a key, a fill and a back light, rendered from the
  forward model of the paper's section 3 with the project's conventions.
  Each component is a base colour α0 times the lighting filtered by a
  Gaussian lobe around the warped direction ω = warp(n, µ)
  (:func:`clmatcap.conventions.warp`).  ``nu`` is the image variance along θ,
  the statistic §3.3 estimates: since the warp scales elevations by 1 + µ, the
  lobe has the angular variance (1 + µ)² ν around ω, and a light seen along θ
  has variance ν in the MatCap.  The diffuse lobe is wide (ν = 0.8, which
  makes µ(ν) ≈ 0.06, the paper's "µ ≈ 0 for diffuse"), the specular one sharp
  (ν = 0.012, µ(ν) ≈ 0.996).  The key light has unit intensity and white
  colour, so the specular's brightest pixel is its base colour (§3.2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.special import erf

from clmatcap.conventions import Disk, disk_normals, from_theta_phi, mu_of_nu, normal_to_pixel, warp


@dataclass(frozen=True)
class Primitive:
    """One analytic primitive of known variance along θ.

    Attributes
    ----------
    kind : {"blob", "edge"}
        A Gaussian in θ (judged on the value R), or an erf step (judged on R').
    theta, phi : float
        Centre elevation (radians, may be negative: the φ + π side) and azimuth.
    variance : float
        Variance along θ, rad²: the ground truth.
    amplitude : float
        Peak (blob) or step height (edge); the default stays below the LDR
        clamp level, so automatic ROIs do not take the top for a clamped core.
    rising : bool
        For an edge: brighter toward the rim (True) or toward the centre.
    flat, falloff : float
        The window across the circle: 1 for |γ| ≤ flat, cos² down to 0 at flat + falloff.
    ring : bool
        Instead, the same profile in θ at every azimuth (φ and the window are
        unused): exact on every slice, and a slice through the pole meets the
        ring twice, at ±theta.
    """

    kind: str
    theta: float
    phi: float
    variance: float
    amplitude: float = 0.8
    rising: bool = True
    flat: float = 0.3
    falloff: float = 0.3
    ring: bool = False

    def __post_init__(self):
        if self.kind not in ("blob", "edge"):
            raise ValueError(f"unknown primitive kind {self.kind!r}; expected blob or edge")
        if not self.variance > 0:
            raise ValueError(f"primitive variance must be positive, got {self.variance}")
        if self.ring and self.theta < 0:
            raise ValueError("a ring primitive needs theta >= 0")

    @property
    def normal(self) -> np.ndarray:
        """The normal at the feature's centre (on the slice at φ)."""
        return from_theta_phi(abs(self.theta), self.phi if self.theta >= 0 else self.phi + math.pi)

    def centre_pixel(self, disk: Disk) -> tuple[float, float]:
        """Continuous pixel coordinates (x, y) of the feature's centre."""
        x, y = normal_to_pixel(self.normal, disk)
        return float(x), float(y)

    def roi(self, disk: Disk, half: int = 2) -> list[int]:
        """A (2 half + 1)-pixel box around the centre, [x0, y0, x1, y1] end exclusive."""
        x, y = self.centre_pixel(disk)
        i, j = int(math.floor(x)), int(math.floor(y))
        return [i - half, j - half, i + half + 1, j + half + 1]

    def box(self, disk: Disk, width: int, *, clip: bool = True) -> list[int]:
        """A ``width``-pixel square box on the centre pixel, [x0, y0, x1, y1] end exclusive.

        The centre pixel is column/row ``width // 2`` of the box (an odd
        width centres it; ``box(disk, 2 half + 1)`` is ``roi(disk, half)``).
        With ``clip`` the box is cut to the image, so a wide box near the rim
        is still a valid ROI.
        """
        if int(width) < 1:
            raise ValueError(f"box width must be at least 1 px, got {width}")
        x, y = self.centre_pixel(disk)
        i, j = int(math.floor(x)), int(math.floor(y))
        lo = int(width) // 2
        b = [i - lo, j - lo, i - lo + int(width), j - lo + int(width)]
        if clip:
            b = [max(0, b[0]), max(0, b[1]), min(disk.width, b[2]), min(disk.height, b[3])]
        return b

    def evaluate(self, n: np.ndarray) -> np.ndarray:
        """The primitive's value at unit directions ``n`` (..., 3)."""
        if self.ring:
            beta = np.arccos(np.clip(n[..., 2], -1.0, 1.0))
            window = 1.0
        else:
            a = np.array([math.cos(self.phi), math.sin(self.phi), 0.0])
            c = np.cross(a, np.array([0.0, 0.0, 1.0]))
            beta = np.arctan2(n @ a, n[..., 2])
            gamma = np.abs(np.arcsin(np.clip(n @ c, -1.0, 1.0)))
            ramp = np.clip((gamma - self.flat) / self.falloff, 0.0, 1.0)
            window = np.cos(ramp * (math.pi / 2)) ** 2
        s = math.sqrt(self.variance)
        if self.kind == "blob":
            prof = np.exp(-((beta - self.theta) ** 2) / (2.0 * self.variance))
        else:
            z = (beta - self.theta) / (math.sqrt(2.0) * s)
            prof = 0.5 * (1.0 + erf(z if self.rising else -z))
        return self.amplitude * prof * window


def primitive_matcap(
    size: int, primitives, *, background: float = 0.0, color=(1.0, 1.0, 1.0)
) -> tuple[np.ndarray, Disk, list[Primitive]]:
    """A MatCap holding analytic primitives of known variance (Fig. 5).

    Parameters
    ----------
    size : int
        Image side in pixels (the disk is inscribed).
    primitives : Primitive or sequence of Primitive
        Summed; keep them apart if each is to be judged on its own.
    background : float
        Constant added inside the disk.
    color : 3 floats
        Colour the grey image is multiplied by (a base colour α0).

    Returns
    -------
    image : numpy.ndarray
        (size, size, 3) float32 linear image, 0 outside the disk.
    disk : Disk
        Its disk.
    truth : list of Primitive
        The primitives (their ``variance`` is the ground truth).
    """
    if isinstance(primitives, Primitive):
        primitives = [primitives]
    primitives = list(primitives)
    if int(size) < 8:
        raise ValueError(f"size must be at least 8 px, got {size}")
    disk = Disk.inscribed(int(size), int(size))
    n, mask = disk_normals(disk)
    value = np.full(mask.shape, float(background))
    for prim in primitives:
        value += prim.evaluate(n)
    value *= mask
    image = (value[..., None] * np.asarray(color, dtype=np.float64)[None, None, :]).astype(np.float32)
    return image, disk, primitives


def quantize_srgb8(image: np.ndarray) -> np.ndarray:
    """What an 8-bit sRGB file of a linear image holds, read back to linear.

    The values are clipped to [0, 1], encoded with the exact sRGB curve,
    rounded to the nearest of the 256 codes and decoded again
    (:func:`clmatcap.io.images.srgb_encode`, :func:`clmatcap.io.images.srgb_decode`):
    exactly what writing an 8-bit PNG and reading it back gives, in memory.

    Parameters
    ----------
    image : numpy.ndarray
        Linear values, any shape.

    Returns
    -------
    numpy.ndarray
        float32 linear values on the 8-bit sRGB lattice, same shape.
    """
    from clmatcap.io.images import srgb_decode, srgb_encode  # OpenImageIO only when used

    linear = np.clip(np.asarray(image, dtype=np.float64), 0.0, 1.0)
    codes = np.rint(np.clip(srgb_encode(linear), 0.0, 1.0) * 255.0)  # as images.write_image
    return srgb_decode(codes / 255.0).astype(np.float32)


# --- the demo MatCap -------------------------------------------------------

DIFFUSE_NU = 0.8
SPECULAR_NU = 0.012
DEMO_PEAK = 0.95


@dataclass(frozen=True)
class Light:
    """A point light: view-space direction, intensity and colour."""

    direction: tuple[float, float, float]
    intensity: float
    color: tuple[float, float, float]


_DEMO_LIGHTS = (
    Light((-0.50, 0.60, 0.62), 1.00, (1.00, 1.00, 1.00)),  # key, upper left, in front
    Light((0.75, -0.25, 0.45), 0.25, (0.80, 0.90, 1.00)),  # cool fill, lower right
    Light((0.35, 0.55, -0.76), 0.40, (1.00, 0.95, 0.85)),  # warm back light: a rim highlight
)
_DIFFUSE_COLOR = (0.62, 0.075, 0.05)
_SPECULAR_COLOR = (0.80, 0.80, 0.80)
_AMBIENT = 0.0


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _demo_lights(seed: int) -> list[Light]:
    lights = list(_DEMO_LIGHTS)
    if seed == 0:
        return [replace(li, direction=tuple(_unit(li.direction))) for li in lights]
    rng = np.random.default_rng(seed)
    out = []
    for k, li in enumerate(lights):
        d = _unit(np.asarray(li.direction) + rng.normal(0.0, 0.12, 3))
        scale = 1.0 if k == 0 else float(rng.uniform(0.7, 1.3))
        out.append(Light(tuple(d), li.intensity * scale, li.color))
    return out


def _lobe(omega: np.ndarray, light: np.ndarray, var_omega: float) -> np.ndarray:
    cosang = np.clip(omega @ light, -1.0, 1.0)
    return np.exp(-(np.arccos(cosang) ** 2) / (2.0 * var_omega))


def _render(disk: Disk, lights: list[Light], nu: float, color, ambient: float) -> np.ndarray:
    n, mask = disk_normals(disk)
    mu = mu_of_nu(nu)
    omega = warp(np.where(mask[..., None], n, np.array([0.0, 0.0, 1.0])), mu)
    var_omega = (1.0 + mu) ** 2 * nu  # the warp scales elevations by 1 + µ
    rgb = np.full(n.shape, ambient)
    for li in lights:
        rgb += (
            li.intensity
            * _lobe(omega, np.asarray(li.direction), var_omega)[..., None]
            * np.asarray(li.color)[None, None, :]
        )
    return rgb * np.asarray(color)[None, None, :] * mask[..., None]


def demo_components(size: int = 256, *, seed: int = 0) -> dict:
    """The demo MatCap's known components and parameters.

    Parameters
    ----------
    size : int
        Image side in pixels (disk inscribed).
    seed : int
        0 gives the canonical lighting; other seeds jitter the light
        directions and the fill/back intensities, deterministically.

    Returns
    -------
    dict
        ``image`` (low + high), ``low`` and ``high`` ((size, size, 3) float32
        linear, 0 outside the disk), ``disk``, ``lights`` (list of
        :class:`Light`), and ``params``: for "low" and "high", ``base_color``
        (the model's α0, after the image is scaled so that its brightest
        channel is ``DEMO_PEAK``), ``nu`` (variance along θ in the MatCap) and ``mu``
        (µ(ν), used for the warp).
    """
    if int(size) < 8:
        raise ValueError(f"size must be at least 8 px, got {size}")
    disk = Disk.inscribed(int(size), int(size))
    lights = _demo_lights(int(seed))
    low = _render(disk, lights, DIFFUSE_NU, _DIFFUSE_COLOR, _AMBIENT)
    high = _render(disk, lights, SPECULAR_NU, _SPECULAR_COLOR, 0.0)
    # an LDR-looking MatCap that is not clamped: the brightest channel is DEMO_PEAK
    scale = DEMO_PEAK / float(np.max(low + high))
    low, high = low * scale, high * scale
    diffuse_color = tuple(float(c) * scale for c in _DIFFUSE_COLOR)
    specular_color = tuple(float(c) * scale for c in _SPECULAR_COLOR)
    return {
        "image": (low + high).astype(np.float32),
        "low": low.astype(np.float32),
        "high": high.astype(np.float32),
        "disk": disk,
        "lights": lights,
        "params": {
            "low": {"base_color": diffuse_color, "nu": DIFFUSE_NU, "mu": mu_of_nu(DIFFUSE_NU)},
            "high": {"base_color": specular_color, "nu": SPECULAR_NU, "mu": mu_of_nu(SPECULAR_NU)},
        },
    }


def demo_matcap(size: int = 256, *, seed: int = 0) -> np.ndarray:
    """The built-in demo MatCap: glossy red plastic, (size, size, 3) float32 linear RGB.

    See :func:`demo_components` for its components and parameters.
    """
    return demo_components(size, seed=seed)["image"]
