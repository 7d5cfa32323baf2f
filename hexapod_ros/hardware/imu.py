"""A platform-mounted IMU: the :class:`ImuBackend` interface and :class:`FakeImu`, fed by the fake controller's truth.

Interface (every backend; a real driver, out of scope here, implements the same):

- ``configure(rate)``: the output data rate, Hz (:data:`RATE_RANGE`).
- ``start(callback)``: begin; ``callback(samples)`` receives :class:`ImuSamples`, runs of consecutive samples
  (``first_index`` counts samples since the start: a jump means lost samples), their times ``t_ns`` on the
  backend's clock, the specific force (m/s^2, gravity included: +g up at rest, REP-145) and the angular rate
  (rad/s), both in the IMU's own axes.
- ``stop()``, ``close()``.

:class:`FakeImu` emulates a Bosch BMI088 (data sheet BST-BMI088-DS001, rev. 1.3, 2018, section 1 "Specification",
typical values; section 8.2 for the sign: +1 g on Z upright at rest):

- its own sample clock: sample k is taken at ``start_ns + k / (rate (1 + rate_error_ppm 1e-6))`` on the fake rig's
  clock (CLOCK_MONOTONIC, :mod:`hexapod_ros.hardware.fake_timeline`), a phase unrelated to the controller's; its
  ``t_ns`` is ``start_ns + k / rate``, what a driver counting samples at the nominal rate knows (with a rate error
  the true instants drift from these by that many ppm, as a real crystal's do);
- the motion: ``push_truth`` takes the fake controller's true actuator lengths (``/fake/actuator_truth``, servo
  sample indexed); forward kinematics gives the datum poses at the servo samples, and the exact readings at every
  servo sample n follow from the 9 samples n - 4 .. n + 4 (8th-order central Fornberg derivatives,
  :func:`~hexapod_ros.core.imu_kinematics.imu_motion_readings`);
- the sensor's digital low-pass (the BMI088 filters before its output data rate: data sheet section 4.4.1 and
  register ACC_CONF 0x40 for the accelerometer, register GYRO_BANDWIDTH 0x10 for the gyro), run on those servo
  readings causally and in servo-index order (:class:`LowPass`), then sampled at the IMU's own instants by 6-point
  Lagrange interpolation of the filtered readings. Without it the fake servo's quantisation chatter (~0.024
  m/s^2/sqrt(Hz) near 400 Hz, 15 times the BMI088's noise density) folds onto the low lines at 400 Hz ODR.
  Bandwidths default to the BMI088's for the rate (:func:`bmi088_bandwidths`: accelerometer normal mode 145 Hz,
  gyro 47 Hz at 400 Hz ODR); the filter's lag is part of the IMU (on a 1024 Hz truth, at low frequency: 1.54 ms
  accelerometer, 4.8 ms gyro);
- a sample whose readings fall in a gap of the truth (a jump in ``first_index``) is lost, never invented: after a
  gap (and at the first truth) the filter starts from the steady state of the run's first reading and the samples
  within its settling time (:attr:`LowPass.settle`, the poles decayed to 1e-6) are not taken either;
- white noise of density ``accel_density`` (default 160 ug/sqrt(Hz)) and ``gyro_density`` (0.014 deg/s/sqrt(Hz)),
  i.e. a standard deviation of density * sqrt(rate / 2) per sample (white up to Nyquist: the data sheet's density
  is the output's), added after the filter; a constant bias per axis drawn once from ``seed``, standard deviation
  ``accel_bias`` (20 mg, the zero-g offset) and ``gyro_bias`` (1 deg/s, the zero-rate offset);
- nothing depends on when a thread ran: sample k's value is a function of k, the truth and the seed only (the
  noise of sample k comes from a generator keyed by (seed, k // 4096); forward kinematics starts every sample from
  home, and the filter's state runs over the servo samples in index order, so the output is bit-identical however
  the truth is cut into blocks).
"""
from __future__ import annotations

import math
import threading
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy import signal

from hexapod_ros.core.dynamics import GRAVITY
from hexapod_ros.core.imu_kinematics import fd_weights, imu_motion_readings
from hexapod_ros.core.kinematics import Datum, KinematicsError, forward_kinematics
from hexapod_ros.hardware.backend import Lifecycle
from hexapod_ros.hardware.fake_timeline import now_ns

