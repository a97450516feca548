/**
 * @file empc_controller.h
 * @brief One sample of a hybrid explicit-MPC controller: observer, supervisor, law.
 *
 * At every sample, in this order:
 *  1. the observer corrects with the (delayed) readings y and predicts the current
 *     estimate xhat over the delay (empc_observer.h);
 *  2. the supervisor picks the first switch leaving the current phase whose guards hold on
 *     s = [xhat; u_prev] (empc_supervisor.h); if one fires, the observer applies its reset
 *     (switch i is observer reset i) and the phase changes;
 *  3. theta = [xhat; u_prev; r_phase] goes through the phase's explicit law (clamp to the
 *     box, tree walk, affine law, saturation; empc_law.h);
 *  4. the observer records the applied input.
 * The generated glue binds the observer and the laws through the function pointers of
 * empc_ctl_ops_t; the algorithm lives here. C99, no malloc, no stdio, no globals.
 *
 * Status: the or of the observer's, the supervisor's and the law's bits (empc_types.h);
 * EMPC_STATUS_BAD_ARG (output u_safe) when the controller's header or the observer's state is
 * corrupted: no law is applied to a stale estimate. The state stays as it is (a later call
 * again gives u_safe and BAD_ARG); the caller recovers by re-initialising (<name>_init).
 */
#ifndef EMPC_CONTROLLER_H
#define EMPC_CONTROLLER_H

#include "empc_types.h"
#include "empc_supervisor.h"

/** Largest sizes a controller may have (the generator checks them). */
#define EMPC_CTL_MAX_X 32
#define EMPC_CTL_MAX_U 4
#define EMPC_CTL_MAX_THETA 48

/** A phase's law: theta -> saturated u. */
typedef empc_status_t (*empc_ctl_law_fn)(const float32_t *theta, float32_t *u, uint16_t *law_index);

/**
 * @brief A Q31 law on a float32 parameter, in two halves around the generated adapter's direct
 * call of its law (no function pointer, so the call graph stays acyclic for stack analysis).
 *
 * empc_ctl_theta_q31: theta_j is converted to q31 as round(theta_j * theta_scale[j])
 * (theta_scale = 2^(31-E_j)), saturated to +-(2^31-1) (a parameter that far out is clamped by
 * the law anyway). A NaN or +-Inf parameter gives u[0..nu) = 0, *law_index = 0xFFFF and
 * EMPC_STATUS_FALLBACK | EMPC_STATUS_MEAS_NAN (tq partly written; the caller substitutes its
 * safe output). empc_ctl_u_f32: u_i = U_i * u_unscale[i] (2^(F_i-31)).
 * Scaling and overflow: theta_scale and u_unscale are powers of two (as generated), so the
 * products are exact in float32 (no double arithmetic: a Cortex-M4F has no double unit); the
 * product is saturated before the conversion to an integer, so the conversion is always
 * defined; rounding is half away from zero as in empc_fixed.h (truncate, then compare the
 * exact fractional part with 1/2).
 */
empc_status_t empc_ctl_theta_q31(uint8_t p, const float32_t *theta_scale, const float32_t *theta,
                                q31_t *tq, uint8_t nu, float32_t *u, uint16_t *law_index);
/** @brief u_i = uq_i * u_unscale[i] (see empc_ctl_theta_q31). */
void empc_ctl_u_f32(uint8_t nu, const float32_t *u_unscale, const q31_t *uq, float32_t *u);

/** Observer entry points (float32 estimates), bound to the generated observer. */
typedef struct {
    empc_status_t (*init)(void *obs, uint8_t mode);
    empc_status_t (*step)(void *obs, const float32_t *y, float32_t *xhat);
    empc_status_t (*reset)(void *obs, uint8_t reset, float32_t *xhat);
    empc_status_t (*input)(void *obs, const float32_t *u);
} empc_ctl_ops_t;

/** Constant description of a controller (generated). */
typedef struct {
    uint8_t n_phase;
    uint8_t nu;
    uint8_t initial;
    const uint8_t *nx;                 /**< [n_phase] states of each phase */
    const uint8_t *n_ref;              /**< [n_phase] reference parameters of each phase */
    const float32_t *const *ref;       /**< [n_phase] reference values */
    const empc_ctl_law_fn *law;        /**< [n_phase] */
    const empc_supervisor_t *sup;
    const uint8_t *switch_target;      /**< [n_switch] target phase (copy of sup->switches) */
    const float32_t *u_safe;           /**< [nu] output when the header is corrupted */
    empc_ctl_ops_t ops;
} empc_ctl_t;

/** Caller-owned runtime state besides the observer's. */
typedef struct {
    uint8_t phase;
    uint16_t law_index;
    uint32_t samples_in_phase;
    empc_status_t status;
    float32_t u_prev[EMPC_CTL_MAX_U];
    float32_t theta[EMPC_CTL_MAX_THETA]; /**< [xhat; u_prev; r] the law used last: the observer
                                              writes the estimate into its first nx entries */
} empc_ctl_hdr_t;

/**
 * @brief Start in the initial phase with zero estimate and u_prev = 0.
 */
