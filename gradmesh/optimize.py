"""Node position optimisation: move mesh nodes onto the image's features.

A gradient mesh is continuous, so a sharp image edge is carried best by
mesh lines running along it, close on each side.  This module moves nodes
to lower the squared error between the CMV render and the image,
alternating with the least-squares refit of colours and gradients
(:func:`gradmesh.fit.fit_mesh`) on the current geometry.

Method: a derivative-free compass search per node (block coordinate
descent).  With the node data fixed, moving one node changes only its
incident faces, and those still tile the same region (the star of the
node), so the change of the total squared error is the change over those
faces.  Each node tries four moves of its own step length (along the axes
in even sweeps, along the diagonals in odd ones; border nodes slide along
their border, the four corners stay).  The trials also give, along each of
the node's two trial axes, a parabola through the two trials and the node
where it is; the minimum of their sum (within the step) is the model move.
The trials, the model move and the node where it is are first compared
cheaply, over the star's pixel centres within a window around the node (the
same pixels for all of them; in a large window only those of a lattice of
spacing ``_SAMPLE``).  Where the window holds the whole star these scores
are exact; otherwise the best trial and the model move, each if lower there
than staying, are scored exactly over the whole star.  The lowest exact
score is taken if it lowers the star's error, otherwise the step halves.
Nodes are coloured so that no two nodes of a colour share a face: one
colour's trial faces are scored in one kernel call, and since their stars
are disjoint the outcome does not depend on the order or the thread count.

Constraints: a trial face must stay simple with positive area, its moved
edges at least ``gap`` pixels from every other edge of the face.  Then the
incident faces tile the node's unchanged star (their winding numbers sum to
the star's), so the mesh keeps tiling the image with no T-junction.

Each round picks the nodes to move: by decreasing star error per unit of
scoring work (a face's work is its pixels times its corners), as many as fit
in a work budget of a fraction of a render per trial sweep.  So the search goes
where the error is dense and the faces small, along the image's edges, and
a node among the huge many-cornered faces of smooth regions is not
rescored at the cost of those faces.  A node whose step has shrunk below
``MIN_STEP`` drops out.

A round = ``sweeps`` sweeps over the chosen nodes, then the refit.  Every
move lowered its star's error at fixed node data, so the moved mesh with
the data as they were is better than the round's start, by an amount the
per-face errors give exactly (no render); the refit is kept only if the
full squared error after it is lower still (the refit minimizes the error
plus a tiny Tikhonov term, so this is checked, not assumed).  That error
comes from the refit's own normal equations, face by face (no render
either, but for faces fitted so closely that rounding could decide it);
the refits recompute the normal equations of the faces with a moved corner
only (``gradmesh.fit._Refits``).  The error
therefore never rises from round to round.  A round whose moves gain less
than ``_MIN_GAIN`` of the error is the last and skips the refit: a refit
and its render cost about a fit, too much for so little.
"""

from __future__ import annotations

import math
import numbers
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from . import _checks, _optimize_kernels as K
from ._text import progress_bar
from ._threads import balanced_order
from .fit import DEFAULT_REG, DEFAULT_SMOOTH_SIGMA, Pins, _check_weights, _cmv_mesh_image, _Refits
from .mesh import GradientMesh

__all__ = ["optimize_positions", "schedule", "SMALL_IMAGE", "Round", "DEFAULT_ROUNDS",
           "DEFAULT_SWEEPS", "SMALL_ROUNDS", "MID_ROUNDS", "DEFAULT_STEP", "DEFAULT_BUDGET"]

