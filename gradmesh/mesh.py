"""The gradient mesh data model.

A gradient mesh tiles the image rectangle ``[0, W] x [0, H]`` with simple
polygons whose corners ("nodes") carry a colour and a colour gradient per
channel.  A renderer interpolates them inside each face with the mesh's
``interpolant``: cubic mean value (``"cmv"``, uses the gradients), mean value
(``"mv"``) or Wachspress (``"wachspress"``, strictly convex faces only).

Torn edges (``tears``) are edges across which the picture may step: each
face on either side sees its own colour and gradient at the edge's nodes,
held as per-face corner overrides (``corners``, ``corner_colors``,
``corner_gradients``).  Everywhere else neighbouring faces see the same node
data, so the picture is continuous (and CMV-smooth) across untorn edges.

Coordinates: ``x`` is the column, ``y`` the row (pointing down); pixel
``(row r, col c)`` is sampled at ``(c + 0.5, r + 0.5)``.  Every face is
listed so that the shoelace formula, computed literally in these
coordinates, gives a positive area.

Files are read and written by :mod:`gradmesh.formats` (JSON and ``.gmz``,
specified in ``docs/mesh-format.md``).

Classes
-------
GradientMesh
    Node arrays, face loops, image size, channel names and interpolant,
    validated on construction and on load.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np

from . import _checks
from ._text import quote
from .names import INTERPOLANTS

__all__ = ["GradientMesh", "MAX_MAGNITUDE", "MAX_SIDE"]

# Relative tolerance of the total-area check (sum of face areas == W * H).
AREA_RTOL = 1e-9
# A node closer than this fraction of an edge's length to the edge's line,
# and strictly between its ends, makes a T-junction.
TJUNCTION_RTOL = 1e-9
# JSON true/false (and numpy's bool) are not numbers in the file format.
_BOOL_TYPES = frozenset({bool, np.bool_})
# Largest colour, and largest colour change of a gradient across the image,
# that a file may hold: renders add such terms with weights of order one
# (colours) or the face size (gradients), and must stay far from float32's
# 3.4e38, where EXR output and the fitter's squares overflow.
MAX_MAGNITUDE = 1e30
# Largest image side: 2**31 - 1 pixels, the limit of PNG, TIFF and EXR.
MAX_SIDE = 2 ** 31 - 1



def _as_float_array(value, name: str) -> np.ndarray:
    """Copy ``value`` into a float64 array; reject ragged or non-numeric data.

    Shapes are checked by :meth:`GradientMesh.validate`, not here.
    """
    try:
        arr = np.array(value)
    except ValueError:  # ragged nested lists
        raise ValueError(f"{name}: not a rectangular array: entry {_first_odd_entry(value)} "
                         "has a different shape from entry 0") from None
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"{name}: expected numbers, got array of dtype {arr.dtype}")
    _reject_booleans(value, arr.shape, name)
    return arr.astype(np.float64)


def _reject_booleans(value, shape: tuple, name: str) -> None:
    """Reject ``true``/``false`` among numbers: numpy would read them as 1 and 0.

    ``value`` is the nested list that numpy read as an array of ``shape``, so
    it nests exactly ``len(shape)`` deep; arrays passed in are already typed
    (a boolean array fails the dtype check).
    """
    if isinstance(value, np.ndarray) or not shape:
        return
    leaves = value
    for _ in range(len(shape) - 1):
        leaves = itertools.chain.from_iterable(leaves)
    if not _BOOL_TYPES.isdisjoint(map(type, leaves)):
        where = np.argwhere(np.frompyfunc(lambda v: type(v) in _BOOL_TYPES, 1, 1)(
            _object_array(value, shape)).astype(bool))[0]
        raise ValueError(f"{name}: expected numbers, got a boolean at index "
                         f"{[int(i) for i in where]}")


def _object_array(value, shape: tuple) -> np.ndarray:
    cells = np.empty(shape, dtype=object)
    cells[...] = value
    return cells


def _first_odd_entry(rows) -> int:
    """Index of the first entry of ragged ``rows`` that is ragged itself or
    differs in shape from entry 0."""
    shapes = []
    for i, row in enumerate(rows):
        try:
            shapes.append(np.shape(row))
        except ValueError:
            return i
        if shapes[-1] != shapes[0]:
            return i
    return 0


def _as_face(value, i: int) -> np.ndarray:
    arr = np.array(value)
    if (arr.ndim != 1 or (arr.size and arr.dtype.kind not in "iu")
            or (not isinstance(value, np.ndarray) and not _BOOL_TYPES.isdisjoint(map(type, value)))):
        raise ValueError(f"face {i}: expected a list of integer node indices, got "
                         f"{quote(value)}")
    return arr.astype(np.int64)


def _as_pairs(value, name: str) -> np.ndarray:
    """An ``(M, 2)`` int64 array of index pairs (None: none); shape checked by validation."""
    if value is None:
        return np.zeros((0, 2), np.int64)
    arr = np.array(value)
    if arr.size == 0:
        return np.zeros((0, 2), np.int64)
    if arr.dtype.kind not in "iu" or (not isinstance(value, np.ndarray) and arr.ndim == 2
                                      and not _BOOL_TYPES.isdisjoint(
                                          map(type, itertools.chain.from_iterable(value)))):
        raise ValueError(f"{name}: expected pairs of integer indices, got {quote(value)}")
    return arr.astype(np.int64)


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """z-component of ``u x v`` for arrays ``(..., 2)``."""
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Twice the signed area of triangles ``(a, b, c)``; arrays ``(..., 2)``."""
    return _cross(b - a, c - a)


