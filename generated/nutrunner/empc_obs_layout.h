/**
 * @file empc_obs_layout.h
 * @brief Internal to the observer runtime (empc_obs_q31.c, empc_obs_f32.c): the parts of the
 *        caller-owned memory array, one definition for both variants.
 */
#ifndef EMPC_OBS_LAYOUT_H
#define EMPC_OBS_LAYOUT_H

#include "empc_observer.h"

/* memory layout: [xp | xc | ubuf | e | e_now | w1 | w2 | xn], w1: nx_max + ny,
 * w2: nx_max + ny + nu, xn: nx_max + ny (see empc_observer.h).
 * The float variant uses w1/w2 as scratch (yhat, innovations, [x; e] of a reset, its outputs,
 * the sanitised input); the fixed-point variant lays [yhat | nu | t1 | t2] (ny, ny, nx_max,
 * nx_max) over the same region. */
typedef struct {
    uint16_t xp, xc, ub, e, en, yh, nu, t1, t2, w1, w2, xn, len;
} obs_layout_t;

static inline obs_layout_t obs_layout(uint8_t nx, uint8_t ny, uint8_t nu, uint8_t d)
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

/* the sizes of a table, in the order of obs_layout's arguments */
#define TQ_ARGS t->nx_max, t->ny, t->nu, t->delay

#endif /* EMPC_OBS_LAYOUT_H */
