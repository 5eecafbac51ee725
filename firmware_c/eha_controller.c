/* eha_controller.c - one tick of the DSP control loop in C99: the C build of
 * firmware_py/controller.py, step for step (one function per step, the same names).
 *
 * Arithmetic contract (the same text heads firmware_py/controller.py;
 * docs/firmware-arithmetic.md says why it makes the two builds bit-identical):
 *  - Stores are float32: state, active gains, calibration, scalar constants, the measurements,
 *    the measured and commanded force, speed and bank voltage are float variables or the
 *    float32 literals of the generated eha_firmware.h (Python: array('f') buffers and
 *    float32-rounded constants).
 *  - Intermediates are binary64: every expression is evaluated in double, each float operand
 *    cast to double explicitly, in the order the Python writes it (the same parenthesisation,
 *    left to right), and rounded to float32 only where Python stores into an array('f'): an
 *    explicit (float) cast at the same place. Build with -ffp-contract=off (no fused
 *    multiply-add) and never with -ffast-math or any other reassociation; FLT_EVAL_METHOD must
 *    be 0 or 1 (checked below), so a double is evaluated as a double.
 *  - Integers stay integers (counts, codes, counters, bits), fixed-width, and never overflow:
 *    the stale and frozen counters saturate at their limit + 1, as in Python.
 *  - Float -> int is Python's int() (truncation) followed by a clamp: to_index() clamps in
 *    double first, then truncates, which gives the same integer for every finite value.
 *    Python raises on int() of NaN or inf and on a division by zero, and its top-level catch
 *    answers with FAULT_INTERNAL; the C tests the same values at the same two conversions
 *    and two divisions (where the C operation would be undefined or silently non-finite) and
 *    answers the same way, at the same point of the tick.
 *
 * No dynamic allocation, no recursion, no library call: only <stdint.h>, <stddef.h> and
 * <float.h>, so the same file builds for a bare-metal target.
 */
#include <float.h>
#include <stddef.h>
#include <stdint.h>

#include "eha_controller.h"
#include "eha_firmware.h"

#if !defined(FLT_EVAL_METHOD) || (FLT_EVAL_METHOD != 0 && FLT_EVAL_METHOD != 1)
#error "the arithmetic contract needs double evaluated as double (FLT_EVAL_METHOD 0 or 1)"
#endif

/* Compile-time checks of the generated constants (Python checks them in __init__). */
#define EHA_STATIC_ASSERT(name, cond) typedef char eha_static_assert_##name[(cond) ? 1 : -1]
EHA_STATIC_ASSERT(channels, EHA_ADC_CHANNELS == EHA_NCH);
EHA_STATIC_ASSERT(nx, EHA_GT_NX == EHA_NX);
EHA_STATIC_ASSERT(ny, EHA_GT_NY == EHA_NY);
EHA_STATIC_ASSERT(subsets, EHA_GT_SUBSETS == EHA_NSUB && (EHA_CLIP_MEASUREMENTS + 1u) == (unsigned)EHA_NSUB);
EHA_STATIC_ASSERT(bins, EHA_GT_BINS >= 1 && EHA_GT_BINS <= 65535);
EHA_STATIC_ASSERT(cal_bins, EHA_GT_BINS == EHA_NBIN);
EHA_STATIC_ASSERT(cal_modes, EHA_MODE_COUNT == EHA_NMODE);
EHA_STATIC_ASSERT(rmax_code, EHA_DIGIPOT_CODE_RMAX >= EHA_DIGIPOT_CODE_MIN
                  && EHA_DIGIPOT_CODE_RMAX <= EHA_DIGIPOT_CODE_MAX);
EHA_STATIC_ASSERT(code_min, EHA_DIGIPOT_CODE_MIN == 0);
EHA_STATIC_ASSERT(fault_bits, EHA_FAULT_INTERNAL == (1u << (EHA_NFAULT - 1)));
EHA_STATIC_ASSERT(modes, EHA_MODE_COUNT == 3 && EHA_MODE_START >= 0 && EHA_MODE_START < EHA_MODE_COUNT);
EHA_STATIC_ASSERT(fade_ticks, EHA_MODE_FADE_TICKS >= 1);

/* Where the Python tick raises (see the contract above). */
#define EHA_RAISES (-1)

/* f32[] slots (Controller._f32) */
#define F32_FORCE_MEAS 0
#define F32_FORCE_CMD 1
#define F32_SPEED 2
#define F32_SUPERCAP_V 3
#define F32_BANK_V 4
#define F32_CURRENT_PREV 5

static const char build_id[] = EHA_PARAM_SET_NAME " " EHA_PARAM_HASH " " EHA_CALIBRATION_HASH
                               " " EHA_DESIGN_HASH;

/* ------------------------------------------------------------------ helpers */

/* A finite double (no <math.h> on a bare-metal build): NaN fails both tests. */
static int32_t is_finite(double d)
{
    return (d >= -DBL_MAX && d <= DBL_MAX) ? 1 : 0;
}

/* Python's int(d) clamped to [0, hi], for 0 <= hi; EHA_RAISES where int() raises. int()
 * truncates toward zero, so every d < 0 ends at 0 and every d >= hi at hi. */
static int32_t to_index(double d, int32_t hi)
{
    if (is_finite(d) == 0) {
        return EHA_RAISES;
    }
    if (d < 0.0) {
        return 0;
    }
    if (d >= (double)hi) {
        return hi;
    }
    return (int32_t)d;
}

/* The stuck limit of channel i: its stuck_ticks, or INT32_MAX for an unchecked channel. */
static int32_t adc_stuck_limit(const eha_cal_t *cal, int32_t i)
{
    return (cal->adc_stuck_ticks[i] > 0) ? cal->adc_stuck_ticks[i] : INT32_MAX;
}

/* ------------------------------------------------------------------ state */

