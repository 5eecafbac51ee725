"""The force-characteristic test file (docs/workflows.md describes its format): reader,
writer, and the rod kinematics derived from it. Read by `eha identify` and `eha discrepancy`, written by
`eha log2csv` and by anything that records a displacement-controlled test.

Format (UTF-8 text):

    # sample_rate_hz: 1000            optional `# key: value` comment lines, before the header
    # source: ES-6-230 table, 1 Hz / 30 mm
    time_s,displacement_m,force_N,velocity_m_s,current_A      one header row, comma separated
    0.000,0.0,12.5,0.188,0.0                                   then numbers, one sample a row

Required columns: time_s (strictly increasing), displacement_m (imposed rod displacement,
+ = extension), force_N (load-cell rod force, + = resisting + displacement). Optional:
velocity_m_s (rod velocity; differentiated from displacement when absent) and current_A
(generator loop current). Columns may come in any order; other columns are ignored. If
`sample_rate_hz` is given it must agree with the time column within 1 %.

Anything else (missing column, empty or non-numeric cell, NaN/inf, time not increasing, fewer
than MIN_SAMPLES rows) is a ForceTestFormatError naming the file and the line or column.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from eha_common.errors import InputError
from eha_common.fileio import write_text_atomic

REQUIRED = ("time_s", "displacement_m", "force_N")
OPTIONAL = ("velocity_m_s", "current_A")
MIN_SAMPLES = 200
#: the derivative filter spans this much time: wide enough to beat displacement-sensor noise,
#: short against the 3 Hz upper end of the test (a 25 ms window attenuates 3 Hz by < 0.2 %)
DERIVATIVE_WINDOW_S = 0.025


class ForceTestFormatError(InputError):
    """A force-test file that does not follow the format."""


@dataclass(frozen=True)
class ForceTest:
    """One displacement-controlled force test, as arrays of equal length."""
    time_s: np.ndarray
    displacement_m: np.ndarray
    force_n: np.ndarray
    velocity_m_s: np.ndarray | None = None
    current_a: np.ndarray | None = None
    metadata: dict[str, str] = field(default_factory=dict)
    source: str = "<memory>"

    def __len__(self) -> int:
        return len(self.time_s)

    @property
    def sample_rate_hz(self) -> float:
        return float((len(self.time_s) - 1) / (self.time_s[-1] - self.time_s[0]))

    def kinematics(self) -> tuple[np.ndarray, np.ndarray]:
        """Rod velocity and acceleration. A logged velocity is used as it is; otherwise both
        come from a Savitzky-Golay derivative of the displacement (cubic, DERIVATIVE_WINDOW_S
        wide), which does not lag and rejects sensor noise."""
        from scipy.signal import savgol_filter  # here: a bad file is rejected without this import

        dt = 1.0 / self.sample_rate_hz
        win = max(5, int(round(DERIVATIVE_WINDOW_S / dt)) | 1)
        if win > len(self):
            win = len(self) if len(self) % 2 else len(self) - 1
        x = self.displacement_m
        if self.velocity_m_s is not None:
            v = self.velocity_m_s
            a = savgol_filter(v, win, 3, deriv=1, delta=dt)
        else:
            v = savgol_filter(x, win, 3, deriv=1, delta=dt)
            a = savgol_filter(x, win, 3, deriv=2, delta=dt)
        return v, a

    def sliced(self, start: int, stop: int) -> "ForceTest":
        def cut(arr: np.ndarray | None) -> np.ndarray | None:
            return None if arr is None else arr[start:stop]
        return ForceTest(self.time_s[start:stop], self.displacement_m[start:stop],
                         self.force_n[start:stop], cut(self.velocity_m_s), cut(self.current_a),
                         dict(self.metadata), self.source)


def read_forcetest(path: str | Path) -> ForceTest:
    """Read and validate a force-test file."""
    path = Path(path)
    name = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ForceTestFormatError(f"{name}: no such file") from None
    except IsADirectoryError:
        raise ForceTestFormatError(f"{name}: is a directory, expected a force-test CSV file") from None
    except UnicodeDecodeError as exc:
        raise ForceTestFormatError(f"{name}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    return parse_forcetest(text, name)


def parse_forcetest(text: str, name: str = "<text>") -> ForceTest:
    lines = text.splitlines()
    metadata: dict[str, str] = {}
    header_idx = None
    for idx, raw in enumerate(lines):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            body = line[1:].strip()
            if ":" in body:
                key, _, value = body.partition(":")
                metadata[key.strip()] = value.strip()
            continue
        header_idx = idx
        break
    if header_idx is None:
        raise ForceTestFormatError(f"{name}: no header row; expected a row naming the columns "
                                   f"{', '.join(REQUIRED)}")
    header = [h.strip() for h in lines[header_idx].split(",")]
    seen: set[str] = set()
    for h in header:
        if h in seen:
            raise ForceTestFormatError(f"{name}: line {header_idx + 1}: column {h!r} appears twice")
        seen.add(h)
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise ForceTestFormatError(f"{name}: line {header_idx + 1}: missing column(s) "
                                   f"{', '.join(missing)}; header has {', '.join(header)}; "
                                   f"expected {', '.join(REQUIRED)} (optional {', '.join(OPTIONAL)})")
    wanted = [c for c in REQUIRED + OPTIONAL if c in header]
    col_idx = {c: header.index(c) for c in wanted}
    rows: list[list[float]] = []
    row_lines: list[int] = []
    for idx in range(header_idx + 1, len(lines)):
        line = lines[idx].strip()
        if not line:
            continue
        lineno = idx + 1
        if line.startswith("#"):
            raise ForceTestFormatError(f"{name}: line {lineno}: comment line after the header; "
                                       "comments go before the header row")
        cells = [c.strip() for c in line.split(",")]
        if len(cells) != len(header):
            raise ForceTestFormatError(f"{name}: line {lineno}: {len(cells)} cells, expected "
                                       f"{len(header)} as in the header")
        row = []
        for c in wanted:
            cell = cells[col_idx[c]]
            try:
                value = float(cell)
            except ValueError:
                raise ForceTestFormatError(f"{name}: line {lineno}, column {c}: {cell!r} is not a number") from None
            if not math.isfinite(value):
                raise ForceTestFormatError(f"{name}: line {lineno}, column {c}: {cell!r}: expected a finite number")
            row.append(value)
        rows.append(row)
        row_lines.append(lineno)
    if len(rows) < MIN_SAMPLES:
        raise ForceTestFormatError(f"{name}: {len(rows)} data rows, expected at least {MIN_SAMPLES}")
    data = np.array(rows, dtype=float)
    cols = {c: data[:, i] for i, c in enumerate(wanted)}
    t = cols["time_s"]
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        raise ForceTestFormatError(f"{name}: line {row_lines[k]}, column time_s: {t[k]!r} does not "
                                   f"increase on the previous row ({t[k - 1]!r})")
    test = ForceTest(t, cols["displacement_m"], cols["force_N"], cols.get("velocity_m_s"),
                     cols.get("current_A"), metadata, name)
    if "sample_rate_hz" in metadata:
        raw_rate = metadata["sample_rate_hz"]
        try:
            rate = float(raw_rate)
        except ValueError:
            raise ForceTestFormatError(f"{name}: comment sample_rate_hz: {raw_rate!r} is not a number") from None
        if not (math.isfinite(rate) and rate > 0):
            raise ForceTestFormatError(f"{name}: comment sample_rate_hz: {raw_rate!r}: expected a positive number")
        actual = test.sample_rate_hz
        if abs(actual - rate) > 0.01 * rate:
            raise ForceTestFormatError(f"{name}: comment sample_rate_hz: {rate:g} but the time_s column "
                                       f"has {actual:.6g} Hz")
    return test


def format_forcetest(test: ForceTest, metadata: dict[str, str] | None = None) -> str:
    """The file text of a force test; `metadata` (or test.metadata) become comment lines."""
    meta = dict(test.metadata if metadata is None else metadata)
    meta.setdefault("sample_rate_hz", f"{test.sample_rate_hz:.6g}")
    lines = [f"# {k}: {v}" for k, v in meta.items()]
    cols = [("time_s", test.time_s), ("displacement_m", test.displacement_m), ("force_N", test.force_n)]
    if test.velocity_m_s is not None:
        cols.append(("velocity_m_s", test.velocity_m_s))
    if test.current_a is not None:
        cols.append(("current_A", test.current_a))
    lines.append(",".join(c for c, _ in cols))
    table = np.column_stack([np.asarray(a, dtype=float) for _, a in cols])
    lines.extend(",".join(f"{v:.9g}" for v in row) for row in table.tolist())
    return "\n".join(lines) + "\n"


def write_forcetest(path: str | Path, test: ForceTest, metadata: dict[str, str] | None = None) -> Path:
    """Write a force test atomically (eha_common.fileio)."""
    return write_text_atomic(path, format_forcetest(test, metadata))
