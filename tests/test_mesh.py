"""Mesh reading (OBJ, PLY), demo meshes, and rasterisation to screen-space normals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clmatcap.conventions import Disk, disk_normals, disk_uv
from clmatcap.errors import InputError
from clmatcap.io.mesh import axis_rotation, demo_mesh, load_mesh, rasterize_normals, uv_sphere, vertex_normals


def box(lo=(-1, -1, -1), hi=(1, 1, 1)):
    """An axis-aligned box with 24 vertices (each face its own: hard edges), as quads wound outward."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    corners = lo + corners * (hi - lo)
    # Quads (corner index = 4x + 2y + z), counter-clockwise seen from outside.
    quads = [[1, 5, 7, 3], [0, 2, 6, 4], [4, 6, 7, 5], [0, 1, 3, 2], [2, 3, 7, 6], [0, 4, 5, 1]]
    verts, faces = [], []
    for q in quads:
        base = len(verts)
        verts += [corners[k] for k in q]
        faces += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
    return np.array(verts), np.array(faces, np.int64)


def quad(z_of_xy, half):
    """A square [-half, half]² with z = z_of_xy(x, y) at its corners, facing +z."""
    xy = np.array([[-half, -half], [half, -half], [half, half], [-half, half]], float)
    v = np.column_stack([xy, [z_of_xy(x, y) for x, y in xy]])
    return v, np.array([[0, 1, 2], [0, 2, 3]], np.int64)


# ----------------------------------------------------------------------------- rasterisation


def test_sphere_matches_analytic_disk_normals():
    size = 96
    v, f = uv_sphere(rings=48, segments=96)
    normals, mask = rasterize_normals(v, f, size=size, margin=0.0)
    assert normals.dtype == np.float32 and normals.shape == (size, size, 3) and mask.shape == (size, size)
    disk = Disk.inscribed(size, size)
    expected, disk_mask = disk_normals(disk)
    u, w = disk_uv(disk)
    inner = (u * u + w * w) < 0.9**2
    # The polygonal silhouette lies inside the circle: mask ⊆ disk, and they differ only at the rim.
    assert not (mask & ~disk_mask).any()
    assert mask[inner].all()
    assert np.abs(normals - expected)[inner].max() < 0.02
    assert np.abs(np.linalg.norm(normals[mask], axis=1) - 1).max() < 1e-5
    assert (normals[~mask] == 0).all() and (normals[..., 2] >= 0).all()


def test_sphere_with_inward_winding_gives_the_same_normals():
    v, f = uv_sphere(rings=24, segments=48)
    a, ma = rasterize_normals(v, f, size=48, margin=0.1)
    b, mb = rasterize_normals(v, f[:, ::-1], size=48, margin=0.1)
    assert (ma == mb).all()
    assert np.abs(a - b).max() < 1e-6


def test_cube_front_face_faces_the_viewer():
    v, f = box()
    normals, mask = rasterize_normals(v, f, size=32, margin=0.1)
    # The front face spans the frame inside the margin: pixels 4..27 (centres 4.5..27.5 within 3.2..28.8).
    assert mask[4:28, 4:28].all() and not mask[:3].any() and not mask[:, 29:].any()
    assert np.abs(normals[mask] - [0, 0, 1]).max() < 1e-6


@pytest.mark.parametrize("near_first", [True, False])
def test_zbuffer_keeps_the_nearer_quad(near_first):
    back = quad(lambda x, y: 0.0, 1.0)  # facing +z
    tilt = 0.2
    front = quad(lambda x, y: 0.5 + tilt * y, 0.5)  # nearer, tilted: normal ∝ (0, -tilt, 1)
    parts = [front, back] if near_first else [back, front]
    v = np.concatenate([parts[0][0], parts[1][0]])
    f = np.concatenate([parts[0][1], parts[1][1] + len(parts[0][0])])
    normals, mask = rasterize_normals(v, f, size=40, margin=0.0)
    expected_front = np.array([0, -tilt, 1]) / math.hypot(tilt, 1)
    assert mask.all()
    assert np.abs(normals[12:28, 12:28] - expected_front).max() < 1e-5  # the small quad covers the centre
    ring = np.ones((40, 40), bool)
    ring[9:31, 9:31] = False
    assert np.abs(normals[ring] - [0, 0, 1]).max() < 1e-6


