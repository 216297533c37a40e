"""Rendering with a decomposition (paper §5), in OpenCL: spheres, normal maps, meshes.

For a screen-space normal n, each layer (component) gives

    value = map(Q⁻¹ warp(n, µ)) · intensity · (α0 + H(θ)) · texture,

with warp and the map layout of :mod:`clmatcap.conventions`, Q the layer's
lighting rotation (a light seen at d is seen at Q·d), H the Hermite
silhouette function of Fig. 2 (m0 = 0) of the normal's elevation θ, and the
screen-space multiplier textures of Figs. 15 and 16; the two layers are
added.  Output is linear RGBA float32 (alpha = the sphere or the mask).

The map lookup is bilinear and seamless: the front half for z ≥ 0, the back
half for z < 0, taps clamped to that half, where the guard band (texels with
s² + t² > 1) holds the directions across the seam.

The kernel is ``kernels/render.cl``; :func:`render_reference` is its numpy
twin in float64.
"""

from __future__ import annotations

import logging

import numpy as np
import pyopencl as cl
import pyopencl.array as cl_array

from clmatcap.conventions import Disk, bilinear, disk_normals, paraboloid_lookup, theta_phi, warp
from clmatcap.edit.appearance import Appearance, Layer
from clmatcap.io.images import srgb_decode
from clmatcap.opencl.device import get_kernel, get_queue, round_up

log = logging.getLogger(__name__)

#: Work-group shape of the render kernel (pixel columns, rows): always explicit (PoCL, STYLE.md).
LOCAL_SIZE = (16, 8)

#: Where each field of a layer's parameter block sits (first float, count): the single
#: source of the layout, passed to render.cl as the build options ``PARAM_DEFINES``.
PARAM_FIELDS = {
    "MU": (0, 1),
    "QINV": (1, 9),
    "ALPHA0": (10, 3),
    "INTENSITY": (13, 1),
    "SILHOUETTE": (14, 1),
    "THETA0": (15, 1),
    "M1": (16, 1),
    "ALPHA1": (17, 1),
}
#: Floats per layer.
PARAMS = max(start + count for start, count in PARAM_FIELDS.values())
#: ``PARAMS`` and the ``P_<FIELD>`` indices, as render.cl's build options.
PARAM_DEFINES = {"PARAMS": PARAMS, **{f"P_{name}": start for name, (start, _) in PARAM_FIELDS.items()}}


def _field(params: np.ndarray, name: str) -> np.ndarray:
    start, count = PARAM_FIELDS[name]
    return params[start : start + count]


def hermite(theta: np.ndarray, theta0: float, m1: float, alpha1: float) -> np.ndarray:
    """Silhouette function of Fig. 2: 0 up to θ0, then the cubic Hermite (θ0, 0, m0 = 0) to (π/2, α1, m1).

    Parameters
    ----------
    theta : array_like
        Normal elevations, radians.
    theta0 : float
        Where the effect starts, radians, in [0, π/2).
    m1 : float
        Slope at grazing (θ = π/2), energy per radian.
    alpha1 : float
        Energy added at grazing.

    Returns
    -------
    numpy.ndarray
        H(θ), float64, added to every channel's α0.
    """
    theta = np.asarray(theta, dtype=np.float64)
    span = np.pi / 2 - theta0
    if span <= 0:
        return np.zeros_like(theta)
    t = np.clip((theta - theta0) / span, 0.0, 1.0)
    h = alpha1 * (3 * t**2 - 2 * t**3) + m1 * span * (t**3 - t**2)
    return np.where(theta > theta0, h, 0.0)


def layer_params(layer: Layer) -> np.ndarray:
    """The layer's PARAMS floats for the kernel: µ, Q⁻¹ (row-major), α0, intensity, silhouette."""
    p = np.zeros(PARAMS, dtype=np.float32)
    _field(p, "MU")[:] = layer.mu
    _field(p, "QINV")[:] = np.linalg.inv(layer.rotation).reshape(-1)
    _field(p, "ALPHA0")[:] = layer.base_color
    _field(p, "INTENSITY")[:] = layer.intensity
    if layer.silhouette:
        _field(p, "SILHOUETTE")[:] = 1.0
        for name, key in (("THETA0", "theta0"), ("M1", "m1"), ("ALPHA1", "alpha1")):
            _field(p, name)[:] = layer.silhouette[key]
    return p


