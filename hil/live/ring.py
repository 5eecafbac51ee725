"""The bounded ring between a control loop and the live-view server: one block of shared memory
(multiprocessing.shared_memory), one writer (the loop), one reader (the server process).

Layout (little-endian, every field at its natural alignment):

    header  HEADER_BYTES   magic, version, capacity, slot size; then three uint64 words:
                           written (slots the writer committed), read (slots the reader took),
                           dropped (samples the writer refused because the ring was full)
    slots   capacity x SLOT.size   one display sample each (SLOT_FIELDS), slot i % capacity

The writer never waits: `put()` looks at `written - read`; when the ring is full it counts the
sample in `dropped` and returns False (a viewer that has fallen behind loses display samples,
the loop loses nothing). Otherwise it packs the sample into its slot and then stores
`written + 1`: each counter is one aligned 8-byte store through a memoryview cast to "Q", and
only its own side writes it. The reader copies the slots between its `read` and the writer's
`written`, checks that each slot's `seq` is the one expected (a slot that does not carry it is
counted as torn and skipped) and then stores its new `read`. On x86-64 stores become visible in
program order, so a committed slot is complete when its counter is seen.

`SLOT_FIELDS` are the raw values a sample carries; hil.live.server turns them into the stream's
JSON fields (docs/live.md#stream-fields).
"""

from __future__ import annotations

import mmap
import os
import struct
from collections import namedtuple
from multiprocessing import shared_memory

MAGIC = 0x45484C56  # "EHLV"
VERSION = 1
HEADER = struct.Struct("<IIII")
HEADER_BYTES = 64
W_WRITTEN, W_READ, W_DROPPED = 2, 3, 4  # indices of the uint64 words of the header (bytes 16..40)
LABEL_BYTES = 16
SHM_DIR = "/dev/shm"  # where Linux keeps POSIX shared-memory blocks (shm_open)

# (name, struct code): the raw sample. Floats are SI units; counters are cumulative per session.
SLOT_FIELDS = (
    ("seq", "Q"),             # 1-based number of this sample in the ring (the writer's count)
    ("tick", "Q"),            # control tick index in its session (1 ms each)
    ("frames_tx", "Q"),
    ("frames_rx", "Q"),
    ("sprung_acc_m_s2", "d"),
    ("unsprung_acc_m_s2", "d"),
    ("deflection_m", "d"),
    ("force_cmd_n", "d"),
    ("supercap_v", "d"),
    ("session_index", "I"),   # 0, 1, ... in the order the command ran its sessions
    ("e2e_errors", "I"),
    ("reply_timeouts", "I"),
    ("overruns", "I"),        # real time: overruns + skipped releases; lockstep: 0
    ("frame_errors", "I"),
    ("fault", "H"),           # the firmware's fault word, OR-ed over the ticks since the last sample
    ("fault_now", "H"),       # the fault word after the sampled tick
    ("digipot_code", "H"),
    ("gate_a", "B"),
    ("gate_b", "B"),
    ("em_state", "B"),
    ("running", "B"),         # 0 in the last sample of a session
    ("label", f"{LABEL_BYTES}s"),  # the session's name (ASCII, NUL padded)
)
SLOT = struct.Struct("<" + "".join(code for _, code in SLOT_FIELDS))
SLOT_BYTES = (SLOT.size + 7) // 8 * 8
FIELD_NAMES = tuple(name for name, _ in SLOT_FIELDS)
DEFAULT_CAPACITY = 4096  # 80 s of 50 Hz samples: far more than a reader polling every 50 ms needs


#: one raw sample as the reader got it (fields: SLOT_FIELDS)
Sample = namedtuple("Sample", FIELD_NAMES)


