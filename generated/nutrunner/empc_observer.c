/**
 * @file empc_observer.c
 * @brief Generic observer step (fixed point and float32); see empc_observer.h.
 */
#include "empc_observer.h"

#include <float.h>

/* memory layout: [xp | xc | ubuf | e | e_now | yhat | nu | t1 | t2] */
typedef struct {
    uint16_t xp, xc, ub, e, en, yh, nu, t1, t2, len;
} obs_layout_t;

static obs_layout_t obs_layout(uint8_t nx, uint8_t ny, uint8_t nu, uint8_t d)
{
    obs_layout_t l;
    l.xp = 0u;
    l.xc = nx;
    l.ub = (uint16_t)(2u * nx);
    l.e = (uint16_t)(l.ub + (uint16_t)d * nu);
    l.en = (uint16_t)(l.e + ny);
    l.yh = (uint16_t)(l.en + ny);
    l.nu = (uint16_t)(l.yh + ny);
    l.t1 = (uint16_t)(l.nu + ny);
    l.t2 = (uint16_t)(l.t1 + nx);
    l.len = (uint16_t)(l.t2 + nx);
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
        if (h->tag[j] < -1 || (h->tag[j] >= 0 && (uint8_t)h->tag[j] >= n_resets)) {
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
    q31_t *cur;
    q31_t *nxt;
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
    /* prediction over the delay */
    copy_q31(en, e, t->ny);
    copy_q31(t1, xc, m->nx);
    cur = t1;
    nxt = t2;
    q = h->mode_delayed;
    for (j = 0u; j < t->delay; ++j) {
        q31_t *sw;
        q = advance_q31(t, q, cur, ub + (uint16_t)j * t->nu, h->tag[j], nxt, xhat, en, yh, &st);
        sw = cur;
        cur = nxt;
        nxt = sw;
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

static int table_f32_ok(const empc_obs_f32_table_t *t, const empc_obs_hdr_t *h)
{
    return hdr_ok(t->n_modes, t->n_resets, t->delay, t->mem_len, empc_obs_mem_len(TQ_ARGS), h);
}

static void copy_f32(float *dst, const float *src, uint16_t n)
{
    uint16_t i;
    for (i = 0u; i < n; ++i) {
        dst[i] = src[i];
    }
}

/* out = A a + B b + c (A: n x na, B: n x nb; B, c may be NULL). out must not alias a, b. */
static void matvec_f32(uint8_t n, const float *A, const float *a, uint8_t na, const float *B,
                       const float *b, uint8_t nb, const float *c, float *out)
{
    uint8_t i;
    uint8_t j;
    for (i = 0u; i < n; ++i) {
        float acc = 0.0f;
        for (j = 0u; j < na; ++j) {
            acc += A[(uint16_t)i * na + j] * a[j];
        }
        if (B != 0) {
            for (j = 0u; j < nb; ++j) {
                acc += B[(uint16_t)i * nb + j] * b[j];
            }
        }
        if (c != 0) {
            acc += c[i];
        }
        out[i] = acc;
    }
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

static uint8_t advance_f32(const empc_obs_f32_table_t *t, uint8_t q, const float *x,
                           const float *u, int8_t tag, float *out, float *tmp, float *e, float *off)
{
    const empc_obs_mode_f32_t *m = &t->modes[q];
    const empc_obs_reset_f32_t *r;
    uint8_t j;
    if (tag < 0) {
        matvec_f32(m->nx, m->Phi, x, m->nx, m->Gamma, u, t->nu, m->gamma, out);
        return q;
    }
    matvec_f32(m->nx, m->Phi, x, m->nx, m->Gamma, u, t->nu, m->gamma, tmp);
    r = &t->resets[(uint8_t)tag];
    matvec_f32(t->modes[r->target].nx, r->R, tmp, m->nx, r->Re, e, t->ny, r->r, out);
    matvec_f32(t->ny, r->E, tmp, m->nx, r->Ee, e, t->ny, r->s, off);
    for (j = 0u; j < t->ny; ++j) {
        e[j] += off[j];
    }
    return r->target;
}

empc_status_t empc_obs_step_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem,
                                const float *y, float *xhat)
{
    const obs_layout_t LY = obs_layout(TQ_ARGS);
    float *xp = mem + LY.xp;
    float *xc = mem + LY.xc;
    float *ub = mem + LY.ub;
    float *e = mem + LY.e;
    float *en = mem + LY.en;
    float *yh = mem + LY.yh;
    float *nu = mem + LY.nu;
    float *t1 = mem + LY.t1;
    float *t2 = mem + LY.t2;
    const empc_obs_mode_f32_t *m;
    empc_status_t st = EMPC_STATUS_OK;
    uint8_t j;
    uint8_t q;
    uint8_t nvalid = 0u;
    float *cur;
    float *nxt;
    if (!table_f32_ok(t, h)) {
        return EMPC_STATUS_BAD_ARG;
    }
    m = &t->modes[h->mode_delayed];
    matvec_f32(t->ny, m->C, xp, m->nx, m->D, ub, t->delay > 0u ? t->nu : 0u, 0, yh);
    for (j = 0u; j < t->ny; ++j) {
        float v = y[j];
        if (!is_finite_f32(v)) {
            nu[j] = 0.0f;
            st |= EMPC_STATUS_MEAS_NAN;
        } else if (!(v >= t->y_lo[j] && v <= t->y_hi[j])) {
            nu[j] = 0.0f;
            st |= EMPC_STATUS_MEAS_RANGE;
        } else {
            nu[j] = (v - yh[j]) - e[j];
            ++nvalid;
        }
    }
    if (nvalid == 0u) {
        st |= EMPC_STATUS_PREDICT_ONLY;
        copy_f32(xc, xp, m->nx);
    } else {
        matvec_f32(m->nx, m->L, nu, t->ny, 0, 0, 0u, 0, t1);
        for (j = 0u; j < m->nx; ++j) {
            xc[j] = xp[j] + t1[j];
        }
    }
    copy_f32(en, e, t->ny);
    copy_f32(t1, xc, m->nx);
    cur = t1;
    nxt = t2;
    q = h->mode_delayed;
    for (j = 0u; j < t->delay; ++j) {
        float *sw;
        q = advance_f32(t, q, cur, ub + (uint16_t)j * t->nu, h->tag[j], nxt, xhat, en, yh);
        sw = cur;
        cur = nxt;
        nxt = sw;
    }
    copy_f32(xhat, cur, t->modes[q].nx);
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
    float *yh = mem + LY.yh;
    float *t1 = mem + LY.t1;
    const empc_obs_reset_f32_t *rs;
    uint8_t ns;
    uint8_t nt;
    uint8_t j;
    if (!table_f32_ok(t, h) || r >= t->n_resets) {
        return EMPC_STATUS_BAD_ARG;
    }
    rs = &t->resets[r];
    if (rs->source != h->mode || (t->delay > 0u && h->tag[t->delay - 1u] >= 0)) {
        return EMPC_STATUS_BAD_ARG;
    }
    ns = t->modes[rs->source].nx;
    nt = t->modes[rs->target].nx;
    matvec_f32(nt, rs->R, xhat, ns, rs->Re, en, t->ny, rs->r, t1);
    matvec_f32(t->ny, rs->E, xhat, ns, rs->Ee, en, t->ny, rs->s, yh);
    for (j = 0u; j < t->ny; ++j) {
        en[j] += yh[j];
    }
    copy_f32(xhat, t1, nt);
    if (t->delay > 0u) {
        h->tag[t->delay - 1u] = (int8_t)r;
    } else {
        copy_f32(e, en, t->ny);
        copy_f32(xc, t1, nt);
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
    float *yh = mem + LY.yh;
    float *t1 = mem + LY.t1;
    float *t2 = mem + LY.t2;
    empc_status_t st = EMPC_STATUS_OK;
    uint16_t j;
    uint16_t n;
    if (!table_f32_ok(t, h)) {
        return EMPC_STATUS_BAD_ARG;
    }
    /* a non-finite input is recorded as 0 (t2 holds the sanitised copy) */
    for (j = 0u; j < t->nu; ++j) {
        if (is_finite_f32(u[j])) {
            t2[j] = u[j];
        } else {
            t2[j] = 0.0f;
            st |= EMPC_STATUS_BAD_ARG;
        }
    }
    if (t->delay == 0u) {
        h->mode_delayed = advance_f32(t, h->mode_delayed, xc, t2, -1, xp, t1, e, yh);
    } else {
        h->mode_delayed = advance_f32(t, h->mode_delayed, xc, ub, h->tag[0], xp, t1, e, yh);
        n = (uint16_t)((uint16_t)(t->delay - 1u) * t->nu);
        for (j = 0u; j < n; ++j) {
            ub[j] = ub[j + t->nu];
        }
        for (j = 0u; j < t->nu; ++j) {
            ub[n + j] = t2[j];
        }
        for (j = 0u; j + 1u < t->delay; ++j) {
            h->tag[j] = h->tag[j + 1u];
        }
        h->tag[t->delay - 1u] = -1;
    }
    h->status |= st;
    return st;
}
