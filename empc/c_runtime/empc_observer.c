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

/* Functions kept out of line: the dense kernels (inlined into their dispatch they would make one
 * large function with a costly prologue) and the rare paths of input(). */
#if defined(__GNUC__)
#define EMPC_NOINLINE __attribute__((noinline))
#define EMPC_INLINE inline __attribute__((always_inline))
#else
#define EMPC_NOINLINE
#define EMPC_INLINE inline
#endif

/* Calls after init check only the header against the table (init has checked the table): the
 * modes and the reset tags must be in range, so a corrupted header can never index outside
 * the tables. */
/* 1 when the tag is out of range: -1 -> 0 (none), 0 .. n_resets-1 -> 1 .. n_resets; anything
 * else is larger */
#define EMPC_OBS_TAG_BAD(tag, nr) ((uint32_t)((uint32_t)((int32_t)(tag) + 1) > (nr)))

static EMPC_INLINE int hdr_f32_ok(const empc_obs_f32_table_t *t, const empc_obs_hdr_t *h)
{
    const uint32_t d = t->delay;
    const uint32_t nr = t->n_resets;
    const int8_t *tag = h->tag;
    uint32_t bad = 0u;
    uint32_t n;
    if (h->mode >= t->n_modes || h->mode_delayed >= t->n_modes || d > EMPC_OBS_MAX_DELAY) {
        return 0;
    }
    /* every tag, without a branch per tag: up to 8 without a loop (as copy_f32) */
    for (n = d; n > 8u; --n) {
        bad |= EMPC_OBS_TAG_BAD(*tag++, nr);
    }
    switch (n) {
    case 8u:
        bad |= EMPC_OBS_TAG_BAD(tag[7], nr);
        /* fall through */
    case 7u:
        bad |= EMPC_OBS_TAG_BAD(tag[6], nr);
        /* fall through */
    case 6u:
        bad |= EMPC_OBS_TAG_BAD(tag[5], nr);
        /* fall through */
    case 5u:
        bad |= EMPC_OBS_TAG_BAD(tag[4], nr);
        /* fall through */
    case 4u:
        bad |= EMPC_OBS_TAG_BAD(tag[3], nr);
        /* fall through */
    case 3u:
        bad |= EMPC_OBS_TAG_BAD(tag[2], nr);
        /* fall through */
    case 2u:
        bad |= EMPC_OBS_TAG_BAD(tag[1], nr);
        /* fall through */
    case 1u:
        bad |= EMPC_OBS_TAG_BAD(tag[0], nr);
        break;
    default:
        break;
    }
    return bad == 0u;
}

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
    static EMPC_NOINLINE void NAME(const float *M, uint32_t ld, const float *a, uint32_t na, \
                                   const float *b, uint32_t nb, const float *c, float *out) \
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
static EMPC_NOINLINE void cm_blocks(uint32_t n, const float *M, const float *a, uint32_t na,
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
    static EMPC_NOINLINE void NAME(const cm2_job_t *jb, uint32_t i, uint32_t ld, const float *a,          \
                     uint32_t na, const float *b)                                           \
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

/* offset of the delay operator of L samples in M: those of 1 .. L-1 come first,
 * sum_{l<L} nx (nx + l nu) floats */
static uint32_t op_offset(uint32_t nx, uint32_t nu, uint32_t len)
{
    const uint32_t l1 = len - 1u;
    return nx * (l1 * nx + (l1 * len / 2u) * nu);
}

/* x_out = Phi^L x + sum_{i<L} Phi^(L-1-i) (Gamma u_i + gamma) of mode m, as the one operator
 * [P_L W_L] [x; u_0; ...; u_(L-1)] + c_L (column-major, see empc_obs_mode_f32_t). 1 <= L <= dd. */
static void segment_f32(const empc_obs_f32_table_t *t, const empc_obs_mode_f32_t *m, uint32_t len,
                        const float *x, const float *u, float *out)
{
    const uint32_t nx = m->nx;
    cm_f32(nx, m->M + op_offset(nx, t->nu, len), x, nx, u, len * t->nu,
           (m->c != 0) ? m->c + (len - 1u) * nx : m->c, out);
}

/* segment_f32 of len samples into out and of one sample (the delayed filter's next prior)
 * into out1, in one pass when len > 1 */
static EMPC_INLINE void segment2_f32(const empc_obs_f32_table_t *t, const empc_obs_mode_f32_t *m, uint32_t len,
                         const float *x, const float *u, float *out, float *out1)
{
    const uint32_t nx = m->nx;
    cm2_job_t jb;
    if (len == 1u) {
        segment_f32(t, m, 1u, x, u, out1);
        copy_f32(out, out1, nx);
        return;
    }
    jb.A = m->M + op_offset(nx, t->nu, len);
    jb.B = m->M;
    jb.cA = (m->c != 0) ? m->c + (len - 1u) * nx : m->c;
    jb.cB = m->c;
    jb.outA = out;
    jb.outB = out1;
    jb.nbA = len * t->nu;
    jb.nbB = t->nu;
    cm2_f32(&jb, nx, x, nx, u);
}

/* Reset r on (x, e) (x: the source mode's state) into xo (the target's x+) and e (updated in
 * place: e += off); tmp (ny values) holds the offsets and must not alias x, e or xo. xo must
 * not alias x or e, except xo == x with in_place when the operator allows it (op.in_place,
 * see empc_sparse_f32_t): then the last n_same x copies, each of its own row, are skipped. The
 * indices are the generator's (see empc_sparse_f32_t). */
static uint8_t apply_reset_f32(const empc_obs_f32_table_t *t, uint8_t r, const float *x, float *e,
                               float *xo, float *tmp, int in_place)
{
    const empc_obs_reset_f32_t *rs = &t->resets[r];
    const empc_sparse_f32_t *op = &rs->op;
    const uint8_t *p = op->row;
    const uint8_t *col = op->col;
    const float *v = op->v;
    const uint32_t n_row = op->n_row;
    const uint32_t n_off = op->n_off;
    uint32_t k;
    for (k = 0u; k < n_row; ++k, p += 4) {
        float acc = 0.0f;
        uint32_t n;
        for (n = p[1]; n != 0u; --n) {
            acc += *v++ * x[*col++];
        }
        for (n = p[2]; n != 0u; --n) {
            acc += *v++ * e[*col++];
        }
        if (p[3] != 0u) {
            acc += *v++;
        }
        /* the offsets read the old e too: into tmp, e += off after; x+ rows into xo */
        if (k < n_off) {
            tmp[k] = acc;
        } else {
            xo[p[0]] = acc;
        }
    }
    p = op->copy;
    for (k = in_place ? (uint32_t)op->n_copy_x - op->n_same : op->n_copy_x; k != 0u; --k, p += 2) {
        xo[p[0]] = x[p[1]];
    }
    p = op->copy + 2u * op->n_copy_x;
    for (k = op->n_copy_e; k != 0u; --k, p += 2) {
        xo[p[0]] = e[p[1]];
    }
    if (n_off != 0u) {
        const uint32_t nt = t->modes[rs->target].nx;
        p = op->row;
        for (k = 0u; k < n_off; ++k, p += 4) {
            e[p[0] - nt] += tmp[k];
        }
    }
    return rs->target;
}

static int is_finite_f32(float v)
{
    return v == v && v <= FLT_MAX && v >= -FLT_MAX;
}

/* the table checks of init: sizes, layout, the modes' sizes and the resets' modes (the
 * operators' contents, like the dense tables' sizes, are the generator's: not checked) */
static int table_f32_ok(const empc_obs_f32_table_t *t)
{
    const obs_layout_t LY = obs_layout(TQ_ARGS);
    uint32_t q;
    if (t->delay > EMPC_OBS_MAX_DELAY || t->mem_len < LY.len || t->n_modes == 0u || t->ny == 0u ||
        t->at.ub != LY.ub || t->at.e != LY.e || t->at.en != LY.en || t->at.w1 != LY.w1 ||
        t->at.w2 != LY.w2 || t->at.xn != LY.xn) {
        return 0;
    }
    for (q = 0u; q < t->n_modes; ++q) {
        const empc_obs_mode_f32_t *m = &t->modes[q];
        if (m->nx == 0u || m->nx > t->nx_max || (m->nd != 0u && (m->nd != t->nu || t->delay == 0u))) {
            return 0;
        }
    }
    for (q = 0u; q < t->n_resets; ++q) {
        const empc_obs_reset_f32_t *rs = &t->resets[q];
        if (rs->source >= t->n_modes || rs->target >= t->n_modes ||
            rs->op.n_x != t->modes[rs->source].nx || rs->op.n_off > rs->op.n_row ||
            rs->op.n_same > rs->op.n_copy_x ||
            (rs->G != 0 && (t->delay == 0u || rs->Q == 0 || rs->n_goff > t->ny))) {
            return 0;
        }
    }
    return 1;
}

empc_status_t empc_obs_init_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem,
                                uint8_t mode)
{
    uint32_t i;
    if (mode >= t->n_modes || !table_f32_ok(t)) {
        return EMPC_STATUS_BAD_ARG;
    }
    h->mode = mode;
    h->mode_delayed = mode;
    /* eight per pass (EMPC_OBS_MAX_DELAY is a multiple of 8): init runs between samples too */
    for (i = 0u; i < EMPC_OBS_MAX_DELAY; i += 8u) {
        h->tag[i] = -1;
        h->tag[i + 1u] = -1;
        h->tag[i + 2u] = -1;
        h->tag[i + 3u] = -1;
        h->tag[i + 4u] = -1;
        h->tag[i + 5u] = -1;
        h->tag[i + 6u] = -1;
        h->tag[i + 7u] = -1;
    }
    h->status = EMPC_STATUS_OK;
    h->cached = 0u;
    for (i = 0u; i + 8u <= t->mem_len; i += 8u) {
        mem[i] = 0.0f;
        mem[i + 1u] = 0.0f;
        mem[i + 2u] = 0.0f;
        mem[i + 3u] = 0.0f;
        mem[i + 4u] = 0.0f;
        mem[i + 5u] = 0.0f;
        mem[i + 6u] = 0.0f;
        mem[i + 7u] = 0.0f;
    }
    for (; i < t->mem_len; ++i) {
        mem[i] = 0.0f;
    }
    return EMPC_STATUS_OK;
}

