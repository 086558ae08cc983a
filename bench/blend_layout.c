/*
 * bench/blend_layout.c - instructions of the corner blend of aj_step for the two map layouts
 * (why the A2L describes the points as INSTANCEs, docs/calibration-tools.md):
 *   blend_aos: today's aj_point_t records (16 floats per grid point), one 16-wide blend as in aj_loop.c;
 *   blend_soa: one contiguous [mass][gear] table per field (what a CHARACTERISTIC MAP needs), one 4-corner
 *   gather per field (16, every field of aj_point_t), the index and the weights computed once.
 * Run:
 *   gcc -O2 -std=c99 -ffp-contract=off -o /tmp/blend bench/blend_layout.c
 *   valgrind --tool=callgrind --callgrind-out-file=/tmp/aos.cg /tmp/blend
 *   valgrind --tool=callgrind --callgrind-out-file=/tmp/soa.cg /tmp/blend soa
 *   callgrind_annotate /tmp/aos.cg | grep blend_aos; callgrind_annotate /tmp/soa.cg | grep blend_soa
 * (1000 calls each; divide by 1000.) bench/blend_layout_target.py builds the same functions for the
 * Cortex-M4F (-DBLEND_NO_MAIN) and counts them on the emulated target.
 */
#include <stdint.h>
#include <stddef.h>
#define LEN 16u
#define NF 16u
#define NM 11u
#define NG 6u
float aos[NM * NG * LEN];
float soa[NF * NM * NG];
volatile float sink;
__attribute__((noinline)) void blend_aos(uint32_t jm, uint32_t jg, float fm, float fg, float *restrict dst)
{
    const float *restrict p00 = aos + ((size_t)jm * NG + jg) * LEN;
    const float *restrict p10 = p00 + (size_t)NG * LEN;
    const float *restrict p01 = p00 + LEN;
    const float *restrict p11 = p10 + LEN;
    float w00 = (1.0f - fm) * (1.0f - fg), w10 = fm * (1.0f - fg), w01 = (1.0f - fm) * fg, w11 = fm * fg;
    uint32_t e;
    for (e = 0u; e < LEN; ++e) {
        dst[e] = (w00 * p00[e] + w10 * p10[e]) + (w01 * p01[e] + w11 * p11[e]);
    }
}
__attribute__((noinline)) void blend_soa(uint32_t jm, uint32_t jg, float fm, float fg, float *restrict dst)
{
    size_t i00 = (size_t)jm * NG + jg;
    float w00 = (1.0f - fm) * (1.0f - fg), w10 = fm * (1.0f - fg), w01 = (1.0f - fm) * fg, w11 = fm * fg;
    uint32_t e;
    for (e = 0u; e < NF; ++e) {
        const float *t = soa + (size_t)e * NM * NG + i00;
        dst[e] = (w00 * t[0] + w10 * t[NG]) + (w01 * t[1] + w11 * t[NG + 1u]);
    }
}
#ifndef BLEND_NO_MAIN
int main(int argc, char **argv)
{
    float d[LEN];
    uint32_t k;
    (void)argv;
    for (k = 0u; k < 1000u; ++k) {
        if (argc > 1) blend_soa(k % 10u, k % 5u, 0.3f, 0.6f, d); else blend_aos(k % 10u, k % 5u, 0.3f, 0.6f, d);
        sink = d[3];
    }
    return 0;
}
#endif