def test_farther_quad_is_hidden():
    near = quad(lambda x, y: 0.0, 1.0)
    far = quad(lambda x, y: -0.5 + 0.2 * y, 0.5)
    v = np.concatenate([near[0], far[0]])
    f = np.concatenate([near[1], far[1] + 4])
    normals, mask = rasterize_normals(v, f, size=40, margin=0.0)
    assert np.abs(normals[mask] - [0, 0, 1]).max() < 1e-6


def test_rotation_turns_the_visible_faces():
    v, f = box()
    rot = axis_rotation("y", 30.0)  # right-handed about +y: the front face turns to +x
    normals, mask = rasterize_normals(v, f, size=64, rotation=rot, margin=0.05)
    s, c = math.sin(math.radians(30)), math.cos(math.radians(30))
    front = np.array([s, 0, c])  # R·(0, 0, 1)
    left = np.array([-c, 0, s])  # R·(-1, 0, 0)
    row = normals[32]
    # The box's left side (x' < 0 at its centre) shows the old -x face, its right side the old front.
    assert np.abs(row[6:20] - left).max() < 1e-6
    assert np.abs(row[30:58] - front).max() < 1e-6
    # Equivalent to rasterising the pre-rotated vertices.
    again, mask2 = rasterize_normals(v @ rot.T, f, size=64, margin=0.05)
    assert (mask == mask2).all() and np.abs(again - normals).max() < 1e-6


def test_axis_rotation_is_the_conventions_rotation_with_its_own_inputs():
    from clmatcap.conventions import rotation_matrix

    for axis, degrees in (("x", 30.0), ("y", -75.0), ("z", 200.0), ([1.0, 2.0, -0.5], 37.0)):
        assert np.array_equal(axis_rotation(axis, degrees), rotation_matrix(axis, degrees))
    for bad in ("X", "w"):
        with pytest.raises(ValueError, match="axis must be 'x', 'y', 'z' or a 3-vector"):
            axis_rotation(bad, 10.0)
    for bad in ([0.0, 0.0, 0.0], [[1.0], [0.0], [0.0]], [1.0, float("nan"), 0.0], [1.0, 0.0]):
        with pytest.raises(ValueError, match="axis must be a non-zero finite 3-vector"):
            axis_rotation(bad, 10.0)


def test_rotation_of_a_sphere_rotates_nothing_visible():
    v, f = uv_sphere(rings=32, segments=64)
    a, ma = rasterize_normals(v, f, size=64, margin=0.0)
    b, mb = rasterize_normals(v, f, size=64, margin=0.0, rotation=axis_rotation([1, 1, 0], 37.0))
    disk = Disk.inscribed(64, 64)
    u, w = disk_uv(disk)
    inner = (u * u + w * w) < 0.85**2
    assert np.abs(a - b)[inner].max() < 0.03


def test_margin_and_aspect_fit():
    # A 2 × 1 box: the wider side spans size · (1 - 2 margin), centred; the other is centred too.
    v, f = box(lo=(-2, -1, -1), hi=(2, 1, 1))
    normals, mask = rasterize_normals(v, f, size=100, margin=0.1)
    cols = np.flatnonzero(mask.any(axis=0))
    rows = np.flatnonzero(mask.any(axis=1))
    assert (cols[0], cols[-1]) == (10, 89)
    assert (rows[0], rows[-1]) == (30, 69)


def test_demo_meshes_are_deterministic_closed_and_outward():
    for kind in ("knot", "blob"):
        v, f = demo_mesh(kind)
        v2, f2 = demo_mesh(kind)
        assert (v == v2).all() and (f == f2).all()
        assert 2000 < len(f) < 20000
        assert np.linalg.norm(v, axis=1).max() == pytest.approx(1.0)
        # Closed: every edge is shared by exactly two faces, once in each direction.
        edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        directed = {tuple(e) for e in edges.tolist()}
        assert len(directed) == len(edges)
        assert all((b, a) in directed for a, b in directed)
        # Outward: the enclosed volume (divergence theorem) is positive.
        volume = np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6
        assert volume > 0
    v, f = demo_mesh("blob")
    assert (np.einsum("ij,ij->i", vertex_normals(v, f), v) > 0).all()
    with pytest.raises(ValueError, match="kind"):
        demo_mesh("teapot")


