"""Identification from the measured input (Part H items 1 and 5): bags from the fake rig's PID played offline
(``simulate --measured``: hexapod_ros.app.servo_playback, the fake controller's AxisModel at 976.5625 us), aligned
by their TriggerEdges; and from the platform IMU (``simulate --imu``: hexapod_ros.app.imu_playback, the fake BMI088 of
hardware/imu.py on its own clock). The truth is only in the simulation (the set-up's 16.67 kg dry cylinder)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hexapod_ros import contract as C
from hexapod_ros.app.campaign import CLOCK_ORIGIN_NS, simulate_campaign
from hexapod_ros.io.config import config_dir
from hexapod_ros.core.multisine import MultisineSpec, design_multisine
from hexapod_ros.core.twin import TwinModel
from hexapod_ros.cli.sysid import main as sysid_main
from hexapod_ros.app.identification import identification_json
from hexapod_ros.app.sysid_job import identify_bag
from hexapod_ros.hardware.imu import ImuNoise
from hexapod_ros.app.imu_playback import ImuPlayback
from hexapod_ros.io import bags
from hexapod_ros.io.design import write_design
from hexapod_ros.io.setup import load_setup
from hexapod_ros.app.servo_playback import ServoPlayback

MASS = 16.67
LOW_NOISE = np.array([0.02] * 3 + [0.002] * 3)  # N, N m: low, so that the PID's error stands above the noise


@pytest.fixture(scope="module")
def dry():
    return load_setup(config_dir() / "setup_dry_cylinder.yaml")


def _design(periods=2, realizations=2):
    spec = MultisineSpec(dofs=("x",), f_min=0.4, f_max=2.0, resolution=0.4, sample_rate=1000.0, periods=periods,
                         realizations=realizations, ramp_s=1.0, spectrum="flat_acceleration", peak={"x": 0.01},
                         seed=3)
    return design_multisine(spec, maxiter=20)


class _Dropping(ServoPlayback):
    """The fake rig's playback with measured-pose samples lost (blocks whose first_index is in ``drop``)."""

    def __init__(self, *a, drop=(), **kw):
        super().__init__(*a, **kw)
        self.drop = drop

    def _write(self, writer, first_index, data):
        keep = np.ones(data.shape[0], dtype=bool)
        for lo, hi in self.drop:
            keep &= ~((np.arange(data.shape[0]) + first_index >= lo) & (np.arange(data.shape[0]) + first_index < hi))
        start = 0
        while start < data.shape[0]:          # write the kept runs, each with its own first_index
            if not keep[start]:
                start += 1
                continue
            end = start + int(np.argmin(np.append(keep[start:], False)))
            super()._write(writer, first_index + start, data[start:end])
            start = end


def _simulate(dry, path, design, motion=None, seed=5, imu=None):
    model = TwinModel.from_setup(dry, noise_std=LOW_NOISE)
    return simulate_campaign(design, dry.text, model, path, seed=seed, wrench_phase_s=0.00037, motion=motion,
                             imu=imu)


@pytest.fixture(scope="module")
def rig_bag(dry, tmp_path_factory):
    return _simulate(dry, tmp_path_factory.mktemp("rig") / "bag", _design(),
                     ServoPlayback(dry, origin_ns=CLOCK_ORIGIN_NS))


def test_measured_input_removes_the_pid_error(rig_bag):
    cmd, _ = identify_bag(rig_bag, input="commanded")
    meas, _ = identify_bag(rig_bag)                       # default: measured, the bag has it
    err_cmd = (cmd.total_mass[:, 0, 0] - MASS) / MASS
    err_meas = (meas.total_mass[:, 0, 0] - MASS) / MASS
    # the commanded input carries the PID's frequency-dependent error: a lead it must estimate as a delay
    assert abs(cmd.delay_s) > 0.5e-3 or np.abs(err_cmd).max() > 3e-3, (cmd.delay_s, err_cmd)
    assert np.abs(err_meas).max() < 3e-3, err_meas
    assert abs(meas.delay_s) < 0.1e-3, meas.delay_s
    assert np.abs(err_meas).max() < np.abs(err_cmd).max()
    assert {v["input"] for v in meas.inputs.values()} == {"measured"}
    assert all("default" in v["reason"] for v in meas.inputs.values())
    doc = identification_json(meas)
    assert doc["alignment"] == {e: "trigger_edge:/loadcell/wrench" for e in ("exp00", "exp01")}
    assert doc["input"] == "measured" and doc["inputs"]["exp00"]["input"] == "measured"