DEFAULT_ROUNDS = 4
# With the model move a sweep gains more than the compass's best trial alone:
# 3 sweeps gain as much as 4 did (+0.85 against +0.83 dB, and +3.74 against
# +3.54 dB at cell 8 and 4 rounds, on a 548^2 photograph;
# benchmarks/bench_optimize.py --photos).
DEFAULT_SWEEPS = 3
# Rounds of one sweep per requested round where a refit is cheap next to a
# sweep (see ``schedule``).
SMALL_ROUNDS = 4
# First step of a node, as a fraction of the square root of its smallest
# incident face's area (a quarter cell on a regular mesh).
DEFAULT_STEP = 0.25
# Scoring work of a round's trial sweep, in renders of the image (see
# _Optimizer.select): where the error is per unit of work (nodes among small,
# badly fitted faces) the search goes first.  More sweeps over fewer nodes
# pay better than the reverse (2 rounds on a 1024^2 photograph from cell 8:
# budget 1 with 2 sweeps +2.08 dB, budget 0.25 with 4 sweeps +2.12 dB in
# 3/4 of the time; benchmarks/bench_optimize.py).
DEFAULT_BUDGET = 0.25
# ... but at least this many pixel corners (a quad mesh's render of 2^19
# pixels, about 724 x 724), so that small images are not starved: on the
# 256^2 samples at the balanced preset, 2^20 lost up to 0.24 dB against all
# nodes in 2 sweeps, 2^21 matches it in less time, 2^22 gains 0.15-0.3 dB
# more in 1.5x the time.
_MIN_WORK = float(2 ** 21)
# ... and twice that on images of at most SMALL_IMAGE pixels (below),
# falling as 1 / pixels to _MIN_WORK at twice as many (512 x 512 and larger:
# unchanged).  On the 256^2 samples 2^22 moves about every node.
# The cheap score of a trial (see _Optimizer.sweep) covers the pixels within
# _WINDOW * sqrt(smallest incident face area) + _MARGIN of the node (less
# loses quality: 0.25 and 2 px cost 0.1-0.3 dB on the samples).
_WINDOW = 1.0
_MARGIN = 3.0
# ... on every _SAMPLE-th row and column of the window where it is at least
# _SAMPLE_SIDE pixels wide: large faces, many pixels a trial.  At every
# node it lost 0.12 dB on a 0.3 MP photograph and 1.9 dB on the 256^2
# samples (stars of a few dozen pixels); from 40 px 0.0002 dB on astronaut
# 256^2, from 60 px none, and a quarter less scoring work on a 1 MP
# photograph at the default preset (+0.522 against +0.520 dB).
_SAMPLE = 2
_SAMPLE_SIDE = 60
# A round whose moves lower the squared error by less than this fraction
# (before the refit) is the last, and skips the refit and its render; a
# sweep gaining less than its share of it (_MIN_GAIN / sweeps) ends the
# round's sweeps.  On a smooth 4000x3000 photograph two rounds had bought
# 0.007 RMS for 98 s.
_MIN_GAIN = 0.005
# Images of at most SMALL_IMAGE pixels (362 x 362) get the doubled floor.
# With it and a refit after every sweep, on the samples at the balanced
# preset: +0.46 to +1.52 dB at its threshold, +0.5 to +0.8 dB at the old
# balanced preset's node count (benchmarks/bench_presets.py), for 0.3 to
# 2.7 s more.
SMALL_IMAGE = 2 ** 17
# ``schedule`` refits after every sweep where a trial sweep's scoring work is
# at least this many renders': SMALL_ROUNDS rounds per requested round from
# _REFIT_RATIO (the 256^2 samples: 7-8 renders), MID_ROUNDS from
# _REFIT_RATIO_MID (a 0.3 MP photograph at the default preset: 0.95, a 1 MP
# one 0.41; docs/performance.md).
_REFIT_RATIO = 1.0
_REFIT_RATIO_MID = 0.3
MID_ROUNDS = 2


def _min_work(pixels: int) -> float:
    """The floor of a trial sweep's work on an image of ``pixels`` pixels."""
    return _MIN_WORK * min(2.0, max(1.0, 2.0 * SMALL_IMAGE / max(pixels, 1)))


