"""Bake a decomposition back into MatCaps that other tools read as they are.

A bake renders the (edited, rotated) decomposition onto the sphere (paper §5,
:func:`clmatcap.edit.render.render_sphere`) in the usual MatCap layout: an N × N
image, the inscribed disk, its centre facing the viewer, right = +x, up = +y.
The file type picks the output:

* ``.png``: 8-bit sRGB RGBA, alpha 1 in the disk and 0 outside (ZBrush,
  three.js ``MeshMatcapMaterial``, Godot, Unity shaders);
* ``.jpg``/``.jpeg``/``.tif``/``.tiff``: 8-bit sRGB RGB, black outside the disk;
* ``.exr``: a Blender studio-light MatCap.  One single-part, half-float,
  linear EXR with the channels of Blender's own files, in their order:
  ``diffuse.R, diffuse.G, diffuse.B, diffuse.A, specular.R, specular.G,
  specular.B, specular.A``.  ``diffuse`` is the low component rendered alone
  and ``specular`` the high one alone, so that diffuse + specular is the full
  render.  Blender's Workbench shades them as diffuse × base colour +
  specular: a user can tint the diffuse part and keep the highlight white.
  Outside the disk the colour channels carry the rim's colour outwards along
  the radius (so that texture filtering at grazing normals never blends in
  black) and alpha is 0, as in Blender's ``fullmetal.exr``.

A turntable (:func:`bake_turntable`) writes K frames of the lighting turned
about the vertical view axis y, 360°/K apart, as ``OUT_0000.png`` …, and an
animated GIF beside them when this OpenImageIO build writes GIF.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from clmatcap.conventions import Disk, disk_mask, disk_uv
from clmatcap.edit.appearance import Appearance
from clmatcap.io.images import srgb_encode, write_exr, write_image

log = logging.getLogger(__name__)

#: Suffixes of 8-bit sRGB MatCaps; ``.exr`` gives a Blender studio-light MatCap.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff")
#: Channels of a Blender studio-light MatCap, in the order of Blender's own files.
BLENDER_CHANNELS = (
    "diffuse.R",
    "diffuse.G",
    "diffuse.B",
    "diffuse.A",
    "specular.R",
    "specular.G",
    "specular.B",
    "specular.A",
)
#: Frames per second of the turntable GIF.
GIF_FPS = 12


def default_size(appearance: Appearance) -> int:
    """The bake's side: the input MatCap's disk diameter (the sidecar's), else the map size S."""
    from clmatcap.format.sidecar import disk_of

    disk = disk_of(appearance.sidecar)
    size = int(round(2.0 * disk[2])) if disk is not None and disk[2] < 1e6 else appearance.low.size
    return max(8, min(16384, size))


def _alone(appearance: Appearance, name: str) -> Appearance:
    """A copy in which only layer ``name`` gives light (the other's intensity is 0)."""
    other = appearance.copy()
    off = other.layer("high" if name == "low" else "low")
    off.intensity = 0.0
    return other


def _rim_normals(size: int) -> tuple[np.ndarray, np.ndarray]:
    """Normals outside the inscribed disk, pushed radially onto its rim (n_z = 0), and that mask."""
    disk = Disk.inscribed(size, size)
    u, v = disk_uv(disk)
    outside = ~disk_mask(disk)
    length = np.hypot(u, v)
    length[length == 0] = 1.0
    normals = np.stack([u / length, v / length, np.zeros_like(u)], axis=-1).astype(np.float32)
    normals[~outside] = 0.0
    return normals, outside


def bake_layers(ctx, appearance: Appearance, size: int, *, rim: bool = False) -> dict[str, np.ndarray]:
    """Render the sphere whole and each layer alone (edits already applied).

    Parameters
    ----------
    ctx : pyopencl.Context
    appearance : Appearance
        The decomposition, edits applied (see :func:`clmatcap.edit.edits.apply_edits`).
    size : int
        N, the side of the square MatCap, pixels.
    rim : bool, keyword-only
        Also fill the pixels outside the disk with the rim's colour (the
        Blender EXR); their alpha stays 0.

    Returns
    -------
    dict
        ``"full"``, ``"low"``, ``"high"``: (N, N, 4) float32 linear RGBA.
    """
    from clmatcap.edit.render import render_normals, render_sphere

    out = {"full": render_sphere(ctx, appearance, size)}
    for name in ("low", "high"):
        out[name] = render_sphere(ctx, _alone(appearance, name), size)
    if rim:
        normals, outside = _rim_normals(size)
        if outside.any():
            for key, app in (
                ("full", appearance),
                ("low", _alone(appearance, "low")),
                ("high", _alone(appearance, "high")),
            ):
                ring = render_normals(ctx, app, normals, outside)
                out[key][outside, :3] = ring[outside, :3]
    return out


def write_bake(path: str | Path, layers: dict[str, np.ndarray], *, attributes: dict | None = None) -> Path:
    """Write one baked MatCap, the format chosen by the suffix (see the module docstring).

    Parameters
    ----------
    path : path
        ``.png``, ``.jpg``/``.jpeg``, ``.tif``/``.tiff`` or ``.exr``.
    layers : dict
        As returned by :func:`bake_layers`.
    attributes : dict, keyword-only
        Extra EXR header attributes (ignored for 8-bit files).

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    ValueError
        Unknown suffix.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    full = layers["full"]
    if suffix == ".exr":
        mask = full[..., 3:4] > 0
        alpha = mask.astype(np.float32)
        pixels = np.concatenate([layers["low"][..., :3], alpha, layers["high"][..., :3], alpha], axis=-1)
        attrs = {
            # Blender's own studio-light EXRs carry this; its reader takes "layer.channel" names as
            # passes either way, the attribute only helps older versions recognise the file.
            "BlenderMultiChannel": "Blender V2.55.1 and newer",
            "clmatcap:bake": (
                "blender studio-light matcap: diffuse = low component, specular = high component"
            ),
            "clmatcap:layout": "matcap: centre faces the viewer, right = +x, up = +y",
        }
        attrs.update(attributes or {})
        write_exr(path, pixels, channels=BLENDER_CHANNELS, attributes=attrs)
    elif suffix == ".png":
        write_image(path, full)
    elif suffix in IMAGE_SUFFIXES:
        write_image(path, full[..., :3])  # black outside the disk: the render is 0 there
    else:
        raise ValueError(
            f"{path}: unsupported bake format {path.suffix!r} (use {', '.join(IMAGE_SUFFIXES)} or .exr)"
        )
    return path


def bake(
    ctx,
    appearance: Appearance,
    output: str | Path,
    *,
    size: int | None = None,
    edits=(),
    base_dir: str | Path | None = None,
) -> Path:
    """Bake a decomposition, with edits, into one MatCap file.

    Parameters
    ----------
    ctx : pyopencl.Context
    appearance : Appearance
        Not modified.
    output : path
        See :func:`write_bake` for the formats.
    size : int, keyword-only
        N; default :func:`default_size`.
    edits : sequence of dict, keyword-only
        :mod:`clmatcap.edit.edits` edits, applied in order.
    base_dir : path, keyword-only
        Folder that file names in the edits are relative to.

    Returns
    -------
    pathlib.Path
    """
    from clmatcap.edit.edits import apply_edits

    output = Path(output)
    _check_suffix(output)
    size = int(size) if size is not None else default_size(appearance)
    edited = apply_edits(ctx, appearance, list(edits), base_dir=base_dir)
    layers = bake_layers(ctx, edited, size, rim=output.suffix.lower() == ".exr")
    output.parent.mkdir(parents=True, exist_ok=True)
    write_bake(output, layers, attributes={"clmatcap:edits": len(list(edits))})
    log.info("%s: baked %d x %d px with %d edit(s)", output, size, size, len(list(edits)))
    return output


def frame_path(output: str | Path, index: int) -> Path:
    """``OUT.png`` → ``OUT_0000.png`` for frame ``index``."""
    output = Path(output)
    return output.with_name(f"{output.stem}_{index:04d}{output.suffix}")


def gif_supported() -> bool:
    """Whether this OpenImageIO build lists a GIF writer."""
    return "gif" in oiio.get_string_attribute("format_list").split(",")


def write_gif(path: str | Path, frames: list[np.ndarray], *, fps: int = GIF_FPS) -> Path:
    """Write linear RGB(A) frames as a looping animated GIF (sRGB, over black), one subimage each.

    Raises
    ------
    OSError
        OpenImageIO could not write it.
    """
    path = Path(path)
    pixels = [
        np.ascontiguousarray(np.rint(srgb_encode(np.clip(f[..., :3], 0.0, 1.0)) * 255).astype(np.uint8))
        for f in frames
    ]
    h, w = pixels[0].shape[:2]
    specs = []
    for _ in pixels:
        spec = oiio.ImageSpec(w, h, 3, "uint8")
        spec.attribute("FramesPerSecond", oiio.TypeRational, np.array([fps, 1], dtype=np.int32))
        spec.attribute("oiio:LoopCount", 0)
        specs.append(spec)
    oiio.geterror()
    out = oiio.ImageOutput.create(str(path))
    if out is None or not out.supports("multiimage"):
        raise OSError(f"{path}: this OpenImageIO cannot write multi-frame GIF: {oiio.geterror()}")
    try:
        if not out.open(str(path), specs):
            raise OSError(f"{path}: cannot write: {out.geterror()}")
        for k, frame in enumerate(pixels):
            if k and not out.open(str(path), specs[k], "AppendSubimage"):
                raise OSError(f"{path}: cannot append frame {k}: {out.geterror()}")
            if not out.write_image(frame):
                raise OSError(f"{path}: cannot write frame {k}: {out.geterror()}")
    finally:
        out.close()
    return path


def bake_turntable(
    ctx,
    appearance: Appearance,
    output: str | Path,
    frames: int,
    *,
    size: int | None = None,
    edits=(),
    base_dir: str | Path | None = None,
    gif: bool = True,
) -> list[Path]:
    """K frames of the lighting turning about the vertical view axis (y), 360°/K apart.

    Frame k is the bake with the edits followed by a rotation of the lighting
    (both layers) by k·360°/K about y (§5.1), written as ``OUT_kkkk.ext``.

    Parameters
    ----------
    ctx : pyopencl.Context
    appearance : Appearance
    output : path
        The name pattern: ``turn.png`` gives ``turn_0000.png`` … and ``turn.gif``.
    frames : int
        K ≥ 1.
    size, edits, base_dir : keyword-only
        As for :func:`bake`.
    gif : bool, keyword-only
        Also write ``OUT.gif`` when OpenImageIO writes GIF (logged and skipped otherwise).

    Returns
    -------
    list of pathlib.Path
        The frames, then the GIF if written.
    """
    from clmatcap.edit.edits import apply_edits

    output = Path(output)
    _check_suffix(output)
    frames = int(frames)
    if frames < 1:
        raise ValueError(f"turntable needs at least 1 frame, got {frames}")
    size = int(size) if size is not None else default_size(appearance)
    edited = apply_edits(ctx, appearance, list(edits), base_dir=base_dir)
    output.parent.mkdir(parents=True, exist_ok=True)
    written, fulls = [], []
    exr = output.suffix.lower() == ".exr"
    for k in range(frames):
        degrees = 360.0 * k / frames
        turned = apply_edits(ctx, edited, [{"op": "rotate", "axis": "y", "degrees": degrees}])
        layers = bake_layers(ctx, turned, size, rim=exr)
        written.append(
            write_bake(
                frame_path(output, k), layers, attributes={"clmatcap:turntable_degrees": float(degrees)}
            )
        )
        fulls.append(layers["full"])
    if gif:
        if gif_supported():
            written.append(write_gif(output.with_suffix(".gif"), fulls))
        else:
            log.info("%s: this OpenImageIO has no GIF writer; turntable GIF skipped", output)
    log.info("%s: turntable of %d frame(s), %d x %d px", output, frames, size, size)
    return written


def _check_suffix(output: Path) -> None:
    if output.suffix.lower() not in IMAGE_SUFFIXES + (".exr",):
        raise ValueError(
            f"{output}: unsupported bake format {output.suffix!r} (use {', '.join(IMAGE_SUFFIXES)} or .exr)"
        )


__all__ = [
    "bake",
    "bake_layers",
    "bake_turntable",
    "write_bake",
    "write_gif",
    "frame_path",
    "default_size",
    "gif_supported",
    "BLENDER_CHANNELS",
    "IMAGE_SUFFIXES",
]
