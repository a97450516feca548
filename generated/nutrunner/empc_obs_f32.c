/**
 * @file empc_obs_f32.c
 * @brief Generic observer step, float32; see empc_observer.h. The dense kernels are those of
 *        empc_obs_kernels.h.
 */
#include "empc_observer.h"
#include "empc_obs_layout.h"
#include "empc_obs_kernels.h"

#include <float.h>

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

/* offset of the delay operator of L samples in M: those of 1 .. L-1 come first,
 * sum_{l<L} nx (nx + l nu) floats */
static uint32_t op_offset(uint32_t nx, uint32_t nu, uint32_t len)
{
    const uint32_t l1 = len - 1u;
    return nx * (l1 * nx + (l1 * len / 2u) * nu);
}

/* x_out = Phi^L x + sum_{i<L} Phi^(L-1-i) (Gamma u_i + gamma) of mode m, as the one operator
 * [P_L W_L] [x; u_0; ...; u_(L-1)] + c_L (column-major, see empc_obs_mode_f32_t). 1 <= L <= dd. */
EMPC_RAMFUNC static void segment_f32(const empc_obs_f32_table_t *t, const empc_obs_mode_f32_t *m, uint32_t len,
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
EMPC_RAMFUNC static uint8_t apply_reset_f32(const empc_obs_f32_table_t *t, uint8_t r, const float *x, float *e,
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
EMPC_RAMFUNC static void window_offsets_f32(const empc_obs_reset_f32_t *rs, uint32_t ns, uint32_t j,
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

EMPC_RAMFUNC empc_status_t empc_obs_step_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem,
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

EMPC_RAMFUNC empc_status_t empc_obs_reset_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem,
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
static EMPC_NOINLINE EMPC_RAMFUNC void delayed_step_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem)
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

EMPC_RAMFUNC empc_status_t empc_obs_input_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem,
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
