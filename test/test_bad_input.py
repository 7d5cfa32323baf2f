"""Bad input gets a clear error (issue 12, Part G item 7) and the main job's checker tells the truth (item 8).

Every command runs in-process with hostile input: exit status 2, one line on stderr naming the file and the key (or
the option), no traceback, and nothing written. The set-up validation is tested on the parser too. Launch-free.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from hexapod_ros.cli import multisine as multisine_cli
from hexapod_ros.cli import plan as plan_cli
from hexapod_ros.cli import replay as replay_cli
from hexapod_ros.cli import sysid as sysid_cli
from hexapod_ros.cli import track as track_cli
from hexapod_ros.io.config import ConfigError, config_dir
from hexapod_ros.io.design import load_design
from hexapod_ros.io.setup import load_setup, parse_setup
from hexapod_ros.io.trajectory import TrajectoryFileError, read_trajectory_file

ROOT = Path(__file__).resolve().parents[1]
DRY = config_dir() / "setup_dry_cylinder.yaml"
WET = config_dir() / "setup_wet_cylinder.yaml"
SPEC = config_dir() / "multisine_siso_surge.yaml"


def cli(capsys, main, *argv):
    """(exit status, stdout, stderr) of ``main(argv)``; a usage error's SystemExit counts as its status."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as e:
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(err: str, *needles) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err and "error" in lines[0], err
    for n in needles:
        assert str(n) in lines[0], (n, lines[0])
    return lines[0]


def _doc(path=DRY) -> dict:
    return yaml.safe_load(path.read_text())


