/**
 * @file test_supervisor.c
 * @brief C unit tests of the phase supervisor: order, conjunction, timers, NaN.
 */
#include <stdio.h>

#include "empc_supervisor.h"

static int failures = 0;

#define CHECK_EQ(got, want)                                                            \
    do {                                                                               \
        int g_ = (got), w_ = (want);                                                   \
        if (g_ != w_) {                                                                \
            printf("%s:%d: %s = %d, expected %d\n", __FILE__, __LINE__, #got, g_, w_); \
            failures++;                                                                \
        }                                                                              \
    } while (0)

/* Two phases with 2 states and 1 input each (n_s = 3).
 * switch 0: phase 0 -> 1 when x0 >= 1 and x1 < 0
 * switch 1: phase 0 -> 1 when samples_in_phase >= 10 (timer)
 * switch 2: phase 1 -> 0 when x0 + u_prev <= -2                                  */
static const empc_switch_t switches[3] = { { 0u, 1u, 0u, 2u }, { 0u, 1u, 2u, 1u }, { 1u, 0u, 3u, 1u } };
/* the same tables with switch 2 on the out-of-range span */
static const empc_switch_t switches_bad[3] = { { 0u, 1u, 0u, 2u }, { 0u, 1u, 2u, 1u }, { 1u, 0u, 4u, 1u } };
/* linear conditions store the span of their nonzero weights: x0 (first 0, n 1), x1 (first 1,
 * n 1), x0 + u_prev (first 0, n 3: [1 0 1]); condition 4 has a span past n_s (never holds) */
static const empc_condition_t conditions[5] = {
    { 0u, EMPC_OP_GE, 0u, 1u, 0u, 1.0f }, { 0u, EMPC_OP_LT, 1u, 1u, 1u, 0.0f },
    { 1u, EMPC_OP_GE, 0u, 0u, 0u, 10.0f }, { 0u, EMPC_OP_LE, 0u, 3u, 2u, -2.0f },
    { 0u, EMPC_OP_LE, 2u, 2u, 2u, 100.0f } };
static const float32_t weights[5] = { 1.0f, 1.0f, 1.0f, 0.0f, 1.0f };
static const uint8_t n_signal[2] = { 3u, 3u };
static const empc_supervisor_t sup = { 3u, switches, conditions, weights, n_signal };
static const empc_supervisor_t sup_bad = { 3u, switches_bad, conditions, weights, n_signal };

int main(void)
{
    float32_t s[3];
    float32_t nan_value = 0.0f;
    s[0] = 1.5f; s[1] = -0.1f; s[2] = 0.0f;
    CHECK_EQ(empc_supervisor_select(&sup, 0u, s, 0u), 0);   /* both conditions hold */
    s[1] = 0.1f;
    CHECK_EQ(empc_supervisor_select(&sup, 0u, s, 0u), -1);  /* the conjunction fails */
    CHECK_EQ(empc_supervisor_select(&sup, 0u, s, 9u), -1);
    CHECK_EQ(empc_supervisor_select(&sup, 0u, s, 10u), 1);  /* the timer fires */
    s[1] = -0.1f;
    CHECK_EQ(empc_supervisor_select(&sup, 0u, s, 10u), 0);  /* table order: switch 0 first */
    s[0] = -1.0f; s[2] = -1.0f;
    CHECK_EQ(empc_supervisor_select(&sup, 1u, s, 0u), 2);   /* x0 + u_prev = -2 <= -2 */
    s[2] = -0.5f;
    CHECK_EQ(empc_supervisor_select(&sup, 1u, s, 0u), -1);
    s[2] = -1.0f;
    CHECK_EQ(empc_supervisor_select(&sup_bad, 1u, s, 0u), -1); /* span past n_s: never holds */
    nan_value = nan_value / nan_value;                      /* NaN never fires a linear guard */
    s[0] = nan_value; s[1] = -0.1f;
    CHECK_EQ(empc_supervisor_select(&sup, 0u, s, 0u), -1);
    s[0] = 1.5f; s[1] = -0.1f; s[2] = nan_value;            /* ... whose span holds the NaN: */
    CHECK_EQ(empc_supervisor_select(&sup, 0u, s, 0u), 0);   /* x0 >= 1, x1 < 0 skip u_prev */
    CHECK_EQ(empc_supervisor_select(0, 0u, s, 0u), -1);
    if (failures) {
        printf("%d failed\n", failures);
        return 1;
    }
    printf("test_supervisor: all checks passed\n");
    return 0;
}
