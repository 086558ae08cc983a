/*
 * aj_loop.c - anti-jerk ECU loop; see aj_loop.h.
 *
 * Per sample (the Python reference firmware_sim/spec_loop.py does the same,
 * operation for operation, so the double build agrees to rounding):
 *  1. validate inputs (finite, speeds plausible) -> AJ_FLAG_FAULT;
 *  2. clip request to the motor limits, mass and gear to the axes; prelookup
 *     (index + fraction: the previous index if still right, else a binary
 *     search) and bilinear interpolation of one packed record per point;
 *  3. rate limiter (thesis Eq. 21): |rate| = K_ff sqrt(max(|d|, d_min));
 *  4. r = F0 d_ff, y = omega_m / i - omega_w;
 *  5. u = K (r - xh) + (1 + gamma) u(k-1);
 *  6. T = d_ff + u saturated; anti-windup u(k-1) := T - d_ff;
 *  7. observer, predictor form (Eq. 45): xh+ = A xh + B T + L (y - xh_2).
 */
#include "aj_loop.h"

#include <math.h>

#ifdef AJ_REAL_IS_DOUBLE
#define AJ_SQRT(x) sqrt(x)
#define AJ_FABS(x) fabs(x)
#else
#define AJ_SQRT(x) sqrtf(x)
#define AJ_FABS(x) fabsf(x)
#endif

/* The hot helpers must be inlined into aj_step (about 40 instructions a step
 * on x86-64); GCC and Clang are told so, other compilers get plain inline. */
#if defined(__GNUC__)
#define AJ_INLINE __inline__ __attribute__((always_inline))
#else
#define AJ_INLINE inline
#endif

#define AJ_ZERO AJ_R(0.0f, 0.0)
#define AJ_ONE AJ_R(1.0f, 1.0)

static inline int aj_is_finite(aj_real_t x)
{
    /* x - x is 0 for finite x and NaN for NaN or +/-Inf; avoids isfinite(),
     * which some embedded libms lack, and compares without == on floats. */
    aj_real_t d = x - x;
    return (d <= AJ_ZERO) && (d >= AJ_ZERO);
}

static inline aj_real_t aj_clip(aj_real_t x, aj_real_t lo, aj_real_t hi)
{
    return x < lo ? lo : (x > hi ? hi : x);
}

/*
 * Prelookup: index j in [0, n-2] with axis[j] <= x < axis[j+1], and the
 * fraction f in [0, 1], of *x on a strictly increasing axis. Outside the
 * axis *x is clipped to its end and clip_flag set in *flags. *hint is the
 * previous sample's index: scheduling inputs move slowly, so it is usually
 * still right; otherwise a binary search. Either way the result is the
 * unique bracketing index.
 */
