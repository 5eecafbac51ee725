"""The one exception root for bad user input (files, fields, frames, flags).

It lives at the bottom of the import graph so that plant_sim, hil and tools all raise
subclasses of it, and the `eha` command line turns any of them into exit code 2 with a
one-line message. Bugs are not InputError and still surface as tracebacks."""


class InputError(Exception):
    """Bad input from outside the program. The message names the file/field/frame and what
    was expected."""


class ParameterError(InputError):
    """A parameter file or parameter value is invalid."""
