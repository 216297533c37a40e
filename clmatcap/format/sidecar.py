"""The JSON sidecar that goes with each EXR pair, and its schema.

The schemas (``clmatcap/format/schemas/decomposition-1.schema.json`` for sidecars,
``report-1.schema.json`` for batch reports; JSON Schema draft 2020-12) are
part of the package; :func:`schema` and :func:`report_schema` load them, and
the tests validate every sidecar and report against them.
"""

from __future__ import annotations

import json
import os
import secrets
from importlib import resources
from pathlib import Path

SCHEMA_ID = "clmatcap.decomposition/1"
SCHEMA_FILE = "decomposition-1.schema.json"
REPORT_SCHEMA_FILE = "report-1.schema.json"


def schema(name: str = SCHEMA_FILE) -> dict:
    """A JSON Schema of the package (default: the sidecar's), as a dict."""
    text = (resources.files("clmatcap.format") / "schemas" / name).read_text(encoding="utf-8")
    return json.loads(text)


def report_schema() -> dict:
    """The JSON Schema of ``clmatcap convert --report`` files."""
    return schema(REPORT_SCHEMA_FILE)


def _create_temporary(path: Path) -> tuple[int, Path]:
    """Create a new, empty temporary file beside ``path``: ``.NAME.<8 hex>.tmp``.

    O_EXCL (and O_NOFOLLOW): a file or a symlink planted at the name makes
    the creation fail instead of writing through it; a fresh random name is
    then tried.  The name pattern is the one the runner removes after a
    killed run.  Mode 0o666 less the umask, as a plain ``open`` would give.
    """
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    for _ in range(64):
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"{path}: no free temporary name beside it")


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write text to a new temporary file beside ``path``, fsync it, then rename it onto ``path``.

    ``os.replace`` swaps the directory entry, so a symlink at ``path`` is
    replaced, never written through; the temporary file is removed on failure.
    """
    path = Path(path)
    fd, tmp = _create_temporary(path)
    try:
        with open(fd, "w", encoding="utf-8") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_json_atomic(path: str | os.PathLike, data: dict) -> None:
    """Write JSON atomically (:func:`write_text_atomic`); NaN and infinities are refused."""
    write_text_atomic(path, json.dumps(data, indent=2, allow_nan=False) + "\n")


def read_sidecar(path: str | os.PathLike) -> dict:
    """Load a sidecar.

    Raises
    ------
    InputError
        (a ValueError) ``PATH: not a clmatcap sidecar: <reason>`` when the file
        cannot be read, is not UTF-8 JSON (an image given by mistake) or is
        not of this schema; ``PATH: cannot read sidecar: <reason>`` when it is
        missing or unreadable.  Always one line naming the file.
    """
    from clmatcap.errors import InputError

    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read sidecar: {(exc.strerror or str(exc)).lower()}") from exc
    try:
        data = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:  # a ValueError, but its text names no file (a PNG given by mistake)
        raise InputError(
            f"{path}: not a clmatcap sidecar: not UTF-8 text (an image? give NAME.json)"
        ) from exc
    except json.JSONDecodeError as exc:
        raise InputError(
            f"{path}: not a clmatcap sidecar: not JSON ({exc.msg} at line {exc.lineno})"
        ) from exc
    except RecursionError as exc:  # deeply nested arrays
        raise InputError(f"{path}: not a clmatcap sidecar: JSON nested too deeply") from exc
    if not isinstance(data, dict):
        raise InputError(f"{path}: not a clmatcap sidecar: not a JSON object")
    if data.get("schema") != SCHEMA_ID:
        raise InputError(f"{path}: not a clmatcap sidecar: schema is not {SCHEMA_ID}")
    return data


# ----------------------------------------------------------------------------- quality verdicts

#: Quality verdicts, best first: a file's verdict is the worst of its components'.
VERDICTS = ("ok", "suspect", "degenerate")


def worst_verdict(verdicts) -> str:
    """The worst of some verdicts (``ok`` for none)."""
    return max(verdicts, key=VERDICTS.index, default="ok")


def _reasons(value, prefix: str = "") -> list[dict]:
    """``[{code, hint}]`` from a file's ``reasons``, non-strings made strings, anything else dropped."""
    out = []
    for r in value if isinstance(value, list) else []:
        if isinstance(r, dict) and r.get("code") is not None:
            out.append({"code": prefix + str(r["code"]), "hint": str(r.get("hint") or r["code"])})
    return out


def normal_quality(value, prefix: str = "") -> dict:
    """A ``quality`` object as the schema has it, from whatever a file holds.

    Absent (None) is ``ok`` with no reasons: sidecars older than the field.
    A verdict that is not one of :data:`VERDICTS` is taken as ``suspect``
    (with a reason saying so) rather than passed as ``ok``.  ``prefix`` goes
    before every code (``low:``).
    """
    if not isinstance(value, dict):
        return {"verdict": "ok", "reasons": []}
    verdict = value.get("verdict", "ok")
    reasons = _reasons(value.get("reasons"), prefix)
    if verdict not in VERDICTS:
        reasons.append(
            {"code": prefix + "unknown_verdict", "hint": f"unknown quality verdict {str(verdict)[:40]!r}"}
        )
        verdict = "suspect"
    return {"verdict": verdict, "reasons": reasons}


def quality_of(sidecar: dict) -> dict:
    """A sidecar's overall quality: its top-level ``quality``, else derived from its components'.

    The derived one is what the top level holds: the worst component
    verdict, and every component's reasons with codes prefixed ``low:`` or
    ``high:``.  A sidecar with no quality anywhere is ``ok``.
    """
    if not isinstance(sidecar, dict):
        return normal_quality(None)
    if isinstance(sidecar.get("quality"), dict):
        return normal_quality(sidecar["quality"])
    comps = sidecar.get("components") if isinstance(sidecar.get("components"), dict) else {}
    parts = []
    for name in ("low", "high"):
        comp = comps.get(name) if isinstance(comps.get(name), dict) else {}
        parts.append(normal_quality(comp.get("quality"), f"{name}:"))
    return {
        "verdict": worst_verdict(p["verdict"] for p in parts),
        "reasons": [r for p in parts for r in p["reasons"]],
    }


def _printable(text) -> str:
    # Hints come from files: no newline or terminal escape reaches the log line.
    return " ".join("".join(c if c.isprintable() else " " for c in str(text)).split())


def reason_text(reason: dict) -> str:
    """A reason's hint with its component in front (``low: <hint>``), from the code's ``low:`` prefix.

    A hint that already starts with its component (as
    :func:`clmatcap.decompose.quality.combine` writes them) is left as it is.
    """
    component, sep, _ = str(reason.get("code", "")).partition(":")
    hint = str(reason.get("hint"))
    return f"{component}: {hint}" if sep and not hint.startswith(f"{component}:") else hint


def quality_line(quality: dict) -> str:
    """``suspect: low: <hint>; high: <hint>``: a verdict and its hints on one line."""
    hints = [reason_text(r) for r in quality.get("reasons") or []]
    return _printable(f"{quality.get('verdict')}: " + ("; ".join(hints) if hints else "no reason given"))
