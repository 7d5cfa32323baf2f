"""The motion input of the identification: which one an experiment uses, and the measured motion on the
setpoint's sample grid. ROS-free (application layer, numpy only).

Inputs (``hexapod-sysid identify --input``):

- ``commanded``: the setpoints (the prescribed kinematics, noise-free: the paper's input);
- ``measured``: ``/hexapod/measured_pose`` (forward kinematics of the controller's measured actuator positions,
  CONTRACT.md "Optional topics"), the paper's "measured accelerations instead of the prescribed kinematics";
- ``imu``: the datum acceleration from a platform IMU (``/imu/data``: specific force and angular rate in the
  ``imu`` frame, REP-145), only when asked for; the set-up must give ``imu_in_platform``.

Default (``None``): measured when the experiment's measured pose covers its excitation, else commanded (never the
IMU: its noise is far above the encoders'); each experiment's choice comes with the reason.

Why resampling (and not a direct DFT at the lines): the measured pose is sampled on the controller's clock (1024 Hz
at TM 1000), which holds no whole number of samples per period of the design (N samples at the setpoint rate).
The robust LPM needs the input's DFT at the excited bins *and* at their non-excited neighbours of the same
P-period record, on the same bins as the wrench, to estimate the input's transient and noise (errors-in-variables,
:mod:`hexapod_ros.core.lpm`). Resampling the measured pose onto the setpoint's own grid (the times the design's
samples are due, relative to the TRIGGER) gives exactly that record; a direct DFT at the lines over a non-integer
number of samples would leak and give no neighbour bins. The interpolation is the 4-point (cubic) Lagrange FIR:
local (a lost sample spoils only the 4 grid points around it, so gaps stay gaps), and for a line at f its relative
error is below (2 pi f / fs)^4 / 24 (3e-9 at 2 Hz and 1024 Hz), far below the encoder's resolution.

The IMU (:func:`imu_on_grid`) is resampled the same way, its specific force and angular rate (not a pose), from
its own clock (e.g. 400 Hz, a phase of its own): its samples are placed by their stamps on the bag's clock (a
least-squares line through the stamps of the experiment's slice, so the ns rounding of the stamps does not turn
into a rate error; there is no trigger edge in the IMU's clock). The 4-point stencil needs the IMU's rate well above
the lines: at least :data:`IMU_MIN_RATE_FACTOR` times the highest line, where the interpolation's error is below
(2 pi / 16)^4 / 24 = 1e-3. The datum acceleration then comes from the spectral inverse
(:func:`hexapod_ros.core.imu_kinematics.datum_acceleration_spectrum`, :func:`imu_acceleration_spectrum`) at every
bin the LPM uses, not from the time-domain one: the robust LPM works on those bins anyway, the spectral form needs
neither the derivative of the noisy gyro nor an integrated attitude (whose gyro-bias ramp must be detrended over a
record that is not periodic), and it keeps both biases at DC (:func:`imu_acceleration_spectrum`). The IMU's noise
goes into the joint errors-in-variables LPM with the wrench, exactly like the measured pose's, so it widens the
bands. Its first-order terms (lever arm, tilt) are exact to first order in the motion; the second-order ones fall
on sums and differences of the lines (0.13 % at 0.01 rad of pitch, test_sysid_input).
"""
from __future__ import annotations

import numpy as np

from hexapod_ros.contract import IMU_TOPIC, MEASURED_POSE_TOPIC
from hexapod_ros.core.imu_kinematics import datum_acceleration_spectrum

__all__ = ["INPUTS", "IMU_MIN_RATE_FACTOR", "lagrange4", "measured_on_grid", "imu_uniform", "imu_on_grid",
           "imu_acceleration_spectrum", "choose_input"]

INPUTS = ("commanded", "measured", "imu")
#: the IMU's rate must be at least this many times the highest excited line (module docstring)
IMU_MIN_RATE_FACTOR = 16.0


