"""Filter parameters of one MatCap component: base colour α0, variance ν, slope µ (paper §3).

Base colour (§3.2)
    α0 is the linear RGB colour at the in-disk pixel of maximum luminance
    (grey-world white balance: the brightest light is taken to be white).  A
    component that is black everywhere gets α0 = (0, 0, 0) and the warning
    ``zero_component``.

Variance ν and slope µ (§3.3)
    Variance signatures are evaluated (:mod:`clmatcap.decompose.signatures`)
    at the pixels of ROI boxes, given by the user or found automatically
    (:mod:`clmatcap.decompose.rois`), and ε* is picked on each (Fig. 4).

Reading ν in a box (replaces "the minimum over the ROI pixels" of §3.3)
    Every pixel of a box gets its pick, but not every pick measures the
    feature.  Three kinds go wrong, and the bare minimum over pixels finds
    them: pixels on the far flank of a feature, whose window holds the
    feature off-centre and truncated; pixels away from it, whose windows hold
    only a code step or two of an 8-bit file (one step's R' is a spike about
    a pixel wide, a variance of a pixel² or less); and, in a wide box, pixels
    whose slice crosses where the feature fades out across θ, which really
    are sharper there.  So a pick is *reliable* when

    * it is centred: the window's centroid c of the signal (W R, or the
      dominant-sign part of W R') places the feature's centre
      d = c (ν + (ε*/3)²) / (ε*/3)² away (a Gaussian d away times the
      window is centred at d (ε/3)² / (ν + (ε/3)²)), and
      |d| ≤ ``CENTRE_REACH`` √ν (= 1 √ν); if no pick of the box is centred,
      this test is skipped;
    * it is strong: the signal's variation in the window, h Σ W |R'| (twice
      a peak's height, once an edge's rise; the kernel's ``variation``), is
      at least ``STRENGTH_MIN`` = 1/2 of the largest among the box's centred
      picks.  A pixel whose window holds one 8-bit step fails this by a
      factor of a hundred or more; no quantisation step size needs to be
      known or detected, and the test works the same for any noise.

    A user box gives the (lower) median of its reliable picks' variances, an
    actual pick (whose pixel is ``best_pixel``, and whose ε* is reported):
    inside one feature every reliable pixel measures the same ν up to noise,
    and the median of many is what noise cannot pull, whereas the minimum of
    many noisy readings drifts down with the box's size.  An automatic box
    (5 x 5 pixels on a detected candidate) gives the minimum of its reliable
    picks, as in the paper: all its pixels lie within 2 px of the
    candidate, the candidate width check (``AUTO_SCALE_RATIO``) guards it,
    and the minimum is what tells the sharpest slice through a highlight.
    ν is then the minimum over boxes (§3.3: the user marks the sharpest
    features, and the sharpest box wins).

    ``signal="auto"`` evaluates both signals at every pixel and decides per
    box, not per pixel.  A signal without reliable picks in the box is not
    used.  With both, the box is an edge when its reliable derivative picks
    see single edges: at ``EDGE_REACH`` = 3 times each pick's ε* (capped at
    π/2) the median balance of R' is still at least ``DERIV_BALANCE_MIN``;
    else it holds a peak and is measured on R.  On a blob's flank R' is one
    lobe of the blob's derivative, narrower than the blob (about 0.4 s² for
    a Gaussian) with a clean plateau, but three windows out the opposite lobe
    is in (median balance 0.2 to 0.82 on the Fig. 5 blobs, boxes of 5 to
    64 pixels, 8-bit or float), while an edge's R' keeps one sign (1.0).
    Deciding per pixel let such a flank pixel, where the value gives no pick,
    answer for a blob's box with a variance half the blob's.

    Measured on the Fig. 5 primitives (nine, at 128, 256 and 512 px) read
    from 8-bit sRGB copies: with 5 x 5 boxes the old rule erred by up to
    77 % on edges (median 0.1 to 0.9 %), with 20 x 20 or 21 x 21 boxes by up
    to 98 %, with 64 x 64 by up to 100 % (median 94 % at 128 px); the rule
    above gives at most 1.5 %, 1.8 % and 2.5 % (medians at most 1 %), the
    same with the signal given or ``auto``, and boxes shifted by a third of
    their width off the feature at most 3.6 %.  Float images with tight
    boxes are as before (at most 2.1 %).  Two ideas were measured and not
    kept.  Light pre-smoothing along θ (σ of 1 or 2 pixels, its variance
    subtracted exactly) under the old rule fixed 128 and 256 px at σ = 2 but
    not 512 px, where a wide edge's code steps lie further apart than that
    (still 90 % off): the step spacing grows with resolution and edge width,
    and a smoothing that wide costs the small features their resolution.  An
    absolute quantisation test (the window's variation at least K times the
    8-bit sRGB step d(linear)/d(code) / 255 at the pixel's level) instead of
    the relative strength test left 30 % errors in 64 x 64 boxes at 128 px
    for every K from 2 to 16, since it cannot tell the fading ends of a
    feature, and it needs the code lattice to be known.

One module for the estimate and its box rule (about 560 lines, a sixth of
them this docstring): the rule and the code that applies it are read together.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pyopencl as cl

from clmatcap.conventions import (
    Disk,
    all_finite,
    check_image_of_disk,
    disk_mask,
    luminance,
    mu_of_nu,
    pixel_uv,
)
from clmatcap.decompose.rois import (
    AUTO_ROI_HALF,
    RIM_RHO,
    RoiCandidate,
    box_around,
    find_roi_candidates,
    saturation_mask,
)
from clmatcap.decompose.signatures import (
    CONDITION_MAX,
    DERIV_BALANCE_MIN,
    SIGNALS,
    WINDOW_MAX,
    SignaturePick,
    Signatures,
    analyse_signatures,
    analysis_ceiling,
    analysis_floor,
    compute_signatures,
)

log = logging.getLogger(__name__)

CENTRE_REACH = 1.0
STRENGTH_MIN = 0.5
EDGE_REACH = 3.0
AUTO_REDUCE = "min"
AUTO_SCALE_RATIO = 8.0
NU_FALLBACK = (WINDOW_MAX / 3.0) ** 2


def base_color(
    image: np.ndarray, disk: Disk, *, lum: np.ndarray | None = None
) -> tuple[tuple[float, float, float], tuple[int, int] | None]:
    """α0 (§3.2): the linear RGB colour at the in-disk pixel of maximum luminance.

    ``lum`` is the luminance to rank the pixels by, ``luminance(image)`` by default.

    Returns
    -------
    color : tuple of 3 floats
        (0, 0, 0) when the component is black everywhere.
    pixel : tuple (column, row) or None
        Where it was read; ``None`` for a black component.
    """
    mask = disk_mask(disk)
    lum = np.where(mask, luminance(image) if lum is None else lum, -np.inf)
    flat = int(np.argmax(lum))
    j, i = divmod(flat, disk.width)
    if not lum[j, i] > 0.0:
        return (0.0, 0.0, 0.0), None
    c = image[j, i]
    return (float(c[0]), float(c[1]), float(c[2])), (i, j)


def _check_rois(rois, disk: Disk) -> list[list[int]]:
    boxes = []
    for roi in rois:
        try:
            box = [int(v) for v in roi]
        except (TypeError, ValueError) as exc:
            raise ValueError(f"ROI {roi!r}: expected four integers X0,Y0,X1,Y1") from exc
        if len(box) != 4 or any(float(a) != float(b) for a, b in zip(box, roi)):
            raise ValueError(f"ROI {roi!r}: expected four integers X0,Y0,X1,Y1")
        x0, y0, x1, y1 = box
        if not (0 <= x0 < x1 <= disk.width and 0 <= y0 < y1 <= disk.height):
            raise ValueError(
                f"ROI {box}: not a non-empty box inside the {disk.width}x{disk.height} "
                "image (X0,Y0,X1,Y1 with the end exclusive)"
            )
        if not _box_pixels(box, disk).size:
            raise ValueError(f"ROI {box}: no pixel of the box lies inside the disk")
        boxes.append(box)
    if not boxes:
        raise ValueError("empty ROI list; pass None for automatic ROIs")
    return boxes


def _box_pixels(box: Sequence[int], disk: Disk, *, rho_max: float = 1.0) -> np.ndarray:
    x0, y0, x1, y1 = box
    jj, ii = np.mgrid[y0:y1, x0:x1]
    u, v = pixel_uv(ii, jj, disk)
    inside = u * u + v * v < min(1.0, rho_max * rho_max) if rho_max < 1.0 else u * u + v * v < 1.0
    return np.stack([ii[inside], jj[inside]], axis=-1).astype(np.int32)


@dataclass
class ComponentEstimate:
    """Filter parameters of one component, with what the signature plot needs.

    ``signatures`` holds the curves of every ROI pixel (both signals),
    ``picks`` the ε* picked on each (per signal, ``None`` when degenerate),
    ``pixel_roi`` the index of each pixel's box in ``rois``,
    ``best_pixel`` the index of the pixel that gave ν, and ``box_picks``
    what each box gave (``None`` for a box without a pick).
    """

    base_color: tuple[float, float, float]
    nu: float
    mu: float
    epsilon: float
    signal: str
    rois: list[list[int]]
    auto_roi: bool
    warnings: list[str] = field(default_factory=list)
    signatures: Signatures | None = None
    picks: dict[str, list[SignaturePick | None]] = field(default_factory=dict)
    pixel_roi: np.ndarray | None = None
    best_pixel: int | None = None
    floor: float = 0.0
    box_picks: list[BoxPick | None] = field(default_factory=list)

    def to_json(self) -> dict:
        """The JSON-able summary (keys base_color, nu, mu, epsilon, signal, rois, auto_roi, warnings)."""
        return {
            "base_color": [float(c) for c in self.base_color],
            "nu": float(self.nu),
            "mu": float(self.mu),
            "epsilon": float(self.epsilon),
            "signal": self.signal,
            "rois": [[int(v) for v in box] for box in self.rois],
            "auto_roi": bool(self.auto_roi),
            "warnings": list(self.warnings),
        }


def _pick_all(
    sig: Signatures, signals: Sequence[str], floor: float, disk: Disk, wanted=None
) -> dict[str, list[SignaturePick | None]]:
    """Fig. 4 picks per signal and pixel; ``wanted(signal, pixel)`` False skips one (None)."""
    ceilings = np.array([analysis_ceiling(disk, pixel) for pixel in sig.pixels], dtype=np.float64)
    picks = {}
    for s in signals:
        found = analyse_signatures(
            sig.curves(s),
            sig.balance,
            sig.epsilons,
            floor=floor,
            signal=s,
            ceilings=ceilings,
            condition=CONDITION_MAX if s == "derivative" else None,
        )
        picks[s] = [pick if wanted is None or wanted(s, p) else None for p, pick in enumerate(found)]
    return picks


@dataclass(frozen=True)
class BoxPick:
    """The variance one ROI box gives (module docstring, "Reading ν in a box").

    ``pixel`` is the index (into the estimate's signatures) of the pixel whose
    pick the box reports, and ``reliable`` the indices of the picks it was
    chosen among.
    """

    signal: str
    pixel: int
    pick: SignaturePick
    reliable: np.ndarray


def reliable_picks(
    sig: Signatures, picks: Sequence[SignaturePick | None], members: np.ndarray, signal: str
) -> np.ndarray:
    """The picks of one box and signal that ν is read from: centred on their feature, and strong.

    Parameters
    ----------
    sig : Signatures
        Signatures of the estimate's pixels.
    picks : sequence of SignaturePick or None
        The picks of ``signal``, one per pixel of ``sig``.
    members : numpy.ndarray
        Indices of the box's pixels in ``sig``.
    signal : str
        "value" or "derivative".

    Returns
    -------
    numpy.ndarray
        The indices (a subset of ``members``) of the reliable picks: those
        whose feature centre lies within ``CENTRE_REACH`` √ν of the pixel and
        whose window holds at least ``STRENGTH_MIN`` of the largest variation
        among them; when no pick is centred, the strong ones among all picks.
    """
    idx = np.array([m for m in members if picks[m] is not None], dtype=np.int64)
    if idx.size == 0 or sig.variation is None or sig.centres(signal) is None:
        return idx  # nothing to judge by (signatures built without the kernel's extra rows)
    k = np.array([picks[m].index for m in idx])
    nu = np.array([picks[m].variance for m in idx])
    var_w = (np.array([picks[m].epsilon for m in idx]) / 3.0) ** 2
    centroid = sig.centres(signal)[idx, k].astype(np.float64)
    strength = sig.variation[idx, k].astype(np.float64)
    # the product of Gaussians is centred at d var_w / (ν + var_w) for a feature d away
    offset = centroid * (nu + var_w) / var_w
    centred = np.abs(offset) <= CENTRE_REACH * np.sqrt(nu)
    if centred.any():
        idx, strength = idx[centred], strength[centred]
    return idx[strength >= STRENGTH_MIN * strength.max()]


def single_edge(sig: Signatures, picks: Sequence[SignaturePick | None], reliable: np.ndarray) -> bool:
    """Whether a box's derivative picks see single edges rather than one flank of a peak.

    At three times each pick's window (capped at the ladder's widest) the
    derivative of an edge still has one sign, whereas the window around one
    lobe of a peak's derivative now holds the opposite lobe too.  True when
    the median balance there is at least ``DERIV_BALANCE_MIN``.
    """
    if reliable.size == 0:
        return False
    eps = sig.epsilons
    wide = [min(int(np.searchsorted(eps, EDGE_REACH * picks[m].epsilon)), eps.size - 1) for m in reliable]
    return bool(np.median(sig.balance[reliable, wide]) >= DERIV_BALANCE_MIN)


def box_pick(
    sig: Signatures,
    picks: dict[str, list[SignaturePick | None]],
    members: np.ndarray,
    *,
    reduce: str = "median",
) -> BoxPick | None:
    """ν of one ROI box: the median (or minimum) of its reliable picks (module docstring).

    With picks of both signals (``signal="auto"``) the box is measured on
    the derivative if :func:`single_edge` says its derivative picks see an
    edge, else on the value; a signal without reliable picks is not used.
    ``reduce`` is "median" (user boxes: the lower median, an actual pick) or
    "min" (automatic boxes).  ``None`` when no pixel of the box has a pick.
    """
    sets = {
        s_name: reliable_picks(sig, picks[s_name], members, s_name) for s_name in SIGNALS if s_name in picks
    }
    sets = {s_name: idx for s_name, idx in sets.items() if idx.size}
    if not sets:
        return None
    if len(sets) == 2:
        s_name = "derivative" if single_edge(sig, picks["derivative"], sets["derivative"]) else "value"
    else:
        (s_name,) = sets
    idx = sets[s_name]
    order = idx[np.argsort([picks[s_name][m].variance for m in idx], kind="stable")]
    chosen = int(order[(order.size - 1) // 2 if reduce == "median" else 0])
    return BoxPick(s_name, chosen, picks[s_name][chosen], idx)


def _checked_component(image, disk: Disk, signal: str, saturated) -> np.ndarray:
    """The component as float32 (H, W, 3), after checking it, the signal and the mask against the disk."""
    if signal not in ("auto",) + SIGNALS:
        raise ValueError(f"unknown signal {signal!r}; expected auto, value or derivative")
    image = np.asarray(check_image_of_disk(image, disk), dtype=np.float32)
    mask = disk_mask(disk)
    # channel by channel, without copying the disk's pixels out, where some value is not finite
    if not all_finite(image) and any((mask & ~np.isfinite(image[..., c])).any() for c in range(3)):
        raise ValueError("component has non-finite values inside the disk")
    if saturated is not None and np.shape(saturated) != mask.shape:
        raise ValueError(f"saturated mask of shape {np.shape(saturated)} does not match {mask.shape}")
    return image


def _automatic_boxes(
    image: np.ndarray, lum: np.ndarray, disk: Disk, saturated, warnings: list[str]
) -> tuple[list[RoiCandidate], list[list[int]]]:
    """Automatic ROI candidates and their boxes; the brightest unsaturated pixel's box when none is found."""
    mask = disk_mask(disk)
    sat = saturation_mask(image, disk) if saturated is None else np.asarray(saturated, bool)
    cands = find_roi_candidates(lum, disk, saturated=sat)
    boxes = [box_around(c.x, c.y, AUTO_ROI_HALF, disk) for c in cands]
    if not boxes:
        usable = np.where(mask & ~sat, lum, -np.inf)
        j, i = divmod(int(np.argmax(usable)), disk.width)
        if np.isfinite(usable[j, i]):
            boxes = [box_around(i, j, AUTO_ROI_HALF, disk)]
            warnings.append("auto_roi_fallback")
    log.debug("automatic ROI candidates: %s", cands)
    return cands, boxes


