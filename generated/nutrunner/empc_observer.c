/**
 * @file empc_observer.c
 * @brief Generic observer step (fixed point and float32); see empc_observer.h.
 */
#include "empc_observer.h"

#include <float.h>

/* memory layout: [xp | xc | ubuf | e | e_now | w1 | w2 | xn], w1: nx_max + ny,
 * w2: nx_max + ny + nu, xn: nx_max + ny (see empc_observer.h).
 * The float variant uses w1/w2 as scratch (yhat, innovations, [x; e] of a reset, its outputs,
 * the sanitised input); the fixed-point variant lays [yhat | nu | t1 | t2] (ny, ny, nx_max,
 * nx_max) over the same region. */
typedef struct {
    uint16_t xp, xc, ub, e, en, yh, nu, t1, t2, w1, w2, xn, len;
} obs_layout_t;

static obs_layout_t obs_layout(uint8_t nx, uint8_t ny, uint8_t nu, uint8_t d)
{
    obs_layout_t l;
    l.xp = 0u;
    l.xc = nx;
    l.ub = (uint16_t)(2u * nx);
    l.e = (uint16_t)(l.ub + (uint16_t)d * nu);
    l.en = (uint16_t)(l.e + ny);
    l.w1 = (uint16_t)(l.en + ny);
    l.w2 = (uint16_t)(l.w1 + nx + ny);
    l.xn = (uint16_t)(l.w2 + nx + ny + nu);
    l.len = (uint16_t)(l.xn + nx + ny);
    l.yh = l.w1;
    l.nu = (uint16_t)(l.yh + ny);
    l.t1 = (uint16_t)(l.nu + ny);
    l.t2 = (uint16_t)(l.t1 + nx);
    return l;
}

uint16_t empc_obs_mem_len(uint8_t nx_max, uint8_t ny, uint8_t nu, uint8_t delay)
{
    return obs_layout(nx_max, ny, nu, delay).len;
}

uint16_t empc_obs_off_now(uint8_t nx_max, uint8_t ny, uint8_t nu, uint8_t delay)
{
    return obs_layout(nx_max, ny, nu, delay).en;
}

/* A header/table pair is usable when the indices (modes and reset tags) are in range and the
 * memory fits: a corrupted header can then never index outside the tables. */
static int hdr_ok(uint8_t n_modes, uint8_t n_resets, uint8_t delay, uint16_t mem_len,
                  uint16_t need, const empc_obs_hdr_t *h)
{
    uint8_t j;
    if (delay > EMPC_OBS_MAX_DELAY || mem_len < need || h->mode >= n_modes ||
        h->mode_delayed >= n_modes) {
        return 0;
    }
    for (j = 0u; j < delay; ++j) {
        /* -1 -> 0 (none), 0 .. n_resets-1 -> 1 .. n_resets; anything else is larger */
        if ((uint8_t)((uint8_t)h->tag[j] + 1u) > n_resets) {
            return 0;
        }
    }
    return 1;
}

/* ================================================================ fixed point */

#define TQ_ARGS t->nx_max, t->ny, t->nu, t->delay

static int table_q31_ok(const empc_obs_q31_table_t *t, const empc_obs_hdr_t *h)
{
    return hdr_ok(t->n_modes, t->n_resets, t->delay, t->mem_len, empc_obs_mem_len(TQ_ARGS), h);
}

static void copy_q31(q31_t *dst, const q31_t *src, uint16_t n)
{
    uint16_t i;
    for (i = 0u; i < n; ++i) {
        dst[i] = src[i];
    }
}

empc_status_t empc_obs_init_q31(const empc_obs_q31_table_t *t, empc_obs_hdr_t *h, q31_t *mem,
                                uint8_t mode)
{
    uint16_t i;
    if (mode >= t->n_modes || t->delay > EMPC_OBS_MAX_DELAY ||
        t->mem_len < empc_obs_mem_len(TQ_ARGS)) {
        return EMPC_STATUS_BAD_ARG;
    }
    h->mode = mode;
    h->mode_delayed = mode;
    for (i = 0u; i < EMPC_OBS_MAX_DELAY; ++i) {
        h->tag[i] = -1;
    }
    h->status = EMPC_STATUS_OK;
    h->cached = 0u;
    for (i = 0u; i < t->mem_len; ++i) {
        mem[i] = 0;
    }
    return EMPC_STATUS_OK;
}

