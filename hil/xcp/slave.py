"""The XCP slave's protocol layer (ASAM MCD-1 XCP V1.1 part 2), standard library only.

    slave = XcpSlave(amap, pages, a2l_name="eha", a2l_hash="...")
    slave.attach(controller, session)          # the firmware it measures (either build)
    response = slave.command(packet)           # one CTO from the master -> its response, or None
    slave.begin_tick(); ...tick...; slave.end_tick(k, timestamp_us)   # the session, per tick
    slave.queue.pop(timeout)                   # the DTOs the transport sends between ticks

Transport independent: hil.xcp.tcp frames the packets for XCP on TCP, hil.xcp.can for XCP on
CAN (MAX_CTO = MAX_DTO = 8, DAQ on the 10 ms event only). The slave's `lock` is
held by the session for the whole of a tick (begin_tick .. end_tick) and by the transport for
each command, so a command never runs inside a tick: an UPLOAD reads the state after a tick,
and a calibration write takes effect at a tick boundary (hil.xcp.calibration).

DAQ (dynamic configuration, absolute ODT numbers as 1-byte PIDs, 4-byte timestamps in us in
the first ODT of a list when its mode asks for them): at the end of each tick, the lists
running on event 0 (the 1 ms tick) are sampled, and every 10th tick (k % 10 == 0, with the
EHA_STATUS frame) the lists on event 1 (10 ms). A sample's ODTs are all taken from one
snapshot of each region they read, so they are consistent over the event. A sample goes into
the DTO queue whole or not at all: in lockstep the session waits for room (lossless); in real
time a full queue drops the sample and counts it (`XcpDaqOverruns`, the session record).

Identification (GET_ID, the text uploaded from the MTA): type 0 the slave's name, type 1 the
A2L file name without path and extension, type 0x80 the SHA-256 (hex) of the A2L text this
slave's map generates, type 0x81 the reason of the last refused calibration write.
"""

from __future__ import annotations

import hashlib
import struct
import threading
from dataclasses import dataclass, field

from hil.xcp import protocol as p
from hil.xcp.calibration import Pages
from hil.xcp.dtoqueue import DtoQueue
from hil.xcp.memory import AddressMap, Region

MAX_CTO = 255
MAX_DTO = 256
MAX_ODT_ENTRY_SIZE = 248          # GET_DAQ_RESOLUTION_INFO: the largest single ODT entry
MAX_DAQ = 16                      # dynamic DAQ lists at most
MAX_ODT_ENTRIES_TOTAL = 1024      # all ODT entries of all lists (the slave's DAQ memory)
TIMESTAMP_BYTES = 4
TEXT_BASE = 0x00FF_0000           # the MTA of an identification or event-name text (GET_ID, GET_DAQ_EVENT_INFO)
ID_TYPE_ASCII = 0
ID_TYPE_A2L_NAME = 1
ID_TYPE_A2L_SHA256 = 0x80
ID_TYPE_LAST_REFUSAL = 0x81
DEFAULT_QUEUE_DTOS = 8192         # the DTO queue: 8 s of a 1 ms list of one ODT
LOSSLESS_WAIT_S = 2.0             # lockstep: the longest wait for room in the queue


@dataclass(frozen=True)
class EventChannel:
    number: int
    name: str
    cycle_ms: int
    priority: int


EVENTS = (EventChannel(0, "tick_1ms", 1, 1), EventChannel(1, "tick_10ms", 10, 0))
SLOW_EVENT_EVERY = 10


@dataclass
class Entry:
    address: int = 0
    size: int = 0
    region: Region | None = None
    offset: int = 0


@dataclass
class DaqList:
    odts: list[list[Entry]] = field(default_factory=list)
    mode: int = 0
    event: int = 0
    prescaler: int = 1
    priority: int = 0
    selected: bool = False
    running: bool = False
    first_pid: int = 0
    countdown: int = 0


