"""Shared fixtures. Tests drive real things; nothing here mocks a part that runs here."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


from contract_snapshots import SNAPSHOTS, key_paths, required  # noqa: E402


@pytest.fixture
def json_keys_snapshot():
    """json_keys_snapshot(name, data): every key path recorded for `name` is still in `data`.
    New keys extend the contract and pass; a removed or renamed one fails, named."""
    import os

    def check(name: str, data) -> None:
        path = SNAPSHOTS / "json" / f"{name}.keys"
        have = key_paths(data)
        if os.environ.get("EHA_UPDATE_SNAPSHOTS") == "1":
            # recording adds the keys this run has; it never drops one (a key users rely on
            # goes only by editing the snapshot on purpose)
            path.parent.mkdir(parents=True, exist_ok=True)
            old = set(path.read_text(encoding="utf-8").split()) if path.exists() else set()
            path.write_text("\n".join(sorted(old | have)) + "\n", encoding="utf-8")
        recorded = set(path.read_text(encoding="utf-8").split())
        missing = sorted(required(recorded, have) - have)
        assert not missing, f"{path}: keys users rely on are gone: {missing}"
    return check


@pytest.fixture(scope="session")
def gcc() -> str:
    """The gcc that builds the C firmware (tests/c_build.py: skipped without it, failed instead
    where EHA_REQUIRE_GCC=1)."""
    from c_build import need_gcc
    return need_gcc()


@pytest.fixture(scope="session")
def c_library() -> Path:
    """The shared library the C binding loads (built by make c-lib, or $EHA_FIRMWARE_C_LIB)."""
    from c_build import need_build

    import firmware_c
    return need_build(firmware_c.library_path(), "the C build's shared library")


@pytest.fixture(scope="session")
def asan_replay() -> Path:
    """The replay program built under -fsanitize=address,undefined (make c-lib)."""
    from c_build import ASAN_REPLAY, need_build
    return need_build(ASAN_REPLAY, "the sanitizer build of the replay program")


@pytest.fixture(scope="session")
def pil_image() -> Path:
    """The Cortex-M4F image of the tick (make pil) with QEMU to run it (tests/c_build.py:
    skipped without them, failed instead where EHA_REQUIRE_PIL=1)."""
    from c_build import need_pil
    return need_pil()


@pytest.fixture
def browser(tmp_path):
    """Headless chromium over its DevTools pipe (tests/live_checks.py); skipped where it is
    missing, failed instead in CI (EHA_REQUIRE_BROWSER=1)."""
    from live_checks import REQUIRE_BROWSER, Browser, chromium_missing_reason

    reason = chromium_missing_reason()
    if reason:
        if REQUIRE_BROWSER:
            pytest.fail(f"EHA_REQUIRE_BROWSER=1 but {reason}")
        pytest.skip(reason)
    b = Browser(tmp_path / "chromium-profile")
    yield b
    b.close()
