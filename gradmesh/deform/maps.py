"""Cage-based deformation of points, images and gradient meshes.

Two maps from a rest cage to a deformed cage of the same structure
(:mod:`gradmesh.deform.cage`):

* **Cage networks** (CMV paper, Section 5.1).  Each cell is mapped by
  cubic mean value interpolation of the deformed positions with Hermite data
  per cell vertex: ``f_i`` the deformed vertex, ``f_i^+-`` the derivatives
  (per unit rest arc length) of the deformed edge curves, straight or cubic
  Bezier, so every cell edge maps exactly onto its deformed edge; and
  ``h_i^+-`` the outward normal derivatives ``J_i n``, where ``J_i`` is one
  Jacobian per network vertex: the least-squares fit to the derivative
  constraints of all the vertex's network edges (exact at a degree-2
  vertex, whose two edges fix it).  Abutting cells therefore share value
  and gradient along shared edges, and the map is C1 across them.  With
  ``interpolant="mv"`` each cell is mapped by mean value coordinates
  instead (C0 only, the seams of the paper's Figure 5).
* **Smooth convex cages** (Warren et al., Section 3.3): the region bounded
  by a closed quadratic B-spline is mapped by continuous Wachspress
  coordinates onto the region of the deformed spline.

A rest network with curved edges goes through the paper's straightened cage
``C*`` (every edge straight): the map ``S: C* -> C`` (CMV) defines the
intermediate image ``I*(v) = I(S(v))``, and the deformation acts on
``(I*, C*)``.  :func:`deform_image` composes the two maps per output pixel
and resamples the input once, which is the same image without resampling
twice.

Coordinates are image coordinates: ``x`` the column, ``y`` the row, pixel
``(r, c)`` centred at ``(c + 0.5, r + 0.5)``.

Functions
---------
deform_points
    The map at points.
deform_image
    Warp an image (forward grid, per-pixel inversion, ``cv2.remap``).
deform_mesh
    Warp a gradient mesh: node positions mapped, gradients by ``J^-T``.
intermediate_image
    The paper's ``I*`` for a curved rest cage.
"""

from __future__ import annotations

import numpy as np

from ..coords import SmoothConvexCurve, smooth_convex_interpolate
from ..coords._validate import as_points
from ..mesh import GradientMesh
from ..names import DEFORM_INTERPOLANTS as INTERPOLANTS
from . import _kernels as K
from .cage import Cage, check_pair

__all__ = ["INTERPOLANTS", "GRID_STEP", "deform_points", "deform_image", "deform_mesh",
           "intermediate_image", "map_jacobian", "spline_points"]

# Relative to the cage's size: a vertex Jacobian fit whose edge directions
# span less than this is degenerate (collinear edges).
_COLLINEAR = 1e-9
# Default grid step of the forward map, in pixels, and the margin around the
# rest cage it covers, in steps (so boundary pixels have whole triangles
# around them).  The piecewise linear inverse is off by about
# step^2 |f''| / 8: 1e-3 pixel or less for cage warps at step 2.
GRID_STEP = 2.0
_PAD = 2
# Relative to the cage size: finite-difference step of the Jacobian, and how
# close to a cell a point counts as in it.
_FD_STEP = 1e-6
_ON_TOL = 1e-9
# Relative to the cage size: the inward step of the one-sided normal derivative
# that continues a B-spline cage's map outside its curve.
_NORMAL_STEP = 1e-3
_MAX_GRID = 64_000_000


# --------------------------------------------------------------------------
# Network maps
# --------------------------------------------------------------------------


def _ccw(poly: np.ndarray) -> bool:
    x, y = poly[:, 0], poly[:, 1]
    return float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y)) > 0


