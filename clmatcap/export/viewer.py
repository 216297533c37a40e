"""The interactive viewer: one self-contained HTML page (WebGL2, offline) for one or more decompositions.

``clmatcap view SIDECAR… -o page.html`` writes a page that holds everything
it uses: the shader (``clmatcap/shaders/clmatcap.glsl``, the one engines
get), each decomposition's maps at every roughness level (half floats,
base64), the built-in meshes, and the original MatCaps (PNG).  Nothing is
fetched at run time.  The page offers light rotation by dragging (about x/y,
or locked to x, y or z), per-component hue/saturation/value/intensity,
roughness levels (µ and a prefiltered blur), the silhouette term, mixing a
component from another decomposition, the sphere / built-in meshes / a
dropped normal map, the original MatCap beside the result, and an export of
the current edit as the edit JSON that ``render`` and ``bake`` accept.

The page's template and script are ``clmatcap/export/viewer/``.  A page
opened with ``#selftest=BASE64(JSON)`` renders the listed states and writes
their pixels, edit lists, frame time and any errors into
``<pre id="clmatcap-selftest">`` (the browser tests use it; see
:func:`selftest_fragment`).
"""

from __future__ import annotations

import base64
import html
import http.server
import importlib.resources
import json
import logging
import os
import re
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

import numpy as np

from clmatcap.edit.appearance import LAYER_NAMES, Appearance
from clmatcap.export.web import DEFAULT_LEVELS, appearance_frame, shader_source, web_layers
from clmatcap.format.files import write_text_atomic

log = logging.getLogger(__name__)

#: Built-in meshes offered beside the sphere (``clmatcap.io.mesh.demo_mesh``).
MESHES = ("knot", "blob")
#: Margin of the mesh framing, as ``rasterize_normals``'s default.
MESH_MARGIN = 0.05


def _b64(array: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(array).tobytes()).decode("ascii")


def _texture(stacked: np.ndarray) -> dict:
    """A stacked map as a WebGL upload: half floats, rows bottom-up (the shader's convention)."""
    half = np.finfo(np.float16).max  # beyond it half floats are infinite
    rows = np.ascontiguousarray(np.clip(stacked[::-1], -half, half), dtype=np.float16)
    return {"width": int(rows.shape[1]), "height": int(rows.shape[0]), "data": _b64(rows)}


def _original_png(appearance: Appearance) -> str | None:
    """The input MatCap as a PNG data URI, or None when its file is gone."""
    from clmatcap.errors import ClmatcapError
    from clmatcap.io.images import read_matcap, write_image

    source = appearance.sidecar.get("source") or {}
    path = Path(str(source.get("path") or ""))
    if not path.is_file():
        return None
    colorspace = source.get("colorspace") if source.get("colorspace") in ("srgb", "linear") else "auto"
    try:
        matcap = read_matcap(path, colorspace=colorspace)
    except (ClmatcapError, ValueError) as exc:
        log.warning("%s: original MatCap not shown: %s", path, exc)
        return None
    rgb = np.asarray(matcap.rgb, dtype=np.float32)
    with tempfile.TemporaryDirectory() as tmp:
        png = Path(tmp) / "original.png"
        write_image(png, rgb[:, :, :3])
        return "data:image/png;base64," + base64.b64encode(png.read_bytes()).decode("ascii")


def mesh_data(kind: str) -> dict:
    """A built-in mesh in clip space: framed as ``rasterize_normals`` frames it, with vertex normals."""
    from clmatcap.io.mesh import demo_mesh, vertex_normals

    vertices, faces = demo_mesh(kind)
    normals = vertex_normals(vertices, faces)
    v = np.asarray(vertices, dtype=np.float64)
    lo, hi = v[:, :2].min(axis=0), v[:, :2].max(axis=0)
    centre = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (v[:, 2].min() + v[:, 2].max()) / 2])
    scale = 2.0 * (1.0 - 2.0 * MESH_MARGIN) / float(max(hi - lo))
    clip = (v - centre) * scale
    depth = float(np.abs(v[:, 2] - centre[2]).max()) or 1.0
    clip[:, 2] = -(v[:, 2] - centre[2]) * (0.9 / depth)  # larger view z is nearer: smaller depth
    return {
        "positions": _b64(clip.astype(np.float32)),
        "normals": _b64(np.asarray(normals, dtype=np.float32)),
        "indices": _b64(np.asarray(faces, dtype=np.uint32)),
        "count": int(np.asarray(faces).size),
    }


