"""The multisine design file ``design.json`` and the experiment trajectories ``experiment_<NN>.npz``.

``hexapod-multisine design`` writes both (see the README, "hexapod-multisine"). The design file is one JSON object:

``format``
    ``"hexapod_ros.multisine/1"`` (a reader refuses any other tag).
``spec``
    what was asked: ``dofs`` (excited DOFs, in input order), ``band_hz`` ``[f_min, f_max]``, ``resolution_hz``,
    ``sample_rate_hz``, ``periods``, ``realizations``, ``ramp_s``, ``spectrum`` (``flat_displacement``,
    ``flat_acceleration`` or ``weighted``), ``weights`` (one per excited line, or null), ``peak`` (DOF -> largest
    displacement over the realization's experiments, m or rad) and ``seed``.
``period_samples``, ``ramp_samples``, ``f0_hz``, ``excited_lines``, ``frequencies_hz``, ``n_u``, ``n_experiments``
    the grid: N samples a period, the ramp length in samples, f0 = sample_rate / N, the harmonic indices k of the
    excited lines and their frequencies k f0, the number of DOFs (= experiments per realization) and of experiments.
``amplitudes``
    DOF -> displacement amplitude (m or rad) at each excited line (the same in every experiment).
``free_phases``
    ``{"a": [M][n_u][F], "b": [M][n_u][F]}``: the free phases of the orthogonal structure of each realization,
    phase of DOF i in experiment e = a[i] + b[e] + 2 pi i e / n_u (see ``hexapod_ros.core.multisine``).
``optimisation``
    ``optimised`` (false for random phases), ``seconds``, ``history`` (per realization, the worst crest factor after
    each step of p) and ``worst_crest_factor`` ``{"displacement", "acceleration"}`` over the whole design.
``experiments``
    one entry per experiment in recording order (index = realization * n_u + experiment within it), each with
    ``experiment``, ``realization``, ``experiment_in_realization``, ``trajectory`` (the NPZ's file name next to the
    design file, or null when it was not written), ``n_samples``, ``duration_s``, ``design_json`` (the contract's
    ``design_json`` of the experiment, published on START: experiment, realization, sample_rate, period_samples,
    periods, ramp_in_s, ramp_out_s, excited_lines, dofs, plus experiment_in_realization, spectrum, amplitudes,
    phases and crest_factors per DOF) and ``safety`` (null when not checked, else ``passed``, ``message``,
    ``max_amplitude_scale`` (the largest amplitude scale that still passes), ``scale_capped`` (true when the search
    stopped at its upper bound, so the true scale is larger), ``failed`` (names of the failing constraints)).
``safety``
    null when not checked, else the campaign's summary: ``passed`` (every experiment), ``max_amplitude_scale`` (the
    smallest of the experiments'), ``clearance`` (whether the yoke clearance table was used), ``setup`` (the set-up
    file, or null), ``datum_in_platform``, ``payload_mass_kg``, ``hexapod_digest``, ``failed_experiments``.

A writer may add top-level keys (``hexapod-multisine`` adds ``spec_file`` and ``hexapod_config``); readers ignore them.

Floats are written with Python's shortest round-trip repr, so :func:`load_design` rebuilds a
:class:`~hexapod_ros.core.multisine.Design` whose :func:`~hexapod_ros.core.multisine.experiment_signal` is the written
trajectory bit for bit (nothing is re-optimised).

An experiment NPZ holds ``t`` (n,) s from the first ramp-in sample, ``poses`` (n, 6) datum poses relative to home in
m and rad (``x y z roll pitch yaw``; zero in the DOFs not excited), ``segment`` (n,) int8 (0 ramp-in, 1 excitation,
2 ramp-out: identification drops 0 and 2) and ``design_json`` (a 0-d string array: the contract's JSON text).
``hexapod-plan check`` and the planner read ``t`` and ``poses`` and ignore the rest.

A design file must be UTF-8 JSON; its sizes and amplitudes are bounded by :data:`LIMITS` (the same bounds
``hexapod-multisine`` puts on a spec), so that a hand-edited file cannot ask for terabytes or a 1e300 m motion.
"""
from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from hexapod_ros.io.config import ConfigError, read_text
from hexapod_ros.core.multisine import (Design, MultisineError, MultisineSpec, excited_lines, experiment_phases,
                                        experiment_signal)

