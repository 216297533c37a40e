"""The output set of one decomposition: ``NAME.low.exr``, ``NAME.high.exr`` and the sidecar ``NAME.json``.

This module is the only reader and writer of sidecar JSON and of the
``clmatcap:*`` EXR header attributes.  :class:`Sidecar` is a sidecar read and
checked (one-line :class:`~clmatcap.errors.InputError` naming the file and
the field for anything hostile or broken); :func:`write_set` writes a set;
:func:`clmatcap.format.integrity.check_set` verifies one cheaply, from the EXR headers alone.

Identity.  Every set written carries an :class:`Identity` (source sha256,
settings digest, tool version, map size and a random ``set`` id drawn per
write) in the sidecar and in both EXR headers.  The maps are renamed into
place first and the sidecar last, so a kill at any instant leaves the old
set, the new set, or maps whose ``set`` id differs from the sidecar's: a mix
that :func:`~clmatcap.format.integrity.check_set` reports (and the batch runner reconverts, and
``render``/``bake`` refuse).  The sidecar also records each map's byte size,
so a truncated map is found by a ``stat``.

The schemas (``schemas/decomposition-1.schema.json`` for sidecars,
``report-1.schema.json`` for batch reports; JSON Schema draft 2020-12) are
part of the package; :func:`schema` and :func:`report_schema` load them.

Size: about 500 lines, one module on purpose: it is the format's single
reader and writer, so every field's rule is in one place.
"""

from __future__ import annotations

import copy
import json
import math
import os
import secrets
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from clmatcap import __version__
from clmatcap.errors import InputError
from clmatcap.format.files import sha256_json, write_json_atomic, write_text_atomic
from clmatcap.format.verdicts import (
    VERDICTS,
    normal_quality,
    quality_line,
    quality_of,
    reason_text,
    worst_verdict,
)

SCHEMA_ID = "clmatcap.decomposition/1"
REPORT_SCHEMA_ID = "clmatcap.report/1"
SCHEMA_FILE = "decomposition-1.schema.json"
REPORT_SCHEMA_FILE = "report-1.schema.json"
COMPONENTS = ("low", "high")
LAYOUT = "dual-paraboloid front-left back-right"
CONVENTION = (
    "view space +x right, +y up, +z toward the viewer; texel (i, j) of a half of size S: "
    "s = (i+.5)/S*2-1, t = 1-(j+.5)/S*2, front direction (2s, 2t, 1-s^2-t^2)/(1+s^2+t^2), "
    "back direction (2s, 2t, -(1-s^2-t^2))/(1+s^2+t^2); values are white-balanced "
    "(divided by base_color); render: base_color * map(warp(n, mu))"
)
#: The EXR header attribute of each identity field.
IDENTITY_ATTRIBUTES = {
    "set": "clmatcap:set",
    "source_sha256": "clmatcap:source_sha256",
    "settings_sha256": "clmatcap:settings_sha256",
    "version": "clmatcap:version",
    "size": "clmatcap:size",
}


def schema(name: str = SCHEMA_FILE) -> dict:
    """A JSON Schema of the package (default: the sidecar's), as a dict."""
    text = (resources.files("clmatcap.format") / "schemas" / name).read_text(encoding="utf-8")
    return json.loads(text)


def report_schema() -> dict:
    """The JSON Schema of ``clmatcap convert --report`` files."""
    return schema(REPORT_SCHEMA_FILE)


def settings_digest(settings: Mapping) -> str:
    """The sha256 of a settings object as the sidecar records it (canonical JSON)."""
    return sha256_json(json.loads(json.dumps(dict(settings))))


# ----------------------------------------------------------------------------- identity


@dataclass(frozen=True)
class Identity:
    """What one written set is: its source, settings, tool version, map size, and a per-write id.

    ``set`` is drawn afresh at every write: two writes of the same source with
    the same settings still differ, so maps of one write beside the sidecar
    of another are always recognised.
    """

    source_sha256: str
    settings_sha256: str
    version: str
    size: int
    set: str

    @classmethod
    def new(cls, source_sha256: str, settings: Mapping, size: int) -> Identity:
        """The identity of a set about to be written (a fresh ``set`` id)."""
        return cls(
            str(source_sha256), settings_digest(settings), __version__, int(size), secrets.token_hex(8)
        )

    def to_json(self) -> dict:
        return {
            "set": self.set,
            "source_sha256": self.source_sha256,
            "settings_sha256": self.settings_sha256,
            "version": self.version,
            "size": self.size,
        }

    @classmethod
    def from_json(cls, value, path) -> Identity:
        """Parse a sidecar's ``identity`` object; InputError naming ``path`` when malformed."""
        if not isinstance(value, dict):
            raise InputError(f"{path}: identity must be an object")
        for key in ("set", "source_sha256", "settings_sha256", "version"):
            if not isinstance(value.get(key), str):
                raise InputError(f"{path}: identity.{key} must be a string")
        size = value.get("size")
        if not isinstance(size, int) or isinstance(size, bool) or size < 1:
            raise InputError(f"{path}: identity.size must be an integer >= 1")
        return cls(value["source_sha256"], value["settings_sha256"], value["version"], size, value["set"])

    def attributes(self) -> dict:
        """The identity as EXR header attributes."""
        return {IDENTITY_ATTRIBUTES[k]: v for k, v in self.to_json().items()}


