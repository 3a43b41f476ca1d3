"""When an added effect counts: the significance rule and the nested F-test (step 4 of
``tuning.diagnose``)."""

from __future__ import annotations

from dataclasses import dataclass

from scipy import stats

from twin.params import check_range


@dataclass(frozen=True)
class SignificanceRule:
    """When an added effect counts (module docstring, step 4).

    Args:
        min_reduction: Least fraction of the current held-out gap (rms) it must remove [-].
        alpha: F-test level on the training data [-] (before the Bonferroni factor).
        require_ci: Require the amplitude's 95 % interval to exclude 0.
        min_reduction_dynamic: Least held-out reduction of the PSO-fitted two-mass forms
            (backlash, flexibility) [-]: a searched load resonance has more freedom than
            its three parameters (the F-test undercounts it); on effect-free benchmark logs
            it removed up to 15 % of the gap (seeds 5, 47), real compliances 16-66 %.
            Backlash's play form keeps it: <= 11 % on effect-free logs, up to 19 % on
            other effects' logs (docs/diagnosis.md).
        min_reduction_flex: Least held-out reduction of the flexibility evidence (the
            two-mass plant's output error within an octave of its load frequency on its
            band, ``tuning.diagnose.evidence.flexibility``) [-]: on 116 benchmark logs of the other labels
            (seeds 2001-2006) whose fit passes the physical checks it removed at most 3.6 %
            (effect-free: <= 1 %); true compliances 2-90 % (25 logs, 23 above 7.5 %;
            docs/diagnosis.md).
        min_reduction_voltage_delay: Least reduction of the held-out voltage-equation
            residual by a delay [-]: on 63 development logs without a delay the best shift
            removed <= 7 %, on benchmark backlash / flexibility logs 8.5 % and 10 % (impacts
            and resonances against the hold / spline model of di/dt); real delays 58-98 %.
    """

    min_reduction: float = 0.05
    alpha: float = 1e-3
    require_ci: bool = True
    min_reduction_dynamic: float = 0.2
    min_reduction_flex: float = 0.075
    min_reduction_voltage_delay: float = 0.2

    def __post_init__(self) -> None:
        o = type(self).__name__
        object.__setattr__(self, "min_reduction", check_range(o, "min_reduction", self.min_reduction, 0.0, 1.0))
        object.__setattr__(self, "min_reduction_dynamic",
                           check_range(o, "min_reduction_dynamic", self.min_reduction_dynamic, 0.0, 1.0))
        object.__setattr__(self, "min_reduction_flex",
                           check_range(o, "min_reduction_flex", self.min_reduction_flex, 0.0, 1.0))
        object.__setattr__(self, "alpha", check_range(o, "alpha", self.alpha, 0.0, 1.0, lo_open=True))
        object.__setattr__(self, "min_reduction_voltage_delay",
                           check_range(o, "min_reduction_voltage_delay", self.min_reduction_voltage_delay, 0.0, 1.0))


def f_test(rss0: float, rss1: float, k: int, n_eff: float, p1: int) -> float:
    """p-value of the nested F-test: does the richer model (p1 params, k extra) fit better?"""
    dof = n_eff - p1
    if k <= 0 or dof <= 1 or rss1 <= 0:
        return 1.0 if rss1 >= rss0 else 0.0
    F = max(rss0 - rss1, 0.0) / k / (rss1 / dof)
    return float(stats.f.sf(F, k, dof))
