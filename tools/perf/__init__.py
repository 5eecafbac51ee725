"""The benchmarks behind `make bench` (`python -m tools.perf --out out/bench.json`): one module per
area, each a `run(progress) -> dict` of named figures. Kept apart from the library so that
"bench" in the code means the rig and the vibration table."""
