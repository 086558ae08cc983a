/*
 * aj_invariants.h - the invariants of the ECU loop (docs/safety.md),
 * written once in C for the sanitizer stress driver (aj_stress.c) and the
 * libFuzzer harness (aj_fuzz.c). Test code, not firmware: it may use
 * <math.h> classification macros and <string.h>.
 *
 * The rules are restated here independently of aj_loop.c (other comparisons,
 * isnan/isfinite instead of range tricks), in the build's precision
 * aj_real_t, so a slip in the loop's validation shows as a violation.
 *
 * Violation classes (a bit each, AJ_INV_*), checked after every aj_step:
 *   OUT_NONFINITE    torque, d_ff, u, xh[0], xh[1] all finite;
 *   TORQUE_RANGE     torque_min <= torque <= torque_max;
 *   DFF_RANGE        torque_min <= d_ff <= torque_max;
 *   FAULT_RULE       AJ_FLAG_FAULT set exactly when an input is bad (below);
 *   STATE_NONFINITE  d_ff, u_prev, xh[0..1], mass, gear of the ctx finite;
 *   STATE_RESET      AJ_FLAG_STATE_RESET never set with a shipped map (its
 *                    tables keep every state finite for valid inputs);
 *   SAFE_OUTPUT      with a fault, or without feedback: torque == d_ff and
 *                    u == 0; with feedback and no fault: u == torque - d_ff;
 *   CLIP_FLAGS       with valid inputs, *_CLIPPED set exactly when the mass,
 *                    the gear or the request is off its axis / the limits;
 *                    no flag bit outside AJ_FLAG_*;
 *   CTX              ctx keeps its map and controller, the prelookup hints
 *                    stay in [0, n - 2], the scheduling point on the axes;
 *   INIT             aj_init's return code follows the usability rule
 *                    (aj_loop.h) and a refused call leaves ctx untouched.
 */
#ifndef AJ_INVARIANTS_H
#define AJ_INVARIANTS_H

#include <math.h>
#include <stdint.h>
#include <string.h>

#include "aj_loop.h"

#define AJ_INV_OUT_NONFINITE 0x001u
#define AJ_INV_TORQUE_RANGE 0x002u
#define AJ_INV_DFF_RANGE 0x004u
#define AJ_INV_FAULT_RULE 0x008u
#define AJ_INV_STATE_NONFINITE 0x010u
#define AJ_INV_STATE_RESET 0x020u
#define AJ_INV_SAFE_OUTPUT 0x040u
#define AJ_INV_CLIP_FLAGS 0x080u
#define AJ_INV_CTX 0x100u
#define AJ_INV_INIT 0x200u
#define AJ_INV_N_CLASSES 10u

/* Names in bit order (the summary line prints them). */
static const char *const aj_inv_names[AJ_INV_N_CLASSES] = {
    "out_nonfinite", "torque_range", "dff_range", "fault_rule", "state_nonfinite",
    "state_reset",   "safe_output",  "clip_flags", "ctx",       "init",
};

#define AJ_INV_ALL_FLAGS                                                                                            \
    (AJ_FLAG_FAULT | AJ_FLAG_MASS_CLIPPED | AJ_FLAG_GEAR_CLIPPED | AJ_FLAG_REQUEST_CLIPPED | AJ_FLAG_SATURATED |   \
     AJ_FLAG_STATE_RESET)

static inline int aj_inv_finite(aj_real_t x)
{
    return isfinite(x) ? 1 : 0;
}

/* a == b for non-NaN values, without -Wfloat-equal's objection. */
static inline int aj_inv_same(aj_real_t a, aj_real_t b)
{
    return (!isnan(a) && !isnan(b) && !(a < b) && !(a > b)) ? 1 : 0;
}

static inline int aj_inv_within(aj_real_t x, aj_real_t lo, aj_real_t hi)
{
    return (!isnan(x) && !(x < lo) && !(x > hi)) ? 1 : 0;
}

/*
 * The input-validation rule of docs/safety.md, restated: a sample is faulty when
 * any input is NaN, |omega_m| > AJ_MAX_MOTOR_SPEED, |omega_w| >
 * AJ_MAX_WHEEL_SPEED (+-Inf included), the request is +-Inf, or the mass or
 * the gear ratio lies outside the map's band [min, max].
 */
