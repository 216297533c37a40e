"""Whether an output set on disk is the one its sidecar describes, checked from the EXR headers alone.

A map is part of its sidecar's set when it exists, has the byte size the
sidecar recorded, its header opens, it is 2S x S for the sidecar's S, it names
its component, and it carries the sidecar's identity (same ``set`` id; see
:class:`clmatcap.format.sidecar.Identity`).  No pixel is read: the batch
runner's skip check costs a ``stat`` and a header per map.
"""

from __future__ import annotations

import os

from clmatcap.errors import InputError
from clmatcap.format.sidecar import COMPONENTS, IDENTITY_ATTRIBUTES, Sidecar


def read_header(path: str | os.PathLike) -> tuple[int, int, dict]:
    """``(width, height, attributes)`` of an image's header, without reading its pixels.

    Raises
    ------
    InputError
        ``PATH: cannot read map header: <reason>``.
    """
    import OpenImageIO as oiio

    oiio.geterror()
    inp = oiio.ImageInput.open(os.fspath(path))
    if inp is None:
        why = " ".join(oiio.geterror().split()) or "not an image"
        raise InputError(f"{path}: cannot read map header: {why[:200]}")
    try:
        spec = inp.spec()
        attributes = {p.name: p.value for p in spec.extra_attribs if p.name.startswith("clmatcap:")}
        return int(spec.width), int(spec.height), attributes
    finally:
        inp.close()
        oiio.geterror()


def _check_map(sidecar: Sidecar, name: str) -> None:
    """One map against its sidecar: present, its recorded byte size, header size and identity."""
    entry, identity = sidecar.components[name], sidecar.identity
    path = sidecar.map_path(name)
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise InputError(
            f"{path}: map {name!r} of {sidecar.path}: {(exc.strerror or str(exc)).lower()}"
        ) from exc
    if entry.bytes is not None and size != entry.bytes:
        raise InputError(
            f"{path}: {size} bytes, but {sidecar.path} says {entry.bytes}: truncated or replaced"
        )
    width, height, attributes = read_header(path)
    if (width, height) != (2 * identity.size, identity.size):
        raise InputError(
            f"{path}: map is {width}x{height}, but {sidecar.path} says {2 * identity.size}x{identity.size}"
        )
    if attributes.get("clmatcap:component") != name:
        raise InputError(f"{path}: holds component {attributes.get('clmatcap:component')!r}, not {name!r}")
    for key, attribute in IDENTITY_ATTRIBUTES.items():
        if attributes.get(attribute) != getattr(identity, key):
            raise InputError(
                f"{path}: not of the set {sidecar.path} describes ({key} differs): "
                "an interrupted or mixed write; convert again"
            )


def check_set(sidecar_path: str | os.PathLike) -> Sidecar:
    """Read a sidecar and verify that its maps are the ones written with it, from their headers alone.

    Checked per map: it exists, has the byte size the sidecar recorded, its
    header opens, is 2S x S for the sidecar's S, names its component, and
    carries the sidecar's identity (same ``set`` id).  A sidecar written
    before identities existed is checked for its fields only.

    Raises
    ------
    InputError
        One line naming the file and what is wrong.
    """
    sidecar = Sidecar.read(sidecar_path)
    if sidecar.identity is not None:
        size = (
            (sidecar.data.get("paraboloid") or {}).get("size")
            if isinstance(sidecar.data.get("paraboloid"), dict)
            else None
        )
        if size != sidecar.identity.size:
            raise InputError(f"{sidecar_path}: paraboloid.size differs from identity.size")
        for name in COMPONENTS:
            _check_map(sidecar, name)
    return sidecar


__all__ = ["check_set", "read_header"]
