"""The DSP controller loop, one tick per control period. Standard library only; reads like
the C it stands for; hardware is reached only through the HAL protocol (hal.py)."""
