"""Reading triangle meshes: Wavefront OBJ and PLY (ASCII and binary), with one-line errors.

:func:`load_mesh` is re-exported by :mod:`clmatcap.io.mesh`, which turns the
mesh into screen-space normals; this module is only the file formats.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from clmatcap.errors import InputError

log = logging.getLogger(__name__)


def load_mesh(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh from a Wavefront OBJ or a PLY file.

    OBJ: ``v`` lines (x y z, further numbers ignored) and ``f`` lines whose
    corners are ``v``, ``v/vt``, ``v//vn`` or ``v/vt/vn`` (1-based, negative
    indices relative to the vertices read so far, ``\\`` line continuation);
    every other statement is ignored.  PLY: ``ascii``, ``binary_little_endian``
    or ``binary_big_endian``; the ``vertex`` element's ``x``, ``y``, ``z``
    (any numeric type) and the ``face`` element's ``vertex_indices`` (or
    ``vertex_index``) list of any integer type; other properties and elements
    are skipped.  Polygons are fan-triangulated (v0, vk, vk+1).

    Parameters
    ----------
    path : str or path-like
        ``.obj`` or ``.ply`` (chosen by suffix; a file starting with ``ply``
        is read as PLY whatever its suffix).

    Returns
    -------
    vertices : numpy.ndarray
        (V, 3) float64.
    faces : numpy.ndarray
        (F, 3) int64 indices into ``vertices``, F ≥ 1.

    Raises
    ------
    InputError
        The file cannot be read or is malformed; the message starts with the
        path and names the line (OBJ, ASCII PLY, PLY header) or element.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read mesh: {exc.strerror or exc}") from None
    if data[:3] == b"ply" or path.suffix.lower() == ".ply":
        vertices, faces = _read_ply(path, data)
    elif path.suffix.lower() == ".obj":
        vertices, faces = _read_obj(path, data)
    else:
        raise InputError(f"{path}: unsupported mesh format {path.suffix!r} (use .obj or .ply)")
    if len(faces) == 0:
        raise InputError(f"{path}: no faces")
    if not np.all(np.isfinite(vertices)):
        raise InputError(f"{path}: vertex coordinates hold NaN or infinite values")
    log.debug("%s: %d vertices, %d triangles", path, len(vertices), len(faces))
    return vertices, faces


def _fan(polygons: list[list[int]]) -> np.ndarray:
    """Fan-triangulate polygons (lists of ≥ 3 indices) into an (F, 3) int64 array, in file order."""
    if not polygons:
        return np.zeros((0, 3), np.int64)
    lengths = np.fromiter((len(p) for p in polygons), dtype=np.int64, count=len(polygons))
    return _fan_groups(
        [
            (rows, np.asarray([polygons[r] for r in rows], dtype=np.int64))
            for rows in (np.flatnonzero(lengths == n) for n in np.unique(lengths))
        ]
    )


def _fan_groups(groups: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """[(polygon numbers, (P, n) polygons)] to triangles, ordered by polygon number (file order)."""
    if not groups:
        return np.zeros((0, 3), np.int64)
    keys = np.concatenate([np.repeat(rows, poly.shape[1] - 2) for rows, poly in groups])
    tris = np.concatenate([_fan_array(poly.astype(np.int64)) for _, poly in groups])
    return tris[np.argsort(keys, kind="stable")]


def _fan_array(poly: np.ndarray) -> np.ndarray:
    """(P, n) polygons of equal size to (P·(n-2), 3) triangles (v0, vk, vk+1), polygon-major."""
    n = poly.shape[1]
    k = np.arange(1, n - 1)
    tris = np.stack([np.broadcast_to(poly[:, :1], (len(poly), n - 2)), poly[:, k], poly[:, k + 1]], axis=-1)
    return tris.reshape(-1, 3)


def _read_obj(path: Path, data: bytes) -> tuple[np.ndarray, np.ndarray]:  # noqa: C901
    """Vertices and triangles of a Wavefront OBJ.

    Complexity: one branch per OBJ statement and per malformed case, each with its own
    one-line error; split up, the grammar of one line would be spread over several functions.
    """
    text = data.decode("latin-1")  # OBJ has no declared encoding; comments may hold anything
    vertices: list[tuple[float, float, float]] = []
    polygons: list[list[int]] = []
    poly_lines: list[int] = []
    lines = text.splitlines()
    number = 0
    pending = ""
    start = 0
    for number, raw in enumerate(lines, start=1):
        if not pending:
            start = number
        if raw.endswith("\\"):
            pending += raw[:-1] + " "
            continue
        line = (pending + raw).split("#", 1)[0]
        pending = ""
        tokens = line.split()
        if not tokens:
            continue
        key = tokens[0]
        if key == "v":
            if len(tokens) < 4:
                raise InputError(f"{path}: line {start}: vertex needs 3 coordinates: {line.strip()!r}")
            try:
                vertices.append((float(tokens[1]), float(tokens[2]), float(tokens[3])))
            except ValueError:
                raise InputError(f"{path}: line {start}: bad vertex coordinate: {line.strip()!r}") from None
        elif key == "f":
            if len(tokens) < 4:
                raise InputError(f"{path}: line {start}: a face needs at least 3 vertices: {line.strip()!r}")
            corners = []
            nv = len(vertices)
            for tok in tokens[1:]:
                first = tok.split("/", 1)[0]
                try:
                    idx = int(first)
                except ValueError:
                    raise InputError(f"{path}: line {start}: bad face vertex {tok!r}") from None
                if idx == 0:
                    raise InputError(f"{path}: line {start}: vertex index 0 (OBJ indices start at 1)")
                # Negative indices count back from the last vertex read so far (OBJ spec).
                resolved = idx - 1 if idx > 0 else nv + idx
                if resolved < 0:
                    raise InputError(
                        f"{path}: line {start}: relative vertex index {idx} before the first vertex"
                    )
                corners.append(resolved)
            polygons.append(corners)
            poly_lines.append(start)
    if pending:
        raise InputError(f"{path}: line {start}: file ends inside a continued line")
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    for corners, at in zip(polygons, poly_lines):
        if max(corners) >= len(v):
            bad = max(corners) + 1
            raise InputError(
                f"{path}: line {at}: vertex index {bad} out of range (the file has {len(v)} vertices)"
            )
    return v, _fan(polygons)


_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


def _ply_type(path: Path, number: int, name: str) -> str:
    try:
        return _PLY_TYPES[name]
    except KeyError:
        raise InputError(f"{path}: line {number}: unknown PLY type {name!r}") from None


def _read_ply(path: Path, data: bytes) -> tuple[np.ndarray, np.ndarray]:  # noqa: C901
    """Vertices and triangles of a PLY (ASCII or binary).

    Complexity: the header grammar (format, element, property, list) checked line by line,
    each malformed case with its own one-line error naming the file; kept in one place.
    """
    # Header: ASCII lines up to "end_header".
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise InputError(f"{path}: line 1: not a PLY file (no 'ply' magic or no 'end_header')")
    nl = data.find(b"\n", end)
    body_start = len(data) if nl < 0 else nl + 1
    header = data[:end].decode("latin-1").splitlines()
    fmt = None
    elements: list[
        dict
    ] = []  # {"name", "count", "props": [(name, type) or (name, (count_type, item_type))], "line"}
    for number, line in enumerate(header, start=1):
        tokens = line.split()
        if number == 1:
            if tokens != ["ply"]:
                raise InputError(f"{path}: line 1: not a PLY file")
            continue
        if not tokens or tokens[0] in ("comment", "obj_info"):
            continue
        if tokens[0] == "format":
            if (
                len(tokens) != 3
                or tokens[1] not in ("ascii", "binary_little_endian", "binary_big_endian")
                or tokens[2] != "1.0"
            ):
                raise InputError(f"{path}: line {number}: unsupported PLY format {line.strip()!r}")
            fmt = tokens[1]
        elif tokens[0] == "element":
            if len(tokens) != 3 or not tokens[2].isdigit():
                raise InputError(f"{path}: line {number}: bad element line {line.strip()!r}")
            elements.append({"name": tokens[1], "count": int(tokens[2]), "props": [], "line": number})
        elif tokens[0] == "property":
            if not elements:
                raise InputError(f"{path}: line {number}: property before any element")
            if len(tokens) == 5 and tokens[1] == "list":
                ct, it = _ply_type(path, number, tokens[2]), _ply_type(path, number, tokens[3])
                if ct[0] not in "iu":
                    raise InputError(
                        f"{path}: line {number}: list count type must be an integer, got {tokens[2]!r}"
                    )
                elements[-1]["props"].append((tokens[4], (ct, it)))
            elif len(tokens) == 3:
                elements[-1]["props"].append((tokens[2], _ply_type(path, number, tokens[1])))
            else:
                raise InputError(f"{path}: line {number}: bad property line {line.strip()!r}")
        else:
            raise InputError(f"{path}: line {number}: unexpected header line {line.strip()!r}")
    if fmt is None:
        raise InputError(f"{path}: line 2: PLY header has no format line")
    names = [e["name"] for e in elements]
    if "vertex" not in names:
        raise InputError(f"{path}: PLY file has no vertex element")
    vert_el = elements[names.index("vertex")]
    vprops = [p[0] for p in vert_el["props"]]
    for c in "xyz":
        if c not in vprops:
            raise InputError(f"{path}: line {vert_el['line']}: vertex element has no property {c!r}")
    if "face" in names:
        face_el = elements[names.index("face")]
        lists = [p for p in face_el["props"] if isinstance(p[1], tuple)]
        chosen = [p for p in lists if p[0] in ("vertex_indices", "vertex_index")] or lists
        if not chosen:
            raise InputError(f"{path}: line {face_el['line']}: face element has no vertex index list")
        face_list = chosen[0][0]
        if chosen[0][1][1][0] not in "iu":
            raise InputError(f"{path}: line {face_el['line']}: face indices must be integers")
    else:
        face_list = None

    header_lines = len(header) + 1
    if fmt == "ascii":
        values = _ply_ascii(path, data[body_start:], elements, header_lines)
    else:
        values = _ply_binary(path, data[body_start:], elements, "<" if fmt == "binary_little_endian" else ">")
    v = values["vertex"]
    vertices = np.stack([np.asarray(v[c], dtype=np.float64) for c in "xyz"], axis=-1)
    if face_list is None:
        return vertices, np.zeros((0, 3), np.int64)
    polygons = values["face"][face_list]  # list of (P, n) arrays of equal-size polygons, with face numbers
    for numbers, poly in polygons:
        if poly.shape[1] < 3:
            raise InputError(
                f"{path}: face {int(numbers[0])}: a face needs at least 3 vertices, got {poly.shape[1]}"
            )
        bad = (poly < 0) | (poly >= len(vertices))
        if bad.any():
            r = int(np.argmax(bad.any(axis=1)))
            raise InputError(
                f"{path}: face {int(numbers[r])}: vertex index {int(poly[r][bad[r]][0])} out of range "
                f"(the file has {len(vertices)} vertices)"
            )
    return vertices, _fan_groups(polygons)


def _group_lists(
    counts: np.ndarray, items: list[np.ndarray] | np.ndarray
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Group list rows by their length: [(face numbers, (P, n) array)]."""
    out = []
    for n in np.unique(counts):
        rows = np.flatnonzero(counts == n)
        if isinstance(items, np.ndarray):
            out.append((rows, items[rows]))
        else:
            out.append((rows, np.asarray([items[r] for r in rows]).reshape(len(rows), int(n))))
    return out


