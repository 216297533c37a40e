"""Quality verdicts as sidecars and run reports hold them: ``ok``, ``suspect``, ``degenerate``.

Readers of untrusted files: whatever a file holds, these give back a
``{"verdict", "reasons"}`` object of the schema's shape.
"""

from __future__ import annotations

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
