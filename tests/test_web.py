"""`export-web`: maps and levels as `render` blurs them, the parameters, the shader; three.js in Chromium.

The three.js test serves the ``--demo`` folder (vendored three.js r187, the
shipped ``clmatcap-material.js``, the half-float EXRs through three's
``EXRLoader``) on 127.0.0.1 to headless Chromium and compares its sphere
with ``render_sphere``.  It skips, with the reason, where no Chromium is found.
"""

from __future__ import annotations

import base64
import functools
import http.server
import json
import re
import threading

import numpy as np
import pytest

from clmatcap.cli.main import main
from clmatcap.conventions import mu_of_nu
from clmatcap.decompose.pipeline import decompose, matcap_from_array, write_outputs
from clmatcap.edit.appearance import Appearance
from clmatcap.edit.edits import apply_edits
from clmatcap.edit.render import render_sphere
from clmatcap.export.viewer import dump_dom, find_chromium
from clmatcap.export.web import (
    SHADER_FILES,
    WEB_SCHEMA,
    appearance_frame,
    check_levels,
    export_web,
    shader_source,
)
from clmatcap.io.images import read_exr, srgb_encode
from clmatcap.validation.synth import demo_matcap

SIZE = 96
LEVELS = (0.0, 0.02, 0.05)


@pytest.fixture(scope="module")
def sidecar(ctx, tmp_path_factory):
    out = tmp_path_factory.mktemp("dec")
    write_outputs(decompose(ctx, matcap_from_array(demo_matcap(SIZE))), out, "demo")
    return out / "demo.json"


@pytest.fixture(scope="module")
def exported(ctx, sidecar, tmp_path_factory):
    out = tmp_path_factory.mktemp("web")
    paths = export_web(ctx, sidecar, out, levels=LEVELS, demo=True)
    return out, paths


def test_export_writes_maps_levels_and_parameters(ctx, sidecar, exported):
    out, paths = exported
    names = [p.name for p in paths]
    assert names[:3] == ["demo.web.json", "demo.low.exr", "demo.high.exr"]
    assert set(SHADER_FILES) <= set(names) and "index.html" in names and "three" in names
    params = json.loads((out / "demo.web.json").read_text())
    assert params["schema"] == WEB_SCHEMA and params["working_space"] in ("linear", "encoded")
    app = Appearance.load(sidecar)
    for name in ("low", "high"):
        layer, entry = app.layer(name), params["components"][name]
        size = layer.size
        assert entry["map"] == f"demo.{name}.exr" and entry["size"] == size
        assert entry["base_color"] == pytest.approx(list(layer.base_color))
        stacked, _ = read_exr(out / entry["map"])
        assert stacked.shape[:2] == (size * len(LEVELS), 2 * size)
        levels = stacked[..., :3].reshape(len(LEVELS), size, 2 * size, 3)
        # level 0 is the map itself (half float), level k the roughness edit's blurred map and µ
        assert np.allclose(levels[0], layer.pmap, rtol=1e-3, atol=1e-4)
        assert entry["levels"][0] == {"variance": 0.0, "nu": layer.nu, "mu": layer.mu}
        for k, delta in enumerate(LEVELS[1:], start=1):
            edited = apply_edits(ctx, app, [{"op": "roughness", "component": name, "variance": delta}]).layer(
                name
            )
            assert np.allclose(levels[k], edited.pmap, rtol=1e-3, atol=1e-4)
            assert entry["levels"][k]["mu"] == pytest.approx(mu_of_nu(layer.nu + delta))
            assert entry["levels"][k]["variance"] == delta
        if name == "high":  # sharp: the blur shows (the broad low lobe may need none, as in `render`)
            assert not np.allclose(levels[-1], levels[0], atol=1e-3)
    for file in SHADER_FILES:
        assert (out / file).read_text() == shader_source(file)
    assert (out / "three" / "LICENSE").read_text().startswith("The MIT License")


def test_frame_is_the_sidecars_and_a_second_export_replaces_the_first(ctx, sidecar, exported):
    out, _ = exported
    data = json.loads(sidecar.read_text())
    disk, source = data["disk"], data["source"]
    frame = json.loads((out / "demo.web.json").read_text())["frame"]
    assert frame == {
        "cx": pytest.approx(disk["cx"]),
        "cy": pytest.approx(disk["cy"]),
        "r": pytest.approx(disk["r"]),
        "width": source["width"],
        "height": source["height"],
    }
    (out / "three" / "stale.js").write_text("// from an older export")
    export_web(ctx, sidecar, out, levels=LEVELS, demo=True)
    assert not (out / "three" / "stale.js").exists() and (out / "three" / "LICENSE").exists()
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == []  # no temporaries