def _ply_ascii(path: Path, body: bytes, elements: list[dict], line0: int) -> dict:
    lines = body.decode("latin-1").splitlines()
    pos = 0
    values: dict = {}
    for el in elements:
        scalars = {p[0]: [] for p in el["props"] if not isinstance(p[1], tuple)}
        lists: dict[str, tuple[list, list]] = {p[0]: ([], []) for p in el["props"] if isinstance(p[1], tuple)}
        row = 0
        while row < el["count"]:
            if pos >= len(lines):
                raise InputError(
                    f"{path}: line {line0 + pos + 1}: file ends after {row} of {el['count']} "
                    f"{el['name']} rows"
                )
            number = line0 + pos + 1
            tokens = lines[pos].split()
            pos += 1
            if not tokens:
                continue
            k = 0
            try:
                for name, kind in el["props"]:
                    if isinstance(kind, tuple):
                        n = int(tokens[k])
                        if n < 0:
                            raise ValueError
                        ints = kind[1][0] in "iu"
                        vals = [int(t) if ints else float(t) for t in tokens[k + 1 : k + 1 + n]]
                        if len(vals) != n:
                            raise IndexError
                        lists[name][0].append(n)
                        lists[name][1].append(vals)
                        k += 1 + n
                    else:
                        scalars[name].append(float(tokens[k]))
                        k += 1
            except IndexError:
                raise InputError(f"{path}: line {number}: too few values for a {el['name']} row") from None
            except ValueError:
                raise InputError(
                    f"{path}: line {number}: bad value in a {el['name']} row: {lines[pos - 1].strip()!r}"
                ) from None
            if k != len(tokens):
                raise InputError(
                    f"{path}: line {number}: {len(tokens) - k} extra values in a {el['name']} row"
                )
            row += 1
        out = {name: np.asarray(v, dtype=np.float64) for name, v in scalars.items()}
        for name, (counts, items) in lists.items():
            out[name] = _group_lists(np.asarray(counts, dtype=np.int64), items)
        values[el["name"]] = out
    return values


