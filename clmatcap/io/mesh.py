"""Triangle meshes: built-in demo meshes and rasterisation to screen-space normals.

Reading OBJ/PLY files is :mod:`clmatcap.io.meshfile` (:func:`load_mesh`, re-exported here).

The renderer (paper §5) shades a surface from its screen-space normals only;
this module turns a mesh into those normals, in the MatCap's view space
(:mod:`clmatcap.conventions`): +x right, +y up, +z toward the viewer,
orthographic projection, pixel (i, j) centred at (i + .5, j + .5) with row 0
at the top.

Rasterisation is vectorised numpy: every triangle's pixel bounding box is
expanded into (triangle, pixel) candidates, a chunk of triangles at a time so
that memory stays bounded, the candidates outside the triangle are dropped,
and a z-buffer keeps the nearest sample per pixel.  One sample per pixel (no
anti-aliasing).  Shading is smooth: area-weighted vertex normals (the sum of
the un-normalised face cross products), interpolated barycentrically and
renormalised.  A sample on a triangle that faces away from the viewer (an open
mesh seen from inside, or inconsistent winding) has its normal flipped; the
few samples whose interpolated normal still points slightly away (smooth
normals at the silhouette) are projected onto n_z = 0, so that every output
normal has n_z ≥ 0, as a MatCap's do.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from clmatcap.conventions import rotation_matrix
from clmatcap.io.meshfile import load_mesh

log = logging.getLogger(__name__)

#: Upper bound on the (triangle, pixel) candidates expanded at once by :func:`rasterize_normals`.
CHUNK_CANDIDATES = 1 << 21

DEMO_KINDS = ("knot", "blob")


# ----------------------------------------------------------------------------- demo meshes


def uv_sphere(*, rings: int = 32, segments: int = 64, radius: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A latitude-longitude sphere about the origin, poles on ±y, faces wound counter-clockwise outside.

    Parameters
    ----------
    rings : int
        Number of latitude bands (≥ 2).
    segments : int
        Number of longitude segments (≥ 3); a multiple of 4 puts vertices at
        x = ±radius and z = ±radius.
    radius : float

    Returns
    -------
    vertices : numpy.ndarray
        ((rings - 1)·segments + 2, 3) float64.
    faces : numpy.ndarray
        (2·(rings - 1)·segments, 3) int64.
    """
    if rings < 2 or segments < 3:
        raise ValueError(f"uv_sphere needs rings >= 2 and segments >= 3, got {rings}, {segments}")
    theta = np.arange(1, rings) * (np.pi / rings)  # polar angle from +y
    phi = np.arange(segments) * (2.0 * np.pi / segments)
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring = np.stack(np.broadcast_arrays(st * np.sin(phi), ct, st * np.cos(phi)), axis=-1).reshape(-1, 3)
    vertices = radius * np.concatenate([[[0.0, 1.0, 0.0]], ring, [[0.0, -1.0, 0.0]]])
    top, bottom = 0, len(vertices) - 1
    s = np.arange(segments)
    s1 = (s + 1) % segments
    faces = [np.stack([np.full(segments, top), 1 + s, 1 + s1], axis=-1)]
    for r in range(rings - 2):
        a, b = 1 + r * segments + s, 1 + r * segments + s1
        c, d = a + segments, b + segments
        faces += [np.stack([a, c, d], axis=-1), np.stack([a, d, b], axis=-1)]
    last = 1 + (rings - 2) * segments
    faces.append(np.stack([last + s, np.full(segments, bottom), last + s1], axis=-1))
    return vertices, np.concatenate(faces).astype(np.int64)


def _tube_grid(points: np.ndarray, frames_n: np.ndarray, frames_b: np.ndarray, radius: float, radial: int):
    """A closed tube around a closed polyline: (tubular·radial, 3) vertices, quads split into triangles."""
    tubular = len(points)
    a = np.arange(radial) * (2.0 * np.pi / radial)
    ring = np.cos(a)[None, :, None] * frames_n[:, None, :] + np.sin(a)[None, :, None] * frames_b[:, None, :]
    vertices = (points[:, None, :] + radius * ring).reshape(-1, 3)
    i = np.arange(tubular)[:, None]
    j = np.arange(radial)[None, :]
    i1, j1 = (i + 1) % tubular, (j + 1) % radial
    v00, v10, v01, v11 = i * radial + j, i1 * radial + j, i * radial + j1, i1 * radial + j1
    faces = np.concatenate(
        [np.stack([v00, v10, v11], -1).reshape(-1, 3), np.stack([v00, v11, v01], -1).reshape(-1, 3)]
    )
    return vertices, faces.astype(np.int64)


