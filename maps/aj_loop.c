/*
 * aj_loop.c - anti-jerk ECU loop; see aj_loop.h.
 *
 * aj_step follows the block diagram of the thesis (Fig. 14), one static
 * function per block, in signal order:
 *   aj_validate       input validation: finite and plausible, else AJ_FLAG_FAULT;
 *   aj_limit_request  request clipped to the motor limits;
 *   aj_feedforward    rate-limiting feedforward (Eq. 21);
 *   aj_ff_law         AJ_FF_LAW maps: the optimal feedforward's compact law
 *                     in its place (docs/optimal_feedforward.md);
 *   aj_interpolate    prelookup + bilinear interpolation of one record per point;
 *   aj_control_law    reference r = F0 d_ff and u = K (r - xh) + (1 + gamma) u(k-1)
 *                     (Eqs. 36-44; Eq. 44 is the filter form of the eMPC law);
 *   aj_saturate       d_ff + u to the motor limits, NaN-safe; anti-windup;
 *   aj_lash_mode      AJ_CTRL_LASH: drivetrain mode and position in the
 *                     backlash gap, estimated from the measured speeds; the
 *                     contact test, the gap's time bound, the learnt gap size;
 *   aj_lash_law       AJ_CTRL_LASH in the gap: minimum-time traversal with
 *                     bounded approach speeds (replaces the control law);
 *   aj_observer       predictor-form Luenberger observer (Eq. 45);
 *   aj_fault_handling every fault reaction, in one place: safe output and
 *                     observer/filter reset for a faulty input or a
 *                     non-finite state.
 * The Python spec firmware_sim/ecu/spec_loop.py does the same, operation for
 * operation, so the double build agrees with it bit for bit.
 */
#include "aj_loop.h"

#include <math.h>

#ifdef AJ_REAL_IS_DOUBLE
#define AJ_SQRT(x) sqrt(x)
#define AJ_FABS(x) fabs(x)
#define AJ_REAL_MAX 1.7976931348623157e308 /* DBL_MAX (<float.h> is not among the allowed headers) */
#else
#define AJ_SQRT(x) sqrtf(x)
#define AJ_FABS(x) fabsf(x)
#define AJ_REAL_MAX 3.40282347e38f /* FLT_MAX */
#endif

/* The blocks must be inlined into aj_step (the instruction budget is 300 a
 * step on x86-64); GCC and Clang are told so, other compilers get inline.
 * AJ_NO_FORCE_INLINE (the gcov coverage build, firmware_sim/ecu/build.py) leaves
 * the choice to the compiler: at -O0, GCC gives forcibly inlined code
 * branches of its own that are in no source decision. */
#if defined(__GNUC__) && !defined(AJ_NO_FORCE_INLINE)
#define AJ_INLINE __inline__ __attribute__((always_inline))
#else
#define AJ_INLINE inline
#endif

#define AJ_ZERO AJ_R(0.0f, 0.0)

/* Share of the traversal torque the switching curve brakes with: the rest
 * is margin for what the gap model leaves out (road load, the trapezoidal
 * position estimate), so the law can follow the curve to its end. */
#define AJ_LASH_BRAKE_SHARE AJ_R(0.8f, 0.8)
/* Share of the step left between the restarted feedforward and d_ff that a
 * hand-over takes at once: none is bumpless but a tip-in reaches the shaft
 * demand late, all of it gives more jerk and shaft-torque peak than eMPC at
 * a high gear; half keeps both below eMPC's (docs/empc_lash.md). */
#define AJ_LASH_RESTART_SHARE AJ_R(0.5f, 0.5)
/* Share of the least torque the traversal law pushes a stalled motor with
 * (aj_lash_stall: min(push, lash_gain v_b), as the law aims at v_b or
 * faster) that, not followed by the motor's speed (lash_res above it), is a
 * contact anywhere in the gap: a free motor follows the law's torque (the
 * residual stays near zero), so half of it held back is a stop where the
 * position estimate put none (a side taken wrongly from corrupted speeds, a
 * gap far smaller or larger than the map's). The stop is then taken as
 * found, nothing is learnt, and the margin doubles. */
#define AJ_LASH_STALL_SHARE AJ_R(0.5f, 0.5)
/* Smallest learnt approach margin, as a share of lash_margin: the position
 * estimate is never trusted closer. It is also the unit of the estimate's
 * error allowances: the contact test starts that much before the smallest
 * plausible gap, the braking curve ends AJ_LASH_BAND_SLACK of it before the
 * approach band, the early zone AJ_LASH_EARLY_SLACK of it before its edge. */
#define AJ_LASH_MARGIN_FLOOR AJ_R(0.25f, 0.25)
#define AJ_LASH_EARLY_SLACK AJ_R(2.0f, 2.0)
#define AJ_LASH_BAND_SLACK AJ_R(3.0f, 3.0)
#define AJ_ONE AJ_R(1.0f, 1.0)
#define AJ_HALF AJ_R(0.5f, 0.5)
#define AJ_TWO AJ_R(2.0f, 2.0)

/* Largest grid side aj_init accepts (the config's limit), so that
 * n_mass * n_gear * AJ_POINT_LEN cannot overflow uint32_t. */
#define AJ_MAX_BREAKPOINTS 10000u

/* Inputs after validation: what every block downstream uses instead of aj_inputs_t. */
typedef struct aj_valid {
    aj_real_t request; /* finite request, else the previous d_ff, N m */
    aj_real_t mass;    /* plausible mass, else the previous scheduling mass, kg */
    aj_real_t gear;    /* plausible gear ratio, else the previous scheduling one, - */
} aj_valid_t;

static AJ_INLINE uint32_t aj_is_finite(aj_real_t x)
{
    /* |x| <= max is false for NaN and +/-Inf; avoids isfinite(), which some
     * embedded libms lack. */
    return (AJ_FABS(x) <= AJ_REAL_MAX) ? 1u : 0u;
}

static AJ_INLINE uint32_t aj_in_band(aj_real_t x, aj_real_t lo, aj_real_t hi)
{
    /* Both comparisons are false for NaN, so NaN is outside every band. */
    return ((x >= lo) && (x <= hi)) ? 1u : 0u;
}

/* x == y as IEEE 754 has it (false for NaN), without -Wfloat-equal's operator. */
static AJ_INLINE uint32_t aj_equal(aj_real_t x, aj_real_t y)
{
    return ((x <= y) && (x >= y)) ? 1u : 0u;
}

static AJ_INLINE aj_real_t aj_clip(aj_real_t x, aj_real_t lo, aj_real_t hi)
{
    aj_real_t y = x;
    if (x < lo) {
        y = lo;
    } else if (x > hi) {
        y = hi;
    } else {
        /* within [lo, hi] (or NaN, which callers exclude) */
    }
    return y;
}

/*
 * Input validation, the one rule (docs/safety.md): a speed is
 * valid when |omega_m| <= AJ_MAX_MOTOR_SPEED and |omega_w| <= AJ_MAX_WHEEL_SPEED,
 * the request when finite, the mass and the gear ratio when within the map's
 * plausible bands. Any other input sets AJ_FLAG_FAULT. A faulty request,
 * mass or gear is replaced by the last valid value, so nothing downstream
 * ever sees a raw input.
 */
static AJ_INLINE void aj_validate(const aj_ctx_t *ctx, const aj_inputs_t *in, aj_valid_t *v, uint32_t *flags)
{
    const aj_map_t *m = ctx->map;
    /* Every test is a range check, false for NaN: NaN, +/-Inf and implausible
     * values fail alike. The common case (all valid) is one chain of tests. */
    if ((AJ_FABS(in->omega_m) <= (aj_real_t)AJ_MAX_MOTOR_SPEED) &&
        (AJ_FABS(in->omega_w) <= (aj_real_t)AJ_MAX_WHEEL_SPEED) && (AJ_FABS(in->request) <= AJ_REAL_MAX) &&
        (in->mass >= m->mass_min) && (in->mass <= m->mass_max) && (in->gear >= m->gear_min) &&
        (in->gear <= m->gear_max)) {
        v->request = in->request;
        v->mass = in->mass;
        v->gear = in->gear;
    } else {
        v->request = (aj_is_finite(in->request) != 0u) ? in->request : ctx->d_ff;
        v->mass = (aj_in_band(in->mass, m->mass_min, m->mass_max) != 0u) ? in->mass : ctx->mass;
        v->gear = (aj_in_band(in->gear, m->gear_min, m->gear_max) != 0u) ? in->gear : ctx->gear;
        *flags |= AJ_FLAG_FAULT;
    }
}

