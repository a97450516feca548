/**
 * @file empc_controller.c
 * @brief One sample of a hybrid explicit-MPC controller (see empc_controller.h).
 */
#include "empc_controller.h"

empc_status_t empc_ctl_init(const empc_ctl_t *c, empc_ctl_hdr_t *h, void *obs)
{
    uint8_t i;
    if (c == 0 || h == 0 || obs == 0 || c->initial >= c->n_phase || c->nu > EMPC_CTL_MAX_U) {
        return EMPC_STATUS_BAD_ARG;
    }
    h->phase = c->initial;
    h->law_index = 0xFFFFu;
    h->samples_in_phase = 0u;
    h->status = EMPC_STATUS_OK;
    for (i = 0; i < EMPC_CTL_MAX_U; i++) {
        h->u_prev[i] = 0.0f;
    }
    for (i = 0; i < EMPC_CTL_MAX_THETA; i++) {
        h->theta[i] = 0.0f;
    }
    return c->ops.init(obs, c->initial);
}

empc_status_t empc_ctl_step(const empc_ctl_t *c, empc_ctl_hdr_t *h, void *obs, const float32_t *y,
                                         float32_t *u)
{
    return empc_ctl_step_p(c, h, obs, y, u);
}

EMPC_RAMFUNC empc_status_t empc_ctl_theta_q31(uint8_t p, const float32_t *theta_scale, const float32_t *theta,
                                q31_t *tq, uint8_t nu, float32_t *u, uint16_t *law_index)
{
    uint8_t j;
    for (j = 0; j < p; j++) {
        const float32_t v = theta[j];
        float32_t x;
        if (!(v == v) || v > 3.4028234e38f || v < -3.4028234e38f) {
            for (j = 0; j < nu; j++) {
                u[j] = 0.0f;
            }
            if (law_index != 0) {
                *law_index = 0xFFFFu;
            }
            return EMPC_STATUS_FALLBACK | EMPC_STATUS_MEAS_NAN;
        }
        /* theta_scale is a power of two, so x is exact (or +-Inf, saturated below) and all
         * in float32: a Cortex-M4F has no double-precision unit */
        x = v * theta_scale[j];
        if (x >= 2147483648.0f) {
            tq[j] = (q31_t)2147483647;
        } else if (x <= -2147483648.0f) {
            tq[j] = (q31_t)(-2147483647);
        } else {
            /* |x| < 2^31: truncation is defined; x - t is the exact fractional part */
            q31_t t = (q31_t)x;
            const float32_t r = x - (float32_t)t;
            if (r >= 0.5f) {
                ++t;
            } else if (r <= -0.5f) {
                --t;
            }
            tq[j] = t;
        }
    }
    return EMPC_STATUS_OK;
}

EMPC_RAMFUNC void empc_ctl_u_f32(uint8_t nu, const float32_t *u_unscale, const q31_t *uq, float32_t *u)
{
    uint8_t j;
    for (j = 0; j < nu; j++) {
        /* one rounding (int32 to float32); the power-of-two scale is exact */
        u[j] = (float32_t)uq[j] * u_unscale[j];
    }
}
