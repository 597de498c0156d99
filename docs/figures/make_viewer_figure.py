"""Write the viewer screenshot (docs/figures/viewer.jpg), taken in headless Chromium.

The chelsea sample at the vectorize default preset, exported with
``gradmesh export``, shown in a 720 x 400 window: the left half of the view
plain, the right half with the wireframe (two screenshots joined), overlay
on.

Usage: python docs/figures/make_viewer_figure.py
"""

from __future__ import annotations

import os
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, ROOT)

from gradmesh.cli.main import main  # noqa: E402
from gradmesh.viewer.headless import Browser  # noqa: E402


def main_figure() -> None:
    import cv2

    with tempfile.TemporaryDirectory() as tmp:
        mesh = os.path.join(tmp, "chelsea.gmz")
        page = os.path.join(tmp, "chelsea.html")
        assert main(["vectorize", os.path.join(ROOT, "samples", "chelsea.png"), "-o", mesh]) == 0
        assert main(["export", mesh, "-o", page]) == 0
        with Browser() as b:
            halves = []
            for wire in ("0", "1"):
                b.open(f"file://{page}?{wire}#zoom=3&cx=128&cy=104&wire={wire}", 720, 400)
                png = np.frombuffer(b.screenshot(), np.uint8)
                halves.append(cv2.imdecode(png, cv2.IMREAD_COLOR))
    out = np.concatenate([halves[0][:, :360], halves[1][:, 360:]], axis=1)
    out[:, 359:361] = 255
    cv2.imwrite(os.path.join(HERE, "viewer.jpg"), out, [cv2.IMWRITE_JPEG_QUALITY, 90])


if __name__ == "__main__":
    main_figure()
