"""When an added effect counts, and every threshold the diagnosis judges by.

The significance rule (:class:`SignificanceRule`, step 4 of ``tuning.diagnose``) and the
nested F-test; then each threshold as a named constant with what it is [unit] and the
measurement behind it. Where the code's history gives no measurement, the comment says
"set at development, see docs/diagnosis.md" (the benchmark figures there were measured with
these values)."""

from __future__ import annotations

import math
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


# --------------------------------------------------------------------------- forward selection
# not retried on top of a selected effect: an effect that neither fitted the training data
# (F-test p at least this) nor reduced the held-out gap [-]; set at development, see
# docs/diagnosis.md (it only saves fits: such an effect never became significant later)
HOPELESS_P = 0.5
# the asymmetric Coulomb form replaces the symmetric one only when it beats it by the F-test
# at this level on training [-] (the rule's default alpha) ...
ASYMMETRY_ALPHA = 1e-3
# ... AND leaves at most this share of the symmetric form's held-out gap (>= 2 % less) [-]:
# tau_pos / tau_neg are told apart from the offset only by standstill samples, so the
# asymmetry must generalize; set at development, see docs/diagnosis.md (step 5)
ASYMMETRY_HELD_RATIO = 0.98
# Stribeck vs Coulomb (candidates.friction.stribeck_excess): the held-out gain of Coulomb +
# Stribeck over Coulomb binned by |v|: moving above the first edge, the low bin below the second,
# the high bin above the third [fractions of v_scale, the log's 99th-percentile speed]; the
# Stribeck excess of the benchmark (v_s 2-15 rad/s) and drivezoo (v_s 12-17 rad/s) has
# decayed to <= 1/e at v_s, and the PSO's v_s range tops at STRIBECK_VS_TOP (a v_s there
# leaves no decay within the log's speeds: a slope, not an excess)
STRIBECK_SPEED_BINS = (0.02, 0.15, 0.4)
STRIBECK_BIN_MIN = 20  # samples in each bin, at least, for the comparison [-]
STRIBECK_VS_TOP = 0.4  # top of the fitted v_s [fraction of v_scale]
STRIBECK_SHAPES = (0.8, 2.5)  # range of the fitted shape exponent [-] (exponential 1 to Gaussian 2, with margin)

# --------------------------------------------------------------------------- parts and band
DEFAULT_HOLDOUT = 0.3  # held-out share of a time split [-] (docs/diagnosis.md step 1)
HOLDOUT_RANGE = (0.1, 0.6)  # accepted holdout [-]: both parts must keep enough samples to fit and judge
MIN_SAMPLES = 400  # a log shorter than this is refused [samples]: both parts must survive the filter transients
MIN_DURATION_PERIODS = 20  # training part must span >= 20 filter cut-off periods [-]
CONSTANT_SPEED_DEVIATION = 0.1  # a sample "varies" when its speed is this far from the median [fraction of v_99]
CONSTANT_SPEED_SHARE = 0.02  # ... and fewer varying samples than this share is constant speed (refused) [-]
REVERSAL_SPEED = 0.05  # a speed reversal counts between excursions beyond this [fraction of v_99]
# the first part is held out only if it moves (beyond REVERSAL_SPEED) on at least this share
# of its samples: a standstill validates nothing [-]
HELD_FIRST_MOVING = 0.5
DEFAULT_BAND = 1 / 20  # upper edge of the gap's band [fraction of the sample rate]: the inverse model's
# accepted band [fraction of the sample rate]; a wider band shows more of cogging and flexibility
# but also the current loop's own dynamics (false alarms measured at fs / 8 on the benchmark's
# effect-free logs)
BAND_RANGE = (0.02, 0.2)
MIN_BAND = 1 / 80  # narrowest band the gap is measured in [fraction of the sample rate]
# the band is kept below this fraction of the current loop's bandwidth kp / (2 pi L): above it
# the replayed current loop, not the mechanics, dominates the gap (false alarms otherwise) [-]
CURRENT_LOOP_BAND = 0.5
# a band too narrow for the shorter part is raised in steps of this factor [-], at most this
# many (a 4 s log at 1 kHz: its 1.2 s held-out part fell 10 % short of the fs / 80 band)
BAND_RAISE_STEP = 1.05
BAND_RAISE_STEPS = 60
# the fitted band is decimated to this many samples per period of its edge f_c (twice its
# Nyquist rate: nothing of the band is lost, 5x less work at the default fs / 20) [-] ...
DECIMATED_RATE = 4.0
FILTER_TRANSIENT = 2.0  # ... after dropping the filter's transient at both ends [periods of f_c] ...
MIN_DECIMATED = 50  # ... and a part must keep more than this many decimated samples
# a current-loop replay is unstable when its current exceeds this multiple of the largest
# |i_q_ref| (or is not finite): the channel then falls back (re-matched -> nominal -> i_q) [-];
# set at development, see docs/diagnosis.md
UNSTABLE_REPLAY = 10