empc_status_t empc_obs_set_q31(const empc_obs_q31_table_t *t, empc_obs_hdr_t *h, q31_t *mem,
                               const q31_t *x, const q31_t *e)
{
    const obs_layout_t LY = obs_layout(TQ_ARGS);
    if (!table_q31_ok(t, h)) {
        return EMPC_STATUS_BAD_ARG;
    }
    if (h->mode != h->mode_delayed) {
        return EMPC_STATUS_BAD_ARG; /* a switch is still travelling through the delay */
    }
    if (x != 0) {
        copy_q31(mem + LY.xp, x, t->modes[h->mode].nx);
        copy_q31(mem + LY.xc, x, t->modes[h->mode].nx);
    }
    if (e != 0) {
        copy_q31(mem + LY.e, e, t->ny);
        copy_q31(mem + LY.en, e, t->ny);
    }
    return EMPC_STATUS_OK;
}

/* x <- Phi x + Gamma u + gamma of mode q, then a tagged reset (with offset update of e). */
static uint8_t advance_q31(const empc_obs_q31_table_t *t, uint8_t q, const q31_t *x,
                           const q31_t *u, int8_t tag, q31_t *out, q31_t *tmp, q31_t *e,
                           q31_t *off, empc_status_t *st)
{
    const empc_obs_mode_q31_t *m = &t->modes[q];
    uint8_t j;
    if (tag < 0) {
        empc_affine_q31(&m->step, x, m->nx, u, out, st);
        return q;
    }
    empc_affine_q31(&m->step, x, m->nx, u, tmp, st);
    {
        const empc_obs_reset_q31_t *r = &t->resets[(uint8_t)tag];
        /* both maps read the pre-switch [x; e] */
        empc_affine_q31(&r->map, tmp, m->nx, e, out, st);
        empc_affine_q31(&r->offset, tmp, m->nx, e, off, st);
        for (j = 0u; j < t->ny; ++j) {
            e[j] = empc_add3_sat_q31(e[j], off[j], 0, st);
        }
        return r->target;
    }
}

