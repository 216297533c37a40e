"""Batch job manifests (TOML): what to convert, where to, and with which settings.

A manifest names a job's inputs, its output folder, the default settings and
per-file overrides.  Every path and glob in it is relative to the manifest
file itself, so a manifest works from any working directory::

    description = "the real sample MatCaps"
    output = "../out/realset"             # output folder; `convert -o` overrides it
    inputs = ["../../shared/matcaps"]     # files, folders (walked recursively) or globs
    exclude = ["../../shared/matcaps/LICENSES/**"]   # optional globs
    builtin = false                       # true, or a list of names: clmatcap's generated MatCaps

    [defaults]                            # any of these; omitted ones keep clmatcap's defaults
    paraboloid_size = 256                 # S (maps are 2S x S); default: the disk's diameter
    opening = "blocks"                    # or "reference"
    colorspace = "auto"                   # "auto", "srgb" or "linear" (integer images)
    signal = "auto"                       # "auto", "value" or "derivative"
    separate = false                      # run the opening even on layered EXRs
    keep_layers = false                   # also write the MatCap-space components
    disk = [256.0, 256.0, 250.0]          # CX, CY, R in pixels (rarely a default)

    [[file]]                              # per-file overrides, applied in order
    path = "../../shared/matcaps/imp_*.png"   # a path or glob, or a list of them
    colorspace = "linear"                 # any [defaults] key except keep_layers, and:
    rois_low = [[100, 120, 160, 180]]     # X0, Y0, X1, Y1 boxes (end exclusive)
    rois_high = [[300, 80, 340, 120]]
    skip = true                           # leave the file out (reported as skipped)
    note = "why"                          # shown in the report with a skip

Globs follow :mod:`glob` (``*``, ``?``, ``[...]``, and ``**`` for any depth).
Errors (bad TOML, unknown keys, wrong types or values) raise
:class:`ManifestError` with one line ``FILE:LINE: what is wrong``.
"""

from __future__ import annotations

import dataclasses
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

from clmatcap.errors import SettingsError, UsageError, one_line, os_error_reason
from clmatcap.settings import Settings, check_setting

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

#: Settings keys a manifest may set, in [defaults] and in [[file]] tables.
SETTING_KEYS = (
    "paraboloid_size",
    "opening",
    "colorspace",
    "signal",
    "signal_low",
    "signal_high",
    "separate",
    "disk",
    "rois_low",
    "rois_high",
    "rim_band",
    "working_space",
    "denoise",
)
TOP_KEYS = ("description", "output", "inputs", "exclude", "builtin", "defaults", "file")
DEFAULT_KEYS = SETTING_KEYS + ("keep_layers",)
FILE_KEYS = ("path", "skip", "note") + SETTING_KEYS
_GLOB_CHARS = re.compile(r"[*?\[]")


class ManifestError(UsageError):
    """A manifest cannot be used; the message is ``FILE:LINE: reason`` on one line."""


def has_glob(text: str) -> bool:
    """Whether a path holds glob wildcards (``*``, ``?``, ``[``)."""
    return bool(_GLOB_CHARS.search(text))


def glob_regex(pattern: str) -> re.Pattern:
    """A regular expression matching the POSIX paths that :mod:`glob` would match for ``pattern``.

    ``*`` and ``?`` stay within one folder, ``**`` as a whole component spans
    any number of folders (none included), ``[...]`` is a character class.

    Parameters
    ----------
    pattern : str
        A normalised absolute POSIX path with wildcards.

    Returns
    -------
    re.Pattern
    """
    out = []
    i, n = 0, len(pattern)
    while i < n:
        c = pattern[i]
        if pattern.startswith("**/", i) and (i == 0 or pattern[i - 1] == "/"):
            out.append("(?:[^/]*/)*")
            i += 3
        elif pattern.startswith("**", i) and (i == 0 or pattern[i - 1] == "/") and i + 2 == n:
            out.append(".*")
            i += 2
        elif c == "*":
            out.append("[^/]*")
            i += 1
        elif c == "?":
            out.append("[^/]")
            i += 1
        elif c == "[":
            j = pattern.find(
                "]", i + 2 if pattern.startswith("[!", i) or pattern.startswith("[]", i) else i + 1
            )
            if j < 0:
                out.append(re.escape(c))
                i += 1
            else:
                body = pattern[i + 1 : j]
                if body.startswith("!"):
                    body = "^" + body[1:]
                out.append("[" + body.replace("\\", "\\\\") + "]")
                i = j + 1
        else:
            out.append(re.escape(c))
            i += 1
    return re.compile("".join(out) + r"\Z")