class _NetworkMap:
    """The map of a straight network ``domain`` onto ``target`` (same structure)."""

    def __init__(self, domain: Cage, target: Cage, interpolant: str):
        self.domain = domain
        P, Q = domain.vertices, target.vertices
        self.scale = float(np.ptp(P, axis=0).max())
        cells = [np.array(c) for c in domain.cells]
        self.flat = np.concatenate(cells).astype(np.int64)
        self.offsets = np.concatenate([[0], np.cumsum([len(c) for c in cells])]).astype(np.int64)
        self.interpolant = interpolant
        if interpolant == "mv":
            if target.curved:
                raise ValueError("the mv interpolant cannot follow curved edges: use cmv")
            self.cells = []
            for c in cells:
                o = c if _ccw(P[c]) else c[::-1]
                self.cells.append((np.ascontiguousarray(P[o]), np.ascontiguousarray(Q[o][None])))
            return
        deriv = {}
        for a, b in domain.edges():
            length = float(np.linalg.norm(P[b] - P[a]))
            h = target.edge_handles(a, b)
            if h is None:
                deriv[(a, b)] = (Q[b] - Q[a]) / length
                deriv[(b, a)] = (Q[a] - Q[b]) / length
            else:
                deriv[(a, b)] = 3.0 * (h[0] - Q[a]) / length
                deriv[(b, a)] = 3.0 * (h[1] - Q[b]) / length
        jac = self._vertex_jacobians(P, Q, deriv, domain)
        self.cells = []
        for c in cells:
            o = c if _ccw(P[c]) else c[::-1]
            poly = P[o]
            e = np.roll(poly, -1, axis=0) - poly
            nrm = np.column_stack([e[:, 1], -e[:, 0]]) / np.linalg.norm(e, axis=1)[:, None]
            nxt, prv = np.roll(o, -1), np.roll(o, 1)
            data = np.empty((5, len(o), 2))
            data[0] = Q[o]
            data[1] = [deriv[(v, w)] for v, w in zip(o, prv)]
            data[2] = [deriv[(v, w)] for v, w in zip(o, nxt)]
            data[3] = np.einsum("vij,vj->vi", jac[o], np.roll(nrm, 1, axis=0))
            data[4] = np.einsum("vij,vj->vi", jac[o], nrm)
            self.cells.append((np.ascontiguousarray(poly), data))

    @staticmethod
    def _vertex_jacobians(P, Q, deriv, domain) -> np.ndarray:
        """One Jacobian per vertex: least squares ``J d_e = g_e`` over its edges.

        With collinear edges (a straight degree-2 vertex) the fit fixes J only
        along the line; across it J takes the affine fit of the vertex's cells
        (exact for affine deformations either way).
        """
        n = len(P)
        nbrs = [[] for _ in range(n)]
        for v, w in deriv:
            nbrs[v].append(w)
        jac = np.empty((n, 2, 2))
        for v in range(n):
            d = (P[nbrs[v]] - P[v])
            d /= np.linalg.norm(d, axis=1)[:, None]
            g = np.array([deriv[(v, w)] for w in nbrs[v]])
            dd = d.T @ d
            if np.linalg.det(dd) > _COLLINEAR:
                jac[v] = (g.T @ d) @ np.linalg.inv(dd)
                continue
            idx = sorted({u for c in domain.cells if v in c for u in c})
            A = np.column_stack([P[idx], np.ones(len(idx))])
            fit = np.linalg.lstsq(A, Q[idx], rcond=None)[0][:2].T
            t = d[0]
            gt = np.mean(g * np.sign(d @ t)[:, None], axis=0)
            nn = np.array([-t[1], t[0]])
            jac[v] = np.outer(gt, t) + np.outer(fit @ nn, nn)
        return jac

    def locate(self, pts: np.ndarray, edge_distance: bool = False):
        """``(cell, distance outside it)`` per point, and with ``edge_distance`` the
        distance of every point to the nearest cell edge."""
        cell = np.empty(len(pts), np.int64)
        dist = np.empty(len(pts))
        edist = np.empty(len(pts) if edge_distance else 0)
        K.locate(self.domain.vertices, self.flat, self.offsets, np.ascontiguousarray(pts[:, 0]),
                 np.ascontiguousarray(pts[:, 1]), cell, dist, edist)
        return (cell, dist, edist) if edge_distance else (cell, dist)

    def map(self, pts: np.ndarray, cell: np.ndarray | None = None) -> np.ndarray:
        """The map at ``pts (m, 2)``; points outside every cell use the nearest cell's
        interpolant (CMV and MV are defined outside too)."""
        if cell is None:
            cell = self.locate(pts)[0]
        out = np.empty_like(pts)
        order = np.argsort(cell, kind="stable")
        bounds = np.searchsorted(cell[order], np.arange(len(self.cells) + 1))
        for c, (poly, data) in enumerate(self.cells):
            idx = order[bounds[c]:bounds[c + 1]]
            if idx.size == 0:
                continue
            res = np.empty((idx.size, 2))
            xs, ys = np.ascontiguousarray(pts[idx, 0]), np.ascontiguousarray(pts[idx, 1])
            K.cell_map(self.interpolant == "mv", poly, data, xs, ys, res)
            out[idx] = res
        return out

    def jacobian(self, pts: np.ndarray) -> np.ndarray:
        """``(m, 2, 2)`` Jacobians by central differences (step 1e-6 of the cage size)."""
        h = _FD_STEP * self.scale
        off = np.array([[h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h]])
        f = self.map((pts[:, None, :] + off[None]).reshape(-1, 2)).reshape(-1, 4, 2)
        return np.stack([(f[:, 0] - f[:, 1]) / (2 * h), (f[:, 2] - f[:, 3]) / (2 * h)], axis=-1)