def test_a_models_delay_corrects_the_commanded_input_only(rig_bag):
    """A diagnosis' time_delay is the motion behind its command: identify --model removes it from the commanded
    input; the measured input already carries it (removing it there gave 15.5 kg for 16.67 on a live bag)."""
    effects = {"time_delay": {"delay_s": 0.0411}}
    meas, _ = identify_bag(rig_bag, model_effects=effects)
    assert np.abs(meas.total_mass[:, 0, 0] - MASS).max() < 3e-3 * MASS, meas.total_mass[:, 0, 0]
    assert abs(meas.delay_s) < 0.1e-3 and any("not removed" in w for w in meas.warnings), meas.warnings
    cmd, _ = identify_bag(rig_bag, model_effects=effects, input="commanded")
    assert cmd.delay_s == 0.0411 and not cmd.delay_estimated


def test_gaps_in_the_measured_pose(dry, tmp_path):
    """exp00 loses samples in its period 0 (periods 1..2 used, measured); exp01 in its period 1 (no two whole
    periods in a row: the commanded input, said so)."""
    design = _design(periods=3, realizations=2)
    T = 1.0 / 1024.0
    # the servo index of each experiment's trigger, as simulate_campaign lays them out (lead 0.5 s, pause 1 s)
    n_s = design.spec.periods * design.spec.period_samples + 2 * design.spec.ramp_samples
    trig0 = CLOCK_ORIGIN_NS + int(1.0e9)
    trig1 = trig0 + round(n_s * 1e9 / 1000.0) + int(1.0e9) + int(0.5e9)
    period_s = design.spec.period_samples / 1000.0
    gap0 = int(((trig0 - CLOCK_ORIGIN_NS) * 1e-9 + 1.0 + 0.3 * period_s) / T)
    gap1 = int(((trig1 - CLOCK_ORIGIN_NS) * 1e-9 + 1.0 + 1.5 * period_s) / T)
    bag = _simulate(dry, tmp_path / "gaps", design,
                    _Dropping(dry, origin_ns=CLOCK_ORIGIN_NS, drop=[(gap0, gap0 + 300), (gap1, gap1 + 300)]))
    ident, _ = identify_bag(bag)
    assert ident.inputs["exp00"]["input"] == "measured"
    assert "around its gaps" in ident.inputs["exp00"]["reason"]
    assert ident.inputs["exp01"]["input"] == "commanded"
    assert "fell back to the commanded input" in ident.inputs["exp01"]["reason"]
    assert any("exp01" in w and "fell back" in w for w in ident.warnings)
    assert any(e["experiment"] == "exp00" and "measured-pose" in e["reason"] and e["periods"] == [0]
               for e in ident.excluded_periods), ident.excluded_periods


def test_bag_without_measured_pose_uses_the_commanded_input(dry, tmp_path):
    """A v1 bag: read as before (stamps, commanded), the same numbers whatever the default."""
    bag = _simulate(dry, tmp_path / "v1", _design(periods=2, realizations=1))
    rec = bags.read_bag(bag)
    assert rec.trigger_edges == [] and rec.imu is None and C.MEASURED_POSE_TOPIC not in rec.streams
    a, _ = identify_bag(bag)
    b, _ = identify_bag(bag, input="commanded")
    assert np.array_equal(a.total_mass, b.total_mass, equal_nan=True) and a.delay_s == b.delay_s
    assert a.inputs["exp00"] == {"input": "commanded",
                                 "reason": "the bag has no /hexapod/measured_pose for this experiment"}
    assert a.alignment == {"exp00": "stamps"}
    c, _ = identify_bag(bag, input="measured")            # asked for, not there: commanded, and said so
    assert c.inputs["exp00"]["input"] == "commanded" and "asked for the measured input" in c.inputs["exp00"]["reason"]
    assert any("exp00" in w and "commanded input" in w for w in c.warnings)