__all__ = ["FORMAT", "LIMITS", "DesignFileError", "design_to_dict", "write_design", "read_design", "load_design",
           "design_from_dict", "trajectory_name", "write_experiment_trajectories", "crest_factor_rows",
           "write_crest_factors_csv"]

FORMAT = "hexapod_ros.multisine/1"
#: Bounds on a design's sizes and peaks: at most 1000 periods, 100 realizations, a 100 kHz sample rate, 10,000,000
#: samples an experiment (2.8 h at 1 kHz; the paper's take 202,000), 60 s ramps, peaks of 1 m (the stroke is
#: 0.475 m) and 90 degrees; beyond them a typo, not a campaign.
LIMITS = {"periods": 1000, "realizations": 100, "sample_rate_hz": 100000.0, "samples": 10_000_000, "ramp_s": 60.0,
          "translation_peak_m": 1.0, "rotation_peak_rad": math.pi / 2, "rotation_ratio": 100.0}


class DesignFileError(ConfigError):
    """A design file that cannot be read: the message names the file and the key at fault."""


def trajectory_name(experiment: int) -> str:
    """File name of an experiment's trajectory: ``experiment_00.npz``."""
    return f"experiment_{experiment:02d}.npz"


def _jsonable(o):
    """Plain JSON types from numpy scalars/arrays, tuples and nested containers (the optimiser's history)."""
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return _jsonable(o.tolist())
    if isinstance(o, (np.bool_, bool)):
        return bool(o)
    if isinstance(o, (np.integer, int)):
        return int(o)
    if isinstance(o, (np.floating, float)):
        v = float(o)
        return v if math.isfinite(v) else None
    if o is None or isinstance(o, str):
        return o
    return str(o)


def _spec_dict(spec: MultisineSpec) -> dict:
    return {
        "dofs": list(spec.dofs), "band_hz": [float(spec.f_min), float(spec.f_max)],
        "resolution_hz": float(spec.resolution), "sample_rate_hz": float(spec.sample_rate),
        "periods": int(spec.periods), "realizations": int(spec.realizations), "ramp_s": float(spec.ramp_s),
        "spectrum": spec.spectrum, "weights": None if spec.weights is None else [float(w) for w in spec.weights],
        "peak": {d: float(spec.peak[d]) for d in spec.dofs}, "seed": int(spec.seed),
    }


def _safety_entry(check) -> dict | None:
    """Summary of one experiment's check (an ``ExperimentCheck`` of core.excitation_check), or None."""
    if check is None:
        return None
    r = check.report
    return {"passed": bool(r.passed), "message": r.message(), "max_amplitude_scale": float(check.scale),
            "scale_capped": bool(check.capped), "failed": [c.name for c in r.failed]}


def design_to_dict(design: Design, *, checks=None, trajectories=None, extra: dict | None = None) -> dict:
    """The design file's content (see the module docstring).

    ``checks``: a ``DesignCheck`` (core.excitation_check) or None; ``trajectories``: experiment index -> file name
    of the NPZs written (None: none written); ``extra``: more top-level keys (e.g. the spec file's name).
    """
    s = design.spec
    crest = np.asarray(design.crest)
    doc = {
        "format": FORMAT,
        "spec": _spec_dict(s),
        "period_samples": int(s.period_samples),
        "ramp_samples": int(s.ramp_samples),
        "f0_hz": float(s.f0),
        "excited_lines": [int(k) for k in design.lines],
        "frequencies_hz": [float(k * s.f0) for k in design.lines],
        "n_u": int(design.n_u),
        "n_experiments": int(design.n_experiments),
        "amplitudes": {d: [float(v) for v in design.amplitudes[i]] for i, d in enumerate(s.dofs)},
        "free_phases": {"a": np.asarray(design.a, dtype=float).tolist(),
                        "b": np.asarray(design.b, dtype=float).tolist()},
        "optimisation": {
            "optimised": bool(design.optimised), "seconds": float(design.seconds),
            "history": _jsonable(design.history),
            "worst_crest_factor": {"displacement": float(crest[..., 0].max()),
                                   "acceleration": float(crest[..., 1].max())},
        },
    }
    n = s.periods * s.period_samples + 2 * s.ramp_samples
    exps = []
    for i in range(design.n_experiments):
        r, e = design.locate(i)
        exps.append({
            "experiment": i, "realization": int(r), "experiment_in_realization": int(e),
            "trajectory": None if trajectories is None else trajectories.get(i),
            "n_samples": int(n), "duration_s": float((n - 1) / s.sample_rate),
            "design_json": design.design_json(i),
            "safety": None if checks is None else _safety_entry(checks.experiments[i]),
        })
    doc["experiments"] = exps
    doc["safety"] = None if checks is None else checks.summary()
    if extra:
        doc.update(_jsonable(extra))
    return doc