/* Copy the active bin's regulator rows of the mode in use and of the mode a fade leaves into
 * their buffers (on a bin change and on a mode switch). */
static void select_mode_gains(eha_controller_t *c)
{
    int32_t i;
    for (i = 0; i < EHA_NX; i++) {
        c->k[i] = c->cal->gt_mode_k[c->drive_mode][c->speed_bin][i];
        c->k_from[i] = c->cal->gt_mode_k[c->mode_from][c->speed_bin][i];
    }
}

/* Copy bin b's gains into the active buffers (the tick calls it only on a bin change). */
static void select_bin(eha_controller_t *c, int32_t b)
{
    int32_t i;
    int32_t j;
    int32_t s;
    for (i = 0; i < EHA_NX; i++) {
        for (j = 0; j < EHA_NX; j++) {
            c->ad[i * EHA_NX + j] = c->cal->gt_ad[b][i][j];
        }
        for (s = 0; s < EHA_NSUB; s++) {
            for (j = 0; j < EHA_NX; j++) {
                c->m[(s * EHA_NX + i) * EHA_NX + j] = c->cal->gt_m[b][s][i][j];
            }
            for (j = 0; j < EHA_NY; j++) {
                c->l[(s * EHA_NX + i) * EHA_NY + j] = c->cal->gt_l[b][s][i][j];
            }
            c->nf[s * EHA_NX + i] = c->cal->gt_nf[b][s][i];
        }
        c->bd[i] = c->cal->gt_bd[b][i];
    }
    c->speed_bin = (uint16_t)b;
    select_mode_gains(c);
}

/* The values derived from the calibration page (Controller._derive). */
static void derive(eha_controller_t *c)
{
    if (c->policy == EHA_POLICY_PASSIVE) {
        c->hold_code = (int32_t)c->cal->digipot_passive_code;
    } else {
        c->hold_code = EHA_DIGIPOT_CODE_RMAX;
    }
    c->ce_passive = (float)((double)EHA_KC / ((double)EHA_R_SERIES_OHM + (double)EHA_DIGIPOT_WIPER_OHM
                                              + (double)c->cal->digipot_passive_code
                                                / (double)EHA_DIGIPOT_CODE_PER_OHM));
}

int32_t eha_init(eha_controller_t *c, int32_t policy)
{
    if (policy != EHA_POLICY_LQG && policy != EHA_POLICY_PAPER_RULE && policy != EHA_POLICY_PASSIVE) {
        return -1;
    }
    c->policy = policy;
    c->cal = &EHA_CAL_REFERENCE;
    derive(c);
    eha_reset(c);
    return 0;
}

const eha_cal_t *eha_cal_reference(void)
{
    return &EHA_CAL_REFERENCE;
}

/* 1 when every one of the n floats at v is finite (firmware_py.calibration._finite). */
static int32_t all_finite(const float *v, int32_t n)
{
    int32_t i;
    int32_t ok = 1;
    for (i = 0; i < n; i++) {
        if (is_finite((double)v[i]) == 0) {
            ok = 0;
        }
    }
    return ok;
}

static int32_t ticks_ok(int32_t v, int32_t lo)
{
    return (v >= lo && v <= EHA_CAL_TICKS_MAX) ? 1 : 0;
}

/* 0 when the firmware accepts the page, -1 otherwise (firmware_py.calibration.check). */
static int32_t cal_check(const eha_cal_t *k)
{
    int32_t i;
    int32_t ok = 1;
    const float scalars[7] = {k->em_charge_at_v, k->em_discharge_at_v, k->em_ov_cut_v, k->em_ov_recover_v,
                              k->em_ov_hard_v, k->v_guard_m_s, k->est_max_residual_m};
    if (all_finite(scalars, 7) == 0 || all_finite(k->est_limits, EHA_NX) == 0
        || all_finite(k->adc_zero_count, EHA_NCH) == 0 || all_finite(k->adc_unit_per_count, EHA_NCH) == 0
        || all_finite(&k->gt_mode_k[0][0][0], EHA_NMODE * EHA_NBIN * EHA_NX) == 0
        || all_finite(&k->gt_bd[0][0], EHA_NBIN * EHA_NX) == 0
        || all_finite(&k->gt_ad[0][0][0], EHA_NBIN * EHA_NX * EHA_NX) == 0
        || all_finite(&k->gt_nf[0][0][0], EHA_NBIN * EHA_NSUB * EHA_NX) == 0
        || all_finite(&k->gt_m[0][0][0][0], EHA_NBIN * EHA_NSUB * EHA_NX * EHA_NX) == 0
        || all_finite(&k->gt_l[0][0][0][0], EHA_NBIN * EHA_NSUB * EHA_NX * EHA_NY) == 0) {
        ok = 0;
    } else if (!(k->em_charge_at_v < k->em_discharge_at_v && k->em_discharge_at_v < k->em_ov_cut_v
                 && k->em_ov_cut_v <= k->em_ov_hard_v && k->em_ov_recover_v < k->em_ov_cut_v)) {
        ok = 0;
    } else if (ticks_ok(k->em_dead_ticks, 1) == 0 || ticks_ok(k->em_debounce_ticks, 0) == 0
               || ticks_ok(k->fault_stale_ticks, 0) == 0 || ticks_ok(k->fault_recover_ticks, 0) == 0
               || ticks_ok(k->est_residual_ticks, 1) == 0) {
        ok = 0;
    } else if (!(k->v_guard_m_s > 0.0f && k->est_max_residual_m > 0.0f)) {
        ok = 0; /* the passive code is a uint8_t: always within the digipot's 0..255 */
    } else {
        for (i = 0; i < EHA_NCH; i++) {
            if (!(k->adc_valid_min[i] >= 0 && k->adc_valid_min[i] < k->adc_valid_max[i]
                  && k->adc_valid_max[i] <= (int32_t)EHA_ADC_MAX_COUNT && k->adc_clip_min[i] >= -1
                  && k->adc_clip_min[i] <= (int32_t)EHA_ADC_MAX_COUNT && k->adc_clip_max[i] >= 0
                  && k->adc_clip_max[i] <= (int32_t)EHA_ADC_MAX_COUNT && ticks_ok(k->adc_stuck_ticks[i], 0) != 0)) {
                ok = 0;
            }
        }
    }
    return (ok != 0) ? 0 : -1;
}

