"""The project's install step for Debian packages (.ci/install-debian, its lists in .ci/debian/)
and CI's promise that what it installs is used: each case runs the real script or a real
pytest in a fresh process. Nothing here installs: the cases hold only packages that are
installed already, or one that does not exist where the script cannot install."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / ".ci" / "install-debian"
NOT_A_PACKAGE = "eha-hil-no-such-package"


def _copy_with_lists(root: Path, lists: dict[str, str]) -> Path:
    """The script beside lists of our own, in a folder any user can read."""
    (root / "debian").mkdir(parents=True)
    shutil.copy2(SCRIPT, root / "install-debian")
    for name, text in lists.items():
        (root / "debian" / name).write_text(text, encoding="utf-8")
    for p in (root, root / "debian"):
        p.chmod(0o755)
    return root / "install-debian"


def _run(argv: list[str], **kw) -> subprocess.CompletedProcess:
    return subprocess.run(argv, capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL, **kw)


def test_every_target_the_makefile_and_ci_install_has_its_list():
    targets = {"test", "c-check"}
    assert "install-debian test" in (REPO / ".ci" / "run").read_text(encoding="utf-8")
    assert "debian-c-check" in (REPO / "Makefile").read_text(encoding="utf-8")
    assert targets <= {p.name for p in (REPO / ".ci" / "debian").iterdir()}
    assert "cppcheck" in (REPO / ".ci" / "debian" / "c-check").read_text(encoding="utf-8").split()
    for pkg in ("gcc-arm-none-eabi", "qemu-system-arm", "clang-19", "libclang-rt-19-dev", "llvm-19"):
        assert pkg in (REPO / ".ci" / "debian" / "c-check").read_text(encoding="utf-8").split(), pkg
    for pkg in ("gcc-arm-none-eabi", "qemu-system-arm"):
        assert pkg in (REPO / ".ci" / "debian" / "test").read_text(encoding="utf-8").split(), pkg
    assert "EHA_REQUIRE_PIL=1" in (REPO / ".ci" / "run").read_text(encoding="utf-8")


def test_an_unknown_target_is_refused_with_the_known_ones():
    r = _run([str(SCRIPT), "no-such-target"])
    assert r.returncode == 2
    assert "no-such-target" in r.stderr and "c-check" in r.stderr and "test" in r.stderr


def test_what_is_installed_is_not_installed_again():
    with tempfile.TemporaryDirectory() as d:
        script = _copy_with_lists(Path(d), {"base": "bash   # the shell\n# a comment line\ndpkg\nbash\n"})
        r = _run([str(script), "base"])
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "install-debian base: nothing to install (installed: bash dpkg)"


def test_where_it_cannot_install_it_names_what_is_missing_and_fails():
    with tempfile.TemporaryDirectory() as d:
        script = _copy_with_lists(Path(d), {"x": f"bash\n{NOT_A_PACKAGE}\n"})
        argv = [str(script), "x"]
        if os.geteuid() == 0:
            # as a user with no rights, as a developer's machine without sudo would be
            argv = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", *argv]
        r = _run(argv, env=dict(os.environ, HOME=d))
    assert r.returncode == 1, r.stdout + r.stderr
    assert NOT_A_PACKAGE in r.stderr and "bash" not in r.stderr.replace("install-debian x", "")


@pytest.mark.parametrize("required", [False, True])
def test_ci_fails_the_c_tests_where_gcc_is_missing_instead_of_skipping_them(required, tmp_path):
    env = dict(os.environ, CC_FW="eha-no-such-gcc")
    env.pop("EHA_REQUIRE_GCC", None)
    if required:
        env["EHA_REQUIRE_GCC"] = "1"
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rs",
                        "tests/tools/firmware/test_fw_export.py::test_header_compiles_with_gcc_c99_wall_werror"],
                       cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    if required:
        assert r.returncode == 1 and "EHA_REQUIRE_GCC=1 but gcc is not installed" in r.stdout, r.stdout
    else:
        assert r.returncode == 0 and "1 skipped" in r.stdout and "gcc not installed" in r.stdout, r.stdout


@pytest.mark.parametrize("required", [False, True])
def test_ci_fails_the_pil_tests_where_the_arm_toolchain_is_missing_instead_of_skipping_them(required):
    env = dict(os.environ, PIL_CC="eha-no-such-arm-gcc")
    env.pop("EHA_REQUIRE_PIL", None)
    if required:
        env["EHA_REQUIRE_PIL"] = "1"
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rs",
                        "tests/firmware_c/test_pil.py::test_the_image_names_the_constants_it_was_built_from_and_its_hash"],
                       cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    if required:
        assert r.returncode == 1 and "EHA_REQUIRE_PIL=1 but arm-none-eabi-gcc" in r.stdout, r.stdout
    else:
        assert r.returncode == 0 and "1 skipped" in r.stdout and "gcc-arm-none-eabi" in r.stdout, r.stdout
