"""The JSON sidecar that goes with each EXR pair, and its schema.

The schemas (``clmatcap/schemas/decomposition-1.schema.json`` for sidecars,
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
    text = (resources.files("clmatcap") / "schemas" / name).read_text(encoding="utf-8")
    return json.loads(text)


def report_schema() -> dict:
    """The JSON Schema of ``clmatcap convert --report`` files."""
    return schema(REPORT_SCHEMA_FILE)


def write_json_atomic(path: str | os.PathLike, data: dict) -> None:
    """Write JSON to a temporary name beside ``path``, then rename it into place."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as handle:
            json.dump(data, handle, indent=2, allow_nan=False)
            handle.write("\n")
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def read_sidecar(path: str | os.PathLike) -> dict:
    """Load a sidecar; raises ValueError naming the file when it is not one of ours."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a readable sidecar: {exc}") from exc
    if not isinstance(data, dict) or data.get("schema") != SCHEMA_ID:
        raise ValueError(f"{path}: not a clmatcap sidecar (schema is not {SCHEMA_ID})")
    return data
