"""A library report: one self-contained HTML page with a row per converted MatCap.

:func:`write_html_report` walks an output folder for sidecars
(``clmatcap.decomposition/1``) and run reports (``clmatcap.report/1``) and
writes one page.  Each row shows the input with its disk and ROIs drawn over
it (an SVG overlay, in the input's pixel coordinates: low ROIs amber, high
ROIs cyan), the low and the high component (each layer rendered alone, §5),
the two white-balanced dual paraboloid maps (§4.2), a re-render with the
lighting rotated (default y = 60°, §5.1), ν, µ and α0 swatches of both
components, the conversion time and the warnings, and a quality badge (ok,
suspect, degenerate: the sidecar's ``quality``, ok when it has none) with its
hints.  The header counts the suspect and degenerate rows.  The table sorts
by name, quality (worst first), ν (low or high), µ or time with plain
JavaScript; failures found in run reports are listed with their reasons.

Sidecars and run reports are untrusted input: every string from them is
HTML-escaped and only finite numbers reach the SVG overlay's attributes.
The page is written to a new, randomly named temporary file (O_EXCL) and
renamed into place.

Thumbnails are 8-bit sRGB PNGs, clipped to [0, 1], either in a folder beside
the page (``report_files/``, the default: the page stays small for 1,000
rows, and thumbnails are reused when newer than their sidecar) or embedded
as data URIs (``embed=True``: one file to mail).  Every ``<img>`` has
``loading="lazy"`` and its size set, so a long page opens at once.  Nothing
is fetched from the network.

Opening the page with ``#selftest`` appended to its address loads every
image eagerly and writes a JSON verdict into ``<pre id="selftest-result">``:
the images that failed to decode (naturalWidth 0) and every error or
``console.error`` the page saw.  The browser test reads it with headless
Chromium's ``--dump-dom``.

Size: about 580 lines, one module: the page is one template, and its rows,
thumbnails and escaping rules are read together when the page changes.
"""

from __future__ import annotations

import base64
import html
import logging
import os
import re
import tempfile
import urllib.parse
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from clmatcap.edit.appearance import Appearance
from clmatcap.errors import InputError
from clmatcap.format.files import sha256_file, write_text_atomic
from clmatcap.format.sidecar import REPORT_SCHEMA_ID, SCHEMA_ID, disk_of, load_json
from clmatcap.format.verdicts import VERDICTS, quality_of, reason_text
from clmatcap.io.images import srgb_encode, write_image

log = logging.getLogger(__name__)

DECOMPOSITION_SCHEMA = SCHEMA_ID
REPORT_SCHEMA = REPORT_SCHEMA_ID
#: Thumbnail side in pixels (maps are 2× as wide).
THUMB = 128


@dataclass
class Row:
    """One converted MatCap as the page shows it."""

    name: str
    sidecar: Path
    data: dict
    images: dict = field(default_factory=dict)  # key -> URL (relative path or data URI)
    error: str | None = None


def find_files(outdir: str | Path) -> tuple[list[Path], list[Path]]:
    """Sidecars and run reports under ``outdir`` (recursively, hidden folders and the page's folder left out).

    Returns
    -------
    sidecars, reports : list of pathlib.Path
        Sorted.
    """
    outdir = Path(outdir)
    sidecars, reports = [], []
    for path in sorted(outdir.rglob("*.json")):
        rel = path.relative_to(outdir)
        if any(part.startswith(".") or part.endswith("_files") for part in rel.parts[:-1]):
            continue
        try:
            data = load_json(path)
        except InputError:
            continue
        schema = data.get("schema")
        if schema == DECOMPOSITION_SCHEMA:
            sidecars.append(path)
        elif schema == REPORT_SCHEMA:
            reports.append(path)
    return sidecars, reports


def _to_srgb8(image: np.ndarray) -> np.ndarray:
    a = np.asarray(image, dtype=np.float64)
    out = np.clip(a, 0.0, 1.0)
    out[..., :3] = srgb_encode(out[..., :3])
    return out