empc_status_t empc_obs_set_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem,
                               const float *x, const float *e)
{
    if (!hdr_f32_ok(t, h)) {
        return EMPC_STATUS_BAD_ARG;
    }
    if (h->mode != h->mode_delayed) {
        return EMPC_STATUS_BAD_ARG;
    }
    h->cached = 0u;
    if (x != 0) {
        copy_f32(mem, x, t->modes[h->mode].nx);
        copy_f32(mem + t->nx_max, x, t->modes[h->mode].nx);
    }
    if (e != 0) {
        copy_f32(mem + t->at.e, e, t->ny);
        copy_f32(mem + t->at.en, e, t->ny);
    }
    return EMPC_STATUS_OK;
}

/* en += O_j [xc; u] + o_j on the offset channels of reset rs (only the nonzero coefficients of
 * O_j are stored; the constant is added when it is not zero) */
static void window_offsets_f32(const empc_obs_reset_f32_t *rs, uint32_t ns, uint32_t j,
                               const float *xc, const float *ub, float *en)
{
    const uint8_t *n = rs->goff_n;
    const uint8_t *col = rs->goff_col;
    const float *v = rs->goff;
    uint32_t k;
    /* skip the rows of the blocks before j */
    for (k = j * rs->n_goff; k != 0u; --k) {
        col += *n;
        v += (uint32_t)*n++ + 1u;
    }
    for (k = 0u; k < rs->n_goff; ++k) {
        float acc = 0.0f;
        uint32_t i;
        for (i = *n++; i != 0u; --i) {
            const uint32_t c = *col++;
            acc += *v++ * ((c < ns) ? xc[c] : ub[c - ns]);
        }
        if (*v != 0.0f) {
            acc += *v;
        }
        ++v;
        en[rs->goff_ch[k]] += acc;
    }
}

