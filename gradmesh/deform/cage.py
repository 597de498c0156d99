"""Deformation cages and their JSON file format (version 1).

Two kinds of cage, both in image coordinates (``x`` = column, ``y`` = row,
pointing down, like mesh positions):

``network``
    Vertices and cells (simple polygons of vertex indices); cells sharing
    edges form a network (CMV paper, Section 5.1).  An edge may carry two
    Bezier handles, which make it the cubic Bezier curve
    ``(p_a, h_a, h_b, p_b)``.
``bspline``
    The control points of a closed periodic quadratic B-spline bounding a
    convex region (Warren et al., Section 3.3).

A rest cage and a deformed cage must have the same structure: kind, number
of vertices and cells (handles may differ, so straight edges can bend).
The format is specified in ``docs/cage-format.md``.

Classes
-------
Cage
    A validated cage; :meth:`Cage.from_json`, :meth:`Cage.to_json`.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from .._atomic import atomic_write
from ..coords import SmoothConvexCurve
from ..coords._validate import find_self_intersection, signed_area

__all__ = ["Cage", "KINDS", "FORMAT", "VERSION", "check_pair"]

FORMAT = "gradmesh-cage"
VERSION = 1
KINDS = ("network", "bspline")
# Segments per curved edge when a curved cell is checked for self-intersection.
CURVE_SAMPLES = 16


def _points(value, name: str, count: int | None = None) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (ValueError, TypeError):
        raise ValueError(f"{name} must be a list of [x, y] pairs of numbers") from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must be a list of [x, y] pairs, got shape {arr.shape}")
    if count is not None and arr.shape[0] != count:
        raise ValueError(f"{name} must have {count} points, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.argmax(~np.all(np.isfinite(arr), axis=1)))
        raise ValueError(f"{name}: point {bad} is not finite")
    return arr


def _index_list(value, name: str, n: int) -> tuple[int, ...]:
    if not isinstance(value, (list, tuple)) or not all(
            isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in value):
        raise ValueError(f"{name} must be a list of integer vertex indices, got {value!r}")
    out = tuple(int(v) for v in value)
    bad = [v for v in out if not 0 <= v < n]
    if bad:
        raise ValueError(f"{name}: vertex index {bad[0]} is out of range [0, {n})")
    return out


def bezier(p0, p1, p2, p3, t) -> np.ndarray:
    """Points ``(len(t), 2)`` of the cubic Bezier curve with control points ``p0..p3``."""
    t = np.asarray(t, dtype=np.float64)[:, None]
    s = 1.0 - t
    return s ** 3 * p0 + 3 * s * s * t * p1 + 3 * s * t * t * p2 + t ** 3 * p3


@dataclass(frozen=True, eq=False)
class Cage:
    """A validated cage.

    Parameters
    ----------
    kind : {"network", "bspline"}
    vertices : (n, 2) array_like
        Cage vertices, or B-spline control points.
    cells : sequence of sequences of int, optional
        ``network`` only: one loop of vertex indices per cell, either
        orientation, at least 3 distinct vertices.
    handles : dict, optional
        ``network`` only: ``{(a, b): ((x, y), (x, y))}``, the Bezier handles
        of edge a-b, the first next to vertex a.

    Raises
    ------
    ValueError
        One line naming the first problem (see :meth:`validate`).
    """

    kind: str
    vertices: np.ndarray
    cells: tuple = ()
    handles: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"cage kind must be one of {KINDS}, got {self.kind!r}")
        verts = _points(self.vertices, "vertices")
        object.__setattr__(self, "vertices", verts)
        n = len(verts)
        if self.kind == "bspline":
            if len(self.cells) or self.handles:
                raise ValueError("a bspline cage has control points only (no cells or handles)")
            if n < 3:
                raise ValueError(f"a bspline cage needs at least 3 control points, got {n}")
            SmoothConvexCurve(verts)  # convex, smooth, winding once: else a clear ValueError
            return
        if isinstance(self.cells, (str, bytes)) or not len(self.cells):
            raise ValueError("a network cage needs a non-empty list of cells")
        cells = tuple(_index_list(c, f"cell {i}", n) for i, c in enumerate(self.cells))
        object.__setattr__(self, "cells", cells)
        handles = {}
        for key, pts in dict(self.handles).items():
            a, b = _index_list(list(key), f"handle edge {key!r}", n)
            pts = _points(pts, f"handles of edge ({a}, {b})", 2)
            if (a, b) in handles or (b, a) in handles:
                raise ValueError(f"edge ({a}, {b}) has handles twice")
            handles[(a, b)] = pts
        object.__setattr__(self, "handles", handles)
        self.validate()

    # ------------------------------------------------------------------

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    def edge_handles(self, a: int, b: int):
        """Handles ``(h_a, h_b)`` of edge a-b (the first next to a), or None if straight."""
        if (a, b) in self.handles:
            return self.handles[(a, b)]
        if (b, a) in self.handles:
            return self.handles[(b, a)][::-1]
        return None

    @property
    def curved(self) -> bool:
        return bool(self.handles)

    def straightened(self) -> Cage:
        """The same network with every edge straight (the paper's C*)."""
        return Cage("network", self.vertices, self.cells)

    def edges(self) -> dict:
        """``{(min, max): [(cell, a, b), ...]}``: the cells using each undirected edge."""
        out: dict = {}
        for c, cell in enumerate(self.cells):
            for k, a in enumerate(cell):
                b = cell[(k + 1) % len(cell)]
                out.setdefault((min(a, b), max(a, b)), []).append((c, a, b))
        return out

    def cell_outline(self, c: int) -> np.ndarray:
        """Cell c's boundary as a closed polyline, curved edges sampled."""
        cell = self.cells[c]
        parts = []
        t = np.arange(CURVE_SAMPLES) / CURVE_SAMPLES
        for k, a in enumerate(cell):
            b = cell[(k + 1) % len(cell)]
            h = self.edge_handles(a, b)
            if h is None:
                parts.append(self.vertices[a][None])
            else:
                parts.append(bezier(self.vertices[a], h[0], h[1], self.vertices[b], t))
        return np.concatenate(parts)

    def orientations(self) -> np.ndarray:
        """+1 for each cell listed counter-clockwise in the shoelace sense, else -1."""
        return np.array([np.sign(signed_area(self.vertices[list(c)])) for c in self.cells])

    # ------------------------------------------------------------------

    def validate(self) -> None:
        """Check a network: simple cells, a consistent network, sensible handles.

        Rules: every cell has at least 3 distinct vertices and is simple (with
        its curved edges, sampled); every vertex is used; an edge is shared by
        at most two cells, which traverse it in opposite directions once both
        are oriented alike; no cell overlaps another or has another cell's
        vertex on its edges without sharing it (a T-junction); handles belong
        to edges of cells.
        """
        n = self.n_vertices
        for c, cell in enumerate(self.cells):
            if len(cell) < 3:
                raise ValueError(f"cell {c} has {len(cell)} vertices, needs at least 3")
            if len(set(cell)) != len(cell):
                raise ValueError(f"cell {c} uses a vertex more than once")
        used = np.zeros(n, bool)
        used[[v for cell in self.cells for v in cell]] = True
        if not used.all():
            raise ValueError(f"vertex {int(np.argmin(used))} is not used by any cell")
        for c in range(len(self.cells)):
            self._check_cell(c)
        orient = self.orientations()
        edges = self.edges()
        for (a, b), uses in edges.items():
            if len(uses) > 2:
                raise ValueError(f"edge ({a}, {b}) is shared by {len(uses)} cells "
                                 f"({', '.join(str(u[0]) for u in uses)}); at most 2 may share it")
            if len(uses) == 2:
                (c0, a0, _), (c1, a1, _) = uses
                same_way = (a0 == a1) == (orient[c0] == orient[c1])
                if same_way:
                    raise ValueError(f"cells {c0} and {c1} overlap along edge ({a}, {b}) "
                                     "(they traverse it in the same direction)")
        for key in self.handles:
            if (min(key), max(key)) not in edges:
                raise ValueError(f"handles given for ({key[0]}, {key[1]}), which is not an "
                                 "edge of any cell")
        self._check_overlaps()

    def _check_cell(self, c: int) -> None:
        poly = self.vertices[list(self.cells[c])]
        if np.any(np.all(poly == np.roll(poly, -1, axis=0), axis=1)):
            raise ValueError(f"cell {c} has a zero-length edge")
        outline = self.cell_outline(c)
        if find_self_intersection(outline) is not None:
            curved = any(self.edge_handles(a, b) is not None
                         for a, b in zip(self.cells[c], np.roll(self.cells[c], -1)))
            raise ValueError(f"cell {c} self-intersects" + (" (with its curved edges)" if curved
                                                            else ""))
        scale = float(np.ptp(outline, axis=0).max())
        if not abs(signed_area(outline)) > 1e-12 * scale * scale:
            raise ValueError(f"cell {c} has zero area")

    def _check_overlaps(self) -> None:
        """No vertex strictly inside another cell or on its edges unshared, no crossing edges."""
        from matplotlib.path import Path

        verts = self.vertices
        scale = float(np.ptp(verts, axis=0).max())
        for c, cell in enumerate(self.cells):
            poly = verts[list(cell)]
            others = np.setdiff1d(np.arange(self.n_vertices), cell)
            if others.size == 0:
                continue
            pts = verts[others]
            # A vertex on this cell's boundary without being its vertex: T-junction.
            a, b = poly, np.roll(poly, -1, axis=0)
            d = b - a
            ap = pts[:, None, :] - a[None]
            t = np.clip(np.einsum("pek,ek->pe", ap, d) / np.einsum("ek,ek->e", d, d), 0, 1)
            dist = np.linalg.norm(ap - t[..., None] * d[None], axis=-1)
            on = dist <= 1e-9 * scale
            if on.any():
                p, e = np.argwhere(on)[0]
                raise ValueError(f"vertex {others[p]} lies on edge ({cell[e]}, "
                                 f"{cell[(e + 1) % len(cell)]}) of cell {c} but is not a vertex "
                                 "of it (T-junction)")
            inside = Path(poly).contains_points(pts)
            if inside.any():
                raise ValueError(f"vertex {others[int(np.argmax(inside))]} lies inside cell {c}: "
                                 "cells overlap")
        edges = list(self.edges())
        for i, (a, b) in enumerate(edges):
            for c, d in edges[i + 1:]:
                if len({a, b, c, d}) < 4:
                    continue
                if _cross_properly(verts[a], verts[b], verts[c], verts[d]):
                    raise ValueError(f"edges ({a}, {b}) and ({c}, {d}) cross: cells overlap")

    # ------------------------------------------------------------------
    # File format

    def to_dict(self) -> dict:
        out = {"format": FORMAT, "version": VERSION, "kind": self.kind,
               "vertices": self.vertices.tolist()}
        if self.kind == "network":
            out["cells"] = [list(c) for c in self.cells]
            if self.handles:
                out["handles"] = [{"edge": list(k), "points": v.tolist()}
                                  for k, v in self.handles.items()]
        return out

    @classmethod
    def from_dict(cls, data) -> Cage:
        if not isinstance(data, dict):
            raise ValueError("a cage file must hold a JSON object")
        if data.get("format") != FORMAT:
            raise ValueError(f"not a cage file: format must be {FORMAT!r}, got "
                             f"{data.get('format')!r}")
        if data.get("version") != VERSION:
            raise ValueError(f"unsupported cage version {data.get('version')!r} "
                             f"(this reads version {VERSION})")
        known = {"format", "version", "kind", "vertices", "cells", "handles"}
        extra = sorted(set(data) - known)
        if extra:
            raise ValueError(f"unknown key {extra[0]!r} in cage file")
        for key in ("kind", "vertices"):
            if key not in data:
                raise ValueError(f"cage file has no {key!r}")
        handles = data.get("handles", [])
        if not isinstance(handles, list):
            raise ValueError("handles must be a list of {\"edge\": [a, b], \"points\": [...]}")
        hd = {}
        for i, h in enumerate(handles):
            if not isinstance(h, dict) or set(h) != {"edge", "points"}:
                raise ValueError(f"handle {i} must be an object with keys 'edge' and 'points'")
            edge = h["edge"]
            if not isinstance(edge, list) or len(edge) != 2:
                raise ValueError(f"handle {i}: edge must be a pair of vertex indices")
            key = tuple(edge)
            if key in hd:
                raise ValueError(f"edge ({edge[0]}, {edge[1]}) has handles twice")
            hd[key] = h["points"]
        cells = data.get("cells", [])
        if not isinstance(cells, list):
            raise ValueError("cells must be a list of vertex index lists")
        if data["kind"] == "bspline" and "cells" in data:
            raise ValueError("a bspline cage has control points only (no cells or handles)")
        return cls(data["kind"], data["vertices"], tuple(cells), hd)

    @classmethod
    def from_json(cls, path: str | os.PathLike) -> Cage:
        """Read and validate a cage file; ValueError names the file and the problem."""
        path = os.fspath(path)
        try:
            with open(path, encoding="utf-8") as f:
                data = json.load(f)
        except FileNotFoundError:
            raise ValueError(f"cage file {path!r} does not exist") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"cage file {path!r} is not valid JSON: {exc}") from None
        try:
            return cls.from_dict(data)
        except ValueError as exc:
            raise ValueError(f"cage file {path!r}: {exc}") from None

    def to_json(self, path: str | os.PathLike) -> None:
        """Write the cage atomically."""
        with atomic_write(path, "w") as f:
            json.dump(self.to_dict(), f, indent=1)
            f.write("\n")


