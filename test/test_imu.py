"""The platform IMU: rigid-body kinematics (forward and inverse), the fake fed by the controller's truth, the node.

Mostly ROS-free; one short DDS test of the node (private Context, the module's own domain: the ros_domain fixture).
Reference values are computed by hand here (elementary rotations, closed-form sinusoid derivatives), not by the
code under test.
"""
import gc
import math
import os
import subprocess
import sys
import threading
import time

# DDS stays on this machine even when this file is run without scripts/env.sh.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from hexapod_ros.io.config import ConfigError, config_dir  # noqa: E402
from hexapod_ros.core.dynamics import GRAVITY  # noqa: E402
from hexapod_ros.io.hexapod_file import load_hexapod  # noqa: E402
from hexapod_ros.core.imu_kinematics import (datum_acceleration_from_imu, datum_acceleration_spectrum,  # noqa: E402
                                             imu_readings)
from hexapod_ros.core.kinematics import (Datum, angular_acceleration, inverse_kinematics, pose_matrix,  # noqa: E402
                                         rotation_matrix)
from hexapod_ros.hardware.imu import (BMI088_NOISE, FakeImu, ImuConfigError, ImuError, ImuNoise,  # noqa: E402
                                      bmi088_bandwidths)
from hexapod_ros.io.setup import load_setup, parse_setup  # noqa: E402

DATUM = np.array([0.0, 0.0, -0.375, 0.0, 0.0, 0.0])
IMU = np.array([0.15, -0.10, 0.02, 0.0, 0.0, 0.0])  # the shipped set-ups' mount
SERVO = 1024.0        # the fake controller's true servo rate at TM 1000
EPOCH = 5_000_000_000  # CLOCK_MONOTONIC ns of servo sample 0 in the ROS-free tests
QUIET = ImuNoise(0.0, 0.0, 0.0, 0.0)


def butterworth(f, fc, fs=SERVO):
    """By hand: a 2nd-order Butterworth at -3 dB ``fc``, bilinear-transformed at ``fs`` and prewarped at ``fc``, is the
    analog one at u = tan(pi f / fs) / tan(pi fc / fs): H = 1 / (1 - u^2 + i sqrt2 u)."""
    u = math.tan(math.pi * f / fs) / math.tan(math.pi * fc / fs)
    return 1.0 / complex(1.0 - u * u, math.sqrt(2.0) * u)


def multisine(t, amps, freqs, seed=1):
    """Poses (n, 6) and their exact first and second derivatives: a sum of sines per DOF, random phases."""
    rng = np.random.default_rng(seed)
    P, Pd, Pdd = (np.zeros((t.size, 6)) for _ in range(3))
    for j, a in enumerate(amps):
        for f, ph in zip(freqs, rng.uniform(0, 2 * np.pi, len(freqs))):
            w = 2 * np.pi * f
            P[:, j] += a / len(freqs) * np.sin(w * t + ph)
            Pd[:, j] += a / len(freqs) * w * np.cos(w * t + ph)
            Pdd[:, j] -= a / len(freqs) * w * w * np.sin(w * t + ph)
    return P, Pd, Pdd


def body_alpha(P, Pd, Pdd, mount):
    """The gyro reading's derivative: alpha in imu axes (Q^T alpha)."""
    alpha = angular_acceleration(P[:, 3:], Pd[:, 3:], Pdd[:, 3:])
    Q = rotation_matrix(P[:, 3:]) @ rotation_matrix(mount[3:])
    return np.einsum("nji,nj->ni", Q, alpha), alpha


