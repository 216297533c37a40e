"""The HTML library report: rows, thumbnails' pixels, failures, no network, safety, headless Chromium."""

from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess
from html.parser import HTMLParser

import numpy as np
import OpenImageIO as oiio
import pytest

from clmatcap.cli.main import main
from clmatcap.conventions import paraboloid_directions
from clmatcap.edit.appearance import Appearance, Layer
from clmatcap.edit.render import render_sphere
from clmatcap.export.report import find_files, write_html_report
from clmatcap.format.files import sha256_file
from clmatcap.io.images import srgb_encode, write_image

THUMB = 64


def lobe_map(size, centre, width, floor):
    c = np.asarray(centre, float) / np.linalg.norm(centre)
    lobe = np.exp((paraboloid_directions(size) @ c - 1.0) / width)
    return (floor + lobe[..., None] * np.array([1.0, 0.9, 0.8])).astype(np.float32)


def make_library(root, count=3):
    """``count`` decompositions under root/out (one in a subfolder), inputs, a run report with a failure."""
    out = root / "out"
    for k in range(count):
        folder = out / ("sub" if k == 2 else "")
        src = root / f"in{k}.png"
        write_image(src, np.full((40, 40, 3), 0.2 + 0.2 * k, np.float32))
        low = Layer("low", lobe_map(16, [-0.4, 0.6, 0.7], 0.5, 0.1), (0.6, 0.3, 0.2), 0.1 * (count - k), 0.7)
        high = Layer("high", lobe_map(16, [0.6, 0.2, 0.77], 0.02, 0.0), (0.5, 0.5, 0.5), 0.01, 0.99)
        app = Appearance(
            low=low,
            high=high,
            sidecar={
                "source": {
                    "path": str(src),
                    "sha256": sha256_file(src),
                    "width": 40,
                    "height": 40,
                    "colorspace": "srgb",
                },
                "disk": {"cx": 20.0, "cy": 20.0, "r": 20.0, "origin": "inscribed"},
                "components": {
                    "low": {"rois": [[4, 5, 9, 10]], "warnings": ["widest_window"]},
                    "high": {"rois": [[25, 12, 30, 17]]},
                },
            },
        )
        app.save(folder, f"m{k}")
    (out / "notes.json").write_text(json.dumps({"hello": 1}))
    (out / "run.json").write_text(
        json.dumps(
            {
                "schema": "clmatcap.report/1",
                "files": [
                    {
                        "source": "lib/broken.png",
                        "status": "failed",
                        "reason": "cannot read image: Not a PNG file",
                    },
                    {"source": "lib/ok.png", "status": "converted", "reason": None},
                ],
            }
        )
    )
    return out


def test_find_files_picks_sidecars_and_run_reports(tmp_path):
    out = make_library(tmp_path)
    sidecars, reports = find_files(out)
    assert [p.name for p in sidecars] == ["m0.json", "m1.json", "m2.json"]
    assert [p.name for p in reports] == ["run.json"]


def test_page_rows_thumbnails_and_failures(ctx, tmp_path):
    out = make_library(tmp_path)
    page = write_html_report(ctx, out, tmp_path / "report.html", thumb=THUMB)
    text = page.read_text()
    assert text.count("<tr data-name=") == 3
    imgs = re.findall(r"<img [^>]*>", text)
    assert len(imgs) == 3 * 6 and all('loading="lazy"' in i for i in imgs)
    assert "http://" not in text and "https://" not in text  # nothing from the network
    assert "lib/broken.png" in text and "Not a PNG file" in text and "lib/ok.png" not in text
    assert "sub/m2" in text and "widest_window" in text
    nus = [float(v) for v in re.findall(r'data-nu-low="([^"]*)"', text)]
    assert np.allclose(nus, [0.3, 0.2, 0.1])  # found in name order
    assert text.count('class="roi-low"') == 3 and text.count('class="roi-high"') == 3
    # the low thumbnail is the low layer rendered alone, sRGB
    app = Appearance.load(out / "m0.json")
    alone = app.copy()
    alone.high.intensity = 0.0
    ref = render_sphere(ctx, alone, THUMB)
    src = re.search(r'<img src="([^"]+)"[^>]*alt="low component"', text).group(1)
    got = oiio.ImageBuf(str(tmp_path / src)).get_pixels(oiio.FLOAT)
    assert got.shape == (THUMB, THUMB, 4)
    mask = ref[..., 3] > 0
    assert np.abs(got[mask, :3] - srgb_encode(np.clip(ref[mask, :3], 0, 1))).max() <= 0.5 / 255 + 1e-6
    # the input thumbnail is the input, scaled
    src = re.search(r'<img src="([^"]+)"[^>]*alt="input"', text).group(1)
    inp = oiio.ImageBuf(str(tmp_path / src)).get_pixels(oiio.FLOAT)
    assert np.abs(inp - srgb_encode(np.float32(0.2))).max() < 1.5 / 255


