"""Job manifests: loading, defaults, per-file overrides, globs, and errors that name the line."""

from __future__ import annotations

import glob
import json
import os
from pathlib import Path

import pytest
from click.testing import CliRunner

from clmatcap.batch.manifest import ManifestError, glob_regex, key_line, load_manifest, normalise
from clmatcap.batch.runner import InProcessExecutor, discover, plan_jobs, run_batch
from clmatcap.cli.main import main
from clmatcap.decompose.pipeline import Settings

REPO = Path(__file__).resolve().parent.parent
MANIFESTS = REPO / "manifests"


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


GOOD = """\
description = "a test job"
output = "out"
inputs = ["lib", "extra/*.exr"]
exclude = ["lib/skipme/**"]

[defaults]
paraboloid_size = 32
opening = "reference"
colorspace = "srgb"
keep_layers = true

[[file]]
path = "lib/**/gold*.png"
disk = [30, 31, 29.5]
rois_low = [[1, 2, 30, 40]]

[[file]]
path = ["lib/a/silver.png", "extra/x.exr"]
colorspace = "linear"
paraboloid_size = 16

[[file]]
path = "lib/a/silver.png"
skip = true
note = "known bad"
"""


def test_defaults_overrides_and_paths_relative_to_the_manifest(tmp_path):
    m = load_manifest(write(tmp_path / "jobs" / "job.toml", GOOD))
    base = tmp_path / "jobs"
    assert m.description == "a test job"
    assert m.output == base / "out"
    assert [p for p, _ in m.inputs] == [str(base / "lib"), str(base / "extra" / "*.exr")]
    assert m.defaults == {"paraboloid_size": 32, "opening": "reference", "colorspace": "srgb"}
    assert m.keep_layers is True
    assert [r.line for r in m.rules] == [12, 17, 22]

    start = Settings(**m.defaults)
    gold, skip, note = m.settings_for(base / "lib" / "deep" / "er" / "gold_2.png", start)
    assert gold == Settings(
        paraboloid_size=32,
        opening="reference",
        colorspace="srgb",
        disk=(30.0, 31.0, 29.5),
        rois_low=((1, 2, 30, 40),),
    )
    assert (skip, note) == (False, None)
    silver, skip, note = m.settings_for(base / "lib" / "a" / "silver.png", start)
    assert (silver.colorspace, silver.paraboloid_size, silver.opening) == ("linear", 16, "reference")
    assert (skip, note) == (True, "known bad")
    plain, skip, _ = m.settings_for(base / "lib" / "b" / "copper.png", start)
    assert plain == start and not skip
    # A relative path given from another working directory names the same file.
    rel = os.path.relpath(base / "extra" / "x.exr")
    assert m.settings_for(rel, start)[0].colorspace == "linear"
    assert m.excluded(base / "lib" / "skipme" / "deep" / "q.png")
    assert not m.excluded(base / "lib" / "q.png")


def test_globs_match_what_glob_matches(tmp_path):
    names = [
        "a.png",
        "b.PNG",
        "c.exr",
        "sub/d.png",
        "sub/deeper/e.png",
        "sub/deeper/f.jpg",
        "s1/g.png",
        "s2/h.png",
        "x[1].png",
    ]
    for n in names:
        write(tmp_path / n, "")
    every = [normalise(tmp_path / n) for n in names]
    for pattern in [
        "*.png",
        "**/*.png",
        "sub/**",
        "sub/**/*.png",
        "s?/*.png",
        "s[12]/*.png",
        "s[!1]/*.png",
        "**/deeper/*",
        "*.exr",
        "sub/*.png",
    ]:
        full = normalise(tmp_path / pattern)
        expected = {
            normalise(p) for p in glob.glob(str(tmp_path / pattern), recursive=True) if os.path.isfile(p)
        }
        got = {p for p in every if glob_regex(full).match(p)}
        assert got == expected, pattern


def test_key_line_finds_keys_per_table(tmp_path):
    text = GOOD
    assert key_line(text, None, None, "exclude") == 4
    assert key_line(text, "defaults", None, "opening") == 8
    assert key_line(text, "file", 0, "disk") == 14
    assert key_line(text, "file", 1, "paraboloid_size") == 20
    assert key_line(text, "file", 2, None) == 22
    assert key_line(text, "file", 2, "nothing") == 22  # falls back to the table's header


