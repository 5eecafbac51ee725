"""The codec: DBC round trip, E2E CRC/counter, strictness (tests drive the real DBC file)."""

from __future__ import annotations

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eha_common.errors import InputError
from hil.wire.codec import FrameCodec, FrameCrcError, FrameLengthError, SignalRangeError, UnknownFrameError
from hil.wire.e2e import COUNTER_MODULO, AliveCounters, E2EChecker, E2EStatus, crc8, e2e_crc

CODEC = FrameCodec()


def test_crc8_catalogue_check_values():
    # RevEng catalogue, check = CRC of b"123456789": CRC-8/SAE-J1850 (init FF, xorout FF)
    # is 0x4B; the profile 1 parameters (init 00, xorout 00) are CRC-8/GSM-A, check 0x37.
    assert crc8(b"123456789", 0xFF, 0xFF) == 0x4B
    assert crc8(b"123456789") == 0x37


def test_e2e_crc_covers_data_id_then_bytes_1_to_7():
    frame = bytes([0, 0x23, 0x64, 0x80, 0x0C, 0x2C, 0xF1, 0xFF])
    data_id = 0x1110
    assert e2e_crc(data_id, frame) == crc8(bytes([0x10, 0x11]) + frame[1:])
    # byte 0 is the CRC itself and not covered
    assert e2e_crc(data_id, b"\xAA" + frame[1:]) == e2e_crc(data_id, frame)


def _raw_values(draw, spec):
    return {s.name: draw(st.integers(s.raw_min, s.raw_max)) for s in spec.signals}


@st.composite
def frames(draw):
    spec = draw(st.sampled_from(CODEC.specs))
    return spec, _raw_values(draw, spec), draw(st.integers(0, COUNTER_MODULO - 1))


@settings(max_examples=300, deadline=None)
@given(frames())
def test_random_frames_round_trip(case):
    spec, values, counter = case
    msg = CODEC.encode(spec.name, values, counter, scaling=False)
    assert msg.arbitration_id == spec.frame_id and msg.dlc == 8 and not msg.is_extended_id
    back = CODEC.decode(msg, scaling=False)
    assert (back.name, back.counter, back.signals) == (spec.name, counter, values)


@settings(max_examples=60, deadline=None)
@given(frames())
def test_every_single_bit_corruption_is_caught(case):
    spec, values, counter = case
    msg = CODEC.encode(spec.name, values, counter, scaling=False)
    for bit in range(64):
        data = bytearray(msg.data)
        data[bit // 8] ^= 1 << (bit % 8)
        bad = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, dlc=8, data=data)
        with pytest.raises(FrameCrcError, match=spec.name):
            CODEC.decode(bad)


