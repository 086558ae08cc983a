/*
 * aj_harness.h - the operations the stress driver (aj_stress.c) and the
 * libFuzzer harness (aj_fuzz.c) apply to the ECU loop, each followed by the
 * invariant checks of aj_invariants.h. Test code, not firmware.
 *
 * Maps: the eMPC and the LQR map of one generated calibration (default the
 * committed maps/thesis_van.c; -DAJ_HARNESS_EMPC=<sym> -DAJ_HARNESS_LQR=<sym>
 * for another), and corrupted copies of them (one scalar, axis value, table
 * value, size, version or verified field replaced; in an AJ_FF_LAW build also
 * one value of the optimal feedforward's law or one of its table pointers), which aj_init must refuse
 * or, when still usable by the rule, run without breaking any invariant
 * except that a state reset is allowed (a usable but absurd map can
 * overflow the loop's arithmetic; that is what AJ_FLAG_STATE_RESET is for).
 *
 * Sabotage (h->sabotage, for the tests that show the checks can fail):
 * 1..5 corrupt one output or state value after aj_step so one invariant
 * class must report; 6 reads one past the map's mass axis (AddressSanitizer
 * must report); 7 divides by a float zero (UBSan must report).
 */
#ifndef AJ_HARNESS_H
#define AJ_HARNESS_H

#include <math.h>
#include <stdint.h>
#include <string.h>

#include "aj_invariants.h"
#include "aj_loop.h"

#ifndef AJ_HARNESS_EMPC
#define AJ_HARNESS_EMPC thesis_van_empc_map
#endif
#ifndef AJ_HARNESS_LQR
#define AJ_HARNESS_LQR thesis_van_lqr_map
#endif
extern const aj_map_t AJ_HARNESS_EMPC;
extern const aj_map_t AJ_HARNESS_LQR;

/* Largest magnitude a corrupted table value gets (infinities keep theirs):
 * aj_init refuses every value outside its record band (aj_record.h), so
 * larger ones test only the refusal, which 1e6 already exceeds for most
 * fields (and not for A, K, L, whose bands are wider: those are accepted
 * and run). */
#define AJ_H_MAX_TABLE ((aj_real_t)1e6)
#define AJ_H_MAX_AXIS 256u
#define AJ_H_MAX_POINTS 4096u

/* Which map an init uses. */
#define AJ_H_EMPC 0u
#define AJ_H_LQR 1u

/* Fields a corruption can replace (aj_h_corrupt): 0-8 the scalars up to
 * gear_max, 9-10 an axis value, 11 a table value, 12 a size, 13 the
 * verification or ABI version, 14-27 the lash scalars, 28 a NULL map; with
 * AJ_FF_LAW 29 a law value (a period, a slope factor or a tap of either set)
 * and 30 a NULL law or law table. */
#ifdef AJ_FF_LAW
#define AJ_H_N_FIELDS 31u
#else
#define AJ_H_N_FIELDS 29u
#endif

/* A corrupted copy of a map, with its own axes, tables and RAM records (and law tables). */
typedef struct aj_h_slot {
    aj_map_t map;
    aj_real_t mass_axis[AJ_H_MAX_AXIS];
    aj_real_t gear_axis[AJ_H_MAX_AXIS];
    aj_real_t tables[AJ_N_TABLES][AJ_H_MAX_POINTS];
    aj_point_t points[AJ_H_MAX_POINTS];
#ifdef AJ_FF_LAW
    aj_ff_law_t law;
    aj_real_t law_period[AJ_H_MAX_POINTS];
    aj_real_t law_slope[2][AJ_H_MAX_POINTS * AJ_FF_CLASSES];
    aj_real_t law_taps[2][AJ_H_MAX_POINTS * AJ_FF_CLASSES * AJ_FF_TAPS];
#endif
} aj_h_slot_t;

typedef struct aj_harness {
    aj_ctx_t ctx;
    const aj_map_t *map; /* the map the live ctx runs */
    uint32_t ctrl;       /* its controller */
    int live;            /* ctx initialised by an accepted aj_init */
    uint32_t kind;       /* AJ_H_EMPC or AJ_H_LQR: the map (or the map copied) the ctx runs */
    int last_rc;         /* what the last aj_init returned */
    int strict;          /* map is a shipped one: no state reset allowed */
    uint32_t slot;       /* slot of the live corrupted map (the other one is free) */
    aj_h_slot_t slots[2];
    uint32_t sabotage;
    uint64_t n_ops;      /* steps so far (sabotage acts every 1000th) */
} aj_harness_t;

