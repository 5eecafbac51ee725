"""Drive modes in the firmware (docs/firmware.md#drive-modes): the switch at a tick boundary,
the cross-fade of the desired force and the bound on its step, a lost or invalid mode input
counted with the mode kept, and the golden vector of a switch.

The expectations come from the rule the docs state, not from the constants it is written in:
a switch at tick k0 blends the two modes' laws on the same estimate for N = 100 ticks (100 ms),
weight j / N on the new one at tick k0 + j - 1, the N-th tick being the new law alone, so the
fade adds at most |F_new - F_old| / N to any tick's step; the mode input's frame comes every
100 ticks; a request inside a fade waits for its end."""

from __future__ import annotations

from array import array

import pytest

from firmware_py import hal as H
from firmware_py.controller import MODE_BALANCED, MODE_COMFORT, MODE_HARVEST, POLICY_LQG, Controller
from plant_sim.params import load_params
from plant_sim.road import iso8608_road
from tools.firmware.export import VECTOR_COLUMNS, read_vectors
from tools.firmware.fwsim import run_closed_loop, vehicle_frames

FADE_TICKS = 100      # docs/firmware.md#drive-modes: the cross-fade lasts 100 ticks (100 ms)
SWITCH_AT = 300       # a vehicle frame tick (every 100 ticks)
GOLDEN = __import__("pathlib").Path(__file__).resolve().parent / "golden" / "vectors"


class DesiredForce(Controller):
    """The firmware, with the desired force the law gets (before the passivity clip) recorded."""

    def __init__(self, *a, **kw) -> None:
        self.f_des: list[float] = []
        super().__init__(*a, **kw)

    def semi_active_law(self, f_des, v_rel, x2_dot):
        self.f_des.append(f_des)
        return super().semi_active_law(f_des, v_rel, x2_dot)


@pytest.fixture(scope="module")
def switch_run():
    """A C road at 20 m/s in closed loop with a switch balanced -> harvest at SWITCH_AT, then the
    same inputs replayed through a controller held in each mode (the estimate does not depend
    on the mode, so the three see the same state)."""
    params = load_params("paper_table1")
    ticks = 800
    road = iso8608_road("C", 20.0, ticks * 1e-3 + 0.01, 1e-3, seed=5)
    sw = DesiredForce(POLICY_LQG)
    rec = run_closed_loop(params, road, ticks=ticks, seed=5, supercap_initial_v=6.0, controller=sw,
                          mode_input=vehicle_frames(((0, MODE_BALANCED), (SWITCH_AT, MODE_HARVEST))))
    held = {}
    for mode in (MODE_BALANCED, MODE_HARVEST):
        c = DesiredForce(POLICY_LQG)
        # the held mode's frame from tick 0 on: a fade from balanced at tick 0, over long before SWITCH_AT
        for k in range(ticks):
            ms, mv = (H.HAL_OK, mode) if k % 100 == 0 else (H.HAL_STALE, 0)
            c.step(rec.adc_status[k], array("H", rec.counts[k]), rec.speed_status[k], rec.speed[k], ms, mv)
            assert list(c.estimate) == rec.estimate[k], f"tick {k}: the estimate depends on the mode"
        held[mode] = c.f_des
    assert not any(rec.fault) and not any(c & 0x10 for c in rec.adc_clipped)   # no clipped current
    return rec, sw.f_des, held[MODE_BALANCED], held[MODE_HARVEST]


def test_the_switch_takes_effect_at_the_frame_tick_and_cross_fades_for_n_ticks(switch_run):
    rec, f, fb, fh = switch_run
    assert rec.drive_mode[SWITCH_AT - 1] == MODE_BALANCED and rec.drive_mode[SWITCH_AT] == MODE_HARVEST
    for k in range(SWITCH_AT):
        assert f[k] == fb[k], k                                  # the old law, to the last bit
    for j in range(1, FADE_TICKS):
        k = SWITCH_AT + j - 1
        assert f[k] == pytest.approx(fb[k] + j / FADE_TICKS * (fh[k] - fb[k]), rel=1e-12, abs=1e-9), k
    for k in range(SWITCH_AT + FADE_TICKS - 1, len(f)):
        assert f[k] == fh[k], k                                  # the new law alone from the N-th tick
    # the two laws differ through the fade, so it is a fade and not a jump or nothing
    assert max(abs(fh[k] - fb[k]) for k in range(SWITCH_AT, SWITCH_AT + FADE_TICKS)) > 100.0


