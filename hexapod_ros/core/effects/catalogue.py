"""The catalogue of candidate effects (:mod:`hexapod_ros.core.effects`, step 2), their order of preference, and a
model file's ``effects`` mapping to and from a twin."""
from __future__ import annotations

import numpy as np

from hexapod_ros.core.effects.base import Effect
from hexapod_ros.core.effects.datum_offset import DatumOffset
from hexapod_ros.core.effects.loadcell_gain import LoadcellGain
from hexapod_ros.core.effects.loadcell_load_coupling import LoadcellLoadCoupling
from hexapod_ros.core.effects.loadcell_misalignment import LoadcellMisalignment
from hexapod_ros.core.effects.quadratic_drag import QuadraticDrag
from hexapod_ros.core.effects.servo_lag import ServoLag
from hexapod_ros.core.effects.time_delay import TimeDelay
from hexapod_ros.core.effects.trigger_jitter import TriggerJitter
from hexapod_ros.core.twin import TwinModel

__all__ = ["CATALOGUE", "PREFERENCE", "WRENCH_READING", "jitter_effect", "effects_to_model", "model_effects_dict"]

CATALOGUE = {e.name: e for e in (TimeDelay(), ServoLag(), LoadcellGain(), LoadcellLoadCoupling(), DatumOffset(),
                                 QuadraticDrag(), LoadcellMisalignment(), TriggerJitter())}

# ties (fits within the information criterion of each other) go to the earlier, simpler explanation
PREFERENCE = ("time_delay", "loadcell_gain", "datum_offset", "servo_lag", "loadcell_load_coupling",
              "quadratic_drag", "loadcell_misalignment", "trigger_jitter")

#: the load-cell effects in the order a reading is inverted (:func:`hexapod_ros.core.effects.corrections.inverse_read`):
#: the gains, then the load coupling (on the gain-corrected Fz), then the turn of the cell's axes
WRENCH_READING = (CATALOGUE["loadcell_gain"], CATALOGUE["loadcell_load_coupling"], CATALOGUE["loadcell_misalignment"])


def jitter_effect(experiment_ids) -> Effect:
    """``trigger_jitter`` for these experiments: one extra delay each, relative to ``time_delay`` (s)."""
    return TriggerJitter.for_experiments(experiment_ids)


def model_effects_dict(model: TwinModel) -> dict:
    """The effects a model carries, in the contract's parameter form (only those away from their null)."""
    out = {}
    for name in PREFERENCE:
        e = CATALOGUE[name].for_model(model)
        if e is None:
            continue
        th = e.from_model(model)
        if np.allclose(th, e.null):
            continue
        params, _ = e.parameters_json(th, np.zeros(e.size), np.ones(e.size, dtype=bool))
        out[name] = params
    return out


def effects_to_model(model: TwinModel, effects: dict) -> TwinModel:
    """Apply a model file's ``effects`` mapping ({name: parameters}) to ``model``; raises ValueError naming an
    unknown effect or a bad parameter."""
    if not isinstance(effects, dict):
        raise ValueError(f"effects: expected a mapping of effect name to parameters, got {type(effects).__name__}")
    for name, params in effects.items():
        if name not in CATALOGUE:
            raise ValueError(f"effects: unknown effect {name!r}; the catalogue has {sorted(CATALOGUE)}")
        if not isinstance(params, dict):
            raise ValueError(f"effects.{name}: expected a mapping of parameters, got {params!r}")
        e = CATALOGUE[name].for_parameters(params)
        model = e.apply(model, e.theta_from_json(params))
    return model
