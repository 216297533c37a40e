"""clmatcap's files in Blender (``bpy``): a baked EXR as a Workbench MatCap, the envmap in Cycles.

The Blender side runs in a subprocess (this file, run as a script), so that
``bpy`` never shares the test process.  bpy is looked for in this Python,
then in ``$CLMATCAP_BPY_DIR`` (a ``pip install --target`` folder, default
``~/.cache/clmatcap/bpy``: bpy pins numpy<2, so it is kept out of the
environment); with ``CLMATCAP_INSTALL_BPY=1`` the test installs it there from
PyPI first (``pip install --no-deps --target DIR bpy``, a 350 MB download,
820 MB installed).  Otherwise it skips and says how to get it.

Faithful Workbench settings: view transform Standard (not AgX), a white
single colour (the default 0.8 tints the diffuse layer), dithering off.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

#: Side of the renders, pixels.
SIZE = 128


def _workbench(exr: str, out: str, size: int) -> None:
    """Render a smooth unit sphere with the studio-light MatCap ``exr`` in Workbench (runs inside Blender)."""
    import bpy

    _scene(size)
    scene = bpy.context.scene
    light = bpy.context.preferences.studio_lights.load(exr, "MATCAP")
    scene.render.engine = "BLENDER_WORKBENCH"
    shading = scene.display.shading
    shading.light = "MATCAP"
    shading.studio_light = light.name
    shading.color_type = "SINGLE"
    shading.single_color = (1.0, 1.0, 1.0)  # the default 0.8 tints the diffuse layer
    scene.display.render_aa = "OFF"  # pixel centres, as clmatcap's sphere
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.filepath = out
    bpy.ops.render.render(write_still=True)


def _cycles_mirror(env: str, out: str, size: int) -> None:
    """Render a mirror sphere under the lat-long map ``env`` as the World, in Cycles (runs inside Blender)."""
    import bpy

    _scene(size)
    scene = bpy.context.scene
    world = bpy.data.worlds.new("clmatcap")
    scene.world = world
    world.use_nodes = True
    nodes, links = world.node_tree.nodes, world.node_tree.links
    nodes.clear()
    tex = nodes.new("ShaderNodeTexEnvironment")
    tex.image = bpy.data.images.load(env)
    background = nodes.new("ShaderNodeBackground")
    output = nodes.new("ShaderNodeOutputWorld")
    links.new(tex.outputs["Color"], background.inputs["Color"])
    links.new(background.outputs["Background"], output.inputs["Surface"])
    material = bpy.data.materials.new("mirror")
    material.use_nodes = True
    nodes, links = material.node_tree.nodes, material.node_tree.links
    nodes.clear()
    glossy = nodes.new("ShaderNodeBsdfGlossy")
    glossy.inputs["Roughness"].default_value = 0.0
    glossy.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    output = nodes.new("ShaderNodeOutputMaterial")
    links.new(glossy.outputs["BSDF"], output.inputs["Surface"])
    bpy.context.active_object.data.materials.append(material)
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 8
    scene.cycles.use_denoising = False
    scene.cycles.max_bounces = scene.cycles.glossy_bounces = 1
    scene.cycles.filter_width = 0.01  # sample the pixel centre, as clmatcap's sphere
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.filepath = out
    bpy.ops.render.render(write_still=True)


def _scene(size: int) -> None:
    """An empty scene: a smooth unit sphere, an orthographic Front-view camera framing it, Standard view."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    bpy.ops.mesh.primitive_uv_sphere_add(segments=256, ring_count=128, radius=1.0)
    bpy.ops.object.shade_smooth()
    camera = bpy.data.cameras.new("camera")
    camera.type = "ORTHO"
    camera.ortho_scale = 2.0
    obj = bpy.data.objects.new("camera", camera)
    scene.collection.objects.link(obj)
    obj.location = (0.0, -5.0, 0.0)  # Blender's Front view: world (X, Y, Z) = view (x, -z, y)
    obj.rotation_euler = (math.pi / 2, 0.0, 0.0)
    scene.camera = obj
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.view_settings.view_transform = "Standard"  # not AgX
    scene.view_settings.look = "None"
    scene.render.dither_intensity = 0.0
    scene.render.film_transparent = True
    scene.render.image_settings.color_mode = "RGBA"


if __name__ == "__main__":  # the Blender side: python test_blender.py {workbench|cycles} IN OUT SIZE
    {"workbench": _workbench, "cycles": _cycles_mirror}[sys.argv[1]](
        sys.argv[2], sys.argv[3], int(sys.argv[4])
    )
    sys.exit(0)


import pytest  # noqa: E402 (the Blender side above needs neither pytest nor clmatcap)

from clmatcap.conventions import Disk, disk_mask  # noqa: E402
from clmatcap.decompose.pipeline import decompose, matcap_from_array, write_outputs  # noqa: E402
from clmatcap.edit.appearance import Appearance  # noqa: E402
from clmatcap.edit.render import render_sphere  # noqa: E402
from clmatcap.export.bake import bake  # noqa: E402
from clmatcap.export.envmap import envmap  # noqa: E402
from clmatcap.io.images import read_exr  # noqa: E402
from clmatcap.validation.groundtruth import psnr_srgb  # noqa: E402
from clmatcap.validation.synth import demo_matcap  # noqa: E402