# ------------------------------------------------------------------------------------------- kinematics
def test_round_trip_recovers_the_datum_acceleration_of_a_multisine(hexapod):
    t = np.arange(int(10 * SERVO)) / SERVO
    P, Pd, Pdd = multisine(t, [0.03, 0.02, 0.015, 0.04, 0.03, 0.05], [0.3, 0.7, 1.3, 2.2, 3.1])
    mount = np.array([0.15, -0.10, 0.02, 0.2, -0.3, 0.5])  # rotated too: every term of the transform counts
    F, W = imu_readings(t, P, mount, DATUM, GRAVITY)
    # the forward readings, by another route: the IMU's 4 x 4 pose in base (platform transform times the mount),
    # differentiated numerically; f = Q^T (p_ddot + (0, 0, g)), [w]x = Q^T Q_dot
    T = Datum.of(hexapod, DATUM).platform_pose_in_base(P) @ pose_matrix(mount)
    h = 1 / SERVO
    p_dd = np.gradient(np.gradient(T[:, :3, 3], h, axis=0), h, axis=0)
    Q = T[:, :3, :3]
    F_ref = np.einsum("nji,nj->ni", Q, p_dd + [0, 0, GRAVITY])
    S = np.einsum("nji,njk->nik", Q, np.gradient(Q, h, axis=0))
    W_ref = np.stack([S[:, 2, 1], S[:, 0, 2], S[:, 1, 0]], axis=1)
    inner = slice(4, -4)
    assert np.abs(F - F_ref)[inner].max() < 1e-3 * np.abs(F - F.mean(axis=0)).max()
    assert np.abs(W - W_ref)[inner].max() < 1e-3 * np.abs(W).max()
    wd, alpha = body_alpha(P, Pd, Pdd, mount)
    acc, alpha_back = datum_acceleration_from_imu(F, W, wd, mount, DATUM, GRAVITY, attitude=P)
    scale = np.abs(Pdd[:, :3]).max()
    assert np.abs(acc - Pdd[:, :3]).max() / scale < 1e-6
    assert np.abs(alpha_back - alpha).max() / np.abs(alpha).max() < 1e-9
    # without the attitude, small-angle from the integrated rate: the error is second order in the angles
    acc_sa, _ = datum_acceleration_from_imu(F, W, wd, mount, DATUM, GRAVITY, sample_rate=SERVO)
    assert np.abs(acc_sa - Pdd[:, :3]).max() / scale < 0.01
    acc_d, _ = datum_acceleration_from_imu(F, W, None, mount, DATUM, GRAVITY, attitude=P, sample_rate=SERVO)
    assert np.abs(acc_d - Pdd[:, :3]).max() / scale < 1e-6   # omega_dot from the gyro's samples
    with pytest.raises(ValueError, match="attitude"):
        datum_acceleration_from_imu(F, W, wd, mount, DATUM, GRAVITY)


def test_spectral_inverse_keeps_the_tilt_term():
    """Small motion, whole periods: the linearised inverse on FFT lines recovers X_ddot at the excited lines."""
    fs, n = 256.0, 2560   # 10 s, f0 = 0.1 Hz
    t = np.arange(n) / fs
    lines = np.array([7, 13, 22])  # 0.7, 1.3, 2.2 Hz
    P, _, Pdd = multisine(t, [0.004, 0.003, 0.002, 0.004, 0.003, 0.005], lines * fs / n, seed=4)
    F, W = imu_readings(t, P, IMU, DATUM, GRAVITY)
    f = np.fft.rfftfreq(n, 1 / fs)[lines]
    A, _ = datum_acceleration_spectrum(np.fft.rfft(F, axis=0)[lines], np.fft.rfft(W, axis=0)[lines], f, IMU, DATUM,
                                       GRAVITY)
    X = np.fft.rfft(Pdd[:, :3], axis=0)[lines]

    def rel(a):  # per line
        return np.linalg.norm(a - X, axis=1) / np.linalg.norm(X, axis=1)
    assert rel(A).max() < 0.01
    # dropping the tilt term (a_datum = a_imu - alpha x r only) is wrong by far more, worst at the lowest line
    A_no_tilt, _ = datum_acceleration_spectrum(np.fft.rfft(F, axis=0)[lines], np.fft.rfft(W, axis=0)[lines], f, IMU,
                                               DATUM, 0.0)
    assert rel(A_no_tilt)[0] > 0.3


# ---------------------------------------------------------------------------------------------- the fake
@pytest.fixture(scope="module")
def hexapod():
    return load_hexapod()


