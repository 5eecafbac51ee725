"""End-to-end protection of every frame: AUTOSAR E2E profile 1, variant 1A.

- byte 0 is the CRC-8, byte 1 bits 0..3 the alive counter (the `<MSG>_CRC` and
  `<MSG>_Counter` signals of the DBC);
- CRC-8 with the SAE J1850 polynomial 0x1D, MSB first, **register initial value 0x00 and
  final XOR 0x00**. That is what profile 1 gets from `Crc_CalculateCRC8` when it chains the
  calls with start value 0xFF and XORs the result with 0xFF: the library's internal XOR 0xFF
  cancels (the bare SAE J1850 CRC, init 0xFF / XOR 0xFF, check 0x4B, is *not* what profile 1
  sends). In the RevEng catalogue these parameters are CRC-8/GSM-A, check value 0x37;
- bytes covered, in order: the message's 16-bit data ID (DBC attribute `E2EDataID`, low byte
  then high byte: profile 1 `E2E_P01_DATAID_BOTH`; the ID is never sent, so a frame routed
  to the wrong id fails the CRC), then payload bytes 1..7 (everything but the CRC byte);
- the alive counter counts 0, 1, ..., 14, 0, ... (profile 1: 15 is never sent; a received
  15 is a counter error).

The receiver side: `E2EChecker` (per message) classifies each frame's counter like the
profile 1 check (OK, OK_SOME_LOST, REPEATED, WRONG_SEQUENCE) and times data out as stale.
Time is whatever the caller counts in (control ticks in lockstep, seconds in real time).
"""

from __future__ import annotations

import enum

COUNTER_MODULO = 15  # profile 1: 0..14, 15 is never sent
COUNTER_NONE = 15  # value of CmdEcho before any command was applied

CRC8_POLY = 0x1D
CRC8_INIT = 0x00
CRC8_XOR_OUT = 0x00


def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        reg = byte
        for _ in range(8):
            reg = ((reg << 1) ^ poly) & 0xFF if reg & 0x80 else (reg << 1) & 0xFF
        table.append(reg)
    return tuple(table)


_CRC8_TABLE = _crc8_table(CRC8_POLY)


def crc8(data: bytes | bytearray, init: int = CRC8_INIT, xor_out: int = CRC8_XOR_OUT) -> int:
    """CRC-8, polynomial 0x1D, MSB first (no reflection)."""
    reg = init
    table = _CRC8_TABLE
    for byte in data:
        reg = table[reg ^ byte]
    return reg ^ xor_out


def e2e_crc(data_id: int, frame: bytes | bytearray) -> int:
    """Profile 1 CRC of an 8-byte frame: data ID low byte, high byte, then bytes 1..7."""
    table = _CRC8_TABLE
    reg = table[CRC8_INIT ^ (data_id & 0xFF)]
    reg = table[reg ^ (data_id >> 8)]
    for i in range(1, len(frame)):
        reg = table[reg ^ frame[i]]
    return reg ^ CRC8_XOR_OUT


class AliveCounters:
    """Sender-side alive counters, one per message (0..14, wrapping)."""

    def __init__(self) -> None:
        self._next: dict[str, int] = {}

    def next(self, name: str) -> int:
        value = self._next.get(name, 0)
        self._next[name] = (value + 1) % COUNTER_MODULO
        return value


class E2EStatus(enum.IntEnum):
    """Result of one check (names after AUTOSAR E2E_P01CheckStatusType)."""

    OK = 0
    OK_SOME_LOST = 1  # 1 < delta <= max_delta: frames lost but within tolerance
    INITIAL = 2  # first frame after start or after a sequence error
    REPEATED = 3  # same counter as the last frame: duplicate or frozen sender
    WRONG_SEQUENCE = 4  # delta > max_delta: too many frames lost
    WRONG_CRC = 5
    NO_NEW_DATA = 6  # timeout: nothing valid within the timeout


class E2EChecker:
    """Receiver-side check of one message: counter sequence and freshness.

    `check(counter, now)` is called for frames whose CRC passed (the codec checks the CRC;
    call `crc_failed(now)` for one that did not). Data is fresh while the last accepted frame
    is no older than `timeout` (same time unit as `now`)."""

    def __init__(self, name: str, *, timeout: float, max_delta_counter: int = 1) -> None:
        if not 1 <= max_delta_counter < COUNTER_MODULO:
            raise ValueError(f"max_delta_counter must be 1..{COUNTER_MODULO - 1}")
        self.name = name
        self.timeout = timeout
        self.max_delta_counter = max_delta_counter
        self.last_counter: int | None = None
        self.last_ok_time: float | None = None
        self.last_status = E2EStatus.NO_NEW_DATA
        self.errors = 0  # REPEATED, WRONG_SEQUENCE, WRONG_CRC
        self.lost = 0  # frames skipped by the counter (estimate)

    def check(self, counter: int, now: float) -> E2EStatus:
        if self.last_counter is None:
            status = E2EStatus.INITIAL
        else:
            delta = (counter - self.last_counter) % COUNTER_MODULO
            if delta == 0:
                status = E2EStatus.REPEATED
            elif delta == 1:
                status = E2EStatus.OK
            elif delta <= self.max_delta_counter:
                status = E2EStatus.OK_SOME_LOST
                self.lost += delta - 1
            else:
                status = E2EStatus.WRONG_SEQUENCE
        if status in (E2EStatus.REPEATED, E2EStatus.WRONG_SEQUENCE):
            self.errors += 1
        if status != E2EStatus.REPEATED:
            # a wrong sequence resynchronises on the new counter (profile 1 does the same
            # after SyncCounter frames; here the data is rejected once and the next in-sequence
            # frame is accepted again)
            self.last_counter = counter
        if status in (E2EStatus.OK, E2EStatus.OK_SOME_LOST, E2EStatus.INITIAL):
            self.last_ok_time = now
        self.last_status = status
        return status

    def crc_failed(self, now: float) -> E2EStatus:
        self.errors += 1
        self.last_status = E2EStatus.WRONG_CRC
        return E2EStatus.WRONG_CRC

    def fresh(self, now: float) -> bool:
        return self.last_ok_time is not None and now - self.last_ok_time <= self.timeout

    def reset(self) -> None:
        self.last_counter = None
        self.last_ok_time = None
        self.last_status = E2EStatus.NO_NEW_DATA


def accepted(status: E2EStatus) -> bool:
    """Whether the data of a frame with this status may be used."""
    return status in (E2EStatus.OK, E2EStatus.OK_SOME_LOST, E2EStatus.INITIAL)
