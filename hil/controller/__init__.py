"""The controller end of the wire: the firmware behind a HAL that speaks frames (session), the
real-time loop (realtime), one-call lockstep runs (runner), starting the plant process (spawn),
wire-fault injection (faults) and the controller side of the vibration-table mode
(bench_session). Never imports hil.plant: the two ends meet only through frames."""
