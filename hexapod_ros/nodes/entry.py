"""The node executables' entry points (``setup.py`` NODE_SCRIPTS: ``ros2 run hexapod_ros <node>``).

Each imports its node module only when called, inside a ``try``: a Ctrl-C (or SIGTERM) while Python still loads
rclpy, numpy and numba ends the process quietly with status 0, as one during the node's construction or spin does
(:func:`hexapod_ros.nodes.node_main.run_node`). That deferred import is this module's whole point.
"""
from __future__ import annotations

import importlib
import signal
from functools import partial

__all__ = ["NODES", "main"]

#: the node executables; each is the module ``hexapod_ros.nodes.<name>`` and its ``main``
NODES = ("planner", "sysid", "galil_bridge", "fake_galil", "daq", "imu", "loadcell", "recorder", "replay", "runner",
         "camera_tracker", "robot_state")


def _quiet_exit(signum, _frame):
    raise SystemExit(0)


def main(name: str, args=None) -> int:
    """Import ``hexapod_ros.nodes.<name>`` and run its ``main(args)``; 0 when interrupted while importing."""
    previous = signal.signal(signal.SIGTERM, _quiet_exit)
    try:
        module = importlib.import_module(f"hexapod_ros.nodes.{name}")
    except KeyboardInterrupt:
        return 0
    finally:
        signal.signal(signal.SIGTERM, previous)
    return module.main(args)


for _name in NODES:
    globals()[_name] = partial(main, _name)
