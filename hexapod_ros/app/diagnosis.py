"""``hexapod-sysid diagnose``: a contract bag against the twin, the effects that explain the difference, the
extended model, and the identification corrected by it. ROS-free; the science is in
:mod:`hexapod_ros.core.diagnosis`.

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
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from hexapod_ros.io.config import ConfigError
from hexapod_ros.core import diagnosis as core
from hexapod_ros.core.loadcell import wrench_transform_matrix
from hexapod_ros.core.twin import PeriodicCommand, TwinModel, untared_rest_reading
from hexapod_ros.app.identification import ExperimentData, IdentificationError, align_experiment, read_experiments

__all__ = ["experiment_periods", "diagnose_bag", "diagnosis_json", "load_model_file", "write_model_file",
           "correct_wrench", "corrected_inputs", "MODEL_KIND"]

MODEL_KIND = "hexapod_ros model extension"


def experiment_periods(ex: ExperimentData, warnings: list) -> core.PeriodData:
    """One experiment's steady state (:class:`hexapod_ros.core.diagnosis.PeriodData`) from its two streams."""
    al = align_experiment(ex, warnings)
    s0 = al.i0 + al.p0 * al.N
    command = PeriodicCommand(ex.sp[s0:s0 + al.N], al.fs)
    w0 = al.j0 + al.p0 * al.Nw
    W = ex.w[w0:w0 + al.Pu * al.Nw].reshape(al.Pu, al.Nw, 6)
    t0 = float(ex.t_w[w0] - ex.t_sp[s0])
    return core.period_data(ex.experiment_id, command, W, t0, al.dofs, al.lines)


def base_model(setup, hydro=None) -> TwinModel:
    """The twin of the recorded set-up, as the simulation would build it (capytaine for a wet body)."""
    from hexapod_ros.core import hydro as hydro_mod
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
        from hexapod_ros.core.dynamics import Payload
        core.effects_to_model(TwinModel(payload=Payload(1.0), datum_in_platform=np.zeros(6),
                                        load_cell_in_platform=np.zeros(6)), effects)
    except ValueError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    return effects


# ------------------------------------------------------------------------------------------------ corrections
def _inverse_read(model: TwinModel, U: np.ndarray) -> np.ndarray:
    """The true wrench (in the configured cell axes) from untared readings U (n, 6): inverts the gain, the fx/fy
    coupling to the axial load and the misalignment of :func:`hexapod_ros.core.twin._read` / ``_cell_wrench``."""
    g = model.loadcell_gain
    W = U / g[None, :]
    kx, ky = model.loadcell_coupling
    fz = W[:, 2]
    W[:, 0] /= 1.0 + kx * fz
    W[:, 1] /= 1.0 + ky * fz
    if np.any(model.loadcell_misalignment_rad):
        d = model.datum_in_platform
        turned = model.load_cell_in_platform + np.concatenate([np.zeros(3), model.loadcell_misalignment_rad])
        X_nom = wrench_transform_matrix(d, model.load_cell_in_platform)
        X_turned = wrench_transform_matrix(d, turned)
        W = W @ (X_nom @ np.linalg.inv(X_turned)).T
    return W


def correct_wrench(w: np.ndarray, setup, effects: dict) -> np.ndarray:
    """The tared wrench ``w`` (n, 6) as a sound, aligned load cell would have read it, given the model's
    load-cell effects (unchanged when it has none)."""
    model = core.effects_to_model(TwinModel.from_setup(setup), effects)
    if not any(k in effects for k in ("loadcell_gain", "loadcell_load_coupling", "loadcell_misalignment")):
        return w
    rest = untared_rest_reading(model)
    return _inverse_read(model, np.asarray(w, dtype=float) + rest[None, :]) - _inverse_read(model, rest[None, :])[0]


def corrected_inputs(experiments: list, setup, effects: dict) -> tuple[list, object, dict]:
    """(experiments with corrected wrench, set-up with the true centre of gravity, identify() options)."""
    out = [replace(ex, w=correct_wrench(ex.w, setup, effects)) for ex in experiments]
    new_setup = setup
    if "datum_offset" in effects:
        off = np.asarray(effects["datum_offset"]["offset_m"], dtype=float)
        pl = setup.payload
        new_setup = replace(setup, payload=replace(pl, cg_in_platform=tuple(np.asarray(pl.cg_in_platform) + off)))
    options = {}
    if "time_delay" in effects:  # of the motion behind its command: identify() removes it on the commanded input
        options["motion_delay_s"] = float(effects["time_delay"]["delay_s"])
    if "servo_lag" in effects:
        options["servo_time_constant_s"] = float(effects["servo_lag"]["time_constant_s"])
    if "trigger_jitter" in effects:
        options["experiment_delays"] = {str(k): float(v) for k, v in effects["trigger_jitter"]["extra_delay_s"].items()}
    return out, new_setup, options


def summary_lines(diag: core.Diagnosis) -> list:
    lines = [f"baseline residual {diag.baseline_residual_rel:.4f}"]
    for f in diag.findings:
        lines.append(f"  {f.effect}: {json.dumps(f.parameters)}  residual {f.residual_rel_before:.4f} -> "
                     f"{f.residual_rel_after:.4f} (gain {f.gain:.3f})")
    if not diag.findings:
        lines.append("  no finding: nothing lowers the residual beyond what the noise explains")
    lines.append(f"extended residual {diag.extended_residual_rel:.4f}")
    return lines
