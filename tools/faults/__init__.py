"""The fault-injection matrix over the real wire (`matrix.py`), behind `eha faults`, and its
report.html (`report.py`)."""
