"""The discrepancy workflow (`eha discrepancy CSV --json OUT`, also `python -m
tools.discrepancy CSV --json OUT`): where does the paper's EHA force model disagree with a
measured force test, which physical effect is missing, and how much better is the model
with it.

1. Channel timing (tools.discrepancy.timing): a lag of the force channel behind the
   displacement shorter than one sample period (an integrating ADC's half sample) is
   estimated with the nominal model and the force is aligned by it; every later step works
   on the aligned record. A lag of a sample or more is left to the sensor_delay candidate.
   Nominal fit, as the paper's section 3.2: F = ks x + c v + C2 v|v| by least squares (the
   lambda = 1 limit of `eha identify`'s RLS); c is inherent + electrical damping at the test's
   unknown load.
2. Where it disagrees: residual RMS against a noise floor (second differences), lag-1
   autocorrelation, binned residual against velocity, displacement (rising and falling: the
   loop) and acceleration, the residual's spectral peaks, and per segment its harmonics of
   the excitation (segments are found from the displacement's zero crossings).
3. Which effect: each candidate of CANDIDATES (plant_sim.effects.EFFECT_NAMES) is added to the
   current model and refitted: linear coefficients by bounded linear least squares (signs
   physical: friction, mass, damping >= 0), the shape parameter of a nonlinear effect
   (delay, gap, dead band, oil-column time constant, the bypass of a leak with the ratio
   C2 / c of the law behind it) by a grid plus bounded Brent search.
   A candidate is accepted when (a) the Bayesian information criterion drops, (b) with each
   segment held out in turn, the linear coefficients refitted on the rest predict the
   held-out segments with at least MIN_CV_GAIN less squared error, and (c) at least half the
   held-out segments improve. Of the accepted ones the lowest BIC wins; forward selection
   repeats up to MAX_EFFECTS, then each named effect must still pass given the others.
   A clean file (also a noisy one) passes nothing and gets an empty list. An accepted
   candidate must also clear its resolvability limit (tools.discrepancy.resolution); rivals
   that tie with the chosen one (tools.discrepancy.selection: not clearly worse on the
   pieces of the record where the two fitted forces part by more than the noise; where none
   do, extra held-out error within 2 standard errors or below one noise variance per sample)
   become its alternatives, and
   for such a group tools.discrepancy.experiment designs the segment that tells them apart.
4. The named effects are evaluated through plant_sim.effects.rod_force_record (the plant's
   own code) with the fitted sizes; the gap (NRMSE = RMS(measured - model) / std(measured))
   is reported before and after, overall and per segment, and a PNG of the force loops before
   and after is written beside the JSON as `<OUT without .json>.loops.png`.
5. The JSON has the keys effects, gap_before, gap_after, nominal, segments (and, added
   since: candidates, notes, next_experiment, follow_up):
   effects[i] = {name, parameters (sizes in rig units, see effect_parameters), evidence
   (bic_drop, rss_reduction, held_out_rss_reduction, segments_improved/total,
   held_out_gain_per_segment, contribution_rms_n, signature, refined_rivals_rss_ratio,
   runners_up)}; gap_* = NRMSE overall; nominal = {model, parameters, ci95, rls (the paper's
   recursive estimate), refit_with_effects, samples, sample_rate_hz, residual and
   residual_after (diagnostics of step 2), selection (every candidate at every step, with
   resolvable, contribution_rms_n, resolvability_reason; ambiguity: the tie rule), resolution
   (sample period, force noise floor, displacement LSB and noise, excitation band, nominal
   damping, record length, backlash_limits_m),
   alignment (lag_s, lag_samples, lag_ms, sample_period_s, applied, bic_drop, rss_reduction,
   limit_samples, search_samples, reason)};
   effects[i] also has alternatives [{name, parameters, residual_ratio,
   held_out_rss_reduction, gap_after, mean_held_out_excess_error, standard_error, tie_limit,
   tie_rule, separating_segments, separating_pieces, separation, separating_excess_error,
   position, position_limit}]
   and evidence.resolvability {rules [{rule, value, limit, margin}], resolvable, margin,
   reason}; candidates[i] = {name, step, parameters, held_out_rss_reduction, bic_drop,
   resolvable, resolvability, reason}: fits that passed the held-out test but are not named;
   notes[i] = {kind ("timing"), text, delay_s, delay_samples, delay_ms, sample_period_s,
   aligned (true: the record was aligned by it; false: a sub-sample sensor_delay fit)};
   next_experiment = null or {group, possible, frequency_hz, amplitude_m, cycles,
   duration_s, peak_velocity_m_s, predicted_peak_force_n, separation_rms_n, separation_over_noise, expected_evidence_z,
   noise_floor_n, segments_flag, limits}; follow_up = null (no --follow-up) or {ran, reason}
   or {ran, source, log, record, samples, segment, before, decided, resolved};
   segments[i] = {index, group, start_s, end_s, samples, frequency_hz, amplitude_m,
   peak_velocity_m_s, gap_before, gap_after, rms_residual_*_n, residual_harmonics_*_n}.

The steps live in their own modules: record (segments) and timing (the channel alignment,
step 1), diagnostics (step 2), model, resolution, selection and experiment (step 3), physical
(step 4), workflow (`analyse`, the whole), report (PNG, lines).
"""

from tools.discrepancy.workflow import Result, analyse

__all__ = ["Result", "analyse"]
