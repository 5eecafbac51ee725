"""The calibration segment's two pages and the checks a write must pass (docs/xcp.md#calibration).

    pages = Pages(segment_region, reference_bytes, rules=EHA_RULES)
    pages.attach(controller)               # the firmware it calibrates (either build)
    code = pages.write(address, data)      # 0, or the XCP error code of the refusal
    pages.read(address, size)              # from the page the XCP master accesses

Page 0 is the reference page (the flash image: packed from the generated constants, never
written); page 1 the working page (RAM, a copy of the reference at start). The master selects
which page it reads and writes (SET_CAL_PAGE mode XCP) and which page the firmware reads
(mode ECU), independently. The segment is the firmware's calibration structure byte for byte
(firmware_py.calibration, C eha_cal_t): the firmware reads the working page as that structure,
through the controller's set_calibration (the binding).

A write (DOWNLOAD) is checked in this order, and refused with the first code that applies:

    ERR_ACCESS_DENIED    outside the segment, or not whole elements of one characteristic
    ERR_WRITE_PROTECTED  the master's page is the reference page, or the firmware attached
                         reads no working page (binding.writable: the emulated target image)
    ERR_OUT_OF_RANGE     an element outside the characteristic's limits (or NaN)
    ERR_GENERIC          the whole set with this write breaks a rule between characteristics
                         (e.g. charge < discharge < over-voltage cut), or the firmware's own
                         check of the structure refuses it

A refused write changes nothing. The slave serves commands between ticks only (the session
holds the slave's lock through a tick), so a write that passes is checked as a whole set at
the tick boundary where it takes effect: when the firmware reads the working page, it reads
the new set from the next tick on.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Callable

from hil.xcp import protocol as p
from hil.xcp.memory import DTYPES, Field, Region

REFERENCE_PAGE = 0
WORKING_PAGE = 1
PAGES = (REFERENCE_PAGE, WORKING_PAGE)
SEGMENT = 0


class Binding:
    """How the working page reaches the firmware (see the module text): the controller the
    slave measures, when it has set_calibration (firmware_py and firmware_c: their calibration
    structure), gets the working page's bytes whenever the firmware is to read it; a controller
    without one (the Cortex-M4F image on the emulator, whose RAM the host does not write) reads
    its reference page only, and every write is refused while it is attached."""

    def __init__(self, names=()) -> None:
        self.names = frozenset(names)
        self.controller = None

    def _settable(self) -> bool:
        return self.controller is None or hasattr(self.controller, "set_calibration")

    @property
    def writable(self) -> frozenset[str]:
        """The characteristics the firmware reads from the page it is given."""
        return self.names if self._settable() else frozenset()

    @property
    def reads_working_page(self) -> bool:
        """Whether the firmware can be switched to the working page (SET_CAL_PAGE mode ECU)."""
        return self._settable()

    def commit(self, page: bytes | bytearray) -> int:
        """The firmware reads `page` (the working page's bytes) from the next tick on: 0, or -1
        when it refuses the set (its own check, firmware_py.calibration.check / eha_set_cal)."""
        if self.controller is None:
            return 0
        return self.controller.set_calibration(bytes(page))

    def use_reference(self) -> None:
        """The firmware reads its reference page from the next tick on."""
        if self.controller is not None and self._settable():
            self.controller.set_calibration(None)


@dataclass(frozen=True)
class Rule:
    """A condition between characteristics that every page must keep (physical values)."""

    text: str
    check: Callable[[dict[str, tuple]], bool]


class Pages:
    """The two pages of the calibration segment (`region`), with the checks of a write."""

    def __init__(self, region: Region, reference: bytes, binding: Binding | None = None,
                 rules: tuple[Rule, ...] = ()) -> None:
        if len(reference) != region.size:
            raise ValueError(f"reference page of {len(reference)} bytes for a {region.size}-byte segment")
        self.region = region
        self.binding = binding if binding is not None else Binding(f.name for f in region.fields)
        self.rules = rules
        self.pages = {REFERENCE_PAGE: bytes(reference), WORKING_PAGE: bytearray(reference)}
        self.xcp_page = REFERENCE_PAGE   # the page the master reads and writes
        self.ecu_page = REFERENCE_PAGE   # the page the firmware reads
        self.last_refusal = ""           # the reason of the last refused write (GET_ID type 0x81)
        self.writes = 0                  # accepted writes
        broken = self.broken_rules(self.pages[REFERENCE_PAGE])
        if broken:
            raise ValueError(f"the reference page breaks: {'; '.join(broken)}")

    # -- values ---------------------------------------------------------------------------------
    def values(self, page: bytes | bytearray, f: Field) -> tuple:
        """The physical elements of characteristic `f` on `page`."""
        code = DTYPES[f.dtype][0]
        raw = struct.unpack_from(f"<{f.count}{code}", page, f.offset)
        return tuple(f.compu.raw_to_phys(v) for v in raw)

    def all_values(self, page: bytes | bytearray) -> dict[str, tuple]:
        return {f.name: self.values(page, f) for f in self.region.fields}

    def broken_rules(self, page: bytes | bytearray) -> list[str]:
        vals = self.all_values(page)
        return [r.text for r in self.rules if not r.check(vals)]

    # -- access ---------------------------------------------------------------------------------
    def read(self, address: int, size: int) -> bytes:
        o = address - self.region.base
        return bytes(self.pages[self.xcp_page][o:o + size])

    def _refuse(self, code: int, reason: str) -> int:
        self.last_refusal = f"{p.ERROR_NAMES[code]}: {reason}"
        return code

    def write(self, address: int, data: bytes) -> int:
        """Write `data` at `address` on the master's page; 0 or the error code (nothing changed)."""
        r = self.region
        n = len(data)
        if not r.contains(address, n) or n == 0:
            return self._refuse(p.ERR_ACCESS_DENIED, f"{n} bytes at {address:#010x} are not within the calibration "
                                                     f"segment {r.base:#010x}..{r.end:#010x}")
        o = address - r.base
        f = r.field_at(o)
        if f is None or (o - f.offset) % f.element_size or n % f.element_size or o + n > f.offset + f.size:
            return self._refuse(p.ERR_ACCESS_DENIED, f"{n} bytes at {address:#010x} are not whole elements of one "
                                                     f"characteristic")
        if self.xcp_page == REFERENCE_PAGE:
            return self._refuse(p.ERR_WRITE_PROTECTED, "the master's page is the reference page (flash); "
                                                       "SET_CAL_PAGE mode XCP page 1 first")
        if f.name not in self.binding.writable:
            return self._refuse(p.ERR_WRITE_PROTECTED, f"{f.name}: this firmware build reads it as a constant, "
                                                       f"not from a working page")
        code = DTYPES[f.dtype][0]
        raw = struct.unpack(f"<{n // f.element_size}{code}", bytes(data))
        lo, hi = f.phys_limits
        for i, v in enumerate(raw):
            phys = f.compu.raw_to_phys(v)
            if not (math.isfinite(phys) and lo <= phys <= hi):
                at = (o - f.offset) // f.element_size + i
                return self._refuse(p.ERR_OUT_OF_RANGE, f"{f.name}[{at}] = {phys:g} is outside its limits "
                                                        f"{lo:g}..{hi:g} {f.compu.unit}".rstrip())
        page = self.pages[WORKING_PAGE]
        candidate = bytearray(page)
        candidate[o:o + n] = data
        broken = self.broken_rules(candidate)
        if broken:
            return self._refuse(p.ERR_GENERIC, f"{f.name}: the set would break {'; '.join(broken)}")
        if self.ecu_page == WORKING_PAGE and self.binding.commit(candidate) != 0:
            return self._refuse(p.ERR_GENERIC, f"{f.name}: the firmware refused the set (its own check of the "
                                               f"calibration structure)")
        page[o:o + n] = data
        self.writes += 1
        return 0

    def attach(self, controller) -> None:
        """The firmware the pages calibrate from now on: it reads the page the master selected
        for the ECU (the working page, where the binding lets it)."""
        self.binding.controller = controller
        if self.ecu_page == WORKING_PAGE:
            if not self.binding.reads_working_page or self.binding.commit(self.pages[WORKING_PAGE]) != 0:
                self.ecu_page = REFERENCE_PAGE

    def set_page(self, mode: int, segment: int, page: int) -> int:
        if segment != SEGMENT and not mode & p.CAL_PAGE_ALL:
            return self._refuse(p.ERR_SEGMENT_NOT_VALID, f"segment {segment}: the map has segment {SEGMENT} only")
        if page not in PAGES:
            return self._refuse(p.ERR_PAGE_NOT_VALID, f"page {page}: the segment has pages 0 (reference) and 1 "
                                                      f"(working)")
        if not mode & (p.CAL_PAGE_ECU | p.CAL_PAGE_XCP) or mode & ~(p.CAL_PAGE_ECU | p.CAL_PAGE_XCP | p.CAL_PAGE_ALL):
            return self._refuse(p.ERR_MODE_NOT_VALID, f"mode {mode:#04x}: expected ECU 0x01 and/or XCP 0x02 "
                                                      f"(0x80: all segments)")
        if mode & p.CAL_PAGE_ECU and page == WORKING_PAGE and not self.binding.reads_working_page:
            return self._refuse(p.ERR_PAGE_NOT_VALID, "this firmware build reads its calibration as constants: "
                                                      "it cannot run on the working page")
        if mode & p.CAL_PAGE_ECU and page != self.ecu_page:
            if page == WORKING_PAGE:
                if self.binding.commit(self.pages[WORKING_PAGE]) != 0:
                    return self._refuse(p.ERR_GENERIC, "the firmware refused the working page (its own check of "
                                                       "the calibration structure)")
            else:
                self.binding.use_reference()
            self.ecu_page = page
        if mode & p.CAL_PAGE_XCP:
            self.xcp_page = page
        return 0

    def get_page(self, mode: int, segment: int) -> tuple[int, int]:
        """(error code, page)."""
        if segment != SEGMENT:
            return self._refuse(p.ERR_SEGMENT_NOT_VALID, f"segment {segment}"), 0
        if mode == p.CAL_PAGE_ECU:
            return 0, self.ecu_page
        if mode == p.CAL_PAGE_XCP:
            return 0, self.xcp_page
        return self._refuse(p.ERR_MODE_NOT_VALID, f"mode {mode:#04x}: expected 0x01 (ECU) or 0x02 (XCP)"), 0

    def copy_page(self, src_segment: int, src_page: int, dst_segment: int, dst_page: int) -> int:
        if src_segment != SEGMENT or dst_segment != SEGMENT:
            return self._refuse(p.ERR_SEGMENT_NOT_VALID, f"segments {src_segment} -> {dst_segment}")
        if src_page not in PAGES or dst_page not in PAGES:
            return self._refuse(p.ERR_PAGE_NOT_VALID, f"pages {src_page} -> {dst_page}")
        if dst_page == REFERENCE_PAGE:
            return self._refuse(p.ERR_WRITE_PROTECTED, "the reference page (flash) is never written")
        if src_page == dst_page:
            return 0
        if self.ecu_page == WORKING_PAGE and self.binding.commit(self.pages[src_page]) != 0:
            return self._refuse(p.ERR_GENERIC, "the firmware refused the copied page")
        self.pages[WORKING_PAGE][:] = self.pages[src_page]
        return 0
