"""The discrete LQG design behind the gain table (tools/firmware/design.py)."""

import control
import numpy as np
import pytest

from firmware_py import constants as C
from plant_sim.params import load_params
from plant_sim.quarter_car import state_space
from tools.firmware.design import c2d_zoh, discretise_cost, lqg_bin, lqr_cost_matrices, lqr_gain, road_augmented_model

MEAS_VAR = np.array([0.05 ** 2, 0.3 ** 2, 2e-4 ** 2])


def test_sampled_data_lqr_tends_to_the_continuous_lqr():
    """Van Loan's discrete cost is exact, so as dt -> 0 dlqr must give the paper's lqr gain."""
    qc = load_params("paper_table1").quarter_car
    a, b, _, _ = state_space(qc)
    b = b[:, [1]]
    q, n, r = lqr_cost_matrices(qc)
    kc = lqr_gain(qc)
    errs = []
    for dt in (1e-3, 1e-4, 1e-5):
        ad, bd = c2d_zoh(a, b, dt)
        qd, nd, rd = discretise_cost(a, b, q, n, r, dt)
        kd, _, _ = control.dlqr(ad, bd, qd, rd, nd)
        errs.append(np.max(np.abs(kd.reshape(-1) - kc) / np.abs(kc)))
    assert errs[2] < 3e-3
    assert errs[0] > errs[1] > errs[2]   # first-order convergence in dt


def test_road_state_does_not_change_the_quarter_car_gains():
    """z is driven by nothing the car does, so the gains on the four car states are the 4-state
    dlqr's (block-triangular Riccati); only the gain on z depends on speed."""
    p = load_params("paper_table1")
    b1 = lqg_bin(p, 5.0, 1e-3, MEAS_VAR, 100.0)
    b2 = lqg_bin(p, 30.0, 1e-3, MEAS_VAR, 100.0)
    np.testing.assert_allclose(b1.k[:4], b2.k[:4], rtol=1e-6)
    assert abs(b2.k[4]) > abs(b1.k[4]) > 0


def test_filter_form_matches_dlqe_predictor_and_is_stable():
    p = load_params("paper_table1")
    b = lqg_bin(p, 20.0, 1e-3, MEAS_VAR, 100.0)
    mdl = road_augmented_model(p, 20.0)
    ad, _ = c2d_zoh(mdl.a, mdl.bf, 1e-3)
    from tools.firmware.design import discretise_noise
    qn = discretise_noise(mdl.a, np.hstack([mdl.gw, mdl.bf]), np.diag([1.0, 100.0 ** 2 * 1e-3]), 1e-3)
    lp, _, _ = control.dlqe(ad, np.eye(5), mdl.cm, qn, np.diag(MEAS_VAR))
    np.testing.assert_allclose(ad @ b.lf[0], lp, rtol=1e-6, atol=1e-12)
    assert np.max(np.abs(np.linalg.eigvals(b.m[0]))) < 1.0
    assert np.max(np.abs(b.lqr_poles)) < 1.0


def test_subset_updates_drop_their_channels_and_keep_the_rest_optimal():
    """Each subset's gain is the one-tick Kalman update on the kept rows from the full filter's
    prior: a dropped channel's column is zero, the full subset is the filter itself, the empty
    one the prediction, and every subset that keeps the deflection is stable on its own (the
    accelerations alone do not observe the positions)."""
    p = load_params("paper_table1")
    b = lqg_bin(p, 30.0, 1e-3, MEAS_VAR, 100.0)
    for mask in range(8):
        for j in range(3):
            if mask & (1 << j):
                assert not np.any(b.lf[mask][:, j])
        if not mask & 4:
            assert np.max(np.abs(np.linalg.eigvals(b.m[mask]))) < 1.0
    np.testing.assert_array_equal(b.m[7], b.ad)
    np.testing.assert_array_equal(b.nf[7], b.bd)
    # the sprung-only drop: the kept rows' gain is P C_S' (C_S P C_S' + R_S)^-1 with P from
    # the full gain (P C' = Lf S for the full S)
    assert np.any(b.lf[1][:, 1:]) and not np.allclose(b.lf[1][:, 1:], b.lf[0][:, 1:])