# ----------------------------------------------------------------------------- reading


def _number(value) -> bool:
    """A finite JSON number (not a bool, not a string that looks like one)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class ComponentEntry:
    """One component of a sidecar, checked: the map's file and the filter's parameters."""

    name: str
    file: str
    base_color: tuple[float, float, float]
    nu: float
    mu: float
    silhouette: dict | None = None
    bytes: int | None = None  # the map's size on disk when the set was written (None: older sidecars)


def _component(path, data: dict, name: str) -> ComponentEntry:
    """A sidecar's component ``name``, checked; InputError naming the file and the field."""

    def bad(why: str) -> InputError:
        return InputError(f"{path}: component {name!r}: {why}")

    components = data.get("components")
    if not isinstance(components, dict):
        raise InputError(f"{path}: not a clmatcap sidecar: no 'components' object")
    entry = components.get(name)
    if not isinstance(entry, dict):
        raise bad("missing (or not an object)")
    file = entry.get("file")
    if not isinstance(file, str) or not file.strip():
        raise bad("file must be the name of its EXR")
    if Path(file).name != file or file in (".", ".."):
        raise bad("file must be a file name beside the sidecar")
    base = entry.get("base_color")
    if not isinstance(base, list) or len(base) != 3 or not all(_number(c) for c in base):
        raise bad("base_color must be a list of 3 numbers")
    nu, mu = entry.get("nu"), entry.get("mu")
    if not (_number(nu) and nu >= 0):
        raise bad("nu must be a number >= 0")
    if not (_number(mu) and 0.0 <= mu <= 1.0):
        raise bad("mu must be a number in [0, 1]")
    size = entry.get("bytes")
    if size is not None and (not isinstance(size, int) or isinstance(size, bool) or size < 0):
        raise bad("bytes must be an integer >= 0")
    render = data.get("render")
    render = render.get(name) if isinstance(render, dict) else None
    silhouette = render.get("silhouette") if isinstance(render, dict) else None
    if silhouette:
        if not isinstance(silhouette, dict) or not all(
            _number(silhouette.get(k)) for k in ("theta0", "m1", "alpha1")
        ):
            raise InputError(f"{path}: render.{name}.silhouette must hold numbers theta0, m1 and alpha1")
        silhouette = dict(silhouette)
    else:
        silhouette = None
    color = tuple(float(c) for c in base)
    return ComponentEntry(name, file, color, float(nu), float(mu), silhouette, size)