def _bpy_path() -> str | None:
    """A PYTHONPATH entry that makes ``import bpy`` work in a subprocess ("" when it works as it is)."""

    def works(extra: str) -> bool:
        env = dict(
            os.environ, PYTHONPATH=os.pathsep.join(p for p in (extra, os.environ.get("PYTHONPATH")) if p)
        )
        try:
            done = subprocess.run(
                [sys.executable, "-c", "import bpy"], env=env, capture_output=True, timeout=120, check=False
            )
        except subprocess.TimeoutExpired:
            return False
        return done.returncode == 0

    if works(""):
        return ""
    target = Path(os.environ.get("CLMATCAP_BPY_DIR", Path.home() / ".cache" / "clmatcap" / "bpy"))
    if (target / "bpy").is_dir() and works(str(target)):
        return str(target)
    if os.environ.get("CLMATCAP_INSTALL_BPY") == "1":
        subprocess.run(
            [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), "bpy"],
            check=False,
            timeout=900,
        )
        if works(str(target)):
            return str(target)
    return None


@pytest.fixture(scope="module")
def blender():
    """Run this file's Blender side: ``blender(kind, input, output)``."""
    if sys.version_info[:2] != (3, 11):
        pytest.skip(f"bpy 5.0 is built for Python 3.11, this is {sys.version.split()[0]}")
    extra = _bpy_path()
    if extra is None:
        pytest.skip(
            "bpy not installed: pip install bpy (Blender 5.0 for Python 3.11), or CLMATCAP_INSTALL_BPY=1"
        )
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (extra, os.environ.get("PYTHONPATH")) if p))

    def run(kind: str, source: Path, out: Path) -> np.ndarray:
        done = subprocess.run(
            [sys.executable, __file__, kind, str(source), str(out), str(SIZE)],
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
        )
        if not out.is_file():
            tail = "\n".join((done.stdout + done.stderr).strip().splitlines()[-8:])
            if "EGL" in tail or "GPU" in tail or "OpenGL" in tail:
                pytest.skip(f"Blender cannot render here (no EGL/OpenGL): {tail}")
            pytest.fail(f"Blender {kind} render failed (status {done.returncode}):\n{tail}")
        image, _ = read_exr(out)
        return image

    return run


@pytest.fixture(scope="module")
def sidecar(ctx, tmp_path_factory):
    out = tmp_path_factory.mktemp("dec")
    write_outputs(decompose(ctx, matcap_from_array(demo_matcap(SIZE))), out, "demo")
    return out / "demo.json"


def _interior(size: int, fraction: float = 0.9) -> np.ndarray:
    disk = Disk.inscribed(size, size)
    j, i = np.mgrid[0:size, 0:size]
    return np.hypot((i + 0.5 - disk.cx) / disk.r, (disk.cy - j - 0.5) / disk.r) < fraction


def test_workbench_reproduces_the_baked_matcap(blender, ctx, sidecar, tmp_path, record_property):
    app = Appearance.load(sidecar)
    exr = bake(ctx, app, tmp_path / "demo.exr", size=SIZE)
    got = blender("workbench", exr, tmp_path / "workbench.exr")
    assert got.shape[:2] == (SIZE, SIZE)
    want = render_sphere(ctx, app, SIZE)
    # the sphere is where clmatcap's disk is (alpha), then the colours match over its interior
    mask = disk_mask(Disk.inscribed(SIZE, SIZE))
    assert np.mean((got[..., 3] > 0.5) == mask) > 0.99
    psnr = psnr_srgb(got, want, _interior(SIZE))
    record_property("workbench_psnr", psnr)
    assert psnr >= 40.0
    assert psnr_srgb(got, want[:, ::-1], _interior(SIZE)) < psnr - 10  # no mirror flip either


def test_envmap_on_a_mirror_sphere_in_cycles(blender, ctx, sidecar, tmp_path, record_property):
    """The high (mirror-like) component's lat-long map as the World: a mirror sphere shows its render."""
    app = Appearance.load(sidecar)
    assert app.high.mu > 0.95
    env = envmap(ctx, app, tmp_path / "env.exr", component="high")
    got = blender("cycles", env, tmp_path / "cycles.exr")
    edited = app.copy()
    edited.low.intensity = 0.0  # the high component alone, as the envmap holds it
    edited.high.mu = 1.0  # a mirror reflects at twice the normal's elevation: µ = 1
    want = render_sphere(ctx, edited, SIZE)
    region = _interior(SIZE, 0.8)
    assert want[region, :3].std() > 0.02  # a lit, varying image, not two black ones
    psnr = psnr_srgb(got, want, region)
    record_property("cycles_mirror_psnr", psnr)
    assert psnr >= 40.0
    for flipped in (want[:, ::-1], want[::-1]):  # no flip of either axis
        assert psnr_srgb(got, flipped, region) < psnr - 10
