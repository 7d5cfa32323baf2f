"""Yoke-to-yoke clearance of the hexapod's U-joints (paper, Joint Kinematics / figure 3).

Each of the 12 U-joints is two steel yokes (forks milled from 2.5 inch = 63.5 mm rod) joined by a cross. A yoke
collision once destroyed two actuators, so the paper computes the minimum distance between the two yokes of a joint
as a function of the joint's two rotation angles on a grid (0 to 90 degrees about each axis in 0.1 degree steps) with
FCL on meshes, and interpolates that table at run time. This package does the same with python-fcl:

- :mod:`~hexapod_ros.core.clearance.geometry`: :class:`YokeGeometry` (the parametric yoke, :data:`DEFAULT_YOKE`),
  :func:`yoke_parts` / :func:`yoke_mesh` (its closed triangle mesh) and :func:`moving_yoke_rotation`;
- :mod:`~hexapod_ros.core.clearance.table`: :func:`clearance_direct` (``fcl.distance`` at given angles) and
  :func:`build_table` (the FCL distance at every grid node, 901 x 901 at the paper's 0.1 degree step);
- :mod:`~hexapod_ros.core.clearance.lookup`: :class:`ClearanceTable` and its bilinear
  :meth:`~ClearanceTable.lookup` (fully vectorised numpy, some 20 to 40 million look-ups per second on one core).

The table's file and its disk cache (``load_or_build``, ``table_for_hexapod``) are in
:mod:`hexapod_ros.io.clearance_file`. Plain numpy + python-fcl; never imports rclpy.
"""
from hexapod_ros.core.clearance.geometry import (DEFAULT_YOKE, TABLE_FORMAT, YokeGeometry, as_geometry,
                                                 moving_yoke_quaternions, moving_yoke_rotation, yoke_mesh,
                                                 yoke_parts)
from hexapod_ros.core.clearance.lookup import ClearanceTable, grid_intervals
from hexapod_ros.core.clearance.table import build_table, clearance_direct

__all__ = ["DEFAULT_YOKE", "TABLE_FORMAT", "YokeGeometry", "as_geometry", "yoke_parts", "yoke_mesh",
           "moving_yoke_rotation", "moving_yoke_quaternions", "clearance_direct", "build_table", "ClearanceTable",
           "grid_intervals"]