empc_status_t empc_obs_step_q31(const empc_obs_q31_table_t *t, empc_obs_hdr_t *h, q31_t *mem,
                                const float *y, q31_t *xhat)
{
    const obs_layout_t LY = obs_layout(TQ_ARGS);
    q31_t *xp = mem + LY.xp;
    q31_t *xc = mem + LY.xc;
    q31_t *ub = mem + LY.ub;
    q31_t *e = mem + LY.e;
    q31_t *en = mem + LY.en;
    q31_t *yh = mem + LY.yh;
    q31_t *nu = mem + LY.nu;
    q31_t *t1 = mem + LY.t1;
    q31_t *t2 = mem + LY.t2;
    const empc_obs_mode_q31_t *m;
    empc_status_t st = EMPC_STATUS_OK;
    uint8_t j;
    uint8_t q;
    uint8_t nvalid = 0u;
    uint8_t pos;
    const q31_t *cur;
    if (!table_q31_ok(t, h)) {
        return EMPC_STATUS_BAD_ARG;
    }
    m = &t->modes[h->mode_delayed];
    /* yhat = C xp + D u_{k-d} (with d = 0 the model must have D = 0: u_k is not known) */
    empc_affine_q31(&m->out, xp, m->nx, (t->delay > 0u) ? ub : 0, yh, &st);
    for (j = 0u; j < t->ny; ++j) {
        q31_t yq;
        empc_status_t ms = empc_q31_from_f32(y[j], t->y_scale[j], t->y_lo[j], t->y_hi[j], &yq);
        if (ms == EMPC_STATUS_OK) {
            nu[j] = empc_add3_sat_q31(yq, -yh[j], e[j], &st); /* -yh[j] never overflows: symmetric */
            ++nvalid;
        } else {
            nu[j] = 0;
            st |= ms;
        }
    }
    if (nvalid == 0u) {
        st |= EMPC_STATUS_PREDICT_ONLY;
        copy_q31(xc, xp, m->nx);
    } else {
        empc_affine_q31(&m->gain, nu, t->ny, 0, t1, &st);
        for (j = 0u; j < m->nx; ++j) {
            xc[j] = empc_add3_sat_q31(xp[j], t1[j], 0, &st);
        }
    }
    /* prediction over the delay: one operator per run of inputs without a reset tag (pred),
     * then the tagged reset (as the float variant) */
    copy_q31(en, e, t->ny);
    cur = xc;
    q = h->mode_delayed;
    pos = 0u;
    while (pos < t->delay) {
        const empc_obs_mode_q31_t *mq = &t->modes[q];
        uint8_t end = pos;
        while ((uint8_t)(end + 1u) < t->delay && h->tag[end] < 0) {
            ++end;
        }
        if (h->tag[end] < 0) {
            empc_affine_q31(&mq->pred[end - pos], cur, mq->nx, ub + (uint16_t)pos * t->nu, xhat, &st);
            h->status = st;
            return st;
        }
        empc_affine_q31(&mq->pred[end - pos], cur, mq->nx, ub + (uint16_t)pos * t->nu, t1, &st);
        {
            const empc_obs_reset_q31_t *r = &t->resets[(uint8_t)h->tag[end]];
            /* both maps read the pre-switch [x; e] */
            empc_affine_q31(&r->map, t1, mq->nx, en, t2, &st);
            empc_affine_q31(&r->offset, t1, mq->nx, en, yh, &st);
            for (j = 0u; j < t->ny; ++j) {
                en[j] = empc_add3_sat_q31(en[j], yh[j], 0, &st);
            }
            q = r->target;
        }
        cur = t2;
        pos = (uint8_t)(end + 1u);
    }
    copy_q31(xhat, cur, t->modes[q].nx);
    h->status = st;
    return st;
}

empc_status_t empc_obs_reset_q31(const empc_obs_q31_table_t *t, empc_obs_hdr_t *h, q31_t *mem,
                                 uint8_t r, q31_t *xhat)
{
    const obs_layout_t LY = obs_layout(TQ_ARGS);
    q31_t *xc = mem + LY.xc;
    q31_t *e = mem + LY.e;
    q31_t *en = mem + LY.en;
    q31_t *yh = mem + LY.yh;
    q31_t *t1 = mem + LY.t1;
    const empc_obs_reset_q31_t *rs;
    empc_status_t st = EMPC_STATUS_OK;
    uint8_t j;
    if (!table_q31_ok(t, h) || r >= t->n_resets) {
        return EMPC_STATUS_BAD_ARG;
    }
    rs = &t->resets[r];
    if (rs->source != h->mode || (t->delay > 0u && h->tag[t->delay - 1u] >= 0)) {
        return EMPC_STATUS_BAD_ARG;
    }
    empc_affine_q31(&rs->map, xhat, t->modes[rs->source].nx, en, t1, &st);
    empc_affine_q31(&rs->offset, xhat, t->modes[rs->source].nx, en, yh, &st);
    for (j = 0u; j < t->ny; ++j) {
        en[j] = empc_add3_sat_q31(en[j], yh[j], 0, &st);
    }
    copy_q31(xhat, t1, rs->map.n_out);
    if (t->delay > 0u) {
        h->tag[t->delay - 1u] = (int8_t)r;
    } else {
        copy_q31(e, en, t->ny);
        copy_q31(xc, t1, rs->map.n_out);
        h->mode_delayed = rs->target;
    }
    h->mode = rs->target;
    h->status |= st;
    return st;
}

