"""Hardening: globs that climb out, symlink loops, unreadable folders, wrong sidecars, damaged sets."""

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


# ----------------------------------------------------------------------------- 5. output identity


@pytest.fixture(scope="module")
def two_sets(tmp_path_factory):
    """One input converted twice: at SIZE into ``a/``, at SIZE // 2 into ``b/`` (a set of another write)."""
    root = tmp_path_factory.mktemp("sets")
    src = write_png(root / "in" / "gold.png")
    for folder, size in (("a", SIZE), ("b", SIZE // 2)):
        code, out, err = invoke("convert", src, "-o", root / folder, "--size", size, "-j", 1)
        assert code == 0, err
    return root, src


def _damage(out: Path, other: Path, kind: str) -> None:
    """Leave ``out``'s set as a kill or an accident would."""
    low, high = out / "gold.low.exr", out / "gold.high.exr"
    if kind == "kill_between_renames":  # the new low map renamed into place, the old sidecar still there
        low.write_bytes((other / "gold.low.exr").read_bytes())
    elif kind == "zero_bytes":
        low.write_bytes(b"")
    elif kind == "truncated":
        data = high.read_bytes()
        high.write_bytes(data[: len(data) * 2 // 3])
    elif kind == "swapped":
        a, b = low.read_bytes(), high.read_bytes()
        low.write_bytes(b)
        high.write_bytes(a)
    elif kind == "resized":
        from clmatcap.io.images import read_exr, write_exr

        pixels, attributes = read_exr(low)
        attributes.pop("channels")
        write_exr(low, np.repeat(np.repeat(pixels, 2, axis=0), 2, axis=1), attributes=attributes)


KINDS = ["kill_between_renames", "zero_bytes", "truncated", "swapped", "resized"]


@pytest.mark.parametrize("kind", KINDS)
def test_a_damaged_or_mixed_set_is_converted_again(two_sets, tmp_path, kind):
    import shutil

    root, src = two_sets
    out = tmp_path / "out"
    shutil.copytree(root / "a", out)
    code, stdout, err = invoke("convert", src, "-o", out, "--size", SIZE, "-j", 1, "--json")
    assert code == 0 and json.loads(stdout)["totals"]["skipped"] == 1, err  # intact: trusted
    _damage(out, root / "b", kind)
    code, stdout, err = invoke("convert", src, "-o", out, "--size", SIZE, "-j", 1, "--json")
    assert code == 0, err
    assert json.loads(stdout)["totals"]["converted"] == 1, err
    assert "previous outputs not usable" in err
    from clmatcap.format.integrity import check_set

    assert check_set(out / "gold.json").identity.size == SIZE


@pytest.mark.parametrize("command,output", [("render", "r.png"), ("bake", "b.png")])
@pytest.mark.parametrize("kind", KINDS)
def test_render_and_bake_refuse_a_damaged_or_mixed_set_in_one_line(two_sets, tmp_path, kind, command, output):
    import shutil

    root, _ = two_sets
    out = tmp_path / "out"
    shutil.copytree(root / "a", out)
    _damage(out, root / "b", kind)
    code, _, err = invoke(command, out / "gold.json", "-o", tmp_path / output)
    assert_one_error_line(code, err, "gold.")
    assert not (tmp_path / output).exists()


def test_every_file_of_a_set_carries_the_same_identity(two_sets):
    from clmatcap.format.integrity import read_header
    from clmatcap.format.sidecar import IDENTITY_ATTRIBUTES, schema

    root, src = two_sets
    data = json.loads((root / "a" / "gold.json").read_text())
    import jsonschema

    jsonschema.validate(data, schema())
    identity = data["identity"]
    assert identity["size"] == SIZE and identity["source_sha256"] == data["source"]["sha256"]
    for name in ("low", "high"):
        width, height, attributes = read_header(root / "a" / f"gold.{name}.exr")
        assert (width, height) == (2 * SIZE, SIZE)
        assert {k: attributes[a] for k, a in IDENTITY_ATTRIBUTES.items()} == identity
        assert data["components"][name]["bytes"] == (root / "a" / f"gold.{name}.exr").stat().st_size
    other = json.loads((root / "b" / "gold.json").read_text())["identity"]
    assert other["set"] != identity["set"] and other["settings_sha256"] != identity["settings_sha256"]


# ----------------------------------------------------------------------------- 6, 7. runs sharing a folder


def test_a_second_run_leaves_the_first_runs_temporaries_alone(tmp_path):
    from clmatcap.batch.plan import Job, clean_temporaries
    from clmatcap.decompose.pipeline import Settings

    out = tmp_path / "out"
    out.mkdir()
    job = Job(index=0, source=tmp_path / "gold.png", outdir=out, stem="gold", settings=Settings())
    inflight = out / ".gold.low.0123abcd.tmp.exr"
    inflight.write_bytes(b"being written")
    with clean_temporaries([job]) as removed:  # the first run: alone, cleans, then holds the folder
        assert removed == 1 and not inflight.exists()
        inflight.write_bytes(b"being written")  # its own file in flight
        with clean_temporaries([job]) as removed_by_second:  # a second run into the same folder
            assert removed_by_second == 0 and inflight.exists()
    with clean_temporaries([job]) as removed:  # the first run is gone: a leftover now
        assert removed == 1 and not inflight.exists()


def test_a_live_writers_temporary_file_is_never_removed(tmp_path):
    from clmatcap.batch.plan import Job, remove_stale_temporaries
    from clmatcap.decompose.pipeline import Settings
    from clmatcap.format.files import write_atomic

    job = Job(index=0, source=tmp_path / "gold.png", outdir=tmp_path, stem="gold", settings=Settings())
    seen = {}

    def write(tmp: Path) -> None:  # while the writer holds its file, a cleaner runs
        tmp.write_bytes(b"x")
        seen["removed"] = remove_stale_temporaries([job])
        seen["exists"] = tmp.exists()

    write_atomic(tmp_path / "gold.json", write)
    assert seen == {"removed": 0, "exists": True}
    assert (tmp_path / "gold.json").read_bytes() == b"x"


def test_the_tool_does_not_convert_its_own_outputs(two_sets, tmp_path):
    import shutil

    root, src = two_sets
    lib = tmp_path / "lib"
    shutil.copytree(root / "a", lib)
    shutil.copy(src, lib / "gold.png")
    (lib / "gold.json").unlink()  # a killed run's unpaired maps
    (lib / "report_files").mkdir()  # an HTML report's thumbnails kept inside the library
    write_png(lib / "report_files" / "gold.low.png")
    (lib / "report.html").write_text("<html></html>")
    write_png(lib / "keep_files" / "real.png")  # a folder that merely ends in _files: still walked
    found = sorted(s.path.relative_to(lib).as_posix() for s in discover([lib]))
    assert found == ["gold.png", "keep_files/real.png"]
    found = sorted(s.path.relative_to(lib).as_posix() for s in discover([str(lib) + "/**/*"]))
    assert found == ["gold.png", "keep_files/real.png"]


def test_convert_and_edits_write_the_same_header_attributes(two_sets, tmp_path):
    from clmatcap.edit.appearance import Appearance
    from clmatcap.format.integrity import check_set, read_header

    root, _ = two_sets
    app = Appearance.load(root / "a" / "gold.json")
    app.low.intensity = 0.5
    app.save(tmp_path, "edited")
    saved = check_set(tmp_path / "edited.json")  # a consistent set of its own
    assert saved.identity.set != check_set(root / "a" / "gold.json").identity.set
    for name in ("low", "high"):
        converted = read_header(root / "a" / f"gold.{name}.exr")[2]
        edited = read_header(tmp_path / f"edited.{name}.exr")[2]
        assert sorted(converted) == sorted(edited)
        assert edited["clmatcap:source_sha256"] == converted["clmatcap:source_sha256"]