static inline int aj_inv_input_faulty(const aj_map_t *m, const aj_inputs_t *in)
{
    const aj_real_t om_max = (aj_real_t)AJ_MAX_MOTOR_SPEED;
    const aj_real_t ow_max = (aj_real_t)AJ_MAX_WHEEL_SPEED;
    int bad = 0;
    if (isnan(in->omega_m) || (in->omega_m > om_max) || (in->omega_m < -om_max)) {
        bad = 1;
    }
    if (isnan(in->omega_w) || (in->omega_w > ow_max) || (in->omega_w < -ow_max)) {
        bad = 1;
    }
    if (!isfinite(in->request)) {
        bad = 1;
    }
    if (aj_inv_within(in->mass, m->mass_min, m->mass_max) == 0) {
        bad = 1;
    }
#ifdef AJ_INV_MUTANT_GEAR_RULE
    /* Deliberately wrong rule (tests/test_c_sanitizers.py): forgets the gear
     * band's upper end, so the checker must report fault_rule violations. */
    if (isnan(in->gear) || (in->gear < m->gear_min)) {
        bad = 1;
    }
#else
    if (aj_inv_within(in->gear, m->gear_min, m->gear_max) == 0) {
        bad = 1;
    }
#endif
    return bad;
}

static inline int aj_inv_off_axis(const aj_real_t *axis, uint32_t n, aj_real_t x)
{
    return ((x < axis[0]) || (x > axis[n - 1u])) ? 1 : 0;
}

/*
 * Every step invariant for one aj_step(ctx, in, out) with map m and
 * controller ctrl; strict: m is a shipped map (no state reset allowed).
 * Returns the violated classes (0 when all hold).
 */
static inline uint32_t aj_inv_check_step(const aj_ctx_t *ctx, const aj_map_t *m, uint32_t ctrl, int strict,
                                         const aj_inputs_t *in, const aj_outputs_t *out)
{
    uint32_t v = 0u;
    int faulty = aj_inv_input_faulty(m, in);
    if (!(aj_inv_finite(out->torque) && aj_inv_finite(out->d_ff) && aj_inv_finite(out->u) &&
          aj_inv_finite(out->xh[0]) && aj_inv_finite(out->xh[1]))) {
        v |= AJ_INV_OUT_NONFINITE;
    }
    if (aj_inv_within(out->torque, m->torque_min, m->torque_max) == 0) {
        v |= AJ_INV_TORQUE_RANGE;
    }
    if (aj_inv_within(out->d_ff, m->torque_min, m->torque_max) == 0) {
        v |= AJ_INV_DFF_RANGE;
    }
    if (((out->flags & AJ_FLAG_FAULT) != 0u) != (faulty != 0)) {
        v |= AJ_INV_FAULT_RULE;
    }
    if (!(aj_inv_finite(ctx->d_ff) && aj_inv_finite(ctx->u_prev) && aj_inv_finite(ctx->xh[0]) &&
          aj_inv_finite(ctx->xh[1]) && aj_inv_finite(ctx->mass) && aj_inv_finite(ctx->gear) &&
          aj_inv_finite(ctx->lash_q) && aj_inv_finite(ctx->y_prev) && aj_inv_finite(ctx->torque_prev) &&
          aj_inv_finite(ctx->lash_n) && aj_inv_finite(ctx->lash_res) && aj_inv_finite(ctx->lash_ahat) &&
          aj_inv_finite(ctx->lash_mhat))) {
        v |= AJ_INV_STATE_NONFINITE;
    }
    if ((strict != 0) && ((out->flags & AJ_FLAG_STATE_RESET) != 0u)) {
        v |= AJ_INV_STATE_RESET;
    }
    if ((faulty != 0) || (ctrl < AJ_CTRL_FEEDBACK)) {
        if (!(aj_inv_same(out->torque, out->d_ff) && aj_inv_same(out->u, (aj_real_t)0))) {
            v |= AJ_INV_SAFE_OUTPUT;
        }
    } else if (aj_inv_same(out->u, out->torque - out->d_ff) == 0) {
        v |= AJ_INV_SAFE_OUTPUT;
    } else {
        /* feedback applied: u is the torque beyond d_ff */
    }
    if ((out->flags & ~(uint32_t)AJ_INV_ALL_FLAGS) != 0u) {
        v |= AJ_INV_CLIP_FLAGS;
    }
    if (faulty == 0) {
        int mc = aj_inv_off_axis(m->mass_axis, m->n_mass, in->mass);
        int gc = aj_inv_off_axis(m->gear_axis, m->n_gear, in->gear);
        int rc = ((in->request < m->torque_min) || (in->request > m->torque_max)) ? 1 : 0;
        if ((((out->flags & AJ_FLAG_MASS_CLIPPED) != 0u) != (mc != 0)) ||
            (((out->flags & AJ_FLAG_GEAR_CLIPPED) != 0u) != (gc != 0)) ||
            (((out->flags & AJ_FLAG_REQUEST_CLIPPED) != 0u) != (rc != 0))) {
            v |= AJ_INV_CLIP_FLAGS;
        }
    }
    if ((ctx->map != m) || (ctx->ctrl != ctrl) || (ctx->mass_idx > (m->n_mass - 2u)) ||
        (ctx->gear_idx > (m->n_gear - 2u)) ||
        (aj_inv_within(ctx->mass, m->mass_axis[0], m->mass_axis[m->n_mass - 1u]) == 0) ||
        (aj_inv_within(ctx->gear, m->gear_axis[0], m->gear_axis[m->n_gear - 1u]) == 0) ||
        (ctx->lash_mode < -1) || (ctx->lash_mode > 2) || (ctx->lash_from < -1) || (ctx->lash_from > 1) ||
        !aj_inv_same(ctx->torque_prev, out->torque) ||
        /* the learnt gap and margin within their bands */
        !(((double)ctx->lash_ahat >= (double)m->lash_alpha_min) && ((double)ctx->lash_ahat <= (double)m->lash_alpha_max)) ||
        !((double)ctx->lash_mhat >= 0.0) ||
        /* in the gap: the estimate strictly inside the farthest plausible stops, and the phase
         * shorter than its bound (the time-out ends it at lash_timeout samples) */
        ((ctx->lash_mode == 0) &&
         (!(fabs((double)ctx->lash_q) < (2.0 * (double)m->lash_alpha_max - (double)ctx->lash_ahat) +
                                            (double)ctx->lash_mhat + 1e-6) ||
          !((double)ctx->lash_n < (double)m->lash_timeout))) ||
        /* side unknown: the confirmation count below its target */
        ((ctx->lash_mode == 2) && !((double)ctx->lash_n < (double)m->lash_confirm))) {
        v |= AJ_INV_CTX;
    }
    return v;
}

