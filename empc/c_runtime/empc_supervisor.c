/**
 * @file empc_supervisor.c
 * @brief Phase supervisor (see empc_supervisor.h).
 */
#include "empc_supervisor.h"

int empc_supervisor_select(const empc_supervisor_t *sup, uint8_t phase, const float32_t *s,
                                        uint32_t samples_in_phase)
{
    return empc_supervisor_select_p(sup, phase, s, samples_in_phase);
}
