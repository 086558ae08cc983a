/*
 * aj_stress.c - sanitizer stress driver of the ECU loop (test code).
 *
 * Built with aj_loop.c and a generated map under
 * -fsanitize=address,undefined,float-divide-by-zero,float-cast-overflow
 * -fno-sanitize-recover=all (tests/test_c_sanitizers.py; docs/safety.md, "Sanitizers and fuzzing"). Runs `steps` random samples from a seeded splitmix64
 * generator: a realistic drive (request steps and ramps, wheel speed random
 * walk, motor speed = gear x wheel speed, mass and gear per segment, some
 * gear shifts) with special values on every input (0, -0, denormals, the
 * smallest normal, +-1e-20, +-1e30, +-FLT_MAX, NaN, +-Inf, negative values,
 * each limit and its neighbours one ulp inside and outside, raw random bit
 * patterns), alone and in bursts of 1..50 samples; aj_reset and aj_init with
 * special arguments, invalid controllers and options, corrupted maps, NULL
 * contexts; both maps, all controllers. After every operation the invariants
 * of aj_invariants.h are checked.
 *
 * Usage: aj_stress [steps [seed [sabotage]]]   (defaults 1000000 1 0)
 * Prints one summary line; exit status 1 on any violation, 2 on bad usage.
 */
#include <float.h>
#include <stdio.h>
#include <stdlib.h>

#include "aj_harness.h"

#ifdef AJ_REAL_IS_DOUBLE
#define AJ_PRECISION "double"
#define AJ_NEXT(x, y) nextafter((x), (y))
#define AJ_BIG DBL_MAX
#define AJ_TINY DBL_MIN
#define AJ_DENORM_MIN 4.9406564584124654e-324
#define AJ_DENORM 1e-310
typedef uint64_t aj_bits_t;
#else
#define AJ_PRECISION "float"
#define AJ_NEXT(x, y) nextafterf((x), (y))
#define AJ_BIG FLT_MAX
#define AJ_TINY FLT_MIN
#define AJ_DENORM_MIN 1.40129846e-45f
#define AJ_DENORM 1e-40f
typedef uint32_t aj_bits_t;
#endif

#define N_FIELDS 5u
#define MAX_SPECIALS 96u
#define MAX_REPORTS 10u

static uint64_t rng_state;

