"""Offline identification (Part C): simulated bags with known mass, added mass, damping, delay and noise.

The truth lives only in the simulation's inputs (the set-up and the twin's effects); the identification gets the
bag, nothing else. Designs are small (few periods, low rates) except the paper-sized dry SISO campaign.
"""
from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest

from hexapod_ros import contract as C
from hexapod_ros.app.campaign import simulate_campaign
from hexapod_ros.io.config import ConfigError, config_dir
from hexapod_ros.core.loadcell import solid_mass_matrix
from hexapod_ros.core.multisine import MultisineSpec, design_multisine, experiment_signal
from hexapod_ros.core.twin import Periodic, TwinModel, simulate_wrench
from hexapod_ros.app.identification import ExperimentData, IdentificationError, identify
from hexapod_ros.app.sysid_job import identify_bag
from hexapod_ros.io.setup import load_setup, parse_setup

NOISE = np.array([0.5, 0.5, 0.5, 0.05, 0.05, 0.05])  # N, N m per sample: the ATI Omega 160 on the carriage [chosen]


@pytest.fixture(scope="module")
def dry():
    return load_setup(config_dir() / "setup_dry_cylinder.yaml")


def small_spec(dofs=("x",), **kw):
    base = dict(dofs=dofs, f_min=0.4, f_max=2.3, resolution=0.1, sample_rate=200.0, periods=4, realizations=2,
                ramp_s=1.0, spectrum="flat_acceleration", peak={d: (0.005 if d in "xyz" else 0.02) for d in dofs},
                seed=3)
    base.update(kw)
    return MultisineSpec(**base)


def experiments_of(design, model, seed=0, wrench_rate=None):
    """ExperimentData straight from the twin (no bag), as identify() takes them."""
    s = design.spec
    rng = np.random.default_rng(seed)
    out = []
    from hexapod_ros.io.design import design_to_dict
    dj = design_to_dict(design)["experiments"]
    for e in range(design.n_experiments):
        _, poses, _ = experiment_signal(design, e)
        fw = wrench_rate or s.sample_rate
        t_sp = np.arange(poses.shape[0]) / s.sample_rate
        t_w = np.arange(int((poses.shape[0] / s.sample_rate) * fw)) / fw
        w = simulate_wrench(model, s.sample_rate, poses, t_w, Periodic(s.ramp_samples, s.period_samples, s.periods),
                            rng)
        out.append(ExperimentData(f"e{e}", dj[e]["design_json"], s.sample_rate, t_sp, poses, fw, t_w, w))
    return out


# ------------------------------------------------------------------------------------------ paper-sized dry
@pytest.fixture(scope="module")
def dry_siso_bag(dry, tmp_path_factory):
    """The paper's dry SISO surge campaign (Table 1): 40 lines, 10 periods of 20 s, 2 realizations at 1 kHz,
    10 mm peak, crest-factor optimised; recorded with a 41.1 ms delay the identification is not told about."""
    spec = MultisineSpec(dofs=("x",), spectrum="flat_acceleration", peak={"x": 0.010}, realizations=2, seed=1)
    design = design_multisine(spec, maxiter=100)
    model = TwinModel.from_setup(dry, noise_std=NOISE, delay_s=0.0411)
    bag = tmp_path_factory.mktemp("dry") / "siso"
    simulate_campaign(design, dry.text, model, bag, wrench_phase_s=0.00037, seed=5)
    return bag


def test_dry_siso_recovers_the_mass_per_line(dry_siso_bag):
    ident, _ = identify_bag(dry_siso_bag)
    m = ident.total_mass[:, 0, 0]
    rmse = np.sqrt(np.mean((m - 16.67) ** 2))
    assert rmse < 0.0882, rmse  # ten times below the paper's 0.882 kg on real data
    assert abs(m.mean() - 16.67) < 0.03
    # the other force channels of a surge about the cg carry nothing but noise
    assert np.abs(ident.total_mass[:, 1:, 0]).max() < 0.3
    assert ident.excited_dofs == ["x"]
    assert np.isnan(ident.total_mass[:, :, 1:]).all()


def test_hidden_delay_is_found_and_removed(dry_siso_bag):
    ident, _ = identify_bag(dry_siso_bag)
    assert ident.delay_s == pytest.approx(0.0411, abs=3e-4)
    # removed: the dynamic mass of a dry body is real again, no damping left
    assert np.abs(np.angle(ident.H[:, 0, 0])).max() < 0.02
    raw, _ = identify_bag(dry_siso_bag, delay="none")
    assert raw.delay_s == 0.0
    # left in, the delay shows as a phase lag growing with frequency: 'damping' of -w m sin(w tau) / w
    w = 2 * np.pi * raw.frequencies_hz
    np.testing.assert_allclose(raw.damping[:, 0, 0], w * 16.67 * np.sin(w * 0.0411), rtol=0.05, atol=0.5)