def test_embedded_page_is_one_file(ctx, tmp_path):
    out = make_library(tmp_path, count=1)
    text = write_html_report(ctx, out, tmp_path / "one.html", thumb=32, embed=True).read_text()
    srcs = re.findall(r'<img src="([^"]+)"', text)
    assert len(srcs) == 6 and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert all(base64.b64decode(s.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n" for s in srcs)
    assert not (tmp_path / "one_files").exists()


def test_report_cli(tmp_path):
    from click.testing import CliRunner

    out = make_library(tmp_path, count=1)
    result = CliRunner().invoke(main, ["report", str(out), "-o", str(tmp_path / "r.html"), "--thumb", "32"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "r.html").is_file() and len(list((tmp_path / "r_files").glob("*.png"))) == 6
    result = CliRunner().invoke(main, ["report", str(out), "-o", str(tmp_path / "r.html"), "--rotate", "q"])
    assert result.exit_code == 2


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(
    CHROMIUM is None, reason="headless Chromium is not installed (apt-get install -y chromium)"
)
def test_page_in_headless_chromium(ctx, tmp_path):
    """The page in a real browser: every image decodes, no errors, the ν and the verdict sorts work."""
    out = make_library(tmp_path, count=3)
    for stem, verdict in (("m0", "suspect"), ("m1", "degenerate")):
        data = json.loads((out / f"{stem}.json").read_text())
        data["quality"] = {"verdict": verdict, "reasons": [{"code": "low:x", "hint": "why"}]}
        (out / f"{stem}.json").write_text(json.dumps(data))
    page = write_html_report(ctx, out, tmp_path / "report.html", thumb=THUMB)
    profile = tmp_path / "profile"
    cmd = [
        CHROMIUM,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        "--disable-extensions",
        f"--user-data-dir={profile}",
        "--virtual-time-budget=10000",
        "--dump-dom",
        page.resolve().as_uri() + "#selftest",
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=90)
    match = re.search(r'<pre id="selftest-result" data-done="1">([^<]*)</pre>', done.stdout)
    assert match, f"no self-test result; stderr: {done.stderr[-2000:]}"
    result = json.loads(match.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    assert result["rows"] == 3 and result["images"] == 18
    assert result["broken"] == [] and result["pending"] == 0
    assert result["errors"] == []
    assert result["sort_dir"] == "asc"
    assert [float(v) for v in result["sorted_nu_low"]] == sorted(float(v) for v in result["sorted_nu_low"])
    assert [round(float(v), 6) for v in result["sorted_nu_low"]] == [0.1, 0.2, 0.3]
    assert result["verdict_dir"] == "desc" and result["sorted_verdict"] == ["2", "1", "0"]  # worst first


def test_convert_writes_the_html_report(tmp_path):
    from click.testing import CliRunner

    lib = tmp_path / "lib"
    lib.mkdir()
    (lib / "broken.png").write_bytes(b"not a png")
    result = CliRunner().invoke(
        main,
        [
            "convert",
            "-o",
            str(tmp_path / "out"),
            "-j",
            "1",
            "--size",
            "32",
            "--report-html",
            str(tmp_path / "r.html"),
            "-q",
            str(lib),
        ],
    )
    assert result.exit_code == 1  # the broken file failed, the page is written all the same
    text = (tmp_path / "r.html").read_text()
    assert "broken.png" in text and "Failures (1)" in text and text.count("<tr data-name=") == 0


# ----------------------------------------------------------------------------- untrusted files

SCRIPT = '"><script>alert(1)</script>'
ATTRIBUTE = '" onload="alert(1)'


class _Tags(HTMLParser):
    """Every start tag of a page with its attributes, as a browser would parse them."""

    def __init__(self, text):
        super().__init__()
        self.tags = []
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))


def test_hostile_sidecar_and_run_report_are_escaped(ctx, tmp_path):
    out = make_library(tmp_path, count=1)
    sidecar = json.loads((out / "m0.json").read_text())
    sidecar["source"].update(path=SCRIPT, width=ATTRIBUTE, height=SCRIPT)
    sidecar["disk"].update(cx=SCRIPT, cy=ATTRIBUTE, r=float("nan"))  # nothing here is a finite number
    sidecar["device"] = SCRIPT
    sidecar["warnings"] = [SCRIPT, ATTRIBUTE]
    sidecar["timings_s"] = {"total": SCRIPT}
    low = sidecar["components"]["low"]
    low["rois"] = [[SCRIPT, 1, 2, 3], [1, 2, ATTRIBUTE, 4], "nope", [1, 2, 3, float("inf")]]
    low["warnings"] = [SCRIPT]
    sidecar["components"]["high"]["base_color"] = [50.0, 0.5, 0.5]  # finite, out of range: still a row
    sidecar["quality"] = {"verdict": SCRIPT, "reasons": [{"code": SCRIPT, "hint": ATTRIBUTE}]}
    (out / "m0.json").write_text(json.dumps(sidecar))  # NaN as JSON's NaN, as Python reads it
    # A hostile file name, and a base colour that does not even load: listed as a failure.
    low["base_color"] = [SCRIPT, 0.5, 0.5]
    (out / 'x"><img src=x onerror=alert(1)>.json').write_text(json.dumps(sidecar))
    (out / "run.json").write_text(
        json.dumps(
            {
                "schema": "clmatcap.report/1",
                "device": SCRIPT,
                "files": [
                    {"source": SCRIPT, "status": "failed", "reason": ATTRIBUTE},
                    "not an entry",
                    {"source": ATTRIBUTE, "status": "not_started", "reason": SCRIPT},
                ],
            }
        )
    )

    text = write_html_report(ctx, out, tmp_path / "report.html", thumb=THUMB).read_text()
    tags = _Tags(text).tags
    assert [t for t, _ in tags].count("script") == 2  # the page's own two, nothing injected
    assert not [(t, a) for t, a in tags for name in a if name.startswith("on")]
    assert not [a for t, a in tags if t == "img" and a.get("src") == "x"]
    assert (
        "<script>alert" not in text
        and 'onload="' not in text
        and "onerror=alert" not in text.replace("onerror=alert(1)&gt;", "")
    )
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in text  # shown, escaped
    assert 'class="disk"' not in text  # no number, no circle
    assert text.count('class="roi-low"') == 0 and text.count("<tr data-name=") == 1
    # the SVG's numbers are numbers
    for t, a in tags:
        if t in ("circle", "rect"):
            assert all(
                np.isfinite(float(a[k])) for k in ("x", "y", "width", "height", "cx", "cy", "r") if k in a
            )
    assert "Failures (3)" in text and "base_color must be a list of 3 numbers" in text
    assert '<span class="badge suspect">suspect</span>' in text  # an unknown verdict is not shown as ok


def test_svg_overlay_takes_finite_numbers_only():
    """The disk and ROI overlay (drawn when the input thumbnail exists) with hostile and with good numbers."""
    from pathlib import Path

    from clmatcap.export.report import Row, render_page

    data = {
        "source": {"path": SCRIPT, "width": 40, "height": 40},
        "disk": {"cx": SCRIPT, "cy": ATTRIBUTE, "r": 20.0},
        "components": {
            "low": {
                "rois": [
                    [SCRIPT, 1, 2, 3],
                    [1, 2, ATTRIBUTE, 4],
                    "nope",
                    [1, 2, 3, float("inf")],
                    [True, 1, 2, 3],
                    [4, 5, 9, 10],
                ]
            },
            "high": {"rois": SCRIPT, "nu": SCRIPT, "base_color": SCRIPT},
        },
        "timings_s": SCRIPT,
        "warnings": SCRIPT,
    }
    images = {k: "t.png" for k in ("input", "low", "high", "low_map", "high_map", "rotated")}
    text = render_page(
        [Row(name=SCRIPT, sidecar=Path("x.json"), data=data, images=images)],
        [{"files": SCRIPT}, SCRIPT],
        title=SCRIPT,
        rotate=ATTRIBUTE,
    )
    tags = _Tags(text).tags
    assert [t for t, _ in tags].count("script") == 2
    assert not [(t, a) for t, a in tags for name in a if name.startswith("on")]
    assert [t for t, _ in tags].count("svg") == 1 and 'class="disk"' not in text
    rects = [a for t, a in tags if t == "rect"]
    assert rects == [{"x": "4.0", "y": "5.0", "width": "5.0", "height": "5.0", "class": "roi-low"}]
    data["disk"] = {"cx": 20, "cy": 20.5, "r": 19.5}
    circles = [
        a
        for t, a in _Tags(
            render_page([Row(name="n", sidecar=Path("x.json"), data=data, images=images)], [], title="t")
        ).tags
        if t == "circle"
    ]
    assert circles == [{"cx": "20.0", "cy": "20.5", "r": "19.5", "class": "disk"}]


def test_page_writer_does_not_follow_a_planted_symlink(ctx, tmp_path):
    out = make_library(tmp_path, count=1)
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    page = tmp_path / "report.html"
    (tmp_path / ".report.html.tmp").symlink_to(victim)  # the old fixed temporary name
    write_html_report(ctx, out, page, thumb=32)
    assert victim.read_text() == "precious"
    assert page.is_file() and not page.is_symlink() and "<tr data-name=" in page.read_text()
    assert (tmp_path / ".report.html.tmp").is_symlink()  # left alone, not written through
    assert not [
        p for p in tmp_path.iterdir() if p.name.startswith(".report.html.") and p.name != ".report.html.tmp"
    ]
    # a symlink at the page itself is replaced, not written through
    page.unlink()
    page.symlink_to(victim)
    write_html_report(ctx, out, page, thumb=32)
    assert victim.read_text() == "precious" and not page.is_symlink()


def test_page_writer_removes_its_temporary_file_on_failure(ctx, tmp_path, monkeypatch):
    import os

    out = make_library(tmp_path, count=1)

    real = os.replace

    def refuse(src, dst):  # the page's rename fails, the thumbnails' do not
        if str(dst).endswith(".html"):
            raise OSError("disk full")
        return real(src, dst)

    monkeypatch.setattr(os, "replace", refuse)
    with pytest.raises(OSError, match="disk full"):
        write_html_report(ctx, out, tmp_path / "report.html", thumb=32, embed=True)
    monkeypatch.undo()
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".report")]
    assert not (tmp_path / "report.html").exists()


