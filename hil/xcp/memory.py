"""The slave's one virtual address map, shared by every firmware build (docs/xcp.md#the-address-map).

An A2L names fixed addresses; a shared library's load address or a Python object has none,
so the slave exposes the firmware through a fixed map of its own:

    address -> (region, field, A2L data type, size)

Three kinds of region:

* measurement regions (read-only): the controller's outputs and state after a tick, read
  through the controller object of either build (firmware_py.controller.Controller or the C
  binding firmware_c.Controller: the same attributes), and the session's link counters;
* the calibration segment: its bytes come from one of two pages (hil.xcp.calibration): the
  reference page (the flash image, packed from the generated constants) and the working page
  (RAM);
* nothing else: an address outside every region is refused (ERR_ACCESS_DENIED).

Every value is little-endian (BYTE_ORDER MSB_LAST in the A2L), naturally aligned. A region's
bytes are made in one struct pack of all its fields (a snapshot), so a read or a DAQ sample
of several fields of one region is consistent: the slave takes it between ticks only.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Callable

# A2L data types: struct code and size
DTYPES = {"UBYTE": ("B", 1), "SBYTE": ("b", 1), "UWORD": ("H", 2), "SWORD": ("h", 2),
          "ULONG": ("I", 4), "SLONG": ("i", 4), "FLOAT32_IEEE": ("f", 4)}
# the range of each integer type (limits of a characteristic can never be wider)
INT_RANGES = {"UBYTE": (0, 255), "SBYTE": (-128, 127), "UWORD": (0, 65535), "SWORD": (-32768, 32767),
              "ULONG": (0, 0xFFFF_FFFF), "SLONG": (-(1 << 31), (1 << 31) - 1)}
FLOAT32_MAX = 3.4028234663852886e38


@dataclass(frozen=True)
class Compu:
    """How a raw value becomes a physical one: "identical", "linear" (phys = a raw + b) or
    "tab_verb" (a value table: raw -> text)."""

    name: str
    kind: str = "identical"
    unit: str = ""
    a: float = 1.0
    b: float = 0.0
    table: tuple[tuple[int, str], ...] = ()
    fmt: str = "%8.4"

    def raw_to_phys(self, raw: float) -> float:
        return self.a * raw + self.b if self.kind == "linear" else raw

    def phys_to_raw(self, phys: float) -> float:
        return (phys - self.b) / self.a if self.kind == "linear" else phys


IDENTICAL = Compu("CM_IDENTICAL")


@dataclass(frozen=True)
class Axis:
    """A fixed axis of a MAP or CUBOID (A2L AXIS_DESCR FIX_AXIS: FIX_AXIS_PAR_DIST offset,
    distance, count): the axis points are offset + i * distance."""

    name: str
    count: int
    offset: float
    distance: float
    unit: str = ""


@dataclass(frozen=True)
class Field:
    """One named value (or block of values) at a fixed offset in its region.

    kind: "MEASUREMENT" in a measurement region; "VALUE", "VAL_BLK", "MAP" or "CUBOID" in the
    calibration segment. `dims` (innermost first, the A2L order): the element count along each
    dimension (VAL_BLK: MATRIX_DIM; MAP/CUBOID: the axes' counts, which `axes` describe).
    `limits`: the physical lower and upper limit (A2L LOWER_LIMIT / UPPER_LIMIT), which a
    write to the working page must keep."""

    name: str
    offset: int
    dtype: str
    description: str
    kind: str = "MEASUREMENT"
    dims: tuple[int, ...] = (1,)
    compu: Compu = IDENTICAL
    limits: tuple[float, float] | None = None
    axes: tuple[Axis, ...] = ()
    # another name for bytes a field of the region already has (another conversion of them):
    # in the A2L, not in the region's layout
    alias: bool = False

    @property
    def count(self) -> int:
        n = 1
        for d in self.dims:
            n *= d
        return n

    @property
    def element_size(self) -> int:
        return DTYPES[self.dtype][1]

    @property
    def size(self) -> int:
        return self.count * self.element_size

    @property
    def phys_limits(self) -> tuple[float, float]:
        if self.limits is not None:
            return self.limits
        if self.dtype == "FLOAT32_IEEE":
            return (-FLOAT32_MAX, FLOAT32_MAX)
        lo, hi = INT_RANGES[self.dtype]
        a, b = self.compu.raw_to_phys(lo), self.compu.raw_to_phys(hi)
        return (min(a, b), max(a, b))


def layout(fields: list[Field]) -> struct.Struct:
    """The little-endian struct of a region: its fields in offset order, padding between."""
    parts, at = ["<"], 0
    for f in sorted((f for f in fields if not f.alias), key=lambda f: f.offset):
        if f.offset < at:
            raise ValueError(f"{f.name}: offset {f.offset:#x} overlaps the field before it (ends at {at:#x})")
        if f.offset % f.element_size:
            raise ValueError(f"{f.name}: offset {f.offset:#x} is not aligned to its {f.element_size}-byte type")
        if f.offset > at:
            parts.append(f"{f.offset - at}x")
        parts.append(f"{f.count}{DTYPES[f.dtype][0]}")
        at = f.offset + f.size
    return struct.Struct("".join(parts))


@dataclass
class Region:
    """A contiguous part of the map. A measurement region reads its values through `reader`
    (a function of the slave's target returning the flat tuple of all its fields' elements in
    offset order); the calibration segment is served by hil.xcp.calibration.Pages."""

    name: str
    base: int
    fields: list[Field]
    reader: Callable | None = None
    writable: bool = False  # the calibration segment: writes go to its working page
    live: bool = True       # read from the firmware (nothing to read before one is attached)
    packer: struct.Struct = field(init=False)

    def __post_init__(self) -> None:
        self.packer = layout(self.fields)
        self.by_name = {f.name: f for f in self.fields}

    @property
    def size(self) -> int:
        return self.packer.size

    @property
    def end(self) -> int:
        return self.base + self.size

    def contains(self, address: int, size: int) -> bool:
        return self.base <= address and address + size <= self.end

    def field_at(self, offset: int) -> Field | None:
        for f in self.fields:
            if not f.alias and f.offset <= offset < f.offset + f.size:
                return f
        return None

    def snapshot(self, target) -> bytes:
        return self.packer.pack(*self.reader(target))


class AddressMap:
    """The regions of the map, looked up by address."""

    def __init__(self, regions: list[Region]) -> None:
        self.regions = sorted(regions, key=lambda r: r.base)
        for a, b in zip(self.regions, self.regions[1:]):
            if a.end > b.base:
                raise ValueError(f"regions {a.name} and {b.name} overlap")
        self.by_name = {r.name: r for r in self.regions}

    def region(self, address: int, size: int) -> Region | None:
        """The region holding all `size` bytes at `address`; None: outside the map (the slave
        answers ERR_ACCESS_DENIED)."""
        for r in self.regions:
            if r.contains(address, size):
                return r
        return None

    def fields(self, kind: str | None = None):
        """(region, field) for every field of the map, in address order."""
        for r in self.regions:
            for f in sorted(r.fields, key=lambda f: f.offset):
                if kind is None or (f.kind == "MEASUREMENT") == (kind == "MEASUREMENT"):
                    yield r, f

    def address_of(self, name: str) -> int:
        for r, f in self.fields():
            if f.name == name:
                return r.base + f.offset
        raise KeyError(name)

    def field(self, name: str) -> Field:
        for _r, f in self.fields():
            if f.name == name:
                return f
        raise KeyError(name)