def lagrange4(t0: float, fs: float, values: np.ndarray, missing: np.ndarray | None, t_query: np.ndarray):
    """Values of a uniformly sampled signal (sample i at ``t0 + i / fs``, rows of ``values``) at ``t_query`` by
    4-point Lagrange interpolation on the samples i-1 .. i+2 around each query; returns ``(out, lost)``, ``lost``
    (m,) True where a stencil sample is missing or outside the record."""
    values = np.asarray(values, dtype=float)
    n = values.shape[0]
    u = (np.asarray(t_query, dtype=float) - t0) * fs
    k = np.floor(u).astype(np.int64)
    x = u - k
    w = np.stack([-x * (x - 1) * (x - 2) / 6, (x + 1) * (x - 1) * (x - 2) / 2, -(x + 1) * x * (x - 2) / 2,
                  (x + 1) * x * (x - 1) / 6], axis=1)
    idx = k[:, None] + np.arange(-1, 3)[None, :]
    outside = (idx < 0) | (idx >= n)
    idc = np.clip(idx, 0, max(n - 1, 0))
    lost = outside.any(axis=1)
    if missing is not None:
        lost |= np.asarray(missing)[idc].any(axis=1)
    if n == 0:
        return np.zeros((u.size, values.shape[1] if values.ndim == 2 else 1)), np.ones(u.size, dtype=bool)
    out = np.einsum("mk,mkc->mc", w, values[idc])
    return out, lost


def measured_on_grid(ex, t_query: np.ndarray):
    """The measured datum poses (m, 6) at ``t_query`` (s rel. TRIGGER) and the (m,) mask of those a lost sample
    (or the record's end) spoils; None when the experiment has no measured pose."""
    if getattr(ex, "mp", None) is None or ex.t_mp.size == 0:
        return None
    return lagrange4(float(ex.t_mp[0]), ex.mp_rate, ex.mp, ex.mp_missing, t_query)


def imu_uniform(t: np.ndarray, sample_rate: float, specific_force: np.ndarray, angular_rate: np.ndarray):
    """An IMU slice on its own uniform grid: ``(t0, rate, data (n, 6) [f, w], missing (n,))`` from its samples'
    times ``t`` (s, from the stamps; lost samples absent) and the stream's nominal ``sample_rate``.

    Sample k of the grid is at ``t0 + k / rate``, the line fitted to the stamps by least squares (module docstring);
    a sample with a non-finite value counts as lost."""
    t = np.asarray(t, dtype=float)
    data = np.concatenate([np.asarray(specific_force, dtype=float), np.asarray(angular_rate, dtype=float)], axis=1)
    if t.size == 0:
        return 0.0, float(sample_rate), np.zeros((0, 6)), np.zeros(0, dtype=bool)
    k = np.rint((t - t[0]) * sample_rate).astype(np.int64)
    t0, rate = float(t[0]), float(sample_rate)
    if t.size >= 2 and k[-1] > 0:
        A = np.stack([np.ones(t.size), k.astype(float)], axis=1)
        (t0, period), *_ = np.linalg.lstsq(A, t - t[0], rcond=None)
        t0, rate = float(t[0] + t0), 1.0 / float(period)
    n = int(k[-1]) + 1
    out = np.zeros((n, 6))
    missing = np.ones(n, dtype=bool)
    good = np.isfinite(data).all(axis=1)
    out[k[good]] = data[good]
    missing[k[good]] = False
    return t0, rate, out, missing


def imu_on_grid(ex, t_query: np.ndarray):
    """The IMU's specific force and angular rate (m, 6) at ``t_query`` (s rel. TRIGGER) and the (m,) mask of those
    a lost sample (or the record's end) spoils; None when the experiment has no IMU samples."""
    if getattr(ex, "imu", None) is None or ex.imu.shape[0] == 0:
        return None
    return lagrange4(float(ex.t_imu0), ex.imu_rate, ex.imu, ex.imu_missing, t_query)