def _copy_bag(src, dst, edit):
    """Copy a bag message by message; ``edit(topic, msg)`` may change a deserialized TriggerEdge in place."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    reader, _ = bags.open_reader(src)
    ts = reader.typestore
    w = Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    conns = {c.id: w.add_connection(c.topic, c.msgtype, typestore=ts) for c in reader.connections}
    for c, t, raw in reader.messages():
        if c.topic == C.TRIGGER_EDGE_TOPIC:
            m = ts.deserialize_cdr(raw, c.msgtype)
            edit(m)
            raw = ts.serialize_cdr(m, c.msgtype)
        w.write(conns[c.id], t, raw)
    w.close()
    reader.close()
    return dst


def test_trigger_edge_that_disagrees_with_the_stamps(rig_bag, tmp_path):
    def shift(m):
        if m.experiment_id == "exp01" and m.stream == C.WRENCH_TOPIC:
            m.sample_index += 5

    bag = _copy_bag(rig_bag, tmp_path / "shifted", shift)
    ident, _ = identify_bag(bag)
    hits = [w for w in ident.warnings if "'exp01'" in w and "index from the edge" in w]
    assert len(hits) == 1, ident.warnings
    assert "index from the stamps" in hits[0] and "+5." in hits[0]
    assert not any("'exp00'" in w and "index from the edge" in w for w in ident.warnings)
    assert ident.alignment["exp01"] == "trigger_edge:/loadcell/wrench"


def test_imu_in_a_wrong_frame_or_rate_is_refused(tmp_path):
    with bags.BagWriter(tmp_path / "imu_frame") as w:
        for k in range(50):
            w.write_imu(CLOCK_ORIGIN_NS + k * 5_000_000, (0, 0, 9.81), (0, 0, 0),
                        frame_id="base_link" if k % 2 else "imu")
    rec = bags.read_bag(tmp_path / "imu_frame", require=())
    assert any("/imu/data" in x and "25 of 50 messages refused" in x and "base_link" in x for x in rec.warnings)
    with bags.BagWriter(tmp_path / "imu_rate") as w:
        t = CLOCK_ORIGIN_NS
        for k in range(50):
            t += 5_000_000 if k % 3 else 7_100_000
            w.write_imu(t, (0, 0, 9.81), (0, 0, 0))
    rec = bags.read_bag(tmp_path / "imu_rate", require=())
    assert rec.imu is None
    assert any("/imu/data" in x and "not at a regular rate" in x for x in rec.warnings)
    with bags.BagWriter(tmp_path / "imu_ok") as w:
        for k in range(50):
            w.write_imu(CLOCK_ORIGIN_NS + k * 5_000_000, (0.1, 0, 9.81), (0, 0.2, 0))
    rec = bags.read_bag(tmp_path / "imu_ok", require=())
    assert rec.imu is not None and abs(rec.imu.sample_rate - 200.0) < 1e-9
    assert np.allclose(rec.imu.linear_acceleration[3], [0.1, 0, 9.81])


# ------------------------------------------------------------------------------------------------------ IMU input
#: the fake IMU's rate in the IMU tests: the default 400 Hz (a BMI088 ODR). The fake servo's quantisation chatter
#: (~0.024 m/s^2/sqrt(Hz) around 400 Hz, 15 times the BMI088's noise) would alias onto the lines; the fake's
#: BMI088 low-pass (145 Hz at 400 Hz ODR, hardware/imu.py) keeps it below the sensor's own noise.
IMU_RATE = 400.0


@pytest.fixture(scope="module")
def imu_bag(dry, tmp_path_factory):
    """``simulate --measured --imu``: the PID's true motion drives the wrench and the IMU."""
    return _simulate(dry, tmp_path_factory.mktemp("imu") / "bag", _design(),
                     ServoPlayback(dry, origin_ns=CLOCK_ORIGIN_NS),
                     imu=ImuPlayback(dry, origin_ns=CLOCK_ORIGIN_NS, rate=IMU_RATE, seed=11))


