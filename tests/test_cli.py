"""The command line: help, estimate, devices, samples, and one-line errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys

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