int32_t eha_set_cal(eha_controller_t *c, const eha_cal_t *cal)
{
    if (cal == NULL || cal_check(cal) != 0) {
        return -1;
    }
    c->cal = cal;
    derive(c);
    select_bin(c, (int32_t)c->speed_bin);
    return 0;
}

void eha_reset(eha_controller_t *c)
{
    int32_t i;
    for (i = 0; i < EHA_NX; i++) {
        c->estimate[i] = 0.0f;
    }
    for (i = 0; i < 4; i++) {
        c->f32[i] = 0.0f;
        c->y[i] = 0.0f;
    }
    c->f32[F32_BANK_V] = 0.0f;
    c->f32[F32_CURRENT_PREV] = 0.0f;
    c->adc_clipped = 0u;
    for (i = 0; i < EHA_NCH; i++) {
        c->adc_last[i] = -1;
        c->adc_same[i] = 0;
    }
    for (i = 0; i < EHA_NFAULT; i++) {
        c->fault_clear[i] = 0;
    }
    c->adc_stale = 0;
    c->adc_frozen = 0;
    c->adc_fresh = 0;
    c->meas_ok = 0;
    c->speed_stale = 0;
    c->speed_have = 0;
    c->speed_last_raw = 0;
    c->ov_latched = 0;
    c->gate_a_prev = 0;
    c->resid_count = 0;
    c->em_count = 0;
    c->em_dead = c->cal->em_dead_ticks;
    c->em_state = EHA_EM_OFF;
    c->fault = EHA_FAULT_NONE;
    c->digipot_code = c->cal->digipot_passive_code;
    c->gate_a = 0u;
    c->gate_b = 0u;
    c->force_cmd_n = 0.0f;
    c->drive_mode = (uint8_t)EHA_MODE_START;
    c->mode_req = EHA_MODE_START;
    c->mode_from = EHA_MODE_START;
    c->fade_j = 0;
    c->mode_fading = 0u;
    c->mode_rejects = 0u;
    select_bin(c, 0);
}

static void safe_state(eha_controller_t *c)
{
    c->digipot_code = c->cal->digipot_passive_code;
    c->gate_a = 0u;
    c->gate_b = 0u;
    c->em_state = EHA_EM_OFF;
    c->em_dead = c->cal->em_dead_ticks;
    c->em_count = 0;
}

void eha_internal_fault(eha_controller_t *c)
{
    c->fault = (uint16_t)(c->fault | EHA_FAULT_INTERNAL);
    safe_state(c);
}

/* ------------------------------------------------------------------ 1. adc_checks */

/* ADC freshness, range, stuck and hung-converter checks, the conversion to engineering units,
 * and the supercap over-voltage latch. Leaves the measurements in y (zero when the buffer is
 * unusable) and the bank voltage in f32[F32_SUPERCAP_V] (kept from the last usable sample);
 * sets adc_fresh and meas_ok. Returns the FAULT_ADC_* and FAULT_OVERVOLTAGE conditions. */
