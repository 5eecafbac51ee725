"""Physics of the EHA semi-active energy-regenerative suspension: parameters, road, quarter car,
EHA, generator loop, storage, extra effects; a scalar step and a vectorised batch simulator.

Imports numpy and scipy only (architecture.md)."""
