/**
 * @file empc_observer.h
 * @brief Generic per-mode steady-state Kalman observer with a measurement-delay predictor.
 *
 * One sample, in this order:
 *  1. step(y): y is the reading of y(t_{k-d}). Each channel that is NaN/+-Inf
 *     (EMPC_STATUS_MEAS_NAN) or outside [y_lo, y_hi] (EMPC_STATUS_MEAS_RANGE) is not used:
 *     its innovation is 0. With no valid channel the step predicts only
 *     (EMPC_STATUS_PREDICT_ONLY). The delayed prior is corrected, xc = xp + L nu,
 *     nu = y - C xp - D u_{k-d} - e, and the current estimate is predicted over the delay
 *     with the d buffered inputs: xhat = Phi^d xc + sum_j Phi^(d-1-j) (Gamma u_{k-d+j} + gamma),
 *     applying any reset tagged on the way. xhat has the current mode's nx entries.
 *     Float variant: each run of buffered inputs without a tag (length L) is one precomputed
 *     operator P_L x + W_L u + c_L (see empc_obs_mode_f32_t), then the tagged reset: a
 *     window without a tag costs one nx x nx matvec, one with a tag two plus the (sparse)
 *     reset; a window whose only tag is a reset without Re/Ee is one precomputed operator on
 *     [xc; u] (empc_obs_reset_f32_t.G). The first run is computed in the same pass as the
 *     delayed filter's next prior
 *     Phi xc + Gamma u_{k-d} + gamma (same inputs, same row count), which input() then takes
 *     over. The fixed-point variant advances one sample at a time.
 *  2. optionally reset(r, xhat): mode switch x+ = R x + Re e + r, e+ = e + E x + Ee e + s
 *     (x, e the pre-switch estimate and offset), applied to
 *     xhat now and (through a tag on the newest buffered input) to the delayed filter d
 *     samples later. Bumpless: the estimate jumps by exactly the reset map.
 *  3. input(u): the input u_k applied now; propagates the delayed filter with u_{k-d} and
 *     shifts the buffer.
 *
 * State: a caller-owned header (empc_obs_hdr_t) plus a caller-owned memory array of
 * table->mem_len elements (q31_t for the fixed-point variant, float for the float variant):
 *   [xp | xc | ubuf (d*nu) | e | e_now | w1 | w2 | xn]  (nx_max, nx_max, d*nu, ny, ny,
 *   nx_max + ny, nx_max + ny + nu, nx_max + ny; w1, w2 are scratch; float variant: xn holds
 *   the delayed filter's next prior when a step has computed it (header field cached: 1 before
 *   the reset tagged after u_{k-d}, 2 with it, followed by the next e), and input() copies it
 *   instead of computing the same operators on the same data again). e is the delayed filter's output
 *   offset, e_now the offset that belongs to the current estimate (empc_obs_off_now gives
 *   its position).
 * No malloc, no stdio, no globals; inputs are const; calls with an invalid index or a
 * corrupted header return EMPC_STATUS_BAD_ARG and change nothing (float variant: the table
 * itself is checked once, by init).
 */
#ifndef EMPC_OBSERVER_H
#define EMPC_OBSERVER_H

#include "empc_types.h"
#include "empc_fixed.h"

/** Largest supported delay in samples (reset tags live in the header). */
#define EMPC_OBS_MAX_DELAY 32

/** Runtime header shared by both variants. */
typedef struct {
    uint8_t mode;                     /**< mode of the current estimate */
    uint8_t mode_delayed;             /**< mode of the delayed filter */
    int8_t tag[EMPC_OBS_MAX_DELAY];   /**< reset applied after buffered input j, -1: none */
    empc_status_t status;             /**< status of the last step (or-ed by reset/input) */
    uint8_t cached;                   /**< float variant, what the last step left in xn for
                                           input(): 1 the delayed filter's next prior before
                                           tag[0] (Phi xc + Gamma u_(k-d) + gamma), 2 its next
                                           [xp; e] with tag[0]'s reset applied, else nothing */
} empc_obs_hdr_t;

/* ---------------------------------------------------------------- fixed point (q31) */

