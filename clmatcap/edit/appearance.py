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
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from clmatcap.conventions import paraboloid_directions, paraboloid_lookup, rotation_matrix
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
        """The appearance of an in-memory :class:`~clmatcap.decompose.pipeline.Decomposition`."""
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
        from clmatcap.format.integrity import check_set
        from clmatcap.io.images import read_exr

        sidecar_path = Path(sidecar_path)
        # One InputError line naming the file and the field for a file that is not a sidecar, a hostile
        # field, or maps that are not the ones written with this sidecar (an interrupted write).
        sidecar = check_set(sidecar_path)
        data = sidecar.data
        layers = []
        for name in LAYER_NAMES:
            entry = sidecar.components[name]
            exr = sidecar.map_path(name)
            if not exr.is_file():
                raise InputError(f"{exr}: EXR of component {name!r} named by {sidecar_path} not found")
            pmap, _ = read_exr(exr)
            if pmap.ndim != 3 or pmap.shape[2] < 3 or pmap.shape[1] != 2 * pmap.shape[0] or pmap.shape[0] < 2:
                raise InputError(f"{exr}: not a 2S x S dual paraboloid map (shape {pmap.shape})")
            layer = Layer(
                name=name, pmap=pmap[:, :, :3], base_color=list(entry.base_color), nu=entry.nu, mu=entry.mu
            )
            layer.silhouette = entry.silhouette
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
        from clmatcap.format.sidecar import renewed, write_set
        from clmatcap.io.images import write_exr

        outdir = Path(outdir)
        outdir.mkdir(parents=True, exist_ok=True)
        size = self.low.size
        data = dict(self.sidecar or {})
        data.setdefault(
            "source",
            {"path": "", "sha256": "0" * 64, "width": 2 * size, "height": 2 * size, "colorspace": "linear"},
        )
        data.setdefault("disk", {"cx": size / 2.0, "cy": size / 2.0, "r": size / 2.0, "origin": "given"})
        data.setdefault("device", "numpy")
        data.setdefault("settings", {})
        data["timings_s"] = {"total": 0.0}
        data = renewed(data, size)  # this version, this size, a fresh set identity
        components = data.get("components") or {}
        render, maps = {}, {}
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
            maps[layer.name] = pmap
        data["components"] = components
        if render:
            data["render"] = render
        else:
            data.pop("render", None)
        return write_set(outdir, stem, data, maps, write_exr)


# ------------------------------------------------------------------ map resampling (numpy)


def bake_rotation(pmap: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """The map of the rotated environment: new(ω) = old(Q⁻¹ω), guard band included."""
    rotation = np.asarray(rotation, dtype=np.float64)
    if np.allclose(rotation, np.eye(3), atol=1e-12):
        return np.asarray(pmap, dtype=np.float32).copy()
    dirs = paraboloid_directions(pmap.shape[0])
    return paraboloid_lookup(pmap, dirs @ rotation).astype(np.float32)  # row vectors: d Q = (Q^T d)^T


def resample_map(pmap: np.ndarray, size: int) -> np.ndarray:
    """The map at another half size S (bilinear lookups at the new texels' directions)."""
    if pmap.shape[0] == size:
        return np.asarray(pmap, dtype=np.float32)
    return paraboloid_lookup(pmap, paraboloid_directions(size)).astype(np.float32)


__all__ = [
    "Layer",
    "Appearance",
    "LAYER_NAMES",
    "bake_rotation",
    "resample_map",
    "rotation_matrix",
]