def _write(tmp_path, doc, name="setup.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


@pytest.fixture
def a_file(tmp_path) -> Path:
    p = tmp_path / "a_file"
    p.write_text("x")
    return p


@pytest.fixture
def safe_csv(tmp_path) -> Path:
    p = tmp_path / "safe.csv"
    p.write_text("t,x\n0,0\n0.001,0\n0.002,0\n")
    return p


# ------------------------------------------------------------------------------------------------ the set-up
def test_setup_typos_are_refused_with_the_nearest_key(tmp_path):
    wet = _doc(WET)
    wet["fluids"] = wet.pop("fluid")  # was read as dry
    with pytest.raises(ConfigError, match=r"unknown key\(s\) fluids \(did you mean 'fluid'\?\)"):
        load_setup(_write(tmp_path, wet))
    dry = _doc()
    dry["gravty"] = dry.pop("gravity")  # fell back to the default
    with pytest.raises(ConfigError, match=r"gravty \(did you mean 'gravity'\?\)"):
        load_setup(_write(tmp_path, dry))
    dry = _doc()
    dry["payload"]["mas"] = dry["payload"].pop("mass")
    with pytest.raises(ConfigError, match=r"payload: unknown key\(s\) mas \(did you mean 'mass'\?\)"):
        load_setup(_write(tmp_path, dry))


@pytest.mark.parametrize("edit, needle", [
    (lambda d: d["payload"].__setitem__("mass", 16670), "payload.mass: expected 0 to 1000 kg"),  # grams
    (lambda d: d["payload"].__setitem__("mass", float("nan")), "payload.mass: expected a finite number"),
    (lambda d: d.__setitem__("gravity", 98.0665), "gravity: expected 9.7 to 9.9 m/s^2"),
    (lambda d: d.__setitem__("gravity", float("inf")), "gravity: expected a finite number"),
    (lambda d: d["payload"].__setitem__("inertia_at_cg", [[7e3, 0, 0], [0, 7e3, 0], [0, 0, 1]]),
     "payload.inertia_at_cg: values expected within"),
    (lambda d: d["payload"].__setitem__("cg_in_platform", [0, 0, -375.0]), "payload.cg_in_platform: element 2"),
    (lambda d: d.__setitem__("motion_datum_in_platform", [0, 0, 0, 0, 0, 90.0]), "motion_datum_in_platform: "
                                                                                 "element 5 (yaw)"),
    (lambda d: d["fluid"].__setitem__("density", 1.0), "fluid.density: expected 950 to 1100 kg/m^3"),  # g/cm^3
    (lambda d: d["fluid"].__setitem__("water_depth", 300.0), "fluid.water_depth: expected 0 to 50 m"),
    (lambda d: d["fluid"].__setitem__("free_surface_z_in_base", float("nan")), "fluid.free_surface_z_in_base"),
    (lambda d: d["geometry"].__setitem__("diameter", 21.59), "geometry.diameter: expected 0 to 3.048 m"),  # cm
    (lambda d: d["geometry"].__setitem__("lenght", 0.6), "geometry: unknown key(s) lenght (did you mean 'length'"),
    (lambda d: d.__setitem__("hydrodynamics", {"frequencies_hz": "abc", "added_mass": [], "damping": []}),
     "hydrodynamics.frequencies_hz: expected a list of numbers, got 'abc'"),
    (lambda d: d.__setitem__("hydrodynamics", {"frequencies_hz": [1.0, 0.5], "added_mass": np.zeros((2, 6, 6)).tolist(),
                                               "damping": np.zeros((2, 6, 6)).tolist()}),
     "hydrodynamics.frequencies_hz: expected one or more frequencies > 0 Hz in increasing order"),
    (lambda d: d.__setitem__("hydrodynamics", {"frequencies_hz": [1.0], "added_mass": [[[float("nan")] * 6] * 6],
                                               "damping": np.zeros((1, 6, 6)).tolist()}),
     "hydrodynamics.added_mass: NaN or infinite value"),
    (lambda d: d["payload"].__setitem__("mass", "1e3"), "payload.mass: expected a number, got the text '1e3'"),
])
def test_absurd_setup_values_are_refused_with_the_range(tmp_path, edit, needle):
    doc = _doc(WET)
    edit(doc)
    p = _write(tmp_path, doc)
    with pytest.raises(ConfigError) as e:
        load_setup(p)
    assert str(e.value).startswith(f"{p}: ") and needle in str(e.value), str(e.value)


def test_shipped_and_metadata_setups_still_load():
    assert load_setup(DRY).fluid is None and load_setup(WET).fluid["density"] == 1000.0
    s = parse_setup(DRY.read_text() + "operator: someone\nnotes: calm water\n", "x.yaml")
    assert s.extra == {"operator": "someone", "notes": "calm water"}


def test_setup_defects_through_the_clis(capsys, tmp_path, safe_csv):
    """The issue's set-up defects, end to end: the command stops at the set-up, naming file and key."""
    grams = _doc()
    grams["payload"]["mass"] = 16670
    p = _write(tmp_path, grams, "grams.yaml")
    out = tmp_path / "id"
    code, _, err = cli(capsys, sysid_cli.main, "identify", tmp_path, "--out", out, "--setup", p, "--quiet")
    assert code == 2 and not out.exists()
    one_line_error(err, p, "payload.mass", "1000 kg")
    wet = _doc(WET)
    wet["fluids"] = wet.pop("fluid")
    p = _write(tmp_path, wet, "fluids.yaml")
    code, _, err = cli(capsys, plan_cli.main, "check", safe_csv, "--setup", p, "--no-clearance")
    assert code == 2
    one_line_error(err, p, "fluids", "did you mean 'fluid'")


# ------------------------------------------------------------------------------------------------ options
@pytest.mark.parametrize("argv, needle", [
    (["identify", "{bag}", "--out", "{out}", "--delay", "-1"], "--delay: expected 0 to 1 s"),
    (["identify", "{bag}", "--out", "{out}", "--delay", "nan"], "--delay: expected a delay in seconds, got nan"),
    (["identify", "{bag}", "--out", "{out}", "--delay", "inf"], "--delay"),
    (["identify", "{bag}", "--out", "{out}", "--degree", "-3"], "--degree"),
    (["diagnose", "{bag}", "--out", "{out}", "--min-gain", "nan"], "--min-gain: expected a finite number"),
    (["diagnose", "{bag}", "--out", "{out}", "--min-gain", "1"], "--min-gain: expected from 0 to below 1"),
    (["simulate", "{design}", "--setup", str(DRY), "--out", "{out}", "--wrench-rate", "0"], "--wrench-rate"),
    (["simulate", "{design}", "--setup", str(DRY), "--out", "{out}", "--delay", "-1"], "--delay: expected from 0"),
    (["simulate", "{design}", "--setup", str(DRY), "--out", "{out}", "--noise-force", "nan"], "--noise-force"),
    (["simulate", "{design}", "--setup", str(DRY), "--out", "{out}", "--seed", "-1"], "--seed"),
])
def test_sysid_options_out_of_range(capsys, tmp_path, argv, needle):
    out = tmp_path / "out"
    fill = {"bag": str(tmp_path), "out": str(out), "design": str(tmp_path / "design.json")}
    code, _, err = cli(capsys, sysid_cli.main, *[a.format(**fill) for a in argv])
    assert code == 2 and not out.exists()
    one_line_error(err, needle)


def test_delay_from_a_bad_identification(capsys, tmp_path):
    for text, needle in (('{"delay_s": NaN}', "delay_s"), ('{"delay_s": -1}', "expected 0 to 1 s"),
                         ("[1]", "delay_s: missing"), ("{", "not valid JSON")):
        j = tmp_path / "id.json"
        j.write_text(text)
        code, _, err = cli(capsys, sysid_cli.main, "identify", tmp_path, "--out", tmp_path / "o", "--delay-from", j)
        assert code == 2
        one_line_error(err, j, needle)


def test_wrench_rate_below_nyquist_of_the_design(capsys, tmp_path, small_design):
    code, _, err = cli(capsys, sysid_cli.main, "simulate", small_design, "--setup", DRY, "--out", tmp_path / "b",
                       "--wrench-rate", "3")
    assert code == 2 and not (tmp_path / "b").exists()
    one_line_error(err, "--wrench-rate", "alias")


@pytest.fixture(scope="module")
def small_design(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("design")
    code = multisine_cli.main(["design", str(SPEC), "--out", str(out), "--no-optimise", "--no-clearance", "--quiet",
                               "--resolution", "0.5", "--periods", "2", "--realizations", "1"])
    assert code in (0, 1)
    return out / "design.json"


# ------------------------------------------------------------------------------------------------ outputs
def test_out_under_a_file_is_one_line_and_writes_nothing(capsys, tmp_path, a_file, small_design):
    """NotADirectoryError tracebacks in identify, simulate, diagnose, multisine design (and track report)."""
    under = a_file / "sub"
    runs = [
        (sysid_cli.main, ["identify", tmp_path, "--out", under]),
        (sysid_cli.main, ["diagnose", tmp_path, "--out", under]),
        (sysid_cli.main, ["simulate", small_design, "--setup", DRY, "--out", under / "bag"]),
        (multisine_cli.main, ["design", SPEC, "--out", under, "--no-clearance", "--quiet"]),
        (track_cli.main, ["report", tmp_path, "--out", under]),
        (plan_cli.main, ["sine", "--amplitude", "0.01", "--frequency", "1", "--out", under / "s.csv",
                         "--no-clearance"]),
    ]
    for main, argv in runs:
        code, out, err = cli(capsys, main, *argv)
        assert code == 2, (argv, err)
        one_line_error(err, a_file, "is a file, not a directory")
    assert a_file.read_text() == "x"


def test_simulate_refuses_an_existing_bag_before_work(capsys, tmp_path, small_design):
    bag = tmp_path / "old.bag"
    bag.mkdir()
    code, _, err = cli(capsys, sysid_cli.main, "simulate", small_design, "--setup", DRY, "--out", bag)
    assert code == 2 and list(bag.iterdir()) == []
    one_line_error(err, bag, "exists already")


# ------------------------------------------------------------------------------------------------ files
def test_csv_with_huge_values_is_refused_before_the_check(capsys, tmp_path):
    p = tmp_path / "big.csv"
    p.write_text("t,x\n0,0\n0.001,1e300\n")  # was a SystemError from the compiled check
    code, _, err = cli(capsys, plan_cli.main, "check", p, "--no-clearance")
    assert code == 2
    one_line_error(err, p, "line 3", "x = 1e+300 m")
    p.write_text("t,x\n0,0\n1e300,0\n")
    with pytest.raises(TrajectoryFileError, match="line 3: t = 1e"):
        read_trajectory_file(p)
    p.write_text("t,x\n0,0\n1e-300,0\n")  # was a ZeroDivisionError in the check
    with pytest.raises(TrajectoryFileError, match="line 3: a time step of 1e-300 s"):
        read_trajectory_file(p)
    p = tmp_path / "big.yaml"
    p.write_text("poses: [[0, 0, 0, 0, 0, 1.0e+300]]\n")
    with pytest.raises(TrajectoryFileError, match=r"poses\[0\]: yaw"):
        read_trajectory_file(p)


@pytest.mark.parametrize("name", ["setup.yaml", "traj.csv", "poses.yaml", "design.json", "spec.yaml"])
def test_non_utf8_files_are_named(capsys, tmp_path, name):
    p = tmp_path / name
    p.write_bytes(b"# caf\xe9 latin-1\n" + (DRY.read_bytes() if name == "setup.yaml" else b"t,x\n0,0\n"))
    if name == "setup.yaml":
        code, _, err = cli(capsys, plan_cli.main, "check", tmp_path / "x.csv", "--setup", p, "--no-clearance")
    elif name == "design.json":
        code, _, err = cli(capsys, sysid_cli.main, "simulate", p, "--setup", DRY, "--out", tmp_path / "b")
    elif name == "spec.yaml":
        code, _, err = cli(capsys, multisine_cli.main, "design", p, "--out", tmp_path / "d", "--quiet")
    else:
        code, _, err = cli(capsys, plan_cli.main, "check", p, "--no-clearance")
    assert code == 2
    one_line_error(err, p, "not UTF-8 text")


HOSTILE = {
    "empty": b"",
    "binary": bytes(range(256)) * 4,
    "nan": b"nan\n",
    "huge": b"1" * 400 + b"\n",
}


@pytest.mark.parametrize("kind", [*HOSTILE, "directory", "missing"])
def test_hostile_files_on_every_cli(capsys, tmp_path, kind):
    """Each file argument of each command given an empty, binary, NaN or huge-number file, a directory or nothing:
    exit 2 and one line naming the file (the replay is given only what it refuses before rclpy starts)."""
    def make(name):
        p = tmp_path / kind / name
        p.parent.mkdir(exist_ok=True)
        if kind == "directory":
            p.mkdir()
        elif kind != "missing":
            p.write_bytes(HOSTILE[kind])
        return p
    runs = [
        (plan_cli.main, ["check", make("t.csv"), "--no-clearance"], "t.csv"),
        (plan_cli.main, ["check", make("t.yaml"), "--no-clearance"], "t.yaml"),
        (plan_cli.main, ["check", make("t.npz"), "--no-clearance"], "t.npz"),
        (plan_cli.main, ["workspace", "--config", make("hexapod.yaml"), "--no-clearance"], "hexapod.yaml"),
        (plan_cli.main, ["workspace", "--setup", make("s.yaml"), "--no-clearance"], "s.yaml"),
        (multisine_cli.main, ["design", make("spec.yaml"), "--out", tmp_path / "d", "--quiet"], "spec.yaml"),
        (sysid_cli.main, ["identify", make("b.mcap"), "--out", tmp_path / "o", "--quiet"], "b.mcap"),
        (sysid_cli.main, ["identify", tmp_path, "--setup", make("s2.yaml"), "--out", tmp_path / "o"], "s2.yaml"),
        (sysid_cli.main, ["identify", tmp_path, "--model", make("m.yaml"), "--out", tmp_path / "o"], "m.yaml"),
        (sysid_cli.main, ["diagnose", make("b2.mcap"), "--out", tmp_path / "o", "--quiet"], "b2.mcap"),
        (sysid_cli.main, ["simulate", make("d.json"), "--setup", DRY, "--out", tmp_path / "o"], "d.json"),
        (track_cli.main, ["report", make("b3.mcap"), "--out", tmp_path / "o"], "b3.mcap"),
        (track_cli.main, ["calibrate-camera", make("views"), "--out", tmp_path / "cam.yaml"], "views"),
    ]
    if kind in ("missing", "directory"):
        runs.append((replay_cli.main, [make("r.mcap")] if kind == "missing" else ["--rate", "nan", tmp_path],
                     "r.mcap" if kind == "missing" else "--rate"))
    for main, argv, named in runs:
        code, out, err = cli(capsys, main, *argv)
        if kind == "directory" and named == "views":
            assert code == 2 and "no *.png images" in err  # a folder is what calibrate-camera wants
            continue
        if kind == "directory" and named.endswith(".mcap") and code == 2:
            one_line_error(err, named)  # a directory is a bag's form: refused as not a bag
            continue
        assert code == 2, (kind, argv, code, err)
        one_line_error(err, named)
    assert not (tmp_path / "o").exists() and not (tmp_path / "d").exists()


@pytest.mark.parametrize("argv, needle", [
    (["sine", "--amplitude", "nan", "--frequency", "1", "--out", "{t}/s.csv"], "--amplitude"),
    (["sine", "--amplitude", "0.01", "--frequency", "inf", "--out", "{t}/s.csv"], "--frequency"),
    (["sine", "--amplitude", "0.01", "--frequency", "1", "--periods", "-5", "--out", "{t}/s.csv"], "--periods"),
    (["sine", "--amplitude", "0.01", "--frequency", "1", "--rate", "1e12", "--out", "{t}/s.csv"], "--rate"),
    (["sine", "--amplitude", "0.01", "--frequency", "0.001", "--periods", "100000", "--out", "{t}/s.csv"],
     "more than the 10,000,000"),
    (["move", "{t}/m.yaml", "--rate", "-1", "--out", "{t}/m.csv"], "--rate"),
])
def test_plan_options_out_of_range(capsys, tmp_path, argv, needle):
    code, _, err = cli(capsys, plan_cli.main, *[a.format(t=tmp_path) for a in argv], "--no-clearance")
    assert code == 2 and not (tmp_path / "s.csv").exists()
    one_line_error(err, needle)


@pytest.mark.parametrize("argv, needle", [
    (["--periods", "-3"], "--periods"), (["--realizations", "1000000"], "--realizations"),
    (["--sample-rate", "nan"], "--sample-rate"), (["--resolution", "1e-9"], "resolution_hz"),
    (["--translation-peak", "10"], "--translation-peak"), (["--starts", "0"], "--starts"),
])
def test_multisine_overrides_out_of_range(capsys, tmp_path, argv, needle):
    out = tmp_path / "d"
    code, _, err = cli(capsys, multisine_cli.main, "design", SPEC, "--out", out, "--no-clearance", "--quiet", *argv)
    assert code == 2 and not out.exists()
    one_line_error(err, needle)


def test_hand_edited_design_with_absurd_amplitudes(tmp_path, small_design):
    doc = json.loads(small_design.read_text())
    doc["amplitudes"]["x"][0] = 1e300
    p = tmp_path / "design.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match=r"amplitudes\.x: a line's amplitude of 1e\+300"):
        load_design(p)


# ------------------------------------------------------------------------------------------------ item 8
VERIFY = ROOT / "scripts" / "verify.py"


def _verify(*argv):
    r = subprocess.run([sys.executable, str(VERIFY), *map(str, argv)], capture_output=True, text=True, timeout=60)
    return r.returncode, r.stdout + r.stderr


def _ident(path: Path, masses, delay=0.0411):
    path.mkdir(parents=True, exist_ok=True)
    tm = np.zeros((len(masses), 6, 6))
    tm[:, 0, 0] = masses
    (path / "identification.json").write_text(json.dumps(
        {"frequencies_hz": list(np.linspace(0.4, 2.35, len(masses))), "total_mass": tm.tolist(), "delay_s": delay}))
    return path / "identification.json"


@pytest.mark.parametrize("mean, ok", [(16.67, True), (16.36, True), (16.6, True), (15.06, False), (11.17, False)])
def test_verify_live_mass(tmp_path, mean, ok):
    """The live step's +- 0.5 kg: the fake PID lag's 16.36 kg passes; 15.06 and 11.17 kg fail, naming the step."""
    j = _ident(tmp_path / "id", mean + 0.2 * np.sin(np.arange(40)))
    code, text = _verify("live campaign", "mass", j, "--truth", 16.67, "--tol", 0.5, "--rmse", 1.0)
    assert code == (0 if ok else 1), text
    assert "live campaign" in text and (("MISSED" in text) != ok)


def test_verify_prediction_delay_findings_tracking_and_missing_files(tmp_path):
    j = _ident(tmp_path / "wet", np.full(40, 34.9), delay=0.0450)
    f = np.linspace(0.4, 2.35, 40)
    pred = np.zeros((40, 6, 6))
    pred[:, 0, 0] = 34.92
    np.savez(tmp_path / "wet" / "identification.npz", prediction_frequencies_hz=f, prediction_total_mass=pred)
    assert _verify("wet", "mass", j, "--prediction", "--tol", 0.2, "--rmse", 0.15)[0] == 0
    pred[:, 0, 0] = 36.0
    np.savez(tmp_path / "wet" / "identification.npz", prediction_frequencies_hz=f, prediction_total_mass=pred)
    assert _verify("wet", "mass", j, "--prediction", "--tol", 0.2)[0] == 1
    code, text = _verify("dry", "delay", j, "--truth", 0.0411, "--tol", 0.001)
    assert code == 1 and "45.00 ms" in text
    d = tmp_path / "diagnosis.json"
    d.write_text(json.dumps({"findings": [{"effect": "time_delay", "parameters": {"delay_s": 0.0412}},
                                          {"effect": "loadcell_load_coupling",
                                           "parameters": {"coefficients": {"fx": 0.0015, "fy": None}}}],
                             "identification": {"after": {"errors": {"x": {"total_mass_mean": 34.6,
                                                                           "reference_mean": 34.68}}}}}))
    assert _verify("ep", "finding", d, "--effect", "time_delay", "--param", "delay_s", "--truth", 0.0411,
                   "--rel-tol", 0.05)[0] == 0
    assert _verify("ep", "finding", d, "--effect", "loadcell_load_coupling", "--param", "coefficients.fx",
                   "--truth", 0.00235, "--rel-tol", 0.15)[0] == 1
    code, text = _verify("ep", "finding", d, "--effect", "loadcell_gain", "--param", "gain", "--truth", 1,
                         "--rel-tol", 0.1)
    assert code == 1 and "no loadcell_gain finding" in text
    assert _verify("ep", "corrected", d, "--rel-tol", 0.03)[0] == 0
    t = tmp_path / "tracking.json"
    t.write_text(json.dumps({"rmse_translation_mm": 1.4, "rmse_rotation_deg": 0.01, "samples": 76}))
    assert _verify("track", "tracking", t, "--max-mm", 1.0, "--max-deg", 0.1)[0] == 1
    t.write_text(json.dumps({"rmse_translation_mm": 1.4, "rmse_rotation_deg": 0.01, "samples": 24, "lag_ms": 40.8,
                             "rmse_translation_after_lag_mm": 0.03}))
    lag = ("--lag-ms", 41.1, "--lag-tol", 3, "--max-mm-after-lag", 0.2, "--max-deg", 0.1)
    assert _verify("track", "tracking", t, *lag)[0] == 0
    assert _verify("track", "tracking", t, *lag[:2], "--lag-tol", 0.1)[0] == 1  # 40.8 is not 41.1 +- 0.1
    t.write_text(json.dumps({"rmse_translation_mm": 1.4, "rmse_rotation_deg": 0.01, "samples": 2, "lag_ms": None}))
    code, text = _verify("track", "tracking", t, *lag)
    assert code == 2 and "after_lag" in text  # too few poses for a lag: unreadable, not a pass
    code, text = _verify("gone", "mass", tmp_path / "absent.json", "--truth", 16.67, "--tol", 0.1)
    assert code == 2 and "gone" in text and "absent.json" in text
    (tmp_path / "nan.json").write_text('{"delay_s": NaN}')
    assert _verify("nan", "delay", tmp_path / "nan.json", "--truth", 0.04, "--tol", 0.01)[0] == 2


def test_run_sh_checks_every_figure_it_prints():
    """Each step of run.sh that prints a recovered figure is followed by its check, and a miss fails the script."""
    text = (ROOT / "scripts" / "run.sh").read_text()
    for step in ("dry simulation", "wet simulation", "episode diagnosis", "live campaign", "camera tracking",
                 "live diagnosis"):
        assert f'verify "{step}"' in text, step
    assert 'exit 1' in text.split('verify "live diagnosis"')[1]
