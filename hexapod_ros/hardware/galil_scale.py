"""Encoder counts <-> actuator lengths: ``counts = (length - zero_lengths) * counts_per_metre``, encoder zero at the
home pose (the home switches, after ``GalilClient.home()``)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hexapod_ros.core.geometry import Hexapod
from hexapod_ros.core.kinematics import Datum, inverse_kinematics
from hexapod_ros.hardware.galil_axes import N_AXES

__all__ = ["home_lengths", "CountScale"]


def home_lengths(hexapod: Hexapod) -> np.ndarray:
    """Actuator lengths (6,) with the platform at its home pose: where encoder zero is defined after homing."""
    return inverse_kinematics(Datum.of(hexapod), np.zeros((1, 6)))[0]


@dataclass(frozen=True)
class CountScale:
    """Encoder counts <-> actuator lengths: ``counts = (length - zero_lengths) * counts_per_metre``."""

    counts_per_metre: float
    zero_lengths: np.ndarray  # (6,) m: the length at encoder count 0 (the home switch, after ``home()``)

    @classmethod
    def of(cls, hexapod: Hexapod, zero_lengths=None) -> "CountScale":
        act = hexapod.actuator
        cpm = act.encoder_counts_per_rev / act.screw_lead
        z = home_lengths(hexapod) if zero_lengths is None else np.broadcast_to(
            np.asarray(zero_lengths, float), (N_AXES,)).copy()
        return cls(float(cpm), z)

    def to_counts(self, lengths) -> np.ndarray:
        """Float counts for lengths (..., 6) in metres."""
        return (np.asarray(lengths, float) - self.zero_lengths) * self.counts_per_metre

    def to_metres(self, counts) -> np.ndarray:
        return np.asarray(counts, float) / self.counts_per_metre + self.zero_lengths

    def speed_to_counts(self, metres_per_s: float) -> float:
        return metres_per_s * self.counts_per_metre
