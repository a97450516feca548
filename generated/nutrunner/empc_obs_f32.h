/**
 * @file empc_obs_f32.h
 * @brief The float32 observer's per-sample calls (step, reset, input) as static inline
 *        functions of the table's sizes; internal to the runtime and the generated glue.
 *
 * empc_obs_{step,reset,input}_f32 (empc_obs_f32.c) call them with the sizes the table holds; a
 * generated observer's glue calls them with its compile-time constants (empc_obs_dims(), from
 * the same obs_layout), so the compiler unrolls every loop over the channels, the inputs and
 * the delay and turns the memory offsets into immediates (as empc_law_eval_f32_p does for a
 * law). Same arithmetic, in the same order, in both cases: the results are bit-identical. The
 * sizes are checked against the table on every call (a mismatch is BAD_ARG, nothing changed).
 */
#ifndef EMPC_OBS_F32_H
#define EMPC_OBS_F32_H

#include "empc_observer.h"
#include "empc_obs_layout.h"
#include "empc_obs_kernels.h"

#include <float.h>

#if defined(__GNUC__)
#define EMPC_OBS_RARE_(c) __builtin_expect(!!(c), 0)
#define EMPC_OBS_LIKELY_(c) __builtin_expect(!!(c), 1)
#else
#define EMPC_OBS_RARE_(c) (c)
#define EMPC_OBS_LIKELY_(c) (c)
#endif

/** The sizes of a float32 table and the offsets of its memory parts (those of obs_layout). */
typedef struct {
    uint32_t ny;
    uint32_t nu;
    uint32_t d;
    uint32_t nxm;
    uint32_t ub;
    uint32_t e;
    uint32_t en;
    uint32_t w1;
    uint32_t w2;
    uint32_t xn;
} empc_obs_dims_t;

/** The dimensions for the sizes (nx_max, ny, nu, delay): constants in, constants out. */
static EMPC_INLINE empc_obs_dims_t empc_obs_dims(uint8_t nx_max, uint8_t ny, uint8_t nu, uint8_t delay)
{
    const obs_layout_t l = obs_layout(nx_max, ny, nu, delay);
    empc_obs_dims_t D;
    D.ny = ny;
    D.nu = nu;
    D.d = delay;
    D.nxm = nx_max;
    D.ub = l.ub;
    D.e = l.e;
    D.en = l.en;
    D.w1 = l.w1;
    D.w2 = l.w2;
    D.xn = l.xn;
    return D;
}

/** The dimensions a table holds (its layout is checked by empc_obs_init_f32). */
static EMPC_INLINE empc_obs_dims_t empc_obs_dims_of(const empc_obs_f32_table_t *t)
{
    empc_obs_dims_t D;
    D.ny = t->ny;
    D.nu = t->nu;
    D.d = t->delay;
    D.nxm = t->nx_max;
    D.ub = t->at.ub;
    D.e = t->at.e;
    D.en = t->at.en;
    D.w1 = t->at.w1;
    D.w2 = t->at.w2;
    D.xn = t->at.xn;
    return D;
}

/* 1 when D is not the table's: the sizes differ */
#define EMPC_OBS_DIMS_BAD_(t, D)                                                            \
    EMPC_OBS_RARE_((t)->ny != (D).ny || (t)->nu != (D).nu || (t)->delay != (D).d ||         \
                   (t)->nx_max != (D).nxm)

/* Calls after init check only the header against the table (init has checked the table): the
 * modes and the reset tags must be in range, so a corrupted header can never index outside
 * the tables. */
/* 1 when the tag is out of range: -1 -> 0 (none), 0 .. n_resets-1 -> 1 .. n_resets; anything
 * else is larger */
#define EMPC_OBS_TAG_BAD(tag, nr) ((uint32_t)((uint32_t)((int32_t)(tag) + 1) > (nr)))

