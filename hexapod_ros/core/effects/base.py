"""The common base of the candidate effects (:mod:`hexapod_ros.core.effects`, step 2) and a fitted term.

An effect is a model extension with parameters the twin already knows (:class:`hexapod_ros.core.twin.TwinModel`).
Each subclass (one module per effect) says how it sets the twin, its parameters in the contract's form, which of
them the data can determine, where a fit starts, the sentence of evidence for a finding, and the correction it
implies for the identification (the load-cell reading inverted, the centre of gravity moved, an option of
:func:`hexapod_ros.app.identification.identify`)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hexapod_ros.core.effects.steady_state import chi2
from hexapod_ros.core.twin import TwinModel

__all__ = ["Effect", "ScalarEffect", "Term", "model_of", "grid_start"]


@dataclass(frozen=True)
class Effect:
    """A candidate model extension: its contract name, parameter names, and how it sets the twin.

    ``apply(model, theta)`` returns the model with the effect; ``theta`` has ``size`` numbers; ``scale`` is a
    typical magnitude (for the optimiser), ``lower``/``upper`` the bounds; ``null`` the value of a parameter the
    data cannot determine. A subclass sets these as its fields' defaults."""

    name: str
    labels: tuple
    null: tuple
    scale: tuple
    lower: tuple
    upper: tuple
    field_name: str
    what: str

    #: the effect is part of the load cell's reading (:meth:`unread` inverts it)
    corrects_wrench = False
    #: the contract's key of a vector effect's parameters (``{key: [values]}``); None: the subclass says
    contract_key = None

    @property
    def size(self) -> int:
        return len(self.labels)

    # ------------------------------------------------------------------------------------------- the twin
    def apply(self, model: TwinModel, theta) -> TwinModel:
        """``model`` with this effect at ``theta``."""
        th = np.asarray(theta, dtype=float)
        return model.with_effects(**{self.field_name: th})

    def from_model(self, model: TwinModel) -> np.ndarray:
        """The effect's parameters as ``model`` carries them."""
        return np.asarray(getattr(model, self.field_name), dtype=float).copy()

    def for_model(self, model: TwinModel) -> "Effect | None":
        """The effect sized for what ``model`` carries (None: nothing to carry)."""
        return self

    def for_parameters(self, params: dict) -> "Effect":
        """The effect sized for a model file's ``params``."""
        return self

    # ---------------------------------------------------------------------------------- the contract's form
    def parameters_json(self, theta, std, mask) -> tuple[dict, dict]:
        """(parameters, uncertainty) in the contract's form: None for what the data cannot determine."""
        th = [float(v) if m else None for v, m in zip(theta, mask)]
        sd = [float(v) if m and np.isfinite(v) else None for v, m in zip(std, mask)]
        return self.contract_form(th, sd)

    def contract_form(self, th: list, sd: list) -> tuple[dict, dict]:
        """(parameters, uncertainty) from the values and standard deviations (None where undetermined)."""
        if self.contract_key is None:
            raise KeyError(self.name)
        return {self.contract_key: th}, {self.contract_key: sd}

    def raw_parameters(self, params: dict) -> list:
        """The values of a model file's ``params`` in the order of :attr:`labels` (None: undetermined)."""
        if self.contract_key is None:
            raise KeyError(self.name)
        return list(params[self.contract_key])

    def theta_from_json(self, params: dict) -> np.ndarray:
        """The inverse of :meth:`parameters_json` (a model file's entry); None becomes the null value."""
        def num(v, k):
            return self.null[k] if v is None else float(v)
        try:
            raw = self.raw_parameters(params)
        except (KeyError, TypeError, AttributeError) as exc:
            raise ValueError(f"effect {self.name}: parameters {params!r} lack {exc}") from None
        if len(raw) != self.size:
            raise ValueError(f"effect {self.name}: expected {self.size} parameter values, got {len(raw)}")
        th = np.array([num(v, k) for k, v in enumerate(raw)])
        if not np.isfinite(th).all():
            raise ValueError(f"effect {self.name}: parameters must be finite, got {raw}")
        lo, hi = np.array(self.lower), np.array(self.upper)
        if (th < lo).any() or (th > hi).any():
            raise ValueError(f"effect {self.name}: parameters {th.tolist()} outside [{self.lower}, {self.upper}]")
        return th

    # ------------------------------------------------------------------------------------------ the fit
    def for_data(self, data: list, terms: list) -> "Effect | None":
        """The effect to screen on ``data`` over the accepted ``terms`` (None: it cannot be fitted there)."""
        return self

    def determinable(self, base: TwinModel, data: list, terms: list) -> np.ndarray:
        """Which of the effect's parameters the data can determine (the others stay at their null value)."""
        return np.ones(self.size, dtype=bool)

    def start(self, base: TwinModel, data: list, fixed: list) -> np.ndarray:
        """A start for the effect's parameters: its null value."""
        return np.array(self.null, dtype=float)

    def screen_split(self, terms: list, cand: "Term") -> tuple[list, list]:
        """(fixed, free) terms of the screening fit of ``cand`` over the accepted ``terms``."""
        return list(terms), [cand]

    def evidence(self, term: "Term", base: TwinModel, model: TwinModel, data: list, slopes: list,
                 best: int) -> str:
        """One sentence a person can check in the data and the plots; ``slopes``: the baseline's
        :func:`hexapod_ros.core.effects.residuals.phase_slope`, ``best`` its channel of steepest slope."""
        return self.name

    # ---------------------------------------------------------------------------------- the corrections
    def unread(self, model: TwinModel, W: np.ndarray) -> np.ndarray:
        """The wrench before this effect's part of the load cell's reading (only if :attr:`corrects_wrench`)."""
        return W

    def correct_setup(self, setup, params: dict):
        """The set-up as the effect says it really is (default: unchanged)."""
        return setup

    def identify_options(self, params: dict) -> dict:
        """Options of :func:`hexapod_ros.app.identification.identify` that take the effect out (default none)."""
        return {}



