"""One module per `eha` command: `add_arguments(parser)` and `run(args) -> int`, registered in
tools.cli."""
