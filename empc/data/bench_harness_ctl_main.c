/**
 * @file bench_harness_ctl_main.c
 * @brief empc bench: replay recorded readings through the controller's step, then drive each
 *        phase's explicit law directly at chosen parameters (the deepest tree leaves).
 *
 * One bench_mark() before every measured call and one after the last: the instruction
 * counter attributes everything between two marks to that call. The controller's init before
 * each run is a measured call of its own (a mark before it), so that it is never counted in
 * the last sample of the run before. Results go to a RAM table
 * and are printed (semihosting) after the last mark, so printing is never counted.
 * bench_config.h and bench_data.c are written by empc.bench for the controller at hand.
 */
#include <stdint.h>
#include <string.h>

#include "bench_config.h"
#include "harness.h"

static BENCH_STATE_T bench_state;

static uint32_t bench_bits(float v)
{
    uint32_t w;
    memcpy(&w, &v, sizeof w);
    return w;
}

int main(void)
{
    BENCH_MEAS_T y;
    BENCH_OUT_T u;
    uint32_t r, k, j, row = 0u, o = 0u;
    uint32_t sp_main;
    __asm volatile("mov %0, sp" : "=r"(sp_main));
    for (r = 0u; r < bench_n_runs; ++r) {
        bench_mark();
        if (BENCH_INIT(&bench_state) != 0u) {
            bench_puts("init failed\n");
            return 1;
        }
        for (k = 0u; k < bench_run_len[r]; ++k, ++row) {
            for (j = 0u; j < BENCH_NY; ++j) {
                y.y[j] = bench_y[row * BENCH_NY + j];
            }
            bench_mark();
            (void)BENCH_STEP(&bench_state, &y, &u);
            for (j = 0u; j < BENCH_NU; ++j) {
                bench_out[o++] = bench_bits(u.u[j]);
            }
            bench_out[o++] = (uint32_t)u.status;
            bench_out[o++] = (uint32_t)u.phase | ((uint32_t)u.law_index << 8);
        }
    }
    for (r = 0u; r < bench_n_law_sets; ++r) {
        const float *th = bench_law_theta[r];
        const uint32_t p = bench_law_p[r];
        for (k = 0u; k < bench_law_n_theta[r]; ++k) {
            float uu[BENCH_LAW_MAX_OUT];
            uint16_t law_index = 0xFFFFu;
            empc_status_t st;
            bench_mark();
            st = bench_law_fn[r](th + k * p, uu, &law_index);
            for (j = 0u; j < bench_law_n_out[r]; ++j) {
                bench_out[o++] = bench_bits(uu[j]);
            }
            bench_out[o++] = (uint32_t)st;
            bench_out[o++] = (uint32_t)law_index;
        }
    }
    bench_mark();
    {
        uint32_t hw[3];
        hw[0] = bench_stack_high_water();
        hw[1] = (uint32_t)((uintptr_t)&_stack_top - sp_main);
        hw[2] = (uint32_t)sizeof(BENCH_STATE_T);
        bench_puts("STACK ");
        bench_put_hex(hw, 3u);
    }
    for (k = 0u; k < o; k += 8u) {
        bench_puts("OUT ");
        bench_put_hex(&bench_out[k], (o - k) < 8u ? (o - k) : 8u);
    }
    bench_puts("END\n");
    return 0;
}
