"""Fuzzing (Hypothesis, bounded): image headers, sidecars, edit files and manifests.

Whatever the bytes, the readers raise only the project's one-line errors
(:class:`clmatcap.errors.ClmatcapError`), the command line answers with one
``clmatcap: error:`` line and a documented exit status, never a traceback, and
nothing is written outside the output folder.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from clmatcap.cli.main import main
from clmatcap.errors import ClmatcapError

FUZZ = settings(
    max_examples=25,
    deadline=3000,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


def _files(folder: Path) -> set[Path]:
    return {p for p in folder.rglob("*")}


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    """Small valid files whose bytes the fuzzers mutate."""
    from clmatcap.io.images import write_exr, write_image
    from clmatcap.validation.synth import demo_matcap

    folder = tmp_path_factory.mktemp("seeds")
    image = demo_matcap(16)
    write_exr(folder / "seed.exr", image)
    write_image(folder / "seed.png", np.clip(image, 0, 1))
    return {name: (folder / name).read_bytes() for name in ("seed.exr", "seed.png")}


def _mutate(data: bytes, edits) -> bytes:
    buf = bytearray(data)
    for position, value in edits:
        if buf:
            buf[position % len(buf)] = value
    return bytes(buf)


@FUZZ
@given(
    which=st.sampled_from(["seed.exr", "seed.png"]),
    edits=st.lists(st.tuples(st.integers(0, 400), st.integers(0, 255)), min_size=1, max_size=12),
    cut=st.one_of(st.none(), st.integers(0, 600)),
)
def test_fuzzed_image_headers_raise_only_one_line_input_errors(seeds, which, edits, cut):
    from clmatcap.io.images import read_matcap

    data = _mutate(seeds[which], edits)
    if cut is not None:
        data = data[:cut]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / which
        path.write_bytes(data)
        try:
            read_matcap(path, max_pixels=1 << 16)
        except ClmatcapError as exc:
            assert "\n" not in str(exc) and str(exc).startswith(str(path))


JSON = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**6), 10**6)
    | st.floats(allow_nan=True)
    | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)
COMPONENT = st.fixed_dictionaries(
    {},
    optional={
        "file": st.one_of(st.just("m.low.exr"), st.just("../../etc/passwd"), JSON),
        "base_color": st.one_of(st.just([0.5, 0.5, 0.5]), JSON),
        "nu": st.one_of(st.floats(allow_nan=True), JSON),
        "mu": st.one_of(st.floats(0, 1), JSON),
    },
)


@FUZZ
@given(
    data=st.one_of(
        JSON,
        st.fixed_dictionaries(
            {"schema": st.just("clmatcap.decomposition/1")},
            optional={
                "components": st.one_of(JSON, st.fixed_dictionaries({"low": COMPONENT, "high": COMPONENT}))
            },
        ),
    )
)
def test_fuzzed_sidecars_are_one_line_and_write_nothing(data):
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        path = tmp / "m.json"
        path.write_text(json.dumps(data))
        before = _files(tmp)
        result = CliRunner().invoke(
            main, ["render", str(path), "-o", str(tmp / "out" / "r.png"), "--size", "8"]
        )
        assert "Traceback" not in result.stderr
        if result.exit_code != 0:
            assert result.exit_code in (1, 2), result.stderr
            lines = [line for line in result.stderr.splitlines() if line.startswith("clmatcap:")]
            assert len(lines) == 1, result.stderr
        assert {p for p in _files(tmp) - before if tmp / "out" not in p.parents and p != tmp / "out"} == set()


EDIT = st.fixed_dictionaries(
    {"op": st.one_of(st.sampled_from(["rotate", "color", "intensity", "paint", "mix", "light"]), JSON)},
    optional={
        "component": st.one_of(st.sampled_from(["low", "high", "both"]), JSON),
        "sat": JSON,
        "saturation": JSON,
        "axis": JSON,
        "degrees": JSON,
        "scale": JSON,
        "source": st.one_of(st.just("../x.json"), JSON),
    },
)


@FUZZ
@given(edits=st.one_of(st.lists(st.one_of(EDIT, JSON), max_size=4), JSON), bom=st.booleans())
def test_fuzzed_edit_files_raise_only_edit_errors(edits, bom):
    from clmatcap.edit.edits import load_edits
    from clmatcap.errors import EditError

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "edits.json"
        path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + json.dumps(edits).encode())
        try:
            loaded = load_edits(path)
        except EditError as exc:
            message = str(exc)
            assert message.startswith(str(path)) and "\n" not in message
            if "unknown field" in message or "edit " in message:
                assert "edit 0" not in message  # entries count from 1
        else:
            assert isinstance(loaded, list)


TOML_VALUE = st.one_of(
    st.integers(-5, 10**5).map(str),
    st.text(alphabet="abcdefghijklmnopqrstuvwxyz./*", max_size=10).map(json.dumps),
    st.sampled_from(
        ["true", "false", "[1, 2, 3]", "[[1, 2, 3, 4]]", '"robust"', '"bogus"', "nan", "[", '"""']
    ),
)
TOML_KEY = st.sampled_from(
    [
        "inputs",
        "output",
        "exclude",
        "builtin",
        "paraboloid_size",
        "opening",
        "colorspace",
        "disk",
        "rois_low",
        "x",
    ]
)


@FUZZ
@given(
    top=st.lists(st.tuples(TOML_KEY, TOML_VALUE), max_size=4),
    defaults=st.lists(st.tuples(TOML_KEY, TOML_VALUE), max_size=3),
    bom=st.booleans(),
)
def test_fuzzed_manifests_raise_only_manifest_errors(top, defaults, bom):
    from clmatcap.batch.manifest import ManifestError, load_manifest

    text = (
        "\n".join(f"{k} = {v}" for k, v in top)
        + "\n[defaults]\n"
        + "\n".join(f"{k} = {v}" for k, v in defaults)
    )
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "job.toml"
        path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + text.encode())
        try:
            load_manifest(path)
        except ManifestError as exc:
            assert str(exc).startswith(str(path)) and "\n" not in str(exc)


CLI_KEY = st.sampled_from(["inputs", "output", "exclude", "opening", "paraboloid_size", "x"])


@settings(
    max_examples=10,
    deadline=10000,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(top=st.lists(st.tuples(CLI_KEY, TOML_VALUE), max_size=4), bom=st.booleans())
def test_fuzzed_manifests_on_the_command_line_write_only_below_the_output(top, bom):
    text = "\n".join(f"{k} = {v}" for k, v in top)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        path = tmp / "m" / "job.toml"
        path.parent.mkdir()
        path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + text.encode())
        before = _files(tmp)
        out = tmp / "out"
        result = CliRunner().invoke(
            main, ["convert", "--manifest", str(path), "-o", str(out), "-j", "1", "--json"]
        )
        assert "Traceback" not in result.stderr
        assert result.exit_code in (0, 1, 2), result.stderr
        if result.exit_code:
            lines = [line for line in result.stderr.splitlines() if line.startswith("clmatcap:")]
            assert len(lines) == 1, result.stderr
        assert {p for p in _files(tmp) - before if p != out and out not in p.parents} == set()