# --------------------------------------------------------------------------- delay
VOLTAGE_BAND = 1 / 40  # band of the voltage equation for the delay [fraction of the sample rate]:
# a delay shifts the phase at every frequency, while resonances, gear impacts and the hold /
# spline approximation of di/dt near fs / 20 mimic a shift there (benchmark: up to 31 %
# "delay" on a flexibility log at fs / 20, <= 3 % at fs / 40, real delays 50-95 % at both)
MIN_DELAY_SAMPLES = 0.1  # shorter shifts lie within the hold / spline approximation of di/dt [samples]
# longest drive delay searched: this many samples or DRIVE_DELAY_MAX [s], the larger; drive
# delays run from a fraction of a sample up to a few ms (computation, PWM, fieldbus)
DRIVE_DELAY_SAMPLES = 12
DRIVE_DELAY_MAX = 3e-3
# on the measured channel: this many samples or half a period of the band's edge, the larger;
# set at development, see docs/diagnosis.md
CHANNEL_DELAY_SAMPLES = 20
# the measured signals a measurement delay can sit on (candidates.delay.delay_form): the motion
# (encoder, speed estimation) or the current (its sensing); each scanned on the effort channel
MEASURED_DELAYS = ("measured_motion", "measured_current")


def drive_delay_max(dt_log: float) -> float:
    """Longest drive delay searched [s] for a log sampled at ``dt_log`` [s]."""
    return max(DRIVE_DELAY_SAMPLES * dt_log, DRIVE_DELAY_MAX)


# --------------------------------------------------------------------------- two-mass split
# frequency between a load floating in a play and a gear compliance: this many speed-loop
# bandwidths (a commissioned drive keeps its gear resonance well above it; benchmark backlash
# logs fit a two-mass spring at 15-27 Hz, real compliances at 57-100 Hz) ...
SPLIT_BANDWIDTHS = 3.0
SPLIT_RANGE = (0.03, 0.5)  # ... clamped to this range [fractions of the band's edge f_c]
SPLIT_DEFAULT = 0.1  # without a speed-loop gain in the log [fraction of f_c]


# the flexibility evidence's lowest load frequency, which is also the backlash (play)
# evidence's split (candidates.drive.flex_split): the speed loop's bandwidth kp kt / (2 pi J)
# itself (a commissioned drive keeps its gear resonance above it), but never above this [Hz],
# so that the 20-150 Hz of robot joints' gear compliances are always searched; drivezoo's dev
# logs had anti-resonances of 15-33 Hz at speed-loop bandwidths of 10-23 Hz (seeds 3001,
# 3002), below the former split 3x the bandwidth (30-68 Hz, clamped to fs / 40) ...
RESONANCE_LOWEST_HZ = 20.0
# ... and without a speed-loop gain in the log the lowest load frequency is RESONANCE_LOWEST_HZ;
# either is clamped to SPLIT_RANGE x f_c


def speed_loop_split(bandwidth_hz: float, fc: float) -> float:
    """Lowest load frequency of the flexibility evidence and the play evidence's split [Hz]:
    the speed loop's bandwidth ``bandwidth_hz`` [Hz] (NaN: unknown), at most
    ``RESONANCE_LOWEST_HZ``, clamped to ``SPLIT_RANGE`` x ``fc`` [Hz]."""
    f = RESONANCE_LOWEST_HZ if not (bandwidth_hz > 0) else min(bandwidth_hz, RESONANCE_LOWEST_HZ)
    return float(min(max(f, SPLIT_RANGE[0] * fc), SPLIT_RANGE[1] * fc))


def split_frequency(kp: float, J: float, fc: float) -> float:
    """``SPLIT_BANDWIDTHS`` x the speed loop's bandwidth kp / (2 pi J) [Hz], clamped to
    ``SPLIT_RANGE`` x ``fc`` [Hz]; ``kp`` [N m s/rad], ``J`` [kg m^2]."""
    return float(min(max(SPLIT_BANDWIDTHS * kp / (2 * math.pi * J), SPLIT_RANGE[0] * fc), SPLIT_RANGE[1] * fc))


