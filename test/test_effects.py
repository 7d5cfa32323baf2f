"""The effect classes of hexapod_ros.core.effects one by one, on tiny arrays: how each sets the twin, its contract
form, and the correction it implies for the identification."""
from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pytest

from hexapod_ros.core.dynamics import Payload
from hexapod_ros.core.effects import CATALOGUE, PREFERENCE, Term, effects_to_model, model_effects_dict
from hexapod_ros.core.effects.corrections import corrected_setup, identify_options, inverse_read
from hexapod_ros.core.effects.datum_offset import DatumOffset
from hexapod_ros.core.effects.loadcell_gain import LoadcellGain
from hexapod_ros.core.effects.loadcell_load_coupling import LoadcellLoadCoupling
from hexapod_ros.core.effects.loadcell_misalignment import LoadcellMisalignment
from hexapod_ros.core.effects.quadratic_drag import QuadraticDrag
from hexapod_ros.core.effects.servo_lag import ServoLag
from hexapod_ros.core.effects.time_delay import TimeDelay
from hexapod_ros.core.effects.trigger_jitter import TriggerJitter
from hexapod_ros.core.loadcell import wrench_transform_matrix
from hexapod_ros.core.twin import TwinModel, _read

W = np.array([[1.0, -2.0, 150.0, 0.1, -0.2, 0.05],
              [-3.0, 0.5, 170.0, -0.3, 0.1, 0.0]])  # two wrenches (N, N m), an axial load like the cylinder's


@pytest.fixture()
def model():
    return TwinModel(payload=Payload(2.0), datum_in_platform=np.array([0.0, 0.0, -0.3, 0.0, 0.0, 0.0]),
                     load_cell_in_platform=np.array([0.0, 0.0, -0.1, 0.0, 0.0, 0.0]))


def ones(e):
    return np.zeros(e.size), np.ones(e.size, dtype=bool)


def test_the_catalogue_holds_one_instance_of_each_class_in_preference_order():
    classes = {"time_delay": TimeDelay, "servo_lag": ServoLag, "loadcell_gain": LoadcellGain,
               "loadcell_load_coupling": LoadcellLoadCoupling, "datum_offset": DatumOffset,
               "quadratic_drag": QuadraticDrag, "loadcell_misalignment": LoadcellMisalignment,
               "trigger_jitter": TriggerJitter}
    assert {n: type(e) for n, e in CATALOGUE.items()} == classes
    assert sorted(PREFERENCE) == sorted(classes)
    assert [e.name for e in CATALOGUE.values() if e.corrects_wrench] == [
        "loadcell_gain", "loadcell_load_coupling", "loadcell_misalignment"]


def test_time_delay_sets_the_delay_clamps_it_at_zero_and_becomes_the_motion_delay(model):
    e = TimeDelay()
    assert e.apply(model, [0.0411]).delay_s == 0.0411
    assert e.apply(model, [-0.01]).delay_s == 0.0
    np.testing.assert_array_equal(e.from_model(model.with_effects(delay_s=0.02)), [0.02])
    params, unc = e.parameters_json([0.0411], [0.001], [True])
    assert params == {"delay_s": 0.0411} and unc == {"delay_s": 0.001}
    np.testing.assert_array_equal(e.theta_from_json(params), [0.0411])
    assert e.identify_options(params) == {"motion_delay_s": 0.0411}
    with pytest.raises(ValueError, match="outside"):
        e.theta_from_json({"delay_s": 2.0})


def test_servo_lag_sets_the_time_constant_and_becomes_the_identify_option(model):
    e = ServoLag()
    m = e.apply(model, [0.02])
    assert m.servo_time_constant_s == 0.02 and m.delay_s == 0.0
    assert e.apply(model, [-1.0]).servo_time_constant_s == 0.0
    params, _ = e.parameters_json([0.02], [np.nan], [True])
    assert params == {"time_constant_s": 0.02}
    assert e.identify_options(params) == {"servo_time_constant_s": 0.02}
    with pytest.raises(ValueError, match="lack"):
        e.theta_from_json({"tau": 0.02})


