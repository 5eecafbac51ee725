"""Physics of the EHA semi-active energy-regenerative suspension: parameters, road, quarter car,
EHA, generator loop, storage, extra effects; a scalar step, a vectorised batch simulator and
the vibration table of the force tests.

Imports numpy and scipy only (docs/architecture.md).

Where things are (one law each, shared by the scalar plant and the batch simulator):
* params.py: ParamSet (one frozen dataclass per subsystem), load_params, the one loader and
  validator of parameter sets (data files in data/).
* road.py: iso8608_road, bump_road, sine_road -> Road (t_s, z_m, zdot_m_s, .at(t)).
* eha.py: PlantCoefficients (every constant, from one ParamSet or stacked over P), the force
  law (passive_rod_force, electrical_damping, electrical_velocity, rod_force), the current
  (generator_current, generator_emf), the extra effects' hooks (plant_sim.effects).
* quarter_car.py: state_space (the linear design model), accelerations, derivatives, rk4_step.
* storage.py: load_path (the MOSFET topology), storage_step (boost 1, bank, boost 2, battery),
  ScalarStorage (the same arithmetic for floats, the scalar plant's fast path).
* plant.py: ScalarPlant, PlantOutputs (the plant process's one control period: advance(),
  output_values, outputs, step(); a fast path bit-identical to the general one).
* sensors.py: the calibration file and SensorModel (values -> ADC counts, adc_counts_of(plant)).
* effects.py: the extra effects beyond the paper's model (EffectsParams' terms, BenchEffects),
  one implementation for the plant and the discrepancy workflow.
* bench.py: BenchPlant, the vibration-table (force-test) mode: sine segments, their limits,
  the effects a bench test switches on (EFFECT_NAMES, split_effects).
* batch.py: simulate_batch, BatchResult, the ideal controllers (ideal_resistance,
  clipped_resistance).
* metrics.py: sigma_a, sigma_fd, sigma_preg, eta (paper eq 22), xi, g3_margin_n.
"""
