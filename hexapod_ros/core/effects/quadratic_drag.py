"""``quadratic_drag``: a viscous form drag ``f = -c |v| v`` on the translational DOFs of the datum (it stays in
the identified matrices: the body's physics, which they linearise)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hexapod_ros.contract import DOFS
from hexapod_ros.core.effects.base import Effect

__all__ = ["QuadraticDrag"]


@dataclass(frozen=True)
class QuadraticDrag(Effect):
    name: str = "quadratic_drag"
    labels: tuple = ("x", "y", "z")
    null: tuple = (0.0,) * 3
    scale: tuple = (10.0,) * 3
    lower: tuple = (0.0,) * 3
    upper: tuple = (1e5,) * 3
    field_name: str = "quadratic_drag"
    what: str = "a viscous form drag f = -c |v| v on the translational DOFs of the datum"

    contract_key = "coefficients"

    def determinable(self, base, data, terms):
        """Only the translations some experiment moves."""
        moving = set()
        for d in data:
            moving |= set(d.dofs)
        return np.array([x in moving for x in DOFS[:3]])

    def evidence(self, term, base, model, data, slopes, best):
        th, sd = term.theta, term.std
        return (f"the force residual grows as |v| v (odd harmonics at the non-excited lines): drag coefficients "
                f"{np.round(th, 2).tolist()} N s^2/m^2 (+- {np.round(np.nan_to_num(sd), 2).tolist()})")