@pytest.fixture(scope="module")
def dry_setup():
    return load_setup(config_dir() / "setup_dry_cylinder.yaml")


def feed(hexapod, poses, mount=IMU, cuts=51, noise=QUIET, seed=3, start_ns=EPOCH + 123_457, skip=(), rate=400.0,
         pace=None, lengths=None, **bandwidths):
    """Run a FakeImu over true lengths of ``poses`` (servo samples 0 ..), cut into blocks; returns (runs, imu)."""
    L = inverse_kinematics(Datum.of(hexapod, DATUM), poses) if lengths is None else lengths
    imu = FakeImu(hexapod, mount, DATUM, GRAVITY, noise=noise, seed=seed, **bandwidths)
    imu.configure(rate)
    runs = []
    imu.start(runs.append, start_ns=start_ns)
    sizes = iter(cuts) if not isinstance(cuts, int) else iter(lambda: cuts, None)
    i = b = 0
    while i < len(L):
        j = min(len(L), i + next(sizes))
        if b not in skip:
            imu.push_truth(i, SERVO, EPOCH + round(i * 1e9 / SERVO), L[i:j])
        if pace:
            pace()
        i, b = j, b + 1
    return runs, imu


def joined(runs):
    k = np.concatenate([r.first_index + np.arange(len(r)) for r in runs])
    return (k, np.concatenate([r.t_ns for r in runs]), np.concatenate([r.specific_force for r in runs]),
            np.concatenate([r.angular_rate for r in runs]))


def test_fake_at_rest_reads_plus_g_up_plus_its_bias(hexapod):
    home = np.zeros((2048, 6))
    noise = ImuNoise(0.0, 0.0, 0.2, 0.02)
    runs, imu = feed(hexapod, home, noise=noise)
    _, _, F, W = joined(runs)
    np.testing.assert_allclose(F, np.tile([0, 0, GRAVITY] + imu.bias_accel, (len(F), 1)), atol=1e-6)
    np.testing.assert_allclose(W, np.tile(imu.bias_gyro, (len(W), 1)), atol=1e-9)
    assert 0 < np.abs(imu.bias_accel).max() < 1.0 and np.abs(imu.bias_accel).min() > 0
    # rolled 90 deg about x: the IMU's y axis points down, so +g shows on y (Rx(90)^T (0, 0, g) = (0, g, 0))
    runs, _ = feed(hexapod, home, mount=[0.15, -0.10, 0.02, math.pi / 2, 0, 0])
    np.testing.assert_allclose(joined(runs)[2], np.tile([0, GRAVITY, 0], (len(F), 1)), atol=1e-6)
    # pitched 90 deg about y: Ry(90)^T (0, 0, g) = (-g, 0, 0)
    runs, _ = feed(hexapod, home, mount=[0.15, -0.10, 0.02, 0, math.pi / 2, 0])
    np.testing.assert_allclose(joined(runs)[2], np.tile([-GRAVITY, 0, 0], (len(F), 1)), atol=1e-6)
    # white noise of the BMI088's density: std = density sqrt(rate / 2)
    runs, imu = feed(hexapod, np.zeros((8192, 6)), noise=ImuNoise(160e-6 * GRAVITY, math.radians(0.014), 0, 0))
    _, _, F, W = joined(runs)
    sa, sg = imu.noise.std(400.0)
    assert sa == pytest.approx(160e-6 * GRAVITY * math.sqrt(200.0))
    np.testing.assert_allclose(F.std(axis=0), sa, rtol=0.1)
    np.testing.assert_allclose(W.std(axis=0), sg, rtol=0.1)


def harmonic(t, y, f):
    """Amplitude and phase (rad) of the component of ``y`` at ``f`` Hz as a * sin(w t + phase), least squares."""
    w = 2 * np.pi * f
    A = np.stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)], axis=1)
    (s, c, _), *_ = np.linalg.lstsq(A, y, rcond=None)
    return math.hypot(s, c), math.atan2(c, s)


