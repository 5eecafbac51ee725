"""The C build's tests: the counts `make c-check` reads (the back-to-back run's hypothesis
profiles are b2b_inputs'). Where the library is, and whether gcc is there, are tests/c_build.py's
(the fixtures `c_library` and `asan_replay` of tests/conftest.py)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import b2b_inputs

STATS_ENV = "EHA_C_CHECK_STATS"      # make c-check: where to write the counts below


def pytest_sessionfinish(session, exitstatus):
    path = os.environ.get(STATS_ENV)
    if path:
        counts = dict(b2b_inputs.STATS, profile=b2b_inputs.PROFILE)
        Path(path).write_text(json.dumps(counts, indent=2) + "\n", encoding="utf-8")
