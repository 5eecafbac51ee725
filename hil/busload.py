"""`python -m hil.busload`: the bus-load table's entry point (the code is hil.wire.busload)."""

from hil.wire.busload import main

if __name__ == "__main__":
    raise SystemExit(main())
