"""The simulation (digital twin): commanded setpoints -> platform motion -> the wrench the load cell reads.

One model, used by the simulated campaigns (``hexapod-sysid simulate``), the fake hardware and the diagnosis:

1. **Servo** (optional): the platform follows its command after a pure delay ``delay_s`` and through a first-order
   lag ``1 / (1 + s T)`` (``servo_time_constant_s``), both on the datum pose channels.
2. **Rigid body** (paper, "Dynamic Modeling"): Newton-Euler of the payload about its centre of gravity, with gravity
   turning into the load-cell axes as the platform rotates (:func:`hexapod_ros.core.dynamics.rigid_body_load`). The
   true cg may sit ``datum_offset_m`` (platform axes) from the configured one.
3. **Hydrodynamics** (linear radiation, about the motion datum): ``f_h = -(A(w) x'' + B(w) x')``. For the periodic
   part of a multisine experiment this is applied exactly, line by line, in the frequency domain; elsewhere (the
   ramps, or any signal with ``hydro_method="impulse"``) through Cummins' radiation impulse response,
   ``f_h(t) = -A_inf x''(t) - int_0^t K(s) x'(t - s) ds`` with ``K(t) = (2/pi) int_0^inf B(w) cos(w t) dw``.
   A fully submerged body also carries its buoyancy ``rho V g`` at the centre of buoyancy, which turns with it,
   and, optionally, a quadratic (viscous form) drag ``f = -c |v| v`` per translational DOF of the datum.
4. **Load cell**: the wrench the cell exerts on the payload (``W = -load - f_h - buoyancy``), moved to the cell's
   origin and axes, tared at home at rest, read through per-channel ``loadcell_gain`` and the fx/fy sensitivity
   coupling to the axial load ``measured = true (1 + k Fz)`` (CONTRACT.md, ``loadcell_load_coupling``), with its
   axes possibly turned by small angles ``loadcell_misalignment_rad`` from the configured ones, plus white noise
   and an optional exponential zero drift after the trigger (a transient in the data).

:func:`simulate_wrench` plays any command; :func:`simulate_period` gives the steady state of an exactly periodic
one (the multisine's periods) from its spectrum, the same model evaluated in a few milliseconds for the diagnosis.

Everything is numpy on arrays; frames and signs follow CONTRACT.md.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy import signal
from scipy.interpolate import CubicSpline

from hexapod_ros.core.dynamics import Payload, rigid_body_load
from hexapod_ros.core.hydro import Hydrodynamics
from hexapod_ros.core.kinematics import angular_acceleration, angular_velocity, rotation_matrix
from hexapod_ros.core.loadcell import cg_about_datum, gravity_in_datum_home, wrench_transform_matrix

__all__ = ["TwinModel", "Periodic", "PeriodicCommand", "simulate_wrench", "simulate_period", "radiation_kernel",
           "hydro_force_periodic", "hydro_force_impulse", "servo_response", "servo_transfer"]


@dataclass(frozen=True)
class Periodic:
    """Where a command is exactly periodic: samples ``start .. start + periods * period_samples`` of the grid."""

    start: int
    period_samples: int
    periods: int


@dataclass(frozen=True)
class TwinModel:
    """The physics and the imperfections of one set-up. Build it with :meth:`from_setup`; vary it with
    :meth:`with_effects` (Part E's catalogue names the same parameters)."""

    payload: Payload
    datum_in_platform: np.ndarray
    load_cell_in_platform: np.ndarray
    gravity: float = 9.80665
    hydro: object | None = None  # hexapod_ros.core.hydro.Hydrodynamics: .at(f_hz) -> (A, B), .added_mass_inf
    buoyancy_volume: float = 0.0  # m^3 of fluid displaced (fully submerged)
    buoyancy_centre_in_platform: np.ndarray = field(default_factory=lambda: np.zeros(3))
    density: float = 1000.0
    hydro_method: str = "periodic"  # or "impulse"
    delay_s: float = 0.0
    servo_time_constant_s: float = 0.0
    loadcell_gain: np.ndarray = field(default_factory=lambda: np.ones(6))
    loadcell_coupling: tuple = (0.0, 0.0)  # k for fx, fy, in 1/N
    datum_offset_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    quadratic_drag: np.ndarray = field(default_factory=lambda: np.zeros(3))  # c in f = -c |v| v, N s^2/m^2, x y z
    loadcell_misalignment_rad: np.ndarray = field(default_factory=lambda: np.zeros(3))  # roll pitch yaw of the cell
    noise_std: np.ndarray = field(default_factory=lambda: np.zeros(6))
    drift: np.ndarray = field(default_factory=lambda: np.zeros(6))  # amplitude at the trigger, N and N m
    drift_time_constant_s: float = 30.0
    # ((experiment_id, s), ...): an experiment's motion starts this much later than delay_s (a trigger raised late)
    experiment_delays_s: tuple = ()

    def __post_init__(self):
        if self.hydro_method not in ("periodic", "impulse"):
            raise ValueError(f"hydro_method: expected 'periodic' or 'impulse', got {self.hydro_method!r}")
        for name in ("delay_s", "servo_time_constant_s", "buoyancy_volume", "drift_time_constant_s"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"{name}: expected a finite value >= 0, got {v!r}")
        for name, n in (("loadcell_gain", 6), ("datum_offset_m", 3), ("noise_std", 6), ("drift", 6),
                        ("quadratic_drag", 3), ("loadcell_misalignment_rad", 3),
                        ("datum_in_platform", 6), ("load_cell_in_platform", 6),
                        ("buoyancy_centre_in_platform", 3)):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != (n,) or not np.isfinite(a).all():
                raise ValueError(f"{name}: expected {n} finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, a)
        if (self.noise_std < 0).any():
            raise ValueError("noise_std: standard deviations must be >= 0")
        if len(self.loadcell_coupling) != 2:
            raise ValueError("loadcell_coupling: expected (k_fx, k_fy) in 1/N")
        pairs = tuple((str(k), float(v)) for k, v in (self.experiment_delays_s.items()
                                                     if isinstance(self.experiment_delays_s, dict)
                                                     else self.experiment_delays_s))
        if any(not np.isfinite(v) or self.delay_s + v < 0 for _, v in pairs):
            raise ValueError(f"experiment_delays_s: every delay_s + extra must be finite and >= 0, got {pairs}")
        object.__setattr__(self, "experiment_delays_s", pairs)

    @classmethod
    def from_setup(cls, setup, hydro=None, **effects) -> "TwinModel":
        """The twin of a parsed set-up (:class:`hexapod_ros.io.setup.Setup`); ``hydro`` for a wet one.

        A wet set-up with a ``geometry`` (the project's extra key, see ``config/setup_wet_cylinder.yaml``) gets
        the buoyancy of that body; without ``hydro`` the set-up's own ``hydrodynamics`` prediction is used.
        """
        volume, centre, density = 0.0, np.zeros(3), 1000.0
        if setup.fluid is not None:
            density = float(setup.fluid.get("density", 1000.0))
            geom = setup.extra.get("geometry")
            if geom:
                volume, centre = body_volume(geom)
            if hydro is None and setup.hydrodynamics is not None:
                hydro = Hydrodynamics.from_setup_dict(setup.hydrodynamics)
        return cls(payload=setup.payload, datum_in_platform=np.asarray(setup.motion_datum_in_platform),
                   load_cell_in_platform=np.asarray(setup.load_cell_in_platform), gravity=setup.gravity,
                   hydro=hydro if setup.fluid is not None else None, buoyancy_volume=volume,
                   buoyancy_centre_in_platform=centre, density=density, **effects)

    def with_effects(self, **effects) -> "TwinModel":
        return replace(self, **effects)

    def for_experiment(self, experiment_id: str) -> "TwinModel":
        """The model of one experiment: its own extra delay (``experiment_delays_s``) added to ``delay_s``."""
        if not self.experiment_delays_s:
            return self
        extra = dict(self.experiment_delays_s).get(str(experiment_id), 0.0)
        return replace(self, delay_s=self.delay_s + extra, experiment_delays_s=())


def body_volume(geometry: dict):
    """Displaced volume (m^3) and centre of buoyancy (platform) of a ``geometry`` mapping of the set-up."""
    kind = geometry.get("kind")
    if kind == "vertical_cylinder":
        d, length = float(geometry["diameter"]), float(geometry["length"])
        top = np.asarray(geometry["top_in_platform"], dtype=float)
        return np.pi * d * d / 4.0 * length, top - np.array([0.0, 0.0, length / 2.0])
    raise ValueError(f"geometry.kind: unknown body {kind!r} (known: vertical_cylinder)")


def servo_response(x: np.ndarray, fs: float, time_constant_s: float) -> np.ndarray:
    """First-order lag 1 / (1 + s T) along axis 0 from rest (bilinear transform; T = 0 returns ``x``)."""
    if time_constant_s <= 0:
        return x
    b, a = signal.bilinear([1.0], [time_constant_s, 1.0], fs=fs)
    return signal.lfilter(b, a, x, axis=0)


def servo_transfer(omega, delay_s: float, time_constant_s: float) -> np.ndarray:
    """The servo's frequency response ``exp(-i w tau) / (1 + i w T)`` at ``omega`` (rad/s)."""
    w = np.asarray(omega, dtype=float)
    return np.exp(-1j * w * delay_s) / (1.0 + 1j * w * time_constant_s)


class PeriodicCommand:
    """One period of an exactly periodic datum command, kept as its spectrum for :func:`simulate_period`.

    ``x_period`` (N, 6) at ``fs``; only the bins where the command has power are kept (a multisine's lines), so
    that evaluating the steady state costs O(n_out x lines). The radiation coefficients at those bins are cached
    per hydrodynamic model."""

    def __init__(self, x_period: np.ndarray, fs: float):
        x = np.asarray(x_period, dtype=float)
        N = x.shape[0]
        X = np.fft.rfft(x, axis=0) / N
        mag = np.abs(X).max(axis=1)
        keep = np.flatnonzero(mag > 1e-12 * max(mag.max(), 1e-300))
        self.N, self.fs = N, float(fs)
        self.period_s = N / float(fs)
        self.mean = X[0].real.copy()
        self.bins = keep[keep > 0]
        self.omega = 2 * np.pi * self.bins / self.period_s
        # one-sided amplitudes: x(t) = mean + 2 Re sum_k X_k exp(i w_k t)
        self.X = X[self.bins] * np.where(2 * self.bins == N, 0.5, 1.0)[:, None]
        self._hydro: dict = {}
        self._basis: dict = {}

    def basis(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(cos, sin) of w_k t, (n, K), cached for the last few time grids (the fit evaluates one grid often)."""
        key = (t.size, float(t[0]) if t.size else 0.0, float(t[-1]) if t.size else 0.0)
        if key not in self._basis:
            if len(self._basis) >= 4:
                self._basis.pop(next(iter(self._basis)))
            ph = np.outer(t, self.omega)
            self._basis[key] = (np.cos(ph), np.sin(ph))
        return self._basis[key]

    def hydro_matrix(self, hydro) -> np.ndarray:
        """(K, 6, 6) w^2 A(w) - i w B(w) at the kept bins: F_k = H_k X_k is the radiation wrench."""
        key = id(hydro)
        if key not in self._hydro:
            A, B = hydro.at(self.omega / (2 * np.pi))
            w = self.omega
            self._hydro[key] = (hydro, w[:, None, None] ** 2 * A - 1j * w[:, None, None] * B)
        return self._hydro[key][1]

    def max_bin(self) -> int:
        return int(self.bins.max()) if self.bins.size else 0


def simulate_period(model: TwinModel, command: PeriodicCommand, t: np.ndarray) -> np.ndarray:
    """The steady-state tared wrench (n, 6) at times ``t`` (s from the start of a period, any values: the response
    is periodic) of the exactly periodic command ``command``: the same model as :func:`simulate_wrench` (servo
    delay and lag exact per line, radiation exact per line, rigid body, buoyancy, drag and the load cell's reading
    in the time domain), without the noise and the drift."""
    m = model
    c = command
    t = np.asarray(t, dtype=float)
    Hs = servo_transfer(c.omega, m.delay_s, m.servo_time_constant_s)[:, None]
    Xs = c.X * Hs
    iw = 1j * c.omega[:, None]
    C, S = c.basis(t)

    def synth(Z):  # 2 Re sum_k Z_k exp(i w_k t)
        return 2.0 * (C @ Z.real - S @ Z.imag)
    p = synth(Xs) + c.mean[None, :]
    pd = synth(iw * Xs)
    pdd = synth(iw * iw * Xs)
    if m.hydro is not None and c.bins.size:
        f_h = synth(np.einsum("kij,kj->ki", c.hydro_matrix(m.hydro), Xs))
    else:
        f_h = np.zeros_like(p)
    W = _cell_wrench(m, p, pd, pdd, f_h)
    z = np.zeros((1, 6))
    rest = _cell_wrench(m, z, z, z, z)
    return _read(m, W) - _read(m, rest)[0]


def hydro_force_periodic(hydro, x_period: np.ndarray, fs: float) -> np.ndarray:
    """Exact steady-state radiation wrench of one period of motion ``x_period`` (N, 6): at every harmonic line
    w_k, F_k = (w_k^2 A(w_k) - i w_k B(w_k)) X_k (the line-by-line form of f = -(A x'' + B x'))."""
    N = x_period.shape[0]
    X = np.fft.rfft(x_period, axis=0)  # (N/2 + 1, 6)
    f = np.fft.rfftfreq(N, 1.0 / fs)
    keep = np.flatnonzero(np.abs(X).max(axis=1) > 1e-12 * max(np.abs(X).max(), 1e-300))
    keep = keep[keep > 0]
    Fk = np.zeros_like(X)
    if keep.size:
        A, B = hydro.at(f[keep])
        w = 2 * np.pi * f[keep]
        H = w[:, None, None] ** 2 * A - 1j * w[:, None, None] * B
        Fk[keep] = np.einsum("kij,kj->ki", H, X[keep])
    return np.fft.irfft(Fk, n=N, axis=0)


def radiation_kernel(hydro, dt: float, t_max: float = 20.0, n_freq: int = 2000):
    """Cummins' retardation kernel K(t) = (2/pi) int_0^inf B(w) cos(w t) dw on t = 0, dt, ..., (n, 6, 6).

    B is taken from ``hydro`` between its frequencies, falls linearly to zero at w = 0 below the first and to zero
    at twice the last frequency above it (a panel table covers only its band). Returns ``(K, A_inf)``, A_inf from
    ``hydro.added_mass_inf`` or, if absent, the added mass at the highest tabulated frequency.
    """
    fq = np.asarray(hydro.frequencies_hz, dtype=float)
    f = np.linspace(0.0, 2.0 * fq[-1], n_freq)
    _, B = hydro.at(np.clip(f, fq[0], fq[-1]))
    taper = np.clip(f / fq[0], 0, 1) * np.clip((2 * fq[-1] - f) / fq[-1], 0, 1)
    B = B * taper[:, None, None]
    w = 2 * np.pi * f
    t = np.arange(int(round(t_max / dt)) + 1) * dt
    # K is band-limited (B vanishes above 2 f_last): evaluate it on a grid of 40 points per period of 2 f_last
    # and interpolate onto t (the cosine transform on the fine grid would cost n_t x n_freq x 36).
    tc = np.linspace(0.0, t[-1], max(2, int(np.ceil(t[-1] * 80 * fq[-1])) + 1))
    weights = np.full(w.size, w[1] - w[0])  # the trapezoidal rule on the uniform grid
    weights[[0, -1]] *= 0.5
    Kc = (2 / np.pi) * np.einsum("tw,wij->tij", np.cos(np.outer(tc, w)) * weights[None, :], B)
    K = np.stack([np.interp(t, tc, Kc[:, i, j]) for i in range(6) for j in range(6)], axis=1).reshape(-1, 6, 6)
    a_inf = getattr(hydro, "added_mass_inf", None)
    if a_inf is None:
        a_inf = hydro.at(np.array([fq[-1]]))[0][0]
    return K, np.asarray(a_inf, dtype=float)


def hydro_force_impulse(hydro, x: np.ndarray, fs: float, kernel=None) -> np.ndarray:
    """Radiation wrench (N, 6) of any motion ``x`` (N, 6) starting at rest, by the impulse response."""
    K, a_inf = kernel if kernel is not None else radiation_kernel(hydro, 1.0 / fs)
    v = np.gradient(x, 1.0 / fs, axis=0)
    a = np.gradient(v, 1.0 / fs, axis=0)
    f = -a @ a_inf.T
    n = x.shape[0]
    for i in range(6):
        for j in range(6):
            if np.any(K[:, i, j]):
                f[:, i] -= signal.fftconvolve(v[:, j], K[:, i, j])[:n] / fs
    return f


def simulate_wrench(model: TwinModel, fs: float, poses: np.ndarray, t_wrench: np.ndarray,
                    periodic: Periodic | None = None, rng: np.random.Generator | None = None,
                    trigger_s: float = 0.0, kernel=None) -> np.ndarray:
    """The tared wrench (M, 6) the load cell reads at times ``t_wrench`` (s, on the command's clock) when the
    datum is commanded ``poses`` (N, 6), sample i due at ``trigger_s + i / fs``, at rest before and after.

    ``periodic`` marks the exactly periodic part of the command (for the exact hydrodynamics); ``rng`` draws the
    noise (none without it). Channels fx fy fz tx ty tz, about the load-cell origin in its axes.
    """
    poses = np.asarray(poses, dtype=float)
    t_wrench = np.asarray(t_wrench, dtype=float)
    m = model
    pad_pre = int(np.ceil(0.05 * fs)) + 2
    pad_post = int(np.ceil((m.delay_s + 10 * m.servo_time_constant_s + 0.5) * fs)) + 2
    x = np.concatenate([np.zeros((pad_pre, 6)), poses, np.zeros((pad_post, 6))])
    t_grid = trigger_s + (np.arange(x.shape[0]) - pad_pre) / fs

    fh = np.zeros_like(x)
    if m.hydro is not None:
        fh = hydro_force_impulse(m.hydro, x, fs, kernel)
        if periodic is not None and m.hydro_method == "periodic":
            s0 = pad_pre + periodic.start
            N = periodic.period_samples
            one = hydro_force_periodic(m.hydro, x[s0:s0 + N], fs)
            fh[s0:s0 + N * periodic.periods] = np.tile(one, (periodic.periods, 1))
    # The servo is linear and time-invariant: it commutes with the (linear) radiation operator.
    xs = servo_response(x, fs, m.servo_time_constant_s)
    fhs = servo_response(fh, fs, m.servo_time_constant_s)

    inside = (t_wrench >= t_grid[0] + m.delay_s) & (t_wrench <= t_grid[-1] + m.delay_s)
    tq = t_wrench[inside] - m.delay_s
    spline = CubicSpline(t_grid, xs, axis=0, bc_type="clamped")
    p, pd, pdd = spline(tq), spline(tq, 1), spline(tq, 2)
    f_h = CubicSpline(t_grid, fhs, axis=0)(tq)

    W_true = np.empty((t_wrench.size, 6))
    W_true[inside] = _cell_wrench(m, p, pd, pdd, f_h)
    rest = _cell_wrench(m, np.zeros((1, 6)), np.zeros((1, 6)), np.zeros((1, 6)), np.zeros((1, 6)))[0]
    W_true[~inside] = rest
    reading = _read(m, W_true) - _read(m, rest[None, :])[0]
    if np.any(m.drift):
        after = np.clip(t_wrench - trigger_s, 0, None)
        reading += np.where((t_wrench >= trigger_s)[:, None],
                            m.drift[None, :] * np.exp(-after / m.drift_time_constant_s)[:, None], 0.0)
    if rng is not None and np.any(m.noise_std):
        reading += rng.standard_normal(reading.shape) * m.noise_std[None, :]
    return reading


def _read(m: TwinModel, W: np.ndarray) -> np.ndarray:
    """What the (possibly faulty) cell reports for true wrenches W (before the tare)."""
    out = W * m.loadcell_gain[None, :]
    kx, ky = m.loadcell_coupling
    if kx or ky:
        fz = W[:, 2]
        out[:, 0] *= 1.0 + kx * fz
        out[:, 1] *= 1.0 + ky * fz
    return out


def _cell_wrench(m: TwinModel, p, pd, pdd, f_h) -> np.ndarray:
    """True wrench (n, 6) the cell exerts on the payload, about the cell's origin in its axes, untared."""
    d = m.datum_in_platform
    RD = rotation_matrix(d[3:])
    r_cg = cg_about_datum(np.asarray(m.payload.cg_in_platform, dtype=float) + m.datum_offset_m, d)  # the true cg
    g_home = gravity_in_datum_home(d, m.gravity)
    R = rotation_matrix(p[:, 3:])
    omega = angular_velocity(p[:, 3:], pd[:, 3:])
    alpha = angular_acceleration(p[:, 3:], pd[:, 3:], pdd[:, 3:])
    load = rigid_body_load(m.payload.mass, r_cg, m.payload.inertia_at_cg, R, omega, alpha, pdd[:, :3], g_home)
    if np.any(m.quadratic_drag):
        v = pd[:, :3]
        f_h = f_h.copy()
        f_h[:, :3] -= m.quadratic_drag[None, :] * np.abs(v) * v
    W = -load - f_h  # on the payload, about the datum, home axes
    if m.buoyancy_volume > 0:
        rb = np.einsum("nij,j->ni", R, RD.T @ (m.buoyancy_centre_in_platform - d[:3]))
        fb = -m.density * m.buoyancy_volume * g_home
        W[:, :3] -= fb[None, :]
        W[:, 3:] -= np.cross(rb, fb[None, :])
    # into the datum's current axes, then to the cell's origin and axes
    F = np.einsum("nji,nj->ni", R, W[:, :3])
    Tq = np.einsum("nji,nj->ni", R, W[:, 3:])
    cell = m.load_cell_in_platform
    if np.any(m.loadcell_misalignment_rad):
        cell = cell + np.concatenate([np.zeros(3), m.loadcell_misalignment_rad])
    X = wrench_transform_matrix(d, cell)
    return np.concatenate([F, Tq], axis=1) @ X.T


class TwinStream:
    """The twin fed as the motion happens (the fake load cell of the live graph).

    ``push(t0, poses)`` appends true datum poses (from the fake motion controller's encoders, through forward
    kinematics) sampled at ``fs`` from time ``t0``; ``wrench(t)`` gives the tared wrench at times ``t`` that lie at
    least ``margin_s`` behind the newest pose (derivatives need a little future). The whole-array
    :func:`simulate_wrench` runs on a sliding window of ``window_s``; before the first pose the platform is at rest.
    The model's own delay and servo lag are not applied (the poses are already the true motion), and the radiation
    loads use the impulse response over the window (keep ``window_s`` longer than their memory for a wet body).
    """

    def __init__(self, model: TwinModel, fs: float, window_s: float = 2.0, margin_s: float = 0.05,
                 rng: np.random.Generator | None = None, smooth_hz: float | None = None):
        self.model = model.with_effects(delay_s=0.0, servo_time_constant_s=0.0)
        # optional zero-phase low-pass of the poses (the strut and cell's mechanical bandwidth): a servo's
        # count-level chatter differentiated twice would otherwise read as large accelerations
        self._sos = None if not smooth_hz else signal.butter(2, smooth_hz, fs=fs, output="sos")
        self.fs = float(fs)
        self.n_window = int(round(window_s * fs))
        self.margin_s = float(margin_s)
        self.rng = rng
        self._t0 = None  # time of self._poses[0]
        self._poses = np.zeros((0, 6))
        self._kernel = None if model.hydro is None else radiation_kernel(model.hydro, 1.0 / fs, min(window_s, 20.0))

    @property
    def newest_s(self) -> float | None:
        return None if self._t0 is None else self._t0 + (self._poses.shape[0] - 1) / self.fs

    def push(self, t0: float, poses) -> None:
        poses = np.asarray(poses, dtype=float).reshape(-1, 6)
        if self._t0 is None:
            self._t0 = float(t0)
        else:
            expect = self._t0 + self._poses.shape[0] / self.fs
            if abs(t0 - expect) > 0.5 / self.fs:
                raise ValueError(f"TwinStream.push: poses from t = {t0:.6f} s, expected the next sample at "
                                 f"{expect:.6f} s (uniform sampling at {self.fs:g} Hz)")
        self._poses = np.concatenate([self._poses, poses])
        extra = self._poses.shape[0] - 2 * self.n_window
        if extra > 0:  # keep two windows: evaluation stays well inside the data
            self._poses = self._poses[extra:]
            self._t0 += extra / self.fs

    def wrench(self, t) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        if self._t0 is None:
            return np.zeros((t.size, 6)) + (0 if self.rng is None else
                                            self.rng.standard_normal((t.size, 6)) * self.model.noise_std)
        newest = self.newest_s
        if t.size and t.max() > newest - self.margin_s + 1e-12:
            raise ValueError(f"TwinStream.wrench: t = {t.max():.6f} s is less than {self.margin_s} s behind the "
                             f"newest pose ({newest:.6f} s)")
        n = self._poses.shape[0]
        # the window starts a little before the earliest time asked for (the spline needs rest or history there)
        lead = int(round(0.1 * self.fs))
        first = int(np.floor((t.min() - self._t0) * self.fs)) if t.size else n
        # a dry body needs only that lead; radiation loads need their memory: the whole window
        a = max(0, first - lead) if self._kernel is None else max(0, min(n - self.n_window, first - lead))
        t_start = self._t0 + a / self.fs
        before = t < t_start
        out = np.empty((t.size, 6))
        window = self._poses[a:]
        if self._sos is not None and window.shape[0] > 30:
            window = signal.sosfiltfilt(self._sos, window, axis=0)
        out[~before] = simulate_wrench(self.model, self.fs, window, t[~before], rng=self.rng,
                                       trigger_s=t_start, kernel=self._kernel)
        if before.any():  # older than the window: at rest only if the stream had not started yet
            if (t[before] >= self._t0 - 1e-12).any() or a > 0:
                raise ValueError("TwinStream.wrench: times before the kept window")
            out[before] = simulate_wrench(self.model, self.fs, np.zeros((1, 6)), t[before], rng=self.rng)
        return out


def untared_rest_reading(model: TwinModel) -> np.ndarray:
    """What the cell reads at home at rest before any tare (6,): the weight (and buoyancy) it carries."""
    z = np.zeros((1, 6))
    return _read(model, _cell_wrench(model, z, z, z, z))[0]
