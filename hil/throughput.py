"""`python -m hil.throughput`: the lockstep throughput benchmark's entry point. The benchmark
is tools.perf.throughput (benchmarks live apart from the library); this module only keeps the
command people already run."""

from tools.perf.throughput import main

if __name__ == "__main__":
    raise SystemExit(main())
