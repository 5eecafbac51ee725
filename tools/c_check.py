"""`python -m tools.c_check` (`make c-check`): hands on to tools.firmware.c_check."""

import sys

from tools.firmware.c_check import main

if __name__ == "__main__":
    sys.exit(main())
