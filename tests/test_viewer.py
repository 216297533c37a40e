"""The viewer page in a real browser: headless Chromium, WebGL2 on SwiftShader, against `clmatcap render`.

One browser run renders every state; each state's pixels are compared with
``clmatcap render`` given the same edit (PSNR in sRGB over the disk
interior), and the edit JSON the page exports is rendered through the CLI
again (the round trip).  Skips, with the reason, where no Chromium is found.
"""

from __future__ import annotations

import base64
import json
import re
import urllib.error
import urllib.request

import numpy as np
import OpenImageIO as oiio
import pytest

from clmatcap.cli import web
from clmatcap.cli.main import main
from clmatcap.conventions import Disk, disk_mask
from clmatcap.decompose.pipeline import decompose, matcap_from_array, write_outputs
from clmatcap.export.viewer import MESHES, find_chromium, report_images, run_selftest, serve, write_page
from clmatcap.validation.groundtruth import inner_disk
from clmatcap.validation.synth import demo_matcap

SIZE = 128
LEVELS = (0.0, 0.01, 0.04)

# (viewer state, the edit list that means the same thing, written by hand)
CASES = {
    "none": ({}, []),
    "rotate_x": ({"rotate": [{"axis": "x", "degrees": 35}]}, [{"op": "rotate", "axis": "x", "degrees": 35}]),
    "rotate_y": (
        {"rotate": [{"axis": "y", "degrees": -50}]},
        [{"op": "rotate", "axis": "y", "degrees": -50}],
    ),
    "rotate_z": (
        {"rotate": [{"axis": "z", "degrees": 120}]},
        [{"op": "rotate", "axis": "z", "degrees": 120}],
    ),
    "color": (
        {"low": {"hue": 60, "saturation": 0.5, "value": 1.3}, "high": {"hue": -90, "intensity": 0.6}},
        [
            {"op": "color", "component": "low", "hue": 60, "saturation": 0.5, "value": 1.3},
            {"op": "color", "component": "high", "hue": -90},
            {"op": "intensity", "component": "high", "scale": 0.6},
        ],
    ),
    "roughness": (
        {"high": {"level": 2}, "low": {"level": 1}},
        [
            {"op": "roughness", "component": "low", "variance": 0.01},
            {"op": "roughness", "component": "high", "variance": 0.04},
        ],
    ),
    "mix": ({"high": {"source": 1}}, [{"op": "mix", "component": "high", "source": "SECOND"}]),
    "silhouette_and_rotation": (
        {
            "low": {"silhouette": {"theta0": 50, "m1": 0.4, "alpha1": 0.7}},
            "rotate": [{"axis": "x", "degrees": 20}, {"axis": "y", "degrees": 30}],
        },
        [
            {"op": "silhouette", "component": "low", "theta0": 50, "m1": 0.4, "alpha1": 0.7},
            {"op": "rotate", "axis": "x", "degrees": 20},
            {"op": "rotate", "axis": "y", "degrees": 30},
        ],
    ),
}


@pytest.fixture(scope="module")
def chromium():
    browser = find_chromium()
    if browser is None:
        pytest.skip("no Chromium for the browser tests: apt-get install chromium (or set CLMATCAP_CHROMIUM)")
    return browser


@pytest.fixture(scope="module")
def decompositions(ctx, tmp_path_factory):
    """Two decompositions of synthetic MatCaps (different lights and sizes), as `convert` writes them.

    The second one's maps are smaller: mixing resamples them to the first one's size, as `mix` does.
    """
    out = tmp_path_factory.mktemp("dec")
    for seed, size, name in ((0, SIZE, "first"), (3, 96, "second")):
        write_outputs(decompose(ctx, matcap_from_array(demo_matcap(size, seed=seed))), out, name)
    return out / "first.json", out / "second.json"


@pytest.fixture(scope="module")
def page(ctx, decompositions, tmp_path_factory):
    path = tmp_path_factory.mktemp("page") / "view.html"
    return write_page(ctx, decompositions, path, levels=LEVELS, size=SIZE)


@pytest.fixture(scope="module")
def report(page, chromium):
    states = [dict(state, size=SIZE) for state, _ in CASES.values()]
    states += [{"shape": kind, "size": SIZE, "rotate": [{"axis": "y", "degrees": 30}]} for kind in MESHES]
    report = run_selftest(page, states, frames=30, browser=chromium)
    if "no WebGL2" in report["errors"]:
        pytest.skip("this Chromium offers no WebGL2 (is SwiftShader missing from its package?)")
    return report


def cli_render(sidecar, edits, out_png):
    edit_file = out_png.with_suffix(".edit.json")
    edit_file.write_text(json.dumps(edits), encoding="utf-8")
    with pytest.raises(SystemExit) as ex:
        main(
            ["-q", "render", str(sidecar), "--size", str(SIZE), "--edit", str(edit_file), "-o", str(out_png)]
        )
    assert ex.value.code == 0
    return np.asarray(oiio.ImageBuf(str(out_png)).get_pixels(oiio.UINT8))