def _box_members(boxes, disk: Disk, *, auto: bool) -> tuple[np.ndarray, np.ndarray]:
    """The (P, 2) pixels of all boxes, and the index of each pixel's box."""
    pixel_lists = [_box_pixels(b, disk, rho_max=RIM_RHO if auto else 1.0) for b in boxes]
    if not pixel_lists:
        return np.zeros((0, 2), np.int32), np.zeros(0, np.int64)
    owner = np.concatenate([np.full(len(pl), bi) for bi, pl in enumerate(pixel_lists)])
    return np.concatenate(pixel_lists), owner


def _candidate_picks(
    sig: Signatures, signal: str, floor: float, disk: Disk, cands: list[RoiCandidate], owner: np.ndarray
) -> dict[str, list[SignaturePick | None]]:
    """Picks in automatic boxes: each box measured on its candidate's signal (with ``signal="auto"``),
    and no pick finer than its candidate's width allows (texture finer than the feature)."""

    def own_signal(p: int) -> str:
        return "value" if cands[int(owner[p])].kind == "peak" else "derivative"

    signals = SIGNALS if signal == "auto" else (signal,)
    wanted = (lambda s_name, p: s_name == own_signal(p)) if signal == "auto" else None
    picks = _pick_all(sig, signals, floor, disk, wanted)
    for lst in picks.values():
        for p, pk in enumerate(lst):
            if pk is not None and pk.variance < cands[int(owner[p])].width2 / AUTO_SCALE_RATIO:
                lst[p] = None
    return picks