__all__ = ["ImuError", "ImuConfigError", "ImuSamples", "ImuNoise", "ImuBackend", "FakeImu", "LowPass", "RATE_RANGE",
           "BMI088_NOISE", "BMI088_ACCEL_BANDWIDTH", "BMI088_GYRO_BANDWIDTH", "bmi088_bandwidths"]

#: output data rates accepted, Hz (the BMI088 accelerometer runs at 12.5 .. 1600 Hz, its gyro at 100 .. 2000 Hz)
RATE_RANGE = (1.0, 2000.0)
_STENCIL = 9           # servo samples per reading (8th-order central differences)
_INTERP = 6            # filtered servo readings per IMU sample (quintic Lagrange)
_NOISE_CHUNK = 4096    # IMU samples per noise generator
_MAX_BANDWIDTH = 0.45  # of the truth's sample rate: the highest -3 dB frequency the servo grid can carry
_SETTLE = 1e-6         # the filter's memory is spent when its poles have decayed to this

#: BMI088 accelerometer, normal filter mode (ACC_CONF acc_bwp = 0xA): ODR (Hz) -> -3 dB bandwidth (Hz). Data sheet
#: BST-BMI088-DS001 rev. 1.3 section 4.4.1 (OSR2 and OSR4 halve and quarter them); 100 Hz -> 40 Hz (OSR2 19 Hz)
#: and 50 Hz -> 20 Hz are also what public drivers quote (os.mbed.com altb_pmic/AHRS BMI088.cpp).
BMI088_ACCEL_BANDWIDTH = {12.5: 5.0, 25.0: 10.7, 50.0: 20.8, 100.0: 40.0, 200.0: 80.0, 400.0: 145.0, 800.0: 230.0,
                          1600.0: 280.0}
#: BMI088 gyro, register GYRO_BANDWIDTH (0x10): ODR (Hz) -> filter bandwidth (Hz), the narrower setting where two
#: exist (0x01 2000/230, 0x02 1000/116, 0x03 400/47, 0x04 200/23, 0x05 100/12; the others are 0x00 2000/532,
#: 0x06 200/64, 0x07 100/32). Data sheet section 5.5.6; the same table in every public BMI088 driver header.
BMI088_GYRO_BANDWIDTH = {100.0: 12.0, 200.0: 23.0, 400.0: 47.0, 1000.0: 116.0, 2000.0: 230.0}


def bmi088_bandwidths(rate: float) -> tuple[float, float]:
    """(accelerometer, gyro) -3 dB bandwidths, Hz, the BMI088's defaults at output data rate ``rate``: the tables'
    figure at that ODR; between the ODRs, the nearest ODR's (log scale) scaled by rate / ODR."""
    out = []
    for table in (BMI088_ACCEL_BANDWIDTH, BMI088_GYRO_BANDWIDTH):
        odr = min(table, key=lambda o: abs(math.log(rate / o)))
        out.append(table[odr] * rate / odr)
    return out[0], out[1]


class ImuError(RuntimeError):
    """The IMU failed or was used out of order."""


class ImuConfigError(ValueError):
    """A configuration the IMU cannot run."""


