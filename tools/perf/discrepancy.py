"""`make bench` figures of the discrepancy workflow: `discrepancy_seconds`, the wall time of
`eha discrepancy` (read, analyse, PNG, JSON) on one 16 s force test at 1 kHz (target <= 20 s).

The file is a 0.5-3 Hz sweep with a soft oil column hidden in it: the slowest path of the
workflow (the column is simulated for every trial stiffness, and it has a rival, the sensor
delay, that must be refined too). It is made with plant_sim.effects, which is fine for a
timing figure; the correctness of the workflow is the business of tests/discrepancy."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

from plant_sim import effects as fx
from plant_sim.params import EffectsParams
from tools.commands import discrepancy
from tools.forcetest.file import ForceTest, write_forcetest

SWEEP = ((0.5, 0.030, 3), (1.0, 0.030, 4), (2.0, 0.025, 6), (3.0, 0.020, 9))  # 16 s


def sweep_motion(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x, v, a = (np.zeros_like(t) for _ in range(3))
    t0 = 0.0
    for f, amp, cycles in SWEEP:
        sel = (t >= t0) & (t < t0 + cycles / f)
        w = 2 * np.pi * f
        s = t[sel] - t0
        x[sel], v[sel], a[sel] = amp * np.sin(w * s), amp * w * np.cos(w * s), -amp * w * w * np.sin(w * s)
        t0 += cycles / f
    return x, v, a


def bench_file(path: Path, fs: float = 1000.0, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 16.0, 1.0 / fs)
    x, v, a = sweep_motion(t)
    law = fx.DamperLaw(500.0, 1000.0, 250.0)
    f = fx.rod_force_record(t, x, v, a, spring_n_per_m=13000.0, damper=law,
                            effects=EffectsParams(oil_compressibility_n_per_m=5e5))
    f = np.round((f + rng.normal(0.0, 3.0, len(t))) / 0.5) * 0.5
    return write_forcetest(path, ForceTest(t, x, f, metadata={"sample_rate_hz": f"{fs:g}"}))


def run(progress: Callable[[str], None]) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        csv = bench_file(Path(tmp) / "sweep16s.csv")
        progress("eha discrepancy on a 16 s, 1 kHz sweep with a hidden oil column")
        args = argparse.Namespace(csv=str(csv), json=str(Path(tmp) / "out.json"), params="paper_table1",
                                  no_png=False, quiet=True)
        printed = io.StringIO()
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(printed):  # the bench prints only its figures
            discrepancy.run(args)
        seconds = time.perf_counter() - t0
        report = json.loads((Path(tmp) / "out.json").read_text())
    named = [e["name"] for e in report["effects"]]
    progress(f"named {named}, gap {report['gap_before']:.4f} -> {report['gap_after']:.4f} in {seconds:.1f} s")
    return {"discrepancy_seconds": seconds,
            "discrepancy_gap_before": float(report["gap_before"]),
            "discrepancy_gap_after": float(report["gap_after"]),
            "discrepancy_named_hidden_effect": float(named == ["oil_compressibility"])}
