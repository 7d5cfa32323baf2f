"""The camera tracker's files: the camera's intrinsics and the eye-to-hand calibration, as YAML.

- camera file: ``K`` (3 x 3), ``dist`` (k1 k2 p1 p2 k3) and ``size`` [w, h] (``hexapod-track calibrate-camera``
  writes it, :meth:`hexapod_ros.core.tracking.Camera.to_dict`);
- hand-eye file: ``T_cam_in_base`` and ``T_board_in_platform`` (4 x 4) and the residuals
  (:meth:`hexapod_ros.core.tracking.HandEye.to_dict`; the tracker's ``~/save`` writes it);
- ``config/handeye_fake.yaml``: the fake rig's camera and board placement [chosen].

Errors are :class:`hexapod_ros.io.config.ConfigError` naming the file.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from hexapod_ros.core.tracking import Camera, HandEye
from hexapod_ros.io.config import ConfigError, config_dir

__all__ = ["load_camera_file", "load_handeye_file", "write_handeye_file", "default_rig_geometry"]


def load_camera_file(path) -> Camera:
    """The :class:`Camera` of a camera file."""
    try:
        d = yaml.safe_load(Path(path).read_text())
        return Camera(np.asarray(d["K"], dtype=float), np.asarray(d["dist"], dtype=float), tuple(d["size"]))
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: {exc}") from None


def load_handeye_file(path) -> HandEye:
    """The :class:`HandEye` of a hand-eye file."""
    try:
        return HandEye.from_dict(yaml.safe_load(Path(path).read_text()))
    except (OSError, yaml.YAMLError, TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: {exc}") from None


def write_handeye_file(path, handeye: HandEye) -> None:
    Path(path).write_text(yaml.safe_dump(handeye.to_dict(), sort_keys=False))


def default_rig_geometry() -> HandEye:
    """The fake rig's camera and board placement, ``config/handeye_fake.yaml`` [chosen]."""
    return load_handeye_file(config_dir() / "handeye_fake.yaml")