static uint16_t adc_checks(eha_controller_t *c, int32_t adc_status, const uint16_t counts[EHA_NCH])
{
    uint16_t cond = 0u;
    int32_t fresh;
    int32_t meas_ok = 0;
    uint32_t clip = 0u;
    int32_t sc_new = 0;
    int32_t ga_last;
    int32_t ga_before;

    /* Freshness. */
    if (adc_status == EHA_HAL_OK) {
        c->adc_stale = 0;
        fresh = 1;
    } else if (adc_status == EHA_HAL_STALE) {
        if (c->adc_stale <= c->cal->fault_stale_ticks) { /* saturates at the limit + 1 */
            c->adc_stale++;
        }
        fresh = 0;
    } else { /* HAL_ERROR or an unknown status: the buffer is undefined */
        c->adc_stale = c->cal->fault_stale_ticks + 1;
        fresh = 0;
    }
    if (c->adc_stale > c->cal->fault_stale_ticks) {
        cond |= EHA_FAULT_ADC_STALE;
    }
    if (adc_status == EHA_HAL_OK || adc_status == EHA_HAL_STALE) {
        int32_t n[EHA_NCH];
        int32_t in_range = 1;
        int32_t i;
        for (i = 0; i < EHA_NCH; i++) {
            n[i] = (int32_t)counts[i];
            if (n[i] < c->cal->adc_valid_min[i] || n[i] > c->cal->adc_valid_max[i]) {
                in_range = 0;
            }
        }
        if (in_range == 0) {
            cond |= EHA_FAULT_ADC_RANGE;
        } else {
            meas_ok = fresh;
            /* Clipped: inside the band, at the sensor's own full-scale count (a healthy sensor
             * beyond its range, not a wiring fault). */
            for (i = 0; i < EHA_NCH; i++) {
                if (n[i] <= c->cal->adc_clip_min[i] || n[i] >= c->cal->adc_clip_max[i]) {
                    clip |= (uint32_t)1u << (uint32_t)i;
                }
            }
        }
        if (fresh != 0) {
            int32_t stuck = 0;
            int32_t noisy_any = 0;
            int32_t all_repeat = 1;
            /* a new supercap conversion (the held slow-frame sample repeats its count) */
            sc_new = (n[EHA_ADC_SUPERCAP_V] != c->adc_last[EHA_ADC_SUPERCAP_V]) ? (int32_t)1 : (int32_t)0;
            /* Stuck: the same count as last time, counted up to the channel's limit (the limit
             * is INT32_MAX for unchecked channels, so they never trip). */
            for (i = 0; i < EHA_NCH; i++) {
                int32_t lim = adc_stuck_limit(c->cal, i);
                if (n[i] == c->adc_last[i]) {
                    if (c->adc_same[i] < lim) {
                        c->adc_same[i]++;
                    }
                } else {
                    c->adc_last[i] = n[i];
                    c->adc_same[i] = 0;
                }
                if (c->adc_same[i] >= lim) {
                    stuck = 1;
                }
            }
            if (stuck != 0) {
                cond |= EHA_FAULT_ADC_STUCK;
                meas_ok = 0;
            }
            /* A hung converter: every noise-checked channel (stuck_ticks > 0) that is not clipped
             * repeats its count in the same sample; for more than FAULT_STALE_TICKS samples that
             * is stale data (a clipped channel repeats its full-scale count by nature). */
            for (i = 0; i < EHA_NCH; i++) {
                if (c->cal->adc_stuck_ticks[i] > 0 && (clip & ((uint32_t)1u << (uint32_t)i)) == 0u) {
                    noisy_any = 1;
                    if (c->adc_same[i] == 0) {
                        all_repeat = 0;
                    }
                }
            }
            if (noisy_any != 0 && all_repeat != 0) {
                if (c->adc_frozen <= c->cal->fault_stale_ticks) { /* saturates at the limit + 1 */
                    c->adc_frozen++;
                }
            } else {
                c->adc_frozen = 0;
            }
            if (c->adc_frozen > c->cal->fault_stale_ticks) {
                cond |= EHA_FAULT_ADC_STUCK;
                meas_ok = 0;
            }
        }
        /* Engineering units, stored as float variables (rounded to float32). */
        c->y[0] = (float)(((double)n[0] - (double)c->cal->adc_zero_count[0]) * (double)c->cal->adc_unit_per_count[0]);
        c->y[1] = (float)(((double)n[1] - (double)c->cal->adc_zero_count[1]) * (double)c->cal->adc_unit_per_count[1]);
        c->y[2] = (float)(((double)n[2] - (double)c->cal->adc_zero_count[2]) * (double)c->cal->adc_unit_per_count[2]);
        c->f32[F32_SUPERCAP_V] = (float)(((double)n[3] - (double)c->cal->adc_zero_count[3])
                                         * (double)c->cal->adc_unit_per_count[3]);
        c->y[3] = (float)(((double)n[4] - (double)c->cal->adc_zero_count[4]) * (double)c->cal->adc_unit_per_count[4]);
    } else {
        c->y[0] = 0.0f;
        c->y[1] = 0.0f;
        c->y[2] = 0.0f;
        c->y[3] = 0.0f;
    }
    c->adc_fresh = fresh;
    c->meas_ok = meas_ok;
    c->adc_clipped = (uint8_t)clip;
    /* The bank's own voltage: the terminal reading less the ESR drop of the charge current
     * (i = eta1 R0 I^2 / U while gate A was on; I^2: the mean square of the ramp from the last
     * sample's current a down to this one's b, or b^2 when it rose), taken on each new
     * conversion of an unclipped terminal; with gate A on over the last period only, the
     * estimate holds (the current stepped up to an unknown value). */
    ga_last = (c->gate_a != 0u) ? (int32_t)1 : (int32_t)0;
    ga_before = c->gate_a_prev;
    c->gate_a_prev = ga_last;
    if (fresh != 0) {
        double ub;
        if (sc_new != 0 && (clip & EHA_CLIP_SUPERCAP_V) == 0u && (ga_before != 0 || ga_last == 0)) {
            double usc = (double)c->f32[F32_SUPERCAP_V];
            if (ga_last != 0 && usc > 0.0) {
                double a = (double)c->f32[F32_CURRENT_PREV];
                double b = (double)c->y[3];
                double i2;
                if (a < 0.0) {
                    a = -a;
                }
                if (b < 0.0) {
                    b = -b;
                }
                i2 = (a > b) ? (a * a + a * b + b * b) / 3.0 : b * b;
                c->f32[F32_BANK_V] = (float)(usc - (double)EHA_EM_CHARGE_DROP_V2_PER_A2 * i2 / usc);
            } else if (c->gate_b != 0u && usc > 0.0) {
                /* feeding boost 2: the bank is at most the reading plus ESR P2 / U */
                c->f32[F32_BANK_V] = (float)(usc + (double)EHA_EM_DISCHARGE_RISE_V2 / usc);
            } else {
                c->f32[F32_BANK_V] = (float)usc;
            }
        }
        c->f32[F32_CURRENT_PREV] = c->y[3];
        /* Over-voltage of the bank: set at the cut, held until it is below the recover level. */
        ub = (double)c->f32[F32_BANK_V];
        if (ub >= (double)c->cal->em_ov_cut_v) {
            c->ov_latched = 1;
        } else if (ub < (double)c->cal->em_ov_recover_v) {
            c->ov_latched = 0;
        } else {
            /* between recover and cut: the latch holds */
        }
    }
    if (c->ov_latched != 0) {
        cond |= EHA_FAULT_OVERVOLTAGE;
    }
    return cond;
}

/* ------------------------------------------------------------------ 2. speed_checks */

/* Vehicle speed: freshness, range and step checks, the conversion to m/s in f32[F32_SPEED]
 * (kept from the last valid sample). Returns the FAULT_SPEED_* conditions. */
