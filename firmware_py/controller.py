"""One tick of the DSP control loop, in hardware order, and the state it keeps between ticks.

Over 600 lines on purpose: this module stands for the one C file of the DSP's control loop
(its state, its tick and every step of the tick), and a reviewer reads it beside that file.

Public API (stable; the hil sessions and the export build on it):

    ctl = Controller(policy=POLICY_LQG)          # or POLICY_PAPER_RULE, POLICY_PASSIVE; constants= another
                                                 # generated module of the same layout
    fault = ctl.tick(hal)                        # one control period against a Hal:
                                                 #   IN : hal.read_adc(counts), hal.read_speed(speed)
                                                 #   OUT: hal.write_digipot(code), hal.set_gates(a, b)
    fault = ctl.step(adc_status, counts, speed_status, speed_raw[, mode_status, mode_raw])
                                                 # the same tick without a HAL (golden vectors,
                                                 # benches): counts = 5 raw ADC counts in
                                                 # hal.ADC_* order, speed_raw in 0.01 m/s, the
                                                 # drive-mode input (default HAL_STALE: no news)
    ctl.reset()                                  # cold start (the only way out of FAULT_INTERNAL)
    ctl.cal                                      # the calibration page the tick reads
                                                 # (firmware_py.calibration.Calibration: the
                                                 # reference page of the constants at start)
    ctl.set_calibration(page)                    # 0: the tick reads `page` from the next tick;
                                                 # -1: refused, nothing changed (C: eha_set_cal)

After each tick the outputs are the attributes `digipot_code` (int 0..255), `gate_a`, `gate_b`
(bool), `fault` (int, the FAULT_* bit word), and for logging `em_state` (EM_*), `force_cmd_n`
(float32: the force the law asked the EHA for, on the sprung mass, + up), `speed_bin` (int),
`estimate` (array('f') of the 5 estimated states), `drive_mode` (MODE_*: the regulator table in
use), `mode_fading` (a switch's cross-fade is running) and `mode_rejects` (ticks whose mode
input was unusable, saturating at MODE_REJECTS_MAX).

The tick, in hardware order, one method per step; firmware_c/eha_controller.c has one C
function per step under the same name, so each step reads beside its C twin:
 1. adc_checks: ADC counts -> engineering units (the calibration structure's per-channel values), range /
    stuck / stale / hung-converter checks, the supercap over-voltage latch.
 2. speed_checks: vehicle speed -> m/s with freshness and validity checks.
    mode_checks: the drive-mode input (the vehicle frame's DriveMode): a valid fresh value is
    the requested mode; HAL_ERROR or a value that names no mode is counted (mode_rejects), never
    a fault, and the request stays. A request other than the mode in use switches the regulator
    table at this tick, unless a cross-fade is running: then it waits for the fade's end.
 3. gain_lookup: gain-table bin by measured speed, nearest bin of a uniform grid (the Kalman and
    LQR gains are smooth in speed; the grid is fine enough that the step between bins is
    small); select_bin copies the bin's gains in when it changes.
 4. kalman_update: steady-state discrete Kalman filter (current-estimator form) on the
    augmented state X = [x2-x1, x2', x1-z, x1', z] (z: road displacement, ISO 8608 first-order
    filtered white noise whose intensity and corner scale with speed), measurements
    y = [x2'', x1'', x2-x1]; the force input is the one measured through the generator
    current. Prediction only when the sample failed a check; bounds and residual checks.
 5. semi_active_law: F_lqg = -K X_hat (in _tick; for MODE_FADE_TICKS ticks after a switch the
    blend F_from + (j / N) (F_new - F_from) of the two modes' laws, j = 1..N), then POLICY_LQG keeps it when it is
    dissipative (F v < 0) and POLICY_PAPER_RULE when the paper's test x2' (x2' - x1') > 0
    holds as well; otherwise R_max (the least force; docs/physics.md#item-6). The magnitude is
    limited to [F(R_max), F(R_min)] at the estimated relative velocity. POLICY_PASSIVE holds
    the passive digipot code whatever the estimate says: the fixed damper the controlled runs
    are compared against (same firmware, same energy manager and fault manager).
 6. force_to_code: force -> R by inverting F = c_e(R) v + C2 v|v|, c_e(R) = KC / (r + R0 + R),
    clamp to the digipot range, quantise to the 8-bit code; below V_GUARD the velocity used is
    V_GUARD so a tiny velocity never asks for R -> 0.
 7. energy_manager: MOSFET A/B with the 4 V / 9 V thresholds (debounced), interlock, dead time.
 8. fault_manager: every FAULT_* condition sets its bit; any bit set puts out the safe state
    (both gates off, digipot at the passive code). Recovery: a bit clears after
    FAULT_RECOVER_TICKS consecutive ticks without its condition (over-voltage: the condition
    holds until the bank is below EM_OV_RECOVER_V); FAULT_INTERNAL is latched until reset().
    The energy manager restarts from EM_OFF (dead time first) after the safe state.

Arithmetic contract (the same text heads firmware_c/eha_controller.c; docs/firmware-arithmetic.md
says why it makes the two builds bit-identical):
 - Stores are float32: state, active gains, calibration, scalar constants, the measurements,
   the measured and commanded force, speed and bank voltage live in array('f') buffers or are
   float32-rounded at construction (C: float variables, float32 literals of eha_firmware.h).
 - Intermediates are binary64: every expression is evaluated in Python floats (C: double, each
   float operand cast to double explicitly), in the order written, and rounded to float32 only
   where it is stored into an array('f') (C: an explicit (float) cast at the same place).
 - Integers stay integers (counts, codes, counters, bits) and never leave the range of their C
   type: the stale and frozen counters saturate at their limit + 1.
 - Float -> int is int() (truncation) followed by a clamp. int() of NaN or inf and a division
   by zero raise; the top-level catch answers with FAULT_INTERNAL. The C tests the same values
   at the same two conversions and two divisions and answers the same way.
"""

from __future__ import annotations

from array import array

