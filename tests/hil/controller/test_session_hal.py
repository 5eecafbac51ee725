"""WireHal: what the firmware sees when sensor frames are on time, late, lost or corrupt,
driven with real encoded frames and the real firmware Controller (no plant needed)."""

from __future__ import annotations

import can
import pytest

from firmware_py import constants
from firmware_py.controller import FAULT_ADC_STALE, FAULT_SPEED_STALE, Controller
from firmware_py.hal import HAL_ERROR, HAL_OK, HAL_STALE, new_adc_buffer, new_speed_buffer
from hil.controller.session import SENSOR_A_TIMEOUT_TICKS, SENSOR_B_TIMEOUT_TICKS, WireHal
from hil.wire.codec import FrameCodec
from hil.wire.e2e import AliveCounters
from hil.wire.log import FrameLog, read_log

CODEC = FrameCodec()


class Feeder:
    """Plant-side frames as the session would receive them."""

    def __init__(self, hal: WireHal) -> None:
        self.hal = hal
        self.ctr = AliveCounters()
        self.k = 0

    def a(self, corrupt: bool = False, counter: int | None = None, echo: int = 15) -> None:
        c = self.ctr.next("EHA_SENSOR_A") if counter is None else counter
        values = {"CmdEcho": echo, "AdcSprungAcc": 2048 + self.k % 5, "AdcUnsprungAcc": 2047 + self.k % 3,
                  "AdcDeflection": 2046 + self.k % 7, "AdcGenCurrent": 2048 + self.k % 2}
        msg = CODEC.encode("EHA_SENSOR_A", values, c, scaling=False)
        self._deliver(msg, corrupt)

    def b(self, corrupt: bool = False) -> None:
        msg = CODEC.encode("EHA_SENSOR_B", {"AdcSupercapV": 1700, "VehicleSpeed": 2000, "PlantStep": self.k},
                           self.ctr.next("EHA_SENSOR_B"), scaling=False)
        self._deliver(msg, corrupt)

    def _deliver(self, msg: can.Message, corrupt: bool) -> None:
        if corrupt:
            msg.data[5] ^= 0x04
        try:
            frame = CODEC.decode(msg, scaling=False)
        except Exception:  # noqa: BLE001 - the session's path: a CRC failure marks the frame
            self.hal.crc_failed(CODEC.spec_by_id(msg.arbitration_id).name)
            return
        (self.hal.sensor_a if frame.name == "EHA_SENSOR_A" else self.hal.sensor_b)(frame)

    def step(self, a=True, b=None, corrupt_a=False) -> None:
        """The frames of one plant step, then the session moves to the next tick."""
        if b if b is not None else self.k % 10 == 0:
            self.b()
        if a:
            self.a(corrupt=corrupt_a)


def _read(hal):
    counts, speed = new_adc_buffer(), new_speed_buffer()
    return hal.read_adc(counts), hal.read_speed(speed), list(counts), speed[0]


def test_statuses_follow_the_frame_schedule():
    hal = WireHal(CODEC)
    f = Feeder(hal)
    f.step()
    adc, spd, counts, speed = _read(hal)
    assert (adc, spd) == (HAL_OK, HAL_OK) and counts[3] == 1700 and speed == 2000
    for k in range(1, 10):  # SENSOR_B only every 10th step: still on schedule
        hal.next_tick()
        f.k = k
        f.step()
        assert _read(hal)[:2] == (HAL_OK, HAL_OK), k
    # SENSOR_A missing this tick: stale (buffer kept), then an error past its timeout
    hal.next_tick()
    f.k = 10
    f.step(a=False)
    assert _read(hal)[0] == HAL_STALE
    for _ in range(SENSOR_A_TIMEOUT_TICKS):
        hal.next_tick()
    assert _read(hal)[0] == HAL_ERROR


def test_late_speed_goes_stale_then_error():
    hal = WireHal(CODEC)
    f = Feeder(hal)
    f.step()
    for k in range(1, SENSOR_B_TIMEOUT_TICKS + 2):
        hal.next_tick()
        f.k = k
        f.step(b=False)
        adc, spd, _, _ = _read(hal)
        expect = HAL_OK if k <= 10 else HAL_STALE if k <= SENSOR_B_TIMEOUT_TICKS else HAL_ERROR
        assert spd == expect, k
        assert adc == (HAL_ERROR if expect == HAL_ERROR else expect)


def test_corrupt_or_repeated_sensor_frame_is_an_error_this_tick():
    hal = WireHal(CODEC)
    f = Feeder(hal)
    f.step()
    hal.next_tick()
    f.k = 1
    f.step(corrupt_a=True)
    assert _read(hal)[0] == HAL_ERROR and hal.check_a.errors == 1
    hal.next_tick()
    f.k = 2
    f.step()
    assert _read(hal)[0] == HAL_OK
    hal.next_tick()
    f.k = 3
    f.a(counter=hal.check_a.last_counter)  # frozen sender: the same alive counter again
    assert _read(hal)[0] == HAL_ERROR


def test_a_late_answer_to_an_earlier_command_is_not_this_ticks_sample():
    hal = WireHal(CODEC)
    f = Feeder(hal)
    f.step()
    hal.next_tick()
    f.k = 1
    hal.expected_echo = 4  # the session just sent EHA_CMD with counter 4 ...
    f.a(echo=3)  # ... and the answer to command 3 arrives (it was late)
    assert not hal.a_new and hal.late_frames == 1 and _read(hal)[0] == HAL_STALE
    f.a(echo=4)
    assert hal.a_new and _read(hal)[0] == HAL_OK


def test_firmware_goes_to_the_safe_state_on_a_corrupt_frame():
    hal = WireHal(CODEC)
    ctl = Controller()
    f = Feeder(hal)
    for k in range(300):
        f.k = k
        f.step()
        ctl.tick(hal)
        hal.next_tick()
    assert not ctl.fault & (FAULT_ADC_STALE | FAULT_SPEED_STALE)
    f.k = 300
    f.step(corrupt_a=True)
    ctl.tick(hal)
    assert ctl.fault & FAULT_ADC_STALE
    assert (hal.gate_a, hal.gate_b, hal.digipot_code) == (False, False, constants.DIGIPOT_PASSIVE_CODE)


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_frame_log_round_trip_and_kept_after_an_error(tmp_path, suffix):
    path = tmp_path / f"log{suffix}"
    ctr = AliveCounters()
    sent = [CODEC.encode("EHA_CMD", {"DigipotCode": k, "GateA": 0, "GateB": 1, "EmState": 3, "TickIndex": k},
                         ctr.next("EHA_CMD"), scaling=False) for k in range(20)]
    with pytest.raises(RuntimeError):
        with FrameLog(path) as log:
            for i, m in enumerate(sent):
                (log.tx if i % 2 else log.rx)(m)
            raise RuntimeError("session failed half way")
    back = read_log(path)  # the frames logged before the failure are all there
    assert [bytes(m.data) for m in back] == [bytes(m.data) for m in sent]
    assert [m.is_rx for m in back] == [i % 2 == 0 for i in range(20)]
    assert [CODEC.decode(m).signals["TickIndex"] for m in back] == list(range(20))
    assert not list(tmp_path.glob(".*.part"))
