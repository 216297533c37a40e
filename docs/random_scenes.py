"""Estimate ν and µ on random forward-model scenes read back from 8-bit files.

    python docs/random_scenes.py [--count 84] [--seed 2026]

Each scene has one to three spherical-Gaussian lights in the front hemisphere
(random directions, intensities and colours), a low lobe of ν 0.5-0.8 and a
high lobe of ν 0.003-0.2 (log-uniform), rendered at 128, 192 or 256 px
(:mod:`clmatcap.validation.groundtruth`), scaled to a peak of 0.95 and written
as an 8-bit sRGB PNG or a JPEG of quality 90 (alternately).  A scene meets the
targets when |µ_low − µ| ≤ 0.1, |µ_high − µ| ≤ 0.02 and ν_high is within a
factor 1.5; the misses are listed.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from clmatcap.conventions import mu_of_nu
from clmatcap.decompose.pipeline import decompose
from clmatcap.io.images import srgb_encode
from clmatcap.opencl.device import get_context
from clmatcap.validation.groundtruth import Scene, SGLight, render_scene


def random_scene(rng: np.random.Generator, name: str) -> Scene:
    lights = []
    for _ in range(int(rng.integers(1, 4))):
        v = rng.normal(size=3)
        v[2] = abs(v[2]) + 0.2  # in front of the sphere's equator
        v /= np.linalg.norm(v)
        lights.append(SGLight(tuple(v), float(rng.uniform(0.4, 1.0)), tuple(rng.uniform(0.6, 1.0, 3))))
    return Scene(
        name,
        tuple(lights),
        tuple(rng.uniform(0.1, 0.7, 3)),
        float(rng.uniform(0.5, 0.8)),
        tuple(rng.uniform(0.2, 0.5, 3)),
        float(np.exp(rng.uniform(np.log(0.003), np.log(0.2)))),
    )


def write_8bit(path: Path, linear: np.ndarray) -> None:
    """An 8-bit sRGB PNG, or a JPEG of quality 90, of a linear image in [0, 1]."""
    code = np.rint(srgb_encode(np.clip(linear, 0.0, 1.0)) * 255.0).astype(np.uint8)
    spec = oiio.ImageSpec(code.shape[1], code.shape[0], 3, "uint8")
    if path.suffix == ".jpg":
        spec.attribute("Compression", "jpeg:90")
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), spec)
    out.write_image(code)
    out.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=84)
    parser.add_argument("--seed", type=int, default=2026)
    args = parser.parse_args()
    ctx, rng, folder = get_context(), np.random.default_rng(args.seed), Path(tempfile.mkdtemp())
    met = 0
    for i in range(args.count):
        scene = random_scene(rng, f"scene {i}")
        size = int(rng.choice([128, 192, 256]))
        image = render_scene(scene, size)["image"]
        path = folder / f"scene{i}.{'png' if i % 2 == 0 else 'jpg'}"
        write_8bit(path, image * (0.95 / image.max()))
        dec = decompose(ctx, path)
        low, high = dec.low.estimate, dec.high.estimate
        good = (
            abs(low.mu - mu_of_nu(scene.low_nu)) <= 0.1
            and abs(high.mu - mu_of_nu(scene.high_nu)) <= 0.02
            and 1 / 1.5 <= high.nu / scene.high_nu <= 1.5
        )
        met += good
        if not good:
            off = abs(low.mu - mu_of_nu(scene.low_nu))
            print(
                f"miss: {scene.name}, {len(scene.lights)} light(s), {size} px {path.suffix[1:]}: "
                f"ν_low {scene.low_nu:.3f} → {low.nu:.3f} (µ off by {off:.3f}), "
                f"ν_high {scene.high_nu:.4f} → {high.nu:.4f}"
            )
    print(f"{met} of {args.count} scenes met all three targets")


if __name__ == "__main__":
    main()
