"""Hardening against hostile inputs: globs that climb out, symlink loops, unreadable folders, wrong sidecars."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from clmatcap.batch.runner import discover, plan_jobs
from clmatcap.cli.main import main
from clmatcap.errors import InputError
from clmatcap.format.sidecar import SCHEMA_ID, read_sidecar
from clmatcap.io.images import srgb_encode, write_image
from clmatcap.validation.bench import generate

SIZE = 16


def invoke(*args):
    result = CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)
    return result.exit_code, result.stdout, result.stderr


def write_png(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_image(path, srgb_encode(generate("smooth", 64)))
    return path


def files_below(folder: Path) -> set[Path]:
    return {p for p in folder.rglob("*") if p.is_file()}


# ----------------------------------------------------------------------------- 1. `..` after a wildcard


def test_dotdot_after_a_wildcard_never_writes_outside_the_output_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "lib" / "a").mkdir(parents=True)
    (tmp_path / "x").mkdir()
    write_image(tmp_path / "x" / "gold.exr", generate("smooth", 64))  # linear float MatCap
    precious = tmp_path / "x" / "gold.json"
    precious.write_text("the user's own file\n")
    before = files_below(tmp_path)

    code, out, err = invoke("convert", "lib/*/../../x/*.exr", "-o", "out", "--size", SIZE)

    assert code == 0, err
    assert precious.read_text() == "the user's own file\n"
    new = files_below(tmp_path) - before
    outside = [p for p in new if not p.is_relative_to(tmp_path / "out")]
    assert outside == [], outside
    # Not below the glob's fixed prefix (lib): placed flat in the output folder.
    assert (tmp_path / "out" / "gold.json").is_file()
    assert json.loads((tmp_path / "out" / "gold.json").read_text())["schema"] == SCHEMA_ID


def test_mirrored_subfolders_are_computed_from_normalised_paths(tmp_path):
    for name in ["lib/a/one.png", "lib/b/two.png", "x/three.png"]:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(b"")
    sources = discover(["lib/*/../b/*.png", "lib/*/../../x/*.png"], base=tmp_path)
    got = sorted((s.path.relative_to(tmp_path).as_posix(), s.subdir.as_posix()) for s in sources)
    assert got == [("lib/b/two.png", "b"), ("x/three.png", ".")]
    jobs = plan_jobs(sources, tmp_path / "out", lambda p: (None, False, None))
    for job in jobs:
        assert job.outdir.resolve().is_relative_to((tmp_path / "out").resolve())


# ----------------------------------------------------------------------------- 2. symlink loops


DISCOVER = """
import sys
from clmatcap.batch.runner import discover
for s in discover([sys.argv[1]], base=sys.argv[2]):
    print(s.path.name, s.exists)
