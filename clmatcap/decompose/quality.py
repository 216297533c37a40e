"""Quality verdicts: what a decomposition of a real file can be trusted for.

Each component gets a verdict, ``ok`` < ``suspect`` < ``degenerate``, and the
reasons behind it, each a stable ``code`` and a one-line ``hint`` for people.
Notes that explain what was done to the input (a dark rim left out, specks
filled) are reasons too, but leave the verdict ``ok``.

degenerate
    The component holds nothing usable: the low component is empty although
    the input's base is not black, or no filter could be estimated at all.
suspect
    Usable, but a parameter rests on weak evidence: a legitimately black base
    (the low component is empty because the input really is black there),
    a nearly empty component, a model that explains the image poorly, a ν at
    the edge of its range, or a signature pick that Fig. 4 marks as weak.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from clmatcap.format.sidecar import VERDICTS, worst_verdict

#: Signature warnings (:mod:`clmatcap.decompose.estimate`) that make a ν suspect.
WEAK_SIGNATURES = {
    "widest_window": "no signature settled before the widest window: ν is a lower bound",
    "sub_pixel": "ν is below one pixel²: a hard edge or texture finer than the image",
    "auto_roi_fallback": "no sharp feature found: ν was measured at the brightest pixel",
    "no_valid_signature": "no variance signature was valid: ν is a fallback",
}

#: Fraction of the data's variance a fit may leave unexplained before ν is suspect.
FIT_UNEXPLAINED_MAX = 0.05
#: A low component whose α0 is below this fraction of the input's median (trusted pixels) is nearly empty.
WEAK_LOW = 0.1
#: The input's base is black when this fraction of the trusted disk is below BLACK_LEVEL of its
#: 99th percentile.
BLACK_FRACTION = 0.05
BLACK_LEVEL = 0.01


@dataclass
class Verdict:
    verdict: str = "ok"
    reasons: list[dict] = field(default_factory=list)

    def add(self, level: str, code: str, hint: str) -> None:
        self.reasons.append({"code": code, "hint": hint})
        if VERDICTS.index(level) > VERDICTS.index(self.verdict):
            self.verdict = level

    def to_json(self) -> dict:
        return {"verdict": self.verdict, "reasons": list(self.reasons)}


def combine(components: dict[str, Verdict]) -> dict:
    """The file's verdict: the worst component's, with every reason prefixed by its component."""
    worst = worst_verdict(v.verdict for v in components.values())
    reasons = [
        {"code": f"{name}:{r['code']}", "hint": f"{name}: {r['hint']}"}
        for name, v in components.items()
        for r in v.reasons
    ]
    return {"verdict": worst, "reasons": reasons}
