"""The fault-injection matrix over the real wire (`matrix.py`), behind `eha faults`."""
