"""The confidence gates that switch Paparazzo between Tracking and Mapping Mode.

Fed one step at a time with U = tr(P) and the step's NIS (None when there was no
measurement), by either estimator.

- ``paper``: confident when U < tau_u and NIS < tau_n for N_s consecutive steps (enter
  Mapping Mode); unreliable when NIS > tau_n, or U >= tau_u, for N_s consecutive steps
  (back to Tracking Mode). A step without a measurement is never confident and counts as
  unreliable only through U.
- ``calibrated``: the same rule with tau_n replaced by the chi-square(6) quantile at
  ``level``, the bound a filter whose R is honest actually satisfies.
"""

from __future__ import annotations

import dataclasses

from scipy.stats import chi2

from pz.config import Count, OpenShare, Positive, checked

from .base import check_choice

RULES = ("paper", "calibrated")


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class GateConfig:
    """Mode-switch rule; defaults are the paper's."""

    rule: str = "paper"  # paper or calibrated
    tau_u: Positive = 0.1  # bound on U = tr(P)
    tau_n: Positive = 0.5  # bound on NIS (paper rule)
    n_s: Count = 4  # consecutive steps needed to switch
    level: OpenShare = 0.95  # chi-square(6) quantile for the calibrated rule

    def __post_init__(self):
        check_choice("gate rule", self.rule, RULES)

    @property
    def nis_bound(self) -> float:
        return self.tau_n if self.rule == "paper" else float(chi2.ppf(self.level, 6))


@dataclasses.dataclass(frozen=True, kw_only=True)
class GateReading:
    """The gate after one step."""

    mapping: bool  # in Mapping Mode
    switched: bool  # the mode changed at this step
    confident_run: int  # consecutive confident steps so far
    unreliable_run: int  # consecutive unreliable steps so far


class ModeGate:
    """Counts confident and unreliable steps and flips the mode after ``n_s`` in a row."""

    def __init__(self, cfg: GateConfig = GateConfig()):
        self.cfg = cfg
        self.bound = cfg.nis_bound
        self.reset()

    def reset(self) -> None:
        self.mapping = False
        self._good = self._bad = 0

    def step(self, U: float, nis: float | None) -> GateReading:
        c = self.cfg
        good = nis is not None and nis < self.bound and U < c.tau_u
        bad = (nis is not None and nis > self.bound) or U >= c.tau_u
        self._good = self._good + 1 if good else 0
        self._bad = self._bad + 1 if bad else 0
        before = self.mapping
        if not self.mapping and self._good >= c.n_s:
            self.mapping = True
        elif self.mapping and self._bad >= c.n_s:
            self.mapping = False
        return GateReading(
            mapping=self.mapping, switched=self.mapping != before, confident_run=self._good, unreliable_run=self._bad
        )
