/**
 * @file empc_supervisor.h
 * @brief Phase supervisor: which guarded switch, if any, fires at this sample.
 *
 * A switch leaves phase `source` for phase `target` when all of its conditions hold. A
 * condition is either linear in the signal vector s = [x_hat; u_prev] of the source phase,
 *     w . s  op  rhs,
 * or a timer on the number of samples spent in the source phase,
 *     samples_in_phase  op  rhs.
 * Switches are checked in table order; the first that holds fires (at most one per sample).
 * The reset of the estimate is applied by the caller (the observer owns the estimate).
 * Handwritten, copied verbatim into every build output. C99, no allocation, no stdio.
 */
#ifndef EMPC_SUPERVISOR_H
#define EMPC_SUPERVISOR_H

#include "empc_types.h"

/** Comparison operators of a condition. */
enum {
    EMPC_OP_GE = 0, /**< >= */
    EMPC_OP_LE = 1, /**< <= */
    EMPC_OP_GT = 2, /**< >  */
    EMPC_OP_LT = 3  /**< <  */
};

/** One condition: linear (kind 0) on s, or a timer (kind 1) on samples in the phase.
 *  A linear condition stores the span of its nonzero weights only: w . s is
 *  sum_{k < n} weights[offset + k] * s[first + k], accumulated in float32 from +0 in index
 *  order (the weights outside the span are zero, and leaving their products out changes no
 *  sum of finite terms). */
typedef struct {
    uint8_t kind;          /**< 0 linear, 1 timer */
    uint8_t op;            /**< EMPC_OP_* */
    uint8_t first;         /**< linear: first signal of the span */
    uint8_t n;             /**< linear: signals in the span (first + n <= n_s) */
    uint16_t offset;       /**< linear: index of the span's first weight in the weight table */
    float32_t rhs;         /**< right-hand side (timer: in samples) */
} empc_condition_t;

/** One switch source -> target with conditions cond[first .. first + n_cond - 1]. */
typedef struct {
    uint8_t source;
    uint8_t target;
    uint8_t first;
    uint8_t n_cond;
} empc_switch_t;

/** The supervisor's tables (all const, generated). */
typedef struct {
    uint8_t n_switch;
    const empc_switch_t *switches;
    const empc_condition_t *conditions;
    const float32_t *weights;     /**< linear weights, n_s entries per linear condition */
    const uint8_t *n_signal;      /**< per phase: n_s = n_x + n_u of that phase */
} empc_supervisor_t;

/**
 * @brief Index of the first switch leaving `phase` whose conditions all hold, or -1.
 * @param[in] sup               tables
 * @param[in] phase             current phase
 * @param[in] s                 signal vector [x_hat; u_prev] of the current phase
 * @param[in] samples_in_phase  samples since the phase was entered
 * @return switch index, or -1 when none fires. A NaN in the span of a linear condition
 *         makes it false; so does a span that does not fit in n_s.
 */
int empc_supervisor_select(const empc_supervisor_t *sup, uint8_t phase, const float32_t *s,
                           uint32_t samples_in_phase);

/* The selection itself, as a static inline function: empc_supervisor_select calls it with any
 * table; a generated controller (through empc_ctl_step_p) with the address of its own static
 * const table, so the compiler reads the switches and conditions at compile time and unrolls
 * the scan. Same comparisons, same sums in the same order in both cases. */
static inline int empc_compare_(float32_t v, uint8_t op, float32_t rhs)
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

static inline int empc_supervisor_select_p(const empc_supervisor_t *sup, uint8_t phase,
                                           const float32_t *s, uint32_t samples_in_phase)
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
                holds = empc_compare_((float32_t)samples_in_phase, c->op, c->rhs);
            } else if ((uint16_t)c->first + c->n <= n_s) {
                const float32_t *w = &sup->weights[c->offset];
                const float32_t *x = &s[c->first];
                float32_t acc = 0.0f;
                uint8_t k;
                for (k = 0; k < c->n; k++) {
                    acc += w[k] * x[k];
                }
                holds = empc_compare_(acc, c->op, c->rhs);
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

#endif /* EMPC_SUPERVISOR_H */
