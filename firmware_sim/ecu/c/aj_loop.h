/*
 * aj_loop.h - anti-jerk ECU loop (feedforward, reference, observer, eMPC/LQR law).
 *
 * C99, no heap, no recursion, no VLAs; only <stdint.h>, <stddef.h>, <math.h>.
 * Real type aj_real_t is float by default, double with -DAJ_REAL_IS_DOUBLE
 * (see aj_map.h).
 *
 * Call aj_init() once, then aj_step() once per sample time map->ts.
 * Every input is validated each sample (finite, and within the plausibility
 * limits below and the map's mass and gear bands); see AJ_FLAG_*.
 *
 * Units: speeds rad/s, torques N m, mass kg, gear ratio -.
 * States x = [theta_d (rad), dtheta_d (rad/s)], theta_d = theta_m / i - theta_w.
 */
#ifndef AJ_LOOP_H
#define AJ_LOOP_H

#include <stddef.h>
#include <stdint.h>

#include "aj_map.h"

/* Version of the interface between loop, maps and bindings (the layout of
 * aj_map_t and the public structs); every generated map carries the number
 * it was generated for, and aj_init refuses a map with another. */
#define AJ_ABI_VERSION 6u

/* Controller structure (what runs on top of the torque limits). */
#define AJ_CTRL_NONE 0u     /* request passed through (clipped to the motor limits) */
#define AJ_CTRL_FF 1u       /* feedforward rate limiter only */
#define AJ_CTRL_FEEDBACK 2u /* FF + map's feedback (eMPC map, or LQR map with gamma = -1) */
#define AJ_CTRL_LASH 3u     /* FF + eMPC in contact, traversal law through the backlash gap (eMPC map) */

/* Status flags of aj_outputs_t.flags. */
#define AJ_FLAG_FAULT 0x01u           /* an input non-finite or implausible: safe output, observer/filter reset */
#define AJ_FLAG_MASS_CLIPPED 0x02u    /* vehicle mass outside the map's axis */
#define AJ_FLAG_GEAR_CLIPPED 0x04u    /* gear ratio outside the map's axis */
#define AJ_FLAG_REQUEST_CLIPPED 0x08u /* torque request beyond the motor limits */
#define AJ_FLAG_SATURATED 0x10u       /* d_ff + u beyond the motor limits (anti-windup active) */
#define AJ_FLAG_STATE_RESET 0x20u     /* the loop state was non-finite: reset as for a fault */

/* Options of aj_init (bit set). */
#define AJ_INIT_ALLOW_UNVERIFIED 0x01u /* accept a map with verified != 1 (simulation only) */

/* Return values of aj_init. */
#define AJ_INIT_OK 0
#define AJ_INIT_EINVAL (-1)      /* NULL ctx, unknown ctrl or option, or an unusable map */
#define AJ_INIT_EUNVERIFIED (-2) /* map->verified != 1 and no AJ_INIT_ALLOW_UNVERIFIED */

/* Plausibility limits of the speed inputs, rad/s. */
#define AJ_MAX_MOTOR_SPEED 3000
#define AJ_MAX_WHEEL_SPEED 500

/* Modes of AJ_CTRL_LASH (aj_ctx_t.lash_mode). */
#define AJ_LASH_NEGATIVE (-1) /* in contact on the negative stop */
#define AJ_LASH_GAP 0         /* in the backlash gap: the traversal law runs */
#define AJ_LASH_POSITIVE 1    /* in contact on the positive stop */
#define AJ_LASH_UNKNOWN 2     /* contact side unknown (after aj_init, aj_reset, a fault, a gap time-out): eMPC alone */

/*
 * Plausible bands of the map scalars: aj_init refuses a map with any scalar
 * outside its band [AJ_B_<NAME>_MIN, AJ_B_<NAME>_MAX] (units of aj_map.h;
 * docs/safety.md), besides the relations between them. Every
 * record value has its own band too (AJ_P_LO_INIT / AJ_P_HI_INIT in the
 * generated aj_record.h). A value outside these is a broken or foreign
 * calibration, not a vehicle: e.g. a sample time of 1e-30 s, a feedforward
 * gain of 0 (the command would never follow the request), a denormal gear
 * ratio (the measurement would divide by it), a backlash of 1 km.
 */
