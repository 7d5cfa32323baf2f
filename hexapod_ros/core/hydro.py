"""Panel-code hydrodynamics of the payload: frequency-dependent added mass and radiation damping, with capytaine.

The set-up YAML of the contract (``/work/shared/CONTRACT.md``, "The set-up YAML") may carry a prediction to compare
the identification with::

    hydrodynamics: {source: "...", frequencies_hz: [F], added_mass: [F x 6 x 6], damping: [F x 6 x 6]}

about ``motion_datum``, in ``motion_datum`` axes, rows and columns ``x y z roll pitch yaw``, full 6 x 6 blocks, and
"between the given frequencies, interpolate linearly". ``hydrodynamics: null`` means no prediction is given: the tools
may compute one with capytaine from a geometry they are told about, and say so. This module is that computation.

The paper (``reference/hexapod-paper.md``, "Hexapod verification") compared its wet tests with the NEMOH panel code
for the vertical truncated cylinder (21.59 cm diameter, 60.96 cm long, capped at both ends) with its top 17.5 cm below
the free surface, in the IIHR towing tank (3 m x 3 m x 100 m). capytaine is the Python successor of NEMOH (same
Delhommeau Green function); it solves the linear potential-flow radiation problems of the six rigid-body DOFs.

Contents:

- :class:`Hydrodynamics`: the prediction (frequencies, A(f), B(f), source, optional A(inf)), linear interpolation
  (:meth:`Hydrodynamics.at`), the contract's mapping (:meth:`~Hydrodynamics.to_setup_dict`,
  :meth:`~Hydrodynamics.from_setup_dict`) and the rigid change of reference point (:meth:`~Hydrodynamics.moved`).
- :func:`vertical_cylinder`: capytaine for a submerged, closed vertical cylinder.

The ``.npz`` disk cache of :func:`vertical_cylinder` and the set-up YAML's ``geometry`` key turned into a prediction
(``cached_vertical_cylinder``, ``from_geometry``, ``from_setup``) are in :mod:`hexapod_ros.io.hydro_file`.

numpy and capytaine only (capytaine is imported when a computation is asked for); never rclpy, no files.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from hexapod_ros.contract import DOFS

__all__ = ["Hydrodynamics", "vertical_cylinder", "cylinder_resolution", "check_cylinder", "PAPER_FREQUENCIES_HZ",
           "HYDRO_DOFS", "DEFAULT_PANEL_SIZE"]

#: Rows and columns of every 6 x 6 block (the contract's order).
HYDRO_DOFS = DOFS
_CPT_DOFS = ("Surge", "Sway", "Heave", "Roll", "Pitch", "Yaw")  # capytaine's names of the same DOFs

#: The paper's band: 40 lines 0.4 .. 2.35 Hz at 0.05 Hz (T0 = 20 s, harmonics 8 .. 47).
PAPER_FREQUENCIES_HZ = tuple(round(k * 0.05, 10) for k in range(8, 48))

#: Target panel edge, m: about 1,500 panels on the paper's cylinder (the shared notes: ~2,000 panels take seconds).
DEFAULT_PANEL_SIZE = 0.02

# ------------------------------------------------------------------------------------------------ the result
@dataclass(frozen=True, eq=False)
class Hydrodynamics:
    """A hydrodynamic prediction about the motion datum, in motion-datum axes (contract, ``hydrodynamics``).

    Attributes
    ----------
    frequencies_hz : (F,) strictly increasing, Hz
    added_mass : (F, 6, 6) kg, kg m, kg m^2 (element [i][j]: force channel i per acceleration of DOF j)
    damping : (F, 6, 6) N s/m, N s, N m s (radiation damping, same layout)
    source : str, what computed it (said with every result, as the contract asks)
    added_mass_inf : (6, 6) or None, the infinite-frequency added mass (for a radiation impulse response)
    """

    frequencies_hz: np.ndarray
    added_mass: np.ndarray
    damping: np.ndarray
    source: str = ""
    added_mass_inf: np.ndarray | None = None

    def __post_init__(self):
        f = np.array(self.frequencies_hz, dtype=float).reshape(-1) if np.ndim(self.frequencies_hz) <= 1 else None
        if f is None or f.size == 0:
            raise ValueError(f"frequencies_hz: expected a non-empty list of frequencies, got shape "
                             f"{np.shape(self.frequencies_hz)}")
        if not np.all(np.isfinite(f)) or np.any(f < 0) or np.any(np.diff(f) <= 0):
            raise ValueError("frequencies_hz: expected finite frequencies >= 0 in strictly increasing order")
        arrays = {}
        for key in ("added_mass", "damping"):
            a = np.array(getattr(self, key), dtype=float)
            if a.shape != (f.size, 6, 6):
                raise ValueError(f"{key}: expected {f.size} x 6 x 6 values (one 6 x 6 block per frequency), "
                                 f"got shape {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{key}: expected finite numbers")
            arrays[key] = a
        inf = None
        if self.added_mass_inf is not None:
            inf = np.array(self.added_mass_inf, dtype=float)
            if inf.shape != (6, 6) or not np.all(np.isfinite(inf)):
                raise ValueError(f"added_mass_inf: expected 6 x 6 finite numbers, got shape {inf.shape}")
            inf.setflags(write=False)
        if not isinstance(self.source, str):
            raise ValueError(f"source: expected a string, got {self.source!r}")
        for a in (f, *arrays.values()):
            a.setflags(write=False)
        object.__setattr__(self, "frequencies_hz", f)
        object.__setattr__(self, "added_mass", arrays["added_mass"])
        object.__setattr__(self, "damping", arrays["damping"])
        object.__setattr__(self, "added_mass_inf", inf)

    # --------------------------------------------------------------------------------------------- queries
    def at(self, f_hz) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) at ``f_hz`` (any shape S) as arrays (*S, 6, 6).

        Linear interpolation between the given frequencies (the contract: "between the given frequencies,
        interpolate linearly"); outside the range the end blocks are held constant (no extrapolation).
        """
        f = np.asarray(f_hz, dtype=float)
        fr = self.frequencies_hz
        if fr.size == 1:
            shape = f.shape + (6, 6)
            return np.broadcast_to(self.added_mass[0], shape).copy(), np.broadcast_to(self.damping[0], shape).copy()
        fc = np.clip(f, fr[0], fr[-1])
        i = np.clip(np.searchsorted(fr, fc, side="right") - 1, 0, fr.size - 2)
        w = ((fc - fr[i]) / (fr[i + 1] - fr[i]))[..., None, None]
        A = (1.0 - w) * self.added_mass[i] + w * self.added_mass[i + 1]
        B = (1.0 - w) * self.damping[i] + w * self.damping[i + 1]
        return A, B

    def moved(self, offset) -> "Hydrodynamics":
        """The same prediction about the point ``datum + offset`` (same axes), by the rigid-body rule.

        With velocities (u_P, w) about P and (u_Q, w) about Q = P + d, u_P = u_Q + d x w, i.e. q_P = T q_Q with
        T = [[I, [d]x], [0, I]]; the generalised forces transform with T^T, so A_Q = T^T A_P T and B_Q = T^T B_P T.
        """
        d = np.asarray(offset, dtype=float).reshape(3)
        T = np.eye(6)
        T[:3, 3:] = _skew(d)
        tr = lambda M: T.T @ M @ T  # noqa: E731
        inf = None if self.added_mass_inf is None else tr(self.added_mass_inf)
        src = self.source if not np.any(d) else f"{self.source}; moved by {d.tolist()} m (rigid-body rule)"
        return Hydrodynamics(self.frequencies_hz, tr(self.added_mass), tr(self.damping), src, inf)

    # ------------------------------------------------------------------------------------------- contract I/O
    def to_setup_dict(self) -> dict[str, Any]:
        """The contract's ``hydrodynamics`` mapping, plain lists (``added_mass_inf`` added, a project key, when
        known)."""
        d: dict[str, Any] = {
            "source": self.source,
            "frequencies_hz": [float(v) for v in self.frequencies_hz],
            "added_mass": self.added_mass.tolist(),
            "damping": self.damping.tolist(),
        }
        if self.added_mass_inf is not None:
            d["added_mass_inf"] = self.added_mass_inf.tolist()
        return d

    @classmethod
    def from_setup_dict(cls, d: Mapping[str, Any]) -> "Hydrodynamics":
        """From the contract's ``hydrodynamics`` mapping; a ValueError names the key that is wrong."""
        if not isinstance(d, Mapping):
            raise ValueError(f"hydrodynamics: expected a mapping, got {type(d).__name__}")
        for key in ("frequencies_hz", "added_mass", "damping"):
            if d.get(key) is None:
                raise ValueError(f"hydrodynamics.{key}: missing (required)")
        try:
            freqs = np.asarray(d["frequencies_hz"], dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"hydrodynamics.frequencies_hz: expected a list of numbers ({exc})") from exc
        if freqs.ndim != 1:
            raise ValueError(f"hydrodynamics.frequencies_hz: expected a flat list, got shape {freqs.shape}")
        arrays = {}
        for key in ("added_mass", "damping"):
            try:
                a = np.asarray(d[key], dtype=float)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"hydrodynamics.{key}: expected {freqs.size} x 6 x 6 numbers ({exc})") from exc
            if a.shape != (freqs.size, 6, 6):
                raise ValueError(f"hydrodynamics.{key}: expected {freqs.size} x 6 x 6 values, got shape {a.shape}")
            arrays[key] = a
        inf = d.get("added_mass_inf")
        if inf is not None:
            try:
                inf = np.asarray(inf, dtype=float)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"hydrodynamics.added_mass_inf: expected 6 x 6 numbers ({exc})") from exc
            if inf.shape != (6, 6):
                raise ValueError(f"hydrodynamics.added_mass_inf: expected 6 x 6 values, got shape {inf.shape}")
        source = d.get("source", "")
        if not isinstance(source, str):
            raise ValueError(f"hydrodynamics.source: expected a string, got {source!r}")
        try:
            return cls(freqs, arrays["added_mass"], arrays["damping"], source, inf)
        except ValueError as exc:
            raise ValueError(f"hydrodynamics.{exc}") from exc


