"""The six actuators as axes of the DMC-4080: A-F are actuators 1-6 (a DMC-4080 has eight axes, so every axis-list
command names ``ABCDEF`` explicitly)."""
from __future__ import annotations

__all__ = ["AXES", "N_AXES", "ALL", "axis_name"]

AXES = "ABCDEF"
N_AXES = 6
ALL = "ABCDEF"  # the axis list of every six-axis command


def axis_name(i: int) -> str:
    """'C (actuator 3)' for index 2."""
    return f"{AXES[i]} (actuator {i + 1})"