/* The request within what the motor can give (flagged when clipped). */
static AJ_INLINE aj_real_t aj_limit_request(const aj_map_t *m, aj_real_t request, uint32_t *flags)
{
    aj_real_t d = request;
    if (request < m->torque_min) {
        d = m->torque_min;
        *flags |= AJ_FLAG_REQUEST_CLIPPED;
    } else if (request > m->torque_max) {
        d = m->torque_max;
        *flags |= AJ_FLAG_REQUEST_CLIPPED;
    } else {
        /* within the limits (validation has excluded NaN) */
    }
    return d;
}

/* Rate-limiting feedforward (Eq. 21): d_ff moves towards d at most
 * K_ff sqrt(max(|d|, d_min)) ts per sample; AJ_CTRL_NONE passes d through.
 * d is clipped to the window around the previous d_ff, not d_ff plus the
 * clipped difference: d_ff + (d - d_ff) can round one ulp beyond d, and so
 * beyond the motor limit, when the rate is large (tests/c/aj_stress.c found
 * it); a window end is chosen only when it lies between d_ff and d. */
static AJ_INLINE aj_real_t aj_feedforward(const aj_ctx_t *ctx, aj_real_t d)
{
    const aj_map_t *m = ctx->map;
    aj_real_t d_ff = d;
    if (ctx->ctrl != AJ_CTRL_NONE) {
        aj_real_t mag = AJ_FABS(d);
        aj_real_t step_max = m->K_ff * AJ_SQRT((mag > m->d_min) ? mag : m->d_min) * m->ts;
        aj_real_t lo = ctx->d_ff - step_max;
        aj_real_t hi = ctx->d_ff + step_max;
        /* Negated tests: a non-finite previous d_ff gives a NaN window end
         * and so a non-finite d_ff, which aj_fault_handling detects. */
        if (!(d >= lo)) {
            d_ff = lo;
        } else if (!(d <= hi)) {
            d_ff = hi;
        } else {
            /* d within the window (d_ff = d) */
        }
    }
    return d_ff;
}

#ifdef AJ_FF_LAW
#define AJ_FF_CHOOSE 1u /* law_choose: choose point and class at the next sample */
#define AJ_FF_SETTLE 2u /* law_choose: hold d_ff (aj_reset's settling sample) */
#define AJ_TWO_TAPS (2u * AJ_FF_TAPS) /* the history twice over: the FIR reads one contiguous window */

/* The law's state at value (N m): its rate limiter and FIR history there,
 * point and class chosen at the next sample. */
static void aj_ff_law_restart(aj_ctx_t *ctx, aj_real_t value, uint32_t choose)
{
    uint32_t k;
    ctx->law_r = value;
    ctx->law_out = value;
    ctx->law_choose = choose;
    ctx->law_pos = 0u;
    ctx->law_still = 0u;
    for (k = 0u; k < (AJ_TWO_TAPS); ++k) {
        ctx->law_hist[k] = value;
    }
}

/* Index of the breakpoint of axis[0 .. n-1] nearest x (the lower at a tie). */
static uint32_t aj_ff_law_nearest(const aj_real_t *axis, uint32_t n, aj_real_t x)
{
    uint32_t best = 0u;
    aj_real_t dist = AJ_FABS(axis[0] - x);
    uint32_t k;
    for (k = 1u; k < n; ++k) {
        aj_real_t e = AJ_FABS(axis[k] - x);
        if (e < dist) {
            dist = e;
            best = k;
        }
    }
    return best;
}

/*
 * The optimal feedforward's law in place of the rate limiter
 * (docs/optimal_feedforward.md; the spec is firmware_sim/ecu/law_loop.py).
 * Whenever d changes (and after a restart) the grid point nearest the
 * validated mass and gear and the class of the step from law_r to d are
 * chosen: the rate limiter's ramp in shuffle periods against the class
 * bounds, or AJ_FF_CLASSES (the rate limiter itself) when d is on the other
 * side of zero than law_r (zero counts as positive). law_r then moves
 * towards d at the class's slope factor times the rate limiter's slope; the
 * output is the class's FIR of the last AJ_FF_TAPS values of law_r (a
 * reversal: law_r itself), within the motor limits. A non-finite request holds the previous d_ff and
 * restarts the law there.
 */
static AJ_INLINE aj_real_t aj_ff_law(aj_ctx_t *ctx, const aj_inputs_t *in, const aj_valid_t *v, aj_real_t d)
{
    const aj_map_t *m = ctx->map;
    aj_real_t out = ctx->d_ff;
    uint32_t same = ((ctx->law_choose == 0u) && (aj_equal(d, ctx->law_prev) != 0u)) ? 1u : 0u;
    if ((aj_is_finite(in->request) == 0u) || (ctx->law_choose == AJ_FF_SETTLE)) {
        aj_ff_law_restart(ctx, out, AJ_FF_CHOOSE);
    } else if ((same != 0u) && (ctx->law_still >= AJ_FF_TAPS)) {
        /* Settled: law_r stood still for AJ_FF_TAPS samples (so law_r = d: its step is never 0) under
         * the same taps and d has not changed, so law_r stays and the window holds it alone, as in the
         * previous sample: the output is that sample's, bit for bit. */
        out = ctx->law_out;
    } else {
        aj_real_t mag = AJ_FABS(d);
        aj_real_t sq = AJ_SQRT((mag > m->d_min) ? mag : m->d_min);
        aj_real_t step;
        aj_real_t lo;
        aj_real_t hi;
        aj_real_t r;
        uint32_t pos;
        const aj_real_t *win;
        const aj_real_t *taps;
        uint32_t k;
        if (same == 0u) {
            const aj_ff_law_t *law = m->ff_law;
            uint32_t set = (ctx->ctrl == AJ_CTRL_FF) ? 0u : 1u;
            uint32_t pt = (aj_ff_law_nearest(m->mass_axis, m->n_mass, v->mass) * m->n_gear) +
                          aj_ff_law_nearest(m->gear_axis, m->n_gear, v->gear);
            aj_real_t ramp = (AJ_FABS(d - ctx->law_r) / (m->K_ff * sq)) / law->period[pt];
            uint32_t cls = 0u;
            if ((ctx->law_r >= AJ_ZERO) != (d >= AJ_ZERO)) {
                cls = AJ_FF_CLASSES;
            } else if (ramp >= AJ_FF_BOUND_LONG) {
                cls = 2u;
            } else if (ramp >= AJ_FF_BOUND_SHORT) {
                cls = 1u;
            } else {
                /* the shortest ramps (and NaN) */
            }
            ctx->law_point = pt;
            ctx->law_class = cls;
            if (cls < AJ_FF_CLASSES) {
                uint32_t row = (pt * AJ_FF_CLASSES) + cls;
                ctx->law_slope = law->slope[set][row];
                ctx->law_taps = &law->taps[set][row * AJ_FF_TAPS];
            } else {
                ctx->law_slope = AJ_ONE; /* a reversal: the rate limiter itself */
                ctx->law_taps = NULL;
            }
            ctx->law_choose = 0u;
            ctx->law_still = 0u; /* other taps: the output is computed again */
            ctx->law_prev = d;
        }
        taps = ctx->law_taps;
        step = ((ctx->law_slope * m->K_ff) * sq) * m->ts;
        lo = ctx->law_r - step;
        hi = ctx->law_r + step;
        r = (d < lo) ? lo : ((d > hi) ? hi : d);
        if (aj_equal(r, ctx->law_r) == 0u) {
            ctx->law_still = 0u;
        }
        ctx->law_r = r;
        pos = (ctx->law_pos == 0u) ? (AJ_FF_TAPS - 1u) : (ctx->law_pos - 1u);
        win = &ctx->law_hist[pos]; /* win[j] = law_r j samples ago */
        ctx->law_pos = pos;
        ctx->law_still++; /* at most AJ_FF_TAPS: from there on the law is settled (above) */
        ctx->law_hist[pos] = r;
        ctx->law_hist[pos + AJ_FF_TAPS] = r;
        out = r; /* a reversal: the rate limiter's output */
        if (taps != NULL) {
            out = taps[0] * win[0];
#if defined(__GNUC__)
#pragma GCC unroll 32 /* AJ_FF_TAPS is a constant: the sum in tap order, without a loop counter */
#endif
            for (k = 1u; k < AJ_FF_TAPS; ++k) {
                out = out + (taps[k] * win[k]);
            }
        }
        out = (out < m->torque_min) ? m->torque_min : ((out > m->torque_max) ? m->torque_max : out);
    }
    ctx->law_out = out;
    return out;
}

