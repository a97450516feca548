/**
 * @file empc_obs_kernels.h
 * @brief Internal to empc_obs_f32.c: the float32 kernel library of the observer (short copies,
 *        the dense column-major operator kernels cm_f32 and the fused pair cm2_f32).
 *
 * Header-only on purpose: the kernels are static functions of the one translation unit that
 * uses them, so the compiler sees callers and callees together (direct calls, no exported
 * symbols); include it from one .c file only.
 */
#ifndef EMPC_OBS_KERNELS_H
#define EMPC_OBS_KERNELS_H

#include "empc_types.h"

/* Functions kept out of line: the dense kernels (inlined into their dispatch they would make one
 * large function with a costly prologue) and the rare paths of input(). */
#if defined(__GNUC__)
#define EMPC_NOINLINE __attribute__((noinline))
#define EMPC_INLINE inline __attribute__((always_inline))
#else
#define EMPC_NOINLINE
#define EMPC_INLINE inline
#endif

/* The placement of the kernels and helpers: EMPC_RAMFUNC (empc_types.h) in the generated glue,
 * which runs the sample; empc_obs_f32.c, whose generic copy the generated controller does not
 * call, defines it empty first so that its copy stays in flash. */
#ifndef EMPC_OBS_HOT_
#define EMPC_OBS_HOT_ EMPC_RAMFUNC
#endif

/* tag[j] = tag[j + 1] for j < n, ascending (as copy_f32) */
static inline void shift_tags(int8_t *tag, uint32_t n)
{
    for (; n > 8u; --n) {
        tag[0] = tag[1];
        ++tag;
    }
    switch (n) {
    case 8u:
        tag[0] = tag[1];
        ++tag;
        /* fall through */
    case 7u:
        tag[0] = tag[1];
        ++tag;
        /* fall through */
    case 6u:
        tag[0] = tag[1];
        ++tag;
        /* fall through */
    case 5u:
        tag[0] = tag[1];
        ++tag;
        /* fall through */
    case 4u:
        tag[0] = tag[1];
        ++tag;
        /* fall through */
    case 3u:
        tag[0] = tag[1];
        ++tag;
        /* fall through */
    case 2u:
        tag[0] = tag[1];
        ++tag;
        /* fall through */
    case 1u:
        tag[0] = tag[1];
        break;
    default:
        break;
    }
}

/* n floats, ascending (so dst may lie below an overlapping src); up to 8 without a loop (the
 * runtime's copies are a few floats: a loop pass costs more than the copy) */
static inline void copy_f32(float *dst, const float *src, uint32_t n)
{
    for (; n > 8u; --n) {
        *dst++ = *src++;
    }
    switch (n) {
    case 8u:
        *dst++ = *src++;
        /* fall through */
    case 7u:
        *dst++ = *src++;
        /* fall through */
    case 6u:
        *dst++ = *src++;
        /* fall through */
    case 5u:
        *dst++ = *src++;
        /* fall through */
    case 4u:
        *dst++ = *src++;
        /* fall through */
    case 3u:
        *dst++ = *src++;
        /* fall through */
    case 2u:
        *dst++ = *src++;
        /* fall through */
    case 1u:
        *dst = *src;
        break;
    default:
        break;
    }
}

/*
 * Dense operators are stored column-major: entry (i, j) of an n-row operator at M[j * n + i],
 * the columns of the a part first, then those of the b part. Every output row i is ONE
 * sequential float accumulator that starts from the first product (na >= 1: every operator has
 * a column on a, init refuses a mode with no state and a table with no measurement),
 *   acc = M_i0 a_0; acc += M_i1 a_1; ...; acc += M_i(na) b_0; ...; acc += c_i,
 * one rounding per product and per sum in exactly this order (that of
 * empc.observer.reference._mv). A kernel carries K <= 8 rows at once (each a_j, b_j is
 * loaded once, the column's K entries are adjacent; one kernel per K, so no row is padded)
 * but never reassociates a row's sum: the result is bit-identical to a plain row loop.
 * Each kernel is its own small function, called directly from a switch on the block height
 * expanded at the caller (no function pointers, no dispatch code around the loops).
 */