def test_knot_rasterises_with_self_occlusion():
    v, f = demo_mesh("knot", detail=2)
    normals, mask = rasterize_normals(v, f, size=128)
    assert 0.2 < mask.mean() < 0.7
    assert (normals[..., 2] >= 0).all()
    assert np.abs(np.linalg.norm(normals[mask], axis=1) - 1).max() < 1e-5
    # Every covered pixel is the nearest surface: no sample of another triangle lies in front of it.
    # (Checked on the centre column by brute-force ray casting against all triangles.)
    size, margin = 128, 0.05
    lo, hi = v.min(0), v.max(0)
    scale = size * (1 - 2 * margin) / max(hi[0] - lo[0], hi[1] - lo[1])
    c = (lo + hi) / 2
    i = 64
    x = (i + 0.5 - size / 2) / scale + c[0]
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    for j in range(0, size, 4):
        y = (size / 2 - j - 0.5) / scale + c[1]
        d = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p2[:, 0] - p0[:, 0]) * (p1[:, 1] - p0[:, 1])
        ok = np.abs(d) > 1e-15
        w1 = ((x - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p2[:, 0] - p0[:, 0]) * (y - p0[:, 1])) / np.where(
            ok, d, 1
        )
        w2 = ((p1[:, 0] - p0[:, 0]) * (y - p0[:, 1]) - (x - p0[:, 0]) * (p1[:, 1] - p0[:, 1])) / np.where(
            ok, d, 1
        )
        hit = ok & (w1 >= 0) & (w2 >= 0) & (w1 + w2 <= 1)
        assert mask[j, i] == hit.any()
        if hit.any():
            z = (1 - w1 - w2) * p0[:, 2] + w1 * p1[:, 2] + w2 * p2[:, 2]
            k = np.flatnonzero(hit)[np.argmax(z[hit])]
            g = np.cross(p1[k] - p0[k], p2[k] - p0[k])
            g = g / np.linalg.norm(g) * np.sign(g[2])
            assert np.dot(normals[j, i], g) > 0.8  # the smooth normal of the nearest facet


def test_rasterize_rejects_bad_input():
    v, f = box()
    with pytest.raises(ValueError, match="face indices"):
        rasterize_normals(v, f + 100, size=16)
    with pytest.raises(ValueError, match="margin"):
        rasterize_normals(v, f, size=16, margin=0.5)
    with pytest.raises(ValueError, match="rotation"):
        rasterize_normals(v, f, size=16, rotation=np.eye(2))
    with pytest.raises(ValueError, match="size"):
        rasterize_normals(v, f, size=0)
    with pytest.raises(ValueError, match="extent"):
        rasterize_normals(np.zeros((3, 3)), np.array([[0, 1, 2]]), size=16)


# ----------------------------------------------------------------------------- files


def write_obj(path, v, polys, *, style="plain"):
    lines = ["# test mesh", "o thing", "mtllib none.mtl"]
    lines += ["v " + " ".join(repr(float(c)) for c in row) for row in v]
    lines += ["vt 0 0", "vn 0 0 1", "s off"]
    for p in polys:
        if style == "plain":
            corners = [str(k + 1) for k in p]
        elif style == "relative":
            corners = [str(k - len(v)) for k in p]
        elif style == "vt":
            corners = [f"{k + 1}/1" for k in p]
        elif style == "vn":
            corners = [f"{k + 1}//1" for k in p]
        else:
            corners = [f"{k + 1}/1/1" for k in p]
        lines.append("f " + " ".join(corners))
    path.write_text("\n".join(lines) + "\n")


def write_ply(path, v, polys, fmt):
    header = [
        "ply",
        f"format {fmt} 1.0",
        "comment made by the tests",
        f"element vertex {len(v)}",
        "property float x" if fmt == "ascii" else "property double x",
        "property double y",
        "property double z",
        "property uchar red",
        f"element face {len(polys)}",
        "property list uchar int vertex_indices",
        "property int flags",
        "element edge 1",
        "property int vertex1",
        "property int vertex2",
        "end_header",
    ]
    if fmt == "ascii":
        body = [" ".join(repr(float(c)) for c in row) + " 7" for row in v]
        body += [f"{len(p)} " + " ".join(map(str, p)) + " 0" for p in polys]
        body += ["0 1"]
        path.write_text("\n".join(header + body) + "\n")
        return
    o = "<" if fmt == "binary_little_endian" else ">"
    chunks = [("\n".join(header) + "\n").encode()]
    vrec = np.zeros(len(v), dtype=[("x", o + "f8"), ("y", o + "f8"), ("z", o + "f8"), ("r", "u1")])
    vrec["x"], vrec["y"], vrec["z"] = v.T
    chunks.append(vrec.tobytes())
    for p in polys:
        chunks.append(
            np.array([len(p)], "u1").tobytes()
            + np.asarray(p, o + "i4").tobytes()
            + np.zeros(1, o + "i4").tobytes()
        )
    chunks.append(np.array([0, 1], o + "i4").tobytes())
    path.write_bytes(b"".join(chunks))