static AJ_INLINE uint32_t aj_prelookup(const aj_real_t *axis, uint32_t n, uint32_t *hint, aj_real_t *x, aj_real_t *f,
                                    uint32_t *flags, uint32_t clip_flag)
{
    uint32_t lo = *hint;
    if (!(*x > axis[0])) {
        if (*x < axis[0]) {
            *flags |= clip_flag;
            *x = axis[0];
        }
        *f = AJ_ZERO;
        *hint = 0u;
        return 0u;
    }
    if (!(*x < axis[n - 1u])) {
        if (*x > axis[n - 1u]) {
            *flags |= clip_flag;
            *x = axis[n - 1u];
        }
        *f = AJ_ONE;
        *hint = n - 2u;
        return n - 2u;
    }
    if (axis[lo] > *x || axis[lo + 1u] <= *x) { /* aj_init keeps *hint within [0, n-2] */
        uint32_t hi = n - 1u;
        lo = 0u;
        while (hi - lo > 1u) {
            uint32_t mid = lo + (hi - lo) / 2u;
            if (axis[mid] <= *x) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
    }
    *f = (*x - axis[lo]) / (axis[lo + 1u] - axis[lo]);
    *hint = lo;
    return lo;
}

/* dst = (w00 p00 + w10 p10) + (w01 p01 + w11 p11), value by value over a
 * record: a fixed trip count with restrict pointers, which compilers vectorise. */
static AJ_INLINE void aj_blend(const aj_real_t *restrict p00, const aj_real_t *restrict p10,
                               const aj_real_t *restrict p01, const aj_real_t *restrict p11, aj_real_t w00,
                               aj_real_t w10, aj_real_t w01, aj_real_t w11, aj_real_t *restrict dst)
{
    uint32_t e;
    for (e = 0u; e < AJ_POINT_LEN; ++e) {
        dst[e] = (w00 * p00[e] + w10 * p10[e]) + (w01 * p01[e] + w11 * p11[e]);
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
    const aj_real_t *c00 = m->points[(size_t)jm * m->n_gear + jg].v;
    const aj_real_t *c10 = c00 + (size_t)m->n_gear * AJ_POINT_LEN;
    aj_blend(c00, c10, c00 + AJ_POINT_LEN, c10 + AJ_POINT_LEN, (AJ_ONE - fm) * (AJ_ONE - fg), fm * (AJ_ONE - fg),
             (AJ_ONE - fm) * fg, fm * fg, p->v);
}

static void aj_settle(aj_ctx_t *ctx, aj_real_t d_ff)
{
    aj_point_t p;
    uint32_t ignored = 0u;
    aj_interpolate(ctx, &ctx->mass, &ctx->gear, &p, &ignored);
    ctx->d_ff = d_ff;
    ctx->u_prev = AJ_ZERO;
    ctx->xh[0] = p.v[AJ_P_F0] * d_ff;
    ctx->xh[1] = p.v[AJ_P_F0 + 1u] * d_ff;
}

static int aj_map_usable(const aj_map_t *m)
{
    /* The version first: another version's map may have another layout, so no
     * other field of it is read. */
    return m != NULL && m->abi_version == AJ_ABI_VERSION && m->n_mass >= 2u && m->n_gear >= 2u && m->mass_axis != NULL && m->gear_axis != NULL &&
           m->points != NULL && m->torque_min < m->torque_max;
}

void aj_reset(aj_ctx_t *ctx, aj_real_t request, aj_real_t mass, aj_real_t gear)
{
    const aj_map_t *m = ctx->map;
    ctx->mass = aj_is_finite(mass) ? mass : m->mass_axis[0]; /* clipped by aj_settle */
    ctx->gear = aj_is_finite(gear) ? gear : m->gear_axis[0];
    aj_settle(ctx, aj_is_finite(request) ? aj_clip(request, m->torque_min, m->torque_max) : AJ_ZERO);
}

int aj_init(aj_ctx_t *ctx, const aj_map_t *map, uint32_t ctrl, aj_real_t request, aj_real_t mass, aj_real_t gear)
{
    if (ctx == NULL || !aj_map_usable(map) || ctrl > AJ_CTRL_FEEDBACK) {
        return -1;
    }
    ctx->map = map;
    ctx->ctrl = ctrl;
    ctx->mass_idx = 0u;
    ctx->gear_idx = 0u;
    aj_reset(ctx, request, mass, gear);
    return 0;
}

void aj_step(aj_ctx_t *ctx, const aj_inputs_t *in, aj_outputs_t *out)
{
    const aj_map_t *m = ctx->map;
    uint32_t flags = 0u;
    int feedback = ctx->ctrl == AJ_CTRL_FEEDBACK;
    int fault;
    /* Range checks are false for NaN, so they reject non-finite speeds too. */
    int speeds_ok = AJ_FABS(in->omega_m) <= (aj_real_t)AJ_MAX_MOTOR_SPEED &&
                    AJ_FABS(in->omega_w) <= (aj_real_t)AJ_MAX_WHEEL_SPEED;
    /* One test for the common case: x - x is NaN for NaN and +/-Inf, so the
     * sum is finite only when every input is; single checks only on a fault. */
    int all_finite = aj_is_finite((in->request - in->request) + (in->mass - in->mass) + (in->gear - in->gear));
    int mass_ok = all_finite || aj_is_finite(in->mass);
    int gear_ok = all_finite || aj_is_finite(in->gear);
    int request_ok = all_finite || aj_is_finite(in->request);
    aj_real_t mass;
    aj_real_t gear;
    aj_real_t d;
    aj_real_t d_ff;
    aj_real_t u = AJ_ZERO;
    aj_real_t total;
    aj_real_t torque;
    aj_point_t p;

    fault = !(speeds_ok && request_ok && mass_ok && gear_ok);
    if (fault) {
        flags |= AJ_FLAG_FAULT;
    }

    /* Scheduling: the last valid point while an input is faulty (clipped in aj_interpolate). */
    mass = mass_ok ? in->mass : ctx->mass;
    gear = gear_ok ? in->gear : ctx->gear;

    /* Request: clipped to what the motor can give; a faulty one holds d_ff. */
    d = request_ok ? in->request : ctx->d_ff;
    if (d < m->torque_min || d > m->torque_max) {
        flags |= AJ_FLAG_REQUEST_CLIPPED;
    }
    d = aj_clip(d, m->torque_min, m->torque_max);

    /* Feedforward rate limiter (Eq. 21). */
    if (ctx->ctrl == AJ_CTRL_NONE) {
        d_ff = d;
    } else {
        aj_real_t mag = AJ_FABS(d);
        aj_real_t step_max = m->K_ff * AJ_SQRT(mag > m->d_min ? mag : m->d_min) * m->ts;
        d_ff = ctx->d_ff + aj_clip(d - ctx->d_ff, -step_max, step_max);
    }

    aj_interpolate(ctx, &mass, &gear, &p, &flags);
    out->xh[0] = ctx->xh[0];
    out->xh[1] = ctx->xh[1];
    if (feedback && !fault) {
        const aj_real_t *v = p.v;
        aj_real_t e0 = v[AJ_P_F0] * d_ff - ctx->xh[0];
        aj_real_t e1 = v[AJ_P_F0 + 1u] * d_ff - ctx->xh[1];
        u = (v[AJ_P_K] * e0 + v[AJ_P_K + 1u] * e1) + (AJ_ONE + v[AJ_P_GAMMA]) * ctx->u_prev;
    }
    total = d_ff + u;
    if (feedback && (total < m->torque_min || total > m->torque_max)) {
        flags |= AJ_FLAG_SATURATED;
    }
    torque = aj_clip(total, m->torque_min, m->torque_max);
    u = torque - d_ff; /* anti-windup: what was actually applied */

    if (feedback) {
        const aj_real_t *v = p.v;
        if (fault) {
            ctx->xh[0] = v[AJ_P_F0] * d_ff;
            ctx->xh[1] = v[AJ_P_F0 + 1u] * d_ff;
            ctx->u_prev = AJ_ZERO;
        } else {
            aj_real_t y = in->omega_m / in->gear - in->omega_w;
            aj_real_t innov = y - ctx->xh[1];
            aj_real_t x0 = (v[AJ_P_A] * ctx->xh[0] + v[AJ_P_A + 1u] * ctx->xh[1]) + v[AJ_P_B] * torque +
                           v[AJ_P_L] * innov;
            aj_real_t x1 = (v[AJ_P_A + 2u] * ctx->xh[0] + v[AJ_P_A + 3u] * ctx->xh[1]) + v[AJ_P_B + 1u] * torque +
                           v[AJ_P_L + 1u] * innov;
            ctx->xh[0] = x0;
            ctx->xh[1] = x1;
            ctx->u_prev = u;
        }
    } else {
        ctx->u_prev = fault ? AJ_ZERO : u;
    }
    ctx->d_ff = d_ff;
    ctx->mass = mass; /* a faulty input already fell back to the previous value */
    ctx->gear = gear;

    out->torque = torque;
    out->d_ff = d_ff;
    out->u = u;
    out->flags = flags;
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
    (uint32_t)sizeof(aj_map_t),
    (uint32_t)offsetof(aj_map_t, n_mass),
    (uint32_t)offsetof(aj_map_t, mass_axis),
    (uint32_t)offsetof(aj_map_t, points),
    (uint32_t)sizeof(aj_point_t),
    (uint32_t)offsetof(aj_map_t, ts),
    (uint32_t)offsetof(aj_map_t, d_min),
    (uint32_t)offsetof(aj_map_t, verified),
};

uint32_t aj_abi_count(void)
{
    return (uint32_t)(sizeof(aj_abi) / sizeof(aj_abi[0]));
}

uint32_t aj_abi_info(uint32_t k)
{
    return k < aj_abi_count() ? aj_abi[k] : 0u;
}
