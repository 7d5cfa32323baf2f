"""The simulation (digital twin), checked against hand physics independent of its code."""
from __future__ import annotations

import numpy as np
import pytest

from hexapod_ros.core.kinematics import Datum, inverse_kinematics
from hexapod_ros.core.twin import (TwinModel, TwinStream, hydro_force_impulse, hydro_force_periodic, simulate_wrench,
                                   untared_rest_reading)
from hexapod_ros.hardware.twin_source import TruthFedTwin
from hexapod_ros.io.config import config_dir
from hexapod_ros.io.hexapod_file import load_hexapod
from hexapod_ros.io.setup import load_setup

G = 9.80665


@pytest.fixture(scope="module")
def dry():
    return load_setup(config_dir() / "setup_dry_cylinder.yaml")


def test_paper_monotone_surge_force_and_moment(dry):
    """Paper, Verification Trials: 1 Hz surge of 5 cm -> a = 1.974 m/s^2, F_x = m a and M_y = F_x times the
    25.4 cm strut (32.77 N and 8.31 N m in the paper, whose ratio 0.2536 m is the strut)."""
    fs, f, A = 1000.0, 1.0, 0.05
    t = np.arange(int(5 * fs)) / fs
    poses = np.zeros((t.size, 6))
    poses[:, 0] = A * np.sin(2 * np.pi * f * t)
    tw = TwinModel.from_setup(dry)
    W = simulate_wrench(tw, fs, poses, t[1000:4000])
    a = A * (2 * np.pi * f) ** 2
    assert a == pytest.approx(1.974, abs=1e-3)
    m = dry.payload.mass
    h = dry.load_cell_in_platform[2] - dry.payload.cg_in_platform[2]  # cell origin above the cg
    # x = A sin(w t): the cell pushes the payload with m x_ddot = -m A w^2 sin(w t)
    np.testing.assert_allclose(W[:, 0], -m * a * np.sin(2 * np.pi * f * t[1000:4000]), atol=2e-3 * m * a)
    np.testing.assert_allclose(W[:, 4], -h * W[:, 0], atol=1e-6 * m * a)
    assert np.abs(W[:, 4]).max() / np.abs(W[:, 0]).max() == pytest.approx(8.31 / 32.77, rel=0.01)
    assert np.abs(W[:, [1, 2, 3, 5]]).max() < 1e-6 * m * a


def test_static_pitch_turns_gravity_into_the_cell(dry):
    th = 0.1
    tw = TwinModel.from_setup(dry)
    fs = 100.0
    poses = np.zeros((200, 6))
    poses[:, 4] = th  # held (a step at the start; read late, after the spline settles)
    W = simulate_wrench(tw, fs, poses, np.array([1.5]))[0]
    m = dry.payload.mass
    h = dry.load_cell_in_platform[2] - dry.payload.cg_in_platform[2]
    expect_f = m * G * np.array([-np.sin(th), 0.0, np.cos(th) - 1.0])  # tared
    np.testing.assert_allclose(W[:3], expect_f, atol=1e-6)
    assert W[4] == pytest.approx(h * m * G * np.sin(th), abs=1e-6)


def test_delay_servo_gain_and_noise_are_what_they_say(dry):
    fs = 1000.0
    t = np.arange(6000) / fs
    poses = np.zeros((t.size, 6))
    poses[:, 1] = 0.01 * np.sin(2 * np.pi * 1.5 * t)
    base = TwinModel.from_setup(dry)
    ref = simulate_wrench(base, fs, poses, t[2000:5000])
    late = simulate_wrench(base.with_effects(delay_s=0.0411), fs, poses, t[2000:5000] + 0.0411)
    np.testing.assert_allclose(late, ref, atol=1e-6)
    gain = np.array([1.0, 0.85, 1.0, 1.0, 1.0, 1.0])
    g = simulate_wrench(base.with_effects(loadcell_gain=gain), fs, poses, t[2000:5000])
    np.testing.assert_allclose(g[:, 1], 0.85 * ref[:, 1], atol=1e-9)
    noisy = simulate_wrench(base.with_effects(noise_std=np.full(6, 0.3)), fs, poses, t[2000:5000],
                            rng=np.random.default_rng(1))
    assert np.std(noisy - ref) == pytest.approx(0.3, rel=0.03)
    # first-order lag: a 1.5 Hz sine is attenuated by 1 / |1 + i w T|
    T = 0.02
    lag = simulate_wrench(base.with_effects(servo_time_constant_s=T), fs, poses, t[2000:5000])
    w = 2 * np.pi * 1.5
    assert np.abs(lag[:, 1]).max() / np.abs(ref[:, 1]).max() == pytest.approx(1 / np.hypot(1, w * T), rel=2e-3)


def test_load_coupling_reads_fx_through_the_axial_load(dry):
    fs = 1000.0
    t = np.arange(4000) / fs
    poses = np.zeros((t.size, 6))
    poses[:, 0] = 0.01 * np.sin(2 * np.pi * 2.0 * t)
    base = TwinModel.from_setup(dry)
    ref = simulate_wrench(base, fs, poses, t[1000:3000])
    k = -0.01  # 1/N: positive Fz (the weight, m g ~ 163 N) lowers the fx sensitivity by ~ 1.6 %
    cpl = simulate_wrench(base.with_effects(loadcell_coupling=(k, 0.0)), fs, poses, t[1000:3000])
    m = dry.payload.mass
    np.testing.assert_allclose(cpl[:, 0], ref[:, 0] * (1 + k * m * G), rtol=1e-6, atol=1e-9)


