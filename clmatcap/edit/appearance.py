"""The editable appearance: two layers, each a dual paraboloid map with its filter (paper §5).

A :class:`Layer` is one component of a decomposition (``low`` or ``high``):
its white-balanced dual paraboloid map (the layout of
:mod:`clmatcap.conventions`), its base colour α0, variance ν and slope µ, and
the render-time operators of §5 that the edits of :mod:`clmatcap.edit.edits` set:

* ``rotation`` Q (3×3): a light seen at direction d is seen at Q·d
  afterwards, so rendering looks the map up at Q⁻¹ω (§5.1);
* ``silhouette``: the Hermite function of Fig. 2 (θ0 in radians, m1, α1;
  m0 = 0) that adds to the energy of every channel, α(θ) = α0 + H(θ);
* ``intensity``: a multiplier of the whole component's energy α(θ);
* ``textures``: screen-space multipliers (H, W, 3) (Figs. 15, 16),
  resampled to the render's size.

:meth:`Appearance.load` reads a decomposition (sidecar + EXR pair);
:meth:`Appearance.save` writes one with the same schema.  Saving bakes what a
dual paraboloid map can hold: the rotation is resampled into the map (one
bilinear resampling, a slight blur) and the intensity is folded into the base
colour.  Silhouette and textures are view-space, not environment, operators:
they are recorded in the sidecar's ``render`` entry (and in the component's
``warnings``) and not baked.
"""

from __future__ import annotations

import copy
import logging
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from clmatcap.errors import InputError

log = logging.getLogger(__name__)

LAYER_NAMES = ("low", "high")


@dataclass
class Layer:
    """One component: a white-balanced dual paraboloid map and its material filter.

    Attributes
    ----------
    name : {"low", "high"}
    pmap : numpy.ndarray
        (S, 2S, 3) float32 white-balanced dual paraboloid map.
    base_color : tuple of 3 floats
        α0, linear RGB.
    nu, mu : float
        Filter variance (rad², along θ in MatCap space) and warp slope µ(ν).
    rotation : numpy.ndarray
        (3, 3) float64 rotation Q; rendering looks up Q⁻¹ω.
    silhouette : dict or None
        ``{"theta0": rad, "m1": float, "alpha1": float}`` (m0 = 0), or None.
    intensity : float
        Multiplier of the component's energy α(θ).
    textures : list of numpy.ndarray
        Screen-space (H, W, 3) multipliers, applied in order.
    """

    name: str
    pmap: np.ndarray
    base_color: tuple[float, float, float]
    nu: float
    mu: float
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    silhouette: dict | None = None
    intensity: float = 1.0
    textures: list = field(default_factory=list)

    def __post_init__(self):
        if self.name not in LAYER_NAMES:
            raise ValueError(f"layer name must be one of {LAYER_NAMES}, got {self.name!r}")
        pmap = np.ascontiguousarray(self.pmap, dtype=np.float32)
        if pmap.ndim != 3 or pmap.shape[2] != 3 or pmap.shape[1] != 2 * pmap.shape[0] or pmap.shape[0] < 2:
            raise ValueError(f"{self.name}: dual paraboloid map must be (S, 2S, 3), got {pmap.shape}")
        self.pmap = pmap
        self.base_color = tuple(float(c) for c in self.base_color)
        if len(self.base_color) != 3:
            raise ValueError(f"{self.name}: base_color must have 3 values")
        self.rotation = np.asarray(self.rotation, dtype=np.float64).reshape(3, 3)
        if not 0.0 <= float(self.mu) <= 1.0:
            raise ValueError(f"{self.name}: mu must lie in [0, 1], got {self.mu}")
        self.nu, self.mu, self.intensity = float(self.nu), float(self.mu), float(self.intensity)

    @property
    def size(self) -> int:
        """S, the side of each half of the map."""
        return int(self.pmap.shape[0])

    def copy(self) -> Layer:
        """A deep copy (maps and textures included)."""
        return replace(
            self,
            pmap=self.pmap.copy(),
            rotation=self.rotation.copy(),
            silhouette=copy.deepcopy(self.silhouette),
            textures=[t.copy() for t in self.textures],
        )