def test_sinusoidal_surge_and_pitch_give_the_expected_amplitude_and_phase(hexapod):
    """2 Hz: the kinematics exact, the BMI088 low-pass's lag on top (145 Hz accelerometer: 18.2 mrad, 47 Hz gyro:
    59.8 mrad at 400 Hz ODR, computed by hand in :func:`butterworth`)."""
    f0, n = 2.0, int(4 * SERVO)
    w = 2 * np.pi * f0
    ts = np.arange(n) / SERVO
    lag_a, lag_g = (-np.angle(butterworth(f0, fc)) for fc in bmi088_bandwidths(400.0))
    assert lag_a == pytest.approx(0.0182, abs=1e-4) and lag_g == pytest.approx(0.0598, abs=1e-4)
    # surge x = A sin(w t): f_x = -A w^2 sin(w t), amplitude A w^2, phase pi; nothing on y, z - g
    A = 0.01
    P = np.zeros((n, 6))
    P[:, 0] = A * np.sin(w * ts)
    runs, _ = feed(hexapod, P)
    _, t_ns, F, W = joined(runs)
    t = (t_ns - EPOCH) * 1e-9
    amp, ph = harmonic(t, F[:, 0], f0)
    assert amp == pytest.approx(A * w * w, rel=1e-5)
    assert abs((ph + lag_a) % (2 * math.pi) - math.pi) < 2e-4  # a servo sample late would be 12 mrad
    assert np.abs(F[:, 1]).max() < 1e-5 and np.abs(F[:, 2] - GRAVITY).max() < 1e-5 and np.abs(W).max() < 1e-8
    # pitch theta = B sin(w t) about the datum; the IMU is r = (0.15, -0.10, 0.395) from it. To first order:
    # f_x = alpha_y r_z - g theta (lever arm and tilt), f_z = -alpha_y r_x, w_y = theta_dot
    B = 0.004
    P = np.zeros((n, 6))
    P[:, 4] = B * np.sin(w * ts)
    runs, _ = feed(hexapod, P)
    _, t_ns, F, W = joined(runs)
    t = (t_ns - EPOCH) * 1e-9
    r = IMU[:3] - DATUM[:3]
    for got, want in ((F[:, 0], -B * (w * w * r[2] + GRAVITY)), (F[:, 2], B * w * w * r[0])):
        amp, ph = harmonic(t, got, f0)
        ph += lag_a
        assert amp * math.copysign(1, math.cos(ph)) == pytest.approx(want, rel=0.01)
        assert abs(math.sin(ph)) < 0.01
    amp, ph = harmonic(t, W[:, 1], f0)
    assert amp == pytest.approx(B * w, rel=1e-4) and abs(ph + lag_g - math.pi / 2) < 1e-3


def test_low_pass_is_the_bmi088s_for_the_rate(hexapod):
    """-3 dB where the data sheet puts it: a 47 Hz roll reads 0.707 of its rate on the gyro (47 Hz at 400 Hz ODR),
    a 47 Hz surge 0.996 of its acceleration (145 Hz); 800 Hz ODR: 230 Hz, the gyro's 116 Hz setting scaled."""
    assert bmi088_bandwidths(400.0) == (145.0, 47.0)
    assert bmi088_bandwidths(800.0) == pytest.approx((230.0, 116.0 * 0.8))
    f0, n = 47.0, int(1.5 * SERVO)
    w = 2 * np.pi * f0
    ts = np.arange(n) / SERVO
    for dof, channel, want in ((0, 0, butterworth(f0, 145.0) * 1e-4 * w * w), (3, 3, butterworth(f0, 47.0) * 2e-4 * w)):
        P = np.zeros((n, 6))
        P[:, dof] = (1e-4 if dof == 0 else 2e-4) * np.sin(w * ts)
        runs, imu = feed(hexapod, P)
        assert (imu.accel_bandwidth, imu.gyro_bandwidth) == (145.0, 47.0)
        _, t_ns, F, W = joined(runs)
        keep = t_ns > EPOCH + 0.2e9                              # after the filter's start
        t, y = (t_ns[keep] - EPOCH) * 1e-9, np.concatenate([F, W], axis=1)[keep, channel]
        amp, _ = harmonic(t, y, f0)
        assert amp == pytest.approx(abs(want), rel=2e-3), (dof, amp / abs(want))
    assert abs(butterworth(47.0, 47.0)) == pytest.approx(2 ** -0.5)
    runs, imu = feed(hexapod, np.zeros((2048, 6)), accel_bandwidth=60.0, gyro_bandwidth=20.0)
    assert (imu.accel_bandwidth, imu.gyro_bandwidth) == (60.0, 20.0)