static inline const aj_map_t *aj_h_map(uint32_t which)
{
    return (which == AJ_H_LQR) ? &AJ_HARNESS_LQR : &AJ_HARNESS_EMPC;
}

/* Settled state after an accepted aj_init/aj_reset: finite, d_ff within
 * the limits, map and controller kept, scheduling point on the axes. */
static inline uint32_t aj_h_check_settled(const aj_harness_t *h)
{
    const aj_ctx_t *c = &h->ctx;
    const aj_map_t *m = h->map;
    uint32_t v = 0u;
    if (!(aj_inv_finite(c->d_ff) && aj_inv_finite(c->u_prev) && aj_inv_finite(c->xh[0]) &&
          aj_inv_finite(c->xh[1]) && aj_inv_finite(c->mass) && aj_inv_finite(c->gear))) {
        v |= AJ_INV_STATE_NONFINITE;
    }
    if (aj_inv_within(c->d_ff, m->torque_min, m->torque_max) == 0) {
        v |= AJ_INV_DFF_RANGE;
    }
    if ((c->map != m) || (c->ctrl != h->ctrl) || (c->mass_idx > (m->n_mass - 2u)) ||
        (c->gear_idx > (m->n_gear - 2u)) ||
        (aj_inv_within(c->mass, m->mass_axis[0], m->mass_axis[m->n_mass - 1u]) == 0) ||
        (aj_inv_within(c->gear, m->gear_axis[0], m->gear_axis[m->n_gear - 1u]) == 0) ||
        /* the contact side unknown after init and reset: the request says nothing about it;
         * the learnt gap the map's */
        (c->lash_mode != AJ_LASH_UNKNOWN) || (c->lash_from != 0) ||
        !aj_inv_same(c->lash_ahat, m->lash_alpha) || !aj_inv_same(c->lash_mhat, m->lash_margin) ||
        (aj_inv_packed(m) == 0)) {
        v |= AJ_INV_CTX;
    }
    return v;
}

/* aj_init on m; checks the return code against the rule, that a refusal
 * leaves ctx untouched, and the settled state. Returns violated classes. */
static inline uint32_t aj_h_init_map(aj_harness_t *h, const aj_map_t *m, uint32_t kind, int strict, uint32_t ctrl,
                                     uint32_t options, aj_real_t request, aj_real_t mass, aj_real_t gear)
{
    aj_ctx_t before;
    int expected = aj_inv_init_expected(&h->ctx, m, ctrl, options);
    int rc;
    uint32_t v = 0u;
    memcpy(&before, &h->ctx, sizeof before);
    rc = aj_init(&h->ctx, m, ctrl, request, mass, gear, options);
    h->last_rc = rc;
    if (rc != expected) {
        v |= AJ_INV_INIT;
    }
    if (rc == AJ_INIT_OK) {
        h->map = m;
        h->ctrl = ctrl;
        h->live = 1;
        h->strict = strict;
        h->kind = kind;
        v |= aj_h_check_settled(h);
    } else if (memcmp(&before, &h->ctx, sizeof before) != 0) {
        v |= AJ_INV_INIT;
    } else {
        /* refused, ctx untouched: the previous run goes on */
    }
    return v;
}

static inline uint32_t aj_h_init(aj_harness_t *h, uint32_t which, uint32_t ctrl, uint32_t options, aj_real_t request,
                                 aj_real_t mass, aj_real_t gear)
{
    return aj_h_init_map(h, aj_h_map(which), which, 1, ctrl, options, request, mass, gear);
}

/*
 * A copy of map `which` with field `field` (mod AJ_H_N_FIELDS) replaced,
 * at position `index` for the arrays, by `value` (sizes and the version
 * get small integers derived from index), in the slot the live ctx does not
 * use; then aj_init on it. A NULL map when field is AJ_H_N_FIELDS - 1.
 */
