"""The batch runner: discovery, output naming, skipping, executors, safety under kills, report."""

from __future__ import annotations

import io
import json
import logging
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import jsonschema
import numpy as np
import OpenImageIO as oiio
import pytest
from click.testing import CliRunner
from helpers import STAGES, convert_command

from clmatcap.batch.runner import (
    Job,
    ProcessExecutor,
    Progress,
    discover,
    image_extensions,
    is_image_name,
    plan_jobs,
    remove_stale_temporaries,
    run_jobs,
    summary_table,
)
from clmatcap.cli.main import main
from clmatcap.conventions import Disk, disk_normals
from clmatcap.errors import InputError
from clmatcap.format.integrity import check_set
from clmatcap.format.sidecar import quality_of, report_schema, schema
from clmatcap.io.images import read_exr, srgb_encode, write_image
from clmatcap.validation.bench import generate, write_case

SIZE = 16  # paraboloid half size for the conversions here: small, the maps are not what is tested


# ----------------------------------------------------------------------------- helpers


def touch(path: Path, data: bytes = b"") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


def write_oiio(path: Path, pixels: np.ndarray, fmt: str) -> Path:
    """Write integer pixels as they are (no colour conversion) with OpenImageIO."""
    pixels = np.ascontiguousarray(pixels)
    h, w = pixels.shape[:2]
    channels = 1 if pixels.ndim == 2 else pixels.shape[2]
    path.parent.mkdir(parents=True, exist_ok=True)
    out = oiio.ImageOutput.create(str(path))
    assert out is not None and out.open(str(path), oiio.ImageSpec(w, h, channels, fmt)), oiio.geterror()
    assert out.write_image(pixels), out.geterror()
    out.close()
    return path