static uint16_t speed_checks(eha_controller_t *c, int32_t speed_status, uint16_t speed_raw)
{
    uint16_t cond = 0u;
    if (speed_status == EHA_HAL_OK) {
        c->speed_stale = 0;
    } else if (speed_status == EHA_HAL_STALE) {
        if (c->speed_stale <= c->cal->fault_stale_ticks) { /* saturates at the limit + 1 */
            c->speed_stale++;
        }
    } else {
        c->speed_stale = c->cal->fault_stale_ticks + 1;
    }
    if (c->speed_stale > c->cal->fault_stale_ticks) {
        cond |= EHA_FAULT_SPEED_STALE;
    }
    if (speed_status == EHA_HAL_OK || speed_status == EHA_HAL_STALE) {
        int32_t raw = (int32_t)speed_raw;
        int32_t step = raw - c->speed_last_raw;
        /* (raw < 0 cannot happen for a uint16_t: the Python test of it has no C twin) */
        if (raw > EHA_SPEED_VALID_MAX_COUNT
            || (c->speed_have != 0 && (step > EHA_SPEED_MAX_STEP_COUNT || -step > EHA_SPEED_MAX_STEP_COUNT))) {
            cond |= EHA_FAULT_SPEED_INVALID;
        } else {
            c->f32[F32_SPEED] = (float)((double)raw * (double)EHA_SPEED_M_S_PER_COUNT);
        }
        c->speed_last_raw = raw;
        c->speed_have = 1;
    }
    return cond;
}

/* ------------------------------------------------------------------ 2b. mode_checks */

/* The drive-mode input: EHA_HAL_OK with a value that names a mode is the new request;
 * EHA_HAL_STALE is no news; EHA_HAL_ERROR (or an unknown status) and a value that names no
 * mode count in mode_rejects, never a fault, and the last valid request stays. A request other
 * than the mode in use switches the regulator table at this tick and starts the cross-fade,
 * unless one is running (it waits for its end). */
static void mode_checks(eha_controller_t *c, int32_t mode_status, uint8_t mode_raw)
{
    if (mode_status == EHA_HAL_OK) {
        if ((int32_t)mode_raw < EHA_MODE_COUNT) {
            c->mode_req = (int32_t)mode_raw;
        } else if (c->mode_rejects < (uint16_t)EHA_MODE_REJECTS_MAX) {
            c->mode_rejects = (uint16_t)(c->mode_rejects + 1u);
        } else {
            /* saturated */
        }
    } else if (mode_status != EHA_HAL_STALE) {
        if (c->mode_rejects < (uint16_t)EHA_MODE_REJECTS_MAX) {
            c->mode_rejects = (uint16_t)(c->mode_rejects + 1u);
        }
    } else {
        /* no news */
    }
    if (c->fade_j == 0 && c->mode_req != (int32_t)c->drive_mode) {
        c->mode_from = (int32_t)c->drive_mode;
        c->drive_mode = (uint8_t)c->mode_req;
        c->fade_j = 1;
        c->mode_fading = 1u;
        select_mode_gains(c);
    }
}

/* ------------------------------------------------------------------ 3. gain_lookup */

/* Gain-table bin: nearest on the uniform speed grid; the bin's gains are copied in when it
 * changes. Returns 0, or EHA_RAISES where the Python int() raises. */
static int32_t gain_lookup(eha_controller_t *c)
{
    int32_t b = to_index(((double)c->f32[F32_SPEED] - (double)EHA_GT_SPEED0_M_S) * (double)EHA_GT_INV_SPEED_STEP_S_PER_M
                         + 0.5, EHA_GT_BINS - 1);
    if (b == EHA_RAISES) {
        return EHA_RAISES;
    }
    if (b != (int32_t)c->speed_bin) {
        select_bin(c, b);
    }
    return 0;
}

/* ------------------------------------------------------------------ 4. kalman_update */

/* Estimator: the measurement update when the sample passed its checks, otherwise a
 * prediction through the model; the residual and bounds checks. Returns FAULT_ESTIMATOR when
 * the estimate diverged (it is then reset to rest). */