def _in_box(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Whether ``c`` lies in the bounding box of segment ``a``-``b``."""
    return np.all((np.minimum(a, b) <= c) & (c <= np.maximum(a, b)), axis=-1)


def _segments_touch(a, b, c, d) -> np.ndarray:
    """Whether closed segments ``a``-``b`` and ``c``-``d`` share a point."""
    d1, d2 = np.sign(_orient(c, d, a)), np.sign(_orient(c, d, b))
    d3, d4 = np.sign(_orient(a, b, c)), np.sign(_orient(a, b, d))
    cross = (d1 * d2 < 0) & (d3 * d4 < 0)
    return (cross | ((d1 == 0) & _in_box(c, d, a)) | ((d2 == 0) & _in_box(c, d, b))
            | ((d3 == 0) & _in_box(a, b, c)) | ((d4 == 0) & _in_box(a, b, d)))


def _check_values(name: str, arr, shape: tuple, rows: str, row: str, k: int) -> None:
    """A float64 array of ``shape`` with finite values, or a ValueError naming its first bad row."""
    if not isinstance(arr, np.ndarray) or arr.dtype != np.float64:
        raise ValueError(f"{name} must be a float64 array")
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape} ({rows}, k = {k} channels), "
                         f"got {arr.shape}")
    bad = _first(~np.isfinite(arr).all(axis=tuple(range(1, arr.ndim))))
    if bad is not None:
        raise ValueError(f"{name}: {row} {bad} has a non-finite value: {arr[bad].tolist()}")


def _first(mask: np.ndarray) -> int | None:
    """Index of the first true entry of a 1-D mask."""
    hits = np.flatnonzero(mask)
    return int(hits[0]) if hits.size else None


def _first_nd(mask: np.ndarray) -> tuple[int, ...] | None:
    """Index tuple of the first true entry (row-major) of a mask."""
    hits = np.argwhere(mask)
    return tuple(int(h) for h in hits[0]) if hits.size else None


class GradientMesh:
    """A gradient mesh: nodes with colours and gradients, polygonal faces.

    Parameters
    ----------
    positions : array_like, shape (N, 2)
        Node coordinates ``(x, y)``: x = column, y = row, both in pixels, the
        image covering ``[0, width] x [0, height]``.
    faces : sequence of array_like of int
        One loop of node indices per face, at least 3 nodes, listed so the
        literal shoelace area in (x, y) is positive.
    width, height : int
        Image size in pixels.
    channels : sequence of str, length k
        Channel names, e.g. ``("R", "G", "B")``.
    colors : array_like, shape (N, k), optional
        Node colours; zeros if omitted.
    gradients : array_like, shape (N, k, 2), optional
        ``gradients[n, c] = (d colour_c / dx, d colour_c / dy)`` at node n,
        per pixel; zeros if omitted.
    interpolant : {"cmv", "mv", "wachspress"}, optional
        How colours are interpolated inside faces.
    tears : array_like of int, shape (T, 2), optional
        Torn edges, each an edge ``(a, b)`` shared by two faces; none if omitted.
    corners : array_like of int, shape (M, 2), optional
        Corner overrides ``(face, node)``: the node is a corner of the face,
        which sees ``corner_colors[m]`` and ``corner_gradients[m]`` there
        instead of the node's own data.
    corner_colors : array_like, shape (M, k), optional
    corner_gradients : array_like, shape (M, k, 2), optional

    Attributes
    ----------
    positions : ndarray, float64, shape (N, 2)
    colors : ndarray, float64, shape (N, k)
    gradients : ndarray, float64, shape (N, k, 2)
    faces : list of ndarray, int64
    width, height : int
    channels : tuple of str
    interpolant : str
    tears : ndarray, int64, shape (T, 2)
    corners : ndarray, int64, shape (M, 2)
    corner_colors : ndarray, float64, shape (M, k)
    corner_gradients : ndarray, float64, shape (M, k, 2)

    Raises
    ------
    ValueError
        If the data is not a valid mesh; see :meth:`validate`.

    Notes
    -----
    The arrays are copies of the inputs and may be edited in place (the
    fitting code fills in colours and gradients); call :meth:`validate`
    again after editing positions or faces.
    """

    def __init__(self, positions, faces: Sequence, *, width: int, height: int,
                 channels: Sequence[str], colors=None, gradients=None,
                 interpolant: str = "cmv", tears=None, corners=None, corner_colors=None,
                 corner_gradients=None):
        if isinstance(faces, (str, bytes)) or not isinstance(faces, (Sequence, np.ndarray)):
            raise ValueError("faces must be a list of node index lists, got "
                             f"{type(faces).__name__}")
        self._set_nodes(positions, width, height, channels, colors, gradients, interpolant)
        self.faces = [_as_face(f, i) for i, f in enumerate(faces)]
        self._set_tears(tears, corners, corner_colors, corner_gradients)
        self.validate()

    def _set_tears(self, tears, corners, corner_colors, corner_gradients) -> None:
        """Set the torn edges and corner overrides (converted, not validated)."""
        self.tears = _as_pairs(tears, "tears")
        self.corners = _as_pairs(corners, "corners")
        m, k = self.corners.shape[:1], len(self.channels)
        self.corner_colors = (np.zeros(m + (k,)) if corner_colors is None
                              else _as_float_array(corner_colors, "corner_colors"))
        self.corner_gradients = (np.zeros(m + (k, 2)) if corner_gradients is None
                                 else _as_float_array(corner_gradients, "corner_gradients"))

    def _set_nodes(self, positions, width, height, channels, colors, gradients,
                   interpolant) -> None:
        """Set everything but the faces (converted, not validated)."""
        if isinstance(channels, str):
            raise ValueError(f"channels must be a sequence of names, got {quote(channels)}")
        self.width = _checks.integer(width, "width")
        self.height = _checks.integer(height, "height")
        self.channels = tuple(channels)
        self.interpolant = interpolant
        self.positions = _as_float_array(positions, "positions")
        n, k = self.positions.shape[:1], len(self.channels)  # n: (N,), or () if malformed
        self.colors = (np.zeros(n + (k,)) if colors is None
                       else _as_float_array(colors, "colors"))
        self.gradients = (np.zeros(n + (k, 2)) if gradients is None
                          else _as_float_array(gradients, "gradients"))

    def __repr__(self) -> str:
        torn = f", {len(self.tears)} torn edges" if self.is_torn else ""
        return (f"GradientMesh({self.n_nodes} nodes, {self.n_faces} faces{torn}, "
                f"{self.width}x{self.height}, channels={self.channels}, "
                f"interpolant={self.interpolant!r})")

    # ------------------------------------------------------------------
    # Construction helpers

    @classmethod
    def regular(cls, width: int, height: int, rows: int, cols: int,
                channels: Sequence[str], interpolant: str = "cmv") -> GradientMesh:
        """A ``rows x cols`` grid of quads with zero colours and gradients.

        Parameters
        ----------
        width, height : int
            Image size.
        rows, cols : int
            Number of cells; positive.
        channels : sequence of str
            Channel names.
        interpolant : str, optional

        Returns
        -------
        GradientMesh
            ``(rows + 1) * (cols + 1)`` nodes; node ``i * (cols + 1) + j`` sits
            at ``(width * j / cols, height * i / rows)`` (so the last row and
            column lie exactly on the border), and cell ``(i, j)`` is face
            ``i * cols + j`` with nodes ``(i, j), (i, j+1), (i+1, j+1),
            (i+1, j)``: positive shoelace area with y pointing down.
        """
        width, height = _checks.integer(width, "width"), _checks.integer(height, "height")
        rows, cols = _checks.integer(rows, "rows"), _checks.integer(cols, "cols")
        if rows < 1 or cols < 1:
            raise ValueError(f"rows and cols must be positive, got {rows} x {cols}")
        i, j = np.meshgrid(np.arange(rows + 1), np.arange(cols + 1), indexing="ij")
        positions = np.stack([width * j / cols, height * i / rows], axis=-1).reshape(-1, 2)
        node = (np.arange(rows)[:, None] * (cols + 1) + np.arange(cols)[None, :]).ravel()
        faces = np.stack([node, node + 1, node + cols + 2, node + cols + 1], axis=1)
        return cls._valid_by_construction(positions, list(faces), width, height, channels,
                                          interpolant)

    @classmethod
    def _valid_by_construction(cls, positions, faces, width, height, channels,
                               interpolant="cmv") -> GradientMesh:
        """A mesh whose faces and edges the caller guarantees valid (a grid, a
        balanced quadtree): only the header and node arrays are checked, not
        the face and edge rules (1.5 s for 512 x 512 cells).  Zero colours and
        gradients; ``faces`` a list of int64 arrays."""
        mesh = object.__new__(cls)
        mesh._set_nodes(positions, width, height, channels, None, None, interpolant)
        mesh.faces = faces
        mesh._set_tears(None, None, None, None)
        mesh._validate_header()
        mesh._validate_arrays()
        mesh._validate_magnitudes()
        return mesh

    def copy(self) -> GradientMesh:
        """A deep copy (not re-validated: the copy is as valid as ``self``)."""
        new = object.__new__(type(self))
        new.__dict__.update(self.__dict__)
        for name in ("positions", "colors", "gradients", "tears", "corners", "corner_colors",
                     "corner_gradients"):
            setattr(new, name, getattr(self, name).copy())
        new.faces = [f.copy() for f in self.faces]
        return new

    # ------------------------------------------------------------------
    # Sizes and derived data

    @property
    def n_nodes(self) -> int:
        return len(self.positions)

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    @property
    def n_channels(self) -> int:
        return len(self.channels)

    @property
    def n_scalars(self) -> int:
        """Numbers per mesh: a colour and a 2-vector gradient per node and channel, and per
        corner override."""
        return (self.n_nodes + len(self.corners)) * self.n_channels * 3

    @property
    def is_torn(self) -> bool:
        """Whether the mesh has torn edges or corner overrides."""
        return bool(len(self.tears) or len(self.corners))

    def corner_data(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The data every face corner sees.

        Returns
        -------
        index : (C,) int64
            Per corner of :meth:`flat_faces`, its row of ``colors`` and
            ``gradients``: the node's, or ``N + m`` for corner override m.
        colors : (N + M, k) float64
        gradients : (N + M, k, 2) float64
            The node data followed by the overrides' (the node arrays
            themselves when there is no override).
        """
        flat, offsets = self.flat_faces()
        if not len(self.corners):
            return flat, self.colors, self.gradients
        index = flat.copy()
        index[self._override_corners(flat, offsets)] = self.n_nodes + np.arange(len(self.corners))
        return (index, np.concatenate([self.colors, self.corner_colors]),
                np.concatenate([self.gradients, self.corner_gradients]))

    def _override_corners(self, flat: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """Per corner override its index in ``flat``, -1 where the node is not in the face."""
        n = self.n_nodes
        face_of = np.repeat(np.arange(self.n_faces), np.diff(offsets))
        key = face_of * n + flat
        order = np.argsort(key, kind="stable")
        want = self.corners[:, 0] * n + self.corners[:, 1]
        at = np.minimum(np.searchsorted(key[order], want), len(key) - 1)
        found = order[at]
        return np.where(key[found] == want, found, -1)

    def corner_sectors(self) -> tuple[np.ndarray, np.ndarray]:
        """The data slots of the corners: a node's corners joined across its untorn edges.

        Two faces that share an untorn edge see the same data at its nodes,
        so around a node the torn edges cut its corners into sectors, each
        with one colour and gradient.

        Returns
        -------
        sector : (C,) int64
            Per corner of :meth:`flat_faces` its sector: sector ``v < N`` is
            the one holding node v's first corner, the others are numbered
            from N in the order of their first corners.
        owner : (S,) int64
            The node of every sector (``owner[v] = v`` for ``v < N``).
        """
        flat, offsets = self.flat_faces()
        n = self.n_nodes
        if not len(self.tears):
            return flat, np.arange(n)
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        corner, across = self._untorn_pairs(flat, offsets)
        total = len(flat)
        graph = coo_matrix((np.ones(len(corner)), (corner, across)), shape=(total, total))
        count, label = connected_components(graph, directed=False)
        first = np.full(count, total)
        np.minimum.at(first, label, np.arange(total))
        node_first = np.full(n, total)
        np.minimum.at(node_first, flat, np.arange(total))
        slot = np.full(count, -1)
        slot[label[node_first]] = np.arange(n)
        extra = np.flatnonzero(slot < 0)
        extra = extra[np.argsort(first[extra])]
        slot[extra] = n + np.arange(len(extra))
        return slot[label], np.concatenate([np.arange(n), flat[first[extra]]])

    def _untorn_pairs(self, flat: np.ndarray, offsets: np.ndarray):
        """Corner pairs ``(corner[i], across[i])`` at the same node in two faces that
        share an untorn edge there (each pair listed once per such edge and end)."""
        n = self.n_nodes
        nxt = self._next(offsets)
        a, b = flat, flat[nxt]
        key = a * n + b
        order = np.argsort(key)
        rev = b * n + a
        at = np.minimum(np.searchsorted(key[order], rev), len(key) - 1)
        partner = order[at]
        shared = key[partner] == rev
        torn = np.zeros(len(flat), bool)
        if len(self.tears):
            tkey = np.unique(self.tears.min(axis=1) * n + self.tears.max(axis=1))
            ekey = np.minimum(a, b) * n + np.maximum(a, b)
            torn = np.isin(ekey, tkey)
        m = np.flatnonzero(shared & ~torn)
        # Edge m runs a -> b in its face, its partner b -> a: corner m (node a)
        # meets the partner's successor corner, and corner nxt[m] (node b) the partner.
        return (np.concatenate([m, nxt[m]]),
                np.concatenate([nxt[partner[m]], partner[m]]))

    def set_sector_data(self, sector: np.ndarray, colors: np.ndarray,
                        gradients: np.ndarray) -> None:
        """Set the node data and overrides from per-sector data (in place).

        ``sector`` is :meth:`corner_sectors`'s; sector ``v < N`` becomes node
        v's own data, every corner in another sector an override (in corner
        order).
        """
        flat, offsets = self.flat_faces()
        n = self.n_nodes
        self.colors = np.ascontiguousarray(colors[:n])
        self.gradients = np.ascontiguousarray(gradients[:n])
        over = np.flatnonzero(sector >= n)
        face_of = np.repeat(np.arange(self.n_faces), np.diff(offsets))
        self.corners = np.stack([face_of[over], flat[over]], axis=1).astype(np.int64)
        self.corner_colors = np.ascontiguousarray(colors[sector[over]])
        self.corner_gradients = np.ascontiguousarray(gradients[sector[over]])

    def face_polygon(self, i: int) -> np.ndarray:
        """Corner positions of face ``i``, shape ``(len(faces[i]), 2)``."""
        return self.positions[self.faces[i]]

    def face_areas(self) -> np.ndarray:
        """Signed shoelace areas of all faces, shape ``(F,)`` (positive when valid)."""
        flat, offsets = self.flat_faces()
        p = self.positions[flat]
        # Literal shoelace: sum of x_i y_{i+1} - x_{i+1} y_i over each loop.
        return 0.5 * np.add.reduceat(_cross(p, p[self._next(offsets)]), offsets[:-1])

    def edges(self) -> np.ndarray:
        """Unique undirected edges, shape ``(E, 2)``, rows ``(a, b)`` with ``a < b``, sorted."""
        flat, offsets = self.flat_faces()
        pairs = np.sort(np.stack([flat, flat[self._next(offsets)]], axis=1), axis=1)
        return np.unique(pairs, axis=0)

    def flat_faces(self) -> tuple[np.ndarray, np.ndarray]:
        """All face loops concatenated, and offsets ``(F + 1,)`` into them."""
        lengths = np.fromiter((len(f) for f in self.faces), np.int64, len(self.faces))
        offsets = np.concatenate([[0], np.cumsum(lengths)])
        return np.concatenate(self.faces), offsets

    @staticmethod
    def _next(offsets: np.ndarray) -> np.ndarray:
        """Index of each corner's successor in the flat face array."""
        nxt = np.arange(1, offsets[-1] + 1)
        nxt[offsets[1:] - 1] = offsets[:-1]
        return nxt

    # ------------------------------------------------------------------
    # Validation

    def validate(self) -> None:
        """Check that the mesh is well formed and tiles the image exactly.

        Raises
        ------
        ValueError
            Naming the first problem found and where, e.g. ``"face 12: edge
            (40, 41) is used by 3 faces (11, 12, 13)"``.  The rules are listed
            in ``docs/mesh-format.md``.
        """
        self._validate_header()
        self._validate_arrays()
        self._validate_magnitudes()
        flat, offsets = self._validate_face_lists()
        areas = self._validate_face_shapes(flat, offsets)
        self._validate_edges(flat, offsets)
        total = float(areas.sum())
        if not np.isclose(total, self.width * self.height, rtol=AREA_RTOL, atol=0):
            raise ValueError(f"face areas sum to {total!r}, not width * height = "
                             f"{self.width * self.height}: faces overlap or leave gaps")
        self._validate_tears(flat, offsets)

    def _validate_header(self) -> None:
        for name in ("width", "height"):
            value = getattr(self, name)
            _checks.integer(value, name, 1)
        if (not self.channels or not all(isinstance(c, str) and c for c in self.channels)
                or len(set(self.channels)) != len(self.channels)):
            raise ValueError("channels must be distinct non-empty names, got "
                             f"{quote(self.channels)}")
        if self.interpolant not in INTERPOLANTS:
            raise ValueError(f"interpolant must be one of {INTERPOLANTS}, got "
                             f"{quote(self.interpolant)}")

    def _validate_arrays(self) -> None:
        k = self.n_channels
        n = self.positions.shape[0] if np.ndim(self.positions) == 2 else "N"
        expected = {"positions": (n, 2), "colors": (n, k), "gradients": (n, k, 2)}
        for name, shape in expected.items():
            _check_values(name, getattr(self, name), shape, "N nodes", "node", k)
        m = len(self.corners) if np.ndim(self.corners) == 2 else "M"
        for name, arr, shape in (("tears", self.tears, ("T", 2)), ("corners", self.corners, (m, 2))):
            if (not isinstance(arr, np.ndarray) or arr.dtype != np.int64 or arr.ndim != 2
                    or arr.shape[1] != 2):
                raise ValueError(f"{name} must be an int64 array of shape {shape}, got "
                                 f"{getattr(arr, 'shape', type(arr).__name__)}")
        for name, arr, shape in (("corner_colors", self.corner_colors, (m, k)),
                                 ("corner_gradients", self.corner_gradients, (m, k, 2))):
            _check_values(name, arr, shape, "M corner overrides", "corner override", k)
        x, y = self.positions.T
        bad = _first((x < 0) | (x > self.width) | (y < 0) | (y > self.height))
        if bad is not None:
            raise ValueError(f"node {bad} at {tuple(self.positions[bad].tolist())} lies outside "
                             f"the image [0, {self.width}] x [0, {self.height}]")

    def _validate_magnitudes(self) -> None:
        """Sizes and values a render can handle without overflow (see :data:`MAX_MAGNITUDE`)."""
        for name in ("width", "height"):
            if getattr(self, name) > MAX_SIDE:
                raise ValueError(f"{name} {getattr(self, name)} is larger than {MAX_SIDE}")
        span = float(max(self.width, self.height))
        # Limits divided by the span, not values multiplied: 1e308 * W overflows.
        glimit = (MAX_MAGNITUDE / span,
                  f"{MAX_MAGNITUDE:g} / max(width, height) = {MAX_MAGNITUDE / span:.3g}")
        for name, arr, (limit, what), row in (
                ("colors", self.colors, (MAX_MAGNITUDE, f"{MAX_MAGNITUDE:g}"), "node"),
                ("gradients", self.gradients, glimit, "node"),
                ("corner_colors", self.corner_colors, (MAX_MAGNITUDE, f"{MAX_MAGNITUDE:g}"),
                 "corner override"),
                ("corner_gradients", self.corner_gradients, glimit, "corner override")):
            big = np.abs(arr).reshape(len(arr), -1 if len(arr) else 0).max(axis=1, initial=0.0)
            bad = _first(big > limit)
            if bad is not None:
                raise ValueError(f"{name}: {row} {bad} has a value of magnitude "
                                 f"{float(big[bad]):.3g}, over {what}: rendering would overflow")

    def _validate_face_lists(self) -> tuple[np.ndarray, np.ndarray]:
        """Index-level checks; return the flat face array and offsets."""
        if not self.faces:
            raise ValueError("the mesh has no faces")
        for i, f in enumerate(self.faces):
            if not (isinstance(f, np.ndarray) and f.ndim == 1 and f.dtype == np.int64):
                raise ValueError(f"face {i}: must be a 1-D int64 array")
            if len(f) < 3:
                raise ValueError(f"face {i}: has {len(f)} nodes, needs at least 3")
        flat, offsets = self.flat_faces()
        n = self.n_nodes
        face_of = np.repeat(np.arange(self.n_faces), np.diff(offsets))
        bad = _first((flat < 0) | (flat >= n))
        if bad is not None:
            raise ValueError(f"face {face_of[bad]}: node index {flat[bad]} is out of range "
                             f"[0, {n})")
        # Sorting (face, node) pairs puts a repeated node next to itself.
        order = np.lexsort((flat, face_of))
        dup = _first((np.diff(face_of[order]) == 0) & (np.diff(flat[order]) == 0))
        if dup is not None:
            raise ValueError(f"face {face_of[order[dup]]}: node {flat[order[dup]]} appears "
                             "more than once")
        unused = _first(np.bincount(flat, minlength=n) == 0)
        if unused is not None:
            raise ValueError(f"node {unused} is not used by any face")
        return flat, offsets

    def _validate_face_shapes(self, flat: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """Check every face's geometry; return the signed face areas.

        Faces are processed in groups of equal length, so each test is one
        numpy operation over a whole group; the Python loops run over the
        distinct face lengths and the edge pairs of one length, both small.
        """
        areas = self.face_areas()
        lengths = np.diff(offsets)
        for length in np.unique(lengths):
            ids = np.flatnonzero(lengths == length)
            self._check_polygons(ids, flat[offsets[ids][:, None] + np.arange(length)], areas[ids])
        return areas

    def _check_polygons(self, ids: np.ndarray, loops: np.ndarray, areas: np.ndarray) -> None:
        """Faces ``ids`` with node loops ``loops (G, L)`` and signed areas ``(G,)``.

        Each must have no zero-length edge, be simple (no two edges meet
        except consecutive ones at their shared node, and those do not fold
        back), have positive area, and for Wachspress be strictly convex.
        """
        length = loops.shape[1]
        ends = np.roll(loops, -1, axis=1)   # edge c runs loops[:, c] -> ends[:, c]
        p = self.positions[loops]
        q = self.positions[ends]
        e = q - p
        e_next = np.roll(e, -1, axis=1)
        turn = _cross(e, e_next)            # signed turn at node ends[:, c]

        def edge(g: int, c: int) -> str:
            return f"({loops[g, c]}, {ends[g, c]})"

        if hit := _first_nd(np.all(e == 0, axis=-1)):
            raise ValueError(f"face {ids[hit[0]]}: edge {edge(*hit)} has zero length")
        if hit := _first_nd((turn == 0) & ((e * e_next).sum(axis=-1) < 0)):
            g, c = hit
            raise ValueError(f"face {ids[g]}: not simple: edges {edge(g, c)} and "
                             f"{edge(g, (c + 1) % length)} fold back onto each other")
        # Non-adjacent edge pairs (i, j): i < j - 1, and not the pair (0, L - 1).
        i, j = np.triu_indices(length, 2)
        keep = ~((i == 0) & (j == length - 1))
        i, j = i[keep], j[keep]
        if hit := _first_nd(_segments_touch(p[:, i], q[:, i], p[:, j], q[:, j])):
            g, pair = hit
            raise ValueError(f"face {ids[g]}: not simple: edges {edge(g, i[pair])} and "
                             f"{edge(g, j[pair])} intersect")
        if hit := _first_nd(areas <= 0):
            g = hit[0]
            raise ValueError(f"face {ids[g]}: signed area {float(areas[g])!r} is not positive; "
                             "list its nodes so the shoelace area is positive with x right, "
                             "y down")
        if self.interpolant == "wachspress" and (hit := _first_nd(turn <= 0)):
            g, c = hit
            raise ValueError(f"face {ids[g]}: not strictly convex at node {ends[g, c]}, which "
                             "the 'wachspress' interpolant requires")

    def _validate_edges(self, flat: np.ndarray, offsets: np.ndarray) -> None:
        """Interior edges shared by two faces in opposite directions, the rest on the border.

        Works on the flat list of directed edges ``a[m] -> b[m]`` (corner m
        of face ``face_of[m]`` to its successor).
        """
        n = self.n_nodes
        a, b = flat, flat[self._next(offsets)]
        face_of = np.repeat(np.arange(self.n_faces), np.diff(offsets))

        def uses_of(key: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """Per edge: how many edges share its key, and the key's group id."""
            _, group, counts = np.unique(key, return_inverse=True, return_counts=True)
            return counts[group], group

        def sharing(m: int, group: np.ndarray) -> str:
            return ", ".join(map(str, face_of[group == group[m]]))

        uses, group = uses_of(np.minimum(a, b) * n + np.maximum(a, b))
        bad = _first(uses > 2)
        if bad is not None:
            raise ValueError(f"face {face_of[bad]}: edge ({a[bad]}, {b[bad]}) is used by "
                             f"{uses[bad]} faces ({sharing(bad, group)})")
        same, group = uses_of(a * n + b)
        bad = _first(same > 1)
        if bad is not None:
            raise ValueError(f"face {face_of[bad]}: edge ({a[bad]}, {b[bad]}) is used in the "
                             f"same direction by faces {sharing(bad, group)}: they overlap or "
                             "one is listed backwards")

        # An edge with no partner face must lie on the border; the commonest
        # reason it does not is a T-junction, so name that first.
        lone = np.flatnonzero(uses == 1)
        self._check_t_junctions(a[lone], b[lone], face_of[lone])
        pa, pb = self.positions[a[lone]], self.positions[b[lone]]
        size = np.array([self.width, self.height], dtype=np.float64)
        on_border = np.any((pa == pb) & ((pa == 0) | (pa == size)), axis=1)
        bad = _first(~on_border)
        if bad is not None:
            m = lone[bad]
            raise ValueError(f"face {face_of[m]}: edge ({a[m]}, {b[m]}) has no neighbouring "
                             "face and is not on the image border (a gap in the mesh)")

    def _check_t_junctions(self, a: np.ndarray, b: np.ndarray, face_of: np.ndarray) -> None:
        """No node strictly inside edges ``a -> b`` (the edges without a partner face).

        A T-junction leaves the long edge unpartnered, so checking only those
        edges finds every T-junction that the other rules would not report
        anyway, and they are few (the border edges, in a valid mesh).
        """
        if not a.size:
            return
        from scipy.spatial import cKDTree  # only here; 0.2 s to import

        pa, pb = self.positions[a], self.positions[b]
        length = np.linalg.norm(pb - pa, axis=1)
        tree = cKDTree(self.positions)
        # Every point of a segment is within half its length of its midpoint.
        near = tree.query_ball_point(0.5 * (pa + pb), 0.5 * length * (1 + TJUNCTION_RTOL))
        edge = np.repeat(np.arange(a.size), [len(c) for c in near])
        node = np.concatenate([np.asarray(c, dtype=np.int64) for c in near])
        d = pb[edge] - pa[edge]
        r = self.positions[node] - pa[edge]
        t = (r * d).sum(axis=1) / length[edge] ** 2
        off_line = np.abs(_cross(d, r)) / length[edge] ** 2
        inside = ((off_line <= TJUNCTION_RTOL) & (t > TJUNCTION_RTOL) & (t < 1 - TJUNCTION_RTOL)
                  & (node != a[edge]) & (node != b[edge]))
        bad = _first(inside)
        if bad is not None:
            m = edge[bad]
            raise ValueError(f"face {face_of[m]}: T-junction: node {node[bad]} lies inside edge "
                             f"({a[m]}, {b[m]}); add it to the face's loop")

    def _validate_tears(self, flat: np.ndarray, offsets: np.ndarray) -> None:
        """Torn edges are edges between two faces; overrides name a corner of their face;
        faces that share an untorn edge see the same data at its nodes."""
        n, tears, corners = self.n_nodes, self.tears, self.corners
        bad = _first(((tears < 0) | (tears >= n)).any(axis=1))
        if bad is not None:
            raise ValueError(f"tear {bad}: node index out of range [0, {n}) in "
                             f"{tears[bad].tolist()}")
        nxt = self._next(offsets)
        ekey = np.minimum(flat, flat[nxt]) * n + np.maximum(flat, flat[nxt])
        keys, uses = np.unique(ekey, return_counts=True)
        tkey = tears.min(axis=1) * n + tears.max(axis=1)
        at = np.minimum(np.searchsorted(keys, tkey), max(len(keys) - 1, 0))
        bad = _first(keys[at] != tkey)
        if bad is not None:
            raise ValueError(f"tear {bad}: ({tears[bad, 0]}, {tears[bad, 1]}) is not an edge of "
                             "the mesh")
        bad = _first(uses[at] != 2)
        if bad is not None:
            raise ValueError(f"tear {bad}: edge ({tears[bad, 0]}, {tears[bad, 1]}) lies on the "
                             "image border; only an edge between two faces can be torn")
        order = np.argsort(tkey, kind="stable")
        dup = _first(np.diff(tkey[order]) == 0)
        if dup is not None:
            raise ValueError(f"tear {order[dup + 1]}: edge ({tears[order[dup + 1], 0]}, "
                             f"{tears[order[dup + 1], 1]}) is listed twice")
        bad = _first((corners[:, 0] < 0) | (corners[:, 0] >= self.n_faces))
        if bad is not None:
            raise ValueError(f"corner override {bad}: face index {corners[bad, 0]} is out of "
                             f"range [0, {self.n_faces})")
        where = self._override_corners(flat, offsets)
        bad = _first(where < 0)
        if bad is not None:
            raise ValueError(f"corner override {bad}: node {corners[bad, 1]} is not a corner of "
                             f"face {corners[bad, 0]}")
        order = np.argsort(where, kind="stable")
        dup = _first(np.diff(where[order]) == 0)
        if dup is not None:
            m = order[dup + 1]
            raise ValueError(f"corner override {m}: face {corners[m, 0]}, node {corners[m, 1]} "
                             "is listed twice")
        if not len(corners):
            return
        index, colors, gradients = self.corner_data()
        corner, across = self._untorn_pairs(flat, offsets)
        i, j = index[corner], index[across]
        differ = (i != j) & ((colors[i] != colors[j]).any(axis=1)
                             | (gradients[i] != gradients[j]).any(axis=(1, 2)))
        bad = _first(differ)
        if bad is None:
            return
        face_of = np.repeat(np.arange(self.n_faces), np.diff(offsets))
        c, d = corner[bad], across[bad]
        v, f, g = flat[c], face_of[c], face_of[d]
        p = self.positions[v]
        inside = 0 < p[0] < self.width and 0 < p[1] < self.height
        if inside and np.count_nonzero(tears == v) == 1:
            raise ValueError(f"a tear ends at node {v} inside the image, but faces {f} and {g} "
                             "see different data there: a tear must end at the image border or "
                             "where the data rejoin")
        raise ValueError(f"faces {f} and {g} share an untorn edge at node {v} but see different "
                         "colours or gradients there (tear the edge, or give both the same data)")
