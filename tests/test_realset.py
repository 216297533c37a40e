"""The real sample MatCaps (../shared/matcaps): every one converts, and the
opening's split of Blender's layered EXRs is compared with the artist's (Fig. 8).

Skipped, with the reason, when the folder is not beside the checkout.
"""

from __future__ import annotations

import json

import jsonschema
import numpy as np
import pytest
from click.testing import CliRunner

from clmatcap.cli.main import main
from clmatcap.conventions import disk_mask
from clmatcap.decompose.separate import separate
from clmatcap.format.sidecar import report_schema, schema
from clmatcap.io.images import read_exr, read_matcap

pytestmark = pytest.mark.realset

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".exr", ".hdr", ".tif", ".tiff"}


@pytest.fixture(scope="module")
def converted(real_matcaps, tmp_path_factory):
    out = tmp_path_factory.mktemp("real")
    report = out / "report.json"
    result = CliRunner().invoke(
        main,
        ["-q", "convert", str(real_matcaps), "-o", str(out), "--jobs", "2", "--report", str(report)],
        catch_exceptions=False,
    )
    return out, result, json.loads(report.read_text())


def test_every_real_matcap_converts(real_matcaps, converted):
    out, result, report = converted
    inputs = sorted(p for p in real_matcaps.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    assert len(inputs) == 46
    assert result.exit_code == 0, result.output
    jsonschema.validate(report, report_schema())
    failed = [f for f in report["files"] if f["status"] != "converted"]
    assert not failed, failed
    validator = jsonschema.Draft202012Validator(schema())
    index = {e["file"]: e for e in json.loads((real_matcaps / "index.json").read_text())}
    for path in inputs:
        sidecar = json.loads((out / f"{path.stem}.json").read_text())
        validator.validate(sidecar)
        assert sidecar["source"]["sha256"] == index[path.name]["sha256"]
        size = sidecar["paraboloid"]["size"]
        for name in ("low", "high"):
            comp = sidecar["components"][name]
            pixels, attrs = read_exr(out / comp["file"])
            assert pixels.shape == (size, 2 * size, 3)
            assert np.isfinite(pixels).all() and pixels.min() >= 0
            assert attrs["clmatcap:component"] == name
            assert 0.0 <= comp["mu"] <= 1.0 and comp["nu"] > 0


def test_blender_layers_are_taken_as_the_components(real_matcaps, converted):
    out, _, _ = converted
    layered = [
        p for p in sorted(real_matcaps.glob("blender53_*.exr")) if p.stem != "blender53_check_normal_plus_y"
    ]
    assert len(layered) == 14
    for path in layered:
        sidecar = json.loads((out / f"{path.stem}.json").read_text())
        assert sidecar["source"]["layers"] is True
        assert {c["origin"] for c in sidecar["components"].values()} == {"layer"}
    plain = json.loads((out / "blender53_check_normal_plus_y.json").read_text())
    assert plain["components"]["low"]["origin"] == "opening"


def test_opening_split_against_the_artists_split(ctx, real_matcaps, record_property):
    """Fig. 8: the opening of diffuse + specular against Blender's own layers.

    By construction both splits add up to the same image; where they differ
    is how much smooth light each calls low-frequency.  The differences are
    recorded (junit properties) and must stay where they were measured.
    """
    rows = {}
    for path in sorted(real_matcaps.glob("blender53_*.exr")):
        matcap = read_matcap(path)
        if matcap.layers is None:
            continue
        rgb, (diffuse, specular) = matcap.nonnegative()
        split = separate(ctx, rgb, matcap.disk)
        mask = disk_mask(matcap.disk)
        total = float(rgb[mask].sum())
        np.testing.assert_allclose(split.low[mask] + split.high[mask], rgb[mask], rtol=1e-6, atol=1e-6)
        rows[path.stem] = {
            "artist_low_share": float(diffuse[mask].sum()) / total,
            "opening_low_share": float(split.low[mask].sum()) / total,
            "relative_l1": float(np.abs(split.low[mask] - diffuse[mask]).sum()) / total,
        }
    record_property("fig8_comparison", json.dumps(rows))
    assert len(rows) == 14
    l1 = sorted(r["relative_l1"] for r in rows.values())
    # measured: median 0.24, the banded toon diffuse (not low-frequency at all) 0.89
    assert np.median(l1) < 0.3
    # soft diffuse layers are recovered closely
    for stem in ("blender53_clay_studio", "blender53_red_wax", "blender53_resin"):
        assert rows[stem]["relative_l1"] < 0.12, (stem, rows[stem])


def test_bake_envmap_and_report_work_on_every_real_matcap(ctx, converted, tmp_path):
    """Issue 5 on the whole sample set: a rotated PNG bake, a Blender EXR, a lat-long map, the report."""
    import OpenImageIO as oiio

    from clmatcap.edit.appearance import Appearance
    from clmatcap.export.bake import bake
    from clmatcap.export.envmap import envmap
    from clmatcap.export.report import write_html_report

    out, _, _ = converted
    sidecars = [p for p in sorted(out.glob("*.json")) if p.name != "report.json"]
    assert len(sidecars) == 46
    for sidecar in sidecars:
        app = Appearance.load(sidecar)
        png = bake(
            ctx,
            app,
            tmp_path / f"{sidecar.stem}.png",
            size=96,
            edits=[{"op": "rotate", "axis": "y", "degrees": 60}],
        )
        spec = oiio.ImageInput.open(str(png))
        assert spec is not None and spec.spec().nchannels == 4 and spec.spec().width == 96
        spec.close()
        exr = bake(ctx, app, tmp_path / f"{sidecar.stem}.exr", size=96)
        pixels, attrs = read_exr(exr)
        assert attrs["channels"][:3] == ["diffuse.R", "diffuse.G", "diffuse.B"]
        assert "specular.R" in attrs["channels"] and np.isfinite(pixels).all()
        latlong = envmap(ctx, app, tmp_path / f"{sidecar.stem}.latlong.exr", width=128)
        pixels, attrs = read_exr(latlong)
        assert pixels.shape == (64, 128, 3) and np.isfinite(pixels).all() and pixels.min() >= 0
        assert attrs["clmatcap:envmap"] == "latlong"
    page = write_html_report(ctx, out, tmp_path / "report.html", thumb=48)
    html = page.read_text(encoding="utf-8")
    assert html.count("<tr data-name=") == 46


#: The sample files whose base is plainly not black, yet whose low component the
#: paper's literal opening empties (dark rims, outlines, black margins, specks).
NON_BLACK_BASES = (
    "plasticity_toon",
    "plasticity_ceramic_dark",
    "wf_lcap_rubber_gloss_08",
    "wf_lcap_rubber_gloss_12",
    "wf_lcap_shaded_skin_tan_v2_typeA",
    "wf_mcap_shaded_skin_tan_v2_typeA",
)


def test_no_plainly_non_black_base_loses_its_low_component(converted):
    out, _, _ = converted
    for stem in NON_BLACK_BASES:
        sidecar = json.loads((out / f"{stem}.json").read_text())
        low = sidecar["components"]["low"]
        assert max(low["base_color"]) > 0.005, (stem, low["base_color"])
        assert sidecar["quality"]["verdict"] != "degenerate", (stem, sidecar["quality"])
    # Any empty low component left is said, with the input's black base as its reason.
    for path in out.glob("*.json"):
        if path.name == "report.json":
            continue
        sidecar = json.loads(path.read_text())
        if max(sidecar["components"]["low"]["base_color"]) <= 1e-6:
            codes = [r["code"] for r in sidecar["quality"]["reasons"]]
            assert "low:black_base" in codes or sidecar["quality"]["verdict"] == "degenerate", (
                path.name,
                codes,
            )


def test_every_suspect_or_degenerate_result_is_counted(converted):
    out, result, report = converted
    verdicts = {}
    for path in out.glob("*.json"):
        if path.name != "report.json":
            verdicts[path.stem] = json.loads(path.read_text())["quality"]["verdict"]
    assert report["totals"]["suspect"] == sum(v == "suspect" for v in verdicts.values())
    assert report["totals"]["degenerate"] == sum(v == "degenerate" for v in verdicts.values())
    listed = sorted(e["quality"]["verdict"] for e in report["files"])
    assert listed == sorted(verdicts.values())


def test_identity_renders_reproduce_the_real_matcaps(ctx, real_matcaps, converted):
    """Rendering each decomposition unedited at its input's disk gives the input back.

    Two files stay below 40 dB, as on the paper's literal opening: the overlay of
    vertical stripes (not a lit sphere) and the glass-like rubber gloss 04.
    """
    from clmatcap.edit.appearance import Appearance
    from clmatcap.edit.render import render_sphere
    from clmatcap.validation.groundtruth import inner_disk, psnr_srgb

    out, _, _ = converted
    known_low = {"plasticity_reflection_check_vertical": 18.0, "wf_lcap_rubber_gloss_04": 29.0}
    for path in sorted(real_matcaps.iterdir()):
        if path.suffix.lower() not in IMAGE_SUFFIXES:
            continue
        sidecar = out / f"{path.stem}.json"
        colorspace = json.loads(sidecar.read_text())["source"]["colorspace"]
        matcap = read_matcap(path, colorspace="linear" if colorspace == "linear" else "auto")
        app = Appearance.load(sidecar)
        render = render_sphere(ctx, app, disk=matcap.disk)
        db = psnr_srgb(render, matcap.rgb, inner_disk(matcap.disk))
        assert db >= known_low.get(path.stem, 40.0), (path.stem, db)
