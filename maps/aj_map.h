/*
 * aj_map.h - calibration map type shared by every generated map and the
 * anti-jerk ECU loop. A source file of the loop (copied into every bundle);
 * the record layout it includes, aj_record.h, is generated with the map.
 *
 * Real type: float by default; define AJ_REAL_IS_DOUBLE for double.
 * Every table literal is written in both precisions, AJ_R(float, double),
 * so each build reads back exactly the value the sweep computed, rounded once.
 */
#ifndef AJ_MAP_H
#define AJ_MAP_H

#include <stdint.h>

#include "aj_record.h"

#ifdef AJ_REAL_IS_DOUBLE
typedef double aj_real_t;
#define AJ_R(f, d) (d)
#else
typedef float aj_real_t;
#define AJ_R(f, d) (f)
#endif

/*
 * One grid point: every value the loop interpolates, in one record, so the
 * four corners of a cell are four contiguous blocks (one vectorisable blend).
 * The fields of v[], their offsets AJ_P_* and the record length
 * AJ_POINT_LEN are in aj_record.h, generated from the record field table.
 * The records are the loop's RAM copy of the calibration tables (aj_map_t):
 * aj_init packs them, value e of a record from tables[e].
 * States x = [theta_d (rad), dtheta_d (rad/s)], theta_d = theta_m / i - theta_w.
 * Observer (predictor form): xh(k+1) = A xh(k) + B (u(k) + d(k)) + L (y(k) - xh_2(k)),
 * y = omega_m / i - omega_w. Control law: u(k) = K (F0 d_ff(k) - xh(k)) + (1 + gamma) u(k-1).
 * Backlash traversal of AJ_CTRL_LASH: lash_gain (N m s/rad), lash_speed (rad/s), lash_rate
 * (rad/s per sqrt(N m)).
 */
typedef struct aj_point {
    aj_real_t v[AJ_POINT_LEN];
} aj_point_t;

#ifdef AJ_FF_LAW
/* The optimal feedforward's compact law (docs/optimal_feedforward.md), in a
 * map whose config says feedforward.kind: optimal (aj_record.h defines
 * AJ_FF_LAW, AJ_FF_CLASSES, AJ_FF_TAPS and the class bounds). Per grid point
 * and request class: the slope factor of the law's own rate limiter (times
 * K_ff) and the FIR taps of its output. Set 0 is AJ_CTRL_FF's, set 1 the
 * map's feedback's (eMPC for AJ_CTRL_FEEDBACK and AJ_CTRL_LASH on the eMPC
 * map, LQR on the LQR map). Read at the grid point nearest the validated
 * mass and gear, never blended. */
typedef struct aj_ff_law {
    const aj_real_t *period;   /* [n_mass][n_gear] s, shuffle period the classes count ramps in */
    const aj_real_t *slope[2]; /* [n_mass][n_gear][AJ_FF_CLASSES] -, slope factor */
    const aj_real_t *taps[2];  /* [n_mass][n_gear][AJ_FF_CLASSES][AJ_FF_TAPS] -, FIR taps, summing to 1 */
} aj_ff_law_t;
#endif

/* One calibration: gains over vehicle mass x gear ratio. */
typedef struct aj_map {
    uint32_t abi_version;        /* AJ_ABI_VERSION the map was generated for; aj_init refuses another.
                                  * First, so it stays where the loop looks for it if the layout changes. */
    const char *epk;             /* EPK version string, the map's <name>_epk */
    const char *name;            /* calibration name (C identifier) */
    const char *hash;            /* SHA-256 of the sidecar JSON content */
    uint32_t n_mass;             /* breakpoints on the mass axis, >= 2 */
    uint32_t n_gear;             /* breakpoints on the gear-ratio axis, >= 2 */
    const aj_real_t *mass_axis;  /* [n_mass] kg, strictly increasing */
    const aj_real_t *gear_axis;  /* [n_gear] -, strictly increasing */
    /* Calibration tables, the calibration data (what the A2L describes as
     * MAPs over the two axes): tables[e] is value e of every grid point's
     * record (aj_record.h order), [n_mass][n_gear] row-major, contiguous.
     * Maps of one calibration share the tables they have in common. */
    const aj_real_t *tables[AJ_N_TABLES];
    /* [n_mass][n_gear] row-major records in RAM, what aj_step interpolates:
     * aj_init packs the tables into them once the map passed its checks (the
     * hot path blends four contiguous records; see docs/calibration-tools.md). */
    aj_point_t *points;
    aj_real_t ts;                /* s, sample time the tables were designed for */
    aj_real_t torque_min;        /* N m, motor torque limits */
    aj_real_t torque_max;        /* N m */
    aj_real_t K_ff;              /* N m^0.5/s, feedforward rate gain (Eq. 21) */
    aj_real_t d_min;             /* N m, floor of |d| in the rate */
    aj_real_t mass_min;          /* kg, plausible mass band [mass_min, mass_max]: */
    aj_real_t mass_max;          /*   outside it the mass input is faulty (AJ_FLAG_FAULT) */
    aj_real_t gear_min;          /* -, plausible gear-ratio band [gear_min, gear_max], */
    aj_real_t gear_max;          /*   gear_min > 0; outside it the gear input is faulty */
    aj_real_t lash_alpha;        /* rad, half backlash gap the map assumes (AJ_CTRL_LASH) */
    aj_real_t lash_margin;       /* rad, approach band half width before a gap is measured */
    aj_real_t lash_torque;       /* N m, traversal torque bound */
    aj_real_t lash_detect;       /* N m, contact-detection threshold of the filtered shaft-torque estimate */
    aj_real_t lash_alpha_min;    /* rad, smallest plausible half gap */
    aj_real_t lash_alpha_max;    /* rad, largest plausible half gap */
    aj_real_t lash_early;        /* -, approach speed factor in the early zone */
    aj_real_t lash_zone;         /* -, early zone depth per unit of approach margin */
    aj_real_t lash_filter;       /* -, gain of the contact detector's filter per sample */
    aj_real_t lash_learn;        /* -, weight of a measured gap on the learnt size */
    aj_real_t lash_side;         /* N m, motor torque whose twist makes the contact side known */
    aj_real_t lash_floor;        /* N m, smallest request the approach speed is computed for */
    aj_real_t lash_confirm;      /* samples (a whole number), the side test must hold this long */
    aj_real_t lash_timeout;      /* samples (a whole number), longest gap phase */
    uint32_t verified;           /* 1 when every point and cell midpoint passed; aj_init
                                    refuses any other value unless AJ_INIT_ALLOW_UNVERIFIED */
#ifdef AJ_FF_LAW
    const aj_ff_law_t *ff_law;   /* the optimal feedforward's law, in place of the rate limiter */
#endif
} aj_map_t;

#endif /* AJ_MAP_H */