/* The law's tables within their bands (aj_loop.h AJ_B_FF_*), every pointer set. */
static uint32_t aj_ff_law_usable(const aj_map_t *m)
{
    const aj_ff_law_t *law = m->ff_law;
    uint32_t count = m->n_mass * m->n_gear;
    uint32_t in = ((law != NULL) && (law->period != NULL)) ? 1u : 0u;
    uint32_t set;
    uint32_t k;
    for (k = 0u; (in != 0u) && (k < count); ++k) {
        in &= aj_in_band(law->period[k], (aj_real_t)AJ_B_FF_PERIOD_MIN, (aj_real_t)AJ_B_FF_PERIOD_MAX);
    }
    for (set = 0u; (in != 0u) && (set < 2u); ++set) {
        if ((law->slope[set] == NULL) || (law->taps[set] == NULL)) {
            in = 0u;
        } else {
            for (k = 0u; k < (count * AJ_FF_CLASSES); ++k) {
                in &= aj_in_band(law->slope[set][k], (aj_real_t)AJ_B_FF_SLOPE_MIN, (aj_real_t)AJ_B_FF_SLOPE_MAX);
            }
            for (k = 0u; k < (count * AJ_FF_CLASSES * AJ_FF_TAPS); ++k) {
                in &= aj_in_band(law->taps[set][k], (aj_real_t)AJ_B_FF_TAP_MIN, (aj_real_t)AJ_B_FF_TAP_MAX);
            }
        }
    }
    return in;
}
#endif

/*
 * Prelookup without a hint: index j in [0, n-2] with axis[j] <= x < axis[j+1]
 * and the fraction f in [0, 1] of *x on a strictly increasing axis (at the
 * last breakpoint j = n-2, f = 1). Outside the axis *x is clipped to its end
 * and clip_flag set in *flags; a NaN, which validation keeps out, would go to
 * the first breakpoint. Out of line: aj_step needs it only when the point
 * leaves its cell.
 */