def _cross_properly(a, b, c, d) -> bool:
    def orient(p, q, r):
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
    d1, d2, d3, d4 = orient(c, d, a), orient(c, d, b), orient(a, b, c), orient(a, b, d)
    return d1 * d2 < 0 and d3 * d4 < 0


def check_pair(rest: Cage, deformed: Cage) -> None:
    """Raise ValueError unless ``deformed`` has the structure of ``rest``.

    Same kind, vertex count and cells, and (networks) no cell turned inside
    out: each deformed cell keeps the orientation of its rest cell.
    """
    if rest.kind != deformed.kind:
        raise ValueError(f"the deformed cage is a {deformed.kind} cage, the rest cage a "
                         f"{rest.kind}")
    if rest.n_vertices != deformed.n_vertices:
        raise ValueError(f"the deformed cage has {deformed.n_vertices} vertices, the rest cage "
                         f"{rest.n_vertices}")
    if rest.kind == "bspline":
        return
    if len(rest.cells) != len(deformed.cells):
        raise ValueError(f"the deformed cage has {len(deformed.cells)} cells, the rest cage "
                         f"{len(rest.cells)}")
    for c, (a, b) in enumerate(zip(rest.cells, deformed.cells)):
        if a != b:
            raise ValueError(f"cell {c} differs between the rest and the deformed cage")
    flipped = np.flatnonzero(rest.orientations() != deformed.orientations())
    if flipped.size:
        raise ValueError(f"cell {int(flipped[0])} is turned inside out by the deformation")
