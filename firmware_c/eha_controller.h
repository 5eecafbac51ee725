/* eha_controller.h - the firmware tick in C99: the public API.
 *
 * It mirrors firmware_py.controller.Controller: one eha_controller_t holds the whole state
 * (the caller owns it: a static object on the target, a buffer in the Python binding; the
 * firmware allocates nothing), eha_init() is the constructor, eha_reset() the cold start and
 * eha_step() one control period from the HAL's inputs to the outputs in the first block of
 * the struct. The arithmetic contract is at the top of eha_controller.c and in
 * docs/firmware-arithmetic.md.
 *
 *   eha_controller_t ctl;
 *   if (eha_init(&ctl, EHA_POLICY_LQG) != 0) { ... bad policy ... }
 *   (calibration: static eha_cal_t work = *eha_cal_reference(); ... eha_set_cal(&ctl, &work))
 *   every period:
 *       status_adc = hal_read_adc(counts); status_speed = hal_read_speed(&speed);
 *       status_mode = hal_read_mode(&mode);
 *       eha_step(&ctl, status_adc, counts, status_speed, speed, status_mode, mode);
 *       hal_write_digipot(ctl.digipot_code); hal_set_gates(ctl.gate_a, ctl.gate_b);
 */
#ifndef EHA_CONTROLLER_H
#define EHA_CONTROLLER_H

#include <stdint.h>

#define EHA_NX 5        /* estimator states */
#define EHA_NY 3        /* measurements of the update */
#define EHA_NCH 5       /* ADC channels */
#define EHA_NFAULT 8    /* bits of the fault word */
#define EHA_NSUB 8      /* measurement subsets of the filter's update (EHA_CLIP_MEASUREMENTS + 1) */

#define EHA_NBIN 16      /* speed bins of the gain tables */
#define EHA_NMODE 3      /* drive modes (EHA_MODE_*) */

/* eha_layout(): how many values it writes, in this order */
#define EHA_LAYOUT_N 13
/* eha_cal_layout(): sizeof(eha_cal_t) and the offset of each of its fields, in order */
#define EHA_CAL_LAYOUT_N 28

/* The calibration structure: the values a calibration engineer tunes (firmware_py/calibration.py,
 * the same fields in the same order; docs/xcp.md#calibration). Every field is 4-byte aligned,
 * so its byte image is the XCP calibration segment in both builds. The reference page is the
 * const object eha_cal_reference() returns (flash, generated from the constants); a working
 * page is a copy in RAM the caller owns, which eha_set_cal points the tick at. */
typedef struct eha_cal {
    float em_charge_at_v;         /* energy manager: back to charging (A) at or below */
    float em_discharge_at_v;      /* ... discharging (B) at or above */
    float em_ov_cut_v;            /* over-voltage fault at or above */
    float em_ov_recover_v;        /* ... clears below */
    float em_ov_hard_v;           /* the bank's rating: no charging at or above */
    int32_t em_dead_ticks;        /* both gates off between A and B, >= 1 */
    int32_t em_debounce_ticks;
    int32_t fault_stale_ticks;
    int32_t fault_recover_ticks;
    float v_guard_m_s;            /* the law's guard velocity, > 0 */
    uint8_t digipot_passive_code; /* safe state and EHA_POLICY_PASSIVE */
    float est_max_residual_m;
    int32_t est_residual_ticks;
    float est_limits[EHA_NX];
    float adc_zero_count[EHA_NCH];      /* value = (count - zero) * unit_per_count */
    float adc_unit_per_count[EHA_NCH];
    int32_t adc_valid_min[EHA_NCH];
    int32_t adc_valid_max[EHA_NCH];
    int32_t adc_clip_min[EHA_NCH];      /* -1: no low clip */
    int32_t adc_clip_max[EHA_NCH];
    int32_t adc_stuck_ticks[EHA_NCH];   /* 0: no stuck check */
    /* gain tables by speed bin: x[k] = M x[k-1] + NF F + L y per measurement subset; predict
     * only x = AD x + BD F; F_lqg = -K x with K of the drive mode in use */
    float gt_mode_k[EHA_NMODE][EHA_NBIN][EHA_NX];
    float gt_bd[EHA_NBIN][EHA_NX];
    float gt_ad[EHA_NBIN][EHA_NX][EHA_NX];
    float gt_nf[EHA_NBIN][EHA_NSUB][EHA_NX];
    float gt_m[EHA_NBIN][EHA_NSUB][EHA_NX][EHA_NX];
    float gt_l[EHA_NBIN][EHA_NSUB][EHA_NX][EHA_NY];
} eha_cal_t;

