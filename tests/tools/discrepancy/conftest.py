"""Bench files for the discrepancy tests, generated once per session into a temp directory."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

import bench_files  # noqa: E402  (the generator lives beside the tests, not in a package)


@pytest.fixture(scope="session")
def bench_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("bench_files")


@pytest.fixture(scope="session")
def bench_file(bench_dir):
    made: dict[str, Path] = {}

    def make(name: str) -> Path:
        if name not in made:
            case = next(c for c in bench_files.CASES if c.name == name)
            made[name] = bench_files.write_bench_file(case, bench_dir / f"{name}.csv")
        return made[name]
    return make
