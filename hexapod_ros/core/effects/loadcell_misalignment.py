"""``loadcell_misalignment``: the load cell's axes are turned by small angles (roll, pitch, yaw) from the
configured ones; forces leak between its axes."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hexapod_ros.core.effects.base import Effect
from hexapod_ros.core.loadcell import wrench_transform_matrix

__all__ = ["LoadcellMisalignment"]


@dataclass(frozen=True)
class LoadcellMisalignment(Effect):
    name: str = "loadcell_misalignment"
    labels: tuple = ("roll", "pitch", "yaw")
    null: tuple = (0.0,) * 3
    scale: tuple = (0.01,) * 3
    lower: tuple = (-0.3,) * 3
    upper: tuple = (0.3,) * 3
    field_name: str = "loadcell_misalignment_rad"
    what: str = "the load cell's axes are turned by small angles from the configured ones"

    corrects_wrench = True

    def contract_form(self, th, sd):
        return {"angles_rad": [v if v is not None else 0.0 for v in th]}, {"angles_rad": sd}

    def raw_parameters(self, params):
        return list(params["angles_rad"])

    def evidence(self, term, base, model, data, slopes, best):
        th, sd = term.theta, term.std
        return (f"forces leak between the load cell's axes as from a turn of {np.round(np.degrees(th), 3).tolist()} deg "
                f"(+- {np.round(np.degrees(np.nan_to_num(sd)), 3).tolist()} deg) of its axes")

    def unread(self, model, W):
        """The wrench in the configured cell axes from the one in the turned axes."""
        if np.any(model.loadcell_misalignment_rad):
            d = model.datum_in_platform
            turned = model.load_cell_in_platform + np.concatenate([np.zeros(3), model.loadcell_misalignment_rad])
            X_nom = wrench_transform_matrix(d, model.load_cell_in_platform)
            X_turned = wrench_transform_matrix(d, turned)
            W = W @ (X_nom @ np.linalg.inv(X_turned)).T
        return W