def _alive_boxes(boxes, sig: Signatures, picks: dict, owner: np.ndarray):
    """Keep the automatic boxes where some pixel gave a valid signature (boxes, sig, picks, owner)."""
    alive = sorted({int(owner[p]) for lst in picks.values() for p, pk in enumerate(lst) if pk})
    if not alive or len(alive) == len(boxes):
        return boxes, sig, picks, owner
    keep = np.isin(owner, alive)
    remap = {old: new for new, old in enumerate(alive)}
    picks = {s: [pk for pk, k in zip(lst, keep) if k] for s, lst in picks.items()}
    owner = np.array([remap[int(o)] for o in owner[keep]], dtype=np.int64)
    return [boxes[b] for b in alive], sig.subset(keep), picks, owner


def _fallback(color, signal: str, boxes, auto: bool, warnings: list[str], floor: float, **found):
    """The estimate when no signature is valid: ν of the widest window (warning ``no_valid_signature``)."""
    warnings.append("no_valid_signature")
    signals = SIGNALS if signal == "auto" else (signal,)
    return ComponentEstimate(
        color,
        NU_FALLBACK,
        mu_of_nu(NU_FALLBACK),
        WINDOW_MAX,
        signals[0],
        boxes or [],
        auto,
        warnings,
        floor=floor,
        **found,
    )