empc_status_t empc_ctl_init(const empc_ctl_t *c, empc_ctl_hdr_t *h, void *obs);

/**
 * @brief One sample (see the file comment).
 * @param[in]     c    controller description
 * @param[in,out] h    runtime state
 * @param[in,out] obs  the observer's state
 * @param[in]     y    readings (delayed, as the sensors deliver them)
 * @param[out]    u    nu saturated outputs
 */
empc_status_t empc_ctl_step(const empc_ctl_t *c, empc_ctl_hdr_t *h, void *obs, const float32_t *y,
                            float32_t *u);

/* ------------------------------------------------------------------------------------------
 * One sample, as a static inline function: empc_ctl_step calls it with any controller; a
 * generated controller's <name>_step with the address of its own static const empc_ctl_t, so
 * the compiler reads the sizes, the supervisor's tables and the observer's entry points at
 * compile time (direct calls instead of calls through the ops pointers, the switch scan
 * unrolled). Same operations in the same order in both cases: the results are bit-identical.
 * ------------------------------------------------------------------------------------------ */
static inline void empc_ctl_safe_(const empc_ctl_t *c, float32_t *u)
{
    uint8_t i;
    for (i = 0; i < c->nu; i++) {
        u[i] = c->u_safe[i];
    }
}

/* theta = [xhat; u_prev; r_phase] of `phase` fits in the header (and the estimate in its
 * first EMPC_CTL_MAX_X entries) */
static inline int empc_ctl_fits_(const empc_ctl_t *c, uint8_t phase)
{
    const uint8_t nx = c->nx[phase];
    return nx <= EMPC_CTL_MAX_X && (uint16_t)nx + c->nu + c->n_ref[phase] <= EMPC_CTL_MAX_THETA;
}

/* theta[nx .. nx + nu) = u_prev; the observer writes xhat into theta[0 .. nx) itself */
static inline void empc_ctl_theta_u_(const empc_ctl_t *c, empc_ctl_hdr_t *h)
{
    float32_t *t = h->theta + c->nx[h->phase];
    uint8_t i;
    for (i = 0; i < c->nu; i++) {
        t[i] = h->u_prev[i];
    }
}

static inline empc_status_t empc_ctl_step_p(const empc_ctl_t *c, empc_ctl_hdr_t *h, void *obs,
                                             const float32_t *y, float32_t *u)
{
    empc_status_t st;
    uint8_t nx, nr, i;
    int sw;
    if (c == 0 || h == 0 || obs == 0 || y == 0 || u == 0) {
        return EMPC_STATUS_BAD_ARG;
    }
    if (h->phase >= c->n_phase || !empc_ctl_fits_(c, h->phase)) {
        empc_ctl_safe_(c, u);
        h->status = EMPC_STATUS_BAD_ARG;
        return h->status;
    }
    /* 1. observer: the estimate goes straight into the head of theta */
    st = c->ops.step(obs, y, h->theta);
    if ((st & EMPC_STATUS_BAD_ARG) != 0u) {
        /* a corrupted observer state: the estimate in theta is stale, so no law is applied to
         * it; the safe output (recorded as the applied input) until the caller re-inits */
        empc_ctl_safe_(c, u);
        for (i = 0; i < c->nu; i++) {
            h->u_prev[i] = u[i];
        }
        h->status = st;
        return st;
    }
    /* 2. supervisor, on s = [xhat; u_prev], the head of the law's theta */
    empc_ctl_theta_u_(c, h);
    sw = empc_supervisor_select_p(c->sup, h->phase, h->theta, h->samples_in_phase);
    if (sw >= 0) {
        /* the reset maps the estimate in place (and may change its size) */
        empc_status_t rs = c->ops.reset(obs, (uint8_t)sw, h->theta);
        st |= rs;
        if ((rs & EMPC_STATUS_BAD_ARG) == 0u) {
            h->phase = c->switch_target[sw];
            h->samples_in_phase = 0u;
            if (h->phase >= c->n_phase || !empc_ctl_fits_(c, h->phase)) {
                empc_ctl_safe_(c, u);
                h->status = st | EMPC_STATUS_BAD_ARG;
                return h->status;
            }
            empc_ctl_theta_u_(c, h);
        }
    }
    /* 3. law on theta = [xhat; u_prev; r_phase] */
    nx = c->nx[h->phase];
    nr = c->n_ref[h->phase];
    for (i = 0; i < nr; i++) {
        h->theta[nx + c->nu + i] = c->ref[h->phase][i];
    }
    {
        empc_status_t ls = c->law[h->phase](h->theta, u, &h->law_index);
        if ((ls & EMPC_STATUS_MEAS_NAN) != 0u) {
            empc_ctl_safe_(c, u);
        }
        st |= ls;
    }
    /* 4. the applied input */
    st |= c->ops.input(obs, u);
    for (i = 0; i < c->nu; i++) {
        h->u_prev[i] = u[i];
    }
    if (h->samples_in_phase < 0xFFFFFFFFu) {
        h->samples_in_phase++;
    }
    h->status = st;
    return st;
}

#endif /* EMPC_CONTROLLER_H */