def psnr8(a: np.ndarray, b: np.ndarray, region: np.ndarray) -> float:
    d = a[..., :3].astype(np.float64)[region] - b[..., :3].astype(np.float64)[region]
    mse = float(np.mean(d**2))
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)


@pytest.mark.parametrize("name", list(CASES))
def test_viewer_matches_render(name, report, decompositions, tmp_path, record_property):
    first, second = decompositions
    index = list(CASES).index(name)
    got = report_images(report)[index]
    assert got.shape == (SIZE, SIZE, 4)
    region = inner_disk(Disk.inscribed(SIZE, SIZE))
    want_edits = json.loads(json.dumps(CASES[name][1]).replace('"SECOND"', json.dumps(str(second.resolve()))))
    want = cli_render(first, want_edits, tmp_path / "want.png")
    psnr = psnr8(got, want, region)
    record_property(f"viewer_psnr_{name}", psnr)
    assert psnr >= 40.0, f"{name}: {psnr:.1f} dB"
    # outside the disk the page is transparent, as the render's PNG
    outside = ~disk_mask(Disk.inscribed(SIZE, SIZE))
    assert np.all(got[outside, 3] == 0) and np.all(want[outside, 3] == 0)
    # the page's own export of the state, rendered by the CLI, gives the page's pixels back
    exported = report["cases"][index]["edits"]
    again = cli_render(first, exported, tmp_path / "again.png")
    assert psnr8(got, again, region) >= 40.0
    assert np.abs(again[..., :3].astype(int) - want[..., :3].astype(int))[region].max() <= 2


@pytest.mark.parametrize("kind", MESHES)
def test_built_in_meshes_match_render_mesh(kind, report, decompositions, tmp_path):
    """The page's WebGL rasterisation of a built-in mesh against ``render --mesh demo:KIND``."""
    from scipy import ndimage

    got = report_images(report)[len(CASES) + MESHES.index(kind)]
    edit_file = tmp_path / "edit.json"
    edit_file.write_text(json.dumps([{"op": "rotate", "axis": "y", "degrees": 30}]))
    out = tmp_path / "mesh.png"
    with pytest.raises(SystemExit) as ex:
        main(
            ["-q", "render", str(decompositions[0]), "--mesh", f"demo:{kind}", "--size", str(SIZE)]
            + ["--edit", str(edit_file), "-o", str(out)]
        )
    assert ex.value.code == 0
    want = np.asarray(oiio.ImageBuf(str(out)).get_pixels(oiio.UINT8))
    covered, expected = got[..., 3] > 127, want[..., 3] > 127
    assert expected.sum() > 0.2 * SIZE * SIZE and np.mean(covered == expected) > 0.99  # same framing
    inner = ndimage.binary_erosion(covered & expected, iterations=2)  # edges are rasterised differently
    assert psnr8(got, want, inner) >= 40.0


def test_dropped_normal_map_matches_render_normals(ctx, page, chromium, decompositions, tmp_path):
    """A normal map through the page's drop path, against ``render --normals`` of the same PNG."""
    from clmatcap.io.images import write_image
    from clmatcap.io.mesh import demo_mesh, rasterize_normals
    from clmatcap.io.normalmap import encode_normal_map

    n, mask = rasterize_normals(*demo_mesh("blob"), size=96)
    png = tmp_path / "blob.png"
    write_image(png, encode_normal_map(n, mask), colorspace="linear")
    edits = [{"op": "rotate", "axis": "y", "degrees": 25}]
    state = {
        "normals": base64.b64encode(png.read_bytes()).decode("ascii"),
        "rotate": [{"axis": "y", "degrees": 25}],
    }
    report = run_selftest(page, [state], frames=0, browser=chromium, budget_ms=20000)
    assert report["errors"] == [] and report["console"] == []
    (got,) = report_images(report)
    assert got.shape == (96, 96, 4)
    edit_file = tmp_path / "edit.json"
    edit_file.write_text(json.dumps(edits))
    out = tmp_path / "want.png"
    with pytest.raises(SystemExit) as ex:
        main(
            [
                "-q",
                "render",
                str(decompositions[0]),
                "--normals",
                str(png),
                "--edit",
                str(edit_file),
                "-o",
                str(out),
            ]
        )
    assert ex.value.code == 0
    want = np.asarray(oiio.ImageBuf(str(out)).get_pixels(oiio.UINT8))
    assert np.array_equal(got[..., 3] > 127, want[..., 3] > 127)  # the same mask
    assert psnr8(got, want, want[..., 3] > 127) >= 40.0


