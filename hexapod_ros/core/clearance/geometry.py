"""The yokes of a U-joint: parametric dimensions, their closed triangle mesh, the moving yoke's rotation (paper,
Joint Kinematics / figure 3).

Each of the 12 U-joints is two steel yokes (forks milled from 2.5 inch = 63.5 mm rod) joined by a cross.
:class:`YokeGeometry` holds the parametric yoke dimensions (:data:`DEFAULT_YOKE` are the project's choice: the paper
gives no yoke dimensions) and :func:`yoke_mesh` turns them into a small closed triangle mesh (the union of the three
convex pieces of :func:`yoke_parts`: floor and two arms).

Joint frame and angle convention (the kinematics module computes the angles, see
:func:`hexapod_ros.core.kinematics.ujoint_angles`): the origin is the cross centre. The fixed yoke (bolted to the base
plate or to the platform) has its first revolute axis ``u`` = local x and its fork arms rising along +z, holding the
cross at the +-x ends. The cross turns by ``alpha`` about x. The moving yoke (on the actuator) holds the cross at the
ends of the second axis ``v`` = Rx(alpha) y and turns by ``beta`` about ``v``. At alpha = beta = 0 the actuator is
along +z and the moving yoke's fork points down (-z) at the cross from above, turned 90 degrees about z relative to
the fixed yoke. The moving yoke's orientation is therefore ``Rx(alpha) Ry(beta) R0`` with ``R0`` mapping the yoke's
own (x, y, z) to (y, x, -z), see :func:`moving_yoke_rotation`.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

__all__ = ["DEFAULT_YOKE", "TABLE_FORMAT", "YokeGeometry", "as_geometry", "yoke_parts", "yoke_mesh",
           "moving_yoke_rotation", "moving_yoke_quaternions"]

# The project's choice of yoke dimensions (metres): the paper (Joint Kinematics / figure 3) gives no yoke dimensions,
# only that the yokes are milled from 2.5 inch (63.5 mm) steel rod. These values are physically plausible for such a
# yoke on a roller-bearing cross of about the size of a Yamaha ATV-202 U-joint (the arms, 22 mm wide and 9 mm thick
# around the bearing cups, fit inside the rod section; 66 mm from floor to arm tip) and are chosen so
# that the two yokes of a joint keep more than 5 mm apart while both angles stay within 40 degrees (12.7 mm at zero,
# 6.6 mm at worst within 40 degrees) and touch only at large angles: first contact at about 57 degrees about both
# axes, where the tip of one yoke's arm swings into the other yoke's floor; about one axis alone they never touch.
DEFAULT_YOKE: dict[str, float | int] = {
    "rod_diameter": 0.0635,  # [paper] 2.5 inch rod the yokes are milled from
    "base_thickness": 0.016,  # solid floor of the fork, below the slot
    "pin_height": 0.034,  # slot bottom (inner face of the floor) to the cross centre
    "gap": 0.040,  # inner distance between the two arms: the span of the cross body
    "arm_thickness": 0.009,  # each arm, along the pin axis (outer faces 58 mm apart, inside the rod)
    "arm_width": 0.022,  # each arm, across the pin axis; the arm tip is rounded with half this radius
    "chamfer": 0.003,  # 45 degree chamfer on the rim of the floor's inner face (0: sharp edge)
    "n_sides": 20,  # mesh: sides of the polygon that approximates the rod section (even)
    "tip_segments": 6,  # mesh: segments of the rounded arm tip
}

#: Version of the table file layout and of the mesh construction; part of the cache key.
TABLE_FORMAT = 1

_FLOAT_KEYS = ("rod_diameter", "base_thickness", "pin_height", "gap", "arm_thickness", "arm_width", "chamfer")
_INT_KEYS = ("n_sides", "tip_segments")


def _bad(where: str, key: str, msg: str) -> ValueError:
    return ValueError(f"{where}: {key}: {msg}")


def _check(values: Mapping[str, Any], where: str) -> dict[str, float | int]:
    """Validate a complete set of yoke dimensions; returns them as floats/ints. Errors name ``where`` and the key."""
    out: dict[str, float | int] = {}
    for key in _FLOAT_KEYS:
        v = values[key]
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise _bad(where, key, f"expected a number (metres), got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise _bad(where, key, f"expected a finite number, got {v!r}")
        if key == "chamfer":
            if v < 0:
                raise _bad(where, key, f"expected a number >= 0, got {v!r}")
        elif v <= 0:
            raise _bad(where, key, f"expected a number > 0, got {v!r}")
        out[key] = v
    for key in _INT_KEYS:
        v = values[key]
        if (isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating))
                or not math.isfinite(v) or v != int(v)):
            raise _bad(where, key, f"expected an integer, got {v!r}")
        out[key] = int(v)
    d, t, h, g = out["rod_diameter"], out["base_thickness"], out["pin_height"], out["gap"]
    at, aw, c = out["arm_thickness"], out["arm_width"], out["chamfer"]
    r = d / 2.0
    if d > 0.5:
        raise _bad(where, "rod_diameter", f"{d} m is not a yoke size (metres expected)")
    if g >= d:
        raise _bad(where, "gap", f"the gap between the arms ({g}) must be smaller than rod_diameter ({d})")
    if aw >= g:
        raise _bad(where, "arm_width", f"must be smaller than gap ({g}), or the arms of the two yokes overlap at "
                   "zero angles")
    if (g / 2.0 + at) ** 2 + (aw / 2.0) ** 2 > r ** 2 * (1.0 + 1e-9):
        raise _bad(where, "arm_thickness", f"the arms (gap/2 + arm_thickness = {g / 2 + at:.6g}, arm_width/2 = "
                   f"{aw / 2:.6g}) do not fit inside the rod section of radius {r:.6g}")
    if h <= aw / 2.0:
        raise _bad(where, "pin_height", f"must exceed arm_width/2 ({aw / 2:.6g}), or the rounded arm tips reach "
                   "the other yoke's floor at zero angles")
    if c >= t or c >= r / 4.0:  # an edge break, not a cone
        raise _bad(where, "chamfer", f"{c} is too large (must be smaller than base_thickness {t} and than "
                   f"rod_diameter/8 {r / 4:.6g})")
    if out["n_sides"] < 8 or out["n_sides"] % 2:
        raise _bad(where, "n_sides", f"expected an even integer >= 8, got {out['n_sides']}")
    if not 1 <= out["tip_segments"] <= 32:
        raise _bad(where, "tip_segments", f"expected an integer in 1..32, got {out['tip_segments']}")
    return out


@dataclass(frozen=True)
class YokeGeometry:
    """Parametric dimensions of one U-joint yoke, metres (paper, Joint Kinematics / figure 3).

    Both yokes of a joint are identical. In the yoke's own frame the cross centre is the origin, the pin axis is x
    and the fork opens towards +z: the floor is a prism of the rod section from ``z = -(pin_height +
    base_thickness)`` to ``z = -pin_height``; the two arms occupy ``gap/2 <= |x| <= gap/2 + arm_thickness``,
    ``|y| <= arm_width/2`` and rise from the floor to a tip rounded about the pin axis with radius ``arm_width/2``.

    Attributes
    ----------
    rod_diameter : float
        Diameter of the rod the yoke is milled from (63.5 mm in the paper).
    base_thickness : float
        Thickness of the solid floor below the slot.
    pin_height : float
        Distance from the floor's inner face (the slot bottom) to the cross centre.
    gap : float
        Inner distance between the two arms (the span of the cross body); smaller than ``rod_diameter``.
    arm_thickness : float
        Thickness of each arm along the pin axis.
    arm_width : float
        Width of each arm across the pin axis; its tip is a half-cylinder of radius ``arm_width/2`` about the pin.
    chamfer : float
        Size of a 45 degree chamfer on the rim of the floor's inner face; 0 for a sharp edge.
    n_sides : int
        Sides of the polygon that stands for the round rod section in the mesh (even, >= 8). The polygon is
        circumscribed, so the mesh never has less material than the real yoke and the clearance errs on the safe side.
    tip_segments : int
        Segments of the (circumscribed) polygon that stands for each rounded arm tip.
    """

    rod_diameter: float = DEFAULT_YOKE["rod_diameter"]
    base_thickness: float = DEFAULT_YOKE["base_thickness"]
    pin_height: float = DEFAULT_YOKE["pin_height"]
    gap: float = DEFAULT_YOKE["gap"]
    arm_thickness: float = DEFAULT_YOKE["arm_thickness"]
    arm_width: float = DEFAULT_YOKE["arm_width"]
    chamfer: float = DEFAULT_YOKE["chamfer"]
    n_sides: int = DEFAULT_YOKE["n_sides"]
    tip_segments: int = DEFAULT_YOKE["tip_segments"]

    def __post_init__(self):
        checked = _check(dataclasses.asdict(self), "YokeGeometry")
        for k, v in checked.items():  # normalise the types (e.g. 20.0 -> 20, numpy scalars -> float)
            object.__setattr__(self, k, v)

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any] | None = None, where: str = "yoke") -> "YokeGeometry":
        """Build from a mapping (e.g. the ``yoke`` section of ``config/hexapod.yaml``), validated.

        Keys that are missing take their value from :data:`DEFAULT_YOKE`.

        Parameters
        ----------
        d : mapping, optional
            Dimension name -> value (metres; ``n_sides`` and ``tip_segments`` are integers).
        where : str
            Prefix of error messages, e.g. ``"config/hexapod.yaml: hexapod.yoke"``.

        Raises
        ------
        ValueError
            ``"<where>: <key>: <reason>"`` for an unknown key, a value that is not a positive finite number, or
            dimensions that do not make a yoke (gap not smaller than the rod diameter, arms outside the rod, ...).
        """
        d = {} if d is None else d
        if not isinstance(d, Mapping):
            raise ValueError(f"{where}: expected a mapping of yoke dimensions, got {type(d).__name__}")
        for key in d:
            if key not in DEFAULT_YOKE:
                raise _bad(where, str(key), f"unknown yoke dimension (known: {', '.join(DEFAULT_YOKE)})")
        merged = {**DEFAULT_YOKE, **{k: v for k, v in d.items() if v is not None}}
        return cls(**_check(merged, where))

    def as_dict(self) -> dict[str, float | int]:
        """The dimensions as a plain dict (the keys of :data:`DEFAULT_YOKE`)."""
        return dataclasses.asdict(self)

    def key(self, step_deg: float = 0.1, max_deg: float = 90.0) -> str:
        """Cache key: a short sha256 hex of the canonical dimensions, the grid and :data:`TABLE_FORMAT`.

        Floats are written with 12 significant digits, so equal dimensions from different sources (YAML, code)
        give the same key.
        """
        canon = {k: (f"{v:.12g}" if isinstance(v, float) else int(v)) for k, v in sorted(self.as_dict().items())}
        canon["step_deg"] = f"{float(step_deg):.12g}"
        canon["max_deg"] = f"{float(max_deg):.12g}"
        canon["format"] = TABLE_FORMAT
        blob = json.dumps(canon, sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


def as_geometry(geom: YokeGeometry | Mapping[str, Any] | None) -> YokeGeometry:
    if geom is None:
        return YokeGeometry()
    if isinstance(geom, YokeGeometry):
        return geom
    return YokeGeometry.from_mapping(geom)


# ----------------------------------------------------------------------------------------------------------- mesh
def _prism(rings: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Closed mesh of a convex solid given as a stack of k-gon rings (each (k, 3), consistently ordered)."""
    k = len(rings[0])
    verts = np.concatenate(rings, axis=0)
    tris = []
    for j in range(len(rings) - 1):  # side bands
        a, b = j * k, (j + 1) * k
        for i in range(k):
            i2 = (i + 1) % k
            tris.append((a + i, a + i2, b + i2))
            tris.append((a + i, b + i2, b + i))
    last = (len(rings) - 1) * k
    for i in range(1, k - 1):  # caps as fans (the rings are convex)
        tris.append((0, i + 1, i))
        tris.append((last, last + i, last + i + 1))
    return verts, np.asarray(tris, dtype=np.int32)


