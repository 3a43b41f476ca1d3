"""When an added effect counts, and every threshold the diagnosis judges by.

The significance rule (:class:`SignificanceRule`, step 4 of ``tuning.diagnose``), its
held-out test (:func:`held_out_test`) and the nested F-test (public, no longer part of the
rule); then each threshold as a named constant with what it is [unit] and the
measurement behind it. Where the code's history gives no measurement, the comment says
"set at development, see docs/diagnosis.md" (the benchmark figures there were measured with
these values)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy import stats

from twin.errors import ParameterError
from twin.params import check_range


@dataclass(frozen=True)
class SignificanceRule:
    """When an added effect counts (module docstring, step 4): ONE rule for every effect and
    every evidence channel.

    On the channel the effect is judged on (the effort channel; a delay: the voltage
    equation; flexibility and backlash with ``u_q``: the forward evidence band), the
    held-out residuals of the current model (r0) and of the model with the effect (r1),
    both fitted on training only, are compared. The effect counts when ALL hold:

    (a) predictive test (:func:`held_out_test`, forecast encompassing): the effect's
        held-out prediction r0 - r1 explains r0, one-sided p below ``level / tests``
        (Bonferroni by the candidates judged in the round). Every grid an effect scans
        (delays, play widths, load frequencies, orders, limits) is chosen on TRAINING
        only, so the held-out part is a clean test of the chosen form and no grid factor
        enters;
    (b) practical relevance: it removes at least ``min_reduction`` of the held-out rms on
        that channel (the same number for every effect: a drive built differently from the
        twin is no noise, and a test alone flags its misfit on long logs);
    (c) physical: the amplitude's 95 % interval excludes 0 (``require_ci``), no negative
        torque, parameters off their search bounds (each candidate's own checks).

    Args:
        level: False-alarm level of one round on an effect-free log whose twin is right
            (residuals: any stationary noise) [-]: each test runs at level / tests.
        min_reduction: Least fraction of the held-out rms the effect must remove [-]
            (docs/diagnosis.md step 6: measured on effect-free logs of both generators).
        require_ci: Require the amplitude's 95 % interval to exclude 0.
        tests: Candidates judged in this round (the Bonferroni factor; set by forward
            selection, :meth:`for_round`).
    """

    level: float = 0.01
    min_reduction: float = 0.05
    require_ci: bool = True
    tests: int = 1

    def __post_init__(self) -> None:
        o = type(self).__name__
        object.__setattr__(self, "min_reduction", check_range(o, "min_reduction", self.min_reduction, 0.0, 1.0))
        object.__setattr__(self, "level", check_range(o, "level", self.level, 0.0, 1.0, lo_open=True))
        if int(self.tests) < 1:
            raise ParameterError(f"{o}: tests = {self.tests} must be at least 1")

    @property
    def alpha(self) -> float:
        """Level of one test: ``level / tests`` [-]."""
        return self.level / self.tests

    def for_round(self, tests: int) -> "SignificanceRule":
        """The rule for a round of ``tests`` candidates."""
        return replace(self, tests=max(1, int(tests)))

    def judge(self, r0: np.ndarray, r1: np.ndarray, where: str = "") -> "Verdict":
        """(a) and (b) on one channel's held-out residuals without / with the effect."""
        r0, r1 = np.asarray(r0, dtype=float), np.asarray(r1, dtype=float)
        rms0, rms1 = float(np.sqrt(np.mean(r0 ** 2))), float(np.sqrt(np.mean(r1 ** 2)))
        red = 1.0 - rms1 / rms0 if rms0 > 0 else 0.0
        p = held_out_test(r0, r1)
        suffix = f" ({where})" if where else ""
        reasons = []
        if red < self.min_reduction:
            reasons.append(f"held-out reduction {red:.1%} < {self.min_reduction:.0%}{suffix}")
        if p >= self.alpha:
            reasons.append(f"held-out test p = {p:.2g} >= {self.alpha:.2g}{suffix}")
        return Verdict(red, p, tuple(reasons))


@dataclass(frozen=True)
class Verdict:
    """The rule's (a) and (b) on one channel: held-out reduction [-], one-sided p [-] (not
    corrected: the rule compares it with ``alpha``), and why it does not count (empty: it does)."""

    reduction: float
    p: float
    reasons: tuple

    @property
    def ok(self) -> bool:
        """(a) and (b) hold."""
        return not self.reasons


# --------------------------------------------------------------------------- the held-out test
# batches of the test's products: at least this many integrated autocorrelation times long
# (adjacent batch means then correlate by <~ 1 / (2 x 10)); with 4 the rejection rate of
# equal-accuracy AR(1) (phi 0.9) residuals was 0.12 at level 0.1, with 10 it is 0.10-0.11
# (2000 pairs of 300-1000 samples: tests/tuning/test_significance.py) ...
BATCH_TAUS = 10.0
# ... at least this many batches (Student t with >= 7 dof: the test keeps power at small
# levels) and at most this many (beyond 30, t is the normal: more batches add nothing) [-]
MIN_BATCHES = 8
MAX_BATCHES = 30
# the autocorrelation sum's window: the first lag M >= this many times the running estimate
# (Sokal's automatic window; the estimate's bias is then ~ exp(-5)) [-]
TAU_WINDOW = 5.0


def autocorrelation_time(x: np.ndarray) -> float:
    """Integrated autocorrelation time 1 + 2 sum_k rho_k of a series [samples] (>= 1): the
    autocorrelation by FFT, summed up to Sokal's automatic window (``TAU_WINDOW``)."""
    x = np.asarray(x, dtype=float) - float(np.mean(x))
    n = x.size
    if n < 4 or not np.any(x):
        return 1.0
    f = np.fft.rfft(x, 2 * n)
    acf = np.fft.irfft(f * np.conj(f))[:n]
    acf = acf / acf[0]
    tau = 1.0
    for m in range(1, n // 2):
        tau += 2.0 * acf[m]
        if m >= TAU_WINDOW * tau:
            break
    return max(tau, 1.0)


def held_out_test(r0: np.ndarray, r1: np.ndarray) -> float:
    """One-sided p-value that the effect's held-out prediction explains the current model's
    held-out residual (the effect is present).

    A forecast-encompassing test (Harvey, Leybourne and Newbold 1998; the regression form
    of the Diebold-Mariano family): with e = r0 - r1 (the effect's held-out prediction,
    fixed by the TRAINING fit), regress r0_t = lambda e_t + eps_t; H0: lambda <= 0 (e does
    not explain r0: the effect is absent), H1: lambda > 0. t = sum(r0 e) / se, the standard
    error by batch means of the products eps_t e_t (a HAC estimate that stays honest for
    strongly autocorrelated residuals): the held-out samples are cut into K consecutive
    batches of at least ``BATCH_TAUS`` integrated autocorrelation times of the product
    (K between ``MIN_BATCHES`` and ``MAX_BATCHES``), and t is referred to Student t with
    K - 1 degrees of freedom. The variance is that of the noise the effect does not
    explain (eps), not of the effect's own pattern: an effect at a few reversals keeps its
    power. mean(r0^2 - r1^2) > 0 is lambda > 1/2: the rule's floor (b) asks for a real
    reduction on top. Under H0 with stationary residuals the p-value is ~uniform, and
    batch sums of unequal size only make it conservative (a self-normalized sum of
    symmetric terms, Efron 1969); tests/tuning/test_significance.py measures it.
    """
    r0, r1 = np.asarray(r0, dtype=float), np.asarray(r1, dtype=float)
    ok = np.isfinite(r0) & np.isfinite(r1)
    r0, e = r0[ok], r0[ok] - r1[ok]
    n = r0.size
    ee = float(e @ e)
    if n < 2 * MIN_BATCHES or ee <= 0.0:
        return 1.0
    num = float(r0 @ e)
    c = (r0 - num / ee * e) * e  # eps_t e_t: the noise the effect leaves, weighted by its prediction
    tau = autocorrelation_time(c)
    k = int(min(max(n // max(int(math.ceil(BATCH_TAUS * tau)), 1), MIN_BATCHES), MAX_BATCHES))
    edges = np.linspace(0, n, k + 1).astype(int)
    sums = np.add.reduceat(c, edges[:-1])
    lev = np.add.reduceat(e * e, edges[:-1]) / ee  # each batch's leverage on lambda
    # the batch jackknife (CR3): eps leaves out what lambda fitted, most where a batch holds
    # much of e; dividing by 1 - leverage restores the noise's variance (HC0 understated it:
    # 0.13 at level 0.1 for a slow random e)
    var_total = float(np.sum((sums / np.maximum(1.0 - lev, 1e-12)) ** 2))
    if var_total <= 0.0:
        return 0.0 if num > 0 else 1.0
    return float(stats.t.sf(num / math.sqrt(var_total), k - 1))


def f_test(rss0: float, rss1: float, k: int, n_eff: float, p1: int) -> float:
    """p-value of the nested F-test: does the richer model (p1 params, k extra) fit better?

    No longer part of :class:`SignificanceRule` (issue 16 part 4: its N_eff = N 2 f_c / fs
    counted correlated residuals as independent and under-counted scanned forms); kept in
    the public API of ``tuning.diagnose``."""
    dof = n_eff - p1
    if k <= 0 or dof <= 1 or rss1 <= 0:
        return 1.0 if rss1 >= rss0 else 0.0
    F = max(rss0 - rss1, 0.0) / k / (rss1 / dof)
    return float(stats.f.sf(F, k, dof))


# --------------------------------------------------------------------------- friction choice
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
# on a decimated log (the control period controller.dt shorter than the log's sample time) a
# measurement delay below this many log samples is not scanned: the log does not say at which
# instant of its interval a decimated sample was taken (or whether it is the interval's mean),
# so a sub-sample shift is the logging convention, not a delay (drivezoo dev seeds 3007, 3009
# and seed 4242's zoo-a134cbaa97, effect-free, 1 kHz logs of 10-16 kHz loops: 0.25-sample
# "measured-current delays" of 6-14 % held-out once the flexibility misfit was gone) [samples]
MIN_MEASURED_DELAY_DECIMATED = 1.0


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
# an undeclared current limit (candidates.saturation.CurrentLimit): the speed loop's output
# i_q_ref sits at its largest |value| to this relative tolerance (a computed reference, no
# noise: a clip repeats one value exactly) [-] ...
PLATEAU_RTOL = 1e-6
# ... on at least VOLTAGE_LIMIT_CLIPPED and less than this share of the training samples (a clip,
# not a constant reference) [-] ...
PLATEAU_MAX_SHARE = 0.5
# ... and at least this many times as often as any other single value (a reference held between
# speed-loop updates, or quantized, repeats values too: by the hold factor, 1-8 here) [-]
PLATEAU_DOMINANCE = 10.0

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

