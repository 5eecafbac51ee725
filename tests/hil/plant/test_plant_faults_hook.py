"""The plant server's sensor_filter hook: a plant-side fault reaches the firmware over the
real wire (serial socket transport; the plant runs in a thread of this test)."""

from __future__ import annotations

import threading

from firmware_py.controller import FAULT_ADC_RANGE, Controller
from hil.controller.session import LockstepSession
from hil.plant.server import PlantConfig, PlantServer
from hil.transport import FramedStreamEndpoint, SerialTransport, accept_one, listen_loopback
from hil.wire.protocol import MODE_LOCKSTEP
from plant_sim.params import load_params


def test_adc_out_of_range_from_the_plant_puts_the_firmware_in_the_safe_state():
    fault_from = 120

    def open_sprung_sensor(step, counts, speed):
        if step >= fault_from:
            counts = list(counts)
            counts[0] = 4095  # an open accelerometer input reads full scale
        return counts, speed

    cfg = PlantConfig(params=load_params("paper_table1"), road_class="C", speed_m_s=20.0, seed=3,
                      duration_s=2.0, supercap_initial_v=None, mode=MODE_LOCKSTEP)
    server = PlantServer(cfg, sensor_filter=open_sprung_sensor)
    listener = listen_loopback(0)
    link = SerialTransport(f"socket://127.0.0.1:{listener.getsockname()[1]}")
    server.attach(FramedStreamEndpoint(accept_one(listener, 5.0)))
    listener.close()
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        session = LockstepSession(link, Controller())
        session.start(seed=3)
        session.run(fault_from + 10)
        session.stop()
    finally:
        link.close()
        thread.join(10.0)
    assert not thread.is_alive() and server.stop_reason in ("stop_frame", "peer_disconnected")
    first = next(e for e in session.fault_events if e.fault & FAULT_ADC_RANGE)
    # the firmware reads step k's samples at tick k: the fault shows at the tick of the first bad sample
    assert first.tick == fault_from
    assert not any(e.fault & FAULT_ADC_RANGE for e in session.fault_events if e.tick < fault_from)
    assert (session.hal.gate_a, session.hal.gate_b) == (False, False)


class _CorruptingLink:
    """The controller's transport, with every frame from the plant at the listed receive
    indices corrupted in flight (one flipped data bit)."""

    def __init__(self, link, corrupt_at):
        self.link, self.corrupt_at, self.n = link, set(corrupt_at), 0
        self.stats = link.stats

    def send(self, msg):
        self.link.send(msg)

    def batch(self):
        return self.link.batch()

    def recv(self, timeout):
        msg = self.link.recv(timeout)
        if msg is not None:
            if self.n in self.corrupt_at:
                msg.data[6] ^= 0x20
            self.n += 1
        return msg


def test_a_corrupt_sensor_frame_costs_one_tick_not_a_timeout():
    cfg = PlantConfig(params=load_params("paper_table1"), road_class="C", speed_m_s=20.0, seed=3,
                      duration_s=2.0, supercap_initial_v=None, mode=MODE_LOCKSTEP)
    server = PlantServer(cfg)
    listener = listen_loopback(0)
    link = SerialTransport(f"socket://127.0.0.1:{listener.getsockname()[1]}")
    server.attach(FramedStreamEndpoint(accept_one(listener, 5.0)))
    listener.close()
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        session = LockstepSession(_CorruptingLink(link, corrupt_at={150}), Controller(), reply_timeout_s=5.0)
        session.start(seed=3)
        session.run(200)
        session.stop()
    finally:
        link.close()
        thread.join(10.0)
    m = session.metrics()
    assert m["e2e_errors"] == 1 and m["reply_timeouts"] == 0 and m["ticks"] == 200
    assert server.step_index == 200  # both sides stayed in step