static inline uint32_t aj_h_init_corrupt(aj_harness_t *h, uint32_t which, uint32_t field, uint32_t index,
                                         aj_real_t value, uint32_t ctrl, uint32_t options, aj_real_t request,
                                         aj_real_t mass, aj_real_t gear)
{
    const aj_map_t *base = aj_h_map(which);
    uint32_t free_slot = (h->live && (h->map == &h->slots[h->slot].map)) ? (1u - h->slot) : h->slot;
    aj_h_slot_t *s = &h->slots[free_slot];
    uint32_t n_points = base->n_mass * base->n_gear;
    uint32_t v;
    if ((base->n_mass > AJ_H_MAX_AXIS) || (base->n_gear > AJ_H_MAX_AXIS) || (n_points > AJ_H_MAX_POINTS)) {
        return 0u; /* the map is too large to copy: no corruption test */
    }
    s->map = *base;
    memcpy(s->mass_axis, base->mass_axis, base->n_mass * sizeof s->mass_axis[0]);
    memcpy(s->gear_axis, base->gear_axis, base->n_gear * sizeof s->gear_axis[0]);
    for (v = 0u; v < AJ_N_TABLES; ++v) {
        memcpy(s->tables[v], base->tables[v], n_points * sizeof s->tables[v][0]);
        s->map.tables[v] = s->tables[v];
    }
    s->map.mass_axis = s->mass_axis;
    s->map.gear_axis = s->gear_axis;
    s->map.points = s->points;
#ifdef AJ_FF_LAW
    if (base->ff_law != NULL) { /* the law's tables copied too, so that one value can be replaced */
        memcpy(s->law_period, base->ff_law->period, n_points * sizeof s->law_period[0]);
        s->law.period = s->law_period;
        for (v = 0u; v < 2u; ++v) {
            memcpy(s->law_slope[v], base->ff_law->slope[v], n_points * AJ_FF_CLASSES * sizeof s->law_slope[v][0]);
            memcpy(s->law_taps[v], base->ff_law->taps[v],
                   n_points * AJ_FF_CLASSES * AJ_FF_TAPS * sizeof s->law_taps[v][0]);
            s->law.slope[v] = s->law_slope[v];
            s->law.taps[v] = s->law_taps[v];
        }
        s->map.ff_law = &s->law;
    }
#endif
    switch (field % AJ_H_N_FIELDS) {
    case 0u: s->map.ts = value; break;
    case 1u: s->map.torque_min = value; break;
    case 2u: s->map.torque_max = value; break;
    case 3u: s->map.K_ff = value; break;
    case 4u: s->map.d_min = value; break;
    case 5u: s->map.mass_min = value; break;
    case 6u: s->map.mass_max = value; break;
    case 7u: s->map.gear_min = value; break;
    case 8u: s->map.gear_max = value; break;
    case 9u: s->mass_axis[index % base->n_mass] = value; break;
    case 10u: s->gear_axis[index % base->n_gear] = value; break;
    case 11u: /* a table value; finite ones at most AJ_H_MAX_TABLE in magnitude (see above) */
        s->tables[index % AJ_N_TABLES][(index * 37u) % n_points] =
            (value > AJ_H_MAX_TABLE) ? AJ_H_MAX_TABLE : ((value < -AJ_H_MAX_TABLE) ? -AJ_H_MAX_TABLE : value);
        break;
    case 12u: /* a smaller grid (the table is read as [n_mass][n_gear] of the new sizes) */
        if ((index & 1u) != 0u) {
            s->map.n_mass = (index >> 1) % (base->n_mass + 1u);
        } else {
            s->map.n_gear = (index >> 1) % (base->n_gear + 1u);
        }
        break;
    case 13u: /* the verification result, the ABI version, a missing table or RAM copy */
        if ((index % 3u) == 1u) {
            s->map.verified = index / 3u;
        } else if ((index % 3u) == 0u) {
            s->map.abi_version = AJ_ABI_VERSION + (index / 3u);
        } else if (((index / 3u) % (AJ_N_TABLES + 1u)) < AJ_N_TABLES) {
            s->map.tables[(index / 3u) % (AJ_N_TABLES + 1u)] = NULL;
        } else {
            s->map.points = NULL;
        }
        break;
    case 14u: s->map.lash_alpha = value; break;
    case 15u: s->map.lash_margin = value; break;
    case 16u: s->map.lash_torque = value; break;
    case 17u: s->map.lash_detect = value; break;
    case 18u: s->map.lash_alpha_min = value; break;
    case 19u: s->map.lash_alpha_max = value; break;
    case 20u: s->map.lash_early = value; break;
    case 21u: s->map.lash_zone = value; break;
    case 22u: s->map.lash_filter = value; break;
    case 23u: s->map.lash_learn = value; break;
    case 24u: s->map.lash_side = value; break;
    case 25u: s->map.lash_floor = value; break;
    case 26u: s->map.lash_confirm = value; break;
    case 27u: s->map.lash_timeout = value; break;
#ifdef AJ_FF_LAW
    case 29u: /* a law value: a period, a slope factor or a tap (either set) */
        switch (index % 3u) {
        case 0u: s->law_period[(index * 37u) % n_points] = value; break;
        case 1u: s->law_slope[(index >> 2) & 1u][(index * 37u) % (n_points * AJ_FF_CLASSES)] = value; break;
        default: s->law_taps[(index >> 2) & 1u][(index * 37u) % (n_points * AJ_FF_CLASSES * AJ_FF_TAPS)] = value; break;
        }
        break;
    case 30u: /* a NULL law or one of its tables */
        switch (index % 4u) {
        case 0u: s->map.ff_law = NULL; break;
        case 1u: s->law.period = NULL; break;
        case 2u: s->law.slope[(index >> 2) & 1u] = NULL; break;
        default: s->law.taps[(index >> 2) & 1u] = NULL; break;
        }
        break;
#endif
    default: /* a NULL map (28) */
        return aj_h_init_map(h, NULL, which, 0, ctrl, options, request, mass, gear);
    }
    v = aj_h_init_map(h, &s->map, which, 0, ctrl, options, request, mass, gear);
    if (h->live && (h->map == &s->map)) {
        h->slot = free_slot;
    }
    return v;
}

