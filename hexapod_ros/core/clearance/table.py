"""The yoke clearance table built with FCL: direct distance queries and the table over the grid (paper, Joint
Kinematics / figure 3).

The paper computes the minimum distance between the two yokes of a joint as a function of the joint's two rotation
angles on a grid (0 to 90 degrees about each axis in 0.1 degree steps) with FCL on meshes, and interpolates that table
at run time. :func:`clearance_direct` asks FCL (``fcl.distance`` on two ``BVHModel`` meshes) for the distance at given
angles; :func:`build_table` fills a :class:`~hexapod_ros.core.clearance.lookup.ClearanceTable` with the FCL distance
at every grid node (901 x 901 at the paper's 0.1 degree step, about 25 s on one core).
"""
from __future__ import annotations

import functools
import math
import sys
import time
from typing import Any, Mapping

import fcl
import numpy as np
from tqdm import tqdm

from hexapod_ros.core.clearance.geometry import YokeGeometry, as_geometry, moving_yoke_quaternions, yoke_mesh, yoke_parts
from hexapod_ros.core.clearance.lookup import ClearanceTable, grid_intervals

__all__ = ["clearance_direct", "build_table"]


# ------------------------------------------------------------------------------------------------------------ FCL
class _YokePair:
    """The FCL objects of one joint, built once; queries only change the moving yoke's transform.

    Each yoke is held twice, always as ``fcl.BVHModel`` triangle meshes (exact triangle-triangle distances):

    - ``fixed_mesh`` / ``moving_mesh``: the whole mesh of :func:`yoke_mesh`, one object per yoke
      (:func:`clearance_direct`);
    - ``fixed`` / ``moving``: the three closed convex pieces of :func:`yoke_parts` (floor, two arms) as separate
      objects, so that :func:`build_table` can skip piece pairs that provably are not the nearest. The minimum over
      the 3 x 3 pairs is the distance between the two whole meshes (the same triangle pairs are compared).

    ``fcl.Convex`` pieces (GJK) would be about twice as fast but are not used: with python-fcl 0.7 GJK stopped early
    at a few poses in a thousand and over-reported the distance by up to 0.2 mm, which is the unsafe direction.
    """

    def __init__(self, geom: YokeGeometry):
        self._fcl = fcl
        parts = yoke_parts(geom)
        self.fixed = [fcl.CollisionObject(self._model(v, t), fcl.Transform()) for v, t in parts]
        self.moving = [fcl.CollisionObject(self._model(v, t), fcl.Transform()) for v, t in parts]
        v, t = yoke_mesh(geom)
        self.fixed_mesh = fcl.CollisionObject(self._model(v, t), fcl.Transform())
        self.moving_mesh = fcl.CollisionObject(self._model(v, t), fcl.Transform())
        # Largest distance of a moving piece's points from the cross centre: turning the moving yoke by an angle h
        # about any axis through the centre moves those points by at most h times this (2 sin(h/2) <= h), so each
        # pair distance is Lipschitz in each joint angle with this constant.
        self.radius = [float(np.linalg.norm(v, axis=1).max()) for v, _ in parts]
        self.npieces = len(parts)
        self.request = fcl.DistanceRequest()

    def _model(self, v, t):
        m = self._fcl.BVHModel()
        m.beginModel(len(v), len(t))
        m.addSubModel(np.ascontiguousarray(v, dtype=np.float64), np.ascontiguousarray(t, dtype=np.int32))
        m.endModel()
        return m

    def distance_q(self, q: np.ndarray) -> float:
        """FCL distance of the whole meshes, moving yoke at quaternion ``q`` (w, x, y, z); 0.0 for contact."""
        fcl = self._fcl
        self.moving_mesh.setTransform(fcl.Transform(q))
        d = fcl.distance(self.fixed_mesh, self.moving_mesh, self.request, fcl.DistanceResult())
        return d if d > 0.0 else 0.0

    def piece_distances_q(self, q: np.ndarray) -> np.ndarray:
        """(3, 3) FCL distances [fixed piece, moving piece] at quaternion ``q`` (raw: 0 or below for contact)."""
        fcl = self._fcl
        tf = fcl.Transform(q)
        for m in self.moving:
            m.setTransform(tf)
        return np.array([[fcl.distance(f, m, self.request, fcl.DistanceResult()) for m in self.moving]
                         for f in self.fixed])