static uint16_t kalman_update(eha_controller_t *c)
{
    double xo[EHA_NX];
    double cur = (double)c->y[3];
    double acur;
    double vp;
    double avp;
    double fe;
    double ds;
    double sb;
    double sr;
    double fstop;
    double fm;
    double acc;
    uint32_t clip = (uint32_t)c->adc_clipped;
    int32_t diverged = 0;
    int32_t i;
    int32_t j;
    for (i = 0; i < EHA_NX; i++) {
        xo[i] = (double)c->estimate[i];
    }
    /* Force input: the EHA force measured through the generator current (|I| with the sign of
     * the last relative velocity estimate, plus the pipeline term). */
    vp = xo[1] - xo[3];
    avp = (vp >= 0.0) ? vp : -vp;
    acur = (cur >= 0.0) ? cur : -cur;
    if ((clip & EHA_CLIP_GEN_CURRENT) != 0u) {
        /* the current sensor at its full scale: at least that, and what the last code draws */
        double r = (double)EHA_DIGIPOT_WIPER_OHM + (double)c->digipot_code / (double)EHA_DIGIPOT_CODE_PER_OHM;
        double im = (double)EHA_KC * avp / (((double)EHA_R_SERIES_OHM + r) * (double)EHA_N_PER_A);
        if (im > acur) {
            acur = im;
        }
    }
    fe = acur * (double)EHA_N_PER_A + (double)EHA_C2_N_S2_PER_M2 * avp * avp;
    /* the end stops' force of the measured deflection (the estimate when it is unusable) */
    ds = (c->meas_ok != 0 && (clip & EHA_CLIP_DEFLECTION) == 0u) ? (double)c->y[2] : xo[0];
    sb = (double)EHA_STOP_BUMP_M - ds;
    if (sb < 0.0) {
        sb = 0.0;
    }
    sr = ds - (double)EHA_STOP_REBOUND_M;
    if (sr < 0.0) {
        sr = 0.0;
    }
    fstop = sb * ((double)EHA_STOP_K1_N_PER_M + (double)EHA_STOP_K3_N_PER_M3 * sb * sb)
            - sr * ((double)EHA_STOP_K1_N_PER_M + (double)EHA_STOP_K3_N_PER_M3 * sr * sr);
    c->f32[F32_FORCE_MEAS] = (float)(((vp >= 0.0) ? -fe : fe) + fstop);
    fm = (double)c->f32[F32_FORCE_MEAS];
    if (c->meas_ok != 0) {
        /* the update of the subset of measurements not clipped this tick */
        uint32_t sub_mask = clip & EHA_CLIP_MEASUREMENTS;
        int32_t sub = (int32_t)sub_mask;
        const float *m = &c->m[sub * EHA_NX * EHA_NX];
        const float *nf = &c->nf[sub * EHA_NX];
        const float *l = &c->l[sub * EHA_NX * EHA_NY];
        for (i = 0; i < EHA_NX; i++) {
            /* left to right as Python's sum: m x, then nf F, then L y */
            acc = (double)m[i * EHA_NX] * xo[0];
            for (j = 1; j < EHA_NX; j++) {
                acc = acc + (double)m[i * EHA_NX + j] * xo[j];
            }
            acc = acc + (double)nf[i] * fm;
            for (j = 0; j < EHA_NY; j++) {
                acc = acc + (double)l[i * EHA_NY + j] * (double)c->y[j];
            }
            c->estimate[i] = (float)acc;
        }
        if ((clip & EHA_CLIP_DEFLECTION) == 0u) {
            /* (a clipped deflection says nothing about the residual: the count holds) */
            double resid = (double)c->y[2] - (double)c->estimate[0];
            if (resid > (double)c->cal->est_max_residual_m || -resid > (double)c->cal->est_max_residual_m) {
                c->resid_count++;
            } else {
                c->resid_count = 0;
            }
        }
    } else {
        /* No usable measurement: predict only (open loop through the model). */
        for (i = 0; i < EHA_NX; i++) {
            acc = (double)c->ad[i * EHA_NX] * xo[0];
            for (j = 1; j < EHA_NX; j++) {
                acc = acc + (double)c->ad[i * EHA_NX + j] * xo[j];
            }
            acc = acc + (double)c->bd[i] * fm;
            c->estimate[i] = (float)acc;
        }
    }
    /* !(a <= b) is also true for NaN, so a NaN estimate counts as diverged. */
    for (i = 0; i < EHA_NX; i++) {
        double x = (double)c->estimate[i];
        double lim = (double)c->cal->est_limits[i];
        if (!(-lim <= x && x <= lim)) {
            diverged = 1;
        }
    }
    if (diverged != 0 || c->resid_count >= c->cal->est_residual_ticks) {
        for (i = 0; i < EHA_NX; i++) {
            c->estimate[i] = 0.0f;
        }
        c->resid_count = 0;
        return EHA_FAULT_ESTIMATOR;
    }
    return 0u;
}

/* ------------------------------------------------------------------ 5. semi_active_law */

/* The selected policy on the desired force: stores the force it asks of the EHA in
 * force_cmd_n and returns its magnitude when the digipot is to track it, or -1.0 when it
 * holds the policy's fixed code (hold_code: R_max, or the passive code). */
static double semi_active_law(eha_controller_t *c, double f_des, double v_rel, double x2_dot)
{
    double v = v_rel;
    double av = (v >= 0.0) ? v : -v;
    double vg = (av > (double)c->cal->v_guard_m_s) ? av : (double)c->cal->v_guard_m_s;
    double c2vg = (double)EHA_C2_N_S2_PER_M2 * vg;
    double fmag;
    double f_least;
    int32_t track = 0;
    if (c->policy == EHA_POLICY_PASSIVE) {
        /* the fixed damper: its force at this velocity, whatever f_des asks */
        fmag = ((double)c->ce_passive + c2vg) * vg;
        c->f32[F32_FORCE_CMD] = (float)((v >= 0.0) ? -fmag : fmag);
        c->force_cmd_n = c->f32[F32_FORCE_CMD];
        return -1.0;
    }
    f_least = ((double)EHA_CE_RMAX_N_S_PER_M + c2vg) * vg;
    if (c->policy == EHA_POLICY_LQG) {
        if (f_des * v < 0.0) {
            track = 1;
        }
    } else {
        if (x2_dot * v > 0.0 && f_des * v < 0.0) {
            track = 1;
        }
    }
    if (track != 0) {
        double f_most = ((double)EHA_CE_RMIN_N_S_PER_M + c2vg) * vg;
        fmag = (f_des >= 0.0) ? f_des : -f_des;
        if (fmag < f_least) {
            fmag = f_least;
        } else if (fmag > f_most) {
            fmag = f_most;
        } else {
            /* within the EHA's range: as asked */
        }
        c->f32[F32_FORCE_CMD] = (float)((v >= 0.0) ? -fmag : fmag);
        c->force_cmd_n = c->f32[F32_FORCE_CMD];
        return fmag;
    }
    /* Not dissipative (or the paper's test fails): the least force, R_max (erratum 6). */
    c->f32[F32_FORCE_CMD] = (float)((v >= 0.0) ? -f_least : f_least);
    c->force_cmd_n = c->f32[F32_FORCE_CMD];
    return -1.0;
}

/* ------------------------------------------------------------------ 6. force_to_code */

/* Force -> R -> code: invert |F| = (c_e(R) + C2 |v|) |v| for R (below V_GUARD the velocity
 * used is V_GUARD), clamp to the digipot's range, quantise to the 8-bit code. Returns the
 * code, or EHA_RAISES where Python raises (a zero divisor, a non-finite code). */