# --------------------------------------------------------------------------
# Smooth convex (B-spline) maps
# --------------------------------------------------------------------------


def spline_points(control_points, per_segment: int = 32) -> np.ndarray:
    """Points ``(k * per_segment, 2)`` of the closed uniform quadratic B-spline."""
    ctrl = np.asarray(control_points, dtype=np.float64)
    t = (np.arange(per_segment) / per_segment)[None, :, None]
    p0, p1, p2 = (np.roll(ctrl, -s, axis=0)[:, None, :] for s in range(3))
    return (0.5 * (1 - t) ** 2 * p0 + (0.5 + t - t * t) * p1 + 0.5 * t * t * p2).reshape(-1, 2)


class _SplineMap:
    """Warren's free-form deformation between two quadratic B-spline cages.

    Defined inside the rest curve; just outside it (the margin of the image
    grid) it is continued to first order from the foot point on the curve.
    """

    def __init__(self, rest: Cage, deformed: Cage):
        self.ctrl = rest.vertices
        self.values = deformed.vertices
        self.curve = SmoothConvexCurve(self.ctrl)
        self.scale = float(np.ptp(self.ctrl, axis=0).max())

    def locate(self, pts, edge_distance: bool = False):
        """``(zeros, distance outside the curve in pixels, 0 inside)``, and with
        ``edge_distance`` the distance to the curve (inside or out)."""
        dist = self.curve.locate(pts).distance
        out = (np.zeros(len(pts), np.int64), np.maximum(0.0, -dist))
        return out + (np.abs(dist),) if edge_distance else out

    def map(self, pts, cell=None):
        where = self.curve.locate(pts)
        inside = where.inside
        out = np.empty_like(pts)
        if inside.any():
            out[inside] = smooth_convex_interpolate(self.ctrl, self.values, pts[inside])
        if (~inside).any():
            foot = where.foot[~inside]
            # First order from the foot: f(foot) + d f/d n * distance, the normal
            # derivative by one-sided differences inward.  Exact for affine maps,
            # so the grid triangles that straddle the curve invert exactly too.
            off = pts[~inside] - foot
            dist = np.linalg.norm(off, axis=1)[:, None]
            h = _NORMAL_STEP * self.scale
            inward = -h * off / dist
            f0, f1, f2 = (smooth_convex_interpolate(self.ctrl, self.values, foot + s * inward)
                          for s in range(3))
            out[~inside] = f0 + dist * (3 * f0 - 4 * f1 + f2) / (2 * h)
        return out


def _make_map(rest: Cage, deformed: Cage, interpolant: str):
    """``(forward map on the straight domain, S: C* -> C or None)``."""
    if interpolant not in INTERPOLANTS:
        raise ValueError(f"interpolant must be one of {INTERPOLANTS}, got {interpolant!r}")
    if not isinstance(rest, Cage) or not isinstance(deformed, Cage):
        raise ValueError("rest and deformed must be Cage objects (gradmesh.deform.Cage)")
    check_pair(rest, deformed)
    if rest.kind == "bspline":
        if interpolant != "cmv":
            raise ValueError("a bspline cage uses Warren's coordinates; --interpolant does not "
                             "apply")
        return _SplineMap(rest, deformed), None
    domain = rest.straightened()
    fwd = _NetworkMap(domain, deformed, interpolant)
    return fwd, (_NetworkMap(domain, rest, "cmv") if rest.curved else None)


def _straight_only(post, what: str):
    if post is not None:
        raise ValueError(f"{what} needs a rest cage with straight edges (a curved rest cage is "
                         "supported for images, through the straightened cage)")


def deform_points(points, rest: Cage, deformed: Cage, interpolant: str = "cmv") -> np.ndarray:
    """Map points by the cage deformation.

    Parameters
    ----------
    points : (m, 2) array_like
        Points in image coordinates.  For a network, points outside every
        cell are mapped by the nearest cell's interpolant (defined outside
        too); for a bspline cage they must lie inside the rest curve (or
        within its margin, where the map continues to first order).
    rest, deformed : Cage
        Same structure; the rest network must have straight edges.
    interpolant : {"cmv", "mv"}

    Returns
    -------
    (m, 2) float64
    """
    fwd, post = _make_map(rest, deformed, interpolant)
    _straight_only(post, "deform_points")
    return fwd.map(as_points(points))


