"""The on-disk format: typed sidecars, set identity, header checks, atomic writes, hashes."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from helpers import component_entry

from clmatcap import __version__
from clmatcap.errors import InputError
from clmatcap.format.files import TEMPORARY, hash_file, sha256_file, sha256_json, write_atomic
from clmatcap.format.integrity import check_set, read_header
from clmatcap.format.sidecar import (
    IDENTITY_ATTRIBUTES,
    SCHEMA_ID,
    Identity,
    Sidecar,
    disk_of,
    exr_attributes,
    frame_of,
    new_sidecar,
    renewed,
    schema,
    settings_digest,
    write_set,
)
from clmatcap.io.images import read_exr, write_exr

S = 8


def entry(name: str, stem: str = "m") -> dict:
    return component_entry(name, stem)


def fresh(size: int = S, settings=None) -> dict:
    return new_sidecar(
        source={"path": "in.png", "sha256": "a" * 64, "width": 16, "height": 16, "colorspace": "srgb"},
        disk={"cx": 8.0, "cy": 8.0, "r": 8.0, "origin": "inscribed"},
        size=size,
        components={"low": entry("low"), "high": entry("high")},
        device="test",
        settings=settings or {"opening": "robust"},
        timings_s={"total": 0.5},
    )


def maps(size: int = S, value: float = 0.5) -> dict:
    return {c: np.full((size, 2 * size, 3), value, np.float32) for c in ("low", "high")}


def test_a_written_set_validates_and_every_file_carries_its_identity(tmp_path):
    data = write_set(tmp_path, "m", fresh(), maps(), write_exr)
    jsonschema.validate(data, schema())
    on_disk = json.loads((tmp_path / "m.json").read_text())
    assert on_disk == data
    identity = Identity.from_json(on_disk["identity"], "m.json")
    assert identity.size == S and identity.version == __version__ and identity.source_sha256 == "a" * 64
    assert identity.settings_sha256 == settings_digest({"opening": "robust"})
    for name in ("low", "high"):
        width, height, attributes = read_header(tmp_path / f"m.{name}.exr")
        assert (width, height) == (2 * S, S)
        assert attributes["clmatcap:component"] == name and attributes["clmatcap:schema"] == SCHEMA_ID
        assert {k: attributes[a] for k, a in IDENTITY_ATTRIBUTES.items()} == identity.to_json()
        assert on_disk["components"][name]["bytes"] == (tmp_path / f"m.{name}.exr").stat().st_size
    assert check_set(tmp_path / "m.json").identity == identity


def test_each_write_draws_a_new_set_id():
    a, b = fresh(), fresh()
    assert a["identity"]["set"] != b["identity"]["set"]
    assert {k: v for k, v in a["identity"].items() if k != "set"} == {
        k: v for k, v in b["identity"].items() if k != "set"
    }
    again = renewed(a, 2 * S)
    assert again["identity"]["set"] != a["identity"]["set"] and again["identity"]["size"] == 2 * S
    assert again["paraboloid"]["size"] == 2 * S and a["paraboloid"]["size"] == S  # a copy


def test_the_sidecar_comes_last_so_a_kill_between_renames_is_recognised(tmp_path):
    """A write killed after its first map was renamed: the new map sits beside the old sidecar."""
    write_set(tmp_path, "m", fresh(), maps(value=0.25), write_exr)

    def killed_after_one(path, image, *, attributes):
        if path.name == "m.high.exr":
            raise KeyboardInterrupt  # the kill, before the high map is renamed; the low one is written
        write_exr(path, image, attributes=attributes)

    with pytest.raises(KeyboardInterrupt):
        write_set(tmp_path, "m", fresh(size=2 * S), maps(size=2 * S), killed_after_one)
    assert json.loads((tmp_path / "m.json").read_text())["paraboloid"]["size"] == S  # the old sidecar
    with pytest.raises(InputError, match=r"m\.(low|high)\.exr: .*(differs|says)"):
        check_set(tmp_path / "m.json")
    assert not [p for p in tmp_path.iterdir() if TEMPORARY.match(p.name)]


@pytest.mark.parametrize(
    "damage, words",
    [
        (lambda d: (d / "m.low.exr").write_bytes(b""), "0 bytes"),
        (lambda d: (d / "m.high.exr").unlink(), "no such file"),
        (
            lambda d: (
                os.replace(d / "m.high.exr", d / "m.low.exr")
                or write_exr(d / "m.high.exr", np.zeros((S, 2 * S, 3), np.float32))
            ),
            "m.low.exr",
        ),
    ],
)
def test_check_set_names_the_file_and_what_is_wrong(tmp_path, damage, words):
    write_set(tmp_path, "m", fresh(), maps(), write_exr)
    damage(tmp_path)
    with pytest.raises(InputError) as info:
        check_set(tmp_path / "m.json")
    message = str(info.value)
    assert words in message and "\n" not in message and str(tmp_path) in message


def test_a_swapped_pair_is_recognised_from_the_headers(tmp_path):
    data = write_set(tmp_path, "m", fresh(), maps(), write_exr)
    low, high = (tmp_path / "m.low.exr").read_bytes(), (tmp_path / "m.high.exr").read_bytes()
    (tmp_path / "m.low.exr").write_bytes(high)
    (tmp_path / "m.high.exr").write_bytes(low)
    for name, blob in (("low", high), ("high", low)):  # even with byte sizes that agree
        data["components"][name]["bytes"] = len(blob)
    (tmp_path / "m.json").write_text(json.dumps(data))
    with pytest.raises(InputError, match="holds component 'high', not 'low'"):
        check_set(tmp_path / "m.json")


def test_a_resized_map_with_the_right_attributes_is_recognised(tmp_path):
    data = write_set(tmp_path, "m", fresh(), maps(), write_exr)
    write_exr(
        tmp_path / "m.low.exr",
        np.zeros((2 * S, 4 * S, 3), np.float32),
        attributes=exr_attributes(data, "low"),
    )
    data["components"]["low"]["bytes"] = (tmp_path / "m.low.exr").stat().st_size
    (tmp_path / "m.json").write_text(json.dumps(data))
    with pytest.raises(InputError, match=f"map is {4 * S}x{2 * S}, but .* says {2 * S}x{S}"):
        check_set(tmp_path / "m.json")


def test_older_sidecars_without_identity_still_parse(tmp_path):
    data = fresh()
    data.pop("identity")
    jsonschema.validate(data, schema())
    sidecar = Sidecar.parse(data, tmp_path / "old.json")
    assert sidecar.identity is None and sidecar.components["low"].nu == 0.1


@pytest.mark.parametrize(
    "edit, words",
    [
        (lambda d: d["components"]["low"].update(file="../../etc/passwd"), "file must be a file name beside"),
        (lambda d: d["components"]["low"].update(bytes="12"), "bytes must be an integer"),
        (lambda d: d["identity"].update(size="8"), "identity.size must be an integer"),
        (lambda d: d["identity"].update(set=3), "identity.set must be a string"),
        (lambda d: d.update(identity=[]), "identity must be an object"),
        (lambda d: d["components"]["high"].update(mu=2), "component 'high': mu must be a number in [0, 1]"),
    ],
)
def test_hostile_fields_are_one_line_naming_file_and_field(tmp_path, edit, words):
    data = fresh()
    edit(data)
    path = tmp_path / "h.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError) as info:
        Sidecar.read(path)
    assert str(info.value).startswith(f"{path}: ") and words in str(info.value)


def test_a_bom_sidecar_is_read(tmp_path):
    path = tmp_path / "bom.json"
    path.write_bytes(b"\xef\xbb\xbf" + json.dumps(fresh()).encode())
    assert Sidecar.read(path).components["high"].mu == 0.7


def test_disk_of_takes_finite_numbers_only():
    assert disk_of({"disk": {"cx": 1, "cy": 2.5, "r": 3}}) == (1.0, 2.5, 3.0)
    for bad in (
        {"cx": "1", "cy": 2, "r": 3},
        {"cx": 1, "cy": 2, "r": 0},
        {"cx": 1, "cy": 2, "r": float("nan")},
        [],
    ):
        assert disk_of({"disk": bad}) is None
    assert disk_of("nope") is None
    data = {"disk": {"cx": 1, "cy": 2.5, "r": 3}, "source": {"width": 40, "height": 30}}
    assert frame_of(data) == (1.0, 2.5, 3.0, 40, 30)
    data["source"]["width"] = "40"
    assert frame_of(data) is None


def test_one_hash_helper(tmp_path):
    path = tmp_path / "f.bin"
    data = os.urandom(3 << 20)
    path.write_bytes(data)
    assert sha256_file(path) == hashlib.sha256(data).hexdigest()
    digest, head = hash_file(path, head=70000)
    assert digest == hashlib.sha256(data).hexdigest() and head == data[:70000]
    assert sha256_json({"b": 1, "a": [1, 2]}) == sha256_json({"a": [1, 2], "b": 1})


def test_write_atomic_keeps_the_suffix_last_and_cleans_up(tmp_path):
    seen = []

    def write(tmp: Path) -> None:
        seen.append(tmp.name)
        tmp.write_bytes(b"ok")

    write_atomic(tmp_path / "a.exr", write, suffix_last=True)
    assert (
        TEMPORARY.match(seen[0])
        and seen[0].endswith(".tmp.exr")
        and (tmp_path / "a.exr").read_bytes() == b"ok"
    )

    def fail(tmp: Path) -> None:
        tmp.write_bytes(b"half")
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError):
        write_atomic(tmp_path / "b.json", fail)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.exr"]


def test_write_atomic_names_the_target_when_the_folder_is_missing(tmp_path):
    with pytest.raises(OSError, match=r"nowhere/x\.json: cannot write"):
        write_atomic(tmp_path / "nowhere" / "x.json", lambda tmp: None)


def test_read_exr_sees_the_attributes_write_set_puts(tmp_path):
    data = write_set(tmp_path, "m", fresh(), maps(), write_exr)
    _, attributes = read_exr(tmp_path / "m.high.exr")
    assert attributes["clmatcap:set"] == data["identity"]["set"]
    assert attributes["clmatcap:mu"] == pytest.approx(0.7)