static int32_t force_to_code(const eha_controller_t *c, double fmag, double v_rel)
{
    double av = (v_rel >= 0.0) ? v_rel : -v_rel;
    double vg = (av > (double)c->cal->v_guard_m_s) ? av : (double)c->cal->v_guard_m_s;
    double ce;
    double r;
    (void)c;
    if (vg == 0.0) {
        return EHA_RAISES;
    }
    ce = fmag / vg - (double)EHA_C2_N_S2_PER_M2 * vg;
    if (ce == 0.0) {
        return EHA_RAISES;
    }
    r = (double)EHA_KC / ce - (double)EHA_R_SERIES_OHM;
    if (r < (double)EHA_R_MIN_OHM) {
        r = (double)EHA_R_MIN_OHM;
    } else if (r > (double)EHA_R_MAX_OHM) {
        r = (double)EHA_R_MAX_OHM;
    } else {
        /* within the digipot's range */
    }
    return to_index((r - (double)EHA_DIGIPOT_WIPER_OHM) * (double)EHA_DIGIPOT_CODE_PER_OHM + 0.5,
                    EHA_DIGIPOT_CODE_MAX);
}

int32_t eha_law(eha_controller_t *c, double f_des, double v_rel, double x2_dot)
{
    double fmag = semi_active_law(c, f_des, v_rel, x2_dot);
    if (fmag >= 0.0) {
        return force_to_code(c, fmag, v_rel);
    }
    return c->hold_code;
}

/* ------------------------------------------------------------------ 7. energy_manager */

#define GATE_A ((uint8_t)1u)
#define GATE_B ((uint8_t)2u)

/* MOSFET A/B state machine on fresh supercap samples: 4 V / 9 V thresholds (debounced), dead
 * time between the two, never charging at or above the over-voltage cut. Returns the gates it
 * asks for: GATE_A, GATE_B or 0. */
static uint8_t energy_manager(eha_controller_t *c)
{
    double usc = (double)c->f32[F32_SUPERCAP_V]; /* the terminal reading: the paper's 4 V / 9 V cycle */
    int32_t st = (int32_t)c->em_state;
    if (st == EHA_EM_CHARGE || st == EHA_EM_DISCHARGE) {
        if (c->adc_fresh != 0) {
            int32_t beyond = 0;
            if (st == EHA_EM_CHARGE) {
                if (usc >= (double)c->cal->em_discharge_at_v) {
                    beyond = 1;
                }
            } else {
                if (usc <= (double)c->cal->em_charge_at_v) {
                    beyond = 1;
                }
            }
            c->em_count = (beyond != 0) ? c->em_count + 1 : 0;
            if (c->em_count >= c->cal->em_debounce_ticks) {
                c->em_count = 0;
                /* This tick is already off: EM_DEAD_TICKS - 1 more to go. */
                c->em_dead = c->cal->em_dead_ticks - 1;
                if (st == EHA_EM_CHARGE) {
                    st = EHA_EM_DEAD_TO_DISCHARGE;
                } else {
                    st = EHA_EM_DEAD_TO_CHARGE;
                }
            }
        }
    } else if (c->em_dead > 0) {
        c->em_dead--; /* both off: this tick is one of the dead time */
    } else {
        if (st == EHA_EM_DEAD_TO_DISCHARGE) {
            st = EHA_EM_DISCHARGE;
        } else if (st == EHA_EM_DEAD_TO_CHARGE) {
            st = EHA_EM_CHARGE;
        } else { /* EM_OFF: pick the side the bank's voltage calls for */
            if (usc >= (double)c->cal->em_discharge_at_v) {
                st = EHA_EM_DISCHARGE;
            } else {
                st = EHA_EM_CHARGE;
            }
        }
        c->em_count = 0;
    }
    c->em_state = (uint8_t)st;
    if (st == EHA_EM_CHARGE) {
        /* never charge a bank at or above the cut, nor while the terminal reads at or above the
         * bank's rating (the hard limit) */
        return ((double)c->f32[F32_BANK_V] >= (double)c->cal->em_ov_cut_v || usc >= (double)c->cal->em_ov_hard_v)
                   ? (uint8_t)0u
                   : GATE_A;
    }
    return (st == EHA_EM_DISCHARGE) ? GATE_B : (uint8_t)0u;
}

/* ------------------------------------------------------------------ 8. fault_manager */

/* Every condition sets its bit; a bit clears after FAULT_RECOVER_TICKS ticks without its
 * condition (FAULT_INTERNAL never does). Any bit set: the safe state; none: the law's code and
 * the energy manager's gates go out. */
static void fault_manager(eha_controller_t *c, uint16_t cond, int32_t code, uint8_t gates)
{
    uint16_t fault = c->fault;
    if (cond != 0u || fault != 0u) {
        uint16_t bit = 1u;
        int32_t i;
        for (i = 0; i < EHA_NFAULT; i++) {
            if ((cond & bit) != 0u) {
                fault = (uint16_t)(fault | bit);
                c->fault_clear[i] = 0;
            } else if ((fault & bit) != 0u && bit != EHA_FAULT_INTERNAL) {
                c->fault_clear[i]++;
                if (c->fault_clear[i] >= c->cal->fault_recover_ticks) {
                    c->fault_clear[i] = 0;
                    fault = (uint16_t)(fault & (uint16_t)~bit);
                }
            } else {
                /* neither set nor clearing */
            }
            bit = (uint16_t)(bit << 1);
        }
        c->fault = fault;
    }
    if (fault != 0u) {
        safe_state(c);
        return;
    }
    c->digipot_code = (uint8_t)code;
    /* Interlock: the state machine gives at most one of them; the last word is here. */
    c->gate_a = ((gates & GATE_A) != 0u && (gates & GATE_B) == 0u) ? 1u : 0u;
    c->gate_b = ((gates & GATE_B) != 0u) ? 1u : 0u;
}

/* ------------------------------------------------------------------ the tick */

