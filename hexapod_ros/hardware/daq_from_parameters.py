"""The DAQ backend a daq node's parameters ask for (``hexapod_ros.nodes.daq.PARAMETERS``): NI-DAQmx, or the fake
with its true wrench, constant or the twin of the set-up fed by the fake controller's ``/fake/actuator_truth``.

No rclpy: errors are :class:`~hexapod_ros.io.config.ConfigError` naming the parameter (the node reports them).
"""
from __future__ import annotations

from typing import Any, Callable, Mapping

from hexapod_ros.core.twin import TwinModel
from hexapod_ros.hardware.daq import DaqBackend, DaqConfigError, DaqError, make_backend
from hexapod_ros.hardware.twin_source import TruthFedTwin
from hexapod_ros.io.ati_cal import load_loadcell_config
from hexapod_ros.io.config import ConfigError
from hexapod_ros.io.hexapod_file import load_hexapod
from hexapod_ros.io.hydro_file import from_setup
from hexapod_ros.io.setup import load_setup

__all__ = ["backend_from_parameters", "twin_from_parameters"]


def backend_from_parameters(p: Mapping[str, Any], stream_start_ns: Callable[[], int | None]
                            ) -> tuple[DaqBackend, TruthFedTwin | None]:
    """(backend, the twin that is the fake's source or None); ``stream_start_ns()``: the stream's start on
    CLOCK_MONOTONIC once the backend has one (the twin's clock)."""
    if p["backend"] not in ("fake", "nidaqmx"):
        raise ConfigError(f"parameter 'backend': expected 'fake' or 'nidaqmx', got {p['backend']!r}")
    if p["backend"] == "nidaqmx":
        try:
            return make_backend("nidaqmx", counter=p["counter_channel"] or None,
                                counter_terminal=p["counter_terminal"]), None
        except DaqError as exc:
            raise ConfigError(f"parameter 'backend': {exc}") from None
    try:
        cfg = load_loadcell_config(p["loadcell_config"] or None)
    except (ConfigError, ValueError) as exc:
        raise ConfigError(f"parameter 'loadcell_config': {exc}") from None
    wrench = [float(v) for v in p["fake_wrench"]]
    source, twin = (lambda t: [wrench] * len(t)), None
    if p["fake_source"] == "twin":
        source = twin = twin_from_parameters(p, stream_start_ns)
    elif p["fake_source"] != "constant":
        raise ConfigError(f"parameter 'fake_source': expected 'constant' or 'twin', got {p['fake_source']!r}")
    try:
        return make_backend("fake", cfg.calibration, source=source, noise_v=p["fake_noise_v"],
                            gauge_gain=list(p["fake_gauge_gain"]),
                            gauge_offset_v=list(p["fake_gauge_offset_v"])), twin
    except DaqConfigError as exc:
        raise ConfigError(f"fake DAQ: {exc}") from None


def twin_from_parameters(p: Mapping[str, Any], stream_start_ns: Callable[[], int | None]) -> TruthFedTwin:
    """The twin of ``setup_file`` (with its fluid's hydrodynamics) on the hexapod of ``hexapod_config``, the poses
    low-passed at ``fake_smooth_hz`` (0: not)."""
    if not p["setup_file"]:
        raise ConfigError("parameter 'setup_file': fake_source 'twin' needs the set-up YAML of the payload")
    try:
        setup = load_setup(p["setup_file"])
        hexapod = load_hexapod(p["hexapod_config"] or None)
    except (ConfigError, OSError) as exc:
        raise ConfigError(f"parameters 'setup_file' / 'hexapod_config': {exc}") from None
    hydro = from_setup(setup) if setup.fluid is not None else None
    return TruthFedTwin(TwinModel.from_setup(setup, hydro=hydro), hexapod, stream_start_ns=stream_start_ns,
                        smooth_hz=p["fake_smooth_hz"] or None)
