"""The wire: DBC file, codec with E2E protection, transports (python-can, pyserial), the
controller-side sessions, the plant process (python -m hil.plant_server), logs, fault
injection, bench-rig configuration.

Modules (each docstring has the detail):

| module | owns |
| --- | --- |
| `eha.dbc` | the frame set: ids, layout, ranges, cycle times (`GenMsgCycleTime`), E2E data IDs (`E2EDataID`) |
| `codec` | `FrameCodec.encode(name, signals, counter)` / `.decode(msg)`: strict, E2E profile 1A (CRC-8 0x1D init 0x00 xor 0x00 over data ID lo, hi, bytes 1..7; counter 0..14); `AliveCounters`; `E2EChecker` (receiver: sequence + timeout) |
| `busload` | worst-case stuffed bits per frame, bus load from the DBC (`python -m hil.busload`) |
| `transport` | `Transport` (send / recv(timeout) / close), `CanTransport`, `SerialTransport` (COBS + CRC-16), plant-side `FramedStreamEndpoint`, registry `open_transport(TransportConfig)` |
| `serial_urls` | `register()`: pyserial's `socket://` served by a buffered handler (`serial_urls.protocol_socket`) through `serial.protocol_handler_packages`; `hil.transport` calls it before opening a `socket://` channel (python-can's slcan reads byte by byte) |
| `slcan_server` | `SlcanEndpoint`: the plant side's SLCAN/LAWICEL adapter emulation |
| `socketcand_server` | `SocketcandEndpoint`: the plant side's socketcand daemon emulation (python-can's bulk-reading CAN-over-TCP client) |
| `plant_server` | `python -m hil.plant_server`: ScalarPlant + SensorModel behind the frames (lockstep or real time) |
| `plant_link` | what the plant process's modes share: the link flags, the listener (127.0.0.1 or a pty), the stdout protocol, the serve loop |
| `spawn` | `PlantProcess`: start/stop the plant process, read its stdout protocol |
| `session` | `WireHal` (firmware_py.hal.Hal over frames), `LockstepSession` |
| `runner` | `run_lockstep(LockstepRun)`: spawn + session + BLF log + session record + plant truth CSV |
| `realtime` | `RealtimeSession` (the firmware on its own 1 kHz clock, jitter / overrun statistics, host steal), `run_realtime(RealtimeRun)` (what `eha rig` runs) |
| `faults` | `FaultTransport` (drop, delay, duplicate, bad CRC, stale alive counter, disconnect), `PlantFaults` behind the plant server's `--fault NAME@START[-END]` |
| `log` | `FrameLog` (BLF/ASC; `hold()` / `drain()` for real-time loops), `read_log`, `write_session_record` |
| `rtsched` | `apply_realtime(RealtimeSched(priority, cpu))`: SCHED_FIFO and CPU pinning for the real-time loops (`--rt-priority`, `--cpu`), refusals recorded; `host_cpu_ticks` / `steal_pct`: the hypervisor's steal during a run |
| `pollwait` | `wait_readable`: poll briefly before blocking (a lockstep round trip without scheduler wake-ups) |
| `bench_mode` | the plant process's force-test mode (`--mode bench`: the vibration table, `EHA_DAQ` samples) |
| `throughput` | `python -m hil.throughput`: lockstep simulated s per wall s, CPU per tick, receive cost per frame |

Frame set (classic CAN, 11-bit ids, 8 bytes, 1 Mbit/s; CTRL = controller, PLANT = plant or rig):

| id | name | from | cycle | content |
| --- | --- | --- | --- | --- |
| 0x010 | HIL_CTRL | CTRL | event | command (reset/start/stop), mode, seed |
| 0x011 | HIL_ACK | PLANT | event | acked command, mode, result, seed |
| 0x020 | HIL_DIAG | PLANT | 100 ms | link errors, E2E errors, missed commands |
| 0x100 | EHA_CMD | CTRL | 1 ms | digipot code, gate A, gate B, EM state, tick index |
| 0x110 | EHA_SENSOR_A | PLANT | 1 ms | ADC 0 sprung acc, 1 unsprung acc, 2 deflection, 4 gen current; echo of the applied command's counter |
| 0x111 | EHA_SENSOR_B | PLANT | 10 ms | ADC 3 supercap voltage, vehicle speed (0.01 m/s), plant step index |
| 0x120 | EHA_STATUS | CTRL | 10 ms | fault word, desired force, tick index |
| 0x121 | EHA_ESTIMATE | CTRL | 10 ms | Kalman estimate of x2-x1, x2', x1-z, x1' with saturation flags |

Bus load 31.2 % at 1 Mbit/s with worst-case stuffing (`python -m hil.busload`).
"""