def _skew(d) -> np.ndarray:
    """[d]x with [d]x v = d x v."""
    x, y, z = d
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


# ---------------------------------------------------------------------------------------------- capytaine
def cylinder_resolution(diameter: float, length: float, panel_size: float) -> tuple[int, int, int]:
    """capytaine's (nr, ntheta, nz) for panels of about ``panel_size`` (m) on a capped vertical cylinder.

    Panels: 2 * nr * ntheta on the two end disks plus nz * ntheta on the side. ntheta is even and at least 8.
    """
    if not (panel_size > 0 and math.isfinite(panel_size)):
        raise ValueError(f"panel_size: expected a finite number > 0, got {panel_size!r}")
    r = diameter / 2.0
    nr = max(1, math.ceil(r / panel_size))
    ntheta = max(8, 2 * math.ceil(math.pi * r / panel_size))
    nz = max(1, math.ceil(length / panel_size))
    return nr, ntheta, nz


def check_cylinder(diameter, length, top_depth, datum_below_top, density, gravity, water_depth, frequencies_hz):
    """The parameters of :func:`vertical_cylinder` checked (a ValueError names the one that is wrong); returns the
    frequencies as a flat float array."""
    for name, v in (("diameter", diameter), ("length", length), ("density", density), ("gravity", gravity)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{name}: expected a finite number > 0, got {v!r}")
    if not (math.isfinite(top_depth) and top_depth > 0):
        raise ValueError(f"top_depth: the cylinder's top must be below the free surface (top_depth > 0), got "
                         f"{top_depth!r}: a body that pierces the free surface is not handled here")
    if not math.isfinite(datum_below_top):
        raise ValueError(f"datum_below_top: expected a finite number, got {datum_below_top!r}")
    if water_depth is not None:
        if not (math.isfinite(water_depth) and water_depth > 0):
            raise ValueError(f"water_depth: expected a finite number > 0 (or None for infinite depth), got "
                             f"{water_depth!r}")
        if top_depth + length >= water_depth:
            raise ValueError(f"water_depth: the cylinder's bottom ({top_depth + length:g} m deep) must be above the "
                             f"sea bottom ({water_depth:g} m)")
    f = np.asarray(frequencies_hz, dtype=float).reshape(-1)
    if f.size == 0 or not np.all(np.isfinite(f)) or np.any(f <= 0) or np.any(np.diff(f) <= 0):
        raise ValueError("frequencies_hz: expected finite frequencies > 0 in strictly increasing order")
    return f


def vertical_cylinder(diameter: float, length: float, top_depth: float, datum_below_top: float = 0.0,
                      frequencies_hz: Sequence[float] = PAPER_FREQUENCIES_HZ, density: float = 1000.0,
                      gravity: float = 9.80665, water_depth: float | None = None,
                      panel_size: float = DEFAULT_PANEL_SIZE) -> Hydrodynamics:
    """Added mass and radiation damping of a fully submerged, closed (capped) vertical cylinder, with capytaine.

    The paper's test body ("a vertical truncated cylinder ... capped at both ends", compared with NEMOH "for a
    truncated cylinder at the same depth beneath the free surface"). The six rigid-body radiation problems are solved
    at every frequency and at infinite frequency, with the rotations about the motion datum.

    Parameters
    ----------
    diameter, length : m
    top_depth : m, depth of the centre of the top face below the free surface (> 0: the body is submerged)
    datum_below_top : m, depth of the motion datum (rotation centre, on the cylinder's axis) below the top face's
        centre; 0 = the datum at the top (the paper's cg)
    frequencies_hz : Hz, > 0, increasing (default: the paper's 40 lines 0.4 .. 2.35 Hz)
    density : kg/m^3;  gravity : m/s^2
    water_depth : m below the free surface, or None for infinite depth (the IIHR tank: 3 m)
    panel_size : m, target panel edge (the default gives about 1,500 panels on the paper's cylinder)

    Returns
    -------
    Hydrodynamics about the datum, axes parallel to the tank's (z up), with ``added_mass_inf``.
    """
    f = check_cylinder(diameter, length, top_depth, datum_below_top, density, gravity, water_depth,
                        frequencies_hz)
    import capytaine as cpt  # heavy (seconds to import) and only needed to solve: imported on demand

    res = cylinder_resolution(diameter, length, panel_size)
    # capytaine: free surface at z = 0, z up. The axis is x = y = 0, so the mesh is rotation-symmetric about z and
    # capytaine's block-circulant solver applies (same result as the full mesh, several times faster).
    mesh = cpt.mesh_vertical_cylinder(length=float(length), radius=float(diameter) / 2.0,
                                      center=(0.0, 0.0, -float(top_depth) - float(length) / 2.0),
                                      resolution=res, axial_symmetry=True, name="vertical_cylinder")
    datum = (0.0, 0.0, -float(top_depth) - float(datum_below_top))
    body = cpt.FloatingBody(mesh=mesh, dofs=cpt.rigid_body_dofs(rotation_center=datum), name="vertical_cylinder")
    depth = np.inf if water_depth is None else float(water_depth)
    omegas = [2.0 * np.pi * float(v) for v in f] + [np.inf]
    problems = [cpt.RadiationProblem(body=body, radiating_dof=dof, omega=w, water_depth=depth, rho=float(density),
                                     g=float(gravity))
                for w in omegas for dof in _CPT_DOFS]
    # capytaine logs advice (e.g. "deep finite water depth ... use np.inf") as warnings for every batch; keep them
    # out of the operator's console while solving, errors still show.
    log = logging.getLogger("capytaine")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        results = cpt.BEMSolver().solve_all(problems, progress_bar=False)
    finally:
        log.setLevel(level)
    A = np.zeros((len(omegas), 6, 6))
    B = np.zeros((len(omegas), 6, 6))
    if len(results) != len(problems):
        raise RuntimeError(f"capytaine returned {len(results)} results for {len(problems)} problems")
    for n, r in enumerate(results):  # solve_all keeps the order of the problems
        k, j = divmod(n, 6)
        if r.radiating_dof != _CPT_DOFS[j] or not (float(r.omega) == omegas[k]
                                                    or math.isclose(float(r.omega), omegas[k])):
            raise RuntimeError(f"capytaine result {n} is for {r.radiating_dof} at omega={float(r.omega)}, expected "
                               f"{_CPT_DOFS[j]} at omega={omegas[k]}")
        am, bd = r.added_mass, r.radiation_damping
        for i, name in enumerate(_CPT_DOFS):
            A[k, i, j] = am[name]
            B[k, i, j] = bd[name]
    where = "infinite depth" if water_depth is None else f"water depth {float(water_depth):g} m"
    source = (f"capytaine {cpt.__version__} (linear potential flow, Delhommeau Green function): closed vertical "
              f"cylinder D={float(diameter):g} m L={float(length):g} m, top {float(top_depth):g} m below the free "
              f"surface, datum {float(datum_below_top):g} m below the top on the axis, {where}, "
              f"rho={float(density):g} kg/m^3, g={float(gravity):g} m/s^2, {mesh.nb_faces} panels")
    return Hydrodynamics(f, A[:-1], B[:-1], source, A[-1])