empc_status_t empc_obs_input_q31(const empc_obs_q31_table_t *t, empc_obs_hdr_t *h, q31_t *mem,
                                 const q31_t *u)
{
    const obs_layout_t LY = obs_layout(TQ_ARGS);
    q31_t *xp = mem + LY.xp;
    q31_t *xc = mem + LY.xc;
    q31_t *ub = mem + LY.ub;
    q31_t *e = mem + LY.e;
    q31_t *yh = mem + LY.yh;
    q31_t *t1 = mem + LY.t1;
    empc_status_t st = EMPC_STATUS_OK;
    uint16_t j;
    uint16_t n;
    if (!table_q31_ok(t, h)) {
        return EMPC_STATUS_BAD_ARG;
    }
    if (t->delay == 0u) {
        h->mode_delayed = advance_q31(t, h->mode_delayed, xc, u, -1, xp, t1, e, yh, &st);
    } else {
        h->mode_delayed = advance_q31(t, h->mode_delayed, xc, ub, h->tag[0], xp, t1, e, yh, &st);
        n = (uint16_t)((uint16_t)(t->delay - 1u) * t->nu);
        for (j = 0u; j < n; ++j) {
            ub[j] = ub[j + t->nu];
        }
        for (j = 0u; j < t->nu; ++j) {
            ub[n + j] = u[j];
        }
        for (j = 0u; j + 1u < t->delay; ++j) {
            h->tag[j] = h->tag[j + 1u];
        }
        h->tag[t->delay - 1u] = -1;
    }
    h->status |= st;
    return st;
}

/* ================================================================ float32 */

/* hdr_ok for the float table, written out so that it compiles to a few compares */
static int table_f32_ok(const empc_obs_f32_table_t *t, const empc_obs_hdr_t *h)
{
    const uint8_t d = t->delay;
    const uint8_t nr = t->n_resets;
    uint8_t j;
    if (d > EMPC_OBS_MAX_DELAY || t->mem_len < empc_obs_mem_len(TQ_ARGS) ||
        h->mode >= t->n_modes || h->mode_delayed >= t->n_modes) {
        return 0;
    }
    for (j = 0u; j < d; ++j) {
        if ((uint8_t)((uint8_t)h->tag[j] + 1u) > nr) { /* see hdr_ok */
            return 0;
        }
    }
    return 1;
}

static void copy_f32(float *dst, const float *src, uint16_t n)
{
    uint16_t i;
    for (i = 0u; i < n; ++i) {
        dst[i] = src[i];
    }
}

/*
 * Dense operators are stored column-major: entry (i, j) of an n-row operator at M[j * n + i],
 * the columns of the a part first, then those of the b part. Every output row i is ONE
 * sequential float accumulator,
 *   acc = +0; acc += M_i0 a_0; ...; acc += M_i(na-1) a_(na-1); acc += M_i(na) b_0; ...; acc += c_i,
 * one rounding per product and per sum in exactly this order (that of
 * empc.observer.reference._mv). A kernel carries K <= 8 rows at once (each a_j, b_j is
 * loaded once, the column's K entries are adjacent; one kernel per K, so no row is padded)
 * but never reassociates a row's sum: the result is bit-identical to a plain row loop.
 */
#define EMPC_CM_MAC(K, xv)                                                                  \
    do {                                                                                    \
        const float x_ = (xv);                                                              \
        const float *p = M + o;                                                             \
        s0 += p[0] * x_;                                                                    \
        if ((K) > 1) { s1 += p[1] * x_; }                                                   \
        if ((K) > 2) { s2 += p[2] * x_; }                                                   \
        if ((K) > 3) { s3 += p[3] * x_; }                                                   \
        if ((K) > 4) { s4 += p[4] * x_; }                                                   \
        if ((K) > 5) { s5 += p[5] * x_; }                                                   \
        if ((K) > 6) { s6 += p[6] * x_; }                                                   \
        if ((K) > 7) { s7 += p[7] * x_; }                                                   \
        o += ld;                                                                            \
    } while (0)

#define EMPC_CM_STORE(K, k, sk)                                                             \
    do {                                                                                    \
        if ((K) > (k)) {                                                                    \
            out[k] = (c != 0) ? (sk) + c[k] : (sk);                                         \
        }                                                                                   \
    } while (0)

