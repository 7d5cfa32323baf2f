"""A campaign: a checked Part B design loaded for the live graph (:func:`load_campaign`), or played on the twin and
recorded as a contract bag without a graph (:func:`simulate_campaign`).

:func:`load_campaign` reads design.json, its experiments' trajectory files (written next to it by
``hexapod-multisine design``) and the set-up into a :class:`Campaign`: what ``hexapod-run`` and the runner node walk
(:mod:`hexapod_ros.app.campaign_loop`) and the size of the bag it will record (:mod:`hexapod_ros.io.disk_space`).

In a simulated campaign
the bag holds what the recorder of the live graph writes (CONTRACT.md): ``/hexapod/setup`` once, then per
experiment START (at rest, after the tare), TRIGGER (the first setpoint sample is due), the setpoint stream from
the first ramp-in to the last ramp-out sample and END; the ``/loadcell/wrench`` stream runs continuously across
the campaign with its own ``first_index`` origin, rate and clock phase.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from hexapod_ros.core.multisine import Design, experiment_signal
from hexapod_ros.core.twin import Periodic, TwinModel, radiation_kernel, simulate_wrench
from hexapod_ros import contract as C
from hexapod_ros.io import bags
from hexapod_ros.io.config import ConfigError
from hexapod_ros.io.design import design_to_dict, read_design
from hexapod_ros.io.disk_space import check_free_space, expected_bag_bytes, expected_streams
from hexapod_ros.io.setup import Setup, load_setup

__all__ = ["simulate_campaign", "CLOCK_ORIGIN_NS", "Campaign", "CampaignExperiment", "CampaignError",
           "load_campaign"]

CLOCK_ORIGIN_NS = 1_767_225_600 * 1_000_000_000  # 2026-01-01T00:00:00Z: simulated bags start here
_NS = 1_000_000_000


class CampaignError(ConfigError):
    """A design that cannot be run: what is missing or wrong, naming the file, the experiment or the option."""


class CampaignExperiment(NamedTuple):
    """One experiment to run: its id (``expNN``), its checked trajectory file, its contract design_json (text)."""
    experiment_id: str
    trajectory: Path
    design_json: str


@dataclass(frozen=True)
class Campaign:
    """A design loaded for the live graph: the set-up (its YAML text is published on ``/hexapod/setup``) and the
    experiments chosen, in recording order."""
    design_file: Path
    setup_file: str
    setup: Setup
    experiments: tuple

    @property
    def setup_text(self) -> str:
        return self.setup.text

    def design_jsons(self) -> list:
        return [json.loads(e.design_json) for e in self.experiments]

    def expected_bag_bytes(self, pose_topics=()) -> int:
        """The expected size of the campaign's bag (:func:`hexapod_ros.io.disk_space.expected_bag_bytes`), with a
        camera tracker's ``pose_topics``."""
        designs = self.design_jsons()
        rate = float(designs[0]["sample_rate"]) if designs else 1000.0
        return expected_bag_bytes(designs, expected_streams(rate, pose_topics))

    def check_free_space(self, bag, pose_topics=()) -> dict:
        """:func:`hexapod_ros.io.disk_space.check_free_space` at ``bag`` for this campaign (DiskSpaceError)."""
        return check_free_space(bag, self.expected_bag_bytes(pose_topics))


def load_campaign(design, setup_file=None, experiments=None, *, setup_option: str = "--setup",
                  experiments_option: str = "--experiments") -> Campaign:
    """The :class:`Campaign` of a design file: ``setup_file`` (default: the one the design was checked with),
    ``experiments`` (indices, or their text ``"0,1"``; None, empty or ``[-1]``: all). :class:`CampaignError` (a ValueError) names what is
    missing or wrong and the option to give (``setup_option``, ``experiments_option``)."""
    doc = read_design(design)
    exps = doc["experiments"]
    setup_file = setup_file or (doc.get("safety") or {}).get("setup")
    if not setup_file:
        raise CampaignError(f"{design}: no set-up recorded in the design; give {setup_option}")
    setup = load_setup(setup_file)
    if isinstance(experiments, str) and experiments:  # the CLI's "0,1"
        try:
            chosen = [int(x) for x in experiments.split(",")]
        except ValueError:
            raise CampaignError(f"{experiments_option}: expected indices like 0,1, got {experiments!r}") from None
    else:
        chosen = range(len(exps)) if not experiments or list(experiments) == [-1] else [int(i) for i in experiments]
    bad = [i for i in chosen if not 0 <= i < len(exps)]
    if bad:
        raise CampaignError(f"{experiments_option}: {bad} not in the design's experiments 0..{len(exps) - 1}")
    todo = []
    for i in chosen:
        e = exps[i]
        if not e.get("trajectory"):
            raise CampaignError(f"{design}: experiment {i} has no trajectory file (the design did not pass its "
                                "safety check, or was written without trajectories)")
        path = Path(design).parent / e["trajectory"]
        if not path.is_file():
            raise CampaignError(f"{path}: missing trajectory of experiment {i}")
        todo.append(CampaignExperiment(f"exp{i:02d}", path, json.dumps(e["design_json"])))
    return Campaign(Path(design), str(setup_file), setup, tuple(todo))


