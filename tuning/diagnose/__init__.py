"""Sim-to-real gap diagnosis: where the gap lies, which unmodelled effect causes it, how far
it shrinks once that effect is added -- always measured on held-out data.

Pipeline (``diagnose``):

1. **Match** the nominal twin (J, B, offset) to the training part by the inverse model
   (:func:`tuning.inverse_model.fit_inverse`: effort predicted from measured motion).
2. **Where**: the held-out gap ``r = measured - twin`` on the effort channel (``i_q`` or
   ``effort``; ``i_q_ref`` through the log's own current loop when the log describes
   it, see :func:`command_loop`), both zero-phase filtered at the inverse model's
   cut-off (the gap is the
   part of the effort the model should explain; what lies above the cut-off is sensor
   noise and ripple no rigid model claims), split by regime, position and frequency
   (:mod:`tuning.regimes`).
3. **Which**: each effect of the fixed vocabulary (``twin.effects.EFFECT_NAMES``) is added
   to the matched twin, its parameters fitted jointly with J, B and the offset, and the
   gap re-measured on held-out data. Forms used (all from :mod:`twin.effects`):

   - ``coulomb_friction``: ``CoulombFriction`` (tau_pos, tau_neg linear);
   - ``stribeck_friction``: ``StribeckFriction`` (tau_s, v_s, shape by PSO) -- the extra
     low-speed friction, on its own (on top of Coulomb once that is selected);
   - ``cogging``: ``Cogging``, periods per revolution scanned 3..256, amplitude and
     phase linear (as sine and cosine coefficients); with a measured ``i_q``, order,
     amplitude and phase come from a wide band of the measured current
     (``WideEvidence``) and the ripple enters the model as a known torque;
   - ``gravity``: ``Gravity`` on the link angle (``pos / gear_ratio`` for motor-side
     motion), m g r and phase linear (as cosine and sine coefficients); with ``q2``,
     ``q3`` logged on axis 2 or 3: cos / sin of q2 and q2 + q3 (``pose_gravity_form``);
   - ``flexibility``: with ``u_q`` logged, judged on its own band
     (``tuning.diagnose.evidence.flexibility``): the two-mass plant predicting the band-passed motor position from the current
     rebuilt from u_q (output error), then added to the effort model as the exact
     resonance term -J_load s^2 / (s^2 + 2 zeta w0 s + w0^2) acc (``resonance_form``);
     without u_q that term scanned in the gap's band, load frequency above 3x the speed
     loop's bandwidth (``two_mass_split``); ``backlash``: a load in a play with a plastic
     contact (``play_basis``, integrated at the log rate; linear in J_load, width
     scanned and refined);
   - ``delay``: with ``u_q``, ``i_q`` and ``motor.ke``, chosen and judged on the voltage
     equation (``VoltageDelay``) and replayed in the current loop; otherwise the effort
     channel shifted in time (``delay_signal``: the drive applies the command ``d``
     later, or measures motion ``d`` late), ``d`` scanned;
   - ``saturation``: the effort channel clipped (``saturate_signal``: a logged command
     beyond the limit produced only the limit's torque), the limit scanned; on the command
     channel the replayed loop's voltage clipped, scanned and refined
     (``voltage_saturation_scan``).

   Terms are *parallel filtered*: each extra torque is passed through the same
   zero-phase filter as the measured effort (the IDIM practice), so a ripple or a
   friction step is compared with what the filter left of it in the measurement.
4. **Significance** (:class:`SignificanceRule`): ONE rule for every effect, run on the
   held-out residuals of the channel the effect is judged on (the effort channel; a delay:
   the voltage equation; flexibility and backlash with ``u_q``: the forward evidence band),
   without (r0) and with (r1) the effect, both fitted on training only. It counts if ALL hold:
   (a) a held-out predictive test (forecast encompassing, :func:`held_out_test`): the
   effect's held-out prediction e = r0 - r1 explains r0 (r0 = lambda e + eps, lambda > 0),
   one-sided p < ``level`` / (candidates in the round), its variance by batch means of
   eps e (batches of >= 10 integrated autocorrelation times, each divided by 1 - its
   leverage, Student t): the false-alarm level holds by construction on the log at hand
   for stationary noise. Grids (delays, widths, frequencies, orders, limits) are scanned on
   training only, so the held-out test needs no grid factor;
   (b) practical relevance: it removes at least ``min_reduction`` (5 %) of the held-out
   rms on that channel (the same number for every effect: a drive built differently from
   the twin is no noise, and a test alone flags its misfit on long logs);
   (c) its parameters are physically meaningful: the amplitude's 95 % interval excludes
   0, friction torques are not negative, scanned values off their bounds.
   Forward selection keeps the best significant effect (largest held-out reduction),
   re-tests the others on top of it (except those that did not apply or did not reduce
   the held-out gap at all), and stops when none is
   significant (``none`` if nothing was kept).
   Between the two friction forms the better TRAINING fit goes first (``friction_choice``).
   Before any effect is selected, ``check_stationarity`` asks whether training and held-out
   parts come from the same plant (a state-matched rise of the baseline's residual that
   starts inside training and lasts through the held-out part); if not, no effect is
   blamed (``selected`` stays empty, a note and ``stationarity`` say why).
5. **How far**: baseline vs final gap, overall and per regime, on held-out data.

Held-out part: ``validate``, or a time split (``time_split``: the last ``holdout``, or the
first when only the rest reverses); replays of the current loop continue from the part
before (``CommandLoop.replay(warmup=)``). A big log (more than ``tuning.windows.MAX_ROWS``
samples) is diagnosed on the most informative window of each part, its replays continued
from the window's lead-in (``tuning.windows``; ``GapDiagnosis.window`` says which).

The report follows ``shared/spec/gap-report.md`` (``gap-diagnosis/1``).
"""

from __future__ import annotations

from tuning.diagnose.command import command_loop
from tuning.diagnose.pipeline import diagnose
from tuning.diagnose.report import format_summary, write_plots, write_report
from tuning.diagnose.result import FORMAT, CandidateResult, GapDiagnosis
from tuning.diagnose.rules import SignificanceRule, f_test, held_out_test
from tuning.diagnose.signals import decimate_log
from tuning.diagnose.split import check_suitable
from twin.effects import EFFECT_NAMES

__all__ = ["FORMAT", "EFFECT_NAMES", "SignificanceRule", "CandidateResult", "GapDiagnosis", "diagnose",
           "write_report", "write_plots", "format_summary", "check_suitable", "decimate_log", "command_loop",
           "f_test", "held_out_test"]