@functools.lru_cache(maxsize=8)
def _pair(geom: YokeGeometry) -> _YokePair:
    return _YokePair(geom)


def clearance_direct(geom: YokeGeometry | Mapping[str, Any] | None, alpha, beta):
    """Minimum distance between the two yokes of a U-joint at joint angles (alpha, beta), straight from FCL.

    (paper, Joint Kinematics / figure 3.) The distance is ``fcl.distance`` between two ``fcl.BVHModel`` objects of
    the mesh of :func:`yoke_mesh`, the moving one turned by :func:`moving_yoke_rotation`. FCL reports 0 (or a
    negative value for some shape types) for bodies in contact or interpenetrating; this function returns 0.0 for
    any contact or penetration, so the result is >= 0 and says nothing about penetration depth.

    Parameters
    ----------
    geom : YokeGeometry or mapping or None
        Yoke dimensions (None: :data:`DEFAULT_YOKE`).
    alpha, beta : float or array_like
        Joint angles in radians (broadcast together); meant for scalars or small arrays (each pair is one FCL query
        of a few hundred microseconds). Non-finite angles give NaN.

    Returns
    -------
    float or ndarray
        Metres; a Python float for scalar input, else an array of the broadcast shape.

    Notes
    -----
    The FCL objects are built once per geometry and shared (their transforms are changed in place), so this
    function and :func:`build_table` must not run in several threads at once.
    """
    pair = _pair(as_geometry(geom))
    a = np.asarray(alpha, dtype=float)
    b = np.asarray(beta, dtype=float)
    a, b = np.broadcast_arrays(a, b)
    q = moving_yoke_quaternions(a, b).reshape(-1, 4)
    ok = np.isfinite(a).ravel() & np.isfinite(b).ravel()
    out = np.full(len(q), np.nan)
    for i in np.flatnonzero(ok):
        out[i] = pair.distance_q(q[i])
    if a.ndim == 0:
        return float(out[0])
    return out.reshape(a.shape)


# Pruning margin (m) of build_table: a piece pair is skipped only if its lower bound exceeds the best distance found
# by more than this, so round-off in the bound can never change the minimum.
_PRUNE_MARGIN = 1e-9


def _row(pair: _YokePair, quats: np.ndarray, step_rad: float, out: np.ndarray,
         start: tuple[list[float], float] | None = None) -> tuple[int, tuple[list[float], float]]:
    """Fill ``out[k]`` with the clearance at ``quats[k]``, the nodes of one grid row (beta stepping by ``step_rad``).

    The value of a node is the exact minimum of the FCL distances over the 3 x 3 piece pairs, found with pruning:
    a pair's distance changes by at most ``radius[moving piece] * step_rad`` from one node to the next (the moving
    yoke turns by ``step_rad`` about an axis through the cross centre), so a pair whose last FCL distance, less that
    bound for every step since, still exceeds the best distance at the node cannot be the minimum and is not asked.
    Pairs are asked in order of their lower bound; a contact ends the node at once (clearance 0).

    ``start`` = (distances of the pairs at an earlier node, its distance in steps) seeds the bounds of the first node
    (None: ask every pair). Returns the number of FCL calls and the seed for the next row: the pair distances at
    this row's first node.
    """
    fcl = pair._fcl
    Transform, DistanceResult, distance, request = fcl.Transform, fcl.DistanceResult, fcl.distance, pair.request
    P = pair.npieces
    pairs = [(f, m) for f in range(P) for m in range(P)]
    npairs = len(pairs)
    fixed, moving = pair.fixed, pair.moving
    slope = [pair.radius[m] * step_rad for f, m in pairs]  # bound on a pair's change per step
    if start is None:
        known, age = [-math.inf] * npairs, [0.0] * npairs
    else:
        known, age = list(start[0]), [float(start[1])] * npairs
    calls = 0
    margin = _PRUNE_MARGIN
    seed = None
    for k in range(len(quats)):
        tf = Transform(quats[k])
        for mobj in moving:
            mobj.setTransform(tf)
        lb = [known[p] - slope[p] * age[p] for p in range(npairs)]
        best = math.inf
        for p in sorted(range(npairs), key=lb.__getitem__):
            if lb[p] > best + margin:
                break  # this and every later pair is provably farther than best
            f, m = pairs[p]
            d = distance(fixed[f], moving[m], request, DistanceResult())
            calls += 1
            known[p] = d
            age[p] = 0.0
            if d < best:
                best = d
                if best <= 0.0:
                    break  # contact: the clearance is 0 whatever the other pairs
        out[k] = best if best > 0.0 else 0.0
        if k == 0:
            # bounds valid at this node for the next row's first node; pairs not asked keep their (aged) bound
            seed = [known[p] - slope[p] * age[p] for p in range(npairs)]
        for p in range(npairs):
            age[p] += 1.0
    return calls, (seed if seed is not None else known, 0.0)