/* The window whose only tag is reset r (after buffered input j) with its precomputed operator:
 * xhat = G_j [xc; u] + g_j and e_now = e + O_j [xc; u] + o_j. In the same pass the delayed
 * filter's next prior into xn: before the reset (cached = 1), or for j = 0 with it (Q, and the
 * offsets: cached = 2). en holds e on entry. */
static void composed_window_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem,
                                float *xhat, uint32_t r, uint32_t j)
{
    const empc_obs_reset_f32_t *rs = &t->resets[r];
    const empc_obs_mode_f32_t *m = &t->modes[h->mode_delayed];
    const uint32_t ns = m->nx;
    const uint32_t nt = t->modes[rs->target].nx;
    const uint32_t nb = (uint32_t)t->delay * t->nu;
    const float *xc = mem + t->nx_max;
    const float *ub = mem + t->at.ub;
    float *xn = mem + t->at.xn;
    const float *G = rs->G + j * nt * (ns + nb);
    const float *g = (rs->g != 0) ? rs->g + j * nt : rs->g;
    if (j == 0u || nt == ns) {
        cm2_job_t jb;
        jb.A = G;
        jb.B = (j == 0u) ? rs->Q : m->M;
        jb.cA = g;
        jb.cB = (j == 0u) ? rs->q : m->c;
        jb.outA = xhat;
        jb.outB = xn;
        jb.nbA = nb;
        jb.nbB = t->nu;
        cm2_f32(&jb, nt, xc, ns, ub);
    } else {
        cm_f32(nt, G, xc, ns, ub, nb, g, xhat);
        segment_f32(t, m, 1u, xc, ub, xn);
    }
    window_offsets_f32(rs, ns, j, xc, ub, mem + t->at.en);
    if (j == 0u) {
        copy_f32(xn + t->nx_max, mem + t->at.en, t->ny);
        h->cached = 2u;
    } else {
        h->cached = 1u;
    }
}