from firmware_py import constants as _generated
from firmware_py.calibration import Calibration, check, f32, reference
from firmware_py.hal import (
    ADC_CHANNELS,
    DIGIPOT_CODE_MAX,
    DIGIPOT_CODE_MIN,
    HAL_OK,
    HAL_STALE,
    Hal,
    new_adc_buffer,
    new_mode_buffer,
    new_speed_buffer,
)

# Semi-active law policies.
POLICY_LQG = 0          # passivity-clipped LQG (docs/physics.md#item-9)
POLICY_PAPER_RULE = 1   # the paper's switching test x2' (x2' - x1') > 0, R_max when it fails
POLICY_PASSIVE = 2      # fixed R at the passive code: the baseline of the comparison

# Drive modes: the regulator table in use (GT_MODE_K's order; the wire's DriveMode values).
MODE_COMFORT = 0
MODE_BALANCED = 1
MODE_HARVEST = 2
MODE_NAMES = ("comfort", "balanced", "harvest")
MODE_REJECTS_MAX = 0xFFFF     # mode_rejects saturates here (C: uint16_t)

# Fault word bits (C: uint16_t fault).
FAULT_NONE = 0x0000
FAULT_ADC_RANGE = 0x0001      # a channel outside its valid count band (open/short/saturated)
FAULT_ADC_STUCK = 0x0002      # a noisy channel reads the same count for its stuck_ticks, or all of
                              # them repeat at once for more than FAULT_STALE_TICKS (hung converter)
FAULT_ADC_STALE = 0x0004      # HAL_ERROR, or HAL_STALE for more than FAULT_STALE_TICKS ticks
FAULT_SPEED_STALE = 0x0008    # the same for the speed input
FAULT_SPEED_INVALID = 0x0010  # speed above its valid maximum or a jump larger than its max step
FAULT_OVERVOLTAGE = 0x0020    # supercap at or above EM_OV_CUT_V (no charging at or above it)
FAULT_ESTIMATOR = 0x0040      # state estimate out of bounds or residual too large: diverged
FAULT_INTERNAL = 0x0080       # an exception inside the tick (a bug): latched until reset()
FAULT_BITS = 8
FAULT_NAMES = ("adc_range", "adc_stuck", "adc_stale", "speed_stale", "speed_invalid",
               "overvoltage", "estimator", "internal")

# Energy manager states (C: enum).
EM_OFF = 0                # both off: start-up, safe state; leaves after EM_DEAD_TICKS
EM_CHARGE = 1             # A on (PWM1 high), B off: boost 1 charges the bank
EM_DEAD_TO_DISCHARGE = 2  # both off for EM_DEAD_TICKS, then EM_DISCHARGE
EM_DISCHARGE = 3          # B on (PWM2 high), A off: the bank feeds boost 2 -> battery
EM_DEAD_TO_CHARGE = 4     # both off for EM_DEAD_TICKS, then EM_CHARGE

# adc_clipped bits: channel i (hal.ADC_* order) read its sensor's full-scale count this tick
CLIP_SPRUNG_ACC = 0x01
CLIP_UNSPRUNG_ACC = 0x02
CLIP_DEFLECTION = 0x04
CLIP_SUPERCAP_V = 0x08
CLIP_GEN_CURRENT = 0x10
CLIP_MEASUREMENTS = 0x07      # the three the estimator's update uses (mask of its gain subsets)

_NX = 5   # estimator states
_NY = 3   # measurements


