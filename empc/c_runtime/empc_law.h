/**
 * @file empc_law.h
 * @brief Explicit MPC law: clamp to the box, binary-search-tree walk, affine law, saturation.
 *
 * Handwritten, copied verbatim into every generated controller. C99, no malloc, no stdio,
 * no globals. A generated controller holds one `static const` table (float32 or Q31) and
 * calls one of the functions below once per sample.
 *
 * Tree layout (both formats): nodes are numbered breadth-first and the two children of a
 * node are adjacent. node_jump[i] == 0 marks a leaf whose law is node_index[i]; otherwise
 * node_index[i] is a hyperplane h and the walk continues at i + node_jump[i] when
 * a_h . theta <= b_h, at i + node_jump[i] + 1 otherwise.
 *
 * Status bits (empc_types.h): EMPC_STATUS_CLAMPED when a parameter was outside the box;
 * EMPC_STATUS_FALLBACK when the clamped parameter fails the feasibility rows (the output is
 * then the law of the tree cell's region, saturated); EMPC_STATUS_FALLBACK |
 * EMPC_STATUS_MEAS_NAN when a float parameter is NaN or +-Inf (output u_safe, law index
 * EMPC_LAW_NONE); EMPC_STATUS_SATURATED when a Q31 law value overflowed the q31 range
 * before the output saturation; EMPC_STATUS_BAD_ARG for an inconsistent table (output
 * u_safe).
 */
#ifndef EMPC_LAW_H
#define EMPC_LAW_H

#include <float.h>

#include "empc_types.h"
#include "empc_fixed.h"

/** Law index reported when no law was evaluated. */
#define EMPC_LAW_NONE ((uint16_t)0xFFFFu)

/**
 * @brief float32 tables of one explicit law (all arrays row-major).
 */
typedef struct {
    uint16_t n_param;             /**< p */
    uint16_t n_out;               /**< n_u */
    uint16_t n_nodes;             /**< tree nodes */
    uint16_t n_planes;            /**< stored hyperplanes */
    uint16_t n_laws;              /**< unique laws */
    uint16_t n_feas;              /**< feasibility rows */
    const float32_t *theta_min;   /**< [p] box */
    const float32_t *theta_max;   /**< [p] */
    const float32_t *u_min;       /**< [n_u] output saturation */
    const float32_t *u_max;       /**< [n_u] */
    const float32_t *u_safe;      /**< [n_u] output for a non-finite parameter */
    const float32_t *plane;       /**< [n_planes][p + 1] rows [a | b] */
    const float32_t *feas;        /**< [n_feas][p + 1] rows [g | h]: feasible iff g.theta <= h */
    const float32_t *law;         /**< [n_laws][n_u][p + 1] rows [K | k_c] */
    const float32_t *law_center;  /**< [n_laws][p] c: u = K (theta - c) + k_c */
    const uint16_t *node_index;   /**< [n_nodes] hyperplane (inner node) or law (leaf) */
    const uint16_t *node_jump;    /**< [n_nodes] offset of the first child, 0 for a leaf */
} empc_law_f32_t;

/**
 * @brief Q31 tables of one explicit law.
 *
 * Parameter j is a q31 X_j standing for X_j 2^(E_j - 31), output i a q31 U_i standing for
 * U_i 2^(F_i - 31); the exponents are properties of the tables (see the generated header).
 */
typedef struct {
    uint16_t n_param;             /**< p (<= 255) */
    uint16_t n_out;               /**< n_u (<= 255) */
    uint16_t n_nodes;
    uint16_t n_planes;
    uint16_t n_laws;
    uint16_t n_feas;
    const q31_t *theta_min;       /**< [p] box, rounded inward */
    const q31_t *theta_max;       /**< [p] */
    const q31_t *u_min;           /**< [n_u] */
    const q31_t *u_max;           /**< [n_u] */
    const q31_t *u_safe;          /**< [n_u] output for an inconsistent table */
    const q31_t *plane_coef;      /**< [n_planes][p] C */
    const q63_t *plane_off;       /**< [n_planes] D: left child iff sum_j C_j X_j <= D */
    const q31_t *feas_coef;       /**< [n_feas][p] */
    const q63_t *feas_off;        /**< [n_feas] */
    const q31_t *law_coef;        /**< [n_laws][n_u][p] */
    const q63_t *law_bias;        /**< [n_laws][n_u] accumulator units */
    const uint8_t *law_rsh;       /**< [n_laws][n_u] right shift of each row */
    const uint16_t *node_index;   /**< [n_nodes] */
    const uint16_t *node_jump;    /**< [n_nodes] */
} empc_law_q31_t;

