/**
 * @file bench_harness_startup.c
 * @brief empc bench: bare-metal start-up for qemu mps2-an386 (Cortex-M4F).
 *
 * Vector table, reset handler (.ramcode and .data copy, .bss clear, FPU on, stack painted for the
 * high-water mark), semihosting (console output and exit), a counting _sbrk for DAQP's
 * malloc. Every function here is "harness": the instruction counter excludes it.
 */
#include <stddef.h>
#include <stdint.h>

#include "harness.h"

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _stack_top, _stack_limit;
extern uint32_t _siramcode, _sramcode, _eramcode;
extern uint8_t _heap_start, _heap_end;

int main(void);
void Reset_Handler(void);
void Fault_Handler(void);

#define SH_WRITE0 0x04u
#define SH_EXIT 0x18u
#define ADP_STOPPED_APPLICATION_EXIT 0x20026u
#define ADP_STOPPED_RUNTIME_ERROR 0x20023u
#define STACK_PAINT 0xA5A5A5A5u

static uint32_t bench_semihost(uint32_t op, const void *arg)
{
    register uint32_t r0 __asm("r0") = op;
    register const void *r1 __asm("r1") = arg;
    __asm volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

void bench_puts(const char *s)
{
    (void)bench_semihost(SH_WRITE0, s);
}

void bench_put_hex(const uint32_t *w, uint32_t n)
{
    static const char hex[] = "0123456789abcdef";
    char buf[9 * 16 + 2];
    uint32_t i, k = 0u;
    for (i = 0u; i < n && i < 16u; ++i) {
        int b;
        for (b = 28; b >= 0; b -= 4) {
            buf[k++] = hex[(w[i] >> (uint32_t)b) & 0xFu];
        }
        buf[k++] = (i + 1u < n) ? ' ' : '\n';
    }
    buf[k] = '\0';
    bench_puts(buf);
}

void bench_exit(int code)
{
    (void)bench_semihost(SH_EXIT, (const void *)(uintptr_t)(code == 0 ? ADP_STOPPED_APPLICATION_EXIT
                                                                     : ADP_STOPPED_RUNTIME_ERROR));
    for (;;) {
    }
}

/* The marker the counter splits the instruction stream at: one call before every measured
 * call and one at the end. */
__attribute__((noinline)) void bench_mark(void)
{
    __asm volatile("" ::: "memory");
}

uint32_t bench_stack_high_water(void)
{
    const uint32_t *p = &_stack_limit;
    while (p < &_stack_top && *p == STACK_PAINT) {
        ++p;
    }
    return (uint32_t)((uintptr_t)&_stack_top - (uintptr_t)p);
}

static uint8_t *bench_brk = &_heap_start;
uint32_t bench_heap_used(void)
{
    return (uint32_t)(bench_brk - &_heap_start);
}

void *_sbrk(ptrdiff_t incr)
{
    uint8_t *prev = bench_brk;
    if (incr < 0 || bench_brk + incr > &_heap_end) {
        return (void *)-1;
    }
    bench_brk += incr;
    return prev;
}

void Fault_Handler(void)
{
    bench_puts("FAULT\n");
    bench_exit(1);
}

__attribute__((naked)) void Reset_Handler(void)
{
    __asm volatile(
        "ldr r0, =_stack_top\n"
        "mov sp, r0\n"
        "bl bench_reset_c\n"
        "b Fault_Handler\n");
}

__attribute__((used)) void bench_reset_c(void)
{
    uint32_t *src = &_sidata, *dst;
    volatile uint32_t *cpacr = (volatile uint32_t *)0xE000ED88u;
    uint32_t *sp_now;
    for (dst = &_sdata; dst < &_edata;) {
        *dst++ = *src++;
    }
    /* functions and tables placed in RAM (.ramcode: load address in flash) */
    for (src = &_siramcode, dst = &_sramcode; dst < &_eramcode;) {
        *dst++ = *src++;
    }
    for (dst = &_sbss; dst < &_ebss;) {
        *dst++ = 0u;
    }
    *cpacr |= (0xFu << 20); /* CP10, CP11 full access: the FPU */
    __asm volatile("dsb\n isb" ::: "memory");
    /* paint the stack below the current frame */
    __asm volatile("mov %0, sp" : "=r"(sp_now));
    for (dst = &_stack_limit; dst < sp_now - 16; ++dst) {
        *dst = STACK_PAINT;
    }
    bench_exit(main());
}

typedef void (*bench_vector_t)(void);

__attribute__((section(".isr_vector"), used)) static const bench_vector_t bench_vectors[16] = {
    (bench_vector_t)(uintptr_t)&_stack_top, Reset_Handler, Fault_Handler, Fault_Handler,
    Fault_Handler, Fault_Handler, Fault_Handler, 0, 0, 0, 0, Fault_Handler, Fault_Handler, 0,
    Fault_Handler, Fault_Handler};