/** One mode, fixed point. State i is X * 2^(x_exp[i]-31). */
typedef struct {
    uint8_t nx;
    const int8_t *x_exp;
    empc_affine_q31_t out;   /**< yhat = [C D][x; u]         ny x (nx+nu) */
    empc_affine_q31_t gain;  /**< L nu                       nx x ny     */
    empc_affine_q31_t step;  /**< [Phi Gamma][x; u] + gamma  nx x (nx+nu) */
    const empc_affine_q31_t *pred; /**< dd = max(delay, 1) delay operators: pred[L-1] is
                                        [Phi^L  Phi^(L-1)Gamma ... Gamma][x; u_0..u_(L-1)] + c_L,
                                        nx x (nx + L nu) (pred[0] = step) */
} empc_obs_mode_q31_t;

/** One reset, fixed point, on the concatenation [x; e] (nx_source + ny inputs):
 *  map x+ = [R R_e][x; e] + r (nx_target outputs), offset e+ = e + [E E_e][x; e] + s. */
typedef struct {
    uint8_t source;
    uint8_t target;
    empc_affine_q31_t map;
    empc_affine_q31_t offset;
} empc_obs_reset_q31_t;

/** Observer table, fixed point. Channel j is Y * 2^(y_exp[j]-31), y_scale = 2^(31-y_exp). */
typedef struct {
    uint8_t ny;
    uint8_t nu;
    uint8_t delay;
    uint8_t nx_max;
    uint8_t n_modes;
    uint8_t n_resets;
    uint16_t mem_len;
    const int8_t *y_exp;
    const float *y_scale;
    const float *y_lo;
    const float *y_hi;
    const int8_t *u_exp;
    const empc_obs_mode_q31_t *modes;
    const empc_obs_reset_q31_t *resets;
} empc_obs_q31_table_t;

/** @brief Memory length for the given sizes. */
uint16_t empc_obs_mem_len(uint8_t nx_max, uint8_t ny, uint8_t nu, uint8_t delay);
/** @brief Index of e_now (the current estimate's output offset) in the memory array. */
uint16_t empc_obs_off_now(uint8_t nx_max, uint8_t ny, uint8_t nu, uint8_t delay);

/**
 * @brief Start in mode with zero estimate, zero offset and an empty (zero) input buffer.
 * @param[in]  t     table
 * @param[out] h     header
 * @param[out] mem   t->mem_len elements
 * @param[in]  mode  initial mode
 */
empc_status_t empc_obs_init_q31(const empc_obs_q31_table_t *t, empc_obs_hdr_t *h, q31_t *mem,
                                uint8_t mode);

/**
 * @brief Set the delayed prior to x (nx of the current mode) and the offsets to e (ny);
 *        either may be NULL (unchanged). Refused (BAD_ARG) while a switch is in the delay.
 */
empc_status_t empc_obs_set_q31(const empc_obs_q31_table_t *t, empc_obs_hdr_t *h, q31_t *mem,
                               const q31_t *x, const q31_t *e);

/**
 * @brief Correct with the reading y and return the current estimate.
 * @param[in]     t     table
 * @param[in,out] h     header
 * @param[in,out] mem   memory
 * @param[in]     y     t->ny float32 readings (y(t_{k-d}))
 * @param[out]    xhat  estimate, nx of the current mode (room for t->nx_max)
 *
 * Scaling and overflow: readings are converted with empc_q31_from_f32; yhat, L nu and each
 * run of the delay prediction (pred) are empc_affine_q31 operators (64-bit accumulators that cannot overflow,
 * one rounding and one saturation per output); innovations and the correction are exact
 * 64-bit sums saturated once. Any saturation sets EMPC_STATUS_SATURATED.
 */
empc_status_t empc_obs_step_q31(const empc_obs_q31_table_t *t, empc_obs_hdr_t *h, q31_t *mem,
                                const float *y, q31_t *xhat);

/**
 * @brief Apply reset r to the estimate (in place) and schedule it for the delayed filter.
 * @param[in,out] xhat  on entry the estimate of the source mode, on exit of the target mode
 *
 * Returns EMPC_STATUS_BAD_ARG without any change if r is not a reset out of the current mode
 * or a reset is already pending at this sample.
 * Scaling and overflow: the map and the offset are empc_affine_q31 operators.
 */
