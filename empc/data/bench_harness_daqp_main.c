/**
 * @file bench_harness_daqp_main.c
 * @brief empc bench: DAQP on the Cortex-M4F, one bench_mark() before each online solve.
 */
#include <stdint.h>
#include <string.h>

#include "daqp_data.h"
#include "harness.h"

int bench_daqp_setup(void);
void bench_daqp_solve(const float *theta_phys, float *z, int *exitflag, int *iter);
void bench_daqp_cold_next(int cold);

static uint32_t bench_daqp_out[BENCH_QP_N_THETA * (BENCH_QP_N + 2)];

int main(void)
{
    uint32_t k, j, o = 0u;
    uint32_t sp_main;
    __asm volatile("mov %0, sp" : "=r"(sp_main));
    bench_mark();
    if (bench_daqp_setup() < 0) {
        bench_puts("daqp setup failed\n");
        return 1;
    }
    for (k = 0u; k < BENCH_QP_N_THETA; ++k) {
        float z[BENCH_QP_N];
        int flag = 0, iter = 0;
        bench_daqp_cold_next((int)bench_qp_cold[k]);
        bench_mark();
        bench_daqp_solve(&bench_qp_theta[k * BENCH_QP_P], z, &flag, &iter);
        for (j = 0u; j < BENCH_QP_N; ++j) {
            memcpy(&bench_daqp_out[o++], &z[j], sizeof(float));
        }
        bench_daqp_out[o++] = (uint32_t)flag;
        bench_daqp_out[o++] = (uint32_t)iter;
    }
    bench_mark();
    {
        uint32_t hw[3];
        hw[0] = bench_stack_high_water();
        hw[1] = (uint32_t)((uintptr_t)&_stack_top - sp_main);
        hw[2] = bench_heap_used();
        bench_puts("STACK ");
        bench_put_hex(hw, 3u);
    }
    for (k = 0u; k < o; k += 8u) {
        bench_puts("OUT ");
        bench_put_hex(&bench_daqp_out[k], (o - k) < 8u ? (o - k) : 8u);
    }
    bench_puts("END\n");
    return 0;
}
