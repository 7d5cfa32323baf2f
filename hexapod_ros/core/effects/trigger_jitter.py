"""``trigger_jitter``: each experiment's motion starts its own extra time after the common ``time_delay`` (a
trigger raised late); one extra delay per experiment, the first experiment's being the reference."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hexapod_ros.core.effects.base import Effect
from hexapod_ros.core.twin import TwinModel

__all__ = ["TriggerJitter"]

WHAT = "each experiment's motion starts its own extra time after the common delay (a trigger raised late)"


@dataclass(frozen=True)
class TriggerJitter(Effect):
    """The catalogue's entry has no experiment; :meth:`for_experiments` sizes it."""

    name: str = "trigger_jitter"
    labels: tuple = ()
    null: tuple = ()
    scale: tuple = ()
    lower: tuple = ()
    upper: tuple = ()
    field_name: str = "experiment_delays_s"
    what: str = WHAT

    @classmethod
    def for_experiments(cls, experiment_ids) -> "TriggerJitter":
        """For these experiments: one extra delay each, relative to ``time_delay`` (s)."""
        n = len(experiment_ids)
        return cls("trigger_jitter", tuple(str(e) for e in experiment_ids), (0.0,) * n, (0.005,) * n, (-0.5,) * n,
                   (0.5,) * n, "experiment_delays_s", WHAT)

    def apply(self, model: TwinModel, theta) -> TwinModel:
        th = np.asarray(theta, dtype=float)
        return model.with_effects(experiment_delays_s=tuple(
            (eid, max(-model.delay_s, float(v))) for eid, v in zip(self.labels, th)))

    def from_model(self, model: TwinModel) -> np.ndarray:
        extra = dict(model.experiment_delays_s)
        return np.array([extra.get(eid, 0.0) for eid in self.labels])

    def for_model(self, model):
        if not model.experiment_delays_s:
            return None
        return self.for_experiments([k for k, _ in model.experiment_delays_s])

    def for_parameters(self, params):
        extra = params.get("extra_delay_s")
        if not isinstance(extra, dict) or not extra:
            raise ValueError(f"effect trigger_jitter: expected extra_delay_s: {{experiment_id: s}}, got {params!r}")
        return self.for_experiments(list(extra))

    def contract_form(self, th, sd):
        return ({"extra_delay_s": {eid: (v if v is not None else 0.0) for eid, v in zip(self.labels, th)}},
                {"extra_delay_s": dict(zip(self.labels, sd))})

    def raw_parameters(self, params):
        return [params["extra_delay_s"][eid] for eid in self.labels]

    def for_data(self, data, terms):
        # relative to the common delay, which must be there first; the first experiment is the reference
        if len(data) < 2 or not any(t.effect.name == "time_delay" for t in terms):
            return None
        return self.for_experiments([d.experiment_id for d in data])

    def determinable(self, base, data, terms):
        mask = np.ones(self.size, dtype=bool)
        mask[0] = False  # the first experiment's delay is the common one
        return mask

    def start(self, base, data, fixed):
        return np.zeros(self.size)

    def evidence(self, term, base, model, data, slopes, best):
        th, sd = term.theta, term.std
        total = {eid: 1e3 * (model.delay_s + v) for eid, v in zip(term.effect.labels, th)}
        lo, hi = min(total, key=total.get), max(total, key=total.get)
        return (f"the phase slope differs between experiments: the motion lags its command by {total[lo]:.1f} ms in "
                f"{lo} and {total[hi]:.1f} ms in {hi} (per-experiment delays +- "
                f"{1e3 * float(np.nanmax(np.nan_to_num(sd, nan=0.0))):.2f} ms); one delay for all cannot fit both")

    def identify_options(self, params):
        # each experiment's own extra delay, removed before the experiments are combined
        return {"experiment_delays": {str(k): float(v) for k, v in params["extra_delay_s"].items()}}
