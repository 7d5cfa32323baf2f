"""Part E: the diagnosis finds effects hidden in simulated campaigns, names them, measures them, and the corrected
identification gains from them. The hidden truth goes only into the simulation that makes the data; the code under
test gets the recorded streams and the set-up, nothing else."""
from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
import yaml

from hexapod_ros.app.campaign import simulate_campaign
from hexapod_ros.io.config import ConfigError, config_dir
from hexapod_ros.core import effects as core
from hexapod_ros.core.multisine import MultisineSpec, design_multisine, experiment_signal
from hexapod_ros.core.twin import Periodic, PeriodicCommand, TwinModel, simulate_period, simulate_wrench
from hexapod_ros.app.diagnosis import experiment_periods, load_model_file
from hexapod_ros.core.effects import correct_wrench
from hexapod_ros.app.identification import ExperimentData
from hexapod_ros.io.design import design_to_dict
from hexapod_ros.io.setup import load_setup

NOISE = np.array([0.5, 0.5, 0.5, 0.05, 0.05, 0.05])  # N, N m per sample [chosen, as in test_sysid]
DOFS = ("x", "y", "z", "roll", "pitch", "yaw")
NAMES = [n for n in core.PREFERENCE if n != "trigger_jitter"]  # the jitter needs a delay: tested apart


@pytest.fixture(scope="module")
def dry():
    return load_setup(config_dir() / "setup_dry_cylinder.yaml")


@pytest.fixture(scope="module")
def mimo():
    """A short 6-DOF orthogonal campaign: 8 lines 1.0-2.4 Hz, 3 periods of 5 s at 500 Hz, 15 mm / 0.05 rad peaks
    (enough heave to swing the axial load by tens of newtons, so a load coupling can be told from a gain)."""
    spec = MultisineSpec(dofs=DOFS, f_min=1.0, f_max=2.4, resolution=0.2, sample_rate=500.0, periods=3,
                         realizations=1, ramp_s=1.0, spectrum="flat_displacement",
                         peak={d: (0.015 if d in "xyz" else 0.05) for d in DOFS}, seed=3)
    return design_multisine(spec, optimise=False)


def experiments_of(design, model, seed=0):
    """ExperimentData straight from the twin (no bag): what a recording of ``design`` on ``model`` holds."""
    s = design.spec
    rng = np.random.default_rng(seed)
    dj = design_to_dict(design)["experiments"]
    out = []
    for e in range(design.n_experiments):
        _, poses, _ = experiment_signal(design, e)
        t = np.arange(poses.shape[0]) / s.sample_rate
        w = simulate_wrench(model.for_experiment(f"e{e}"), s.sample_rate, poses, t + 0.0007,
                            Periodic(s.ramp_samples, s.period_samples, s.periods), rng)
        out.append(ExperimentData(f"e{e}", dj[e]["design_json"], s.sample_rate, t, poses, s.sample_rate, t + 0.0007, w))
    return out


def diagnose_of(design, setup, hidden: dict, seed: int, noise_scale: float = 1.0):
    truth = TwinModel.from_setup(setup).with_effects(noise_std=NOISE * noise_scale, **hidden)
    warnings: list = []
    data = [experiment_periods(ex, warnings) for ex in experiments_of(design, truth, seed)]
    return core.diagnose(TwinModel.from_setup(setup), data)  # the set-up's model: no hidden effect in it


# ----------------------------------------------------------------------------------------- hidden effects
FZ_STATIC = 16.67 * 9.80665  # N, the dry cylinder's weight on the cell


