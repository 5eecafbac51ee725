"""The firmware chain: the LQG design (`design.py`), the gain table and the generated constants
module (`gains.py`, `constcheck.py`), the C header and golden vectors (`export.py`), the firmware
in closed loop in one process (`fwsim.py`) and the full checks of the C build (`c_check.py`)."""