/* Prediction over the delay from xc (mode h->mode_delayed): one operator per run of inputs
 * without a reset tag, the tagged reset after each run (at most d runs; one when no tag is in
 * the window); e_now starts as e. Leaves the current estimate in xhat. The first run is
 * computed together with the delayed filter's next prior Phi xc + Gamma u_(k-d) + gamma (the
 * one-step operator on the same data), which it leaves in xn for input(): cached = 1; when
 * the first run is that one step (a tag after the oldest input), xn holds it with the reset
 * applied, and the offsets after it: cached = 2. */
static void predict_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem, float *xhat)
{
    const uint32_t d = t->delay;
    const uint32_t nu = t->nu;
    const float *ub = mem + t->at.ub;
    float *en = mem + t->at.en;
    float *w1 = mem + t->at.w1;
    float *w2 = mem + t->at.w2;
    float *xn = mem + t->at.xn;
    float *tmp = w1 + t->nx_max;
    const float *src = mem + t->nx_max; /* xc */
    uint32_t q = h->mode_delayed;
    uint32_t pos;
    uint32_t end = 0u;
    copy_f32(en, mem + t->at.e, t->ny);
    h->cached = 0u;
    if (d == 0u) {
        copy_f32(xhat, src, t->modes[q].nx);
        return;
    }
    while (end + 1u < d && h->tag[end] < 0) {
        ++end;
    }
    if (h->tag[end] < 0) {
        segment2_f32(t, &t->modes[q], d, src, ub, xhat, xn);
        h->cached = 1u;
        return;
    }
    if (t->resets[(uint8_t)h->tag[end]].G != 0) {
        for (pos = end + 1u; pos < d && h->tag[pos] < 0; ++pos) {
        }
        if (pos == d) { /* the only tag */
            composed_window_f32(t, h, mem, xhat, (uint8_t)h->tag[end], end);
            return;
        }
    }
    if (end == 0u) {
        segment_f32(t, &t->modes[q], 1u, src, ub, w1);
        q = apply_reset_f32(t, (uint8_t)h->tag[0], w1, en, xn, tmp, 0);
        copy_f32(xn + t->nx_max, en, t->ny);
        /* input() meets a reset with Q through Q (other roundings): nothing cached then */
        h->cached = (t->resets[(uint8_t)h->tag[0]].G != 0) ? 0u : 2u;
        src = xn;
    } else {
        segment2_f32(t, &t->modes[q], end + 1u, src, ub, w1, xn);
        h->cached = 1u;
        q = apply_reset_f32(t, (uint8_t)h->tag[end], w1, en, w2, tmp, 0);
        src = w2;
    }
    for (pos = end + 1u; pos < d; pos = end + 1u) {
        end = pos;
        while (end + 1u < d && h->tag[end] < 0) {
            ++end;
        }
        if (h->tag[end] < 0) {
            segment_f32(t, &t->modes[q], end + 1u - pos, src, ub + pos * nu, xhat);
            return;
        }
        segment_f32(t, &t->modes[q], end + 1u - pos, src, ub + pos * nu, w1);
        q = apply_reset_f32(t, (uint8_t)h->tag[end], w1, en, w2, tmp, 0);
        src = w2;
    }
    copy_f32(xhat, src, t->modes[q].nx);
}