"""


@pytest.mark.parametrize("spec", ["lib/**/*.png", "lib/**", "lib"])
def test_symlink_loops_end_and_the_image_is_found_once(tmp_path, spec):
    lib = tmp_path / "lib"
    lib.mkdir()
    (lib / "gold.png").write_bytes(b"")
    (lib / "self").symlink_to(".", target_is_directory=True)
    (lib / "up").symlink_to("..", target_is_directory=True)
    # In a subprocess, so that a discovery that loops is killed by the timeout instead of hanging the suite.
    try:
        proc = subprocess.run(
            [sys.executable, "-c", DISCOVER, spec, str(tmp_path)], capture_output=True, text=True, timeout=60
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"discover({spec!r}) did not end within 60 s: it follows symlink loops")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines() == ["gold.png True"]


# ----------------------------------------------------------------------------- 3. unreadable folders


def _refuse(monkeypatch, blocked: Path):
    real = os.scandir

    def scandir(path="."):
        if os.path.realpath(os.fspath(path)) == os.path.realpath(blocked):
            raise PermissionError(13, "Permission denied", os.fspath(path))
        return real(path)

    monkeypatch.setattr(os, "scandir", scandir)


@pytest.mark.parametrize("spec", ["lib", "lib/**/*.png"])
def test_an_unreadable_subfolder_is_reported_as_failed(tmp_path, monkeypatch, spec):
    monkeypatch.chdir(tmp_path)
    write_png(tmp_path / "lib" / "good.png")
    write_png(tmp_path / "lib" / "locked" / "hidden_from_us.png")
    _refuse(monkeypatch, tmp_path / "lib" / "locked")

    sources = discover([spec])
    failed = [s for s in sources if s.error]
    assert [(s.path.as_posix(), s.error) for s in failed] == [
        ("lib/locked", "cannot read folder: permission denied")
    ]

    code, out, err = invoke("convert", spec, "-o", "out", "--size", SIZE, "--json")
    assert code == 1, err
    report = json.loads(out)
    assert report["totals"]["failed"] == 1 and report["totals"]["converted"] == 1
    assert "lib/locked: cannot read folder: permission denied" in err
    assert (tmp_path / "out" / "good.json").is_file()


# ----------------------------------------------------------------------------- 4. not a sidecar


def sidecar(tmp_path: Path, **low) -> Path:
    entry = {"file": "m.low.exr", "base_color": [0.5, 0.5, 0.5], "nu": 0.1, "mu": 0.5}
    data = {
        "schema": SCHEMA_ID,
        "components": {"low": {**entry, **low}, "high": {**entry, "file": "m.high.exr"}},
    }
    path = tmp_path / "m.json"
    path.write_text(json.dumps(data))
    return path


def assert_one_error_line(code, err, *words):
    assert code == 1, err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("clmatcap: error: "), err
    for w in words:
        assert w in lines[0], err


@pytest.mark.parametrize("command,output", [("render", "r.png"), ("bake", "b.png"), ("envmap", "e.exr")])
def test_an_image_instead_of_a_sidecar_is_one_line(tmp_path, command, output):
    png = write_png(tmp_path / "gold.png")
    code, _, err = invoke(command, png, "-o", tmp_path / output)
    assert_one_error_line(code, err, str(png), "not a clmatcap sidecar")
    assert not (tmp_path / output).exists()


@pytest.mark.parametrize(
    "low,words",
    [
        ({"mu": "0.5"}, "component 'low': mu must be a number in [0, 1]"),
        ({"mu": 3}, "component 'low': mu must be a number in [0, 1]"),
        ({"base_color": "123"}, "component 'low': base_color must be a list of 3 numbers"),
        ({"base_color": [1, 2]}, "component 'low': base_color must be a list of 3 numbers"),
        ({"nu": -1}, "component 'low': nu must be a number >= 0"),
        ({"nu": True}, "component 'low': nu must be a number >= 0"),
        ({"file": 7}, "component 'low': file must be"),
    ],
)
@pytest.mark.parametrize("command,output", [("render", "r.png"), ("bake", "b.png"), ("envmap", "e.exr")])
def test_hostile_sidecars_are_one_line(tmp_path, command, output, low, words):
    path = sidecar(tmp_path, **low)
    code, _, err = invoke(command, path, "-o", tmp_path / output)
    assert_one_error_line(code, err, str(path), words)


@pytest.mark.parametrize(
    "data,words",
    [
        ({"schema": SCHEMA_ID}, "not a clmatcap sidecar: no 'components' object"),
        ({"schema": SCHEMA_ID, "components": {"high": {}}}, "component 'low': missing"),
        ({"schema": SCHEMA_ID, "components": []}, "no 'components' object"),
        ([1, 2], "not a clmatcap sidecar: not a JSON object"),
        ({"schema": "other"}, "not a clmatcap sidecar: schema is not"),
    ],
)
def test_sidecars_without_usable_components_are_one_line(tmp_path, data, words):
    path = tmp_path / "m.json"
    path.write_text(json.dumps(data))
    code, _, err = invoke("render", path, "-o", tmp_path / "r.png")
    assert_one_error_line(code, err, str(path), words)


def test_read_sidecar_raises_input_error_naming_the_file(tmp_path):
    png = write_png(tmp_path / "gold.png")
    with pytest.raises(InputError, match=r"gold\.png: not a clmatcap sidecar: not UTF-8"):
        read_sidecar(png)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(InputError, match=r"bad\.json: not a clmatcap sidecar: not JSON"):
        read_sidecar(bad)
    with pytest.raises(InputError, match=r"missing\.json: cannot read sidecar"):
        read_sidecar(tmp_path / "missing.json")


def test_image_writes_never_follow_a_planted_temporary_symlink(tmp_path, monkeypatch):
    # The temporary name is random; a planted file or symlink at a name it
    # draws is skipped, never written through.
    import itertools
    import secrets

    from clmatcap.io.images import read_exr, write_exr

    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    target = tmp_path / "map.exr"
    names = itertools.chain(["deadbeef"], itertools.repeat("cafef00d"))
    monkeypatch.setattr(secrets, "token_hex", lambda n=None: next(names))
    (tmp_path / ".map.deadbeef.tmp.exr").symlink_to(victim)
    write_exr(target, np.full((4, 8, 3), 0.5, np.float32))
    assert victim.read_text() == "keep me"
    pixels, _ = read_exr(target)
    assert pixels.shape == (4, 8, 3)
    assert not (tmp_path / ".map.cafef00d.tmp.exr").exists()