def test_the_fade_adds_at_most_a_1_over_n_share_of_the_two_laws_difference_to_a_step(switch_run):
    _, f, fb, fh = switch_run
    worst = 0.0
    for k in range(SWITCH_AT, SWITCH_AT + FADE_TICKS):
        own = max(abs(fb[k] - fb[k - 1]), abs(fh[k] - fh[k - 1]))
        extra = abs(f[k] - f[k - 1]) - own
        bound = abs(fh[k - 1] - fb[k - 1]) / FADE_TICKS
        assert extra <= bound + 1e-9, (k, extra, bound)
        worst = max(worst, extra)
    # an instant switch would have added the whole difference at SWITCH_AT
    assert worst < 0.5 * abs(fh[SWITCH_AT] - fb[SWITCH_AT])


def _counts(k: int) -> array:
    """A car at rest with the sensors' noise: every channel moves by an LSB or two each tick."""
    return array("H", [2100 + (k * 3) % 5, 2000 + (k * 7) % 5, 2060 + (k * 2) % 3, 1500 + k % 2, 2040 + (k * 5) % 4])


def _ctl_after(inputs) -> Controller:
    c = Controller(POLICY_LQG)
    for k, (ms, mv) in enumerate(inputs):
        c.step(H.HAL_OK, _counts(k), H.HAL_OK, 2000, ms, mv)
    return c


def test_an_invalid_or_missing_mode_input_is_counted_and_the_mode_kept():
    ok = [(H.HAL_OK, MODE_HARVEST)] + [(H.HAL_STALE, 0)] * 199
    c = _ctl_after(ok + [(H.HAL_OK, 3), (H.HAL_OK, 255), (H.HAL_ERROR, 0), (H.HAL_ERROR, 1), (7, 1),
                         (H.HAL_STALE, 9)])
    assert c.drive_mode == MODE_HARVEST and c.fault == 0
    assert c.mode_rejects == 5            # two values that name no mode, two errors, an unknown status
    c = _ctl_after([(H.HAL_ERROR, 0)] * 50)
    assert c.drive_mode == MODE_BALANCED and c.mode_rejects == 50 and c.fault == 0   # balanced at start
    c = _ctl_after([(H.HAL_ERROR, 0)] * 70000)
    assert c.mode_rejects == 0xFFFF       # saturates, never wraps


def test_a_request_inside_a_fade_waits_for_its_end():
    inputs = [(H.HAL_OK, MODE_HARVEST)] + [(H.HAL_STALE, 0)] * 9 + [(H.HAL_OK, MODE_COMFORT)] \
        + [(H.HAL_STALE, 0)] * (FADE_TICKS + 20)
    c = Controller(POLICY_LQG)
    modes = []
    for k, (ms, mv) in enumerate(inputs):
        c.step(H.HAL_OK, _counts(k), H.HAL_OK, 2000, ms, mv)
        modes.append((c.drive_mode, c.mode_fading))
    assert modes[0] == (MODE_HARVEST, 1)
    assert all(m == (MODE_HARVEST, 1) for m in modes[:FADE_TICKS - 1])     # the comfort request at 10 waits
    assert modes[FADE_TICKS - 1] == (MODE_HARVEST, 0)                       # the fade's last tick
    assert modes[FADE_TICKS] == (MODE_COMFORT, 1)                           # the next tick boundary


def test_the_golden_vector_of_a_switch():
    _, rows = read_vectors(GOLDEN / "mode_switch.csv")
    col = {n: VECTOR_COLUMNS.index(n) for n in ("mode_status", "mode_raw", "drive_mode", "mode_rejects", "fault")}
    mode = [r[col["drive_mode"]] for r in rows]
    rejects = [r[col["mode_rejects"]] for r in rows]
    # the scenario (tools/firmware/export.py mode_switch): harvest from 300, comfort asked at 350
    # (inside harvest's fade: applied at its end, 300 + N), value 5 at 800, the frame lost 900..999
    assert mode[:300] == [MODE_BALANCED] * 300
    assert mode[300:300 + FADE_TICKS] == [MODE_HARVEST] * FADE_TICKS
    assert set(mode[300 + FADE_TICKS:1100]) == {MODE_COMFORT} and set(mode[1100:]) == {MODE_HARVEST}
    assert rejects[799] == 0 and rejects[800] == 1 and rejects[899] == 1
    assert rejects[999] == 1 + 100 and rejects[-1] == 101
    assert not any(r[col["fault"]] for r in rows)                 # never a fault
    assert {r[col["mode_status"]] for r in rows} == {H.HAL_OK, H.HAL_STALE, H.HAL_ERROR}
