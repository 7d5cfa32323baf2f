"""The corrections the accepted effects imply for the identification (``hexapod-sysid identify --model``).

The wrench is corrected for the load-cell effects (gain, load coupling, misalignment: the reading is inverted
sample by sample and re-tared); the payload's centre of gravity is moved by the datum offset (for the weight
removal and the solid mass); the delay, the servo lag and each experiment's extra delay become options of
:func:`hexapod_ros.app.identification.identify` (which removes them from the motion instead of estimating a
delay). Drag stays in the matrices (it is the body's physics, which the matrices linearise).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from hexapod_ros.core.effects.catalogue import CATALOGUE, PREFERENCE, WRENCH_READING, effects_to_model
from hexapod_ros.core.twin import TwinModel, untared_rest_reading

__all__ = ["inverse_read", "correct_wrench", "corrected_setup", "identify_options", "corrected_inputs"]


def inverse_read(model: TwinModel, U: np.ndarray) -> np.ndarray:
    """The true wrench (in the configured cell axes) from untared readings U (n, 6): inverts the gain, the fx/fy
    coupling to the axial load and the misalignment of :func:`hexapod_ros.core.twin._read` / ``_cell_wrench``."""
    W = U
    for e in WRENCH_READING:
        W = e.unread(model, W)
    return W


def correct_wrench(w: np.ndarray, setup, effects: dict) -> np.ndarray:
    """The tared wrench ``w`` (n, 6) as a sound, aligned load cell would have read it, given the model's
    load-cell effects (unchanged when it has none)."""
    model = effects_to_model(TwinModel.from_setup(setup), effects)
    if not any(CATALOGUE[k].corrects_wrench for k in effects):
        return w
    rest = untared_rest_reading(model)
    return inverse_read(model, np.asarray(w, dtype=float) + rest[None, :]) - inverse_read(model, rest[None, :])[0]


def corrected_setup(setup, effects: dict):
    """The set-up as the effects say it really is (the payload's centre of gravity moved by ``datum_offset``)."""
    for name in PREFERENCE:
        if name in effects:
            setup = CATALOGUE[name].correct_setup(setup, effects[name])
    return setup


def identify_options(effects: dict) -> dict:
    """The options of :func:`hexapod_ros.app.identification.identify` that take the effects out of the motion:
    ``motion_delay_s``, ``servo_time_constant_s``, ``experiment_delays``."""
    options = {}
    for name in PREFERENCE:
        if name in effects:
            options.update(CATALOGUE[name].identify_options(effects[name]))
    return options


def corrected_inputs(experiments: list, setup, effects: dict) -> tuple[list, object, dict]:
    """(experiments with corrected wrench, set-up with the true centre of gravity, identify() options).
    ``experiments``: dataclasses with the tared wrench ``w`` (n, 6), e.g.
    :class:`hexapod_ros.app.identification.ExperimentData`."""
    out = [replace(ex, w=correct_wrench(ex.w, setup, effects)) for ex in experiments]
    return out, corrected_setup(setup, effects), identify_options(effects)