def _design_json(design: Design, experiment: int) -> dict:
    return design_to_dict(design)["experiments"][experiment]["design_json"]


def simulate_campaign(design: Design, setup_text: str, model: TwinModel, out, *, wrench_rate: float | None = None,
                      wrench_phase_s: float = 0.0, lead_s: float = 0.5, pause_s: float = 1.0, seed: int = 0,
                      block_size: int = 100, experiments=None, progress=None, motion=None, imu=None) -> Path:
    """Play every experiment of ``design`` (or those listed) on ``model`` and write the bag ``out``.

    ``wrench_rate`` (default: the setpoint rate) and ``wrench_phase_s`` (the wrench clock's offset, a fraction of
    its sample period) let the two streams differ as the contract allows. ``seed`` seeds the noise. ``motion``
    (e.g. :class:`hexapod_ros.app.servo_playback.ServoPlayback`): ``motion(writer, eid, poses, fs, trigger_ns)``
    records the measured motion and returns the poses the platform really played (the wrench follows them); with
    it, each experiment also gets its TriggerEdge on the wrench's own clock. ``imu`` (e.g.
    :class:`hexapod_ros.app.imu_playback.ImuPlayback`): ``imu(writer, until_ns, trigger_ns, played, fs)`` records
    ``/imu/data`` up to the end of each experiment's window for the poses played. Returns the bag's directory.
    """
    s = design.spec
    fs = s.sample_rate
    fw = float(wrench_rate or fs)
    if not 0 <= wrench_phase_s < 1.0 / fw:
        raise ValueError(f"wrench_phase_s: expected 0 <= offset < one wrench sample ({1 / fw:g} s)")
    rng = np.random.default_rng(seed)
    kernel = None
    if model.hydro is not None:
        kernel = radiation_kernel(model.hydro, 1.0 / fs)
    todo = list(range(design.n_experiments)) if experiments is None else list(experiments)
    out = Path(out)
    t_clock = CLOCK_ORIGIN_NS
    w_index = 0
    sp_index = 0
    with bags.BagWriter(out) as w:
        w.write_setup(setup_text, t_clock)
        t_clock += int(lead_s * _NS)
        for n, e in enumerate(todo):
            _, poses, _ = experiment_signal(design, e)
            trigger_ns = t_clock + int(lead_s * _NS)
            end_ns = trigger_ns + round(poses.shape[0] * _NS / fs)
            window_end_ns = end_ns + int(pause_s * _NS)
            # wrench samples of this window, on the stream's own clock (continuous across experiments)
            j1 = int(np.floor(((window_end_ns - CLOCK_ORIGIN_NS) * 1e-9 - wrench_phase_s) * fw))
            j = np.arange(w_index, j1)
            t_rel = (wrench_phase_s + j / fw) - (trigger_ns - CLOCK_ORIGIN_NS) * 1e-9
            eid = f"exp{e:02d}"
            played = poses if motion is None else motion(w, eid, poses, fs, trigger_ns)
            if imu is not None:
                imu(w, window_end_ns, trigger_ns, played, fs)
            wrench = simulate_wrench(model.for_experiment(eid), fs, played, t_rel,
                                     periodic=Periodic(s.ramp_samples, s.period_samples, s.periods),
                                     rng=rng, kernel=kernel)
            w.write_event(t_clock + int(0.5 * lead_s * _NS), eid, C.START, json.dumps(_design_json(design, e)))
            w.write_event(trigger_ns, eid, C.TRIGGER)
            if motion is not None:  # the edge in the wrench's clock: first sample at or after it, and how far
                u = ((trigger_ns - CLOCK_ORIGIN_NS) * 1e-9 - wrench_phase_s) * fw
                j_edge = int(np.ceil(u - 1e-9))
                w.write_trigger_edge(trigger_ns, eid, C.WRENCH_TOPIC, j_edge, min(max(j_edge - u, 0.0), 0.999999))
            sp_index = w.write_blocks(C.SETPOINT_TOPIC, trigger_ns, fs, C.SETPOINT_CHANNELS,
                                      C.SETPOINT_UNITS, C.SETPOINT_FRAME, poses, sp_index, block_size)
            w.write_event(end_ns, eid, C.END)
            w0_ns = CLOCK_ORIGIN_NS + round((wrench_phase_s + w_index / fw) * _NS)
            _write_stream(w, w0_ns, fw, wrench, w_index, block_size)
            w_index = j1
            w.flush()
            t_clock = window_end_ns
            if progress is not None:
                progress(n + 1, len(todo))
    return out


def _write_stream(w, stamp0_ns: int, fw: float, data: np.ndarray, first_index: int, block_size: int) -> None:
    """Wrench blocks aligned to the stream's own block grid (first_index multiples of block_size)."""
    a = 0
    n = data.shape[0]
    while a < n:
        b = min(n, a + block_size - (first_index + a) % block_size)
        stamp = stamp0_ns + round(a * _NS / fw)
        w.write_block(C.WRENCH_TOPIC, stamp, fw, C.WRENCH_CHANNELS, C.WRENCH_UNITS, C.WRENCH_FRAME,
                      first_index + a, data[a:b])
        a = b