def normalise(path: str | os.PathLike) -> str:
    """An absolute, normalised POSIX path string (no symlinks resolved), for matching."""
    return Path(os.path.normpath(os.path.abspath(path))).as_posix()


@dataclass(frozen=True)
class FileRule:
    """One ``[[file]]`` table: overrides for the inputs matching its paths."""

    patterns: tuple[str, ...]
    regexes: tuple[re.Pattern, ...]
    settings: dict
    skip: bool = False
    note: str | None = None
    line: int | None = None

    def matches(self, source: str | os.PathLike) -> bool:
        """Whether an input file (any path form) is one of this rule's."""
        text = normalise(source)
        return any(r.match(text) for r in self.regexes)


@dataclass
class Manifest:
    """A loaded manifest; paths are absolute (resolved against the manifest's folder).

    Attributes
    ----------
    path : pathlib.Path
        The manifest file.
    output : pathlib.Path or None
        The output folder, when the manifest names one.
    inputs : list of (str, int or None)
        Input paths or globs, absolute, with the line they came from.
    exclude : list of str
        Absolute globs of files to leave out.
    builtin : list of str or None or True
        The built-in generated MatCaps to convert: True for all, a list of
        names, or None for none.
    defaults : dict
        Settings field → value (tuples where :class:`clmatcap.decompose.pipeline.Settings` takes them).
    keep_layers : bool
    rules : list of FileRule
    description : str
    """

    path: Path
    output: Path | None
    inputs: list[tuple[str, int | None]]
    exclude: list[str]
    builtin: list[str] | bool | None
    defaults: dict
    keep_layers: bool = False
    rules: list[FileRule] = field(default_factory=list)
    description: str = ""

    @property
    def base(self) -> Path:
        """The folder every relative path in the manifest is relative to."""
        return self.path.parent

    def excluded(self, source: str | os.PathLike) -> bool:
        """Whether a found input matches one of the ``exclude`` globs."""
        text = normalise(source)
        return any(glob_regex(normalise(p)).match(text) for p in self.exclude)

    def settings_for(self, source: str | os.PathLike, base):
        """The settings, skip flag and note for one input.

        Parameters
        ----------
        source : path-like
            The input file.
        base : clmatcap.decompose.pipeline.Settings
            The run's settings before per-file overrides (defaults, then the
            command line's explicit options).

        Returns
        -------
        settings : clmatcap.decompose.pipeline.Settings
        skip : bool
        note : str or None
            The skip's note (or a description of the rule that skipped it).

        Raises
        ------
        ManifestError
            The overrides make invalid settings (named by the rule's line).
        """
        values = {}
        skip, note = False, None
        for rule in self.rules:
            if rule.matches(source):
                values.update(rule.settings)
                if rule.skip:
                    skip = True
                    note = rule.note or f"skip = true in {self.path.name} (line {rule.line})"
                try:
                    dataclasses.replace(base, **values)
                except ValueError as exc:
                    raise ManifestError(f"{self.path}:{rule.line}: {exc}") from exc
        return dataclasses.replace(base, **values), skip, note

    def unused_rules(self, sources) -> list[FileRule]:
        """The ``[[file]]`` rules that match none of ``sources`` (likely typos)."""
        texts = [normalise(s) for s in sources]
        return [r for r in self.rules if not any(rx.match(t) for rx in r.regexes for t in texts)]


# ----------------------------------------------------------------------------- loading