class LowPass:
    """The sensor's low-pass: per channel a 2nd-order Butterworth at its -3 dB ``bandwidths`` (Hz), discretised at
    ``sample_rate`` by the bilinear transform prewarped at the bandwidth (so -3 dB falls exactly there):
    with K = tan(pi fc / fs), H(z) = K^2 (1 + z^-1)^2 / ((1 + sqrt2 K + K^2) + 2 (K^2 - 1) z^-1 + (1 - sqrt2 K + K^2)
    z^-2). The BMI088 data sheet gives the -3 dB frequency, not the order; 2nd order is the assumption (at 400 Hz
    ODR it takes the chatter near 400 Hz down 35 dB, to a quarter of the sensor's own noise).

    Runs sequentially (:meth:`run`, state carried between calls): the output does not depend on how the input is
    cut. ``settle``: samples after a start from steady state before the poles have decayed to 1e-6."""

    def __init__(self, bandwidths, sample_rate: float):
        self.bandwidths = np.asarray(bandwidths, dtype=float)
        self.sample_rate = float(sample_rate)
        K = np.tan(np.pi * self.bandwidths / self.sample_rate)
        d = 1.0 + math.sqrt(2.0) * K + K * K
        self.b = np.stack([K * K / d, 2 * K * K / d, K * K / d], axis=1)                     # (channels, 3)
        self.a = np.stack([np.ones_like(K), 2 * (K * K - 1) / d, (1 - math.sqrt(2.0) * K + K * K) / d], axis=1)
        radius = np.sqrt(self.a[:, 2])                                                       # |pole|
        self.settle = int(math.ceil(math.log(_SETTLE) / math.log(float(radius.max()))))
        self._zi: np.ndarray | None = None

    def response(self, f_hz) -> np.ndarray:
        """The complex frequency response (n, channels) at ``f_hz`` (n,)."""
        z = np.exp(-2j * np.pi * np.asarray(f_hz, dtype=float).reshape(-1, 1) / self.sample_rate)
        return ((self.b[:, 0] + self.b[:, 1] * z + self.b[:, 2] * z * z)
                / (self.a[:, 0] + self.a[:, 1] * z + self.a[:, 2] * z * z))

    def reset(self) -> None:
        """Forget the state: the next :meth:`run` starts from the steady state of its first sample."""
        self._zi = None

    def run(self, x: np.ndarray) -> np.ndarray:
        """Filter samples (n, channels) that continue the previous call's."""
        x = np.asarray(x, dtype=float)
        if x.shape[0] == 0:
            return x.copy()
        if self._zi is None:  # steady state for a constant x[0] (direct form II transposed: y = x[0])
            b, a = self.b, self.a
            self._zi = np.stack([(1 - b[:, 0]) * x[0], (b[:, 2] - a[:, 2]) * x[0]])          # (2, channels)
        y = np.empty_like(x)
        for c in range(x.shape[1]):
            y[:, c], zf = signal.lfilter(self.b[c], self.a[c], x[:, c], zi=self._zi[:, c])
            self._zi[:, c] = zf
        return y


@dataclass(frozen=True)
class ImuSamples:
    """A run of consecutive IMU samples: indices ``first_index ..``, times (n,) int ns, readings (n, 3) each."""

    first_index: int
    t_ns: np.ndarray
    specific_force: np.ndarray
    angular_rate: np.ndarray

    def __len__(self) -> int:
        return int(self.t_ns.size)