empc_status_t empc_obs_reset_q31(const empc_obs_q31_table_t *t, empc_obs_hdr_t *h, q31_t *mem,
                                 uint8_t r, q31_t *xhat);

/**
 * @brief Record the input u_k (q31 in u_exp) and propagate the delayed filter.
 * Scaling and overflow: one empc_affine_q31 step (and a tagged reset).
 */
empc_status_t empc_obs_input_q31(const empc_obs_q31_table_t *t, empc_obs_hdr_t *h, q31_t *mem,
                                 const q31_t *u);

/* ---------------------------------------------------------------- float32 */

/** Sparse reset operator, float32, on the two inputs x (n_x values) and e. Rows 0 .. nt-1 give
 *  x+ (nt = the target mode's nx), rows nt .. nt+ny-1 the offset off (e+ = e + off).
 *  - n_row computed rows, first the n_off offset rows that are not all zero, then the x+ rows
 *    that are not copies: quadruples (row, terms on x, terms on e, 1 if a constant follows) in
 *    row; the terms' input indices in col (ascending, those into x first), their coefficients
 *    in v with each row's constant after its terms. A computed row is the sequential sum
 *    ((+0 + v_0 in_0) + v_1 in_1 ...) + const, the order of the dense row with the exact zeros
 *    left out. An offset row that is all zero is not stored: e keeps its value exactly.
 *  - x+ rows that are an exact copy of one input (one coefficient 1, no constant): pairs
 *    (row, index) in copy, the n_copy_x copies of an x entry first (the last n_same of them
 *    each of its own row, x+_i = x_i), then the n_copy_e of an e entry.
 *  apply_reset_f32 evaluates the computed rows, then the copies, in the order stored. */
typedef struct {
    uint8_t n_x;
    uint8_t n_copy_x;
    uint8_t n_copy_e;
    uint8_t n_row;
    uint8_t n_off;        /**< the first n_off computed rows are offset rows */
    uint8_t n_same;       /**< the last n_same x copies are each of its own row */
    uint8_t in_place;     /**< 1: the operator may be evaluated over its input, x+ written over x
                               (the generator decides, empc.codegen.observer._sparse): in the
                               order of evaluation no row reads an x entry that an earlier row
                               has written. That evaluation skips the last n_same x copies. */
    const uint8_t *copy;  /**< 2 (n_copy_x + n_copy_e) */
    const uint8_t *row;   /**< 4 n_row */
    const uint8_t *col;   /**< the terms */
    const float *v;       /**< the terms' coefficients and the rows' constants */
} empc_sparse_f32_t;

/** One mode, float32; dd = max(delay, 1); dense operators column-major (entry (i, j) at j*rows + i).
 *  Delay operators (computed in float64, rounded once): for 1 <= L <= dd,
 *  P_L = Phi^L, W_L = [Phi^(L-1) Gamma ... Phi Gamma  Gamma], c_L = sum_{i<L} Phi^i gamma, so
 *  that L samples of the model are the one operator x_L = [P_L W_L][x_0; u_0; ...; u_(L-1)] + c_L.
 *  M holds [P_1 W_1], ..., [P_dd W_dd] one after the other (nx (nx + L nu) floats each).
 *  [P_1 W_1] and c_1 are [Phi Gamma] and gamma. */
typedef struct {
    uint8_t nx;
    const float *M;        /**< delay operators, column-major */
    const float *c;        /**< dd x nx: c_1 ... c_dd, or NULL when gamma = 0 */
    const float *CD;       /**< the output block: yhat rows cd_r0 .. cd_r0+cd_n-1 =
                                [C D] restricted to those rows and the x columns
                                cd_c0 .. cd_c0+cd_nc-1 (and all nd columns of D),
                                cd_n x (cd_nc + nd); NULL when cd_n = 0 */
    uint8_t nd;            /**< D columns stored: nu, or 0 when D = 0 */
    const float *L;        /**< gain, nx x ny */
    uint8_t cd_r0;         /**< first row of the output block */
    uint8_t cd_n;          /**< its rows (0: every channel is a pick) */
    uint8_t cd_c0;         /**< its first x column */
    uint8_t cd_nc;         /**< its x columns (>= 1 when cd_n > 0) */
    uint8_t n_pick;        /**< channels outside the block: each reads one state with
                                coefficient 1 (a measured state), yhat_j = x_i exactly */
    const uint8_t *pick;   /**< 2 n_pick: (channel j, state i) pairs */
} empc_obs_mode_f32_t;

