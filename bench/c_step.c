/* Bench driver for the C loop and its online-QP peers (bench only: uses
 * stdio and time).
 *
 * Usage: c_step MODE N [timed|print|run] [EPS [CHECK]]
 *   aj           aj_step replaying the closed-loop run's inputs (seq_inputs of
 *                qp_data.h: speeds, request, mass, gear), re-initialised
 *                at the start of each pass
 *   law          the explicit first move with constant gains (no map)      [BENCH_QP]
 *   chol         the unconstrained QP solved online with its cached
 *                Cholesky factor (float)                                   [BENCH_QP]
 *   osqp_u, osqp_c
 *                OSQP's generated code, unconstrained / motor limits,
 *                vectors updated every step                                [BENCH_OSQP]
 *   osqp_u_mat, osqp_c_mat
 *                the same with P (and A) re-sent every step, as gain
 *                scheduling needs (refactorisation each step)              [BENCH_OSQP]
 * Runs N steps through the QP_CASES consecutive samples of the closed-loop
 * run in qp_data.h, in order (the peers see its QP states, so OSQP warm
 * starts from the previous sample as on an ECU), wrapping around.
 * "timed" prints nanoseconds per step from CLOCK_MONOTONIC; "print" prints
 * every step's first move (N m) for the accuracy check. EPS sets OSQP's
 * eps_abs = eps_rel, CHECK (> 0) its check_termination (iterations between
 * termination checks; the generated default is 25). A checksum keeps the work from being optimised away;
 * the OSQP modes also print "iterations MEAN MAX" per solve on stderr.
 * Each step is a noinline function so callgrind --toggle-collect counts it. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "aj_loop.h"
#include "thesis_van.h"

#include "qp_data.h"
#ifdef BENCH_OSQP
#include "osqp.h"
#include "u_workspace.h"
#include "c_workspace.h"
#endif

static double run_aj(long n, int print, uint32_t ctrl)
{
    aj_ctx_t ctx;
    aj_inputs_t in;
    aj_outputs_t out;
    double sum = 0.0;
    long k;
    for (k = 0; k < n; ++k) {
        const float *s = &seq_inputs[5 * (k % QP_CASES)];
        if (k % QP_CASES == 0 &&
            aj_init(&ctx, &thesis_van_empc_map, ctrl, SEQ_INIT_REQUEST, SEQ_INIT_MASS, SEQ_INIT_GEAR,
                    0u) != AJ_INIT_OK) {
            exit(1);
        }
        in.omega_m = (aj_real_t)s[0];
        in.omega_w = (aj_real_t)s[1];
        in.request = (aj_real_t)s[2];
        in.mass = (aj_real_t)s[3];
        in.gear = (aj_real_t)s[4];
        aj_step(&ctx, &in, &out);
        sum += (double)out.torque;
        if (print) {
            printf("%.9g\n", (double)out.torque);
        }
    }
    return sum;
}

#ifdef BENCH_QP
/* du0 = -k . [x, d, u_prev]: the explicit law at one operating point. */
__attribute__((noinline)) static float peer_law(const float *c)
{
    return -(qp_k[0] * c[0] + qp_k[1] * c[1] + qp_k[2] * c[2] + qp_k[3] * c[3]);
}

/* H dU = -f with f = F [x, d, u_prev], solved with the cached factor H = L L'
 * (forward, then back substitution); the first move is dU[0]. */
__attribute__((noinline)) static float peer_chol(const float *c)
{
    float y[QP_NC];
    int i, j;
    for (i = 0; i < QP_NC; ++i) {
        const float *F = &qp_F_f[4 * i];
        float s = -(F[0] * c[0] + F[1] * c[1] + F[2] * c[2] + F[3] * c[3]);
        for (j = 0; j < i; ++j) {
            s -= qp_L[QP_NC * i + j] * y[j];
        }
        y[i] = s * qp_L_inv_diag[i];
    }
    for (i = QP_NC - 1; i >= 0; --i) {
        float s = y[i];
        for (j = i + 1; j < QP_NC; ++j) {
            s -= qp_L[QP_NC * j + i] * y[j];
        }
        y[i] = s * qp_L_inv_diag[i];
    }
    return y[0];
}
#endif

#ifdef BENCH_OSQP
/* One OSQP solve: q (and the bounds) from the state, optionally P (and A)
 * re-sent, then the first move. */