def schedule(height: int, width: int, rounds: int, *, mesh: GradientMesh) -> tuple[int, int]:
    """``(rounds, sweeps)`` for :func:`optimize_positions` asked for ``rounds``
    rounds on ``mesh`` over a ``height x width`` image.

    The cost of a refit against that of a trial sweep decides, both in
    scoring work (pixels times corners, see :func:`optimize_positions`): a
    refit's is about a render's, a trial sweep's that of the nodes a round
    selects (their stars' work within the budget and its floor,
    ``_min_work``).  Where a sweep costs at least ``_REFIT_RATIO`` renders,
    ``rounds * SMALL_ROUNDS`` rounds of one sweep (each refitted); at least
    ``_REFIT_RATIO_MID``, ``rounds * MID_ROUNDS`` of one sweep; otherwise
    ``rounds`` rounds of :data:`DEFAULT_SWEEPS` sweeps.  So besides the pixel
    count the faces' corners decide (a render's work per pixel) and, on a
    mesh of few nodes, their stars' total work.
    """
    corners = np.diff(mesh.flat_faces()[1])
    area = np.abs(mesh.face_areas())
    render_work = float((area * corners).sum())
    # Each of a face's nodes pays for the whole face: corners^2 per pixel.
    stars = float((area * corners * corners).sum())
    ratio = min(stars, max(DEFAULT_BUDGET * render_work,
                           _min_work(height * width))) / max(render_work, 1.0)
    if ratio >= _REFIT_RATIO:
        return rounds * SMALL_ROUNDS, 1
    if ratio >= _REFIT_RATIO_MID:
        return rounds * MID_ROUNDS, 1
    return rounds, DEFAULT_SWEEPS


# An unsampled windowed node's model move is scored (exactly) only if its star
# covers at most this many times its window's pixels: on a 1 MP photograph
# with 1809 nodes the optimiser took 1.19 of the compass search's time with
# the move at every node, 0.80 with this bound, both +0.43 dB against +0.42.
_MODEL_AREA = 2.0
# Nodes whose step has shrunk below this (pixels) stop moving.
MIN_STEP = 1.0 / 32
# Least distance (pixels) a moved edge keeps from the other edges of its face.
GAP = 0.05
# A move must lower its star's squared error by more than this fraction
# (rounding noise must not move nodes of an exactly reproduced image).
_REL_TOL = 1e-9

_AXES = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
_DIAGONALS = np.array([[1.0, 1.0], [-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0]]) / math.sqrt(2.0)


@dataclass
class Round:
    """What one accepted round did (passed to the ``callback``)."""

    index: int            # 1-based
    mesh: GradientMesh    # positions moved, node data refitted (unless that did not pay)
    error: float          # RMS over pixels and channels, 8-bit units, of ``mesh``
    moves: int            # node moves taken in this round
    seconds: float        # time of this round
    before: float         # RMS error, as ``error``, of the mesh the round started from


def _face_errors(offsets, loops, positions, colors, gradients, image, work, box):
    """Squared error (8-bit units^2) of each face loop over its pixels in ``box``.

    ``box`` is one ``(col0, col1, row0, row1)`` row per face (see
    :func:`gradmesh._optimize_kernels.face_sq_errors`); ``work`` estimates
    each face's cost, to split the faces between threads.
    """
    out = np.empty(offsets.shape[0] - 1)
    K.face_sq_errors(offsets, loops, balanced_order(work), positions, colors, gradients, image,
                     np.ascontiguousarray(box, dtype=np.int64), out)
    return out


def _subset(offsets, loops, rows):
    """Offsets and loops of the faces ``rows`` of a packed face list."""
    lens = offsets[rows + 1] - offsets[rows]
    off = np.concatenate([[0], np.cumsum(lens)])
    return off, loops[np.repeat(offsets[rows] - off[:-1], lens) + np.arange(off[-1])]


def parabola_step(plus, minus, stay, h):
    """Minimum of the parabola through ``(-h, minus)``, ``(0, stay)``, ``(h, plus)``, in ``[-h, h]``.

    All arguments are arrays of one shape; 0 where the parabola is not convex or
    a score is not finite (an inadmissible trial).
    """
    curv = plus + minus - 2.0 * stay
    ok = np.isfinite(plus) & np.isfinite(minus) & (curv > 0.0)
    t = np.zeros(np.shape(plus))
    t[ok] = np.clip(0.5 * h[ok] * (minus[ok] - plus[ok]) / curv[ok], -h[ok], h[ok])
    return t