def test_exported_edits_speak_the_cli_language(report):
    by_name = dict(zip(CASES, report["cases"]))
    assert by_name["none"]["edits"] == []
    ops = {name: [e["op"] for e in case["edits"]] for name, case in by_name.items()}
    assert ops["color"] == ["color", "color", "intensity"]
    assert ops["roughness"] == ["roughness", "roughness"]
    assert ops["mix"] == ["mix"] and by_name["mix"]["edits"][0]["component"] == "high"
    assert ops["silhouette_and_rotation"] == ["silhouette", "rotate"]
    (rot,) = [e for e in by_name["rotate_z"]["edits"] if e["op"] == "rotate"]
    assert np.allclose(rot["axis"], [0, 0, 1]) and rot["degrees"] == pytest.approx(120)
    (rot,) = by_name["rotate_y"]["edits"]
    assert np.allclose(np.array(rot["axis"]) * rot["degrees"], [0, -50, 0])


def test_no_console_errors_and_frame_time(report, record_property):
    assert report["errors"] == []
    assert report["console"] == []
    frame = report["frame_ms"]
    assert frame["frames"] == 30 and (frame["width"], frame["height"]) == (SIZE, SIZE)
    assert 0 < frame["min"] <= frame["median"]
    record_property("viewer_frame_ms_median", frame["median"])
    record_property("viewer_renderer", report["renderer"])


def test_page_is_self_contained(page):
    html = page.read_text(encoding="utf-8")
    assert re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", html) is None
    assert "fetch(" not in html and "import(" not in html and "XMLHttpRequest" not in html
    assert "clmatcapShade" in html  # the shipped shader is inside
    assert html.count("<script") == 2


def test_serve_only_on_localhost_and_only_the_page(page):
    server = serve(page)
    try:
        host, port = server.server_address[:2]
        assert host == "127.0.0.1"
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as answer:
            assert answer.read() == page.read_bytes()
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(f"http://127.0.0.1:{port}/../etc/passwd", timeout=10)
        err.value.close()
        assert err.value.code == 404
    finally:
        server.shutdown()
        server.server_close()


def test_view_command_writes_the_page(decompositions, tmp_path, capsys):
    if "view" not in main.commands:
        main.add_command(web.view)
    out = tmp_path / "p.html"
    with pytest.raises(SystemExit) as ex:
        main(["-q", "view", *map(str, decompositions), "-o", str(out), "--size", "64", "--levels", "0,0.02"])
    assert ex.value.code == 0
    assert capsys.readouterr().out.strip() == str(out)
    data = re.search(
        r'<script type="application/json" id="clmatcap-data">(.*?)</script>', out.read_text(), re.S
    )
    data = json.loads(data.group(1))
    assert data["size"] == 64 and [d["name"] for d in data["decompositions"]] == ["first", "second"]
    levels = data["decompositions"][0]["components"]["high"]["levels"]
    assert [lv["variance"] for lv in levels] == [0.0, 0.02]
    # a wrong file is one line naming it, and no page
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    with pytest.raises(SystemExit) as ex:
        main(["view", str(bad), "-o", str(tmp_path / "q.html")])
    assert ex.value.code != 0
    err = capsys.readouterr().err
    assert str(bad) in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "q.html").exists()
    with pytest.raises(SystemExit) as ex:
        main(["view", str(decompositions[0]), "--levels", "0.1,0.2"])
    assert ex.value.code == 2


def test_view_serve_answers_on_localhost_until_interrupted(decompositions, tmp_path):
    import signal
    import subprocess
    import sys

    out = tmp_path / "served.html"
    code = "from clmatcap.cli.main import main; main()"
    args = [sys.executable, "-c", code, "-q", "view", str(decompositions[0]), "-o", str(out), "--size", "32"]
    proc = subprocess.Popen([*args, "--levels", "0", "--serve"], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == str(out)
        line = proc.stdout.readline().strip()
        found = re.match(r"serving (http://127\.0\.0\.1:(\d+)/) ", line)
        assert found, line
        with urllib.request.urlopen(found.group(1), timeout=20) as answer:
            assert answer.read() == out.read_bytes()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()


def test_page_shows_the_original_matcap(ctx, tmp_path):
    """The input file beside the result: its pixels as an sRGB PNG; a missing file is said, not fatal."""
    from clmatcap.export.viewer import decomposition_data
    from clmatcap.io.images import read_matcap, srgb_encode
    from clmatcap.validation.samples import write_builtin_samples

    (image,) = write_builtin_samples(tmp_path / "in", ["demo"])
    write_outputs(decompose(ctx, read_matcap(image)), tmp_path / "out", "demo")
    entry = decomposition_data(ctx, tmp_path / "out" / "demo.json", (0.0,))
    prefix = "data:image/png;base64,"
    assert entry["original"].startswith(prefix)
    png = tmp_path / "original.png"
    png.write_bytes(base64.b64decode(entry["original"][len(prefix) :]))
    shown = np.asarray(oiio.ImageBuf(str(png)).get_pixels(oiio.FLOAT))
    want = srgb_encode(np.clip(read_matcap(image).rgb, 0, 1))
    assert shown.shape[:2] == want.shape[:2] and np.abs(shown[..., :3] - want).max() <= 0.5 / 255 + 1e-6
    image.unlink()
    assert decomposition_data(ctx, tmp_path / "out" / "demo.json", (0.0,))["original"] is None
