"""Force tests on the vibration table: the force-test file format (`file.py`), the force test
in a CAN log of one (`fromlog.py`), and the RLS identification from it (`identify.py`)."""
