"""The wire: DBC file, codec with E2E protection, transports (python-can, pyserial), the
controller-side sessions, the plant process (python -m hil.plant_server), logs, fault
injection, bench-rig configuration."""
