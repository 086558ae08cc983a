/*
 * aj_fuzz.c - libFuzzer harness of the ECU loop (test code).
 *
 * clang -fsanitize=fuzzer,address,undefined,float-divide-by-zero,float-cast-overflow
 * -fno-sanitize-recover=all, with aj_loop.c and a generated map
 * (tests/test_c_sanitizers.py; docs/safety.md, "Sanitizers and fuzzing").
 *
 * An input is a program. It starts with a settled aj_init (first byte: map
 * bit 0, controller (byte >> 1) % 3), then one operation per opcode byte
 * (opcode % 8), each reading its arguments from the following bytes:
 *   0-2  step, the five inputs as raw bit patterns of aj_real_t (every value
 *        class: NaN payloads, infinities, denormals, ...);
 *   3    step with five bytes scaled to values around every limit;
 *   4    repeat the last step's inputs (byte) times;
 *   5    aj_reset, request, mass, gear as raw bit patterns;
 *   6    aj_init: map byte, controller byte, options byte, request, mass,
 *        gear raw; map bit 1 corrupts one field (field byte, index byte,
 *        value raw) of a copy of the map first;
 *   7    aj_reset(NULL, ...) and aj_init(NULL, ...) with raw arguments.
 * Each operation is checked by aj_invariants.h; a violation prints the
 * classes and calls abort(), which libFuzzer reports as a crash.
 * AJ_FUZZ_SABOTAGE=<n> in the environment enables the harness sabotage n
 * (aj_harness.h) to show that a violation is found.
 */
#include <stdio.h>
#include <stdlib.h>

#include "aj_harness.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

typedef struct reader {
    const uint8_t *p;
    size_t n;
} reader_t;

static int read_u8(reader_t *r, uint8_t *b)
{
    if (r->n < 1u) {
        return 0;
    }
    *b = *r->p;
    r->p++;
    r->n--;
    return 1;
}

static int read_real(reader_t *r, aj_real_t *x)
{
    if (r->n < sizeof *x) {
        return 0;
    }
    memcpy(x, r->p, sizeof *x);
    r->p += sizeof *x;
    r->n -= sizeof *x;
    return 1;
}

static int read_reals(reader_t *r, aj_real_t *x, uint32_t n)
{
    uint32_t k;
    for (k = 0u; k < n; ++k) {
        if (read_real(r, &x[k]) == 0) {
            return 0;
        }
    }
    return 1;
}

/* Controller and options from one byte each: valid values mostly, some invalid. */
static uint32_t decode_ctrl(uint8_t b)
{
    static const uint32_t invalid[] = {4u, 5u, 0x80000000u, 0xFFFFFFFFu};
    return (b < 240u) ? (uint32_t)(b % 4u) : invalid[b % 4u];
}

static uint32_t decode_options(uint8_t b)
{
    static const uint32_t options[] = {0u, AJ_INIT_ALLOW_UNVERIFIED, 2u, 0x80000000u};
    return (b < 224u) ? 0u : options[b % 4u];
}

/* Byte b to [lo, hi] in 255 steps, so the fuzzer reaches each limit from both sides. */
static aj_real_t scaled(uint8_t b, double lo, double hi)
{
    return (aj_real_t)(lo + ((hi - lo) * ((double)b / 255.0)));
}

static aj_harness_t h;

