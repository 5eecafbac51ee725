"""The force-test file format: round trip, and every kind of bad file rejected with the file
and the line/column named (ForceTestFormatError is an InputError: exit 2 at the CLI)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eha_common.errors import InputError
from tools.forcetest.file import (
    MIN_SAMPLES,
    ForceTest,
    ForceTestFormatError,
    format_forcetest,
    parse_forcetest,
    read_forcetest,
    write_forcetest,
)


def _test(n=400, fs=1000.0, with_optional=True) -> ForceTest:
    t = np.arange(n) / fs
    x = 0.03 * np.sin(2 * np.pi * t)
    v = 0.03 * 2 * np.pi * np.cos(2 * np.pi * t)
    f = 13000 * x + 500 * v
    return ForceTest(t, x, f, v if with_optional else None, 0.1 * v if with_optional else None,
                     {"sample_rate_hz": "1000", "rig": "ES-6-230"})


def test_round_trip(tmp_path):
    path = write_forcetest(tmp_path / "a.csv", _test())
    back = read_forcetest(path)
    orig = _test()
    assert np.allclose(back.time_s, orig.time_s) and np.allclose(back.force_n, orig.force_n)
    assert np.allclose(back.velocity_m_s, orig.velocity_m_s) and np.allclose(back.current_a, orig.current_a)
    assert back.metadata == {"sample_rate_hz": "1000", "rig": "ES-6-230"}
    assert back.sample_rate_hz == pytest.approx(1000.0)
    text = path.read_text()
    assert text.splitlines()[2] == "time_s,displacement_m,force_N,velocity_m_s,current_A"


def test_optional_columns_any_order_and_extra_columns_ignored():
    ft = parse_forcetest("force_N,time_s,displacement_m,note\n" + "\n".join(
        f"{2.0 * i},{i * 1e-3},{1e-5 * i},7" for i in range(MIN_SAMPLES)), "x.csv")
    assert ft.velocity_m_s is None and ft.current_a is None
    assert ft.force_n[3] == 6.0 and ft.time_s[3] == pytest.approx(3e-3)


def _bad(text: str, *fragments: str):
    with pytest.raises(ForceTestFormatError) as exc:
        parse_forcetest(text, "bench.csv")
    msg = str(exc.value)
    assert msg.startswith("bench.csv")
    for frag in fragments:
        assert frag in msg, msg
    assert isinstance(exc.value, InputError)


def _good_lines(n=MIN_SAMPLES):
    return [f"{i * 1e-3:.6f},{1e-5 * i:.6g},{3.0 * i:.6g}" for i in range(n)]


def test_bad_files_name_line_and_column():
    header = "time_s,displacement_m,force_N"
    _bad("time_s,force_N\n" + "\n".join("1,2" for _ in range(300)), "line 1", "missing column", "displacement_m")
    lines = _good_lines()
    lines[10] = "0.010000,nan,30"
    _bad("\n".join([header] + lines), "line 12", "column displacement_m", "finite")
    lines = _good_lines()
    lines[20] = "0.020000,0.0002,abc"
    _bad("\n".join(["# sample_rate_hz: 1000", header] + lines), "line 23", "column force_N", "not a number")
    lines = _good_lines()
    lines[30] = lines[29]
    _bad("\n".join([header] + lines), "line 32", "column time_s", "does not increase")
    _bad("\n".join([header] + _good_lines(50)), "50 data rows", f"at least {MIN_SAMPLES}")
    lines = _good_lines()
    lines[5] = "0.005,1"
    _bad("\n".join([header] + lines), "line 7", "2 cells, expected 3")
    _bad("# only comments\n", "no header row")
    _bad("\n".join(["# sample_rate_hz: 500", header] + _good_lines()), "sample_rate_hz: 500", "1000")
    _bad("\n".join(["time_s,time_s,displacement_m,force_N"]), "appears twice")
    lines = _good_lines()
    lines[3] = ",".join(["0.003", "", "9"])
    _bad("\n".join([header] + lines), "line 5", "column displacement_m")


def test_missing_file_and_non_utf8(tmp_path):
    with pytest.raises(ForceTestFormatError, match="no such file"):
        read_forcetest(tmp_path / "nope.csv")
    p = tmp_path / "bin.csv"
    p.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ForceTestFormatError, match="not UTF-8"):
        read_forcetest(p)


@settings(max_examples=30, deadline=None)
@given(fs=st.sampled_from([500.0, 1000.0, 2000.0]),
       force=st.lists(st.floats(-5e3, 5e3, allow_nan=False), min_size=MIN_SAMPLES, max_size=MIN_SAMPLES + 20))
def test_format_parse_round_trip_property(fs, force):
    n = len(force)
    t = np.arange(n) / fs
    ft = ForceTest(t, np.zeros(n), np.array(force))
    back = parse_forcetest(format_forcetest(ft), "p.csv")
    assert np.allclose(back.force_n, ft.force_n, rtol=1e-8, atol=1e-9)
    assert back.metadata["sample_rate_hz"] == f"{fs:g}"


@settings(max_examples=150, deadline=None)
@given(noise=st.lists(st.tuples(st.integers(0, MIN_SAMPLES + 5),
                                st.text(alphabet="0123456789.,-eE#naif \t:x", max_size=12)), max_size=6))
def test_parser_never_fails_other_than_format_error(noise):
    """Any corruption of a good file is either still a good file or a ForceTestFormatError
    naming the file: never another exception (a parser fed by a rig must not crash)."""
    lines = ["# sample_rate_hz: 1000", "time_s,displacement_m,force_N"] + [
        f"{i * 1e-3:.6f},{1e-5 * i:.6g},{3.0 * i:.6g}" for i in range(MIN_SAMPLES + 5)]
    for pos, text in noise:
        lines.insert(min(pos + 2, len(lines)), text)
    try:
        ft = parse_forcetest("\n".join(lines), "fuzz.csv")
    except ForceTestFormatError as exc:
        assert str(exc).startswith("fuzz.csv")
    else:
        assert len(ft) >= MIN_SAMPLES and np.all(np.diff(ft.time_s) > 0)