class SampleRing:
    """One end of the ring. `create()` makes the block (the command that owns the run, through
    multiprocessing.shared_memory, which also removes it at the end); `attach(name)` maps it in
    the server process. The server maps the block's file under SHM_DIR itself: Python 3.11's
    SharedMemory(name=...) would register the block with a resource tracker of the server
    process, which starts a tracker process and removes the block when the server ends."""

    def __init__(self, name: str, buf, shm: shared_memory.SharedMemory | None = None, mapping=None) -> None:
        self._name = name
        self.shm = shm
        self._mapping = mapping
        magic, version, capacity, slot_bytes = HEADER.unpack_from(buf, 0)
        if magic != MAGIC or version != VERSION or slot_bytes != SLOT_BYTES:
            raise ValueError(f"shared memory {name}: not a live-view ring of version {VERSION}")
        self.capacity = capacity
        self._buf = buf
        self._header = buf[:HEADER_BYTES]
        self._words = self._header.cast("Q")
        self.torn = 0  # reader: slots whose seq was not the expected one

    @classmethod
    def create(cls, capacity: int = DEFAULT_CAPACITY) -> "SampleRing":
        if capacity < 2:
            raise ValueError(f"capacity {capacity}: at least 2 slots")
        shm = shared_memory.SharedMemory(create=True, size=HEADER_BYTES + capacity * SLOT_BYTES)
        shm.buf[:HEADER_BYTES] = bytes(HEADER_BYTES)
        HEADER.pack_into(shm.buf, 0, MAGIC, VERSION, capacity, SLOT_BYTES)
        return cls(shm.name, shm.buf, shm=shm)

    @classmethod
    def attach(cls, name: str) -> "SampleRing":
        if "/" in name or not name:
            raise ValueError(f"ring name {name!r}: a shared-memory block name")
        fd = os.open(os.path.join(SHM_DIR, name), os.O_RDWR)
        try:
            mapping = mmap.mmap(fd, 0)
        finally:
            os.close(fd)
        view = memoryview(mapping)
        try:
            return cls(name, view, mapping=mapping)
        except ValueError:
            view.release()
            mapping.close()
            raise

    @property
    def name(self) -> str:
        return self._name

    @property
    def written(self) -> int:
        return self._words[W_WRITTEN]

    @property
    def dropped(self) -> int:
        return self._words[W_DROPPED]

    # -- the writer (the control loop) ----------------------------------------------------------
    def put(self, *values) -> bool:
        """Commit one sample (every SLOT_FIELDS value after `seq`, in order); False, counted in
        `dropped`, when the ring is full. Never blocks."""
        words = self._words
        w = words[W_WRITTEN]
        if w - words[W_READ] >= self.capacity:
            words[W_DROPPED] += 1
            return False
        SLOT.pack_into(self._buf, HEADER_BYTES + (w % self.capacity) * SLOT_BYTES, w + 1, *values)
        words[W_WRITTEN] = w + 1
        return True

    # -- the reader (the server process) --------------------------------------------------------
    def take(self, limit: int | None = None) -> list[Sample]:
        """Every committed sample not taken yet (at most `limit`), oldest first."""
        words = self._words
        r = words[W_READ]
        w = words[W_WRITTEN]
        if limit is not None:
            w = min(w, r + limit)
        out = []
        buf = self._buf
        cap = self.capacity
        for i in range(r, w):
            values = SLOT.unpack_from(buf, HEADER_BYTES + (i % cap) * SLOT_BYTES)
            if values[0] != i + 1:
                self.torn += 1
                continue
            out.append(Sample(*values))
        words[W_READ] = w
        return out

    def close(self) -> None:
        """Release this end's mapping; the creating end also removes the block."""
        if self._words is None:
            return
        self._words.release()
        self._header.release()
        if self.shm is not None:
            self._buf = self._words = self._header = None
            self.shm.close()
            self.shm.unlink()
        else:
            self._buf.release()
            self._buf = self._words = self._header = None
            self._mapping.close()


def label_bytes(label: str) -> bytes:
    """A session name as the slot carries it (ASCII, cut to LABEL_BYTES)."""
    return label.encode("ascii", "replace")[:LABEL_BYTES]
