"""``clmatcap bench``: the generated MatCap classes, the timing table and its JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from clmatcap.cli.main import main
from clmatcap.conventions import Disk, disk_mask
from clmatcap.io.images import read_matcap, srgb_encode
from clmatcap.validation import bench
from clmatcap.validation.bench import ART, GENERATED, bench_table, generate, run_bench, write_case


@pytest.mark.parametrize("name", GENERATED)
def test_generated_classes_are_matcaps_of_their_kind(name):
    size = 64
    rgb = generate(name, size)
    mask = disk_mask(Disk.inscribed(size, size))
    assert rgb.shape == (size, size, 3) and rgb.dtype == np.float32
    assert np.all(rgb[~mask] == 0) and np.all(rgb >= 0) and np.isfinite(rgb).all()
    inside = rgb[mask]
    assert np.array_equal(generate(name, size), rgb)  # deterministic
    if name == "constant":
        assert np.all(inside == inside[0])
    elif name == "sharp-noisy-8-bit":
        # Every value is an 8-bit sRGB level, and the noise makes neighbours differ.
        encoded = srgb_encode(inside.astype(np.float64)) * 255.0
        assert np.abs(encoded - np.rint(encoded)).max() < 1e-3
        assert not np.array_equal(generate(name, size, seed=1), rgb)
        assert inside.max() > 0.9 and np.median(inside) < 0.2  # sharp bright highlights on a dark base
    elif name == "pure-diffuse":
        # Lambertian: colour ratios are the albedo's everywhere the sphere is lit.
        lit = inside[inside[:, 0] > 1e-3]
        assert np.allclose(lit[:, 1] / lit[:, 0], 0.45 / 0.8, rtol=1e-5)
    else:
        assert inside.std() > 0.01
        steps = np.abs(np.diff(rgb, axis=1))[mask[:, 1:] & mask[:, :-1]]
        assert steps.max() < 0.1  # smooth: no jumps between neighbours


def test_bad_class_or_size():
    with pytest.raises(ValueError, match="unknown MatCap class"):
        generate("glossy", 64)
    with pytest.raises(ValueError, match="size"):
        generate("smooth", 4)


def test_written_cases_read_back_as_generated(tmp_path):
    png = write_case("sharp-noisy-8-bit", 48, tmp_path)
    exr = write_case("smooth", 48, tmp_path)
    assert png.suffix == ".png" and exr.suffix == ".exr"
    back = read_matcap(png).rgb
    assert np.abs(back - generate("sharp-noisy-8-bit", 48)).max() < 1e-6  # exact 8-bit levels
    back = read_matcap(exr).rgb
    assert np.abs(back - generate("smooth", 48)).max() < 2e-3  # half float


def test_run_bench_medians_and_paper_ratios(ctx, monkeypatch):
    monkeypatch.setattr(
        bench, "PAPER_SECONDS", {48: 2.0}
    )  # pretend the paper timed 48 px, to check the ratio
    result = run_bench(ctx, sizes=[48, 40], classes=["smooth", "constant"], repeats=2, warmup=1)
    assert result["device"] and result["repeats"] == 2 and result["warmup"] == 1
    assert result["fit_helper"] is False  # the suite turns it off (tests/conftest.py)
    assert "without the fit's helper process" in bench_table(result)
    assert [(c["class"], c["width"]) for c in result["cases"]] == [
        ("smooth", 48),
        ("constant", 48),
        ("smooth", 40),
        ("constant", 40),
    ]
    for case in result["cases"]:
        assert len(case["runs_s"]) == 2
        assert case["median_s"]["total"] == pytest.approx(float(np.median(case["runs_s"])), abs=1e-3)
        assert set(case["median_s"]) == set(bench.STAGES)
        if case["width"] == 48:
            assert case["paper_over_ours"] == pytest.approx(2.0 / case["median_s"]["total"], rel=0.01)
        else:
            assert case["paper_s"] is None and case["paper_over_ours"] is None
        if case["width"] == 48:
            ratios = case["paper_over_stage"]
            assert set(ratios) == set(bench.STAGES) and ratios["total"] == case["paper_over_ours"]
            for stage, seconds in case["median_s"].items():
                if seconds > 0:
                    assert ratios[stage] == pytest.approx(2.0 / seconds, rel=0.01)
        else:
            assert case["paper_over_stage"] is None
    table = bench_table(result)
    assert result["device"] in table and "paper/ours" in table and "GeForce GTX 555" in table
    lines = table.splitlines()
    rows = [line for line in lines if line.lstrip().startswith(("48x48", "40x40"))]
    assert len(rows) == 4 and sum("smooth" in row for row in rows) == 2
    for row, case in zip(rows, result["cases"]):
        cells = row.split()
        assert cells[0] == f"{case['width']}x{case['height']}" and cells[1] == case["class"]
        assert [float(c) for c in cells[2:9]] == pytest.approx(
            [case["median_s"][s] for s in bench.STAGES], abs=6e-4
        )
        # paper/ours: the ratio at the paper's (pretended) size, a dash elsewhere
        expected = f"{case['paper_over_ours']:.1f}x" if case["width"] == 48 else "-"
        assert cells[-1] == expected
    # at the paper's sizes a second row gives the paper's time over each stage
    stage_rows = [line for line in lines if "paper/stage" in line]
    assert len(stage_rows) == 2
    ratios = result["cases"][0]["paper_over_stage"]
    assert stage_rows[0].split()[-1] == f"{ratios['total']:.1f}x"
    assert "required 6x" in table and "goal 10x" in table


def test_bench_command(tmp_path):
    path = write_case("pure-diffuse", 40, tmp_path)
    runner = CliRunner()
    result = runner.invoke(
        main, ["bench", "--sizes", "40", "--classes", "constant,pure-diffuse", "--repeats", "1", "--json"]
    )
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert [c["class"] for c in data["cases"]] == ["constant", "pure-diffuse"]
    assert data["paper"] == {"device": "NVIDIA GeForce GTX 555", "seconds": {"400": 2.0, "800": 6.0}}
    result = runner.invoke(main, ["bench", str(path), "--repeats", "1"])
    assert result.exit_code == 0, result.output
    assert "pure-diffuse-40.exr" in result.stdout and "40x40" in result.stdout
    result = runner.invoke(main, ["bench", "--classes", "shiny"])
    assert result.exit_code == 2 and "unknown class shiny" in result.stderr
    result = runner.invoke(main, ["bench", "--sizes", "4OO"])
    assert result.exit_code == 2


def test_rough_clay_is_smooth_and_weakly_glossy():
    size = 96
    rgb = generate("rough-clay", size)
    mask = disk_mask(Disk.inscribed(size, size))
    inside = rgb[mask]
    # warm clay: red over green over blue on every lit pixel, and no sharp highlight anywhere
    lit = inside[inside.sum(axis=1) > 0.05]
    assert (lit[:, 0] > lit[:, 1]).all() and (lit[:, 1] > lit[:, 2]).all()
    assert inside.max() < 0.9
    steps = np.abs(np.diff(rgb, axis=0))[mask[1:, :] & mask[:-1, :]]
    assert steps.max() < 0.05


def test_real_art_classes_are_skipped_with_a_note_when_absent(ctx, tmp_path):
    result = run_bench(ctx, sizes=[32], classes=["constant", ART[0]], repeats=1, warmup=0, art=tmp_path)
    assert [c["class"] for c in result["cases"]] == ["constant"]
    assert len(result["notes"]) == 1 and ART[0] in result["notes"][0] and str(tmp_path) in result["notes"][0]
    assert f"note: skipped {ART[0]}" in bench_table(result)


def test_real_art_classes_are_resampled(ctx, tmp_path, real_matcaps):
    path = write_case("art:polyscope_jade", 48, tmp_path, art=real_matcaps)
    matcap = read_matcap(path)
    assert path.name == "polyscope_jade-48.png" and (matcap.width, matcap.height) == (48, 48)
    assert matcap.rgb.max() > 0.1
    result = run_bench(ctx, sizes=[40], classes=["art:imp_clay_muddy"], repeats=1, warmup=0, art=real_matcaps)
    assert [(c["class"], c["width"]) for c in result["cases"]] == [("art:imp_clay_muddy", 40)]
    assert result["notes"] == [] and "art:imp_clay_muddy" in bench_table(result)