# ----------------------------------------------------------------------------- safe to share


def _input_src(text: str) -> str | None:
    m = re.search(r'<img src="([^"]+)"[^>]*alt="input"', text)
    return m.group(1) if m else None


def test_a_shareable_page_holds_no_absolute_local_path(ctx, tmp_path):
    out = make_library(tmp_path, count=2)
    run = json.loads((out / "run.json").read_text())
    run["files"][0].update(
        source=str(tmp_path / "lib" / "broken.png"), reason=f"{tmp_path}/lib/broken.png: bad"
    )
    (out / "run.json").write_text(json.dumps(run))
    text = write_html_report(ctx, out, tmp_path / "report.html", thumb=THUMB).read_text()
    assert str(tmp_path) not in text and "/tmp/" not in text
    assert "in0.png" in text and "broken.png" in text  # the names stay: cut to the file name
    asked = write_html_report(ctx, out, tmp_path / "full.html", thumb=THUMB, absolute_paths=True).read_text()
    assert str(tmp_path / "in0.png") in asked and str(tmp_path / "lib" / "broken.png") in asked


def test_a_hostile_sidecar_cannot_embed_an_arbitrary_local_image(ctx, tmp_path):
    out = make_library(tmp_path, count=1)
    private = tmp_path / "private" / "secret.png"
    private.parent.mkdir()
    write_image(private, np.full((40, 40, 3), 0.9, np.float32))
    sidecar = json.loads((out / "m0.json").read_text())
    sidecar["source"]["path"] = str(private)  # its hash is still the converted input's
    (out / "m0.json").write_text(json.dumps(sidecar))
    text = write_html_report(ctx, out, tmp_path / "report.html", thumb=THUMB, embed=True).read_text()
    assert _input_src(text) is None and "outside the output folder" in text
    # The file that was converted (its sha256 matches), or a file under the output folder, is shown.
    sidecar["source"]["path"] = str(tmp_path / "in0.png")
    (out / "m0.json").write_text(json.dumps(sidecar))
    text = write_html_report(ctx, out, tmp_path / "report.html", thumb=THUMB, embed=True).read_text()
    assert _input_src(text) is not None
    inside = out / "inputs" / "m0.png"
    inside.parent.mkdir()
    write_image(inside, np.full((40, 40, 3), 0.5, np.float32))
    sidecar["source"].update(path=str(inside), sha256="f" * 64)
    (out / "m0.json").write_text(json.dumps(sidecar))
    text = write_html_report(ctx, out, tmp_path / "report.html", thumb=THUMB, embed=True).read_text()
    assert _input_src(text) is not None