/**
 * @brief Q15-coefficient tables: as empc_law_q31_t with q15_t coefficient arrays (half the
 * coefficient bytes). Parameters, outputs, offsets and biases stay q31/q63.
 */
typedef struct {
    uint16_t n_param;
    uint16_t n_out;
    uint16_t n_nodes;
    uint16_t n_planes;
    uint16_t n_laws;
    uint16_t n_feas;
    const q31_t *theta_min;
    const q31_t *theta_max;
    const q31_t *u_min;
    const q31_t *u_max;
    const q31_t *u_safe;
    const q15_t *plane_coef;      /**< [n_planes][p] */
    const q63_t *plane_off;       /**< [n_planes] */
    const q15_t *feas_coef;       /**< [n_feas][p] */
    const q63_t *feas_off;        /**< [n_feas] */
    const q15_t *law_coef;        /**< [n_laws][n_u][p] */
    const q63_t *law_bias;        /**< [n_laws][n_u] */
    const uint8_t *law_rsh;       /**< [n_laws][n_u] */
    const uint16_t *node_index;
    const uint16_t *node_jump;
} empc_law_q15_t;

/**
 * @brief One sample of the float32 law.
 *
 * @param[in]  law        tables
 * @param[in]  theta      [p] parameter (physical units)
 * @param[out] theta_c    [p] workspace (must not alias theta); on return the clamped
 *                        parameter minus the centre of the law used
 * @param[out] u          [n_u] saturated output
 * @param[out] law_index  law used (EMPC_LAW_NONE if none); may be NULL
 * @return status bits (see the file comment)
 *
 * Arithmetic: float32 dot products accumulated in float32 in index order. Each law is
 * evaluated about its own centre c (the middle of its regions), u = K (theta - c) + k_c, so the
 * terms are of the size of the law's change over its regions rather than of K theta: laws
 * with large gains on large parameters (a spring torque from two angles) would otherwise
 * lose digits to cancellation. Compile without -ffast-math (the NaN test must stay).
 */
empc_status_t empc_law_eval_f32(const empc_law_f32_t *law, const float32_t *theta,
                                float32_t *theta_c, float32_t *u, uint16_t *law_index);

/* ------------------------------------------------------------------------------------------
 * The float32 evaluation itself, as a static inline function of the parameter count p.
 * empc_law_eval_f32 calls it with law->n_param; a generated law calls it with its
 * compile-time constant N_PARAM, so the compiler unrolls every p-term loop and can keep the
 * clamped parameter in registers for the whole tree walk (on a Cortex-M4F about a third of
 * the instructions per tree level of the generic loop). Same arithmetic, in the same order,
 * in both cases: the results are bit-identical.
 * ------------------------------------------------------------------------------------------ */

#if defined(__GNUC__) && !defined(EMPC_LAW_NO_UNROLL)
/** Ask GCC/Clang to unroll the next loop completely when its trip count is a constant. */
#define EMPC_LAW_UNROLL_ _Pragma("GCC unroll 32")
#else
#define EMPC_LAW_UNROLL_
#endif

#if defined(__GNUC__)
/** Branch hint: the condition is almost always false (a parameter outside its box, an
 *  inconsistent table), so the compiler lays the common path out without a taken branch. */
#define EMPC_LAW_RARE_(c) __builtin_expect(!!(c), 0)
#else
#define EMPC_LAW_RARE_(c) (c)
#endif

/* Tree walk shared by all formats: test(h) says "left child". Leaves out_leaf at the leaf's
 * law, or at EMPC_LAW_NONE when the tables are inconsistent (an index out of range). Every
 * inner node has node_jump >= 1, so the node number strictly increases and the walk ends
 * within n_nodes steps whatever the table holds. */
