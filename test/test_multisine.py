"""Part B: orthogonal multisine excitation (core/multisine/), its design file and trajectories (io/design.py), the
safety check of a design (core/excitation_check.py), the plots (io/plots.py) and ``hexapod-multisine`` in-process.

Small designs throughout (a few lines, 1 Hz resolution, low sample rates) so that each test takes well under two
seconds; the optimiser runs only where it is the point, with a short schedule. Expected values are computed here
by other routes: the multisine as an explicit sum of cosines and its derivatives analytically, the frequency
response matrix of a random state-space system from its matrices, Schroeder's phases as the baseline.
"""
from __future__ import annotations

import contextlib
import csv
import inspect
import io
import json

import numpy as np
import pytest
import yaml

from hexapod_ros.cli.multisine import load_spec, main
from hexapod_ros.cli.plan import main as plan_main
from hexapod_ros.io.config import ConfigError, config_dir
from hexapod_ros.core.excitation_check import check_design, largest_passing_scale, search_scale
from hexapod_ros.contract import DOFS
from hexapod_ros.core.limits import check_trajectory
from hexapod_ros.core.multisine import (SEGMENT_EXCITATION, SEGMENT_RAMP_IN, SEGMENT_RAMP_OUT, MultisineError,
                                        MultisineSpec, crest_factor, design_multisine, experiment_phases,
                                        experiment_signal, multisine, optimise_phases, relative_amplitudes,
                                        random_phases, realization_crest_factors, schroeder_phases)
from hexapod_ros.io.design import (FORMAT, DesignFileError, design_to_dict, load_design, read_design,
                                   write_crest_factors_csv, write_design, write_experiment_trajectories)
from hexapod_ros.io.trajectory import read_trajectory_file

ALL6 = ("x", "y", "z", "roll", "pitch", "yaw")


def small_spec(**kw) -> MultisineSpec:
    """A small design: 1 Hz resolution, 50 Hz sample rate (N = 50), lines 2..8, two periods, two realizations."""
    dofs = tuple(kw.pop("dofs", ("x", "roll")))
    args = dict(dofs=dofs, f_min=2.0, f_max=8.0, resolution=1.0, sample_rate=50.0, periods=2, realizations=2,
                ramp_s=0.2, spectrum="flat_displacement",
                peak={d: (0.005 if d in ("x", "y", "z") else 0.02) for d in dofs}, seed=7)
    args.update(kw)
    return MultisineSpec(**args)


def short_optimiser_options() -> dict:
    """A short p schedule for tests where the optimiser runs but its final quality is not the point (only the
    options that optimise_phases accepts: its signature is being improved)."""
    params = inspect.signature(optimise_phases).parameters
    wanted = {"p_schedule": (2, 4, 8, 16, 32), "maxiter": 60}
    return {k: v for k, v in wanted.items() if k in params}


def analytic(design, experiment, dof_index, t):
    """u(t), u'(t), u''(t) of one DOF of one experiment as explicit sums of cosines (t from sample 0 of period 0)."""
    r, e = design.locate(experiment)
    A = design.amplitudes[dof_index]
    ph = design.phases[r, e, dof_index]
    w = 2 * np.pi * design.spec.f0 * design.lines
    arg = np.multiply.outer(np.atleast_1d(t), w) + ph
    return ((A * np.cos(arg)).sum(-1), (-A * w * np.sin(arg)).sum(-1), (-A * w ** 2 * np.cos(arg)).sum(-1))


# --------------------------------------------------------------------------------------------- the signal
def test_excitation_is_exactly_periodic_and_is_the_designed_cosine_sum():
    d = design_multisine(small_spec(periods=4, realizations=1), optimise=False)
    s = d.spec
    N, nr = s.period_samples, s.ramp_samples
    for i in range(d.n_experiments):
        t, P, seg = experiment_signal(d, i)
        exc = P[nr:nr + s.periods * N]
        for p in range(1, s.periods):
            np.testing.assert_allclose(exc[p * N:(p + 1) * N], exc[:N], rtol=0, atol=1e-12 * np.abs(exc).max())
        # the excitation is sum_k A_k cos(2 pi k f0 t + phi_k) with t = 0 at the first sample after the ramp-in
        tt = np.arange(N) / s.sample_rate
        for j, dof in enumerate(s.dofs):
            u, _, _ = analytic(d, i, j, tt)
            np.testing.assert_allclose(exc[:N, DOFS.index(dof)], u, rtol=0, atol=1e-12 * np.abs(u).max())
        # DOFs that are not excited stay at zero, ramps included
        for dof in set(ALL6) - set(s.dofs):
            assert not P[:, DOFS.index(dof)].any()
        assert t[0] == 0 and np.allclose(np.diff(t), 1 / s.sample_rate, rtol=1e-12, atol=0)