class _Optimizer:
    def __init__(self, mesh: GradientMesh, image: np.ndarray, step: float, gap: float,
                 fixed: np.ndarray | None = None):
        self.mesh = mesh
        self.image = image
        self.gap = gap
        self.height, self.width, self.k = image.shape
        self.flat, self.offsets = mesh.flat_faces()
        self.lengths = np.diff(self.offsets)
        n = mesh.n_nodes
        face_of = np.repeat(np.arange(mesh.n_faces), self.lengths)
        # Node -> incident (face, corner index) pairs, faces ascending.
        by_node = np.argsort(self.flat, kind="stable")
        self.node_ptr = np.concatenate([[0], np.cumsum(np.bincount(self.flat, minlength=n))])
        self.node_face = face_of[by_node]
        self.node_corner = (by_node - self.offsets[face_of[by_node]]).astype(np.int64)
        x, y = mesh.positions.T
        on_x = (x == 0) | (x == mesh.width)   # slides along y
        on_y = (y == 0) | (y == mesh.height)  # slides along x
        self.movable = ~(on_x & on_y)
        if fixed is not None:
            self.movable &= ~fixed
        self.slide = np.where(on_x, 1, np.where(on_y, 0, -1))  # fixed coordinate's axis, -1 free
        self.color = K.face_conflict_colors(self.offsets, self.flat, self.node_ptr,
                                            self.node_face, self.movable)
        self.classes = [np.flatnonzero(self.color == c) for c in range(self.color.max() + 1)]
        area = np.abs(mesh.face_areas())
        smallest = np.minimum.reduceat(area[self.node_face], self.node_ptr[:-1])
        self.step = step * np.sqrt(smallest)
        self.reach = _WINDOW * np.sqrt(smallest) + _MARGIN
        self.first_step = self.step.copy()
        # Scoring work of a face ~ its pixels times its corners; a node's
        # trial costs its star's work.
        self.area = area
        self.face_work = area * self.lengths
        self.node_work = np.add.reduceat(self.face_work[self.node_face], self.node_ptr[:-1])
        self.render_work = float(self.face_work.sum())
        self.active = self.movable.copy()

    def select(self, face_err: np.ndarray, budget: float) -> None:
        """Mark the nodes a round moves: best error per unit of work, within ``budget``.

        ``budget`` is the scoring work of one trial sweep in units of one
        render of the image (but at least ``_min_work`` pixel corners, which
        lets every node of a small image move); nodes are taken by
        decreasing star error per unit of star work (ties by index) while
        the total fits.
        """
        cand = np.flatnonzero(self.movable & (self.step >= MIN_STEP))
        star_err = np.add.reduceat(face_err[self.node_face], self.node_ptr[:-1])[cand]
        ratio = star_err / np.maximum(self.node_work[cand], 1e-300)
        order = cand[np.lexsort((cand, -ratio))]
        limit = max(budget * self.render_work, _min_work(self.height * self.width))
        fits = np.cumsum(self.node_work[order]) <= limit
        self.active = np.zeros(len(self.movable), bool)
        self.active[order[fits]] = True

    def errors(self, mesh: GradientMesh, faces: np.ndarray | None = None) -> np.ndarray:
        """Squared error of every face of ``mesh`` (same topology), or of ``faces`` only."""
        faces = np.arange(mesh.n_faces) if faces is None else faces
        box = np.tile([0, self.width, 0, self.height], (len(faces), 1))
        return _face_errors(*_subset(self.offsets, self.flat, faces),
                            np.ascontiguousarray(mesh.positions),
                            np.ascontiguousarray(mesh.colors),
                            np.ascontiguousarray(mesh.gradients), self.image,
                            self.face_work[faces], box)

    def directions(self, nodes: np.ndarray, sweep: int):
        """Trial node and offset pairs for ``nodes``: 4 moves if free, 2 along the border."""
        pattern = _AXES if sweep % 2 == 0 else _DIAGONALS
        free = nodes[self.slide[nodes] < 0]
        border = nodes[self.slide[nodes] >= 0]
        # A border node moves along the axis it does not sit on.
        along = np.where(self.slide[border] == 1, 1, 0)
        bdir = np.zeros((2 * len(border), 2))
        bdir[0::2, :][np.arange(len(border)), along] = 1.0
        bdir[1::2, :][np.arange(len(border)), along] = -1.0
        tn = np.concatenate([np.repeat(free, 4), np.repeat(border, 2)])
        td = np.concatenate([np.tile(pattern, (len(free), 1)), bdir])
        order = np.argsort(tn, kind="stable")
        return tn[order], td[order]

    def trial_loops(self, tn: np.ndarray):
        """The faces of trials ``tn`` (trial t moves node ``tn[t]`` to its copy ``N + t``).

        Returns each trial face's face index, moved corner and trial, the
        first trial face of each trial, and the packed loops (offsets, nodes).
        """
        deg = self.node_ptr[tn + 1] - self.node_ptr[tn]
        first = np.concatenate([[0], np.cumsum(deg)[:-1]])
        trial_of = np.repeat(np.arange(len(tn)), deg)
        q = np.repeat(self.node_ptr[tn] - first, deg) + np.arange(len(trial_of))
        faces = self.node_face[q]
        corner = self.node_corner[q]
        toff, loops = _subset(self.offsets, self.flat, faces)
        loops[toff[:-1] + corner] = len(self.movable) + trial_of
        return faces, corner, trial_of, first, toff, loops

    def model_moves(self, nodes, pos, td, score, stay):
        """Nodes (a subset of ``nodes``) and positions at the minimum of the quadratic model of
        each node's star error through its trials.

        Along each trial axis of node ``v`` (step ``s``), the scores ``f+``, ``f-`` of
        the trials either side and ``f0`` of staying give a parabola; where it is
        convex its minimum, clipped to ``[-s, s]``, is the move along that axis.
        A node gets a model move unless it is zero on every axis, lands on one of
        its trials (those are scored already), or the model (the parabolas' sum)
        does not predict it lower than the node's best trial and than staying.
        """
        free = self.slide[nodes] < 0
        count = np.where(free, 4, 2)
        start = np.concatenate([[0], np.cumsum(count)[:-1]])
        s = self.step[nodes]
        move = np.zeros((len(nodes), 2))
        steps = np.zeros((len(nodes), 2))
        predicted = stay.copy()
        for axis in (0, 1):
            has = free if axis else np.ones(len(nodes), bool)
            i = start[has] + 2 * axis
            plus, minus, h = score[i], score[i + 1], s[has]
            t = parabola_step(plus, minus, stay[has], h)
            steps[has, axis] = t
            move[has] += t[:, None] * td[i]
            moved = t != 0.0
            u = t[moved] / h[moved]
            predicted[np.flatnonzero(has)[moved]] += (
                0.5 * u * (plus[moved] - minus[moved])
                + 0.5 * u * u * (plus[moved] + minus[moved] - 2.0 * stay[has][moved]))
        nonzero = (steps != 0.0).sum(axis=1)
        on_trial = (nonzero == 1) & (np.abs(steps).max(axis=1) == s)
        # Only where the model promises more than the best trial and staying.
        better = predicted < np.minimum(np.minimum.reduceat(score, start), stay)
        keep = (nonzero > 0) & ~on_trial & better
        return nodes[keep], pos[nodes[keep]] + move[keep]

    def star_scores(self, tn, tpos, pos, colors, gradients, box=None, fixed=None):
        """Star errors of moving nodes ``tn`` to ``tpos`` (``inf`` where inadmissible).

        Over the whole star, or over the pixels of ``box`` (one
        ``face_sq_errors`` row per trial, with its lattice spacing).  Trials
        marked in ``fixed`` (nodes where they are) skip the admissibility
        check.  Returns each trial face's squared error, face index and
        trial, and each trial's star error.
        """
        faces, corner, trial_of, first, toff, loops = self.trial_loops(tn)
        err = np.full(len(faces), np.inf)
        if not len(tn):
            return err, faces, trial_of, np.zeros(0)
        epos = np.concatenate([pos, tpos])
        ok = np.empty(len(faces), np.bool_)
        K.trial_faces(toff, loops, corner, epos, self.gap, ok)
        trial_ok = np.logical_and.reduceat(ok, first)
        if fixed is not None:
            trial_ok |= fixed
        rows = np.flatnonzero(trial_ok[trial_of])
        if box is None:
            fbox = np.tile([0, self.width, 0, self.height, 1], (len(rows), 1))
        else:
            fbox = box[trial_of[rows]]
        # A face's work: its corners times its pixels in the box, sampled.
        cover = (fbox[:, 1] - fbox[:, 0]) * (fbox[:, 3] - fbox[:, 2])
        work = (self.lengths[faces[rows]] * np.minimum(self.area[faces[rows]], cover)
                / fbox[:, 4] ** 2)
        err[rows] = _face_errors(*_subset(toff, loops, rows), epos,
                                 np.concatenate([colors, colors[tn]]),
                                 np.concatenate([gradients, gradients[tn]]), self.image, work,
                                 fbox)
        return err, faces, trial_of, np.add.reduceat(err, first)

    def star_bounds(self, nodes, pos):
        """First and one-past-last pixel column and row ``(n, 4)`` of the stars of ``nodes``."""
        deg = self.node_ptr[nodes + 1] - self.node_ptr[nodes]
        first = np.concatenate([[0], np.cumsum(deg)[:-1]])
        q = np.repeat(self.node_ptr[nodes] - first, deg) + np.arange(deg.sum())
        off, loops = _subset(self.offsets, self.flat, self.node_face[q])
        star = pos[loops]
        cut = off[first]
        low = np.floor(np.minimum.reduceat(star, cut) - 0.5)
        high = np.ceil(np.maximum.reduceat(star, cut) - 0.5) + 1
        return np.column_stack([low[:, 0], high[:, 0], low[:, 1], high[:, 1]])

    def sweep(self, pos, colors, gradients, face_err, sweep: int) -> int:
        """One pass over all colour classes; moves ``pos`` in place, returns the moves taken.

        A node's trials, its model move and the node where it is are scored
        over the same pixels: the star's pixels in a window around the node
        (on a lattice of spacing ``_SAMPLE`` if the window is at least
        ``_SAMPLE_SIDE`` wide), so they compare consistently.  A star inside
        its unsampled window is scored exactly at once (the node where it is
        is known then).  Otherwise the best trial and the model move, each
        if lower than staying there, are scored exactly over the whole
        star.  The lowest exact score is taken if it lowers the star's error.
        """
        moves = 0
        full = np.array([0, self.width, 0, self.height, 1])
        for nodes in self.classes:
            nodes = nodes[self.active[nodes] & (self.step[nodes] >= MIN_STEP)]
            if not nodes.size:
                continue
            tn, td = self.directions(nodes, sweep)  # sorted by node, as ``nodes``
            nt = len(tn)
            node_of = np.searchsorted(nodes, tn)  # trial -> its node's index in nodes
            centre = np.rint(pos[nodes] - 0.5).astype(np.int64)
            half = np.ceil(self.reach[nodes]).astype(np.int64)
            box = np.column_stack([centre[:, 0] - half, centre[:, 0] + half + 1,
                                   centre[:, 1] - half, centre[:, 1] + half + 1,
                                   np.where(2 * half + 1 >= _SAMPLE_SIDE, _SAMPLE, 1)])
            bounds = self.star_bounds(nodes, pos)
            exact = ((box[:, [0, 2]] <= bounds[:, [0, 2]])
                     & (box[:, [1, 3]] >= bounds[:, [1, 3]])).all(axis=1) & (box[:, 4] == 1)
            box[exact] = full
            base = np.add.reduceat(face_err[self.node_face], self.node_ptr[:-1])[nodes]
            # The trials, then the nodes where they are (trials of no move) unless known.
            rest = np.flatnonzero(~exact)
            tpos = np.concatenate([pos[tn] + self.step[tn, None] * td, pos[nodes[rest]]])
            err, faces, trial_of, score = self.star_scores(
                np.concatenate([tn, nodes[rest]]), tpos, pos, colors, gradients,
                box[np.concatenate([node_of, rest])], np.arange(nt + len(rest)) >= nt)
            stay = base.copy()
            stay[rest] = score[nt:]
            score = score[:nt]
            # Best trial per node (ties go to the first), one per node in node order.
            rank = np.lexsort((np.arange(nt), score, tn))
            best = rank[np.r_[True, tn[rank[1:]] != tn[rank[:-1]]]]
            # The minimum of the quadratic model through the trials: on the same
            # pixels where exact or sampled, else straight to the exact score
            # (where the star is at most _MODEL_AREA windows).
            cand, cpos = self.model_moves(nodes, pos, td, score, stay)
            at = np.searchsorted(nodes, cand)
            direct = ~exact[at] & (box[at, 4] == 1)
            star_area = np.add.reduceat(self.area[self.node_face], self.node_ptr[:-1])[cand]
            keep = ~direct | (star_area <= _MODEL_AREA * (2.0 * half[at] + 1.0) ** 2)
            cand, cpos, at, direct = cand[keep], cpos[keep], at[keep], direct[keep]
            cw = ~direct
            cerr, cfaces, ctrial, cscore = self.star_scores(cand[cw], cpos[cw], pos, colors,
                                                            gradients, box[at[cw]])
            cat, cpw = at[cw], cpos[cw]
            # A windowed node's best trial and model move, where lower than
            # staying on its window's pixels, are scored exactly.
            wt = np.flatnonzero(~exact & (score[best] < stay))
            wm = np.flatnonzero(~exact[cat] & (cscore < stay[cat]))
            xpos = np.concatenate([tpos[best[wt]], cpw[wm], cpos[direct]])
            who = np.concatenate([wt, cat[wm], at[direct]])
            xerr, xfaces, xtrial, xscore = self.star_scores(nodes[who], xpos, pos, colors,
                                                            gradients)
            # Every node's exact candidates: (0) the best trial and (1) the model
            # move of an exact node, (2) the windowed nodes' exact scores.
            et, em = np.flatnonzero(exact), np.flatnonzero(exact[cat])
            cn = np.concatenate([et, cat[em], who])
            cv = np.concatenate([score[best[et]], cscore[em], xscore])
            cp = np.concatenate([tpos[best[et]], cpw[em], xpos])
            kind = np.repeat([0, 1, 2], [len(et), len(em), len(who)])
            idx = np.concatenate([best[et], em, np.arange(len(who))])
            # The lowest per node (ties to the first), taken if it lowers the star's error.
            order = np.lexsort((np.arange(len(cn)), cv, cn))
            low = order[np.r_[True, cn[order[1:]] != cn[order[:-1]]]] if len(cn) else order
            low = low[cv[low] < base[cn[low]] * (1.0 - _REL_TOL)]
            pos[nodes[cn[low]]] = cp[low]
            rows = np.isin(trial_of, idx[low[kind[low] == 0]])
            face_err[faces[rows]] = err[rows]
            for k, (kerr, kfaces, ktrial, n) in enumerate(
                    [(cerr, cfaces, ctrial, len(cat)), (xerr, xfaces, xtrial, len(who))], 1):
                mark = np.zeros(n, bool)
                mark[idx[low[kind[low] == k]]] = True
                face_err[kfaces[mark[ktrial]]] = kerr[mark[ktrial]]
            take = np.zeros(len(nodes), bool)
            take[cn[low]] = True
            self.step[nodes[~take]] *= 0.5
            moves += int(take.sum())
        return moves