def resize_texture(image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A multiplier texture (h, w[, c]) bilinearly resampled to (H, W, 3), pixel centres aligned."""
    a = np.asarray(image, dtype=np.float32)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3 or a.shape[2] not in (1, 3, 4):
        raise ValueError(f"texture must be (H, W), (H, W, 3) or (H, W, 4), got {np.shape(image)}")
    a = a[:, :, :3] if a.shape[2] >= 3 else np.repeat(a, 3, axis=2)
    h, w = a.shape[:2]
    height, width = shape
    if (h, w) == (height, width):
        return np.ascontiguousarray(a)
    # Pixel centres aligned: output centre (i + .5) sits at (i + .5) w / W in the source.
    x = (np.arange(width) + 0.5) * (w / width)
    y = (np.arange(height) + 0.5) * (h / height)
    return np.ascontiguousarray(bilinear(a, x[None, :], y[:, None]).astype(np.float32))


def layer_texture(layer: Layer, shape: tuple[int, int]) -> np.ndarray | None:
    """The product of a layer's textures at the render's size, or None when it has none."""
    if not layer.textures:
        return None
    out = np.ones((*shape, 3), dtype=np.float32)
    for tex in layer.textures:
        out *= resize_texture(tex, shape)
    return out


def sphere_normals(size: int) -> tuple[np.ndarray, np.ndarray]:
    """Normals (size, size, 3) and mask of an N × N MatCap, inscribed disk (the input's convention)."""
    return disk_normals(Disk.inscribed(int(size), int(size)))


def _check_normals(normals: np.ndarray, mask: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    normals = np.asarray(normals)
    if normals.ndim != 3 or normals.shape[2] != 3:
        raise ValueError(f"normals must be (H, W, 3), got shape {normals.shape}")
    if mask is None:
        mask = np.linalg.norm(normals, axis=2) > 0
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != normals.shape[:2]:
        raise ValueError(f"mask shape {mask.shape} does not match normals {normals.shape[:2]}")
    finite = np.isfinite(normals).all(axis=2)
    if not finite[mask].all():
        raise ValueError("normals hold NaN or infinite values inside the mask")
    normals = np.where((mask & finite)[..., None], normals, 0.0).astype(np.float32)
    return np.ascontiguousarray(normals), mask


def _apply(ctx, appearance: Appearance, edits) -> Appearance:
    if not edits:
        return appearance
    from clmatcap.edit.edits import apply_edits

    return apply_edits(ctx, appearance, edits)


def _launch(
    ctx: cl.Context,
    appearance: Appearance,
    *,
    width: int,
    height: int,
    normals: np.ndarray | None = None,
    mask: np.ndarray | None = None,
    disk: Disk | None = None,
) -> np.ndarray:
    queue = get_queue(ctx)
    sphere = normals is None
    if sphere:
        disk = disk if disk is not None else Disk.inscribed(width, height)
        normals, mask = np.zeros(3, np.float32), np.zeros(1, np.uint8)  # not read by the kernel
    else:
        disk = Disk.inscribed(width, height)  # not read by the kernel for normals
    low, high = appearance.low, appearance.high
    textures = [layer_texture(layer, (height, width)) for layer in (low, high)]

    inputs = []  # referenced until the result is back

    def upload(array, dtype=np.float32):
        inputs.append(cl_array.to_device(queue, np.ascontiguousarray(array, dtype=dtype)))
        return inputs[-1].data

    out = cl_array.empty(queue, (height, width, 4), np.float32)
    get_kernel(ctx, "render", "render", **PARAM_DEFINES)(
        queue,
        (round_up(width, LOCAL_SIZE[0]), round_up(height, LOCAL_SIZE[1])),
        LOCAL_SIZE,
        upload(normals),
        upload(mask, np.uint8),
        np.int32(width),
        np.int32(height),
        np.int32(1 if sphere else 0),
        np.float32(disk.cx),
        np.float32(disk.cy),
        np.float32(disk.r),
        upload(low.pmap),
        np.int32(low.size),
        upload(high.pmap),
        np.int32(high.size),
        upload(np.concatenate([layer_params(low), layer_params(high)])),
        upload(textures[0] if textures[0] is not None else np.ones(3)),
        np.int32(textures[0] is not None),
        upload(textures[1] if textures[1] is not None else np.ones(3)),
        np.int32(textures[1] is not None),
        out.data,
    )
    result = out.get()
    if appearance.sidecar.get("working_space") == "encoded":
        # Decomposed in sRGB-encoded values: the sum of the components is an
        # encoded colour, decoded once here (sidecar ``working_space``).
        result[..., :3] = srgb_decode(np.maximum(result[..., :3], 0.0))
    return result


def render_sphere(
    ctx: cl.Context, appearance: Appearance, size: int | None = None, *, edits=(), disk: Disk | None = None
) -> np.ndarray:
    """Render the sphere: an N × N MatCap in the input's pixel convention (inscribed disk).

    Parameters
    ----------
    ctx : pyopencl.Context
    appearance : Appearance
        The decomposition (not modified).
    size : int
        N, pixels (the disk inscribed in the N × N frame).  May be None when
        ``disk`` is given.
    edits : sequence of dict, keyword-only
        Edits (:mod:`clmatcap.edit.edits`) applied to a copy first.
    disk : Disk, keyword-only
        Another disk and frame, e.g. an input's detected one (the sidecar's
        ``disk`` and ``source`` width/height), to reproduce it pixel for pixel.

    Returns
    -------
    numpy.ndarray
        (H, W, 4) float32 linear RGBA; 0 outside the disk.
    """
    if disk is None:
        if size is None:
            raise ValueError("give size or disk")
        size = int(size)
        if not 1 <= size <= 16384:
            raise ValueError(f"size must be within 1..16384 px, got {size}")
        disk = Disk.inscribed(size, size)
    appearance = _apply(ctx, appearance, edits)
    return _launch(ctx, appearance, width=disk.width, height=disk.height, disk=disk)


def render_normals(
    ctx: cl.Context, appearance: Appearance, normals: np.ndarray, mask: np.ndarray | None, *, edits=()
) -> np.ndarray:
    """Render screen-space normals (a normal map, or a rasterised mesh).

    Parameters
    ----------
    ctx : pyopencl.Context
    appearance : Appearance
    normals : numpy.ndarray
        (H, W, 3) view-space normals (+x right, +y up, +z toward the viewer);
        renormalised in the kernel.
    mask : numpy.ndarray or None
        (H, W) bool, the pixels to shade; None: where the normal is non-zero.
    edits : sequence of dict, keyword-only

    Returns
    -------
    numpy.ndarray
        (H, W, 4) float32 linear RGBA; 0 outside the mask.
    """
    normals, mask = _check_normals(normals, mask)
    appearance = _apply(ctx, appearance, edits)
    h, w = mask.shape
    return _launch(ctx, appearance, width=w, height=h, normals=normals, mask=mask)


def shade_reference(layer: Layer, n: np.ndarray, texture: np.ndarray | None = None) -> np.ndarray:
    """One layer's colour at unit normals (..., 3), float64 numpy (the kernel's ``shade_layer``)."""
    omega = warp(n, layer.mu)
    theta, _ = theta_phi(n)
    looked = paraboloid_lookup(layer.pmap, omega @ np.linalg.inv(layer.rotation).T)
    energy = np.asarray(layer.base_color, dtype=np.float64)[None, :] * np.ones(theta.shape + (1,))
    if layer.silhouette:
        s = layer.silhouette
        energy = energy + hermite(theta, s["theta0"], s["m1"], s["alpha1"])[..., None]
    value = looked * energy * layer.intensity
    if texture is not None:
        value = value * texture
    return value


def render_reference(
    appearance: Appearance,
    normals: np.ndarray | None = None,
    mask: np.ndarray | None = None,
    *,
    size: int | None = None,
) -> np.ndarray:
    """Numpy twin of the render kernel: a sphere of ``size`` px, or the given normals; (H, W, 4) float64."""
    if normals is None:
        if size is None:
            raise ValueError("give normals or size")
        normals, mask = sphere_normals(size)
    normals, mask = _check_normals(normals, mask)
    h, w = mask.shape
    n = np.asarray(normals, dtype=np.float64)[mask]
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    out = np.zeros((h, w, 4))
    colour = np.zeros(n.shape)
    for layer in appearance.layers:
        tex = layer_texture(layer, (h, w))
        colour += shade_reference(layer, n, None if tex is None else tex[mask].astype(np.float64))
    out[mask, :3] = colour
    out[mask, 3] = 1.0
    return out


__all__ = [
    "render_sphere",
    "render_normals",
    "render_reference",
    "shade_reference",
    "hermite",
    "layer_params",
    "sphere_normals",
    "resize_texture",
    "LOCAL_SIZE",
]
