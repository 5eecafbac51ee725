"""`python -m tools.discrepancy`: the same as `eha discrepancy`."""

import sys

from tools.cli import command_main


def main(argv: list[str] | None = None) -> int:
    return command_main("discrepancy", "python -m tools.discrepancy", argv)


if __name__ == "__main__":
    sys.exit(main())