@pytest.mark.parametrize("spectrum", ["flat_displacement", "flat_acceleration", "weighted"])
def test_energy_only_at_the_excited_lines(spectrum):
    extra = {"weights": (1.0, 0.5, 2.0, 1.0, 0.25, 1.5, 1.0)} if spectrum == "weighted" else {}
    d = design_multisine(small_spec(dofs=("y", "z", "yaw"), spectrum=spectrum, periods=3, **extra),
                         optimise=False)
    s = d.spec
    P_, N = s.periods, s.period_samples
    assert d.lines.tolist() == list(range(2, 9))
    rel = relative_amplitudes(s, d.lines)
    for i in range(d.n_experiments):
        _, P, seg = experiment_signal(d, i)
        exc = P[seg == SEGMENT_EXCITATION]
        assert exc.shape[0] == P_ * N
        for j, dof in enumerate(s.dofs):
            X = np.abs(np.fft.rfft(exc[:, DOFS.index(dof)])) * 2 / (P_ * N)
            on = d.lines * P_  # bins of the excited lines in an FFT over P periods
            off = np.setdiff1d(np.arange(X.size), on)
            assert X[off].max() < 1e-10 * X[on].max()
            np.testing.assert_allclose(X[on], d.amplitudes[j], rtol=1e-9)
            # the amplitude spectrum has the requested shape
            np.testing.assert_allclose(X[on] / X[on].max(), rel / rel.max(), rtol=1e-9)
    if spectrum == "flat_acceleration":
        w = 2 * np.pi * s.f0 * d.lines
        np.testing.assert_allclose(d.amplitudes[0] * w ** 2, (d.amplitudes[0] * w ** 2)[0], rtol=1e-12)


def test_each_dof_reaches_its_peak_exactly_over_its_experiments():
    d = design_multisine(small_spec(dofs=("x", "pitch"), realizations=1), optimise=False)
    peaks = np.zeros(2)
    for i in range(d.n_experiments):
        _, P, seg = experiment_signal(d, i)
        exc = P[seg == SEGMENT_EXCITATION]
        peaks = np.maximum(peaks, np.abs(exc[:, [0, 4]]).max(0))
    np.testing.assert_allclose(peaks, [d.spec.peak["x"], d.spec.peak["pitch"]], rtol=1e-12)


def _stencils(x0, x1, x2, x3, dt):
    """One-sided second-order first and second derivatives at x0 from x0..x3 going away from it."""
    return (-3 * x0 + 4 * x1 - x2) / (2 * dt), (2 * x0 - 5 * x1 + 4 * x2 - x3) / dt ** 2


@pytest.mark.parametrize("spectrum", ["flat_displacement", "flat_acceleration"])
def test_ramps_are_continuous_in_value_slope_and_curvature_and_start_and_end_at_rest(spectrum):
    # a fine grid (2 kHz) so that one-sided differences of the samples estimate the derivatives to ~1e-4
    d = design_multisine(small_spec(dofs=("x", "roll"), f_min=1.0, f_max=3.0, sample_rate=2000.0, ramp_s=0.5,
                                    realizations=1, spectrum=spectrum), optimise=False)
    s = d.spec
    dt, N, nr = 1 / s.sample_rate, s.period_samples, s.ramp_samples
    w = 2 * np.pi * s.f0 * d.lines
    for i in range(d.n_experiments):
        t, P, seg = experiment_signal(d, i)
        # flags: nr ramp-in samples, P N excitation samples, nr ramp-out samples
        assert seg.dtype == np.int8 and seg.size == s.periods * N + 2 * nr
        assert (seg[:nr] == SEGMENT_RAMP_IN).all() and (seg[-nr:] == SEGMENT_RAMP_OUT).all()
        assert (seg[nr:-nr] == SEGMENT_EXCITATION).all()
        for j, dof in enumerate(s.dofs):
            x = P[:, DOFS.index(dof)]
            u0, du0, ddu0 = (float(v[0]) for v in analytic(d, i, j, 0.0))
            A = d.amplitudes[j]
            S0, S1, S2 = A.sum(), (A * w).sum(), (A * w ** 2).sum()
            # ramp-in -> period 0: the junction sample is the multisine's u(0); backward differences over the
            # ramp samples before it give the multisine's slope and curvature there
            assert x[nr] == pytest.approx(u0, abs=1e-12 * S0)
            slope, curv = _stencils(x[nr], x[nr - 1], x[nr - 2], x[nr - 3], -dt)
            assert abs(slope - du0) < 1e-3 * S1 and abs(curv - ddu0) < 1e-3 * S2, (dof, slope, du0, curv, ddu0)
            # and a ramp that only matched the value (or the value and the slope) would be far off here
            assert abs(du0) > 0.02 * S1 or abs(ddu0) > 0.02 * S2
            # last period -> ramp-out: forward differences from the last excitation sample u(-dt) over the ramp-out
            k = nr + s.periods * N  # the first ramp-out sample
            um, dum, ddum = (float(v[0]) for v in analytic(d, i, j, -dt))
            assert x[k - 1] == pytest.approx(um, abs=1e-12 * S0)
            slope, curv = _stencils(x[k - 1], x[k], x[k + 1], x[k + 2], dt)
            assert abs(slope - dum) < 1e-3 * S1 and abs(curv - ddum) < 1e-3 * S2, (dof, slope, dum, curv, ddum)
            # starts at rest ...
            assert x[0] == 0.0
            slope, curv = _stencils(x[0], x[1], x[2], x[3], dt)
            assert abs(slope) < 1e-3 * S1 and abs(curv) < 1e-3 * S2
            # ... and ends at rest: the last ramp-out sample is the pose at rest
            assert x[-1] == 0.0
            slope, curv = _stencils(x[-1], x[-2], x[-3], x[-4], -dt)
            assert abs(slope) < 1e-3 * S1 and abs(curv) < 1e-2 * S2


def test_ramps_stay_within_the_designed_peak():
    d = design_multisine(MultisineSpec(dofs=("x",), peak={"x": 0.01}, sample_rate=200.0, periods=1, seed=5,
                                       spectrum="flat_displacement"), optimise=False)
    for i in range(d.n_experiments):
        _, P, seg = experiment_signal(d, i)
        assert np.abs(P[seg != SEGMENT_EXCITATION, 0]).max() <= d.spec.peak["x"] * (1 + 1e-9)