def _ply_binary(path: Path, body: bytes, elements: list[dict], order: str) -> dict:  # noqa: C901
    """The values of a binary PLY body, element by element.

    Complexity: fixed-size rows are read in one vectorised step and list rows item by
    item, each with its own truncation check; the two paths share the bounds bookkeeping.
    """
    pos = 0
    values: dict = {}
    for el in elements:
        count, props, name = el["count"], el["props"], el["name"]
        has_list = any(isinstance(k, tuple) for _, k in props)
        dtype = None
        if not has_list:
            dtype = np.dtype([(n, order + k) for n, k in props])
        elif count > 0:
            # Fast path: every row's lists have the lengths of the first row's (all triangles, say).
            fields, p = [], pos
            try:
                for n, k in props:
                    if isinstance(k, tuple):
                        cnt = np.frombuffer(body, dtype=order + k[0], count=1, offset=p)[0]
                        if cnt < 0:
                            raise ValueError
                        fields.append((n + "\0count", order + k[0]))
                        fields.append((n, order + k[1], (int(cnt),)))
                        p += np.dtype(k[0]).itemsize + int(cnt) * np.dtype(k[1]).itemsize
                    else:
                        fields.append((n, order + k))
                        p += np.dtype(k).itemsize
                dtype = np.dtype(fields)
            except ValueError:
                dtype = None
        if dtype is not None:
            need = dtype.itemsize * count
            if pos + need <= len(body):
                rec = np.frombuffer(body, dtype=dtype, count=count, offset=pos)
                uniform = all(
                    np.all(rec[n + "\0count"] == rec.dtype[n].shape[0])
                    for n, k in props
                    if isinstance(k, tuple)
                )
                if uniform:
                    out = {}
                    for n, k in props:
                        if isinstance(k, tuple):
                            out[n] = [(np.arange(count), np.asarray(rec[n]).reshape(count, -1))]
                        else:
                            out[n] = np.asarray(rec[n])
                    values[name] = out
                    pos += need
                    continue
            elif not has_list:
                raise InputError(
                    f"{path}: file truncated in the {name} element ({len(body) - pos} of {need} bytes)"
                )
        # General path: rows of varying list lengths, read one by one.
        scalars: dict = {n: [] for n, k in props if not isinstance(k, tuple)}
        lists: dict = {n: ([], []) for n, k in props if isinstance(k, tuple)}
        for row in range(count):
            for n, k in props:
                try:
                    if isinstance(k, tuple):
                        cnt = int(np.frombuffer(body, dtype=order + k[0], count=1, offset=pos)[0])
                        pos += np.dtype(k[0]).itemsize
                        if cnt < 0:
                            raise InputError(f"{path}: {name} {row}: negative list length {cnt}")
                        items = np.frombuffer(body, dtype=order + k[1], count=cnt, offset=pos)
                        pos += cnt * np.dtype(k[1]).itemsize
                        lists[n][0].append(cnt)
                        lists[n][1].append(items)
                    else:
                        scalars[n].append(np.frombuffer(body, dtype=order + k, count=1, offset=pos)[0])
                        pos += np.dtype(k).itemsize
                except ValueError:
                    raise InputError(f"{path}: file truncated in {name} {row} of {count}") from None
        out = {n: np.asarray(v) for n, v in scalars.items()}
        for n, (counts, items) in lists.items():
            out[n] = _group_lists(np.asarray(counts, dtype=np.int64), items)
        values[name] = out
    return values


__all__ = ["load_mesh"]
