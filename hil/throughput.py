"""Lockstep throughput: simulated seconds per wall second, plant in a separate process.

    python -m hil.throughput [--transport slcan|socketcand|serial] [--ticks N] [--seed S] [--pty]
        [--pyserial-socket] [--substeps N] [--no-rx]

prints one JSON object: `lockstep_realtime_factor` (what `make bench` reports), microseconds
per tick split into the firmware tick (this process), and the rest (wire both ways, the
plant process's step and sensor model); for reference the plant step + sensor model timed
in this process with the same parameters, so `link_us_per_tick` ~ the cost of the wire; the
CPU time both processes spent per tick (both poll while the other works, hil.host.pollwait, so
`lockstep_cpu_bound_realtime_factor` = simulated time / their summed CPU time is a floor, not
what an idle machine would give); and `rx_cpu_us_per_frame`: the receive path alone (frames
sent in bursts and read back in this process), which shows python-can's slcan receive cost:
it reads one byte per pyserial `read(1)`: with pyserial's own socket:// handler that is a
Timeout object and two select() calls per byte (`rx_cpu_us_per_frame_stock_handler`); with
hil.serial_urls' buffered handler (what hil.transport registers) one recv_into() per burst
and a C call per byte (`rx_cpu_us_per_frame`).

Where one round trip went, measured on this 2-core VM with timestamps on both sides (medians,
us, ~180 in all at 5.5x real time): firmware tick 23; EHA_CMD encoded and sent (python-can
slcan + the TCP send) 27; to the plant's parse 17; plant: decode and checks 12, the plant
step (2 RK4 substeps) 20, sensor counts, frames and send 30; back to the controller 2;
python-can's per-byte slcan parse of the ack and EHA_SENSOR_A, decode and HAL 47. The same
code paths cost about half as much in a single-process microbenchmark (firmware tick 8.5,
plant period 30): the rest is the two processes sharing the machine.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

from hil import serial_urls
from hil.controller.session import LockstepSession, new_controller
from hil.controller.spawn import PlantProcess
from hil.host.pollwait import HOST
from hil.host.rtsched import host_cpu_ticks, steal_pct
from hil.plant.slcan import SlcanEndpoint
from hil.plant.socketcand import SocketcandEndpoint
from hil.transport import (
    LOOPBACK,
    FramedStreamEndpoint,
    StreamEndpoint,
    Transport,
    TransportConfig,
    TransportError,
    accept_one,
    listen_loopback,
    open_transport,
)
from hil.wire.codec import FrameCodec
from hil.wire.e2e import AliveCounters
from hil.wire.protocol import CONTROL_PERIOD_S
from plant_sim.params import load_params
from plant_sim.plant import ScalarPlant
from plant_sim.road import iso8608_road
from plant_sim.sensors import SensorModel


def plant_us_per_step(steps: int, seed: int, params: str = "paper_table1", substeps: int = 10) -> float:
    road = iso8608_road("C", 20.0, steps * CONTROL_PERIOD_S + 1.0, CONTROL_PERIOD_S, seed)
    plant = ScalarPlant(load_params(params), road, control_period_s=CONTROL_PERIOD_S, substeps=substeps)
    sensors = SensorModel(seed=seed)
    t0 = time.perf_counter()
    for i in range(steps):
        plant.advance(4.0, i % 2 == 0, False)
        sensors.adc_counts_of(plant)  # what the plant process does per period
    return 1e6 * (time.perf_counter() - t0) / steps


def loopback_pair(kind: str, buffered_socket: bool = True) -> tuple[Transport, StreamEndpoint]:
    """(controller transport, plant-side endpoint) of `kind` over 127.0.0.1 in this process."""
    endpoint_cls = {"slcan": SlcanEndpoint, "socketcand": SocketcandEndpoint, "serial": FramedStreamEndpoint}[kind]
    listener = listen_loopback(0)
    port = listener.getsockname()[1]
    box: list = []
    # the socketcand client waits for the server's greeting inside its constructor: accept
    # in a thread so both ends can make progress
    def accept() -> None:
        endpoint = endpoint_cls(accept_one(listener, 10.0))
        if isinstance(endpoint, SocketcandEndpoint):
            endpoint.wait_raw_mode(10.0)
        box.append(endpoint)

    acceptor = threading.Thread(target=accept, daemon=True)
    acceptor.start()
    channel = f"{LOOPBACK}:{port}" if kind == "socketcand" else f"socket://{LOOPBACK}:{port}"
    try:
        ctrl = open_transport(TransportConfig(kind=kind, channel=channel, buffered_socket=buffered_socket))
    finally:
        acceptor.join(10.0)
        listener.close()
    if not box:
        ctrl.close()
        raise TransportError(f"{kind}: the loopback peer was not accepted")
    return ctrl, box[0]


def receive_cpu_us_per_frame(kind: str, frames: int = 2000, burst: int = 20, buffered_socket: bool = True) -> float:
    """CPU time (this process: sender and receiver) per received 8-byte frame over loopback,
    frames sent in bursts and read back: the receive path alone, without the ping-pong."""
    codec, counters = FrameCodec(), AliveCounters()
    values = {"CmdEcho": 1, "AdcSprungAcc": 2000, "AdcUnsprungAcc": 2001, "AdcDeflection": 2002, "AdcGenCurrent": 2003}
    msgs = [codec.encode("EHA_SENSOR_A", values, counters.next("EHA_SENSOR_A"), scaling=False) for _ in range(frames)]
    ctrl, peer = loopback_pair(kind, buffered_socket)
    try:
        t0 = time.process_time()
        for i in range(0, frames, burst):
            with peer.batch():
                for m in msgs[i:i + burst]:
                    peer.send(m)
            for _ in range(len(msgs[i:i + burst])):
                if ctrl.recv(5.0) is None:
                    raise TransportError(f"{kind}: frame lost on loopback")
        return 1e6 * (time.process_time() - t0) / frames
    finally:
        ctrl.close()
        peer.close()


def measure_lockstep(transport: str = "slcan", ticks: int = 5000, seed: int = 1, warmup: int = 200,
                     pty: bool = False, buffered_socket: bool = True, substeps: int | None = None,
                     wait: str = "adaptive", firmware: str = "py") -> dict[str, float]:
    """One lockstep run against a spawned plant process; `wait` is how both ends wait for the
    other (hil.host.pollwait.WAIT_MODES), set in this process and passed to the plant."""
    duration = (ticks + warmup) * CONTROL_PERIOD_S + 1.0
    where = ["--pty"] if pty else ["--port", "0"]
    extra = ["--substeps", str(substeps)] if substeps is not None else []
    extra += ["--wait", wait]
    mode_before, HOST.mode = HOST.mode, wait
    try:
        return _measure(transport, ticks, seed, warmup, pty, buffered_socket, duration, where, extra, firmware)
    finally:
        HOST.mode = mode_before


def _measure(transport, ticks, seed, warmup, pty, buffered_socket, duration, where, extra,
             firmware="py") -> dict[str, float]:
    proc = PlantProcess(["--transport", transport, *where, "--seed", str(seed), "--duration", f"{duration:g}", *extra])
    link = open_transport(TransportConfig(kind=transport, channel=proc.channel_for(transport),
                                          buffered_socket=buffered_socket))
    try:
        session = LockstepSession(link, new_controller(firmware))
        session.start(seed=seed)
        cpu0 = time.process_time()
        session.run(warmup)
        session.wall_s = session.firmware_s = 0.0
        first = session.tick_index
        session.run(ticks)
        wall, fw = session.wall_s, session.firmware_s
        ctrl_cpu = time.process_time() - cpu0
        timeouts = session.stats.reply_timeouts
        session.stop()
    finally:
        link.close()
        proc.stop(10.0)
    n = session.tick_index - first
    plant_cpu = (proc.summary or {}).get("cpu_s_since_start", 0.0)
    used_substeps = int((proc.summary or {}).get("substeps", 10))
    plant_us = plant_us_per_step(min(ticks, 2000), seed, substeps=used_substeps)
    wire_and_plant = 1e6 * (wall - fw) / n
    return {
        "lockstep_realtime_factor": n * CONTROL_PERIOD_S / wall,
        "plant_substeps": float(used_substeps),
        "lockstep_us_per_tick": 1e6 * wall / n,
        "lockstep_firmware_us_per_tick": 1e6 * fw / n,
        "lockstep_wire_and_plant_us_per_tick": wire_and_plant,
        "plant_step_and_sensors_us": plant_us,
        "link_us_per_tick": wire_and_plant - plant_us,
        "lockstep_reply_timeouts": float(timeouts),
        # CPU time of both processes per tick (warm-up included): what the loop costs without
        # the waiting for other processes on a shared machine
        "lockstep_controller_cpu_us_per_tick": 1e6 * ctrl_cpu / (n + warmup),
        "lockstep_plant_cpu_us_per_tick": 1e6 * plant_cpu / (n + warmup),
        "lockstep_cpu_bound_realtime_factor": (n + warmup) * CONTROL_PERIOD_S / (ctrl_cpu + plant_cpu)
        if ctrl_cpu + plant_cpu > 0 else 0.0,
    }


def receive_cpu_us_per_frame_both(kind: str) -> dict[str, float]:
    """The receive path with pyserial's own socket:// handler and with hil.serial_urls' buffered
    one, side by side (only the handler differs; the URL and python-can's code are the same)."""
    try:
        stock = receive_cpu_us_per_frame(kind, buffered_socket=False)
    finally:
        serial_urls.register()
    return {"rx_cpu_us_per_frame_stock_handler": stock, "rx_cpu_us_per_frame": receive_cpu_us_per_frame(kind)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hil.throughput")
    ap.add_argument("--transport", choices=("slcan", "socketcand", "serial"), default="slcan")
    ap.add_argument("--ticks", type=int, default=5000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--pty", action="store_true", help="over a pty pair instead of socket://127.0.0.1")
    ap.add_argument("--pyserial-socket", action="store_true",
                    help="the lockstep run with pyserial's own socket:// handler instead of hil.serial_urls' buffered "
                         "one")
    ap.add_argument("--substeps", type=int, default=None, help="the plant process's --substeps (default: its own)")
    ap.add_argument("--no-rx", action="store_true", help="skip the receive-path figures")
    args = ap.parse_args(argv)
    host0 = host_cpu_ticks()
    result = measure_lockstep(args.transport, args.ticks, args.seed, pty=args.pty,
                              buffered_socket=not args.pyserial_socket, substeps=args.substeps)
    # hil.host.rtsched: read the host steal beside the factor
    result["lockstep_host_steal_pct"] = steal_pct(host0, host_cpu_ticks())
    if args.no_rx:
        pass
    elif args.transport == "socketcand":
        result["rx_cpu_us_per_frame"] = receive_cpu_us_per_frame(args.transport)
    else:
        result.update(receive_cpu_us_per_frame_both(args.transport))
    print(json.dumps({"transport": args.transport, "pty": args.pty,
                      "socket_handler": "pyserial" if args.pyserial_socket else "hil.serial_urls",
                      **result}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