_HEADER = re.compile(r"""^\s*(\[\[?)\s*([A-Za-z0-9_\-."' ]+?)\s*\]\]?\s*(?:#.*)?$""")
_KEY = re.compile(r"""^\s*(["']?)([A-Za-z0-9_\-]+)\1\s*=""")


def key_line(text: str, table: str | None, index: int | None, key: str | None) -> int | None:
    """The 1-based line where ``key`` is set in a TOML text (best effort).

    Parameters
    ----------
    text : str
        The TOML source.
    table : str or None
        The table (``"defaults"``, ``"file"``) or None for the top level.
    index : int or None
        For an array of tables (``[[file]]``), which one (0-based).
    key : str or None
        The key; None for the table's header line.

    Returns
    -------
    int or None
        The key's line, else the table's header line, else None.
    """
    current: tuple[str | None, int | None] = (None, None)
    counts: dict[str, int] = {}
    header = None
    for number, line in enumerate(text.splitlines(), 1):
        m = _HEADER.match(line)
        if m:
            name = m.group(2).strip().strip("\"'")
            if m.group(1) == "[[":
                counts[name] = counts.get(name, 0) + 1
                current = (name, counts[name] - 1)
            else:
                current = (name, None)
            if current == (table, index):
                if key is None:
                    return number
                header = number
            continue
        if current == (table, index) and key is not None:
            k = _KEY.match(line)
            if k and k.group(2) == key:
                return number
    return header


class _Checker:
    """Type checks that report ``FILE:LINE: message``."""

    def __init__(self, path: Path, text: str):
        self.path, self.text = path, text

    def fail(
        self, message: str, table: str | None = None, index: int | None = None, key: str | None = None
    ) -> ManifestError:
        line = key_line(self.text, table, index, key)
        where = f"{self.path}:{line}" if line else f"{self.path}"
        prefix = ""
        if table == "file" and index is not None:
            prefix = f"[[file]] #{index + 1}: "
        elif table:
            prefix = f"[{table}]: "
        return ManifestError(f"{where}: {prefix}{message}")

    def keys(self, data: dict, allowed: tuple[str, ...], table=None, index=None) -> None:
        for key in data:
            if key not in allowed:
                raise self.fail(
                    f"unknown key {key!r} (expected one of: {', '.join(allowed)})", table, index, key
                )

    def setting(self, key: str, value, table, index):
        """Validate one value by the settings model (or a manifest-only flag) and return it as stored."""
        if key in ("keep_layers", "skip"):
            if not isinstance(value, bool):
                raise self.fail(f"{key} must be true or false, got {value!r}", table, index, key)
            return value
        if key == "note":
            if not isinstance(value, str):
                raise self.fail(f"note must be a string, got {value!r}", table, index, key)
            return value
        try:
            return check_setting(key, value)
        except SettingsError as exc:
            raise self.fail(str(exc), table, index, key) from exc

    def paths(self, key: str, value, table=None, index=None) -> list[str]:
        items = [value] if isinstance(value, str) else value
        if not isinstance(items, list) or not items or not all(isinstance(v, str) and v for v in items):
            raise self.fail(f"{key} must be a path or a non-empty list of paths (strings)", table, index, key)
        return items


