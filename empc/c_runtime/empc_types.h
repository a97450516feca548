/**
 * @file empc_types.h
 * @brief Fixed-width types and status bits shared by every empc-generated controller.
 *
 * Handwritten, copied verbatim into every build output. C99.
 */
#ifndef EMPC_TYPES_H
#define EMPC_TYPES_H

#include <stdint.h>

/** Q1.15 fraction: value = q15 / 2^15, range [-1, 1). */
typedef int16_t q15_t;
/** Q1.31 fraction: value = q31 / 2^31, range [-1, 1). empc scales each signal by its own
 *  power-of-two range 2^E, so a q31_t X stands for X * 2^(E-31). */
typedef int32_t q31_t;
/** 64-bit accumulator (Q31 x Q31 products are Q2.62). */
typedef int64_t q63_t;
/** IEEE-754 binary32. */
typedef float float32_t;

/** Bit set returned by every runtime call; 0 means nominal. */
typedef uint32_t empc_status_t;

enum {
    EMPC_STATUS_OK           = 0,
    EMPC_STATUS_SATURATED    = 1 << 0, /**< a fixed-point result was saturated */
    EMPC_STATUS_MEAS_NAN     = 1 << 1, /**< a measurement was NaN or +-Inf (channel not used) */
    EMPC_STATUS_MEAS_RANGE   = 1 << 2, /**< a measurement was outside its valid range (not used) */
    EMPC_STATUS_PREDICT_ONLY = 1 << 3, /**< no valid measurement: prediction only */
    EMPC_STATUS_BAD_ARG      = 1 << 4, /**< invalid index/state: call had no effect */
    EMPC_STATUS_CLAMPED      = 1 << 5, /**< a parameter was clamped to its box */
    EMPC_STATUS_FALLBACK     = 1 << 6  /**< a fallback law/output was used */
};

/**
 * @name SRAM placement of the per-sample code and tables
 * Empty by default (code and tables stay where the toolchain puts them: flash). A target whose
 * flash has wait states can run the sample from SRAM: compile with, e.g.,
 *   -DEMPC_RAMFUNC='__attribute__((section(".ramfunc"),noinline))'
 *   -DEMPC_RAMDATA='__attribute__((section(".ramdata")))'
 * and place the output sections .ramfunc and .ramdata in SRAM in the linker script (loaded from
 * flash by the startup code, as .data is). EMPC_RAMFUNC marks the out-of-line functions of one
 * sample of a generated controller (its step with the supervisor inlined, the observer's
 * step/reset/input with its kernels, each law step with its tree walk); EMPC_RAMDATA the tables
 * they read (law, observer float32, controller). The generic entry points that a generated
 * controller does not call (empc_ctl_step, empc_supervisor_select, empc_obs_*_f32) stay in
 * flash. Never mark an always_inline function.
 * @{
 */
#ifndef EMPC_RAMFUNC
#define EMPC_RAMFUNC
#endif
#ifndef EMPC_RAMDATA
#define EMPC_RAMDATA
#endif
/** @} */

/** Largest magnitude of a saturated q31_t (saturation is symmetric). */
#define EMPC_Q31_MAX ((q31_t)0x7FFFFFFF)

#endif /* EMPC_TYPES_H */