class _Table:
    """A hand-made hydrodynamic table: constant A, B growing with f (enough to test the two methods agree)."""
    frequencies_hz = np.linspace(0.1, 4.0, 40)
    added_mass_inf = None

    def at(self, f):
        f = np.atleast_1d(np.asarray(f, dtype=float))
        A = np.zeros((f.size, 6, 6))
        B = np.zeros((f.size, 6, 6))
        A[:, 0, 0] = 20.0
        B[:, 0, 0] = 3.0 * np.clip(f, 0.1, 4.0)
        return A, B


def test_periodic_hydrodynamics_is_minus_a_xddot_minus_b_xdot():
    fs, N = 200.0, 2000  # 10 s period, 0.1 Hz lines
    t = np.arange(N) / fs
    f1 = 0.7
    x = np.zeros((N, 6))
    x[:, 0] = 0.02 * np.cos(2 * np.pi * f1 * t)
    F = hydro_force_periodic(_Table(), x, fs)
    w = 2 * np.pi * f1
    expect = -(20.0 * -w ** 2 * x[:, 0] + 3.0 * f1 * (-0.02 * w * np.sin(w * t)))
    np.testing.assert_allclose(F[:, 0], expect, atol=1e-9)


def test_impulse_response_settles_onto_the_periodic_answer():
    """Cummins' convolution (arbitrary signals) reaches the exact steady state of the frequency domain."""
    fs = 100.0
    f1 = 1.2
    t = np.arange(int(60 * fs)) / fs
    x = np.zeros((t.size, 6))
    env = np.clip(t / 5.0, 0, 1)
    x[:, 0] = 0.02 * env * np.sin(2 * np.pi * f1 * t)
    tab = _Table()
    tab.added_mass_inf = tab.at([4.0])[0][0]
    Fi = hydro_force_impulse(tab, x, fs)
    tail = slice(int(40 * fs), int(50 * fs))  # 10 s = 12 periods of 1.2 Hz
    Fp = hydro_force_periodic(tab, x[tail], fs)
    err = np.abs(Fi[tail, 0] - Fp[:, 0]).max() / np.abs(Fp[:, 0]).max()
    assert err < 0.03


def test_bad_model_parameters_are_named(dry):
    with pytest.raises(ValueError, match="delay_s"):
        TwinModel.from_setup(dry, delay_s=-1.0)
    with pytest.raises(ValueError, match="loadcell_gain"):
        TwinModel.from_setup(dry, loadcell_gain=np.ones(5))
    with pytest.raises(ValueError, match="hydro_method"):
        TwinModel.from_setup(dry, hydro_method="magic")


def test_streaming_twin_matches_the_whole_array_twin(dry):
    """Fed in blocks as the motion happens, the stream gives what the whole-array twin gives."""
    fs = 500.0
    t = np.arange(int(6 * fs)) / fs
    poses = np.zeros((t.size, 6))
    poses[:, 0] = 0.01 * np.sin(2 * np.pi * 1.3 * t) * np.clip(t, 0, 1)
    poses[:, 4] = 0.02 * np.sin(2 * np.pi * 0.7 * t) * np.clip(t, 0, 1)
    model = TwinModel.from_setup(dry)
    whole = simulate_wrench(model, fs, poses, t[100:2500])
    stream = TwinStream(model, fs, window_s=1.0)
    got = []
    for b in range(0, t.size, 50):
        stream.push(t[b], poses[b:b + 50])
        ready = t[100:2500][(t[100:2500] <= stream.newest_s - 0.05) & (t[100:2500] > (got[-1][0] if got else -1))]
        if ready.size:
            got.append((ready[-1], stream.wrench(ready)))
    W = np.concatenate([g[1] for g in got])
    np.testing.assert_allclose(W, whole[:W.shape[0]], atol=1e-6 * np.abs(whole).max())
    with pytest.raises(ValueError, match="behind the newest"):
        stream.wrench([stream.newest_s])


def test_truth_fed_twin_gives_the_untared_wrench_of_the_true_motion(dry):
    """The fake load cell's source: actuator lengths in, FK, the twin, the weight added back (untared)."""
    hexapod = load_hexapod()
    model = TwinModel.from_setup(dry)
    fs = 1000.0
    t = np.arange(3000) / fs
    poses = np.zeros((t.size, 6))
    poses[:, 0] = 0.01 * np.sin(2 * np.pi * 1.0 * t) * np.clip(t, 0, 1)
    L = inverse_kinematics(Datum.of(hexapod, dry.motion_datum_in_platform), poses)
    src = TruthFedTwin(model, hexapod, truth_rate=fs, stream_start_ns=5_000_000_000, smooth_hz=None)
    rest = src(np.array([0.0]))[0]
    np.testing.assert_allclose(rest, untared_rest_reading(model))
    assert rest[2] == pytest.approx(dry.payload.mass * G, rel=1e-9)  # the cell carries the weight: +m g
    for b in range(0, 3000, 100):
        src.push_truth(5_000_000_000 + b * 1_000_000, L[b:b + 100])
    got = src(t[1000:2900])
    want = simulate_wrench(model, fs, poses, t[1000:2900]) + rest[None]
    np.testing.assert_allclose(got, want, atol=1e-3)