# ------------------------------------------------------------------------------------------ orthogonality
def random_stable_system(rng, n_in: int, n_out: int = 6, n_states: int = 10, radius: float = 0.8):
    A = rng.standard_normal((n_states, n_states))
    A *= radius / np.abs(np.linalg.eigvals(A)).max()
    return A, rng.standard_normal((n_states, n_in)), rng.standard_normal((n_out, n_states)), \
        rng.standard_normal((n_out, n_in))


def simulate(A, B, C, D, u):
    """y[t] = C x[t] + D u[t], x[t+1] = A x[t] + B u[t], from rest; u (T, n_in) -> y (T, n_out)."""
    x = np.zeros(A.shape[0])
    y = np.empty((u.shape[0], C.shape[0]))
    for k in range(u.shape[0]):
        y[k] = C @ x + D @ u[k]
        x = A @ x + B @ u[k]
    return y


def frf(A, B, C, D, lines, N):
    """C (zI - A)^-1 B + D at z = exp(j 2 pi k / N) for each line k: (F, n_out, n_in)."""
    eye = np.eye(A.shape[0])
    return np.stack([C @ np.linalg.solve(np.exp(2j * np.pi * k / N) * eye - A, B) + D for k in lines])


def recover_frm(design, realization, system):
    """G(k) = Y(k) U(k)^-1 from the n_u experiments of one realization, the last of the periods of each."""
    s = design.spec
    N, n_u = s.period_samples, design.n_u
    cols = [DOFS.index(dof) for dof in s.dofs]
    Y = np.empty((design.lines.size, 6, n_u), dtype=complex)
    U = np.empty((design.lines.size, n_u, n_u), dtype=complex)
    for e in range(n_u):
        _, P, _ = experiment_signal(design, realization * n_u + e, with_ramps=False)
        u = P[:, cols]
        y = simulate(*system, u)
        U[:, :, e] = np.fft.fft(u[-N:], axis=0)[design.lines]
        Y[:, :, e] = np.fft.fft(y[-N:], axis=0)[design.lines]
    G = np.linalg.solve(np.swapaxes(U, 1, 2), np.swapaxes(Y, 1, 2)).swapaxes(1, 2)  # Y U^-1
    return G, U


def assert_orthogonal(U, design):
    """U(k) U(k)^H = n_u diag(|U_i(k)|^2): the experiments' input vectors are orthogonal at every line."""
    for k in range(U.shape[0]):
        M = U[k] @ U[k].conj().T
        off = M - np.diag(np.diag(M))
        assert np.abs(off).max() < 1e-10 * np.abs(np.diag(M)).max()


def test_orthogonal_multisine_recovers_a_6x6_frequency_response_matrix_exactly():
    spec = small_spec(dofs=ALL6, sample_rate=64.0, f_min=1.0, f_max=12.0, periods=4, realizations=2, ramp_s=0.25)
    d = design_multisine(spec, optimise=False)
    rng = np.random.default_rng(2024)
    system = random_stable_system(rng, 6)
    G_true = frf(*system, d.lines, spec.period_samples)
    for r in range(spec.realizations):
        G, U = recover_frm(d, r, system)
        assert_orthogonal(U, d)
        err = np.abs(G - G_true).max() / np.abs(G_true).max()
        assert err < 1e-8, (r, err)


@pytest.mark.parametrize("dofs", [("x",), ("x", "roll"), ("y", "z", "yaw"), ("x", "y", "pitch", "yaw"),
                                  ("x", "y", "z", "roll", "pitch")])
def test_orthogonal_multisine_recovers_the_frm_for_1_to_5_dofs(dofs):
    spec = small_spec(dofs=dofs, sample_rate=64.0, f_min=1.0, f_max=12.0, periods=4, realizations=1, ramp_s=0.25)
    d = design_multisine(spec, optimise=False)
    system = random_stable_system(np.random.default_rng(len(dofs)), len(dofs))
    G, U = recover_frm(d, 0, system)
    assert_orthogonal(U, d)
    G_true = frf(*system, d.lines, spec.period_samples)
    assert np.abs(G - G_true).max() / np.abs(G_true).max() < 1e-8


def test_optimised_phases_keep_the_orthogonality_exact():
    spec = small_spec(dofs=("x", "y", "yaw"), sample_rate=64.0, f_min=1.0, f_max=8.0, periods=4, realizations=1, ramp_s=0.25)
    d = design_multisine(spec, **short_optimiser_options())
    assert d.optimised
    np.testing.assert_allclose(np.exp(1j * d.phases[0]), np.exp(1j * experiment_phases(d.a[0], d.b[0])),
                               atol=1e-12)
    system = random_stable_system(np.random.default_rng(5), 3)
    G, U = recover_frm(d, 0, system)
    assert_orthogonal(U, d)
    G_true = frf(*system, d.lines, spec.period_samples)
    assert np.abs(G - G_true).max() / np.abs(G_true).max() < 1e-8


# ------------------------------------------------------------------------------------------- crest factors
@pytest.fixture(scope="module")
def optimised_small():
    """A SISO design with 10 lines, optimised with a short schedule, and its spec."""
    spec = small_spec(dofs=("x",), f_min=1.0, f_max=10.0, sample_rate=50.0, realizations=1, seed=3)
    return design_multisine(spec, **short_optimiser_options())


