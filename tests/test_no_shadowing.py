"""The test folders must not shadow the packages they test: pytest's prepend import mode puts
a test folder's parent on sys.path, so tests/hil/__init__.py would make `import hil` load the
test folder instead of the real package."""

from pathlib import Path

import firmware_py
import hil
import plant_sim
import tools

REPO = Path(__file__).resolve().parents[1]


def test_packages_resolve_to_the_sources_not_the_test_folders():
    for pkg in (firmware_py, plant_sim, hil, tools):
        assert Path(pkg.__file__).resolve().parent == REPO / pkg.__name__


def test_no_test_folder_is_a_package():
    assert sorted(str(p.relative_to(REPO)) for p in (REPO / "tests").rglob("__init__.py")) == []