def optimize_positions(mesh: GradientMesh, image, rounds: int = DEFAULT_ROUNDS, *,
                       sweeps: int = DEFAULT_SWEEPS, step: float = DEFAULT_STEP,
                       gap: float = GAP, budget: float = DEFAULT_BUDGET, reg: float = DEFAULT_REG,
                       smooth_sigma: float = DEFAULT_SMOOTH_SIGMA,
                       callback: Callable[[Round], None] | None = None,
                       progress: bool = False, pins: Pins | None = None) -> GradientMesh:
    """Move a mesh's nodes to lower its error against an image, refitting node data.

    Parameters
    ----------
    mesh : GradientMesh
        A valid ``"cmv"`` mesh over the image (usually fitted or refitted).
    image : ndarray, float, shape (mesh.height, mesh.width, mesh.n_channels)
        The image, finite values (float32 is scored as is, others as float64).
    rounds : int, optional
        Rounds of node moves, each followed by a refit (>= 0; 0 returns a copy);
        fewer if a round moves no node or gains too little to pay for a refit.
    sweeps : int, optional
        Passes over all nodes per round (>= 1).
    step : float, optional
        First trial step of each node, as a fraction (> 0) of the square root of
        its smallest incident face's area.
    gap : float, optional
        Least distance in pixels (> 0) between a moved edge and the other
        edges of its face.
    budget : float, optional
        Work (> 0) of one trial sweep, in renders of the image (at least
        that of rendering a 724 x 724 quad mesh, twice that on images of at
        most 362 x 362 pixels, see ``_min_work``): each round moves the
        nodes with the most star error per unit of scoring work that fit in
        it.  ``inf`` moves every node.
    reg, smooth_sigma : float, optional
        The refits' weights, as for :func:`gradmesh.fit.fit_mesh`.
    callback : callable, optional
        Called with a :class:`Round` after every accepted round.
    progress : bool, optional
        Show a progress bar over the rounds.
    pins : gradmesh.fit.Pins, optional
        Nodes that stay where they are with exactly these data (the refits
        fit the others around them).

    Returns
    -------
    GradientMesh
        Same topology; interior nodes moved, border nodes moved along their
        border, corners in place, colours and gradients refitted (unless the
        last round's refit did not lower the error: then they are those of
        the round before; a copy of ``mesh`` if no node moved).  Its error
        is at most the input mesh's.

    Raises
    ------
    ValueError
        For an invalid or non-CMV mesh, an image of the wrong shape or with
        non-finite values, or bad options.
    """
    img = _cmv_mesh_image(mesh, image, "optimize_positions")
    if mesh.is_torn:
        raise ValueError("optimize_positions works on a mesh without torn edges; optimise "
                         "first, then choose the tears")
    rounds = _checks.integer(rounds, "rounds", 0)
    sweeps = _checks.integer(sweeps, "sweeps", 1)
    step = _checks.real(step, "step", 0, lo_open=True)
    gap = _checks.real(gap, "gap", 0, lo_open=True)
    if not (isinstance(budget, numbers.Real) and not isinstance(budget, bool) and budget > 0):
        raise ValueError(f"budget must be a number > 0, got {budget!r}")
    best = mesh.copy()
    if rounds == 0:
        return best
    opt = _Optimizer(best, img, step, gap, None if pins is None else pins.mask(best))
    face_err = opt.errors(best)
    error = float(face_err.sum())
    refits = _Refits(img, *_check_weights(reg, smooth_sigma), pins)
    bar = None
    if progress:
        bar = progress_bar(rounds, "optimize", "round")
    try:
        for r in range(rounds):
            t0 = time.perf_counter()
            error_before = error
            pos = best.positions.copy()
            colors = np.ascontiguousarray(best.colors)
            gradients = np.ascontiguousarray(best.gradients)
            work_err = face_err.copy()
            moves = 0
            opt.select(face_err, budget)
            for s in range(sweeps):
                start = work_err.sum()
                moves += opt.sweep(pos, colors, gradients, work_err, r * sweeps + s)
                if start - work_err.sum() < _MIN_GAIN / sweeps * error:
                    break  # the next sweep would gain even less
            if moves == 0:
                break
            # Every move lowered its star's error, so the moved mesh with the
            # node data as they were is better, by exactly this much.
            moved = best.copy()
            moved.positions = pos
            moved_error = float(work_err.sum())
            last = error - moved_error < _MIN_GAIN * error
            best, face_err, error = moved, work_err, moved_error
            if not last:
                # The refit's face errors come from its normal equations; a
                # render only where they are too small to be resolved so.
                trial, trial_err = refits(moved)  # validates
                unsure = np.flatnonzero(np.isnan(trial_err))
                if len(unsure):
                    trial_err[unsure] = opt.errors(trial, unsure)
                if trial_err.sum() < moved_error:
                    best, face_err, error = trial, trial_err, float(trial_err.sum())
            # Nodes that stopped get another, smaller chance on the new data.
            opt.step = np.maximum(opt.step, np.minimum(opt.first_step, 4 * MIN_STEP))
            if bar is not None:
                bar.update(1)
            if callback is not None:
                callback(Round(r + 1, best, math.sqrt(error / img.size), moves,
                               time.perf_counter() - t0, math.sqrt(error_before / img.size)))
            if last:
                break
    finally:
        if bar is not None:
            bar.close()
    return best