__attribute__((noinline)) static double peer_osqp(OSQPSolver *solver, const float *c, int constrained, int resend)
{
    OSQPFloat q[QP_NC], l[QP_NC], u[QP_NC];
    double x0 = (double)c[0], x1 = (double)c[1], d = (double)c[2], up = (double)c[3];
    int i;
    for (i = 0; i < QP_NC; ++i) {
        const double *F = &qp_F[4 * i];
        q[i] = F[0] * x0 + F[1] * x1 + F[2] * d + F[3] * up;
        l[i] = QP_T_MIN - d - up;
        u[i] = QP_T_MAX - d - up;
    }
    if (resend) {
        osqp_update_data_mat(solver, qp_P_x, OSQP_NULL, QP_P_NNZ,
                             constrained ? qp_A_x : OSQP_NULL, OSQP_NULL, constrained ? QP_A_NNZ : 0);
    }
    osqp_update_data_vec(solver, q, constrained ? l : OSQP_NULL, constrained ? u : OSQP_NULL);
    osqp_solve(solver);
    return solver->solution->x[0];
}
#endif

static double run_peer(const char *mode, long n, int print, double eps, int check)
{
    double sum = 0.0, du = 0.0;
    long k;
    int which;
#ifdef BENCH_OSQP
    OSQPSolver *solver = OSQP_NULL;
    int constrained = 0, resend = 0;
    long iter_sum = 0, iter_max = 0;
#endif
    (void)eps;
    (void)check;
    if (strcmp(mode, "law") == 0) {
        which = 0;
    } else if (strcmp(mode, "chol") == 0) {
        which = 1;
    } else {
        which = 2;
#ifdef BENCH_OSQP
        constrained = strncmp(mode, "osqp_c", 6) == 0;
        resend = strstr(mode, "_mat") != NULL;
        if (strncmp(mode, "osqp_", 5) != 0) {
            fprintf(stderr, "unknown mode %s\n", mode);
            exit(2);
        }
        solver = constrained ? &c_solver : &u_solver;
        solver->settings->eps_abs = eps;
        solver->settings->eps_rel = eps;
        if (check > 0) {
            solver->settings->check_termination = check;
        }
#else
        fprintf(stderr, "mode %s: built without BENCH_OSQP\n", mode);
        exit(2);
#endif
    }
    for (k = 0; k < n; ++k) {
#ifdef BENCH_QP
        const float *c = &qp_cases[4 * (k % QP_CASES)];
        if (which == 0) {
            du = (double)peer_law(c);
        } else if (which == 1) {
            du = (double)peer_chol(c);
        }
#ifdef BENCH_OSQP
        else {
            du = peer_osqp(solver, c, constrained, resend);
            iter_sum += (long)solver->info->iter;
            iter_max = (long)solver->info->iter > iter_max ? (long)solver->info->iter : iter_max;
        }
#endif
#endif
        sum += du;
        if (print) {
            printf("%.17g\n", du);
        }
    }
#ifdef BENCH_OSQP
    if (which == 2) {
        fprintf(stderr, "iterations %.3f %ld\n", (double)iter_sum / (double)n, iter_max);
    }
#endif
    return sum;
}

int main(int argc, char **argv)
{
    const char *mode = argc > 1 ? argv[1] : "aj";
    long n = argc > 2 ? atol(argv[2]) : 1000;
    int timed = argc > 3 && strcmp(argv[3], "timed") == 0;
    int print = argc > 3 && strcmp(argv[3], "print") == 0;
    double eps = argc > 4 ? atof(argv[4]) : 1e-6;
    int check = argc > 5 ? atoi(argv[5]) : 0;
    double sum;
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    /* "aj": FF + eMPC (AJ_CTRL_FEEDBACK); "lash": empc_lash (AJ_CTRL_LASH), same sequence. */
    sum = strcmp(mode, "aj") == 0     ? run_aj(n, print, AJ_CTRL_FEEDBACK)
          : strcmp(mode, "lash") == 0 ? run_aj(n, print, AJ_CTRL_LASH)
                                      : run_peer(mode, n, print, eps, check);
    clock_gettime(CLOCK_MONOTONIC, &t1);
    if (timed) {
        double ns = ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / (double)n;
        printf("ns_per_step %.3f\n", ns);
    }
    printf("checksum %.6f\n", sum);
    return 0;
}
