"""The helpers every layer but the firmware uses: the exception tree (errors), atomic output
files (fileio) and the typed TOML field reader (tomlfields). Standard library only; imports
nothing of the project."""