def estimate_component(
    ctx: cl.Context,
    image: np.ndarray,
    disk: Disk,
    *,
    rois=None,
    signal: str = "auto",
    saturated: np.ndarray | None = None,
    lum: np.ndarray | None = None,
) -> ComponentEstimate:
    """Estimate the filter parameters α0, ν, µ of one MatCap component (paper §3).

    Parameters
    ----------
    ctx : pyopencl.Context
        Context for the signature kernel.
    image : numpy.ndarray
        (H, W, 3) float32 linear RGB component.
    disk : Disk
        The sphere's disk in ``image``.
    rois : sequence of (x0, y0, x1, y1), optional
        Pixel boxes, end exclusive; ``None`` finds them automatically.
    signal : {"auto", "value", "derivative"}
        Which signal the variance is measured on (module docstring).
    saturated : numpy.ndarray, optional
        (H, W) bool mask of clamped input pixels for the automatic ROIs; by
        default the LDR clamp level is looked for in ``image`` itself.
    lum : numpy.ndarray, optional
        ``luminance(image)``, when the caller has it already; used only for
        a float32 ``image`` (otherwise it is taken again on the float32 copy).

    Returns
    -------
    ComponentEstimate
    """
    given = np.asarray(image).dtype == np.float32 and lum is not None and np.shape(lum) == np.shape(image)[:2]
    image = _checked_component(image, disk, signal, saturated)
    lum = np.asarray(lum, dtype=np.float32) if given else luminance(image).astype(np.float32)
    warnings: list[str] = []
    color, _ = base_color(image, disk, lum=lum)
    auto = rois is None
    boxes = None if auto else _check_rois(rois, disk)
    floor = analysis_floor(disk)
    if color == (0.0, 0.0, 0.0):
        warnings.append("zero_component")
        log.info("component is black everywhere: base colour 0 and ν = %.3f", NU_FALLBACK)
        return _fallback(color, signal, boxes, auto, warnings, floor)

    cands: list[RoiCandidate] = []
    if auto:
        cands, boxes = _automatic_boxes(image, lum, disk, saturated, warnings)
    pixels, owner = _box_members(boxes, disk, auto=auto)
    sig = compute_signatures(ctx, lum, disk, pixels)
    if cands:
        picks = _candidate_picks(sig, signal, floor, disk, cands, owner)
    else:
        picks = _pick_all(sig, SIGNALS if signal == "auto" else (signal,), floor, disk)
    if auto:
        boxes, sig, picks, owner = _alive_boxes(boxes, sig, picks, owner)

    box_picks = [
        box_pick(sig, picks, np.nonzero(owner == b)[0], reduce=AUTO_REDUCE if auto else "median")
        for b in range(len(boxes))
    ]
    found = [bp for bp in box_picks if bp is not None]
    if not found:
        log.info(
            "no valid variance signature in %d ROI pixel(s): ν = %.3f (widest window)",
            len(pixels),
            NU_FALLBACK,
        )
        return _fallback(
            color,
            signal,
            boxes,
            auto,
            warnings,
            floor,
            signatures=sig,
            picks=picks,
            pixel_roi=owner,
            box_picks=box_picks,
        )
    best = min(found, key=lambda bp: bp.pick.variance)
    pick = best.pick
    if pick.case == "widest":
        warnings.append("widest_window")
    nu = pick.variance
    if nu < (1.0 / disk.r) ** 2:
        warnings.append("sub_pixel")
        log.warning(
            "ν = %.3g rad² is below one pixel² (%.3g): a hard edge or texture finer than the image resolves",
            nu,
            (1.0 / disk.r) ** 2,
        )
    log.debug(
        "ν = %.5f (%s, ε* = %.3f, %s) at pixel %s",
        nu,
        best.signal,
        pick.epsilon,
        pick.case,
        tuple(sig.pixels[best.pixel]),
    )
    return ComponentEstimate(
        color,
        nu,
        mu_of_nu(nu),
        pick.epsilon,
        best.signal,
        boxes,
        auto,
        warnings,
        sig,
        picks,
        owner,
        best.pixel,
        floor,
        box_picks,
    )
