/**
 * @file empc_supervisor.c
 * @brief Phase supervisor (see empc_supervisor.h).
 */
#include "empc_supervisor.h"

static int empc_compare(float32_t v, uint8_t op, float32_t rhs)
{
    /* Every comparison with NaN is false, so a NaN signal never fires a switch. */
    switch (op) {
    case EMPC_OP_GE: return v >= rhs;
    case EMPC_OP_LE: return v <= rhs;
    case EMPC_OP_GT: return v > rhs;
    case EMPC_OP_LT: return v < rhs;
    default: return 0;
    }
}

EMPC_RAMFUNC int empc_supervisor_select(const empc_supervisor_t *sup, uint8_t phase, const float32_t *s,
                           uint32_t samples_in_phase)
{
    uint8_t i, j, n_s;
    if (sup == 0 || s == 0) {
        return -1;
    }
    n_s = sup->n_signal[phase];
    for (i = 0; i < sup->n_switch; i++) {
        const empc_switch_t *sw = &sup->switches[i];
        int holds = 1;
        if (sw->source != phase) {
            continue;
        }
        for (j = 0; j < sw->n_cond && holds; j++) {
            const empc_condition_t *c = &sup->conditions[sw->first + j];
            if (c->kind == 1u) {
                holds = empc_compare((float32_t)samples_in_phase, c->op, c->rhs);
            } else if ((uint16_t)c->first + c->n <= n_s) {
                const float32_t *w = &sup->weights[c->offset];
                const float32_t *x = &s[c->first];
                float32_t acc = 0.0f;
                uint8_t k;
                for (k = 0; k < c->n; k++) {
                    acc += w[k] * x[k];
                }
                holds = empc_compare(acc, c->op, c->rhs);
            } else {
                holds = 0;
            }
        }
        if (holds) {
            return (int)i;
        }
    }
    return -1;
}