@dataclass
class Appearance:
    """The two layers of a decomposition, and where they came from."""

    low: Layer
    high: Layer
    sidecar: dict = field(default_factory=dict)
    path: Path | None = None

    @property
    def layers(self) -> tuple[Layer, Layer]:
        return self.low, self.high

    def layer(self, name: str) -> Layer:
        if name not in LAYER_NAMES:
            raise ValueError(f"component must be 'low' or 'high', got {name!r}")
        return self.low if name == "low" else self.high

    def with_layer(self, layer: Layer) -> Appearance:
        """A copy with ``layer`` in place of the layer of the same name."""
        other = self.copy()
        setattr(other, layer.name, layer)
        return other

    def copy(self) -> Appearance:
        return Appearance(
            low=self.low.copy(), high=self.high.copy(), sidecar=copy.deepcopy(self.sidecar), path=self.path
        )

    @classmethod
    def from_decomposition(cls, dec) -> Appearance:
        """The appearance of an in-memory :class:`clmatcap.decompose.pipeline.Decomposition` (no file round trip)."""
        layers = [
            Layer(
                name=c.name, pmap=c.pmap, base_color=c.estimate.base_color, nu=c.estimate.nu, mu=c.estimate.mu
            )
            for c in dec.components
        ]
        return cls(low=layers[0], high=layers[1], sidecar=dec.sidecar("memory"))

    @classmethod
    def load(cls, sidecar_path: str | Path) -> Appearance:
        """Read a decomposition: the sidecar and the two EXRs it names.

        Raises
        ------
        InputError
            The sidecar or an EXR is missing, unreadable or of the wrong shape.
        """
        from clmatcap.format.sidecar import read_sidecar
        from clmatcap.io.images import read_exr

        sidecar_path = Path(sidecar_path)
        data = read_sidecar(sidecar_path)  # InputError naming the file when it is not a sidecar
        layers = []
        for name in LAYER_NAMES:
            # Checked here, one line naming the file and the field, rather than left to Layer() or numpy:
            # a hostile or hand-edited sidecar otherwise ended in a traceback (or, for a base_color
            # string such as "123", in silently wrong colours).
            file, base_color, nu, mu, silhouette = _component_entry(sidecar_path, data, name)
            exr = sidecar_path.parent / file
            if not exr.is_file():
                raise InputError(f"{exr}: EXR of component {name!r} named by {sidecar_path} not found")
            pmap, _ = read_exr(exr)
            if pmap.ndim != 3 or pmap.shape[2] < 3 or pmap.shape[1] != 2 * pmap.shape[0] or pmap.shape[0] < 2:
                raise InputError(f"{exr}: not a 2S x S dual paraboloid map (shape {pmap.shape})")
            layer = Layer(name=name, pmap=pmap[:, :, :3], base_color=base_color, nu=nu, mu=mu)
            layer.silhouette = silhouette
            layers.append(layer)
        return cls(low=layers[0], high=layers[1], sidecar=data, path=sidecar_path)

    def save(self, outdir: str | Path, stem: str) -> dict:
        """Write this appearance as a new decomposition ``stem.{low,high}.exr`` + ``stem.json``.

        The rotation is baked into the maps (resampled, bilinear), the
        intensity into the base colour; both layers are brought to the low
        layer's map size.  Silhouettes are recorded in the sidecar's
        ``render`` entry; textures are not saved (a warning says so).

        Parameters
        ----------
        outdir : path
            Folder, made if needed.
        stem : str
            File name stem.

        Returns
        -------
        dict
            The sidecar written.
        """
        from clmatcap import __version__
        from clmatcap.decompose.pipeline import CONVENTION, LAYOUT
        from clmatcap.format.sidecar import SCHEMA_ID, write_json_atomic
        from clmatcap.io.images import write_exr

        outdir = Path(outdir)
        outdir.mkdir(parents=True, exist_ok=True)
        size = self.low.size
        data = copy.deepcopy(self.sidecar) if self.sidecar else {}
        data["schema"] = SCHEMA_ID
        data.setdefault(
            "source",
            {"path": "", "sha256": "0" * 64, "width": 2 * size, "height": 2 * size, "colorspace": "linear"},
        )
        data.setdefault("disk", {"cx": size / 2.0, "cy": size / 2.0, "r": size / 2.0, "origin": "given"})
        data["paraboloid"] = {
            "size": size,
            "width": 2 * size,
            "height": size,
            "layout": LAYOUT,
            "convention": CONVENTION,
        }
        data["tool"] = {"name": "clmatcap", "version": __version__}
        data.setdefault("device", "numpy")
        data.setdefault("settings", {})
        data["timings_s"] = {"total": 0.0}
        components = data.get("components") or {}
        render = {}
        for layer in self.layers:
            pmap = bake_rotation(layer.pmap, layer.rotation)
            pmap = resample_map(pmap, size)
            base = [float(c) * layer.intensity for c in layer.base_color]
            entry = dict(components.get(layer.name) or {})
            entry.setdefault("origin", "opening")
            entry.setdefault("epsilon", 0.0)
            entry.setdefault("signal", "value")
            entry.setdefault("rois", [])
            entry.setdefault("auto_roi", True)
            entry.update(
                {"file": f"{stem}.{layer.name}.exr", "base_color": base, "nu": layer.nu, "mu": layer.mu}
            )
            notes = [w for w in entry.get("warnings", []) if not w.startswith("edited")]
            notes.append("edited: map and parameters changed by clmatcap edits")
            if layer.textures:
                log.warning("%s: %s layer's screen-space textures are not saved", outdir / stem, layer.name)
            entry["warnings"] = notes
            components[layer.name] = entry
            if layer.silhouette:
                render[layer.name] = {"silhouette": dict(layer.silhouette)}
            write_exr(
                outdir / f"{stem}.{layer.name}.exr",
                pmap,
                attributes={
                    "clmatcap:schema": SCHEMA_ID,
                    "clmatcap:layout": LAYOUT,
                    "clmatcap:size": size,
                    "clmatcap:component": layer.name,
                    "clmatcap:base_color": base,
                    "clmatcap:nu": layer.nu,
                    "clmatcap:mu": layer.mu,
                    "clmatcap:version": __version__,
                },
            )
        data["components"] = components
        if render:
            data["render"] = render
        else:
            data.pop("render", None)
        write_json_atomic(outdir / f"{stem}.json", data)
        return data


