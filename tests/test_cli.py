"""The command line: help, estimate, devices, samples, and one-line errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from clmatcap.cli.main import main
from clmatcap.io.images import write_image
from clmatcap.validation.synth import Primitive, demo_matcap, primitive_matcap


def run(*args):
    result = CliRunner().invoke(main, list(args), catch_exceptions=False)
    return result.exit_code, result.stdout, result.stderr


def test_help_explains_every_command():
    code, out, _ = run("--help")
    assert code == 0
    for command in ("convert", "estimate", "samples", "devices"):
        assert command in out
    code, out, _ = run("convert", "--help")
    assert code == 0 and "--opening" in out and "--input-colorspace" in out and "--roi-low" in out


def test_devices_lists_the_pocl_device():
    code, out, _ = run("devices")
    assert code == 0 and out.startswith("0:0")


def test_estimate_prints_the_parameters_as_json(tmp_path):
    prim = Primitive("blob", 0.5, 0.3, 0.01)
    image, disk, _ = primitive_matcap(128, prim)
    path = tmp_path / "blob.exr"
    from clmatcap.io.images import write_exr

    write_exr(path, image, pixel_type="float")
    x0, y0, x1, y1 = prim.roi(disk)
    plot = tmp_path / "sig.png"
    code, out, _ = run(
        "estimate",
        str(path),
        "--component",
        "full",
        "--roi",
        f"{x0},{y0},{x1},{y1}",
        "--signal",
        "value",
        "--plot",
        str(plot),
    )
    assert code == 0
    data = json.loads(out)
    assert {"nu", "mu", "base_color", "epsilon", "signal", "rois"} <= set(data)
    assert data["nu"] == pytest.approx(0.01, rel=0.05)
    assert data["signal"] == "value" and data["rois"] == [[x0, y0, x1, y1]]
    assert plot.stat().st_size > 1000


def test_estimate_on_a_separated_component(tmp_path):
    path = tmp_path / "demo.png"
    write_image(path, demo_matcap(96))
    code, out, _ = run("estimate", str(path), "--component", "high")
    assert code == 0
    data = json.loads(out)
    assert data["component"] == "high" and data["auto_roi"] is True
    assert 0.0 < data["nu"] < 0.05


@pytest.mark.parametrize(
    "content, reason",
    [
        (b"", "empty"),
        (b"this is not an image", "not"),
        (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00", "png"),
    ],
)
def test_bad_inputs_give_one_line_naming_the_file(tmp_path, content, reason):
    path = tmp_path / "broken.png"
    path.write_bytes(content)
    code, out, err = run("estimate", str(path))
    assert code == 1
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert str(path) in lines[0] and lines[0].startswith("clmatcap: error:")
    assert reason in lines[0].lower()


def test_bad_option_values_are_usage_errors(tmp_path):
    code, _, err = run("estimate", str(tmp_path / "x.png"), "--roi", "1,2,3")
    assert code == 2 and "X0,Y0,X1,Y1" in err
    code, _, err = run("estimate", str(tmp_path / "x.png"), "--roi", "5,5,5,9")
    assert code == 2 and "empty" in err


def test_no_opencl_platform_is_one_clear_line(tmp_path):
    # The ICD loader finds no platform when pointed at a vendor file that is not there.
    env = dict(os.environ, OCL_ICD_VENDORS=str(tmp_path / "none.icd"))
    env.pop("PYOPENCL_CTX", None)
    path = tmp_path / "demo.png"
    write_image(path, demo_matcap(32))
    for args in (["devices"], ["estimate", str(path)], ["convert", str(path), "-o", str(tmp_path / "out")]):
        proc = subprocess.run(
            [sys.executable, "-m", "clmatcap", *args], env=env, capture_output=True, text=True, timeout=120
        )
        assert proc.returncode == 1, (args, proc.stderr)
        lines = [line for line in proc.stderr.splitlines() if line.strip() and not line.startswith("INFO")]
        assert len(lines) == 1 and "pip install 'clmatcap[pocl]'" in lines[0], proc.stderr
        assert "Traceback" not in proc.stderr


def test_device_option_picks_by_name_and_rejects_unknown(tmp_path):
    path = tmp_path / "demo.png"
    write_image(path, demo_matcap(48))
    code, _, _ = run("--device", "pthread", "estimate", str(path))
    assert code == 0
    code, _, err = run("--device", "no-such-gpu", "estimate", str(path))
    assert code == 1 and "not found" in err and "available" in err


def test_samples_writes_the_builtin_set(tmp_path):
    code, out, _ = run("samples", str(tmp_path))
    assert code == 0
    paths = out.split()
    assert len(paths) >= 3 and all(p.endswith(".exr") for p in paths)
    from clmatcap.io.images import read_exr

    pixels, _ = read_exr(paths[0])
    assert pixels.shape[2] == 3 and np.isfinite(pixels).all() and pixels.max() > 0.1


# ------------------------------------------------------------ one error table, one line, exit codes


def _demo_exr(path, size=64):
    from clmatcap.io.images import write_exr

    write_exr(path, demo_matcap(size), pixel_type="float")
    return path


def _one_error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip() and not line.startswith(("INFO", "DEBUG"))]
    assert len(lines) == 1, err
    assert lines[0].startswith("clmatcap: error: "), err
    assert "Traceback" not in err
    return lines[0]


def test_exit_code_table_orders_usage_before_input_errors():
    import errno

    import click

    from clmatcap.cli.errors import error_message, exit_code
    from clmatcap.errors import BudgetError, EditError, InputError, SettingsError

    assert exit_code(EditError("x")) == 2 and exit_code(SettingsError("x")) == 2
    assert exit_code(click.UsageError("x")) == 2
    assert exit_code(InputError("x")) == 1 and exit_code(BudgetError("x")) == 1
    assert exit_code(OSError(errno.ENOSPC, "No space left on device")) == 1
    assert exit_code(KeyboardInterrupt()) == 130
    assert exit_code(RuntimeError("boom")) == 1
    assert (
        error_message(OSError(errno.ENOSPC, "No space left on device", "/x/a.exr")) == "/x/a.exr: disk full"
    )
    assert error_message(PermissionError(errno.EACCES, "Permission denied", "/x")) == "/x: permission denied"
    assert error_message(InputError("a\nb.png: bad")) == "a\\nb.png: bad"
    named = OSError("/x/a.png: cannot write: No space left on device")
    named.errno = errno.ENOSPC
    assert error_message(named) == "/x/a.png: cannot write: No space left on device (disk full)"
    built = OSError(errno.EACCES, "/x/a.json: cannot write: Permission denied")
    assert error_message(built) == "/x/a.json: cannot write: Permission denied"


def test_settings_model_rejects_what_the_cli_and_manifest_reject():
    from clmatcap.errors import SettingsError
    from clmatcap.settings import Settings

    for bad in (
        {"colorspace": "bogus"},
        {"disk": (1.0, 2.0)},
        {"rois_low": ((1, 2, 3),)},
        {"separate": "yes"},
        {"paraboloid_size": "64"},
        {"rim_band": float("nan")},
        {"rois_high": ((5, 5, 5, 9),)},
    ):
        with pytest.raises(SettingsError):
            Settings(**bad)
    s = Settings(disk=[10, 10, 5], rois_low=[[0, 0, 4, 4]])
    assert s.disk == (10.0, 10.0, 5.0) and s.rois_low == ((0, 0, 4, 4),)


def test_unknown_edit_field_is_exit_2_naming_the_field_counted_from_1(tmp_path):
    edits = tmp_path / "edits.json"
    edits.write_text(json.dumps([{"op": "intensity", "scale": 1.0}, {"op": "color", "sat": 0.5}]))
    for command in ("render", "bake", "envmap"):
        out = tmp_path / ("x.exr" if command == "envmap" else "x.png")
        code, _, err = run(command, str(tmp_path / "missing.json"), "-o", str(out), "--edit", str(edits))
        line = _one_error_line(err)
        assert code == 2, (command, err)
        assert str(edits) in line and "edit 2 (color)" in line and "'sat'" in line and "saturation" in line


def test_manifest_with_a_byte_order_mark_is_read(tmp_path):
    from clmatcap.batch.manifest import load_manifest

    path = tmp_path / "bom.toml"
    path.write_bytes(b'\xef\xbb\xbfinputs = ["a.png"]\n[defaults]\nopening = "blocks"\n')
    assert load_manifest(path).defaults == {"opening": "blocks"}


def test_report_on_a_full_disk_is_one_line(tmp_path, monkeypatch):
    import errno

    import clmatcap.format.sidecar as sidecar

    report = tmp_path / "run.json"
    real = sidecar.write_json_atomic

    def full(path, data, *args, **kwargs):
        if Path(path) == report:  # only the report's disk is full
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(path, data, *args, **kwargs)

    monkeypatch.setattr(sidecar, "write_json_atomic", full)
    src = _demo_exr(tmp_path / "demo.exr")
    code, _, err = run(
        "-q", "convert", str(src), "-o", str(tmp_path / "out"), "-j", "1", "--report", str(report)
    )
    assert code == 1 and "Traceback" not in err
    errors = [line for line in err.splitlines() if line.startswith("clmatcap:")]
    assert errors == [f"clmatcap: error: {report}: cannot write the report: disk full"], err


def test_output_folder_is_checked_for_writability_up_front(tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root writes into read-only folders")
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        src = _demo_exr(tmp_path / "demo.exr")
        code, _, err = run("convert", str(src), "-o", str(locked / "out"), "-j", "1")
    finally:
        locked.chmod(0o700)
    assert code == 1
    line = _one_error_line(err)
    assert str(locked / "out") in line and "permission denied" in line


def test_an_output_folder_below_a_file_is_one_line_before_any_work(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    src = _demo_exr(tmp_path / "demo.exr")
    code, _, err = run("convert", str(src), "-o", str(blocker / "out"), "-j", "1")
    assert code == 1
    line = _one_error_line(err)
    assert line.startswith(f"clmatcap: error: {blocker / 'out'}: output folder is not writable: ")
    assert "not a folder" in line or "already exists" in line


def test_newlines_in_file_names_stay_on_one_line(tmp_path):
    bad = tmp_path / "two\nlines.png"
    bad.write_bytes(b"not an image")
    code, _, err = run("estimate", str(bad))
    assert code == 1
    assert "two\\nlines.png" in _one_error_line(err)
    code, _, err = run("convert", str(bad), "-o", str(tmp_path / "out"), "-j", "1", "--json")
    assert code == 1
    failed = [line for line in err.splitlines() if "failed" in line]
    assert failed and all("two\\nlines.png" in line for line in failed), err
    assert not any(line.startswith("lines.png") for line in err.splitlines()), err
    code, out, err = run("convert", str(bad), "-o", str(tmp_path / "out"), "-j", "1")
    assert code == 1
    assert not any(line.startswith("lines.png") for line in (out + err).splitlines()), out + err
    assert any("two\\nlines.png" in line for line in out.splitlines()), out


def test_roi_outside_the_disk_is_a_usage_error(tmp_path):
    src = _demo_exr(tmp_path / "demo.exr", 64)
    code, _, err = run("estimate", str(src), "--component", "low", "--roi", "0,0,4,4")
    assert code == 2 and "no pixel inside the disk" in _one_error_line(err)
    code, _, err = run("estimate", str(src), "--component", "high", "--roi", "60,60,90,90")
    assert code == 2 and "not inside the 64x64 image" in _one_error_line(err)


def test_plot_without_matplotlib_is_one_line_exit_2(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    src = _demo_exr(tmp_path / "demo.exr", 64)
    code, _, err = run("estimate", str(src), "--component", "low", "--plot", str(tmp_path / "p.png"))
    assert code == 2 and "pip install 'clmatcap[plot]'" in _one_error_line(err)
    assert not (tmp_path / "p.png").exists()


def _header_bomb(path, side):
    """A 1x1 data window in a side² display window: a few hundred bytes that ask for side² pixels."""
    import OpenImageIO as oiio

    spec = oiio.ImageSpec(1, 1, 3, "half")
    spec.full_width = spec.full_height = side
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec)
    out.write_image(np.ones((1, 1, 3), np.float32))
    out.close()
    assert path.stat().st_size < 2000
    return path


def test_pixel_budget_is_checked_from_the_header(tmp_path):
    # over the default budget (4096²): refused from the header, before any allocation
    path = _header_bomb(tmp_path / "bomb.exr", 4100)
    code, _, err = run("estimate", str(path))
    line = _one_error_line(err)
    assert code == 1 and "display window is 4100x4100" in line and "--max-pixels" in line
    from clmatcap.io.images import read_matcap

    with pytest.raises(Exception, match="pixel budget"):
        read_matcap(path)
    # a lowered budget refuses a smaller window; raised, it lets it through to the next check
    # (the 1x1 data holds no sphere)
    small = _header_bomb(tmp_path / "small.exr", 1100)
    code, _, err = run("--max-pixels", "1000000", "estimate", str(small))
    assert code == 1 and "display window is 1100x1100" in _one_error_line(err)
    code, _, err = run("--max-pixels", "2000000", "estimate", str(small))
    assert "pixel budget" not in err
    assert "CLMATCAP_MAX_PIXELS" not in os.environ  # restored after the command


def test_pixel_budget_reaches_the_worker_processes(tmp_path):
    (tmp_path / "in").mkdir()
    for name in ("a", "b"):
        _demo_exr(tmp_path / "in" / f"{name}.exr", 64)
    code, out, _ = run(
        "--max-pixels",
        "1000",
        "convert",
        str(tmp_path / "in"),
        "-o",
        str(tmp_path / "out"),
        "-j",
        "2",
        "--json",
    )
    report = json.loads(out)
    assert code == 1 and report["totals"]["failed"] == 2
    assert all("over the pixel budget of 1000 px" in f["reason"] for f in report["files"])
    code, out, _ = run(
        "convert",
        str(tmp_path / "in"),
        "-o",
        str(tmp_path / "out"),
        "-j",
        "2",
        "--max-pixels",
        "5000",
        "--json",
    )
    assert code == 0 and json.loads(out)["totals"]["converted"] == 2


def test_jobs_are_capped_with_a_message(tmp_path, caplog):
    from clmatcap.cli.convert import cap_jobs

    with caplog.at_level("WARNING", logger="clmatcap"):
        capped = cap_jobs(1024, scheduler=None)
    assert 1 <= capped <= (os.cpu_count() or 1)
    assert "--jobs 1024: capped at" in caplog.text
    assert cap_jobs(1024, scheduler="tcp://x:1") == 1024


def test_verbose_gives_debug_lines_and_quiet_hides_the_summary(tmp_path):
    src = _demo_exr(tmp_path / "demo.exr", 48)
    code, out, err = run("-v", "convert", str(src), "-o", str(tmp_path / "a"), "-j", "1")
    assert code == 0 and "DEBUG" in err
    code, out, err = run("-q", "convert", str(src), "-o", str(tmp_path / "b"), "-j", "1")
    assert code == 0 and out.strip() == "" and "INFO" not in err


def test_debug_shows_a_traceback(tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"nope")
    code, _, err = run("estimate", str(bad))
    assert "Traceback" not in err
    code, _, err = run("--debug", "estimate", str(bad))
    assert code == 1 and "Traceback" in err and err.strip().splitlines()[-1].startswith("clmatcap: error:")


def test_samples_default_to_here_and_estimate_says_where_demo_comes_from(tmp_path, monkeypatch):
    from clmatcap.errors import UsageError
    from clmatcap.validation.samples import write_builtin_samples

    monkeypatch.chdir(tmp_path)
    code, _, err = run("estimate", "demo.exr")
    assert code == 1 and "`clmatcap samples` writes demo.exr" in _one_error_line(err)
    code, out, _ = run("samples")
    assert code == 0 and (tmp_path / "demo.exr").is_file() and "demo.exr" in out
    with pytest.raises(UsageError, match="unknown built-in sample"):
        write_builtin_samples(tmp_path / "none", ["nope"])
    assert not (tmp_path / "none").exists()


def test_the_cli_works_without_the_web_commands():
    code = (
        "import sys; sys.modules['clmatcap.cli.web'] = None\n"
        "from clmatcap.cli.main import main\n"
        "main(['--help'])\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "convert" in proc.stdout and "export-web" not in proc.stdout


# ------------------------------------------------------------ the HTML report's paths, signals


def test_report_and_convert_report_html_are_shareable_unless_asked_for_absolute_paths(tmp_path):
    (tmp_path / "src").mkdir()
    src = _demo_exr(tmp_path / "src" / "demo.exr")
    out = tmp_path / "out"
    shared, full = tmp_path / "shared.html", tmp_path / "full.html"
    code, _, err = run("-q", "convert", str(src), "-o", str(out), "-j", "1", "--report-html", str(shared))
    assert code == 0, err
    code, _, err = run(
        "-q", "convert", str(src), "-o", str(out), "-j", "1", "--report-html", str(full), "--absolute-paths"
    )
    assert code == 0, err
    assert str(src) not in shared.read_text() and "demo.exr" in shared.read_text()
    assert str(src) in full.read_text()
    for flag, expect_full in (((), False), (("--absolute-paths",), True)):
        page = tmp_path / f"report{len(flag)}.html"
        code, _, err = run("report", str(out), "-o", str(page), "--thumb", "32", *flag)
        assert code == 0, err
        assert (str(src) in page.read_text()) is expect_full and "demo.exr" in page.read_text()
    _, text, _ = run("report", "--help")
    assert "--absolute-paths" in text and "shareable" in text
    _, text, _ = run("convert", "--help")
    assert "--absolute-paths" in text


def test_signal_exit_codes():
    from clmatcap.cli.errors import signal_exit_code

    assert signal_exit_code("SIGTERM") == 143 and signal_exit_code("SIGINT") == 130
    assert signal_exit_code(None) == 130


@pytest.mark.parametrize(("signal_name", "status"), [("SIGTERM", 143), ("SIGINT", 130)])
def test_convert_stopped_by_a_signal_exits_128_plus_its_number(tmp_path, monkeypatch, signal_name, status):
    # The batch runner's report of a stopped run, without racing a real signal against the run.
    import clmatcap.batch.runner as runner
    from clmatcap.batch.report import Outcome, build_report

    def stopped(jobs, executor_factory, **kwargs):
        outcomes = [Outcome(job, "not_started", "interrupted") for job in jobs]
        return build_report(
            outcomes, seconds=0.01, interrupted=True, output=kwargs.get("output"), signal=signal_name
        )

    monkeypatch.setattr(runner, "run_batch", stopped)
    src = _demo_exr(tmp_path / "demo.exr")
    report = tmp_path / "run.json"
    code, _, err = run("-q", "convert", str(src), "-o", str(tmp_path / "out"), "--report", str(report))
    assert code == status, err
    assert json.loads(report.read_text())["totals"]["signal"] == signal_name


def test_render_uses_the_sidecars_frame_and_falls_back_to_the_inscribed_disk(tmp_path):
    from clmatcap.io.images import read_exr

    src = _demo_exr(tmp_path / "demo.exr")
    code, _, err = run("-q", "convert", str(src), "-o", str(tmp_path / "out"), "--size", "32", "-j", "1")
    assert code == 0, err
    sidecar = tmp_path / "out" / "demo.json"
    data = json.loads(sidecar.read_text())
    data["source"].update(width=50, height=40)
    data["disk"] = {"cx": 25.0, "cy": 20.0, "r": 18.0}
    sidecar.write_text(json.dumps(data))
    code, _, err = run("render", str(sidecar), "-o", str(tmp_path / "framed.exr"))
    assert code == 0, err
    image, _ = read_exr(tmp_path / "framed.exr")
    assert image.shape == (40, 50, 4)
    alpha = image[..., 3] > 0.5
    rows, cols = np.nonzero(alpha)
    assert cols.min() >= 25 - 18 - 1 and cols.max() <= 25 + 18 and rows.min() >= 20 - 18 - 1
    data["disk"]["r"] = -1.0  # unusable: the inscribed disk of the maps' size
    sidecar.write_text(json.dumps(data))
    code, _, err = run("render", str(sidecar), "-o", str(tmp_path / "inscribed.exr"))
    assert code == 0, err
    image, _ = read_exr(tmp_path / "inscribed.exr")
    assert image.shape == (64, 64, 4)