static inline int aj_inv_axis_usable(const aj_real_t *axis, uint32_t n, double lo, double hi)
{
    uint32_t k;
    if ((axis == NULL) || (n < 2u) || (n > 10000u)) {
        return 0;
    }
    for (k = 0u; k < n; ++k) {
        double a = (double)axis[k];
        if (!isfinite(a) || (a < lo) || (a > hi) || ((k > 0u) && !(axis[k] > axis[k - 1u]))) {
            return 0;
        }
    }
    return 1;
}

static inline int aj_inv_in(double x, double lo, double hi)
{
    return (isfinite(x) && (x >= lo) && (x <= hi)) ? 1 : 0;
}

/* The usability rule of aj_loop.h (aj_init), restated in double: every
 * scalar and record value within its band, the relations, the axes. The
 * band values are the header's (data); the bands are compared in double
 * with each value as the build holds it. */
static inline int aj_inv_map_usable(const aj_map_t *m)
{
    static const aj_real_t lo[AJ_POINT_LEN] = AJ_P_LO_INIT;
    static const aj_real_t hi[AJ_POINT_LEN] = AJ_P_HI_INIT;
    uint32_t k;
    uint32_t count;
    if ((m == NULL) || (m->abi_version != AJ_ABI_VERSION)) {
        return 0;
    }
#define AJ_INV_B(x, name) aj_inv_in((double)(x), (double)(aj_real_t)AJ_B_##name##_MIN, (double)(aj_real_t)AJ_B_##name##_MAX)
    if (!(AJ_INV_B(m->ts, TS) && AJ_INV_B(m->torque_min, TORQUE) && AJ_INV_B(m->torque_max, TORQUE) &&
          AJ_INV_B(m->K_ff, K_FF) && AJ_INV_B(m->d_min, D_MIN) && AJ_INV_B(m->mass_min, MASS) &&
          AJ_INV_B(m->mass_max, MASS) && AJ_INV_B(m->gear_min, GEAR) && AJ_INV_B(m->gear_max, GEAR) &&
          AJ_INV_B(m->lash_alpha, LASH_ALPHA) && AJ_INV_B(m->lash_alpha_min, LASH_ALPHA) &&
          AJ_INV_B(m->lash_alpha_max, LASH_ALPHA) && AJ_INV_B(m->lash_margin, LASH_MARGIN) &&
          AJ_INV_B(m->lash_torque, LASH_TORQUE) && AJ_INV_B(m->lash_detect, LASH_DETECT) &&
          AJ_INV_B(m->lash_early, LASH_EARLY) && AJ_INV_B(m->lash_zone, LASH_ZONE) &&
          AJ_INV_B(m->lash_filter, LASH_FILTER) && AJ_INV_B(m->lash_learn, LASH_LEARN) &&
          AJ_INV_B(m->lash_side, LASH_SIDE) && AJ_INV_B(m->lash_floor, LASH_FLOOR) &&
          AJ_INV_B(m->lash_confirm, LASH_CONFIRM) && AJ_INV_B(m->lash_timeout, LASH_TIMEOUT))) {
        return 0;
    }
#undef AJ_INV_B
    /* the relations, in the build's precision as the loop computes them */
    if (!((m->torque_min < m->torque_max) && (m->mass_min < m->mass_max) && (m->gear_min < m->gear_max) &&
          (m->lash_alpha_min <= m->lash_alpha) && (m->lash_alpha <= m->lash_alpha_max) &&
          (m->lash_margin <= ((aj_real_t)2 * (m->lash_alpha_max - m->lash_alpha_min))) &&
          ((m->lash_timeout * m->ts) <= (aj_real_t)AJ_B_LASH_GAP_MAX_S))) {
        return 0;
    }
    if (!aj_inv_axis_usable(m->mass_axis, m->n_mass, (double)m->mass_min, (double)m->mass_max) ||
        !aj_inv_axis_usable(m->gear_axis, m->n_gear, (double)m->gear_min, (double)m->gear_max)) {
        return 0;
    }
    if (m->points == NULL) {
        return 0;
    }
#ifdef AJ_FF_LAW
    /* the optimal feedforward's law (AJ_B_FF_* bands, aj_loop.h): every table there, every value in band */
    count = m->n_mass * m->n_gear;
    if ((m->ff_law == NULL) || (m->ff_law->period == NULL)) {
        return 0;
    }
    for (k = 0u; k < count; ++k) {
        if (!aj_inv_in((double)m->ff_law->period[k], (double)(aj_real_t)AJ_B_FF_PERIOD_MIN,
                       (double)(aj_real_t)AJ_B_FF_PERIOD_MAX)) {
            return 0;
        }
    }
    for (k = 0u; k < 2u; ++k) {
        uint32_t j;
        if ((m->ff_law->slope[k] == NULL) || (m->ff_law->taps[k] == NULL)) {
            return 0;
        }
        for (j = 0u; j < count * AJ_FF_CLASSES; ++j) {
            if (!aj_inv_in((double)m->ff_law->slope[k][j], (double)(aj_real_t)AJ_B_FF_SLOPE_MIN,
                           (double)(aj_real_t)AJ_B_FF_SLOPE_MAX)) {
                return 0;
            }
        }
        for (j = 0u; j < count * AJ_FF_CLASSES * AJ_FF_TAPS; ++j) {
            if (!aj_inv_in((double)m->ff_law->taps[k][j], (double)(aj_real_t)AJ_B_FF_TAP_MIN,
                           (double)(aj_real_t)AJ_B_FF_TAP_MAX)) {
                return 0;
            }
        }
    }
#endif
    count = m->n_mass * m->n_gear;
    for (k = 0u; k < AJ_N_TABLES; ++k) {
        uint32_t j;
        if (m->tables[k] == NULL) {
            return 0;
        }
        for (j = 0u; j < count; ++j) {
            if (!aj_inv_in((double)m->tables[k][j], (double)lo[k], (double)hi[k])) {
                return 0;
            }
        }
    }
    return 1;
}