#define AJ_B_TS_MIN 1e-4 /* s */
#define AJ_B_TS_MAX 1.0
#define AJ_B_TORQUE_MIN (-1e5) /* N m, both motor limits */
#define AJ_B_TORQUE_MAX 1e5
#define AJ_B_K_FF_MIN 1e-3 /* N m^0.5/s */
#define AJ_B_K_FF_MAX 1e6
#define AJ_B_D_MIN_MIN 1e-3 /* N m */
#define AJ_B_D_MIN_MAX 1e5
#define AJ_B_MASS_MIN 1.0 /* kg, both ends of the mass band */
#define AJ_B_MASS_MAX 1e6
#define AJ_B_GEAR_MIN 1e-2 /* -, both ends of the gear band */
#define AJ_B_GEAR_MAX 1e3
#define AJ_B_LASH_ALPHA_MIN 1e-4 /* rad: lash_alpha, lash_alpha_min, lash_alpha_max */
#define AJ_B_LASH_ALPHA_MAX 1.0
#define AJ_B_LASH_MARGIN_MIN 1e-5 /* rad */
#define AJ_B_LASH_MARGIN_MAX 1.0
#define AJ_B_LASH_TORQUE_MIN 0.1 /* N m */
#define AJ_B_LASH_TORQUE_MAX 1e5
#define AJ_B_LASH_DETECT_MIN 1e-3 /* N m */
#define AJ_B_LASH_DETECT_MAX 1e4
#define AJ_B_LASH_EARLY_MIN 1.0 /* - */
#define AJ_B_LASH_EARLY_MAX 100.0
#define AJ_B_LASH_ZONE_MIN 0.0 /* - */
#define AJ_B_LASH_ZONE_MAX 1e3
#define AJ_B_LASH_FILTER_MIN 1e-3 /* - */
#define AJ_B_LASH_FILTER_MAX 1.0
#define AJ_B_LASH_LEARN_MIN 0.0 /* - */
#define AJ_B_LASH_LEARN_MAX 1.0
#define AJ_B_LASH_SIDE_MIN 0.0 /* N m */
#define AJ_B_LASH_SIDE_MAX 1e4
#define AJ_B_LASH_FLOOR_MIN 1e-3 /* N m */
#define AJ_B_LASH_FLOOR_MAX 1e4
#define AJ_B_LASH_CONFIRM_MIN 1.0 /* samples, a whole number */
#define AJ_B_LASH_CONFIRM_MAX 1e4
#define AJ_B_LASH_TIMEOUT_MIN 1.0 /* samples, a whole number; also lash_timeout ts <= AJ_B_LASH_GAP_MAX_S */
#define AJ_B_LASH_TIMEOUT_MAX 1e4
#define AJ_B_LASH_GAP_MAX_S 10.0 /* s, longest gap phase a map may allow */
/* The optimal feedforward's law (AJ_FF_LAW maps): shuffle period (s), slope
 * factor (-) and every FIR tap (-). */
#define AJ_B_FF_PERIOD_MIN 1e-3
#define AJ_B_FF_PERIOD_MAX 10.0
#define AJ_B_FF_SLOPE_MIN 1e-2
#define AJ_B_FF_SLOPE_MAX 1e2
#define AJ_B_FF_TAP_MIN (-1e3)
#define AJ_B_FF_TAP_MAX 1e3

typedef struct aj_inputs {
    aj_real_t omega_m; /* motor speed, rad/s */
    aj_real_t omega_w; /* wheel speed, rad/s */
    aj_real_t request; /* driver torque request at the motor, N m */
    aj_real_t mass;    /* vehicle mass estimate, kg */
    aj_real_t gear;    /* engaged gear ratio, - */
} aj_inputs_t;

typedef struct aj_outputs {
    aj_real_t torque; /* motor torque command, N m, within the map's limits */
    aj_real_t d_ff;   /* rate-limited request, N m */
    aj_real_t u;      /* feedback torque actually applied (after anti-windup), N m */
    aj_real_t xh[2];  /* observer estimate used this sample: rad, rad/s */
    uint32_t flags;   /* AJ_FLAG_* */
} aj_outputs_t;

typedef struct aj_ctx {
    const aj_map_t *map; /* calibration in use */
    uint32_t ctrl;       /* AJ_CTRL_* */
    aj_real_t d_ff;      /* rate-limited request of the previous sample, N m */
    aj_real_t u_prev;    /* feedback torque of the previous sample, N m */
    aj_real_t xh[2];     /* observer state for this sample: rad, rad/s */
    aj_real_t mass;      /* last valid scheduling mass (clipped), kg */
    aj_real_t gear;      /* last valid scheduling gear ratio (clipped), - */
    uint32_t mass_idx;   /* previous prelookup index on the mass axis (search hint) */
    uint32_t gear_idx;   /* previous prelookup index on the gear axis */
    int32_t lash_mode;   /* AJ_CTRL_LASH: estimated mode, AJ_LASH_* */
    int32_t lash_from;   /* AJ_CTRL_LASH: the stop the gap was entered from (-1, +1; 0 before any gap) */
    aj_real_t lash_q;    /* AJ_CTRL_LASH: estimated theta_d from the gap's centre, rad */
    aj_real_t lash_n;    /* AJ_CTRL_LASH: samples in the gap, or (side unknown) samples the side test held */
    aj_real_t lash_res;  /* AJ_CTRL_LASH: filtered shaft-torque estimate of the contact test, N m (motor side) */
    aj_real_t lash_ahat; /* AJ_CTRL_LASH: learnt half gap, rad */
    aj_real_t lash_mhat; /* AJ_CTRL_LASH: learnt approach margin, rad */
    aj_real_t y_prev;    /* AJ_CTRL_LASH: relative speed omega_m / i - omega_w of the previous sample, rad/s */
    aj_real_t torque_prev; /* AJ_CTRL_LASH: motor torque command of the previous sample, N m */
#ifdef AJ_FF_LAW
    /* The optimal feedforward's law (aj_map.h, aj_ff_law_t): */
    aj_real_t law_r;       /* output of the law's own rate limiter, N m */
    aj_real_t law_prev;    /* limited request at the last class choice, N m */
    aj_real_t law_out;     /* the law's d_ff of this sample, N m (another d_ff at the end restarts the law) */
    aj_real_t law_hist[2u * AJ_FF_TAPS]; /* law_r of the last AJ_FF_TAPS samples, twice over, N m:
                                          * law_hist[law_pos + j] is law_r j samples ago */
    uint32_t law_pos;      /* where the newest law_r is, 0 .. AJ_FF_TAPS - 1 */
    uint32_t law_still;    /* samples law_r stood still under the same taps, 0 .. AJ_FF_TAPS (then settled) */
    const aj_real_t *law_taps; /* the class's taps (NULL: a reversal, the rate limiter itself) */
    aj_real_t law_slope;   /* the class's slope factor, - */
    uint32_t law_point;    /* grid point of the class (row-major index) */
    uint32_t law_class;    /* request class, 0 .. AJ_FF_CLASSES - 1; AJ_FF_CLASSES: a reversal (rate limiter) */
    uint32_t law_choose;   /* 1: choose point and class at the next sample; 2: hold d_ff (settling) */
#endif
} aj_ctx_t;