def _mass_and_std(ident):
    return ident.total_mass[:, 0, 0], ident.H_std[:, 0, 0] / np.sqrt(2)  # identification.json's total_mass_std


def test_imu_input_gives_the_mass_within_its_noise(imu_bag, dry, tmp_path):
    rec = bags.read_bag(imu_bag)
    assert rec.imu is not None and abs(rec.imu.sample_rate - IMU_RATE) < 1e-6 and not rec.imu.gaps
    imu, _ = identify_bag(imu_bag, input="imu")
    meas, _ = identify_bag(imu_bag)                       # the default stays measured with an IMU in the bag
    assert {v["input"] for v in meas.inputs.values()} == {"measured"}
    assert {v["input"] for v in imu.inputs.values()} == {"imu"}
    assert all("by its stamps" in v["reason"] for v in imu.inputs.values())
    assert imu.alignment == {e: "trigger_edge:/loadcell/wrench; /imu/data:stamps" for e in ("exp00", "exp01")}
    m_imu, s_imu = _mass_and_std(imu)
    m_meas, s_meas = _mass_and_std(meas)
    assert np.all(np.abs(m_imu - MASS) <= 3 * s_imu + 3e-3 * MASS), (m_imu - MASS, s_imu)
    # the IMU's noise shows in the bands: wider than the encoders' on every line, yet a usable estimate
    assert np.all(s_imu > 3 * s_meas), (s_imu, s_meas)
    assert np.all(s_imu < 0.03 * MASS), s_imu
    # ... and within a few times what the BMI088's own noise gives (the IMU on the chatter-free commanded motion)
    ideal, _ = identify_bag(_simulate(dry, tmp_path / "ideal", _design(),
                                      imu=ImuPlayback(dry, origin_ns=CLOCK_ORIGIN_NS, rate=IMU_RATE, seed=11)),
                            input="imu")
    assert np.all(s_imu < 1.5 * _mass_and_std(ideal)[1]), (s_imu, _mass_and_std(ideal)[1])
    assert abs(imu.delay_s) < 2e-3, imu.delay_s           # no timing error between the IMU's stamps and the wrench


def test_noise_free_imu_reproduces_the_motion_with_tilt_and_lever_arm(dry, tmp_path):
    """x and pitch (orthogonal multisines), the commanded motion played, an IMU with its biases but no noise at
    400 Hz: the IMU input gives the commanded input's dynamic mass within the second-order terms the spectral
    inverse neglects. Pitch tilts gravity onto the IMU's x (g theta) and the lever arm (0.15, -0.10, 0.395) m
    turns the pitch acceleration into x and z at the IMU: both must be taken out."""
    spec = MultisineSpec(dofs=("x", "pitch"), f_min=0.4, f_max=2.0, resolution=0.4, sample_rate=1000.0, periods=2,
                         realizations=1, ramp_s=1.0, spectrum="flat_acceleration", peak={"x": 0.01, "pitch": 0.01},
                         seed=3)
    biased = ImuNoise(accel_density=0.0, gyro_density=0.0, accel_bias=0.2, gyro_bias=0.017)
    bag = _simulate(dry, tmp_path / "xp", design_multisine(spec, maxiter=20),
                    imu=ImuPlayback(dry, origin_ns=CLOCK_ORIGIN_NS, rate=400.0, seed=1, noise=biased))
    cmd, _ = identify_bag(bag, input="commanded", delay="none")
    imu, _ = identify_bag(bag, input="imu", delay="none")
    assert {v["input"] for v in imu.inputs.values()} == {"imu"}
    for j in (0, 4):                                            # x, pitch
        rel = np.abs(imu.total_mass[:, j, j] - cmd.total_mass[:, j, j]) / np.abs(cmd.total_mass[:, j, j])
        assert rel.max() < 3e-3, (j, rel)
    cross = np.abs(imu.total_mass[:, 0, 4] - cmd.total_mass[:, 0, 4]) / np.abs(cmd.total_mass[:, 0, 0])
    assert cross.max() < 1e-3, cross


