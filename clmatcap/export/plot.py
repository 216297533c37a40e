"""Signature plots in the style of the paper's Fig. 4 (matplotlib, Agg backend).

matplotlib is optional (the ``plot`` extra); it is imported only when a plot
is drawn, and its absence raises one clear error.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from clmatcap.decompose.estimate import ComponentEstimate

log = logging.getLogger(__name__)


def _pyplot():
    try:
        import matplotlib
    except ImportError as exc:
        raise RuntimeError(
            "plotting needs matplotlib: install it with `pip install 'clmatcap[plot]'`"
        ) from exc
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def plot_signatures(estimate: ComponentEstimate, path, *, title: str | None = None) -> Path:
    """Draw the variance signatures of an estimate's ROI pixels (Fig. 4) to a PNG.

    One thin curve per ROI pixel for the signal that gave ν, coloured by ROI
    box; the pixel that gave ν in black; its ε* and ν as a red cross; the
    analysis floor (smallest analysed window) as a dotted line.  ε is on a log
    axis, as the ladder is geometric.

    Parameters
    ----------
    estimate : ComponentEstimate
        The result of :func:`clmatcap.decompose.estimate.estimate_component`.
    path : str or pathlib.Path
        The PNG to write.
    title : str, optional
        Figure title.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    plt = _pyplot()
    path = Path(path)
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=100)
    sig = estimate.signatures
    drawn = 0
    if sig is not None and sig.pixels.shape[0]:
        curves = sig.curves(estimate.signal)
        eps = sig.epsilons
        owner = estimate.pixel_roi if estimate.pixel_roi is not None else np.zeros(len(curves), int)
        cmap = plt.get_cmap("tab10")
        top = np.nanmax(np.where(np.isfinite(curves), curves, np.nan)) if np.isfinite(curves).any() else 1.0
        for p, curve in enumerate(curves):
            if p == estimate.best_pixel or not np.isfinite(curve).any():
                continue
            ax.plot(eps, curve, color=cmap(int(owner[p]) % 10), lw=0.7, alpha=0.6)
            drawn += 1
        if estimate.best_pixel is not None:
            ax.plot(
                eps,
                curves[estimate.best_pixel],
                color="black",
                lw=1.8,
                label=f"pixel {tuple(int(v) for v in sig.pixels[estimate.best_pixel])}",
            )
            ax.plot(
                [estimate.epsilon],
                [estimate.nu],
                "x",
                color="red",
                ms=11,
                mew=2.5,
                label=f"ε* = {estimate.epsilon:.3f}, ν = {estimate.nu:.4g}",
            )
            top = min(top, 4.0 * estimate.nu)
        ax.set_ylim(0.0, 1.15 * top if np.isfinite(top) and top > 0 else 1.0)
        ax.axvline(estimate.floor, color="grey", ls=":", lw=1, label="analysis floor")
        ax.set_xscale("log")
        ax.set_xlim(eps[0], eps[-1])
    else:
        ax.text(0.5, 0.5, "no signature", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("window size ε (rad)")
    ax.set_ylabel(f"Var[{'R' if estimate.signal == 'value' else 'R′'}] (rad²)")
    note = f"{len(estimate.rois)} ROI(s){' (auto)' if estimate.auto_roi else ''}"
    if estimate.warnings:
        note += "; " + ", ".join(estimate.warnings)
    ax.set_title(title or f"variance signatures: {note}", fontsize=10)
    if estimate.best_pixel is not None:
        ax.legend(fontsize=8, loc="best")
    ax.grid(True, which="both", alpha=0.25)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    log.debug("signature plot with %d curves written to %s", drawn + (estimate.best_pixel is not None), path)
    return path
