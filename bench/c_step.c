/* Bench driver for the C loop (bench only: uses stdio and time).
 * Usage: c_step N [timed]
 * Runs N samples of a tip-in/tip-out sequence with varying mass and gear
 * (interpolation between breakpoints every sample); with "timed", prints
 * nanoseconds per step from CLOCK_MONOTONIC. Prints a checksum so the work
 * cannot be optimised away. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "aj_loop.h"
#include "thesis_van.h"

int main(int argc, char **argv)
{
    long n = argc > 1 ? atol(argv[1]) : 1000;
    int timed = argc > 2 && strcmp(argv[2], "timed") == 0;
    aj_ctx_t ctx;
    aj_inputs_t in;
    aj_outputs_t out;
    double sum = 0.0;
    long k;
    struct timespec t0, t1;
    if (aj_init(&ctx, &thesis_van_empc_map, AJ_CTRL_FEEDBACK, 10.0f, 1800.0f, 8.658f) != 0) {
        return 1;
    }
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (k = 0; k < n; ++k) {
        long phase = k % 1000;
        in.omega_w = (aj_real_t)(20.0 + 0.001 * (double)phase);
        in.gear = (aj_real_t)(7.9 + 0.0005 * (double)phase);
        in.omega_m = in.gear * in.omega_w + (aj_real_t)(0.01 * (double)(k % 7));
        in.request = phase < 500 ? (aj_real_t)80.0 : (aj_real_t)-20.0;
        in.mass = (aj_real_t)(1700.0 + (double)phase);
        aj_step(&ctx, &in, &out);
        sum += (double)out.torque;
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    if (timed) {
        double ns = ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / (double)n;
        printf("ns_per_step %.3f\n", ns);
    }
    printf("checksum %.6f\n", sum);
    return 0;
}