# --------------------------------------------------------------------------- scans
WIDE_BANDS = (1 / 20, 1 / 10, 1 / 5)  # evidence bands of position-periodic ripple [fraction of the sample rate]
COGGING_MAX_ORDER = 256  # cogging / ripple orders of servo motors stay below ~200 per revolution
COGGING_MIN_ORDER = 3  # orders 1-2 (eccentricity and unbalance, gravity-like) are not cogging
COGGING_MIN_PERIODS = 2  # and the travel must hold >= 2 ripple periods [-]
PLAY_WIDTHS = 16  # play widths scanned (geometric, 1-100 % of the bound): the fit is sharp in the width
PLAY_BAND = 2.0  # motion band of the play model [multiples of f_c]: impact times resolved better than at f_c
PLAY_MAX_TRAVEL = 0.05  # largest play scanned: this share of the travel ... [-]
PLAY_MAX_REVOLUTE = 0.5  # ... but at most this on a revolute joint [rad] ...
PLAY_MAX_PRISMATIC = 0.01  # ... or this share of the travel on a prismatic one [-]
PLAY_RANGE = 100  # smallest play scanned: the largest / this [-]; set at development, see docs/diagnosis.md
# load frequencies of the resonance form without u_q: from the two-mass split (at least this
# x f_c) to this x f_c, geometric, this many; damping ratios (gear compliances: lightly
# damped); set at development, see docs/diagnosis.md
RESONANCE_F_RANGE = (0.02, 1.5)
RESONANCE_FREQS = 24
RESONANCE_ZETAS = (0.01, 0.02, 0.04, 0.08, 0.15)
# limits of the channel's saturation scanned: these quantiles of the training |effort| [-];
# set at development, see docs/diagnosis.md
SATURATION_QUANTILES = (0.90, 0.93, 0.95, 0.97, 0.98, 0.99, 0.995)
# voltage limits scanned on the command channel: these fractions of the unclipped replay's peak
# voltage, plus the largest logged |u_q| when it lies above VOLTAGE_LIMIT_LOGGED of that peak (a
# clamped command plateaus there) [-]; docs/diagnosis.md step 5
VOLTAGE_LIMIT_FRACTIONS = (0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95)
VOLTAGE_LIMIT_LOGGED = 0.3
# an undeclared applied-voltage limit on the voltage equation (candidates.saturation.VoltageLimit):
# limits scanned at these quantiles of the training |u_q| (drivezoo's voltage limits clip
# 10-14 % of the samples, dev seeds 3001) [-] ...
VOLTAGE_LIMIT_QUANTILES = (0.6, 0.7, 0.8, 0.85, 0.9, 0.93, 0.95, 0.97, 0.98, 0.99, 0.995)
# ... and a limit counts only when at least this share of the samples lies beyond it [-]:
# fewer clipped samples cannot be told from the noise of a few peaks
VOLTAGE_LIMIT_CLIPPED = 0.005

# a fitted damping ratio or load share counts as "at its bound" within 1 % of it [-]: a
# damping at the top is a broad trend, at the bottom a line, a load share at the top leaves no
# motor to resonate against (evidence.flexibility's ZETA_BOUNDS, RHO_BOUNDS)
AT_UPPER_BOUND = 0.99
AT_LOWER_BOUND = 1.01

# --------------------------------------------------------------------------- stationarity
# A plant change (a payload picked, a gear exchanged) is no unmodelled effect. Its trace: the
# residual of the model fitted on training rises at some instant INSIDE the training part, in
# the operating states (speed, acceleration, position) the earlier training visited, and stays
# up through the held-out part. An effect is excited by states, so it raises the residual in
# the same states before and after any instant alike; an effect that only the held-out part
# excites (an extrapolation) lies in new states, which are not compared. Thresholds:
# docs/diagnosis.md (measured on benchmark logs, the demo, closed-form J steps).
STATIONARITY_WINDOWS = 40  # change times tried: a grid of 1/40 of the log [-]
STATIONARITY_MIN_AFTER = 3  # grid steps of training on each side of a change time, at least [-]
STATIONARITY_RATIO = 2.0  # state-matched residual level after / before the change [-]
STATIONARITY_EXCESS = 0.1  # and the excess over the old level, relative to the effort's rms [-]
STATIONARITY_COVERAGE = 0.5  # judged where this share of the later samples lies in states training visited [-]
POS_BINS = 3  # position bins of the state cells
N_CELLS = 14 * POS_BINS  # state cells: 7 speed classes x 2 acceleration classes x POS_BINS
STATE_SPEEDS = (0.05, 0.3, 0.6)  # speed bin edges of the state cells: standstill below the first [fraction of v_99]
STATE_ACCELERATION = 0.3  # acceleration class edge of the state cells [fraction of a_99]
STATE_MIN_SAMPLES = 10  # a state cell is compared when both stretches have this many samples in it