@dataclass(frozen=True)
class ImuNoise:
    """Noise densities (white, one-sided) and bias standard deviations, SI units."""

    accel_density: float   # m/s^2/sqrt(Hz)
    gyro_density: float    # rad/s/sqrt(Hz)
    accel_bias: float      # m/s^2
    gyro_bias: float       # rad/s

    def __post_init__(self):
        for name in ("accel_density", "gyro_density", "accel_bias", "gyro_bias"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ImuConfigError(f"{name}: expected a finite number >= 0, got {v!r}")

    def std(self, rate: float) -> tuple[float, float]:
        """Per-sample standard deviations (accelerometer, gyro) at ``rate``: density * sqrt(rate / 2)."""
        s = math.sqrt(float(rate) / 2.0)
        return self.accel_density * s, self.gyro_density * s


#: Bosch BMI088 typical values (data sheet BST-BMI088-DS001 rev. 1.3, section 1): accelerometer noise density
#: 160 ug/sqrt(Hz), zero-g offset 20 mg; gyro rate noise density 0.014 deg/s/sqrt(Hz), zero-rate offset 1 deg/s.
BMI088_NOISE = ImuNoise(accel_density=160e-6 * GRAVITY, gyro_density=math.radians(0.014),
                        accel_bias=20e-3 * GRAVITY, gyro_bias=math.radians(1.0))


class ImuBackend(Lifecycle, ABC):
    """A six-axis IMU (see the module docstring); its lifecycle: :class:`~hexapod_ros.hardware.backend.Lifecycle`."""

    error = ImuError
    what_closes = what_runs = "IMU"

    def __init__(self, clock: Callable[[], int] = now_ns):
        super().__init__(clock)
        self.rate = 0.0

    def configure(self, rate: float) -> None:
        self._check_configure()
        try:
            r = float(rate)
        except (TypeError, ValueError):
            raise ImuConfigError(f"rate: expected a number (Hz), got {rate!r}") from None
        lo, hi = RATE_RANGE
        if not (math.isfinite(r) and lo <= r <= hi):
            raise ImuConfigError(f"rate: expected {lo:g} to {hi:g} Hz (the BMI088's output data rates), got {rate!r}")
        self._configure(r)
        self.rate = r
        self._configured = True

    def start(self, callback: Callable[[ImuSamples], None], **kwargs) -> None:
        self._check_start()
        self._start(callback, **kwargs)
        self._running = True

    def _configure(self, rate: float) -> None:  # pragma: no cover - optional hook
        pass

    @abstractmethod
    def _start(self, callback, **kwargs) -> None: ...


class FakeImu(ImuBackend):
    """The BMI088-like fake of the module docstring, fed by :meth:`push_truth` (the node passes the blocks in).

    ``accel_bandwidth``, ``gyro_bandwidth``: the low-pass's -3 dB frequencies, Hz; None: the BMI088's for the
    configured rate (:func:`bmi088_bandwidths`). Each must stay below 0.45 of the truth's sample rate."""

    def __init__(self, hexapod, imu_in_platform, datum_in_platform=(0, 0, 0, 0, 0, 0), gravity: float = GRAVITY, *,
                 noise: ImuNoise = BMI088_NOISE, rate_error_ppm: float = 0.0, seed: int = 0,
                 accel_bandwidth: float | None = None, gyro_bandwidth: float | None = None,
                 clock: Callable[[], int] = now_ns):
        super().__init__(clock)
        self.imu_in_platform = np.asarray(imu_in_platform, dtype=float)
        self.datum_in_platform = np.asarray(datum_in_platform, dtype=float)
        self.gravity = float(gravity)
        try:
            self.datum = Datum.of(hexapod, self.datum_in_platform)
            imu_motion_readings(np.zeros(6), np.zeros(6), np.zeros(6), self.imu_in_platform, self.datum_in_platform,
                                self.gravity)
        except (ValueError, KinematicsError) as exc:
            raise ImuConfigError(str(exc)) from None
        if not isinstance(noise, ImuNoise):
            raise ImuConfigError(f"noise: expected an ImuNoise, got {type(noise).__name__}")
        self.noise = noise
        ppm = float(rate_error_ppm)
        if not (math.isfinite(ppm) and abs(ppm) <= 1000.0):
            raise ImuConfigError(f"rate_error_ppm: expected -1000 to 1000 ppm, got {rate_error_ppm!r}")
        self.rate_error_ppm = ppm
        for name, bw in (("accel_bandwidth", accel_bandwidth), ("gyro_bandwidth", gyro_bandwidth)):
            if bw is not None and not (isinstance(bw, (int, float)) and math.isfinite(bw) and bw > 0):
                raise ImuConfigError(f"{name}: expected a finite number of Hz > 0 (or None: the BMI088's for the "
                                     f"rate), got {bw!r}")
        self._bandwidth_request = (accel_bandwidth, gyro_bandwidth)
        self.accel_bandwidth = self.gyro_bandwidth = 0.0
        self.seed = int(seed)
        self.bias_accel, self.bias_gyro = np.split(
            np.random.default_rng([self.seed, 0]).standard_normal(6) * np.repeat([noise.accel_bias, noise.gyro_bias],
                                                                                  3), 2)
        self._lock = threading.Lock()
        self._callback = None
        self.start_ns: int | None = None
        self._grid_w = fd_weights(np.zeros(1), np.arange(_STENCIL)[None] - _STENCIL // 2, 2)[0]  # (3, 9)
        self._reset_counters()

    def _configure(self, rate: float) -> None:
        acc, gyro = bmi088_bandwidths(rate)
        req_a, req_g = self._bandwidth_request
        self.accel_bandwidth = float(acc if req_a is None else req_a)
        self.gyro_bandwidth = float(gyro if req_g is None else req_g)

    def _reset_counters(self):
        self._epoch_ns: int | None = None    # fake-clock time of servo sample 0 (from the first truth block)
        self._truth_rate = 0.0
        self._filter: LowPass | None = None
        self._pose_first = 0                  # servo index of self._poses[0]
        self._poses = np.zeros((0, 6))        # datum poses at consecutive servo samples
        self._next_reading = 0                # next servo sample whose reading is to be computed
        self._y_first = 0                     # servo index of self._y[0]
        self._y = np.zeros((0, 6))            # filtered readings (specific force, angular rate) at servo samples
        self._valid_from = 0                  # first servo sample whose filtered reading has settled
        self._next_servo: int | None = None
        self._k = 0                           # next IMU sample to take
        self._noise_chunk = (-1, None)
        self.samples_emitted = 0
        self.samples_lost = 0                 # samples whose truth was missing (gaps, and the filter's settling)
        self.truth_gaps = 0
        self.truth_samples = 0

    # ----------------------------------------------------------------------------------------------- interface
    def _start(self, callback, start_ns: int | None = None) -> None:
        with self._lock:
            self._reset_counters()
            self._callback = callback
            self.start_ns = int(self.clock() if start_ns is None else start_ns)

    def _stop(self) -> None:
        with self._lock:
            self._callback = None

    # ------------------------------------------------------------------------------------------------- truth
    def push_truth(self, first_index: int, sample_rate: float, stamp_ns: int, lengths) -> None:
        """A block of true actuator lengths (n, 6), m: servo samples ``first_index ..`` at ``sample_rate``, the first
        at ``stamp_ns`` on the fake clock. Emits every IMU sample the truth now covers (from the caller's thread)."""
        L = np.asarray(lengths, dtype=float).reshape(-1, 6)
        if L.shape[0] == 0:
            return
        rate = float(sample_rate)
        if not (math.isfinite(rate) and rate > 0):
            raise ImuError(f"truth: sample_rate expected > 0, got {sample_rate!r}")
        top = max(self.accel_bandwidth, self.gyro_bandwidth)
        if top >= _MAX_BANDWIDTH * rate:
            raise ImuError(f"truth: sample_rate {rate:g} Hz cannot carry the IMU's {top:g} Hz bandwidth (below "
                           f"{_MAX_BANDWIDTH:g} of the truth's rate)")
        try:
            poses = forward_kinematics(self.datum, L)  # from home, per sample: independent of the block cuts
        except KinematicsError as exc:
            raise ImuError(f"truth: {exc}") from None
        out = []
        with self._lock:
            if self._callback is None:
                return
            first = int(first_index)
            if self._epoch_ns is None or rate != self._truth_rate or first < (self._next_servo or 0):
                # the first truth, or a new truth stream (controller restarted): a new run, nothing lost
                self._epoch_ns = int(stamp_ns) - int(round(first * 1e9 / rate))
                self._truth_rate = rate
                self._filter = LowPass([self.accel_bandwidth] * 3 + [self.gyro_bandwidth] * 3, rate)
                self._new_run(first)
                self._k = max(self._k, self._first_k_from(self._valid_from + _INTERP // 2 - 1))
            elif first != self._next_servo:  # lost truth: what needed it is lost, and the filter settles again
                self.truth_gaps += 1
                self._new_run(first)
                k_new = self._first_k_from(self._valid_from + _INTERP // 2 - 1)
                self.samples_lost += max(0, k_new - self._k)
                self._k = max(self._k, k_new)
            self._poses = np.concatenate([self._poses, poses]) if len(self._poses) else poses
            self._next_servo = first + L.shape[0]
            self.truth_samples += L.shape[0]
            self._filter_readings()
            out += self._emit()
            callback = self._callback
        for run in out:
            callback(run)

    def _new_run(self, first: int) -> None:
        """Truth continues from servo sample ``first`` with nothing before it: restart the readings and the filter."""
        half = _STENCIL // 2
        self._pose_first, self._poses = first, np.zeros((0, 6))
        self._next_reading = first + half
        self._y_first, self._y = first + half, np.zeros((0, 6))
        self._valid_from = first + half + self._filter.settle
        self._filter.reset()

    def _filter_readings(self) -> None:
        """The exact readings at the servo samples the poses now cover, through the low-pass, in index order."""
        half = _STENCIL // 2
        end = self._pose_first + len(self._poses) - half          # readings n < end have their n + 4
        n = np.arange(self._next_reading, end)
        if n.size == 0:
            return
        idx = (n - half - self._pose_first)[:, None] + np.arange(_STENCIL)[None]
        w = self._grid_w * (self._truth_rate ** np.arange(3))[:, None]            # (3, 9), per s^k
        d = np.einsum("ks,bsc->kbc", w, self._poses[idx])                        # pose, rate, acceleration
        f, g = imu_motion_readings(d[0], d[1], d[2], self.imu_in_platform, self.datum_in_platform, self.gravity)
        y = self._filter.run(np.concatenate([f, g], axis=1))
        self._y = np.concatenate([self._y, y]) if len(self._y) else y
        self._next_reading = end
        keep = end - half - self._pose_first                                     # what the next readings need
        self._poses, self._pose_first = self._poses[keep:], end - half

    def _step(self) -> float:
        """One IMU sample in servo samples (its true period at the truth's rate)."""
        return self._truth_rate / (self.rate * (1.0 + 1e-6 * self.rate_error_ppm))

    def _servo_pos(self, k: np.ndarray) -> np.ndarray:
        """IMU sample k's true instant in servo samples since the truth's epoch."""
        return (self.start_ns - self._epoch_ns) * 1e-9 * self._truth_rate + k * self._step()

    def _first_k_from(self, servo_pos: float) -> int:
        """The first IMU sample whose instant is at or after servo position ``servo_pos``."""
        s0 = (self.start_ns - self._epoch_ns) * 1e-9 * self._truth_rate
        return max(0, math.ceil((servo_pos - s0) / self._step()))

    def _emit(self) -> list[ImuSamples]:
        """IMU samples whose 6 filtered readings (servo samples floor(pos) - 2 .. floor(pos) + 3) are all settled
        and in the buffer."""
        lo = _INTERP // 2 - 1                                   # 2 readings before floor(pos), 3 after
        y_end = self._y_first + len(self._y)
        s0 = (self.start_ns - self._epoch_ns) * 1e-9 * self._truth_rate
        k_end = max(self._k, math.floor((y_end - (_INTERP - lo) - s0) / self._step()) + 2)
        ks = np.arange(self._k, k_end)
        if ks.size == 0:
            return []
        pos = self._servo_pos(ks)
        base = np.floor(pos).astype(np.int64)
        ok = (base - lo >= max(self._y_first, self._valid_from)) & (base + (_INTERP - lo) <= y_end)
        if not ok.any():
            return []
        last = int(np.nonzero(ok)[0][-1])                       # keep the run contiguous up to the last computable
        ks, pos, base, ok = ks[:last + 1], pos[:last + 1], base[:last + 1], ok[:last + 1]
        ks, pos, base = ks[ok], pos[ok], base[ok]
        nodes = (base - lo)[:, None] + np.arange(_INTERP)[None]
        w = fd_weights(np.zeros(ks.size), nodes - pos[:, None], 0)[:, 0]          # (b, 6) interpolation
        r = np.einsum("bs,bsc->bc", w, self._y[nodes - self._y_first])
        na, ng = self._noise(ks)
        f = r[:, :3] + self.bias_accel + na
        g = r[:, 3:] + self.bias_gyro + ng
        t_ns = self.start_ns + np.round(ks * (1e9 / self.rate)).astype(np.int64)
        self._k = int(ks[-1]) + 1
        self.samples_emitted += int(ks.size)
        # keep only what later samples can still need
        keep_from = max(self._y_first, int(np.floor(self._servo_pos(np.array([self._k]))[0])) - lo)
        self._y = self._y[keep_from - self._y_first:]
        self._y_first = keep_from
        runs, start = [], 0
        for cut in list(np.nonzero(np.diff(ks) != 1)[0] + 1) + [ks.size]:
            runs.append(ImuSamples(int(ks[start]), t_ns[start:cut], f[start:cut], g[start:cut]))
            start = cut
        return runs

    def _noise(self, ks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """White noise of samples ``ks``: a function of (seed, k) only."""
        sa, sg = self.noise.std(self.rate)
        out = np.empty((ks.size, 6))
        for c in np.unique(ks // _NOISE_CHUNK):
            if self._noise_chunk[0] != c:
                self._noise_chunk = (int(c), np.random.default_rng([self.seed, 1, int(c)]).standard_normal(
                    (_NOISE_CHUNK, 6)))
            sel = ks // _NOISE_CHUNK == c
            out[sel] = self._noise_chunk[1][ks[sel] % _NOISE_CHUNK]
        return out[:, :3] * sa, out[:, 3:] * sg