@dataclass
class XcpStats:
    tick: int = 0             # the last tick sampled
    samples: int = 0          # DAQ samples queued
    overruns: int = 0         # samples dropped (queue full)
    lossless_waits: int = 0   # lockstep: samples that waited for room
    commands: int = 0
    refusals: int = 0         # commands answered with an error packet

    def to_dict(self) -> dict:
        return dict(self.__dict__)


class XcpSlave:
    """The slave: the address map, the calibration pages, the DAQ lists, the MTA."""

    def __init__(self, amap: AddressMap, pages: Pages, *, a2l_name: str = "eha", a2l_hash: str = "",
                 name: str = "eha-hil XCP slave", queue_dtos: int = DEFAULT_QUEUE_DTOS, max_cto: int = MAX_CTO,
                 max_dto: int = MAX_DTO, daq_events: frozenset[int] | None = None) -> None:
        """`max_cto`, `max_dto`: the transport's packet sizes (8 on CAN); `daq_events`: the
        event numbers a DAQ list may use on this transport (None: all of EVENTS; XCP on CAN
        takes the 10 ms event only, hil.xcp.can)."""
        self.amap = amap
        self.pages = pages
        self.a2l_name = a2l_name
        self.a2l_hash = a2l_hash
        self.name = name
        self.max_cto = int(max_cto)
        self.max_dto = int(max_dto)
        # the largest ODT entry: what one DTO holds after its PID, at most MAX_ODT_ENTRY_SIZE
        self.max_odt_entry_size = min(MAX_ODT_ENTRY_SIZE, self.max_dto - 1)
        self.daq_events = frozenset(e.number for e in EVENTS) if daq_events is None else frozenset(daq_events)
        self.lock = threading.Lock()
        self.queue = DtoQueue(queue_dtos)
        self.xcp_stats = XcpStats()
        self.controller = None
        self.session = None
        self.lossless = False
        self.inline_send = False
        self.transmit = None  # set by a transport that can send DTOs without blocking (hil.xcp.tcp)
        self.connected = False
        self.daq_started = threading.Event()  # set by START_STOP_SYNCH start (a session may wait for it)
        self._mta = 0
        self._text = b""
        self._timestamp_us = 0
        self._free_daq()
        self._handlers = {
            p.CONNECT: self._connect, p.DISCONNECT: self._disconnect, p.GET_STATUS: self._get_status,
            p.SYNCH: self._synch, p.GET_COMM_MODE_INFO: self._get_comm_mode_info, p.GET_ID: self._get_id,
            p.SET_MTA: self._set_mta, p.UPLOAD: self._upload, p.SHORT_UPLOAD: self._short_upload,
            p.DOWNLOAD: self._download, p.SET_CAL_PAGE: self._set_cal_page, p.GET_CAL_PAGE: self._get_cal_page,
            p.GET_PAG_PROCESSOR_INFO: self._get_pag_processor_info, p.COPY_CAL_PAGE: self._copy_cal_page,
            p.FREE_DAQ: self._cmd_free_daq, p.ALLOC_DAQ: self._alloc_daq, p.ALLOC_ODT: self._alloc_odt,
            p.ALLOC_ODT_ENTRY: self._alloc_odt_entry, p.SET_DAQ_PTR: self._set_daq_ptr, p.WRITE_DAQ: self._write_daq,
            p.SET_DAQ_LIST_MODE: self._set_daq_list_mode, p.GET_DAQ_LIST_MODE: self._get_daq_list_mode,
            p.START_STOP_DAQ_LIST: self._start_stop_daq_list, p.START_STOP_SYNCH: self._start_stop_synch,
            p.GET_DAQ_CLOCK: self._get_daq_clock, p.GET_DAQ_PROCESSOR_INFO: self._get_daq_processor_info,
            p.GET_DAQ_RESOLUTION_INFO: self._get_daq_resolution_info,
            p.GET_DAQ_EVENT_INFO: self._get_daq_event_info, p.CLEAR_DAQ_LIST: self._clear_daq_list,
        }

    # -- the session's side ---------------------------------------------------------------------
    def attach(self, controller, session=None, *, lossless: bool = False, inline_send: bool = False) -> None:
        """Measure `controller` (and `session`'s counters); `lossless`: the session waits for
        room in the DTO queue instead of dropping samples (lockstep); `inline_send`: the
        session's own loop sends the queued DTOs in its waits (`send_dtos`, real time), so no
        other thread of its process competes with the loop for the interpreter during a run."""
        with self.lock:
            self.controller = controller
            self.pages.attach(controller)
            self.session = session
            self.lossless = bool(lossless)
            self.inline_send = bool(inline_send)

    def send_dtos(self) -> int:
        """Send what the DTO queue holds, as far as the transport takes it without blocking
        (the session's loop, between ticks, with `inline_send`); the number of DTOs sent."""
        return self.transmit() if self.transmit is not None else 0

    def end_inline_send(self) -> None:
        """The session's loop ended: the transport's own thread sends what is left."""
        self.inline_send = False
        self.queue.wake()

    def detach_session(self) -> None:
        """The session ended: its controller stays readable (the state after its last tick)."""
        with self.lock:
            self.session = None

    def begin_tick(self) -> None:
        self.lock.acquire()

    def end_tick(self, k: int, timestamp_us: int) -> None:
        """Tick k is done: sample the DAQ lists of its events, then let commands in again."""
        try:
            self.xcp_stats.tick = k
            self._timestamp_us = timestamp_us
            if self._running:
                self._sample(0, timestamp_us)
                if k % SLOW_EVENT_EVERY == 0:
                    self._sample(1, timestamp_us)
        finally:
            self.lock.release()

    def _sample(self, event: int, timestamp_us: int) -> None:
        snaps: dict[int, bytes] = {}
        ts = struct.pack("<I", timestamp_us & 0xFFFF_FFFF)
        for dl in self._lists:
            if not dl.running or dl.event != event:
                continue
            dl.countdown -= 1
            if dl.countdown > 0:
                continue
            dl.countdown = dl.prescaler
            packets = []
            for j, odt in enumerate(dl.odts):
                parts = [bytes((dl.first_pid + j,))]
                if j == 0 and dl.mode & p.DAQ_MODE_TIMESTAMP:
                    parts.append(ts)
                for e in odt:
                    if e.size == 0:
                        continue
                    snap = snaps.get(id(e.region))
                    if snap is None:
                        snap = snaps[id(e.region)] = self._region_bytes(e.region)
                    parts.append(snap[e.offset:e.offset + e.size])
                packets.append(b"".join(parts))
            wait = LOSSLESS_WAIT_S if self.lossless else 0.0
            if wait and len(self.queue) + len(packets) > self.queue.capacity:
                self.xcp_stats.lossless_waits += 1
            if self.queue.put_all(packets, wait):
                self.xcp_stats.samples += 1
            else:
                self.xcp_stats.overruns += 1

    def _region_bytes(self, r: Region) -> bytes:
        if r.reader is None:  # the calibration segment: what the firmware reads
            return bytes(self.pages.pages[self.pages.ecu_page])
        return r.snapshot(self)

    # -- the transport's side -------------------------------------------------------------------
    def command(self, packet: bytes) -> bytes | None:
        """One command packet -> its response packet (None: no answer, not connected)."""
        if not packet:
            return None
        with self.lock:
            return self._dispatch(bytes(packet))

    def _dispatch(self, pkt: bytes) -> bytes | None:
        cmd = pkt[0]
        if not self.connected and cmd != p.CONNECT:
            return None  # a slave answers nothing but CONNECT while disconnected
        self.xcp_stats.commands += 1
        handler = self._handlers.get(cmd)
        if handler is None:
            return self._err(p.ERR_CMD_UNKNOWN)
        try:
            return handler(pkt)
        except (IndexError, struct.error):
            return self._err(p.ERR_CMD_SYNTAX)

    def _err(self, code: int) -> bytes:
        self.xcp_stats.refusals += 1
        return bytes((p.PID_ERR, code))

    @staticmethod
    def _ok(*payload: bytes) -> bytes:
        return bytes((p.PID_RES,)) + b"".join(payload)

    # -- standard commands ---------------------------------------------------------------------
    def _connect(self, pkt: bytes) -> bytes:
        self.connected = True
        return self._ok(bytes((p.RESOURCE_CAL_PAG | p.RESOURCE_DAQ, p.COMM_MODE_OPTIONAL, self.max_cto)),
                        struct.pack("<H", self.max_dto),
                        bytes((p.PROTOCOL_LAYER_VERSION, p.TRANSPORT_LAYER_VERSION)))

    def _disconnect(self, pkt: bytes) -> bytes:
        self._free_daq()
        self.connected = False
        return self._ok()

    def _get_status(self, pkt: bytes) -> bytes:
        status = p.SESSION_DAQ_RUNNING if self._running else 0
        return self._ok(bytes((status, 0, 0)), struct.pack("<H", 0))

    def _synch(self, pkt: bytes) -> bytes:
        return self._err(p.ERR_CMD_SYNCH)  # the spec's answer to SYNCH

    def _get_comm_mode_info(self, pkt: bytes) -> bytes:
        return self._ok(bytes((0, 0, 0, 0, 0, 0, p.DRIVER_VERSION)))

    def id_text(self, kind: int) -> bytes | None:
        if kind == ID_TYPE_ASCII:
            return self.name.encode()
        if kind == ID_TYPE_A2L_NAME:
            return self.a2l_name.encode()
        if kind == ID_TYPE_A2L_SHA256:
            return self.a2l_hash.encode()
        if kind == ID_TYPE_LAST_REFUSAL:
            return self.pages.last_refusal.encode()
        return None

    def _get_id(self, pkt: bytes) -> bytes:
        text = self.id_text(pkt[1])
        if text is None:
            text = b""  # an identification this slave does not have: length 0
        self._text = text
        self._mta = TEXT_BASE
        return self._ok(bytes((0, 0, 0)), struct.pack("<I", len(text)))

    def _set_mta(self, pkt: bytes) -> bytes:
        ext = pkt[3]
        (addr,) = struct.unpack_from("<I", pkt, 4)
        if ext != 0:
            return self._err(p.ERR_OUT_OF_RANGE)
        self._mta = addr
        return self._ok()

    def read(self, address: int, size: int) -> bytes | int:
        """`size` bytes at `address` (as UPLOAD reads them), or an error code."""
        if TEXT_BASE <= address and address + size <= TEXT_BASE + len(self._text):
            o = address - TEXT_BASE
            return self._text[o:o + size]
        r = self.amap.region(address, size)
        if r is None:
            return p.ERR_ACCESS_DENIED
        if r.reader is None:
            return self.pages.read(address, size)
        if self.controller is None and r.live:
            return p.ERR_RESOURCE_TEMPORARY_NOT_ACCESSIBLE
        o = address - r.base
        return r.snapshot(self)[o:o + size]

    def _upload_at(self, address: int, n: int) -> bytes:
        if not 1 <= n <= self.max_cto - 1:
            return self._err(p.ERR_OUT_OF_RANGE)
        data = self.read(address, n)
        if isinstance(data, int):
            return self._err(data)
        self._mta = address + n
        return self._ok(data)

    def _upload(self, pkt: bytes) -> bytes:
        return self._upload_at(self._mta, pkt[1])

    def _short_upload(self, pkt: bytes) -> bytes:
        if pkt[3] != 0:
            return self._err(p.ERR_OUT_OF_RANGE)
        (addr,) = struct.unpack_from("<I", pkt, 4)
        return self._upload_at(addr, pkt[1])

    # -- calibration ---------------------------------------------------------------------------
    def _download(self, pkt: bytes) -> bytes:
        n = pkt[1]
        data = pkt[2:2 + n]
        if n == 0 or len(data) != n or n > self.max_cto - 2:
            return self._err(p.ERR_OUT_OF_RANGE)
        r = self.amap.region(self._mta, n)
        if r is not None and r.reader is not None:
            self.pages.last_refusal = f"ERR_WRITE_PROTECTED: {self._mta:#010x} is a measurement ({r.name})"
            return self._err(p.ERR_WRITE_PROTECTED)
        code = self.pages.write(self._mta, data)
        if code:
            return self._err(code)
        self._mta += n
        return self._ok()

    def _set_cal_page(self, pkt: bytes) -> bytes:
        code = self.pages.set_page(pkt[1], pkt[2], pkt[3])
        return self._err(code) if code else self._ok()

    def _get_cal_page(self, pkt: bytes) -> bytes:
        code, page = self.pages.get_page(pkt[1], pkt[2])
        return self._err(code) if code else self._ok(bytes((0, 0, page)))

    def _get_pag_processor_info(self, pkt: bytes) -> bytes:
        return self._ok(bytes((1, 0)))  # one segment, no freeze mode

    def _copy_cal_page(self, pkt: bytes) -> bytes:
        code = self.pages.copy_page(pkt[1], pkt[2], pkt[3], pkt[4])
        return self._err(code) if code else self._ok()

    # -- DAQ configuration ---------------------------------------------------------------------
    def _free_daq(self) -> None:
        self._lists: list[DaqList] = []
        self._ptr: tuple[int, int, int] | None = None
        self._alloc_stage = 0  # 0 free, 1 lists, 2 ODTs, 3 entries (the allocation order of the spec)
        self._running = False
        self.daq_started.clear()
        self.queue.clear()

    def _cmd_free_daq(self, pkt: bytes) -> bytes:
        self._free_daq()
        return self._ok()

    def _alloc_daq(self, pkt: bytes) -> bytes:
        (count,) = struct.unpack_from("<H", pkt, 2)
        if self._running:
            return self._err(p.ERR_DAQ_ACTIVE)
        if self._alloc_stage > 1 or self._lists:
            return self._err(p.ERR_SEQUENCE)
        if count > MAX_DAQ:
            return self._err(p.ERR_MEMORY_OVERFLOW)
        self._lists = [DaqList() for _ in range(count)]
        self._alloc_stage = 1
        return self._ok()

    def _alloc_odt(self, pkt: bytes) -> bytes:
        (daq,) = struct.unpack_from("<H", pkt, 2)
        count = pkt[4]
        if self._alloc_stage not in (1, 2):
            return self._err(p.ERR_SEQUENCE)
        if daq >= len(self._lists):
            return self._err(p.ERR_OUT_OF_RANGE)
        if sum(len(d.odts) for d in self._lists) + count > p.PID_DAQ_MAX + 1:
            return self._err(p.ERR_MEMORY_OVERFLOW)
        self._lists[daq].odts = [[] for _ in range(count)]
        self._alloc_stage = 2
        return self._ok()

    def _alloc_odt_entry(self, pkt: bytes) -> bytes:
        (daq,) = struct.unpack_from("<H", pkt, 2)
        odt, count = pkt[4], pkt[5]
        if self._alloc_stage not in (2, 3):
            return self._err(p.ERR_SEQUENCE)
        if daq >= len(self._lists) or odt >= len(self._lists[daq].odts):
            return self._err(p.ERR_OUT_OF_RANGE)
        total = sum(len(o) for d in self._lists for o in d.odts) - len(self._lists[daq].odts[odt]) + count
        if total > MAX_ODT_ENTRIES_TOTAL:
            return self._err(p.ERR_MEMORY_OVERFLOW)
        self._lists[daq].odts[odt] = [Entry() for _ in range(count)]
        self._alloc_stage = 3
        return self._ok()

    def _set_daq_ptr(self, pkt: bytes) -> bytes:
        (daq,) = struct.unpack_from("<H", pkt, 2)
        odt, entry = pkt[4], pkt[5]
        if self._running and daq < len(self._lists) and self._lists[daq].running:
            return self._err(p.ERR_DAQ_ACTIVE)
        if daq >= len(self._lists) or odt >= len(self._lists[daq].odts) or entry >= len(self._lists[daq].odts[odt]):
            return self._err(p.ERR_OUT_OF_RANGE)
        self._ptr = (daq, odt, entry)
        return self._ok()

    def _write_daq(self, pkt: bytes) -> bytes:
        bit_offset, size, ext = pkt[1], pkt[2], pkt[3]
        (addr,) = struct.unpack_from("<I", pkt, 4)
        if self._ptr is None:
            return self._err(p.ERR_SEQUENCE)
        daq, odt, entry = self._ptr
        if entry >= len(self._lists[daq].odts[odt]):
            return self._err(p.ERR_OUT_OF_RANGE)
        if bit_offset != 0xFF or ext != 0 or not 1 <= size <= self.max_odt_entry_size:
            return self._err(p.ERR_OUT_OF_RANGE)
        r = self.amap.region(addr, size)
        if r is None:
            return self._err(p.ERR_ACCESS_DENIED)
        self._lists[daq].odts[odt][entry] = Entry(addr, size, r, addr - r.base)
        self._ptr = (daq, odt, entry + 1)
        return self._ok()

    def _set_daq_list_mode(self, pkt: bytes) -> bytes:
        mode = pkt[1]
        daq, event = struct.unpack_from("<HH", pkt, 2)
        prescaler, priority = pkt[6], pkt[7]
        if daq >= len(self._lists):
            return self._err(p.ERR_OUT_OF_RANGE)
        if mode & (p.DAQ_MODE_DIRECTION_STIM | p.DAQ_MODE_PID_OFF):
            return self._err(p.ERR_MODE_NOT_VALID)  # no STIM, no PID_OFF
        if event >= len(EVENTS) or event not in self.daq_events or prescaler < 1:
            return self._err(p.ERR_OUT_OF_RANGE)  # also an event this transport does not carry
        dl = self._lists[daq]
        if dl.running:
            return self._err(p.ERR_DAQ_ACTIVE)
        dl.mode, dl.event, dl.prescaler, dl.priority = mode, event, prescaler, priority
        return self._ok()

    def _get_daq_list_mode(self, pkt: bytes) -> bytes:
        (daq,) = struct.unpack_from("<H", pkt, 2)
        if daq >= len(self._lists):
            return self._err(p.ERR_OUT_OF_RANGE)
        dl = self._lists[daq]
        mode = (dl.mode & p.DAQ_MODE_TIMESTAMP) | (p.DAQ_MODE_RUNNING if dl.running else 0) | \
            (p.DAQ_MODE_SELECTED if dl.selected else 0)
        return self._ok(bytes((mode, 0, 0)), struct.pack("<H", dl.event), bytes((dl.prescaler, dl.priority)))

    def _check_list(self, dl: DaqList) -> bool:
        """Every entry written, every ODT within one DTO."""
        for j, odt in enumerate(dl.odts):
            n = 1 + (TIMESTAMP_BYTES if j == 0 and dl.mode & p.DAQ_MODE_TIMESTAMP else 0)
            n += sum(e.size for e in odt)
            if n > self.max_dto or any(e.region is None and e.size for e in odt):
                return False
        return True

    def _first_pid(self, daq: int) -> int:
        return sum(len(d.odts) for d in self._lists[:daq])

    def _start_stop_daq_list(self, pkt: bytes) -> bytes:
        mode = pkt[1]
        (daq,) = struct.unpack_from("<H", pkt, 2)
        if daq >= len(self._lists):
            return self._err(p.ERR_OUT_OF_RANGE)
        dl = self._lists[daq]
        if mode not in (0, 1, 2):
            return self._err(p.ERR_MODE_NOT_VALID)
        if mode in (1, 2) and not self._check_list(dl):
            return self._err(p.ERR_DAQ_CONFIG)
        dl.first_pid = self._first_pid(daq)
        if mode == 0:
            dl.running = dl.selected = False
        elif mode == 1:
            dl.running, dl.countdown = True, 1
        else:
            dl.selected = True
        self._running = any(d.running for d in self._lists)
        return self._ok(bytes((dl.first_pid,)))

    def _start_stop_synch(self, pkt: bytes) -> bytes:
        mode = pkt[1]
        if mode == 0:
            for d in self._lists:
                d.running = d.selected = False
        elif mode == 1:
            for d in self._lists:
                if d.selected:
                    d.running, d.selected, d.countdown = True, False, 1
        elif mode == 2:
            for d in self._lists:
                if d.selected:
                    d.running = d.selected = False
        else:
            return self._err(p.ERR_MODE_NOT_VALID)
        self._running = any(d.running for d in self._lists)
        if self._running:
            self.daq_started.set()
        return self._ok()

    def _clear_daq_list(self, pkt: bytes) -> bytes:
        (daq,) = struct.unpack_from("<H", pkt, 2)
        if daq >= len(self._lists):
            return self._err(p.ERR_OUT_OF_RANGE)
        dl = self._lists[daq]
        dl.running = dl.selected = False
        for odt in dl.odts:
            odt[:] = [Entry() for _ in odt]
        self._running = any(d.running for d in self._lists)
        return self._ok()

    def _get_daq_clock(self, pkt: bytes) -> bytes:
        return self._ok(bytes((0, 0, 0)), struct.pack("<I", self._timestamp_us & 0xFFFF_FFFF))

    def _get_daq_processor_info(self, pkt: bytes) -> bytes:
        props = p.DAQ_PROP_DYNAMIC | p.DAQ_PROP_PRESCALER | p.DAQ_PROP_TIMESTAMP
        return self._ok(bytes((props,)), struct.pack("<HH", MAX_DAQ, len(EVENTS)),
                        bytes((0, p.DAQ_KEY_ABSOLUTE_ODT)))

    def _get_daq_resolution_info(self, pkt: bytes) -> bytes:
        ts_mode = (p.TIMESTAMP_UNIT_1US << 4) | p.TIMESTAMP_SIZE_DWORD
        return self._ok(bytes((1, self.max_odt_entry_size, 1, 0, ts_mode)), struct.pack("<H", 1))

    def _get_daq_event_info(self, pkt: bytes) -> bytes:
        (event,) = struct.unpack_from("<H", pkt, 2)
        if event >= len(EVENTS):
            return self._err(p.ERR_OUT_OF_RANGE)
        ev = EVENTS[event]
        name = ev.name.encode()
        self._text = name
        self._mta = TEXT_BASE
        # MAX_DAQ_LIST: no list on an event this transport does not serve (the 1 ms one on CAN)
        lists = 0xFF if event in self.daq_events else 0
        return self._ok(bytes((p.EVENT_PROP_DAQ | p.EVENT_CONSISTENCY_EVENT, lists, len(name), ev.cycle_ms,
                               p.EVENT_TIME_UNIT_1MS, ev.priority)))

    # -- what a session record carries -------------------------------------------------------------
    def record(self) -> dict:
        pages = self.pages
        return {**self.xcp_stats.to_dict(), "a2l": self.a2l_name, "a2l_sha256": self.a2l_hash,
                "calibration_writes": pages.writes, "queue_capacity_dtos": self.queue.capacity,
                # the page the firmware read at the end (0 reference, 1 working) and the working
                # page's hash, so a record says which calibration its figures came from
                "ecu_page": pages.ecu_page,
                "working_page_sha256": hashlib.sha256(bytes(pages.pages[1])).hexdigest()}