def _polygon(radius: float, n: int) -> np.ndarray:
    """Regular n-gon circumscribing a circle of ``radius``; vertices at pi/n + 2 pi k/n, mirror-symmetric in x and y
    for even n."""
    ang = np.pi / n + 2.0 * np.pi * np.arange(n) / n
    rv = radius / np.cos(np.pi / n)
    return np.stack([rv * np.cos(ang), rv * np.sin(ang)], axis=1)


def yoke_parts(geom: YokeGeometry | Mapping[str, Any] | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """The three closed convex pieces of one yoke, each ``(vertices (n, 3), triangles (m, 3))``: floor, +x arm,
    -x arm (frame and shapes as in :func:`yoke_mesh`, which is their union)."""
    g = as_geometry(geom)
    r = g.rod_diameter / 2.0
    h, t, c = g.pin_height, g.base_thickness, g.chamfer
    poly = _polygon(r, g.n_sides)

    def ring(p2, z):
        return np.column_stack([p2, np.full(len(p2), z)])

    rings = [ring(poly, -(h + t))]
    if c > 0:
        rings.append(ring(poly, -(h + c)))
        rings.append(ring(_polygon(r - c, g.n_sides), -h))
    else:
        rings.append(ring(poly, -h))
    parts = [_prism(rings)]

    # Arm profile in (y, z): rectangle from inside the floor up to the pin axis, then the rounded tip (a polygon
    # circumscribing the half circle of radius w/2 about the pin axis), counter-clockwise seen from +x.
    w2 = g.arm_width / 2.0
    n = g.tip_segments
    # Tangent lines at angles k pi / n (k = 0..n, the first and last are the arm's flat sides y = +-w2); the
    # polygon's vertices are where neighbouring tangents meet.
    phi = (np.arange(n) + 0.5) * np.pi / n
    rt = w2 / np.cos(np.pi / (2 * n))
    tip = [(rt * np.cos(p), rt * np.sin(p)) for p in phi]
    z0 = -(h + 0.5 * (c + t))  # root inside the floor, below the chamfer
    profile = np.array([(-w2, z0), (w2, z0)] + tip)  # (y, z)
    for sign in (1.0, -1.0):
        x_in, x_out = sign * g.gap / 2.0, sign * (g.gap / 2.0 + g.arm_thickness)
        rings_arm = [np.column_stack([np.full(len(profile), x), profile]) for x in (x_in, x_out)]
        parts.append(_prism(rings_arm))
    return [(v.astype(np.float64), t.astype(np.int32)) for v, t in parts]


def yoke_mesh(geom: YokeGeometry | Mapping[str, Any] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Closed triangle mesh of one yoke in its own frame (paper, Joint Kinematics / figure 3).

    The frame: origin at the cross centre, pin axis x, fork opening towards +z (the fixed yoke as placed in the
    joint frame). The mesh is the union of three closed convex pieces (:func:`yoke_parts`): the floor (a prism of
    the circumscribed ``n_sides``-gon of the rod section, with the optional chamfer on the rim of its inner face)
    and two arms (prisms along x of a profile in the y-z plane: a rectangle from inside the floor up to the pin axis
    and a circumscribed half-polygon of radius ``arm_width/2`` about the pin). The arms start inside the floor, so
    the pieces overlap (harmless for distance queries). The moving yoke is the same mesh turned by
    :func:`moving_yoke_rotation`.

    Returns
    -------
    vertices : ndarray, shape (n, 3), float64
        Metres.
    triangles : ndarray, shape (m, 3), int32
        Vertex indices; 172 triangles with the default resolution.
    """
    verts, tris, off = [], [], 0
    for v, tr in yoke_parts(geom):
        verts.append(v)
        tris.append(tr + off)
        off += len(v)
    return np.concatenate(verts).astype(np.float64), np.concatenate(tris).astype(np.int32)


# ----------------------------------------------------------------------------------------------------- rotations
_R0 = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # yoke (x, y, z) -> joint (y, x, -z)
_Q0 = np.array([0.0, math.sqrt(0.5), math.sqrt(0.5), 0.0])  # R0 as (w, x, y, z): half turn about (1, 1, 0)/sqrt 2


def moving_yoke_rotation(alpha, beta) -> np.ndarray:
    """Orientation of the moving yoke in the joint frame: ``Rx(alpha) Ry(beta) R0``, shape (..., 3, 3).

    ``R0`` maps the yoke's own axes (x, y, z) to (y, x, -z): the fork points down at the cross, its pin axis along
    y (the second U-joint axis v at alpha = 0).
    """
    a = np.asarray(alpha, dtype=float)
    b = np.asarray(beta, dtype=float)
    a, b = np.broadcast_arrays(a, b)
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    zero, one = np.zeros_like(a), np.ones_like(a)
    rx = np.stack([one, zero, zero, zero, ca, -sa, zero, sa, ca], -1).reshape(a.shape + (3, 3))
    ry = np.stack([cb, zero, sb, zero, one, zero, -sb, zero, cb], -1).reshape(a.shape + (3, 3))
    return rx @ ry @ _R0


def moving_yoke_quaternions(alpha: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """Quaternions (w, x, y, z) of :func:`moving_yoke_rotation`, vectorised: q = qx(alpha) qy(beta) q0."""
    a = np.asarray(alpha, dtype=float) / 2.0
    b = np.asarray(beta, dtype=float) / 2.0
    a, b = np.broadcast_arrays(a, b)
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    # qx qy = (ca cb, sa cb, ca sb, sa sb)
    w1, x1, y1, z1 = ca * cb, sa * cb, ca * sb, sa * sb
    w2, x2, y2, z2 = _Q0
    return np.stack([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ], axis=-1)

