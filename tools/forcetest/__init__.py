"""Force tests on the vibration table: the force-test file format (`file.py`) and the RLS
identification from it (`identify.py`)."""