#define EMPC_LAW_WALK_(law, test, out_leaf)                                             \
    do {                                                                                \
        uint32_t node_ = 0u;                                                            \
        (out_leaf) = EMPC_LAW_NONE;                                                     \
        while (node_ < (law)->n_nodes) {                                                \
            const uint16_t jump_ = (law)->node_jump[node_];                             \
            const uint16_t idx_ = (law)->node_index[node_];                             \
            if (jump_ == 0u) {                                                          \
                if (idx_ < (law)->n_laws) {                                             \
                    (out_leaf) = idx_;                                                  \
                }                                                                       \
                break;                                                                  \
            }                                                                           \
            if (idx_ >= (law)->n_planes) {                                              \
                break;                                                                  \
            }                                                                           \
            node_ += (uint32_t)jump_ + (test(idx_) ? 0u : 1u);                          \
        }                                                                               \
    } while (0)

/* The walk over a table whose node arrays are known to be consistent: every inner node's
 * hyperplane index below n_planes and its children inside the node array, every leaf's law
 * below n_laws. The generator refuses any other table (empc.codegen.law), so a generated
 * law walks without an index test per level; same path, same leaf. */
#define EMPC_LAW_WALK_CHECKED_TABLE_(law, test, out_leaf)                               \
    do {                                                                                \
        uint32_t node_ = 0u;                                                            \
        uint16_t jump_;                                                                 \
        while ((jump_ = (law)->node_jump[node_]) != 0u) {                               \
            const uint16_t idx_ = (law)->node_index[node_];                             \
            node_ += (uint32_t)jump_ + (test(idx_) ? 0u : 1u);                          \
        }                                                                               \
        (out_leaf) = (law)->node_index[node_];                                          \
    } while (0)

/** Dot product of p terms accumulated in float32 in index order, starting from the first
 *  product (0 for p = 0). */
static inline float32_t empc_law_dot_f32_(const float32_t *row, const float32_t *x, uint16_t p)
{
    float32_t acc;
    uint16_t j;
    if (p == 0u) {
        return 0.0f;
    }
    acc = row[0] * x[0];
    EMPC_LAW_UNROLL_
    for (j = 1u; j < p; ++j) {
        acc += row[j] * x[j];
    }
    return acc;
}

/** Feasibility row [g | h] of p + 1 floats on a clamped (finite) x: g . x <= h, the dot
 *  product over the nonzero coefficients only, from +0 in index order. A zero coefficient's
 *  product is +-0, and adding +-0 changes a partial sum at most in the sign of a zero, which
 *  no comparison sees: the decision is that of the full dot product. In a generated law the
 *  rows are constants of the same translation unit and the unrolled loop has constant
 *  indices, so the compiler drops the zero terms at compile time. */
static inline int empc_law_feas_le_f32_(const float32_t *row, const float32_t *x, uint16_t p)
{
    float32_t acc = 0.0f;
    uint16_t j;
    EMPC_LAW_UNROLL_
    for (j = 0u; j < p; ++j) {
        if (row[j] != 0.0f) {
            acc += row[j] * x[j];
        }
    }
    return acc <= row[p];
}

/** Row [a | b] of p + 1 floats: a . x <= b (false for NaN). */
static inline int empc_law_le_f32_(const float32_t *row, const float32_t *x, uint16_t p)
{
    return empc_law_dot_f32_(row, x, p) <= row[p];
}

/**
 * @brief empc_law_eval_f32 with the parameter count as an argument (see above).
 * @param p   must equal law->n_param (otherwise EMPC_STATUS_BAD_ARG and u_safe)
 * @param nf  must equal law->n_feas (likewise); a compile-time constant lets the compiler
 *            unroll the feasibility rows too
 * @param table_checked  nonzero only for a table whose node arrays are consistent (see
 *            EMPC_LAW_WALK_CHECKED_TABLE_; the generated laws pass 1 for the tables the
 *            generator checked); 0 tests every index and returns BAD_ARG on a bad one
 */
