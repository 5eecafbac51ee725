"""The C build's tests: where the library is, whether gcc is there, the hypothesis profiles of
the back-to-back run, and the counts `make c-check` reads.

Without gcc the C tests skip (the reason says so); with gcc a missing or stale library is a
failure that names the make target, since `make test` builds it first."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import b2b_inputs
import pytest
from hypothesis import HealthCheck, settings

import firmware_c

REPO = Path(__file__).resolve().parents[2]
SOURCES = [REPO / "firmware_c" / n for n in ("eha_controller.c", "eha_controller.h", "eha_firmware.h")]
ASAN_REPLAY = REPO / "firmware_c" / "build" / "eha_replay_asan"
GCC = shutil.which(os.environ.get("CC_FW", "gcc"))
STATS_ENV = "EHA_C_CHECK_STATS"      # make c-check: where to write the counts below
PROFILE_ENV = "EHA_B2B_PROFILE"      # "ci" (default: fixed seed, short) or "c-check" (>= 1e5 ticks)

settings.register_profile("fw_c_ci", max_examples=24, derandomize=True, database=None, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.register_profile("fw_c_c-check", max_examples=160, derandomize=True, database=None, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
PROFILE = os.environ.get(PROFILE_ENV, "ci")
if PROFILE not in ("ci", "c-check"):
    raise pytest.UsageError(f"{PROFILE_ENV}={PROFILE!r}: expected 'ci' or 'c-check'")
B2B_SETTINGS = settings.get_profile(f"fw_c_{PROFILE}")


def _need(path: Path, what: str) -> Path:
    if GCC is None:
        pytest.skip("gcc not installed (Debian package gcc): the C build cannot be built here")
    if not path.is_file():
        pytest.fail(f"{path}: {what} is missing; run `{firmware_c.MAKE_TARGET}`")
    newest = max(s.stat().st_mtime for s in SOURCES)
    if os.environ.get(firmware_c.LIBRARY_ENV) is None and path.stat().st_mtime < newest:
        pytest.fail(f"{path}: {what} is older than its sources; run `{firmware_c.MAKE_TARGET}`")
    return path


@pytest.fixture(scope="session")
def c_library() -> Path:
    """The shared library the binding loads (built by make c-lib, or $EHA_FIRMWARE_C_LIB)."""
    return _need(firmware_c.library_path(), "the C build's shared library")


@pytest.fixture(scope="session")
def asan_replay() -> Path:
    """The replay program built under -fsanitize=address,undefined."""
    return _need(ASAN_REPLAY, "the sanitizer build of the replay program")


def pytest_sessionfinish(session, exitstatus):
    path = os.environ.get(STATS_ENV)
    if path:
        Path(path).write_text(json.dumps(dict(b2b_inputs.STATS, profile=PROFILE), indent=2) + "\n", encoding="utf-8")
