"""The tuning study of the semi-active law (`eha tune`, docs/tuning.md): the passive curve over
the digipot range beside the front of the firmware's regulator over its design inputs."""
