import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eha_common.errors import ParameterError
from plant_sim.params import SECTIONS, dumps_params, load_params, params_from_dict, resolve_params_path


def test_shipped_sets_load_and_differ():
    t1 = load_params("paper_table1")
    before = load_params("before")
    assert t1.eha.piston_area_m2 == 7.66e-4
    assert before.eha.motor_displacement_ml_per_rev == 4.6
    assert t1.hash != before.hash


def test_derived_quantities_match_paper_notes():
    p = load_params("paper_table1")
    # C2 ~ 250 N s^2/m^2 at Table 1 (docs/physics.md#baseline-parameters), m_J ~ 26 kg (item 5)
    assert p.eha.pipeline_coefficient_n_s2_per_m2 == pytest.approx(253, rel=0.02)
    assert p.eha.reflected_mass_kg == pytest.approx(26, rel=0.05)
    assert p.generator.ke_si_v_s_per_rad == pytest.approx(8.28e-3 * 60 / (2 * math.pi))


def test_round_trip_through_toml(tmp_path):
    p = load_params("paper_table1")
    f = tmp_path / "x.toml"
    f.write_text(dumps_params(p, {"made_by": "test"}))
    q = load_params(f)
    assert q.hash == p.hash and q.to_dict() == p.to_dict()


def _base():
    return load_params("paper_table1").to_dict()


def test_unknown_key_names_file_and_field(tmp_path):
    d = _base()
    d["eha"]["piston_aera_m2"] = 1.0
    with pytest.raises(ParameterError, match=r"mine.toml: \[eha\] unknown key\(s\) piston_aera_m2"):
        params_from_dict(d, source="mine.toml")


def test_missing_field_is_named():
    d = _base()
    del d["quarter_car"]["sprung_mass_kg"]
    with pytest.raises(ParameterError, match=r"\[quarter_car\]\.sprung_mass_kg is missing"):
        params_from_dict(d)


def test_missing_file_lists_shipped_sets():
    with pytest.raises(ParameterError, match="paper_table1"):
        resolve_params_path("no_such_set")


@settings(max_examples=200, deadline=None)
@given(section=st.sampled_from(["quarter_car", "eha", "generator", "storage"]),
       data=st.data())
def test_any_value_outside_its_range_is_rejected_naming_the_field(section, data):
    cls = SECTIONS[section]
    numeric = [f for f in cls.__dataclass_fields__.values()
               if "choices" not in f.metadata and f.metadata.get("lo") is not None]
    f = data.draw(st.sampled_from(numeric))
    lo = f.metadata["lo"]
    bad = data.draw(st.floats(min_value=-1e9, max_value=lo, allow_nan=False)
                    .filter(lambda v: v < lo or (f.metadata["lo_open"] and v == lo)))
    d = _base()
    d[section][f.name] = int(bad) if f.metadata.get("integer") and float(bad).is_integer() else bad
    with pytest.raises(ParameterError, match=rf"\[{section}\]\.{f.name}"):
        params_from_dict(d)


# fields with a relation to another field of the set, checked after the ranges
RELATED = {"supercap_initial_v", "supercap_max_v", "battery_ocv_full_v", "battery_ocv_empty_v",
           "passive_resistance_ohm", "digipot_max_ohm", "digipot_wiper_ohm"}


@settings(max_examples=200, deadline=None)
@given(section=st.sampled_from(["quarter_car", "eha", "generator", "storage"]), data=st.data())
def test_any_value_inside_its_range_is_accepted_and_survives_a_file(section, data, tmp_path_factory):
    """Any value inside a field's declared range, its closed ends included, is accepted, lands
    in that field only, and comes back from the written file unchanged."""
    cls = SECTIONS[section]
    numeric = [f for f in cls.__dataclass_fields__.values()
               if "choices" not in f.metadata and f.metadata.get("lo") is not None and f.name not in RELATED]
    f = data.draw(st.sampled_from(numeric))
    m = f.metadata
    lo, hi = m["lo"], m.get("hi")
    top = hi if hi is not None else max(10.0 * abs(lo), 1.0) + lo
    if m.get("integer"):
        value = data.draw(st.integers(min_value=math.floor(lo) + (1 if m.get("lo_open") or lo % 1 else 0),
                                      max_value=math.ceil(top) - (1 if m.get("hi_open") or top % 1 else 0)))
    else:
        ends = [v for v, is_open in ((lo, m.get("lo_open")), (hi, m.get("hi_open"))) if v is not None and not is_open]
        inside = st.floats(min_value=lo, max_value=top, allow_nan=False, exclude_min=bool(m.get("lo_open")),
                           exclude_max=bool(m.get("hi_open")) or hi is None)
        value = data.draw(st.sampled_from(ends) | inside if ends else inside)
    p = load_params("paper_table1")
    q = p.with_values(**{section: {f.name: value}})
    assert getattr(getattr(q, section), f.name) == value
    before, after = p.to_dict(), q.to_dict()
    after[section][f.name] = before[section][f.name]
    assert after == before                                   # nothing else moved
    assert getattr(getattr(p, section), f.name) == getattr(getattr(load_params("paper_table1"), section), f.name)
    path = tmp_path_factory.mktemp("in_range") / "q.toml"
    path.write_text(dumps_params(q, {"made_by": "test"}))
    back = load_params(path)
    assert getattr(getattr(back, section), f.name) == value and back.hash == q.hash


@pytest.mark.parametrize("value", [float("nan"), float("inf"), "heavy", True])
def test_non_numbers_are_rejected(value):
    d = _base()
    d["quarter_car"]["sprung_mass_kg"] = value
    with pytest.raises(ParameterError, match="sprung_mass_kg"):
        params_from_dict(d)


def test_calibration_file_is_not_listed_as_a_parameter_set():
    from plant_sim.params import shipped_sets
    names = shipped_sets()
    assert "paper_table1" in names and "before" in names
    assert "calibration" not in names
    with pytest.raises(ParameterError, match="no such parameter file"):
        load_params("calibration")


def test_atomic_output_has_ordinary_mode_and_leaves_nothing_on_failure(tmp_path):
    import os

    from eha_common.fileio import atomic_path, write_json_atomic
    out = write_json_atomic(tmp_path / "a.json", {"x": 1})
    umask = os.umask(0)
    os.umask(umask)
    assert (out.stat().st_mode & 0o777) == (0o666 & ~umask)
    with pytest.raises(RuntimeError):
        with atomic_path(tmp_path / "b.json") as tmp:
            tmp.write_text("half")
            raise RuntimeError("writer died")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]


@settings(max_examples=50, deadline=None)
@given(empty=st.floats(min_value=1.0, max_value=20.0), delta=st.floats(min_value=-5.0, max_value=0.0))
def test_battery_ocv_must_rise_with_charge(empty, delta):
    """battery_ocv_full_v <= battery_ocv_empty_v is refused naming the field."""
    d = _base()
    d["storage"]["battery_ocv_empty_v"] = empty
    d["storage"]["battery_ocv_full_v"] = empty + delta
    with pytest.raises(ParameterError, match=r"\[storage\]\.battery_ocv_full_v"):
        params_from_dict(d)


def test_new_storage_fields_have_defaults_for_older_files():
    d = _base()
    del d["storage"]["battery_ocv_empty_v"], d["storage"]["battery_ocv_full_v"]
    p = params_from_dict(d)
    assert p.storage.battery_ocv_empty_v == 11.9 and p.storage.battery_ocv_full_v == 12.7