def test_optimised_crest_factors_are_below_schroeder_phases(optimised_small):
    d = optimised_small
    s = d.spec
    rel = relative_amplitudes(s, d.lines)
    w = 2 * np.pi * s.f0 * d.lines
    N = s.period_samples
    sch = schroeder_phases(rel)
    baseline = np.array([crest_factor(multisine(rel, sch, d.lines, N)),
                         crest_factor(multisine(rel * w ** 2, sch, d.lines, N))])
    worst = d.crest.reshape(-1, 2).max(0)
    assert worst[0] < baseline[0] and worst[1] < baseline[1], (worst, baseline)
    # the design's crest factors are those of its signals
    _, P, seg = experiment_signal(d, 0)
    x = P[seg == SEGMENT_EXCITATION, 0][:N]
    assert crest_factor(x) == pytest.approx(d.crest[0, 0, 0, 0], rel=1e-12)


def test_optimised_crest_factors_below_schroeder_for_an_orthogonal_pair():
    spec = small_spec(dofs=("x", "y"), f_min=1.0, f_max=8.0, sample_rate=50.0, realizations=1, seed=11)
    d = design_multisine(spec, **short_optimiser_options())
    rel = relative_amplitudes(spec, d.lines)
    n_u, F = 2, d.lines.size
    # Schroeder's phases in the same orthogonal structure: a_i = Schroeder, b_e = 0
    ph = experiment_phases(np.tile(schroeder_phases(rel), (n_u, 1)), np.zeros((n_u, F)))
    w = 2 * np.pi * spec.f0 * d.lines
    N = spec.period_samples
    base_d = crest_factor(multisine(rel, ph, d.lines, N)).max()
    base_a = crest_factor(multisine(rel * w ** 2, ph, d.lines, N)).max()
    assert d.crest[..., 0].max() < base_d and d.crest[..., 1].max() < base_a


def test_the_same_seed_gives_the_same_design_and_another_seed_another(optimised_small):
    again = design_multisine(optimised_small.spec, **short_optimiser_options())
    assert np.array_equal(again.phases, optimised_small.phases)
    assert np.array_equal(again.amplitudes, optimised_small.amplitudes)
    assert np.array_equal(experiment_signal(again, 0)[1], experiment_signal(optimised_small, 0)[1])
    a = design_multisine(small_spec(seed=5), optimise=False)
    b = design_multisine(small_spec(seed=5), optimise=False)
    c = design_multisine(small_spec(seed=6), optimise=False)
    assert np.array_equal(a.phases, b.phases)
    assert np.array_equal(experiment_signal(a, 3)[1], experiment_signal(b, 3)[1])
    assert not np.allclose(a.phases, c.phases)
    # realizations have fresh phases
    assert not np.allclose(a.phases[0], a.phases[1])


# --------------------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("change, words", [
    (dict(f_max=30.0), ["f_max", "Nyquist"]),
    (dict(f_min=0.2, f_max=0.5), ["below the resolution"]),
    (dict(resolution=0.3), ["resolution", "whole samples"]),
    (dict(f_min=2.2, f_max=2.8), ["no line"]),
    (dict(dofs=("x", "surge"), peak={"x": 0.01, "surge": 0.01}), ["unknown DOF", "surge"]),
    (dict(dofs=("x", "x"), peak={"x": 0.01}), ["listed twice"]),
    (dict(spectrum="weighted", weights=(1.0, 2.0)), ["weights", "7"]),
    (dict(spectrum="weighted"), ["weights"]),
    (dict(dofs=("x", "roll"), peak={"x": 0.01}), ["peak.roll"]),
    (dict(peak={"x": 0.01, "roll": -0.01}), ["peak.roll"]),
    (dict(f_min=5.0, f_max=3.0), ["f_min", "above f_max"]),
    (dict(ramp_s=0.013), ["ramp_s", "whole number of samples"]),
    (dict(periods=0), ["periods"]),
])
def test_bad_specs_are_refused_with_a_message_naming_the_value(change, words):
    with pytest.raises(MultisineError) as exc:
        small_spec(**change)
    for w in words:
        assert w in str(exc.value), (w, str(exc.value))


SMALL_YAML = {
    "description": "test", "dofs": ["x", "roll"], "band_hz": [1.0, 4.0], "resolution_hz": 1.0,
    "sample_rate_hz": 100.0, "periods": 2, "realizations": 2, "ramp_s": 0.2, "spectrum": "flat_displacement",
    "translation_peak_m": 0.004, "rotation_ratio": 4.0, "seed": 3,
}


