"""Regenerate the sample images in this directory.

    python samples/make_samples.py           # (re)write the PNGs here
    python samples/make_samples.py --check   # verify the PNGs here are up to date

The photographs come from the images bundled inside the scikit-image wheel
(no download), cropped to a square and downscaled with ``cv2.INTER_AREA``;
``smooth.png`` is computed from the closed-form function in
:func:`smooth_image`.  Everything is written with ``gradmesh.io.write_image``,
whose output is byte-for-byte reproducible, so ``--check`` can compare
bytes.  See README.md here for sources and licenses.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile

import cv2
import numpy as np
import skimage.data

from gradmesh.io import write_image

HERE = pathlib.Path(__file__).resolve().parent

# name -> (skimage.data loader, crop as (row slice, column slice), output size)
PHOTOS = {
    "astronaut": (skimage.data.astronaut, np.s_[:, :], 256),
    "chelsea": (skimage.data.chelsea, np.s_[:, 76:376], 256),
    "coffee": (skimage.data.coffee, np.s_[:, 100:500], 320),
    "camera": (skimage.data.camera, np.s_[:, :], 256),
}
SMOOTH_SIZE = 256


def photo(name: str) -> np.ndarray:
    """The cropped, INTER_AREA-downscaled photo ``name`` as floats in [0, 1]."""
    load, crop, size = PHOTOS[name]
    image = load()[crop]
    small = cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA)
    return small / 255.0  # uint8 levels, so an 8-bit PNG stores them exactly


def smooth_image(size: int = SMOOTH_SIZE) -> np.ndarray:
    """A smooth RGB test image, shape ``(size, size, 3)``, values in (0, 1).

    With ``u = (c + 0.5) / size`` and ``v = (r + 0.5) / size`` at pixel
    (row r, column c)::

        R = 0.15 + 0.7 * exp(-((u - 0.3)**2 + (v - 0.35)**2) / (2 * 0.18**2))
        G = 0.5 + 0.25 * sin(2 pi (u + 0.5 v)) + 0.15 * cos(3 pi v)
        B = 0.2 + 0.6 * u * v + 0.15 * sin(3 pi u)
    """
    t = (np.arange(size) + 0.5) / size
    u, v = np.meshgrid(t, t)  # u varies along columns, v along rows
    r = 0.15 + 0.7 * np.exp(-((u - 0.3) ** 2 + (v - 0.35) ** 2) / (2 * 0.18 ** 2))
    g = 0.5 + 0.25 * np.sin(2 * np.pi * (u + 0.5 * v)) + 0.15 * np.cos(3 * np.pi * v)
    b = 0.2 + 0.6 * u * v + 0.15 * np.sin(3 * np.pi * u)
    return np.stack([r, g, b], axis=-1)


def write_all(directory: pathlib.Path) -> list[pathlib.Path]:
    paths = []
    for name in PHOTOS:
        paths.append(directory / f"{name}.png")
        write_image(paths[-1], photo(name), bits=8)
    paths.append(directory / "smooth.png")
    # 16 bits: 8 would quantize the gentle ramps into visible bands.
    write_image(paths[-1], smooth_image(), bits=16)
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="compare freshly made images with the ones here instead of writing")
    args = parser.parse_args(argv)
    if not args.check:
        for path in write_all(HERE):
            print(f"wrote {path.name} ({path.stat().st_size} bytes)")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        fresh = write_all(pathlib.Path(tmp))
        stale = [p.name for p in fresh
                 if not (HERE / p.name).is_file()
                 or (HERE / p.name).read_bytes() != p.read_bytes()]
    for name in stale:
        print(f"{name} is missing or out of date")
    return 1 if stale else 0


if __name__ == "__main__":
    sys.exit(main())
