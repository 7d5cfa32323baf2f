"""``loadcell_load_coupling``: the fx and fy sensitivity change with the axial load, measured = true (1 + k Fz)
(the paper's gauge whose x and y sensitivity fell with the axial load)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hexapod_ros.core.effects.base import Effect, Term
from hexapod_ros.core.effects.loadcell_gain import readable_channels
from hexapod_ros.core.effects.residuals import axial_spread
from hexapod_ros.core.twin import TwinModel, untared_rest_reading

__all__ = ["LoadcellLoadCoupling"]


@dataclass(frozen=True)
class LoadcellLoadCoupling(Effect):
    name: str = "loadcell_load_coupling"
    labels: tuple = ("fx", "fy")
    null: tuple = (0.0, 0.0)
    scale: tuple = (1e-4, 1e-4)
    lower: tuple = (-0.01, -0.01)
    upper: tuple = (0.01, 0.01)
    field_name: str = "loadcell_coupling"
    what: str = "fx and fy sensitivity change with the axial load: measured = true (1 + k Fz)"

    corrects_wrench = True

    def apply(self, model: TwinModel, theta) -> TwinModel:
        th = np.asarray(theta, dtype=float)
        return model.with_effects(loadcell_coupling=(float(th[0]), float(th[1])))

    def from_model(self, model: TwinModel) -> np.ndarray:
        return np.array(model.loadcell_coupling, dtype=float)

    def contract_form(self, th, sd):
        return {"coefficients": {"fx": th[0], "fy": th[1]}}, {"coefficients": {"fx": sd[0], "fy": sd[1]}}

    def raw_parameters(self, params):
        c = params["coefficients"]
        return [c.get("fx"), c.get("fy")]

    def determinable(self, base, data, terms):
        return readable_channels(base, data, terms)[:2].copy()

    def screen_split(self, terms, cand):
        """With a constant gain accepted, its fx / fy part is set free of their static part (it belongs to the
        coupling): the gain is refitted with fx and fy held at 1."""
        names = [t.effect.name for t in terms]
        if "loadcell_gain" not in names:
            return list(terms), [cand]
        g = terms[names.index("loadcell_gain")]
        g2 = Term(g.effect, g.theta.copy(), g.mask.copy(), g.std)
        g2.theta[[0, 1]] = 1.0
        g2.mask[[0, 1]] = False
        return [t for t in terms if t is not g], [g2, cand]

    def evidence(self, term, base, model, data, slopes, best):
        th, sd = term.theta, term.std
        fz0 = untared_rest_reading(base)[2]
        spread = axial_spread(base, data)
        parts = []
        for k, ch in enumerate(("fx", "fy")):
            if term.mask[k]:
                parts.append(f"k_{ch} = {th[k]:.3g} +- {sd[k]:.2g} 1/N ({100 * th[k] * fz0:+.1f} % at the static "
                             f"{fz0:.1f} N)")
            else:
                parts.append(f"{ch} carries too little signal to be read")
        return (f"the {'/'.join(ch for k, ch in enumerate(('fx', 'fy')) if term.mask[k])} sensitivity follows the "
                f"axial load: {'; '.join(parts)}; Fz swung by +-{spread:.1f} N during the runs and a constant gain "
                "fits worse")

    def unread(self, model, W):
        """fx and fy divided by ``1 + k Fz`` (in place: after :meth:`LoadcellGain.unread`)."""
        kx, ky = model.loadcell_coupling
        fz = W[:, 2]
        W[:, 0] /= 1.0 + kx * fz
        W[:, 1] /= 1.0 + ky * fz
        return W
