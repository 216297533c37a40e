"""Quality verdicts through the batch: sidecar schema, summary, log lines, run report, page.

The sidecars here are made by hand (the conversion is a stand-in), so these
tests check the plumbing of the ``quality`` field, not how the pipeline
judges a MatCap.
"""

from __future__ import annotations

import io
import json
import logging
import re
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from click.testing import CliRunner
from helpers import component_entry

from clmatcap import __version__
from clmatcap.batch import executors, worker
from clmatcap.batch.runner import Job, build_report, run_batch, sha256_file, summary_table
from clmatcap.batch.worker import converted_result
from clmatcap.cli.main import main
from clmatcap.edit.appearance import Appearance, Layer
from clmatcap.export.report import write_html_report
from clmatcap.format.sidecar import (
    normal_quality,
    quality_line,
    quality_of,
    renewed,
    report_schema,
    schema,
    write_json_atomic,
    write_set,
)
from clmatcap.io.images import write_exr, write_image

RIM = {"code": "dark_rim_excluded", "hint": "a dark rim band of 3 px was left out of the erosion and filled"}
FLAT = {"code": "flat_high", "hint": "the high component holds nothing above the noise"}
SPREAD = {"code": "wide_lobe", "hint": "the highlight lobe is wider than the window"}

#: Per input name: the low and high component qualities its stand-in sidecar gets (None: no quality field).
QUALITIES = {
    "ok.png": ({"verdict": "ok", "reasons": []}, {"verdict": "ok", "reasons": []}),
    "rim.png": ({"verdict": "suspect", "reasons": [RIM]}, {"verdict": "ok", "reasons": []}),
    "flat.png": ({"verdict": "suspect", "reasons": [RIM]}, {"verdict": "degenerate", "reasons": [FLAT]}),
    "old.png": (None, None),
}


def top_level(low, high):
    """The sidecar's top-level quality as decompose writes it: the worst verdict, codes prefixed."""
    order = ["ok", "suspect", "degenerate"]
    return {
        "verdict": max(low["verdict"], high["verdict"], key=order.index),
        "reasons": [
            {"code": f"{name}:{r['code']}", "hint": r["hint"]}
            for name, q in (("low", low), ("high", high))
            for r in q["reasons"]
        ],
    }


def make_sidecar(source: Path, settings: dict, stem: str, low=None, high=None) -> dict:
    """A schema-valid sidecar for ``source``, with the given component qualities (None: no field)."""

    def component(name, quality):
        entry = component_entry(name, stem, rois=[[0, 0, 4, 4]], warnings=[])
        if quality is not None:
            entry["quality"] = quality
        return entry

    data = {
        "schema": "clmatcap.decomposition/1",
        "source": {
            "path": str(source),
            "sha256": sha256_file(source),
            "width": 8,
            "height": 8,
            "colorspace": "srgb",
        },
        "disk": {"cx": 4.0, "cy": 4.0, "r": 4.0, "origin": "inscribed"},
        "paraboloid": {
            "size": 16,
            "width": 32,
            "height": 16,
            "layout": "dual-paraboloid front-left back-right",
        },
        "components": {"low": component("low", low), "high": component("high", high)},
        "tool": {"name": "clmatcap", "version": __version__},
        "device": "stand-in device",
        "settings": settings,
        "timings_s": {"total": 0.01},
        "warnings": [],
    }
    if low is not None and high is not None:
        data["quality"] = top_level(low, high)
    return data


def fake_convert(task):
    """A stand-in for worker.convert_task: writes the three outputs (the sidecar last), no pipeline."""
    name = Path(task.source).name
    if name == "bad.png":
        return {"status": "failed", "reason": "cannot read image: not a PNG file"}
    out = Path(task.outdir)
    out.mkdir(parents=True, exist_ok=True)
    settings = json.loads(json.dumps(task.settings.as_dict()))
    sidecar = renewed(make_sidecar(Path(task.source), settings, task.stem, *QUALITIES[name]), 16)
    # A real, tiny set (maps with the sidecar's identity), so that the rerun's skip check accepts it.
    maps = {c: np.full((16, 32, 3), 0.5, np.float32) for c in ("low", "high")}
    write_set(out, task.stem, sidecar, maps, write_exr)
    jsonschema.validate(sidecar, schema())
    return converted_result(sidecar)


