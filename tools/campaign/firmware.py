"""The firmware each scenario runs: the gain table designed for its parameter set, built for
the run into the output directory, never by touching the committed constants.

* Python build: `eha gains`' generator (tools.firmware.gains.generate) for the set, written as a
  constants module `OUT/firmware/<label>/constants.py` and handed to the controller as data
  (tools.firmware.constcheck.load_constants, never imported or executed).
* C build (and its Cortex-M4F image, the "arm" build): its constants are compiled in
  (eha_controller.c includes eha_firmware.h), so a per-set table needs a per-set library: the
  header is rendered from the same constants (tools.firmware.export.render_header), put beside
  copies of the C sources in `OUT/firmware/<label>/c/` (a quoted include is looked up beside the source first, so the
  committed header must not be next to it), and the Makefile's own rule for the library is run
  on those paths (`make FW_SRC=... FW_LIB=...`: the same compiler and strict flags as
  `make c-lib`). The arm build's image is made the same way by `make pil`'s rule, in
  `OUT/firmware/<label>/arm/`: one image per designed parameter set, run on QEMU
  (hil.controller.pil).

"shipped" runs the committed firmware on purpose (a mismatch study): firmware_py.constants and
the library `make c-lib` built. A path runs a constants module given by the file (a test-only
module, another design), in either build.

What travels to a worker is a `FirmwareRef` of plain data (paths); a worker loads it once.
"""

from __future__ import annotations

import functools
import hashlib
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from eha_common.fileio import write_text_atomic
from hil.controller.session import FirmwareBuildError
from tools.campaign.spec import Campaign

REPO = Path(__file__).resolve().parents[2]
C_SOURCES = ("eha_controller.c", "eha_controller.h")


@dataclass(frozen=True)
class FirmwareRef:
    build: str                 # "py", "c" or "arm"
    label: str                 # the directory under OUT/firmware/ ("shipped" for the committed one)
    constants: str | None      # a constants module's path; None: the committed firmware_py.constants
    library: str | None        # the C build's shared library or the arm build's image; None for py


def _label(params: str, constants: str) -> str:
    if constants == "shipped":
        return "shipped"
    if constants == "designed":
        stem = Path(params).stem if params.endswith(".toml") else params
        tag = hashlib.sha256(params.encode()).hexdigest()[:6]
        return f"designed-{re.sub(r'[^A-Za-z0-9_.-]', '_', stem)}-{tag}"
    digest = hashlib.sha256(Path(constants).read_bytes()).hexdigest()[:8]
    return f"file-{Path(constants).stem}-{digest}"


def _write_if_changed(path: Path, text: str) -> None:
    if not path.is_file() or path.read_text(encoding="utf-8") != text:
        write_text_atomic(path, text)