@pytest.mark.parametrize(
    "text, line, words",
    [
        ('inputs = ["a"]\n[defaults]\nparaboloid_size = \n', 3, "invalid TOML"),
        ('inputs = ["a"]\n[defaults]\nopening = "blocks"\nsize = 64\n', 4, "unknown key 'size'"),
        ('inputs = ["a"]\n[defaults]\nparaboloid_size = "big"\n', 3, "paraboloid_size must be an integer"),
        ('inputs = ["a"]\n[defaults]\nparaboloid_size = 4\n', 3, "within 8..8192"),
        (
            'inputs = ["a"]\n\n[[file]]\npath = "a"\n\n[[file]]\npath = "b"\ncolorspace = "rec2020"\n',
            8,
            "[[file]] #2: colorspace must be one of",
        ),
        ('inputs = ["a"]\n[[file]]\npath = "a"\nrois_high = [[10, 10, 5, 20]]\n', 4, "is empty"),
        ('inputs = ["a"]\n[[file]]\npath = "a"\ndisk = [1, 2]\n', 4, "disk must be [CX, CY, R]"),
        ('inputs = ["a"]\n[[file]]\ncolorspace = "srgb"\n', 2, "needs a `path`"),
        ('inputs = ["a"]\noutputs = "x"\n', 2, "unknown key 'outputs'"),
        ('inputs = ["a"]\n[[file]]\npath = "a"\nskip = "yes"\n', 4, "skip must be true or false"),
    ],
)
def test_bad_manifest_names_the_file_and_line(tmp_path, text, line, words):
    path = write(tmp_path / "bad.toml", text)
    with pytest.raises(ManifestError) as info:
        load_manifest(path)
    message = str(info.value)
    assert message.startswith(f"{path}:{line}: "), message
    assert words in message
    assert "\n" not in message


def test_manifest_without_inputs_is_an_error(tmp_path):
    path = write(tmp_path / "empty.toml", 'output = "x"\n')
    with pytest.raises(ManifestError, match="names no inputs"):
        load_manifest(path)


def test_bad_manifest_on_the_command_line_is_a_usage_error(tmp_path):
    path = write(tmp_path / "bad.toml", 'inputs = ["a"]\n[defaults]\nopenning = "blocks"\n')
    result = CliRunner().invoke(main, ["convert", "--manifest", str(path)])
    assert result.exit_code == 2
    assert result.stderr.strip() == (
        f"clmatcap: error: {path}:3: [defaults]: unknown key 'openning' "
        "(expected one of: paraboloid_size, opening, colorspace, signal, signal_low, "
        "signal_high, separate, disk, rois_low, rois_high, rim_band, working_space, "
        "denoise, keep_layers)"
    )


def test_manifest_run_applies_defaults_overrides_and_globs(tmp_path):
    """A real conversion: globs pick the files, [defaults] and [[file]] reach the sidecars, skip holds."""
    from clmatcap.validation.bench import write_case

    lib = tmp_path / "lib"
    write_case("smooth", 64, lib / "a")  # lib/a/smooth-64.exr
    write_case("sharp-noisy-8-bit", 64, lib / "a" / "b")  # lib/a/b/sharp-noisy-8-bit-64.png
    write_case("constant", 64, lib / "c")  # lib/c/constant-64.exr (skipped)
    write(lib / "a" / "notes.txt", "not an input")
    manifest = write(
        tmp_path / "m" / "job.toml",
        """\
output = "../converted"
inputs = ["../lib/**/*.exr", "../lib/a/b/*.png"]

[defaults]
paraboloid_size = 24

[[file]]
path = "../lib/a/b/*.png"
colorspace = "srgb"
paraboloid_size = 16
rois_high = [[20, 10, 44, 30]]

[[file]]
path = "../lib/c/*"
skip = true
""",
    )
    report_path = tmp_path / "report.json"
    result = CliRunner().invoke(
        main, ["convert", "--manifest", str(manifest), "--jobs", "1", "--report", str(report_path)]
    )
    assert result.exit_code == 0, result.output
    out = tmp_path / "converted"
    exr = json.loads((out / "a" / "smooth-64.json").read_text())
    png = json.loads((out / "sharp-noisy-8-bit-64.json").read_text())
    assert exr["settings"]["paraboloid_size"] == 24 and exr["paraboloid"]["size"] == 24
    assert png["settings"]["paraboloid_size"] == 16 and png["settings"]["colorspace"] == "srgb"
    assert png["settings"]["rois_high"] == [[20, 10, 44, 30]]
    assert png["components"]["high"]["rois"] == [[20, 10, 44, 30]]
    assert not (out / "c").exists()
    report = json.loads(report_path.read_text())
    assert report["manifest"] == str(manifest)
    status = {Path(f["source"]).name: (f["status"], f["reason"]) for f in report["files"]}
    assert status == {
        "smooth-64.exr": ("converted", None),
        "sharp-noisy-8-bit-64.png": ("converted", None),
        "constant-64.exr": ("skipped", "skip = true in job.toml (line 13)"),
    }

    # An explicit option overrides the manifest's defaults, but not a file's own override.
    result = CliRunner().invoke(
        main, ["convert", "--manifest", str(manifest), "--jobs", "1", "--size", "20", "--json"]
    )
    assert result.exit_code == 0, result.output
    files = {Path(f["source"]).name: f["status"] for f in json.loads(result.stdout)["files"]}
    assert files == {
        "smooth-64.exr": "converted",
        "sharp-noisy-8-bit-64.png": "skipped",
        "constant-64.exr": "skipped",
    }
    assert json.loads((out / "a" / "smooth-64.json").read_text())["settings"]["paraboloid_size"] == 20