/* rows 0 .. K-1 of a block (M, c, out already offset to the block's first row; ld = the
 * operator's row count, the column stride) */
#define EMPC_CM_KERNEL(NAME, K)                                                             \
    static void NAME(const float *M, uint8_t ld, const float *a, uint8_t na, const float *b, \
                     uint8_t nb, const float *c, float *out)                                \
    {                                                                                       \
        uint32_t o = 0u; /* offset of the column: a pointer never steps past the table */  \
        float s0 = 0.0f;                                                                    \
        float s1 = 0.0f;                                                                    \
        float s2 = 0.0f;                                                                    \
        float s3 = 0.0f;                                                                    \
        float s4 = 0.0f;                                                                    \
        float s5 = 0.0f;                                                                    \
        float s6 = 0.0f;                                                                    \
        float s7 = 0.0f;                                                                    \
        uint8_t j;                                                                          \
        for (j = 0u; j < na; ++j) {                                                         \
            EMPC_CM_MAC(K, a[j]);                                                           \
        }                                                                                   \
        for (j = 0u; j < nb; ++j) {                                                         \
            EMPC_CM_MAC(K, b[j]);                                                           \
        }                                                                                   \
        EMPC_CM_STORE(K, 0, s0);                                                            \
        EMPC_CM_STORE(K, 1, s1);                                                            \
        EMPC_CM_STORE(K, 2, s2);                                                            \
        EMPC_CM_STORE(K, 3, s3);                                                            \
        EMPC_CM_STORE(K, 4, s4);                                                            \
        EMPC_CM_STORE(K, 5, s5);                                                            \
        EMPC_CM_STORE(K, 6, s6);                                                            \
        EMPC_CM_STORE(K, 7, s7);                                                            \
    }

EMPC_CM_KERNEL(cm_rows1, 1)
EMPC_CM_KERNEL(cm_rows2, 2)
EMPC_CM_KERNEL(cm_rows3, 3)
EMPC_CM_KERNEL(cm_rows4, 4)
EMPC_CM_KERNEL(cm_rows5, 5)
EMPC_CM_KERNEL(cm_rows6, 6)
EMPC_CM_KERNEL(cm_rows7, 7)
EMPC_CM_KERNEL(cm_rows8, 8)

/* out (n rows) = M [a; b] + c, M column-major (n rows); c (n entries) may be NULL, b unused
 * when nb = 0. out must not alias a, b or M (it may be c). */
static void cm_f32(uint8_t n, const float *M, const float *a, uint8_t na, const float *b,
                   uint8_t nb, const float *c, float *out)
{
    uint8_t i = 0u;
    for (; (uint8_t)(n - i) >= 8u; i = (uint8_t)(i + 8u)) {
        cm_rows8(M + i, n, a, na, b, nb, (c != 0) ? c + i : c, out + i);
    }
    switch ((uint8_t)(n - i)) {
    case 7u:
        cm_rows7(M + i, n, a, na, b, nb, (c != 0) ? c + i : c, out + i);
        break;
    case 6u:
        cm_rows6(M + i, n, a, na, b, nb, (c != 0) ? c + i : c, out + i);
        break;
    case 5u:
        cm_rows5(M + i, n, a, na, b, nb, (c != 0) ? c + i : c, out + i);
        break;
    case 4u:
        cm_rows4(M + i, n, a, na, b, nb, (c != 0) ? c + i : c, out + i);
        break;
    case 3u:
        cm_rows3(M + i, n, a, na, b, nb, (c != 0) ? c + i : c, out + i);
        break;
    case 2u:
        cm_rows2(M + i, n, a, na, b, nb, (c != 0) ? c + i : c, out + i);
        break;
    case 1u:
        cm_rows1(M + i, n, a, na, b, nb, (c != 0) ? c + i : c, out + i);
        break;
    default:
        break;
    }
}