@pytest.fixture
def library(tmp_path, monkeypatch):
    """Five inputs (one that fails) and the stand-in conversion in place of the pipeline."""
    monkeypatch.setattr(worker, "convert_task", fake_convert)
    lib = tmp_path / "lib"
    lib.mkdir()
    for name in [*QUALITIES, "bad.png"]:
        (lib / name).write_bytes(name.encode())
    return lib


def convert(*args):
    return CliRunner().invoke(main, ["convert", *map(str, args)])


# ----------------------------------------------------------------------------- the field itself


def test_sidecar_schema_takes_quality_and_old_sidecars_stay_valid(tmp_path):
    src = tmp_path / "a.png"
    src.write_bytes(b"a")
    good = make_sidecar(src, {}, "a", *QUALITIES["flat.png"])
    jsonschema.validate(good, schema())
    jsonschema.validate(make_sidecar(src, {}, "a"), schema())  # no quality anywhere: an older sidecar
    for broken in (
        {"verdict": "bad", "reasons": []},
        {"verdict": "ok", "reasons": [{"code": "x"}]},
        {"verdict": "ok", "reasons": [{"code": 1, "hint": "h"}]},
        {"reasons": []},
    ):
        for where in ("top", "low"):
            data = json.loads(json.dumps(good))
            if where == "top":
                data["quality"] = broken
            else:
                data["components"]["low"]["quality"] = broken
            with pytest.raises(jsonschema.ValidationError):
                jsonschema.validate(data, schema())


def test_quality_of_reads_old_partial_and_odd_sidecars():
    assert quality_of({}) == {"verdict": "ok", "reasons": []}
    assert quality_of({"components": {"low": {}, "high": {}}}) == {"verdict": "ok", "reasons": []}
    low, high = QUALITIES["flat.png"]
    # no top level: derived from the components, as decompose writes it
    assert quality_of({"components": {"low": {"quality": low}, "high": {"quality": high}}}) == top_level(
        low, high
    )
    assert quality_of({"quality": top_level(low, high)})["verdict"] == "degenerate"
    # a verdict this version does not know is not passed off as ok
    odd = quality_of({"quality": {"verdict": "great", "reasons": "not a list"}})
    assert odd["verdict"] == "suspect" and [r["code"] for r in odd["reasons"]] == ["unknown_verdict"]
    assert normal_quality({"verdict": "ok", "reasons": [{"code": 3}, "x", {"hint": "no code"}]}) == {
        "verdict": "ok",
        "reasons": [{"code": "3", "hint": "3"}],
    }
    assert quality_line(top_level(low, high)) == f"degenerate: low: {RIM['hint']}; high: {FLAT['hint']}"
    assert (
        quality_line({"verdict": "suspect", "reasons": [{"code": "x", "hint": "two\nlines\x1b[2J"}]})
        == "suspect: two lines [2J"
    )
    # a hint that already names its component (decompose.quality.combine writes them so): not prefixed twice
    assert (
        quality_line({"verdict": "suspect", "reasons": [{"code": "low:x", "hint": "low: dark rim"}]})
        == "suspect: low: dark rim"
    )


# ----------------------------------------------------------------------------- the batch