def test_frame_is_inscribed_when_the_sidecar_has_none(sidecar):
    app = Appearance.load(sidecar)
    app.sidecar = {k: v for k, v in app.sidecar.items() if k != "disk"}
    side = 2 * app.low.size
    half = side / 2.0
    assert appearance_frame(app) == {"cx": half, "cy": half, "r": half, "width": side, "height": side}


def test_every_uniform_is_documented_and_set_by_the_three_module():
    glsl = shader_source("clmatcap.glsl")
    header = glsl[: glsl.index("*/")]
    uniforms = re.findall(r"^uniform\s+(?:highp\s+)?\w+\s+(\w+)", glsl, re.M)
    assert set(uniforms) == {
        "clmMapLow",
        "clmMapHigh",
        "clmMu",
        "clmLevel",
        "clmRotation",
        "clmAlpha0",
        "clmHsv",
        "clmIntensity",
        "clmSilhouette",
        "clmEncoded",
    }
    module = shader_source("clmatcap-material.js")
    for name in uniforms:
        assert name in header, f"{name} is not documented in the shader's header"
        assert f"{name}:" in module, f"{name} is not set by clmatcap-material.js"


def test_levels_are_checked():
    assert check_levels([0, 0.1]) == (0.0, 0.1)
    for bad in ([], [0.1], [0, 0.2, 0.1], [0, float("nan")], [0] + [i / 10 for i in range(1, 17)]):
        with pytest.raises(ValueError, match="roughness levels"):
            check_levels(bad)


def test_cli_export_web(sidecar, tmp_path, capsys):
    out = tmp_path / "web"
    with pytest.raises(SystemExit) as ex:
        main(["-q", "export-web", str(sidecar), "-o", str(out), "--levels", "0,0.03"])
    assert ex.value.code == 0
    printed = capsys.readouterr().out.split()
    assert printed[0] == str(out / "demo.web.json") and not (out / "index.html").exists()
    stacked, _ = read_exr(out / "demo.high.exr")
    assert stacked.shape[0] == 2 * stacked.shape[1] // 2
    bad = tmp_path / "image.json"
    bad.write_text("[1, 2]")
    with pytest.raises(SystemExit) as ex:
        main(["export-web", str(bad), "-o", str(tmp_path / "x")])
    assert ex.value.code != 0
    err = capsys.readouterr().err.strip()
    assert str(bad) in err and len(err.splitlines()) == 1
    with pytest.raises(SystemExit) as ex:
        main(["export-web", str(sidecar), "-o", str(tmp_path / "y"), "--levels", "0,-1"])
    assert ex.value.code == 2


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format, *args):  # noqa: A002
        pass


def test_threejs_material_reproduces_render(ctx, sidecar, exported, record_property):
    browser = find_chromium()
    if browser is None:
        pytest.skip("no Chromium for the browser tests: apt-get install chromium (or set CLMATCAP_CHROMIUM)")
    out, _ = exported
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(_Quiet, directory=str(out)))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}/index.html#selftest={SIZE}"
        dom, stderr = dump_dom(url, browser=browser, budget_ms=30000)
    finally:
        server.shutdown()
        server.server_close()
    found = re.search(r'<pre id="clmatcap-selftest"[^>]*>(.*?)</pre>', dom, re.S)
    assert found and found.group(1), "the demo page wrote no report"
    import html

    report = json.loads(html.unescape(found.group(1)))
    assert report["errors"] == []
    assert not [line for line in stderr.splitlines() if "CONSOLE" in line and "Error" in line]
    case = report["cases"][0]
    got = np.frombuffer(base64.b64decode(case["rgba"]), np.uint8).reshape(SIZE, SIZE, 4)
    want = render_sphere(ctx, Appearance.load(sidecar), SIZE)
    want8 = np.round(srgb_encode(np.clip(want[..., :3], 0, 1)) * 255)
    j, i = np.mgrid[0:SIZE, 0:SIZE]
    interior = np.hypot((i + 0.5) / SIZE * 2 - 1, 1 - (j + 0.5) / SIZE * 2) < 0.95  # a tessellated sphere
    d = got[..., :3].astype(np.float64)[interior] - want8[interior]
    psnr = 10 * np.log10(255.0**2 / max(float(np.mean(d**2)), 1e-12))
    record_property("threejs_psnr", psnr)
    assert psnr >= 40.0