/* Sparse operator: out = 0, then out[row[k]] += v[k] a[col[k]] for the n_a entries of A,
 * out[row[k]] += v[k] b[col[k]] for the n_b entries of B, out[crow[k]] += cv[k] for the
 * nonzero constants. Entries are sorted by row, then column, A before B, so each row is the
 * sequential sum ((0 + A_i.. a..) + B_i.. b..) + c_i of the dense rows with the exact zeros
 * left out (as empc.observer.reference._mv_sparse). out must not alias a or b. */
static void sp_f32(const empc_sparse_f32_t *op, const float *a, const float *b, float *out)
{
    const uint8_t *row = op->row;
    const uint8_t *col = op->col;
    const float *v = op->v;
    uint8_t k;
    for (k = 0u; k < op->n_out; ++k) {
        out[k] = 0.0f;
    }
    for (k = op->n_a; k != 0u; --k) {
        out[*row++] += *v++ * a[*col++];
    }
    for (k = op->n_b; k != 0u; --k) {
        out[*row++] += *v++ * b[*col++];
    }
    for (k = 0u; k < op->n_c; ++k) {
        out[op->crow[k]] += op->cv[k];
    }
}

/* x_out = Phi^L x + sum_{i<L} Phi^(L-1-i) (Gamma u_i + gamma) of mode m, as the one operator
 * [P_L W_L] [x; u_0; ...; u_(L-1)] + c_L (column-major, see empc_obs_mode_f32_t). 1 <= L <= dd. */
static void segment_f32(const empc_obs_f32_table_t *t, const empc_obs_mode_f32_t *m, uint8_t len,
                        const float *x, const float *u, float *out)
{
    const uint8_t nx = m->nx;
    /* operator L starts after those of 1 .. L-1: sum_{l<L} nx (nx + l nu) floats */
    const uint32_t l1 = (uint32_t)len - 1u;
    const uint32_t off = (uint32_t)nx * (l1 * nx + (l1 * len / 2u) * t->nu);
    cm_f32(nx, m->M + off, x, nx, u, (uint8_t)(len * t->nu),
           (m->c != 0) ? m->c + l1 * nx : m->c, out);
}

/* Reset r on (x, e) (x: the source mode's state): one sparse operator for both maps,
 * [x+; off] = [R Re; E Ee] [x; e] + [r; s] into xo (nt + ny values), then e += off. */
static uint8_t apply_reset_f32(const empc_obs_f32_table_t *t, uint8_t r, const float *x, float *e,
                               float *xo)
{
    const empc_obs_reset_f32_t *rs = &t->resets[r];
    const float *off = xo + t->modes[rs->target].nx;
    uint8_t j;
    sp_f32(&rs->op, x, e, xo);
    for (j = 0u; j < t->ny; ++j) {
        e[j] += off[j];
    }
    return rs->target;
}

static int is_finite_f32(float v)
{
    return v == v && v <= FLT_MAX && v >= -FLT_MAX;
}

empc_status_t empc_obs_init_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem,
                                uint8_t mode)
{
    uint16_t i;
    if (mode >= t->n_modes || t->delay > EMPC_OBS_MAX_DELAY ||
        t->mem_len < empc_obs_mem_len(TQ_ARGS)) {
        return EMPC_STATUS_BAD_ARG;
    }
    h->mode = mode;
    h->mode_delayed = mode;
    for (i = 0u; i < EMPC_OBS_MAX_DELAY; ++i) {
        h->tag[i] = -1;
    }
    h->status = EMPC_STATUS_OK;
    h->cached = 0u;
    for (i = 0u; i < t->mem_len; ++i) {
        mem[i] = 0.0f;
    }
    return EMPC_STATUS_OK;
}

