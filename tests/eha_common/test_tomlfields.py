"""The one typed-field reader of the calibration and firmware-design files: values of the
right kind come back converted, anything else is refused naming file, section, key and kind,
with the caller's error class."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from eha_common.errors import InputError
from eha_common.tomlfields import check_known, typed_field


class FileError(InputError):
    pass


def _read(value, kind):
    return typed_field("f.toml", "[sec]", {"k": value}, "k", kind, FileError)


@pytest.mark.parametrize("value,kind,expected", [
    ("x", str, "x"), (True, bool, True), (3, int, 3), (3.0, int, 3), (2, float, 2.0), (0.5, float, 0.5),
    ([1, 2.5], list, (1.0, 2.5)),
])
def test_values_of_the_kind_come_back_converted(value, kind, expected):
    got = _read(value, kind)
    assert got == expected and type(got) is type(expected)


@pytest.mark.parametrize("value,kind,says", [
    (1, str, "expected a string"), (1, bool, "expected true or false"), (True, int, "expected a number"),
    ("3", float, "expected a number"), (3.5, int, "expected an integer"), (math.inf, float, "finite"),
    (math.nan, float, "finite"), ([1, -2], list, "positive numbers"), ([True], list, "positive numbers"),
    ("1,2", list, "positive numbers"),
])
def test_wrong_values_name_the_file_field_and_kind(value, kind, says):
    with pytest.raises(FileError, match=r"f\.toml: \[sec\]\.k = .*" + says):
        _read(value, kind)


def test_a_missing_key_and_an_unknown_key_are_named():
    with pytest.raises(FileError, match=r"f\.toml: \[sec\]\.k is missing"):
        typed_field("f.toml", "[sec]", {}, "k", float, FileError)
    with pytest.raises(FileError, match=r"f\.toml: \[sec\] unknown key\(s\) kk; expected: k"):
        check_known("f.toml", "[sec]", {"k": 1, "kk": 2}, ("k",), FileError)
    check_known("f.toml", "[sec]", {"k": 1}, ("k",), FileError)


@given(st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True)))
def test_numbers_are_finite_floats_or_refused(v):
    if math.isfinite(v):
        assert _read(v, float) == float(v)
    else:
        with pytest.raises(FileError):
            _read(v, float)


@pytest.mark.parametrize("content,says", [(b"\xff\xfe not text", "not UTF-8 text"), (b"a = [1,", "not valid TOML")])
def test_every_toml_file_of_the_project_names_a_file_that_cannot_be_read(tmp_path, content, says):
    from eha_common.errors import ParameterError
    from plant_sim.params import load_params
    from plant_sim.sensors import CalibrationError, load_calibration
    from tools.firmware.gains import DesignFileError, load_design

    bad = tmp_path / "bad.toml"
    bad.write_bytes(content)
    loaders = ((load_params, ParameterError), (load_calibration, CalibrationError), (load_design, DesignFileError))
    for load, error in loaders:
        with pytest.raises(error, match=f"bad.toml: {says}"):
            load(bad)
    with pytest.raises(CalibrationError, match="no such calibration file"):
        load_calibration(tmp_path / "missing.toml")
    with pytest.raises(DesignFileError, match="is a directory"):
        load_design(tmp_path)
