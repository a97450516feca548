/**
 * @file empc_fixed.c
 * @brief Fixed-point arithmetic of empc (see empc_fixed.h for the rounding rule).
 */
#include "empc_fixed.h"

#include <float.h>

#define EMPC_I64_MAX ((int64_t)0x7FFFFFFFFFFFFFFF)

/* Two's-complement reinterpretation of a uint64 as int64 without implementation-defined
 * conversions. */
static int64_t empc_u64_to_s64(uint64_t u)
{
    if (u <= (uint64_t)EMPC_I64_MAX) {
        return (int64_t)u;
    }
    return -(int64_t)(~u) - 1;
}

EMPC_RAMFUNC q63_t empc_rshift_round_q63(q63_t acc, uint8_t k)
{
    uint64_t mag;
    uint64_t r;
    if (k > 62u) {
        k = 62u;
    }
    /* magnitude in unsigned arithmetic: defined for INT64_MIN too */
    mag = (acc < 0) ? (uint64_t)0 - (uint64_t)acc : (uint64_t)acc;
    if (k == 0u) {
        r = mag;
    } else {
        r = (mag >> k) + ((mag >> (k - 1u)) & 1u); /* = floor((mag + 2^(k-1)) / 2^k), no overflow */
    }
    if (r > (uint64_t)EMPC_I64_MAX) {
        r = (uint64_t)EMPC_I64_MAX;
    }
    return (acc < 0) ? -(int64_t)r : (int64_t)r;
}

EMPC_RAMFUNC q31_t empc_sat_q31(q63_t v, empc_status_t *st)
{
    if (v > (q63_t)EMPC_Q31_MAX) {
        *st |= EMPC_STATUS_SATURATED;
        return EMPC_Q31_MAX;
    }
    if (v < -(q63_t)EMPC_Q31_MAX) {
        *st |= EMPC_STATUS_SATURATED;
        return -EMPC_Q31_MAX;
    }
    return (q31_t)v;
}

q31_t empc_add3_sat_q31(q31_t a, q31_t b, q31_t c, empc_status_t *st)
{
    return empc_sat_q31((q63_t)a + (q63_t)b - (q63_t)c, st);
}

EMPC_RAMFUNC void empc_affine_q31(const empc_affine_q31_t *op, const q31_t *a, uint8_t na,
                     const q31_t *b, q31_t *out, empc_status_t *st)
{
    uint8_t i;
    uint8_t j;
    for (i = 0u; i < op->n_out; ++i) {
        const q31_t *row = op->coef + (uint32_t)i * op->n_in;
        uint64_t acc = (op->bias != 0) ? (uint64_t)op->bias[i] : 0u;
        for (j = 0u; j < op->n_in; ++j) {
            q31_t x = (j < na) ? a[j] : ((b != 0) ? b[j - na] : 0);
            acc += (uint64_t)((q63_t)row[j] * (q63_t)x);
        }
        out[i] = empc_sat_q31(empc_rshift_round_q63(empc_u64_to_s64(acc), op->rsh[i]), st);
    }
}

empc_status_t empc_q31_from_f32(float v, float scale, float lo, float hi, q31_t *out)
{
    double s;
    int64_t r;
    *out = 0;
    if (v != v || v > FLT_MAX || v < -FLT_MAX) {
        return EMPC_STATUS_MEAS_NAN;
    }
    if (!(v >= lo && v <= hi)) {
        return EMPC_STATUS_MEAS_RANGE;
    }
    s = (double)v * (double)scale;
    if (!(s < 2147483648.0 && s > -2147483648.0)) {
        return EMPC_STATUS_MEAS_RANGE; /* range inconsistent with the format */
    }
    if (s >= 0.0) {
        r = (int64_t)(s + 0.5);
    } else {
        r = -(int64_t)(-s + 0.5);
    }
    if (r > (int64_t)EMPC_Q31_MAX) {
        r = (int64_t)EMPC_Q31_MAX;
    } else if (r < -(int64_t)EMPC_Q31_MAX) {
        r = -(int64_t)EMPC_Q31_MAX;
    }
    *out = (q31_t)r;
    return EMPC_STATUS_OK;
}

float empc_f32_from_q31(q31_t x, float scale)
{
    return (float)((double)x / (double)scale);
}
