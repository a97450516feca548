/**
 * @file bench_harness_host_main.c
 * @brief empc bench: host timing loop, clock_gettime(CLOCK_MONOTONIC) around every call.
 *
 * Mode "ctl": replays the recorded readings through the controller's step REPS times;
 * mode "daqp" (BENCH_HOST_DAQP): DAQP's online solve at the recorded parameters REPS times;
 * mode "law" (BENCH_HOST_LAW, with BENCH_LAW_HEADER / BENCH_LAW_FN): the explicit law alone
 * at the same parameters as DAQP. Prints, per
 * call, the fastest and slowest of the REPS times [ns] and the first replay's outputs as
 * bit patterns (the same figures the target harness prints), one line per call.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#if defined(BENCH_HOST_LAW)
#include BENCH_LAW_HEADER
#include "daqp_data.h"
#define BENCH_HOST_DAQP
#define bench_daqp_setup() 0
#define bench_daqp_cold_next(c) ((void)(c))
static void bench_daqp_solve(const float *theta_phys, float *z, int *exitflag, int *iter)
{
    uint16_t law_index = 0xFFFFu;
    *exitflag = (int)BENCH_LAW_FN(theta_phys, z, &law_index);
    *iter = (int)law_index;
}
#elif defined(BENCH_HOST_DAQP)
#include "daqp_data.h"
int bench_daqp_setup(void);
void bench_daqp_solve(const float *theta_phys, float *z, int *exitflag, int *iter);
void bench_daqp_cold_next(int cold);
#define BENCH_CALLS BENCH_QP_N_THETA
#else
#include "bench_config.h"
static BENCH_STATE_T bench_state;
#endif

static int64_t bench_now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (int64_t)t.tv_sec * 1000000000 + t.tv_nsec;
}

static uint32_t bench_bits(float v)
{
    uint32_t w;
    memcpy(&w, &v, sizeof w);
    return w;
}

int main(int argc, char **argv)
{
    long reps = argc > 1 ? strtol(argv[1], 0, 10) : 1;
    long r;
    uint32_t k, j, n_calls;
    int64_t *lo, *hi, t0, t1;
#ifdef BENCH_HOST_DAQP
    static uint32_t out[BENCH_QP_N_THETA][BENCH_QP_N + 2];
    n_calls = BENCH_QP_N_THETA;
    if (bench_daqp_setup() < 0) {
        fprintf(stderr, "daqp setup failed\n");
        return 1;
    }
#else
    static uint32_t out[BENCH_N_SAMPLES][BENCH_NU + 2];
    n_calls = BENCH_N_SAMPLES;
#endif
    if (reps < 1) {
        fprintf(stderr, "reps must be >= 1\n");
        return 2;
    }
    lo = malloc(sizeof(int64_t) * n_calls);
    hi = malloc(sizeof(int64_t) * n_calls);
    if (lo == 0 || hi == 0) {
        return 1;
    }
    for (k = 0u; k < n_calls; ++k) {
        lo[k] = INT64_MAX;
        hi[k] = 0;
    }
    for (r = 0; r < reps; ++r) {
#ifdef BENCH_HOST_DAQP
        for (k = 0u; k < n_calls; ++k) {
            float z[BENCH_QP_N] = {0.0f};
            int flag = 0, iter = 0;
            int64_t dt;
            bench_daqp_cold_next((int)bench_qp_cold[k]);
            t0 = bench_now();
            bench_daqp_solve(&bench_qp_theta[k * BENCH_QP_P], z, &flag, &iter);
            t1 = bench_now();
            dt = t1 - t0;
            lo[k] = dt < lo[k] ? dt : lo[k];
            hi[k] = dt > hi[k] ? dt : hi[k];
            if (r == 0) {
                for (j = 0u; j < BENCH_QP_N; ++j) {
                    out[k][j] = bench_bits(z[j]);
                }
                out[k][BENCH_QP_N] = (uint32_t)flag;
                out[k][BENCH_QP_N + 1] = (uint32_t)iter;
            }
        }
#else
        uint32_t run, row = 0u;
        for (run = 0u; run < bench_n_runs; ++run) {
            if (BENCH_INIT(&bench_state) != 0u) {
                fprintf(stderr, "init failed\n");
                return 1;
            }
            for (k = 0u; k < bench_run_len[run]; ++k, ++row) {
                BENCH_MEAS_T y;
                BENCH_OUT_T u;
                int64_t dt;
                for (j = 0u; j < BENCH_NY; ++j) {
                    y.y[j] = bench_y[row * BENCH_NY + j];
                }
                t0 = bench_now();
                (void)BENCH_STEP(&bench_state, &y, &u);
                t1 = bench_now();
                dt = t1 - t0;
                lo[row] = dt < lo[row] ? dt : lo[row];
                hi[row] = dt > hi[row] ? dt : hi[row];
                if (r == 0) {
                    for (j = 0u; j < BENCH_NU; ++j) {
                        out[row][j] = bench_bits(u.u[j]);
                    }
                    out[row][BENCH_NU] = (uint32_t)u.status;
                    out[row][BENCH_NU + 1] = (uint32_t)u.phase | ((uint32_t)u.law_index << 8);
                }
            }
        }
#endif
    }
    t0 = bench_now();
    t1 = bench_now();
    printf("TIMER %lld\n", (long long)(t1 - t0));
    for (k = 0u; k < n_calls; ++k) {
        printf("%lld %lld", (long long)lo[k], (long long)hi[k]);
        for (j = 0u; j < sizeof out[0] / sizeof out[0][0]; ++j) {
            printf(" %08lx", (unsigned long)out[k][j]);
        }
        printf("\n");
    }
    free(lo);
    free(hi);
    return 0;
}
