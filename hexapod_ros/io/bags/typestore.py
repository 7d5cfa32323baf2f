"""The rosbags typestore of the contract: the Jazzy types plus ``hexapod_msgs`` from its ``.msg`` texts."""
from __future__ import annotations

import os
import sys
from functools import lru_cache
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

import hexapod_ros
from hexapod_ros.io.bags.errors import BagError

__all__ = ["msg_dir", "typestore"]


def msg_dir() -> Path:
    """The directory of the ``hexapod_msgs`` .msg texts: ``msg_defs/msg`` beside the package (source tree), else
    ``<prefix>/share/hexapod_msgs/msg`` of the venv or an ``AMENT_PREFIX_PATH`` entry (installed)."""
    candidates = [Path(hexapod_ros.__file__).resolve().parent.parent / "msg_defs" / "msg",
                  Path(sys.prefix) / "share" / "hexapod_msgs" / "msg"]
    candidates += [Path(p) / "share" / "hexapod_msgs" / "msg"
                   for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for c in candidates:
        if (c / "SampleBlock.msg").is_file() and (c / "ExperimentEvent.msg").is_file():
            return c
    raise BagError("cannot find the hexapod_msgs message definitions (SampleBlock.msg, ExperimentEvent.msg); "
                   f"looked in {', '.join(str(c) for c in candidates)}")


@lru_cache(maxsize=1)
def _project_types() -> dict:
    d = msg_dir()
    types = {}
    for p in sorted(d.glob("*.msg")):
        types.update(get_types_from_msg(p.read_text(), f"hexapod_msgs/msg/{p.stem}"))
    return types


def typestore():
    """A rosbags typestore with the Jazzy types and the project's ``hexapod_msgs`` (a new one per call)."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(_project_types())
    return ts
