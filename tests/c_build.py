"""Where the C build of the firmware is, for the tests that run it (tests/conftest.py's
fixtures `gcc`, `c_library`, `asan_replay`).

Without gcc these tests skip and say so; where EHA_REQUIRE_GCC=1 (.ci/run, which installs gcc)
they fail instead, so CI never passes with the C build unrun. With gcc, a missing or stale
build is a failure that names the make target, since `make test` builds it first."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

import firmware_c

REPO = Path(__file__).resolve().parents[1]
SOURCES = [REPO / "firmware_c" / n for n in ("eha_controller.c", "eha_controller.h", "eha_firmware.h")]
ASAN_REPLAY = REPO / "firmware_c" / "build" / "eha_replay_asan"
GCC = shutil.which(os.environ.get("CC_FW", "gcc"))
REQUIRE_GCC = os.environ.get("EHA_REQUIRE_GCC") == "1"


def have_gcc() -> bool:
    """Whether gcc is here; where it is required and missing, the calling test fails."""
    if GCC is None and REQUIRE_GCC:
        pytest.fail("EHA_REQUIRE_GCC=1 but gcc is not installed (Debian package gcc: .ci/install-debian test)")
    return GCC is not None


def need_gcc() -> str:
    if not have_gcc():
        pytest.skip("gcc not installed (Debian package gcc): the C build cannot be built here")
    return GCC


PIL_CC = shutil.which(os.environ.get("PIL_CC", "arm-none-eabi-gcc"))
REQUIRE_PIL = os.environ.get("EHA_REQUIRE_PIL") == "1"
PIL_SOURCES = SOURCES + sorted((REPO / "firmware_c" / "pil").iterdir())


def need_pil() -> Path:
    """The Cortex-M4F image (make pil) and the emulator to run it. Without arm-none-eabi-gcc or
    qemu-system-arm the PIL tests skip and say which; where EHA_REQUIRE_PIL=1 (.ci/run) they
    fail instead. A missing or stale image is a failure that names the make target."""
    from hil.controller import pil

    missing = []
    if PIL_CC is None:
        missing.append("arm-none-eabi-gcc (Debian package gcc-arm-none-eabi)")
    if shutil.which(pil.QEMU) is None:
        missing.append(f"{pil.QEMU} (Debian package qemu-system-arm)")
    if missing:
        why = f"{' and '.join(missing)} not installed (.ci/install-debian test): the Cortex-M4F image cannot run here"
        if REQUIRE_PIL:
            pytest.fail(f"EHA_REQUIRE_PIL=1 but {why}")
        pytest.skip(why)
    image = pil.image_path()
    if not image.is_file():
        pytest.fail(f"{image}: the Cortex-M4F image is missing; run `{pil.MAKE_TARGET}`")
    newest = max(s.stat().st_mtime for s in PIL_SOURCES)
    if os.environ.get(pil.IMAGE_ENV) is None and image.stat().st_mtime < newest:
        pytest.fail(f"{image}: the Cortex-M4F image is older than its sources; run `{pil.MAKE_TARGET}`")
    return image


def need_build(path: Path, what: str) -> Path:
    need_gcc()
    if not path.is_file():
        pytest.fail(f"{path}: {what} is missing; run `{firmware_c.MAKE_TARGET}`")
    newest = max(s.stat().st_mtime for s in SOURCES)
    if os.environ.get(firmware_c.LIBRARY_ENV) is None and path.stat().st_mtime < newest:
        pytest.fail(f"{path}: {what} is older than its sources; run `{firmware_c.MAKE_TARGET}`")
    return path