@dataclass(frozen=True)
class ScalarEffect(Effect):
    """An effect of one non-negative parameter, named ``labels[0]`` in the contract and carried by the twin as
    the number ``field_name`` (a delay, a time constant)."""

    def apply(self, model: TwinModel, theta) -> TwinModel:
        th = np.asarray(theta, dtype=float)
        return model.with_effects(**{self.field_name: max(0.0, float(th[0]))})

    def from_model(self, model: TwinModel) -> np.ndarray:
        return np.array([getattr(model, self.field_name)])

    def contract_form(self, th, sd):
        return {self.labels[0]: th[0]}, {self.labels[0]: sd[0]}

    def raw_parameters(self, params):
        return [params[self.labels[0]]]

@dataclass
class Term:
    """An effect in a fit: its parameters, which of them are free (determinable) and their standard deviations."""

    effect: Effect
    theta: np.ndarray
    mask: np.ndarray  # which parameters are free (determinable)
    std: np.ndarray = field(default_factory=lambda: np.zeros(0))


def model_of(base: TwinModel, terms: list) -> TwinModel:
    """``base`` with every term's effect applied, in order."""
    m = base
    for t in terms:
        m = t.effect.apply(m, t.theta)
    return m


def grid_start(effect: Effect, base: TwinModel, data: list, fixed: list) -> np.ndarray:
    """The start of a delay or a lag: the best of a coarse grid (their chi^2 has more than one valley when the
    phase turns by more than a radian over the band)."""
    th = np.array(effect.null, dtype=float)
    current = effect.from_model(model_of(base, fixed))
    grid = np.concatenate([[current[0]], [0.0, 0.002, 0.005, 0.01], np.arange(0.02, 0.3001, 0.02)])
    vals = [chi2(effect.apply(model_of(base, fixed), [g]), data) for g in grid]
    th[0] = grid[int(np.argmin(vals))]
    return th