#define EMPC_CM_MAC(K, S, xv)                                                               \
    do {                                                                                    \
        const float x_ = (xv);                                                              \
        const float *p_ = M + o;                                                            \
        S##0 += p_[0] * x_;                                                                 \
        if ((K) > 1) { S##1 += p_[1] * x_; }                                                \
        if ((K) > 2) { S##2 += p_[2] * x_; }                                                \
        if ((K) > 3) { S##3 += p_[3] * x_; }                                                \
        if ((K) > 4) { S##4 += p_[4] * x_; }                                                \
        if ((K) > 5) { S##5 += p_[5] * x_; }                                                \
        if ((K) > 6) { S##6 += p_[6] * x_; }                                                \
        if ((K) > 7) { S##7 += p_[7] * x_; }                                                \
        o += ld;                                                                            \
    } while (0)

/* the accumulators of the first column: S_i = M_i0 x (a sum that starts from +0 would cost an
 * addition per row and differ only in the sign of a zero) */
#define EMPC_CM_FIRST(K, S, P, x_)                                                          \
    do {                                                                                    \
        S##0 = (P)[0] * (x_);                                                               \
        if ((K) > 1) { S##1 = (P)[1] * (x_); }                                              \
        if ((K) > 2) { S##2 = (P)[2] * (x_); }                                              \
        if ((K) > 3) { S##3 = (P)[3] * (x_); }                                              \
        if ((K) > 4) { S##4 = (P)[4] * (x_); }                                              \
        if ((K) > 5) { S##5 = (P)[5] * (x_); }                                              \
        if ((K) > 6) { S##6 = (P)[6] * (x_); }                                              \
        if ((K) > 7) { S##7 = (P)[7] * (x_); }                                              \
    } while (0)

/* n columns of the input v (pointer advanced) */
#define EMPC_CM_COLS(K, S, v, n)                                                            \
    do {                                                                                    \
        uint32_t j_;                                                                        \
        for (j_ = (n); j_ != 0u; --j_) {                                                    \
            EMPC_CM_MAC(K, S, *(v)++);                                                      \
        }                                                                                   \
    } while (0)

#define EMPC_CM_DECL(S)                                                                     \
    float S##0 = 0.0f;                                                                      \
    float S##1 = 0.0f;                                                                      \
    float S##2 = 0.0f;                                                                      \
    float S##3 = 0.0f;                                                                      \
    float S##4 = 0.0f;                                                                      \
    float S##5 = 0.0f;                                                                      \
    float S##6 = 0.0f;                                                                      \
    float S##7 = 0.0f

/* out = S (+ c when c is not NULL: the last addition of each row) */
#define EMPC_CM_STORE(K, S, c, out)                                                         \
    do {                                                                                    \
        if ((c) != 0) {                                                                     \
            S##0 += (c)[0];                                                                 \
            if ((K) > 1) { S##1 += (c)[1]; }                                                \
            if ((K) > 2) { S##2 += (c)[2]; }                                                \
            if ((K) > 3) { S##3 += (c)[3]; }                                                \
            if ((K) > 4) { S##4 += (c)[4]; }                                                \
            if ((K) > 5) { S##5 += (c)[5]; }                                                \
            if ((K) > 6) { S##6 += (c)[6]; }                                                \
            if ((K) > 7) { S##7 += (c)[7]; }                                                \
        }                                                                                   \
        (out)[0] = S##0;                                                                    \
        if ((K) > 1) { (out)[1] = S##1; }                                                   \
        if ((K) > 2) { (out)[2] = S##2; }                                                   \
        if ((K) > 3) { (out)[3] = S##3; }                                                   \
        if ((K) > 4) { (out)[4] = S##4; }                                                   \
        if ((K) > 5) { (out)[5] = S##5; }                                                   \
        if ((K) > 6) { (out)[6] = S##6; }                                                   \
        if ((K) > 7) { (out)[7] = S##7; }                                                   \
    } while (0)

/* rows 0 .. K-1 of a block (M, c, out already offset to the block's first row; ld = the
 * operator's row count, the column stride); c may be NULL, b is not read when nb = 0 */
#define EMPC_CM_KERNEL(NAME, K)                                                             \
    static EMPC_NOINLINE EMPC_OBS_HOT_ void NAME(const float *M, uint32_t ld, const float *a,   \
                                                uint32_t na, const float *b, uint32_t nb,   \
                                                const float *c, float *out)                 \
    {                                                                                       \
        uint32_t o = ld; /* offset of the column: a pointer never steps past the table */  \
        const float a0_ = *a++;                                                             \
        EMPC_CM_DECL(s);                                                                    \
        EMPC_CM_FIRST(K, s, M, a0_);                                                        \
        EMPC_CM_COLS(K, s, a, na - 1u);                                                     \
        if (nb != 0u) {                                                                     \
            EMPC_CM_COLS(K, s, b, nb);                                                      \
        }                                                                                   \
        EMPC_CM_STORE(K, s, c, out);                                                        \
    }

EMPC_CM_KERNEL(cm_rows1, 1)
EMPC_CM_KERNEL(cm_rows2, 2)
EMPC_CM_KERNEL(cm_rows3, 3)
EMPC_CM_KERNEL(cm_rows4, 4)
EMPC_CM_KERNEL(cm_rows5, 5)
EMPC_CM_KERNEL(cm_rows6, 6)
EMPC_CM_KERNEL(cm_rows7, 7)
EMPC_CM_KERNEL(cm_rows8, 8)

/* the kernel of n rows, 1 <= n <= 8, expanded at the caller (direct calls: the runtime has no
 * function pointers) */
static EMPC_INLINE void cm_rows(uint32_t n, const float *M, uint32_t ld, const float *a,
                                uint32_t na, const float *b, uint32_t nb, const float *c,
                                float *out)
{
    switch (n) {
    case 1u:
        cm_rows1(M, ld, a, na, b, nb, c, out);
        break;
    case 2u:
        cm_rows2(M, ld, a, na, b, nb, c, out);
        break;
    case 3u:
        cm_rows3(M, ld, a, na, b, nb, c, out);
        break;
    case 4u:
        cm_rows4(M, ld, a, na, b, nb, c, out);
        break;
    case 5u:
        cm_rows5(M, ld, a, na, b, nb, c, out);
        break;
    case 6u:
        cm_rows6(M, ld, a, na, b, nb, c, out);
        break;
    case 7u:
        cm_rows7(M, ld, a, na, b, nb, c, out);
        break;
    case 8u:
        cm_rows8(M, ld, a, na, b, nb, c, out);
        break;
    default:
        break;
    }
}

/* rows in blocks of 8 and the rest (n > 8) */
static EMPC_NOINLINE EMPC_OBS_HOT_ void cm_blocks(uint32_t n, const float *M, const float *a, uint32_t na,
                                    const float *b, uint32_t nb, const float *c, float *out)
{
    uint32_t i = 0u;
    for (; n - i > 8u; i += 8u) {
        cm_rows8(M + i, n, a, na, b, nb, (c != 0) ? c + i : c, out + i);
    }
    if (n != i) {
        cm_rows(n - i, M + i, n, a, na, b, nb, (c != 0) ? c + i : c, out + i);
    }
}

/* out (n rows) = M [a; b] + c, M column-major (n rows); c (n entries) may be NULL, b unused
 * when nb = 0. out must not alias a, b or M (it may be c). */
static EMPC_INLINE void cm_f32(uint32_t n, const float *M, const float *a, uint32_t na,
                               const float *b, uint32_t nb, const float *c, float *out)
{
    if (n - 1u < 8u) {
        cm_rows(n, M, n, a, na, b, nb, c, out);
    } else {
        cm_blocks(n, M, a, na, b, nb, c, out);
    }
}

/* Two operators with the same row count ld and the same inputs, in one pass over the columns:
 * outA = A [a; b_0 .. b_(nbA-1)] + cA and outB = B [a; b_0 .. b_(nbB-1)] + cB, nbB <= nbA
 * (each row as in cm_f32). */
typedef struct {
    const float *A;
    const float *B;
    const float *cA;
    const float *cB;
    float *outA;
    float *outB;
    uint32_t nbA;
    uint32_t nbB;
} cm2_job_t;

#define EMPC_CM2_MAC(K, xv)                                                                 \
    do {                                                                                    \
        const float x_ = (xv);                                                              \
        const float *p_ = M + o;                                                            \
        const float *q_ = B + o;                                                            \
        s0 += p_[0] * x_;                                                                   \
        t0 += q_[0] * x_;                                                                   \
        if ((K) > 1) { s1 += p_[1] * x_; t1 += q_[1] * x_; }                                \
        if ((K) > 2) { s2 += p_[2] * x_; t2 += q_[2] * x_; }                                \
        if ((K) > 3) { s3 += p_[3] * x_; t3 += q_[3] * x_; }                                \
        if ((K) > 4) { s4 += p_[4] * x_; t4 += q_[4] * x_; }                                \
        if ((K) > 5) { s5 += p_[5] * x_; t5 += q_[5] * x_; }                                \
        if ((K) > 6) { s6 += p_[6] * x_; t6 += q_[6] * x_; }                                \
        if ((K) > 7) { s7 += p_[7] * x_; t7 += q_[7] * x_; }                                \
        o += ld;                                                                            \
    } while (0)

/* rows 0 .. K-1 of both operators (pointers of the job offset by i) */
#define EMPC_CM2_KERNEL(NAME, K)                                                            \
    static EMPC_NOINLINE EMPC_OBS_HOT_ void NAME(const cm2_job_t *jb, uint32_t i, uint32_t ld,  \
                                                const float *a, uint32_t na, const float *b) \
    {                                                                                       \
        const float *M = jb->A + i;                                                         \
        const float *B = jb->B + i;                                                         \
        uint32_t o = ld;                                                                    \
        uint32_t j;                                                                         \
        const float a0_ = *a++;                                                             \
        EMPC_CM_DECL(s);                                                                    \
        EMPC_CM_DECL(t);                                                                    \
        EMPC_CM_FIRST(K, s, M, a0_);                                                        \
        EMPC_CM_FIRST(K, t, B, a0_);                                                        \
        for (j = na - 1u; j != 0u; --j) {                                                   \
            EMPC_CM2_MAC(K, *a++);                                                          \
        }                                                                                   \
        for (j = jb->nbB; j != 0u; --j) {                                                   \
            EMPC_CM2_MAC(K, *b++);                                                          \
        }                                                                                   \
        EMPC_CM_COLS(K, s, b, jb->nbA - jb->nbB);                                           \
        EMPC_CM_STORE(K, s, (jb->cA != 0) ? jb->cA + i : jb->cA, jb->outA + i);            \
        EMPC_CM_STORE(K, t, (jb->cB != 0) ? jb->cB + i : jb->cB, jb->outB + i);            \
    }

EMPC_CM2_KERNEL(cm2_rows1, 1)
EMPC_CM2_KERNEL(cm2_rows2, 2)
EMPC_CM2_KERNEL(cm2_rows3, 3)
EMPC_CM2_KERNEL(cm2_rows4, 4)
EMPC_CM2_KERNEL(cm2_rows5, 5)
EMPC_CM2_KERNEL(cm2_rows6, 6)
EMPC_CM2_KERNEL(cm2_rows7, 7)
EMPC_CM2_KERNEL(cm2_rows8, 8)

/* the fused kernel of n rows, 1 <= n <= 8 */
static EMPC_INLINE void cm2_rows(uint32_t n, const cm2_job_t *jb, uint32_t i, uint32_t ld,
                            const float *a, uint32_t na, const float *b)
{
    switch (n) {
    case 1u:
        cm2_rows1(jb, i, ld, a, na, b);
        break;
    case 2u:
        cm2_rows2(jb, i, ld, a, na, b);
        break;
    case 3u:
        cm2_rows3(jb, i, ld, a, na, b);
        break;
    case 4u:
        cm2_rows4(jb, i, ld, a, na, b);
        break;
    case 5u:
        cm2_rows5(jb, i, ld, a, na, b);
        break;
    case 6u:
        cm2_rows6(jb, i, ld, a, na, b);
        break;
    case 7u:
        cm2_rows7(jb, i, ld, a, na, b);
        break;
    case 8u:
        cm2_rows8(jb, i, ld, a, na, b);
        break;
    default:
        break;
    }
}

/* the job (n rows each) in blocks of at most 8 rows; outA, outB must not alias a, b, A, B */
static EMPC_INLINE void cm2_f32(const cm2_job_t *jb, uint32_t n, const float *a, uint32_t na,
                                const float *b)
{
    uint32_t i = 0u;
    if (n - 1u < 8u) {
        cm2_rows(n, jb, 0u, n, a, na, b);
        return;
    }
    for (; n - i > 8u; i += 8u) {
        cm2_rows8(jb, i, n, a, na, b);
    }
    if (n != i) {
        cm2_rows(n - i, jb, i, n, a, na, b);
    }
}


#endif /* EMPC_OBS_KERNELS_H */
