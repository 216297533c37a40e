"""What a real-time engine needs to shade with a decomposition: maps, parameters, the shader.

``clmatcap export-web SIDECAR -o DIR`` writes

* ``NAME.low.exr`` and ``NAME.high.exr``: each component's white-balanced
  dual paraboloid map (2S × S, front half left, back half right, the layout
  of :mod:`clmatcap.conventions`) with its prefiltered roughness levels
  stacked below it: a 2S × (S·L) half-float, zip-compressed RGB EXR, level 0
  (the map itself) on top.  three.js's ``EXRLoader`` loads it as a
  ``DataTexture`` (half float) that WebGL2 samples without extensions;
* ``NAME.web.json``: the parameters (schema :data:`WEB_SCHEMA`): per
  component α0, ν, µ, S and the levels, each ``{"variance": Δ, "nu": ν',
  "mu": µ'}``, so that level k with µ' is exactly ``render`` with the edit
  ``{"op": "roughness", "variance": Δ}``; the working space; the input's
  disk and frame;
* ``clmatcap.glsl`` (the shader, uniforms documented at its top) and
  ``clmatcap-material.js`` (a three.js ``ShaderMaterial`` that uses it);
* with ``demo=True`` (``--demo``), also ``index.html``, a three.js page
  showing a sphere with that material, and ``three/``, the parts of three.js
  r187 it loads (vendored, MIT): serve the folder over HTTP to open it.

Level k of a component is computed with the very edit ``render`` applies
(:func:`clmatcap.edit.edits.apply_edits`), so the engine and the CLI agree
to the blur kernel's precision.
"""

from __future__ import annotations

import importlib.resources
import logging
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from clmatcap.edit.appearance import LAYER_NAMES, Appearance, resample_map
from clmatcap.edit.edits import apply_edits
from clmatcap.errors import InputError
from clmatcap.format.files import temporary_name, write_json_atomic, write_text_atomic
from clmatcap.format.sidecar import frame_of

log = logging.getLogger(__name__)

#: Identifier of the parameters file.
WEB_SCHEMA = "clmatcap-web/1"
#: Default roughness levels: variances Δ (rad²) added to each component's ν.
DEFAULT_LEVELS = (0.0, 0.01, 0.03, 0.1)
#: The shader files shipped in ``clmatcap/shaders``.
SHADER_FILES = ("clmatcap.glsl", "clmatcap-material.js")


@dataclass
class WebLayer:
    """One component ready for an engine: stacked maps and the parameters of each level.

    Attributes
    ----------
    name : {"low", "high"}
    maps : numpy.ndarray
        (L, S, 2S, 3) float32: level k is the map blurred for roughness level k.
    base_color : list of 3 floats
        α0, linear RGB.
    nu, mu : float
        The component's ν and µ (level 0).
    levels : list of dict
        ``{"variance": Δ, "nu": ν', "mu": µ'}`` per level.
    """

    name: str
    maps: np.ndarray
    base_color: list
    nu: float
    mu: float
    levels: list

    @property
    def size(self) -> int:
        """S, the side of each half of the map."""
        return int(self.maps.shape[1])

    def stacked(self) -> np.ndarray:
        """(S·L, 2S, 3) float32: the levels one below the other, level 0 on top (image row order)."""
        return np.ascontiguousarray(self.maps.reshape(-1, self.maps.shape[2], 3))

    def params(self) -> dict:
        """The JSON parameters of this component."""
        return {
            "base_color": [float(c) for c in self.base_color],
            "nu": float(self.nu),
            "mu": float(self.mu),
            "size": self.size,
            "levels": self.levels,
        }


def check_levels(levels) -> tuple[float, ...]:
    """Roughness levels as a tuple of floats: starting at 0, increasing, finite, at most 16.

    Raises
    ------
    ValueError
        Any other list.
    """
    values = tuple(float(v) for v in levels)
    if not values or values[0] != 0.0:
        raise ValueError(f"roughness levels must start at 0 (the map itself), got {list(values)}")
    if len(values) > 16 or not all(np.isfinite(values)) or any(b <= a for a, b in zip(values, values[1:])):
        raise ValueError(
            f"roughness levels must be at most 16 increasing finite variances, got {list(values)}"
        )
    return values


def web_layers(ctx, appearance: Appearance, levels=DEFAULT_LEVELS, *, sizes=None) -> dict[str, WebLayer]:
    """Each component's maps at every roughness level, as ``render`` would blur them.

    Parameters
    ----------
    ctx : pyopencl.Context
        For the blur kernel.
    appearance : Appearance
        The decomposition.
    levels : sequence of float
        Variances Δ (rad²) added to ν; the first must be 0.
    sizes : dict, optional
        ``{"low": S, "high": S}``: resample each component to this size first
        (what a ``mix`` edit does to another decomposition's layer).

    Returns
    -------
    dict
        ``{"low": WebLayer, "high": WebLayer}``.
    """
    levels = check_levels(levels)
    out = {}
    for name in LAYER_NAMES:
        layer = appearance.layer(name).copy()
        if sizes is not None and sizes.get(name) not in (None, layer.size):
            layer.pmap = resample_map(layer.pmap, int(sizes[name]))
        base = appearance.with_layer(layer)
        maps = [layer.pmap]
        entries = [{"variance": 0.0, "nu": layer.nu, "mu": layer.mu}]
        for delta in levels[1:]:
            edited = apply_edits(ctx, base, [{"op": "roughness", "component": name, "variance": delta}])
            blurred = edited.layer(name)
            maps.append(blurred.pmap)
            entries.append({"variance": delta, "nu": blurred.nu, "mu": blurred.mu})
        out[name] = WebLayer(
            name=name,
            maps=np.stack([np.asarray(m, dtype=np.float32) for m in maps]),
            base_color=list(layer.base_color),
            nu=layer.nu,
            mu=layer.mu,
            levels=entries,
        )
        log.debug("%s: %d roughness levels at S = %d", name, len(levels), layer.size)
    return out


