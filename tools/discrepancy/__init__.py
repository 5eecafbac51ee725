"""The discrepancy workflow (`eha discrepancy CSV --json OUT`, also `python -m
tools.discrepancy CSV --json OUT`): where does the paper's EHA force model disagree with a
measured force test, which physical effect is missing, and how much better is the model
with it.

1. Nominal fit, as the paper's section 3.2: F = ks x + c v + C2 v|v| by least squares (the
   lambda = 1 limit of `eha identify`'s RLS); c is inherent + electrical damping at the test's
   unknown load.
2. Where it disagrees: residual RMS against a noise floor (second differences), lag-1
   autocorrelation, binned residual against velocity, displacement (rising and falling: the
   loop) and acceleration, the residual's spectral peaks, and per segment its harmonics of
   the excitation (segments are found from the displacement's zero crossings).
3. Which effect: each candidate of CANDIDATES (plant_sim.effects.EFFECT_NAMES) is added to the
   current model and refitted: linear coefficients by bounded linear least squares (signs
   physical: friction, mass, damping >= 0), the one shape parameter of a nonlinear effect
   (delay, gap, dead band, oil-column time constant) by a grid plus bounded Brent search.
   A candidate is accepted when (a) the Bayesian information criterion drops, (b) with each
   segment held out in turn, the linear coefficients refitted on the rest predict the
   held-out segments with at least MIN_CV_GAIN less squared error, and (c) at least half the
   held-out segments improve. Of the accepted ones the lowest BIC wins; forward selection
   repeats up to MAX_EFFECTS, then each named effect must still pass given the others.
   A clean file (also a noisy one) passes nothing and gets an empty list.
4. The named effects are evaluated through plant_sim.effects.rod_force_record (the plant's
   own code) with the fitted sizes; the gap (NRMSE = RMS(measured - model) / std(measured))
   is reported before and after, overall and per segment, and a PNG of the force loops before
   and after is written beside the JSON as `<OUT without .json>.loops.png`.
5. The JSON has exactly the keys effects, gap_before, gap_after, nominal, segments:
   effects[i] = {name, parameters (sizes in rig units, see effect_parameters), evidence
   (bic_drop, rss_reduction, held_out_rss_reduction, segments_improved/total,
   held_out_gain_per_segment, contribution_rms_n, signature, refined_rivals_rss_ratio,
   runners_up)}; gap_* = NRMSE overall; nominal = {model, parameters, ci95, rls (the paper's
   recursive estimate), refit_with_effects, samples, sample_rate_hz, residual and
   residual_after (diagnostics of step 2), selection (every candidate at every step)};
   segments[i] = {index, group, start_s, end_s, samples, frequency_hz, amplitude_m,
   peak_velocity_m_s, gap_before, gap_after, rms_residual_*_n, residual_harmonics_*_n}.

The steps live in their own modules: record (segments), diagnostics (step 2), model and
selection (step 3), physical (step 4), workflow (`analyse`, the whole), report (PNG, lines).
"""

from tools.discrepancy.workflow import Result, analyse

__all__ = ["Result", "analyse"]