def draw(name: str, rng) -> dict:
    """Random parameters of one effect, as TwinModel fields (the truth of a test case)."""
    sign = rng.choice([-1.0, 1.0])
    if name == "time_delay":
        return {"delay_s": rng.uniform(0.01, 0.08)}
    if name == "servo_lag":
        return {"servo_time_constant_s": rng.uniform(0.01, 0.05)}
    if name == "loadcell_gain":
        g = np.ones(6)
        for c in rng.choice(6, size=rng.integers(1, 3), replace=False):
            g[c] = 1.0 + rng.choice([-1.0, 1.0]) * rng.uniform(0.05, 0.15)
        return {"loadcell_gain": g}
    if name == "loadcell_load_coupling":
        return {"loadcell_coupling": tuple(rng.choice([-1.0, 1.0], 2) * rng.uniform(0.05, 0.2, 2) / FZ_STATIC)}
    if name == "datum_offset":
        v = rng.uniform(-0.03, 0.03, 3)
        return {"datum_offset_m": v * max(1.0, 0.01 / np.linalg.norm(v))}
    if name == "quadratic_drag":
        return {"quadratic_drag": rng.uniform(50.0, 200.0, 3)}
    if name == "loadcell_misalignment":
        return {"loadcell_misalignment_rad": rng.choice([-1.0, 1.0], 3) * rng.uniform(0.01, 0.04, 3) * sign}
    raise KeyError(name)


def check(name: str, hidden: dict, found: core.Finding) -> None:
    """The found parameters against the hidden ones: within 10 % (a delay within 2 ms)."""
    p = found.parameters
    if name == "time_delay":
        assert abs(p["delay_s"] - hidden["delay_s"]) < 0.002, (p, hidden)
    elif name == "servo_lag":
        T = hidden["servo_time_constant_s"]
        assert abs(p["time_constant_s"] - T) < 0.1 * T, (p, hidden)
    elif name == "loadcell_gain":
        for c, g in enumerate(hidden["loadcell_gain"]):
            got = p["gain"][c]
            if g != 1.0:
                assert got is not None and abs((got - 1) - (g - 1)) < 0.1 * abs(g - 1), (c, p, hidden)
            else:
                assert got is None or abs(got - 1) < 0.01, (c, p, hidden)
    elif name == "loadcell_load_coupling":
        for key, k in zip(("fx", "fy"), hidden["loadcell_coupling"]):
            assert abs(p["coefficients"][key] - k) < 0.1 * abs(k), (p, hidden)
    elif name == "datum_offset":
        o = np.asarray(hidden["datum_offset_m"])
        assert np.linalg.norm(np.asarray(p["offset_m"]) - o) < 0.1 * np.linalg.norm(o), (p, hidden)
    elif name == "quadratic_drag":
        for c, k in enumerate(hidden["quadratic_drag"]):
            assert abs(p["coefficients"][c] - k) < 0.1 * k, (p, hidden)
    elif name == "loadcell_misalignment":
        a = np.asarray(hidden["loadcell_misalignment_rad"])
        assert np.linalg.norm(np.asarray(p["angles_rad"]) - a) < 0.1 * np.linalg.norm(a), (p, hidden)


_ORDER = np.random.default_rng(2026).permutation(len(NAMES))  # seeded: every effect once, in a random order


@pytest.mark.parametrize("case", range(len(NAMES)))
def test_a_hidden_effect_is_named_and_measured(mimo, dry, case):
    rng = np.random.default_rng(100 + case)
    name = NAMES[_ORDER[case]]
    hidden = draw(name, rng)
    diag = diagnose_of(mimo, dry, hidden, seed=case, noise_scale=rng.uniform(0.5, 2.0))
    assert [f.effect for f in diag.findings] == [name], [(f.effect, f.parameters) for f in diag.findings]
    check(name, hidden, diag.findings[0])
    f = diag.findings[0]
    assert f.residual_rel_after < f.residual_rel_before and f.gain == pytest.approx(
        1 - f.residual_rel_after / f.residual_rel_before)
    assert diag.extended_residual_rel == pytest.approx(f.residual_rel_after)
    assert f.evidence and "." not in f.evidence[-1:]  # one sentence, the report adds the full stop


_PAIRS = [p for p in itertools.combinations(NAMES, 2) if set(p) != {"loadcell_gain", "loadcell_load_coupling"}]