static void check(uint32_t v, const char *op, const aj_inputs_t *in, const aj_outputs_t *out)
{
    uint32_t k;
    if (v == 0u) {
        return;
    }
    fprintf(stderr, "aj_fuzz: invariant violated in %s (ctrl %u):", op, (unsigned)h.ctrl);
    for (k = 0u; k < AJ_INV_N_CLASSES; ++k) {
        if ((v & (1u << k)) != 0u) {
            fprintf(stderr, " %s", aj_inv_names[k]);
        }
    }
    if (in != NULL) {
        fprintf(stderr, "; in %a %a %a %a %a", (double)in->omega_m, (double)in->omega_w, (double)in->request,
                (double)in->mass, (double)in->gear);
    }
    if (out != NULL) {
        fprintf(stderr, "; out %a %a %a %a %a flags 0x%02x", (double)out->torque, (double)out->d_ff, (double)out->u,
                (double)out->xh[0], (double)out->xh[1], (unsigned)out->flags);
    }
    fputc('\n', stderr);
    abort();
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    static int sabotage_read = 0;
    reader_t r;
    uint8_t b = 0u;
    aj_inputs_t in;
    aj_outputs_t out;
    aj_real_t x[5];
    if (sabotage_read == 0) {
        const char *s = getenv("AJ_FUZZ_SABOTAGE");
        h.sabotage = (s != NULL) ? (uint32_t)strtoul(s, NULL, 10) : 0u;
        sabotage_read = 1;
    }
    r.p = data;
    r.n = size;
    h.live = 0;
    memset(&h.ctx, 0, sizeof h.ctx);
    (void)read_u8(&r, &b);
    check(aj_h_init(&h, b & 1u, (uint32_t)(b >> 1) % 3u, 0u, (aj_real_t)0, (aj_real_t)1800, (aj_real_t)8.658),
          "init", NULL, NULL);
    in.omega_m = (aj_real_t)0;
    in.omega_w = (aj_real_t)0;
    in.request = (aj_real_t)0;
    in.mass = (aj_real_t)1800;
    in.gear = (aj_real_t)8.658;
    while (read_u8(&r, &b) != 0) {
        switch (b % 8u) {
        case 0u:
        case 1u:
        case 2u:
            if (read_reals(&r, x, 5u) == 0) {
                return 0;
            }
            in.omega_m = x[0];
            in.omega_w = x[1];
            in.request = x[2];
            in.mass = x[3];
            in.gear = x[4];
            check(aj_h_step(&h, &in, &out), "step", &in, &out);
            break;
        case 3u: {
            uint8_t s[5];
            uint32_t k;
            for (k = 0u; k < 5u; ++k) {
                if (read_u8(&r, &s[k]) == 0) {
                    return 0;
                }
            }
            in.omega_m = scaled(s[0], -3200.0, 3200.0);
            in.omega_w = scaled(s[1], -520.0, 520.0);
            in.request = scaled(s[2], -300.0, 300.0);
            in.mass = scaled(s[3], (double)h.map->mass_min - 100.0, (double)h.map->mass_max + 100.0);
            in.gear = scaled(s[4], (double)h.map->gear_min - 0.5, (double)h.map->gear_max + 0.5);
            check(aj_h_step(&h, &in, &out), "step", &in, &out);
            break;
        }
        case 4u: {
            uint8_t n = 0u;
            uint32_t k;
            (void)read_u8(&r, &n);
            for (k = 0u; k < n; ++k) {
                check(aj_h_step(&h, &in, &out), "step", &in, &out);
            }
            break;
        }
        case 5u:
            if (read_reals(&r, x, 3u) == 0) {
                return 0;
            }
            check(aj_h_reset(&h, 0, x[0], x[1], x[2]), "reset", NULL, NULL);
            break;
        case 6u: {
            uint8_t m = 0u, c = 0u, o = 0u, field = 0u, index = 0u;
            aj_real_t value = (aj_real_t)0;
            if ((read_u8(&r, &m) == 0) || (read_u8(&r, &c) == 0) || (read_u8(&r, &o) == 0) ||
                (read_reals(&r, x, 3u) == 0)) {
                return 0;
            }
            if ((m & 2u) != 0u) {
                if ((read_u8(&r, &field) == 0) || (read_u8(&r, &index) == 0) || (read_real(&r, &value) == 0)) {
                    return 0;
                }
                check(aj_h_init_corrupt(&h, m & 1u, field, index, value, decode_ctrl(c), decode_options(o), x[0],
                                        x[1], x[2]),
                      "init (corrupted map)", NULL, NULL);
            } else {
                check(aj_h_init(&h, m & 1u, decode_ctrl(c), decode_options(o), x[0], x[1], x[2]), "init", NULL,
                      NULL);
            }
            break;
        }
        default:
            if (read_reals(&r, x, 3u) == 0) {
                return 0;
            }
            check(aj_h_reset(&h, 1, x[0], x[1], x[2]), "NULL ctx", NULL, NULL);
            break;
        }
    }
    return 0;
}