/* After an accepted aj_init: the map's RAM records hold the tables bit for
 * bit (value e of point k is tables[e][k]) and zero padding. */
static inline int aj_inv_packed(const aj_map_t *m)
{
    uint32_t count = m->n_mass * m->n_gear;
    uint32_t k;
    uint32_t e;
    for (k = 0u; k < count; ++k) {
        for (e = 0u; e < AJ_POINT_LEN; ++e) {
            aj_real_t want = (e < AJ_N_TABLES) ? m->tables[e][k] : (aj_real_t)0;
            if (memcmp(&m->points[k].v[e], &want, sizeof want) != 0) {
                return 0;
            }
        }
    }
    return 1;
}

/* What aj_init(ctx, m, ctrl, ..., options) must return. */
static inline int aj_inv_init_expected(const aj_ctx_t *ctx, const aj_map_t *m, uint32_t ctrl, uint32_t options)
{
    int rc = AJ_INIT_OK;
    if ((ctx == NULL) || (ctrl > AJ_CTRL_LASH) || ((options & ~(uint32_t)AJ_INIT_ALLOW_UNVERIFIED) != 0u) ||
        (aj_inv_map_usable(m) == 0)) {
        rc = AJ_INIT_EINVAL;
    } else if ((m->verified != 1u) && ((options & AJ_INIT_ALLOW_UNVERIFIED) == 0u)) {
        rc = AJ_INIT_EUNVERIFIED;
    } else {
        /* accepted */
    }
    return rc;
}

#endif /* AJ_INVARIANTS_H */