def test_shipped_manifests_load():
    for path in sorted(MANIFESTS.glob("*.toml")):
        m = load_manifest(path)
        assert m.output is not None, path
    names = {p.name for p in MANIFESTS.glob("*.toml")}
    assert {"builtin.toml", "realset.toml"} <= names


def test_builtin_manifest_end_to_end(tmp_path):
    """The CI conversion job on the generated set: everything converts, and a rerun converts nothing."""
    pytest.importorskip("clmatcap.validation.samples")
    import jsonschema

    from clmatcap.format.sidecar import schema

    args = [
        "convert",
        "--manifest",
        str(MANIFESTS / "builtin.toml"),
        "-o",
        str(tmp_path / "out"),
        "--size",
        "16",
        "--json",
    ]
    first = CliRunner().invoke(main, args)
    assert first.exit_code == 0, first.output
    report = json.loads(first.stdout)
    assert report["totals"]["files"] >= 1
    assert report["totals"]["converted"] == report["totals"]["files"]
    for entry in report["files"]:
        sidecar = json.loads(Path(entry["output"] + ".json").read_text())
        jsonschema.validate(sidecar, schema())
        assert sidecar["paraboloid"]["size"] == 16
    again = CliRunner().invoke(main, args)
    assert again.exit_code == 0, again.output
    totals = json.loads(again.stdout)["totals"]
    assert (totals["converted"], totals["skipped"]) == (0, report["totals"]["files"])


@pytest.mark.realset
def test_realset_manifest_on_a_handful_of_real_files(tmp_path, real_matcaps):
    """The shipped real-set manifest finds the sample files and its overrides reach them.

    Converts four real files (a layered EXR, a linear 16-bit PNG, a JPEG and
    an RGBA PNG with real alpha) at a small paraboloid size; the whole set is
    converted by the CI job and timed in the README.
    """
    m = load_manifest(MANIFESTS / "realset.toml")
    sources = discover([p for p, _ in m.inputs], outdir=tmp_path, exclude=m.excluded)
    names = {s.path.name for s in sources}
    assert len(names) >= 40 and "index.json" not in names and "SOURCES.md" not in names
    assert not any("LICENSES" in s.path.parts for s in sources)
    pick = {
        "blender53_metal_bronze.exr",
        "imp_basic_side.png",
        "polyscope_jade.jpg",
        "plasticity_ceramic_dark.png",
    }
    chosen = [s for s in sources if s.path.name in pick]
    assert len(chosen) == len(pick)
    base = Settings(**{**m.defaults, "paraboloid_size": 32})
    jobs = plan_jobs(chosen, tmp_path, lambda p: m.settings_for(p, base))
    report = run_batch(jobs, lambda n: InProcessExecutor(None), progress=False)
    assert report["totals"]["converted"] == len(pick), report
    imp = json.loads((tmp_path / "imp_basic_side.json").read_text())
    assert imp["settings"]["colorspace"] == "linear" and imp["source"]["colorspace"] == "linear"
