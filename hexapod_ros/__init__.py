"""hexapod_ros: ROS 2 tools for a hexapod motion platform (planning, recording, identification)."""

__version__ = "0.1.0"