def map_jacobian(points, rest: Cage, deformed: Cage, interpolant: str = "cmv") -> np.ndarray:
    """``(m, 2, 2)`` Jacobians ``d map / d (x, y)`` of a network map, by central differences."""
    fwd, post = _make_map(rest, deformed, interpolant)
    _straight_only(post, "map_jacobian")
    if isinstance(fwd, _SplineMap):
        raise ValueError("map_jacobian needs a network cage")
    return fwd.jacobian(as_points(points))


# --------------------------------------------------------------------------
# Images
# --------------------------------------------------------------------------


def _as_image(pixels) -> np.ndarray:
    img = np.asarray(pixels)
    if img.dtype.kind not in "fui":
        raise ValueError(f"pixels must be numeric, got dtype {img.dtype}")
    if img.ndim == 2:
        img = img[:, :, None]
    if img.ndim != 3 or not 1 <= img.shape[2] <= 4 or min(img.shape[:2]) < 1:
        raise ValueError(f"pixels must have shape (H, W) or (H, W, k), k = 1..4, got {img.shape}")
    img = img.astype(np.float32)
    if not np.all(np.isfinite(img)):
        raise ValueError("pixels contain NaN or Inf")
    return img


def _background(background, k: int) -> np.ndarray:
    if k in (2, 4):  # alpha: outside is transparent
        return np.zeros(k, np.float32)
    if background is None:
        return np.zeros(k, np.float32)
    bg = np.atleast_1d(np.asarray(background, dtype=np.float64))
    if bg.ndim != 1 or len(bg) not in (1, k):
        raise ValueError(f"background must have 1 or {k} values, got {len(bg)}")
    if not np.all(np.isfinite(bg)):
        raise ValueError("background must be finite")
    return np.broadcast_to(bg, (k,)).astype(np.float32)


def _source_points(fwd, post, height: int, width: int, clip: tuple | None, step: float):
    """Source position (input image coordinates) of every output pixel, NaN where none.

    Forward-maps a grid of spacing ``step`` around the straight domain,
    inverts it per output pixel, keeps pixels whose preimage lies in the
    domain and, for a curved rest cage, maps the preimage through S.
    """
    if isinstance(fwd, _SplineMap):  # the curve lies inside its control polygon
        lo, hi = fwd.ctrl.min(axis=0), fwd.ctrl.max(axis=0)
    else:
        lo, hi = fwd.domain.vertices.min(axis=0), fwd.domain.vertices.max(axis=0)
    pad = _PAD * step
    if clip is not None:  # no need to map grid points beyond the image's margin
        lo = np.maximum(lo, -pad)
        hi = np.minimum(hi, np.array(clip, float) + pad)
    lo = np.floor(lo - pad) + 0.5
    gw = int(np.ceil((hi[0] + pad - lo[0]) / step)) + 1
    gh = int(np.ceil((hi[1] + pad - lo[1]) / step)) + 1
    srcx = np.full((height, width), np.nan)
    srcy = np.full((height, width), np.nan)
    if gw < 2 or gh < 2:
        return srcx, srcy
    if gw * gh > _MAX_GRID:
        raise ValueError(f"the rest cage spans a {gw}x{gh} grid, too large to deform")
    gx, gy = np.meshgrid(lo[0] + step * np.arange(gw), lo[1] + step * np.arange(gh))
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    cell, dist, edist = fwd.locate(grid, edge_distance=True)
    valid = dist <= 1.5 * pad
    # A square whose first corner is inside and farther than the square's
    # diagonal from every edge lies in one cell: its pixels need no exact test.
    deep = ((dist == 0) & (edist > 1.5 * step)).reshape(gh, gw)
    mx = np.full(len(grid), np.nan)
    my = np.full(len(grid), np.nan)
    mapped = fwd.map(grid[valid], cell[valid])
    mx[valid], my[valid] = mapped[:, 0], mapped[:, 1]
    check = np.zeros((height, width), np.uint8)
    K.invert_grid(mx.reshape(gh, gw), my.reshape(gh, gw), valid.reshape(gh, gw), deep,
                  lo[0], lo[1], step, 64, srcx, srcy, check)
    near = np.flatnonzero(check.ravel())
    if near.size:
        pre = np.column_stack([srcx.ravel()[near], srcy.ravel()[near]])
        out = fwd.locate(pre)[1] > _ON_TOL * fwd.scale
        srcx.ravel()[near[out]] = np.nan
        srcy.ravel()[near[out]] = np.nan
    if post is not None:
        hit = np.flatnonzero(np.isfinite(srcx.ravel()))
        src = post.map(np.column_stack([srcx.ravel()[hit], srcy.ravel()[hit]]))
        srcx.ravel()[hit], srcy.ravel()[hit] = src[:, 0], src[:, 1]
    return srcx, srcy