def write_design(path, design: Design, *, checks=None, trajectories=None, extra: dict | None = None) -> Path:
    """Write ``design.json`` (see :func:`design_to_dict`)."""
    path = Path(path)
    doc = design_to_dict(design, checks=checks, trajectories=trajectories, extra=extra)
    path.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    return path


# ------------------------------------------------------------------------------------------------ reading
class _Doc:
    """Typed access to a JSON mapping with errors naming the file and the dotted key."""

    def __init__(self, data, where: str, prefix: str = ""):
        self.data, self.where, self.prefix = data, where, prefix

    def key(self, k) -> str:
        if isinstance(k, int):
            return f"{self.prefix}[{k}]"
        return f"{self.prefix}.{k}" if self.prefix else str(k)

    def error(self, k, msg: str) -> DesignFileError:
        return DesignFileError(f"{self.where}: {self.key(k)}: {msg}")

    def get(self, k):
        if isinstance(self.data, dict):
            if k not in self.data:
                raise self.error(k, "missing (required)")
        elif isinstance(self.data, list):
            if not (isinstance(k, int) and 0 <= k < len(self.data)):
                raise self.error(k, "missing (required)")
        return self.data[k]

    def sub(self, k, kind=dict) -> "_Doc":
        v = self.get(k)
        if not isinstance(v, kind):
            raise self.error(k, f"expected a {'mapping' if kind is dict else 'list'}, got {type(v).__name__}")
        return _Doc(v, self.where, self.key(k))

    def number(self, k, allow_none: bool = False):
        v = self.get(k)
        if v is None and allow_none:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.error(k, f"expected a finite number, got {v!r}")
        return v

    def integer(self, k) -> int:
        v = self.get(k)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(k, f"expected a whole number, got {v!r}")
        return v

    def array(self, k, shape: tuple, dtype=float) -> np.ndarray:
        v = self.get(k)
        try:
            a = np.array(v, dtype=dtype)
        except (TypeError, ValueError):
            raise self.error(k, f"expected numbers of shape {shape}") from None
        if a.shape != shape or (a.dtype.kind == "f" and not np.isfinite(a).all()):
            raise self.error(k, f"expected finite numbers of shape {shape}, got shape {a.shape}")
        return a


def read_design(path) -> dict:
    """The design file's JSON object, after checking it is one (format tag, valid JSON)."""
    path = Path(path)
    where = str(path)
    text = read_text(path, DesignFileError)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DesignFileError(f"{where}: not valid JSON: {exc}") from exc
    if not isinstance(doc, dict):
        raise DesignFileError(f"{where}: expected a JSON object at the top level, got {type(doc).__name__}")
    return doc


