"""The paper's studies: its published figures (`published.py`), the fit of its undocumented
values (`calibrate.py`), Table 2's readings and their search (`table2.py`, `table2_search.py`),
the reproduction side by side (`reproduce.py`), the sweeps of Figures 6-8 (`sensitivity.py`) and
the optimisation of eq 30 (`optimize.py`)."""