empc_status_t empc_obs_set_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem,
                               const float *x, const float *e)
{
    const obs_layout_t LY = obs_layout(TQ_ARGS);
    if (!table_f32_ok(t, h)) {
        return EMPC_STATUS_BAD_ARG;
    }
    if (h->mode != h->mode_delayed) {
        return EMPC_STATUS_BAD_ARG;
    }
    h->cached = 0u;
    if (x != 0) {
        copy_f32(mem + LY.xp, x, t->modes[h->mode].nx);
        copy_f32(mem + LY.xc, x, t->modes[h->mode].nx);
    }
    if (e != 0) {
        copy_f32(mem + LY.e, e, t->ny);
        copy_f32(mem + LY.en, e, t->ny);
    }
    return EMPC_STATUS_OK;
}

/* Prediction over the delay from xc (mode h->mode_delayed): one operator per run of inputs
 * without a reset tag, the tagged reset after each run (at most d runs; one when no tag is in
 * the window); e_now starts as e. Leaves the current estimate in xhat. */
static void predict_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem, float *xhat)
{
    const obs_layout_t LY = obs_layout(TQ_ARGS);
    const float *ub = mem + LY.ub;
    float *en = mem + LY.en;
    float *w1 = mem + LY.w1;
    float *w2 = mem + LY.w2;
    const float *src = mem + LY.xc;
    const uint8_t d = t->delay;
    uint8_t q = h->mode_delayed;
    uint8_t pos = 0u;
    copy_f32(en, mem + LY.e, t->ny);
    h->cached = 0u;
    while (pos < d) {
        uint8_t end = pos;
        while ((uint8_t)(end + 1u) < d && h->tag[end] < 0) {
            ++end;
        }
        if (h->tag[end] < 0) {
            segment_f32(t, &t->modes[q], (uint8_t)(end + 1u - pos), src, ub + (uint16_t)pos * t->nu,
                        xhat);
            return;
        }
        segment_f32(t, &t->modes[q], (uint8_t)(end + 1u - pos), src, ub + (uint16_t)pos * t->nu, w1);
        q = apply_reset_f32(t, (uint8_t)h->tag[end], w1, en, w2);
        src = w2;
        if (end == 0u) {
            /* the delayed filter's next sample: Phi xc + Gamma u_{k-d} + gamma, then the reset
             * tagged after u_{k-d} with e (= e_now before the first reset): input() copies it */
            copy_f32(mem + LY.xn, w2, t->modes[q].nx);
            copy_f32(mem + LY.xn + t->nx_max, en, t->ny);
            h->cached = 1u;
        }
        pos = (uint8_t)(end + 1u);
    }
    copy_f32(xhat, src, t->modes[q].nx);
}

empc_status_t empc_obs_step_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem,
                                const float *y, float *xhat)
{
    const obs_layout_t LY = obs_layout(TQ_ARGS);
    float *xp = mem + LY.xp;
    float *xc = mem + LY.xc;
    const float *e = mem + LY.e;
    float *w1 = mem + LY.w1;
    float *w2 = mem + LY.w2;
    const empc_obs_mode_f32_t *m;
    empc_status_t st = EMPC_STATUS_OK;
    uint8_t j;
    uint8_t nvalid = 0u;
    if (!table_f32_ok(t, h)) {
        return EMPC_STATUS_BAD_ARG;
    }
    m = &t->modes[h->mode_delayed];
    /* yhat = C xp + D u_{k-d} into w1 (D left out when it is zero; with d = 0 it must be) */
    cm_f32(t->ny, m->CD, xp, m->nx, mem + LY.ub, m->nd, 0, w1);
    {
        const float *lo = t->y_lo;
        const float *hi = t->y_hi;
        const uint8_t ny = t->ny;
        for (j = 0u; j < ny; ++j) {
            const float v = y[j];
            /* innovations into w2; the bounds are finite: NaN and +-Inf fail this test too */
            if (v >= lo[j] && v <= hi[j]) {
                w2[j] = (v - w1[j]) - e[j];
                ++nvalid;
            } else {
                w2[j] = 0.0f;
                st |= is_finite_f32(v) ? EMPC_STATUS_MEAS_RANGE : EMPC_STATUS_MEAS_NAN;
            }
        }
    }
    if (nvalid == 0u) {
        st |= EMPC_STATUS_PREDICT_ONLY;
        copy_f32(xc, xp, m->nx);
    } else {
        cm_f32(m->nx, m->L, w2, t->ny, 0, 0u, xp, xc); /* xc = L nu + xp */
    }
    predict_f32(t, h, mem, xhat);
    h->status = st;
    return st;
}

