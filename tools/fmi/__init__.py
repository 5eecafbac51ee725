"""FMI: our plant exported as a co-simulation FMU (tools.fmi.export, docs/fmi.md)."""