empc_status_t empc_obs_step_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem,
                                const float *y, float *xhat)
{
    const float *xp = mem;
    float *xc = mem + t->nx_max;
    const float *e = mem + t->at.e;
    float *w1 = mem + t->at.w1;
    float *w2 = mem + t->at.w2;
    const empc_obs_mode_f32_t *m;
    empc_status_t st = EMPC_STATUS_OK;
    uint32_t j;
    uint32_t nvalid = 0u;
    if (!hdr_f32_ok(t, h)) {
        return EMPC_STATUS_BAD_ARG;
    }
    m = &t->modes[h->mode_delayed];
    /* yhat = C xp + D u_{k-d} into w1 (D left out when it is zero; with d = 0 it must be) */
    cm_f32(t->ny, m->CD, xp, m->nx, mem + t->at.ub, m->nd, 0, w1);
    {
        const float *lo = t->y_lo;
        const float *hi = t->y_hi;
        const uint32_t ny = t->ny;
        for (j = 0u; j < ny; ++j) {
            /* innovations into w2; the bounds are finite: NaN and +-Inf fail this test too
             * (the difference of an invalid reading is formed but not used) */
            const float v = y[j];
            const float nu = (v - w1[j]) - e[j];
            const uint32_t ok = (uint32_t)(v >= lo[j]) & (uint32_t)(v <= hi[j]);
            w2[j] = (ok != 0u) ? nu : 0.0f;
            nvalid += ok;
        }
        for (j = 0u; nvalid != ny && j < ny; ++j) {
            const float v = y[j];
            if (!(v >= lo[j] && v <= hi[j])) {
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
    float *w2 = mem + t->at.w2;
    const empc_obs_reset_f32_t *rs;
    uint32_t nt;
    if (!hdr_f32_ok(t, h) || r >= t->n_resets) {
        return EMPC_STATUS_BAD_ARG;
    }
    rs = &t->resets[r];
    if (rs->source != h->mode || (t->delay > 0u && h->tag[t->delay - 1u] >= 0)) {
        return EMPC_STATUS_BAD_ARG;
    }
    nt = t->modes[rs->target].nx;
    if (rs->op.in_place != 0u) {
        /* x+ written over xhat: no copy of the unchanged rows, no copy back */
        (void)apply_reset_f32(t, r, xhat, mem + t->at.en, xhat, mem + t->at.w1 + t->nx_max, 1);
    } else {
        (void)apply_reset_f32(t, r, xhat, mem + t->at.en, w2, mem + t->at.w1 + t->nx_max, 0);
        copy_f32(xhat, w2, nt);
    }
    if (t->delay > 0u) {
        h->tag[t->delay - 1u] = (int8_t)r;
    } else {
        copy_f32(mem + t->at.e, mem + t->at.en, t->ny);
        copy_f32(mem + t->nx_max, xhat, nt);
        h->mode_delayed = rs->target;
        h->cached = 0u;
    }
    h->mode = rs->target;
    return EMPC_STATUS_OK;
}

/* The delayed filter's step in the cases input() does not take from the cache as it is:
 * xp = Phi xc + Gamma u_{k-d} + gamma (the one-step operator), then the reset tagged after
 * u_{k-d}; the step may have computed either (h->cached). Kept out of input() (GCC would inline
 * a static function called once) so that the common path stays short. */
static EMPC_NOINLINE void delayed_step_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem)
{
    const float *ub = mem + t->at.ub;
    float *e = mem + t->at.e;
    float *w1 = mem + t->at.w1;
    float *w2 = mem + t->at.w2;
    float *xn = mem + t->at.xn;
    const int8_t t0 = h->tag[0];
    const uint8_t cached = h->cached;
    if (t0 < 0) {
        segment_f32(t, &t->modes[h->mode_delayed], 1u, mem + t->nx_max, ub, mem);
    } else if (cached == 2u) {
        h->mode_delayed = t->resets[(uint8_t)t0].target;
        copy_f32(mem, xn, t->modes[h->mode_delayed].nx);
        copy_f32(e, xn + t->nx_max, t->ny);
    } else if (t->resets[(uint8_t)t0].G != 0) {
        /* the sample and the reset as one operator, the offsets of the window j = 0 */
        const empc_obs_reset_f32_t *rs = &t->resets[(uint8_t)t0];
        const uint32_t ns = t->modes[h->mode_delayed].nx;
        cm_f32(t->modes[rs->target].nx, rs->Q, mem + t->nx_max, ns, ub, t->nu, rs->q, mem);
        window_offsets_f32(rs, ns, 0u, mem + t->nx_max, ub, e);
        h->mode_delayed = rs->target;
    } else {
        const float *x1 = xn;
        if (cached != 1u) {
            segment_f32(t, &t->modes[h->mode_delayed], 1u, mem + t->nx_max, ub, w1);
            x1 = w1;
        }
        h->mode_delayed = apply_reset_f32(t, (uint8_t)t0, x1, e, w2, w1 + t->nx_max, 0);
        copy_f32(mem, w2, t->modes[h->mode_delayed].nx);
    }
}

empc_status_t empc_obs_input_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem,
                                 const float *u)
{
    float *us = mem + t->at.w2 + t->nx_max + t->ny; /* the sanitised input (nu values) */
    const uint32_t nu = t->nu;
    const uint32_t d = t->delay;
    empc_status_t st = EMPC_STATUS_OK;
    uint32_t j;
    if (!hdr_f32_ok(t, h)) {
        return EMPC_STATUS_BAD_ARG;
    }
    /* a non-finite input is recorded as 0 */
    for (j = 0u; j < nu; ++j) {
        if (is_finite_f32(u[j])) {
            us[j] = u[j];
        } else {
            us[j] = 0.0f;
            st |= EMPC_STATUS_BAD_ARG;
        }
    }
    if (d == 0u) {
        segment_f32(t, &t->modes[h->mode_delayed], 1u, mem + t->nx_max, us, mem);
    } else {
        float *ub = mem + t->at.ub;
        const uint32_t n = (d - 1u) * nu;
        if (h->tag[0] < 0 && h->cached == 1u) {
            /* the next prior the step computed (no reset due) */
            copy_f32(mem, mem + t->at.xn, t->modes[h->mode_delayed].nx);
        } else {
            delayed_step_f32(t, h, mem);
        }
        copy_f32(ub, ub + nu, n); /* ascending: the overlap is safe */
        copy_f32(ub + n, us, nu);
        shift_tags(h->tag, d - 1u);
        h->tag[d - 1u] = -1;
    }
    h->cached = 0u;
    h->status |= st;
    return st;
}