def test_summary_lines_and_report_count_suspect_and_degenerate_files(library, tmp_path):
    out, report_path = tmp_path / "out", tmp_path / "run.json"
    first = convert(library, "-o", out, "-j", 1, "--report", report_path)
    assert first.exit_code == 1, first.output  # bad.png failed
    last = first.stdout.strip().splitlines()[-1]
    assert last == "converted 4 (1 suspect, 1 degenerate), skipped 0, failed 1"
    rim, flat = library / "rim.png", library / "flat.png"
    # one line per flagged file, in the summary and in the log, at the default verbosity
    assert f"  {rim}: suspect: low: {RIM['hint']}" in first.stdout.splitlines()
    assert f"  {flat}: degenerate: low: {RIM['hint']}; high: {FLAT['hint']}" in first.stdout.splitlines()
    assert f"INFO clmatcap.batch.runner: {rim}: suspect: low: {RIM['hint']}" in first.stderr
    assert (
        f"WARNING clmatcap.batch.runner: {flat}: degenerate: low: {RIM['hint']}; high: {FLAT['hint']}"
        in first.stderr
    )
    assert "ok.png: " not in first.stdout and "old.png: " not in first.stdout

    report = json.loads(report_path.read_text())
    jsonschema.validate(report, report_schema())
    totals = report["totals"]
    assert (totals["converted"], totals["failed"], totals["suspect"], totals["degenerate"]) == (4, 1, 1, 1)
    files = {Path(f["source"]).name: f for f in report["files"]}
    assert files["flat.png"]["quality"] == top_level(*QUALITIES["flat.png"])
    assert files["rim.png"]["quality"]["verdict"] == "suspect"
    assert files["old.png"]["quality"] == {"verdict": "ok", "reasons": []}  # a sidecar without the field
    assert files["bad.png"]["quality"] is None

    # A rerun skips every file and reads the verdicts from the sidecars it finds.
    again = convert(library, "-o", out, "-j", 1, "--json")
    report = json.loads(again.stdout)
    jsonschema.validate(report, report_schema())
    totals = report["totals"]
    assert (totals["converted"], totals["skipped"], totals["suspect"], totals["degenerate"]) == (0, 4, 1, 1)
    assert {Path(f["source"]).name: f["quality"] for f in report["files"]}["flat.png"][
        "verdict"
    ] == "degenerate"
    assert f"{rim}: suspect: low: {RIM['hint']}" in again.stderr
    assert (
        summary_table(report).splitlines()[-1] == "converted 0, skipped 4 (1 suspect, 1 degenerate), failed 1"
    )


def test_quiet_shows_failures_and_degenerate_files_only(library, tmp_path):
    out = tmp_path / "out"
    quiet = convert(library, "-o", out, "-j", 1, "-q")
    assert quiet.exit_code == 1 and quiet.stdout == ""
    assert "bad.png" in quiet.stderr
    assert f"{library / 'flat.png'}: degenerate: low: {RIM['hint']}; high: {FLAT['hint']}" in quiet.stderr
    assert "rim.png" not in quiet.stderr and ": suspect:" not in quiet.stderr
    again = convert(
        library, "-o", out, "-j", 1, "-q"
    )  # skipped files: the same lines, read from the sidecars
    assert again.stdout == "" and "flat.png: degenerate" in again.stderr and "rim.png" not in again.stderr


@pytest.mark.parametrize("terminal", [True, False])
def test_flagged_lines_show_beside_the_progress_bar(library, tmp_path, terminal):
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    from clmatcap.decompose.pipeline import Settings

    jobs = [
        Job(index=i, source=library / n, outdir=tmp_path / "out", stem=Path(n).stem, settings=Settings())
        for i, n in enumerate(["flat.png", "ok.png", "rim.png"])
    ]
    stream = Terminal() if terminal else io.StringIO()
    handler = logging.StreamHandler(stream)
    handler.setFormatter(logging.Formatter("%(levelname)s %(message)s"))
    root = logging.getLogger("clmatcap")
    saved = root.handlers[:], root.level, root.propagate
    root.handlers[:], root.propagate = [handler], False
    root.setLevel(logging.INFO)
    try:
        report = run_batch(jobs, lambda n: executors.InProcessExecutor(), stream=stream)
    finally:
        root.handlers[:], root.propagate = saved[0], saved[2]
        root.setLevel(saved[1])
    text = stream.getvalue()
    assert f"WARNING {library / 'flat.png'}: degenerate: low: {RIM['hint']}; high: {FLAT['hint']}" in text
    assert f"INFO {library / 'rim.png'}: suspect: low: {RIM['hint']}" in text
    assert ("[1/3] converted" in text) is not terminal  # per-file lines give way to the bar; these do not
    assert (report["totals"]["suspect"], report["totals"]["degenerate"]) == (1, 1)


def test_build_report_counts_only_files_with_a_verdict(tmp_path):
    from clmatcap.batch.runner import Outcome

    def job(i):
        return Job(index=i, source=tmp_path / f"{i}.png", outdir=tmp_path, stem=str(i), settings=None)

    suspect = {"verdict": "suspect", "reasons": [{"code": "low:x", "hint": "h"}]}
    outcomes = [
        Outcome(job(0), "converted", quality=suspect),
        Outcome(job(1), "skipped", "up to date", quality={"verdict": "degenerate", "reasons": []}),
        Outcome(job(2), "skipped", "told so"),
        Outcome(job(3), "failed", "broken"),
        Outcome(job(4), "not_started", "interrupted"),
    ]
    report = build_report(
        outcomes, seconds=1.0, interrupted=True, executor={"kind": "none"}, output=str(tmp_path)
    )
    jsonschema.validate(report, report_schema())
    assert (report["totals"]["suspect"], report["totals"]["degenerate"]) == (1, 1)
    assert [f["quality"] for f in report["files"]][2:] == [None, None, None]
    table = summary_table(report)
    assert table.splitlines()[-1] == (
        "converted 1 (1 suspect), skipped 2 (1 degenerate), failed 1, not started 1"
    )
    assert f"  {tmp_path / '1.png'}: degenerate: no reason given" in table.splitlines()