/** One reset, float32, on (x, e) (nx_source and ny inputs): one sparse operator
 *  [x+; off] = [R Re; E Ee][x; e] + [r; s] (nx_target + ny rows), then e+ = e + off. */
typedef struct {
    uint8_t source;
    uint8_t target;
    empc_sparse_f32_t op;
    /* A delay window whose only tag is this reset, as one operator per tag position j
     * (empc.observer.reference.tagged_window_operators; only for resets without Re and Ee):
     * xhat = G_j [xc; u_0; ...; u_(d-1)] + g_j, e_now = e + O_j [xc; u] + o_j on n_goff channels. */
    const float *G;        /**< d blocks nt x (nx_source + d nu), column-major; NULL: none */
    const float *g;        /**< d x nt constants g_j, or NULL when all are zero */
    uint8_t n_goff;        /**< offset channels with a row */
    const uint8_t *goff_ch; /**< their channels */
    const uint8_t *goff_n; /**< d x n_goff: the rows' nonzero coefficients (block j, then channel) */
    const uint8_t *goff_col; /**< their columns into [xc; u], ascending, row after row */
    const float *goff;     /**< the rows' nonzero coefficients, each row's constant after them */
    const float *Q;        /**< with G: the delayed filter's sample that meets the reset,
                                x+ = Q [xc; u_(k-d)] + q, nt x (nx_source + nu) column-major
                                (its offsets are those of the window j = 0) */
    const float *q;        /**< nt constants, or NULL when zero */
} empc_obs_reset_f32_t;

/** Memory layout of the float variant (offsets into mem, those of empc_obs_mem_len; precomputed
 *  by the generator and checked once by empc_obs_init_f32). xp is at 0, xc at nx_max. */
typedef struct {
    uint16_t ub;
    uint16_t e;
    uint16_t en;
    uint16_t w1;
    uint16_t w2;
    uint16_t xn;
} empc_obs_layout_t;

/** Observer table, float32. */
typedef struct {
    uint8_t ny;
    uint8_t nu;
    uint8_t delay;
    uint8_t nx_max;
    uint8_t n_modes;
    uint8_t n_resets;
    uint16_t mem_len;
    empc_obs_layout_t at;
    const float *y_lo;
    const float *y_hi;
    const empc_obs_mode_f32_t *modes;
    const empc_obs_reset_f32_t *resets;
} empc_obs_f32_table_t;

/** @brief Float32 variant of empc_obs_init_q31. It also checks the table once (sizes, layout,
 *  the modes' sizes, the resets' modes and the output structure's indices): a table it refuses
 *  (BAD_ARG) must not be used. The other float32 calls check only the header against the table
 *  (modes and reset tags in range), so a corrupted header is refused but the table is trusted. */
empc_status_t empc_obs_init_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem,
                                uint8_t mode);
/** @brief Float32 variant of empc_obs_set_q31. */
empc_status_t empc_obs_set_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem,
                               const float *x, const float *e);
/** @brief Float32 variant of empc_obs_step_q31 (same validity rules and status bits). */
empc_status_t empc_obs_step_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem,
                                const float *y, float *xhat);
/** @brief Float32 variant of empc_obs_reset_q31. */
empc_status_t empc_obs_reset_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem,
                                 uint8_t r, float *xhat);
/** @brief Float32 variant of empc_obs_input_q31 (u in physical units; NaN/Inf u is
 *  replaced by 0 and flagged EMPC_STATUS_BAD_ARG). */
empc_status_t empc_obs_input_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem,
                                 const float *u);

#endif /* EMPC_OBSERVER_H */
