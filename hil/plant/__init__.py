"""The plant end of the wire: the plant process (server, `python -m hil.plant_server`), its link
(link), the adapter emulations it offers (slcan, socketcand), plant-side faults (faults) and the
vibration-table mode (bench_mode). Never imports hil.controller."""