def load_json(path: str | os.PathLike) -> dict:
    """A JSON object from a file: InputError ``PATH: not a clmatcap sidecar: <reason>`` otherwise.

    A missing or unreadable file is ``PATH: cannot read sidecar: <reason>``.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read sidecar: {(exc.strerror or str(exc)).lower()}") from exc
    if raw.startswith(b"\xef\xbb\xbf"):  # a UTF-8 BOM, as some editors write
        raw = raw[3:]
    try:
        data = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:  # a ValueError, but its text names no file (a PNG given by mistake)
        raise InputError(
            f"{path}: not a clmatcap sidecar: not UTF-8 text (an image? give NAME.json)"
        ) from exc
    except json.JSONDecodeError as exc:
        raise InputError(
            f"{path}: not a clmatcap sidecar: not JSON ({exc.msg} at line {exc.lineno})"
        ) from exc
    except RecursionError as exc:  # deeply nested arrays
        raise InputError(f"{path}: not a clmatcap sidecar: JSON nested too deeply") from exc
    if not isinstance(data, dict):
        raise InputError(f"{path}: not a clmatcap sidecar: not a JSON object")
    return data


def read_sidecar(path: str | os.PathLike) -> dict:
    """Load a sidecar's JSON object (schema checked, fields not: see :meth:`Sidecar.read`).

    Raises
    ------
    InputError
        (a ValueError) ``PATH: not a clmatcap sidecar: <reason>`` when the file
        is not UTF-8 JSON (an image given by mistake) or not of this schema;
        ``PATH: cannot read sidecar: <reason>`` when it is missing or
        unreadable.  Always one line naming the file.
    """
    data = load_json(path)
    if data.get("schema") != SCHEMA_ID:
        raise InputError(f"{path}: not a clmatcap sidecar: schema is not {SCHEMA_ID}")
    return data


@dataclass
class Sidecar:
    """A sidecar, read and checked.

    Attributes
    ----------
    data : dict
        The whole JSON object (fields this class does not model included).
    components : dict of str to ComponentEntry
        ``low`` and ``high``, checked.
    identity : Identity or None
        None for sidecars written before the field.
    path : pathlib.Path or None
        The file, for messages and to find the maps beside it.
    """

    data: dict
    components: dict[str, ComponentEntry]
    identity: Identity | None = None
    path: Path | None = None

    @classmethod
    def parse(cls, data: dict, path: str | os.PathLike | None = None) -> Sidecar:
        """Check a sidecar's JSON object; InputError naming ``path`` and the field when it is unusable."""
        where = path if path is not None else "sidecar"
        if not isinstance(data, dict) or data.get("schema") != SCHEMA_ID:
            raise InputError(f"{where}: not a clmatcap sidecar: schema is not {SCHEMA_ID}")
        components = {name: _component(where, data, name) for name in COMPONENTS}
        identity = Identity.from_json(data["identity"], where) if "identity" in data else None
        return cls(data, components, identity, Path(path) if path is not None else None)

    @classmethod
    def read(cls, path: str | os.PathLike) -> Sidecar:
        """Read and check a sidecar file (:func:`read_sidecar`, then :meth:`parse`)."""
        return cls.parse(read_sidecar(path), path)

    def map_path(self, name: str) -> Path:
        """Where component ``name``'s EXR is: beside the sidecar."""
        folder = self.path.parent if self.path is not None else Path(".")
        return folder / self.components[name].file

    @property
    def source_sha256(self) -> str | None:
        source = self.data.get("source")
        return source.get("sha256") if isinstance(source, dict) else None

    @property
    def version(self) -> str | None:
        tool = self.data.get("tool")
        return tool.get("version") if isinstance(tool, dict) else None

    @property
    def settings(self):
        return self.data.get("settings")

    @property
    def quality(self) -> dict:
        """The overall verdict (:func:`clmatcap.format.verdicts.quality_of`)."""
        return quality_of(self.data)

    @property
    def disk(self) -> tuple[float, float, float] | None:
        """The input's disk ``(cx, cy, r)``: :func:`disk_of`."""
        return disk_of(self.data)

    def summary(self) -> dict:
        """ν, µ and α0 of both components, as run reports list them."""
        return {
            name: {"nu": c.nu, "mu": c.mu, "base_color": list(c.base_color)}
            for name, c in self.components.items()
        }


def disk_of(data) -> tuple[float, float, float] | None:
    """A sidecar object's disk ``(cx, cy, r)`` when all three are finite numbers and r > 0, else None.

    For readers of untrusted sidecars that only use the disk when it is
    usable (the bake's default size, the report's overlay).
    """
    disk = data.get("disk") if isinstance(data, dict) else None
    if not isinstance(disk, dict):
        return None
    values = [disk.get(k) for k in ("cx", "cy", "r")]
    if not all(_number(v) for v in values) or values[2] <= 0:
        return None
    return tuple(float(v) for v in values)


def frame_of(data) -> tuple[float, float, float, int, int] | None:
    """``(cx, cy, r, width, height)``: the input's disk and image size, when all are usable, else None."""
    disk = disk_of(data)
    source = data.get("source") if isinstance(data, dict) else None
    if disk is None or not isinstance(source, dict):
        return None
    size = [source.get("width"), source.get("height")]
    if not all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 1 << 20 for v in size):
        return None
    return (*disk, size[0], size[1])


# ----------------------------------------------------------------------------- writing


def new_sidecar(
    *,
    source: dict,
    disk: dict,
    size: int,
    components: dict[str, dict],
    device: str,
    settings: dict,
    timings_s: Mapping[str, float],
    warnings=(),
    extra: Mapping | None = None,
) -> dict:
    """A sidecar's JSON object (schema ``clmatcap.decomposition/1``), with a fresh identity.

    ``components`` maps ``low``/``high`` to their entries (``file``, ``origin``,
    ``base_color``, ``nu``, ``mu``...); ``extra`` adds top-level fields
    (``working_space``, ``quality``, ``render``).
    """
    settings = json.loads(json.dumps(settings))
    data = {
        "schema": SCHEMA_ID,
        "source": source,
        "disk": disk,
        "paraboloid": {"size": int(size), "width": 2 * int(size), "height": int(size), "layout": LAYOUT},
        "components": components,
        "tool": {"name": "clmatcap", "version": __version__},
        "device": device,
        "settings": settings,
        "timings_s": {k: round(float(v), 6) for k, v in timings_s.items()},
        "warnings": list(warnings),
        "identity": Identity.new(source.get("sha256", ""), settings, size).to_json(),
    }
    data["paraboloid"]["convention"] = CONVENTION
    data.update(extra or {})
    return data


