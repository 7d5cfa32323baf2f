"""``hexapod-sysid diagnose``: a contract bag against the twin, the effects that explain the difference, the
extended model, and the identification corrected by it. ROS-free; the science is in
:mod:`hexapod_ros.core.effects` (the corrections in :mod:`hexapod_ros.core.effects.corrections`).

Model files (YAML, written by ``diagnose`` as ``DIR/model.yaml``, read by ``identify --model`` and
``simulate --model``)::

    kind: hexapod_ros model extension
    effects:                         # CONTRACT.md's effect names and parameters
      time_delay: {delay_s: 0.0411}
      loadcell_load_coupling: {coefficients: {fx: -0.00082, fy: -0.00079}}

``identify --model`` corrects the wrench for the load-cell effects (gain, load coupling, misalignment: the reading
is inverted sample by sample and re-tared), removes the model's delay (instead of estimating one), takes the servo
lag out of the motion (the acceleration at each line divided by ``1 + i w T``), removes each experiment's own extra
delay (``trigger_jitter``) from it before the experiments are combined, and moves the payload's centre of
gravity by the datum offset (for the weight removal and the solid mass). Drag stays in the matrices (it is the
body's physics, which the matrices linearise).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import yaml

from hexapod_ros.app.identification import ExperimentData, IdentificationError, align_experiment, read_experiments
from hexapod_ros.core import effects as core
from hexapod_ros.io import hydro_file as hydro_mod
from hexapod_ros.core.dynamics import Payload
from hexapod_ros.core.twin import PeriodicCommand, TwinModel
from hexapod_ros.io.config import ConfigError

__all__ = ["experiment_periods", "base_model", "diagnose_bag", "diagnosis_json", "load_model_file",
           "write_model_file", "summary_lines", "MODEL_KIND"]

MODEL_KIND = "hexapod_ros model extension"


def experiment_periods(ex: ExperimentData, warnings: list) -> core.PeriodData:
    """One experiment's steady state (:class:`hexapod_ros.core.effects.PeriodData`) from its two streams."""
    al = align_experiment(ex, warnings)
    s0 = al.i0 + al.p0 * al.N
    command = PeriodicCommand(ex.sp[s0:s0 + al.N], al.fs)
    w0 = al.j0 + al.p0 * al.Nw
    W = ex.w[w0:w0 + al.Pu * al.Nw].reshape(al.Pu, al.Nw, 6)
    t0 = float(ex.t_w[w0] - ex.t_sp[s0])
    return core.period_data(ex.experiment_id, command, W, t0, al.dofs, al.lines)


def base_model(setup, hydro=None) -> TwinModel:
    """The twin of the recorded set-up, as the simulation would build it (capytaine for a wet body)."""
    if setup.fluid is not None and hydro is None:
        hydro = hydro_mod.from_setup(setup)
        if hydro is None:
            raise ConfigError("a wet set-up needs hydrodynamics or a geometry to be simulated")
    return TwinModel.from_setup(setup, hydro=hydro)


def diagnose_bag(path, *, setup=None, hydro=None, candidates=None, min_gain: float = 0.01, progress=None):
    """Read ``path`` and diagnose it: returns ``(Diagnosis, data, setup, warnings, experiments)``."""
    experiments, setup, warnings = read_experiments(path, setup)
    data = []
    for ex in experiments:
        try:
            data.append(experiment_periods(ex, warnings))
        except (IdentificationError, ValueError) as exc:
            raise IdentificationError(str(exc)) from None
    base = base_model(setup, hydro)
    diag = core.diagnose(base, data, candidates=candidates, min_gain=min_gain, progress=progress)
    return diag, data, setup, warnings, experiments


def diagnosis_json(diag: core.Diagnosis, extra: dict | None = None) -> dict:
    """The contract's ``diagnosis.json`` (its keys first), then the project's extra keys."""
    doc = {"baseline": {"residual_rel": diag.baseline_residual_rel},
           "findings": [f.to_dict() for f in diag.findings],
           "extended": {"residual_rel": diag.extended_residual_rel}}
    doc["baseline"]["chi2"] = diag.chi2_baseline
    doc["extended"]["chi2"] = diag.chi2_extended
    doc["n_residuals"] = diag.n_residuals
    doc["not_accepted"] = [{"effect": n, "delta_chi2": float(dc), "threshold": float(th)}
                           for n, dc, th in diag.rejected]
    if extra:
        doc.update(extra)
    return _finite(doc)


def _finite(o):
    """NaN and infinities (lines or channels with no information) become null, so the file is strict JSON."""
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    if isinstance(o, (float, np.floating)):
        return float(o) if np.isfinite(o) else None
    if isinstance(o, np.integer):
        return int(o)
    return o


# ------------------------------------------------------------------------------------------------ model files
def write_model_file(path, effects: dict, source: str = "") -> Path:
    path = Path(path)
    doc = {"kind": MODEL_KIND, "effects": effects}
    if source:
        doc["source"] = source
    path.write_text("# the effects hexapod-sysid diagnose accepted (CONTRACT.md names and parameters)\n"
                    + yaml.safe_dump(doc, sort_keys=False))
    return path


def load_model_file(path) -> dict:
    """The ``effects`` of a model file, validated (raises ConfigError naming the file and the fault)."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the model file: {exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: malformed YAML: {exc}") from None
    if not isinstance(doc, dict) or "effects" not in doc:
        raise ConfigError(f"{path}: not a model file (expected a mapping with 'effects')")
    effects = doc["effects"] or {}
    try:
        core.effects_to_model(TwinModel(payload=Payload(1.0), datum_in_platform=np.zeros(6),
                                        load_cell_in_platform=np.zeros(6)), effects)
    except ValueError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    return effects


def summary_lines(diag: core.Diagnosis) -> list:
    lines = [f"baseline residual {diag.baseline_residual_rel:.4f}"]
    for f in diag.findings:
        lines.append(f"  {f.effect}: {json.dumps(f.parameters)}  residual {f.residual_rel_before:.4f} -> "
                     f"{f.residual_rel_after:.4f} (gain {f.gain:.3f})")
    if not diag.findings:
        lines.append("  no finding: nothing lowers the residual beyond what the noise explains")
    lines.append(f"extended residual {diag.extended_residual_rel:.4f}")
    return lines