class Controller:
    """The firmware's whole state and its tick. Buffers are sized once here; tick allocates
    no containers.

    Parameters
    ----------
    policy : int
        The semi-active law: POLICY_LQG (passivity-clipped LQG), POLICY_PAPER_RULE (the
        paper's switching test) or POLICY_PASSIVE (the fixed passive code).
    constants : module
        The generated constants module (default firmware_py.constants); another module of the
        same layout runs the same code on another gain table.

    Raises
    ------
    ValueError
        An unknown policy, or a constants module whose gain-table sizes disagree.
    """

    def __init__(self, policy: int = POLICY_LQG, constants=_generated) -> None:
        if policy != POLICY_LQG and policy != POLICY_PAPER_RULE and policy != POLICY_PASSIVE:
            raise ValueError(f"policy must be POLICY_LQG ({POLICY_LQG}), POLICY_PAPER_RULE "
                             f"({POLICY_PAPER_RULE}) or POLICY_PASSIVE ({POLICY_PASSIVE}), got {policy!r}")
        g = constants
        self.policy = int(policy)
        self.constants = g
        nb = int(g.GT_BINS)
        ns = int(g.GT_SUBSETS)
        if ns != CLIP_MEASUREMENTS + 1:
            raise ValueError(f"generated gain table has {ns} measurement subsets: expected {CLIP_MEASUREMENTS + 1}")
        if int(g.MODE_COUNT) != len(MODE_NAMES):
            raise ValueError(f"generated constants have {g.MODE_COUNT} drive modes: expected {len(MODE_NAMES)}")
        self._mode_start = int(g.MODE_START)
        self._fade_ticks = int(g.MODE_FADE_TICKS)
        if not 0 <= self._mode_start < len(MODE_NAMES) or self._fade_ticks < 1:
            raise ValueError("generated MODE_START outside the modes or MODE_FADE_TICKS < 1")
        # The calibration structure: the reference page (flash) of these constants; the tick
        # reads the page self.cal points at (set_calibration), C: eha_controller_t.cal.
        ref = reference(g)
        if ref.bins != nb or ref.subsets != ns or ref.modes != len(MODE_NAMES):
            raise ValueError("generated gain table has inconsistent sizes")
        self._bins = nb
        # The active bin's gains, copied on a bin change so the tick indexes with constants
        # (the filter's update for each measurement subset: docs/firmware.md).
        self._m = array("f", bytes(4 * ns * _NX * _NX))
        self._nf = array("f", bytes(4 * ns * _NX))
        self._l = array("f", bytes(4 * ns * _NX * _NY))
        self._ad = array("f", bytes(4 * _NX * _NX))
        self._bd = array("f", bytes(4 * _NX))
        self._k = array("f", bytes(4 * _NX))        # the mode in use
        self._k_from = array("f", bytes(4 * _NX))   # the mode a running cross-fade leaves
        # Derived from the calibration (set_calibration): the stuck limit of each channel, the
        # channels whose noise always toggles LSBs (those with a stuck check).
        self._adc_stuck_lim = array("i", bytes(4 * ADC_CHANNELS))
        self._adc_noisy = array("i", bytes(4 * ADC_CHANNELS))
        self._adc_noisy_any = 0
        # Scalars as float32-rounded Python floats (read once per tick through locals).
        self._speed_per_count = f32(g.SPEED_M_S_PER_COUNT)
        self._speed_max_count = int(g.SPEED_VALID_MAX_COUNT)
        self._speed_max_step = int(g.SPEED_MAX_STEP_COUNT)
        self._gt_u0 = f32(g.GT_SPEED0_M_S)
        self._gt_inv_du = f32(g.GT_INV_SPEED_STEP_S_PER_M)
        self._kc = f32(g.EHA_KC)
        self._r_series = f32(g.EHA_R_SERIES_OHM)
        self._c2 = f32(g.EHA_C2_N_S2_PER_M2)
        self._n_per_a = f32(g.EHA_N_PER_A)
        self._r_min = f32(g.R_MIN_OHM)
        self._r_max = f32(g.R_MAX_OHM)
        self._ce_rmin = f32(g.EHA_CE_RMIN_N_S_PER_M)
        self._ce_rmax = f32(g.EHA_CE_RMAX_N_S_PER_M)
        self._wiper = f32(g.DIGIPOT_WIPER_OHM)
        self._code_per_ohm = f32(g.DIGIPOT_CODE_PER_OHM)
        self._code_rmax = int(g.DIGIPOT_CODE_RMAX)
        if not (DIGIPOT_CODE_MIN <= self._code_rmax <= DIGIPOT_CODE_MAX):
            raise ValueError("generated digipot codes outside 0..255")
        self._em_drop_k = f32(g.EM_CHARGE_DROP_V2_PER_A2)
        self._em_rise_k = f32(g.EM_DISCHARGE_RISE_V2)
        self._stop_bump = f32(g.STOP_BUMP_M)
        self._stop_rebound = f32(g.STOP_REBOUND_M)
        self._stop_k1 = f32(g.STOP_K1_N_PER_M)
        self._stop_k3 = f32(g.STOP_K3_N_PER_M3)
        # Run-time state.
        self.estimate = array("f", bytes(4 * _NX))
        # [force_meas, force_cmd, speed, supercap terminal reading, bank voltage estimate,
        #  the generator current of the last fresh sample]
        self._f32 = array("f", bytes(4 * 6))
        self._y = array("f", bytes(4 * 4))        # [x2'', x1'', x2-x1, I] this tick
        self._adc_last = array("i", bytes(4 * ADC_CHANNELS))
        self._adc_same = array("i", bytes(4 * ADC_CHANNELS))
        self._fault_clear = array("i", bytes(4 * FAULT_BITS))
        self.adc_counts = new_adc_buffer()
        self.speed_buffer = new_speed_buffer()
        self.mode_buffer = new_mode_buffer()
        self.cal = ref
        if check(ref) != 0:
            raise ValueError("the generated calibration breaks a rule the firmware checks "
                             "(firmware_py.calibration.check)")
        self._derive()
        self.reset()

    # ------------------------------------------------------------------ calibration
    def set_calibration(self, cal: Calibration | bytes | None) -> int:
        """Point the tick at calibration page `cal` (C: eha_set_cal): from the next tick on the
        tick reads it, and the values derived from it (the passive force, the stuck limits, the
        active bin's gains) follow. The caller changes a page only between ticks. `cal` is a
        Calibration, its byte image (the C structure's), or None for the reference page.

        Returns
        -------
        int
            0; or -1 when the firmware refuses the set (firmware_py.calibration.check, or a page
            of another table size): the tick keeps the page it had.
        """
        if cal is None:
            cal = reference(self.constants)
        elif not isinstance(cal, Calibration):
            page = bytes(cal)
            cal = Calibration(self._bins, CLIP_MEASUREMENTS + 1, len(MODE_NAMES))
            if len(page) != cal.size:
                return -1
            cal.load(page)
        if cal.bins != self._bins or cal.subsets != CLIP_MEASUREMENTS + 1 or cal.modes != len(MODE_NAMES):
            return -1
        if check(cal) != 0:
            return -1
        self.cal = cal
        self._derive()
        self.select_bin(self.speed_bin)
        return 0

    def calibration_bytes(self) -> bytes:
        """The byte image of the calibration page the tick reads (the C structure's layout)."""
        return self.cal.to_bytes()

    def _derive(self) -> None:
        cal = self.cal
        noisy_any = 0
        for i in range(ADC_CHANNELS):
            t = cal.adc_stuck_ticks[i]
            self._adc_stuck_lim[i] = t if t > 0 else 0x7FFFFFFF
            self._adc_noisy[i] = 1 if t > 0 else 0
            noisy_any = noisy_any | self._adc_noisy[i]
        self._adc_noisy_any = noisy_any
        # c_e at the passive code's resistance (the wiper plus code steps), for POLICY_PASSIVE's
        # force report
        self._ce_passive = f32(self._kc / (self._r_series + self._wiper
                                           + cal.digipot_passive_code / self._code_per_ohm))
        # the code the law holds when it does not track a force: the passive code for
        # POLICY_PASSIVE, R_max (the least force) for the other two
        self._hold_code = cal.digipot_passive_code if self.policy == POLICY_PASSIVE else self._code_rmax

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Cold start: estimator at rest, energy manager off, no faults, lowest speed bin.

        Returns
        -------
        None
            The only way out of the latched FAULT_INTERNAL.
        """
        for i in range(_NX):
            self.estimate[i] = 0.0
        for i in range(4):
            self._f32[i] = 0.0
            self._y[i] = 0.0
        self._f32[4] = 0.0
        self._f32[5] = 0.0
        for i in range(ADC_CHANNELS):
            self._adc_last[i] = -1
            self._adc_same[i] = 0
        for i in range(FAULT_BITS):
            self._fault_clear[i] = 0
        self._adc_stale = 0
        self._adc_frozen = 0
        self._adc_fresh = 0         # this tick's ADC sample is new (HAL_OK)
        self._meas_ok = 0           # ... and passed every check: the estimator may use it
        self.adc_clipped = 0        # CLIP_* bits: the channels at their sensor's full scale
        self._speed_stale = 0
        self._speed_have = 0
        self._speed_last_raw = 0
        self._ov_latched = 0
        self._gate_a_prev = 0
        self._resid_count = 0
        self._em_count = 0          # debounce counter
        self._em_dead = self.cal.em_dead_ticks
        self.em_state = EM_OFF
        self.fault = FAULT_NONE
        self.digipot_code = self.cal.digipot_passive_code
        self.gate_a = False
        self.gate_b = False
        self.force_cmd_n = 0.0
        self.drive_mode = self._mode_start   # the regulator table in use
        self._mode_req = self._mode_start    # the last valid request
        self._mode_from = self._mode_start   # the mode a running fade leaves
        self._fade_j = 0                     # tick of the running fade, 1..N; 0: none
        self.mode_fading = 0
        self.mode_rejects = 0
        self.select_bin(0)

    def select_bin(self, b: int) -> None:
        """Copy bin b's gains into the active buffers (the tick calls it only on a bin change)."""
        m, nf, lg, ad, bd = self._m, self._nf, self._l, self._ad, self._bd
        cal = self.cal
        gm, gnf, gl, gad, gbd = cal.gt_m, cal.gt_nf, cal.gt_l, cal.gt_ad, cal.gt_bd
        ns = CLIP_MEASUREMENTS + 1
        o = b * _NX * _NX
        for i in range(_NX * _NX):
            ad[i] = gad[o + i]
        o = b * ns * _NX * _NX
        for i in range(ns * _NX * _NX):
            m[i] = gm[o + i]
        o = b * _NX
        for i in range(_NX):
            bd[i] = gbd[o + i]
        o = b * ns * _NX
        for i in range(ns * _NX):
            nf[i] = gnf[o + i]
        o = b * ns * _NX * _NY
        for i in range(ns * _NX * _NY):
            lg[i] = gl[o + i]
        self.speed_bin = b
        self.select_mode_gains()

    def select_mode_gains(self) -> None:
        """Copy the active bin's regulator rows of the mode in use and of the mode a fade
        leaves into their buffers (on a bin change and on a mode switch)."""
        k, kf, gk = self._k, self._k_from, self.cal.gt_mode_k
        o = (self.drive_mode * self._bins + self.speed_bin) * _NX
        of = (self._mode_from * self._bins + self.speed_bin) * _NX
        for i in range(_NX):
            k[i] = gk[o + i]
            kf[i] = gk[of + i]

    # ------------------------------------------------------------------ entry points
    def tick(self, hal: Hal) -> int:
        """One control period: the HAL once in (ADC, speed), the law, the HAL once out
        (digipot, gates).

        Parameters
        ----------
        hal : firmware_py.hal.Hal
            The hardware: read_adc, read_speed, write_digipot, set_gates.

        Returns
        -------
        int
            The fault word (FAULT_* bits); 0 when healthy. The outputs are also in the
            attributes digipot_code, gate_a, gate_b, fault, em_state, force_cmd_n, estimate.

        Raises
        ------
        Nothing
            A fault, an exception of the HAL included, becomes a fault bit and the safe state.
        """
        try:
            adc_status = hal.read_adc(self.adc_counts)
            speed_status = hal.read_speed(self.speed_buffer)
            mode_status = hal.read_mode(self.mode_buffer)
            self._tick(adc_status, self.adc_counts, speed_status, self.speed_buffer[0], mode_status,
                       self.mode_buffer[0])
        except Exception:  # noqa: BLE001 - the one top-level catch: a tick must never raise
            # (docs/firmware.md); any error here is a firmware or driver bug, and the answer a DSP gives
            # to it is the latched internal fault and the safe state, not a crash of the loop.
            self.internal_fault()
        hal.write_digipot(self.digipot_code)
        hal.set_gates(self.gate_a, self.gate_b)
        return self.fault

    def step(self, adc_status: int, counts, speed_status: int, speed_raw: int, mode_status: int = HAL_STALE,
             mode_raw: int = MODE_BALANCED) -> int:
        """The tick without a HAL: the same code path as tick() between the reads and the
        writes (golden vectors, benches, replays).

        Parameters
        ----------
        adc_status : int
            HAL_OK, HAL_STALE or HAL_ERROR for this tick's conversion.
        counts : sequence of int
            The 5 raw ADC counts in hal.ADC_* order.
        speed_status : int
            HAL_OK, HAL_STALE or HAL_ERROR for the vehicle-speed input.
        speed_raw : int
            The vehicle speed in 0.01 m/s.
        mode_status, mode_raw : int
            The drive-mode input: HAL_OK with a fresh DriveMode value, HAL_STALE (no new
            frame: the default, nothing changes) or HAL_ERROR.

        Returns
        -------
        int
            The fault word; the outputs are in the attributes.

        Raises
        ------
        Nothing
            As tick(): a fault is a fault bit and the safe state.
        """
        try:
            self._tick(adc_status, counts, speed_status, speed_raw, mode_status, mode_raw)
        except Exception:  # noqa: BLE001 - same top-level catch as tick(), same reason
            self.internal_fault()
        return self.fault

    def internal_fault(self) -> None:
        """FAULT_INTERNAL, latched until reset(), and the safe state (C: eha_internal_fault)."""
        self.fault |= FAULT_INTERNAL
        self.safe_state()

    def safe_state(self) -> None:
        self.digipot_code = self.cal.digipot_passive_code
        self.gate_a = False
        self.gate_b = False
        self.em_state = EM_OFF
        self._em_dead = self.cal.em_dead_ticks
        self._em_count = 0

    def law(self, f_des: float, v_rel: float, x2_dot: float) -> int:
        """Steps 5 and 6 of the tick: the selected policy on the desired force f_des (N, on the
        sprung mass, + up) at relative velocity v_rel = x2' - x1' and body velocity x2_dot;
        returns the digipot code and leaves the commanded force in force_cmd_n."""
        fmag = self.semi_active_law(f_des, v_rel, x2_dot)
        if fmag >= 0.0:
            return self.force_to_code(fmag, v_rel)
        return self._hold_code

    # ------------------------------------------------------------------ the tick
    def _tick(self, adc_status: int, counts, speed_status: int, speed_raw: int, mode_status: int,
              mode_raw: int) -> None:
        """The steps in hardware order (C: eha_step). Each step returns the FAULT_* conditions
        it found this tick; the fault manager turns them into the fault word and the outputs."""
        cond = self.adc_checks(adc_status, counts)
        cond |= self.speed_checks(speed_status, speed_raw)
        self.mode_checks(mode_status, mode_raw)
        self.gain_lookup()
        cond |= self.kalman_update()
        x = self.estimate
        k = self._k
        f_lqg = -(k[0] * x[0] + k[1] * x[1] + k[2] * x[2] + k[3] * x[3] + k[4] * x[4])
        j = self._fade_j
        if j > 0:
            # the cross-fade of a switch: tick j of N blends the two modes' laws on the same
            # estimate, weight j / N on the new one; tick N is the new law alone
            if j < self._fade_ticks:
                kf = self._k_from
                f_from = -(kf[0] * x[0] + kf[1] * x[1] + kf[2] * x[2] + kf[3] * x[3] + kf[4] * x[4])
                f_lqg = f_from + (j / self._fade_ticks) * (f_lqg - f_from)
                self._fade_j = j + 1
            else:
                self._fade_j = 0
                self.mode_fading = 0
        v_rel = x[1] - x[3]
        fmag = self.semi_active_law(f_lqg, v_rel, x[1])
        code = self.force_to_code(fmag, v_rel) if fmag >= 0.0 else self._hold_code
        gates = self.energy_manager()
        self.fault_manager(cond, code, gates)

    # 1. ----------------------------------------------------------------
    def adc_checks(self, adc_status: int, counts) -> int:
        """ADC freshness, range, stuck and hung-converter checks, the conversion to engineering
        units, and the supercap over-voltage latch. Leaves the measurements in _y (zero when the
        buffer is unusable) and the bank voltage in _f32[3] (kept from the last usable sample);
        sets _adc_fresh and _meas_ok. Returns the FAULT_ADC_* and FAULT_OVERVOLTAGE conditions."""
        cond = 0
        f32 = self._f32
        y = self._y
        # Freshness.
        adc_status = int(adc_status)
        if adc_status == HAL_OK:
            self._adc_stale = 0
            fresh = 1
        elif adc_status == HAL_STALE:
            if self._adc_stale <= self.cal.fault_stale_ticks:   # saturates at the limit + 1
                self._adc_stale += 1
            fresh = 0
        else:  # HAL_ERROR or an unknown status: the buffer is undefined
            self._adc_stale = self.cal.fault_stale_ticks + 1
            fresh = 0
        if self._adc_stale > self.cal.fault_stale_ticks:
            cond |= FAULT_ADC_STALE
        meas_ok = 0
        clip = 0
        sc_new = 0
        if adc_status == HAL_OK or adc_status == HAL_STALE:
            # Range, clip, stuck, conversion (unrolled over the 5 channels).
            n0 = int(counts[0])
            n1 = int(counts[1])
            n2 = int(counts[2])
            n3 = int(counts[3])
            n4 = int(counts[4])
            lo = self.cal.adc_valid_min
            hi = self.cal.adc_valid_max
            if (n0 < lo[0] or n0 > hi[0] or n1 < lo[1] or n1 > hi[1] or n2 < lo[2] or n2 > hi[2]
                    or n3 < lo[3] or n3 > hi[3] or n4 < lo[4] or n4 > hi[4]):
                cond |= FAULT_ADC_RANGE
            else:
                meas_ok = fresh
                # Clipped: inside the band, at the sensor's own full-scale count (a healthy
                # sensor beyond its range, not a wiring fault).
                cl = self.cal.adc_clip_min
                ch = self.cal.adc_clip_max
                if n0 <= cl[0] or n0 >= ch[0]:
                    clip |= CLIP_SPRUNG_ACC
                if n1 <= cl[1] or n1 >= ch[1]:
                    clip |= CLIP_UNSPRUNG_ACC
                if n2 <= cl[2] or n2 >= ch[2]:
                    clip |= CLIP_DEFLECTION
                if n3 <= cl[3] or n3 >= ch[3]:
                    clip |= CLIP_SUPERCAP_V
                if n4 <= cl[4] or n4 >= ch[4]:
                    clip |= CLIP_GEN_CURRENT
            if fresh:
                # a new supercap conversion (the slow frame's sample, held in between by the
                # HAL, repeats its count): the bank estimate below is taken on it
                sc_new = 1 if n3 != self._adc_last[3] else 0
                # Stuck: the same count as last time, counted up to the channel's limit (the
                # limit is INT32_MAX for unchecked channels, so they never trip).
                last = self._adc_last
                same = self._adc_same
                sl = self._adc_stuck_lim
                if n0 == last[0]:
                    if same[0] < sl[0]:
                        same[0] += 1
                else:
                    last[0] = n0
                    same[0] = 0
                if n1 == last[1]:
                    if same[1] < sl[1]:
                        same[1] += 1
                else:
                    last[1] = n1
                    same[1] = 0
                if n2 == last[2]:
                    if same[2] < sl[2]:
                        same[2] += 1
                else:
                    last[2] = n2
                    same[2] = 0
                if n3 == last[3]:
                    if same[3] < sl[3]:
                        same[3] += 1
                else:
                    last[3] = n3
                    same[3] = 0
                if n4 == last[4]:
                    if same[4] < sl[4]:
                        same[4] += 1
                else:
                    last[4] = n4
                    same[4] = 0
                if (same[0] >= sl[0] or same[1] >= sl[1] or same[2] >= sl[2] or same[3] >= sl[3]
                        or same[4] >= sl[4]):
                    cond |= FAULT_ADC_STUCK
                    meas_ok = 0
                # A hung converter: every noise-checked channel repeats its count in the same
                # sample. One channel does that by chance often (hence its long stuck_ticks);
                # all of them together for more than FAULT_STALE_TICKS samples practically
                # never (about 1e-12 per tick with the calibration's noise): that is no new
                # conversion, stale data, and trips at the stale limit. A clipped channel
                # repeats its full-scale count by nature, so it is no evidence either way: the
                # test runs on the noise-checked channels that are not clipped (the deflection
                # sensor covers the whole travel, so one always is; a channel held at its full
                # scale for its stuck_ticks is stuck all the same).
                nz = self._adc_noisy
                u0 = nz[0] and not clip & 0x01
                u1 = nz[1] and not clip & 0x02
                u2 = nz[2] and not clip & 0x04
                u3 = nz[3] and not clip & 0x08
                u4 = nz[4] and not clip & 0x10
                if ((u0 or u1 or u2 or u3 or u4) and (not u0 or same[0] > 0) and (not u1 or same[1] > 0)
                        and (not u2 or same[2] > 0) and (not u3 or same[3] > 0)
                        and (not u4 or same[4] > 0)):
                    if self._adc_frozen <= self.cal.fault_stale_ticks:   # saturates at the limit + 1
                        self._adc_frozen += 1
                else:
                    self._adc_frozen = 0
                if self._adc_frozen > self.cal.fault_stale_ticks:
                    cond |= FAULT_ADC_STUCK
                    meas_ok = 0
            z = self.cal.adc_zero_count
            gn = self.cal.adc_unit_per_count
            # Engineering units, stored as the DSP's float variables (rounded to float32).
            y[0] = (n0 - z[0]) * gn[0]
            y[1] = (n1 - z[1]) * gn[1]
            y[2] = (n2 - z[2]) * gn[2]
            f32[3] = (n3 - z[3]) * gn[3]
            y[3] = (n4 - z[4]) * gn[4]
        else:
            y[0] = 0.0
            y[1] = 0.0
            y[2] = 0.0
            y[3] = 0.0
        self._adc_fresh = fresh
        self._meas_ok = meas_ok
        self.adc_clipped = clip
        # The bank's own voltage: the terminal reading less the ESR drop of the charge current
        # (boost 1 delivers eta1 R0 I^2 of the generator current I, which flows into the bank
        # at the terminal voltage U: i = eta1 R0 I^2 / U, drop = ESR i), taken on each new
        # conversion of an unclipped terminal. The reading holds the mean charge over the last
        # period, whose current ran from the last sample's a to this one's b (it swings by tens
        # of amperes in a period on a rough road): when it fell, the mean square of that ramp,
        # (a^2 + a b + b^2) / 3; when it rose, b^2 (the current steps up at once when the
        # generator's loop closes with gate A). With gate A off over the last period nothing
        # charges the bank; with gate B on the bank fed boost 2, at most its rated power P2 at the
        # terminal, so the bank is at most the reading plus ESR P2 / U (the upper bound: an
        # over-voltage reads as one while discharging too). With gate A on over the last period only
        # (off the one before), a stepped up to an unknown current and back: the estimate holds.
        ga_last = self.gate_a          # gate A over the last period (this sample's)
        ga_before = self._gate_a_prev  # ... and over the one before (the last sample's)
        self._gate_a_prev = 1 if ga_last else 0
        if fresh:
            if sc_new and not clip & CLIP_SUPERCAP_V and (ga_before or not ga_last):
                usc = f32[3]
                if ga_last and usc > 0.0:
                    a = f32[5]
                    if a < 0.0:
                        a = -a
                    b = y[3]
                    if b < 0.0:
                        b = -b
                    i2 = (a * a + a * b + b * b) / 3.0 if a > b else b * b
                    f32[4] = usc - self._em_drop_k * i2 / usc
                elif self.gate_b and usc > 0.0:
                    f32[4] = usc + self._em_rise_k / usc
                else:
                    f32[4] = usc
            f32[5] = y[3]
            # Over-voltage of the bank: set at the cut, held until it is below the recover level.
            ub = f32[4]
            if ub >= self.cal.em_ov_cut_v:
                self._ov_latched = 1
            elif ub < self.cal.em_ov_recover_v:
                self._ov_latched = 0
        if self._ov_latched:
            cond |= FAULT_OVERVOLTAGE
        return cond

    # 2. ----------------------------------------------------------------
    def speed_checks(self, speed_status: int, speed_raw: int) -> int:
        """Vehicle speed: freshness, range and step checks, the conversion to m/s in _f32[2]
        (kept from the last valid sample). Returns the FAULT_SPEED_* conditions."""
        cond = 0
        speed_status = int(speed_status)
        if speed_status == HAL_OK:
            self._speed_stale = 0
        elif speed_status == HAL_STALE:
            if self._speed_stale <= self.cal.fault_stale_ticks:   # saturates at the limit + 1
                self._speed_stale += 1
        else:
            self._speed_stale = self.cal.fault_stale_ticks + 1
        if self._speed_stale > self.cal.fault_stale_ticks:
            cond |= FAULT_SPEED_STALE
        if speed_status == HAL_OK or speed_status == HAL_STALE:
            raw = int(speed_raw)
            step = raw - self._speed_last_raw
            if (raw < 0 or raw > self._speed_max_count
                    or (self._speed_have and (step > self._speed_max_step or -step > self._speed_max_step))):
                cond |= FAULT_SPEED_INVALID
            else:
                self._f32[2] = raw * self._speed_per_count
            self._speed_last_raw = raw
            self._speed_have = 1
        return cond

    # 2b. ---------------------------------------------------------------
    def mode_checks(self, mode_status: int, mode_raw: int) -> None:
        """The drive-mode input: HAL_OK with a value that names a mode is the new request;
        HAL_STALE is no news; HAL_ERROR (or an unknown status) and a value that names no mode
        count in mode_rejects, never a fault, and the last valid request stays. A request other
        than the mode in use switches the regulator table at this tick and starts the
        cross-fade, unless one is running (it waits for its end)."""
        mode_status = int(mode_status)
        if mode_status == HAL_OK:
            raw = int(mode_raw)
            if 0 <= raw < len(MODE_NAMES):
                self._mode_req = raw
            elif self.mode_rejects < MODE_REJECTS_MAX:
                self.mode_rejects += 1
        elif mode_status != HAL_STALE:
            if self.mode_rejects < MODE_REJECTS_MAX:
                self.mode_rejects += 1
        if self._fade_j == 0 and self._mode_req != self.drive_mode:
            self._mode_from = self.drive_mode
            self.drive_mode = self._mode_req
            self._fade_j = 1
            self.mode_fading = 1
            self.select_mode_gains()

    # 3. ----------------------------------------------------------------
    def gain_lookup(self) -> None:
        """Gain-table bin: nearest on the uniform speed grid; the bin's gains are copied in
        when it changes."""
        b = int((self._f32[2] - self._gt_u0) * self._gt_inv_du + 0.5)
        if b < 0:
            b = 0
        elif b >= self._bins:
            b = self._bins - 1
        if b != self.speed_bin:
            self.select_bin(b)

    # 4. ----------------------------------------------------------------
    def kalman_update(self) -> int:
        """Estimator: the measurement update when the sample passed its checks, otherwise a
        prediction through the model; the residual and bounds checks. Returns FAULT_ESTIMATOR
        when the estimate diverged (it is then reset to rest)."""
        f32 = self._f32
        y = self._y
        x = self.estimate
        # Force input: the EHA force measured through the generator current (|I| with the sign
        # of the last relative velocity estimate, plus the pipeline term), so the discharge gap
        # (no load path, I = 0) is seen as it is.
        cur = y[3]
        x0 = x[0]
        x1 = x[1]
        x2 = x[2]
        x3 = x[3]
        x4 = x[4]
        vp = x1 - x3
        avp = vp if vp >= 0.0 else -vp
        acur = cur if cur >= 0.0 else -cur
        clip = self.adc_clipped
        if clip & CLIP_GEN_CURRENT:
            # The current sensor at its full scale: the current is at least that, and what the
            # code the law wrote last tick draws at this velocity, I = c_e(R) |v| / (N/A).
            r = self._wiper + self.digipot_code / self._code_per_ohm
            im = self._kc * avp / ((self._r_series + r) * self._n_per_a)
            if im > acur:
                acur = im
        fe = acur * self._n_per_a + self._c2 * avp * avp
        # The end stops (a known nonlinearity the linear model leaves out) join the force
        # input: s (k1 + k3 s^2) of the penetration of the measured deflection (the estimate
        # when the sample is unusable).
        ds = y[2] if self._meas_ok and not clip & CLIP_DEFLECTION else x0
        sb = self._stop_bump - ds
        if sb < 0.0:
            sb = 0.0
        sr = ds - self._stop_rebound
        if sr < 0.0:
            sr = 0.0
        fstop = sb * (self._stop_k1 + self._stop_k3 * sb * sb) - sr * (self._stop_k1 + self._stop_k3 * sr * sr)
        f32[0] = (-fe if vp >= 0.0 else fe) + fstop
        fm = f32[0]
        if self._meas_ok:
            acc_s = y[0]
            acc_u = y[1]
            defl = y[2]
            # the update of the subset of measurements not clipped this tick
            sub = clip & CLIP_MEASUREMENTS
            om = sub * _NX * _NX
            on = sub * _NX
            ol = sub * _NX * _NY
            m = self._m
            nf = self._nf
            lg = self._l
            x[0] = (m[om + 0] * x0 + m[om + 1] * x1 + m[om + 2] * x2 + m[om + 3] * x3 + m[om + 4] * x4
                    + nf[on + 0] * fm
                    + lg[ol + 0] * acc_s + lg[ol + 1] * acc_u + lg[ol + 2] * defl)
            x[1] = (m[om + 5] * x0 + m[om + 6] * x1 + m[om + 7] * x2 + m[om + 8] * x3 + m[om + 9] * x4
                    + nf[on + 1] * fm
                    + lg[ol + 3] * acc_s + lg[ol + 4] * acc_u + lg[ol + 5] * defl)
            x[2] = (m[om + 10] * x0 + m[om + 11] * x1 + m[om + 12] * x2 + m[om + 13] * x3 + m[om + 14] * x4
                    + nf[on + 2] * fm
                    + lg[ol + 6] * acc_s + lg[ol + 7] * acc_u + lg[ol + 8] * defl)
            x[3] = (m[om + 15] * x0 + m[om + 16] * x1 + m[om + 17] * x2 + m[om + 18] * x3 + m[om + 19] * x4
                    + nf[on + 3] * fm
                    + lg[ol + 9] * acc_s + lg[ol + 10] * acc_u + lg[ol + 11] * defl)
            x[4] = (m[om + 20] * x0 + m[om + 21] * x1 + m[om + 22] * x2 + m[om + 23] * x3 + m[om + 24] * x4
                    + nf[on + 4] * fm
                    + lg[ol + 12] * acc_s + lg[ol + 13] * acc_u + lg[ol + 14] * defl)
            if not clip & CLIP_DEFLECTION:
                # (a clipped deflection says nothing about the residual: the count holds)
                resid = defl - x[0]
                if resid > self.cal.est_max_residual_m or -resid > self.cal.est_max_residual_m:
                    self._resid_count += 1
                else:
                    self._resid_count = 0
        else:
            # No usable measurement: predict only (open loop through the model).
            a = self._ad
            bd = self._bd
            x[0] = a[0] * x0 + a[1] * x1 + a[2] * x2 + a[3] * x3 + a[4] * x4 + bd[0] * fm
            x[1] = a[5] * x0 + a[6] * x1 + a[7] * x2 + a[8] * x3 + a[9] * x4 + bd[1] * fm
            x[2] = a[10] * x0 + a[11] * x1 + a[12] * x2 + a[13] * x3 + a[14] * x4 + bd[2] * fm
            x[3] = a[15] * x0 + a[16] * x1 + a[17] * x2 + a[18] * x3 + a[19] * x4 + bd[3] * fm
            x[4] = a[20] * x0 + a[21] * x1 + a[22] * x2 + a[23] * x3 + a[24] * x4 + bd[4] * fm
        lim = self.cal.est_limits
        # `not (a <= b)` is also true for NaN, so a NaN estimate counts as diverged.
        if (not (-lim[0] <= x[0] <= lim[0]) or not (-lim[1] <= x[1] <= lim[1]) or not (-lim[2] <= x[2] <= lim[2])
                or not (-lim[3] <= x[3] <= lim[3]) or not (-lim[4] <= x[4] <= lim[4])
                or self._resid_count >= self.cal.est_residual_ticks):
            for i in range(_NX):
                x[i] = 0.0
            self._resid_count = 0
            return FAULT_ESTIMATOR
        return 0

    # 5. ----------------------------------------------------------------
    def semi_active_law(self, f_des: float, v_rel: float, x2_dot: float) -> float:
        """The selected policy on the desired force: stores the force it asks of the EHA in
        force_cmd_n and returns its magnitude when the digipot is to track it, or -1.0 when it
        holds the policy's fixed code (_hold_code: R_max, or the passive code)."""
        v = v_rel
        av = v if v >= 0.0 else -v
        vg = av if av > self.cal.v_guard_m_s else self.cal.v_guard_m_s
        c2vg = self._c2 * vg
        f32 = self._f32
        if self.policy == POLICY_PASSIVE:
            # the fixed damper: its force at this velocity, whatever f_des asks
            fmag = (self._ce_passive + c2vg) * vg
            f32[1] = -fmag if v >= 0.0 else fmag
            self.force_cmd_n = f32[1]
            return -1.0
        f_least = (self._ce_rmax + c2vg) * vg
        if self.policy == POLICY_LQG:
            track = f_des * v < 0.0
        else:
            track = x2_dot * v > 0.0 and f_des * v < 0.0
        if track:
            f_most = (self._ce_rmin + c2vg) * vg
            fmag = f_des if f_des >= 0.0 else -f_des
            if fmag < f_least:
                fmag = f_least
            elif fmag > f_most:
                fmag = f_most
            f32[1] = -fmag if v >= 0.0 else fmag
            self.force_cmd_n = f32[1]
            return fmag
        # Not dissipative (or the paper's test fails): the least force, R_max (erratum 6 (docs/physics.md#item-6)).
        f32[1] = -f_least if v >= 0.0 else f_least
        self.force_cmd_n = f32[1]
        return -1.0

    # 6. ----------------------------------------------------------------
    def force_to_code(self, fmag: float, v_rel: float) -> int:
        """Force -> R -> code: invert |F| = (c_e(R) + C2 |v|) |v| for R (below V_GUARD the
        velocity used is V_GUARD), clamp to the digipot's range, quantise to the 8-bit code."""
        av = v_rel if v_rel >= 0.0 else -v_rel
        vg = av if av > self.cal.v_guard_m_s else self.cal.v_guard_m_s
        ce = fmag / vg - self._c2 * vg
        r = self._kc / ce - self._r_series
        if r < self._r_min:
            r = self._r_min
        elif r > self._r_max:
            r = self._r_max
        code = int((r - self._wiper) * self._code_per_ohm + 0.5)
        if code < DIGIPOT_CODE_MIN:
            code = DIGIPOT_CODE_MIN
        elif code > DIGIPOT_CODE_MAX:
            code = DIGIPOT_CODE_MAX
        return code

    # 7. ----------------------------------------------------------------
    def energy_manager(self) -> int:
        """MOSFET A/B state machine on fresh supercap samples: 4 V / 9 V thresholds (debounced),
        dead time between the two, never charging at or above the over-voltage cut. Returns the
        gates it asks for: bit 0 gate A, bit 1 gate B."""
        fresh = self._adc_fresh
        # the 4 V / 9 V cycle runs on the terminal reading, as the paper's (a charge pulse that
        # lifts the terminal past 9 V ends the charge: boost 1 tops the bank out at its 9 V, so
        # the bank itself would reach the threshold only asymptotically)
        usc = self._f32[3]
        st = self.em_state
        if st == EM_CHARGE or st == EM_DISCHARGE:
            if fresh:
                beyond = usc >= self.cal.em_discharge_at_v if st == EM_CHARGE else usc <= self.cal.em_charge_at_v
                self._em_count = self._em_count + 1 if beyond else 0
                if self._em_count >= self.cal.em_debounce_ticks:
                    self._em_count = 0
                    # This tick is already off: EM_DEAD_TICKS - 1 more to go.
                    self._em_dead = self.cal.em_dead_ticks - 1
                    st = EM_DEAD_TO_DISCHARGE if st == EM_CHARGE else EM_DEAD_TO_CHARGE
        elif self._em_dead > 0:
            self._em_dead -= 1   # both off: this tick is one of the dead time
        else:
            if st == EM_DEAD_TO_DISCHARGE:
                st = EM_DISCHARGE
            elif st == EM_DEAD_TO_CHARGE:
                st = EM_CHARGE
            else:  # EM_OFF: pick the side the bank's voltage calls for
                st = EM_DISCHARGE if usc >= self.cal.em_discharge_at_v else EM_CHARGE
            self._em_count = 0
        self.em_state = st
        if st == EM_CHARGE:
            # never charge a bank at or above the cut, nor while the terminal reads at or above
            # the bank's rating (the hard limit: whatever the estimate of the ESR drop says)
            return 0 if self._f32[4] >= self.cal.em_ov_cut_v or usc >= self.cal.em_ov_hard_v else 1
        return 2 if st == EM_DISCHARGE else 0

    # 8. ----------------------------------------------------------------
    def fault_manager(self, cond: int, code: int, gates: int) -> None:
        """Every condition sets its bit; a bit clears after FAULT_RECOVER_TICKS ticks without its
        condition (FAULT_INTERNAL never does). Any bit set: the safe state; none: the law's
        code and the energy manager's gates go out."""
        fault = self.fault
        if cond or fault:
            clear = self._fault_clear
            rec = self.cal.fault_recover_ticks
            bit = 1
            for i in range(FAULT_BITS):
                if cond & bit:
                    fault |= bit
                    clear[i] = 0
                elif fault & bit and bit != FAULT_INTERNAL:
                    clear[i] += 1
                    if clear[i] >= rec:
                        clear[i] = 0
                        fault &= ~bit
                bit <<= 1
            self.fault = fault
        if fault:
            self.safe_state()
            return
        self.digipot_code = code
        # Interlock: the state machine gives at most one of them; the last word is here.
        self.gate_a = (gates & 1) != 0 and (gates & 2) == 0
        self.gate_b = (gates & 2) != 0