def imu_acceleration_spectrum(spectra: np.ndarray, freqs_hz: np.ndarray, setup) -> np.ndarray:
    """The datum's acceleration spectra (nf, 6) [x_ddot, alpha] in datum axes from the IMU's (nf, 6) [F, W]
    spectra at ``freqs_hz``: :func:`hexapod_ros.core.imu_kinematics.datum_acceleration_spectrum` (first order, tilt
    term kept). Biases: over whole periods a constant has no DFT at f > 0, so the spectra of f and of f - b are
    equal there, and the tilt term rotates the known gravity g_D (not the measured mean specific force, which
    holds the accelerometer's bias): the accelerometer's bias drops out to first order; the gyro's bias is at DC
    in W and so in Theta = W / (j 2 pi f) too (integrated in time it would be a ramp). Left out: theta x b_gyro in
    omega (1e-5 rad/s for 1 deg/s and 0.01 rad). The f = 0 bin (the rest reading, the biases) is set to 0: the
    acceleration of a motion about home has no mean."""
    f = np.asarray(freqs_hz, dtype=float)
    out = np.zeros((f.size, 6), dtype=complex)
    pos = f > 0
    acc, alpha = datum_acceleration_spectrum(spectra[pos, :3], spectra[pos, 3:], f[pos], setup.imu_in_platform,
                                             setup.motion_datum_in_platform, setup.gravity)
    out[pos] = np.concatenate([acc, alpha], axis=1)
    return out


def _choose_imu(ex, t_start: float, t_stop: float, imu_in_platform, f_top: float | None) -> tuple[str, str]:
    fell = "asked for the IMU input but "
    if imu_in_platform is None:
        return "commanded", (f"{fell}the set-up has no imu_in_platform (the IMU's pose in platform, needed for the "
                             "lever arm and the axes): fell back to the commanded input")
    if getattr(ex, "imu", None) is None or ex.imu.shape[0] == 0:
        return "commanded", f"{fell}the bag has no {IMU_TOPIC} for this experiment: fell back to the commanded input"
    t_end = ex.t_imu0 + (ex.imu.shape[0] - 1) / ex.imu_rate
    margin = 2.0 / ex.imu_rate
    if ex.t_imu0 > t_start - margin or t_end < t_stop + margin:
        return "commanded", (f"{fell}{IMU_TOPIC} covers {ex.t_imu0:.3f} to {t_end:.3f} s, the excitation runs "
                             f"{t_start:.3f} to {t_stop:.3f} s: fell back to the commanded input")
    if f_top is not None and ex.imu_rate < IMU_MIN_RATE_FACTOR * f_top:
        return "commanded", (f"{fell}{IMU_TOPIC} runs at {ex.imu_rate:g} Hz, below {IMU_MIN_RATE_FACTOR:g} times the "
                             f"highest line ({f_top:g} Hz) the interpolation onto the setpoint grid needs: fell back "
                             "to the commanded input")
    return "imu", (f"asked for (--input imu): {IMU_TOPIC} at {ex.imu_rate:.6g} Hz, placed by its stamps, resampled "
                   "onto the setpoint grid, spectral inverse with the lever arm and the tilt term")


def choose_input(ex, requested: str | None, t_start: float, t_stop: float, *, imu_in_platform=None,
                 f_top: float | None = None) -> tuple[str, str]:
    """``(input, reason)`` for one experiment whose excitation spans [t_start, t_stop] s rel. TRIGGER;
    ``imu_in_platform``: the set-up's (None: no IMU input), ``f_top`` the highest excited line (Hz)."""
    if requested not in (None, *INPUTS):
        raise ValueError(f"input: expected one of {', '.join(INPUTS)}, got {requested!r}")
    if requested == "commanded":
        return "commanded", "asked for (--input commanded)"
    if requested == "imu":
        return _choose_imu(ex, t_start, t_stop, imu_in_platform, f_top)
    has = getattr(ex, "mp", None) is not None and ex.t_mp.size > 0
    asked = "asked for the measured input but " if requested == "measured" else ""
    if not has:
        return "commanded", f"{asked}the bag has no {MEASURED_POSE_TOPIC} for this experiment"
    margin = 2.0 / ex.mp_rate
    if ex.t_mp[0] > t_start - margin or ex.t_mp[-1] < t_stop + margin:
        return "commanded", (f"{asked}{MEASURED_POSE_TOPIC} covers {ex.t_mp[0]:.3f} to {ex.t_mp[-1]:.3f} s, the "
                             f"excitation runs {t_start:.3f} to {t_stop:.3f} s")
    why = "asked for (--input measured)" if requested == "measured" else \
        f"default: the bag's {MEASURED_POSE_TOPIC} covers the excitation"
    return "measured", why