def test_servo_chatter_does_not_alias_onto_the_low_lines(hexapod, dry_setup):
    """The fake PID holding a pose between encoder counts limit-cycles (quantisation chatter, ~0.024 m/s^2/sqrt(Hz)
    near 400 Hz). At 400 Hz ODR the band 0.2 .. 5 Hz of the IMU at rest (no line there) stays at the BMI088's noise
    floor (160 ug/sqrt(Hz)) with its low-pass; with the filter opened to 449 Hz the chatter folds there, 10 times
    the floor."""
    from hexapod_ros.app.servo_playback import ServoPlayback
    sp = ServoPlayback(dry_setup, origin_ns=0, hexapod=hexapod)
    n = int(6 * sp.sample_rate)
    true, _ = sp.closed_loop(np.tile([0.5, 0.3, 0.7, 0.45, 0.2, 0.6], (n, 1)))  # counts: between two each
    L = true + sp.L_home
    assert np.ptp(true[n // 2:], axis=0).min() * sp.cpm > 0.3     # it chatters
    floor = BMI088_NOISE.accel_density

    def band_density(**bw):
        runs, _ = feed(hexapod, None, lengths=L, noise=BMI088_NOISE, cuts=100, mount=dry_setup.imu_in_platform, **bw)
        F = joined(runs)[2]
        F = F[F.shape[0] // 3:]                                  # the loop has settled into its limit cycle
        X = np.fft.rfft(F - F.mean(axis=0), axis=0)
        f = np.fft.rfftfreq(F.shape[0], 1 / 400.0)
        band = (f > 0.2) & (f < 5.0)
        return np.sqrt((2 * np.abs(X[band]) ** 2 / (400.0 * F.shape[0])).mean(axis=0))   # one-sided, per axis

    filtered = band_density()
    assert np.all(filtered < 1.25 * floor) and np.all(filtered > 0.8 * floor), filtered / floor
    opened = band_density(accel_bandwidth=449.0, gyro_bandwidth=449.0)
    assert np.all(opened[:2] > 10 * floor), opened / floor


def test_fake_output_is_identical_with_a_cpu_hog_and_other_block_cuts(hexapod):
    n = int(3 * SERVO)
    P, _, _ = multisine(np.arange(n) / SERVO, [0.02, 0.01, 0.01, 0.02, 0.02, 0.03], [0.5, 1.1, 2.3])
    noise = ImuNoise(160e-6 * GRAVITY, math.radians(0.014), 0.2, 0.02)
    ref, _ = feed(hexapod, P, noise=noise)
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        rng = np.random.default_rng(7)
        out = []
        worker = threading.Thread(target=lambda: out.append(feed(
            hexapod, P, noise=noise, cuts=list(rng.integers(1, 200, 2 * n)),
            pace=lambda: time.sleep(float(rng.uniform(0, 0.002))))[0]))
        worker.start()
        worker.join(60)
    finally:
        hog.kill()
        hog.wait()
    a, b = joined(ref), joined(out[0])
    for x, y in zip(a, b):
        assert np.array_equal(x, y)
    # sample k is at start + k / rate, 400 Hz
    assert np.all(np.diff(a[1]) == 2_500_000) and a[1][0] == EPOCH + 123_457 + a[0][0] * 2_500_000


def test_lost_truth_loses_imu_samples_and_invents_none(hexapod):
    n = int(3 * SERVO)
    P, _, _ = multisine(np.arange(n) / SERVO, [0.02, 0.01, 0.01, 0.02, 0.02, 0.03], [0.5, 1.1, 2.3])
    noise = ImuNoise(160e-6 * GRAVITY, math.radians(0.014), 0.2, 0.02)
    ref, _ = feed(hexapod, P, noise=noise)
    runs, imu = feed(hexapod, P, noise=noise, skip={20})  # servo samples 1020 .. 1070 never arrive
    k_ref, _, F_ref, W_ref = joined(ref)
    k, _, F, W = joined(runs)
    assert imu.truth_gaps == 1 and imu.samples_lost == len(k_ref) - len(k) > 0
    jumps = np.nonzero(np.diff(k) != 1)[0]
    assert len(jumps) == 1 and k[jumps[0] + 1] - k[jumps[0]] - 1 == imu.samples_lost  # the index jumps over them
    assert np.all(np.diff(k_ref) == 1)
    # the filter restarts after the gap and its settling time is lost too (68 servo samples, the 47 Hz gyro's):
    # 51 servo samples missing + 8 (stencil) + 5 (interpolation) + 68 = 132 servo samples, ~52 IMU samples
    assert imu.samples_lost == pytest.approx((51 + 8 + 5 + 68) * 400 / SERVO, abs=1)
    kept = np.isin(k_ref, k)
    np.testing.assert_array_equal(F[:jumps[0] + 1], F_ref[kept][:jumps[0] + 1])   # before: bit for bit
    np.testing.assert_allclose(F, F_ref[kept], rtol=0, atol=1e-8)                 # after: settled to 1e-6 of
    np.testing.assert_allclose(W, W_ref[kept], rtol=0, atol=1e-8)                 # what the state lacks


def test_fake_refuses_bad_configuration(hexapod):
    imu = FakeImu(hexapod, IMU, DATUM)
    for bad in (0.0, 5000.0, float("nan"), "fast"):
        with pytest.raises(ImuConfigError, match="rate"):
            imu.configure(bad)
    with pytest.raises(ImuConfigError, match="imu_in_platform"):
        FakeImu(hexapod, [0.1, 0.2], DATUM)
    with pytest.raises(ImuConfigError, match="accel_density"):
        ImuNoise(-1.0, 0.0, 0.0, 0.0)
    for bad in (0.0, -5.0, float("inf"), "wide"):
        with pytest.raises(ImuConfigError, match="gyro_bandwidth"):
            FakeImu(hexapod, IMU, DATUM, gyro_bandwidth=bad)
    imu = FakeImu(hexapod, IMU, DATUM, accel_bandwidth=300.0)   # a truth at 500 Hz cannot carry 300 Hz
    imu.configure(400.0)
    imu.start(lambda run: None, start_ns=EPOCH)
    with pytest.raises(ImuError) as err:
        imu.push_truth(0, 500.0, EPOCH, np.tile(inverse_kinematics(Datum.of(hexapod, DATUM), np.zeros(6))[0], (20, 1)))
    assert "sample_rate 500 Hz cannot carry the IMU's 300 Hz bandwidth" in str(err.value) and "\n" not in str(err.value)


# ------------------------------------------------------------------------------------------- the set-up key
def test_setup_key_imu_in_platform():
    path = config_dir() / "setup_dry_cylinder.yaml"
    np.testing.assert_array_equal(load_setup(path).imu_in_platform, IMU)
    text = path.read_text().replace("imu_in_platform: [0.15, -0.10, 0.02, 0.0, 0.0, 0.0]\n", "")
    assert parse_setup(text).imu_in_platform is None
    assert parse_setup(text + "imu_in_platform: null\n").imu_in_platform is None
    for bad, words in (("[0.1, 0.2, 0.3]", "6 numbers"), ("[0, 0, 0, 0, .nan, 0]", "finite"),
                       ("[0, 0, 9, 0, 0, 0]", "element 2 (z)"), ("[0, 0, 0, 0, 0, 4]", "element 5 (yaw)"),
                       ("fast", "6 numbers")):
        with pytest.raises(ConfigError) as err:
            parse_setup(text + f"imu_in_platform: {bad}\n", "x.yaml")
        msg = str(err.value)
        assert msg.startswith("x.yaml: imu_in_platform") and words in msg and "\n" not in msg
    with pytest.raises(ConfigError, match="did you mean 'imu_in_platform'"):
        parse_setup(text + "imu_in_platfrom: [0, 0, 0, 0, 0, 0]\n", "x.yaml")


# --------------------------------------------------------------------------------------------------- the node
def test_node_publishes_imu_at_its_rate_in_its_frame(hexapod, tmp_path, ros_domain):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import Imu

    from hexapod_ros.app.bridge.gate import ACTUATORS
    from hexapod_ros.hardware.fake_timeline import now_ns
    from hexapod_ros.contract import TRUTH_TOPIC
    from hexapod_ros.contract import IMU_TOPIC
    from hexapod_ros.nodes.common import ParameterError, make_sample_block, stamp_at, stream_qos
    from hexapod_ros.nodes.imu import ImuNode

    setup = str(config_dir() / "setup_dry_cylinder.yaml")
    no_imu = tmp_path / "no_imu.yaml"
    no_imu.write_text((config_dir() / "setup_dry_cylinder.yaml").read_text().replace("imu_in_platform:", "#"))
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=ros_domain.id)
    try:
        with pytest.raises(ParameterError, match="has no imu_in_platform"):
            ImuNode(context=ctx, parameter_overrides=[Parameter("setup_file", value=str(no_imu))])
        with pytest.raises(ParameterError, match="rate_hz"):
            ImuNode(context=ctx, parameter_overrides=[Parameter("setup_file", value=setup),
                                                     Parameter("rate_hz", value=-1.0)])
        node = ImuNode(context=ctx, parameter_overrides=[Parameter("setup_file", value=setup),
                                                        Parameter("rate_hz", value=200.0),
                                                        Parameter("gyro_bias", value=0.0)])
        client = rclpy.create_node("imu_test_client", context=ctx)
        got = []
        sub = client.create_subscription(Imu, IMU_TOPIC, got.append, stream_qos(1000))
        truth = client.create_publisher(type(make_sample_block(stamp_at(0), "base", 1.0, ACTUATORS, ["m"] * 6, 0,
                                                               np.zeros((1, 6)))), TRUTH_TOPIC, stream_qos(1000))
        home = inverse_kinematics(Datum.of(hexapod, DATUM), np.zeros(6))[0]
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        ex.add_node(client)
        deadline = time.monotonic() + 10
        while (sub.get_publisher_count() < 1 or truth.get_subscription_count() < 1) and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        epoch, sent = now_ns(), 0
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:   # the fake controller's truth: servo samples up to now, every ~50 ms
            due = int((now_ns() - epoch) * SERVO / 1e9)
            if due > sent:
                truth.publish(make_sample_block(stamp_at(epoch + round(sent * 1e9 / SERVO)), "base", SERVO,
                                                ACTUATORS, ["m"] * 6, sent, np.tile(home, (due - sent, 1))))
                sent = due
            ex.spin_once(timeout_sec=0.05)
        for _ in range(20):
            ex.spin_once(timeout_sec=0.02)
        assert len(got) > 200   # 1.5 s at 200 Hz, less the truth's latency
        assert {m.header.frame_id for m in got} == {"imu"}
        st = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in got])
        assert np.all(np.diff(st) == 5_000_000)   # one message per sample, 200 Hz, on the IMU's own count
        assert abs(st[-1] - client.get_clock().now().nanoseconds) < 1e9
        acc = np.array([[m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z] for m in got])
        np.testing.assert_allclose(acc.mean(axis=0), [0, 0, GRAVITY] + node.backend.bias_accel, atol=0.01)
        m = got[0]
        assert m.orientation_covariance[0] == -1.0
        sa, sg = node.noise.std(200.0)
        cov = m.linear_acceleration_covariance
        assert cov[0] == pytest.approx(sa * sa) and cov[4] == cov[0] and cov[1] == 0
        assert m.angular_velocity_covariance[8] == pytest.approx(sg * sg)
        ex.shutdown()
        node.destroy_node()
        client.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
        gc.collect()
