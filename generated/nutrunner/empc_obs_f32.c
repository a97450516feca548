/**
 * @file empc_obs_f32.c
 * @brief Generic observer calls, float32; see empc_observer.h. init and set, and the per-sample
 *        calls of empc_obs_f32.h with the sizes the table holds.
 */
/* the generated glue runs its own copy of the sample (empc_obs_f32.h at its constant sizes):
 * this generic copy is not marked for SRAM (EMPC_RAMFUNC) */
#define EMPC_OBS_HOT_
#include "empc_obs_f32.h"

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
        uint32_t k;
        if (m->nx == 0u || m->nx > t->nx_max || (m->nd != 0u && (m->nd != t->nu || t->delay == 0u)) ||
            (uint32_t)m->cd_r0 + m->cd_n > t->ny || (uint32_t)m->n_pick + m->cd_n > t->ny ||
            (m->cd_n != 0u && (m->CD == 0 || m->cd_nc == 0u || (uint32_t)m->cd_c0 + m->cd_nc > m->nx)) ||
            (m->n_pick != 0u && m->pick == 0)) {
            return 0;
        }
        for (k = 0u; k < m->n_pick; ++k) {
            if (m->pick[2u * k] >= t->ny || m->pick[2u * k + 1u] >= m->nx) {
                return 0;
            }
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
    if (!hdr_f32_ok(t, empc_obs_dims_of(t), h)) {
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


empc_status_t empc_obs_step_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem,
                                             const float *y, float *xhat)
{
    return empc_obs_step_f32_p(t, empc_obs_dims_of(t), h, mem, y, xhat);
}

empc_status_t empc_obs_reset_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem,
                                              uint8_t r, float *xhat)
{
    return empc_obs_reset_f32_p(t, empc_obs_dims_of(t), h, mem, r, xhat);
}

empc_status_t empc_obs_input_f32(const empc_obs_f32_table_t *t, empc_obs_hdr_t *h, float *mem,
                                              const float *u)
{
    return empc_obs_input_f32_p(t, empc_obs_dims_of(t), h, mem, u);
}