def test_loadcell_gain_unread_divides_each_channel_by_its_gain(model):
    e = LoadcellGain()
    g = np.array([0.9, 1.0, 1.1, 1.0, 1.0, 0.5])
    m = e.apply(model, g)
    np.testing.assert_array_equal(m.loadcell_gain, g)
    np.testing.assert_allclose(e.unread(m, W * g), W, rtol=1e-15)
    params, unc = e.parameters_json(g, np.full(6, 0.01), np.array([True] * 5 + [False]))
    assert params["gain"][5] is None and unc["gain"][5] is None
    np.testing.assert_array_equal(e.theta_from_json(params), [0.9, 1.0, 1.1, 1.0, 1.0, 1.0])  # None -> null 1


def test_loadcell_load_coupling_unread_inverts_the_reading_of_the_twin(model):
    e = LoadcellLoadCoupling()
    m = e.apply(model, [-6e-4, 4e-4])
    assert m.loadcell_coupling == (-6e-4, 4e-4)
    read = _read(m, W)
    assert not np.allclose(read[:, :2], W[:, :2])
    np.testing.assert_allclose(e.unread(m, read.copy()), W, rtol=1e-12)
    params, _ = e.parameters_json([-6e-4, 4e-4], [1e-5, 1e-5], [True, True])
    assert params == {"coefficients": {"fx": -6e-4, "fy": 4e-4}}
    # over an accepted gain: its fx / fy part is refitted with the coupling, held at 1
    gain = Term(CATALOGUE["loadcell_gain"], np.array([0.9, 0.95, 1.1, 1, 1, 1]), np.ones(6, dtype=bool))
    other = Term(CATALOGUE["time_delay"], np.array([0.04]), np.ones(1, dtype=bool))
    cand = Term(e, np.zeros(2), np.ones(2, dtype=bool))
    fixed, free = e.screen_split([other, gain], cand)
    assert fixed == [other] and free[1] is cand
    np.testing.assert_array_equal(free[0].theta, [1, 1, 1.1, 1, 1, 1])
    np.testing.assert_array_equal(free[0].mask, [False, False, True, True, True, True])
    assert gain.theta[0] == 0.9  # the accepted term is left alone


def test_datum_offset_moves_the_payloads_centre_of_gravity(model):
    e = DatumOffset()
    np.testing.assert_array_equal(e.apply(model, [0.01, 0, 0]).datum_offset_m, [0.01, 0, 0])

    @dataclass(frozen=True)
    class Setup:
        payload: Payload
    setup = Setup(Payload(2.0, cg_in_platform=(0.0, 0.0, -0.3)))
    params, _ = e.parameters_json([0.01, None, -0.02], [0.001] * 3, [True, False, True])
    assert params == {"offset_m": [0.01, 0.0, -0.02]}
    moved = e.correct_setup(setup, params)
    np.testing.assert_allclose(moved.payload.cg_in_platform, (0.01, 0.0, -0.32))
    assert setup.payload.cg_in_platform == (0.0, 0.0, -0.3)
    assert corrected_setup(setup, {"time_delay": {"delay_s": 0.04}}) is setup


def test_quadratic_drag_is_determinable_only_on_the_translations_that_move(model):
    e = QuadraticDrag()
    data = [SimpleNamespace(dofs=("x", "roll")), SimpleNamespace(dofs=("z",))]
    np.testing.assert_array_equal(e.determinable(model, data, []), [True, False, True])
    np.testing.assert_array_equal(e.apply(model, [100.0, 0.0, 50.0]).quadratic_drag, [100.0, 0.0, 50.0])
    assert e.parameters_json([100.0, 0.0, 50.0], [1.0] * 3, [True, False, True])[0] == {
        "coefficients": [100.0, None, 50.0]}
    assert e.identify_options({"coefficients": [1, 2, 3]}) == {}  # drag stays in the matrices