def build_table(geom: YokeGeometry | Mapping[str, Any] | None = None, step_deg: float = 0.1,
                max_deg: float = 90.0, progress: bool = True, use_symmetry: bool = True) -> ClearanceTable:
    """Compute the clearance table with FCL at every node of the grid (paper, Joint Kinematics / figure 3).

    The grid is ``alpha, beta = 0, step, ..., max_deg`` degrees (the paper: 0..90 in 0.1 degree steps, 901 x 901
    nodes). The two FCL objects are built once; the loop only sets the moving yoke's transform (a quaternion, from
    one vectorised numpy computation per grid row) and asks ``fcl.distance``.

    With ``use_symmetry`` (default) only the nodes with ``i_beta >= i_alpha`` are queried and the rest are mirrored,
    which halves the build. This is exact, not an approximation: the moving yoke's orientation is
    ``M = Rx(a) Ry(b) R0`` with the symmetric ``R0`` (maps (x, y, z) to (y, x, -z)); the fixed yoke seen from the
    moving one is ``M^T = R0 Ry(-b) Rx(-a) = Rx(-b) Ry(-a) R0`` (because ``R0 Ry R0 = Rx`` and ``R0 Rx R0 = Ry``),
    i.e. the moving-yoke pose for the angles (-b, -a). As both yokes are the same mesh and the distance between two
    rigid bodies does not depend on which one is moved, ``c(a, b) = c(-b, -a)``; with the mirror symmetry of the
    yoke in x and in y, ``c(-b, -a) = c(b, a)``. So every stored node is the FCL distance of that node's pose,
    up to floating-point rounding (tests check the mirrored nodes against direct queries).

    Parameters
    ----------
    geom : YokeGeometry or mapping or None
        Yoke dimensions (None: :data:`DEFAULT_YOKE`).
    step_deg, max_deg : float
        Grid step and extent, degrees; ``step_deg`` must divide ``max_deg``.
    progress : bool
        Show a tqdm progress bar on stderr.
    use_symmetry : bool
        Query only half the grid (see above). False queries every node.

    Returns
    -------
    ClearanceTable
    """
    g = as_geometry(geom)
    n = grid_intervals(step_deg, max_deg)
    pair = _pair(g)
    step_rad = math.radians(max_deg) / n  # the same grid as ClearanceTable.step_rad
    ang = np.arange(n + 1) * step_rad
    values = np.empty((n + 1, n + 1), dtype=np.float64)
    total = (n + 1) * (n + 2) // 2 if use_symmetry else (n + 1) ** 2
    bar = None
    if progress:
        bar = tqdm(total=total, desc=f"yoke clearance table {n + 1}x{n + 1}", unit="node", file=sys.stderr,
                   unit_scale=True, mininterval=0.5, leave=True)
    calls = 0
    seed = None
    t0 = time.perf_counter()
    try:
        for i in range(n + 1):
            j0 = i if use_symmetry else 0
            quats = moving_yoke_quaternions(np.full(n + 1 - j0, ang[i]), ang[j0:])
            # the row starts one step in alpha (and, on the half grid, one in beta) from the previous row's start
            start = None if seed is None else (seed[0], 2.0 if use_symmetry else 1.0)
            c, seed = _row(pair, quats, step_rad, values[i, j0:], start)
            calls += c
            if use_symmetry:
                values[i + 1:, i] = values[i, i + 1:]
            if bar is not None:
                bar.update(n + 1 - j0)
    finally:
        if bar is not None:
            bar.close()
    seconds = time.perf_counter() - t0
    table = ClearanceTable(values, step_deg, g.key(step_deg, max_deg), g.as_dict(), max_deg=max_deg,
                           build_seconds=seconds)
    table.built = True
    table.fcl_calls = calls
    return table