empc_status_t empc_obs_reset_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem,
                                 uint8_t r, float *xhat)
{
    const obs_layout_t LY = obs_layout(TQ_ARGS);
    float *xc = mem + LY.xc;
    float *e = mem + LY.e;
    float *en = mem + LY.en;
    float *w2 = mem + LY.w2;
    const empc_obs_reset_f32_t *rs;
    uint8_t nt;
    if (!table_f32_ok(t, h) || r >= t->n_resets) {
        return EMPC_STATUS_BAD_ARG;
    }
    rs = &t->resets[r];
    if (rs->source != h->mode || (t->delay > 0u && h->tag[t->delay - 1u] >= 0)) {
        return EMPC_STATUS_BAD_ARG;
    }
    nt = t->modes[rs->target].nx;
    (void)apply_reset_f32(t, r, xhat, en, w2);
    copy_f32(xhat, w2, nt);
    if (t->delay > 0u) {
        h->tag[t->delay - 1u] = (int8_t)r;
    } else {
        copy_f32(e, en, t->ny);
        copy_f32(xc, w2, nt);
        h->mode_delayed = rs->target;
    }
    h->mode = rs->target;
    return EMPC_STATUS_OK;
}

empc_status_t empc_obs_input_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem,
                                 const float *u)
{
    const obs_layout_t LY = obs_layout(TQ_ARGS);
    float *xp = mem + LY.xp;
    float *xc = mem + LY.xc;
    float *ub = mem + LY.ub;
    float *e = mem + LY.e;
    float *w1 = mem + LY.w1;
    float *w2 = mem + LY.w2;
    float *us = w2 + t->nx_max + t->ny; /* the sanitised input (nu values) */
    const empc_obs_mode_f32_t *m;
    empc_status_t st = EMPC_STATUS_OK;
    uint16_t j;
    uint16_t n;
    if (!table_f32_ok(t, h)) {
        return EMPC_STATUS_BAD_ARG;
    }
    /* a non-finite input is recorded as 0 */
    for (j = 0u; j < t->nu; ++j) {
        if (is_finite_f32(u[j])) {
            us[j] = u[j];
        } else {
            us[j] = 0.0f;
            st |= EMPC_STATUS_BAD_ARG;
        }
    }
    m = &t->modes[h->mode_delayed];
    /* the delayed filter: xp = Phi xc + Gamma u_{k-d} + gamma (the one-step operator) */
    if (t->delay == 0u) {
        segment_f32(t, m, 1u, xc, us, xp);
    } else {
        if (h->tag[0] < 0) {
            segment_f32(t, m, 1u, xc, ub, xp);
        } else if (h->cached != 0u) {
            /* computed by the step (same operators on the same xc, u_{k-d} and e) */
            h->mode_delayed = t->resets[(uint8_t)h->tag[0]].target;
            copy_f32(xp, mem + LY.xn, t->modes[h->mode_delayed].nx);
            copy_f32(e, mem + LY.xn + t->nx_max, t->ny);
        } else {
            segment_f32(t, m, 1u, xc, ub, w1);
            h->mode_delayed = apply_reset_f32(t, (uint8_t)h->tag[0], w1, e, w2);
            copy_f32(xp, w2, t->modes[h->mode_delayed].nx);
        }
        n = (uint16_t)((uint16_t)(t->delay - 1u) * t->nu);
        for (j = 0u; j < n; ++j) {
            ub[j] = ub[j + t->nu];
        }
        for (j = 0u; j < t->nu; ++j) {
            ub[n + j] = us[j];
        }
        for (j = 0u; j + 1u < t->delay; ++j) {
            h->tag[j] = h->tag[j + 1u];
        }
        h->tag[t->delay - 1u] = -1;
    }
    h->cached = 0u;
    h->status |= st;
    return st;
}
