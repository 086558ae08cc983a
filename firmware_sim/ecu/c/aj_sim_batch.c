/*
 * aj_sim_batch.c - simulation-only entry point: one aj_step for each of n
 * vehicles in one call. Not part of the firmware (the bundle does not ship
 * it); the ctypes binding builds it next to aj_loop.c so a batch simulation
 * crosses the Python/C boundary once per sample instead of once per vehicle.
 *
 * The values are converted exactly as a per-vehicle call through ctypes
 * converts them (double to aj_real_t, rounded to nearest), so a batch step
 * gives the same bits as n single steps.
 */
#include "aj_loop.h"

void aj_sim_step_batch(aj_ctx_t *ctx, uint32_t n, const double *in, double *out, uint32_t *flags);

/* in: n rows of (omega_m, omega_w, request, mass, gear), rad/s, rad/s, N m, kg, -.
 * out: n rows of (torque, d_ff, u, xh[0], xh[1]); flags: n values. */
void aj_sim_step_batch(aj_ctx_t *ctx, uint32_t n, const double *in, double *out, uint32_t *flags)
{
    uint32_t v;
    for (v = 0u; v < n; ++v) {
        const double *row = &in[5u * v];
        double *res = &out[5u * v];
        aj_inputs_t sample;
        aj_outputs_t o;
        sample.omega_m = (aj_real_t)row[0];
        sample.omega_w = (aj_real_t)row[1];
        sample.request = (aj_real_t)row[2];
        sample.mass = (aj_real_t)row[3];
        sample.gear = (aj_real_t)row[4];
        aj_step(&ctx[v], &sample, &o);
        res[0] = (double)o.torque;
        res[1] = (double)o.d_ff;
        res[2] = (double)o.u;
        res[3] = (double)o.xh[0];
        res[4] = (double)o.xh[1];
        flags[v] = o.flags;
    }
}