def _number(value) -> bool:
    """A finite JSON number (not a bool, not a string that looks like one)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _component_entry(sidecar_path: Path, data: dict, name: str):
    """``(file, base_color, nu, mu, silhouette)`` of a sidecar's component, checked.

    Raises
    ------
    InputError
        ``PATH: component 'low': mu must be a number in [0, 1]`` and the like.
    """

    def bad(why: str) -> InputError:
        return InputError(f"{sidecar_path}: component {name!r}: {why}")

    components = data.get("components")
    if not isinstance(components, dict):
        raise InputError(f"{sidecar_path}: not a clmatcap sidecar: no 'components' object")
    entry = components.get(name)
    if not isinstance(entry, dict):
        raise bad("missing (or not an object)")
    file = entry.get("file")
    if not isinstance(file, str) or not file.strip():
        raise bad("file must be the name of its EXR")
    base = entry.get("base_color")
    if not isinstance(base, list) or len(base) != 3 or not all(_number(c) for c in base):
        raise bad("base_color must be a list of 3 numbers")
    nu, mu = entry.get("nu"), entry.get("mu")
    if not (_number(nu) and nu >= 0):
        raise bad("nu must be a number >= 0")
    if not (_number(mu) and 0.0 <= mu <= 1.0):
        raise bad("mu must be a number in [0, 1]")
    render = data.get("render")
    render = render.get(name) if isinstance(render, dict) else None
    silhouette = render.get("silhouette") if isinstance(render, dict) else None
    if silhouette:
        if not isinstance(silhouette, dict) or not all(
            _number(silhouette.get(k)) for k in ("theta0", "m1", "alpha1")
        ):
            raise InputError(
                f"{sidecar_path}: render.{name}.silhouette must hold numbers theta0, m1 and alpha1"
            )
        silhouette = dict(silhouette)
    else:
        silhouette = None
    return file, [float(c) for c in base], float(nu), float(mu), silhouette


# ------------------------------------------------------------------ map resampling (numpy)


def lookup_reference(pmap: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Seamless bilinear lookup of unit directions in a dual paraboloid map (float64 numpy).

    The numpy twin of ``lookup`` in ``kernels/render.cl``.  z ≥ 0 reads the
    front half, z < 0 the back half.  The four taps are clamped to the half
    the direction belongs to: near the half's circle they fall on guard-band
    texels (s² + t² > 1), which hold the directions just across the seam, so
    the interpolation does not cross the seam wrongly.

    Parameters
    ----------
    pmap : numpy.ndarray
        (S, 2S, C) map.
    omega : numpy.ndarray
        (..., 3) unit directions.

    Returns
    -------
    numpy.ndarray
        (..., C) float64 values.
    """
    from clmatcap.conventions import direction_to_paraboloid

    pmap = np.asarray(pmap)
    size = pmap.shape[0]
    omega = np.asarray(omega, dtype=np.float64)
    px, py = direction_to_paraboloid(omega, size)
    front = omega[..., 2] >= 0
    offset = np.where(front, 0, size)
    x = px - offset - 0.5
    y = py - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0)[..., None]
    fy = (y - y0)[..., None]
    x0 = x0.astype(np.int64)
    y0 = y0.astype(np.int64)

    def tap(ix, iy):
        ix = np.clip(ix, 0, size - 1) + offset
        iy = np.clip(iy, 0, size - 1)
        return pmap[iy, ix].astype(np.float64)

    top = tap(x0, y0) * (1 - fx) + tap(x0 + 1, y0) * fx
    bottom = tap(x0, y0 + 1) * (1 - fx) + tap(x0 + 1, y0 + 1) * fx
    return top * (1 - fy) + bottom * fy