static inline empc_status_t empc_law_eval_f32_p(const empc_law_f32_t *law, const float32_t *theta,
                                                float32_t *theta_c, float32_t *u,
                                                uint16_t *law_index, const uint16_t p,
                                                const uint16_t nf, const int table_checked)
{
    const uint32_t w = (uint32_t)p + 1u;
    empc_status_t st = EMPC_STATUS_OK;
    uint16_t leaf;
    uint16_t i;
    if (law_index != 0) {
        *law_index = EMPC_LAW_NONE;
    }
    if (EMPC_LAW_RARE_(p != law->n_param || nf != law->n_feas)) {
        for (i = 0u; i < law->n_out; ++i) {
            u[i] = law->u_safe[i];
        }
        return EMPC_STATUS_BAD_ARG;
    }
    EMPC_LAW_UNROLL_
    for (i = 0u; i < p; ++i) {
        float32_t v = theta[i];
        /* one comparison pair on the common path; NaN fails both and +-Inf is outside
         * every box, so the non-finite test only runs for values outside the box */
        if (EMPC_LAW_RARE_(!(v >= law->theta_min[i] && v <= law->theta_max[i]))) {
            if (v != v || v > FLT_MAX || v < -FLT_MAX) {
                uint16_t k;
                for (k = 0u; k < law->n_out; ++k) {
                    u[k] = law->u_safe[k];
                }
                return EMPC_STATUS_FALLBACK | EMPC_STATUS_MEAS_NAN;
            }
            v = (v < law->theta_min[i]) ? law->theta_min[i] : law->theta_max[i];
            st |= EMPC_STATUS_CLAMPED;
        }
        theta_c[i] = v;
    }
#define EMPC_LAW_TEST_F32_(h) empc_law_le_f32_(&law->plane[(uint32_t)(h) * w], theta_c, p)
    if (table_checked) {
        EMPC_LAW_WALK_CHECKED_TABLE_(law, EMPC_LAW_TEST_F32_, leaf);
    } else {
        EMPC_LAW_WALK_(law, EMPC_LAW_TEST_F32_, leaf);
    }
#undef EMPC_LAW_TEST_F32_
    if (leaf == EMPC_LAW_NONE) {
        for (i = 0u; i < law->n_out; ++i) {
            u[i] = law->u_safe[i];
        }
        return st | EMPC_STATUS_BAD_ARG;
    }
    EMPC_LAW_UNROLL_
    for (i = 0u; i < nf; ++i) {
        if (EMPC_LAW_RARE_(!empc_law_feas_le_f32_(&law->feas[(uint32_t)i * w], theta_c, p))) {
            st |= EMPC_STATUS_FALLBACK;
            break;
        }
    }
    EMPC_LAW_UNROLL_
    for (i = 0u; i < p; ++i) {
        /* theta_c becomes the offset from the law's centre (the clamped value is not needed
         * after the feasibility check) */
        theta_c[i] -= law->law_center[(uint32_t)leaf * p + i];
    }
    for (i = 0u; i < law->n_out; ++i) {
        const float32_t *row = law->law + ((uint32_t)leaf * law->n_out + i) * w;
        float32_t v = empc_law_dot_f32_(row, theta_c, p) + row[p];
        if (v < law->u_min[i]) {
            v = law->u_min[i];
        } else if (v > law->u_max[i]) {
            v = law->u_max[i];
        }
        u[i] = v;
    }
    if (law_index != 0) {
        *law_index = leaf;
    }
    return st;
}

/**
 * @brief One sample of the Q31 law.
 *
 * @param[in]  law        tables
 * @param[in]  theta      [p] q31 parameter
 * @param[out] theta_c    [p] workspace: the clamped parameter (must not alias theta)
 * @param[out] u          [n_u] q31 saturated output
 * @param[out] law_index  law used (EMPC_LAW_NONE if none); may be NULL
 * @return status bits (see the file comment)
 *
 * Scaling and overflow: hyperplane tests sum q31 x q31 products (each exact in 64 bits) of
 * rows with sum_j |C_j| <= 2^30 + p/2, so |sum| < 2^62 and the comparison with the q63
 * offset is exact. Laws use empc_affine_q31 (64-bit accumulator, tables bounded by
 * sum_j |C_ij| 2^31 + |B_i| <= 2^62, one rounding half away from zero by law_rsh, one
 * symmetric saturation), then clip to [u_min, u_max].
 */