def test_noise_covariance_matches_the_scatter_of_repeated_runs(dry):
    design = design_multisine(small_spec(realizations=1), optimise=False)
    model = TwinModel.from_setup(dry, noise_std=NOISE * 4)
    Hs, stds = [], []
    for seed in range(40):
        ident = identify(experiments_of(design, model, seed), dry, delay="none")
        Hs.append(ident.H[:, 0, 0])
        stds.append(ident.H_std[:, 0, 0])
    Hs = np.array(Hs)
    scatter = np.sqrt(np.mean(np.abs(Hs - Hs.mean(axis=0)) ** 2, axis=0) * 40 / 39)
    predicted = np.mean(stds, axis=0)
    ratio = predicted / scatter
    assert abs(np.median(ratio) - 1) < 0.2, ratio
    assert abs(np.mean(ratio) - 1) < 0.2


def test_robust_lpm_beats_period_averaging_on_a_transient(dry):
    design = design_multisine(small_spec(periods=4, resolution=0.1), optimise=False)
    model = TwinModel.from_setup(dry, noise_std=NOISE * 0.2, drift=np.array([3.0, 0, 0, 0, 0, 0]),
                                 drift_time_constant_s=4.0)
    exps = experiments_of(design, model, 1)
    robust = identify(exps, dry, delay="none", degree=2)
    plain = identify(exps, dry, delay="none", degree=None)
    err_r = np.sqrt(np.mean((robust.total_mass[:, 0, 0] - 16.67) ** 2))
    err_p = np.sqrt(np.mean((plain.total_mass[:, 0, 0] - 16.67) ** 2))
    assert err_r < err_p / 3, (err_r, err_p)
    assert err_r < 0.01 * 16.67


def test_dry_mimo_recovers_the_rigid_body_matrix_about_the_cg(dry):
    dofs = ("x", "y", "z", "roll", "pitch", "yaw")
    design = design_multisine(small_spec(dofs, periods=3), optimise=False)
    model = TwinModel.from_setup(dry, noise_std=NOISE * 0.2)
    ident = identify(experiments_of(design, model, 2), dry, delay="none")
    M = ident.total_mass.mean(axis=0)
    I = np.asarray(dry.payload.inertia_at_cg)
    truth = np.diag([16.67] * 3 + list(np.diag(I)))
    np.testing.assert_allclose(np.diag(M), np.diag(truth), rtol=0.02)
    off = M - np.diag(np.diag(M))
    assert np.abs(off).max() < 0.02 * 16.67
    assert np.abs(ident.added_mass).max() < 0.05 * 16.67
    assert np.isfinite(ident.G).all() and np.isfinite(ident.G_std).all()


def test_dry_mimo_about_a_datum_off_the_cg_shows_the_coupling(dry, tmp_path):
    """cg 8 cm below the datum: M = [[m 1, -m [r]x], [m [r]x, I - m [r]x^2]] (weight removed as it rotates)."""
    text = dry.text.replace("motion_datum_in_platform: [0.0, 0.0, -0.375", "motion_datum_in_platform: [0.0, 0.0, -0.295")
    setup = parse_setup(text)
    assert setup.motion_datum_in_platform[2] == pytest.approx(-0.295)
    dofs = ("x", "y", "z", "roll", "pitch", "yaw")
    design = design_multisine(small_spec(dofs, periods=3), optimise=False)
    model = TwinModel.from_setup(setup, noise_std=NOISE * 0.2)
    ident = identify(experiments_of(design, model, 4), setup, delay="none")
    M = ident.total_mass.mean(axis=0)
    m, r = 16.67, np.array([0.0, 0.0, -0.08])
    # independent of solid_mass_matrix: the surge-pitch coupling m r_z and the parallel-axis term
    assert M[0, 4] == pytest.approx(-m * 0.08, rel=0.05)  # f_x = m (a_x + alpha_y r_z)
    assert M[4, 0] == pytest.approx(-m * 0.08, rel=0.05)
    assert M[1, 3] == pytest.approx(m * 0.08, rel=0.05)
    I = np.asarray(setup.payload.inertia_at_cg)
    assert M[3, 3] == pytest.approx(I[0, 0] + m * 0.08 ** 2, rel=0.03)
    np.testing.assert_allclose(M, solid_mass_matrix(m, r, I), atol=0.03 * m)