def design_from_dict(doc: dict, where: str = "design file") -> Design:
    """Rebuild the :class:`Design` of a design file's content, validating every key that the design needs."""
    d = _Doc(doc, where)
    fmt = d.get("format")
    if fmt != FORMAT:
        raise d.error("format", f"expected {FORMAT!r}, got {fmt!r} (not a multisine design file of this version)")
    sp = d.sub("spec")
    dofs = sp.get("dofs")
    if not isinstance(dofs, list) or not all(isinstance(x, str) for x in dofs):
        raise sp.error("dofs", f"expected a list of DOF names, got {dofs!r}")
    band = sp.array("band_hz", (2,))
    weights = sp.get("weights")
    if weights is not None and not isinstance(weights, list):
        raise sp.error("weights", f"expected a list of numbers (one per excited line) or null, got {weights!r}")
    peak = sp.sub("peak")
    try:
        spec = MultisineSpec(
            dofs=tuple(dofs), f_min=float(band[0]), f_max=float(band[1]), resolution=sp.number("resolution_hz"),
            sample_rate=sp.number("sample_rate_hz"), periods=sp.integer("periods"),
            realizations=sp.integer("realizations"), ramp_s=sp.number("ramp_s"), spectrum=sp.get("spectrum"),
            weights=None if weights is None else tuple(sp.array("weights", (len(weights),)).tolist()),
            peak={k: peak.number(k) for k in peak.data}, seed=sp.integer("seed"))
    except MultisineError as exc:
        raise DesignFileError(f"{where}: spec: {exc}") from exc
    for key, v in (("periods", spec.periods), ("realizations", spec.realizations),
                   ("sample_rate_hz", spec.sample_rate), ("ramp_s", spec.ramp_s)):
        if v > LIMITS[key]:
            raise sp.error(key, f"expected at most {LIMITS[key]:g}, got {v:g}")
    n = spec.periods * spec.period_samples + 2 * spec.ramp_samples
    if n > LIMITS["samples"]:
        raise sp.error("resolution_hz", f"an experiment of {n:,} samples is more than the {LIMITS['samples']:,} "
                                        "accepted")
    for dof, v in spec.peak.items():
        top = LIMITS["translation_peak_m"] if dof in ("x", "y", "z") else LIMITS["rotation_peak_rad"]
        if abs(v) > top:
            raise peak.error(dof, f"expected at most {top:g} {'m' if dof in ('x', 'y', 'z') else 'rad'}, got {v:g}")
    lines = excited_lines(spec)
    F, n_u, M = lines.size, len(spec.dofs), spec.realizations
    if d.integer("period_samples") != spec.period_samples:
        raise d.error("period_samples", f"{doc['period_samples']} does not match the spec's "
                                        f"{spec.period_samples} (sample_rate_hz / resolution_hz)")
    if d.get("excited_lines") != lines.tolist():
        raise d.error("excited_lines", f"{d.get('excited_lines')!r} are not the lines of the spec's band "
                                       f"({lines.tolist()})")
    am = d.sub("amplitudes")
    amplitudes = np.stack([am.array(dof, (F,)) for dof in spec.dofs])
    for j, dof in enumerate(spec.dofs):
        top = LIMITS["translation_peak_m"] if dof in ("x", "y", "z") else LIMITS["rotation_peak_rad"]
        if np.abs(amplitudes[j]).max() > top:
            raise am.error(dof, f"a line's amplitude of {np.abs(amplitudes[j]).max():g} is more than {top:g} "
                                f"{'m' if dof in ('x', 'y', 'z') else 'rad'}")
    fp = d.sub("free_phases")
    a, b = fp.array("a", (M, n_u, F)), fp.array("b", (M, n_u, F))
    opt = d.sub("optimisation")
    optimised = opt.get("optimised")
    if not isinstance(optimised, bool):
        raise opt.error("optimised", f"expected true or false, got {optimised!r}")
    ex = d.sub("experiments", list)
    if len(ex.data) != M * n_u:
        raise d.error("experiments", f"expected {M * n_u} experiments ({M} realizations x {n_u} DOFs), "
                                     f"got {len(ex.data)}")
    phases = np.empty((M, n_u, n_u, F))
    crest = np.empty((M, n_u, n_u, 2))
    for i in range(M * n_u):
        r, e = divmod(i, n_u)
        ei = ex.sub(i)
        if ei.integer("experiment") != i:
            raise ei.error("experiment", f"expected {i} (experiments are listed in recording order)")
        dj = ei.sub("design_json")
        for key, want in (("experiment", i), ("realization", r), ("period_samples", spec.period_samples),
                          ("periods", spec.periods)):
            if dj.get(key) != want:
                raise dj.error(key, f"expected {want}, got {dj.get(key)!r}")
        for key, want in (("sample_rate", spec.sample_rate), ("ramp_in_s", spec.ramp_s),
                          ("ramp_out_s", spec.ramp_s)):
            if dj.number(key) != want:
                raise dj.error(key, f"expected {want}, got {dj.get(key)!r}")
        if dj.get("dofs") != list(spec.dofs):
            raise dj.error("dofs", f"expected {list(spec.dofs)}, got {dj.get('dofs')!r}")
        if dj.get("excited_lines") != lines.tolist():
            raise dj.error("excited_lines", "not the design's excited lines")
        ph, cf, ea = dj.sub("phases"), dj.sub("crest_factors"), dj.sub("amplitudes")
        for j, dof in enumerate(spec.dofs):
            phases[r, e, j] = ph.array(dof, (F,))
            c = cf.sub(dof)
            crest[r, e, j] = (c.number("displacement"), c.number("acceleration"))
            if not np.array_equal(ea.array(dof, (F,)), amplitudes[j]):
                raise ea.error(dof, "differs from the design's top-level amplitudes")
    # the phases must have the orthogonal structure of the free phases a, b (a hand-edited file may not)
    for r in range(M):
        dev = np.abs(np.angle(np.exp(1j * (phases[r] - experiment_phases(a[r], b[r]))))).max()
        if dev > 1e-9:
            raise DesignFileError(f"{where}: experiments: the phases of realization {r} are not a[i] + b[e] + "
                                  f"2 pi i e / n_u of free_phases (off by {dev:.3g} rad): the experiments would "
                                  "not be orthogonal")
    seconds = opt.number("seconds")
    history = opt.data.get("history", [])
    return Design(spec, lines, amplitudes, phases, a, b, crest, history if isinstance(history, list) else [],
                  float(seconds), optimised)