def bake_rotation(pmap: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """The map of the rotated environment: new(ω) = old(Q⁻¹ω), guard band included."""
    from clmatcap.conventions import paraboloid_directions

    rotation = np.asarray(rotation, dtype=np.float64)
    if np.allclose(rotation, np.eye(3), atol=1e-12):
        return np.asarray(pmap, dtype=np.float32).copy()
    dirs = paraboloid_directions(pmap.shape[0])
    return lookup_reference(pmap, dirs @ rotation).astype(np.float32)  # row vectors: d Q = (Q^T d)^T


def resample_map(pmap: np.ndarray, size: int) -> np.ndarray:
    """The map at another half size S (bilinear lookups at the new texels' directions)."""
    from clmatcap.conventions import paraboloid_directions

    if pmap.shape[0] == size:
        return np.asarray(pmap, dtype=np.float32)
    return lookup_reference(pmap, paraboloid_directions(size)).astype(np.float32)


def rotation_matrix(axis, degrees: float) -> np.ndarray:
    """Right-handed rotation by ``degrees`` about ``axis`` ("x", "y", "z" or a 3-vector), Rodrigues."""
    if isinstance(axis, str):
        named = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
        if axis.lower() not in named:
            raise ValueError(f"axis must be x, y, z or a 3-vector, got {axis!r}")
        axis = named[axis.lower()]
    a = np.asarray(axis, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) == 0:
        raise ValueError(f"axis must be a non-zero 3-vector, got {axis!r}")
    a = a / np.linalg.norm(a)
    t = math.radians(float(degrees))
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * (k @ k)


__all__ = [
    "Layer",
    "Appearance",
    "LAYER_NAMES",
    "lookup_reference",
    "bake_rotation",
    "resample_map",
    "rotation_matrix",
]