@pytest.mark.parametrize("case", range(2))
def test_two_simultaneous_effects_are_both_found(mimo, dry, case):
    rng = np.random.default_rng(200 + case)
    pair = _PAIRS[rng.integers(len(_PAIRS))]
    hidden = {}
    for name in pair:
        hidden.update(draw(name, rng))
    diag = diagnose_of(mimo, dry, hidden, seed=10 + case)
    found = {f.effect: f for f in diag.findings}
    assert set(found) == set(pair), (pair, [(f.effect, f.parameters) for f in diag.findings])
    for name in pair:
        check(name, {k: v for k, v in hidden.items() if k in draw(name, np.random.default_rng(0))}, found[name])
    rr = [diag.baseline_residual_rel] + [f.residual_rel_after for f in diag.findings]
    assert all(b > a for a, b in zip(rr[1:], rr))  # each accepted finding lowered the residual


def test_the_papers_pair_delay_and_coupling(mimo, dry):
    hidden = {"delay_s": 0.0411, "loadcell_coupling": (-0.13 / FZ_STATIC, -0.13 / FZ_STATIC)}
    diag = diagnose_of(mimo, dry, hidden, seed=7)
    assert [f.effect for f in diag.findings] == ["time_delay", "loadcell_load_coupling"]
    check("time_delay", hidden, diag.findings[0])
    check("loadcell_load_coupling", hidden, diag.findings[1])


def test_a_late_trigger_in_one_experiment_is_named(mimo, dry):
    """The live graph's trigger can be raised late under load: one experiment's motion lags more than the others'."""
    rng = np.random.default_rng(300)
    late = f"e{rng.integers(1, mimo.n_experiments)}"
    hidden = {"delay_s": rng.uniform(0.02, 0.06), "experiment_delays_s": {late: rng.uniform(0.01, 0.04)}}
    diag = diagnose_of(mimo, dry, hidden, seed=9)
    assert [f.effect for f in diag.findings] == ["time_delay", "trigger_jitter"], diag.findings
    assert abs(diag.findings[0].parameters["delay_s"] - hidden["delay_s"]) < 0.002
    extra = diag.findings[1].parameters["extra_delay_s"]
    for eid, v in extra.items():
        assert abs(v - hidden["experiment_delays_s"].get(eid, 0.0)) < 0.002, (eid, extra, hidden)


@pytest.mark.parametrize("seed", [0, 1])
def test_clean_data_gives_no_finding(mimo, dry, seed):
    diag = diagnose_of(mimo, dry, {}, seed=40 + seed)
    assert diag.findings == []
    assert diag.extended_residual_rel == diag.baseline_residual_rel
    assert diag.chi2_baseline == pytest.approx(diag.n_residuals, rel=0.1)  # the noise, nothing else


def test_a_gain_and_a_load_coupling_look_alike_under_a_constant_axial_load(dry):
    """Surge alone: the axial load does not change, so a coupling k is a gain 1 + k Fz on fx; the diagnosis names
    the gain (the simpler explanation) and measures it."""
    spec = MultisineSpec(dofs=("x",), f_min=0.4, f_max=2.3, resolution=0.1, sample_rate=500.0, periods=3,
                         realizations=1, spectrum="flat_acceleration", peak={"x": 0.01}, seed=3)
    design = design_multisine(spec, optimise=False)
    k = -0.13 / FZ_STATIC
    diag = diagnose_of(design, dry, {"loadcell_coupling": (k, 0.0)}, seed=3)
    assert [f.effect for f in diag.findings] == ["loadcell_gain"]
    g = diag.findings[0].parameters["gain"]
    assert g[0] == pytest.approx(1 + k * FZ_STATIC, abs=0.01)
    assert g[1] is None  # no fy signal in a surge test: its gain cannot be read


def test_a_delay_and_a_lag_are_told_apart(mimo, dry):
    for hidden, name in (({"delay_s": 0.02}, "time_delay"), ({"servo_time_constant_s": 0.02}, "servo_lag")):
        diag = diagnose_of(mimo, dry, hidden, seed=5)
        assert [f.effect for f in diag.findings] == [name]


