/**
 * @file empc_law.c
 * @brief Explicit MPC law runtime (see empc_law.h for the table layout and status bits).
 */
/* the generic entry point takes p at run time: unrolling its loops would only add code */
#define EMPC_LAW_NO_UNROLL
#include "empc_law.h"

/* ------------------------------------------------------------------------ float32 */

empc_status_t empc_law_eval_f32(const empc_law_f32_t *law, const float32_t *theta,
                                float32_t *theta_c, float32_t *u, uint16_t *law_index)
{
    return empc_law_eval_f32_p(law, theta, theta_c, u, law_index, law->n_param, law->n_feas, 0);
}

empc_status_t empc_law_eval_q31(const empc_law_q31_t *law, const q31_t *theta,
                                q31_t *theta_c, q31_t *u, uint16_t *law_index)
{
    return empc_law_eval_q31_p(law, theta, theta_c, u, law_index, law->n_param);
}

empc_status_t empc_law_eval_q15(const empc_law_q15_t *law, const q31_t *theta,
                                q31_t *theta_c, q31_t *u, uint16_t *law_index)
{
    return empc_law_eval_q15_p(law, theta, theta_c, u, law_index, law->n_param);
}