def polygons_of(f, quads=True):
    """Triangles paired into quads where possible (so that the files hold polygons to fan-triangulate)."""
    return [list(f[k]) + [f[k + 1][2]] for k in range(0, len(f) - 1, 2)] if quads else [list(t) for t in f]


@pytest.fixture(scope="module")
def box_mesh():
    v, f = box()
    # Each box face is the quad (a, b, c, d) split (a, b, c), (a, c, d): the fan of the quad.
    return v, f, polygons_of(f)


@pytest.mark.parametrize("style", ["plain", "relative", "vt", "vn", "vtvn"])
def test_obj_forms_load_equal(tmp_path, box_mesh, style):
    v, f, polys = box_mesh
    p = tmp_path / f"box_{style}.obj"
    write_obj(p, v, polys, style=style)
    lv, lf = load_mesh(p)
    assert lv.dtype == np.float64 and lf.dtype == np.int64
    assert np.array_equal(lv, v) and np.array_equal(lf, f)


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_ply_loads_equal_to_obj(tmp_path, fmt):
    v, f = demo_mesh("blob")
    v = v.astype(np.float32).astype(np.float64)  # the ASCII variant stores float x
    # Mixed polygon sizes: quads and triangles (the PLY reader's general path).
    polys = polygons_of(f[:200]) + [list(t) for t in f[200:]]
    write_obj(tmp_path / "m.obj", v, polys)
    write_ply(tmp_path / "m.ply", v, polys, fmt)
    ov, of = load_mesh(tmp_path / "m.obj")
    pv, pf = load_mesh(tmp_path / "m.ply")
    assert np.array_equal(ov, pv) and np.array_equal(of, pf)
    fanned = [[p[0], p[k], p[k + 1]] for p in polys for k in range(1, len(p) - 1)]
    assert np.array_equal(of, fanned)


@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian"])
def test_binary_ply_all_triangles(tmp_path, fmt):
    v, f = demo_mesh("knot")
    write_ply(tmp_path / "k.ply", v, [list(t) for t in f], fmt)
    pv, pf = load_mesh(tmp_path / "k.ply")
    assert np.array_equal(pv, v) and np.array_equal(pf, f)


def test_obj_continuation_lines(tmp_path):
    p = tmp_path / "c.obj"
    p.write_text("v 0 0 0\nv 1 0 \\\n 0\nv 0 1 0\nf 1 \\\n2 3\n")
    v, f = load_mesh(p)
    assert np.array_equal(v, [[0, 0, 0], [1, 0, 0], [0, 1, 0]]) and np.array_equal(f, [[0, 1, 2]])


