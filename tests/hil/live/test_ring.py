"""The shared-memory ring between the loop and the live server: what goes in comes out in
order, a full ring refuses (and counts) instead of waiting, a slot that does not carry its
sequence number is not taken as data."""

from __future__ import annotations

import struct

import pytest

from hil.live.ring import FIELD_NAMES, HEADER_BYTES, SLOT_BYTES, SampleRing, label_bytes


def values(k: int, index: int = 0) -> tuple:
    """One sample's values after `seq`, in SLOT_FIELDS order, all derived from k."""
    return (k, 3 * k, 2 * k, 0.5 * k, -0.25 * k, 1e-4 * k, 10.0 * k, 8.0 + 1e-3 * k, index, k % 7, k % 5, k % 3,
            k % 2, k & 0xFF, k & 0x0F, k % 256, k & 1, (k >> 1) & 1, k % 5, 1, label_bytes("controlled"))


@pytest.fixture
def ring():
    writer = SampleRing.create(8)
    reader = SampleRing.attach(writer.name)  # the server's way in: the block's file, mapped
    yield writer, reader
    reader.close()
    writer.close()


def test_samples_come_out_in_order_with_every_field(ring):
    writer, reader = ring
    for k in range(5):
        assert writer.put(*values(k))
    got = reader.take()
    assert [s.seq for s in got] == [1, 2, 3, 4, 5]
    for k, s in enumerate(got):
        expect = values(k)
        assert s._fields == FIELD_NAMES
        assert tuple(s)[1:-1] == expect[:-1]  # exact: integers and binary64 floats round-trip
        assert s.label.rstrip(b"\0") == b"controlled"
    assert reader.take() == []


def test_a_full_ring_refuses_and_counts_instead_of_waiting(ring):
    writer, reader = ring
    assert [writer.put(*values(k)) for k in range(11)] == [True] * 8 + [False] * 3
    assert writer.dropped == 3 and writer.written == 8
    assert [s.tick for s in reader.take(limit=5)] == [0, 1, 2, 3, 4]
    assert writer.put(*values(8)) and writer.put(*values(9))
    assert [s.tick for s in reader.take()] == [5, 6, 7, 8, 9]  # wrapped around the 8 slots
    assert reader.dropped == 3


def test_a_slot_without_its_sequence_number_is_not_data(ring):
    writer, reader = ring
    writer.put(*values(0))
    writer.put(*values(1))
    # what a reader would see of a slot the writer had not finished: the old seq
    struct.pack_into("<Q", writer.shm.buf, HEADER_BYTES + SLOT_BYTES, 99)
    got = reader.take()
    assert [s.seq for s in got] == [1] and reader.torn == 1


def test_attach_refuses_a_block_that_is_not_a_ring():
    from multiprocessing import shared_memory

    other = shared_memory.SharedMemory(create=True, size=256)
    try:
        with pytest.raises(ValueError, match="not a live-view ring"):
            SampleRing.attach(other.name)
    finally:
        other.close()
        other.unlink()