def _build_library(constants_path: str | None, cdir: Path, progress) -> Path:
    """The C library of a constants module (None: the committed one) in `cdir`, by the Makefile's rule."""
    from firmware_py import constants as committed
    from tools.firmware.constcheck import load_constants
    from tools.firmware.export import FIRMWARE_C_DIR, HEADER_NAME, render_header

    make = shutil.which("make")
    if make is None or not (REPO / "Makefile").is_file():
        raise FirmwareBuildError("--firmware c with a designed gain table: needs make and the checkout's Makefile "
                                 "to build the per-set library")
    cdir.mkdir(parents=True, exist_ok=True)
    for name in C_SOURCES:
        _write_if_changed(cdir / name, (FIRMWARE_C_DIR / name).read_text(encoding="utf-8"))
    consts = committed if constants_path is None else load_constants(constants_path)
    _write_if_changed(cdir / HEADER_NAME, render_header(consts))
    lib = cdir / "libeha_fw.so"
    deps = " ".join(str(cdir / n) for n in (*C_SOURCES, HEADER_NAME))
    cmd = [make, "-s", "-C", str(REPO), f"FW_SRC={cdir / 'eha_controller.c'}", f"FW_DEPS={deps}",
           f"FW_LIB={lib}", str(lib)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0 or not lib.is_file():
        raise FirmwareBuildError(f"C build of {cdir}: make failed ({r.returncode}): {(r.stderr or r.stdout)[-400:]}")
    progress(f"[campaign] C library {lib}")
    return lib


def build_image(cdir: Path, header: str, progress=print) -> Path:
    """The Cortex-M4F image (make pil's rule) of the C sources with `header` as its generated
    eha_firmware.h, in `cdir`; kept when already current."""
    from tools.firmware.export import FIRMWARE_C_DIR, HEADER_NAME

    make = shutil.which("make")
    if make is None or not (REPO / "Makefile").is_file():
        raise FirmwareBuildError("--firmware arm with a designed gain table: needs make and the checkout's Makefile "
                                 "to build the per-set image")
    if shutil.which("arm-none-eabi-gcc") is None:
        raise FirmwareBuildError("--firmware arm: arm-none-eabi-gcc not installed (Debian package gcc-arm-none-eabi: "
                                 ".ci/install-debian test)")
    cdir.mkdir(parents=True, exist_ok=True)
    for name in C_SOURCES:
        _write_if_changed(cdir / name, (FIRMWARE_C_DIR / name).read_text(encoding="utf-8"))
    _write_if_changed(cdir / HEADER_NAME, header)
    image = cdir / "eha_pil.bin"
    deps = " ".join(str(cdir / n) for n in (*C_SOURCES, HEADER_NAME))
    cmd = [make, "-s", "-C", str(REPO), f"FW_SRC={cdir / 'eha_controller.c'}", f"FW_DEPS={deps}",
           f"PIL_ELF={cdir / 'eha_pil.elf'}", f"PIL_IMAGE={image}", str(image)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0 or not image.is_file():
        raise FirmwareBuildError(f"PIL image of {cdir}: make failed ({r.returncode}): {(r.stderr or r.stdout)[-400:]}")
    progress(f"[campaign] PIL image {image}")
    return image


def _build_image_of(constants_path: str | None, cdir: Path, progress) -> Path:
    from firmware_py import constants as committed
    from tools.firmware.constcheck import load_constants
    from tools.firmware.export import render_header

    consts = committed if constants_path is None else load_constants(constants_path)
    return build_image(cdir, render_header(consts), progress)


def prepare(campaign: Campaign, out: Path, progress=print) -> dict[tuple[str, str, str], FirmwareRef]:
    """One FirmwareRef per (params, firmware_constants, build) the scenarios use; generated
    tables and libraries go under OUT/firmware/ (kept when already current: a resume reuses them)."""
    from tools.firmware.gains import generate

    refs: dict[tuple[str, str, str], FirmwareRef] = {}
    modules: dict[tuple[str, str], str | None] = {}
    for sc in campaign.scenarios:
        key = (sc.params if sc.firmware_constants == "designed" else "", sc.firmware_constants, sc.firmware)
        if key in refs:
            continue
        mkey = key[:2]
        label = _label(sc.params, sc.firmware_constants)
        if mkey not in modules:
            if sc.firmware_constants == "shipped":
                modules[mkey] = None
            elif sc.firmware_constants == "designed":
                progress(f"[campaign] designing the gain table for {sc.params}")
                path = out / "firmware" / label / "constants.py"
                path.parent.mkdir(parents=True, exist_ok=True)
                _write_if_changed(path, generate(sc.params).text)
                modules[mkey] = str(path)
            else:
                modules[mkey] = sc.firmware_constants
        constants = modules[mkey]
        library = None
        if sc.firmware == "c":
            if constants is None:
                import firmware_c

                library = str(firmware_c.library_path())
                if not Path(library).is_file():
                    raise FirmwareBuildError(f"firmware c: {library} is not there; run `make c-lib`")
            else:
                library = str(_build_library(constants, out / "firmware" / label / "c", progress))
        elif sc.firmware == "arm":
            if constants is None:
                from hil.controller import pil

                library = str(pil.image_path())
                if not Path(library).is_file():
                    raise FirmwareBuildError(f"firmware arm: {library} is not there; run `make pil`")
            else:
                library = str(_build_image_of(constants, out / "firmware" / label / "arm", progress))
        refs[key] = FirmwareRef(sc.firmware, label, constants, library)
    return refs


def ref_for(refs: dict, sc) -> FirmwareRef:
    return refs[(sc.params if sc.firmware_constants == "designed" else "", sc.firmware_constants, sc.firmware)]


@functools.lru_cache(maxsize=32)
def _constants(path: str | None):
    if path is None:
        from firmware_py import constants

        return constants
    from tools.firmware.constcheck import load_constants

    return load_constants(path)


def controller(ref: FirmwareRef, policy: int):
    """A fresh controller of `ref` (in whatever process runs the scenario)."""
    if ref.build == "py":
        from firmware_py.controller import Controller

        return Controller(policy=policy, constants=_constants(ref.constants))
    if ref.build == "arm":
        from hil.controller.pil import PilController, PilError, PilLinkError

        try:
            return PilController(policy=policy, image=Path(ref.library))
        except (PilError, PilLinkError) as exc:
            raise FirmwareBuildError(f"firmware arm: {exc}") from None
    import firmware_c

    try:
        return firmware_c.Controller(policy=policy, library=Path(ref.library))
    except firmware_c.LibraryMissingError as exc:
        raise FirmwareBuildError(f"firmware c: {exc}") from None


def constants_of(ref: FirmwareRef):
    """The constants module the controller of `ref` runs on (the C library is built from it)."""
    return _constants(ref.constants)