# ------------------------------------------------------------------------------------------------------ wet
def test_wet_siso_recovers_mass_plus_added_mass(tmp_path):
    from hexapod_ros.io import hydro_file as hydro
    wet = load_setup(config_dir() / "setup_wet_cylinder.yaml")
    spec = MultisineSpec(dofs=("y",), spectrum="flat_acceleration", peak={"y": 0.010}, sample_rate=200.0,
                         periods=4, realizations=2, seed=2)
    design = design_multisine(spec, optimise=False)
    hd = hydro.from_setup(wet, panel_size=0.05, cache_dir=tmp_path)
    model = TwinModel.from_setup(wet, hydro=hd, noise_std=NOISE)
    ident = identify(experiments_of(design, model, 3), wet, delay="none")
    A, B = hd.at(ident.frequencies_hz)
    truth = 16.67 + A[:, 1, 1]
    m = ident.total_mass[:, 1, 1]
    assert truth.min() > 16.67 * 1.5  # the added mass is large: this is not the dry answer
    assert np.sqrt(np.mean((m - truth) ** 2)) < 0.01 * truth.mean()
    # the damping is small (a few N s/m) and noisy at the top of the band: within 4 sigma of its own uncertainty
    sd = ident.H_std[:, 1, 1] / np.sqrt(2) * 2 * np.pi * ident.frequencies_hz
    assert np.all(np.abs(ident.damping[:, 1, 1] - B[:, 1, 1]) < 4 * sd + 0.02 * np.abs(B[:, 1, 1]).max())
    assert np.mean(np.abs(ident.damping[:, 1, 1] - B[:, 1, 1]) / sd) < 1.5
    # the roll moment of a sway about the top of the cylinder: the added-mass coupling A[roll, y]
    np.testing.assert_allclose(ident.total_mass[:, 3, 1], A[:, 3, 1], atol=0.05 * np.abs(A[:, 3, 1]).max() + 0.05)


# ------------------------------------------------------------------------------------------------ bad input
def test_one_period_cannot_give_a_noise_estimate(dry):
    design = design_multisine(small_spec(periods=1, realizations=1), optimise=False)
    exps = experiments_of(design, TwinModel.from_setup(dry, noise_std=NOISE))
    with pytest.raises(IdentificationError, match="at least 2 periods"):
        identify(exps, dry)


def test_mismatched_rates_are_refused(dry):
    design = design_multisine(small_spec(realizations=1), optimise=False)
    exps = experiments_of(design, TwinModel.from_setup(dry), wrench_rate=333.33)
    with pytest.raises(IdentificationError, match="mismatched rates"):
        identify(exps, dry)


def test_wrench_at_another_rate_is_aligned(dry):
    design = design_multisine(small_spec(realizations=1), optimise=False)
    ident = identify(experiments_of(design, TwinModel.from_setup(dry), wrench_rate=500.0), dry, delay="none")
    np.testing.assert_allclose(ident.total_mass[:, 0, 0], 16.67, rtol=1e-3)


def test_a_design_that_disagrees_with_the_stream_is_refused(dry):
    design = design_multisine(small_spec(realizations=1), optimise=False)
    exps = experiments_of(design, TwinModel.from_setup(dry))
    bad = dict(exps[0].design)
    bad["excited_lines"] = [k + 1 for k in bad["excited_lines"]]
    with pytest.raises(IdentificationError, match="do not match the design"):
        identify([replace(exps[0], design=bad)], dry)
    short = dict(exps[0].design, periods=9)
    with pytest.raises(IdentificationError, match="disagrees"):
        identify([replace(exps[0], design=short)], dry)