def _resize(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """Box-filter downscale by an integer factor where possible, then bilinear to (height, width)."""
    from clmatcap.edit.render import resize_texture

    a = np.asarray(image, dtype=np.float32)
    f = max(1, min(a.shape[0] // height, a.shape[1] // width))
    if f > 1:
        h, w = (a.shape[0] // f) * f, (a.shape[1] // f) * f
        a = a[:h, :w].reshape(h // f, f, w // f, f, -1).mean(axis=(1, 3))
    channels = a.shape[2]
    rgb = resize_texture(a[..., :3], (height, width))
    if channels == 4:
        alpha = resize_texture(np.repeat(a[..., 3:4], 3, axis=2), (height, width))[..., :1]
        rgb = np.concatenate([rgb, alpha], axis=2)
    return rgb


class _Images:
    """Writes thumbnails into a folder, or returns them as data URIs."""

    def __init__(self, page: Path, embed: bool):
        self.embed = embed
        self.folder = page.with_name(page.stem + "_files")
        self.page_dir = page.parent
        if not embed:
            self.folder.mkdir(parents=True, exist_ok=True)

    def path(self, name: str) -> Path:
        return self.folder / name

    def current(self, name: str, since: float) -> str | None:
        """The URL of an existing thumbnail newer than ``since`` (folder mode), else None."""
        if self.embed:
            return None
        p = self.path(name)
        if p.is_file() and p.stat().st_mtime >= since:
            return self.url(p)
        return None

    def url(self, p: Path) -> str:
        # Percent-encoded: a name with '#', '?' or '%' is a file name, not a fragment, query or escape.
        return urllib.parse.quote(Path(os.path.relpath(p, self.page_dir)).as_posix())

    def put(self, name: str, image: np.ndarray) -> str:
        if self.embed:
            with tempfile.TemporaryDirectory() as tmp:
                p = Path(tmp) / "t.png"
                write_image(p, image, colorspace="linear")
                return "data:image/png;base64," + base64.b64encode(p.read_bytes()).decode("ascii")
        p = self.path(name)
        write_image(p, image, colorspace="linear")
        return self.url(p)


def _thumbnails(
    ctx, app: Appearance, row: Row, images: _Images, *, thumb: int, rotate: str, outdir: Path | None = None
) -> None:
    """Fill ``row.images``: input, low, high, low_map, high_map, rotated."""
    from clmatcap.edit.edits import parse_rotate
    from clmatcap.edit.render import render_sphere

    key = row.name.replace("/", "__")
    since = row.sidecar.stat().st_mtime
    wanted = ("input", "low", "high", "low_map", "high_map", "rotated")
    cached = {k: images.current(f"{key}.{k}.png", since) for k in wanted}
    if all(cached.values()):
        row.images.update(cached)
        return

    def alone(name):
        other = app.copy()
        other.layer("high" if name == "low" else "low").intensity = 0.0
        return other

    pictures = {
        "low": render_sphere(ctx, alone("low"), thumb),
        "high": render_sphere(ctx, alone("high"), thumb),
        "rotated": render_sphere(ctx, app, thumb, edits=[parse_rotate(rotate)]),
        "low_map": _resize(app.low.pmap, thumb // 2, thumb),
        "high_map": _resize(app.high.pmap, thumb // 2, thumb),
    }
    source = _read_source(row, outdir)
    if source is not None:
        h, w = source.shape[:2]
        scale = thumb / max(h, w)
        pictures["input"] = _resize(source, max(1, round(h * scale)), max(1, round(w * scale)))
    for k, image in pictures.items():
        row.images[k] = images.put(f"{key}.{k}.png", _to_srgb8(image))


def _may_show(path: Path, source: dict, outdir: Path | None) -> bool:
    """Whether the page may show ``path`` as a row's input: a sidecar is untrusted and names any file.

    Allowed: a file under the output folder, or the very file that was
    converted (its sha256 is the sidecar's ``source.sha256``: a hostile
    sidecar cannot name a private image without knowing its bytes).
    """
    if outdir is not None:
        real, top = os.path.realpath(path), os.path.realpath(outdir)
        if real == top or real.startswith(top.rstrip(os.sep) + os.sep):
            return True
    digest = source.get("sha256")
    if not isinstance(digest, str) or not re.fullmatch(r"[0-9a-f]{64}", digest):
        return False
    try:
        return sha256_file(path) == digest
    except OSError:
        return False


def _read_source(row: Row, outdir: Path | None = None) -> np.ndarray | None:
    """The input MatCap in linear light (layers summed), or None (noted in the row) when it cannot be read."""
    from clmatcap.io.images import read_matcap

    source = _dict(row.data.get("source"))
    path = Path(str(source.get("path", "")))
    if not path.is_absolute():
        path = (row.sidecar.parent / path) if (row.sidecar.parent / path).is_file() else path
    if not source.get("path") or not path.is_file():
        row.error = f"input {source.get('path')!r} not found: no input thumbnail"
        return None
    if not _may_show(path, source, outdir):
        row.error = f"input {source.get('path')!r} is outside the output folder and not the converted file"
        return None
    settings = _dict(row.data.get("settings"))
    colorspace = settings.get("colorspace") if settings.get("colorspace") in ("srgb", "linear") else "auto"
    try:
        matcap = read_matcap(path, colorspace=colorspace, disk=disk_of(row.data))
    except (InputError, KeyError, TypeError, ValueError) as exc:
        row.error = f"input not readable: {exc}"
        return None
    return matcap.rgb


# ------------------------------------------------------------------------------------------ HTML
# Everything below that comes from a sidecar or a run report is untrusted: strings go through
# html.escape (quote=True: also safe inside attributes), numbers through _finite before they
# reach an attribute, and a value of the wrong type is dropped, never printed raw.


def _dict(value) -> dict:
    return value if isinstance(value, dict) else {}


def _list(value) -> list:
    return value if isinstance(value, list) else []


def _esc(value) -> str:
    return html.escape(str(value), quote=True)


def _finite(value) -> float | None:
    """A finite float, or None for anything else (strings included: "1e3" is a string, not a number)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        return None
    v = float(value)
    return v if np.isfinite(v) else None


def _fmt(value, digits: int = 4) -> str:
    v = _finite(value)
    if v is None:
        return "—"
    return "0" if abs(v) < 1e-9 else f"{v:.{digits}g}"  # µ(ν) clamped at 0 comes out as ~1e-16


def _number(value) -> str:
    """A sort key for data-* attributes: the number, or an empty string (sorted last)."""
    v = _finite(value)
    return "" if v is None else repr(v)


def _swatch(base_color) -> str:
    rgb = [_finite(c) for c in _list(base_color)]
    if len(rgb) != 3 or None in rgb:
        return ""
    peak = max(rgb)
    shown = [c / peak for c in rgb] if peak > 1 else rgb  # keep the hue of an HDR α0
    enc = srgb_encode(np.clip(np.array(shown), 0.0, 1.0))
    hexa = "#" + "".join(f"{int(round(c * 255)):02x}" for c in enc)
    title = "α0 = (" + ", ".join(f"{c:.4g}" for c in rgb) + ")" + (" scaled for display" if peak > 1 else "")
    return f'<span class="sw" style="background:{hexa}" title="{html.escape(title)}"></span>'


def _img(url: str | None, w: int, h: int, alt: str) -> str:
    if not url:
        return '<span class="missing">—</span>'
    return (
        f'<img src="{html.escape(url, quote=True)}" width="{w}" height="{h}" loading="lazy" '
        f'decoding="async" alt="{html.escape(alt, quote=True)}">'
    )


def _input_cell(row: Row, thumb: int) -> str:
    url = row.images.get("input")
    source = _dict(row.data.get("source"))
    sw, sh = _finite(source.get("width")), _finite(source.get("height"))
    if not url or not sw or not sh or sw < 1 or sh < 1:
        return f"<td>{_img(url, thumb, thumb, 'input')}</td>"
    sw, sh = int(sw), int(sh)
    scale = thumb / max(sw, sh)
    w, h = max(1, round(sw * scale)), max(1, round(sh * scale))
    shapes = []
    # Only finite numbers go into the SVG's attributes: a disk or box with anything else is not drawn.
    disk = _dict(row.data.get("disk"))
    cx, cy, r = (_finite(disk.get(k)) for k in ("cx", "cy", "r"))
    if None not in (cx, cy, r) and r > 0:
        shapes.append(f'<circle cx="{cx!r}" cy="{cy!r}" r="{r!r}" class="disk"/>')
    for comp in ("low", "high"):
        for box in _list(_dict(_dict(row.data.get("components")).get(comp)).get("rois")):
            corners = [_finite(v) for v in _list(box)]
            if len(corners) != 4 or None in corners:
                continue
            x0, y0, x1, y1 = corners
            shapes.append(
                f'<rect x="{x0}" y="{y0}" width="{x1 - x0}" height="{y1 - y0}" class="roi-{comp}"/>'
            )
    svg = (
        f'<svg viewBox="0 0 {sw} {sh}" width="{w}" height="{h}" preserveAspectRatio="none" '
        f'style="--px:{max(sw, sh) / thumb:.4g}">{"".join(shapes)}</svg>'
    )
    return f'<td><div class="in">{_img(url, w, h, "input")}{svg}</div></td>'


def _quality_cell(quality: dict) -> str:
    """The verdict badge and its hints; the verdict is one of VERDICTS (quality_of sees to it)."""
    verdict = quality["verdict"]
    hints = "".join(f'<li title="{_esc(r["code"])}">{_esc(reason_text(r))}</li>' for r in quality["reasons"])
    return (
        f'<td class="quality"><span class="badge {verdict}">{verdict}</span>'
        + (f"<ul>{hints}</ul>" if hints else "")
        + "</td>"
    )


def _row_html(row: Row, thumb: int, shown=str) -> str:
    comps = _dict(row.data.get("components"))
    low, high = _dict(comps.get("low")), _dict(comps.get("high"))
    total = _dict(row.data.get("timings_s")).get("total")
    quality = quality_of(row.data)
    warnings = [str(w) for w in _list(row.data.get("warnings"))]
    for name, comp in (("low", low), ("high", high)):
        warnings += [f"{name}: {w}" for w in _list(comp.get("warnings"))]
    if row.error:
        warnings.append(row.error)
    attrs = (
        f'data-name="{_esc(row.name.lower())}" data-nu-low="{_number(low.get("nu"))}" '
        f'data-nu-high="{_number(high.get("nu"))}" data-mu-high="{_number(high.get("mu"))}" '
        f'data-time="{_number(total)}" data-verdict="{VERDICTS.index(quality["verdict"])}"'
    )
    params = "".join(
        f'<div class="p"><b>{name}</b> {_swatch(c.get("base_color"))} '
        f"ν {_fmt(c.get('nu'))} · µ {_fmt(c.get('mu'))}</div>"
        for name, c in (("low", low), ("high", high))
    )
    warn = "".join(f"<li>{_esc(shown(w))}</li>" for w in warnings)
    half = thumb // 2
    return (
        f"<tr {attrs}>"
        f'<td class="name"><div>{_esc(row.name)}</div>'
        f"<small>{_esc(shown(_dict(row.data.get('source')).get('path', '')))}</small></td>"
        + _quality_cell(quality)
        + _input_cell(row, thumb)
        + f"<td>{_img(row.images.get('low'), thumb, thumb, 'low component')}</td>"
        + f"<td>{_img(row.images.get('high'), thumb, thumb, 'high component')}</td>"
        + f'<td class="maps">{_img(row.images.get("low_map"), thumb, half, "low map")}'
        f"{_img(row.images.get('high_map'), thumb, half, 'high map')}</td>"
        + f"<td>{_img(row.images.get('rotated'), thumb, thumb, 'rotated')}</td>"
        + f'<td class="params">{params}</td>'
        + f'<td class="num">{_fmt(total, 3)} s</td>'
        + f'<td class="warn">{"<ul>" + warn + "</ul>" if warn else ""}</td></tr>'
    )


def _asset(name: str) -> str:
    """A file of the page's own CSS or JavaScript, shipped in ``report_page/``."""
    return (resources.files("clmatcap.export") / "report_page" / name).read_text(encoding="utf-8")


def _report_files(reports: list[dict]):
    """The file entries of run reports, skipping anything that is not an object."""
    for rep in reports:
        for f in _list(_dict(rep).get("files")):
            if isinstance(f, dict):
                yield f


def _failures_html(reports: list[dict], shown=str) -> str:
    items = []
    for f in _report_files(reports):
        if f.get("status") in ("failed", "not_started"):
            items.append(
                f"<li><code>{_esc(shown(f.get('source')))}</code>: {_esc(f.get('status'))}"
                f"{' — ' + _esc(shown(f.get('reason'))) if f.get('reason') else ''}</li>"
            )
    if not items:
        return ""
    return f'<section class="failures"><h2>Failures ({len(items)})</h2><ul>{"".join(items)}</ul></section>'


_ABSOLUTE_FOLDERS = re.compile(r"(?<![\w.:~/-])/(?:[^\s/'\"<>|]+/)+")


def strip_folders(value) -> str:
    """``value`` as text, each absolute path in it cut to its last part (``/home/u/a.png`` -> ``a.png``)."""
    return _ABSOLUTE_FOLDERS.sub("", str(value))


def _time_text(rows: list[Row], reports: list[dict]) -> str:
    """The header's time: the runs' wall time from their reports; else the files' own times, said as such.

    With several workers the files' times add up to more than the run
    took, so they are not called the run time.
    """
    walls = [_finite(_dict(_dict(r).get("totals")).get("seconds")) for r in reports]
    walls = [w for w in walls if w is not None]
    if walls:
        return f", run time {sum(walls):.1f} s" + (f" over {len(walls)} runs" if len(walls) > 1 else "")
    times = [_finite(_dict(r.data.get("timings_s")).get("total")) or 0.0 for r in rows]
    return f", {sum(times):.1f} s of conversion summed over files" if rows else ""


def render_page(
    rows: list[Row],
    reports: list[dict],
    *,
    title: str,
    thumb: int = THUMB,
    rotate: str = "y=60",
    absolute_paths: bool = False,
) -> str:
    """The page's HTML text for prepared rows (their ``images`` filled) and run reports.

    Without ``absolute_paths``, every absolute path in a shown value (a
    source, a failure's reason, a warning) is cut to its file name, so that
    the page can be shared without the local folder layout.
    """
    shown = str if absolute_paths else strip_folders
    converted = sum(1 for r in rows)
    failed = sum(1 for f in _report_files(reports) if f.get("status") == "failed")
    verdicts = [quality_of(r.data)["verdict"] for r in rows]
    flagged = "".join(f", {verdicts.count(v)} {v}" for v in ("suspect", "degenerate") if v in verdicts)
    summary = (
        f"{converted} MatCap(s)"
        + flagged
        + (f", {failed} failure(s)" if failed else "")
        + _time_text(rows, reports)
    )
    head = (
        '<tr><th><button data-key="name">MatCap</button></th>'
        '<th><button data-key="verdict" data-first="desc">quality</button></th>'
        "<th>input · disk · ROIs</th><th>low</th>"
        "<th>high</th><th>maps (low, high)</th>"
        f'<th>rotated {html.escape(rotate)}°</th><th><button data-key="nuLow">ν low</button> · '
        '<button data-key="nuHigh">ν high</button> · <button data-key="muHigh">µ high</button></th>'
        '<th><button data-key="time">time</button></th><th>warnings</th></tr>'
    )
    body = "\n".join(_row_html(r, thumb, shown) for r in rows)
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width,initial-scale=1">'
        f"<title>{html.escape(title)}</title><script>{_asset('guard.js')}</script><style>{_asset('report.css')}</style></head><body>"
        f"<header><h1>{html.escape(title)}</h1><p>{html.escape(summary)}. "
        "Components are each layer rendered alone; maps are white balanced (÷ α0), front half left; "
        "sRGB, clipped to [0, 1].</p>"
        '<p class="legend"><span style="color:#f0b429">▭ low ROIs</span>'
        '<span style="color:#33d1ff">▭ high ROIs</span><span>○ disk</span></p></header>'
        f"<main>{_failures_html(reports, shown)}"
        f'<table><thead>{head}</thead><tbody id="rows">{body}</tbody></table>'
        f'<pre id="selftest-result"></pre></main><script>{_asset("report.js")}</script></body></html>\n'
    )


def write_html_report(
    ctx,
    outdir: str | Path,
    output: str | Path,
    *,
    run_reports=(),
    thumb: int = THUMB,
    rotate: str = "y=60",
    embed: bool = False,
    title: str | None = None,
    absolute_paths: bool = False,
) -> Path:
    """Write the library report of a conversion's output folder.

    Parameters
    ----------
    ctx : pyopencl.Context
        For the thumbnail renders.
    outdir : path
        Folder searched recursively for sidecars and run reports.
    output : path
        The ``.html`` page.  Thumbnails go to ``<stem>_files/`` beside it
        unless ``embed``.
    run_reports : sequence of path or dict, keyword-only
        Run reports (``--report`` of convert, or the report dict itself) to
        list failures from, besides those found under ``outdir``.
    thumb : int, keyword-only
        Thumbnail side, pixels.
    rotate : str, keyword-only
        The re-render's rotation, ``AXIS=DEG``.
    embed : bool, keyword-only
        Thumbnails as data URIs inside the page.
    title : str, keyword-only
    absolute_paths : bool, keyword-only
        Show absolute local paths (sources, failures) as they are; by
        default they are cut to their file names, so the page can be shared.

    Returns
    -------
    pathlib.Path
        The page.
    """
    import time

    outdir, output = Path(outdir), Path(output)
    if not outdir.is_dir():
        raise InputError(f"{outdir}: not a folder")
    t0 = time.perf_counter()
    sidecars, found_reports = find_files(outdir)
    reports = [r for r in run_reports if isinstance(r, dict)]
    given = [Path(r) for r in run_reports if not isinstance(r, dict)]
    paths = {p.resolve(): p for p in given + found_reports}
    for path in paths.values():
        try:
            data = load_json(path)
        except InputError as exc:
            raise InputError(f"{path}: not a readable run report: {str(exc).partition(': ')[2]}") from exc
        if data.get("schema") != REPORT_SCHEMA:
            raise InputError(f"{path}: not a run report (schema {REPORT_SCHEMA})")
        reports.append(data)
    output.parent.mkdir(parents=True, exist_ok=True)
    images = _Images(output, embed)
    rows = []
    for sidecar in sidecars:
        rel = sidecar.relative_to(outdir).with_suffix("").as_posix()
        try:
            app = Appearance.load(sidecar)
        except (InputError, ValueError, TypeError) as exc:  # ValueError: a base colour that is not numbers
            reason = (
                str(exc) if isinstance(exc, InputError) else f"{sidecar}: {exc}"
            )  # InputError names the file
            log.warning("%s", reason)
            reports.append({"files": [{"source": str(sidecar), "status": "failed", "reason": reason}]})
            continue
        row = Row(name=rel, sidecar=sidecar, data=app.sidecar)
        try:
            _thumbnails(ctx, app, row, images, thumb=thumb, rotate=rotate, outdir=outdir)
        except Exception as exc:  # noqa: BLE001 - one bad sidecar (a base colour of the wrong type...) never stops the page
            log.warning("%s: no thumbnails: %s", sidecar, exc)
            row.error = f"no thumbnails: {type(exc).__name__}: {exc}"
        rows.append(row)
    page = render_page(
        rows,
        reports,
        title=title or f"clmatcap report: {outdir.name or outdir}",
        thumb=thumb,
        rotate=rotate,
        absolute_paths=absolute_paths,
    )
    # A new temporary file (O_EXCL, random name) renamed onto the page: nothing planted beside
    # the page, a symlink at an old fixed temporary name included, is written through.
    write_text_atomic(output, page)
    log.info(
        "%s: %d row(s), %d run report(s), %.2f s", output, len(rows), len(reports), time.perf_counter() - t0
    )
    return output


__all__ = ["write_html_report", "render_page", "find_files", "strip_folders", "Row", "THUMB"]
