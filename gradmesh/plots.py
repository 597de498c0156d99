"""Pictures people read faster than tables: coordinate plots and sweep curves."""

from __future__ import annotations

import numpy as np

from ._atomic import atomic_path


def _figure(ncols: int, size: float = 4.0):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, ncols, figsize=(size * ncols, size), squeeze=False)
    return plt, fig, axes[0]


def _save(plt, fig, path) -> None:
    # No timestamps or version strings in the file: same input, same bytes.
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)


def plot_cmv_coordinates(polygon, vertex: int, path, resolution: int = 300) -> dict:
    """Plot the CMV coordinate functions ``a``, ``b+`` and ``c+`` of one vertex.

    Like Figure 3 of the CMV paper: colour and iso-lines at ``j/10`` and at
    ``+-1/100``, polygon outline, the marked vertex, and "N" where the value
    coordinate is negative.

    Parameters
    ----------
    polygon : (n, 2) array_like
    vertex : int
        Index of the marked vertex.
    path : str or os.PathLike
        Output PNG.
    resolution : int
        Grid points per side.

    Returns
    -------
    dict
        ``{"min": .., "max": .., "points": ..}`` of the value coordinate.
    """
    from .coords import cmv_coordinates

    poly = np.asarray(polygon, dtype=np.float64)
    if not 0 <= vertex < len(poly):
        raise ValueError(f"vertex must be in [0, {len(poly) - 1}], got {vertex}")
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    pad = 0.08 * (hi - lo).max()
    xs = np.linspace(lo[0] - pad, hi[0] + pad, resolution)
    ys = np.linspace(lo[1] - pad, hi[1] + pad, resolution)
    X, Y = np.meshgrid(xs, ys)
    pts = np.column_stack([X.ravel(), Y.ravel()])
    from matplotlib.path import Path

    inside = Path(poly).contains_points(pts).reshape(X.shape)
    c = cmv_coordinates(poly, pts)
    fields = [("a (value)", c.a), ("b+ (edge derivative)", c.b_plus),
              ("c+ (normal derivative)", c.c_plus)]
    plt, fig, axes = _figure(3)
    closed = np.vstack([poly, poly[:1]])
    for ax, (title, field) in zip(axes, fields):
        Z = np.ma.masked_where(~inside, field[:, vertex].reshape(X.shape))
        span = float(np.abs(Z).max()) or 1.0
        ax.pcolormesh(X, Y, Z, cmap="RdBu_r", vmin=-span, vmax=span, shading="auto")
        levels = sorted({*(span * np.arange(1, 10) / 10), -span / 100, span / 100})
        ax.contour(X, Y, Z, levels=levels, colors="k", linewidths=0.5)
        ax.plot(closed[:, 0], closed[:, 1], "k-", lw=1.2)
        ax.plot(*poly[vertex], "o", color="gold", mec="k", ms=8)
        ax.set_title(f"CMV {title}", fontsize=11)
        ax.set_aspect("equal")
        ax.set_axis_off()
    a = c.a[:, vertex].reshape(X.shape)
    neg = inside & (a < -1e-3)
    if neg.any():
        ys_, xs_ = np.nonzero(neg)
        k = len(xs_) // 2
        axes[0].text(X[ys_[k], xs_[k]], Y[ys_[k], xs_[k]], "N", ha="center", va="center",
                     fontsize=14, fontweight="bold")
    _save(plt, fig, path)
    vals = a[inside]
    return {"min": float(vals.min()), "max": float(vals.max()), "points": int(inside.sum())}


def plot_rate_distortion(rows, path, baseline=None, unoptimized=None) -> None:
    """Plot PSNR against scalar count for a threshold sweep.

    Parameters
    ----------
    rows : sequence of dict
        Each with ``"scalars"``, ``"psnr"`` and ``"threshold"``.
    path : str or os.PathLike
        Output PNG.
    baseline : sequence of (scalars, psnr), optional
        A reference curve (e.g. regular meshes) drawn for comparison.
    unoptimized : sequence of (scalars, psnr), optional
        The same meshes before node position optimisation (``rows`` are then
        the optimised ones), drawn beside them.
    """
    plt, fig, (ax,) = _figure(1, size=5.0)
    xs = [r["scalars"] for r in rows]
    ys = [r["psnr"] for r in rows]
    ax.plot(xs, ys, "o-", label="adaptive mesh, optimised" if unoptimized else "adaptive mesh")
    if unoptimized:
        ux, uy = zip(*unoptimized)
        ax.plot(ux, uy, "^:", label="adaptive mesh, not optimised")
    for r in rows:
        ax.annotate(f"t={r['threshold']:g}", (r["scalars"], r["psnr"]), fontsize=8,
                    textcoords="offset points", xytext=(4, 4))
    if baseline:
        bx, by = zip(*baseline)
        ax.plot(bx, by, "s--", label="regular mesh")
    ax.set_xscale("log")
    ax.set_xlabel("scalars (3 per node per channel)")
    ax.set_ylabel("PSNR (dB)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    _save(plt, fig, path)


def plot_deformation_comparison(image, rest, deformed, path, panels) -> None:
    """Input with its rest cage beside deformed images with the deformed cage.

    Like Figure 5 of the CMV paper.

    Parameters
    ----------
    image : (H, W, k) array_like
        The input image, values in [0, 1].
    rest, deformed : gradmesh.cage.Cage
        Networks (curved edges drawn with their handles) or B-spline cages.
    path : str or os.PathLike
        Output PNG.
    panels : sequence of (title, (H, W, k) array[, cage])
        The deformed images, drawn with ``deformed`` or their own cage.
    """
    plt, fig, axes = _figure(1 + len(panels))

    def show(ax, img, cage, title):
        img = np.clip(np.asarray(img, dtype=np.float64), 0, 1)
        ax.imshow(img[..., 0] if img.shape[2] == 1 else img[..., :3],
                  cmap="gray" if img.shape[2] == 1 else None, vmin=0, vmax=1,
                  extent=(0, img.shape[1], img.shape[0], 0), interpolation="nearest")
        if cage.kind == "bspline":
            from .deform.maps import spline_points

            curve = spline_points(cage.vertices)
            ax.plot(*np.vstack([curve, curve[:1]]).T, "-", color="tab:blue", lw=1.5)
            ctrl = np.vstack([cage.vertices, cage.vertices[:1]])
            ax.plot(ctrl[:, 0], ctrl[:, 1], "--", color="tab:orange", lw=0.8)
        for c in range(len(cage.cells)):
            loop = cage.cell_outline(c)
            ax.plot(*np.vstack([loop, loop[:1]]).T, "-", color="tab:blue", lw=1.5)
        for (a, b), (h0, h1) in cage.handles.items():
            for p, h in ((cage.vertices[a], h0), (cage.vertices[b], h1)):
                ax.plot([p[0], h[0]], [p[1], h[1]], "-", color="tab:orange", lw=0.8)
                ax.plot(*h, "s", color="tab:orange", ms=3)
        ax.plot(cage.vertices[:, 0], cage.vertices[:, 1], "o", color="gold", mec="k", ms=5)
        ax.set_title(title, fontsize=11)
        ax.set_axis_off()

    show(axes[0], image, rest, "input and cage")
    for ax, (title, img, *cage) in zip(axes[1:], panels):
        show(ax, img, cage[0] if cage else deformed, title)
    _save(plt, fig, path)