/* aj_reset on the live ctx; or, null_ctx, aj_reset(NULL, ...) (ignored) and
 * aj_init(NULL, ...) (AJ_INIT_EINVAL). */
static inline uint32_t aj_h_reset(aj_harness_t *h, int null_ctx, aj_real_t request, aj_real_t mass, aj_real_t gear)
{
    uint32_t v = 0u;
    if (null_ctx != 0) {
        aj_reset(NULL, request, mass, gear);
        if (aj_init(NULL, aj_h_map(AJ_H_EMPC), AJ_CTRL_FEEDBACK, request, mass, gear, 0u) != AJ_INIT_EINVAL) {
            v |= AJ_INV_INIT;
        }
    } else if (h->live != 0) {
        aj_reset(&h->ctx, request, mass, gear);
        v = aj_h_check_settled(h);
    } else {
        /* nothing initialised yet */
    }
    return v;
}

static inline void aj_h_sabotage(aj_harness_t *h, aj_outputs_t *out)
{
    volatile aj_real_t zero = (aj_real_t)0;
    switch (h->sabotage) {
    case 1u: out->torque = (aj_real_t)NAN; break;
    case 2u: out->d_ff = h->map->torque_max + (aj_real_t)1; break;
    case 3u: out->flags ^= AJ_FLAG_FAULT; break;
    case 4u: h->ctx.xh[1] = (aj_real_t)INFINITY; break;
    case 5u: out->flags |= AJ_FLAG_STATE_RESET; break;
    case 6u: out->torque = h->map->mass_axis[h->map->n_mass]; break;
    case 7u: out->torque = (aj_real_t)1 / zero; break;
    default: break;
    }
}

/* One aj_step on the live ctx with the invariant checks; 0 when not live. */
static inline uint32_t aj_h_step(aj_harness_t *h, const aj_inputs_t *in, aj_outputs_t *out)
{
    uint32_t v = 0u;
    if (h->live != 0) {
        aj_step(&h->ctx, in, out);
        h->n_ops++;
        if ((h->sabotage != 0u) && ((h->n_ops % 1000u) == 0u)) {
            aj_h_sabotage(h, out);
        }
        v = aj_inv_check_step(&h->ctx, h->map, h->ctrl, h->strict, in, out);
    }
    return v;
}

#endif /* AJ_HARNESS_H */