empc_status_t empc_law_eval_q31(const empc_law_q31_t *law, const q31_t *theta,
                                q31_t *theta_c, q31_t *u, uint16_t *law_index);

/**
 * @brief One sample of the law with Q15 coefficient tables (q31 parameters and outputs).
 *
 * Same arguments and status bits as empc_law_eval_q31.
 *
 * Scaling and overflow: q15 x q31 products are below 2^46; with p <= 255 terms and
 * |bias| + sum_j |C_ij| 2^31 <= 2^62 (table bound) the 64-bit accumulator cannot overflow.
 * One rounding half away from zero by law_rsh (empc_rshift_round_q63), one symmetric
 * saturation (empc_sat_q31), then clip to [u_min, u_max].
 */
empc_status_t empc_law_eval_q15(const empc_law_q15_t *law, const q31_t *theta,
                                q31_t *theta_c, q31_t *u, uint16_t *law_index);

/* ------------------------------------------------------------------------ Q31, inline */

/* Clamp q31 parameters to the box; returns EMPC_STATUS_CLAMPED if any was outside. */
static inline empc_status_t empc_law_clamp_q31_(const q31_t *lo, const q31_t *hi, const q31_t *theta,
                                        q31_t *theta_c, uint16_t p)
{
    empc_status_t st = EMPC_STATUS_OK;
    uint16_t i;
    EMPC_LAW_UNROLL_
    for (i = 0u; i < p; ++i) {
        q31_t v = theta[i];
        if (v < lo[i]) {
            v = lo[i];
            st |= EMPC_STATUS_CLAMPED;
        } else if (v > hi[i]) {
            v = hi[i];
            st |= EMPC_STATUS_CLAMPED;
        }
        theta_c[i] = v;
    }
    return st;
}

/* Output saturation to [lo, hi]. */
static inline void empc_law_clip_q31_(const q31_t *lo, const q31_t *hi, q31_t *u, uint16_t n)
{
    uint16_t i;
    for (i = 0u; i < n; ++i) {
        if (u[i] < lo[i]) {
            u[i] = lo[i];
        } else if (u[i] > hi[i]) {
            u[i] = hi[i];
        }
    }
}

static inline void empc_law_copy_q31_(const q31_t *src, q31_t *u, uint16_t n)
{
    uint16_t i;
    for (i = 0u; i < n; ++i) {
        u[i] = src[i];
    }
}

/* sum_j C_j X_j <= D, exact: every product is below 2^62 in magnitude and the rows satisfy
 * sum_j |C_j| <= 2^30 + p/2, so the partial sums stay below 2^62 too. */
static inline int empc_law_le_q31_(const q31_t *coef, q63_t off, const q31_t *x, uint16_t n)
{
    q63_t acc = 0;
    uint16_t j;
    EMPC_LAW_UNROLL_
    for (j = 0u; j < n; ++j) {
        acc += (q63_t)coef[j] * (q63_t)x[j];
    }
    return acc <= off;
}

/**
 * @brief empc_law_eval_q31 with the parameter count as an argument (as empc_law_eval_f32_p).
 * @param p  must equal law->n_param (otherwise EMPC_STATUS_BAD_ARG and u_safe)
 */