static EMPC_INLINE int hdr_f32_ok(
    const empc_obs_f32_table_t *t, const empc_obs_dims_t D, const empc_obs_hdr_t *h)
{
    const uint32_t d = D.d;
    const uint32_t nr = t->n_resets;
    const int8_t *tag = h->tag;
    uint32_t bad = 0u;
    uint32_t n;
    if (EMPC_OBS_DIMS_BAD_(t, D) || h->mode >= t->n_modes || h->mode_delayed >= t->n_modes ||
        d > EMPC_OBS_MAX_DELAY) {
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

/* offset of the delay operator of L samples in M: those of 1 .. L-1 come first,
 * sum_{l<L} nx (nx + l nu) floats */
static inline uint32_t op_offset(uint32_t nx, uint32_t nu, uint32_t len)
{
    const uint32_t l1 = len - 1u;
    return nx * (l1 * nx + (l1 * len / 2u) * nu);
}

/* x_out = Phi^L x + sum_{i<L} Phi^(L-1-i) (Gamma u_i + gamma) of mode m, as the one operator
 * [P_L W_L] [x; u_0; ...; u_(L-1)] + c_L (column-major, see empc_obs_mode_f32_t). 1 <= L <= dd. */
static EMPC_NOINLINE EMPC_OBS_HOT_ void segment_f32(
    const uint32_t nu, const empc_obs_mode_f32_t *m, uint32_t len, const float *x, const float *u,
    float *out)
{
    const uint32_t nx = m->nx;
    cm_f32(nx, m->M + op_offset(nx, nu, len), x, nx, u, len * nu,
           (m->c != 0) ? m->c + (len - 1u) * nx : m->c, out);
}

/* segment_f32 of len samples into out and of one sample (the delayed filter's next prior)
 * into out1, in one pass when len > 1 */
static EMPC_INLINE void segment2_f32(
    const empc_obs_dims_t D, const empc_obs_mode_f32_t *m, uint32_t len, const float *x,
    const float *u, float *out, float *out1)
{
    const uint32_t nx = m->nx;
    cm2_job_t jb;
    if (len == 1u) {
        segment_f32(D.nu, m, 1u, x, u, out1);
        copy_f32(out, out1, nx);
        return;
    }
    jb.A = m->M + op_offset(nx, D.nu, len);
    jb.B = m->M;
    jb.cA = (m->c != 0) ? m->c + (len - 1u) * nx : m->c;
    jb.cB = m->c;
    jb.outA = out;
    jb.outB = out1;
    jb.nbA = len * D.nu;
    jb.nbB = D.nu;
    cm2_f32(&jb, nx, x, nx, u);
}

/* Reset r on (x, e) (x: the source mode's state) into xo (the target's x+) and e (updated in
 * place: e += off); tmp (ny values) holds the offsets and must not alias x, e or xo. xo must
 * not alias x or e, except xo == x with in_place when the operator allows it (op.in_place,
 * see empc_sparse_f32_t): then the last n_same x copies, each of its own row, are skipped. The
 * indices are the generator's (see empc_sparse_f32_t). */
static EMPC_NOINLINE EMPC_OBS_HOT_ uint8_t apply_reset_f32(
    const empc_obs_f32_table_t *t, uint8_t r, const float *x, float *e, float *xo, float *tmp,
    int in_place)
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

static inline int is_finite_f32(float v)
{
    return v == v && v <= FLT_MAX && v >= -FLT_MAX;
}

/* en += O_j [xc; u] + o_j on the offset channels of reset rs (only the nonzero coefficients of
 * O_j are stored; the constant is added when it is not zero) */
static EMPC_NOINLINE EMPC_OBS_HOT_ void window_offsets_f32(
    const empc_obs_reset_f32_t *rs, uint32_t ns, uint32_t j, const float *xc, const float *ub,
    float *en)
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
static inline void composed_window_f32(
    const empc_obs_f32_table_t *t, const empc_obs_dims_t D, empc_obs_hdr_t *h, float *mem,
    float *xhat, uint32_t r, uint32_t j)
{
    const empc_obs_reset_f32_t *rs = &t->resets[r];
    const empc_obs_mode_f32_t *m = &t->modes[h->mode_delayed];
    const uint32_t ns = m->nx;
    const uint32_t nt = t->modes[rs->target].nx;
    const uint32_t nb = (uint32_t)D.d * D.nu;
    const float *xc = mem + D.nxm;
    const float *ub = mem + D.ub;
    float *xn = mem + D.xn;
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
        jb.nbB = D.nu;
        cm2_f32(&jb, nt, xc, ns, ub);
    } else {
        cm_f32(nt, G, xc, ns, ub, nb, g, xhat);
        segment_f32(D.nu, m, 1u, xc, ub, xn);
    }
    window_offsets_f32(rs, ns, j, xc, ub, mem + D.en);
    if (j == 0u) {
        copy_f32(xn + D.nxm, mem + D.en, D.ny);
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
static inline void predict_f32(
    const empc_obs_f32_table_t *t, const empc_obs_dims_t D, empc_obs_hdr_t *h, float *mem,
    float *xhat)
{
    const uint32_t d = D.d;
    const uint32_t nu = D.nu;
    const float *ub = mem + D.ub;
    float *en = mem + D.en;
    float *w1 = mem + D.w1;
    float *w2 = mem + D.w2;
    float *xn = mem + D.xn;
    float *tmp = w1 + D.nxm;
    const float *src = mem + D.nxm; /* xc */
    uint32_t q = h->mode_delayed;
    uint32_t pos;
    uint32_t end = 0u;
    copy_f32(en, mem + D.e, D.ny);
    h->cached = 0u;
    if (d == 0u) {
        copy_f32(xhat, src, t->modes[q].nx);
        return;
    }
    while (end + 1u < d && h->tag[end] < 0) {
        ++end;
    }
    if (h->tag[end] < 0) {
        segment2_f32(D, &t->modes[q], d, src, ub, xhat, xn);
        h->cached = 1u;
        return;
    }
    if (t->resets[(uint8_t)h->tag[end]].G != 0) {
        for (pos = end + 1u; pos < d && h->tag[pos] < 0; ++pos) {
        }
        if (pos == d) { /* the only tag */
            composed_window_f32(t, D, h, mem, xhat, (uint8_t)h->tag[end], end);
            return;
        }
    }
    if (end == 0u) {
        segment_f32(D.nu, &t->modes[q], 1u, src, ub, w1);
        q = apply_reset_f32(t, (uint8_t)h->tag[0], w1, en, xn, tmp, 0);
        copy_f32(xn + D.nxm, en, D.ny);
        /* input() meets a reset with Q through Q (other roundings): nothing cached then */
        h->cached = (t->resets[(uint8_t)h->tag[0]].G != 0) ? 0u : 2u;
        src = xn;
    } else {
        segment2_f32(D, &t->modes[q], end + 1u, src, ub, w1, xn);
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
            segment_f32(D.nu, &t->modes[q], end + 1u - pos, src, ub + pos * nu, xhat);
            return;
        }
        segment_f32(D.nu, &t->modes[q], end + 1u - pos, src, ub + pos * nu, w1);
        q = apply_reset_f32(t, (uint8_t)h->tag[end], w1, en, w2, tmp, 0);
        src = w2;
    }
    copy_f32(xhat, src, t->modes[q].nx);
}

static EMPC_INLINE empc_status_t empc_obs_step_f32_p(
    const empc_obs_f32_table_t *t, const empc_obs_dims_t D, empc_obs_hdr_t *h, float *mem,
    const float *y, float *xhat)
{
    const float *xp = mem;
    float *xc = mem + D.nxm;
    const float *e = mem + D.e;
    float *w1 = mem + D.w1;
    float *w2 = mem + D.w2;
    const empc_obs_mode_f32_t *m;
    empc_status_t st = EMPC_STATUS_OK;
    uint32_t j;
    uint32_t nvalid = 0u;
    if (!hdr_f32_ok(t, D, h)) {
        return EMPC_STATUS_BAD_ARG;
    }
    m = &t->modes[h->mode_delayed];
    /* yhat = C xp + D u_{k-d} into w1 (D left out when it is zero; with d = 0 it must be):
     * the measured states copied, the other rows one block on the span of their nonzero
     * columns (empc.observer.reference.output_rows) */
    {
        const uint8_t *pk = m->pick;
        for (j = m->n_pick; j != 0u; --j, pk += 2) {
            w1[pk[0]] = xp[pk[1]];
        }
    }
    if (m->cd_n != 0u) {
        cm_f32(m->cd_n, m->CD, xp + m->cd_c0, m->cd_nc, mem + D.ub, m->nd, 0, w1 + m->cd_r0);
    }
    {
        const float *lo = t->y_lo;
        const float *hi = t->y_hi;
        const uint32_t ny = D.ny;
        for (j = 0u; j < ny; ++j) {
            /* innovations into w2; the bounds are finite: NaN and +-Inf fail this test too.
             * One test pair per channel on the common path, the status of a bad reading in
             * the rare branch (with constant ny the loop is unrolled) */
            const float v = y[j];
            if (EMPC_OBS_LIKELY_(v >= lo[j] && v <= hi[j])) {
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
        cm_f32(m->nx, m->L, w2, D.ny, 0, 0u, xp, xc); /* xc = L nu + xp */
    }
    predict_f32(t, D, h, mem, xhat);
    h->status = st;
    return st;
}

static EMPC_INLINE empc_status_t empc_obs_reset_f32_p(
    const empc_obs_f32_table_t *t, const empc_obs_dims_t D, empc_obs_hdr_t *h, float *mem,
    uint8_t r, float *xhat)
{
    float *w2 = mem + D.w2;
    const empc_obs_reset_f32_t *rs;
    uint32_t nt;
    if (!hdr_f32_ok(t, D, h) || r >= t->n_resets) {
        return EMPC_STATUS_BAD_ARG;
    }
    rs = &t->resets[r];
    if (rs->source != h->mode || (D.d > 0u && h->tag[D.d - 1u] >= 0)) {
        return EMPC_STATUS_BAD_ARG;
    }
    nt = t->modes[rs->target].nx;
    if (rs->op.in_place != 0u) {
        /* x+ written over xhat: no copy of the unchanged rows, no copy back */
        (void)apply_reset_f32(t, r, xhat, mem + D.en, xhat, mem + D.w1 + D.nxm, 1);
    } else {
        (void)apply_reset_f32(t, r, xhat, mem + D.en, w2, mem + D.w1 + D.nxm, 0);
        copy_f32(xhat, w2, nt);
    }
    if (D.d > 0u) {
        h->tag[D.d - 1u] = (int8_t)r;
    } else {
        copy_f32(mem + D.e, mem + D.en, D.ny);
        copy_f32(mem + D.nxm, xhat, nt);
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
static EMPC_NOINLINE EMPC_OBS_HOT_ void delayed_step_f32(
    const empc_obs_f32_table_t *t, const empc_obs_dims_t D, empc_obs_hdr_t *h, float *mem)
{
    const float *ub = mem + D.ub;
    float *e = mem + D.e;
    float *w1 = mem + D.w1;
    float *w2 = mem + D.w2;
    float *xn = mem + D.xn;
    const int8_t t0 = h->tag[0];
    const uint8_t cached = h->cached;
    if (t0 < 0) {
        segment_f32(D.nu, &t->modes[h->mode_delayed], 1u, mem + D.nxm, ub, mem);
    } else if (cached == 2u) {
        h->mode_delayed = t->resets[(uint8_t)t0].target;
        copy_f32(mem, xn, t->modes[h->mode_delayed].nx);
        copy_f32(e, xn + D.nxm, D.ny);
    } else if (t->resets[(uint8_t)t0].G != 0) {
        /* the sample and the reset as one operator, the offsets of the window j = 0 */
        const empc_obs_reset_f32_t *rs = &t->resets[(uint8_t)t0];
        const uint32_t ns = t->modes[h->mode_delayed].nx;
        cm_f32(t->modes[rs->target].nx, rs->Q, mem + D.nxm, ns, ub, D.nu, rs->q, mem);
        window_offsets_f32(rs, ns, 0u, mem + D.nxm, ub, e);
        h->mode_delayed = rs->target;
    } else {
        const float *x1 = xn;
        if (cached != 1u) {
            segment_f32(D.nu, &t->modes[h->mode_delayed], 1u, mem + D.nxm, ub, w1);
            x1 = w1;
        }
        h->mode_delayed = apply_reset_f32(t, (uint8_t)t0, x1, e, w2, w1 + D.nxm, 0);
        copy_f32(mem, w2, t->modes[h->mode_delayed].nx);
    }
}

static EMPC_INLINE empc_status_t empc_obs_input_f32_p(
    const empc_obs_f32_table_t *t, const empc_obs_dims_t D, empc_obs_hdr_t *h, float *mem,
    const float *u)
{
    float *us = mem + D.w2 + D.nxm + D.ny; /* the sanitised input (nu values) */
    const uint32_t nu = D.nu;
    const uint32_t d = D.d;
    empc_status_t st = EMPC_STATUS_OK;
    uint32_t j;
    if (!hdr_f32_ok(t, D, h)) {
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
        segment_f32(D.nu, &t->modes[h->mode_delayed], 1u, mem + D.nxm, us, mem);
    } else {
        float *ub = mem + D.ub;
        const uint32_t n = (d - 1u) * nu;
        if (h->tag[0] < 0 && h->cached == 1u) {
            /* the next prior the step computed (no reset due) */
            copy_f32(mem, mem + D.xn, t->modes[h->mode_delayed].nx);
        } else {
            delayed_step_f32(t, D, h, mem);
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

#endif /* EMPC_OBS_F32_H */
