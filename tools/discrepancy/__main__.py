"""`python -m tools.discrepancy`: the same as `eha discrepancy`."""

import sys

from tools.commands.discrepancy import main

if __name__ == "__main__":
    sys.exit(main())