def demo_mesh(kind: str = "knot", *, detail: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """A built-in procedural mesh (no mesh files ship with clmatcap); deterministic.

    Parameters
    ----------
    kind : {"knot", "blob"}
        ``"knot"``: a (2, 3) torus knot (trefoil) tube, 192·detail × 12·detail
        quads (4608·detail² triangles).  ``"blob"``: a sphere with smooth bumps,
        48·detail rings × 96·detail segments (about 9200·detail² triangles).
        Both are closed, wound counter-clockwise seen from outside, and fit in
        a unit-radius ball about the origin.
    detail : int
        Tessellation multiplier (≥ 1).

    Returns
    -------
    vertices : numpy.ndarray
        (V, 3) float64.
    faces : numpy.ndarray
        (F, 3) int64.
    """
    if kind not in DEMO_KINDS:
        raise ValueError(f"demo mesh kind must be one of {DEMO_KINDS}, got {kind!r}")
    if int(detail) != detail or detail < 1:
        raise ValueError(f"detail must be a positive integer, got {detail!r}")
    detail = int(detail)
    if kind == "blob":
        v, f = uv_sphere(rings=48 * detail, segments=96 * detail)
        x, y, z = v[:, 0], v[:, 1], v[:, 2]
        bumps = 0.08 * np.sin(5 * x + 1) * np.sin(4 * y + 2) * np.sin(3 * z + 0.5) + 0.05 * np.cos(7 * y) * x
        v = v * (1.0 + bumps)[:, None]
        return v / np.linalg.norm(v, axis=1).max(), f
    # Torus knot p = 2, q = 3: the curve winds p times around the torus axis (y here, so that
    # the knot faces the viewer) and q times through its hole.
    p, q, tube = 2, 3, 0.4
    tubular, radial = 192 * detail, 12 * detail

    def curve(u: np.ndarray) -> np.ndarray:
        r = 2.0 + np.cos(q / p * u)
        return np.stack([r * np.cos(u), r * np.sin(u), np.sin(q / p * u)], axis=-1) * 0.5

    u = np.arange(tubular) * (2.0 * np.pi * p / tubular)
    points = curve(u)
    # Frenet-like frame from analytic-enough central differences: periodic, so the tube closes.
    h = 1e-4
    t = curve(u + h) - curve(u - h)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    acc = curve(u + h) - 2 * points + curve(u - h)
    n = acc - np.sum(acc * t, axis=1, keepdims=True) * t
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    b = np.cross(t, n)
    v, f = _tube_grid(points, n, b, tube * 0.5, radial)
    # Orient outward: the ring parameter runs n → b; with b = t × n the quads (i, i+1, ...) face out
    # when the sweep and the ring turn together; check one face and flip all if needed.
    centre = points[0]
    tri = v[f[0]]
    if np.dot(np.cross(tri[1] - tri[0], tri[2] - tri[0]), tri.mean(axis=0) - centre) < 0:
        f = f[:, ::-1].copy()
    return v / np.linalg.norm(v, axis=1).max(), f


# ----------------------------------------------------------------------------- rasterisation


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals: the normalised sum of the incident faces' cross products.

    Parameters
    ----------
    vertices : numpy.ndarray
        (V, 3).
    faces : numpy.ndarray
        (F, 3) indices, counter-clockwise seen from the side the normals point to.

    Returns
    -------
    numpy.ndarray
        (V, 3) float64 unit normals; zero for vertices that no face with area uses.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # |cross| = 2 · area: area weighting
    acc = np.zeros_like(v)
    for c in range(3):
        for k in range(3):
            acc[:, k] += np.bincount(f[:, c], weights=cross[:, k], minlength=len(v))
    length = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.divide(acc, length, out=np.zeros_like(acc), where=length > 0)


def corner_normals(vertices: np.ndarray, faces: np.ndarray, *, crease_angle: float) -> np.ndarray:
    """Per-corner normals with hard edges: area-weighted over the incident faces within ``crease_angle``.

    Each corner (face f, vertex v) averages, with area weights, the faces around v
    whose normal is within ``crease_angle`` degrees of f's own, so that edges
    sharper than that stay sharp (a cube stored with 8 shared vertices keeps flat
    faces) while gentler ones are smoothed.

    Parameters
    ----------
    vertices : numpy.ndarray
        (V, 3).
    faces : numpy.ndarray
        (F, 3) indices.
    crease_angle : float
        Degrees, in [0, 180].

    Returns
    -------
    numpy.ndarray
        (F, 3, 3) float64 unit normals (zero for corners of degenerate faces).
    """
    if not 0.0 <= crease_angle <= 180.0:
        raise ValueError(f"crease_angle must lie in [0, 180] degrees, got {crease_angle!r}")
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    length = np.linalg.norm(cross, axis=1, keepdims=True)
    unit = np.divide(cross, length, out=np.zeros_like(cross), where=length > 0)
    corner_vertex = f.reshape(-1)
    corner_face = np.repeat(np.arange(len(f)), 3)
    order = np.argsort(corner_vertex, kind="stable")
    group_size = np.bincount(corner_vertex, minlength=len(v))
    group_start = np.cumsum(group_size) - group_size
    # All (corner, corner') pairs sharing a vertex: sum of valence² pairs.
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    size_c = group_size[corner_vertex]
    a = np.repeat(np.arange(len(corner_vertex)), size_c)
    offset = np.arange(len(a)) - np.repeat(np.cumsum(size_c) - size_c, size_c)
    b = order[group_start[corner_vertex[a]] + offset]
    fa, fb = corner_face[a], corner_face[b]
    keep = np.einsum("ij,ij->i", unit[fa], unit[fb]) >= math.cos(math.radians(crease_angle)) - 1e-12
    acc = np.zeros((len(corner_vertex), 3))
    for k in range(3):
        acc[:, k] = np.bincount(a[keep], weights=cross[fb[keep], k], minlength=len(corner_vertex))
    n = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.divide(acc, n, out=np.zeros_like(acc), where=n > 0).reshape(-1, 3, 3)


def rasterize_normals(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    size: int,
    rotation: np.ndarray | None = None,
    margin: float = 0.05,
    crease_angle: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Rasterise a mesh orthographically into view-space normals, z-buffered and smooth-shaded.

    The mesh is rotated (``v' = rotation @ v``), then its projected bounding
    box is centred in the size × size frame and scaled uniformly so that its
    larger side spans ``size · (1 - 2 · margin)`` pixels.  The viewer looks
    down -z: the sample with the largest z wins each pixel.  Pixel (i, j) is
    sampled at its centre x = i + .5, y = j + .5 (row 0 at the top, +y up),
    so a unit sphere rasterised with ``margin=0`` covers the inscribed disk of
    :meth:`clmatcap.conventions.Disk.inscribed` with the normals of
    :func:`clmatcap.conventions.disk_normals`.

    Parameters
    ----------
    vertices : numpy.ndarray
        (V, 3) positions.
    faces : numpy.ndarray
        (F, 3) vertex indices; degenerate and edge-on triangles are skipped.
    size : int
        Output side in pixels.
    rotation : numpy.ndarray, optional
        3 × 3 matrix applied to the mesh before projection (identity if None).
    margin : float
        Empty border on each side, as a fraction of ``size``, in [0, 0.5).
    crease_angle : float, optional
        Degrees: keep edges sharper than this hard (:func:`corner_normals`).
        None (the default) smooths every shared vertex.

    Returns
    -------
    normals : numpy.ndarray
        (size, size, 3) float32 unit normals with n_z ≥ 0; zero outside the mask.
    mask : numpy.ndarray
        (size, size) bool, True where the mesh covers the pixel centre.

    Raises
    ------
    ValueError
        Bad shapes, indices out of range, non-finite values, a bad size,
        rotation or margin, or a mesh with no extent in the view plane.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"vertices must be (V, 3) and faces (F, 3), got {v.shape} and {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces must hold integers, got {f.dtype}")
    f = f.astype(np.int64)
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"face indices must lie in [0, {len(v)}), got [{f.min()}, {f.max()}]")
    if not np.all(np.isfinite(v)):
        raise ValueError("vertices hold NaN or infinite values")
    if int(size) != size or size < 1:
        raise ValueError(f"size must be a positive integer, got {size!r}")
    size = int(size)
    if not 0.0 <= margin < 0.5:
        raise ValueError(f"margin must lie in [0, 0.5), got {margin!r}")
    if rotation is not None:
        rot = np.asarray(rotation, dtype=np.float64)
        if rot.shape != (3, 3) or not np.all(np.isfinite(rot)):
            raise ValueError(f"rotation must be a finite 3x3 matrix, got shape {rot.shape}")
        v = v @ rot.T

    normals = np.zeros((size, size, 3), np.float32)
    mask = np.zeros((size, size), bool)
    if len(f) == 0:
        return normals, mask
    used = v[np.unique(f)]
    lo, hi = used.min(axis=0), used.max(axis=0)
    extent = float(max(hi[0] - lo[0], hi[1] - lo[1]))
    if not extent > 0.0:
        raise ValueError("the mesh has no extent in the view plane")
    scale = size * (1.0 - 2.0 * margin) / extent
    centre = (lo + hi) / 2.0
    # Screen coordinates: x to the right, y down (rows), depth toward the viewer.
    sx = size / 2.0 + (v[:, 0] - centre[0]) * scale
    sy = size / 2.0 - (v[:, 1] - centre[1]) * scale
    sz = (v[:, 2] - centre[2]) * scale

    # Per-corner shading normals (F, 3, 3): shared by all faces of a vertex unless creased.
    cn = vertex_normals(v, f)[f] if crease_angle is None else corner_normals(v, f, crease_angle=crease_angle)
    x0, x1, x2 = sx[f[:, 0]], sx[f[:, 1]], sx[f[:, 2]]
    y0, y1, y2 = sy[f[:, 0]], sy[f[:, 1]], sy[f[:, 2]]
    # Twice the signed screen area, in y-down coordinates: < 0 means counter-clockwise seen by the
    # viewer, i.e. a face whose winding normal points toward +z.
    area2 = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
    # Pixel index ranges whose centres (i + .5) can fall in the triangle's bounding box.
    imin = np.maximum(np.ceil(np.minimum(np.minimum(x0, x1), x2) - 0.5), 0).astype(np.int64)
    imax = np.minimum(np.floor(np.maximum(np.maximum(x0, x1), x2) - 0.5), size - 1).astype(np.int64)
    jmin = np.maximum(np.ceil(np.minimum(np.minimum(y0, y1), y2) - 0.5), 0).astype(np.int64)
    jmax = np.minimum(np.floor(np.maximum(np.maximum(y0, y1), y2) - 0.5), size - 1).astype(np.int64)
    bw, bh = imax - imin + 1, jmax - jmin + 1
    live = (np.abs(area2) > 1e-12 * scale * scale) & (bw > 0) & (bh > 0)
    tri = np.flatnonzero(live)
    inv = np.zeros_like(area2)
    inv[tri] = 1.0 / area2[tri]
    # Barycentric weights are affine in the sample point: w_k = a_k x + b_k y + c_k.
    a0, b0 = (y1 - y2) * inv, (x2 - x1) * inv
    c0 = (x1 * y2 - x2 * y1) * inv
    a1, b1 = (y2 - y0) * inv, (x0 - x2) * inv
    c1 = (x2 * y0 - x0 * y2) * inv

    zbuf = np.full(size * size, -np.inf)
    win_tri = np.full(size * size, -1, np.int64)
    win_w = np.zeros((size * size, 2))
    # Work units: a triangle's bounding box, split into bands of rows when it alone would exceed the
    # candidate budget (large triangles at large sizes), so that memory stays bounded.
    band = np.maximum(CHUNK_CANDIDATES // bw[tri], 1)
    nbands = -(-bh[tri] // band)
    unit_tri = np.repeat(tri, nbands)
    first_band = np.repeat(np.cumsum(nbands) - nbands, nbands)
    k = np.arange(len(unit_tri)) - first_band
    unit_j0 = jmin[unit_tri] + k * np.repeat(band, nbands)
    unit_rows = np.minimum(np.repeat(band, nbands), jmax[unit_tri] + 1 - unit_j0)
    counts = bw[unit_tri] * unit_rows
    bounds = np.cumsum(counts)
    start = 0
    while start < len(unit_tri):
        # Largest run of units whose candidates fit the budget (at least one unit).
        base = bounds[start - 1] if start else 0
        stop = max(int(np.searchsorted(bounds, base + CHUNK_CANDIDATES, side="right")), start + 1)
        cnt = counts[start:stop]
        t = np.repeat(unit_tri[start:stop], cnt)
        local = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        w_t = bw[t]
        ii = imin[t] + local % w_t
        jj = np.repeat(unit_j0[start:stop], cnt) + local // w_t
        px, py = ii + 0.5, jj + 0.5
        w0 = a0[t] * px + b0[t] * py + c0[t]
        w1 = a1[t] * px + b1[t] * py + c1[t]
        w2 = 1.0 - w0 - w1
        inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)  # edges inclusive: no cracks between neighbours
        t, w0, w1, w2 = t[inside], w0[inside], w1[inside], w2[inside]
        pix = (jj * size + ii)[inside]
        z = w0 * sz[f[t, 0]] + w1 * sz[f[t, 1]] + w2 * sz[f[t, 2]]  # affine in screen space (orthographic)
        # Nearest sample of this chunk per pixel, then against the z-buffer.
        order = np.lexsort((-z, pix))
        ps = pix[order]
        first = order[np.r_[True, ps[1:] != ps[:-1]]] if len(ps) else order
        nearer = z[first] > zbuf[pix[first]]
        sel = first[nearer]
        p = pix[sel]
        zbuf[p] = z[sel]
        win_tri[p] = t[sel]
        win_w[p, 0] = w0[sel]
        win_w[p, 1] = w1[sel]
        start = stop

    covered = np.flatnonzero(win_tri >= 0)
    t = win_tri[covered]
    w0, w1 = win_w[covered, 0], win_w[covered, 1]
    w2 = 1.0 - w0 - w1
    n = w0[:, None] * cn[t, 0] + w1[:, None] * cn[t, 1] + w2[:, None] * cn[t, 2]
    # Back-facing samples (seen from behind the winding): flip toward the viewer.
    n[area2[t] > 0] *= -1.0
    # Smooth normals can still lean slightly away at the silhouette: project them onto n_z = 0.
    n[:, 2] = np.maximum(n[:, 2], 0.0)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    ok = length[:, 0] > 1e-12
    n = np.where(ok[:, None], n / np.where(ok, length[:, 0], 1.0)[:, None], 0.0)
    # A sample whose normals cancel (opposite windings meeting) gets the face's normal.
    if not ok.all():
        g = np.cross(v[f[t, 1]] - v[f[t, 0]], v[f[t, 2]] - v[f[t, 0]])[~ok]
        g *= np.where(g[:, 2:3] < 0, -1.0, 1.0)
        n[~ok] = g / np.linalg.norm(g, axis=1, keepdims=True)
    normals.reshape(-1, 3)[covered] = n.astype(np.float32)
    mask.reshape(-1)[covered] = True
    return normals, mask


def axis_rotation(axis: str | np.ndarray, degrees: float) -> np.ndarray:
    """Right-handed rotation matrix about a view-space axis (``"x"``, ``"y"``, ``"z"`` or a 3-vector).

    Parameters
    ----------
    axis : str or array_like
    degrees : float

    Returns
    -------
    numpy.ndarray
        (3, 3) float64 with ``R @ v`` the rotated vector
        (:func:`clmatcap.conventions.rotation_matrix`, here for lowercase names only).
    """
    if isinstance(axis, str):
        if axis not in ("x", "y", "z"):
            raise ValueError(f"axis must be 'x', 'y', 'z' or a 3-vector, got {axis!r}")
    else:
        a = np.asarray(axis, dtype=np.float64)
        if a.shape != (3,) or not np.all(np.isfinite(a)) or not np.linalg.norm(a) > 0:
            raise ValueError(f"axis must be a non-zero finite 3-vector, got {axis!r}")
    return rotation_matrix(axis, degrees)


__all__ = [
    "load_mesh",
    "rasterize_normals",
    "demo_mesh",
    "uv_sphere",
    "vertex_normals",
    "corner_normals",
    "axis_rotation",
]