def _read_toml(path: Path) -> tuple[str, dict]:
    """The manifest's text (UTF-8, a byte order mark allowed) and its parsed TOML."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        reason = os_error_reason(exc) if isinstance(exc, OSError) else f"not UTF-8 text ({exc.reason})"
        raise ManifestError(f"{path}: cannot read manifest: {reason}") from exc
    try:
        return text, tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message = one_line(exc)
        m = re.search(r"\(at line (\d+), column (\d+)\)", message)
        if m:
            message = message[: m.start()].strip()
            raise ManifestError(
                f"{path}:{m.group(1)}: invalid TOML: {message} (column {m.group(2)})"
            ) from exc
        raise ManifestError(f"{path}: invalid TOML: {message}") from exc


def _top_level(check: _Checker, data: dict, absolute) -> dict:
    """description, output, inputs, exclude and builtin, checked (paths made absolute)."""
    description = data.get("description", "")
    if not isinstance(description, str):
        raise check.fail("description must be a string", key="description")
    output = data.get("output")
    if output is not None:
        if not isinstance(output, str) or not output:
            raise check.fail("output must be a folder path (a string)", key="output")
        output = Path(absolute(output))
    inputs = []
    if "inputs" in data:
        line = key_line(check.text, None, None, "inputs")
        inputs = [(absolute(item), line) for item in check.paths("inputs", data["inputs"])]
    exclude = [absolute(p) for p in check.paths("exclude", data["exclude"])] if "exclude" in data else []
    builtin = data.get("builtin")
    if builtin is False:
        builtin = None
    elif builtin is not None and builtin is not True:
        if not isinstance(builtin, list) or not all(isinstance(b, str) and b for b in builtin):
            raise check.fail("builtin must be true, false or a list of names", key="builtin")
    if not inputs and not builtin:
        raise ManifestError(f"{check.path}: the manifest names no inputs (set `inputs` or `builtin`)")
    return {
        "description": description,
        "output": output,
        "inputs": inputs,
        "exclude": exclude,
        "builtin": builtin,
    }


def _defaults(check: _Checker, data: dict) -> tuple[dict, bool]:
    """The [defaults] table as Settings values, and keep_layers."""
    defaults_data = data.get("defaults", {})
    if not isinstance(defaults_data, dict):
        raise check.fail("defaults must be a table ([defaults])", key="defaults")
    check.keys(defaults_data, DEFAULT_KEYS, "defaults")
    defaults = {k: check.setting(k, v, "defaults", None) for k, v in defaults_data.items()}
    keep_layers = bool(defaults.pop("keep_layers", False))
    try:
        Settings(**defaults)
    except SettingsError as exc:
        raise check.fail(str(exc), "defaults") from exc
    return defaults, keep_layers


def _file_rules(check: _Checker, data: dict, absolute) -> list[FileRule]:
    """The [[file]] tables, checked, in order."""
    files = data.get("file", [])
    if not isinstance(files, list) or not all(isinstance(f, dict) for f in files):
        raise check.fail("file must be an array of tables ([[file]])", key="file")
    rules = []
    for index, entry in enumerate(files):
        check.keys(entry, FILE_KEYS, "file", index)
        if "path" not in entry:
            raise check.fail("needs a `path` (a path or glob relative to the manifest)", "file", index)
        patterns = tuple(absolute(p) for p in check.paths("path", entry["path"], "file", index))
        settings = {k: check.setting(k, v, "file", index) for k, v in entry.items() if k in SETTING_KEYS}
        rules.append(
            FileRule(
                patterns=patterns,
                regexes=tuple(glob_regex(normalise(p)) for p in patterns),
                settings=settings,
                skip=check.setting("skip", entry["skip"], "file", index) if "skip" in entry else False,
                note=check.setting("note", entry["note"], "file", index) if "note" in entry else None,
                line=key_line(check.text, "file", index, None),
            )
        )
    return rules


def load_manifest(path: str | os.PathLike) -> Manifest:
    """Read and check a manifest.

    Parameters
    ----------
    path : path-like
        The TOML file (UTF-8; a byte order mark is allowed).

    Returns
    -------
    Manifest

    Raises
    ------
    ManifestError
        The file cannot be read, is not TOML, or holds an unknown key or a
        wrong value; the message names the file and line.
    """
    path = Path(path)
    text, data = _read_toml(path)
    check = _Checker(path, text)
    check.keys(data, TOP_KEYS)
    base = path.parent

    def absolute(p: str) -> str:
        return os.path.normpath(os.path.join(os.path.abspath(base), os.path.expanduser(p)))

    top = _top_level(check, data, absolute)
    defaults, keep_layers = _defaults(check, data)
    return Manifest(
        path=path,
        defaults=defaults,
        keep_layers=keep_layers,
        rules=_file_rules(check, data, absolute),
        **top,
    )


__all__ = [
    "Manifest",
    "FileRule",
    "ManifestError",
    "load_manifest",
    "glob_regex",
    "has_glob",
    "key_line",
    "normalise",
]