static inline empc_status_t empc_law_eval_q31_p(const empc_law_q31_t *law, const q31_t *theta,
                                                q31_t *theta_c, q31_t *u, uint16_t *law_index,
                                                const uint16_t p)
{
    empc_status_t st;
    empc_affine_q31_t op;
    uint16_t leaf;
    uint16_t i;
    if (law_index != 0) {
        *law_index = EMPC_LAW_NONE;
    }
    if (p != law->n_param || p > 255u || law->n_out > 255u) {
        empc_law_copy_q31_(law->u_safe, u, law->n_out);
        return EMPC_STATUS_BAD_ARG;
    }
    st = empc_law_clamp_q31_(law->theta_min, law->theta_max, theta, theta_c, p);
#define EMPC_LAW_TEST_Q31(h) \
    empc_law_le_q31_(law->plane_coef + (uint32_t)(h) * p, law->plane_off[h], theta_c, p)
    EMPC_LAW_WALK_(law, EMPC_LAW_TEST_Q31, leaf);
#undef EMPC_LAW_TEST_Q31
    if (leaf == EMPC_LAW_NONE) {
        empc_law_copy_q31_(law->u_safe, u, law->n_out);
        return st | EMPC_STATUS_BAD_ARG;
    }
    for (i = 0u; i < law->n_feas; ++i) {
        if (!empc_law_le_q31_(law->feas_coef + (uint32_t)i * p, law->feas_off[i], theta_c, p)) {
            st |= EMPC_STATUS_FALLBACK;
            break;
        }
    }
    op.n_out = (uint8_t)law->n_out;
    op.n_in = (uint8_t)p;
    op.coef = law->law_coef + (uint32_t)leaf * law->n_out * p;
    op.bias = law->law_bias + (uint32_t)leaf * law->n_out;
    op.rsh = law->law_rsh + (uint32_t)leaf * law->n_out;
    empc_affine_q31(&op, theta_c, (uint8_t)p, 0, u, &st);
    empc_law_clip_q31_(law->u_min, law->u_max, u, law->n_out);
    if (law_index != 0) {
        *law_index = leaf;
    }
    return st;
}

/* ------------------------------------------------------------------------ Q15 coefficients, inline */

static inline int empc_law_le_q15_(const q15_t *coef, q63_t off, const q31_t *x, uint16_t n)
{
    q63_t acc = 0;
    uint16_t j;
    EMPC_LAW_UNROLL_
    for (j = 0u; j < n; ++j) {
        acc += (q63_t)coef[j] * (q63_t)x[j];
    }
    return acc <= off;
}

/**
 * @brief empc_law_eval_q15 with the parameter count as an argument (as empc_law_eval_f32_p).
 * @param p  must equal law->n_param (otherwise EMPC_STATUS_BAD_ARG and u_safe)
 */
static inline empc_status_t empc_law_eval_q15_p(const empc_law_q15_t *law, const q31_t *theta,
                                                q31_t *theta_c, q31_t *u, uint16_t *law_index,
                                                const uint16_t p)
{
    empc_status_t st;
    uint16_t leaf;
    uint16_t i;
    uint16_t j;
    if (law_index != 0) {
        *law_index = EMPC_LAW_NONE;
    }
    if (p != law->n_param || p > 255u || law->n_out > 255u) {
        empc_law_copy_q31_(law->u_safe, u, law->n_out);
        return EMPC_STATUS_BAD_ARG;
    }
    st = empc_law_clamp_q31_(law->theta_min, law->theta_max, theta, theta_c, p);
#define EMPC_LAW_TEST_Q15(h) \
    empc_law_le_q15_(law->plane_coef + (uint32_t)(h) * p, law->plane_off[h], theta_c, p)
    EMPC_LAW_WALK_(law, EMPC_LAW_TEST_Q15, leaf);
#undef EMPC_LAW_TEST_Q15
    if (leaf == EMPC_LAW_NONE) {
        empc_law_copy_q31_(law->u_safe, u, law->n_out);
        return st | EMPC_STATUS_BAD_ARG;
    }
    for (i = 0u; i < law->n_feas; ++i) {
        if (!empc_law_le_q15_(law->feas_coef + (uint32_t)i * p, law->feas_off[i], theta_c, p)) {
            st |= EMPC_STATUS_FALLBACK;
            break;
        }
    }
    for (i = 0u; i < law->n_out; ++i) {
        const uint32_t row = (uint32_t)leaf * law->n_out + i;
        const q15_t *c = law->law_coef + row * p;
        q63_t acc = law->law_bias[row];
        EMPC_LAW_UNROLL_
        for (j = 0u; j < p; ++j) {
            acc += (q63_t)c[j] * (q63_t)theta_c[j];
        }
        u[i] = empc_sat_q31(empc_rshift_round_q63(acc, law->law_rsh[row]), &st);
    }
    empc_law_clip_q31_(law->u_min, law->u_max, u, law->n_out);
    if (law_index != 0) {
        *law_index = leaf;
    }
    return st;
}

#endif /* EMPC_LAW_H */
