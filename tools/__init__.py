"""Offline tools and the `eha` command line: identification, gain design, calibration,
sensitivity, optimisation, discrepancy workflow, paper reproduction, plots, exports."""
