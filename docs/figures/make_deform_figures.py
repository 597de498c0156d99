"""Write the README's deformation figures into docs/figures/.

Usage: python docs/figures/make_deform_figures.py
"""

from __future__ import annotations

import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(os.path.dirname(HERE)))

from gradmesh.cli.main import main  # noqa: E402
from gradmesh.deform import Cage  # noqa: E402
from gradmesh.deform import deform_image, intermediate_image  # noqa: E402
from gradmesh.plots import plot_deformation_comparison  # noqa: E402


def checkerboard(h, w, size=20):
    r, c = np.mgrid[0:h, 0:w]
    board = ((r // size + c // size) % 2).astype(np.float32)
    return np.stack([0.15 + 0.8 * board, 0.15 + 0.8 * board, 0.3 + 0.6 * board], axis=-1)


def curved() -> None:
    """Figure 6 style: curved input cage, intermediate image, new cages (straight and curved)."""
    img = checkerboard(300, 400)
    cells = [[0, 1, 4, 5], [1, 2, 3, 4]]
    verts = [(40, 40), (200, 40), (360, 40), (360, 260), (200, 260), (40, 260)]
    rest = Cage("network", verts, cells, {(1, 4): ((260, 110), (140, 190)),
                                          (0, 1): ((90, 10), (150, 70))})
    moved = [(40, 60), (220, 30), (370, 70), (340, 250), (190, 280), (60, 240)]
    straight = Cage("network", moved, cells)
    bent = Cage("network", moved, cells, {(1, 4): ((250, 110), (170, 200)),
                                          (3, 4): ((290, 300), (240, 300))})
    panels = [
        ("intermediate image I*, cage C*", intermediate_image(img, rest, background=1.0),
         rest.straightened()),
        ("new straight cage", deform_image(img, rest, straight, background=1.0), straight),
        ("new curved cage", deform_image(img, rest, bent, background=1.0), bent),
    ]
    plot_deformation_comparison(img, rest, bent, os.path.join(HERE, "deform_curved.png"), panels)


def warren() -> None:
    """Warren et al. Figure 6 style: free-form deformation inside a B-spline."""
    img = checkerboard(300, 400)
    ctrl = np.array([(200, 30), (340, 60), (370, 180), (280, 280), (110, 270), (40, 150),
                     (80, 50)], float)
    ffd = ctrl + [(0, 0), (30, -10), (0, 0), (-40, -30), (0, 0), (20, 10), (0, 0)]
    rest, moved = Cage("bspline", ctrl), Cage("bspline", ffd)
    plot_deformation_comparison(img, rest, moved, os.path.join(HERE, "deform_warren.png"),
                                [("Warren FFD", deform_image(img, rest, moved, background=1.0))])


if __name__ == "__main__":
    main(["demo", "deform", "-o", os.path.join(HERE, "deform_demo.png")])
    curved()
    warren()