def test_lost_samples_leave_their_periods_out(dry):
    design = design_multisine(small_spec(realizations=1, periods=4), optimise=False)
    ex = experiments_of(design, TwinModel.from_setup(dry, noise_std=NOISE * 0.1))[0]
    N, nr = design.spec.period_samples, design.spec.ramp_samples
    missing = np.zeros(ex.w.shape[0], dtype=bool)
    missing[nr + N // 2:nr + N // 2 + 50] = True  # inside period 0
    ex.w[missing] = 1e6  # garbage where the samples were lost: must not be used
    ident = identify([replace(ex, w_missing=missing)], dry, delay="none")
    assert ident.periods_used["e0"] == 3
    assert any("lost samples" in w for w in ident.warnings)
    np.testing.assert_allclose(ident.total_mass[:, 0, 0], 16.67, rtol=0.02)


def test_set_up_with_missing_keys_is_named(dry):
    text = "\n".join(line for line in dry.text.splitlines() if not line.startswith("gravity"))
    assert parse_setup(text).gravity == pytest.approx(9.80665)  # optional: the contract's default
    broken = dry.text.replace("motion_datum_in_platform", "motion_datum_in_platfrom")
    with pytest.raises(ConfigError, match="motion_datum_in_platform"):
        parse_setup(broken)


# --------------------------------------------------------------------------------------------- command line
def test_cli_simulate_then_identify_writes_the_contract_file(dry, tmp_path):
    from hexapod_ros.cli.sysid import main
    from hexapod_ros.io.design import write_design
    design = design_multisine(small_spec(realizations=2), optimise=False)
    write_design(tmp_path / "design.json", design)
    bag = tmp_path / "bag"
    assert main(["simulate", str(tmp_path / "design.json"), "--setup", str(config_dir() / "setup_dry_cylinder.yaml"),
                 "--out", str(bag), "--delay", "0.02", "--wrench-rate", "400", "--quiet"]) == 0
    assert main(["identify", str(bag), "--out", str(tmp_path / "id"), "--quiet"]) == 0
    doc = json.loads((tmp_path / "id" / "identification.json").read_text())
    contract = ["frequencies_hz", "reference_frame", "frm_real", "frm_imag", "frm_std", "total_mass", "damping",
                "added_mass", "delay_s"]
    assert list(doc)[:len(contract)] == contract
    F = len(doc["frequencies_hz"])
    assert F == 20 and doc["reference_frame"] == "motion_datum"
    for k in contract[2:8]:
        assert np.shape(np.array(doc[k], dtype=object)) == (F, 6, 6)
    # SISO: column x filled, the rest null; frm only on the excited diagonal
    assert np.mean([doc["total_mass"][k][0][0] for k in range(F)]) == pytest.approx(16.67, rel=0.01)
    assert doc["total_mass"][0][2][0] is not None and doc["total_mass"][0][0][1] is None
    assert np.mean([doc["frm_real"][k][0][0] for k in range(F)]) == pytest.approx(1 / 16.67, rel=0.01)
    assert doc["frm_real"][0][1][0] is None and doc["frm_std"][0][0][0] > 0
    assert doc["delay_s"] == pytest.approx(0.02, abs=1e-3)
    for png in ("total_mass.png", "damping.png", "frf.png"):
        assert (tmp_path / "id" / png).stat().st_size > 10_000
    npz = np.load(tmp_path / "id" / "identification.npz")
    assert npz["H"].shape == (F, 6, 6)
    # a .mcap path is accepted too
    mcap = next(bag.glob("*.mcap"))
    assert main(["identify", str(mcap), "--out", str(tmp_path / "id2"), "--quiet", "--no-plots"]) == 0


def test_cli_bad_bags_exit_2_naming_the_problem(dry, tmp_path, capsys):
    from hexapod_ros.cli.sysid import main
    assert main(["identify", str(tmp_path / "nope"), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "nope" in capsys.readouterr().err
    design = design_multisine(small_spec(realizations=1), optimise=False)
    from hexapod_ros.io.design import write_design
    write_design(tmp_path / "d.json", design)
    bag = tmp_path / "bag"
    assert main(["simulate", str(tmp_path / "d.json"), "--setup", str(config_dir() / "setup_dry_cylinder.yaml"),
                 "--out", str(bag), "--quiet"]) == 0
    mcap = next(bag.glob("*.mcap"))
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / mcap.name).write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    assert main(["identify", str(cut / mcap.name), "--out", str(tmp_path / "o2"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert mcap.name in err
    shutil.rmtree(cut)


def test_a_gap_in_a_recorded_bag_is_reported_and_its_period_left_out(dry, tmp_path):
    """End to end: a wrench block lost from the bag (a first_index gap) -> a warning, one period fewer, same mass."""
    from hexapod_ros.io import bags
    design = design_multisine(small_spec(realizations=1, periods=4), optimise=False)
    src = tmp_path / "src"
    simulate_campaign(design, dry.text, TwinModel.from_setup(dry, noise_std=NOISE * 0.1), src, seed=3)
    rec = bags.read_bag(src)
    [exp] = bags.segment_experiments(rec)
    wr = rec.streams[C.WRENCH_TOPIC]
    sp = rec.streams[C.SETPOINT_TOPIC]
    # the block holding the middle of period 1 of the wrench
    t_mid = exp.excitation_start_ns + int(1.5 * exp.period_s * 1e9)
    drop = int(np.searchsorted(wr.block_stamps_ns, t_mid)) - 1
    out = tmp_path / "gap"
    with bags.BagWriter(out) as w:
        w.write_setup(rec.setup_text, int(rec.events[0][0]) - 1)
        for stamp, eid, kind, dj in rec.events:
            w.write_event(stamp, eid, kind, dj)
        for s, topic in ((sp, C.SETPOINT_TOPIC), (wr, C.WRENCH_TOPIC)):
            starts = np.concatenate([[0], np.cumsum(s.block_lengths)])
            for b in range(len(s.first_index)):
                if topic == C.WRENCH_TOPIC and b == drop:
                    continue
                w.write_block(topic, int(s.block_stamps_ns[b]), s.sample_rate, s.channels, s.units, s.frame_id,
                              int(s.first_index[b]), s.data[starts[b]:starts[b + 1]])
    full, _ = identify_bag(src)
    gap, _ = identify_bag(out)
    assert full.periods_used == {"exp00": 4}
    assert gap.periods_used == {"exp00": 2}  # periods 2 and 3: the longest run of whole periods
    assert any("gap" in w or "lost" in w for w in gap.warnings)
    np.testing.assert_allclose(gap.total_mass[:, 0, 0], 16.67, rtol=0.02)


def test_saturated_periods_in_a_recorded_bag_are_left_out_and_said(dry, tmp_path):
    """The load cell's /loadcell/saturation flags (aligned with the wrench by first_index) mark 30 samples of period
    1 saturated, their wrench clipped to garbage: the identification leaves that period out (the longest run of the
    others is kept), says so in a warning and in identification.json's excluded_periods, and the mass is right. A
    bag without the topic reads as before (nothing excluded)."""
    from hexapod_ros.cli.sysid import main
    from hexapod_ros.io import bags
    design = design_multisine(small_spec(realizations=1, periods=4), optimise=False)
    src = tmp_path / "src"
    simulate_campaign(design, dry.text, TwinModel.from_setup(dry, noise_std=NOISE * 0.1), src, seed=3)
    rec = bags.read_bag(src)
    [exp] = bags.segment_experiments(rec)
    wr, sp = rec.streams[C.WRENCH_TOPIC], rec.streams[C.SETPOINT_TOPIC]
    t = wr.sample_stamps_ns()
    t_mid = exp.excitation_start_ns + int(1.5 * exp.period_s * 1e9)
    k = int(np.searchsorted(t, t_mid))
    flags = np.zeros((wr.n_samples, 1))
    flags[k:k + 30] = 1.0
    data = wr.data.copy()
    data[k:k + 30] = 5e4  # what a clipped gauge gives after the calibration: must not be used
    out = tmp_path / "sat"
    with bags.BagWriter(out) as w:
        w.write_setup(rec.setup_text, int(rec.events[0][0]) - 1)
        for stamp, eid, kind, dj in rec.events:
            w.write_event(stamp, eid, kind, dj)
        for s, topic, d in ((sp, C.SETPOINT_TOPIC, sp.data), (wr, C.WRENCH_TOPIC, data),
                            (wr, C.SATURATION_TOPIC, flags)):
            starts = np.concatenate([[0], np.cumsum(s.block_lengths)])
            ch, un = (("saturated",), ("1",)) if topic == C.SATURATION_TOPIC else (s.channels, s.units)
            for b in range(len(s.first_index)):
                w.write_block(topic, int(s.block_stamps_ns[b]), s.sample_rate, ch, un, s.frame_id,
                              int(s.first_index[b]), d[starts[b]:starts[b + 1]])
    assert main(["identify", str(src), "--out", str(tmp_path / "id_src"), "--quiet", "--no-plots"]) == 0
    doc = json.loads((tmp_path / "id_src" / "identification.json").read_text())
    assert doc["excluded_periods"] == [] and doc["periods_used"] == {"exp00": 4}
    assert main(["identify", str(out), "--out", str(tmp_path / "id"), "--quiet", "--no-plots"]) == 0
    doc = json.loads((tmp_path / "id" / "identification.json").read_text())
    assert doc["periods_used"] == {"exp00": 2}  # periods 2 and 3
    reasons = {e["reason"]: e for e in doc["excluded_periods"]}
    assert reasons["saturated"]["periods"] == [1] and reasons["saturated"]["samples"] == 30
    assert reasons["outside the longest run of whole periods"]["periods"] == [0]
    assert any("saturated" in w and "left out" in w for w in doc["warnings"])
    m = np.array([row[0][0] for row in doc["total_mass"]])
    np.testing.assert_allclose(m, 16.67, rtol=0.02)