def test_imu_input_without_imu_in_platform_falls_back(dry, imu_bag):
    no_imu = dataclasses.replace(dry, imu_in_platform=None)
    ident, _ = identify_bag(imu_bag, setup=no_imu, input="imu")
    cmd, _ = identify_bag(imu_bag, setup=no_imu, input="commanded")
    for eid in ("exp00", "exp01"):
        assert ident.inputs[eid]["input"] == "commanded"
        assert "imu_in_platform" in ident.inputs[eid]["reason"]
        assert "fell back to the commanded input" in ident.inputs[eid]["reason"]
        assert any(eid in w and "imu_in_platform" in w for w in ident.warnings)
    assert np.array_equal(ident.total_mass, cmd.total_mass, equal_nan=True)


def _drop_imu(src, dst, lo_ns, hi_ns):
    """Copy a bag without the /imu/data messages stamped in [lo_ns, hi_ns) (lost by the driver)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    reader, _ = bags.open_reader(src)
    w = Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    conns = {c.id: w.add_connection(c.topic, c.msgtype, typestore=reader.typestore) for c in reader.connections}
    for c, t, raw in reader.messages():
        if not (c.topic == C.IMU_TOPIC and lo_ns <= t < hi_ns):
            w.write(conns[c.id], t, raw)
    w.close()
    reader.close()
    return dst


def test_lost_imu_samples_leave_their_periods_out(imu_bag, tmp_path):
    """exp00 (2 periods) loses 50 ms of IMU samples in its period 1: no two whole periods left, the commanded
    input, said so; exp01 keeps the IMU input."""
    rec = bags.read_bag(imu_bag)
    trig = next(ev[0] for ev in rec.events if ev[1] == "exp00" and ev[2] == C.TRIGGER)
    start = trig + int(1.0e9) + int(1.3 * 2.5e9)              # ramp-in 1 s, then 1.3 periods of 2.5 s
    bag = _drop_imu(imu_bag, tmp_path / "imu_gap", start, start + 50_000_000)
    assert any("/imu/data" in w and "gap" in w for w in bags.read_bag(bag).warnings)
    ident, _ = identify_bag(bag, input="imu")
    assert ident.inputs["exp00"]["input"] == "commanded"
    assert "the IMU's gaps leave too few whole periods" in ident.inputs["exp00"]["reason"]
    assert ident.inputs["exp01"]["input"] == "imu"


def test_simulate_imu_cli(dry, tmp_path, capsys):
    design = _design(periods=2, realizations=1)
    write_design(tmp_path / "d.json", design)
    assert sysid_main(["simulate", str(tmp_path / "d.json"), "--setup", str(config_dir() / "setup_dry_cylinder.yaml"),
                       "--out", str(tmp_path / "bag"), "--imu", "--imu-rate", "200", "--quiet"]) == 0
    rec = bags.read_bag(tmp_path / "bag")
    assert abs(rec.imu.sample_rate - 200.0) < 1e-6
    # at rest before the first experiment the IMU reads +g up plus its bias (BMI088 zero-g offset, 20 mg)
    assert abs(rec.imu.linear_acceleration[:50, 2].mean() - dry.gravity) < 0.1 * dry.gravity
    # its clock has its own phase: no sample on the setpoints' 1 ms grid
    assert np.all((rec.imu.stamps_ns - CLOCK_ORIGIN_NS) % 1_000_000 != 0)
    text = (config_dir() / "setup_dry_cylinder.yaml").read_text()
    (tmp_path / "no_imu.yaml").write_text("\n".join(ln for ln in text.splitlines()
                                                    if not ln.startswith("imu_in_platform")) + "\n")
    capsys.readouterr()
    assert sysid_main(["simulate", str(tmp_path / "d.json"), "--setup", str(tmp_path / "no_imu.yaml"),
                       "--out", str(tmp_path / "bag2"), "--imu", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "imu_in_platform" in err[0] and "--imu" in err[0], err