def decomposition_data(ctx, sidecar: Path, levels, *, sizes=None) -> dict:
    """One decomposition's entry of the page: name, sidecar path, frame, components, original."""
    appearance = Appearance.load(sidecar)
    layers = web_layers(ctx, appearance, levels, sizes=sizes)
    components = {}
    for name in LAYER_NAMES:
        entry = layers[name].params()
        entry["texture"] = _texture(layers[name].stacked())
        components[name] = entry
    stem = sidecar.name[:-5] if sidecar.name.endswith(".json") else sidecar.stem
    return {
        "name": stem,
        "sidecar": str(sidecar.resolve()),
        "working_space": appearance.sidecar.get("working_space", "linear"),
        "frame": appearance_frame(appearance),
        "components": components,
        "original": _original_png(appearance),
    }


def _asset(name: str) -> str:
    return importlib.resources.files("clmatcap.export").joinpath("viewer", name).read_text(encoding="utf-8")


def _script_json(data) -> str:
    """JSON safe inside a <script> element."""
    return json.dumps(data, separators=(",", ":")).replace("</", "<\\/")


def build_page(ctx, sidecars, *, levels=DEFAULT_LEVELS, size: int = 512) -> str:
    """The viewer page's HTML for one or more decompositions (the first one is edited).

    Parameters
    ----------
    ctx : pyopencl.Context
        For the roughness blur.
    sidecars : sequence of path
        Decompositions; the later ones are sources for mixing, their
        components resampled to the first one's map sizes (as ``mix`` does).
    levels : sequence of float, keyword-only
        Roughness levels Δ (rad²), starting at 0.
    size : int, keyword-only
        Side of the canvas in pixels (sphere and meshes).

    Returns
    -------
    str
        The HTML document.
    """
    import jinja2

    from clmatcap import __version__

    sidecars = [Path(s) for s in sidecars]
    if not sidecars:
        raise ValueError("give at least one sidecar")
    if not 8 <= int(size) <= 4096:
        raise ValueError(f"size must be within 8..4096 px, got {size}")
    first = decomposition_data(ctx, sidecars[0], levels)
    sizes = {n: first["components"][n]["size"] for n in LAYER_NAMES}
    decs = [first] + [decomposition_data(ctx, s, levels, sizes=sizes) for s in sidecars[1:]]
    data = {
        "version": __version__,
        "size": int(size),
        "decompositions": decs,
        "meshes": {kind: mesh_data(kind) for kind in MESHES},
        "glsl": shader_source("clmatcap.glsl"),
    }
    env = jinja2.Environment(autoescape=jinja2.select_autoescape(default=True), keep_trailing_newline=True)
    template = env.from_string(_asset("viewer.html.j2"))
    return template.render(
        title=f"clmatcap view: {first['name']}",
        version=__version__,
        css=_asset("viewer.css"),
        script=_asset("viewer.js"),
        data=_script_json(data),
    )


def write_page(ctx, sidecars, output: str | Path, *, levels=DEFAULT_LEVELS, size: int = 512) -> Path:
    """Write :func:`build_page` to ``output`` (through a temporary name); returns the path."""
    output = Path(output)
    html = build_page(ctx, sidecars, levels=levels, size=size)
    output.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(output, html)
    log.info("%s: viewer page, %.1f MB", output, len(html) / 1e6)
    return output


class _PageHandler(http.server.BaseHTTPRequestHandler):
    """Serves the one page at / and at its name; nothing else."""

    page: Path

    def do_GET(self):  # noqa: N802 (the http.server name)
        if self.path.split("?")[0] not in ("/", f"/{self.page.name}"):
            self.send_error(404, "only the viewer page is served")
            return
        body = self.page.read_bytes()
        self.send_response(200)
        self.send_header("Content-Type", "text/html; charset=utf-8")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, format, *args):  # noqa: A002 (the http.server signature)
        log.debug("serve: " + format, *args)


def serve(page: str | Path, *, port: int = 0) -> http.server.ThreadingHTTPServer:
    """Serve ``page`` on 127.0.0.1 (never other interfaces) in a background thread.

    Parameters
    ----------
    page : path
        The HTML file.
    port : int, keyword-only
        TCP port; 0 picks a free one (``server.server_address[1]``).

    Returns
    -------
    http.server.ThreadingHTTPServer
        Running; call ``shutdown()`` to stop it.
    """
    handler = type("PageHandler", (_PageHandler,), {"page": Path(page).resolve()})
    server = http.server.ThreadingHTTPServer(("127.0.0.1", int(port)), handler)
    threading.Thread(target=server.serve_forever, name="clmatcap-view", daemon=True).start()
    return server


def selftest_fragment(cases, *, frames: int = 20) -> str:
    """The URL fragment that makes a page render ``cases`` (viewer states) and report them.

    Each case is a state for the page's ``setState`` (``viewer.js``): ``shape``
    ("sphere", "knot", "blob"), ``size``, ``rotate`` (a list of ``{"axis",
    "degrees"}`` applied in order), and per component (``low``/``high``)
    ``source`` (index of the decomposition), ``hue``, ``saturation``,
    ``value``, ``intensity``, ``level`` and ``silhouette`` (``{"theta0"``
    degrees, ``"m1"``, ``"alpha1"}`` or null).  A case with ``normals``, a
    base64 PNG normal map, renders it through the page's dropped-normal-map
    path (asynchronous: give :func:`run_selftest` a ``budget_ms``).
    """
    payload = json.dumps({"cases": list(cases), "frames": int(frames)}).encode("utf-8")
    return "#selftest=" + base64.urlsafe_b64encode(payload).decode("ascii")


