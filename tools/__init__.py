"""Offline tools and the `eha` command line, in wings (docs/architecture.md#the-wings-of-tools):
`commands/` (one thin module per command) over `campaign/`, `paper/`, `discrepancy/`,
`faults/`, `forcetest/`, `outputs/` and `firmware/`; `perf/`, the benchmarks. At the top level:
`cli.py`, `cliargs.py` (the shared command-line helpers), `executor.py` and one-line entry
points."""

from eha_common import deferred_asammdf

deferred_asammdf.install()
