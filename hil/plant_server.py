"""`python -m hil.plant_server`: the plant process's entry point (the code is hil.plant.server)."""

from hil.plant.fmu import end_process
from hil.plant.server import main

if __name__ == "__main__":
    end_process(main())