def test_every_double_bit_corruption_is_caught():
    # 0x11D is primitive (period 255): all 2-bit errors in 80 covered bits are detected too
    spec = CODEC.spec("EHA_SENSOR_A")
    msg = CODEC.encode(spec.name, {s.name: s.raw_max // 3 for s in spec.signals}, 7, scaling=False)
    for i in range(64):
        for j in range(i + 1, 64):
            data = bytearray(msg.data)
            data[i // 8] ^= 1 << (i % 8)
            data[j // 8] ^= 1 << (j % 8)
            assert e2e_crc(spec.data_id, data) != data[0]


def test_frame_routed_to_another_id_fails_the_crc():
    # the data ID is in the CRC, so identical payload bytes under another id are rejected
    a = CODEC.encode("EHA_STATUS", {"ForceSaturated": 0, "FaultCode": 0, "DesiredForce": 0.0, "StatusTickIndex": 0,
                                    "AdcClipped": 0, "ActiveMode": 1, "ModeFading": 0}, 0)
    moved = can.Message(arbitration_id=CODEC.spec("EHA_ESTIMATE").frame_id, is_extended_id=False, dlc=8, data=a.data)
    with pytest.raises(FrameCrcError, match="EHA_ESTIMATE"):
        CODEC.decode(moved)


def test_out_of_range_signal_names_message_and_signal():
    values = {"DigipotCode": 256, "GateA": 0, "GateB": 0, "EmState": 0, "TickIndex": 0}
    with pytest.raises(SignalRangeError, match=r"EHA_CMD.*DigipotCode.*\[0, 255\].*256"):
        CODEC.encode("EHA_CMD", values, 0)
    with pytest.raises(SignalRangeError, match="EHA_ESTIMATE.*EstSprungVel"):
        CODEC.encode("EHA_ESTIMATE", {"EstSaturated": 0, "EstDeflection": 0.0, "EstSprungVel": 2.5,
                                      "EstTyreDeflection": 0.0, "EstUnsprungVel": 0.0}, 0)
    # not rounded either: a fractional value for an integer signal is an error
    with pytest.raises(SignalRangeError, match="EHA_CMD.*DigipotCode.*integer"):
        CODEC.encode("EHA_CMD", {**values, "DigipotCode": 12.5}, 0)
    assert issubclass(SignalRangeError, InputError)


def test_missing_and_unknown_signals_and_bad_counter():
    with pytest.raises(SignalRangeError, match="EHA_CMD.*missing.*TickIndex"):
        CODEC.encode("EHA_CMD", {"DigipotCode": 1, "GateA": 0, "GateB": 0, "EmState": 0, "Tick": 0}, 0)
    with pytest.raises(SignalRangeError, match="EHA_CMD.*alive counter"):
        CODEC.encode("EHA_CMD", {"DigipotCode": 1, "GateA": 0, "GateB": 0, "EmState": 0, "TickIndex": 0}, 15)


def test_unknown_id_wrong_dlc_and_counter_15_are_rejected():
    with pytest.raises(UnknownFrameError, match="0x7FF"):
        CODEC.decode(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8)))
    with pytest.raises(UnknownFrameError, match="EHA_NOPE"):
        CODEC.encode("EHA_NOPE", {}, 0)
    good = CODEC.encode("EHA_CMD", {"DigipotCode": 1, "GateA": 1, "GateB": 0, "EmState": 1, "TickIndex": 9}, 4)
    short = can.Message(arbitration_id=good.arbitration_id, is_extended_id=False, dlc=7, data=good.data[:7])
    with pytest.raises(FrameLengthError, match="EHA_CMD.*DLC 8 expected, got 7"):
        CODEC.decode(short)
    data = bytearray(good.data)
    data[1] |= 0x0F  # counter 15, CRC made valid: still refused
    data[0] = e2e_crc(CODEC.spec("EHA_CMD").data_id, data)
    with pytest.raises(SignalRangeError, match="EHA_CMD.*alive counter 15"):
        CODEC.decode(can.Message(arbitration_id=good.arbitration_id, is_extended_id=False, dlc=8, data=data))


def test_scaled_signals_round_trip_within_one_lsb():
    values = {"ForceSaturated": 0, "FaultCode": 3, "DesiredForce": -1234.5, "StatusTickIndex": 65535,
              "AdcClipped": 0x15, "ActiveMode": 2, "ModeFading": 1}
    back = CODEC.decode(CODEC.encode("EHA_STATUS", values, 14))
    assert back.signals == pytest.approx(values, abs=0.25)
    speed = CODEC.encode("EHA_SENSOR_B", {"AdcSupercapV": 0, "VehicleSpeed": 2000, "PlantStep": 5}, 0, scaling=False)
    assert CODEC.decode(speed).signals["VehicleSpeed"] == pytest.approx(20.0)


def test_alive_counters_wrap_at_14():
    counters = AliveCounters()
    seq = [counters.next("EHA_CMD") for _ in range(17)]
    assert seq == list(range(15)) + [0, 1]
    assert counters.next("EHA_STATUS") == 0


def test_checker_sequence_and_timeout():
    chk = E2EChecker("EHA_SENSOR_A", timeout=3, max_delta_counter=2)
    assert chk.check(5, now=0) == E2EStatus.INITIAL
    assert chk.check(6, now=1) == E2EStatus.OK
    assert chk.check(6, now=2) == E2EStatus.REPEATED  # duplicate / frozen sender
    assert chk.check(8, now=3) == E2EStatus.OK_SOME_LOST and chk.lost == 1
    assert chk.check(12, now=4) == E2EStatus.WRONG_SEQUENCE
    assert chk.check(13, now=5) == E2EStatus.OK  # resynchronised
    assert chk.check(14, now=6) == E2EStatus.OK and chk.check(0, now=7) == E2EStatus.OK  # wraps 14 -> 0
    assert chk.fresh(now=10) and not chk.fresh(now=10.5)
    assert chk.errors == 2
    assert chk.crc_failed(now=11) == E2EStatus.WRONG_CRC and chk.errors == 3


@pytest.mark.parametrize("max_delta", [1, 2])
def test_a_loss_across_the_counter_wrap_is_seen_as_the_loss_it_is(max_delta):
    """The sender's own counters (AliveCounters), one frame at every position of the cycle
    lost in turn, and runs of losses ending just past the wrap 14 -> 0: the receiver sees the
    same loss as away from the wrap (OK_SOME_LOST within max_delta - 1 lost frames, counted;
    WRONG_SEQUENCE beyond), never a repeat and never a clean OK."""
    for lost_run in range(1, 4):
        for first_lost in range(COUNTER_MODULO + 1):  # every counter value once, and past the wrap
            tx = AliveCounters()
            sent = [tx.next("EHA_SENSOR_A") for _ in range(2 * COUNTER_MODULO + 2)]
            kept = sent[:first_lost + 1] + sent[first_lost + 1 + lost_run:]
            chk = E2EChecker("EHA_SENSOR_A", timeout=100, max_delta_counter=max_delta)
            statuses = [chk.check(c, now=i) for i, c in enumerate(kept)]
            gap = statuses[first_lost + 1]
            expect = E2EStatus.OK_SOME_LOST if lost_run + 1 <= max_delta else E2EStatus.WRONG_SEQUENCE
            wraps = sent[first_lost] > sent[first_lost + 1 + lost_run]
            assert gap == expect, (lost_run, first_lost, wraps, sent[first_lost], sent[first_lost + 1 + lost_run])
            assert statuses[0] == E2EStatus.INITIAL
            assert all(st == E2EStatus.OK for i, st in enumerate(statuses[1:], 1) if i != first_lost + 1)
            assert chk.lost == (lost_run if expect == E2EStatus.OK_SOME_LOST else 0)
            assert chk.errors == (expect == E2EStatus.WRONG_SEQUENCE)


def _pack_le(fields):
    """Independent little-endian (Intel) bit packer: [(start_bit, length, raw)] -> 8 bytes."""
    word = 0
    for start, length, raw in fields:
        word |= (raw & ((1 << length) - 1)) << start
    return word.to_bytes(8, "little")


def test_golden_frames_match_the_documented_layout():
    # the layout of the DBC comments, packed by hand; the CRC over data ID lo, hi, bytes 1..7
    cmd = CODEC.encode("EHA_CMD", {"DigipotCode": 0xA5, "GateA": 1, "GateB": 0, "EmState": 3, "TickIndex": 0x1234},
                       9, scaling=False)
    body = _pack_le([(8, 4, 9), (16, 8, 0xA5), (24, 1, 1), (25, 1, 0), (26, 3, 3), (32, 16, 0x1234)])
    assert bytes(cmd.data[1:]) == body[1:]
    assert cmd.data[0] == crc8(bytes([0x00, 0x11]) + body[1:])  # data ID 0x1100
    sensor = CODEC.encode("EHA_SENSOR_A", {"CmdEcho": 9, "AdcSprungAcc": 0x123, "AdcUnsprungAcc": 0x456,
                                           "AdcDeflection": 0x789, "AdcGenCurrent": 0xABC}, 4, scaling=False)
    body = _pack_le([(8, 4, 4), (12, 4, 9), (16, 12, 0x123), (28, 12, 0x456), (40, 12, 0x789), (52, 12, 0xABC)])
    assert bytes(sensor.data[1:]) == body[1:]
    # pinned bytes: a change of the wire format shows here first
    assert cmd.data.hex() == "1009a50d34120000"
    assert sensor.data.hex() == "cf9423614589c7ab"