def _remap(img: np.ndarray, srcx: np.ndarray, srcy: np.ndarray, bg: np.ndarray) -> np.ndarray:
    import cv2

    k = img.shape[2]
    alpha = k in (2, 4)
    work = img.copy()
    if alpha:  # resample premultiplied colour, so transparent pixels lend no colour
        work[..., :-1] *= work[..., -1:]
    ok = np.isfinite(srcx)
    mapx = np.where(ok, srcx - 0.5, -1e4).astype(np.float32)
    mapy = np.where(ok, srcy - 0.5, -1e4).astype(np.float32)
    out = cv2.remap(work, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                    borderValue=tuple(float(v) for v in bg))
    out = out.reshape(img.shape)
    if alpha:
        a = out[..., -1:]
        out[..., :-1] = np.where(a > 0, out[..., :-1] / np.where(a > 0, a, 1), 0)
    out[~ok] = bg
    return out


def deform_image(pixels, rest: Cage, deformed: Cage, interpolant: str = "cmv",
                 background=None, grid_step: float = GRID_STEP) -> np.ndarray:
    """Warp an image by the cage deformation.

    The rest cage's domain (straightened, for a curved network) is sampled
    at the pixel centres and mapped forward; each output pixel is inverted
    through the mapped grid triangles (piecewise linear, exact at the grid
    points) and the input is resampled once with ``cv2.remap`` (bilinear).

    Parameters
    ----------
    pixels : (H, W) or (H, W, k) array_like, k = 1..4
        The image; with k = 2 or 4 the last channel is (unassociated) alpha.
    rest, deformed : Cage
    interpolant : {"cmv", "mv"}
        For networks.
    background : float or (k,) array_like, optional
        Colour of output pixels outside the deformed cage (default 0).
        Images with alpha are transparent there instead.
    grid_step : float, optional
        Spacing of the forward-mapped grid in pixels, in [0.25, 16]
        (default 2).

    Returns
    -------
    (H, W, k) float32
        The deformed image, same size as the input.
    """
    img = _as_image(pixels)
    height, width, k = img.shape
    bg = _background(background, k)
    if not (isinstance(grid_step, (int, float)) and 0.25 <= grid_step <= 16):
        raise ValueError(f"grid_step must be a number in [0.25, 16], got {grid_step!r}")
    fwd, post = _make_map(rest, deformed, interpolant)
    srcx, srcy = _source_points(fwd, post, height, width, None if post else (width, height),
                                float(grid_step))
    return _remap(img, srcx, srcy, bg)


def intermediate_image(pixels, rest: Cage, background=None) -> np.ndarray:
    """The paper's intermediate image ``I*(v) = I(S(v))`` for a curved rest network.

    ``S`` maps the straightened cage ``rest.straightened()`` onto ``rest``
    (CMV); pixels outside the straightened cage get the background.
    Returns ``(H, W, k) float32``.
    """
    img = _as_image(pixels)
    height, width, k = img.shape
    if not isinstance(rest, Cage) or rest.kind != "network":
        raise ValueError("intermediate_image needs a network cage")
    smap = _NetworkMap(rest.straightened(), rest, "cmv")
    ys, xs = np.mgrid[0:height, 0:width] + 0.5
    pts = np.column_stack([xs.ravel(), ys.ravel()])
    cell, dist = smap.locate(pts)
    inside = dist <= _ON_TOL * smap.scale
    src = np.full((height * width, 2), np.nan)
    src[inside] = smap.map(pts[inside], cell[inside])
    return _remap(img, src[:, 0].reshape(height, width), src[:, 1].reshape(height, width),
                  _background(background, k))


# --------------------------------------------------------------------------
# Meshes
# --------------------------------------------------------------------------