/* splitmix64 (Steele, Lea, Flood 2014): deterministic, seedable, no libc state. */
static uint64_t rng_next(void)
{
    uint64_t z = (rng_state += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

/* Uniform in [0, n). */
static uint32_t rng_below(uint32_t n)
{
    return (uint32_t)(rng_next() % n);
}

/* Uniform in [0, 1). */
static double rng_unit(void)
{
    return (double)(rng_next() >> 11) * (1.0 / 9007199254740992.0);
}

/* True with probability 1/n. */
static int rng_one_in(uint32_t n)
{
    return (rng_below(n) == 0u) ? 1 : 0;
}

/* x in the real type, saturated (a double beyond FLT_MAX has no float). */
static aj_real_t to_real(double x)
{
    double y = x;
    if (y > (double)AJ_BIG) {
        y = (double)AJ_BIG;
    } else if (y < -(double)AJ_BIG) {
        y = -(double)AJ_BIG;
    } else {
        /* representable, or NaN */
    }
    return (aj_real_t)y;
}

static aj_real_t rng_uniform(double lo, double hi)
{
    return to_real(lo + ((hi - lo) * rng_unit()));
}

/* Any value of the real type, NaNs and infinities included. */
static aj_real_t rng_bits(void)
{
    aj_bits_t b = (aj_bits_t)rng_next();
    aj_real_t x;
    memcpy(&x, &b, sizeof x);
    return x;
}

typedef struct value_set {
    aj_real_t v[MAX_SPECIALS];
    uint32_t n;
} value_set_t;

static void set_add(value_set_t *s, aj_real_t x)
{
    if (s->n < MAX_SPECIALS) {
        s->v[s->n++] = x;
    }
}

/* x and its neighbours one ulp below and above. */
static void set_add_around(value_set_t *s, aj_real_t x)
{
    set_add(s, x);
    set_add(s, AJ_NEXT(x, (aj_real_t)-INFINITY));
    set_add(s, AJ_NEXT(x, (aj_real_t)INFINITY));
}

static aj_real_t set_pick(const value_set_t *s)
{
    return s->v[rng_below(s->n)];
}

/* Special values common to every input. */
static value_set_t generic;
/* Per input (omega_m, omega_w, request, mass, gear): its limits and their
 * neighbours, for the map in use. */
static value_set_t limits[N_FIELDS];

static void build_generic(void)
{
    const aj_real_t s[] = {
        (aj_real_t)0,       -(aj_real_t)0,      (aj_real_t)AJ_DENORM_MIN, -(aj_real_t)AJ_DENORM_MIN,
        (aj_real_t)AJ_DENORM, -(aj_real_t)AJ_DENORM, (aj_real_t)AJ_TINY,   -(aj_real_t)AJ_TINY,
        (aj_real_t)1e-20,   (aj_real_t)-1e-20,  (aj_real_t)1e30,          (aj_real_t)-1e30,
        (aj_real_t)FLT_MAX, (aj_real_t)-FLT_MAX, (aj_real_t)AJ_BIG,       (aj_real_t)-AJ_BIG,
        (aj_real_t)NAN,     -(aj_real_t)NAN,    (aj_real_t)INFINITY,      (aj_real_t)-INFINITY,
        (aj_real_t)-1,      (aj_real_t)1,       (aj_real_t)-8.658,        (aj_real_t)-1800,
        (aj_real_t)1e-3,    (aj_real_t)-250,    (aj_real_t)250,
#ifdef AJ_REAL_IS_DOUBLE
        1e39,               -1e39, /* beyond FLT_MAX */
#endif
    };
    uint32_t k;
    generic.n = 0u;
    for (k = 0u; k < (uint32_t)(sizeof s / sizeof s[0]); ++k) {
        set_add(&generic, s[k]);
    }
}

static void build_limits(const aj_map_t *m)
{
    uint32_t f;
    for (f = 0u; f < N_FIELDS; ++f) {
        limits[f].n = 0u;
    }
    set_add_around(&limits[0], (aj_real_t)AJ_MAX_MOTOR_SPEED);
    set_add_around(&limits[0], -(aj_real_t)AJ_MAX_MOTOR_SPEED);
    set_add_around(&limits[1], (aj_real_t)AJ_MAX_WHEEL_SPEED);
    set_add_around(&limits[1], -(aj_real_t)AJ_MAX_WHEEL_SPEED);
    set_add_around(&limits[2], m->torque_min);
    set_add_around(&limits[2], m->torque_max);
    set_add_around(&limits[3], m->mass_min);
    set_add_around(&limits[3], m->mass_max);
    set_add_around(&limits[3], m->mass_axis[0]);
    set_add_around(&limits[3], m->mass_axis[m->n_mass - 1u]);
    set_add_around(&limits[4], m->gear_min);
    set_add_around(&limits[4], m->gear_max);
    set_add_around(&limits[4], m->gear_axis[0]);
    set_add_around(&limits[4], m->gear_axis[m->n_gear - 1u]);
}

/* A special value for input f: generic, a limit of f, or random bits. */
static aj_real_t special(uint32_t f)
{
    uint32_t r = rng_below(8u);
    aj_real_t x;
    if (r < 4u) {
        x = set_pick(&generic);
    } else if (r < 7u) {
        x = set_pick(&limits[f % N_FIELDS]);
    } else {
        x = rng_bits();
    }
    return x;
}

/* An init/reset argument: request, mass or gear (f = 2, 3, 4). */
static aj_real_t arg_value(uint32_t f, const aj_map_t *m)
{
    aj_real_t x;
    if (rng_one_in(3u)) {
        x = special(f);
    } else if (f == 2u) {
        x = rng_uniform(-300.0, 300.0);
    } else if (f == 3u) {
        x = rng_uniform((double)m->mass_min - 200.0, (double)m->mass_max + 200.0);
    } else {
        x = rng_uniform((double)m->gear_min - 1.0, (double)m->gear_max + 1.0);
    }
    return x;
}

/* The clean drive: what a vehicle's sensors would send. */
typedef struct drive {
    double request, target, ramp; /* N m, N m, N m per sample */
    double omega_w;               /* rad/s */
    double mass, gear;            /* kg, - */
} drive_t;

static void drive_segment(drive_t *d, const aj_map_t *m)
{
    uint32_t r = rng_below(20u);
    double lo = (double)m->mass_axis[0], hi = (double)m->mass_axis[m->n_mass - 1u];
    if (r < 16u) {
        d->mass = lo + ((hi - lo) * rng_unit());
    } else if (r < 19u) { /* plausible, off the grid: clipped */
        d->mass = rng_one_in(2u) ? ((double)m->mass_min + ((lo - (double)m->mass_min) * rng_unit()))
                                 : (hi + (((double)m->mass_max - hi) * rng_unit()));
    } else {
        d->mass = (double)m->mass_axis[rng_below(m->n_mass)]; /* exactly a breakpoint */
    }
    lo = (double)m->gear_axis[0];
    hi = (double)m->gear_axis[m->n_gear - 1u];
    r = rng_below(20u);
    if (r < 12u) {
        d->gear = (double)m->gear_axis[rng_below(m->n_gear)];
    } else if (r < 18u) {
        d->gear = lo + ((hi - lo) * rng_unit());
    } else {
        d->gear = (double)m->gear_min + (((double)m->gear_max - (double)m->gear_min) * rng_unit());
    }
}

static void drive_sample(drive_t *d, const aj_map_t *m, aj_real_t x[N_FIELDS])
{
    double w_max = (d->gear > 1.0) ? (2950.0 / d->gear) : 2950.0; /* a corrupted axis may hold 0 */
    if (rng_one_in(300u)) { /* a new request: a step (sometimes beyond the limits) or a ramp */
        d->target = -300.0 + (600.0 * rng_unit());
        d->ramp = rng_one_in(2u) ? 1e9 : (0.2 + (5.0 * rng_unit()));
    }
    if (rng_one_in(5000u)) { /* a gear shift */
        d->gear = (double)m->gear_axis[rng_below(m->n_gear)];
    }
    if (d->request < d->target) {
        d->request = (d->target - d->request < d->ramp) ? d->target : (d->request + d->ramp);
    } else {
        d->request = (d->request - d->target < d->ramp) ? d->target : (d->request - d->ramp);
    }
    d->omega_w += 0.02 * d->request / 250.0 + (0.05 * (rng_unit() - 0.5));
    if (d->omega_w > w_max) {
        d->omega_w = w_max;
    } else if (d->omega_w < -40.0) {
        d->omega_w = -40.0;
    } else {
        /* driving */
    }
    x[0] = to_real((d->gear * d->omega_w) + (0.5 * (rng_unit() - 0.5)));
    x[1] = to_real(d->omega_w);
    x[2] = to_real(d->request);
    x[3] = to_real(d->mass);
    x[4] = to_real(d->gear);
}

typedef struct counts {
    uint64_t steps, per_mode[5], lash_gap, faults, state_resets, saturated;
    uint64_t inits, refused, resets, corrupt_inits, corrupt_accepted, corrupt_steps, null_calls;
    uint64_t violations, per_class[AJ_INV_N_CLASSES];
} counts_t;

static aj_harness_t h;
static counts_t cnt;

static void report(uint64_t step, const char *op, uint32_t v, const aj_inputs_t *in, const aj_outputs_t *out)
{
    uint32_t k;
    cnt.violations++;
    for (k = 0u; k < AJ_INV_N_CLASSES; ++k) {
        if ((v & (1u << k)) != 0u) {
            cnt.per_class[k]++;
        }
    }
    if (cnt.violations <= MAX_REPORTS) {
        fprintf(stderr, "violation at step %llu (%s, ctrl %u, map %s): 0x%03x", (unsigned long long)step, op,
                (unsigned)h.ctrl, h.strict ? (h.map == &AJ_HARNESS_LQR ? "lqr" : "empc") : "corrupted",
                (unsigned)v);
        if (in != NULL) {
            fprintf(stderr, " in %a %a %a %a %a", (double)in->omega_m, (double)in->omega_w, (double)in->request,
                    (double)in->mass, (double)in->gear);
        }
        if (out != NULL) {
            fprintf(stderr, " out %a %a %a %a %a flags 0x%02x", (double)out->torque, (double)out->d_ff,
                    (double)out->u, (double)out->xh[0], (double)out->xh[1], (unsigned)out->flags);
        }
        fputc('\n', stderr);
    }
}

static uint32_t random_ctrl(void)
{
    static const uint32_t invalid[] = {4u, 5u, 0x80000000u, 0xFFFFFFFFu};
    return rng_one_in(10u) ? invalid[rng_below(4u)] : rng_below(4u);
}

static uint32_t random_options(void)
{
    static const uint32_t options[] = {AJ_INIT_ALLOW_UNVERIFIED, 2u, 0x80000000u, 0xFFFFFFFFu};
    return rng_one_in(10u) ? options[rng_below(4u)] : 0u;
}

/* A random init: mostly a shipped map, sometimes a corrupted one. */
static void random_init(uint64_t step, drive_t *d)
{
    uint32_t which = rng_below(2u);
    const aj_map_t *m = aj_h_map(which);
    uint32_t ctrl = random_ctrl(), options = random_options();
    aj_real_t r = arg_value(2u, m), ms = arg_value(3u, m), g = arg_value(4u, m);
    uint32_t v;
    if (rng_one_in(8u)) {
        uint32_t field = rng_below(AJ_H_N_FIELDS), index = rng_below(4096u);
        aj_real_t value = rng_one_in(4u) ? rng_uniform(-10.0, 5000.0) : special(rng_below(N_FIELDS));
        cnt.corrupt_inits++;
        v = aj_h_init_corrupt(&h, which, field, index, value, ctrl, options, r, ms, g);
        cnt.corrupt_accepted += (h.last_rc == AJ_INIT_OK) ? 1u : 0u;
    } else {
        cnt.inits++;
        v = aj_h_init(&h, which, ctrl, options, r, ms, g);
    }
    cnt.refused += (h.last_rc != AJ_INIT_OK) ? 1u : 0u;
    if (v != 0u) {
        report(step, "init", v, NULL, NULL);
    }
    if (h.last_rc == AJ_INIT_OK) {
        build_limits(h.map);
        drive_segment(d, h.map);
        d->request = (double)h.ctx.d_ff;
        d->target = d->request;
        d->ramp = 1.0;
        d->omega_w = 10.0;
    }
}

int main(int argc, char **argv)
{
    uint64_t steps = 1000000u, seed = 1u, k;
    drive_t d;
    aj_inputs_t in;
    aj_outputs_t out;
    uint32_t burst_left = 0u, burst_field = 0u, burst_fixed = 0u;
    aj_real_t burst_value = (aj_real_t)0;
    char *end = NULL;
    if (argc > 4) {
        fprintf(stderr, "usage: aj_stress [steps [seed [sabotage]]]\n");
        return 2;
    }
    if (argc > 1) {
        steps = strtoull(argv[1], &end, 10);
    }
    if (argc > 2) {
        seed = strtoull(argv[2], &end, 10);
    }
    if (argc > 3) {
        h.sabotage = (uint32_t)strtoul(argv[3], &end, 10);
    }
    rng_state = seed;
    build_generic();
    memset(&d, 0, sizeof d);
    /* A first run on the eMPC map, settled at 0 N m. */
    if (aj_h_init(&h, AJ_H_EMPC, AJ_CTRL_FEEDBACK, 0u, (aj_real_t)0, (aj_real_t)1800, (aj_real_t)8.658) != 0u) {
        report(0u, "init", AJ_INV_INIT, NULL, NULL);
    }
    cnt.inits++;
    build_limits(h.map);
    drive_segment(&d, h.map);
    d.ramp = 1.0;
    d.omega_w = 10.0;
    for (k = 0u; k < steps; ++k) {
        aj_real_t x[N_FIELDS];
        uint32_t f, v, mode;
        if (rng_one_in(2000u)) {
            random_init(k, &d);
        }
        if (rng_one_in(1000u)) {
            const aj_map_t *m = h.map;
            int null_ctx = rng_one_in(10u);
            /* One argument after the other: the order of evaluation of
             * function arguments is unspecified (gcc and clang differ). */
            aj_real_t r = arg_value(2u, m);
            aj_real_t ms = arg_value(3u, m);
            aj_real_t g = arg_value(4u, m);
            v = aj_h_reset(&h, null_ctx, r, ms, g);
            if (null_ctx) {
                cnt.null_calls++;
            } else {
                cnt.resets++;
            }
            if (v != 0u) {
                report(k, "reset", v, NULL, NULL);
            }
        }
        drive_sample(&d, h.map, x);
        if ((burst_left == 0u) && rng_one_in(400u)) {
            burst_left = 1u + rng_below(50u);
            burst_field = rng_below(N_FIELDS + 1u); /* N_FIELDS: every input at once */
            burst_fixed = (uint32_t)rng_one_in(2u);
            burst_value = special(burst_field);
        }
        if (burst_left > 0u) {
            for (f = 0u; f < N_FIELDS; ++f) {
                if ((burst_field == f) || (burst_field == N_FIELDS)) {
                    x[f] = (burst_fixed != 0u) ? burst_value : special(f);
                }
            }
            burst_left--;
        } else {
            for (f = 0u; f < N_FIELDS; ++f) {
                if (rng_one_in(100u)) {
                    x[f] = special(f);
                }
            }
        }
        in.omega_m = x[0];
        in.omega_w = x[1];
        in.request = x[2];
        in.mass = x[3];
        in.gear = x[4];
        v = aj_h_step(&h, &in, &out);
        cnt.steps++;
        mode = (h.ctrl == AJ_CTRL_FEEDBACK) ? (2u + h.kind) : ((h.ctrl == AJ_CTRL_LASH) ? 4u : h.ctrl);
        cnt.per_mode[mode]++;
        cnt.lash_gap += ((h.ctrl == AJ_CTRL_LASH) && (h.ctx.lash_mode == 0)) ? 1u : 0u;
        if (!h.strict) {
            cnt.corrupt_steps++;
        }
        cnt.faults += ((out.flags & AJ_FLAG_FAULT) != 0u) ? 1u : 0u;
        cnt.state_resets += ((out.flags & AJ_FLAG_STATE_RESET) != 0u) ? 1u : 0u;
        cnt.saturated += ((out.flags & AJ_FLAG_SATURATED) != 0u) ? 1u : 0u;
        if (v != 0u) {
            report(k, "step", v, &in, &out);
        }
    }
    printf("aj_stress %s: steps=%llu seed=%llu violations=%llu", AJ_PRECISION, (unsigned long long)cnt.steps,
           (unsigned long long)seed, (unsigned long long)cnt.violations);
    for (k = 0u; k < AJ_INV_N_CLASSES; ++k) {
        printf(" %s=%llu", aj_inv_names[k], (unsigned long long)cnt.per_class[k]);
    }
    printf(" none=%llu ff=%llu empc=%llu lqr=%llu lash=%llu lash_gap=%llu faults=%llu saturated=%llu state_resets=%llu inits=%llu"
           " refused=%llu resets=%llu corrupt_inits=%llu corrupt_accepted=%llu corrupt_steps=%llu"
           " null_calls=%llu\n",
           (unsigned long long)cnt.per_mode[0], (unsigned long long)cnt.per_mode[1],
           (unsigned long long)cnt.per_mode[2], (unsigned long long)cnt.per_mode[3],
           (unsigned long long)cnt.per_mode[4], (unsigned long long)cnt.lash_gap, (unsigned long long)cnt.faults, (unsigned long long)cnt.saturated,
           (unsigned long long)cnt.state_resets, (unsigned long long)cnt.inits, (unsigned long long)cnt.refused,
           (unsigned long long)cnt.resets, (unsigned long long)cnt.corrupt_inits,
           (unsigned long long)cnt.corrupt_accepted, (unsigned long long)cnt.corrupt_steps,
           (unsigned long long)cnt.null_calls);
    return (cnt.violations == 0u) ? 0 : 1;
}