def test_generated_table_is_stable_in_every_bin():
    per_bin = 25 * C.GT_SUBSETS
    for i in range(C.GT_BINS):
        m = np.array(C.GT_M[per_bin * i:per_bin * i + 25]).reshape(5, 5)
        assert np.max(np.abs(np.linalg.eigvals(m))) < 1.0
    assert C.GT_LQR_POLE_MAX_ABS < 1.0 and C.GT_KALMAN_POLE_MAX_ABS < 1.0


def test_zero_speed_design_is_refused():
    with pytest.raises(ValueError, match="speed"):
        road_augmented_model(load_params("paper_table1"), 0.0)


def _design_variant(tmp_path, old: str, new: str):
    from tools.firmware.gains import DESIGN_FILE

    src = DESIGN_FILE.read_text(encoding="utf-8")
    assert old in src, old
    path = tmp_path / "firmware.toml"
    path.write_text(src.replace(old, new, 1), encoding="utf-8")
    return path


@pytest.mark.parametrize("old, new", [
    ('mode = "balanced"', 'mode = "harvest"'),
    ("lqr_with_inertia = true", "lqr_with_inertia = false"),
    ("[modes.balanced]\nq_acc = 1.2e5", "[modes.balanced]\nq_acc = 3.6e5"),
])
def test_every_regulator_input_is_read_from_the_design_file(tmp_path, old, new):
    """The shipped GT_K is the dlqr of the file's inputs: a change of any of them in the file moves
    it to exactly the regulator those inputs design (tools.firmware.design.regulator_gain)."""
    from tools.firmware.design import regulator_gain
    from tools.firmware.gains import generate, load_design

    path = _design_variant(tmp_path, old, new)
    d = load_design(path)
    g = generate(design_path=str(path)).constants
    p = load_params(d.params)
    k = np.asarray(g["GT_K"]).reshape(d.bins, -1)
    for b in (0, d.bins // 2, d.bins - 1):
        want, _ = regulator_gain(p, d.speeds_m_s[b], d.control_period_s, d.weights(), d.road_class,
                                 d.lqr_with_inertia)
        np.testing.assert_allclose(k[b], want, rtol=1e-9)
    assert not np.allclose(k, np.asarray(C.GT_K).reshape(d.bins, -1), rtol=1e-3)


def test_the_design_road_class_sizes_the_filter_not_the_regulator(tmp_path):
    """The road's intensity enters the process noise only: certainty equivalence leaves the
    regulator's K as it is (its model's road corner does not depend on the class)."""
    from tools.firmware.gains import generate

    g = generate(design_path=str(_design_variant(tmp_path, 'road_class = "C"', 'road_class = "B"'))).constants
    np.testing.assert_allclose(g["GT_K"], C.GT_K, rtol=1e-6)
    assert not np.allclose(g["GT_L"], C.GT_L, rtol=1e-3)


def test_the_modes_weights_are_read_from_the_design_file(tmp_path):
    from tools.firmware.gains import generate, load_design

    base = load_design()
    w = base.modes["balanced"]
    path = _design_variant(tmp_path, "[modes.balanced]\nq_acc = ", "[modes.balanced]\nq_acc = 3.0e5 #")
    assert load_design(path).modes["balanced"]["q_acc"] == 3.0e5 != w["q_acc"]
    k = np.asarray(generate(design_path=str(path)).constants["GT_K"])
    assert not np.allclose(k, np.asarray(C.GT_K), rtol=1e-3)


@pytest.mark.parametrize("old, new, match", [
    ('mode = "balanced"', 'mode = "sport"', "[gain_table].mode"),
    ("[modes.harvest]", "[modes.harvest_x]", "[modes] unknown key(s) harvest_x"),
    ("[modes.balanced]\nq_acc", "[modes.balanced]\nq_accel", "[modes.balanced] unknown key(s) q_accel"),
    ("r_force = 1.0", "r_force = 0.0", "r_force"),
])
def test_a_bad_mode_table_is_refused_naming_the_field(tmp_path, old, new, match):
    from tools.firmware.gains import DesignFileError, load_design

    path = _design_variant(tmp_path, old, new)
    with pytest.raises(DesignFileError, match=match.replace("[", r"\[").replace("]", r"\]").replace("(", r"\(")
                       .replace(")", r"\)")) as e:
        load_design(path)
    assert str(path) in str(e.value)
