/**
 * @file empc_fixed.h
 * @brief Fixed-point arithmetic of empc: one rounding rule, symmetric saturation, affine rows.
 *
 * Rounding rule (the only one in empc, mirrored bit-exactly by empc.observer.fixed):
 * round half away from zero, then saturate symmetrically to [-(2^31-1), 2^31-1] and raise
 * EMPC_STATUS_SATURATED. Every operation is defined for every input (no signed overflow, no
 * shift of a negative value).
 */
#ifndef EMPC_FIXED_H
#define EMPC_FIXED_H

#include "empc_types.h"

/**
 * @brief Affine operator out = sat(rnd((F in + B) 2^-rsh)), one row per output.
 *
 * coef is row-major n_out x n_in Q31 fractions, bias (may be NULL) is in accumulator units,
 * rsh[i] in [0, 62] the right shift of row i. Generated tables satisfy
 * sum_j |F_ij| 2^31 + |B_i| <= 2^62, so the 64-bit accumulator cannot overflow.
 */
typedef struct {
    uint8_t n_out;
    uint8_t n_in;
    const q31_t *coef;
    const q63_t *bias;
    const uint8_t *rsh;
} empc_affine_q31_t;

/**
 * @brief Round half away from zero: rnd(acc * 2^-k).
 * @param[in] acc  accumulator
 * @param[in] k    right shift, 0..62 (larger values are treated as 62)
 * @return the rounded value (|result| <= 2^63 - 1)
 *
 * Scaling and overflow: computed on the unsigned magnitude as (m >> k) + ((m >> (k-1)) & 1),
 * which equals floor((m + 2^(k-1)) / 2^k) without overflow; INT64_MIN is defined (clamped to
 * -(2^63 - 1) for k = 0). No shift of a negative value.
 */
q63_t empc_rshift_round_q63(q63_t acc, uint8_t k);

/**
 * @brief Symmetric saturation of a 64-bit value to q31_t.
 * @param[in]     v   value
 * @param[in,out] st  EMPC_STATUS_SATURATED is or-ed in when v was clipped
 */
q31_t empc_sat_q31(q63_t v, empc_status_t *st);

/**
 * @brief Saturating a + b - c in q31_t.
 *
 * Scaling and overflow: all three in the same format; the sum is exact in 64 bits and
 * saturated once (EMPC_STATUS_SATURATED).
 */
q31_t empc_add3_sat_q31(q31_t a, q31_t b, q31_t c, empc_status_t *st);

/**
 * @brief Evaluate an affine operator on the concatenated input [a; b].
 *
 * @param[in]     op   the operator
 * @param[in]     a    first na inputs
 * @param[in]     na   length of a (na <= op->n_in)
 * @param[in]     b    remaining op->n_in - na inputs (NULL: they are taken as 0)
 * @param[out]    out  op->n_out outputs (must not alias a or b)
 * @param[in,out] st   status bits
 *
 * Scaling and overflow: inputs are q31 values of their own power-of-two ranges; each
 * product F_ij * in_j is exact in 64 bits (|.| < 2^62); the products and the bias are summed
 * in a 64-bit accumulator with wrap-around (unsigned) arithmetic, which is exact when the
 * table bound sum_j |F_ij| 2^31 + |B_i| <= 2^62 holds (true for generated tables), and
 * defined otherwise. The accumulator is shifted right by rsh[i] with rounding half away from
 * zero and saturated once, at the end, to [-(2^31-1), 2^31-1].
 */
void empc_affine_q31(const empc_affine_q31_t *op, const q31_t *a, uint8_t na,
                     const q31_t *b, q31_t *out, empc_status_t *st);

/**
 * @brief Convert a float32 measurement to q31 with a validity check.
 *
 * @param[in]  v      value
 * @param[in]  scale  2^(31-E) of the channel format (exact power of two)
 * @param[in]  lo,hi  valid range (inside +-2^E)
 * @param[out] out    q31 value (0 when invalid)
 * @return EMPC_STATUS_OK, EMPC_STATUS_MEAS_NAN (NaN/Inf) or EMPC_STATUS_MEAS_RANGE
 *
 * Scaling and overflow: v*scale is exact in double; after the range check |v*scale| < 2^31,
 * so rounding half away from zero (computed as truncation of |v*scale| + 0.5) is exact and
 * the result is saturated to +-(2^31-1). Do not compile with -ffast-math (NaN checks).
 */
empc_status_t empc_q31_from_f32(float v, float scale, float lo, float hi, q31_t *out);

/** @brief Physical value of a q31 number: X / scale (scale = 2^(31-E)). */
float empc_f32_from_q31(q31_t x, float scale);

#endif /* EMPC_FIXED_H */