def _outer_boundary_fixed(rest: Cage, deformed: Cage) -> bool:
    scale = float(np.ptp(rest.vertices, axis=0).max())
    for (a, b), uses in rest.edges().items():
        if len(uses) != 1:
            continue
        if rest.edge_handles(a, b) is not None or deformed.edge_handles(a, b) is not None:
            return False
        if np.abs(rest.vertices[[a, b]] - deformed.vertices[[a, b]]).max() > _ON_TOL * scale:
            return False
    return True


def deform_mesh(mesh: GradientMesh, rest: Cage, deformed: Cage,
                interpolant: str = "cmv") -> GradientMesh:
    """Warp a gradient mesh by a cage network.

    Node positions are mapped; the colour gradients (per pixel, in mesh
    coordinates) become ``J^-T g`` with ``J`` the map's Jacobian at the node,
    so the colour at a mapped node and its first-order neighbourhood follow
    the warp.  Nodes outside every cell keep their data, which is only
    allowed when the cage's outer boundary does not move.  The result must
    still be a valid mesh tiling the image: the map must keep the image
    border on the border (e.g. a cage covering the image whose border
    vertices slide along their sides) and must not fold any face.

    Parameters
    ----------
    mesh : GradientMesh
    rest, deformed : Cage
        A network with straight rest edges.
    interpolant : {"cmv", "mv"}

    Returns
    -------
    GradientMesh
        Same faces, colours, interpolant and torn edges; gradients (a torn
        mesh's corner overrides' too) turned by the map's Jacobian.

    Raises
    ------
    ValueError
        Bad cages, nodes outside a moving cage, a Jacobian that is not
        orientation-preserving at a node, or a deformed mesh that is not valid.
    """
    if not isinstance(mesh, GradientMesh):
        raise ValueError("mesh must be a GradientMesh")
    fwd, post = _make_map(rest, deformed, interpolant)
    if isinstance(fwd, _SplineMap):
        raise ValueError("a bspline cage cannot deform a mesh: its map is defined inside the "
                         "curve only, and a deformed mesh must still tile the image rectangle")
    _straight_only(post, "deforming a mesh")
    pos = mesh.positions
    cell, dist = fwd.locate(pos)
    inside = dist <= _ON_TOL * fwd.scale
    if not inside.all() and not _outer_boundary_fixed(rest, deformed):
        p = int(np.argmin(inside))
        raise ValueError(f"mesh node {p} at {tuple(pos[p].tolist())} lies outside the cage, whose "
                         "outer boundary moves: the cage must cover the mesh, or keep its outer "
                         "boundary fixed")
    new_pos = pos.copy()
    grads = mesh.gradients.copy()
    idx = np.flatnonzero(inside)
    new_pos[idx] = fwd.map(pos[idx], cell[idx])
    jac = fwd.jacobian(pos[idx])
    det = jac[:, 0, 0] * jac[:, 1, 1] - jac[:, 0, 1] * jac[:, 1, 0]
    if np.any(det <= 0):
        p = int(idx[np.argmin(det)])
        raise ValueError(f"the map folds at mesh node {p} (Jacobian determinant "
                         f"{float(det.min()):.3g}): the deformation is not injective there")
    inv = np.linalg.inv(jac)
    grads[idx] = np.einsum("nkj,nji->nki", grads[idx], inv)
    # A torn mesh's corner overrides turn with their node's Jacobian.
    corner_grads = mesh.corner_gradients.copy()
    row = np.full(mesh.n_nodes, -1)
    row[idx] = np.arange(len(idx))
    sel = np.flatnonzero(row[mesh.corners[:, 1]] >= 0)
    corner_grads[sel] = np.einsum("nkj,nji->nki", corner_grads[sel],
                                  inv[row[mesh.corners[sel, 1]]])
    # Nodes on the image border that the map keeps there up to rounding.
    for axis, size in ((0, mesh.width), (1, mesh.height)):
        v = new_pos[:, axis]
        tol = _ON_TOL * max(mesh.width, mesh.height)
        v[np.abs(v) <= tol] = 0.0
        v[np.abs(v - size) <= tol] = float(size)
    try:
        return GradientMesh(new_pos, mesh.faces, width=mesh.width, height=mesh.height,
                            channels=mesh.channels, colors=mesh.colors, gradients=grads,
                            interpolant=mesh.interpolant, tears=mesh.tears,
                            corners=mesh.corners, corner_colors=mesh.corner_colors,
                            corner_gradients=corner_grads)
    except ValueError as exc:
        raise ValueError(f"the deformed mesh is not valid ({exc}): the map must keep the image "
                         "border on the border and must not fold faces") from None
