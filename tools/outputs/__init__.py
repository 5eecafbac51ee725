"""The files a run leaves for people and CI servers: plots (`plots.py`), the self-contained
report.html (`report.py`), JUnit XML (`junit.py`) and MF4 measurement files (`mf4.py`)."""