@pytest.mark.parametrize("name", ["a#b", "c?d", "e%41f", "g h"])
def test_thumbnails_work_for_names_with_url_characters(ctx, tmp_path, name):
    from urllib.parse import unquote

    out = make_library(tmp_path, count=1)
    for suffix in (".json", ".low.exr", ".high.exr"):
        (out / f"m0{suffix}").rename(out / f"{name}{suffix}")
    sidecar = json.loads((out / f"{name}.json").read_text())
    for c in ("low", "high"):
        sidecar["components"][c]["file"] = f"{name}.{c}.exr"
    (out / f"{name}.json").write_text(json.dumps(sidecar))
    text = write_html_report(ctx, out, tmp_path / "report.html", thumb=THUMB).read_text()
    srcs = re.findall(r'<img src="([^"]+)"', text)
    assert len(srcs) == 6
    for src in srcs:
        assert "#" not in src and "?" not in src
        assert (tmp_path / unquote(src)).is_file(), src  # the URL, decoded as a browser does, is the file


def test_the_header_gives_the_runs_wall_time_not_the_sum_of_file_times(ctx, tmp_path):
    out = make_library(tmp_path, count=2)
    for k in range(2):
        path = out / ("sub" if k == 2 else "") / f"m{k}.json"
        sidecar = json.loads(path.read_text())
        sidecar["timings_s"] = {"total": 30.0}  # two workers, 30 s each, side by side
        path.write_text(json.dumps(sidecar))
    run = json.loads((out / "run.json").read_text())
    run["totals"] = {"seconds": 31.0}
    (out / "run.json").write_text(json.dumps(run))
    text = write_html_report(ctx, out, tmp_path / "report.html", thumb=THUMB).read_text()
    assert "run time 31.0 s" in text and "60.0" not in text
    (out / "run.json").unlink()
    text = write_html_report(ctx, out, tmp_path / "report.html", thumb=THUMB).read_text()
    assert "60.0 s of conversion summed over files" in text