def test_the_real_conversion_passes_the_sidecars_quality_on(tmp_path, monkeypatch):
    """convert_task reads the verdict from the sidecar that write_outputs wrote (patched in here)."""
    from clmatcap.decompose import pipeline as decompose
    from clmatcap.validation.bench import write_case

    real = decompose.write_outputs

    def write_outputs(dec, outdir, stem, **kw):
        sidecar = real(dec, outdir, stem, **kw)
        low, high = QUALITIES["rim.png"]
        sidecar["components"]["low"]["quality"], sidecar["components"]["high"]["quality"] = low, high
        sidecar["quality"] = top_level(low, high)
        write_json_atomic(Path(outdir) / f"{stem}.json", sidecar)
        return sidecar

    monkeypatch.setattr(decompose, "write_outputs", write_outputs)
    src = write_case("smooth", 48, tmp_path / "in")
    result = convert(src, "-o", tmp_path / "out", "-j", 1, "--size", 16, "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    jsonschema.validate(report, report_schema())
    assert report["totals"]["suspect"] == 1 and report["files"][0]["quality"] == top_level(
        *QUALITIES["rim.png"]
    )
    jsonschema.validate(json.loads((tmp_path / "out" / f"{src.stem}.json").read_text()), schema())
    assert f"{src}: suspect: low: {RIM['hint']}" in result.stderr


# ----------------------------------------------------------------------------- the page


def lobe_map(size, floor):
    from clmatcap.conventions import paraboloid_directions

    lobe = np.exp((paraboloid_directions(size) @ np.array([0.0, 0.6, 0.8]) - 1.0) / 0.3)
    return (floor + lobe[..., None] * np.array([1.0, 0.9, 0.8])).astype(np.float32)


def test_page_shows_verdict_badges_hints_counts_and_sorts_by_verdict(ctx, tmp_path):
    out = tmp_path / "out"
    src = tmp_path / "in.png"
    write_image(src, np.full((24, 24, 3), 0.3, np.float32))
    for stem, name in (("a", "flat.png"), ("b", "ok.png"), ("c", "rim.png"), ("d", "old.png")):
        low_q, high_q = QUALITIES[name]
        components = {
            "low": {"quality": low_q} if low_q else {},
            "high": {"quality": high_q} if high_q else {},
        }
        sidecar = {
            "source": {"path": str(src), "sha256": "0" * 64, "width": 24, "height": 24, "colorspace": "srgb"},
            "components": components,
        }
        if low_q:
            sidecar["quality"] = top_level(low_q, high_q)
        if stem == "c":
            del sidecar["quality"]  # components only: the page derives the top level
        Appearance(
            low=Layer("low", lobe_map(8, 0.1), (0.5, 0.4, 0.3), 0.2, 0.6),
            high=Layer("high", lobe_map(8, 0.0), (0.5, 0.5, 0.5), 0.01, 0.99),
            sidecar=sidecar,
        ).save(out, stem)
        jsonschema.validate(json.loads((out / f"{stem}.json").read_text()), schema())
    text = write_html_report(ctx, out, tmp_path / "report.html", thumb=32).read_text()
    assert "4 MatCap(s), 1 suspect, 1 degenerate" in text
    assert re.findall(r'data-verdict="(\d)"', text) == ["2", "0", "1", "0"]  # rows in name order
    badges = re.findall(r'<span class="badge (\w+)">(\w+)</span>', text)
    assert badges == [("degenerate", "degenerate"), ("ok", "ok"), ("suspect", "suspect"), ("ok", "ok")]
    assert f'<li title="high:flat_high">high: {FLAT["hint"]}</li>' in text
    assert f'<li title="low:dark_rim_excluded">low: {RIM["hint"]}</li>' in text
    assert '<button data-key="verdict" data-first="desc">quality</button>' in text