typedef struct eha_controller {
    /* Outputs after each step: firmware_py's Controller attributes of the same names. This
     * block comes first; its layout is part of the API (eha_layout). */
    uint8_t digipot_code;       /* 0..255 */
    uint8_t gate_a;             /* 0 / 1: MOSFET A (charge) */
    uint8_t gate_b;             /* 0 / 1: MOSFET B (discharge) */
    uint8_t em_state;           /* EHA_EM_* */
    uint16_t fault;             /* EHA_FAULT_* bit word */
    uint16_t speed_bin;         /* active gain-table bin */
    float force_cmd_n;          /* the force the law asked the EHA for, on the sprung mass, + up */
    float estimate[EHA_NX];     /* [x2-x1, x2', x1-z, x1', z] */
    uint8_t adc_clipped;        /* EHA_CLIP_* bits: the channels at their sensor's full scale */
    uint8_t drive_mode;         /* EHA_MODE_*: the regulator table in use */
    uint8_t mode_fading;        /* 1 while a mode switch's cross-fade runs */
    uint16_t mode_rejects;      /* ticks whose mode input was unusable, saturating */

    /* State: Controller's private attributes of the same names (without the underscore). */
    const eha_cal_t *cal;       /* the calibration page the tick reads (Controller.cal) */
    int32_t policy;
    int32_t hold_code;          /* the code the law holds when it does not track a force */
    float ce_passive;           /* c_e at the passive code's resistance */
    float m[EHA_NSUB * EHA_NX * EHA_NX];   /* the active bin's gains, per subset, row-major */
    float nf[EHA_NSUB * EHA_NX];
    float l[EHA_NSUB * EHA_NX * EHA_NY];
    float ad[EHA_NX * EHA_NX];
    float bd[EHA_NX];
    float k[EHA_NX];            /* the mode in use */
    float k_from[EHA_NX];       /* the mode a running cross-fade leaves */
    float f32[6];               /* [force_meas, force_cmd, speed, supercap terminal, bank estimate,
                                 *  the generator current of the last fresh sample] */
    float y[4];                 /* [x2'', x1'', x2-x1, I] this tick */
    int32_t adc_last[EHA_NCH];
    int32_t adc_same[EHA_NCH];
    int32_t fault_clear[EHA_NFAULT];
    int32_t adc_stale;
    int32_t adc_frozen;
    int32_t adc_fresh;          /* this tick's ADC sample is new (HAL_OK) */
    int32_t meas_ok;            /* ... and passed every check: the estimator may use it */
    int32_t speed_stale;
    int32_t speed_have;
    int32_t speed_last_raw;
    int32_t ov_latched;
    int32_t gate_a_prev;        /* gate A over the period before the last */
    int32_t resid_count;
    int32_t em_count;
    int32_t em_dead;
    int32_t mode_req;           /* the last valid drive-mode request */
    int32_t mode_from;          /* the mode a running fade leaves */
    int32_t fade_j;             /* tick of the running fade, 1..EHA_MODE_FADE_TICKS; 0: none */
} eha_controller_t;

/* Constructor: policy EHA_POLICY_LQG, EHA_POLICY_PAPER_RULE or EHA_POLICY_PASSIVE. Returns 0,
 * or -1 (and leaves *c untouched) for any other policy. */
int32_t eha_init(eha_controller_t *c, int32_t policy);

/* Cold start: estimator at rest, energy manager off, no faults, lowest speed bin. The only way
 * out of EHA_FAULT_INTERNAL. */
void eha_reset(eha_controller_t *c);

/* One control period: the HAL's ADC status and 5 counts (EHA_ADC_* order), its speed status
 * and speed (0.01 m/s), its drive-mode status and mode (EHA_MODE_*; EHA_HAL_STALE: no news).
 * Returns the fault word; the outputs are in the struct's first block. */
uint16_t eha_step(eha_controller_t *c, int32_t adc_status, const uint16_t counts[EHA_NCH],
                  int32_t speed_status, uint16_t speed_raw, int32_t mode_status, uint8_t mode_raw);

/* EHA_FAULT_INTERNAL (latched until eha_reset) and the safe state. eha_step calls it where the
 * Python tick would raise; a platform calls it from its fault handlers (a driver that cannot
 * deliver a status, a failed plausibility check of its own), as Controller.tick does for an
 * exception out of the HAL. */
void eha_internal_fault(eha_controller_t *c);

/* Steps 5 and 6 alone (Controller.law): the policy on f_des at v_rel and x2_dot; returns the
 * code and leaves the force in force_cmd_n, or -1 where the Python law raises (a non-finite
 * intermediate). */
int32_t eha_law(eha_controller_t *c, double f_des, double v_rel, double x2_dot);

/* The reference page of the calibration structure (the flash image, from the generated
 * constants). eha_init points a controller at it. */
const eha_cal_t *eha_cal_reference(void);

/* Point the tick at calibration page *cal (Controller.set_calibration): from the next step on
 * the tick reads it, and the values derived from it (the passive force, the active bin's
 * gains) follow. Call it between steps only; the page must stay valid while in use. Returns 0,
 * or -1 (and changes nothing) when the set breaks a rule the firmware checks: a non-finite
 * float, thresholds out of order (charge < discharge < over-voltage cut <= rating, recover <
 * cut), a dead time or residual count below 1, another tick count below 0, any above
 * EHA_CAL_TICKS_MAX, a guard velocity or residual bound not above 0, an ADC valid band outside
 * 0..EHA_ADC_MAX_COUNT or empty, a clip count outside -1..EHA_ADC_MAX_COUNT. */
int32_t eha_set_cal(eha_controller_t *c, const eha_cal_t *cal);
#define EHA_CAL_TICKS_MAX 1000000

/* For bindings: sizeof(eha_cal_t) and the offsets of its fields in declaration order. */
void eha_cal_layout(uint32_t out[EHA_CAL_LAYOUT_N]);

/* For bindings: sizeof(eha_controller_t) and the offsets of the output block, in this order:
 * size, digipot_code, gate_a, gate_b, em_state, fault, speed_bin, force_cmd_n, estimate,
 * adc_clipped, drive_mode, mode_fading, mode_rejects. */
void eha_layout(uint32_t out[EHA_LAYOUT_N]);

/* The generated constants this build was compiled from:
 * "<param set> <param hash> <calibration hash> <design hash>". */
const char *eha_build_id(void);

#endif /* EHA_CONTROLLER_H */
