/**
 * @file empc_obs_q31.c
 * @brief Generic observer step, fixed point (q31); see empc_observer.h.
 */
#include "empc_observer.h"
#include "empc_obs_layout.h"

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
