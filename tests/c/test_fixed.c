/**
 * @file test_fixed.c
 * @brief C unit tests of the fixed-point primitives: the rounding rule and saturation.
 *
 * Exit status 0 when every check passes; each failure prints the line and the values.
 */
#include <stdio.h>
#include <stdint.h>

#include "empc_fixed.h"

static int failures = 0;

#define CHECK_EQ(got, want)                                                              \
    do {                                                                                 \
        long long g_ = (long long)(got), w_ = (long long)(want);                         \
        if (g_ != w_) {                                                                  \
            printf("%s:%d: %s = %lld, expected %lld\n", __FILE__, __LINE__, #got, g_, w_); \
            failures++;                                                                  \
        }                                                                                \
    } while (0)

int main(void)
{
    empc_status_t st = EMPC_STATUS_OK;
    /* round half away from zero: 2.5 -> 3, -2.5 -> -3, 2.25 -> 2, -2.75 -> -3 */
    CHECK_EQ(empc_rshift_round_q63(10, 2), 3);
    CHECK_EQ(empc_rshift_round_q63(-10, 2), -3);
    CHECK_EQ(empc_rshift_round_q63(9, 2), 2);
    CHECK_EQ(empc_rshift_round_q63(-11, 2), -3);
    CHECK_EQ(empc_rshift_round_q63(7, 0), 7);
    CHECK_EQ(empc_rshift_round_q63(-1, 1), -1);
    CHECK_EQ(empc_rshift_round_q63(1, 1), 1);
    /* the most negative accumulator is defined too */
    CHECK_EQ(empc_rshift_round_q63(INT64_MIN, 62), -2);
    CHECK_EQ(empc_rshift_round_q63(INT64_MAX, 62), 2);
    /* symmetric saturation with a flag */
    CHECK_EQ(empc_sat_q31((q63_t)1 << 40, &st), EMPC_Q31_MAX);
    CHECK_EQ(st & EMPC_STATUS_SATURATED, EMPC_STATUS_SATURATED);
    st = EMPC_STATUS_OK;
    CHECK_EQ(empc_sat_q31(-((q63_t)1 << 40), &st), -EMPC_Q31_MAX);
    CHECK_EQ(empc_sat_q31(12345, &st), 12345);
    CHECK_EQ(empc_sat_q31(-(q63_t)EMPC_Q31_MAX - 1, &st), -EMPC_Q31_MAX);
    st = EMPC_STATUS_OK;
    CHECK_EQ(empc_add3_sat_q31(EMPC_Q31_MAX, EMPC_Q31_MAX, -EMPC_Q31_MAX, &st), EMPC_Q31_MAX);
    CHECK_EQ(st & EMPC_STATUS_SATURATED, EMPC_STATUS_SATURATED);
    st = EMPC_STATUS_OK;
    CHECK_EQ(empc_add3_sat_q31(5, 7, 2, &st), 10);
    CHECK_EQ(st, EMPC_STATUS_OK);
    if (failures) {
        printf("%d failed\n", failures);
        return 1;
    }
    printf("test_fixed: all checks passed\n");
    return 0;
}
