"""Offline tools and the `eha` command line: identification, gain design, calibration,
sensitivity, optimisation, discrepancy workflow, paper reproduction, plots, exports."""

from eha_common import deferred_asammdf

deferred_asammdf.install()