def run_cli(*argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def write_spec(path, doc=None, **changes):
    d = dict(SMALL_YAML if doc is None else doc)
    for k, v in changes.items():
        if v is None:
            d.pop(k, None)
        else:
            d[k] = v
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path


def test_spec_yaml_gives_the_spec_with_peaks_from_the_ratio_and_overrides(tmp_path):
    s = load_spec(write_spec(tmp_path / "a.yaml", dofs=["x", "z", "roll", "yaw"], peak={"z": 0.002, "yaw": 0.05}))
    assert s.dofs == ("x", "z", "roll", "yaw")
    assert s.peak == {"x": 0.004, "z": 0.002, "roll": pytest.approx(0.016), "yaw": 0.05}
    assert (s.f_min, s.f_max, s.resolution, s.sample_rate, s.periods, s.realizations, s.ramp_s, s.seed) == \
        (1.0, 4.0, 1.0, 100.0, 2, 2, 0.2, 3)
    # a command-line override replaces the file's key
    s2 = load_spec(tmp_path / "a.yaml", {"seed": 9, "translation_peak_m": 0.001})
    assert s2.seed == 9 and s2.peak == {"x": 0.001, "z": 0.002, "roll": pytest.approx(0.004), "yaw": 0.05}
    s3 = load_spec(write_spec(tmp_path / "b.yaml"), {"dofs": ["x"]})
    assert s3.dofs == ("x",) and s3.peak == {"x": 0.004}
    # the shipped specs load and are the paper's Table 1
    siso = load_spec(config_dir() / "multisine_siso_surge.yaml")
    assert siso.dofs == ("x",) and siso.peak == {"x": 0.01} and (siso.f_min, siso.f_max, siso.resolution) == \
        (0.4, 2.35, 0.05) and siso.periods == 10 and siso.realizations == 2 and siso.sample_rate == 1000
    mimo = load_spec(config_dir() / "multisine_mimo.yaml")
    assert mimo.dofs == ALL6 and mimo.peak["x"] == 0.005 and mimo.realizations == 2


@pytest.mark.parametrize("changes, words", [
    (dict(band_hz=None), ["band_hz", "missing"]),
    (dict(periods=None), ["periods", "missing"]),
    (dict(bandwidth=[1, 2]), ["unknown key", "bandwidth"]),
    (dict(band_hz=[2.0]), ["band_hz", "2 numbers"]),
    (dict(periods=2.5), ["periods", "whole number"]),
    (dict(spectrum="pink"), ["spectrum", "flat_displacement"]),
    (dict(dofs=["x", "heave"]), ["dofs", "heave"]),
    (dict(dofs=["x", "x"]), ["dofs", "more than once"]),
    (dict(rotation_ratio=None), ["rotation_ratio", "missing", "roll"]),
    (dict(translation_peak_m=None), ["translation_peak_m", "missing"]),
    (dict(peak={"z": 0.01}), ["peak.z", "not among"]),
    (dict(peak={"x": "big"}), ["peak.x", "number"]),
    (dict(weights=[1, 2]), ["weights", "only for spectrum: weighted"]),
    (dict(spectrum="weighted", weights=[1, 2]), ["weights", "4 positive"]),
    (dict(band_hz=[2.0, 60.0]), ["Nyquist"]),
    (dict(resolution_hz=0.3), ["whole samples"]),
])
def test_bad_spec_yaml_is_refused_naming_the_file_and_key(tmp_path, changes, words):
    p = write_spec(tmp_path / "bad.yaml", **changes)
    code, out, err = run_cli("design", p, "--out", tmp_path / "out", "--no-clearance", "--quiet")
    assert code == 2, (out, err)
    assert str(p) in err and "error" in err
    for w in words:
        assert w in err, (w, err)
    assert not (tmp_path / "out").exists()
    # and the library raises the matching exception types
    with pytest.raises((ConfigError, MultisineError)):
        load_spec(p)


def test_malformed_spec_yaml_and_missing_file_are_refused(tmp_path):
    p = tmp_path / "broken.yaml"
    p.write_text("dofs: [x\nband_hz: 1\n")
    code, _, err = run_cli("design", p, "--out", tmp_path / "o", "--no-clearance", "--quiet")
    assert code == 2 and "malformed YAML" in err and str(p) in err
    code, _, err = run_cli("design", tmp_path / "nope.yaml", "--out", tmp_path / "o", "--no-clearance", "--quiet")
    assert code == 2 and "cannot read" in err
    p.write_text("- 1\n- 2\n")
    code, _, err = run_cli("design", p, "--out", tmp_path / "o", "--no-clearance", "--quiet")
    assert code == 2 and "mapping" in err


def test_amplitudes_the_hexapod_cannot_reach_are_refused_with_the_constraint_and_scale(tmp_path):
    out = tmp_path / "huge"
    out.mkdir()
    (out / "experiment_00.npz").write_bytes(b"an old trajectory that must not survive")
    p = write_spec(tmp_path / "huge.yaml", dofs=["x"], translation_peak_m=0.6, realizations=1, rotation_ratio=None)
    code, stdout, err = run_cli("design", p, "--out", out, "--no-clearance", "--quiet", "--no-optimise")
    assert code == 1, (stdout, err)
    assert "REFUSED" in err and "stroke" in err and "scale" in err
    m = [line for line in stdout.splitlines() if line.strip().startswith("0 FAIL")]
    assert m and "stroke" in m[0] and "scale the amplitude by at most" in m[0]
    doc = json.loads((out / "design.json").read_text())
    assert doc["safety"]["passed"] is False
    ex = doc["experiments"][0]
    assert ex["trajectory"] is None and ex["safety"]["passed"] is False and "stroke" in ex["safety"]["failed"]
    scale = ex["safety"]["max_amplitude_scale"]
    assert 0 < scale < 1 and f"{scale:.3f}" in m[0]
    assert not list(out.glob("experiment_*.npz"))
    assert (out / "safety_reports.json").is_file() and (out / "crest_factors.png").is_file()


# ------------------------------------------------------------------------------- design file, trajectories
def test_design_file_round_trip_rebuilds_the_design_bit_for_bit(tmp_path):
    d = design_multisine(small_spec(dofs=("x", "y", "yaw"), spectrum="weighted",
                                    weights=(1.0, 0.3, 2.0, 1.0, 0.25, 1.5, 1.0)), **short_optimiser_options())
    path = write_design(tmp_path / "design.json", d)
    back = load_design(path)
    assert back.spec == d.spec
    for name in ("lines", "amplitudes", "phases", "a", "b", "crest"):
        assert np.array_equal(getattr(back, name), getattr(d, name)), name
    assert back.optimised == d.optimised
    for i in range(d.n_experiments):
        for x, y in zip(experiment_signal(back, i), experiment_signal(d, i)):
            assert np.array_equal(x, y)
        assert back.design_json(i) == d.design_json(i)
    doc = read_design(path)
    assert doc["format"] == FORMAT and doc["period_samples"] == 50 and doc["excited_lines"] == list(range(2, 9))
    assert doc["spec"]["band_hz"] == [2.0, 8.0] and doc["spec"]["weights"][1] == 0.3
    assert doc["experiments"][4]["realization"] == 1 and doc["experiments"][4]["experiment_in_realization"] == 1
    dj = doc["experiments"][4]["design_json"]
    for key in ("experiment", "realization", "sample_rate", "period_samples", "periods", "ramp_in_s", "ramp_out_s",
                "excited_lines", "dofs", "amplitudes", "phases", "crest_factors"):
        assert key in dj, key
    assert doc["optimisation"]["worst_crest_factor"]["displacement"] == pytest.approx(d.crest[..., 0].max())


def _edit(doc, dotted, value=..., delete=False):
    node = doc
    parts = dotted.split(".")
    for p in parts[:-1]:
        node = node[int(p)] if isinstance(node, list) else node[p]
    last = parts[-1]
    if delete:
        del node[last]
    else:
        node[int(last) if isinstance(node, list) else last] = value


@pytest.mark.parametrize("dotted, value, delete, words", [
    ("format", "hexapod_ros.multisine/0", False, ["format", "hexapod_ros.multisine/1"]),
    ("format", None, True, ["format", "missing"]),
    ("spec.seed", None, True, ["spec.seed", "missing"]),
    ("spec.band_hz", [2.0, 40.0], False, ["spec", "Nyquist"]),
    ("amplitudes.roll", None, True, ["amplitudes.roll", "missing"]),
    ("amplitudes.x", [0.1, 0.2], False, ["amplitudes.x", "shape"]),
    ("period_samples", 49, False, ["period_samples"]),
    ("experiments.1.design_json.phases.x", None, True, ["experiments[1].design_json.phases.x", "missing"]),
    ("experiments.2.design_json.phases.x.0", 1.0, False, ["orthogonal"]),
    ("experiments.0.design_json.realization", 1, False, ["experiments[0].design_json.realization"]),
    ("free_phases", None, True, ["free_phases", "missing"]),
])
def test_a_bad_design_file_is_refused_naming_the_key(tmp_path, dotted, value, delete, words):
    d = design_multisine(small_spec(), optimise=False)
    doc = json.loads(json.dumps(design_to_dict(d)))
    _edit(doc, dotted, value, delete)
    p = tmp_path / "design.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(DesignFileError) as exc:
        load_design(p)
    assert str(p) in str(exc.value)
    for w in words:
        assert w in str(exc.value), (w, str(exc.value))
    p.write_text("{not json")
    with pytest.raises(DesignFileError, match="not valid JSON"):
        load_design(p)


def test_experiment_npz_holds_t_poses_flagged_segments_and_design_json(tmp_path):
    d = design_multisine(small_spec(sample_rate=100.0), optimise=False)
    names = write_experiment_trajectories(d, tmp_path)
    assert names == {i: f"experiment_{i:02d}.npz" for i in range(4)}
    for i, name in names.items():
        t, P, seg = experiment_signal(d, i)
        with np.load(tmp_path / name, allow_pickle=False) as z:
            assert set(z.files) == {"t", "poses", "segment", "design_json"}
            assert np.array_equal(z["t"], t) and np.array_equal(z["poses"], P)
            assert z["segment"].dtype == np.int8 and np.array_equal(z["segment"], seg)
            dj = json.loads(str(z["design_json"]))
        assert dj == d.design_json(i)
        assert dj["experiment"] == i and dj["realization"] == i // 2 and dj["dofs"] == ["x", "roll"]
        # the contract: ramp times are whole samples, the first excitation sample follows the ramp-in
        assert dj["ramp_in_s"] * dj["sample_rate"] == pytest.approx(round(dj["ramp_in_s"] * dj["sample_rate"]))
        assert int(np.argmax(seg == SEGMENT_EXCITATION)) == round(dj["ramp_in_s"] * dj["sample_rate"])
        traj = read_trajectory_file(tmp_path / name)  # what hexapod-plan check and the planner read
        assert np.array_equal(traj.times, t) and np.array_equal(traj.poses, P)


def test_crest_factor_csv(tmp_path):
    d = design_multisine(small_spec(), optimise=False)
    p = write_crest_factors_csv(d, tmp_path / "crest_factors.csv")
    rows = list(csv.DictReader(p.open()))
    assert len(rows) == 4
    assert list(rows[0]) == ["experiment", "realization", "experiment_in_realization", "x_displacement",
                             "x_acceleration", "roll_displacement", "roll_acceleration"]
    assert float(rows[3]["roll_acceleration"]) == pytest.approx(d.crest[1, 1, 1, 1], abs=1e-6)


# ------------------------------------------------------------------------------------------- safety check
def test_largest_passing_scale_is_the_boundary_of_the_check(hexapod):
    d = design_multisine(small_spec(dofs=("x", "y"), sample_rate=100.0, realizations=1,
                                    peak={"x": 0.05, "y": 0.05}), optimise=False)
    t, P, _ = experiment_signal(d, 0)
    res = search_scale(hexapod, t, P, tol=1e-3)
    s = res.scale
    assert 0 < s < 64 and not res.capped and res.checks <= 15
    assert check_trajectory(hexapod, t, s * P, advise=False).passed
    assert not check_trajectory(hexapod, t, s * (1 + 2e-3) * P, advise=False).passed
    assert largest_passing_scale(hexapod, t, P, {}) == pytest.approx(s, rel=2e-3)
    # a far too large motion: the scale is below 1 and still the boundary
    res = search_scale(hexapod, t, 20 * P)
    assert res.scale == pytest.approx(s / 20, rel=2e-3)
    assert check_trajectory(hexapod, t, res.scale * 20 * P, advise=False).passed


def test_largest_passing_scale_capped_and_unscalable(hexapod):
    d = design_multisine(small_spec(dofs=("x",), sample_rate=100.0, realizations=1, peak={"x": 1e-5}),
                         optimise=False)
    t, P, _ = experiment_signal(d, 0)
    res = search_scale(hexapod, t, P, max_scale=8.0)
    assert res.capped and res.scale == 8.0
    # 50 Hz is below the controller's slowest sample rate: no amplitude fixes that
    d50 = design_multisine(small_spec(dofs=("x",), sample_rate=50.0, realizations=1), optimise=False)
    t, P, _ = experiment_signal(d50, 0)
    res = search_scale(hexapod, t, P)
    assert res.scale == 0.0 and "sample_rate" in res.reason


def test_check_design_reports_each_experiment_and_the_smallest_scale(hexapod):
    d = design_multisine(small_spec(sample_rate=100.0, peak={"x": 0.3, "roll": 0.02}), optimise=False)
    chk = check_design(hexapod, d)
    assert len(chk.experiments) == d.n_experiments
    assert chk.largest_scale == min(x.scale for x in chk.experiments)
    for x in chk.experiments:
        report, scale = x
        t, P, _ = experiment_signal(d, x.experiment)
        assert report.passed == check_trajectory(hexapod, t, P, advise=False).passed
        assert report.passed == (scale >= 1.0)
        if not report.passed:
            assert report.max_amplitude_scale == scale and "scale the amplitude by at most" in report.message()
    summary = chk.summary()
    assert summary["passed"] == chk.passed and summary["max_amplitude_scale"] == chk.largest_scale


# ------------------------------------------------------------------------------------------ command line
@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("multisine_cli")
    spec = write_spec(tmp / "small.yaml")
    out = tmp / "out"
    code, stdout, stderr = run_cli("design", spec, "--out", out, "--no-clearance", "--quiet", "--no-optimise")
    return code, stdout, stderr, out


def test_cli_design_writes_everything_and_exits_0(cli_run):
    code, stdout, stderr, out = cli_run
    assert code == 0, (stdout, stderr)
    for name in ("design.json", "safety_reports.json", "crest_factors.csv", "crest_factors.png", "timeseries_r0.png",
                 "timeseries_r1.png", "spectra_e00.png", "spectra_e02.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    for name in ("crest_factors.png", "timeseries_r0.png", "spectra_e00.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in out.glob("experiment_*.npz")) == [f"experiment_{i:02d}.npz" for i in range(4)]
    assert "crest factors" in stdout and "largest amplitude scale that passes" in stdout and "accepted" in stdout
    doc = read_design(out / "design.json")
    assert doc["safety"]["passed"] is True and doc["safety"]["clearance"] is False
    assert [e["trajectory"] for e in doc["experiments"]] == [f"experiment_{i:02d}.npz" for i in range(4)]
    assert all(e["safety"]["passed"] and e["safety"]["max_amplitude_scale"] >= 1 for e in doc["experiments"])
    assert doc["safety"]["max_amplitude_scale"] == min(e["safety"]["max_amplitude_scale"] for e in doc["experiments"])
    # what the file says is what the NPZ holds
    d = load_design(out / "design.json")
    with np.load(out / "experiment_03.npz") as z:
        assert np.array_equal(z["poses"], experiment_signal(d, 3)[1])
    assert doc["spec"]["peak"] == {"x": 0.004, "roll": 0.016}


def test_hexapod_plan_check_accepts_a_written_experiment(cli_run):
    code, _, _, out = cli_run
    assert code == 0
    buf, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
        rc = plan_main(["check", str(out / "experiment_00.npz"), "--no-clearance", "--json"])
    assert rc == 0, (buf.getvalue(), err.getvalue())
    rep = json.loads(buf.getvalue())
    assert rep["passed"] is True and rep["n_samples"] == 2 * 100 + 2 * 20


def test_cli_with_setup_and_optimiser(tmp_path):
    spec = write_spec(tmp_path / "s.yaml", dofs=["x"], band_hz=[1.0, 5.0], realizations=1, rotation_ratio=None)
    code, stdout, stderr = run_cli("design", spec, "--out", tmp_path / "o", "--no-clearance", "--quiet",
                                   "--setup", config_dir() / "setup_dry_cylinder.yaml", "--seed", "4")
    assert code == 0, (stdout, stderr)
    doc = read_design(tmp_path / "o" / "design.json")
    assert doc["optimisation"]["optimised"] is True and doc["spec"]["seed"] == 4
    assert doc["safety"]["datum_in_platform"][2] == -0.375 and doc["safety"]["payload_mass_kg"] == 16.67


def test_symmetric_optimisation_keeps_orthogonality_and_mirrors_the_halves():
    """With the halves tied (a[i + n/2] = a[i] + pi k, b[e + n/2] = b[e] + pi k), experiment e + n/2 and input
    i + n/2 are half-period-delayed copies: equal crest factors; and every U(k) keeps orthogonal columns."""
    lines = np.arange(3, 11)
    amp = np.ones(lines.size)
    n_u = 4
    a0, b0 = random_phases(np.random.default_rng(3), n_u, lines.size)
    a, b, info = optimise_phases(amp, lines, n_u, a0, b0, p_schedule=(2, 8), maxiter=60, symmetric=True)
    assert info["symmetric"]
    np.testing.assert_allclose(np.cos(a[2:] - a[:2] - np.pi * lines), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.cos(b[2:] - b[:2] - np.pi * lines), 1.0, atol=1e-12)
    phases = experiment_phases(a, b)  # (e, i, F)
    cf = realization_crest_factors(amp, lines, phases, 256, 1.0)
    np.testing.assert_allclose(cf[:2], cf[2:], rtol=1e-9)
    np.testing.assert_allclose(cf[:, :2], cf[:, 2:], rtol=1e-9)
    U = np.exp(1j * phases)  # [e, i, k]
    for k in range(lines.size):
        Uk = U[:, :, k].T  # inputs x experiments
        np.testing.assert_allclose(Uk.conj().T @ Uk, n_u * np.eye(n_u), atol=1e-12)
    # and untied, the halves are free (no such copies)
    a2, b2, _ = optimise_phases(amp, lines, n_u, a0, b0, p_schedule=(2, 8), maxiter=60, symmetric=False)
    cf2 = realization_crest_factors(amp, lines, experiment_phases(a2, b2), 256, 1.0)
    assert np.abs(cf2[:2] - cf2[2:]).max() > 1e-6


def test_more_starts_never_do_worse_and_need_an_rng():
    lines = np.arange(3, 11)
    amp = np.ones(lines.size)
    a0, b0 = random_phases(np.random.default_rng(4), 2, lines.size)
    kw = dict(p_schedule=(2, 8), maxiter=40)
    _, _, one = optimise_phases(amp, lines, 2, a0, b0, **kw)
    _, _, three = optimise_phases(amp, lines, 2, a0, b0, starts=3, rng=np.random.default_rng(9), **kw)
    assert three["worst_crest_factor"] <= one["worst_crest_factor"] + 1e-12  # the first start is the same run
    with pytest.raises(MultisineError, match="rng"):
        optimise_phases(amp, lines, 2, a0, b0, starts=2, **kw)


def _fine_worst(amp, lines, a, b):
    """The worst crest factor of a realization on a 64-times oversampled period (close to continuous time)."""
    n = 64 * 2 * int(lines.max())
    return realization_crest_factors(amp, lines, experiment_phases(a, b), n, 1.0).max()


@pytest.mark.parametrize("n_u, symmetric", [(2, True), (3, False)])
def test_minimax_polish_never_worse_keeps_orthogonality_and_is_reproducible(n_u, symmetric):
    """The minimax polish after the l_2p schedule: the worst crest factor no higher than without it, the tied halves
    and the orthogonal structure exact, the same start the same design."""
    lines = np.arange(3, 13)
    amp = np.ones(lines.size)
    a0, b0 = random_phases(np.random.default_rng(12), n_u, lines.size)
    kw = dict(p_schedule=(2, 8, 32), maxiter=60, symmetric=symmetric)
    seen = []
    a_off, b_off, off = optimise_phases(amp, lines, n_u, a0, b0, polish=False, **kw)
    a, b, info = optimise_phases(amp, lines, n_u, a0, b0, progress=lambda p, cf: seen.append((p, cf)), **kw)
    assert off["minimax"] is None and [p for p, _ in off["history"]] == [2, 8, 32]
    assert [p for p, _ in seen] == [2, 8, 32, "minimax"] and info["history"] == seen
    np.testing.assert_array_equal(off["history"], [h for h in info["history"] if h[0] != "minimax"])
    mm = info["minimax"]
    assert mm["iterations"] >= 1 and mm["after"] <= mm["before"]
    assert _fine_worst(amp, lines, a, b) <= _fine_worst(amp, lines, a_off, b_off) + 1e-9
    # the refined worst peak is the continuous-time peak: at least any sample's, and close to a fine grid's
    assert 0 <= mm["after"] - _fine_worst(amp, lines, a, b) < 1e-4
    if symmetric:
        np.testing.assert_allclose(np.cos(a[1:] - a[:1] - np.pi * lines), 1.0, atol=1e-12)
        np.testing.assert_allclose(np.cos(b[1:] - b[:1] - np.pi * lines), 1.0, atol=1e-12)
    U = np.exp(1j * experiment_phases(a, b))  # [e, i, k]
    for k in range(lines.size):
        Uk = U[:, :, k].T  # inputs x experiments
        np.testing.assert_allclose(Uk.conj().T @ Uk, n_u * np.eye(n_u), atol=1e-12)
    a2, b2, info2 = optimise_phases(amp, lines, n_u, a0, b0, **kw)
    assert np.array_equal(a2, a) and np.array_equal(b2, b) and info2["minimax"] == mm
    with pytest.raises(MultisineError, match="polish_iterations"):
        optimise_phases(amp, lines, n_u, a0, b0, polish_iterations=0, **kw)
