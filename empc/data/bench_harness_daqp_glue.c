/**
 * @file bench_harness_daqp_glue.c
 * @brief empc bench: DAQP solving the phase's condensed QP online, one call per sample.
 *
 * Per sample (bench_daqp_solve, counted): clamp theta to the box, form
 * f(theta) = f + F theta and b(theta) = b + B theta (F and B already carry the parameter
 * scaling, so theta is physical), tell DAQP which vectors changed (DAQP_UPDATE_v,
 * DAQP_UPDATE_d) and solve. DAQP keeps its working set between calls (warm start), as an
 * embedded online MPC would use it. Set-up (bench_daqp_setup) runs once, uncounted.
 * daqp_data.h (written by empc.bench) holds the QP: BENCH_QP_N, _M, _P and the tables.
 */
#include "api.h"
#include "auxiliary.h"

#include "daqp_data.h"

static c_float bench_H[BENCH_QP_N * BENCH_QP_N];
static c_float bench_A[BENCH_QP_M * BENCH_QP_N];
static c_float bench_f[BENCH_QP_N];
static c_float bench_bu[BENCH_QP_M];
static c_float bench_bl[BENCH_QP_M];
static c_float bench_x[BENCH_QP_N];
static c_float bench_lam[BENCH_QP_M];
static int bench_sense[BENCH_QP_M];
static DAQPProblem bench_qp;
static DAQPWorkspace bench_work;
static DAQPResult bench_res;

int bench_daqp_setup(void)
{
    int i;
    for (i = 0; i < BENCH_QP_N * BENCH_QP_N; ++i) {
        bench_H[i] = bench_qp_H[i];
    }
    for (i = 0; i < BENCH_QP_M * BENCH_QP_N; ++i) {
        bench_A[i] = bench_qp_A[i];
    }
    for (i = 0; i < BENCH_QP_N; ++i) {
        bench_f[i] = bench_qp_f[i];
    }
    for (i = 0; i < BENCH_QP_M; ++i) {
        bench_bu[i] = bench_qp_b[i];
        bench_bl[i] = -DAQP_INF;
        bench_sense[i] = 0;
    }
    bench_qp.n = BENCH_QP_N;
    bench_qp.m = BENCH_QP_M;
    bench_qp.ms = 0;
    bench_qp.H = bench_H;
    bench_qp.f = bench_f;
    bench_qp.A = bench_A;
    bench_qp.bupper = bench_bu;
    bench_qp.blower = bench_bl;
    bench_qp.sense = bench_sense;
    bench_qp.break_points = 0;
    bench_qp.nh = 0;
    bench_qp.problem_type = 0;
    bench_work.settings = 0;
    bench_res.x = bench_x;
    bench_res.lam = bench_lam;
    return setup_daqp(&bench_qp, &bench_work, 0);
}

static int bench_cold = 0;

/* the next solve starts cold (working set cleared) when cold != 0 */
void bench_daqp_cold_next(int cold)
{
    bench_cold = cold;
}

void bench_daqp_solve(const float *theta_phys, float *z, int *exitflag, int *iter)
{
    float th[BENCH_QP_P];
    int i, j;
    for (i = 0; i < BENCH_QP_P; ++i) {
        float v = theta_phys[i];
        th[i] = v < bench_qp_theta_min[i] ? bench_qp_theta_min[i]
              : (v > bench_qp_theta_max[i] ? bench_qp_theta_max[i] : v);
    }
    for (i = 0; i < BENCH_QP_N; ++i) {
        c_float s = bench_qp_f[i];
        for (j = 0; j < BENCH_QP_P; ++j) {
            s += bench_qp_F[i * BENCH_QP_P + j] * th[j];
        }
        bench_f[i] = s;
    }
    for (i = 0; i < BENCH_QP_M; ++i) {
        c_float s = bench_qp_b[i];
        for (j = 0; j < BENCH_QP_P; ++j) {
            s += bench_qp_B[i * BENCH_QP_P + j] * th[j];
        }
        bench_bu[i] = s;
    }
    if (bench_cold) {
        daqp_deactivate_constraints(&bench_work);
    }
    *exitflag = daqp_update_ldp(DAQP_UPDATE_v + DAQP_UPDATE_d, &bench_work, &bench_qp);
    if (*exitflag >= 0) {
        daqp_solve(&bench_res, &bench_work);
        daqp_extract_result(&bench_res, &bench_work);
        *exitflag = bench_res.exitflag;
    }
    *iter = bench_work.iterations;
    for (i = 0; i < BENCH_QP_N; ++i) {
        z[i] = (float)bench_x[i];
    }
}