static uint32_t aj_prelookup_search(const aj_real_t *axis, uint32_t n, aj_real_t *x, aj_real_t *f, uint32_t *flags,
                                    uint32_t clip_flag)
{
    uint32_t lo = 0u;
    if (!(*x > axis[0])) {
        if (*x < axis[0]) {
            *flags |= clip_flag;
        }
        *x = axis[0];
    } else if (!(*x < axis[n - 1u])) {
        if (*x > axis[n - 1u]) {
            *flags |= clip_flag;
        }
        *x = axis[n - 1u];
        lo = n - 2u;
    } else {
        uint32_t hi = n - 1u;
        while ((hi - lo) > 1u) {
            uint32_t mid = lo + ((hi - lo) / 2u);
            if (axis[mid] <= *x) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
    }
    /* Exactly 0 at axis[lo] and exactly 1 at the last breakpoint (a / a = 1). */
    *f = (*x - axis[lo]) / (axis[lo + 1u] - axis[lo]);
    return lo;
}

/*
 * Prelookup with the previous sample's index *hint: scheduling inputs move
 * slowly, so it is usually still right and one test settles it (false for
 * NaN); otherwise aj_prelookup_search. Either way the result is the unique
 * bracketing index and the same fraction.
 */
static AJ_INLINE uint32_t aj_prelookup(const aj_real_t *axis, uint32_t n, uint32_t *hint, aj_real_t *x, aj_real_t *f,
                                       uint32_t *flags, uint32_t clip_flag)
{
    uint32_t lo = *hint;
    if ((lo <= (n - 2u)) && (axis[lo] <= *x) && (*x < axis[lo + 1u])) {
        *f = (*x - axis[lo]) / (axis[lo + 1u] - axis[lo]);
    } else {
        lo = aj_prelookup_search(axis, n, x, f, flags, clip_flag);
        *hint = lo;
    }
    return lo;
}

/* dst = (w00 p00 + w10 p10) + (w01 p01 + w11 p11), value by value over a
 * record: a fixed trip count, which compilers vectorise. No restrict (MISRA
 * C:2012 rule 8.14): inlined into aj_step, GCC sees that dst (a local) and the
 * map records do not overlap, and emits the same code as with it. */
static AJ_INLINE void aj_blend(const aj_real_t *p00, const aj_real_t *p10, const aj_real_t *p01,
                               const aj_real_t *p11, aj_real_t w00, aj_real_t w10, aj_real_t w01, aj_real_t w11,
                               aj_real_t *dst)
{
    uint32_t e;
    for (e = 0u; e < AJ_POINT_LEN; ++e) {
        dst[e] = ((w00 * p00[e]) + (w10 * p10[e])) + ((w01 * p01[e]) + (w11 * p11[e]));
    }
}

/* Bilinear interpolation of every gain at (*mass, *gear) from the four
 * corner records of its cell; clips *mass and *gear to the axes (flagged). */
static AJ_INLINE void aj_interpolate(aj_ctx_t *ctx, aj_real_t *mass, aj_real_t *gear, aj_point_t *p, uint32_t *flags)
{
    const aj_map_t *m = ctx->map;
    aj_real_t fm;
    aj_real_t fg;
    uint32_t jm = aj_prelookup(m->mass_axis, m->n_mass, &ctx->mass_idx, mass, &fm, flags, AJ_FLAG_MASS_CLIPPED);
    uint32_t jg = aj_prelookup(m->gear_axis, m->n_gear, &ctx->gear_idx, gear, &fg, flags, AJ_FLAG_GEAR_CLIPPED);
    const aj_point_t *c00 = &m->points[((size_t)jm * m->n_gear) + jg];
    const aj_point_t *c10 = &c00[m->n_gear];
    aj_blend(c00[0].v, c10[0].v, c00[1].v, c10[1].v, (AJ_ONE - fm) * (AJ_ONE - fg), fm * (AJ_ONE - fg),
             (AJ_ONE - fm) * fg, fm * fg, p->v);
}

/* Reference generator and control law: r = F0 d_ff (Eq. 43), e = r - xh,
 * u(k) = K e(k) + (1 + gamma) u(k-1) (Eq. 44, the eMPC law of Eqs. 36-42
 * written as state feedback plus a first-order filter; gamma = -1 is LQR). */
static AJ_INLINE aj_real_t aj_control_law(const aj_point_t *p, const aj_ctx_t *ctx, aj_real_t d_ff)
{
    aj_real_t e0 = (p->v[AJ_P_F0] * d_ff) - ctx->xh[0];
    aj_real_t e1 = (p->v[AJ_P_F0 + 1u] * d_ff) - ctx->xh[1];
    return ((p->v[AJ_P_K] * e0) + (p->v[AJ_P_K + 1u] * e1)) + ((AJ_ONE + p->v[AJ_P_GAMMA]) * ctx->u_prev);
}

/* Saturation: T = d_ff + u within the motor limits (flagged), anti-windup
 * is the caller's u = T - d_ff (the feedback torque actually applied).
 * NaN-safe: the first test is false for NaN. A non-finite total (a
 * non-finite state, or an overflow in the law) gives the safe value d_ff and
 * AJ_FLAG_STATE_RESET, never a limit; the common case costs two tests. */
static AJ_INLINE aj_real_t aj_saturate(const aj_map_t *m, aj_real_t d_ff, aj_real_t u, uint32_t *flags)
{
    aj_real_t total = d_ff + u;
    aj_real_t torque = d_ff;
    if (total >= m->torque_min) {
        if (total <= m->torque_max) {
            torque = total;
        } else if (total <= AJ_REAL_MAX) {
            torque = m->torque_max;
            *flags |= AJ_FLAG_SATURATED;
        } else {
            *flags |= AJ_FLAG_STATE_RESET; /* +Inf */
        }
    } else if (total >= -AJ_REAL_MAX) {
        torque = m->torque_min;
        *flags |= AJ_FLAG_SATURATED;
    } else {
        *flags |= AJ_FLAG_STATE_RESET; /* -Inf or NaN */
    }
    return torque;
}

/*
 * A contact was found on the stop `side` (AJ_CTRL_LASH): the eMPC takes
 * over from the twist beyond the stop and the measured rate, its filter
 * emptied (the state it would hold settled at that twist).
 */
static void aj_lash_contact(aj_ctx_t *ctx, int32_t side, aj_real_t twist, aj_real_t y)
{
    ctx->lash_mode = side;
    ctx->xh[0] = twist;
    ctx->xh[1] = y;
    ctx->u_prev = AJ_ZERO;
}

/*
 * A gap closed without a contact where the estimate expected one (beyond
 * the farthest plausible stop, a stall elsewhere, or after lash_timeout
 * samples): the learnt margin doubles (within its band), as the estimate
 * has just been wrong.
 */
static void aj_lash_distrust(aj_ctx_t *ctx)
{
    const aj_map_t *m = ctx->map;
    aj_real_t m_max = AJ_TWO * (m->lash_alpha_max - m->lash_alpha_min);
    aj_real_t twice = AJ_TWO * ctx->lash_mhat;
    ctx->lash_mhat = (twice > m_max) ? m_max : twice;
}

/*
 * The gap size measured by a contact on the far stop (AJ_CTRL_LASH),
 * learnt with forgetting: err is the measured half gap less the learnt
 * one, rad; the learnt half gap moves lash_learn of the way, within
 * [lash_alpha_min, lash_alpha_max]; the margin follows 4 |err| (twice the
 * far stop's error) with the same weight, within
 * [AJ_LASH_MARGIN_FLOOR lash_margin, 2 (lash_alpha_max - lash_alpha_min)].
 */
static void aj_lash_learn(aj_ctx_t *ctx, aj_real_t err)
{
    const aj_map_t *m = ctx->map;
    aj_real_t m_floor = AJ_LASH_MARGIN_FLOOR * m->lash_margin;
    aj_real_t m_max = AJ_TWO * (m->lash_alpha_max - m->lash_alpha_min);
    ctx->lash_ahat = aj_clip(ctx->lash_ahat + (m->lash_learn * err), m->lash_alpha_min, m->lash_alpha_max);
    ctx->lash_mhat = aj_clip(((AJ_ONE - m->lash_learn) * ctx->lash_mhat) + (m->lash_learn * (AJ_R(4.0f, 4.0) * AJ_FABS(err))),
                             m_floor, m_max);
}

/* The approach speed v_b of AJ_CTRL_LASH for a request of magnitude mag,
 * rad/s: lash_rate sqrt(max(mag, lash_floor)), at most lash_speed. */
static AJ_INLINE aj_real_t aj_lash_vb(const aj_map_t *m, const aj_point_t *p, aj_real_t mag)
{
    aj_real_t vb = p->v[AJ_P_LASH_RATE] * AJ_SQRT((mag > m->lash_floor) ? mag : m->lash_floor);
    return (vb > p->v[AJ_P_LASH_SPEED]) ? p->v[AJ_P_LASH_SPEED] : vb;
}

/* The most torque the traversal law pushes towards the stop with, N m:
 * lash_torque outside the band (outside != 0), in it the request (at
 * least lash_detect), within lash_torque. */
static AJ_INLINE aj_real_t aj_lash_push(const aj_map_t *m, aj_real_t mag, uint32_t outside)
{
    aj_real_t push = m->lash_torque;
    if (outside == 0u) {
        push = (mag < m->lash_detect) ? m->lash_detect : mag;
        if (push > m->lash_torque) {
            push = m->lash_torque;
        }
    }
    return push;
}

/* The residual that is a stall anywhere in the gap, N m:
 * AJ_LASH_STALL_SHARE of the least torque the law pushes a stalled motor
 * with, min(push, lash_gain v_b) (it aims at v_b or faster); dist is the
 * distance left to the target stop, rad. */
static AJ_INLINE aj_real_t aj_lash_stall(const aj_map_t *m, const aj_point_t *p, aj_real_t d, aj_real_t dist,
                                         aj_real_t mhat)
{
    aj_real_t mag = AJ_FABS(d);
    aj_real_t stall = p->v[AJ_P_LASH_GAIN] * aj_lash_vb(m, p, mag);
    aj_real_t push = aj_lash_push(m, mag, (dist > mhat) ? 1u : 0u);
    return AJ_LASH_STALL_SHARE * ((push < stall) ? push : stall);
}

/*
 * Mode estimator of AJ_CTRL_LASH (docs/empc_lash.md). lash_q estimates theta_d measured from the gap's centre
 * (the stops at +/- lash_ahat, the learnt half gap).
 *  - Side unknown: the eMPC runs alone until the observer's twist has stood
 *    beyond what lash_side N m gives (|F0_0| lash_side) for lash_confirm
 *    samples; its sign is the side.
 *  - In contact on side s: lash_q = s lash_ahat + xh[0] while the twist is
 *    clear; near zero twist the trapezoidal integral of y within lash_mhat
 *    of that (the drivetrain may be leaving the stop before the twist
 *    estimate shows it). The gap opens when the request asks for the other
 *    side and the twist predicted for the next sample has changed sign, or
 *    lash_q has moved AJ_LASH_MARGIN_FLOOR lash_margin into the gap.
 *  - In the gap: lash_q integrates y; lash_res filters the shaft-torque
 *    estimate sigma (T(k-1) - lash_gain (y(k) - y(k-1))), the motor torque
 *    the measured speed did not follow. The gap closes (a) at a contact:
 *    lash_res above min(lash_detect, |d| / 2) where a stop can be (towards
 *    the far stop from the smallest plausible gap on, less a floor margin;
 *    back towards the start stop within lash_mhat of it), or anywhere with
 *    lash_res above AJ_LASH_STALL_SHARE of the least torque the law pushes
 *    a stalled motor with (aj_lash_stall; a stall: the margin doubles); a plausible contact on the far stop also teaches the gap
 *    size; (b) beyond the farthest plausible
 *    stop, 2 lash_alpha_max - lash_ahat + lash_mhat from the centre; (c)
 *    after lash_timeout samples (the side is then unknown). At (a) and (b)
 *    the eMPC takes over in contact, at (c) with the side unknown.
 * Returns 1 in the gap.
 */
static AJ_INLINE uint32_t aj_lash_mode(aj_ctx_t *ctx, const aj_point_t *p, aj_real_t d, aj_real_t y)
{
    const aj_map_t *m = ctx->map;
    int32_t mode = ctx->lash_mode;
    aj_real_t sigma = (d >= AJ_ZERO) ? AJ_ONE : -AJ_ONE;
    aj_real_t ahat = ctx->lash_ahat;
    aj_real_t mhat = ctx->lash_mhat;
    aj_real_t f00 = p->v[AJ_P_F0];
    aj_real_t m_floor = AJ_LASH_MARGIN_FLOOR * m->lash_margin;
    aj_real_t q = ctx->lash_q;
    aj_real_t n = ctx->lash_n;
    aj_real_t res = ctx->lash_res;
    if (mode == AJ_LASH_UNKNOWN) {
        n = (AJ_FABS(ctx->xh[0]) >= (AJ_FABS(f00) * m->lash_side)) ? (n + AJ_ONE) : AJ_ZERO;
        if (n >= m->lash_confirm) {
            mode = (ctx->xh[0] > AJ_ZERO) ? AJ_LASH_POSITIVE : AJ_LASH_NEGATIVE;
            n = AJ_ZERO;
        }
    } else if (mode != AJ_LASH_GAP) {
        aj_real_t side = (mode > 0) ? AJ_ONE : -AJ_ONE;
        aj_real_t anchor = (side * ahat) + ctx->xh[0];
        aj_real_t ahead = ctx->xh[0] + (m->ts * ctx->xh[1]);
        if (AJ_FABS(ctx->xh[0]) < (AJ_FABS(f00) * m->lash_side)) {
            q = aj_clip(q + ((AJ_HALF * m->ts) * (ctx->y_prev + y)), anchor - mhat, anchor + mhat);
        } else {
            q = anchor;
        }
        if ((((side * ahead) < AJ_ZERO) || ((side * q) < (ahat - m_floor))) && ((side * sigma) < AJ_ZERO)) {
            ctx->lash_from = mode;
            mode = AJ_LASH_GAP;
            n = AJ_ZERO;
            res = AJ_ZERO;
        }
    } else {
        q = q + ((AJ_HALF * m->ts) * (ctx->y_prev + y));
        n = n + AJ_ONE;
        res = res + (m->lash_filter * ((sigma * (ctx->torque_prev - (p->v[AJ_P_LASH_GAIN] * (y - ctx->y_prev)))) - res));
    }
    ctx->lash_q = q;
    ctx->lash_n = n;
    ctx->lash_res = res;
    ctx->lash_mode = mode;
    if (mode == AJ_LASH_GAP) {
        aj_real_t reach = ((AJ_TWO * m->lash_alpha_max) - ahat) + mhat;
        aj_real_t det = AJ_HALF * AJ_FABS(d);
        aj_real_t from = (ctx->lash_from > 0) ? AJ_ONE : -AJ_ONE;
        aj_real_t travelled = ahat - (from * q);
        uint32_t far = ((sigma * from) < AJ_ZERO) ? 1u : 0u;
        /* where a stop can be: towards the far stop from the smallest plausible gap on, back within the margin */
        uint32_t plausible = ((far != 0u) ? (travelled >= ((AJ_TWO * m->lash_alpha_min) - m_floor))
                                          : (travelled <= mhat)) ? 1u : 0u;
        if (det > m->lash_detect) {
            det = m->lash_detect;
        }
        if (q >= reach) {
            aj_lash_distrust(ctx);
            aj_lash_contact(ctx, AJ_LASH_POSITIVE, AJ_ZERO, y);
        } else if (q <= -reach) {
            aj_lash_distrust(ctx);
            aj_lash_contact(ctx, AJ_LASH_NEGATIVE, AJ_ZERO, y);
        } else if ((res > det) && ((plausible != 0u) || (res > aj_lash_stall(m, p, d, ahat - (sigma * q), mhat)))) {
            /* The twist beyond the stop: the shaft-torque estimate times F0_0,
             * plus what the drivetrain moved during the filter's lag. */
            aj_real_t lag = ((AJ_ONE - m->lash_filter) / m->lash_filter) * m->ts;
            aj_real_t v = sigma * y;
            aj_real_t twist = (f00 * ((res > AJ_ZERO) ? res : AJ_ZERO)) + (lag * ((v > AJ_ZERO) ? v : AJ_ZERO));
            if (plausible == 0u) {
                aj_lash_distrust(ctx); /* a stall: the stop was not where the estimate had it */
            } else if (far != 0u) {
                aj_lash_learn(ctx, -AJ_HALF * ((ahat + (from * q)) + twist));
            } else {
                /* back on the start stop: nothing to learn */
            }
            aj_lash_contact(ctx, (sigma > AJ_ZERO) ? AJ_LASH_POSITIVE : AJ_LASH_NEGATIVE, sigma * twist, y);
        } else if (n >= m->lash_timeout) {
            aj_lash_distrust(ctx);
            aj_lash_contact(ctx, AJ_LASH_UNKNOWN, AJ_ZERO, y);
            ctx->lash_n = AJ_ZERO;
        } else {
            /* still in the gap */
        }
    }
    return (ctx->lash_mode == AJ_LASH_GAP) ? 1u : ((mode == AJ_LASH_GAP) ? 2u : 0u);
}

/*
 * The feedforward at a hand-over of AJ_CTRL_LASH: restarted from the torque
 * the law just applied, or from the torque whose steady twist the drivetrain
 * already has (xh[0] / F0_0, when F0_0 > 0 and finite) if that is further
 * on, within the motor limits; never beyond where the feedforward already is
 * (d_ff). The command then takes AJ_LASH_RESTART_SHARE of the step left to
 * d_ff at once (between the two: within the limits).
 */
static aj_real_t aj_lash_restart(aj_ctx_t *ctx, const aj_point_t *p, aj_real_t d, aj_real_t d_ff)
{
    const aj_map_t *m = ctx->map;
    aj_real_t sigma = (d >= AJ_ZERO) ? AJ_ONE : -AJ_ONE;
    aj_real_t f00 = p->v[AJ_P_F0];
    aj_real_t base = ctx->torque_prev;
    aj_real_t keep = ctx->d_ff;
    aj_real_t restarted;
    if (f00 > AJ_ZERO) {
        aj_real_t t_eq = ctx->xh[0] / f00;
        if ((aj_is_finite(t_eq) != 0u) && ((sigma * t_eq) > (sigma * base))) {
            base = t_eq;
        }
    }
    ctx->d_ff = aj_clip(base, m->torque_min, m->torque_max);
    restarted = aj_feedforward(ctx, d);
    ctx->d_ff = keep;
    if ((sigma * restarted) > (sigma * d_ff)) {
        restarted = d_ff;
    }
    return restarted + (AJ_LASH_RESTART_SHARE * (d_ff - restarted));
}

/*
 * Traversal law of AJ_CTRL_LASH in the gap. With the distance D to the
 * target stop (lash_ahat - sigma lash_q) and the speed v towards it, the
 * speed aimed at for the next sample is the exact discrete switching curve
 * of the minimum-time traversal, sqrt(v_t^2 + 2 a_b (D - D_t) - h v + h^2 / 4) - h / 2
 * with h = a_b ts = AJ_LASH_BRAKE_SHARE lash_torque / lash_gain, towards the
 * target points (D_t, v_t): the approach band's edge less AJ_LASH_BAND_SLACK
 * floor margins (lash_mhat + 3 AJ_LASH_MARGIN_FLOOR lash_margin, v_b), and,
 * towards the far stop, the early zone's edge (D_e, lash_early v_b), where
 * a gap smaller than expected would put the stop: D_e = min(2 (lash_ahat -
 * lash_alpha_min), lash_zone lash_mhat) + AJ_LASH_EARLY_SLACK floor margins.
 * v_b = lash_rate sqrt(max(|d|, lash_floor)), at most lash_speed. Within
 * the band it aims at v_b, and pushes towards the stop with at most the
 * request (at least lash_detect): after a contact the motor gives no more
 * than the driver asked for. The torque that reaches the speed in one
 * sample is limited to +/- lash_torque (a non-finite value, from an
 * unusable table, gives 0) and to the motor limits.
 */
static AJ_INLINE aj_real_t aj_lash_law(const aj_ctx_t *ctx, const aj_point_t *p, aj_real_t d, aj_real_t y)
{
    const aj_map_t *m = ctx->map;
    aj_real_t sigma = (d >= AJ_ZERO) ? AJ_ONE : -AJ_ONE;
    aj_real_t gain = p->v[AJ_P_LASH_GAIN];
    aj_real_t mh = ctx->lash_mhat;
    aj_real_t dist = ctx->lash_ahat - (sigma * ctx->lash_q);
    aj_real_t v = sigma * y;
    aj_real_t mag = AJ_FABS(d);
    aj_real_t vb = aj_lash_vb(m, p, mag);
    aj_real_t vn = vb;
    aj_real_t push = aj_lash_push(m, mag, (dist > mh) ? 1u : 0u);
    aj_real_t t;
    if (dist > mh) {
        aj_real_t h = (AJ_LASH_BRAKE_SHARE * m->lash_torque) / gain;
        aj_real_t hh = (AJ_R(0.25f, 0.25) * h) * h;
        /* The curve ends at v_b AJ_LASH_BAND_SLACK floor margins before the
         * band: the braking is over before the earliest expected contact, even
         * with the estimate's error. */
        aj_real_t rad =
            ((vb * vb) +
             (h * (((AJ_TWO * (dist - (mh + (AJ_LASH_BAND_SLACK * (AJ_LASH_MARGIN_FLOOR * m->lash_margin))))) / m->ts) - v))) +
            hh;
        aj_real_t c = (rad > AJ_ZERO) ? (AJ_SQRT(rad) - (AJ_HALF * h)) : vb;
        if ((sigma > AJ_ZERO) ? (ctx->lash_from < 0) : (ctx->lash_from > 0)) {
            aj_real_t ve = m->lash_early * vb;
            aj_real_t de = AJ_TWO * (ctx->lash_ahat - m->lash_alpha_min);
            aj_real_t dz = m->lash_zone * mh;
            aj_real_t ce = ve;
            de = ((dz < de) ? dz : de) + (AJ_LASH_EARLY_SLACK * (AJ_LASH_MARGIN_FLOOR * m->lash_margin));
            if (dist > de) {
                aj_real_t rade = ((ve * ve) + (h * (((AJ_TWO * (dist - de)) / m->ts) - v))) + hh;
                if (rade > AJ_ZERO) {
                    ce = AJ_SQRT(rade) - (AJ_HALF * h);
                }
            }
            if (ce < c) {
                c = ce;
            }
        }
        if (c > vb) {
            vn = c;
        }
    }
    t = gain * (vn - v);
    if (aj_is_finite(t) == 0u) {
        t = AJ_ZERO; /* NaN or an overflow: an unusable table value */
    } else if (t > push) {
        t = push;
    } else if (t < -m->lash_torque) {
        t = -m->lash_torque;
    } else {
        /* within the bound */
    }
    return aj_clip(sigma * t, m->torque_min, m->torque_max);
}

/* Observer, predictor form (Eq. 45): xh(k+1) = A xh + B T + L (y - C xh),
 * C xh = xh_2; y = omega_m / i - omega_w with the VALIDATED gear ratio. */
static AJ_INLINE void aj_observer(const aj_point_t *p, aj_ctx_t *ctx, aj_real_t torque, aj_real_t y)
{
    const aj_real_t *v = p->v;
    aj_real_t innov = y - ctx->xh[1];
    aj_real_t x0 = (((v[AJ_P_A] * ctx->xh[0]) + (v[AJ_P_A + 1u] * ctx->xh[1])) + (v[AJ_P_B] * torque)) +
                   (v[AJ_P_L] * innov);
    aj_real_t x1 = (((v[AJ_P_A + 2u] * ctx->xh[0]) + (v[AJ_P_A + 3u] * ctx->xh[1])) + (v[AJ_P_B + 1u] * torque)) +
                   (v[AJ_P_L + 1u] * innov);
    ctx->xh[0] = x0;
    ctx->xh[1] = x1;
}

/* The safe state: observer at the steady state of d_ff, filter emptied. */
static void aj_safe_state(aj_ctx_t *ctx, const aj_point_t *p, aj_real_t d_ff)
{
    const aj_map_t *m = ctx->map;
    ctx->d_ff = d_ff;
    ctx->u_prev = AJ_ZERO;
    ctx->xh[0] = p->v[AJ_P_F0] * d_ff;
    ctx->xh[1] = p->v[AJ_P_F0 + 1u] * d_ff;
    /* The contact side is unknown: the request says nothing about it. The
     * learnt gap is kept where it is plausible (a property of the vehicle). */
    ctx->lash_mode = AJ_LASH_UNKNOWN;
    ctx->lash_from = 0;
    ctx->lash_q = AJ_ZERO;
    ctx->lash_n = AJ_ZERO;
    ctx->lash_res = AJ_ZERO;
    if (aj_in_band(ctx->lash_ahat, m->lash_alpha_min, m->lash_alpha_max) == 0u) {
        ctx->lash_ahat = m->lash_alpha;
    }
    if (aj_in_band(ctx->lash_mhat, AJ_LASH_MARGIN_FLOOR * m->lash_margin,
                   AJ_TWO * (m->lash_alpha_max - m->lash_alpha_min)) == 0u) {
        ctx->lash_mhat = m->lash_margin;
    }
    ctx->y_prev = AJ_ZERO;
    ctx->torque_prev = d_ff;
}

/* The reaction of aj_fault_handling (out of line: the rare path). */
static void aj_fault_reset(aj_ctx_t *ctx, const aj_point_t *p, aj_real_t d, aj_outputs_t *out)
{
    const aj_map_t *m = ctx->map;
    aj_real_t d_ff = ctx->d_ff;
    uint32_t fault = out->flags & AJ_FLAG_FAULT;
    /* With a faulty input the computed next state is discarded anyway; then
     * only a non-finite d_ff or estimate that the reset would keep is a bad state. */
    uint32_t state_ok = (fault != 0u) ? aj_is_finite((out->xh[0] - out->xh[0]) + (out->xh[1] - out->xh[1])) : 0u;
    if (aj_is_finite(d_ff) == 0u) {
        /* d is the limited request: within the limits, or NaN when a faulty
         * request fell back on a non-finite d_ff. The band test is false for
         * NaN, which gets 0 N m clipped to the limits. */
        d_ff = (aj_in_band(d, m->torque_min, m->torque_max) != 0u) ? d
                                                                    : aj_clip(AJ_ZERO, m->torque_min, m->torque_max);
        state_ok = 0u;
    }
    aj_safe_state(ctx, p, d_ff);
    if (state_ok == 0u) {
        out->xh[0] = ctx->xh[0];
        out->xh[1] = ctx->xh[1];
        out->flags |= AJ_FLAG_STATE_RESET;
    }
    out->flags &= ~AJ_FLAG_SATURATED;
    out->torque = d_ff;
    out->d_ff = d_ff;
    out->u = AJ_ZERO;
}

/*
 * Fault handling, all of it (docs/safety.md). On entry ctx holds
 * the next state and out this sample's outputs, both computed as if every
 * input were valid.
 *  - Faulty input (AJ_FLAG_FAULT): the output is the rate-limited request
 *    alone (u = 0, T = d_ff, within the limits); observer and filter are
 *    reset (xh = F0 d_ff, u(k-1) = 0).
 *  - A non-finite loop state, whatever the cause: a non-finite total torque
 *    (aj_saturate flagged it), with valid inputs a non-finite next d_ff or
 *    xh, with a faulty input a non-finite d_ff or xh that the reset would
 *    keep. The same reset, d_ff re-initialised to the limited request (0 N m
 *    clipped to the limits if that is not finite either), AJ_FLAG_STATE_RESET.
 */
static AJ_INLINE void aj_fault_handling(aj_ctx_t *ctx, const aj_point_t *p, aj_real_t d, aj_outputs_t *out)
{
    /* x - x is +0 for finite x and NaN otherwise: one test for the three
     * (eight with AJ_CTRL_LASH). u(k-1) = T - d_ff needs none: T is finite
     * whenever d_ff is; the lash counters are bounded. */
    aj_real_t s = (ctx->d_ff - ctx->d_ff) + ((ctx->xh[0] - ctx->xh[0]) + (ctx->xh[1] - ctx->xh[1]));
    if (ctx->ctrl == AJ_CTRL_LASH) {
        s += ((ctx->lash_q - ctx->lash_q) + (ctx->y_prev - ctx->y_prev)) +
             ((ctx->lash_res - ctx->lash_res) + ((ctx->lash_ahat - ctx->lash_ahat) + (ctx->lash_mhat - ctx->lash_mhat)));
    }
    if (((out->flags & (AJ_FLAG_FAULT | AJ_FLAG_STATE_RESET)) != 0u) || !(s <= AJ_ZERO)) {
        aj_fault_reset(ctx, p, d, out);
    }
}

/* An axis: 2 to AJ_MAX_BREAKPOINTS breakpoints, strictly increasing, each
 * within the band [lo, hi] (so finite; false for a NaN band), as the config
 * requires: a faulty sample falls back to a scheduling point on the axes, and
 * the measurement divides by that gear ratio, so it must be >= gear_min > 0
 * (aj_fuzz.c found a division by zero with a gear axis from 0). */
static int aj_axis_usable(const aj_real_t *axis, uint32_t n, aj_real_t lo, aj_real_t hi)
{
    int ok = ((axis != NULL) && (n >= 2u) && (n <= AJ_MAX_BREAKPOINTS)) ? 1 : 0;
    uint32_t k;
    for (k = 0u; (ok != 0) && (k < n); ++k) {
        if ((aj_in_band(axis[k], lo, hi) == 0u) || ((k > 0u) && !(axis[k] > axis[k - 1u]))) {
            ok = 0;
        }
    }
    return ok;
}

/* Every scalar within its band AJ_B_* (aj_loop.h) and the relations between
 * them; each test is a band check, false for NaN, so also a finiteness test. */
static uint32_t aj_scalars_usable(const aj_map_t *m)
{
    const aj_real_t a_lo = (aj_real_t)AJ_B_LASH_ALPHA_MIN;
    const aj_real_t a_hi = (aj_real_t)AJ_B_LASH_ALPHA_MAX;
    uint32_t ok = aj_in_band(m->ts, (aj_real_t)AJ_B_TS_MIN, (aj_real_t)AJ_B_TS_MAX);
    ok &= aj_in_band(m->torque_min, (aj_real_t)AJ_B_TORQUE_MIN, (aj_real_t)AJ_B_TORQUE_MAX);
    ok &= aj_in_band(m->torque_max, (aj_real_t)AJ_B_TORQUE_MIN, (aj_real_t)AJ_B_TORQUE_MAX);
    ok &= aj_in_band(m->K_ff, (aj_real_t)AJ_B_K_FF_MIN, (aj_real_t)AJ_B_K_FF_MAX);
    ok &= aj_in_band(m->d_min, (aj_real_t)AJ_B_D_MIN_MIN, (aj_real_t)AJ_B_D_MIN_MAX);
    ok &= aj_in_band(m->mass_min, (aj_real_t)AJ_B_MASS_MIN, (aj_real_t)AJ_B_MASS_MAX);
    ok &= aj_in_band(m->mass_max, (aj_real_t)AJ_B_MASS_MIN, (aj_real_t)AJ_B_MASS_MAX);
    ok &= aj_in_band(m->gear_min, (aj_real_t)AJ_B_GEAR_MIN, (aj_real_t)AJ_B_GEAR_MAX);
    ok &= aj_in_band(m->gear_max, (aj_real_t)AJ_B_GEAR_MIN, (aj_real_t)AJ_B_GEAR_MAX);
    ok &= aj_in_band(m->lash_alpha, a_lo, a_hi);
    ok &= aj_in_band(m->lash_alpha_min, a_lo, a_hi);
    ok &= aj_in_band(m->lash_alpha_max, a_lo, a_hi);
    ok &= aj_in_band(m->lash_margin, (aj_real_t)AJ_B_LASH_MARGIN_MIN, (aj_real_t)AJ_B_LASH_MARGIN_MAX);
    ok &= aj_in_band(m->lash_torque, (aj_real_t)AJ_B_LASH_TORQUE_MIN, (aj_real_t)AJ_B_LASH_TORQUE_MAX);
    ok &= aj_in_band(m->lash_detect, (aj_real_t)AJ_B_LASH_DETECT_MIN, (aj_real_t)AJ_B_LASH_DETECT_MAX);
    ok &= aj_in_band(m->lash_early, (aj_real_t)AJ_B_LASH_EARLY_MIN, (aj_real_t)AJ_B_LASH_EARLY_MAX);
    ok &= aj_in_band(m->lash_zone, (aj_real_t)AJ_B_LASH_ZONE_MIN, (aj_real_t)AJ_B_LASH_ZONE_MAX);
    ok &= aj_in_band(m->lash_filter, (aj_real_t)AJ_B_LASH_FILTER_MIN, (aj_real_t)AJ_B_LASH_FILTER_MAX);
    ok &= aj_in_band(m->lash_learn, (aj_real_t)AJ_B_LASH_LEARN_MIN, (aj_real_t)AJ_B_LASH_LEARN_MAX);
    ok &= aj_in_band(m->lash_side, (aj_real_t)AJ_B_LASH_SIDE_MIN, (aj_real_t)AJ_B_LASH_SIDE_MAX);
    ok &= aj_in_band(m->lash_floor, (aj_real_t)AJ_B_LASH_FLOOR_MIN, (aj_real_t)AJ_B_LASH_FLOOR_MAX);
    ok &= aj_in_band(m->lash_confirm, (aj_real_t)AJ_B_LASH_CONFIRM_MIN, (aj_real_t)AJ_B_LASH_CONFIRM_MAX);
    ok &= aj_in_band(m->lash_timeout, (aj_real_t)AJ_B_LASH_TIMEOUT_MIN, (aj_real_t)AJ_B_LASH_TIMEOUT_MAX);
    if (ok != 0u) {
        ok = ((m->torque_min < m->torque_max) && (m->mass_min < m->mass_max) && (m->gear_min < m->gear_max) &&
              (m->lash_alpha_min <= m->lash_alpha) && (m->lash_alpha <= m->lash_alpha_max) &&
              (m->lash_margin <= (AJ_TWO * (m->lash_alpha_max - m->lash_alpha_min))) &&
              ((m->lash_timeout * m->ts) <= (aj_real_t)AJ_B_LASH_GAP_MAX_S))
                 ? 1u
                 : 0u;
    }
    return ok;
}

/* Every calibration table present and every value of it within its band
 * (so finite: a NaN fails), in v[] order (aj_record.h, generated from the
 * record field table); the records' RAM copy present. */
static uint32_t aj_tables_usable(const aj_map_t *m)
{
    static const aj_real_t aj_point_lo[AJ_POINT_LEN] = AJ_P_LO_INIT;
    static const aj_real_t aj_point_hi[AJ_POINT_LEN] = AJ_P_HI_INIT;
    uint32_t count = m->n_mass * m->n_gear;
    uint32_t in = (m->points != NULL) ? 1u : 0u;
    uint32_t e;
    uint32_t k;
    for (e = 0u; (in != 0u) && (e < AJ_N_TABLES); ++e) {
        const aj_real_t *t = m->tables[e];
        if (t == NULL) {
            in = 0u;
        } else {
            for (k = 0u; k < count; ++k) {
                in &= aj_in_band(t[k], aj_point_lo[e], aj_point_hi[e]);
            }
        }
    }
    return in;
}

static int aj_map_usable(const aj_map_t *m)
{
    /* The version first: another version's map may have another layout, so no
     * other field of it is read; then the scalars (the axes are checked
     * against the map's own mass and gear bands), then the tables (their
     * size follows from the axes). */
    int ok = ((m != NULL) && (m->abi_version == AJ_ABI_VERSION) && (aj_scalars_usable(m) != 0u) &&
              (aj_axis_usable(m->mass_axis, m->n_mass, m->mass_min, m->mass_max) != 0) &&
              (aj_axis_usable(m->gear_axis, m->n_gear, m->gear_min, m->gear_max) != 0))
                 ? 1
                 : 0;
    if (ok != 0) {
        ok = (aj_tables_usable(m) != 0u) ? 1 : 0;
    }
#ifdef AJ_FF_LAW
    if (ok != 0) {
        ok = (aj_ff_law_usable(m) != 0u) ? 1 : 0;
    }
#endif
    return ok;
}

/* The records aj_step interpolates, packed from the tables: value e of point
 * k is tables[e][k], the padding zero. Only for a usable map (the tables and
 * the RAM copy are there). A copy, so every value is the table's exactly. */
static void aj_pack(const aj_map_t *m)
{
    uint32_t count = m->n_mass * m->n_gear;
    uint32_t k;
    uint32_t e;
    for (k = 0u; k < count; ++k) {
        for (e = 0u; e < AJ_POINT_LEN; ++e) {
            m->points[k].v[e] = (e < AJ_N_TABLES) ? m->tables[e][k] : AJ_ZERO;
        }
    }
}

/*
 * Settling is the fault reaction: one sample with an implausible motor speed
 * at the requested point, from d_ff = request. aj_step's fault handling then
 * leaves exactly the safe state xh = F0 d_ff, u(k-1) = 0 at the clipped
 * scheduling point, and init, reset and fault recovery share one code path.
 * The rules of aj_step apply to the arguments: a non-finite request counts as
 * 0 N m, an implausible mass or gear ratio gives the axis' first breakpoint.
 */
void aj_reset(aj_ctx_t *ctx, aj_real_t request, aj_real_t mass, aj_real_t gear)
{
    if ((ctx != NULL) && (ctx->map != NULL)) {
        const aj_map_t *m = ctx->map;
        aj_inputs_t in;
        aj_outputs_t out;
        ctx->d_ff = aj_clip((aj_is_finite(request) != 0u) ? request : AJ_ZERO, m->torque_min, m->torque_max);
        ctx->u_prev = AJ_ZERO;
        ctx->xh[0] = AJ_ZERO;
        ctx->xh[1] = AJ_ZERO;
        ctx->lash_mode = AJ_LASH_UNKNOWN;
        ctx->lash_from = 0;
        ctx->lash_q = AJ_ZERO;
        ctx->lash_n = AJ_ZERO;
        ctx->lash_res = AJ_ZERO;
        ctx->lash_ahat = m->lash_alpha;
        ctx->lash_mhat = m->lash_margin;
        ctx->y_prev = AJ_ZERO;
        ctx->torque_prev = AJ_ZERO;
        ctx->mass = m->mass_axis[0]; /* what an implausible mass or gear falls back to */
        ctx->gear = m->gear_axis[0];
        in.omega_m = AJ_R(2.0f, 2.0) * (aj_real_t)AJ_MAX_MOTOR_SPEED; /* implausible: twice the limit */
        in.omega_w = AJ_ZERO;
        in.request = ctx->d_ff; /* d_ff stays: d - d_ff = 0 */
        in.mass = mass;
        in.gear = gear;
#ifdef AJ_FF_LAW
        /* The law holds d_ff in the settling sample, then restarts there. */
        aj_ff_law_restart(ctx, ctx->d_ff, AJ_FF_SETTLE);
        ctx->law_point = 0u; /* the choice is made at the next sample; set for a defined context */
        ctx->law_class = 0u;
        ctx->law_prev = ctx->d_ff;
        ctx->law_slope = AJ_ONE;
        ctx->law_taps = NULL;
#endif
        aj_step(ctx, &in, &out);
    }
}

/* The map rule of aj_init and aj_set_map with their options: AJ_INIT_OK, AJ_INIT_EINVAL (an unknown
 * option, an unusable map) or AJ_INIT_EUNVERIFIED (verified != 1 without AJ_INIT_ALLOW_UNVERIFIED). */
static int aj_map_accepted(const aj_map_t *map, uint32_t options)
{
    int rc = AJ_INIT_OK;
    if (((options & ~AJ_INIT_ALLOW_UNVERIFIED) != 0u) || (aj_map_usable(map) == 0)) {
        rc = AJ_INIT_EINVAL;
    } else if ((map->verified != 1u) && ((options & AJ_INIT_ALLOW_UNVERIFIED) == 0u)) {
        rc = AJ_INIT_EUNVERIFIED;
    } else {
        /* usable, and verified or allowed not to be */
    }
    return rc;
}

int aj_init(aj_ctx_t *ctx, const aj_map_t *map, uint32_t ctrl, aj_real_t request, aj_real_t mass, aj_real_t gear,
            uint32_t options)
{
    int rc = ((ctx == NULL) || (ctrl > AJ_CTRL_LASH)) ? AJ_INIT_EINVAL : aj_map_accepted(map, options);
    if (rc == AJ_INIT_OK) {
        aj_pack(map);
        ctx->map = map;
        ctx->ctrl = ctrl;
        ctx->mass_idx = 0u;
        ctx->gear_idx = 0u;
        aj_reset(ctx, request, mass, gear);
    }
    return rc;
}

int aj_set_map(aj_ctx_t *ctx, const aj_map_t *map, uint32_t options)
{
    int rc = ((ctx == NULL) || (ctx->map == NULL)) ? AJ_INIT_EINVAL : aj_map_accepted(map, options);
    if (rc == AJ_INIT_OK) {
        const aj_map_t *old = ctx->map;
        aj_pack(map);
        /* The learnt gap is relative to the map's backlash: another backlash
         * calibration starts learning again from its own values. */
        if ((aj_equal(old->lash_alpha, map->lash_alpha) & aj_equal(old->lash_margin, map->lash_margin) &
             aj_equal(old->lash_alpha_min, map->lash_alpha_min) & aj_equal(old->lash_alpha_max, map->lash_alpha_max)) ==
            0u) {
            ctx->lash_ahat = map->lash_alpha;
            ctx->lash_mhat = map->lash_margin;
        }
        ctx->d_ff = aj_clip(ctx->d_ff, map->torque_min, map->torque_max);
        ctx->mass = aj_clip(ctx->mass, map->mass_axis[0], map->mass_axis[map->n_mass - 1u]);
        ctx->gear = aj_clip(ctx->gear, map->gear_axis[0], map->gear_axis[map->n_gear - 1u]);
        ctx->mass_idx = 0u;
        ctx->gear_idx = 0u;
        ctx->map = map;
#ifdef AJ_FF_LAW
        /* The law restarts where d_ff is, on the new map's tables. */
        aj_ff_law_restart(ctx, ctx->d_ff, AJ_FF_CHOOSE);
#endif
    }
    return rc;
}

void aj_step(aj_ctx_t *ctx, const aj_inputs_t *in, aj_outputs_t *out)
{
    const aj_map_t *m = ctx->map;
    uint32_t flags = 0u;
    aj_valid_t v;
    aj_real_t d;
    aj_real_t d_ff;
    aj_real_t u = AJ_ZERO;
    aj_real_t torque;
    aj_real_t mass;
    aj_real_t gear;
    aj_point_t p;

    aj_validate(ctx, in, &v, &flags);
    d = aj_limit_request(m, v.request, &flags);
#ifdef AJ_FF_LAW
    d_ff = (ctx->ctrl == AJ_CTRL_NONE) ? aj_feedforward(ctx, d) : aj_ff_law(ctx, in, &v, d);
#else
    d_ff = aj_feedforward(ctx, d);
#endif
    mass = v.mass; /* copies: the interpolation clips them, the measurement needs the gear unclipped */
    gear = v.gear;
    aj_interpolate(ctx, &mass, &gear, &p, &flags);
    if (ctx->ctrl >= AJ_CTRL_FEEDBACK) {
        aj_real_t y = (in->omega_m / v.gear) - in->omega_w;
        uint32_t gap = 0u;
        if ((ctx->ctrl == AJ_CTRL_LASH) && ((flags & AJ_FLAG_FAULT) == 0u)) {
            uint32_t lash = aj_lash_mode(ctx, &p, d, y);
            gap = lash & 1u;
            if ((lash & 2u) != 0u) {
                d_ff = aj_lash_restart(ctx, &p, d, d_ff);
            }
        }
        out->xh[0] = ctx->xh[0];
        out->xh[1] = ctx->xh[1];
        if (gap != 0u) {
            torque = aj_lash_law(ctx, &p, d, y);
        } else {
            u = aj_control_law(&p, ctx, d_ff);
            torque = aj_saturate(m, d_ff, u, &flags);
        }
        u = torque - d_ff;
        aj_observer(&p, ctx, torque, y);
        /* Kept by every feedback controller (only AJ_CTRL_LASH reads it): one
         * store is cheaper than the test. Finite whenever the inputs are
         * valid; a fault resets it. */
        ctx->y_prev = y;
    } else {
        out->xh[0] = ctx->xh[0];
        out->xh[1] = ctx->xh[1];
        torque = d_ff; /* within the limits: d and the previous d_ff are */
    }
    ctx->d_ff = d_ff;
    ctx->u_prev = u;
    ctx->mass = mass;
    ctx->gear = gear;
    out->torque = torque;
    out->d_ff = d_ff;
    out->u = u;
    out->flags = flags;
    aj_fault_handling(ctx, &p, d, out);
    ctx->torque_prev = out->torque; /* every controller: cheaper than testing for AJ_CTRL_LASH */
#ifdef AJ_FF_LAW
    /* d_ff ended elsewhere than the law put it (a fault's safe state, an
     * AJ_CTRL_LASH hand-over): the law restarts there. */
    if (aj_equal(ctx->d_ff, ctx->law_out) == 0u) {
        aj_ff_law_restart(ctx, ctx->d_ff, AJ_FF_CHOOSE);
    }
#endif
}

/* Sizes and offsets (bytes) of the public structs, checked by the ctypes binding. */
static const uint32_t aj_abi[] = {
    AJ_ABI_VERSION,
    (uint32_t)sizeof(aj_real_t),
    (uint32_t)sizeof(aj_inputs_t),
    (uint32_t)offsetof(aj_inputs_t, omega_m),
    (uint32_t)offsetof(aj_inputs_t, omega_w),
    (uint32_t)offsetof(aj_inputs_t, request),
    (uint32_t)offsetof(aj_inputs_t, mass),
    (uint32_t)offsetof(aj_inputs_t, gear),
    (uint32_t)sizeof(aj_outputs_t),
    (uint32_t)offsetof(aj_outputs_t, torque),
    (uint32_t)offsetof(aj_outputs_t, d_ff),
    (uint32_t)offsetof(aj_outputs_t, u),
    (uint32_t)offsetof(aj_outputs_t, xh),
    (uint32_t)offsetof(aj_outputs_t, flags),
    (uint32_t)sizeof(aj_ctx_t),
    (uint32_t)offsetof(aj_ctx_t, map),
    (uint32_t)offsetof(aj_ctx_t, ctrl),
    (uint32_t)offsetof(aj_ctx_t, d_ff),
    (uint32_t)offsetof(aj_ctx_t, u_prev),
    (uint32_t)offsetof(aj_ctx_t, xh),
    (uint32_t)offsetof(aj_ctx_t, mass),
    (uint32_t)offsetof(aj_ctx_t, gear),
    (uint32_t)offsetof(aj_ctx_t, mass_idx),
    (uint32_t)offsetof(aj_ctx_t, gear_idx),
    (uint32_t)offsetof(aj_ctx_t, lash_mode),
    (uint32_t)offsetof(aj_ctx_t, lash_from),
    (uint32_t)offsetof(aj_ctx_t, lash_q),
    (uint32_t)offsetof(aj_ctx_t, lash_n),
    (uint32_t)offsetof(aj_ctx_t, lash_res),
    (uint32_t)offsetof(aj_ctx_t, lash_ahat),
    (uint32_t)offsetof(aj_ctx_t, lash_mhat),
    (uint32_t)offsetof(aj_ctx_t, y_prev),
    (uint32_t)offsetof(aj_ctx_t, torque_prev),
#ifdef AJ_FF_LAW
    (uint32_t)offsetof(aj_ctx_t, law_r),
    (uint32_t)offsetof(aj_ctx_t, law_hist),
    (uint32_t)offsetof(aj_ctx_t, law_choose),
    (uint32_t)offsetof(aj_map_t, ff_law),
#endif
    (uint32_t)sizeof(aj_map_t),
    (uint32_t)offsetof(aj_map_t, n_mass),
    (uint32_t)offsetof(aj_map_t, mass_axis),
    (uint32_t)offsetof(aj_map_t, tables),
    (uint32_t)offsetof(aj_map_t, points),
    (uint32_t)AJ_N_TABLES,
    (uint32_t)sizeof(aj_point_t),
    (uint32_t)offsetof(aj_map_t, ts),
    (uint32_t)offsetof(aj_map_t, d_min),
    (uint32_t)offsetof(aj_map_t, mass_min),
    (uint32_t)offsetof(aj_map_t, gear_max),
    (uint32_t)offsetof(aj_map_t, lash_detect),
    (uint32_t)offsetof(aj_map_t, lash_timeout),
    (uint32_t)offsetof(aj_map_t, verified),
};

uint32_t aj_abi_count(void)
{
    return (uint32_t)(sizeof(aj_abi) / sizeof(aj_abi[0]));
}

uint32_t aj_abi_info(uint32_t k)
{
    return (k < aj_abi_count()) ? aj_abi[k] : 0u;
}