# ----------------------------------------------------------------------------------------------- the model
def test_simulate_period_is_the_steady_state_of_simulate_wrench(dry, mimo):
    m = TwinModel.from_setup(dry).with_effects(delay_s=0.0411, servo_time_constant_s=0.02,
                                               loadcell_gain=[0.9, 1, 1.1, 1, 1, 1], loadcell_coupling=(-1e-3, 5e-4),
                                               datum_offset_m=[0.01, -0.02, 0.03], quadratic_drag=[50, 0, 20],
                                               loadcell_misalignment_rad=[0.01, -0.02, 0.03])
    s = mimo.spec
    _, poses, _ = experiment_signal(mimo, 2)
    t = np.arange(poses.shape[0]) / s.sample_rate + 0.0003
    W = simulate_wrench(m, s.sample_rate, poses, t, Periodic(s.ramp_samples, s.period_samples, s.periods))
    i0 = s.ramp_samples + s.period_samples  # the second period
    cmd = PeriodicCommand(poses[i0:i0 + s.period_samples], s.sample_rate)
    Wp = simulate_period(m, cmd, t[i0:i0 + s.period_samples] - i0 / s.sample_rate)
    scale = np.abs(W[i0:i0 + s.period_samples]).max(axis=0)
    assert (np.abs(W[i0:i0 + s.period_samples] - Wp).max(axis=0) < 2e-3 * scale).all()


def test_correct_wrench_undoes_the_load_cell_effects(dry, mimo):
    faults = dict(loadcell_gain=np.array([0.9, 1.05, 0.97, 1.0, 1.1, 1.0]), loadcell_coupling=(-8e-4, 5e-4),
                  loadcell_misalignment_rad=np.array([0.02, -0.01, 0.03]))
    s = mimo.spec
    _, poses, _ = experiment_signal(mimo, 1)
    t = np.arange(poses.shape[0]) / s.sample_rate
    sound = simulate_wrench(TwinModel.from_setup(dry), s.sample_rate, poses, t)
    faulty = simulate_wrench(TwinModel.from_setup(dry).with_effects(**faults), s.sample_rate, poses, t)
    effects = core.model_effects_dict(TwinModel.from_setup(dry).with_effects(**faults))
    assert set(effects) == {"loadcell_gain", "loadcell_load_coupling", "loadcell_misalignment"}
    assert np.abs(faulty - sound).max() > 1.0
    np.testing.assert_allclose(correct_wrench(faulty, dry, effects), sound, atol=1e-9 * np.abs(sound).max() + 1e-9)


def test_model_files_are_validated(tmp_path):
    bad = {"effects": {"time_lag": {"delay_s": 0.01}}}
    (tmp_path / "a.yaml").write_text(yaml.safe_dump(bad))
    with pytest.raises(ConfigError, match="unknown effect 'time_lag'"):
        load_model_file(tmp_path / "a.yaml")
    (tmp_path / "b.yaml").write_text(yaml.safe_dump({"effects": {"loadcell_gain": {"gain": [1, 1]}}}))
    with pytest.raises(ConfigError, match="loadcell_gain: expected 6 parameter values"):
        load_model_file(tmp_path / "b.yaml")
    (tmp_path / "c.yaml").write_text(yaml.safe_dump({"effects": {"time_delay": {"delay_s": -1.0}}}))
    with pytest.raises(ConfigError, match="outside"):
        load_model_file(tmp_path / "c.yaml")
    (tmp_path / "d.yaml").write_text("kind: something\n")
    with pytest.raises(ConfigError, match="not a model file"):
        load_model_file(tmp_path / "d.yaml")


