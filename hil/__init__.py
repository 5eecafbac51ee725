"""The wire: DBC file, codec with E2E protection, transports (python-can, pyserial), the
controller end (sessions, real time, fault injection, replay), the plant end (the plant
process, `python -m hil.plant_server`, its adapter emulations and faults), the live view and
how a loop behaves on its host.

Rooms (each package's and module's docstring has the detail; docs/architecture.md draws them):

* `eha.dbc`: the frame set (ids, layout, ranges, cycle times `GenMsgCycleTime`, E2E data IDs
  `E2EDataID`, the value tables of HIL_CTRL / HIL_ACK).
* `wire/`: what both ends share: `e2e` (CRC-8 0x1D, alive counters, `E2EChecker`), `codec`
  (`FrameCodec`: strict encode/decode, compiled fast path), `protocol` (command and mode
  values, the wire's period, fault and vibration-table argument syntax in the wire's own
  terms), `log` (BLF/ASC `FrameLog`, session records), `busload`. It imports no plant_sim.
* `transport/`: the `Transport` contract (`base`), the python-can backend (`canbus`), the
  COBS + CRC-16 serial link (`seriallink`), plant-side byte streams (`stream`),
  `open_transport(TransportConfig)` (`registry`).
* `host/`: `rtsched` (SCHED_FIFO, CPU pinning, host steal), `pollwait` (poll-then-block waits),
  `stopping` (SIGINT / SIGTERM / SIGHUP as a stop request).
* `controller/`: `session` (`WireHal`, `LockstepSession`), `realtime` (`run_realtime`, what
  `eha rig` runs), `runner` (`run_lockstep`), `spawn` (`PlantProcess`), `faults`
  (`FaultTransport`), `bench_session` (drives the vibration-table mode), `livefeed` (the
  loop's samples for the live view), `replay` (a logged session through a firmware build).
* `plant/`: `server` (the plant process), `link` (flags, listener, stdout protocol), `slcan` /
  `socketcand` (adapter emulations), `faults` (`PlantFaults`), `bench_mode` (the vibration
  table, `EHA_DAQ` samples).
* `live/`: the live view of a running session (`ring`, the shared-memory ring; `server`, its
  server process; `address`, the `--live` flags; `static/`, the page).
* `serial_urls/`: `register()`: pyserial's `socket://` served by a buffered handler through
  `serial.protocol_handler_packages` (python-can's slcan reads byte by byte).
* `plant_server`, `busload`: the entry points `python -m hil.plant_server` and
  `python -m hil.busload`; `throughput`: the lockstep throughput benchmark with its entry point
  `python -m hil.throughput` (`make bench` runs it through tools.perf.sessions).

`hil.controller` and `hil.plant` never import each other (an import-linter contract): they
run in different OS processes and meet only through frames.

Frame set (classic CAN, 11-bit ids, 8 bytes, 1 Mbit/s; CTRL = controller, PLANT = plant or rig):

| id | name | from | cycle | content |
| --- | --- | --- | --- | --- |
| 0x010 | HIL_CTRL | CTRL | event | command (reset/start/stop), mode, seed |
| 0x011 | HIL_ACK | PLANT | event | acked command, mode, result, seed |
| 0x020 | HIL_DIAG | PLANT | 100 ms | link errors, E2E errors, missed commands |
| 0x100 | EHA_CMD | CTRL | 1 ms | digipot code, gate A, gate B, EM state, tick index |
| 0x110 | EHA_SENSOR_A | PLANT | 1 ms | ADC 0 sprung acc, 1 unsprung acc, 2 deflection, 4 gen current; command echo |
| 0x111 | EHA_SENSOR_B | PLANT | 10 ms | ADC 3 supercap voltage, vehicle speed (0.01 m/s), plant step index |
| 0x120 | EHA_STATUS | CTRL | 10 ms | fault word, desired force, tick index |
| 0x121 | EHA_ESTIMATE | CTRL | 10 ms | Kalman estimate of x2-x1, x2', x1-z, x1' with saturation flags |

Bus load 31.2 % at 1 Mbit/s with worst-case stuffing (`python -m hil.busload`).
"""

from eha_common import deferred_asammdf

deferred_asammdf.install()