@pytest.mark.parametrize(
    "text, match",
    [
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n", "line 4: bad face vertex"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\n\nf 1 2 9\n", "line 5: vertex index 9 out of range"),
        ("v 0 0 0\nv 1 zero 0\n", "line 2: bad vertex coordinate"),
        ("v 0 0\n", "line 1: vertex needs 3"),
        ("v 0 0 0\nv 1 0 0\nf 1 2\n", "line 3: a face needs at least 3"),
        ("v 0 0 0\nf -2 1 1\n", "line 2: relative vertex index -2"),
        ("v 0 0 0\nf 0 1 1\n", "line 2: vertex index 0"),
        ("v 0 0 0\n", "no faces"),
    ],
)
def test_malformed_obj(tmp_path, text, match):
    p = tmp_path / "bad.obj"
    p.write_text(text)
    with pytest.raises(InputError, match=match) as info:
        load_mesh(p)
    assert str(info.value).startswith(str(p)) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    "text, match",
    [
        ("ply\nformat ascii 2.0\nend_header\n", "line 2: unsupported PLY format"),
        (
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n",
            "line 4: unknown PLY type",
        ),
        (
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n",
            "no property 'z'",
        ),
        (
            "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
            "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
            "0 0 0\n1 0 0\n0 1 0\n3 0 1 5\n",
            "face 0: vertex index 5 out of range",
        ),
        (
            "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
            "end_header\n0 0 0\n1 0 0\n",
            "line 10: file ends",
        ),
        (
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
            "end_header\n0 zero 0\n",
            "line 8: bad value",
        ),
        (
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
            "end_header\n0 0 0\n",
            "no faces",
        ),
        (
            "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            "property float z\nend_header\n" + "\0" * 20,
            "truncated in the vertex element",
        ),
        ("ply\nformat ascii 1.0\nbogus line\nend_header\n", "line 3: unexpected header line"),
    ],
)
def test_malformed_ply(tmp_path, text, match):
    p = tmp_path / "bad.ply"
    p.write_bytes(text.encode())
    with pytest.raises(InputError, match=match) as info:
        load_mesh(p)
    assert str(info.value).startswith(str(p)) and "\n" not in str(info.value)


def test_truncated_binary_faces(tmp_path):
    v, f = box()
    p = tmp_path / "t.ply"
    write_ply(p, v, [list(t) for t in f], "binary_little_endian")
    data = p.read_bytes()
    p.write_bytes(data[:-30])  # cut into the face and edge elements
    with pytest.raises(InputError, match="truncated"):
        load_mesh(p)


def test_missing_and_unknown_files(tmp_path):
    with pytest.raises(InputError, match="cannot read mesh"):
        load_mesh(tmp_path / "nothing.obj")
    (tmp_path / "m.stl").write_text("solid x\n")
    with pytest.raises(InputError, match="unsupported mesh format"):
        load_mesh(tmp_path / "m.stl")


def test_loaded_mesh_rasterises_like_the_original(tmp_path):
    v, f = demo_mesh("knot")
    write_ply(tmp_path / "k.ply", v, [list(t) for t in f], "binary_little_endian")
    a, ma = rasterize_normals(*load_mesh(tmp_path / "k.ply"), size=64)
    b, mb = rasterize_normals(v, f, size=64)
    assert (ma == mb).all() and np.abs(a - b).max() == 0


def test_chunking_does_not_change_the_result(monkeypatch):
    # Tiny budgets force many chunks and split the big triangles into row bands.
    import clmatcap.io.mesh as mesh

    v, f = demo_mesh("knot")
    v = np.concatenate([v, box(lo=(-1, -1, -0.9), hi=(1, 1, -0.8))[0]])  # big faces behind the knot
    f = np.concatenate([f, box()[1] + len(v) - 24])
    ref, mref = rasterize_normals(v, f, size=64)
    for budget in (1000, 37):
        monkeypatch.setattr(mesh, "CHUNK_CANDIDATES", budget)
        got, m = rasterize_normals(v, f, size=64)
        assert (m == mref).all() and (got == ref).all()


def shared_cube():
    """The usual OBJ cube: 8 shared vertices, 12 triangles wound outward."""
    v, f = box()
    uniq, inverse = np.unique(v, axis=0, return_inverse=True)
    return uniq, inverse.reshape(-1)[f]


def test_crease_angle_keeps_a_shared_vertex_cube_flat():
    v, f = shared_cube()
    assert len(v) == 8
    smooth, mask = rasterize_normals(v, f, size=32, margin=0.1)
    creased, mask2 = rasterize_normals(v, f, size=32, margin=0.1, crease_angle=30.0)
    assert (mask == mask2).all()
    assert np.abs(creased[mask] - [0, 0, 1]).max() < 1e-6
    # Smooth shading of 8 shared vertices bends the face toward its corners' (±1, ±1, 1)/√3.
    assert np.abs(smooth[mask] - [0, 0, 1]).max() > 0.2


def test_crease_angle_180_equals_smooth_shading():
    v, f = demo_mesh("blob")
    a, ma = rasterize_normals(v, f, size=48)
    b, mb = rasterize_normals(v, f, size=48, crease_angle=180.0)
    assert (ma == mb).all() and np.abs(a - b).max() < 1e-5