def load_design(path) -> Design:
    """Rebuild the :class:`Design` of a ``design.json`` (without re-optimising). Errors name the file and key."""
    return design_from_dict(read_design(path), str(path))


# -------------------------------------------------------------------------------------- trajectories, csv
def write_experiment_trajectories(design: Design, out_dir, experiments=None) -> dict:
    """Write ``experiment_<NN>.npz`` (arrays ``t``, ``poses``, ``segment``, ``design_json``) for the given
    experiments (default: all) into ``out_dir``; returns experiment index -> file name."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = {}
    for i in (range(design.n_experiments) if experiments is None else experiments):
        t, poses, seg = experiment_signal(design, i)
        name = trajectory_name(i)
        np.savez_compressed(out / name, t=t, poses=poses, segment=np.asarray(seg, dtype=np.int8),
                            design_json=np.array(json.dumps(design.design_json(i))))
        names[i] = name
    return names


def crest_factor_rows(design: Design) -> tuple[list, list]:
    """Header and rows of the crest-factor table: one row per experiment, columns ``<dof>_displacement`` and
    ``<dof>_acceleration`` per excited DOF (one period at the design's sample rate)."""
    header = ["experiment", "realization", "experiment_in_realization"]
    for dof in design.spec.dofs:
        header += [f"{dof}_displacement", f"{dof}_acceleration"]
    rows = []
    for i in range(design.n_experiments):
        r, e = design.locate(i)
        row = [i, r, e]
        for j in range(design.n_u):
            row += [float(design.crest[r, e, j, 0]), float(design.crest[r, e, j, 1])]
        rows.append(row)
    return header, rows


def write_crest_factors_csv(design: Design, path) -> Path:
    """``crest_factors.csv``: see :func:`crest_factor_rows`."""
    header, rows = crest_factor_rows(design)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for row in rows:
        w.writerow(row[:3] + [f"{v:.6f}" for v in row[3:]])
    path = Path(path)
    path.write_text(buf.getvalue())
    return path