def state_fragment(state: dict) -> str:
    """The URL fragment that opens a page in a given state (the fields of :func:`selftest_fragment`)."""
    payload = json.dumps(state).encode("utf-8")
    return "#state=" + base64.urlsafe_b64encode(payload).decode("ascii")


#: Chromium flags for WebGL2 on the CPU (SwiftShader, as Debian's chromium ships it), headless.
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--no-first-run",
    "--disable-extensions",
    "--enable-logging=stderr",
    "--v=0",
)


def find_chromium() -> str | None:
    """A Chromium (or Chrome) executable: ``$CLMATCAP_CHROMIUM``, else the first on PATH; None if none."""
    given = os.environ.get("CLMATCAP_CHROMIUM")
    if given:
        return given
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        found = shutil.which(name)
        if found:
            return found
    return None


def dump_dom(url: str, *, browser: str | None = None, timeout: float = 120.0, budget_ms: int | None = None):
    """Load ``url`` in headless Chromium; return (the serialised DOM, the browser's stderr).

    Raises
    ------
    RuntimeError
        No browser, or it failed or timed out; the message says which.
    """
    browser = browser or find_chromium()
    if browser is None:
        raise RuntimeError("no Chromium found (apt-get install chromium, or set CLMATCAP_CHROMIUM)")
    with tempfile.TemporaryDirectory(prefix="clmatcap-chromium-") as profile:
        args = [browser, *CHROMIUM_FLAGS, f"--user-data-dir={profile}"]
        if budget_ms is not None:
            args.append(f"--virtual-time-budget={int(budget_ms)}")
        try:
            done = subprocess.run(
                [*args, "--dump-dom", url], capture_output=True, text=True, timeout=timeout, check=False
            )
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"{browser}: no answer within {timeout:.0f} s for {url[:80]}") from None
    if done.returncode != 0:
        tail = done.stderr.strip().splitlines()[-3:]
        raise RuntimeError(f"{browser}: exit status {done.returncode}: {' | '.join(tail)}")
    return done.stdout, done.stderr


def run_selftest(
    page: str | Path,
    cases,
    *,
    frames: int = 20,
    browser: str | None = None,
    timeout: float = 120.0,
    budget_ms: int | None = None,
):
    """Render viewer states in headless Chromium (WebGL2 on SwiftShader) and return the page's report.

    Parameters
    ----------
    page : path
        A page of :func:`write_page`.
    cases : sequence of dict
        Viewer states (:func:`selftest_fragment`).
    frames : int, keyword-only
        Frames of the last state timed for ``frame_ms``.
    browser : str, keyword-only
        Executable; default :func:`find_chromium`.
    timeout : float, keyword-only
        Seconds before the browser is given up.
    budget_ms : int, keyword-only
        Chromium's virtual-time budget, for pages that work asynchronously
        (normal-map cases); None (the default) keeps real time, which the
        frame timing needs.

    Returns
    -------
    dict
        ``{"renderer", "cases": [{"width", "height", "rgba" (base64, rows top-down), "edits"}],
        "frame_ms": {"median", "min", "frames", "width", "height"}, "errors": [...],
        "console": [browser log lines that report errors]}``.
    """
    url = Path(page).resolve().as_uri() + selftest_fragment(cases, frames=frames)
    dom, stderr = dump_dom(url, browser=browser, timeout=timeout, budget_ms=budget_ms)
    found = re.search(r'<pre id="clmatcap-selftest"[^>]*>(.*?)</pre>', dom, re.S)
    if not found or not found.group(1).strip():
        raise RuntimeError(f"{page}: the page wrote no self-test report (JavaScript did not run?)")
    report = json.loads(html.unescape(found.group(1)))
    report["console"] = [
        line
        for line in stderr.splitlines()
        if "CONSOLE" in line and ("error" in line.lower() or "Uncaught" in line)
    ]
    return report


def report_images(report: dict) -> list[np.ndarray]:
    """The RGBA uint8 images (H, W, 4), rows top-down, of a :func:`run_selftest` report."""
    return [
        np.frombuffer(base64.b64decode(c["rgba"]), dtype=np.uint8).reshape(c["height"], c["width"], 4)
        for c in report["cases"]
    ]


__all__ = [
    "find_chromium",
    "dump_dom",
    "run_selftest",
    "report_images",
    "build_page",
    "write_page",
    "serve",
    "selftest_fragment",
    "state_fragment",
    "mesh_data",
    "MESHES",
]
