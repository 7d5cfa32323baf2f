"""Offline identification of a contract bag: total mass and damping matrices (paper eqs. 12-14), ROS-free.

The steps (README, "hexapod-sysid identify"):

1. read the bag and split it into experiments by their ExperimentEvents (:mod:`hexapod_ros.io.bags`);
2. per experiment, cut the excitation (ramps dropped) out of the setpoint stream and the wrench samples that cover
   the same time span (the streams are aligned on their stamps; a wrench clock offset of a fraction of a sample is
   corrected as a phase); periods touched by a gap or by a saturated load-cell sample (the optional
   ``/loadcell/saturation`` topic, aligned with the wrench by ``first_index``) are left out (the longest run of
   whole periods is kept) and listed in ``excluded_periods`` with the reason;
3. move the wrench to ``motion_datum`` and remove the payload's weight as it rotates (CONTRACT.md);
4. the robust LPM per experiment (:mod:`hexapod_ros.core.lpm`), the n_u orthogonal experiments of each
   realization combined, realizations averaged, the pure delay estimated from the phase and removed;
5. eqs. 13 and 14 and the added mass (total minus the solid mass matrix about the datum).

The data arrive as they are to be used: a model's corrections (``identify --model``) are applied by the caller
(:func:`hexapod_ros.app.sysid_job.identify_bag`, with :mod:`hexapod_ros.core.effects.corrections`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hexapod_ros.app.measured_input import (INPUTS, choose_input, imu_acceleration_spectrum, imu_on_grid, imu_uniform,
                                            measured_on_grid)
from hexapod_ros.contract import (DOFS, IMU_TOPIC, SATURATION_TOPIC, SETPOINT_CHANNELS, SETUP_TOPIC, WRENCH_CHANNELS,
                                  WRENCH_TOPIC)
from hexapod_ros.core.loadcell import (cg_about_datum, gravity_in_body, gravity_in_datum_home, solid_mass_matrix,
                                       wrench_transform_matrix)
from hexapod_ros.core.lpm import LpmError, average_realizations, frm_realization, local_polynomial
from hexapod_ros.core.matrices import damping, estimate_delay, frm_from_dynamic_mass, remove_delay, total_mass
from hexapod_ros.io.bags import read_bag, segment_experiments
from hexapod_ros.io.setup import parse_setup

__all__ = ["IdentificationError", "ExperimentData", "Identification", "identify", "read_experiments",
           "experiment_data", "identification_json"]


class IdentificationError(ValueError):
    """A bag or experiment the identification cannot use; the message names the experiment and the reason."""


@dataclass
class ExperimentData:
    """One experiment as the bag holds it: its design (the contract's design_json) and both streams.

    Times are seconds relative to the TRIGGER; ``*_missing`` (n,) bool marks samples lost in gaps (their values are
    meaningless); ``w_saturated`` (m,) bool the wrench samples the load cell flagged saturated (invalid);
    ``w_saturation_unknown`` (m,) bool the wrench samples a bag with ``/loadcell/saturation`` has no valid flag for
    (its block lost, misaligned or NaN: they may be saturated, so they are left out too);
    ``sp`` (n, 6) setpoint poses x y z roll pitch yaw, ``w`` (m, 6) the tared wrench in load_cell.
    ``alignment``: per stream topic how its times were found (``"stamps"`` or ``"trigger_edge:<topic>"``);
    ``t_mp``, ``mp`` (k, 6), ``mp_rate``, ``mp_missing``: the measured pose (``/hexapod/measured_pose``) on its own
    uniform grid, None without one; ``t_imu0``, ``imu`` (k, 6) [specific force, angular rate] in ``imu`` axes,
    ``imu_rate``, ``imu_missing``: the ``/imu/data`` samples on their own uniform grid (sample k at
    ``t_imu0 + k / imu_rate``, placed by the stamps: :func:`hexapod_ros.app.measured_input.imu_uniform`), None without.
    """

    experiment_id: str
    design: dict
    sp_rate: float
    t_sp: np.ndarray
    sp: np.ndarray
    w_rate: float
    t_w: np.ndarray
    w: np.ndarray
    sp_missing: np.ndarray | None = None
    w_missing: np.ndarray | None = None
    w_saturated: np.ndarray | None = None
    w_saturation_unknown: np.ndarray | None = None
    alignment: dict = field(default_factory=dict)
    t_mp: np.ndarray | None = None
    mp: np.ndarray | None = None
    mp_rate: float = 0.0
    mp_missing: np.ndarray | None = None
    t_imu0: float = 0.0
    imu: np.ndarray | None = None
    imu_rate: float = 0.0
    imu_missing: np.ndarray | None = None


@dataclass
class Identification:
    """Everything the identification found; :func:`identification_json` gives the contract's file."""

    frequencies_hz: np.ndarray
    excited_dofs: list
    H: np.ndarray  # (F, 6, 6) dynamic mass force / acceleration, delay removed; NaN columns not excited
    H_std: np.ndarray  # (F, 6, 6) noise std of H
    H_std_total: np.ndarray | None
    G: np.ndarray  # (F, 6, 6) acceleration / force (NaN where not defined)
    G_std: np.ndarray
    total_mass: np.ndarray
    damping: np.ndarray
    added_mass: np.ndarray
    solid_mass: np.ndarray
    delay_s: float
    delay_estimated: bool
    periods_used: dict
    realizations: int
    H_realizations: np.ndarray | None = None
    transient: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    excluded_periods: list = field(default_factory=list)  # [{experiment, periods, reason}] left out of the estimate
    inputs: dict = field(default_factory=dict)  # experiment -> {"input": commanded|measured|imu, "reason": ...}
    # experiment -> "trigger_edge:/loadcell/wrench" | "stamps" (the wrench's), "; /imu/data:stamps" added for the IMU
    alignment: dict = field(default_factory=dict)


def _design_value(design: dict, key: str, eid: str):
    if key not in design:
        raise IdentificationError(f"experiment {eid}: design_json has no {key!r}")
    return design[key]


def _touched(mask, start, n, P):
    """(P,) bool: the periods of ``n`` samples from ``start`` in which ``mask`` has a True sample."""
    if mask is None:
        return np.zeros(P, dtype=bool)
    return np.array([bool(mask[start + p * n:start + (p + 1) * n].any()) for p in range(P)], dtype=bool)


def _whole_periods(missing_sp, missing_w, i0, j0, N, Nw, P, saturated_w=None, unknown_w=None, missing_in=None):
    """Which of the P periods have every setpoint and wrench sample (and no saturated wrench sample, nor one whose
    saturation flag is unknown, nor a lost sample of a measured input on the setpoint grid); returns the longest
    run (start, length)."""
    ok = ~(_touched(missing_sp, i0, N, P) | _touched(missing_w, j0, Nw, P) | _touched(saturated_w, j0, Nw, P)
           | _touched(unknown_w, j0, Nw, P) | _touched(missing_in, i0, N, P))
    best, run_start = (0, 0), None
    for p in range(P + 1):
        if p < P and ok[p]:
            run_start = p if run_start is None else run_start
        elif run_start is not None:
            if p - run_start > best[1]:
                best = (run_start, p - run_start)
            run_start = None
    return ok, best


@dataclass
class _Spectra:
    experiment_id: str
    realization: int
    dofs: tuple
    lines: np.ndarray
    omega: np.ndarray  # (F,) rad/s
    U: np.ndarray  # (F, n_u) acceleration of the excited DOFs at the lines
    Y: np.ndarray  # (F, 6) transient-corrected force spectra (datum)
    C: np.ndarray  # (F, 6, 6)
    T: np.ndarray  # (F, 6) transient estimates
    periods: int
    C_YU: np.ndarray | None = None  # (F, 6, n_u) output-input noise covariance (a measured input), else None
    C_U: np.ndarray | None = None  # (F, n_u, n_u) input noise covariance


@dataclass
class Alignment:
    """Where the excitation of one experiment sits in its two streams (from :func:`align_experiment`)."""

    fs: float  # setpoint rate (the design's)
    N: int  # setpoint samples per period
    P: int  # periods played
    lines: np.ndarray
    dofs: tuple
    nr: int  # ramp-in samples
    Nw: int  # wrench samples per period
    i0: int  # setpoint index of sample 0 of period 0
    j0: int  # wrench index at or just after it
    p0: int  # first period used
    Pu: int  # periods used (the longest run without lost samples)
    delta: float  # s from the excitation's start to wrench sample j0
    t_exc: float  # s, the excitation's start relative to the TRIGGER
    excluded: list = field(default_factory=list)  # [{experiment, periods, reason}]: the periods left out and why


def align_experiment(ex: ExperimentData, warnings: list, missing_in=None, input_name: str = "") -> Alignment:
    """Check one experiment against its design and find its excitation in both streams (ramps excluded, periods
    with lost samples left out; ``missing_in`` (n,) on the setpoint grid: the samples a measured input
    ``input_name`` lost, whose periods are left out too); raises :class:`IdentificationError` naming the
    experiment and the reason."""
    eid = ex.experiment_id
    d = ex.design
    fs = float(_design_value(d, "sample_rate", eid))
    N = int(_design_value(d, "period_samples", eid))
    P = int(_design_value(d, "periods", eid))
    lines = np.asarray(_design_value(d, "excited_lines", eid), dtype=int)
    dofs = tuple(_design_value(d, "dofs", eid))
    unknown = [x for x in dofs if x not in DOFS]
    if unknown or not dofs:
        raise IdentificationError(f"experiment {eid}: design_json dofs {list(dofs)} (unknown: {unknown})")
    if lines.size == 0:
        raise IdentificationError(f"experiment {eid}: design_json has no excited line")
    if abs(ex.sp_rate - fs) > 1e-9 * fs:
        raise IdentificationError(f"experiment {eid}: the setpoint stream runs at {ex.sp_rate:g} Hz but its design "
                                  f"says sample_rate {fs:g} Hz")
    if P < 2:
        raise IdentificationError(f"experiment {eid}: {P} period: the robust LPM needs at least 2 periods to "
                                  "estimate the noise (with one, every DFT bin is a harmonic); record P >= 2")
    nr = float(_design_value(d, "ramp_in_s", eid)) * fs
    nro = float(_design_value(d, "ramp_out_s", eid)) * fs
    if abs(nr - round(nr)) > 1e-6 or abs(nro - round(nro)) > 1e-6:
        raise IdentificationError(f"experiment {eid}: ramp_in_s/ramp_out_s times sample_rate are not whole samples")
    nr = int(round(nr))
    nw_f = N * ex.w_rate / fs
    Nw = int(round(nw_f))
    if abs(nw_f - Nw) > 1e-6 or Nw < 2:
        raise IdentificationError(
            f"experiment {eid}: mismatched rates: a period of {N} setpoint samples at {fs:g} Hz is {nw_f:.6g} wrench "
            f"samples at {ex.w_rate:g} Hz; the wrench rate must give whole samples per period")
    # the first setpoint sample is due at the trigger
    if ex.t_sp.size == 0:
        raise IdentificationError(f"experiment {eid}: no setpoint samples between its TRIGGER and END")
    i_first = int(np.argmin(np.abs(ex.t_sp)))
    if abs(ex.t_sp[i_first]) > 0.5 / fs:
        raise IdentificationError(f"experiment {eid}: no setpoint sample is due at the TRIGGER (nearest "
                                  f"{ex.t_sp[i_first] * 1e3:.3f} ms away)")
    need = P * N + nr + int(round(nro))
    have = ex.t_sp.size - i_first
    if have < need:
        raise IdentificationError(f"experiment {eid}: the setpoint stream holds {have} samples from the TRIGGER, its "
                                  f"design needs {need} (ramps plus {P} periods of {N}): the design disagrees with "
                                  "the recorded stream, or the recording was cut short")
    i0 = i_first + nr
    t_exc = ex.t_sp[i0]
    # the wrench sample at or just after the start of the excitation, shifted back by the delay under test
    j0 = int(np.searchsorted(ex.t_w, t_exc - 1e-9 / ex.w_rate))
    if j0 + 2 * Nw > ex.t_w.size:
        raise IdentificationError(f"experiment {eid}: the wrench stream does not cover two periods of the "
                                  f"excitation (it ends {ex.t_w[-1] - t_exc if ex.t_w.size else 0:.3f} s after "
                                  "the excitation starts)")
    delta = ex.t_w[j0] - t_exc
    P_w = min(P, (ex.t_w.size - j0) // Nw)
    ok, (p0, Pu) = _whole_periods(ex.sp_missing, ex.w_missing, i0, j0, N, Nw, P_w, ex.w_saturated,
                                  ex.w_saturation_unknown, missing_in)
    if P_w < P:
        warnings.append(f"experiment {eid}: the wrench stream covers only {P_w} of {P} periods")
    sat = _touched(ex.w_saturated, j0, Nw, P_w)
    unknown = _touched(ex.w_saturation_unknown, j0, Nw, P_w) & ~sat
    lost_in = _touched(missing_in, i0, N, P_w) & ~sat & ~unknown
    lost = ~ok & ~sat & ~unknown & ~lost_in
    excluded = []
    why = []                                       # the reasons, for the error when too few periods are left
    if sat.any():
        n_sat = int(ex.w_saturated[j0:j0 + P_w * Nw].sum())
        warnings.append(f"experiment {eid}: periods {np.flatnonzero(sat).tolist()} have saturated load-cell samples "
                        f"({n_sat} flagged on {SATURATION_TOPIC}): left out; using periods {p0}..{p0 + Pu - 1}")
        excluded.append({"experiment": eid, "periods": np.flatnonzero(sat).tolist(), "reason": "saturated",
                         "samples": n_sat})
        why.append(f"periods {np.flatnonzero(sat).tolist()} saturated ({n_sat} samples flagged on "
                   f"{SATURATION_TOPIC})")
    if unknown.any():
        n_unk = int(ex.w_saturation_unknown[j0:j0 + P_w * Nw].sum())
        warnings.append(f"experiment {eid}: periods {np.flatnonzero(unknown).tolist()} have {n_unk} wrench samples "
                        f"without a valid {SATURATION_TOPIC} flag (block lost or not aligned with the wrench by "
                        f"first_index, or NaN): they may be saturated, left out; using periods {p0}..{p0 + Pu - 1}")
        excluded.append({"experiment": eid, "periods": np.flatnonzero(unknown).tolist(),
                         "reason": "saturation unknown", "samples": n_unk})
        why.append(f"periods {np.flatnonzero(unknown).tolist()} without a valid saturation flag ({n_unk} samples)")
    if lost.any():
        warnings.append(f"experiment {eid}: periods {np.flatnonzero(lost).tolist()} have lost samples; using "
                        f"periods {p0}..{p0 + Pu - 1}")
        excluded.append({"experiment": eid, "periods": np.flatnonzero(lost).tolist(), "reason": "lost samples"})
        why.append(f"periods {np.flatnonzero(lost).tolist()} with lost samples")
    if lost_in.any():
        n_in = int(missing_in[i0:i0 + P_w * N].sum())
        warnings.append(f"experiment {eid}: periods {np.flatnonzero(lost_in).tolist()} have lost {input_name} "
                        f"samples ({n_in} setpoint-grid samples without a whole interpolation stencil): left out; "
                        f"using periods {p0}..{p0 + Pu - 1}")
        excluded.append({"experiment": eid, "periods": np.flatnonzero(lost_in).tolist(),
                         "reason": f"lost {input_name} samples", "samples": n_in})
        why.append(f"periods {np.flatnonzero(lost_in).tolist()} with lost {input_name} samples")
    apart = [p for p in range(P_w) if ok[p] and not p0 <= p < p0 + Pu]
    if apart:
        excluded.append({"experiment": eid, "periods": apart,
                         "reason": "outside the longest run of whole periods"})
    if Pu < 2:
        raise IdentificationError(f"experiment {eid}: only {Pu} usable whole period(s) of {P_w} in a row"
                                  f"{' (' + '; '.join(why) + ')' if why else ''}: the robust LPM needs at least 2 "
                                  "periods to estimate the noise (none is possible with one)")
    return Alignment(fs, N, P, lines, dofs, nr, Nw, i0, j0, p0, Pu, delta, t_exc, excluded)


#: the name of each measured input's stream in the warnings and excluded_periods
_INPUT_STREAM = {"measured": "measured-pose", "imu": "IMU"}


def _align_with_input(ex: ExperimentData, warnings: list, requested: str | None, imu_in_platform=None):
    """``(Alignment, input, reason, the input on the record's setpoint grid or None)``: the input chosen by
    :func:`hexapod_ros.app.measured_input.choose_input` (measured: poses (n, 6); imu: specific force and angular rate
    (n, 6)); a measured or IMU input whose lost samples leave fewer than 2 whole periods falls back to the
    commanded input, and says so."""
    al = align_experiment(ex, warnings)
    kind, reason = choose_input(ex, requested, al.t_exc, al.t_exc + al.P * al.N / al.fs,
                                imu_in_platform=imu_in_platform, f_top=float(al.lines.max()) * al.fs / al.N)
    if kind == "commanded":
        if requested not in (None, "commanded"):
            warnings.append(f"experiment {ex.experiment_id}: commanded input: {reason}")
        return al, kind, reason, None
    grid = ex.t_sp[al.i0:al.i0 + al.P * al.N]
    values, lost = (measured_on_grid if kind == "measured" else imu_on_grid)(ex, grid)
    missing = np.zeros(ex.t_sp.size, dtype=bool)
    missing[al.i0:al.i0 + al.P * al.N] = lost
    if not missing.any():
        return al, kind, reason, values
    trial: list = []
    try:
        al2 = align_experiment(ex, trial, missing, _INPUT_STREAM[kind])
    except IdentificationError as exc:
        what = "the measured pose's" if kind == "measured" else "the IMU's"
        reason = (f"fell back to the commanded input: {what} gaps leave too few whole periods "
                  f"({str(exc).split(': ', 1)[-1]})")
        warnings.append(f"experiment {ex.experiment_id}: {reason}")
        return al, "commanded", reason, None
    warnings.extend(w for w in trial if w not in warnings)
    return al2, kind, reason + f" (periods {al2.p0}..{al2.p0 + al2.Pu - 1}, around its gaps)", values


def _prepare(ex: ExperimentData, setup, warnings: list, servo_time_constant_s: float = 0.0,
             extra_delay_s: float = 0.0, input: str | None = None) -> dict:  # noqa: A002 - the CLI's name
    """Alignment, checks and the delay-independent spectra of one experiment."""
    al, kind, reason, measured = _align_with_input(ex, warnings, input, setup.imu_in_platform)
    eid, d = ex.experiment_id, ex.design
    if kind != "commanded" and extra_delay_s:  # a model's trigger jitter is of the command: the motion carries it
        extra_delay_s = 0.0
    fs, N, lines, dofs, Nw, i0, j0, p0, Pu = al.fs, al.N, al.lines, al.dofs, al.Nw, al.i0, al.j0, al.p0, al.Pu
    delta, t_exc = al.delta, al.t_exc
    cols = [DOFS.index(x) for x in dofs]
    sp_rec = ex.sp[i0 + p0 * N:i0 + (p0 + Pu) * N]
    # the design must be what was played: power at the excited lines only, nothing on the other DOFs
    X = np.fft.rfft(sp_rec[:, cols], axis=0) / sp_rec.shape[0]  # normalised by the record length (rates differ)
    tot = 0.5 * (np.mean(sp_rec[:, cols] ** 2, axis=0) - np.abs(X[0]) ** 2).sum()  # Parseval, bins 1 .. n/2
    at_lines = (np.abs(X[lines * Pu]) ** 2).sum()
    if tot <= 0 or at_lines < (1 - 1e-3) * tot:
        frac = 1.0 if tot <= 0 else 1 - at_lines / tot
        raise IdentificationError(f"experiment {eid}: the recorded setpoints do not match the design: {100 * frac:.2f}"
                                  f" % of their power is off the design's {lines.size} excited lines")
    others = [c for c in range(6) if c not in cols]
    if others and np.abs(sp_rec[:, others]).max() > 1e-6 * max(np.abs(sp_rec[:, cols]).max(), 1e-12):
        moving = [DOFS[c] for c in others if np.abs(sp_rec[:, c]).max() > 1e-9]
        raise IdentificationError(f"experiment {eid}: DOFs {moving} move but the design excites only {list(dofs)}")
    w_lines = 2 * np.pi * lines * fs / N
    U = -(w_lines ** 2)[:, None] * X[lines * Pu]
    if servo_time_constant_s > 0 and kind == "commanded":  # a known servo lag: the platform's acceleration
        U = U / (1.0 + 1j * w_lines * servo_time_constant_s)[:, None]
    # the wrench in motion_datum; only the bins up to a few harmonics above the band are kept (the LPM's
    # neighbourhoods), with the wrench clock's offset from the excitation's start removed as a phase
    rec_w = slice(j0 + p0 * Nw, j0 + (p0 + Pu) * Nw)
    n_keep = min(Pu * Nw // 2 + 1, Pu * N // 2 + 1, (int(lines.max()) + 8) * Pu + 64)
    X_d = wrench_transform_matrix(setup.load_cell_in_platform, setup.motion_datum_in_platform)
    t_shift = delta + (ex.t_w[rec_w][0] - ex.t_w[j0]) - (ex.t_sp[i0 + p0 * N] - t_exc) - extra_delay_s
    phase = np.exp(-1j * 2 * np.pi * np.arange(n_keep) * ex.w_rate / (Pu * Nw) * t_shift)[:, None]
    Y = np.fft.rfft(ex.w[rec_w] @ X_d.T, axis=0)[:n_keep] * (phase / (Pu * Nw))
    prep = {"U": U, "Y": Y, "phase": phase, "rec_w": rec_w, "lines": lines, "w_lines": w_lines, "Pu": Pu,
            "dofs": dofs, "rotates": bool(np.any(sp_rec[:, 3:])), "n": Pu * Nw, "n_keep": n_keep,
            "realization": int(_design_value(d, "realization", eid)), "extra_delay": float(extra_delay_s),
            "excluded": al.excluded, "input": kind, "input_reason": reason,
            "alignment": ex.alignment.get(WRENCH_TOPIC, "stamps")}
    if kind == "imu":
        prep["alignment"] += f"; {IMU_TOPIC}:stamps"
    if measured is not None:
        # the measured acceleration spectrum at every kept bin (the joint LPM needs the neighbours too)
        f_bins = np.arange(n_keep) * fs / (Pu * N)
        if kind == "measured":
            rec = measured[p0 * N:(p0 + Pu) * N][:, cols]
            prep["A"] = -((2 * np.pi * f_bins) ** 2)[:, None] * (np.fft.rfft(rec, axis=0)[:n_keep] / (Pu * N))
        else:  # the IMU's specific force and rate: the datum acceleration by the spectral inverse, bin by bin
            spec = np.fft.rfft(measured[p0 * N:(p0 + Pu) * N], axis=0)[:n_keep] / (Pu * N)
            prep["A"] = imu_acceleration_spectrum(spec, f_bins, setup)[:, cols]
    return prep


def _weight_spectrum(ex: ExperimentData, setup, prep: dict, delay_s: float) -> np.ndarray:
    """Spectrum (bins kept, 6) of the change of the payload's weight since the tare, as the cell sees it about the
    datum, at the pose commanded ``delay_s`` earlier: added to the wrench, it removes the weight "as it rotates"."""
    pl = setup.payload
    r_cg = cg_about_datum(pl.cg_in_platform, setup.motion_datum_in_platform)
    g_home = gravity_in_datum_home(setup.motion_datum_in_platform, setup.gravity)
    tq = ex.t_w[prep["rec_w"]] - delay_s - prep.get("extra_delay", 0.0)
    ang = np.stack([np.interp(tq, ex.t_sp, ex.sp[:, 3 + a]) for a in range(3)], axis=1)
    change = gravity_in_body(ang, g_home) - g_home[None, :]
    f = pl.mass * change
    W = np.concatenate([f, np.cross(r_cg[None, :], f)], axis=1)
    return np.fft.rfft(W, axis=0)[:prep["n_keep"]] * (prep["phase"] / prep["n"])


def _spectra_at(ex: ExperimentData, setup, prep: dict, delay_s: float, degree) -> _Spectra:
    """The LPM of one experiment: on the force alone (commanded input, noise-free) or on the joint vector
    Z = [Y; U] of force and measured acceleration (errors-in-variables, :mod:`hexapod_ros.core.lpm`)."""
    Y = prep["Y"]
    if prep["rotates"]:
        Y = Y + _weight_spectrum(ex, setup, prep, delay_s)
    A = prep.get("A")
    try:
        Zc, Cz, Tz, _ = local_polynomial(Y if A is None else np.concatenate([Y, A], axis=1), prep["lines"],
                                         prep["Pu"], degree=degree)
    except LpmError as exc:
        raise IdentificationError(f"experiment {ex.experiment_id}: {exc}") from None
    if A is None:
        return _Spectra(ex.experiment_id, prep["realization"], prep["dofs"], prep["lines"], prep["w_lines"],
                        prep["U"], Zc, Cz, Tz, prep["Pu"])
    return _Spectra(ex.experiment_id, prep["realization"], prep["dofs"], prep["lines"], prep["w_lines"],
                    Zc[:, 6:], Zc[:, :6], Cz[:, :6, :6], Tz[:, :6], prep["Pu"], Cz[:, :6, 6:], Cz[:, 6:, 6:])


def identify(experiments: list, setup, *, delay: str | float = "auto", degree: int | None = 2,
             servo_time_constant_s: float = 0.0, experiment_delays: dict | None = None,
             progress=None, input: str | None = None,  # noqa: A002 - the CLI's name
             motion_delay_s: float | None = None) -> Identification:
    """Identify the experiments of a campaign (see the module docstring).

    ``delay``: ``"auto"`` estimates the pure delay from the phase of the diagonal (then a second pass removes the
    weight at the delayed pose and refines it), a number (s) removes that known delay (e.g. found on a dry run),
    ``"none"`` removes none. ``degree``: of the local polynomials (None: no transient suppression, the plain
    average over periods). ``servo_time_constant_s``: a known first-order servo lag (from a diagnosis' model),
    taken out of the motion. ``experiment_delays``: {experiment_id: s} extra delays of single experiments (a
    diagnosis' ``trigger_jitter``), removed from each before they are combined. ``progress(done, total)`` after
    each experiment. ``input``: ``commanded``, ``measured`` or ``imu`` (None: measured where the experiment's
    measured pose covers it, else commanded; :mod:`hexapod_ros.app.measured_input`); a measured or IMU input is
    estimated with its own noise (errors-in-variables) and is not corrected by ``servo_time_constant_s``. The IMU
    input (only when asked for) needs the set-up's ``imu_in_platform``; its samples are placed by their stamps,
    and the experiment's ``alignment`` says so (``...; /imu/data:stamps``). ``motion_delay_s``: a model's delay of
    the platform's motion behind its command (a diagnosis' ``time_delay``): removed like ``delay`` when every
    experiment uses the commanded input; a measured or IMU input already carries it, so ``delay`` is used instead
    (and a warning says so). ``experiment_delays`` and ``servo_time_constant_s`` likewise correct only experiments on
    the commanded input.
    """
    if input not in (None, *INPUTS):
        raise IdentificationError(f"input: expected one of {', '.join(INPUTS)}, got {input!r}")
    if not experiments:
        raise IdentificationError("no complete experiment to identify")
    auto = delay == "auto"
    tau = 0.0 if (auto or delay == "none") else float(delay)
    passes = 2 if auto else 1
    warnings: list = []
    preps = []
    for n, ex in enumerate(experiments):
        preps.append(_prepare(ex, setup, warnings, servo_time_constant_s,
                              float((experiment_delays or {}).get(ex.experiment_id, 0.0)), input))
        if progress is not None:
            progress(n + 1, len(experiments))
    if motion_delay_s is not None:
        if all(p["input"] == "commanded" for p in preps):
            auto, tau, passes = False, float(motion_delay_s), 1
        else:
            warnings.append(f"the model's time_delay ({motion_delay_s * 1e3:.2f} ms, the motion behind its command) "
                            "is not removed: the measured input already carries it")
    if not any(p["rotates"] for p in preps):
        passes = 1  # the weight does not change: one pass gives the same delay
    for it in range(passes):
        spectra = [_spectra_at(ex, setup, p, tau, degree) for ex, p in zip(experiments, preps)]
        result = _combine(spectra, warnings)
        if auto:
            H = remove_delay(result["H"], result["omega"], tau)
            diag = np.stack([H[:, j, j] for j in result["cols"]], axis=1)
            dstd = np.stack([result["H_std"][:, j, j] for j in result["cols"]], axis=1)
            tau += estimate_delay(diag, result["omega"], dstd)
    ident = _finish(result, setup, tau, auto, warnings)
    ident.excluded_periods = [e for p in preps for e in p["excluded"]]
    ident.inputs = {ex.experiment_id: {"input": p["input"], "reason": p["input_reason"]}
                    for ex, p in zip(experiments, preps)}
    ident.alignment = {ex.experiment_id: p["alignment"] for ex, p in zip(experiments, preps)}
    return ident


def _combine(spectra: list, warnings: list) -> dict:
    lines, omega = spectra[0].lines, spectra[0].omega
    for s in spectra:
        if not np.array_equal(s.lines, lines) or not np.allclose(s.omega, omega):
            raise IdentificationError(f"experiment {s.experiment_id}: its excited lines differ from experiment "
                                      f"{spectra[0].experiment_id}'s; identify them separately")
    groups: dict = {}
    for s in spectra:
        groups.setdefault(tuple(sorted(s.dofs, key=DOFS.index)), []).append(s)
    seen: set = set()
    for g in groups:
        if seen & set(g):
            raise IdentificationError(f"experiments excite overlapping DOF sets ({sorted(seen & set(g))} twice); "
                                      "identify them from separate bags")
        seen |= set(g)
    F = lines.size
    H = np.full((F, 6, 6), np.nan, dtype=complex)
    std = np.full((F, 6, 6), np.nan)
    std_total = np.full((F, 6, 6), np.nan)
    out = {"cov_full": None, "H_realizations": None, "have_total": True, "realizations": None}
    for g, members in groups.items():
        n_u = len(g)
        cols = [DOFS.index(x) for x in g]
        by_r: dict = {}
        for s in members:
            by_r.setdefault(s.realization, []).append(s)
        Hs, covs = [], []
        for r in sorted(by_r):
            exps = by_r[r]
            if len(exps) != n_u:
                raise IdentificationError(
                    f"realization {r} of the {list(g)} experiments has {len(exps)} experiment(s); the orthogonal "
                    f"set needs {n_u}, one per excited DOF: {[e.experiment_id for e in exps]}")
            perms = [[list(e.dofs).index(x) for x in g] for e in exps]
            U = np.stack([e.U[:, pm] for e, pm in zip(exps, perms)], axis=2)  # (F, DOF, exp)
            Y = np.stack([e.Y for e in exps], axis=2)  # (F, 6, exp)
            C = np.stack([e.C for e in exps])  # (exp, F, 6, 6)
            C_YU = C_U = None
            if any(e.C_U is not None for e in exps):  # a measured input: its noise enters the covariance
                F_ = U.shape[0]
                C_YU = np.stack([np.zeros((F_, 6, n_u), complex) if e.C_YU is None else e.C_YU[:, :, pm]
                                 for e, pm in zip(exps, perms)])
                C_U = np.stack([np.zeros((F_, n_u, n_u), complex) if e.C_U is None else e.C_U[:, pm][:, :, pm]
                                for e, pm in zip(exps, perms)])
            try:
                Hr, cr = frm_realization(Y, U, C, C_YU, C_U)
            except LpmError as exc:
                raise IdentificationError(f"realization {r} of the {list(g)} experiments: {exc}") from None
            Hs.append(Hr)
            covs.append(cr)
        est = average_realizations(np.array(Hs), np.array(covs))
        out["realizations"] = len(Hs) if out["realizations"] is None else min(out["realizations"], len(Hs))
        H[:, :, cols] = est.H
        std[:, :, cols] = est.std_noise
        if est.std_total is not None:
            std_total[:, :, cols] = est.std_total
        else:
            out["have_total"] = False
        if n_u == 6:
            out["cov_full"] = est.cov_noise
        out["H_realizations"] = est.H_realizations if len(groups) == 1 else None
    if not out["have_total"]:
        warnings.append("one realization only: no total (noise plus nonlinear) covariance; record M >= 2")
    out.update(H=H, H_std=std, H_std_total=std_total if out["have_total"] else None, lines=lines, omega=omega,
               groups=list(groups), cols=sorted(DOFS.index(x) for g in groups for x in g),
               periods={s.experiment_id: s.periods for s in spectra},
               transient={s.experiment_id: np.abs(s.T).max(axis=0) for s in spectra})
    return out


def _finish(result: dict, setup, tau: float, auto: bool, warnings: list) -> Identification:
    w = result["omega"]
    H = remove_delay(result["H"], w, tau)
    cols = result["cols"]
    pl = setup.payload
    M_solid = solid_mass_matrix(pl.mass, cg_about_datum(pl.cg_in_platform, setup.motion_datum_in_platform),
                                pl.inertia_at_cg)
    F = w.size
    G = np.full((F, 6, 6), np.nan, dtype=complex)
    G_std = np.full((F, 6, 6), np.nan)
    if result["cov_full"] is not None:
        # the covariance of H is unchanged by the delay's unit-modulus phase except for its own phase factor,
        # which cancels in the variances
        cov = result["cov_full"]
        G, G_std = frm_from_dynamic_mass(H, cov)
    else:
        for j in cols:
            G[:, j, j] = 1.0 / H[:, j, j]
            G_std[:, j, j] = result["H_std"][:, j, j] / np.abs(H[:, j, j]) ** 2
    Mt = total_mass(H)
    C = damping(H, w)
    added = Mt - M_solid[None]
    return Identification(
        frequencies_hz=w / (2 * np.pi), excited_dofs=[DOFS[c] for c in cols], H=H, H_std=result["H_std"],
        H_std_total=result["H_std_total"], G=G, G_std=G_std, total_mass=Mt, damping=C, added_mass=added,
        solid_mass=M_solid, delay_s=float(tau), delay_estimated=auto, periods_used=result["periods"],
        realizations=result["realizations"], H_realizations=result["H_realizations"],
        transient=result["transient"], warnings=warnings)


def _nested(a: np.ndarray):
    """Nested lists with None for NaN (JSON null)."""
    return [[[None if not np.isfinite(v) else float(v) for v in row] for row in m] for m in a]


def input_name(inputs: dict) -> str:
    """The input every experiment used (commanded, measured or imu), or "mixed"."""
    used = {v["input"] for v in inputs.values()} or {"commanded"}
    return used.pop() if len(used) == 1 else "mixed"


def identification_json(ident: Identification, extra: dict | None = None) -> dict:
    """The contract's ``identification.json`` (plus the project's extra keys, after the contract's)."""
    doc = {
        "frequencies_hz": [float(f) for f in ident.frequencies_hz],
        "reference_frame": "motion_datum",
        "frm_real": _nested(ident.G.real),
        "frm_imag": _nested(ident.G.imag),
        "frm_std": _nested(ident.G_std),
        "total_mass": _nested(ident.total_mass),
        "damping": _nested(ident.damping),
        "added_mass": _nested(ident.added_mass),
        "delay_s": float(ident.delay_s),
        # project keys
        "excited_dofs": ident.excited_dofs,
        "total_mass_std": _nested(ident.H_std / math.sqrt(2)),
        "damping_std": _nested(ident.H_std / math.sqrt(2) * (2 * np.pi * ident.frequencies_hz)[:, None, None]),
        "delay_estimated": ident.delay_estimated,
        "realizations": ident.realizations,
        "periods_used": ident.periods_used,
        "excluded_periods": ident.excluded_periods,
        # the motion the identification used: one name when every experiment used it, else "mixed" (per
        # experiment, with the reason, in "inputs")
        "input": input_name(ident.inputs),
        "inputs": ident.inputs,
        "alignment": ident.alignment,
        "warnings": ident.warnings,
    }
    if extra:
        doc.update(extra)
    return doc


def _uniform(sl, eid: str = ""):
    """(t, data, missing) on the stream's own uniform grid from a bag slice whose lost samples are absent; a
    sample with a NaN or infinite value counts as lost (the reader warns about them). A first_index that jumps far
    beyond what the stamps cover (a corrupt or restarted counter) is an :class:`IdentificationError`."""
    if sl.index.size == 0:
        return np.empty(0), np.empty((0, 6)), np.empty(0, dtype=bool)
    pos = (sl.index - sl.index[0]).astype(np.int64)
    n = int(pos[-1]) + 1
    span = int(round((sl.t[-1] - sl.t[0]) * sl.sample_rate)) + 1 if sl.t.size else 1
    if n > 2 * max(span, sl.index.size) + 1000:
        k = int(np.argmax(np.diff(sl.index)))
        raise IdentificationError(
            f"experiment {eid}: {sl.topic}: first_index jumps by {int(sl.index[k + 1] - sl.index[k])} samples "
            f"after index {int(sl.index[k])} (t={sl.t[k]:.6f} s), while the stamps cover only "
            f"{sl.t[-1] - sl.t[0]:.3f} s: the blocks' first_index is inconsistent with their stamps")
    data = np.zeros((n, sl.data.shape[1]))
    good = np.isfinite(sl.data).all(axis=1)
    data[pos[good]] = sl.data[good]
    missing = np.ones(n, dtype=bool)
    missing[pos[good]] = False
    t = sl.t[0] + np.arange(n) / sl.sample_rate
    return t, data, missing


def _saturated_samples(eid: str, wrench_slice, saturation) -> tuple:
    """``(saturated, unknown)``, each (n,) bool on the wrench slice's uniform grid or None when all False: the
    samples whose index the saturation stream flags (a SampleBlock stream with the one channel ``saturated``,
    published by the load cell node with the wrench's ``first_index`` and rate), and the samples it has no finite
    flag for (its block lost or misaligned, NaN). (None, None) without the stream. A stream at another rate, or
    with other channels, cannot be aligned: :class:`IdentificationError` naming it."""
    if saturation is None or wrench_slice.index.size == 0:
        return None, None
    if tuple(saturation.channels) != ("saturated",):
        raise IdentificationError(f"experiment {eid}: {SATURATION_TOPIC} has channels {list(saturation.channels)}, "
                                  "expected ['saturated'] (one flag per wrench sample)")
    if abs(saturation.sample_rate - wrench_slice.sample_rate) > 1e-9 * wrench_slice.sample_rate:
        raise IdentificationError(f"experiment {eid}: {SATURATION_TOPIC} runs at {saturation.sample_rate:g} Hz, "
                                  f"the wrench at {wrench_slice.sample_rate:g} Hz: its flags cannot be aligned "
                                  "with the wrench samples by first_index")
    i0, i1 = int(wrench_slice.index[0]), int(wrench_slice.index[-1])
    n = i1 - i0 + 1
    idx = np.asarray(saturation.index, dtype=np.int64)
    col = saturation.data[:, 0]
    inside = (idx >= i0) & (idx <= i1)
    idx, col = idx[inside], col[inside]
    finite = np.isfinite(col)
    sat = np.zeros(n, dtype=bool)
    sat[idx[finite & (col > 0.5)] - i0] = True
    known = np.zeros(n, dtype=bool)
    known[idx[finite] - i0] = True
    unknown = ~known & ~sat
    return (sat if sat.any() else None), (unknown if unknown.any() else None)


def experiment_data(record, saturation=None) -> ExperimentData:
    """An :class:`ExperimentData` from one :class:`hexapod_ros.io.bags.ExperimentRecord`; ``saturation``: the
    bag's ``/loadcell/saturation`` :class:`hexapod_ros.io.bags.Stream` (optional)."""
    for sl, want in ((record.setpoint, SETPOINT_CHANNELS), (record.wrench, WRENCH_CHANNELS)):
        if tuple(sl.channels) != tuple(want):
            raise IdentificationError(f"experiment {record.experiment_id}: {sl.topic} has channels "
                                      f"{list(sl.channels)}, the contract's are {list(want)}")
    t_sp, sp, msp = _uniform(record.setpoint, record.experiment_id)
    t_w, w, mw = _uniform(record.wrench, record.experiment_id)
    sat, unknown = _saturated_samples(record.experiment_id, record.wrench, saturation)
    if unknown is not None and mw.any():
        unknown = unknown & ~mw                  # a lost wrench sample is left out as lost already
        unknown = unknown if unknown.any() else None
    ex = ExperimentData(record.experiment_id, record.design, record.setpoint.sample_rate, t_sp, sp,
                        record.wrench.sample_rate, t_w, w, msp if msp.any() else None, mw if mw.any() else None,
                        sat, unknown, {record.wrench.topic: record.wrench.alignment})
    mp = getattr(record, "measured", None)
    if mp is not None and mp.index.size:
        ex.t_mp, ex.mp, mmp = _uniform(mp, record.experiment_id)
        ex.mp_rate, ex.mp_missing = float(mp.sample_rate), (mmp if mmp.any() else None)
        ex.alignment[mp.topic] = mp.alignment
    imu = getattr(record, "imu", None)
    if imu is not None and imu.t.size:
        ex.t_imu0, ex.imu_rate, ex.imu, mi = imu_uniform(imu.t, imu.sample_rate, imu.linear_acceleration,
                                                         imu.angular_velocity)
        ex.imu_missing = mi if mi.any() else None
        ex.alignment[IMU_TOPIC] = "stamps"
    return ex


def read_experiments(path, setup=None):
    """A contract bag's finished experiments: ``(ExperimentData list, setup, recording warnings)``; ``setup``
    overrides the bag's ``/hexapod/setup``. Raises :class:`IdentificationError` without a set-up or an experiment."""
    rec = read_bag(path)
    warnings = list(rec.warnings)
    if setup is None:
        if not rec.setup_text:
            raise IdentificationError(f"{path}: no {SETUP_TOPIC} message; give the set-up YAML (--setup)")
        setup = parse_setup(rec.setup_text, f"{path}: {SETUP_TOPIC}")
    records = segment_experiments(rec, warnings)
    if not records:
        raise IdentificationError(f"{path}: no finished experiment (START, TRIGGER, END) in the bag"
                                  + (f": {'; '.join(warnings)}" if warnings else ""))
    saturation = rec.streams.get(SATURATION_TOPIC)
    return [experiment_data(r, saturation) for r in records], setup, warnings