uint16_t eha_step(eha_controller_t *c, int32_t adc_status, const uint16_t counts[EHA_NCH],
                  int32_t speed_status, uint16_t speed_raw, int32_t mode_status, uint8_t mode_raw)
{
    uint16_t cond;
    double x[EHA_NX];
    double f_lqg;
    double v_rel;
    double fmag;
    int32_t code;
    uint8_t gates;
    int32_t i;
    cond = adc_checks(c, adc_status, counts);
    cond = (uint16_t)(cond | speed_checks(c, speed_status, speed_raw));
    mode_checks(c, mode_status, mode_raw);
    if (gain_lookup(c) == EHA_RAISES) {
        eha_internal_fault(c);
        return c->fault;
    }
    cond = (uint16_t)(cond | kalman_update(c));
    for (i = 0; i < EHA_NX; i++) {
        x[i] = (double)c->estimate[i];
    }
    f_lqg = -((double)c->k[0] * x[0] + (double)c->k[1] * x[1] + (double)c->k[2] * x[2]
              + (double)c->k[3] * x[3] + (double)c->k[4] * x[4]);
    if (c->fade_j > 0) {
        /* the cross-fade of a switch: tick j of N blends the two modes' laws on the same
         * estimate, weight j / N on the new one; tick N is the new law alone */
        if (c->fade_j < EHA_MODE_FADE_TICKS) {
            double f_from = -((double)c->k_from[0] * x[0] + (double)c->k_from[1] * x[1]
                              + (double)c->k_from[2] * x[2] + (double)c->k_from[3] * x[3]
                              + (double)c->k_from[4] * x[4]);
            f_lqg = f_from + ((double)c->fade_j / (double)EHA_MODE_FADE_TICKS) * (f_lqg - f_from);
            c->fade_j++;
        } else {
            c->fade_j = 0;
            c->mode_fading = 0u;
        }
    }
    v_rel = x[1] - x[3];
    fmag = semi_active_law(c, f_lqg, v_rel, x[1]);
    code = (fmag >= 0.0) ? force_to_code(c, fmag, v_rel) : c->hold_code;
    if (code == EHA_RAISES) {
        eha_internal_fault(c);
        return c->fault;
    }
    gates = energy_manager(c);
    fault_manager(c, cond, code, gates);
    return c->fault;
}

/* ------------------------------------------------------------------ for bindings */

void eha_layout(uint32_t out[EHA_LAYOUT_N])
{
    out[0] = (uint32_t)sizeof(eha_controller_t);
    out[1] = (uint32_t)offsetof(eha_controller_t, digipot_code);
    out[2] = (uint32_t)offsetof(eha_controller_t, gate_a);
    out[3] = (uint32_t)offsetof(eha_controller_t, gate_b);
    out[4] = (uint32_t)offsetof(eha_controller_t, em_state);
    out[5] = (uint32_t)offsetof(eha_controller_t, fault);
    out[6] = (uint32_t)offsetof(eha_controller_t, speed_bin);
    out[7] = (uint32_t)offsetof(eha_controller_t, force_cmd_n);
    out[8] = (uint32_t)offsetof(eha_controller_t, estimate);
    out[9] = (uint32_t)offsetof(eha_controller_t, adc_clipped);
    out[10] = (uint32_t)offsetof(eha_controller_t, drive_mode);
    out[11] = (uint32_t)offsetof(eha_controller_t, mode_fading);
    out[12] = (uint32_t)offsetof(eha_controller_t, mode_rejects);
}

void eha_cal_layout(uint32_t out[EHA_CAL_LAYOUT_N])
{
    out[0] = (uint32_t)sizeof(eha_cal_t);
    out[1] = (uint32_t)offsetof(eha_cal_t, em_charge_at_v);
    out[2] = (uint32_t)offsetof(eha_cal_t, em_discharge_at_v);
    out[3] = (uint32_t)offsetof(eha_cal_t, em_ov_cut_v);
    out[4] = (uint32_t)offsetof(eha_cal_t, em_ov_recover_v);
    out[5] = (uint32_t)offsetof(eha_cal_t, em_ov_hard_v);
    out[6] = (uint32_t)offsetof(eha_cal_t, em_dead_ticks);
    out[7] = (uint32_t)offsetof(eha_cal_t, em_debounce_ticks);
    out[8] = (uint32_t)offsetof(eha_cal_t, fault_stale_ticks);
    out[9] = (uint32_t)offsetof(eha_cal_t, fault_recover_ticks);
    out[10] = (uint32_t)offsetof(eha_cal_t, v_guard_m_s);
    out[11] = (uint32_t)offsetof(eha_cal_t, digipot_passive_code);
    out[12] = (uint32_t)offsetof(eha_cal_t, est_max_residual_m);
    out[13] = (uint32_t)offsetof(eha_cal_t, est_residual_ticks);
    out[14] = (uint32_t)offsetof(eha_cal_t, est_limits);
    out[15] = (uint32_t)offsetof(eha_cal_t, adc_zero_count);
    out[16] = (uint32_t)offsetof(eha_cal_t, adc_unit_per_count);
    out[17] = (uint32_t)offsetof(eha_cal_t, adc_valid_min);
    out[18] = (uint32_t)offsetof(eha_cal_t, adc_valid_max);
    out[19] = (uint32_t)offsetof(eha_cal_t, adc_clip_min);
    out[20] = (uint32_t)offsetof(eha_cal_t, adc_clip_max);
    out[21] = (uint32_t)offsetof(eha_cal_t, adc_stuck_ticks);
    out[22] = (uint32_t)offsetof(eha_cal_t, gt_mode_k);
    out[23] = (uint32_t)offsetof(eha_cal_t, gt_bd);
    out[24] = (uint32_t)offsetof(eha_cal_t, gt_ad);
    out[25] = (uint32_t)offsetof(eha_cal_t, gt_nf);
    out[26] = (uint32_t)offsetof(eha_cal_t, gt_m);
    out[27] = (uint32_t)offsetof(eha_cal_t, gt_l);
}

const char *eha_build_id(void)
{
    return build_id;
}