def renewed(data: dict, size: int) -> dict:
    """A copy of a sidecar for a new write: this tool version, map size ``size``, a fresh identity."""
    data = copy.deepcopy(data)
    data["schema"] = SCHEMA_ID
    data["paraboloid"] = {
        "size": size,
        "width": 2 * size,
        "height": size,
        "layout": LAYOUT,
        "convention": CONVENTION,
    }
    data["tool"] = {"name": "clmatcap", "version": __version__}
    source = data.get("source") if isinstance(data.get("source"), dict) else {}
    settings = data.get("settings") if isinstance(data.get("settings"), dict) else {}
    data["identity"] = Identity.new(source.get("sha256", ""), settings, size).to_json()
    return data


def exr_attributes(data: dict, name: str) -> dict:
    """The ``clmatcap:*`` header attributes of component ``name``'s map, from its sidecar object.

    The same set for every writer (``convert``, ``render --save-as``): the
    layout, the component and its filter, and the set's identity.
    """
    entry = data["components"][name]
    attributes = {
        "clmatcap:schema": SCHEMA_ID,
        "clmatcap:layout": LAYOUT,
        "clmatcap:component": name,
        "clmatcap:origin": str(entry.get("origin", "opening")),
        "clmatcap:base_color": [float(x) for x in entry["base_color"]],
        "clmatcap:nu": float(entry["nu"]),
        "clmatcap:mu": float(entry["mu"]),
        "clmatcap:epsilon": float(entry.get("epsilon", 0.0)),
        "clmatcap:signal": str(entry.get("signal", "value")),
        "clmatcap:working_space": str(data.get("working_space", "linear")),
    }
    attributes.update(Identity.from_json(data["identity"], "sidecar").attributes())
    return attributes


def write_set(
    outdir: str | os.PathLike,
    stem: str,
    data: dict,
    maps: Mapping[str, object],
    write_exr: Callable[..., None],
    *,
    before_sidecar: Callable[[dict], None] | None = None,
) -> dict:
    """Write a set: each map under its temporary name and renamed, then the sidecar, last.

    Parameters
    ----------
    outdir : path-like
    stem : str
        The sidecar is ``stem.json``; the maps are the files its components name.
    data : dict
        The sidecar object (:func:`new_sidecar` or :func:`renewed`): its identity goes into every header.
    maps : mapping
        ``low``/``high`` -> (S, 2S, 3) map.
    write_exr : callable
        ``write_exr(path, image, attributes=...)`` (:func:`clmatcap.io.images.write_exr`).
    before_sidecar : callable, optional, keyword-only
        Called with ``data`` once the maps are in place, before the sidecar is written (timings).

    Returns
    -------
    dict
        The sidecar written, with each component's ``bytes``.
    """
    outdir = Path(outdir)

    def one(name: str) -> None:
        write_exr(
            outdir / data["components"][name]["file"], maps[name], attributes=exr_attributes(data, name)
        )

    # The two EXRs compress side by side (OpenImageIO releases the GIL).
    with ThreadPoolExecutor(max_workers=2, thread_name_prefix="clmatcap-write") as pool:
        list(pool.map(one, COMPONENTS))
    for name in COMPONENTS:
        data["components"][name]["bytes"] = (outdir / data["components"][name]["file"]).stat().st_size
    if before_sidecar is not None:
        before_sidecar(data)
    write_json_atomic(outdir / f"{stem}.json", data)
    return data


__all__ = [
    "SCHEMA_ID",
    "REPORT_SCHEMA_ID",
    "LAYOUT",
    "CONVENTION",
    "COMPONENTS",
    "Identity",
    "IDENTITY_ATTRIBUTES",
    "ComponentEntry",
    "Sidecar",
    "schema",
    "report_schema",
    "read_sidecar",
    "disk_of",
    "frame_of",
    "load_json",
    "new_sidecar",
    "renewed",
    "exr_attributes",
    "write_set",
    "settings_digest",
    "write_text_atomic",
    "write_json_atomic",
    "VERDICTS",
    "worst_verdict",
    "normal_quality",
    "quality_of",
    "quality_line",
    "reason_text",
]
