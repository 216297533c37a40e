"""Lighting rotation against a known forward model: the decomposition beats the spherical mapping."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from clmatcap.conventions import mu_of_nu, paraboloid_directions
from clmatcap.edit.appearance import Appearance, Layer, rotation_matrix
from clmatcap.edit.render import render_sphere
from clmatcap.validation.groundtruth import (
    ROTATIONS,
    SCENES,
    format_table,
    inner_disk,
    psnr_srgb,
    render_scene,
    rotation_table,
    spherical_mapping,
)

log = logging.getLogger(__name__)


def true_layer(name: str, scene, size: int) -> Layer:
    """The map the forward model implies: the lights filtered by the lobe, in ω space."""
    nu = scene.low_nu if name == "low" else scene.high_nu
    color = scene.low_color if name == "low" else scene.high_color
    mu = mu_of_nu(nu)
    d = paraboloid_directions(size)
    pmap = np.zeros(d.shape)
    for li in scene.lights:
        ang = np.arccos(np.clip(d @ np.asarray(li.direction), -1, 1))
        pmap += (
            li.intensity
            * np.exp(-(ang**2) / (2 * ((1 + mu) ** 2 * nu + li.variance)))[..., None]
            * np.asarray(li.color)
        )
    return Layer(name, pmap.astype(np.float32), color, nu, mu)


@pytest.mark.parametrize("axis, degrees", [("y", 90.0), ((1.0, 1.0, 0.0), 60.0)])
def test_renderer_rotates_the_true_maps_onto_the_rotated_truth(ctx, axis, degrees):
    """With the model's own maps, rendering with a rotation is the rotated scene (conventions agree)."""
    scene = SCENES[0]
    app = Appearance(low=true_layer("low", scene, 128), high=true_layer("high", scene, 128))
    q = rotation_matrix(axis, degrees)
    truth = render_scene(scene, 96, rotation=q)
    edit = {"op": "rotate", "axis": axis if isinstance(axis, str) else list(axis), "degrees": degrees}
    out = render_sphere(ctx, app, 96, edits=[edit])
    assert psnr_srgb(out, truth["image"], inner_disk(truth["disk"])) > 50


def test_spherical_mapping_is_the_mirrored_lookup():
    scene = SCENES[1]
    base = render_scene(scene, 64)
    disk, region = base["disk"], inner_disk(base["disk"])
    # no rotation: the MatCap itself
    same = spherical_mapping(base["image"], disk, np.eye(3))
    assert np.abs(same[region] - base["image"][region]).max() < 1e-6
    # about the view axis, a rotation of the image (90° right-handed about +z: +x goes to +y)
    turned = spherical_mapping(base["image"], disk, rotation_matrix("z", 90))
    assert np.abs(turned[region] - np.rot90(base["image"], 1)[region]).max() < 1e-5
    # 180° about y: the view sees the mirrored back hemisphere, i.e. the MatCap flipped left-right
    back = spherical_mapping(base["image"], disk, rotation_matrix("y", 180))
    assert np.abs(back[region] - base["image"][:, ::-1][region]).max() < 1e-5


def test_decomposition_beats_spherical_mapping_on_every_rotation(ctx, record_property):
    rows = rotation_table(ctx, size=128)
    assert len(rows) == len(SCENES) * len(ROTATIONS)
    table = format_table(rows)
    record_property("rotation_psnr_table", table)
    log.info("lighting rotation, PSNR against the rotated truth (sRGB, 128 px):\n%s", table)
    for row in rows:
        assert row["decomposition_db"] > row["spherical_mapping_db"], row
        assert row["decomposition_db"] > 28.0, row
    mean_ours = np.mean([r["decomposition_db"] for r in rows])
    mean_naive = np.mean([r["spherical_mapping_db"] for r in rows])
    assert mean_ours > mean_naive + 10