/*
 * Initialise ctx for a map, settled at a constant request (N m):
 * d_ff = request (clipped to the limits), xh = F0 d_ff, u(k-1) = 0, at the
 * scheduling point (mass, gear) clipped to the axes. A non-finite request
 * counts as 0 N m, an implausible mass or gear as the axis' first breakpoint.
 * AJ_CTRL_LASH starts with the contact side unknown (AJ_LASH_UNKNOWN: the
 * request says nothing about it) and the map's backlash as the learnt one.
 * A map is usable when its abi_version is AJ_ABI_VERSION (checked first:
 * another version's map may have another layout), its axes are strictly
 * increasing (2 to 10000 breakpoints) and each lies within its band
 * [mass_min, mass_max], [gear_min, gear_max], every scalar lies within its
 * band AJ_B_* above, every table present (map->tables[e] and the RAM
 * records map->points not NULL) and every table value within its band
 * (AJ_P_LO_INIT, AJ_P_HI_INIT of aj_record.h), torque_min < torque_max, mass_min <
 * mass_max, gear_min < gear_max, lash_alpha_min <= lash_alpha <=
 * lash_alpha_max and lash_timeout ts <= AJ_B_LASH_GAP_MAX_S. Every test is
 * false for NaN.
 * options: 0, or AJ_INIT_ALLOW_UNVERIFIED to run a map that failed verification.
 * A usable map's tables are then packed into its RAM records map->points,
 * which aj_step reads: after an edit of the tables (a calibration tool on a
 * RAM page), aj_init again makes it take effect; every context that shares
 * the map must be between samples then (the records are the map's).
 * Returns AJ_INIT_OK, AJ_INIT_EINVAL or AJ_INIT_EUNVERIFIED (ctx and the
 * map's records untouched).
 */
int aj_init(aj_ctx_t *ctx, const aj_map_t *map, uint32_t ctrl, aj_real_t request, aj_real_t mass, aj_real_t gear,
            uint32_t options);

/* Re-settle an initialised ctx (same map and ctrl) at a request, with the
 * argument rules of aj_init (the learnt backlash back to the map's). A NULL
 * ctx is ignored. */
void aj_reset(aj_ctx_t *ctx, aj_real_t request, aj_real_t mass, aj_real_t gear);

/*
 * Switch an initialised ctx to another map (or to the same map after an edit
 * of its tables or scalars) without re-settling it: the calibration page
 * switch of a calibration tool. The map must pass aj_init's rules (and be
 * verified, unless options holds AJ_INIT_ALLOW_UNVERIFIED); then its tables
 * are packed into its RAM records and ctx runs on it from the next aj_step.
 * The state carries over, clipped to the new map: d_ff to its torque
 * limits, the scheduling point to its axes; the learnt backlash restarts
 * from the new map's when its backlash scalars differ. Call it between two
 * samples. Returns AJ_INIT_OK, AJ_INIT_EINVAL (NULL or uninitialised ctx,
 * unknown option, unusable map) or AJ_INIT_EUNVERIFIED; on an error ctx and
 * the map's records are untouched and ctx keeps its map.
 */
int aj_set_map(aj_ctx_t *ctx, const aj_map_t *map, uint32_t options);

/* One sample: read in, write out, update ctx. */
void aj_step(aj_ctx_t *ctx, const aj_inputs_t *in, aj_outputs_t *out);

/* ABI description for bindings: aj_abi_info(k) for k < aj_abi_count(), see aj_loop.c. */
uint32_t aj_abi_count(void);
uint32_t aj_abi_info(uint32_t k);

#endif /* AJ_LOOP_H */