def appearance_frame(appearance: Appearance) -> dict:
    """The input MatCap's disk and frame ``{"cx", "cy", "r", "width", "height"}`` (inscribed if unknown)."""
    frame = frame_of(appearance.sidecar)
    if frame is None:
        side = 2 * appearance.low.size
        frame = (side / 2.0, side / 2.0, side / 2.0, side, side)
    return dict(zip(("cx", "cy", "r", "width", "height"), frame, strict=True))


def web_parameters(appearance: Appearance, layers: dict[str, WebLayer], name: str) -> dict:
    """The parameters JSON of :func:`export_web` (without the map file names)."""
    return {
        "schema": WEB_SCHEMA,
        "name": name,
        "working_space": appearance.sidecar.get("working_space", "linear"),
        "frame": appearance_frame(appearance),
        "components": {n: layers[n].params() for n in LAYER_NAMES},
    }


def shader_source(name: str = "clmatcap.glsl") -> str:
    """The text of a shipped shader file (``clmatcap.glsl`` or ``clmatcap-material.js``)."""
    if name not in SHADER_FILES:
        raise ValueError(f"no shader file {name!r}; shipped: {', '.join(SHADER_FILES)}")
    return importlib.resources.files("clmatcap.shaders").joinpath(name).read_text(encoding="utf-8")


def _write_demo(outdir: Path, params_name: str) -> list[Path]:
    """The three.js demo page and the vendored three.js files it imports."""
    shaders = importlib.resources.files("clmatcap.shaders")
    page = outdir / "index.html"
    write_text_atomic(
        page, shaders.joinpath("demo.html").read_text(encoding="utf-8").replace("__PARAMS__", params_name)
    )
    with importlib.resources.as_file(shaders.joinpath("vendor", "three")) as vendored:
        target = outdir / "three"
        tmp = temporary_name(target)
        try:
            shutil.copytree(vendored, tmp, ignore=shutil.ignore_patterns("__pycache__"))
            # A folder cannot be renamed onto a non-empty one: the old copy goes first.
            shutil.rmtree(target, ignore_errors=True)
            os.replace(tmp, target)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    return [page, target]


def export_web(
    ctx, sidecar: str | Path, outdir: str | Path, *, levels=DEFAULT_LEVELS, demo: bool = False
) -> list[Path]:
    """Write the maps, parameters and shader an engine needs (module docstring).

    Parameters
    ----------
    ctx : pyopencl.Context
    sidecar : path
        A decomposition's ``NAME.json``.
    outdir : path
        Folder, made if needed.
    levels : sequence of float, keyword-only
        Roughness levels Δ (rad²), starting at 0.
    demo : bool, keyword-only
        Also write ``index.html`` and the vendored ``three/`` folder.

    Returns
    -------
    list of Path
        The files written: parameters JSON, the two EXRs, the shader files
        (and the demo page and folder).

    Raises
    ------
    InputError
        The sidecar or its maps cannot be read, or ``outdir`` is not a folder.
    """
    from clmatcap import __version__
    from clmatcap.io.images import write_exr

    sidecar = Path(sidecar)
    appearance = Appearance.load(sidecar)
    outdir = Path(outdir)
    if outdir.exists() and not outdir.is_dir():
        raise InputError(f"{outdir}: not a folder")
    outdir.mkdir(parents=True, exist_ok=True)
    stem = sidecar.name[:-5] if sidecar.name.endswith(".json") else sidecar.stem
    layers = web_layers(ctx, appearance, levels)
    params = web_parameters(appearance, layers, stem)
    params["tool"] = {"name": "clmatcap", "version": __version__}
    params["shader"] = {"glsl": SHADER_FILES[0], "threejs": SHADER_FILES[1]}
    written = []
    for name in LAYER_NAMES:
        path = outdir / f"{stem}.{name}.exr"
        write_exr(
            path,
            layers[name].stacked(),
            attributes={"clmatcap:component": name, "clmatcap:levels": len(layers[name].levels)},
        )
        params["components"][name]["map"] = path.name
        written.append(path)
    json_path = outdir / f"{stem}.web.json"
    write_json_atomic(json_path, params)
    for file in SHADER_FILES:
        write_text_atomic(outdir / file, shader_source(file))
        written.append(outdir / file)
    if demo:
        written.extend(_write_demo(outdir, json_path.name))
    log.info("%s: web export of %s (%d roughness levels)", outdir, sidecar, len(layers["low"].levels))
    return [json_path, *written]


__all__ = [
    "WEB_SCHEMA",
    "DEFAULT_LEVELS",
    "WebLayer",
    "check_levels",
    "web_layers",
    "web_parameters",
    "appearance_frame",
    "shader_source",
    "export_web",
]