def make_mixed_folder(folder: Path) -> dict[str, bool]:
    """Good and bad inputs side by side; returns {file name: expected to convert}."""
    enc = srgb_encode(generate("smooth", 64))
    write_oiio(folder / "good.png", np.rint(enc * 255).astype(np.uint8), "uint8")
    write_oiio(folder / "deep16.png", np.rint(enc * 65535).astype(np.uint16), "uint16")
    _, mask = disk_normals(Disk.inscribed(64, 64))
    write_oiio(folder / "rgba.png", np.rint(np.dstack([enc, mask]) * 255).astype(np.uint8), "uint8")
    # Non-square with a black margin: 96 x 72, the sphere of radius 28 px in the middle.
    n, mask = disk_normals(Disk(48.0, 36.0, 28.0, 96, 72))
    shade = (np.clip(n @ np.array([-0.4, 0.5, 0.77]), 0.0, None) + 0.05)[..., None] * np.array(
        [0.8, 0.5, 0.3]
    )
    shade *= mask[..., None]
    write_oiio(folder / "sub" / "wide.png", np.rint(srgb_encode(shade) * 255).astype(np.uint8), "uint8")
    write_oiio(folder / "sub" / "grey.jpg", np.rint(enc.mean(axis=2) * 255).astype(np.uint8), "uint8")
    data = (folder / "good.png").read_bytes()
    touch(folder / "corrupt.png", data[: len(data) // 2])
    touch(folder / "sub" / "text.png", b"this is a text file, not a PNG\n")
    touch(folder / "empty.png")
    touch(folder / "README.txt", b"not an image: never picked up\n")
    return {
        "good.png": True,
        "deep16.png": True,
        "rgba.png": True,
        "wide.png": True,
        "grey.jpg": True,
        "corrupt.png": False,
        "text.png": False,
        "empty.png": False,
    }


def check_outputs(prefix: Path, size: int = SIZE) -> dict:
    """Both EXRs read back whole, the sidecar validates, the set is consistent; returns the sidecar."""
    sidecar = json.loads(prefix.with_name(prefix.name + ".json").read_text(encoding="utf-8"))
    jsonschema.validate(sidecar, schema())
    check_set(prefix.with_name(prefix.name + ".json"))
    for component in ("low", "high"):
        image, attributes = read_exr(prefix.with_name(f"{prefix.name}.{component}.exr"))
        assert image.shape == (size, 2 * size, 3)
        assert np.isfinite(image).all()
        assert attributes["clmatcap:source_sha256"] == sidecar["source"]["sha256"]
    return sidecar


def temporaries(folder: Path) -> list[Path]:
    return [p for p in folder.rglob(".*") if ".tmp" in p.name]


def convert(*args: str):
    return CliRunner().invoke(main, ["convert", *map(str, args)])


def settings_for_all(settings=None):
    from clmatcap.decompose.pipeline import Settings

    settings = settings or Settings()
    return lambda path: (settings, False, None)


# ----------------------------------------------------------------------------- discovery and naming


def test_image_extensions_are_openimageio_readers():
    exts = image_extensions()
    assert {"png", "jpg", "jpeg", "exr", "hdr", "tif", "tiff"} <= exts
    assert not exts & {"null", "term", "txt", "json"}
    assert is_image_name("GOLD.PNG") and is_image_name("a.Exr") and not is_image_name("notes.txt")
    assert not is_image_name("noextension")


def test_discovery_walks_recursively_and_mirrors_the_tree(tmp_path):
    lib = tmp_path / "lib"
    for name in [
        "top.png",
        "a/b/gold.PNG",
        "a/silver.jpg",
        "a/notes.txt",
        ".hidden/x.png",
        "a/.x.png",
        "done.low.exr",
        "done.high.exr",
        "done.json",
        "done.png",
        "c/scan.exr",
    ]:
        touch(lib / name)
    out = lib / "converted"  # the output folder inside the input tree is not an input
    touch(out / "old.png")
    sources = discover([lib], outdir=out)
    found = sorted((s.path.relative_to(lib).as_posix(), s.subdir.as_posix()) for s in sources)
    assert found == [
        ("a/b/gold.PNG", "a/b"),
        ("a/silver.jpg", "a"),
        ("c/scan.exr", "c"),
        ("done.png", "."),
        ("top.png", "."),
    ]
    jobs = plan_jobs(sources, tmp_path / "out", settings_for_all())
    assert [j.output.relative_to(tmp_path / "out").as_posix() for j in jobs] == [
        "done",
        "top",
        "a/silver",
        "a/b/gold",
        "c/scan",
    ]
    assert [j.index for j in jobs] == list(range(5))


def test_globs_files_and_missing_paths(tmp_path):
    for name in ["lib/x/one.png", "lib/x/y/two.exr", "lib/x/y/skip.txt", "odd.dat"]:
        touch(tmp_path / name)
    sources = discover(["lib/*/**/*", "odd.dat", "missing.png", "lib/x/one.png"], base=tmp_path)
    got = [(s.path.relative_to(tmp_path).as_posix(), s.subdir.as_posix(), s.exists) for s in sources]
    # A glob's files keep their path below its wildcard-free folder (lib); a named file
    # is tried whatever its extension; a file reached twice is taken once.
    assert got == [
        ("lib/x/one.png", "x", True),
        ("lib/x/y/two.exr", "x/y", True),
        ("odd.dat", ".", True),
        ("missing.png", ".", False),
    ]
    # Nor does a glob reach into the output folder or take clmatcap's outputs as inputs.
    for name in ["lib/x/y/two.low.exr", "lib/x/y/two.high.exr", "lib/x/y/two.json", "lib/out/o.exr"]:
        touch(tmp_path / name)
    sources = discover(["lib/**/*.exr"], base=tmp_path, outdir=tmp_path / "lib" / "out")
    assert [s.path.relative_to(tmp_path).as_posix() for s in sources] == ["lib/x/y/two.exr"]


def test_name_clashes_are_resolved_deterministically_and_logged(tmp_path, caplog):
    for name in [
        "lib/gold.png",
        "lib/gold.jpg",
        "lib/Gold.tif",
        "lib/gold_png.exr",
        "lib/copper.png",
        "lib2/gold.png",
    ]:
        touch(tmp_path / name)
    expected = {
        "lib/Gold.tif": "Gold_tif",
        "lib/gold.jpg": "gold_jpg",
        "lib/gold.png": "gold_png_2",
        "lib2/gold.png": "gold_png_3",
        "lib/gold_png.exr": "gold_png",
        "lib/copper.png": "copper",
    }
    for order in ([tmp_path / "lib", tmp_path / "lib2"], [tmp_path / "lib2", tmp_path / "lib"]):
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="clmatcap.batch.runner"):
            jobs = plan_jobs(discover(order), tmp_path / "out", settings_for_all())
        names = {j.source.relative_to(tmp_path).as_posix(): j.stem for j in jobs}
        assert names == expected
        assert all(j.outdir == tmp_path / "out" for j in jobs)
        notes = {j.stem: j.note for j in jobs}
        assert notes["copper"] is None and notes["gold_png"] is None
        assert "outputs named gold_jpg" in notes["gold_jpg"]
        assert any(
            "name clash" in r.getMessage() and "Gold_tif, gold_jpg, gold_png_2, gold_png_3" in r.getMessage()
            for r in caplog.records
        )


def test_stale_temporaries_of_a_killed_run_are_removed(tmp_path):
    from clmatcap.decompose.pipeline import Settings

    job = Job(
        index=0, source=tmp_path / "gold.png", outdir=tmp_path / "out", stem="gold", settings=Settings()
    )
    stale = [touch(tmp_path / "out" / n) for n in (".gold.low.0123abcd.tmp.exr", ".gold.json.89abcdef.tmp")]
    keep = [
        touch(tmp_path / "out" / n)
        for n in (
            ".silver.low.0123abcd.tmp.exr",
            ".gold.low.exr",
            "gold.low.exr",
            ".gold.low.0123abcd.tmp.exr.bak",
        )
    ]
    assert remove_stale_temporaries([job]) == 2
    assert not any(p.exists() for p in stale)
    assert all(p.exists() for p in keep)


# ----------------------------------------------------------------------------- real conversions


def test_mixed_folder_good_and_bad_files_then_a_rerun_converts_nothing(tmp_path):
    expected = make_mixed_folder(tmp_path / "in")
    out, report_path = tmp_path / "out", tmp_path / "report.json"
    result = convert(tmp_path / "in", "-o", out, "--size", SIZE, "--jobs", 2, "--report", report_path)
    assert result.exit_code == 1, result.output
    report = json.loads(report_path.read_text())
    jsonschema.validate(report, report_schema())
    status = {Path(f["source"]).name: f for f in report["files"]}
    assert set(status) == set(expected)  # README.txt is not an input
    for name, good in expected.items():
        entry = status[name]
        assert entry["status"] == ("converted" if good else "failed"), (name, entry["reason"])
        if good:
            sidecar = check_outputs(Path(entry["output"]))
            assert entry["components"]["low"]["nu"] == sidecar["components"]["low"]["nu"]
            assert entry["components"]["high"]["mu"] == sidecar["components"]["high"]["mu"]
            assert set(entry["timings_s"]) >= STAGES
            assert entry["device"] == report["device"]
            assert entry["quality"] == quality_of(sidecar)  # ok when the sidecar has none
        else:
            assert entry["quality"] is None
            assert entry["reason"] and "\n" not in entry["reason"]
            assert not Path(entry["output"] + ".json").exists()
    assert status["wide.png"]["output"] == str(out / "sub" / "wide")
    wide = json.loads((out / "sub" / "wide.json").read_text())
    assert abs(wide["disk"]["r"] - 28.0) < 1.5 and abs(wide["disk"]["cx"] - 48.0) < 1.5
    assert status["empty.png"]["reason"] and status["text.png"]["reason"]
    totals = report["totals"]
    assert (totals["files"], totals["converted"], totals["failed"], totals["skipped"]) == (8, 5, 3, 0)
    assert totals["files_per_second"] > 0 and totals["seconds"] > 0
    flagged = [f["quality"]["verdict"] for f in report["files"] if f["quality"]]
    assert (totals["suspect"], totals["degenerate"]) == (
        flagged.count("suspect"),
        flagged.count("degenerate"),
    )
    assert report["executor"] == {"kind": "local", "workers": 2}
    # The summary on stdout names every failure with its reason.
    for name, good in expected.items():
        if not good:
            assert name in result.stdout
    assert "failed" in result.stdout and "converted" in result.stdout
    assert not temporaries(out)

    again = convert(tmp_path / "in", "-o", out, "--size", SIZE, "--json")
    assert again.exit_code == 1
    jsonschema.validate(json.loads(again.stdout), report_schema())
    totals = json.loads(again.stdout)["totals"]
    assert (totals["converted"], totals["skipped"], totals["failed"]) == (0, 5, 3)


def test_force_changed_settings_and_changed_source_reconvert(tmp_path):
    src = write_case("smooth", 48, tmp_path / "in")
    out = tmp_path / "out"

    def run(*extra):
        result = convert(src, "-o", out, "--jobs", 1, "--json", *extra)
        assert result.exit_code == 0, result.output
        return json.loads(result.stdout)["totals"]["converted"]

    assert run("--size", SIZE) == 1
    assert run("--size", SIZE) == 0
    assert run("--size", SIZE, "--force") == 1
    assert run("--size", 2 * SIZE) == 1  # other settings
    write_case("constant", 48, tmp_path / "tmp")
    os.replace(tmp_path / "tmp" / "constant-48.exr", src)  # other bytes under the same name
    assert run("--size", 2 * SIZE) == 1
    check_outputs(out / "smooth-48", 2 * SIZE)


def test_no_inputs_converts_the_builtin_demo(tmp_path):
    result = convert("-o", tmp_path, "--size", SIZE, "--jobs", 1)
    assert result.exit_code == 0, result.output
    check_outputs(tmp_path / "demo")


def _write_library(folder: Path, count: int) -> None:
    folder.mkdir(parents=True)
    for i in range(count):
        write_image(folder / f"m{i:02d}.png", generate("sharp-noisy-8-bit", 80, seed=i))


def _consistent(sidecar: Path) -> bool:
    try:
        check_set(sidecar)
    except InputError:
        return False
    return True


def _session_processes(sid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[3]) == sid and fields[0] != "Z":  # session id, not a zombie
                found.append(int(entry.name))
    return found


def _wait_for_sidecar(out: Path, proc: subprocess.Popen, timeout: float = 90.0) -> None:
    """Wait for the run's first sidecar; skip (the timing window was missed) if the run ends first."""
    deadline = time.monotonic() + timeout
    while not list(out.rglob("*.json")):
        if proc.poll() is not None:
            pytest.skip("the run ended before the signal could be sent: timing window missed")
        assert time.monotonic() < deadline, "no sidecar appeared"
        time.sleep(0.01)


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc to check that the workers are gone")
def test_sigkill_mid_run_then_rerun_completes(tmp_path):
    count = 10
    _write_library(tmp_path / "in", count)
    out = tmp_path / "out"
    cmd = convert_command(tmp_path / "in", out, "--size", str(SIZE), "--jobs", "2")
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        _wait_for_sidecar(out, proc)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    done_before = len(list(out.rglob("*.json")))
    if done_before >= count:
        pytest.skip("the run finished before the kill: timing window missed")
    # Whatever the kill left: every set with a sidecar is either consistent or recognised as not.
    left = {p.stem: _consistent(p) for p in out.glob("*.json")}
    deadline = time.monotonic() + 10
    while _session_processes(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _session_processes(proc.pid), "worker processes outlived the killed run"

    result = convert(tmp_path / "in", "-o", out, "--size", SIZE, "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    totals = report["totals"]
    assert totals["converted"] + totals["skipped"] == count
    assert totals["skipped"] == sum(left.values())  # exactly the consistent sets are trusted
    for entry in report["files"]:
        if left.get(Path(entry["output"]).name) is False:
            assert entry["status"] == "converted"
    for i in range(count):
        check_outputs(out / f"m{i:02d}")
    assert not temporaries(out)
    assert sorted(p.name for p in out.iterdir()) == sorted(
        f"m{i:02d}{s}" for i in range(count) for s in (".low.exr", ".high.exr", ".json")
    )


@pytest.mark.slow
def test_sigint_finishes_files_in_flight_reports_and_exits_130(tmp_path):
    count = 10
    _write_library(tmp_path / "in", count)
    out, report_path = tmp_path / "out", tmp_path / "report.json"
    cmd = convert_command(
        tmp_path / "in", out, "--size", str(SIZE), "--jobs", "2", "--report", str(report_path)
    )
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        _wait_for_sidecar(out, proc)
        os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    report = json.loads(report_path.read_text())
    statuses = [f["status"] for f in report["files"]]
    if proc.returncode == 0 and "not_started" not in statuses:
        pytest.skip("every file was started before the SIGINT arrived: timing window missed")
    assert proc.returncode == 130, stderr.decode()
    assert b"interrupted" in stderr
    jsonschema.validate(report, report_schema())
    assert report["totals"]["interrupted"] is True and report["totals"]["signal"] == "SIGINT"
    assert (
        "failed" not in statuses and statuses.count("not_started") >= 1 and statuses.count("converted") >= 1
    )
    for entry in report["files"]:
        if entry["status"] == "converted":  # the files in flight were finished, whole
            check_outputs(Path(entry["output"]))
    assert not temporaries(out)
    assert b"not started" in stdout


_CRASHING = """\
import os, time
from pathlib import Path


def convert(task):
    # A stand-in for clmatcap.batch.worker.convert_task whose worker dies on files named crash*.
    if Path(task.source).name.startswith("crash"):
        os._exit(3)
    time.sleep(0.05)
    return {"status": "converted", "reason": None, "timings_s": {"total": 0.05}, "components": None,
            "device": "fake", "warnings": []}
"""


def test_a_crashing_worker_fails_only_its_own_file(tmp_path, monkeypatch):
    # A small module of its own (spawned workers import it by name), and no Settings in the
    # tasks, so that the workers start without importing the pipeline.
    touch(tmp_path / "mods" / "clmatcap_crashing.py", _CRASHING.encode())
    monkeypatch.syspath_prepend(str(tmp_path / "mods"))
    import clmatcap_crashing

    names = ["a.png", "b.png", "crash.png", "c.png", "d.png", "e.png"]
    jobs = [
        Job(
            index=i,
            source=touch(tmp_path / n, n.encode()),
            outdir=tmp_path / "out",
            stem=Path(n).stem,
            settings=None,
        )
        for i, n in enumerate(names)
    ]
    outcomes, interrupted, executor = run_jobs(
        jobs, lambda n: ProcessExecutor(2, function=clmatcap_crashing.convert, threads=1)
    )
    assert not interrupted and executor == {"kind": "local", "workers": 2}
    got = {o.job.source.name: o.status for o in outcomes}
    assert got == {n: ("failed" if n == "crash.png" else "converted") for n in names}
    crash = next(o for o in outcomes if o.job.source.name == "crash.png")
    assert "worker process died" in crash.reason


@pytest.mark.slow
def test_dask_executor_gives_the_same_outputs_and_report(tmp_path):
    distributed = pytest.importorskip("distributed")
    write_case("smooth", 48, tmp_path / "in")
    write_case("sharp-noisy-8-bit", 48, tmp_path / "in" / "sub")
    touch(tmp_path / "in" / "broken.png", b"\x89PNG\r\n\x1a\nnot really")
    local = convert(tmp_path / "in", "-o", tmp_path / "local", "--size", SIZE, "--jobs", 1, "--json")
    assert local.exit_code == 1, local.output
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster:
        remote = convert(
            tmp_path / "in",
            "-o",
            tmp_path / "dask",
            "--size",
            SIZE,
            "--json",
            "--scheduler",
            cluster.scheduler_address,
        )
    assert remote.exit_code == 1, remote.output
    a, b = json.loads(local.stdout), json.loads(remote.stdout)
    assert b["executor"]["kind"] == "dask" and b["executor"]["scheduler"] == cluster.scheduler_address

    def comparable(report, root):
        report = json.loads(json.dumps(report).replace(str(tmp_path / root), "OUT"))
        for key in (
            "seconds",
            "files_per_second",
            "conversion_seconds",
            "converted_per_second",
            "stage_seconds",
        ):
            report["totals"].pop(key)
        report.pop("executor")
        for f in report["files"]:
            f.pop("timings_s")
        return report

    assert comparable(a, "local") == comparable(b, "dask")
    for stem in ("smooth-48", "sub/sharp-noisy-8-bit-48"):
        x = check_outputs(tmp_path / "local" / stem)
        y = check_outputs(tmp_path / "dask" / stem)
        x.pop("timings_s"), y.pop("timings_s")
        # Each write draws its own set id; the rest of the identity is the same.
        assert x.pop("identity")["set"] != y.pop("identity")["set"]
        assert x == y
        for component in ("low", "high"):
            pa, _ = read_exr(tmp_path / "local" / f"{stem}.{component}.exr")
            pb, _ = read_exr(tmp_path / "dask" / f"{stem}.{component}.exr")
            assert np.array_equal(pa, pb)


# ----------------------------------------------------------------------------- progress, output, usage


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_progress_bar_on_a_terminal_and_silence_elsewhere():
    term = _Terminal()
    bar = Progress(10, stream=term)
    assert bar.bar
    bar.update(done=4, worked=4)
    bar.update(done=1, failed=1, worked=1)
    drawn = term.getvalue().split("\r\x1b[K")[-1]
    assert drawn.startswith("[############------------] 5/10") and "files/s" in drawn and "1 failed" in drawn
    # The rate at a given instant, not at whatever the clock says when the test gets there.
    text = bar.line(now=bar.start + 4.0)
    assert text.startswith("[############------------] 5/10")
    assert "1.25 files/s" in text and "ETA 0:04" in text and "1 failed" in text
    bar.close()
    assert term.getvalue().endswith("\r\x1b[K")
    pipe = io.StringIO()
    quiet = Progress(10, stream=pipe)
    quiet.update(done=3, worked=3)
    assert not quiet.bar and pipe.getvalue() == ""


@pytest.mark.parametrize("terminal", [True, False])
def test_a_bar_on_a_terminal_and_one_line_per_file_otherwise(tmp_path, terminal):
    from clmatcap.batch.runner import run_batch

    jobs = [
        Job(
            index=0,
            source=tmp_path / "a.png",
            outdir=tmp_path,
            stem="a",
            settings=None,
            skip_reason="told so",
        ),
        Job(index=1, source=tmp_path / "gone.png", outdir=tmp_path, stem="gone", settings=None, exists=False),
    ]
    stream = _Terminal() if terminal else io.StringIO()
    handler = logging.StreamHandler(stream)
    root = logging.getLogger("clmatcap")
    saved = root.handlers[:], root.level, root.propagate
    root.handlers[:], root.propagate = [handler], False
    root.setLevel(logging.INFO)
    try:
        report = run_batch(jobs, lambda n: pytest.fail("no executor is needed"), stream=stream)
    finally:
        root.handlers[:], root.propagate = saved[0], saved[2]
        root.setLevel(saved[1])
    text = stream.getvalue()
    assert [f["status"] for f in report["files"]] == ["skipped", "failed"]
    assert "failed" in text and "gone.png: no such file or directory" in text
    assert ("skipped" in text) is not terminal  # per-file lines give way to the bar
    assert ("2/2" in text and "\r\x1b[K" in text) is terminal


def test_quiet_json_and_summary(tmp_path):
    src = write_case("pure-diffuse", 48, tmp_path / "in")
    touch(tmp_path / "in" / "bad.png", b"nope")
    loud = convert(tmp_path / "in", "-o", tmp_path / "out", "--size", SIZE, "--jobs", 1)
    assert loud.exit_code == 1
    assert "[1/2]" in loud.stderr and "[2/2]" in loud.stderr
    assert "converted" in loud.stdout and "bad.png" in loud.stdout and "files/s" in loud.stdout
    assert re.fullmatch(
        r"converted 1( \(1 (suspect|degenerate)\))?, skipped 0, failed 1", loud.stdout.splitlines()[-1]
    )
    quiet = convert(tmp_path / "in", "-o", tmp_path / "out", "--size", SIZE, "--jobs", 1, "--quiet")
    assert quiet.exit_code == 1 and quiet.stdout == ""
    assert "bad.png" in quiet.stderr and "skipped" not in quiet.stderr
    as_json = convert(src, "-o", tmp_path / "out", "--size", SIZE, "--json")
    assert as_json.exit_code == 0
    report = json.loads(as_json.stdout)
    assert report["schema"] == "clmatcap.report/1" and report["totals"]["skipped"] == 1
    assert report["files"][0]["components"]["low"]["nu"] is not None
    assert "skipped" in summary_table(report)


@pytest.mark.parametrize(
    "args, words",
    [
        ([], "Missing option"),
        (["x.png", "-o", "out", "--manifest", "m.toml"], "not both"),
        (["x.png", "-o", "out", "--jobs", "0"], "--jobs"),
    ],
)
def test_usage_errors_exit_2(tmp_path, monkeypatch, args, words):
    (tmp_path / "m.toml").write_text('inputs = ["a"]\n')
    monkeypatch.chdir(tmp_path)
    result = convert(*args)
    assert result.exit_code == 2
    assert words in result.stderr


# ----------------------------------------------------------------------------- atomic JSON writer


def test_json_writer_never_writes_through_a_planted_symlink(tmp_path, monkeypatch):
    from clmatcap.format import files as sc

    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    target = tmp_path / "report.json"
    (tmp_path / ".report.json.tmp").symlink_to(victim)  # a fixed name, as the page writer had
    names = iter(["deadbeef", "cafef00d"])
    monkeypatch.setattr(sc.secrets, "token_hex", lambda n: next(names))
    (tmp_path / ".report.json.deadbeef.tmp").symlink_to(victim)  # even the random name, guessed
    sc.write_json_atomic(target, {"a": 1})
    monkeypatch.undo()
    assert victim.read_text() == "precious" and json.loads(target.read_text()) == {"a": 1}
    assert (tmp_path / ".report.json.deadbeef.tmp").is_symlink()  # skipped, not followed or removed
    assert not (tmp_path / ".report.json.cafef00d.tmp").exists()
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask  # as readable as a plain open() makes it


def test_json_writer_leaves_no_temporary_file_on_failure(tmp_path, monkeypatch):
    from clmatcap.format.files import write_json_atomic

    with pytest.raises(ValueError):
        write_json_atomic(tmp_path / "a.json", {"x": float("nan")})

    def refuse(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", refuse)
    with pytest.raises(OSError, match="disk full"):
        write_json_atomic(tmp_path / "a.json", {"x": 1})
    monkeypatch.undo()
    assert list(tmp_path.iterdir()) == []


def test_run_report_replaces_a_symlink_instead_of_writing_through_it(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    report = tmp_path / "run.json"
    report.symlink_to(victim)
    result = convert(tmp_path / "missing.png", "-o", tmp_path / "out", "--report", report)
    assert result.exit_code == 1
    assert victim.read_text() == "precious" and not report.is_symlink()
    data = json.loads(report.read_text())
    jsonschema.validate(data, report_schema())
    assert data["files"][0]["status"] == "failed" and data["files"][0]["quality"] is None
    assert data["totals"]["suspect"] == 0 and data["totals"]["degenerate"] == 0


# ----------------------------------------------------------------------------- rate, log policy, SIGTERM


def test_the_rate_is_over_conversions_and_absent_when_nothing_was_converted(tmp_path):
    from clmatcap.batch.report import Outcome, build_report

    def job(i):
        return Job(index=i, source=tmp_path / f"{i}.png", outdir=tmp_path, stem=str(i), settings=None)

    skipped = [Outcome(job(i), "skipped", "up to date") for i in range(26)]
    report = build_report(skipped, seconds=0.01)
    line = [s for s in summary_table(report).splitlines() if s.startswith("total")][0]
    assert "nothing converted" in line and "files/s" not in line
    assert report["totals"]["converted_per_second"] == 0.0
    mixed = [*skipped, *(Outcome(job(26 + i), "converted", timings_s={"total": 2.0}) for i in range(4))]
    report = build_report(
        mixed, seconds=10.0, conversion_seconds=8.0, executor={"kind": "local", "workers": 2}
    )
    assert report["totals"]["converted_per_second"] == 0.5 and report["totals"]["seconds"] == 10.0
    assert "0.50 files/s converted (over 8.00 s)" in summary_table(report)
    jsonschema.validate({**report, "output": "o"}, report_schema())
    # A stopped run: 2 converted in 8 s, 18 never started, are 0.25 files/s, not 2.5.
    stopped = [
        *(Outcome(job(i), "converted", timings_s={"total": 4.0}) for i in range(2)),
        *(Outcome(job(2 + i), "not_started") for i in range(18)),
    ]
    report = build_report(
        stopped,
        seconds=8.0,
        interrupted=True,
        signal="SIGTERM",
        executor={"kind": "in-process", "workers": 1},
    )
    assert report["totals"]["files"] == 20 and report["totals"]["files_per_second"] == 0.25
    jsonschema.validate({**report, "output": "o"}, report_schema())


def test_the_run_shows_info_lines_by_package_prefix():
    from clmatcap.batch.progress import LogPolicy, user_facing

    assert user_facing("clmatcap.batch") and user_facing("clmatcap.batch.plan")
    assert user_facing("clmatcap.cli.convert") and not user_facing("clmatcap.batchx")
    assert not user_facing("clmatcap.decompose.pipeline")
    policy = LogPolicy(None)
    root = logging.getLogger("clmatcap")
    saved = root.level
    root.setLevel(logging.INFO)
    try:

        def record(name, level=logging.INFO):
            return logging.LogRecord(name, level, __file__, 1, "m", (), None)

        # A module moved within the batch or cli package keeps what the user sees.
        assert policy.filter(record("clmatcap.batch.plan")) and policy.filter(record("clmatcap.cli.commands"))
        assert not policy.filter(record("clmatcap.decompose.pipeline"))
        assert policy.filter(record("clmatcap.decompose.pipeline", logging.WARNING))
    finally:
        root.setLevel(saved)


@pytest.mark.slow
def test_sigterm_writes_the_report_without_waiting_for_the_files_in_flight(tmp_path):
    count = 10
    _write_library(tmp_path / "in", count)
    out, report_path = tmp_path / "out", tmp_path / "report.json"
    cmd = convert_command(tmp_path / "in", out)
    cmd += ["--size", str(SIZE), "--jobs", "2", "--report", str(report_path)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        _wait_for_sidecar(out, proc)
        proc.send_signal(signal.SIGTERM)  # to the main process only, as a service manager does
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    if proc.returncode == 0:
        pytest.skip("the run finished before the SIGTERM arrived: timing window missed")
    assert proc.returncode == 143, stderr.decode()
    report = json.loads(report_path.read_text())
    jsonschema.validate(report, report_schema())
    assert report["totals"]["interrupted"] is True and report["totals"]["signal"] == "SIGTERM"
    statuses = [f["status"] for f in report["files"]]
    assert "failed" not in statuses and statuses.count("not_started") >= 1
    for entry in report["files"]:
        if entry["status"] == "converted":
            check_outputs(Path(entry["output"]))
    rerun = convert(tmp_path / "in", "-o", out, "--size", SIZE, "--json")
    assert rerun.exit_code == 0, rerun.output
    for i in range(count):
        check_outputs(out / f"m{i:02d}")
    assert not temporaries(out)


def test_only_a_signal_caught_for_real_counts_as_received(monkeypatch):
    """The CLI ends a SIGTERM'd run at once (after its report) only when this process caught
    the SIGTERM itself, not for a report that merely says so."""
    from clmatcap.batch import progress

    monkeypatch.setattr(progress, "_received", set())
    assert not progress.received("SIGTERM")
    with progress.Interrupt() as interrupt:
        interrupt._handle(signal.SIGTERM, None)
    assert interrupt.signal == "SIGTERM" and interrupt.event.is_set()
    assert progress.received("SIGTERM") and not progress.received("SIGINT")
