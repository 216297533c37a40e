"""The JSON sidecar that goes with each EXR pair, and its schema.

The schema (``clmatcap/schemas/decomposition-1.schema.json``, JSON Schema
draft 2020-12) is part of the package; :func:`schema` loads it and tests
validate every sidecar against it.
"""

from __future__ import annotations

import json
import os
import secrets
from importlib import resources
from pathlib import Path

SCHEMA_ID = "clmatcap.decomposition/1"
SCHEMA_FILE = "decomposition-1.schema.json"


def schema() -> dict:
    """The sidecar's JSON Schema, as a dict."""
    text = (resources.files("clmatcap") / "schemas" / SCHEMA_FILE).read_text(encoding="utf-8")
    return json.loads(text)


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