def test_loadcell_misalignment_unread_turns_the_wrench_back_to_the_configured_axes(model):
    e = LoadcellMisalignment()
    angles = np.array([0.02, -0.03, 0.01])
    m = e.apply(model, angles)
    np.testing.assert_array_equal(e.unread(model, W), W)  # not turned: unchanged
    d = m.datum_in_platform
    turned = m.load_cell_in_platform + np.concatenate([np.zeros(3), angles])
    # a wrench at the datum, as the nominal and as the turned cell see it
    at_datum = np.linalg.solve(wrench_transform_matrix(d, m.load_cell_in_platform), W.T).T
    in_turned = at_datum @ wrench_transform_matrix(d, turned).T
    assert not np.allclose(in_turned, W)
    np.testing.assert_allclose(e.unread(m, in_turned), W, rtol=1e-10, atol=1e-12)


def test_trigger_jitter_is_one_extra_delay_per_experiment_relative_to_the_first(model):
    e = TriggerJitter.for_experiments(["e0", "e1", "e2"])
    assert e.labels == ("e0", "e1", "e2") and e.size == 3 and e.what == CATALOGUE["trigger_jitter"].what
    m = e.apply(model.with_effects(delay_s=0.03), [0.0, 0.01, -0.05])
    assert m.experiment_delays_s == (("e0", 0.0), ("e1", 0.01), ("e2", -0.03))  # never before the command
    np.testing.assert_array_equal(e.from_model(m), [0.0, 0.01, -0.03])
    np.testing.assert_array_equal(e.determinable(model, [], []), [False, True, True])
    data = [SimpleNamespace(experiment_id=k) for k in ("a", "b")]
    delay = Term(CATALOGUE["time_delay"], np.array([0.03]), np.ones(1, dtype=bool))
    assert CATALOGUE["trigger_jitter"].for_data(data, []) is None          # no common delay yet
    assert CATALOGUE["trigger_jitter"].for_data(data[:1], [delay]) is None  # one experiment: nothing to jitter
    assert CATALOGUE["trigger_jitter"].for_data(data, [delay]).labels == ("a", "b")
    params, _ = e.parameters_json([0.0, 0.01, -0.03], [0, 1e-4, 1e-4], [False, True, True])
    assert params == {"extra_delay_s": {"e0": 0.0, "e1": 0.01, "e2": -0.03}}
    assert e.identify_options(params) == {"experiment_delays": {"e0": 0.0, "e1": 0.01, "e2": -0.03}}
    with pytest.raises(ValueError, match="extra_delay_s"):
        CATALOGUE["trigger_jitter"].for_parameters({"extra_delay_s": {}})


def test_every_effect_goes_through_a_model_file_and_back(model):
    truth = model.with_effects(delay_s=0.04, servo_time_constant_s=0.01, loadcell_gain=np.array([0.9, 1, 1, 1, 1, 1]),
                               loadcell_coupling=(-5e-4, 5e-4), datum_offset_m=np.array([0.01, 0, 0]),
                               quadratic_drag=np.array([10.0, 0, 0]),
                               loadcell_misalignment_rad=np.array([0, 0.02, 0]),
                               experiment_delays_s=(("e0", 0.0), ("e1", 0.005)))
    effects = model_effects_dict(truth)
    assert list(effects) == list(PREFERENCE)
    assert model_effects_dict(effects_to_model(model, effects)) == effects
    assert model_effects_dict(model) == {}
    assert identify_options(effects) == {"motion_delay_s": 0.04, "servo_time_constant_s": 0.01,
                                         "experiment_delays": {"e0": 0.0, "e1": 0.005}}
    # the three load-cell effects inverted together, in the reading's order
    m = effects_to_model(model, {k: effects[k] for k in ("loadcell_gain", "loadcell_load_coupling")})
    np.testing.assert_allclose(inverse_read(m, _read(m, W)), W, rtol=1e-12)
