/**
 * @file empc_law.c
 * @brief Explicit MPC law runtime (see empc_law.h for the table layout and status bits).
 */
/* the generic entry point takes p at run time: unrolling its loops would only add code */
#define EMPC_LAW_NO_UNROLL
#include "empc_law.h"

#include "empc_fixed.h"

/* ------------------------------------------------------------------------ float32 */

empc_status_t empc_law_eval_f32(const empc_law_f32_t *law, const float32_t *theta,
                                float32_t *theta_c, float32_t *u, uint16_t *law_index)
{
    return empc_law_eval_f32_p(law, theta, theta_c, u, law_index, law->n_param);
}

/* ------------------------------------------------------------------------ Q31 */

/* Clamp q31 parameters to the box; returns EMPC_STATUS_CLAMPED if any was outside. */
static empc_status_t empc_law_clamp_q31(const q31_t *lo, const q31_t *hi, const q31_t *theta,
                                        q31_t *theta_c, uint16_t p)
{
    empc_status_t st = EMPC_STATUS_OK;
    uint16_t i;
    for (i = 0u; i < p; ++i) {
        q31_t v = theta[i];
        if (v < lo[i]) {
            v = lo[i];
            st |= EMPC_STATUS_CLAMPED;
        } else if (v > hi[i]) {
            v = hi[i];
            st |= EMPC_STATUS_CLAMPED;
        }
        theta_c[i] = v;
    }
    return st;
}

/* Output saturation to [lo, hi]. */
static void empc_law_clip_q31(const q31_t *lo, const q31_t *hi, q31_t *u, uint16_t n)
{
    uint16_t i;
    for (i = 0u; i < n; ++i) {
        if (u[i] < lo[i]) {
            u[i] = lo[i];
        } else if (u[i] > hi[i]) {
            u[i] = hi[i];
        }
    }
}

static void empc_law_copy_q31(const q31_t *src, q31_t *u, uint16_t n)
{
    uint16_t i;
    for (i = 0u; i < n; ++i) {
        u[i] = src[i];
    }
}

/* sum_j C_j X_j <= D, exact: every product is below 2^62 in magnitude and the rows satisfy
 * sum_j |C_j| <= 2^30 + p/2, so the partial sums stay below 2^62 too. */
static int empc_law_le_q31(const q31_t *coef, q63_t off, const q31_t *x, uint16_t n)
{
    q63_t acc = 0;
    uint16_t j;
    for (j = 0u; j < n; ++j) {
        acc += (q63_t)coef[j] * (q63_t)x[j];
    }
    return acc <= off;
}

empc_status_t empc_law_eval_q31(const empc_law_q31_t *law, const q31_t *theta,
                                q31_t *theta_c, q31_t *u, uint16_t *law_index)
{
    empc_status_t st;
    const uint16_t p = law->n_param;
    empc_affine_q31_t op;
    uint16_t leaf;
    uint16_t i;
    if (law_index != 0) {
        *law_index = EMPC_LAW_NONE;
    }
    if (p > 255u || law->n_out > 255u) {
        empc_law_copy_q31(law->u_safe, u, law->n_out);
        return EMPC_STATUS_BAD_ARG;
    }
    st = empc_law_clamp_q31(law->theta_min, law->theta_max, theta, theta_c, p);
#define EMPC_LAW_TEST_Q31(h) \
    empc_law_le_q31(law->plane_coef + (uint32_t)(h) * p, law->plane_off[h], theta_c, p)
    EMPC_LAW_WALK_(law, EMPC_LAW_TEST_Q31, leaf);
#undef EMPC_LAW_TEST_Q31
    if (leaf == EMPC_LAW_NONE) {
        empc_law_copy_q31(law->u_safe, u, law->n_out);
        return st | EMPC_STATUS_BAD_ARG;
    }
    for (i = 0u; i < law->n_feas; ++i) {
        if (!empc_law_le_q31(law->feas_coef + (uint32_t)i * p, law->feas_off[i], theta_c, p)) {
            st |= EMPC_STATUS_FALLBACK;
            break;
        }
    }
    op.n_out = (uint8_t)law->n_out;
    op.n_in = (uint8_t)p;
    op.coef = law->law_coef + (uint32_t)leaf * law->n_out * p;
    op.bias = law->law_bias + (uint32_t)leaf * law->n_out;
    op.rsh = law->law_rsh + (uint32_t)leaf * law->n_out;
    empc_affine_q31(&op, theta_c, (uint8_t)p, 0, u, &st);
    empc_law_clip_q31(law->u_min, law->u_max, u, law->n_out);
    if (law_index != 0) {
        *law_index = leaf;
    }
    return st;
}

/* ------------------------------------------------------------------------ Q15 coefficients */

static int empc_law_le_q15(const q15_t *coef, q63_t off, const q31_t *x, uint16_t n)
{
    q63_t acc = 0;
    uint16_t j;
    for (j = 0u; j < n; ++j) {
        acc += (q63_t)coef[j] * (q63_t)x[j];
    }
    return acc <= off;
}

empc_status_t empc_law_eval_q15(const empc_law_q15_t *law, const q31_t *theta,
                                q31_t *theta_c, q31_t *u, uint16_t *law_index)
{
    empc_status_t st;
    const uint16_t p = law->n_param;
    uint16_t leaf;
    uint16_t i;
    uint16_t j;
    if (law_index != 0) {
        *law_index = EMPC_LAW_NONE;
    }
    if (p > 255u || law->n_out > 255u) {
        empc_law_copy_q31(law->u_safe, u, law->n_out);
        return EMPC_STATUS_BAD_ARG;
    }
    st = empc_law_clamp_q31(law->theta_min, law->theta_max, theta, theta_c, p);
#define EMPC_LAW_TEST_Q15(h) \
    empc_law_le_q15(law->plane_coef + (uint32_t)(h) * p, law->plane_off[h], theta_c, p)
    EMPC_LAW_WALK_(law, EMPC_LAW_TEST_Q15, leaf);
#undef EMPC_LAW_TEST_Q15
    if (leaf == EMPC_LAW_NONE) {
        empc_law_copy_q31(law->u_safe, u, law->n_out);
        return st | EMPC_STATUS_BAD_ARG;
    }
    for (i = 0u; i < law->n_feas; ++i) {
        if (!empc_law_le_q15(law->feas_coef + (uint32_t)i * p, law->feas_off[i], theta_c, p)) {
            st |= EMPC_STATUS_FALLBACK;
            break;
        }
    }
    for (i = 0u; i < law->n_out; ++i) {
        const uint32_t row = (uint32_t)leaf * law->n_out + i;
        const q15_t *c = law->law_coef + row * p;
        q63_t acc = law->law_bias[row];
        for (j = 0u; j < p; ++j) {
            acc += (q63_t)c[j] * (q63_t)theta_c[j];
        }
        u[i] = empc_sat_q31(empc_rshift_round_q63(acc, law->law_rsh[row]), &st);
    }
    empc_law_clip_q31(law->u_min, law->u_max, u, law->n_out);
    if (law_index != 0) {
        *law_index = leaf;
    }
    return st;
}