# ------------------------------------------------------------------------------------- through a bag, the CLI
def test_cli_diagnose_writes_the_contract_file_and_identify_model_gains(dry, tmp_path):
    from hexapod_ros.cli.sysid import main as sysid
    from hexapod_ros.io.design import write_design
    spec = MultisineSpec(dofs=("x",), f_min=0.4, f_max=2.3, resolution=0.1, sample_rate=500.0, periods=3,
                         realizations=1, spectrum="flat_acceleration", peak={"x": 0.01}, seed=4)
    design = design_multisine(spec, optimise=False)
    hidden = TwinModel.from_setup(dry).with_effects(noise_std=NOISE, delay_s=0.0411,
                                                    loadcell_gain=np.array([0.87, 1, 1, 1, 1, 1]))
    bag = simulate_campaign(design, dry.text, hidden, tmp_path / "bag", seed=2, wrench_phase_s=0.0004)
    out = tmp_path / "diag"
    assert sysid(["diagnose", str(bag), "--out", str(out), "--quiet"]) == 0
    doc = json.loads((out / "diagnosis.json").read_text())
    assert list(doc)[:3] == ["baseline", "findings", "extended"]
    assert set(doc["baseline"]) >= {"residual_rel"} and set(doc["extended"]) >= {"residual_rel"}
    assert [f["effect"] for f in doc["findings"]] == ["time_delay", "loadcell_gain"]
    for f in doc["findings"]:
        assert set(f) >= {"effect", "parameters", "residual_rel_before", "residual_rel_after", "gain", "evidence"}
        assert f["gain"] == pytest.approx(1 - f["residual_rel_after"] / f["residual_rel_before"])
    assert doc["findings"][0]["residual_rel_before"] == doc["baseline"]["residual_rel"]
    assert doc["findings"][1]["residual_rel_before"] == doc["findings"][0]["residual_rel_after"]
    assert doc["extended"]["residual_rel"] == doc["findings"][-1]["residual_rel_after"]
    assert abs(doc["findings"][0]["parameters"]["delay_s"] - 0.0411) < 0.002
    assert doc["findings"][1]["parameters"]["gain"][0] == pytest.approx(0.87, abs=0.013)
    for png in ("residual_spectra.png", "line_ratios.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"
    assert "time_delay" in (out / "report.md").read_text()
    # the extended model corrects the identification: 16.67 kg again
    err = doc["identification"]["after"]["errors"]["x"]
    assert abs(err["total_mass_mean"] - 16.67) < 0.1
    assert abs(doc["identification"]["before"]["errors"]["x"]["total_mass_mean"] - 0.87 * 16.67) < 0.2
    ident_out = tmp_path / "ident"
    assert sysid(["identify", str(bag), "--out", str(ident_out), "--model", str(out / "model.yaml"), "--quiet",
                  "--no-plots"]) == 0
    got = json.loads((ident_out / "identification.json").read_text())
    assert np.mean([row[0][0] for row in got["total_mass"]]) == pytest.approx(16.67, abs=0.1)
    assert got["delay_s"] == pytest.approx(0.0411, abs=0.002)
    # and the simulation takes the model file too: simulating with it reproduces the recording's residual level
    design_path = write_design(tmp_path / "design.json", design)
    assert sysid(["simulate", str(design_path), "--setup", str(config_dir() / "setup_dry_cylinder.yaml"),
                  "--out", str(tmp_path / "bag2"), "--model", str(out / "model.yaml"), "--quiet"]) == 0
    out2 = tmp_path / "diag2"
    assert sysid(["diagnose", str(tmp_path / "bag2"), "--out", str(out2), "--quiet", "--no-identify",
                  "--no-plots"]) == 0
    assert [f["effect"] for f in json.loads((out2 / "diagnosis.json").read_text())["findings"]] == [
        "time_delay", "loadcell_gain"]


def test_cli_diagnose_names_a_bad_bag(tmp_path, capsys):
    from hexapod_ros.cli.sysid import main as sysid
    assert sysid(["diagnose", str(tmp_path / "nope"), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "nope" in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown effect 'gravity'"):
        core.diagnose(TwinModel.from_setup(load_setup(config_dir() / "setup_dry_cylinder.yaml")), [],
                      candidates=["gravity"])
